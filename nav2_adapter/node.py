"""fleet_adapter node: drive a fleet of Nav2 robots from the dispatcher.

Takes fleet_sim's place in the graph: the task buffer gets the same
/mrta/fleet_state records (free-state, task events, totals, fault answers) and
sends the same /mrta/assignments and /mrta/fleet_commands orders, so the buffer,
planner and executor are unchanged. All logic is the pure
``nav2_adapter.session.Nav2Session``; this node converts messages and
publishes what it returns:

- each leg as geometry_msgs/PoseStamped on ``<ns>/goal_pose`` (frame ``frame_id``,
  ``map``), the heading pointing along the leg;
- poses from ``<ns>/odom`` (nav_msgs/Odometry) or ``<ns>/amcl_pose``
  (geometry_msgs/PoseWithCovarianceStamped), chosen per robot; SOC and charging from
  ``<ns>/battery_state`` (sensor_msgs/BatteryState); subscribed best-effort, so that
  reliable and best-effort publishers both match;
- faults it detects (stale, stuck, late join) as requests on /mrta/fleet_commands
  (without seq: the task buffer owns the fault plan and orders the fleet back), bad
  robot data as records on /mrta/errors, per-robot health on /diagnostics,
  the tracked poses on /fleet/poses while subscribed.

Time: seconds of the node's clock (``/clock`` with ``use_sim_time``, else ROS time)
since the task buffer's first request. Real time only.

Parameters: scenario (floor, docks, robots' ids and priors; required), model_config,
robots (ids of the configured robots; empty = the scenario's; ids not in the scenario
join when they first report), ``<id>.namespace`` / ``.pose_source`` / ``.v_max_mps`` /
``.a_max_mps2`` / ``.radius_m`` / ``.pickup_s`` / ``.dropoff_s``, the tolerances and
timeouts of ``AdapterParams`` (pos_tol_m, speed_tol_mps, stale_s, stuck_s, ...),
state_period_s [s wall], frame_id. See config/fleet_adapter.yaml and docs/real_robots.md.
"""
from __future__ import annotations

import math
import time

from rclpy.node import Node

from mrta_msgs_py import topics
from mrta_msgs_py.convert import header, odometry_to_state, poses_to_pose_array, time_to_s, yaw_to_quaternion
from mrta_msgs_py.qos import NAV2_IN
from mrta_ros.core.config import load_model_config
from mrta_ros.core.scenario import load_scenario
from mrta_ros.runtime.common import (
    ErrorReporter,
    RecordPublisher,
    create_publisher,
    record_subscription,
    run_node,
    steady_timer,
)
from mrta_ros.runtime.params import declare_parameters

from .session import AdapterParams, Nav2Fleet, Nav2Session, RobotConfig, robot_configs

SOURCE = "fleet_adapter"


