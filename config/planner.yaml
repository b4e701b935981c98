# Parameters of density_planner_node: the same values as the defaults of SPECS in legged_density_planner/planning/planner_node.py
# (test/test_params.py checks they agree). Use with:
# ros2 run legged_density_planner density_planner_node --ros-args --params-file config/planner.yaml
density_planner_node:
  ros__parameters:
    alpha: 0.2                        # exponent of V = ||x - goal||^2 in rho
    gain: 20.0                        # u = gain * grad rho
    saturation: 0.5                   # inf-norm limit of the flow, m/s
    min_speed: 0.05                   # speed floor of the flow, m/s (0: pure flow)
    dt: 0.05                          # integration step (euler) / first step (adaptive), s
    method: adaptive                  # integrator
    max_steps: 20000                  # integration steps per plan
    max_step_length: 0.1              # longest step (point spacing), m
    horizon: 2.0                      # flow time of the feedback plan, s
    replan_rate: 10.0                 # replanning cycles per second of the node clock
    goal_tolerance: 0.05              # stop radius around the goal, m
    near_goal_radius: 0.3             # Remark 1: pure linear attractor inside this radius, m
    near_goal_gain: 2.0               # gain of the linear attractor, 1/s
    robot_radius: 0.35                # inflation of radius and sensing radius, m
    restore_assumptions: true         # shrink sensing radii / merge close pairs / refuse goals so the paper's assumptions hold
    margin: 0.1                       # repair margin: narrowest ring, goal-to-ring and merge distance, m
    critical_point_radius: 0.3        # stop when this near a path's critical end point (saddle, trap), m
    critical_point_dwell: 1.0         # for this long, s
    progress_timeout: 20.0            # stop when the distance to the goal has not fallen for this long, s (0: off)
    progress_distance: 0.2            # by this much, m
    arrival_radius: 0.3               # no progress is needed this near the goal, m
    scenario_file: ""                 # scenario name or YAML path for the obstacles (and goal)
    use_scenario_goal: true           # take the initial goal from the scenario
    use_scenario_obstacles: true      # take the scenario's obstacles (false: /obstacles only, e.g. the obstacle mapper's)
    grid_resolution: 0.1              # cell size of /density_grid, m
    grid_margin: 2.0                  # margin of the automatic grid extent, m
    grid_extent: [0.0]                # x_min, y_min, x_max, y_max of /density_grid ([0.0]: automatic)
    marker_height: 0.5                # height of the obstacle cylinders in /planner/markers, m
