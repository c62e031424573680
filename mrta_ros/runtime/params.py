"""Every node's ROS parameters, their defaults and descriptors, in one place (the one way they
are declared).

Each parameter is declared with a ``ParameterDescriptor`` (:data:`NODE_SPECS`): its description
(units in brackets), a range (``FloatingPointRange`` / ``IntegerRange``: rclpy refuses a value
outside it, at start-up and on a set) or choices (``additional_constraints``, checked here),
and ``read_only`` for those fixed at start-up. A set-parameters callback refuses a choice not
offered, with the reason; those marked ``live`` take effect while the node runs (the node's
``apply`` hook, :func:`watch_parameters`). ``ros2 param describe`` shows all of it, and
docs/parameters.md is :func:`parameters_markdown` (a test holds them equal).

``config/<node>.yaml`` (installed to share/mrta_ros/config, passed by the dispatcher with
``--params-file``) lists the ones an operator tunes, with comments; ``test_params.py`` checks
that every value there equals the default here, so a node started without the file behaves as
one started with it. A default of ``STRING_ARRAY`` declares a string array without a default
(read as [] when not given).
"""
from __future__ import annotations

from typing import NamedTuple, Optional

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import ParameterUninitializedException
from rclpy.parameter import Parameter

__all__ = ["NODE_PARAMETERS", "NODE_SPECS", "Spec", "STRING_ARRAY", "declare_parameters", "descriptor",
           "watch_parameters", "parameters_markdown", "POLICY_CHOICES", "FALLBACK_CHOICES"]

STRING_ARRAY = Parameter.Type.STRING_ARRAY

#: The policies a planner / executor node can run (``core.registry.make_policy`` names that need no
#: environment: not the offline rollout planners), and its fallbacks (the exact baselines).
POLICY_CHOICES = ("fifo", "bfo", "matching", "mrtagent", "mrtagent-paper", "mrtagent-ppo", "pairscore", "plan")
FALLBACK_CHOICES = ("fifo", "bfo", "matching")

_POLICY_NODE = {
    "policy": "mrtagent",  # mrtagent | fifo | bfo | matching | ... (core.registry.POLICY_NAMES)
    "checkpoint": "",  # "" = the shipped checkpoint of a learned policy
    "fallback_policy": "bfo",  # used (and logged) if the policy cannot be loaded
    "model_config": "",
    "executor": "single_threaded",
    "wait_for_recorder": False,
}

#: node name -> {parameter: default}
NODE_PARAMETERS = {
    "planner": dict(_POLICY_NODE),
    "executor": dict(_POLICY_NODE),
    "task_buffer": {
        "scenario": "", "model_config": "", "lockstep": True, "expect_requests": False,
        "idle_advance_s": 1.0, "retry_s": 2.0, "metrics_period_s": 0.25, "inject": "", "store": "",
        "wait_for_recorder": False, "executor": "single_threaded", "lookahead_buffer": False,
        "lookahead_behind_max": 0,
        "fleet_node": "fleet_sim",
        "keyframe_every": 256,
    },
    "fleet_sim": {
        "scenario": "", "model_config": "", "lockstep": True, "rtf": 1.0, "state_period_s": 0.1,
        "publish_period_s": 0.1, "max_chunk_wall_s": 0.02, "frame_id": "map", "robot_namespaces": False,
        "executor": "single_threaded",
        # interface nav2: the robots speak Nav2's per-robot topics (sim_node/nav2_iface.py)
        "interface": "direct", "nav2_odom_period_s": 0.5, "nav2_battery_period_s": 1.0, "nav2_faults": "",
        "dock_tol_m": 0.3, "wait_for_recorder": False,
    },
    "fleet_adapter": {  # nav2_adapter/node.py; tolerances and timeouts: nav2_adapter.session.AdapterParams
        "scenario": "", "model_config": "", "frame_id": "map", "state_period_s": 0.1,
        "pos_tol_m": 0.25, "speed_tol_mps": 0.15, "full_soc": 0.999, "stale_s": 10.0, "join_s": 60.0, "stuck_s": 120.0,
        "progress_m": 0.5, "goal_resend_s": 10.0, "off_floor_m": 1.0, "degraded_s": 30.0,
        "error_every_s": 5.0, "tick_s": 0.05, "robots": STRING_ARRAY, "executor": "single_threaded",
    },
    "markers": {
        "scenario": "", "model_config": "", "rate_hz": 2.0, "wait_red_s": 120.0, "frame_id": "map",
        "executor": "single_threaded",
    },
    "recorder": {
        "output_dir": "", "robot_ids": STRING_ARRAY, "topics": STRING_ARRAY, "compression": "zstd",
        "chunk_size_bytes": 1 << 20, "max_duration_s": 0.0, "max_bytes": 0, "discovery_period_s": 0.5,
        "drain_timeout_s": 5.0, "robot_namespaces": False,
    },
}