class FleetAdapterNode(Node):
    def __init__(self):
        super().__init__(SOURCE)
        values = declare_parameters(self, SOURCE)
        path = values["scenario"]
        if not path:
            raise ValueError("fleet_adapter: parameter 'scenario' (floor, docks, robots) is required")
        cfg = load_model_config(values["model_config"] or None)
        self.params = AdapterParams(**{k: float(values[k]) for k in AdapterParams.__dataclass_fields__})
        self.state_period_s = float(values["state_period_s"])
        self.frame_id = values["frame_id"]
        sc = load_scenario(path)
        ids = values["robots"] or list(sc.robot_ids)
        flat = {}
        for rid in ids:  # per robot, ROS 2 nested parameters <id>.<name> (declared for the listed ids)
            topics.check_robot_id(rid)
            for name, default in (("namespace", ""), ("pose_source", "odom")):
                flat[f"{rid}.{name}"] = self.declare_parameter(f"{rid}.{name}", default).value
            for name in ("v_max_mps", "a_max_mps2", "radius_m", "pickup_s", "dropoff_s"):
                flat[f"{rid}.{name}"] = float(self.declare_parameter(f"{rid}.{name}", math.nan).value)
        configs = robot_configs(ids, flat)
        fleet = Nav2Fleet(sc, cfg, configs, self.params)
        self.session = Nav2Session(fleet, sc.robot_ids, configs, params=self.params)
        self.errors = ErrorReporter(self, SOURCE)
        self.state_pub = RecordPublisher(self, topics.FLEET_STATE, wait_for=("task_buffer",))
        self.command_pub = RecordPublisher(self, topics.FLEET_COMMANDS, wait_for=("task_buffer",))
        spec, nav, msg = topics.TOPICS, topics.NAV2_TOPICS, topics.msg_class
        self.poses_pub = create_publisher(self, msg(spec[topics.POSES].msg_type), topics.POSES, spec[topics.POSES].qos)
        self.diag_pub = create_publisher(self, msg(spec[topics.DIAGNOSTICS].msg_type), topics.DIAGNOSTICS,
                                         spec[topics.DIAGNOSTICS].qos)
        self.goal_pubs, self.robot_subs = {}, []
        goal_cls = msg(nav[topics.NAV2_GOAL].msg_type)
        for rc in configs + [RobotConfig(r) for r in sc.robot_ids if r not in ids]:
            self._connect(rc, goal_cls)
        self.subs = [
            record_subscription(self, topics.STEP_DONE, self.on_step, self.errors, stamp=self._now),
            record_subscription(self, topics.ASSIGNMENTS, self.on_assignment, self.errors, stamp=self._now),
            record_subscription(self, topics.FLEET_COMMANDS, self.on_command, self.errors, stamp=self._now),
        ]
        self._t0 = None
        self._last_state_wall = 0.0
        self._last_diag_wall = 0.0
        self._last_poses_wall = 0.0
        self.timer = steady_timer(self, self.params.tick_s, self.on_tick)
        self.get_logger().info(f"fleet_adapter: {len(ids)} Nav2 robots "
                               f"({', '.join(f'{r.id}:{self._ns(r)}' for r in configs)})")

    def _ns(self, rc: RobotConfig) -> str:
        return topics.robot_namespace(rc.id, rc.namespace or None)

    def _connect(self, rc: RobotConfig, goal_cls) -> None:
        ns, nav, msg = self._ns(rc), topics.NAV2_TOPICS, topics.msg_class
        self.goal_pubs[rc.id] = create_publisher(self, goal_cls, topics.goal_pose_topic(ns), nav[topics.NAV2_GOAL].qos)
        if rc.pose_source == "odom":
            self.robot_subs.append(self.create_subscription(
                msg(nav[topics.NAV2_ODOM].msg_type), topics.nav2_odom_topic(ns),
                lambda m, rid=rc.id: self.on_odom(rid, m), NAV2_IN))
        else:
            self.robot_subs.append(self.create_subscription(
                msg(nav[topics.NAV2_AMCL_POSE].msg_type), topics.amcl_pose_topic(ns),
                lambda m, rid=rc.id: self.on_amcl(rid, m), NAV2_IN))
        self.robot_subs.append(self.create_subscription(
            msg(nav[topics.NAV2_BATTERY].msg_type), topics.battery_state_topic(ns),
            lambda m, rid=rc.id: self.on_battery(rid, m), NAV2_IN))

    # --- time ---------------------------------------------------------------------------
    def _clock_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _now(self) -> float:
        """Session time [s]: the clock since the task buffer's first request (0 before)."""
        return 0.0 if self._t0 is None else max(0.0, self._clock_s() - self._t0)

    def _start(self) -> None:
        if self._t0 is None:
            self._t0 = self._clock_s()
            self.session.start(0.0)

    # --- outputs ------------------------------------------------------------------------
    def _emit(self, outputs) -> None:
        now = self._now()
        for kind, rec in outputs or ():
            if kind == "goal":
                msg = topics.msg_class(topics.NAV2_TOPICS[topics.NAV2_GOAL].msg_type)()
                msg.header = header(0.0, self.frame_id)
                msg.header.stamp = self.get_clock().now().to_msg()
                msg.pose.position.x, msg.pose.position.y = rec["x"], rec["y"]
                msg.pose.orientation = yaw_to_quaternion(rec["yaw"])
                self.goal_pubs[rec["robot_id"]].publish(msg)
            elif kind == "fleet_state":
                self._publish_state(rec)
            elif kind == "fleet_command":
                self.get_logger().warning(f"[{rec['robot_id']}] requesting {rec['command']} from the task buffer")
                self.command_pub.publish(rec)
            elif kind == "error":
                self.errors(rec["reason"], rec.get("input", ""), now)
            elif kind == "log":
                self.get_logger().info(rec)

    def _publish_state(self, rec) -> None:
        if rec is None:
            return
        self.state_pub.publish(rec)
        self._last_state_wall = time.perf_counter()

    def _guard(self, fn, rec, text):
        try:
            self._publish_state(fn(rec))
        except (ValueError, KeyError) as exc:
            self.errors(f"{type(exc).__name__}: {exc}", text, self._now())
            if self.session.last_state is None or "seq" in rec:
                self._publish_state(self.session.state())
        self._emit(self.session.pop())

    # --- the task buffer ------------------------------------------------------------------
    def on_step(self, rec: dict, text: str) -> None:
        if rec["node"] != "task_buffer":
            return
        if "until" in rec or rec.get("finish"):
            self.errors("the Nav2 fleet runs in real time: advance / finish requests are for lockstep; "
                        "sending the state only", text, self._now())
            rec = {k: v for k, v in rec.items() if k not in ("until", "finish")}
        self._start()
        self._guard(self.session.on_step, rec, text)

    def on_assignment(self, rec: dict, text: str) -> None:
        self._start()
        self.session.now = max(self.session.now, self._now())
        self._guard(self.session.on_assignment, rec, text)

    def on_command(self, rec: dict, text: str) -> None:
        if "seq" not in rec:
            return  # requests (ours included) are for the task buffer
        self._start()
        self.session.now = max(self.session.now, self._now())
        self._guard(self.session.on_command, rec, text)

    # --- the robots -------------------------------------------------------------------------
    def on_odom(self, rid: str, msg) -> None:
        x, y, vx, vy = odometry_to_state(msg)
        now = self._now()
        self._emit(self.session.on_pose(rid, x, y, vx, vy, time_to_s(msg.header.stamp), now, topic="odom"))
        self._emit(self.session.tick(now))

    def on_amcl(self, rid: str, msg) -> None:
        p = msg.pose.pose.position
        now = self._now()
        self._emit(self.session.on_pose(rid, p.x, p.y, None, None, time_to_s(msg.header.stamp), now,
                                        topic="amcl_pose"))
        self._emit(self.session.tick(now))

    def on_battery(self, rid: str, msg) -> None:
        charging = msg.power_supply_status == msg.POWER_SUPPLY_STATUS_CHARGING
        self._emit(self.session.on_battery(rid, msg.percentage, charging, time_to_s(msg.header.stamp),
                                           self._now()))

    def on_tick(self) -> None:
        now = self._now()
        self._emit(self.session.tick(now))
        wall = time.perf_counter()
        if self._t0 is not None and wall - self._last_state_wall >= self.state_period_s:
            self._publish_state(self.session.state())
        if wall - self._last_poses_wall >= 0.1 and self.poses_pub.get_subscription_count():
            self._last_poses_wall = wall
            self.poses_pub.publish(poses_to_pose_array(self.session.fleet.positions, None, now, self.frame_id))
        if wall - self._last_diag_wall >= 1.0:
            self._last_diag_wall = wall
            self.diag_pub.publish(self._diagnostics(now))

    def _diagnostics(self, now: float):
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        levels = (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR)
        status = [DiagnosticStatus(level=levels[level], name=f"fleet_adapter/{rid}", message=text,
                                   hardware_id=rid, values=[KeyValue(key="session_s", value=repr(now))])
                  for rid, level, text in self.session.health_report(now)]
        return DiagnosticArray(header=header(now, ""), status=status)


def main(argv=None) -> int:
    return run_node(FleetAdapterNode, argv)


if __name__ == "__main__":
    raise SystemExit(main())
