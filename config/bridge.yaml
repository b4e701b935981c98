# Parameters of mujoco_bridge_node: the same values as the defaults of SPECS in mujoco_bridge/bridge_node.py
# (test/test_params.py checks they agree). Use with:
# ros2 run legged_density_planner mujoco_bridge_node --ros-args --params-file config/bridge.yaml
mujoco_bridge:
  ros__parameters:
    mode: lockstep            # lockstep | realtime
    scenario: ""              # shipped scenario name or a path; "" = empty floor
    start_from_scenario: true # place the robot at the scenario's start pose
    initial_pose: [0.0, 0.0, 0.0]   # x, y, yaw used when there is no scenario start
    physics_rate: 1000.0      # Hz; the PD law runs at every physics step
    control_rate: 500.0       # Hz; state published and one command expected per tick (realtime runs: 250)
    clock_rate: 50.0          # Hz of /clock: every round(control/clock)-th tick (0: every tick)
    publish_rate: 100.0       # Hz of the state topics for the outside when the control loop runs in process
    state_source: estimated   # estimated: /odom from a state estimator; ground_truth: the truth on /odom too
    # Simulated sensors. IMU noise densities are a MEMS IMU's of the Go1's class, from the Bosch
    # BMI088 datasheet (gyro 0.014 deg/s/sqrt(Hz) = 2.4e-4 rad/s/sqrt(Hz); accelerometer
    # 175 ug/sqrt(Hz) = 1.7e-3 m/s^2/sqrt(Hz)). The biases are residuals after a calibration
    # (about 0.06 deg/s and 2 mg), and the attitude noise (0.06 deg) is a figure chosen for the
    # IMU's own attitude filter: Unitree does not publish these for the Go1.
    imu_gyro_noise_density: 0.00024   # rad/s/sqrt(Hz)
    imu_accel_noise_density: 0.0017   # m/s^2/sqrt(Hz)
    imu_gyro_bias: [0.001, -0.001, 0.0005]   # rad/s, IMU frame
    imu_accel_bias: [0.02, -0.02, 0.01]      # m/s^2, IMU frame
    imu_orientation_noise: 0.001  # rad per axis
    encoder_position_noise: 0.0   # rad (the Go1's encoders: off by default)
    encoder_velocity_noise: 0.0   # rad/s
    sensor_seed: 0            # seed of the sensor noise
    # The trunk lidar (mujoco_bridge.lidar; off by default: a run without it is unchanged). The
    # figures are a Hokuyo UTM-30LX's, from Hokuyo's UTM-30LX specification sheet: 270 deg
    # field of view at 0.25 deg steps (1081 beams), 25 ms per scan (40 Hz), guaranteed range
    # 0.1-30 m, repeated accuracy sigma < 10 mm up to 10 m and < 30 mm beyond (the white
    # noise drawn), accuracy +-30 mm up to 10 m (a bound for the mapper, not drawn). The
    # mount (20 cm ahead of and 10 cm above the base origin, level) is this project's choice.
    lidar: false              # publish sensor_msgs/LaserScan on /scan (frame lidar)
    lidar_rate: 40.0          # Hz of sim time: the first control tick at or after each k / lidar_rate
    lidar_fov_deg: 270.0      # deg, centred on the sensor's x axis
    lidar_beams: 1081         # beams per scan (0.25 deg apart over 270 deg)
    lidar_range_min: 0.1      # m; a closer hit reads -inf (REP 117)
    lidar_range_max: 30.0     # m; no hit within it reads +inf
    lidar_noise_near: 0.01    # m, 1 sigma up to lidar_noise_split
    lidar_noise_far: 0.03     # m, 1 sigma beyond
    lidar_noise_split: 10.0   # m
    lidar_accuracy: 0.03      # m, the systematic bound (not drawn; the obstacle mapper inflates by it)
    lidar_mount_xyz: [0.2, 0.0, 0.1]   # m, the sensor origin in the base frame
    lidar_mount_rpy: [0.0, 0.0, 0.0]   # rad, roll, pitch, yaw of the sensor on the base
    lidar_seed: 0             # seed of the lidar's own noise generator
    kp: [40.0, 40.0, 40.0]    # N m / rad, per joint kind (hip, thigh, calf) or 12 values
    kd: [1.0, 1.0, 1.0]       # N m s / rad
    damping_kd: 2.0           # damping mode: tau = -damping_kd * qd
    command_timeout: 0.1      # s of sim time without a command -> damping mode
    lockstep_timeout: 2.0     # s of wall time waiting for a command before free-running
    mpc_lost_after: 2         # control loop, lockstep: lockstep_timeouts without an MPC update -> safe stand until it answers
    late_command_hold: 0.02   # realtime, external controller: s of wall time a tick waits for its command
    max_catch_up: 5           # realtime: ticks stepped at once to catch up; a larger backlog slows sim time
    start_after_nodes: [""]   # node names (e.g. bag_recorder) the clock waits for on every state topic
    start_after_any: [""]     # node names (a multi-process run's other processes) the clock waits for on any state topic
    start_timeout: 30.0       # s of wall time to wait for them, then start anyway (logged)
    fall_height: 0.12         # m
    fall_tilt_deg: 60.0       # deg
    status_rate: 2.0          # Hz (wall clock)
    viewer: false             # MuJoCo passive viewer (needs a display)
