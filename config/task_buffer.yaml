# task_buffer node (mrta_ros.nodes.task_buffer). The dispatcher passes this file with
# --params-file and sets scenario / lockstep / model_config from its own flags.
/**:
  ros__parameters:
    scenario: ""              # replayed on sim time; "" = requests only (robots from the fleet state)
    model_config: ""          # "" = the shipped config/model.yaml (la_length etc.)
    lockstep: true            # time moves only when the buffer asks (exact offline equivalence)
    expect_requests: false    # keep running after the replay (lockstep: step idle_advance_s while busy)
    idle_advance_s: 1.0       # [s sim] lockstep step while waiting for work to finish
    retry_s: 2.0              # [s wall] repeat an unanswered request / look-ahead after this
    metrics_period_s: 0.25    # [s wall] /mrta/metrics period (only when a figure changed)
    wait_for_recorder: false  # task events, errors, summaries wait for the recorder (the dispatcher sets it with --record)
    lookahead_buffer: false   # lookaheads also carry the plan policy's view (the dispatcher sets it for --policy plan)
    lookahead_behind_max: 0   # with lookahead_buffer: at most this many tasks behind the LA (0 = all; the dispatcher sets 5 for a next / nextt checkpoint)
    fleet_node: fleet_sim     # the node driving the fleet (orders wait for it); the dispatcher sets fleet_adapter for --fleet nav2
    keyframe_every: 256       # a lookahead keyframe (every robot) at least every this many; the others are deltas (docs/topics.md)
    executor: single_threaded # single_threaded (rclpy.spin) | events (rclpy EventsExecutor, experimental); see docs/architecture.md
