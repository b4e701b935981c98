# Parameters of body_planner_node: the same values as the defaults of SPECS in body_planner/body_planner_node.py
# (test/test_params.py checks they agree). Use with:
# ros2 run legged_density_planner body_planner_node --ros-args --params-file config/body_planner.yaml
body_planner:
  ros__parameters:
    # the walk the Go1 can do (the trot's bounds: max_speed <= 1.0 m/s, max_yaw_rate <= 1.5 rad/s;
    # the NMPC clamps /cmd_vel there too)
    max_speed: 0.5            # m/s along the path
    max_yaw_rate: 0.8         # rad/s (the yaw follows the tangent: yaw rate = curvature * speed)
    max_accel: 0.5            # m/s^2 along the path (start, slow-downs, the stop at the goal)
    max_yaw_accel: 1.5        # rad/s^2
    max_lateral_accel: 0.6    # m/s^2 on curves (curvature x speed^2): at 1 m/s a radius of at least 1.67 m
    # smoothing (the paper's code: moving average window 21 on x, y, vx, vy; first-order filter on yaw)
    resample_step: 0.02       # m, the path is resampled on this arc-length grid first
    smoothing_window: 21      # points (odd) of the centred moving average on x, y: 0.4 m
    yaw_filter_length: 0.1    # m, first-order filter of the tangent yaw, run forwards and backwards
    # joining new paths (continuity), turning, supervision
    turn_in_place_angle: 0.6  # rad, a larger yaw error (e.g. a goal behind) is turned out standing
    min_turn_length: 0.5      # m, a shorter remaining path keeps the yaw (no turn for a goal just behind)
    blend_time: 1.0           # s, shortest correction from the old reference onto a new path
    projection_window: 1.0    # m, how far along a new path (past the robot) the carrot is looked for
    max_start_offset: 1.0     # m, a /plan starting farther from the robot is refused
    max_lead: 0.5             # m, a reference farther from the robot is re-anchored on the robot
    max_standing_lead: 0.05   # m, the same while the robot stands (e.g. its gait switch comes late)
    goal_tolerance: 0.15      # m, robot to the path end for "goal reached" (then: stand, hold the pose)
    stop_speed: 0.1           # m/s, robot and reference slower than this count as stopped
    resume_distance: 0.3      # m, at the goal only a /plan ending farther from the robot restarts
    horizon: 2.0              # s of reference per message (the NMPC needs 0.51 s)
    sample_dt: 0.03           # s between reference samples (the NMPC's node spacing)
    plan_timeout: 1.0         # s of sim time without a /plan (published at 10 Hz) -> safe stop
    release_timeout: 5.0      # s of sim time without a /plan -> stop publishing (/cmd_vel takes over)
    path_lookahead: 50.0      # m of each /plan that is used (the rest waits for the next replan)
    sight_radius: 0.4         # m, with /map/seen (--perception lidar): the disc round the reference that must have been seen
    publish_rate: 20.0        # Hz (sim time) of /body_reference
    status_rate: 2.0          # Hz (sim time) of /body_planner/status
