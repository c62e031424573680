"""Every topic of the mrta_ros graph: name, message type, QoS, record kind.

Nodes never spell a topic name: they use the constants here (``POSES``,
``TASK_REQUESTS``, ...) or the per-robot functions ``odom_topic(robot_id)``
and ``battery_topic(robot_id)``. ``TOPICS`` maps each name (per-robot topics
as the templates ``/fleet/{robot_id}/odom`` and ``/fleet/{robot_id}/battery``)
to a ``TopicSpec``; docs/topics.md and the recorder iterate over it.

Names are absolute, so a node's namespace does not move them.
"""
from __future__ import annotations

import importlib
import re
from typing import Dict, Iterable, NamedTuple, Optional, Tuple

from rclpy.qos import QoSProfile

from . import qos as _qos
from .records import KINDS

__all__ = [
    "TopicSpec",
    "TOPICS",
    "CLOCK",
    "POSES",
    "ODOM_TEMPLATE",
    "BATTERY_TEMPLATE",
    "NS_ODOM_TEMPLATE",
    "NS_BATTERY_TEMPLATE",
    "ROBOT_NS_TOPICS",
    "METRICS",
    "FLEET_STATE",
    "TASK_REQUESTS",
    "LOOKAHEAD",
    "PLANNER_SELECTION",
    "SELECTION",
    "ASSIGNMENTS",
    "TASK_EVENTS",
    "FLEET_COMMANDS",
    "CANCEL",
    "ERRORS",
    "STEP_DONE",
    "SUMMARY",
    "MARKERS",
    "DIAGNOSTICS",
    "NAV2_TOPICS",
    "NAV2_GOAL",
    "NAV2_ODOM",
    "NAV2_AMCL_POSE",
    "NAV2_BATTERY",
    "robot_namespace",
    "goal_pose_topic",
    "nav2_odom_topic",
    "amcl_pose_topic",
    "battery_state_topic",
    "NODES",
    "odom_topic",
    "battery_topic",
    "ns_odom_topic",
    "ns_battery_topic",
    "MAP_FRAME",
    "odom_frame",
    "base_frame",
    "robot_topics",
    "expand",
    "spec_for",
    "msg_class",
    "check_robot_id",
]

#: The nodes of the graph (publisher / subscriber names in ``TopicSpec``).
NODES = ("task_buffer", "planner", "executor", "fleet_sim", "recorder", "dispatcher", "fleet_adapter",
         "markers")


class TopicSpec(NamedTuple):
    """One topic. ``msg_type`` is the ROS type name (``geometry_msgs/msg/PoseArray``,
    what rosbag2/MCAP record); ``kind`` the JSON record kind for std_msgs/String
    topics, else None; ``publishers``/``subscribers`` are node names from ``NODES``
    (``external`` = operator tools, RViz, other programs)."""

    name: str
    msg_type: str
    qos: QoSProfile
    kind: Optional[str]
    description: str
    publishers: Tuple[str, ...]
    subscribers: Tuple[str, ...]

    @property
    def msg_class(self) -> type:
        """The Python message class (imported on first use)."""
        return msg_class(self.msg_type)

    @property
    def per_robot(self) -> bool:
        return "{robot_id}" in self.name


CLOCK = "/clock"
POSES = "/fleet/poses"
ODOM_TEMPLATE = "/fleet/{robot_id}/odom"
BATTERY_TEMPLATE = "/fleet/{robot_id}/battery"
#: The per-robot namespace layout (Nav2's convention), published beside the /fleet/ ones when
#: fleet_sim's ``robot_namespaces`` is true: ROBOT_NS_TOPICS.
NS_ODOM_TEMPLATE = "/{robot_id}/odom"
NS_BATTERY_TEMPLATE = "/{robot_id}/battery_state"
METRICS = "/mrta/metrics"
FLEET_STATE = "/mrta/fleet_state"
TASK_REQUESTS = "/mrta/task_requests"
LOOKAHEAD = "/mrta/lookahead"
PLANNER_SELECTION = "/mrta/planner_selection"
SELECTION = "/mrta/selection"
ASSIGNMENTS = "/mrta/assignments"
TASK_EVENTS = "/mrta/task_events"
FLEET_COMMANDS = "/mrta/fleet_commands"
CANCEL = "/mrta/cancel"
ERRORS = "/mrta/errors"
STEP_DONE = "/mrta/step_done"
SUMMARY = "/mrta/summary"
MARKERS = "/mrta/markers"
DIAGNOSTICS = "/diagnostics"

