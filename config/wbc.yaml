# Parameters of wbc_node: the same values as the defaults of SPECS in wbc_qp/wbc_node.py
# (test/test_params.py checks they agree). Use with:
# ros2 run legged_density_planner wbc_node --ros-args --params-file config/wbc.yaml
# Whole-body QP weights and gains start from legged_control's (swing 100, base
# acceleration 1, contact force 0.01; swing kp 350, kd 37) and were tuned in MuJoCo.
wbc:
  ros__parameters:
    mode: qp                  # qp: whole-body QP; baseline: stance -J^T f + h(q, v), swing Cartesian PD
    # -- qp mode
    w_base: 1.0               # base linear + angular acceleration task
    w_swing: 100.0            # swing foot acceleration task
    w_force: 0.01             # tracking of the MPC's contact forces
    w_posture: 0.0001         # joint posture regularisation
    base_kp_lin: 40.0         # base task PD on the CoM toward the MPC prediction (1/s^2)
    base_kd_lin: 8.0          # (1/s)
    base_kp_ang: 300.0        # on the trunk attitude (roll, pitch level; yaw from the MPC)
    base_kd_ang: 25.0
    swing_kp: 350.0           # swing foot task PD (1/s^2)
    swing_kd: 37.0            # (1/s)
    mu: 0.5                   # friction pyramid (the MPC's; MuJoCo feet 0.8)
    fz_max: 160.0             # N
    torque_margin: 0.9        # QP keeps |tau| <= 0.9 x URDF limit: the bridge's PD adds to tau_ff
    joint_kp: 0.0             # bridge PD gains with the QP's q*, qd* (N m/rad, N m s/rad)
    joint_kd: 5.0
    # -- baseline mode
    baseline_swing_kp: 500.0  # N/m, Cartesian PD
    baseline_swing_kd: 10.0   # N s/m
    baseline_joint_kp: 0.0
    baseline_joint_kd: 1.0
    # -- both
    mpc_timeout: 0.45         # s of sim time (< the 0.51 s horizon): an older MPC solution -> safe stand
    wait_for_mpc: true        # lockstep: answer a tick only once its MPC update has arrived
    mpc_wait_timeout: 5.0     # s of wall time to wait for that update before going on
    stand_kp: 40.0            # safe stand: joint PD on the SRDF stance + gravity feed-forward
    stand_kd: 3.0
    status_rate: 2.0          # Hz (sim time)
