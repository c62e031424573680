# The dispatch model (SPEC.md). Every default here is the SPEC's; one file is read by the
# offline environment, the baselines, the learned agents and every node (task_buffer,
# planner, executor, fleet_sim), so all parts implement the same model.
/**:
  ros__parameters:
    # robots (defaults; a scenario file may set them per robot)
    robot_radius_m: 0.5
    v_max_mps: 2.0
    a_max_mps2: 1.0
    # battery
    battery_capacity_m: 2000.0     # SOC falls by distance / capacity
    charge_threshold: 0.30         # finish a task below this SOC -> go charge to 1.0
    charge_rate_factor: 16.0       # SOC/s while charging = factor * v_max / capacity
    reserve_soc: 0.05              # never take a task that would end (incl. trip to nearest dock) below this
    # queues and decisions
    la_length: 5                   # look-ahead L
    max_unstarted: 1               # Q: committed-but-unstarted tasks a robot may hold
    pickup_s: 0.0                  # service time at the origin
    dropoff_s: 0.0                 # service time at the destination
    # cost
    alpha: 1.0                     # cost = sum TRTO + alpha * sum TTGT