_STRING = "std_msgs/msg/String"


def _spec(name, msg_type, qos, kind, description, publishers, subscribers) -> TopicSpec:
    return TopicSpec(name, msg_type, qos, kind, description, tuple(publishers), tuple(subscribers))


TOPICS: Dict[str, TopicSpec] = {s.name: s for s in (
    _spec(CLOCK, "rosgraph_msgs/msg/Clock", _qos.CLOCK, None,
          "Simulation time; every node runs with use_sim_time.",
          ["fleet_sim"], ["task_buffer", "planner", "executor", "fleet_sim", "fleet_adapter", "recorder",
                          "dispatcher"]),
    _spec(POSES, "geometry_msgs/msg/PoseArray", _qos.STATE, None,
          "All robot poses in frame map, poses[i] = robot i (index order of the scenario).",
          ["fleet_sim", "fleet_adapter"], ["recorder", "external"]),
    _spec(ODOM_TEMPLATE, "nav_msgs/msg/Odometry", _qos.STATE, None,
          "One robot's odometry (REP 105): pose in <robot_id>/odom (= map, ground truth), "
          "twist in child_frame_id <robot_id>/base_link.",
          ["fleet_sim"], ["recorder", "external"]),
    _spec(BATTERY_TEMPLATE, "sensor_msgs/msg/BatteryState", _qos.STATE, None,
          "One robot's battery: percentage = SOC in [0, 1], status charging/discharging.",
          ["fleet_sim"], ["recorder", "external"]),
    _spec(METRICS, "diagnostic_msgs/msg/DiagnosticArray", _qos.STATE, None,
          "Running figures as key/value strings: cost, sum_trto_m, sum_ttgt_s, queue lengths, "
          "utilisation, delivered.",
          ["task_buffer"], ["dispatcher", "recorder", "external"]),
    _spec(FLEET_STATE, _STRING, _qos.EVENTS, "fleet_state",
          "Each robot's realised state and predicted free-state, for building epochs; with "
          "seq/applied numbers, task events and totals it is the task buffer's proxy of the fleet. "
          "Keyframes (every robot) and deltas (the robots changed since the previous frame; "
          "mrta_ros.protocol.delta).",
          ["fleet_sim", "fleet_adapter"], ["task_buffer", "recorder", "markers"]),
    _spec(TASK_REQUESTS, _STRING, _qos.EVENTS, "task_request",
          "New tasks, one or a batch, from any client (the task buffer replays its scenario itself).",
          ["external"], ["task_buffer", "recorder", "markers"]),
    _spec(LOOKAHEAD, _STRING, _qos.EVENTS, "lookahead",
          "A decision epoch: LA tasks, robot free-states, pair feasibility. Keyframes (every robot) "
          "and deltas (the robots changed since the previous frame, feasibility as bits; "
          "mrta_ros.protocol.delta).",
          ["task_buffer"], ["planner", "executor", "recorder", "markers"]),
    _spec(PLANNER_SELECTION, _STRING, _qos.EVENTS, "selection",
          "The planner's half of an epoch's decision: the LA task (slot, task_id), for the executor.",
          ["planner"], ["executor", "recorder"]),
    _spec(SELECTION, _STRING, _qos.EVENTS, "selection",
          "The executor's complete decision: task + robot, the assignment request the task "
          "buffer validates and commits.",
          ["executor"], ["task_buffer", "recorder"]),
    _spec(ASSIGNMENTS, _STRING, _qos.EVENTS, "assignment",
          "A committed (task, robot) pair with its order seq, from the task buffer (the single "
          "owner of task state) to the fleet.",
          ["task_buffer"], ["fleet_sim", "fleet_adapter", "recorder", "markers"]),
    _spec(TASK_EVENTS, _STRING, _qos.EVENTS, "task_event",
          "Task life-cycle events with TRTO/TTGT/execution start/delivery when known.",
          ["task_buffer"], ["recorder", "markers"]),
    _spec(FLEET_COMMANDS, _STRING, _qos.EVENTS, "fleet_command",
          "Fail, recover, add or remove a robot (without seq: a request to the task buffer); "
          "the task buffer's orders to the fleet with seq: the same faults, withdraw, charge, restore.",
          ["task_buffer", "fleet_adapter", "external"],
          ["task_buffer", "fleet_sim", "fleet_adapter", "recorder"]),
    _spec(CANCEL, _STRING, _qos.EVENTS, "cancel",
          "Cancel a task by id (waiting: dropped; committed: withdrawn; under way: stopped).",
          ["external"], ["task_buffer", "recorder"]),
    _spec(ERRORS, _STRING, _qos.ERRORS, "error",
          "Rejected input: which node, why, the input truncated.",
          ["task_buffer", "planner", "executor", "fleet_sim", "fleet_adapter", "markers"],
          ["task_buffer", "recorder", "dispatcher"]),
    _spec(STEP_DONE, _STRING, _qos.EVENTS, "step_done",
          "Lockstep handshake: the task buffer's advance / finish / send-state request to the "
          "fleet simulator (or the fleet adapter).",
          ["task_buffer"], ["fleet_sim", "fleet_adapter", "recorder"]),
    _spec(SUMMARY, _STRING, _qos.LATCHED, "summary",
          "End-of-run figures (latched: transient local, depth 1).",
          ["task_buffer"], ["dispatcher", "recorder", "external"]),
    _spec(MARKERS, "visualization_msgs/msg/MarkerArray", _qos.STATE, None,
          "The dispatch for RViz / Foxglove: floor, docks, waiting and LA tasks, assigned "
          "robot -> origin -> destination lines, robot labels (id, SOC), failed robots. Built only "
          "while subscribed.",
          ["markers"], ["recorder", "external"]),
    _spec(DIAGNOSTICS, "diagnostic_msgs/msg/DiagnosticArray", _qos.STATE, None,
          "The standard ROS diagnostics topic: the Nav2 stand-in's ground truth (collisions, "
          "minimum separation) and the fleet adapter's per-robot health (ok / degraded / failed).",
          ["fleet_sim", "fleet_adapter"], ["recorder", "markers", "external"]),
)}

