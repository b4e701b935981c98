name: hidden_post
description: >-
  A post hidden behind a larger cylinder, in the lidar's shadow until the robot passes the
  first one (issue 24): seen late, mapped while walking. Run on the known map with
  --perception map.
start: {x: 0.0, y: 0.0, yaw: 0.0}
goal: {x: 7.5, y: 0.0}
obstacles:            # vertical cylinders in the world frame
  - {center: [3.0, 0.3], radius: 0.6, sensing_radius: 1.1}
  - {center: [5.2, 0.0], radius: 0.4, sensing_radius: 0.9}   # in the first one's shadow from the start
robot_radius: 0.35
max_sim_time: 40.0
perception: lidar
