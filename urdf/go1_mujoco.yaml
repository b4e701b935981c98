# What this project adds to the example-robot-data Go1 URDF to simulate it in MuJoCo.
# The URDF stays the source of truth for masses, inertias, geometry and joint limits;
# these are the simulator's own settings (contacts, actuators, scene).
physics:
  timestep: 0.001          # s (1 kHz physics; the PD law is applied at every step)
  # Euler: implicit in joint damping (stable with it), explicit in the actuators' PD law
  # (mujoco_bridge.sim), as a motor driver applies it once per step. implicitfast would
  # integrate the law's Kd term implicitly as well: other dynamics (README, "The driver's
  # PD law runs inside MuJoCo").
  integrator: euler
  cone: elliptic
  iterations: 50
contacts:
  foot_friction: 0.8       # sliding friction of the foot spheres (the MPC uses mu < this)
  floor_friction: 0.8
  obstacle_friction: 0.5
  solref: [0.005, 1.0]     # contact time constant, damping ratio
  solimp: [0.95, 0.99, 0.001, 0.5, 2.0]
actuators:
  # One torque motor per joint; ctrlrange is the URDF effort limit (hip/thigh 23.7 Nm,
  # knee 35.55 Nm). Joint damping and friction are the URDF's <dynamics>.
  armature: 0.0
scene:
  floor_size: [30.0, 30.0, 0.05]
  obstacle_height: 0.8     # m, vertical cylinders
  obstacle_rgba: [0.8, 0.3, 0.2, 1.0]
  floor_rgba: [0.55, 0.6, 0.65, 1.0]
  # the videos' cameras, size and decorations: mujoco_bridge.render