# --------------------------------------------------------------------------
# Nav2's standard per-robot interface (docs/real_robots.md)
# --------------------------------------------------------------------------
# What a robot running Nav2 offers under its namespace <ns> (default /<robot_id>): the
# fleet_adapter sends each leg as a goal and tracks the robot from odom or amcl_pose and
# battery_state. Templates over {ns}, kept apart from TOPICS (whose per-robot templates are
# the simulator's /fleet/{robot_id}/...), because a namespace is the user's choice.
NAV2_GOAL = "{ns}/goal_pose"
NAV2_ODOM = "{ns}/odom"
NAV2_AMCL_POSE = "{ns}/amcl_pose"
NAV2_BATTERY = "{ns}/battery_state"

NAV2_TOPICS: Dict[str, TopicSpec] = {s.name: s for s in (
    _spec(NAV2_GOAL, "geometry_msgs/msg/PoseStamped", _qos.STATE, None,
          "A leg's goal in frame map (bt_navigator turns it into a NavigateToPose goal).",
          ["fleet_adapter"], ["fleet_sim", "external"]),
    _spec(NAV2_ODOM, "nav_msgs/msg/Odometry", _qos.STATE, None,
          "The robot's pose (in map, or in odom aligned with map) and twist.",
          ["fleet_sim", "external"], ["fleet_adapter", "external"]),
    _spec(NAV2_AMCL_POSE, "geometry_msgs/msg/PoseWithCovarianceStamped", _qos.STATE, None,
          "The localiser's pose in map (AMCL); speed is then estimated from successive poses.",
          ["external"], ["fleet_adapter"]),
    _spec(NAV2_BATTERY, "sensor_msgs/msg/BatteryState", _qos.STATE, None,
          "percentage = SOC in [0, 1]; power_supply_status CHARGING while on a dock.",
          ["fleet_sim", "external"], ["fleet_adapter", "external"]),
)}

