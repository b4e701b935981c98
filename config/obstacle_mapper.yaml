# Parameters of obstacle_mapper_node: the same values as the defaults of SPECS in obstacle_mapper/mapper_node.py
# (test/test_params.py checks they agree). Use with:
# ros2 run legged_density_planner obstacle_mapper_node --ros-args --params-file config/obstacle_mapper.yaml
# The lidar_* values describe the lidar it reads: keep them equal to the bridge's (config/bridge.yaml).
obstacle_mapper:
  ros__parameters:
    ground_height: 0.08             # returns below this height are the floor, m
    max_height: 2.0                 # returns above this height are not of the scan plane, m
    self_radius: 0.3                # returns this near the base are the robot's own, m
    map_range: 8.0                  # farther returns are not mapped, m
    breakpoint_angle_deg: 10.0      # segmentation: the Borges-Aldon angle, deg
    min_gap: 0.05                   # segmentation: the least breakpoint distance, m
    min_points: 5                   # points of a segment that can start an obstacle
    fit_tolerance: 3.0              # a circle fit's RMS may be this many noise sigmas
    radius_min: 0.03                # smallest radius mapped, m
    radius_max: 1.5                 # largest radius mapped, m
    max_fit_std: 0.25               # largest centre/radius std of a fit that starts an obstacle, m
    gate: 0.15                      # median distance of a segment to a mapped circle to belong to it, m
    points_per_bin: 12              # points kept per 5 deg of an obstacle's bearing
    confirm_scans: 2                # scans an obstacle is seen in before it is published
    confirm_std: 0.1                # ... and its centre std + radius std at most this, m
    confirm_anyway_scans: 10        # ... or seen in this many scans
    tentative_scans: 20             # scans an unconfirmed obstacle may go unseen
    see_through_beams: 3            # beams through an obstacle's inner half: a strike
    see_through_scans: 5            # strikes in a row that remove an obstacle
    inflation_sigmas: 3.0           # published radius: fit + this many sigmas + accuracy
    sensing_width: 0.5              # sensing radius - published radius of a mapped obstacle, m
    seen_range: 8.0                 # a beam without a return marks this far as seen, m
    seen_resolution: 0.1            # cell of /map/seen, m
    seen_size: 30.0                 # side of /map/seen, centred on the first pose, m
    footprint_radius: 0.35          # the robot's own disc, marked seen, m
    lidar_rate: 40.0                # lidar scans per sim second (at most one per control tick)
    lidar_fov_deg: 270.0            # lidar field of view, deg, centred on its x axis
    lidar_beams: 1081               # lidar beams per scan (evenly over the field of view, ends included)
    lidar_range_min: 0.1            # lidar minimum range, m (a closer hit reads -inf)
    lidar_range_max: 30.0           # lidar maximum range, m (no hit within it reads +inf); > lidar_range_min
    lidar_noise_near: 0.01          # lidar range white noise (1 sigma) up to lidar_noise_split, m
    lidar_noise_far: 0.03           # lidar range white noise (1 sigma) beyond lidar_noise_split, m
    lidar_noise_split: 10.0         # lidar range at which the noise goes from near to far, m
    lidar_accuracy: 0.03            # lidar systematic accuracy bound, m (not drawn: the obstacle mapper inflates what it maps by it)
    lidar_mount_xyz: [0.2, 0.0, 0.1]# lidar position on the base, m (x, y, z in the base frame; base -> lidar on /tf_static)
    lidar_mount_rpy: [0.0, 0.0, 0.0]# lidar orientation on the base, rad (roll, pitch, yaw)
    pose_tolerance: 0.02            # a scan's pose: the /odom poses around its stamp at most 2x this apart, or one within this, s
    pose_wait: 0.1                  # how long a scan waits for the /odom after its stamp, s of sim time
    scan_max_age: 0.5               # older scans are refused, s
    publish_rate: 5.0               # most /obstacles per second for refinements, 1/s of sim time
    publish_tolerance: 0.02         # a refinement this large (centre or radius) is published, m
    seen_map_rate: 2.0              # /map/seen per second of sim time (when it changed)
    marker_height: 0.8              # height of the mapped cylinders in the markers, m
    status_rate: 2.0                # status messages per second of sim time
