name: open_field
description: No obstacles; a straight walk to the goal.
start: {x: 0.0, y: 0.0, yaw: 0.0}
goal: {x: 5.0, y: 0.0}
obstacles: []
robot_radius: 0.35
max_sim_time: 30.0