#: The same odometry and battery in per-robot namespaces (``/<robot_id>/odom``,
#: ``/<robot_id>/battery_state``, as a Nav2 robot has them), an option beside the /fleet/
#: layout (fleet_sim and recorder parameter ``robot_namespaces``); same types, QoS, content.
ROBOT_NS_TOPICS: Dict[str, TopicSpec] = {
    NS_ODOM_TEMPLATE: TOPICS[ODOM_TEMPLATE]._replace(
        name=NS_ODOM_TEMPLATE, description="As /fleet/{robot_id}/odom, in the robot's namespace "
                                           "(fleet_sim robot_namespaces:=true)."),
    NS_BATTERY_TEMPLATE: TOPICS[BATTERY_TEMPLATE]._replace(
        name=NS_BATTERY_TEMPLATE, description="As /fleet/{robot_id}/battery, in the robot's namespace "
                                              "(fleet_sim robot_namespaces:=true)."),
}

_MSG_CLASSES: Dict[str, type] = {}


def msg_class(msg_type: str) -> type:
    """Import ``pkg/msg/Name`` and return the class, e.g. ``msg_class("std_msgs/msg/String")``."""
    cls = _MSG_CLASSES.get(msg_type)
    if cls is None:
        parts = msg_type.split("/")
        if len(parts) != 3 or parts[1] != "msg":
            raise ValueError(f"message type must look like 'pkg/msg/Name', got {msg_type!r}")
        cls = getattr(importlib.import_module(f"{parts[0]}.msg"), parts[2])
        _MSG_CLASSES[msg_type] = cls
    return cls


_ROBOT_TOKEN = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,63}\Z")


def check_robot_id(robot_id: str) -> str:
    """Return ``robot_id`` if it is a valid ROS name token of <= 64 characters
    (the same rule as the JSON schemas' robot_id), else raise ``ValueError``."""
    if not isinstance(robot_id, str) or not _ROBOT_TOKEN.match(robot_id):
        raise ValueError(f"robot id {robot_id!r} is not a ROS name token "
                         "(a letter, then up to 63 letters, digits or underscores)")
    return robot_id


def odom_topic(robot_id: str) -> str:
    """``/fleet/<robot_id>/odom``."""
    return ODOM_TEMPLATE.format(robot_id=check_robot_id(robot_id))


def battery_topic(robot_id: str) -> str:
    """``/fleet/<robot_id>/battery``."""
    return BATTERY_TEMPLATE.format(robot_id=check_robot_id(robot_id))


def ns_odom_topic(robot_id: str) -> str:
    """``/<robot_id>/odom`` (the per-robot namespace layout)."""
    return NS_ODOM_TEMPLATE.format(robot_id=check_robot_id(robot_id))


def ns_battery_topic(robot_id: str) -> str:
    """``/<robot_id>/battery_state`` (the per-robot namespace layout)."""
    return NS_BATTERY_TEMPLATE.format(robot_id=check_robot_id(robot_id))


#: The world frame of the fleet (REP 105 ``map``): /fleet/poses and every task coordinate.
MAP_FRAME = "map"


def odom_frame(robot_id: str) -> str:
    """``<robot_id>/odom``: the robot's REP 105 odometry frame, the ``header.frame_id`` of its
    odometry. The simulator is ground truth (no drift), so it coincides with ``map``: the
    transform map -> <robot_id>/odom is the identity."""
    return f"{check_robot_id(robot_id)}/odom"


def base_frame(robot_id: str) -> str:
    """``<robot_id>/base_link``: the robot's body frame, ``child_frame_id`` of its odometry
    (the twist is in it) and ``header.frame_id`` of its battery state."""
    return f"{check_robot_id(robot_id)}/base_link"


