# planner node (mrta_ros.nodes.planner): picks the LA task at each decision epoch.
/**:
  ros__parameters:
    policy: mrtagent          # mrtagent | fifo | bfo | matching (code default: mrta_ros/runtime/params.py)
    checkpoint: ""            # "" = the shipped checkpoint of a learned policy
    fallback_policy: bfo      # used (and logged) if the policy cannot be loaded
    model_config: ""
    executor: single_threaded # single_threaded (rclpy.spin) | events (rclpy EventsExecutor, experimental); see docs/architecture.md
    wait_for_recorder: false  # true: selections wait until the recorder subscribes (mrta-dispatcher --record sets it)
