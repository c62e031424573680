# Scenario generator defaults (mrta scenario ...): the paper's setting.
/**:
  ros__parameters:
    floor_w_m: 64.0
    floor_h_m: 64.0
    n_robots: 10
    n_tasks: 505
    dist: gaussian                 # gaussian | uniform
    gaussian_mean_s: 600.0
    gaussian_std_s: 50.0
    uniform_low_s: 0.0
    uniform_high_s: 1000.0
    initial_soc: 1.0
    min_robot_separation_m: 1.5    # robots start at least this far apart (centres)
    dock_x_m: [8.0, 24.0, 40.0, 56.0]
    dock_y_m: [0.0, 0.0, 0.0, 0.0]