def robot_namespace(robot_id: str, namespace: Optional[str] = None) -> str:
    """A robot's Nav2 namespace: ``namespace`` if given (absolute, no trailing '/'; '' or '/'
    = the root namespace, topics ``/goal_pose`` ...), else ``/<robot_id>``."""
    if namespace is None:
        return "/" + check_robot_id(robot_id)
    ns = str(namespace).rstrip("/")
    if ns and not re.fullmatch(r"(/[A-Za-z][A-Za-z0-9_]*)+", ns):
        raise ValueError(f"namespace {namespace!r} of robot {robot_id!r} is not an absolute ROS "
                         "namespace (/a/b, tokens: a letter, then letters, digits, underscores)")
    return ns


def goal_pose_topic(ns: str) -> str:
    """``<ns>/goal_pose`` (``ns`` from :func:`robot_namespace`)."""
    return NAV2_GOAL.format(ns=ns)


def nav2_odom_topic(ns: str) -> str:
    """``<ns>/odom``."""
    return NAV2_ODOM.format(ns=ns)


def amcl_pose_topic(ns: str) -> str:
    """``<ns>/amcl_pose``."""
    return NAV2_AMCL_POSE.format(ns=ns)


def battery_state_topic(ns: str) -> str:
    """``<ns>/battery_state``."""
    return NAV2_BATTERY.format(ns=ns)


def robot_topics(robot_id: str, *, namespaced: bool = False) -> Dict[str, TopicSpec]:
    """The concrete per-robot topics of ``robot_id``: name -> TopicSpec (with the concrete name);
    with ``namespaced`` also ``/<robot_id>/odom`` and ``/<robot_id>/battery_state`` (the same
    names as Nav2's ``nav2_odom_topic`` / ``battery_state_topic`` of ``robot_namespace``)."""
    check_robot_id(robot_id)
    specs = [spec for spec in TOPICS.values() if spec.per_robot]
    if namespaced:
        specs += list(ROBOT_NS_TOPICS.values())
    return {spec.name.format(robot_id=robot_id): spec._replace(name=spec.name.format(robot_id=robot_id))
            for spec in specs}


def expand(robot_ids: Iterable[str], *, namespaced: bool = False) -> Dict[str, TopicSpec]:
    """All concrete topics for a fleet: the fixed ones, then each robot's, in order (with
    ``namespaced``, each robot's namespace topics too)."""
    out = {name: spec for name, spec in TOPICS.items() if not spec.per_robot}
    for robot_id in robot_ids:
        out.update(robot_topics(robot_id, namespaced=namespaced))
    return out


_PER_ROBOT = re.compile(r"/fleet/(?P<robot_id>[^/]+)/(?P<leaf>odom|battery)\Z")
_NS_ROBOT = re.compile(r"/(?P<robot_id>[^/]+)/(?P<leaf>odom|battery_state)\Z")


def spec_for(name: str) -> TopicSpec:
    """The TopicSpec of a concrete topic name (``/fleet/r3/odom`` resolves to the
    odom template, with the concrete name). ``KeyError`` for unknown names."""
    spec = TOPICS.get(name)
    if spec is not None and not spec.per_robot:
        return spec
    match = _PER_ROBOT.match(name)
    if match and _ROBOT_TOKEN.match(match["robot_id"]):
        template = ODOM_TEMPLATE if match["leaf"] == "odom" else BATTERY_TEMPLATE
        return TOPICS[template]._replace(name=name)
    match = _NS_ROBOT.match(name)
    if match and _ROBOT_TOKEN.match(match["robot_id"]) and match["robot_id"] != "fleet":
        template = NS_ODOM_TEMPLATE if match["leaf"] == "odom" else NS_BATTERY_TEMPLATE
        return ROBOT_NS_TOPICS[template]._replace(name=name)
    raise KeyError(f"{name!r} is not an mrta_ros topic")


def _self_check() -> None:
    kinds = {s.kind for s in TOPICS.values() if s.kind is not None}  # selection: two topics, one kind
    if kinds != set(KINDS):
        raise RuntimeError(f"topic kinds {sorted(kinds)} do not match record kinds {sorted(KINDS)}")
    for spec in list(TOPICS.values()) + list(NAV2_TOPICS.values()):
        unknown = set(spec.publishers + spec.subscribers) - set(NODES) - {"external"}
        if unknown:
            raise RuntimeError(f"{spec.name}: unknown node names {sorted(unknown)}")


_self_check()