# --- descriptors: what `ros2 param describe` shows, and what a live set may change ---------
class Spec(NamedTuple):
    """One parameter's descriptor: ``description`` (with units), ``choices`` (a string
    parameter's allowed values), ``low``/``high`` (a number's range, inclusive), ``live``
    (False: read_only, fixed at start-up; True: a set applies while the node runs)."""

    description: str
    live: bool = False
    choices: tuple = ()
    low: Optional[float] = None
    high: Optional[float] = None


_EXECUTOR = Spec("rclpy executor: single_threaded (stock) or events (experimental EventsExecutor)",
                 choices=("single_threaded", "events"))
_MODEL = Spec("model YAML (robot limits, battery, L, Q, alpha); '' = the shipped config/model.yaml")
_POLICY_SPECS = {
    "policy": Spec("decision policy; a learned one falls back to fallback_policy (logged) if it cannot "
                   "be loaded; live: the next decision uses the new one", live=True, choices=POLICY_CHOICES),
    "checkpoint": Spec("learned policy checkpoint (.pt); '' = the shipped one; live, with the fallback rule",
                       live=True),
    "fallback_policy": Spec("policy used (and logged) when policy cannot be loaded", live=True,
                            choices=FALLBACK_CHOICES),
    "model_config": _MODEL,
    "executor": _EXECUTOR,
    "wait_for_recorder": Spec("selections wait until the recorder subscribes, so the bag has every one "
                              "(set with --record)"),
}

