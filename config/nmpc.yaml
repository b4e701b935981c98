# Parameters of centroidal_nmpc_node: the same values as the defaults of SPECS in centroidal_nmpc/nmpc_node.py
# (test/test_params.py checks they agree). Use with:
# ros2 run legged_density_planner centroidal_nmpc_node --ros-args --params-file config/nmpc.yaml
centroidal_nmpc:
  ros__parameters:
    gait: stand               # stand | trot | pace | walk (settable at run time)
    period: 0.48              # s, gait cycle (a multiple of 2 dt keeps switches on MPC nodes)
    duty: 0.5                 # stance fraction
    swing_height: 0.08        # m
    swing_height_per_speed: 0.0   # s: apex added per m/s of the reference at touchdown (0: fixed apex)
    max_swing_height: 0.15    # m: the speed-raised apex at most this
    raibert_gain: 0.03        # s, foothold feedback k (v - v_ref)
    nodes: 17                 # horizon N (N dt = 0.51 s)
    dt: 0.03                  # s per node; the MPC updates once per node (33 Hz)
    update_period: 0.0        # s between updates, at most dt; 0: dt (0.01: 100 Hz over the same nodes)
    mu: 0.5                   # friction pyramid coefficient (MuJoCo feet: 0.8)
    fz_max: 160.0             # N per foot
    sqp_iterations: 1         # real-time iteration
    qp_form: sparse           # sparse (states kept) | condensed (dense in the forces); see bench_nmpc
    qp_max_iter: 200          # ProxSuite iterations per QP
    mode: lockstep            # lockstep (the clock waits for the NMPC: repeatable) | realtime; as the bridge's
    time_budget: -1.0         # s of the run's clock an update may take; -1: one node (dt) in realtime, none in lockstep;
                              # 0: the iteration bounds only
    max_vx: 1.0               # m/s; larger /cmd_vel is clamped, counted and logged
    max_vy: 0.5
    max_wz: 1.5               # rad/s
    max_lateral_accel: 0.6    # m/s^2 on |v| |wz| (the yaw rate is clamped): at 1 m/s, a radius of at least 1.67 m
    cmd_accel: 0.5            # m/s^2: the /cmd_vel velocity is followed this fast (a velocity smoother)
    cmd_yaw_accel: 1.5        # rad/s^2: the same for its yaw rate
    cmd_vel_timeout: 0.5      # s of sim time without /cmd_vel -> zero velocity
    reference_timeout: 1.0    # s of sim time a /body_reference stays in force
    status_rate: 2.0          # Hz (sim time)
