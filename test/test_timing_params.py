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
``-p name:=value`` and never spun (their own timers do not fire), their callbacks driven by
hand on a fake clock put in place of the node module's ``time``, so that no assertion depends
on how fast the machine is: the task buffer's ``retry_s`` (requests repeated); fleet_sim's
``state_period_s`` (real-time states counted over 2 s of ticks), ``publish_period_s`` (the
sim stamps at which poses / odometry / battery go out in lockstep), ``max_chunk_wall_s``
(physics chunks per tick at rtf 0), ``nav2_odom_period_s`` and ``nav2_battery_period_s``
(the ticks at which each robot's odom / battery_state is published); the fleet adapter's
``state_period_s``; the recorder's ``drain_timeout_s`` (spins of its end-of-run wait) and
``max_bytes`` (the message at which the limit check stops it). Only as timer periods, since
nothing else depends on them: ``metrics_period_s``, the markers' ``rate_hz`` and the
recorder's ``discovery_period_s`` (its lookup is tested in test_recorder.py).

Not covered here: max_duration_s (in test_recorder.py). The recorder's live sets of
max_bytes / drain_timeout_s and fleet_sim's live periods are not exercised.
"""
import contextlib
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
@pytest.mark.parametrize("lockstep", [True, False])
def test_the_kick_timer_polls_at_kick_s_only_while_the_kick_may_have_work(ros_domain, tmp_path, lockstep):
    """The task buffer's kick timer polls every KICK_S while its kick may have work within that
    time: a reply still waiting for its subscribers (the sync request before fleet_sim matched),
    task events held back, and always in real time (the env is polled). Otherwise, in lockstep,
    its period is retry_s (the kick then only repeats an unanswered reply), restarted at each
    reply, so the repeat is due retry_s after the reply. Never spun: the periods and the time to
    the next call are read off the timer."""
    import time

    import rclpy
    from std_msgs.msg import String

    from mrta_msgs_py import topics
    from mrta_ros.core.scenario import generate_scenario
    from mrta_ros.nodes.task_buffer import KICK_S, TaskBufferNode

    path = tmp_path / "s3.json"
    generate_scenario(dist="gaussian", n_tasks=3, n_robots=2, seed=1).save(str(path))
    retry_s = 1.5
    ctx = _node_context(ros_domain, scenario=str(path), lockstep=lockstep, retry_s=retry_s)
    buf = sim = None
    fast, slow = int(KICK_S * 1e9), int(retry_s * 1e9)
    try:
        buf = TaskBufferNode(context=ctx)
        pub = buf.pubs["step_done"]
        assert pub.holding  # the sync request waits for fleet_sim
        assert buf.kick_timer.timer_period_ns == fast
        sim = rclpy.create_node("fleet_sim", context=ctx)  # the name the request waits for
        sim.create_subscription(String, topics.STEP_DONE, lambda m: None, topics.TOPICS[topics.STEP_DONE].qos)
        wait_for(lambda: pub.matched, 120, "the task buffer never matched fleet_sim's subscription")
        pub._flush()  # what its own timer does once matched: the request goes out
        assert not pub.holding
        buf._arm_kick(replied=False)
        assert buf.kick_timer.timer_period_ns == (slow if lockstep else fast)
        buf.hold.held.append(("task_event", {}))  # an event held while an epoch is open
        buf._arm_kick(replied=False)
        assert buf.kick_timer.timer_period_ns == fast
        buf.hold.release()
        buf._arm_kick(replied=False)
        assert buf.kick_timer.timer_period_ns == (slow if lockstep else fast)
        if lockstep:
            time.sleep(0.5)
            buf._arm_kick(replied=True)  # a reply: the repeat is due retry_s from now
            assert buf.kick_timer.time_until_next_call() > (retry_s - 0.25) * 1e9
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


# --------------------------------------------------------------------------
# the fleet nodes and the recorder: built for real (rclpy, own domain), never spun; their
# callbacks driven by hand on a fake clock put in place of the node module's ``time``
# --------------------------------------------------------------------------

class _FakeTime:
    """Stands in for the ``time`` module of one node module: perf_counter / monotonic return
    ``t`` and then move it on by ``step`` [s] (0: the clock moves only when the test sets it)."""

    def __init__(self, t: float = 100.0, step: float = 0.0):
        self.t, self.step = t, step

    def perf_counter(self) -> float:
        t = self.t
        self.t += self.step
        return t

    monotonic = perf_counter


def _scenario_file(tmp_path, robots=((1.0, 1.0), (4.0, 1.0))):
    import json

    path = tmp_path / "world.json"
    path.write_text(json.dumps(scenario_doc(robots=list(robots), tasks=[], docks=[(0.0, 6.0)], floor=(20, 20))))
    return path


def _init(domain, **params):
    import rclpy

    rclpy.init(args=["--ros-args"] + [a for k, v in params.items() for a in ("-p", f"{k}:={v}")],
               domain_id=domain)


def _record_calls(obj, name: str, log: list, what=lambda *a: a) -> None:
    """Wrap ``obj.name`` so that each call appends ``what(*args)`` to ``log`` (and still runs)."""
    fn = getattr(obj, name)

    def wrapped(*args, **kwargs):
        log.append(what(*args))
        return fn(*args, **kwargs)

    setattr(obj, name, wrapped)


@contextlib.contextmanager
def _built(make_node):
    """The node ``make_node()`` builds (never spun), destroyed with rclpy shut down afterwards,
    whether the test passed or not."""
    import rclpy

    node = None
    try:
        node = make_node()
        yield node
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


def _states_over_two_seconds(make_node, start: str, fake) -> list:
    """Build the node, call its ``start`` method, then ``on_tick`` every 1/64 s of the fake
    wall clock for 2 s; returns the stamps of the fleet states it published."""
    with _built(make_node) as node:
        sent = []
        _record_calls(node.state_pub, "publish", sent, lambda rec: rec["stamp"])
        getattr(node, start)()
        for k in range(1, 129):
            fake.t = 100.0 + k / 64
            node.on_tick()
        return sent


@pytest.mark.ros
@pytest.mark.parametrize("period_s, n_states", [(0.125, 16), (0.5, 4)])
def test_fleet_sim_state_period_s_is_the_real_time_state_period(ros_domain, tmp_path, monkeypatch,
                                                                period_s, n_states):
    """Real time (rtf 1), idle robots (no events): on_tick every 1/64 s [wall] for 2 s sends a
    fleet_state at the first tick and then every state_period_s: 1 + 127 // (64 period) states."""

    import sim_node.node as sim_mod

    fake = _FakeTime()
    monkeypatch.setattr(sim_mod, "time", fake)
    _init(ros_domain, scenario=_scenario_file(tmp_path), lockstep="false", rtf=1.0, state_period_s=period_s)
    sent = _states_over_two_seconds(sim_mod.FleetSimNode, "_start_clock", fake)
    assert len(sent) == n_states == 1 + 127 // round(64 * period_s), sent


@pytest.mark.ros
@pytest.mark.parametrize("period_s, pose_stamps",
                         [(0.25, [k / 4 for k in range(17)]), (1.0, [0.0, 1.0, 2.0, 3.0, 4.0])])
def test_fleet_sim_publish_period_s_is_the_pose_period_in_sim_time(ros_domain, tmp_path, period_s, pose_stamps):
    """Lockstep: a state request at t=0, then 16 steps of 0.25 s [sim]; every answer is a
    fleet_state, but poses / odometry / battery go out only when publish_period_s [s sim]
    has passed since the last ones."""
    import sim_node.node as sim_mod

    _init(ros_domain, scenario=_scenario_file(tmp_path), lockstep="true", publish_period_s=period_s)
    with _built(sim_mod.FleetSimNode) as node:
        states, poses = [], []
        _record_calls(node.state_pub, "publish", states, lambda rec: rec["stamp"])
        _record_calls(node, "_publish_poses", poses, lambda stamp: stamp)
        node.on_step({"stamp": 0.0, "node": "task_buffer", "epoch": 1}, "")
        for k in range(1, 17):
            node.on_step({"stamp": (k - 1) / 4, "node": "task_buffer", "epoch": k + 1, "until": k / 4}, "")
        assert states == [k / 4 for k in range(17)]
        assert poses == pose_stamps


@pytest.mark.ros
@pytest.mark.parametrize("chunk_s, n_chunks", [(1 / 16, 31), (1 / 4, 127)])
def test_fleet_sim_max_chunk_wall_s_bounds_the_physics_per_tick_at_rtf_0(ros_domain, tmp_path, monkeypatch,
                                                                         chunk_s, n_chunks):
    """rtf 0 (as fast as possible): one on_tick runs 20-step chunks of physics while the wall
    clock is before tick start + max_chunk_wall_s. The fake clock moves 1/512 s at every
    reading, so the tick runs 512 chunk_s - 1 chunks: sim time 20 dt x that."""

    import sim_node.node as sim_mod

    fake = _FakeTime(step=1 / 512)
    monkeypatch.setattr(sim_mod, "time", fake)
    _init(ros_domain, scenario=_scenario_file(tmp_path), lockstep="false", rtf=0.0, max_chunk_wall_s=chunk_s)
    with _built(sim_mod.FleetSimNode) as node:
        chunks = []
        _record_calls(node.session, "run_for", chunks, lambda sim_s: sim_s)
        node._start_clock()
        node.on_tick()
        dt = node.session.fleet.dt
        assert len(chunks) == n_chunks and set(chunks) == {20 * dt}
        assert node.session.fleet.now == pytest.approx(n_chunks * 20 * dt, rel=1e-9)


@pytest.mark.ros
@pytest.mark.parametrize("odom_s, battery_s, n_odom, n_battery", [(0.475, 1.975, 8, 2), (1.975, 0.475, 2, 8)])
def test_fleet_sim_nav2_odom_and_battery_periods(ros_domain, tmp_path, monkeypatch, odom_s, battery_s,
                                                 n_odom, n_battery):
    """Interface nav2, rtf 1: 80 ticks of one 0.05 s physics step each (4 s [sim]); each robot's
    odom goes out at the first tick and then every nav2_odom_period_s [s sim], its
    battery_state every nav2_battery_period_s. The periods lie between step multiples
    (9.5 and 39.5 steps), so float sums cannot move a boundary: every 10th / 40th tick."""

    import sim_node.nav2_iface as nav2_mod
    import sim_node.node as sim_mod

    fake = _FakeTime()
    monkeypatch.setattr(nav2_mod, "time", fake)
    _init(ros_domain, scenario=_scenario_file(tmp_path), interface="nav2", rtf=1.0,
          nav2_odom_period_s=odom_s, nav2_battery_period_s=battery_s)
    with _built(sim_mod.FleetSimNode) as node:
        wire = node.nav2
        dt = wire.sim.dyn.params.dt_s
        assert dt == 0.05
        odom, battery = [], []
        for j in range(2):
            _record_calls(wire.odom_pubs[j], "publish", odom, lambda msg, j=j: (j, round(wire.sim.now / dt)))
            _record_calls(wire.battery_pubs[j], "publish", battery, lambda msg, j=j: (j, round(wire.sim.now / dt)))
        for k in range(1, 81):
            fake.t = 100.0 + k * dt
            wire.on_tick()
        assert round(wire.sim.now / dt) == 80
        every = {0.475: 10, 1.975: 40}
        assert odom == [(j, s) for s in range(1, 81, every[odom_s]) for j in range(2)]
        assert battery == [(j, s) for s in range(1, 81, every[battery_s]) for j in range(2)]
        assert (len(odom), len(battery)) == (2 * n_odom, 2 * n_battery)


@pytest.mark.ros
@pytest.mark.parametrize("period_s, n_states", [(0.125, 16), (0.5, 4)])
def test_fleet_adapter_state_period_s_is_its_state_period(ros_domain, tmp_path, monkeypatch, period_s, n_states):
    """The Nav2 fleet adapter, started (as by the task buffer's first request): on_tick every
    1/64 s [wall] for 2 s sends a fleet_state at the first tick, then every state_period_s."""

    import nav2_adapter.node as adapter_mod

    fake = _FakeTime()
    monkeypatch.setattr(adapter_mod, "time", fake)
    _init(ros_domain, scenario=_scenario_file(tmp_path), state_period_s=period_s)
    sent = _states_over_two_seconds(adapter_mod.FleetAdapterNode, "_start", fake)
    assert len(sent) == n_states == 1 + 127 // round(64 * period_s), sent


@pytest.mark.ros
@pytest.mark.parametrize("period_s", [0.05, 2.0])
def test_recorder_discovery_period_s_is_its_lookup_timer_period(ros_domain, tmp_path, period_s):
    """Only a timer period: an extra topic of unknown type is looked up every
    discovery_period_s (the lookup itself is tested in test_recorder.py); the limit check runs
    every min(discovery_period_s, 0.5 s)."""

    from mrta_ros.nodes.recorder import Recorder

    _init(ros_domain, output_dir=tmp_path / "bag", topics="['/not_in_the_table']", discovery_period_s=period_s,
          max_bytes=10 ** 9)
    with _built(Recorder) as node:
        assert node._pending == ["/not_in_the_table"]
        assert node._discovery_timer.timer_period_ns == round(period_s * 1e9)
        assert node._limit_timer.timer_period_ns == round(min(period_s, 0.5) * 1e9)


@pytest.mark.ros
@pytest.mark.parametrize("drain_s, n_spins", [(0.5, 3), (2.0, 15)])
def test_recorder_drain_timeout_s_is_how_long_it_waits_for_events(ros_domain, tmp_path, monkeypatch,
                                                                  drain_s, n_spins):
    """After the run's end with task events still missing (the final summary counts 3, none
    arrived), the recorder's loop spins until drain_timeout_s has passed. The fake monotonic
    clock moves 1/8 s at every reading, so it spins 8 drain_timeout_s - 1 times and gives up."""
    import threading

    from rclpy.executors import SingleThreadedExecutor

    import mrta_ros.nodes.recorder as rec_mod

    _init(ros_domain, output_dir=tmp_path / "bag", drain_timeout_s=drain_s)
    spins = []

    class CountingExecutor(SingleThreadedExecutor):
        def spin_once(self, timeout_sec=None):
            spins.append(timeout_sec)
            return super().spin_once(timeout_sec=timeout_sec)

    with _built(rec_mod.Recorder) as node:
        monkeypatch.setattr(rec_mod, "time", _FakeTime(step=1 / 8))
        monkeypatch.setattr(rec_mod, "SingleThreadedExecutor", CountingExecutor)
        node.done = True  # a limit was reached: the main loop ends at once
        node.events_expected = 3
        rec_mod._record(node, threading.Event())
        assert not node.complete
        assert spins == [0.05] * n_spins


@pytest.mark.ros
@pytest.mark.parametrize("max_bytes", [0, 3000, 6000])
def test_recorder_max_bytes_stops_at_that_size(ros_domain, tmp_path, max_bytes):
    """/clock messages written one by one (512-byte chunks, so the file grows as they come):
    the limit check stops the recording at the first message that brings the .mcap to
    max_bytes; 0 = no limit."""
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock

    from mrta_msgs_py import topics
    from mrta_ros.nodes.recorder import Recorder

    _init(ros_domain, output_dir=tmp_path / "bag", chunk_size_bytes=512, max_bytes=max_bytes)
    with _built(Recorder) as node:
        data = serialize_message(Clock())
        sizes, stopped_at = [], None
        for n in range(1, 201):
            node._on_message(topics.CLOCK, data, {})
            sizes.append(node.bag.bytes_written)
            node._check_limits()
            if node.done:
                stopped_at = n
                break
        assert sizes[-1] > 6000 or stopped_at is not None  # the file really grew past the limits
        if max_bytes == 0:
            assert stopped_at is None
        else:
            first = next(i for i, b in enumerate(sizes, 1) if b >= max_bytes)
            assert stopped_at == first and sizes[first - 2] < max_bytes
