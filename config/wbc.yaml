# Parameters of wbc_node (the node's defaults are read from here).
wbc:
  ros__parameters:
    mode: baseline            # baseline: stance -J^T f + h(q, v), swing Cartesian PD
    swing_kp: 500.0           # N/m
    swing_kd: 10.0            # N s/m
    joint_kp: 0.0             # bridge PD gains sent with the commands (N m/rad)
    joint_kd: 1.0             # N m s/rad
    mpc_timeout: 0.2          # s of sim time: an older MPC solution -> safe stand
    wait_for_mpc: true        # lockstep: answer a tick only once its MPC update has arrived
    mpc_wait_timeout: 5.0     # s of wall time to wait for that update before going on
    stand_kp: 40.0            # safe stand: joint PD on the SRDF stance + gravity feed-forward
    stand_kd: 1.0
    status_rate: 2.0          # Hz (sim time)
