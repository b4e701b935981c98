name: reference_detour
description: The short reference run of the bag-driven regression tests (test/data/reference_run) - a trot around one disc.
start: {x: 0.0, y: 0.0, yaw: 0.0}
goal: {x: 2.5, y: 0.0}
obstacles:
  - {center: [1.0, 0.12], radius: 0.2, sensing_radius: 0.6}
robot_radius: 0.35
max_sim_time: 5.0
