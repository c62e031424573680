"""Each documented timing parameter (docs/parameters.md, mrta_ros.runtime.params) changes what
the code does: the same input run under two values of the parameter gives the answer that
value implies, exactly, and the two answers differ.

Pure sessions first (no rclpy): the task buffer's lockstep step while waiting
(``idle_advance_s``), the hold-back of task events during an open epoch (``HoldBack.max_s``),
the Nav2 stand-in's dock tolerance (``dock_tol_m``), the fleet adapter's off-floor margin and
tick (``off_floor_m``, ``tick_s``), the markers' red threshold (``wait_red_s``). The fleet
adapter's other tolerances and timeouts (stale_s, stuck_s, degraded_s, pos_tol_m,
speed_tol_mps, goal_resend_s, error_every_s, full_soc) are in test_nav2_adapter.py, which runs
with non-default values and derives its expected times from them.

Then the nodes, in this process over real DDS (marker ``ros``, own domain), built with
``-p name:=value``: the task buffer's ``retry_s`` with its kick callback driven by hand on a
fake wall clock (the node is never spun, so its own timers do not fire and no assertion
depends on how fast the machine is); ``metrics_period_s`` and the markers' ``rate_hz`` as
the periods of the timers they set.

Not covered here: fleet_sim's state_period_s, publish_period_s, max_chunk_wall_s,
nav2_odom_period_s, nav2_battery_period_s; the fleet adapter's state_period_s; the
recorder's discovery_period_s, drain_timeout_s and max_bytes (max_duration_s is in
test_recorder.py).
"""
import copy

import numpy as np
import pytest
from conftest import scenario_doc, wait_for

from mrta_msgs_py.records import decode, encode
from mrta_ros.core.config import ModelConfig
from mrta_ros.core.env import DispatchEnv
from mrta_ros.core.registry import make_policy
from mrta_ros.core.scenario import scenario_from_dict
from mrta_ros.protocol.buffer_session import BufferSession
from mrta_ros.protocol.codec import observation_from_lookahead
from mrta_ros.protocol.delta import LookaheadDecoder
from mrta_ros.protocol.holdback import HoldBack
from mrta_ros.protocol.remote_fleet import RemoteFleet
from sim_node.fleet import SimFleet
from sim_node.session import SimSession


def _wire(kind, rec):
    return decode(kind, encode(kind, rec))


def _lockstep_requests(idle_advance_s: float) -> list:
    """The step requests of a lockstep loop (BufferSession <-> SimSession, bfo, every record
    through the codec) that keeps serving requests (expect_requests): two tasks, two robots."""
    sc = scenario_from_dict(scenario_doc(robots=[(0, 0), (20, 0)], docks=[(30, 0)], floor=(40, 20),
                                         tasks=[(0.0, (10, 0), (10, 10)), (1.0, (20, 5), (30, 15))]))
    cfg = ModelConfig()
    sim_sc = copy.deepcopy(sc)
    sim = SimSession(SimFleet(sim_sc, cfg), sim_sc.robot_ids, sim_sc.task_ids, lockstep=True)
    buf = BufferSession(DispatchEnv(copy.deepcopy(sc), cfg, fleet=RemoteFleet), lockstep=True,
                        expect_requests=True, idle_advance_s=idle_advance_s)
    pol = make_policy("bfo")
    decoder = LookaheadDecoder()  # keyframes and deltas, as the planner and executor decode them
    queue, requests = [("fleet_state", sim.state())], []
    while queue:
        kind, rec = queue.pop(0)
        rec = _wire(kind, rec)
        if kind == "fleet_state":
            out = buf.on_fleet_state(rec)
        elif kind == "step_done":
            requests.append(rec)
            out = [("fleet_state", sim.on_step(rec))]
        elif kind == "assignment":
            out = [("fleet_state", sim.on_assignment(rec))]
        elif kind == "lookahead":
            table = decoder.apply(rec)
            assert table is not None, decoder.reason
            obs = observation_from_lookahead(rec, cfg, table)
            slot = pol.choose_task(obs)
            out = buf.on_selection(_wire("selection", {
                "epoch": rec["epoch"], "slot": slot, "task_id": rec["tasks"][int(obs.la_tasks[slot])]["id"],
                "robot_id": table.ids[pol.choose_robot(obs, slot)], "policy": "bfo"}))
        else:
            assert kind != "error", rec
            out = []
        queue.extend(out)
    assert np.isfinite(buf.fleet.delivery_time).all()  # both delivered: the loop ran to its end
    return requests


