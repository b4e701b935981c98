name: post_row
description: >-
  A row of thin posts across the way, 1.5 m apart (issue 24): the robot finds the posts with
  its lidar and walks between two of them. Run on the known map with --perception map.
start: {x: 0.0, y: 0.0, yaw: 0.0}
goal: {x: 7.0, y: 0.4}
obstacles:
  - {center: [4.5, -2.25], radius: 0.1, sensing_radius: 0.6}
  - {center: [4.5, -0.75], radius: 0.1, sensing_radius: 0.6}
  - {center: [4.5, 0.75], radius: 0.1, sensing_radius: 0.6}
  - {center: [4.5, 2.25], radius: 0.1, sensing_radius: 0.6}
robot_radius: 0.35
max_sim_time: 40.0
perception: lidar
