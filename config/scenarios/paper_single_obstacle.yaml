name: paper_single_obstacle
description: The paper's Fig. 5a world, one cylinder at (5, 0) on the straight line to the goal.
start: {x: 0.0, y: 0.0, yaw: 0.0}
goal: {x: 10.0, y: 0.0}
obstacles:
  - {center: [5.0, 0.0], radius: 0.5, sensing_radius: 1.5}
robot_radius: 0.35
max_sim_time: 60.0