def test_idle_advance_s_is_the_lockstep_step_while_waiting_for_work():
    """While the robots work and no decision is due, each lockstep request asks the simulator
    to run exactly idle_advance_s further; a smaller step takes more requests."""
    steps = {}
    for idle in (0.5, 4.0):
        reqs = _lockstep_requests(idle)
        # the first runs to t1's arrival; after that the robots work and each step is idle_advance_s
        assert (reqs[0]["stamp"], reqs[0]["until"]) == (0.0, 1.0)
        assert len(reqs) > 2 and all(r["until"] == r["stamp"] + idle for r in reqs[1:]), idle
        steps[idle] = len(reqs)
    assert steps[0.5] > steps[4.0]


@pytest.mark.parametrize("max_s", [0.05, 2.0])
def test_holdback_max_s_is_how_long_events_may_wait(max_s):
    """Task events held during an open epoch are due once they have waited more than max_s
    (strictly), counted from the first one held."""
    h = HoldBack(max_s=max_s)
    assert h.route([("task_event", {"n": 0})], deciding=True, now=100.0) == []
    assert h.route([("task_event", {"n": 1})], deciding=True, now=100.0 + max_s / 2) == []
    assert not h.due(100.0 + max_s)
    assert h.due(100.0 + max_s * 1.001)


def test_holdback_default_of_the_task_buffer_is_50_ms():
    from mrta_ros.nodes.task_buffer import HOLD_MAX_S

    h = HoldBack(HOLD_MAX_S)
    h.route([("task_event", {})], deciding=True, now=0.0)
    assert HOLD_MAX_S == 0.05 and not h.due(0.05) and h.due(0.0501)


@pytest.mark.parametrize("tol, charging", [(0.3, False), (0.6, True)])
def test_dock_tol_m_is_the_charging_distance_of_the_nav2_stand_in(tol, charging):
    """A robot at rest 0.45 m from a dock charges when dock_tol_m = 0.6, not at 0.3."""
    from sim_node.nav2_iface import Nav2StandIn

    sc = scenario_from_dict(scenario_doc(robots=[(5.45, 5.0, 0.5)], tasks=[], docks=[(5.0, 5.0)], floor=(20, 20)))
    sim = Nav2StandIn(sc, ModelConfig(), dock_tol_m=tol)
    sim.run_for(1.0)
    assert bool(sim.charging[0]) is charging
    assert bool(sim.soc[0] > 0.5) is charging


@pytest.mark.parametrize("margin", [1.0, 3.0])
def test_off_floor_m_is_the_margin_a_pose_may_lie_off_the_floor(margin):
    """A pose 2 m beyond the floor's edge is refused (off_floor error) with a 1 m margin and
    accepted with 3 m."""
    from nav2_adapter.session import AdapterParams, Nav2Fleet, Nav2Session

    sc = scenario_from_dict(scenario_doc(robots=[(1.0, 1.0)], tasks=[], docks=[(0.0, 6.0)], floor=(20, 20)))
    params = AdapterParams(off_floor_m=margin)
    s = Nav2Session(Nav2Fleet(sc, ModelConfig(), [], params), sc.robot_ids, params=params)
    s.start(0.0)
    out = s.on_pose("r0", 22.0, 1.0, 0.0, 0.0, 0.5, 0.5)
    errors = [rec["reason"] for kind, rec in out if kind == "error"]
    if margin < 2.0:
        assert len(errors) == 1 and "odom pose (22.0, 1.0) is off the floor" in errors[0], errors
        assert "by more than 1.0 m" in errors[0]
    else:
        assert errors == [] and s.health["r0"].last_rx == 0.5


@pytest.mark.parametrize("tick_s", [0.05, 0.2])
def test_tick_s_is_the_adapter_fleets_time_step(tick_s):
    from nav2_adapter.session import AdapterParams, Nav2Fleet

    sc = scenario_from_dict(scenario_doc(robots=[(1.0, 1.0)], tasks=[], docks=[(0.0, 6.0)], floor=(20, 20)))
    assert Nav2Fleet(sc, ModelConfig(), [], AdapterParams(tick_s=tick_s)).dt == tick_s


