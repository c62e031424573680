"""markers node: /mrta/markers (visualization_msgs/MarkerArray) for RViz and Foxglove.

Folds /mrta/fleet_state, /mrta/task_requests, /mrta/lookahead, /mrta/assignments,
/mrta/task_events and the fleet adapter's per-robot health on /diagnostics (degraded robots
are labelled) into a ``mrta_msgs_py.markers.Scene`` and, ``rate_hz`` times per
second of wall time and only while /mrta/markers has a subscriber, publishes
``scene_markers`` (layers: mrta_msgs_py/markers.py; how to view: docs/visualisation.md).

Parameters: scenario (optional: the replayed tasks' origins and destinations, which the
task buffer reads from the file and never publishes), rate_hz (2.0), wait_red_s (120:
a waiting task is drawn red from this wait on), frame_id (map).
"""
from __future__ import annotations

from rclpy.node import Node

from mrta_msgs_py import topics
from mrta_msgs_py.markers import Scene, scene_markers
from mrta_ros.core.config import load_model_config
from mrta_ros.protocol.delta import FleetStateDecoder
from mrta_ros.runtime.common import (
    ErrorReporter,
    create_publisher,
    create_subscription,
    record_subscription,
    run_node,
    steady_timer,
)
from mrta_ros.runtime.params import declare_parameters


class MarkersNode(Node):
    def __init__(self):
        super().__init__("markers")
        self.scene = Scene()
        values = declare_parameters(self, "markers")
        path = values["scenario"]
        if path:
            from mrta_ros.core.scenario import load_scenario

            sc = load_scenario(path)
            self.scene.add_tasks({"id": tid, "origin": sc.task_origin[i].tolist(),
                                  "destination": sc.task_dest[i].tolist(), "arrival": float(sc.task_arrival[i])}
                                 for i, tid in enumerate(sc.task_ids))
        rate_hz = float(values["rate_hz"])
        if not 0 < rate_hz <= 30:
            raise ValueError(f"markers: rate_hz must be in (0, 30], got {rate_hz!r}")
        self.wait_red_s = float(values["wait_red_s"])
        self.frame_id = values["frame_id"]
        self.radius_m = load_model_config(values["model_config"] or None).robot_radius_m
        spec = topics.TOPICS[topics.MARKERS]
        self.pub = create_publisher(self, spec.msg_class, topics.MARKERS, spec.qos)
        self.errors = ErrorReporter(self, "markers")
        s = self.scene
        decoder = FleetStateDecoder()  # fleet_state keyframes and deltas (protocol.delta)

        def on_fleet_state(rec):
            full = decoder.apply(rec)
            if full is not None:
                s.on_fleet_state(full)
        self.subs = [record_subscription(self, name, lambda rec, text, fn=fn: fn(rec), self.errors,
                                         stamp=lambda: s.now)
                     for name, fn in ((topics.FLEET_STATE, on_fleet_state), (topics.TASK_REQUESTS, s.on_task_request),
                                      (topics.LOOKAHEAD, s.on_lookahead), (topics.ASSIGNMENTS, s.on_assignment),
                                      (topics.TASK_EVENTS, s.on_task_event))]
        diag = topics.TOPICS[topics.DIAGNOSTICS]
        self.diag_sub = create_subscription(
            self, diag.msg_class, topics.DIAGNOSTICS,
            lambda m: s.on_diagnostics((st.name, int.from_bytes(st.level, "little") if isinstance(st.level, bytes)
                                        else int(st.level), st.hardware_id) for st in m.status), diag.qos)
        self.timer = steady_timer(self, 1.0 / rate_hz, self.on_tick)
        self.published = 0

    def on_tick(self) -> None:
        if not self.pub.get_subscription_count():
            return  # nobody looks: build nothing
        self.pub.publish(scene_markers(self.scene, self.scene.now, self.frame_id, wait_red_s=self.wait_red_s,
                                       robot_radius_m=self.radius_m))
        self.published += 1

    def on_shutdown(self) -> None:
        self.get_logger().info(f"markers: {self.published} frames published (only while subscribed)")


def main(argv=None) -> int:
    return run_node(MarkersNode, argv)


if __name__ == "__main__":
    raise SystemExit(main())
