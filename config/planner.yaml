# planner node (mrta_ros.nodes.planner): picks the LA task at each decision epoch.
/**:
  ros__parameters:
    policy: mrtagent          # mrtagent | fifo | bfo | matching
    checkpoint: ""            # "" = the shipped checkpoint of a learned policy
    fallback_policy: bfo      # used (and logged) if the policy cannot be loaded
    model_config: ""
    executor: events          # events (rclpy EventsExecutor) | single_threaded (rclpy.spin); see docs/architecture.md
