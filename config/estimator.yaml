# Parameters of state_estimator_node: the same values as the defaults of SPECS in
# state_estimator/estimator_node.py (test/test_params.py checks they agree). Use with:
# ros2 run legged_density_planner state_estimator_node --ros-args --params-file config/estimator.yaml
# Noise figures: chosen on trots in MuJoCo so that the velocity NEES stays in its chi^2 bounds
# (test/test_estimator.py); legged_control's linear Kalman filter has the same structure.
state_estimator:
  ros__parameters:
    scenario: ""         # scenario name or YAML path: the start pose is the filter's initial x, y
    start_from_scenario: true       # start at the scenario's start pose
    initial_pose: [0.0, 0.0, 0.0] # x, y, yaw of the base at start (without a scenario start)
    accel_noise: 0.2        # prediction error of the IMU acceleration, m/s^2/sqrt(Hz)
    foot_drift: 0.01       # random walk of a stance foot (slip), m/sqrt(s)
    foot_position_noise: 0.005      # leg kinematics position error, m
    foot_velocity_noise: 0.08       # relative foot velocity error, m/s
    foot_height_noise: 0.005      # stance foot height off the floor, m
    swing_factor: 10000.0    # variance multiplier of a swing foot
    foot_radius: 0.02       # height of the foot sphere centre on the floor, m
    initial_position_std: 0.01       # initial position standard deviation, m
    initial_velocity_std: 0.05       # initial velocity standard deviation, m/s
    contact_force: 1.0        # a foot pushed harder than this (N) touches the floor: the contact flag the controllers get
    stance_force: 20.0       # a foot pushed harder than this (N), and in stance in the MPC's schedule, anchors the filter
    imu_timeout: 0.02       # s: an IMU sample older than this is stale (a fault)
    max_dt: 0.05       # s: the longest gap the filter predicts over
    orientation_std: 0.002      # the orientation standard deviation /odom states, rad
    angular_velocity_std: 0.01       # the angular velocity standard deviation /odom states, rad/s
    status_rate: 2.0        # status messages per sim second
