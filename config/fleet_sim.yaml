# fleet_sim node (sim_node.node): the LQR + APF fleet simulator.
/**:
  ros__parameters:
    scenario: ""              # required: robots and docks (the dispatcher passes its --scenario)
    model_config: ""
    lockstep: true            # advance only on the task_buffer's requests
    rtf: 1.0                  # real time: sim seconds per wall second; 0 = as fast as possible
    state_period_s: 0.1       # [s wall] real time: fleet_state at least this often
    publish_period_s: 0.1     # [s sim] /fleet/poses, odom, battery at most this often (each only while subscribed)
    max_chunk_wall_s: 0.02    # [s wall] rtf 0: physics per timer tick
    frame_id: map             # frame of /fleet/poses (odometry: <robot>/odom -> <robot>/base_link, REP 105)
    robot_namespaces: false   # also /<robot>/odom and /<robot>/battery_state (Nav2's per-robot layout)
    interface: direct         # direct (the dispatch protocol) | nav2 (robots on <ns>/goal_pose, odom, battery_state)
    nav2_odom_period_s: 0.5   # [s sim] nav2: odom per robot this often
    nav2_battery_period_s: 1.0  # [s sim] nav2: battery_state per robot this often
    nav2_faults: ""           # nav2 test knobs: silent:r3@200,garbage:r4@150 (sim seconds)
    dock_tol_m: 0.3           # nav2: a robot at rest this close to a dock charges
    wait_for_recorder: false  # first answer waits for the recorder on every topic we publish (the dispatcher sets it with --record)
    executor: single_threaded # single_threaded (rclpy.spin) | events (rclpy EventsExecutor, experimental); see docs/architecture.md
