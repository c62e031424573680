# markers node (mrta_ros.nodes.markers): /mrta/markers for RViz and Foxglove (docs/visualisation.md).
/**:
  ros__parameters:
    scenario: ""        # optional: the replayed tasks' geometry (the dispatcher passes its --scenario)
    rate_hz: 2.0        # [Hz wall] markers per second, only while /mrta/markers has a subscriber
    wait_red_s: 120.0   # [s] a waiting task is drawn red from this wait on (green at 0)
    frame_id: map