#: node name -> {parameter: Spec}; the same keys as NODE_PARAMETERS (a test holds them equal)
NODE_SPECS = {
    "planner": dict(_POLICY_SPECS),
    "executor": dict(_POLICY_SPECS),
    "task_buffer": {
        "scenario": Spec("scenario JSON replayed on sim time; '' = requests only (robots from the first "
                         "fleet state)"),
        "model_config": _MODEL,
        "lockstep": Spec("time moves only when the task buffer asks (exact offline equivalence)"),
        "expect_requests": Spec("keep serving task requests after the replay"),
        "idle_advance_s": Spec("[s sim] lockstep step while waiting for work to finish", live=True,
                               low=1e-3, high=1e6),
        "retry_s": Spec("[s wall] repeat an unanswered request / look-ahead after this", live=True,
                        low=0.01, high=3600.0),
        "metrics_period_s": Spec("[s wall] /mrta/metrics period (only when a figure changed)",
                                 low=0.01, high=3600.0),
        "inject": Spec("fault plan in sim seconds, e.g. fail:r3@400,recover:r3@700,cancel:t7@300"),
        "store": Spec("durable sqlite store; '' = none; a restarted task buffer resumes from it"),
        "wait_for_recorder": Spec("every record this node publishes (look-aheads, assignments, orders, task "
                                  "events, errors, summaries) waits until the recorder subscribes, so the "
                                  "bag holds the whole run and time stands until then (set with --record)"),
        "executor": _EXECUTOR,
        "lookahead_buffer": Spec("lookaheads also carry the buffer behind the LA "
                                 "(the plan policy's view; a 'buf' checkpoint's extension)"),
        "lookahead_behind_max": Spec("with lookahead_buffer: at most this many tasks behind the LA in each lookahead "
                                     "(0 = the whole buffer: plan, 'buf'; a 'next' / 'nextt' checkpoint reads only "
                                     "the next 5, which the dispatcher then sets)", low=0, high=1e9),
        "fleet_node": Spec("name of the node that drives the fleet: orders and step requests wait for it to "
                           "subscribe, and its restarts are counted (fleet_sim; fleet_adapter under --fleet nav2)"),
        "keyframe_every": Spec("a lookahead keyframe (every robot) at least every this many lookaheads; "
                               "the others are deltas (docs/topics.md)", low=1, high=1e9),
    },
    "fleet_sim": {
        "scenario": Spec("scenario JSON: robots and docks (required)"),
        "model_config": _MODEL,
        "lockstep": Spec("advance only on the task buffer's requests"),
        "rtf": Spec("real time: sim seconds per wall second; 0 = as fast as possible; live", live=True,
                    low=0.0, high=10000.0),
        "state_period_s": Spec("[s wall] real time: a fleet_state at least this often", live=True,
                               low=0.01, high=60.0),
        "publish_period_s": Spec("[s sim] /fleet/poses, odom, battery at most this often", live=True,
                                 low=0.0, high=3600.0),
        "max_chunk_wall_s": Spec("[s wall] rtf 0: physics per timer tick", live=True, low=0.001, high=1.0),
        "frame_id": Spec("frame of /fleet/poses (odometry: <robot>/odom -> <robot>/base_link)"),
        "robot_namespaces": Spec("also publish /<robot>/odom and /<robot>/battery_state (interface direct)"),
        "executor": _EXECUTOR,
        "interface": Spec("direct (the dispatch protocol) or nav2 (robots on <ns>/goal_pose, odom, battery_state)",
                          choices=("direct", "nav2")),
        "nav2_odom_period_s": Spec("[s sim] nav2: odom per robot this often", low=0.0, high=3600.0),
        "nav2_battery_period_s": Spec("[s sim] nav2: battery_state per robot this often", low=0.0, high=3600.0),
        "nav2_faults": Spec("nav2 test knobs, e.g. silent:r3@200,garbage:r4@150 (sim seconds)"),
        "dock_tol_m": Spec("[m] nav2: a robot at rest this close to a dock charges", low=0.0, high=100.0),
        "wait_for_recorder": Spec("interface direct: answer the first request only once the recorder has "
                                  "subscribed to every topic this node publishes (set with --record)"),
    },
    "fleet_adapter": {
        "scenario": Spec("scenario JSON: floor, robots and docks of the Nav2 fleet"),
        "model_config": _MODEL,
        "frame_id": Spec("frame of the goals it sends"),
        "state_period_s": Spec("[s wall] a fleet_state at least this often", low=0.01, high=60.0),
        "pos_tol_m": Spec("[m] a robot this close to its goal has arrived", low=0.0, high=100.0),
        "speed_tol_mps": Spec("[m/s] a robot slower than this is at rest", low=0.0, high=100.0),
        "full_soc": Spec("SOC at which charging counts as done", low=0.0, high=1.0),
        "stale_s": Spec("[s sim] a robot silent this long is failed", low=0.0, high=1e6),
        "join_s": Spec("[s sim] a robot never seen since the start this long is failed", low=0.0, high=1e6),
        "stuck_s": Spec("[s sim] a robot without progress this long is failed", low=0.0, high=1e6),
        "progress_m": Spec("[m] distance that counts as progress", low=0.0, high=1000.0),
        "goal_resend_s": Spec("[s sim] resend an unreached goal after this", low=0.0, high=1e6),
        "off_floor_m": Spec("[m] a pose this far off the floor is garbage", low=0.0, high=1000.0),
        "degraded_s": Spec("[s sim] how long a degraded robot is kept before it fails", low=0.0, high=1e6),
        "error_every_s": Spec("[s wall] at most one repeated error record this often", low=0.0, high=3600.0),
        "tick_s": Spec("[s wall] the adapter's timer period", low=0.001, high=10.0),
        "robots": Spec("robot ids (default: the scenario's)"),
        "executor": _EXECUTOR,
    },
    "markers": {
        "scenario": Spec("scenario JSON: floor and docks to draw"),
        "model_config": _MODEL,
        "rate_hz": Spec("[Hz] marker updates", low=0.01, high=30.0),
        "wait_red_s": Spec("[s sim] a task waiting longer than this is drawn red", low=0.0, high=1e6),
        "frame_id": Spec("frame of the markers"),
        "executor": _EXECUTOR,
    },
    "recorder": {
        "output_dir": Spec("bag directory; '' = ./rosbag2_<date-time>"),
        "robot_ids": Spec("robots whose /fleet/<id>/odom and battery are recorded"),
        "topics": Spec("extra topics to record (non-mrta ones by type from the graph)"),
        "compression": Spec("MCAP chunk compression", choices=("zstd", "lz4", "none")),
        "chunk_size_bytes": Spec("[bytes] MCAP chunk size", low=1, high=1 << 30),
        "max_duration_s": Spec("[s wall] stop after this long; 0 = no limit", live=True, low=0.0, high=1e9),
        "max_bytes": Spec("[bytes] stop once the .mcap reaches this size; 0 = no limit", live=True,
                          low=0, high=1 << 50),
        "discovery_period_s": Spec("[s wall] how often unresolved extra topics are looked up", low=0.01,
                                   high=3600.0),
        "drain_timeout_s": Spec("[s wall] after the run: wait this long at most for task events in flight",
                                live=True, low=0.0, high=3600.0),
        "robot_namespaces": Spec("also record /<robot>/odom and /<robot>/battery_state"),
    },
}


