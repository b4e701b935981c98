name: paper_two_obstacles
description: The paper's Fig. 5c world, two cylinders between start and goal.
start: {x: 0.0, y: 0.0, yaw: 0.0}
goal: {x: 10.0, y: 0.0}
obstacles:            # vertical cylinders in the world frame
  - {center: [3.0, 0.1], radius: 0.5, sensing_radius: 1.5}
  - {center: [7.0, -1.0], radius: 0.5, sensing_radius: 1.5}
robot_radius: 0.35    # inflation of the unsafe sets for planning
max_sim_time: 60.0
