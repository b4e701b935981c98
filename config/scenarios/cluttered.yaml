name: cluttered
description: Five cylinders of mixed sizes scattered between start and goal; sensing regions disjoint after inflation.
start: {x: 0.0, y: 0.0, yaw: 0.0}
goal: {x: 11.0, y: 0.8}
obstacles:
  - {center: [2.5, 0.5], radius: 0.4, sensing_radius: 1.0}
  - {center: [4.6, -1.7], radius: 0.5, sensing_radius: 1.1}
  - {center: [5.5, 1.8], radius: 0.45, sensing_radius: 1.0}
  - {center: [8.0, 0.0], radius: 0.5, sensing_radius: 1.1}
  - {center: [9.5, 2.6], radius: 0.4, sensing_radius: 1.0}
robot_radius: 0.35
max_sim_time: 90.0