@pytest.mark.parametrize("wait_red_s, colour", [(60.0, (0.5, 0.5)), (120.0, (0.25, 0.75)), (20.0, (1.0, 0.0))])
def test_wait_red_s_is_the_markers_red_threshold(wait_red_s, colour):
    """A task waiting 30 s is drawn with r = min(1, 30 / wait_red_s), g = 1 - r."""
    from visualization_msgs.msg import Marker

    from mrta_msgs_py.markers import Scene, scene_markers

    scene = Scene()
    scene.add_tasks([{"id": "t0", "origin": [1, 1], "destination": [5, 5], "arrival": 10.0}])
    scene.on_task_event({"task_id": "t0", "event": "accepted", "stamp": 10.0})
    scene.now = 40.0  # what the latest fleet state would say
    arr = scene_markers(scene, 40.0, wait_red_s=wait_red_s)
    waiting = [m for m in arr.markers if m.ns == "waiting" and m.action == Marker.ADD]
    c = waiting[0].colors[0]
    assert (c.r, c.g) == colour


# --------------------------------------------------------------------------
# the nodes: in this process over real DDS, on the test's own domain
# --------------------------------------------------------------------------

def _node_context(domain, **params):
    import rclpy
    from rclpy.context import Context

    args = ["--ros-args"] + [a for k, v in params.items() for a in ("-p", f"{k}:={v}")]
    ctx = Context()
    rclpy.init(context=ctx, args=args, domain_id=domain)
    return ctx


@pytest.mark.ros
@pytest.mark.parametrize("retry_s", [0.5, 3.0])
def test_retry_s_is_when_an_unanswered_request_is_repeated(ros_domain, retry_s):
    """A task buffer without a scenario asks for a fleet state at once and repeats the
    unanswered request once more than retry_s [s wall] has passed since the last one. Driven
    with a fake wall clock (the node is never spun, so its own timers do not fire); the
    request really goes out on /mrta/step_done to a subscriber named fleet_sim."""
    import rclpy
    from std_msgs.msg import String

    from mrta_msgs_py import topics
    from mrta_ros.nodes.task_buffer import TaskBufferNode

    ctx = _node_context(ros_domain, retry_s=retry_s)
    buf = sim = None
    try:
        buf = TaskBufferNode(context=ctx)
        assert buf.retry_s == retry_s
        sim = rclpy.create_node("fleet_sim", context=ctx)  # the name the request waits for
        sim.create_subscription(String, topics.STEP_DONE, lambda m: None, topics.TOPICS[topics.STEP_DONE].qos)
        pub = buf.pubs["step_done"]
        wait_for(lambda: pub.matched, 120, "the task buffer never matched fleet_sim's subscription")
        sent, clock = [], [100.0]
        publish = pub.publish
        pub.publish = lambda rec: (sent.append((clock[0], rec)), publish(rec))
        buf._wall = lambda: clock[0]
        for t in (100.0, 100.0 + retry_s * 0.99, 100.0 + retry_s, 100.0 + retry_s * 1.01,
                  100.0 + retry_s * 2.0, 100.0 + retry_s * 2.03):
            clock[0] = t
            buf.on_kick()
        assert [t for t, _ in sent] == [100.0, 100.0 + retry_s * 1.01, 100.0 + retry_s * 2.03]
        assert all(rec == {"stamp": 0.0, "node": "task_buffer", "epoch": 0} for _, rec in sent)
    finally:
        for node in (sim, buf):
            if node is not None:
                node.destroy_node()
        rclpy.try_shutdown(context=ctx)


@pytest.mark.ros
@pytest.mark.parametrize("period_s", [0.1, 2.5])
def test_metrics_period_s_and_rate_hz_set_their_timers(ros_domain, period_s, tmp_path):
    """metrics_period_s is the task buffer's /mrta/metrics timer period; the markers node
    draws every 1 / rate_hz. (What those timers do is tested elsewhere: test_ros_native for
    the metrics, test_markers for the drawing.)"""
    import rclpy

    from mrta_ros.nodes.markers import MarkersNode
    from mrta_ros.nodes.task_buffer import TaskBufferNode

    rclpy.init(args=["--ros-args", "-p", f"metrics_period_s:={period_s}", "-p", f"rate_hz:={1.0 / period_s}"],
               domain_id=ros_domain)
    nodes = []
    try:
        nodes.append(TaskBufferNode())
        nodes.append(MarkersNode())
        assert nodes[0].metrics_timer.timer_period_ns == round(period_s * 1e9)
        assert nodes[1].timer.timer_period_ns == round(period_s * 1e9)
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
