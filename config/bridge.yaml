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
    kp: [40.0, 40.0, 40.0]    # N m / rad, per joint kind (hip, thigh, calf) or 12 values
    kd: [1.0, 1.0, 1.0]       # N m s / rad
    damping_kd: 2.0           # damping mode: tau = -damping_kd * qd
    command_timeout: 0.1      # s of sim time without a command -> damping mode
    lockstep_timeout: 2.0     # s of wall time waiting for a command before free-running
    late_command_hold: 0.02   # realtime, external controller: s of wall time a tick waits for its command
    max_catch_up: 5           # realtime: ticks stepped at once to catch up; a larger backlog slows sim time
    start_after_nodes: [""]   # node names (e.g. bag_recorder) the clock waits for on every state topic
    start_timeout: 30.0       # s of wall time to wait for them, then start anyway (logged)
    fall_height: 0.12         # m
    fall_tilt_deg: 60.0       # deg
    status_rate: 2.0          # Hz (wall clock)
    record_dir: ""            # if set, write frames (GIF) and a snapshot PNG there
    record_fps: 25.0
    viewer: false             # MuJoCo passive viewer (needs a display)