def descriptor(spec: Spec, default) -> ParameterDescriptor:
    """The ``ParameterDescriptor`` of one parameter (range by the default's type)."""
    d = ParameterDescriptor(description=spec.description, read_only=not spec.live)
    if spec.choices:
        d.additional_constraints = "one of: " + ", ".join(spec.choices)
    if spec.low is not None or spec.high is not None:
        if isinstance(default, bool) or not isinstance(default, (int, float)):
            raise TypeError(f"a range needs a number default, got {default!r}")
        if isinstance(default, int):
            d.integer_range = [IntegerRange(from_value=int(spec.low), to_value=int(spec.high), step=0)]
        else:
            d.floating_point_range = [FloatingPointRange(from_value=float(spec.low), to_value=float(spec.high),
                                                         step=0.0)]
        d.additional_constraints = f"in [{spec.low:g}, {spec.high:g}]"
    return d


def _check_choice(name: str, key: str, value) -> Optional[str]:
    spec = NODE_SPECS[name].get(key)
    if spec is not None and spec.choices and value not in spec.choices:
        return f"parameter {key!r}: {value!r} is not one of {', '.join(spec.choices)}"
    return None


def declare_parameters(node, name: str) -> dict:
    """Declare node ``name``'s parameters (those not declared yet) with their defaults from
    :data:`NODE_PARAMETERS` and descriptors from :data:`NODE_SPECS`; returns {parameter:
    value} (None for an unset string array). A value outside its range or choices is a
    ``ValueError`` naming the parameter (the node then exits 2 with that line)."""
    out = {}
    for key, default in NODE_PARAMETERS[name].items():
        if not node.has_parameter(key):
            node.declare_parameter(key, default, descriptor(NODE_SPECS[name][key], default))
        try:
            out[key] = node.get_parameter(key).value
        except ParameterUninitializedException:  # a STRING_ARRAY not given
            out[key] = None
        problem = _check_choice(name, key, out[key])
        if problem:
            raise ValueError(problem)
    return out


def watch_parameters(node, name: str, apply) -> None:
    """Refuse a set that :data:`NODE_SPECS` does not allow, with the reason (a choice not
    offered; rclpy itself refuses a read_only parameter, a value out of range and a wrong
    type); after an accepted set, call ``apply(parameter, value)`` for each live one."""

    def validate(params):
        for p in params:
            problem = _check_choice(name, p.name, p.value)
            if problem:
                return SetParametersResult(successful=False, reason=problem)
        return SetParametersResult(successful=True)

    def applied(params):
        for p in params:
            spec = NODE_SPECS[name].get(p.name)
            if spec is not None and spec.live:
                apply(p.name, p.value)

    node.add_on_set_parameters_callback(validate)
    node.add_post_set_parameters_callback(applied)


def parameters_markdown() -> str:
    """The per-node parameter tables of docs/parameters.md."""
    out = []
    for name, specs in NODE_SPECS.items():
        out += [f"### `{name}`", "", "| parameter | default | live | constraint | description |",
                "|---|---|---|---|---|"]
        for key, spec in specs.items():
            default = NODE_PARAMETERS[name][key]
            shown = "[]" if default is STRING_ARRAY else repr(default).replace("'", '"')
            constraint = ("one of " + ", ".join(spec.choices) if spec.choices else
                          f"[{spec.low:g}, {spec.high:g}]" if spec.low is not None else "")
            out.append(f"| `{key}` | `{shown}` | {'yes' if spec.live else 'read-only'} | {constraint} | "
                       f"{spec.description.replace('|', '/')} |")
        out.append("")
    return "\n".join(out)
