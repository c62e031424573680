"""RemoteFleet and the two protocol state machines, without ROS (no rclpy.init).

The distributed loop run in one process, every record through the wire codec
(encode -> JSON text -> decode), must make exactly the offline
``run_episode(..., motion="lqr_apf")`` assignments and cost.
"""
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mrta_msgs_py.records import decode, encode, encode_built, robot_rows, same_bits, validate
from mrta_ros.core.config import ModelConfig
from mrta_ros.core.env import DispatchEnv, Observation
from mrta_ros.core.evaluate import run_episode
from mrta_ros.core.registry import make_policy
from mrta_ros.core.scenario import generate_scenario, scenario_from_dict
from mrta_ros.protocol.buffer_session import BufferSession
from mrta_ros.protocol.codec import (
    fleet_state_record,
    fleet_state_record_reference,
    lookahead_record,
    observation_from_lookahead,
    scenario_from_fleet_state,
)
from mrta_ros.protocol.delta import FLEET_KEYFRAME_EVERY, FleetStateDecoder, FleetStateEncoder, LookaheadDecoder
from mrta_ros.protocol.remote_fleet import RemoteFleet
from sim_node.fleet import SimFleet
from sim_node.session import SimSession

OBS_FIELDS = ("tasks", "task_real", "task_mask", "la_entry", "robots", "robot_ok", "idle", "elig",
              "exec_start", "pickup_at", "pickup_s", "trto_m", "ttgt_s", "floor")


def wire(kind, rec):
    return decode(kind, encode(kind, rec))


def assert_same_obs(a: Observation, b: Observation):
    assert a.now == b.now and a.alpha == b.alpha
    for name in OBS_FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def fleet_sim_sends(sim, enc, rec, twin) -> str:
    """The wire text fleet_sim sends for its state ``rec`` (``sim_node.node``: the delta encoder
    with the state's own float arrays, then ``records.encode_built``), checked: the delta is
    what the encoder makes without the arrays (``twin``, the same stream, fed the same states),
    it passes the validator, and its text is ``records.encode``'s to the byte."""
    out = enc.encode(rec, arrays=sim.arrays_of(rec))
    assert same_bits(out, twin.encode(rec))
    validate("fleet_state", out)
    text = encode_built("fleet_state", out)
    assert text == encode("fleet_state", out)
    return text


def run_distributed(sc, policy_name, cfg, *, check_obs=None, fleet_keyframe_every=FLEET_KEYFRAME_EVERY):
    """The graph's loop in one process: BufferSession <-> SimSession, policy via lookahead."""
    import copy

    sim_sc = copy.deepcopy(sc)
    sim = SimSession(SimFleet(sim_sc, cfg), sim_sc.robot_ids, sim_sc.task_ids, lockstep=True)
    env = DispatchEnv(copy.deepcopy(sc), cfg, fleet=RemoteFleet)
    buf = BufferSession(env, lockstep=True)
    planner, executor = make_policy(policy_name), make_policy(policy_name)
    decoder = LookaheadDecoder()  # keyframes and deltas, as the planner and executor nodes decode them
    fs_enc, fs_dec = FleetStateEncoder(fleet_keyframe_every), FleetStateDecoder()  # as fleet_sim / task_buffer
    fs_twin = FleetStateEncoder(fleet_keyframe_every, fs_enc.stream)  # the same stream, without the arrays
    queue = [("fleet_state", sim.state())]
    summary = None
    steps = 0
    while queue:
        kind, rec = queue.pop(0)
        if kind == "fleet_state":
            rec = fs_dec.apply(decode(kind, fleet_sim_sends(sim, fs_enc, rec, fs_twin)))
            assert rec is not None, fs_dec.reason
        else:
            rec = wire(kind, rec)
        steps += 1
        if kind == "fleet_state":
            out = buf.on_fleet_state(rec)
        elif kind == "step_done":
            out = [("fleet_state", sim.on_step(rec))]
        elif kind == "assignment":
            out = [("fleet_state", sim.on_assignment(rec))]
        elif kind == "fleet_command":
            out = [("fleet_state", sim.on_command(rec))]
        elif kind == "lookahead":
            table = decoder.apply(rec)
            assert table is not None, decoder.reason
            obs = observation_from_lookahead(rec, cfg, table)
            if check_obs:
                check_obs(env.observation, obs)
            slot = planner.choose_task(obs)
            robot = executor.choose_robot(obs, slot)
            sel = {"epoch": rec["epoch"], "slot": slot, "task_id": rec["tasks"][int(obs.la_tasks[slot])]["id"],
                   "robot_id": table.ids[robot], "policy": policy_name}
            out = buf.on_selection(wire("selection", sel))
        elif kind == "summary":
            summary = rec
            out = []
        else:
            out = []
        assert kind != "error", rec
        queue.extend(out)
    return summary, env


@pytest.fixture(scope="module")
def small():
    return generate_scenario(dist="gaussian", n_tasks=30, n_robots=4, seed=7)


@pytest.mark.parametrize("policy, fleet_keyframe_every", [("fifo", 50), ("bfo", 50), ("matching", 50), ("bfo", 1),
                                                           ("bfo", 7)])
def test_distributed_loop_equals_offline_lqr_apf(small, policy, fleet_keyframe_every):
    """fleet_state deltas (keyframe every 50 as fleet_sim sends, 7, or every state a keyframe)."""
    cfg = ModelConfig()
    offline = run_episode(small, make_policy(policy), cfg, motion="lqr_apf")
    summary, _ = run_distributed(small, policy, cfg, check_obs=assert_same_obs,
                                 fleet_keyframe_every=fleet_keyframe_every)
    assert summary is not None and summary["final"]
    assert [tuple(a) for a in summary["assignments"]] == [tuple(a) for a in offline["assignments"]]
    for key in ("cost", "trto", "ttgt", "delivered", "makespan", "charges", "distance", "wait_mean"):
        assert summary[key] == offline[key], key


def test_charging_stops_go_through_orders():
    """Low-SOC robots: plan_charge inside poll becomes a charge order, still exact."""
    doc = {"floor": [30, 30],
           "robots": [{"id": "r0", "x": 1, "y": 1, "soc": 0.31}, {"id": "r1", "x": 25, "y": 25, "soc": 0.06}],
           "docks": [{"id": "d0", "x": 0, "y": 0}, {"id": "d1", "x": 30, "y": 0}],
           "tasks": [{"id": f"t{i}", "arrival": 5.0 * i, "origin": [3 + i, 20 - i], "destination": [25 - i, 4 + i]}
                     for i in range(8)]}
    sc = scenario_from_dict(doc)
    cfg = ModelConfig(battery_capacity_m=120.0)
    offline = run_episode(scenario_from_dict(doc), make_policy("bfo"), cfg, motion="lqr_apf")
    summary, _ = run_distributed(sc, "bfo", cfg, check_obs=assert_same_obs)
    assert offline["charges"] >= 1
    assert [tuple(a) for a in summary["assignments"]] == [tuple(a) for a in offline["assignments"]]
    assert summary["cost"] == offline["cost"] and summary["charges"] == offline["charges"]


def test_remote_fleet_mirrors_sim_fleet(small):
    """After each commit the proxy, loaded from a record through the wire, holds SimFleet's free-state."""
    cfg = ModelConfig()
    sim = SimFleet(small, cfg)
    sim.start(0.0)
    remote = RemoteFleet(small, cfg)
    now = 0.0
    for k in range(6):
        j = k % small.n_robots
        sim.commit(j, k, small.task_origin[k], small.task_dest[k], now)
        now = sim.advance(now, now + 7.3)
        rec = wire("fleet_state", fleet_state_record(sim, robot_ids=small.robot_ids, task_ids=small.task_ids,
                                                     stamp=now, seq=k, applied=k))
        remote.update(rec)
        for name in ("free_time", "free_pos", "free_soc", "n_pending", "failed", "v_max", "a_max"):
            np.testing.assert_array_equal(getattr(remote, name), getattr(sim, name), err_msg=name)
        np.testing.assert_array_equal(remote.idle(now), sim.idle(now))
        assert remote.next_event_after(now) == sim.next_event_after(now)
        assert remote.commit(0, 9, [1.0, 2.0], [3.0, 4.0], now)[0] == max(now, sim.free_time[0])
        remote.pop_orders()


def test_requests_only_scenario_from_fleet_state(small):
    sim = SimFleet(small, ModelConfig())
    rec = wire("fleet_state", fleet_state_record(sim, robot_ids=small.robot_ids, task_ids=small.task_ids,
                                                 stamp=0.0, seq=0, applied=-1))
    sc = scenario_from_fleet_state(rec)
    assert sc.robot_ids == small.robot_ids and sc.n_tasks == 0
    np.testing.assert_array_equal(sc.robot_xy, small.robot_xy)
    np.testing.assert_array_equal(sc.dock_xy, small.dock_xy)


def test_stale_and_wrong_selections_are_refused(small):
    cfg = ModelConfig()
    sim = SimSession(SimFleet(small, cfg), small.robot_ids, small.task_ids, lockstep=True)
    env = DispatchEnv(small, cfg, fleet=RemoteFleet)
    buf = BufferSession(env, lockstep=True)
    out = buf.on_fleet_state(wire("fleet_state", sim.state()))
    while not any(k == "lookahead" for k, _ in out):
        (kind, rec), = [o for o in out if o[0] == "step_done"]
        out = buf.on_fleet_state(wire("fleet_state", sim.on_step(rec)))
    la = [r for k, r in out if k == "lookahead"][0]
    stale = buf.on_selection({"epoch": la["epoch"] - 1, "slot": 0, "task_id": la["tasks"][0]["id"],
                              "robot_id": "r0", "policy": "x"})
    assert [k for k, _ in stale] == ["error"] and "stale" in stale[0][1]["reason"]
    wrong = buf.on_selection({"epoch": la["epoch"], "slot": 0, "task_id": "nope", "robot_id": "r0", "policy": "x"})
    assert [k for k, _ in wrong] == ["error", "lookahead"] and buf.open_epoch == la["epoch"]
    ghost = buf.on_selection({"epoch": la["epoch"], "slot": 0, "task_id": la["tasks"][0]["id"],
                              "robot_id": "r99", "policy": "x"})
    assert ghost[0][0] == "error" and "unknown robot" in ghost[0][1]["reason"]
    half = buf.on_selection({"epoch": la["epoch"], "slot": 0, "task_id": la["tasks"][0]["id"], "policy": "x"})
    assert [k for k, _ in half] == ["error"] and "names no robot" in half[0][1]["reason"]
    assert "/mrta/planner_selection" in half[0][1]["reason"] and buf.open_epoch == la["epoch"]
    assert env.decisions == 0


def test_requests_are_validated_and_nothing_bad_is_added():
    doc = {"floor": [20, 20], "robots": [{"id": "r0", "x": 1, "y": 1, "soc": 1.0}], "docks": [], "tasks": []}
    env = DispatchEnv(scenario_from_dict(doc), ModelConfig(), fleet=RemoteFleet)
    buf = BufferSession(env, lockstep=True, expect_requests=True)
    buf.waiting_state = False
    out = buf.on_tasks([{"id": "a", "origin": [1, 2], "destination": [3, 4], "arrival": 0.0},
                        {"id": "b", "origin": [1, 200], "destination": [3, 4], "arrival": 0.0}])
    kinds = [(k, r.get("event")) for k, r in out]
    assert ("task_event", "accepted") in kinds and ("task_event", "rejected") in kinds
    assert env.scenario.task_ids == ["a"]
    dup = buf.on_tasks([{"id": "a", "origin": [1, 2], "destination": [3, 4], "arrival": 0.0}])
    assert dup[0][0] == "error" and "already known" in dup[0][1]["reason"] and env.scenario.task_ids == ["a"]


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), n_robots=st.integers(1, 4))
def test_property_lookahead_round_trip_gives_the_env_observation(seed, n_robots):
    sc = generate_scenario(dist="uniform", n_tasks=12, n_robots=n_robots, seed=seed)
    env = DispatchEnv(sc, ModelConfig(), motion="kinematic")
    obs = env.reset()
    pol = make_policy("bfo")
    while obs is not None:
        rebuilt = observation_from_lookahead(wire("lookahead", lookahead_record(env, obs, epoch=1)), env.cfg)
        assert_same_obs(obs, rebuilt)
        slot = pol.choose_task(obs)
        obs, _, _ = env.step(slot, pol.choose_robot(obs, slot))


def test_hold_back_holds_events_while_deciding_and_keeps_their_order():
    from mrta_ros.protocol.holdback import HoldBack

    h = HoldBack(max_s=0.05)
    ev = [("task_event", {"n": k}) for k in range(4)]
    # an epoch opens: the lookahead goes now, the two events behind it wait
    assert h.route([("lookahead", {"e": 1}), ev[0], ev[1]], deciding=True, now=10.0) == [("lookahead", {"e": 1})]
    assert h.route([("error", {"r": "x"})], deciding=True, now=10.01) == [("error", {"r": "x"})]  # errors: at once
    assert not h.due(10.04) and h.due(10.051)
    # the commit closes it: the assignment first, then the held events, then the new one
    out = h.route([("assignment", {"seq": 0}), ev[2]], deciding=False, now=10.02)
    assert out == [("assignment", {"seq": 0}), ev[0], ev[1], ev[2]] and not h.held
    # nothing held: outputs pass in their order; a summary is held like an event
    assert h.route([ev[3], ("summary", {})], deciding=False, now=11.0) == [ev[3], ("summary", {})]
    assert h.route([("summary", {"final": True})], deciding=True, now=12.0) == []
    assert h.release() == [("summary", {"final": True})] and not h.due(99.0)


def _real_time_loop(sc, cfg, *, kill_at_delivered=None, chunk_s=0.5, max_iter=200_000):
    """BufferSession <-> SimSession in real-time mode, one process, through the wire codec:
    the simulator advances ``chunk_s`` per tick; optionally it is replaced by a fresh one
    (a SIGKILLed fleet_sim: what it had not published is lost) once ``kill_at_delivered``
    tasks are delivered. Returns (summary, task events, restarts seen, restore orders)."""
    import copy

    policy = make_policy("bfo")
    decoder = LookaheadDecoder()

    def new_sim():
        s = copy.deepcopy(sc)
        return SimSession(SimFleet(s, cfg), s.robot_ids, s.task_ids, lockstep=False)

    sim = new_sim()
    buf = BufferSession(DispatchEnv(copy.deepcopy(sc), cfg, fleet=RemoteFleet), lockstep=False)
    events, restores, q = [], [], list(buf.sync_request())
    killed = None
    for _ in range(max_iter):
        while q:
            kind, rec = q.pop(0)
            rec = rec if kind == "log" else wire(kind, rec)
            if kind == "step_done":
                q += buf.on_fleet_state(wire("fleet_state", sim.on_step(rec)))
            elif kind == "assignment":
                q += buf.on_fleet_state(wire("fleet_state", sim.on_assignment(rec)))
            elif kind == "fleet_command":
                if rec["command"] == "restore":
                    restores.append(rec)
                state = sim.on_command(rec)
                if state is not None:
                    q += buf.on_fleet_state(wire("fleet_state", state))
            elif kind == "lookahead":
                table = decoder.apply(rec)
                assert table is not None, decoder.reason
                obs = observation_from_lookahead(rec, cfg, table)
                slot = policy.choose_task(obs)
                q += buf.on_selection(wire("selection", {
                    "epoch": rec["epoch"], "slot": slot, "task_id": rec["tasks"][int(obs.la_tasks[slot])]["id"],
                    "robot_id": table.ids[policy.choose_robot(obs, slot)], "policy": "bfo"}))
            elif kind == "task_event":
                events.append(rec)
            elif kind == "summary" and rec.get("final"):
                return rec, events, buf.restarts_seen, restores
        delivered = sum(1 for e in events if e["event"] == "delivered")
        if kill_at_delivered is not None and killed is None and delivered >= kill_at_delivered:
            killed = delivered
            sim = new_sim()  # the new process announces itself with its first state
            q += buf.on_fleet_state(wire("fleet_state", sim.state()))
            continue
        for state in sim.run_for(chunk_s) + [sim.state()]:
            q += buf.on_fleet_state(wire("fleet_state", state))
        q += buf.idle_kick()
    raise AssertionError("the real-time loop did not finish")


@pytest.mark.parametrize("kill_at", [1, 4, 8, 20])
def test_real_time_simulator_restart_rebuilds_the_work_under_way(kill_at):
    """Issue 14, point 1, the protocol part: a fresh simulator in real time is rebuilt from
    the last state the dead one published (poses, SOC, tasks under way and queued, docks)
    and continues; every task is delivered exactly once, none is started twice, and the run
    ends by itself with the figures of the run without the crash (robots start low on
    battery, so stops at the docks are under way too)."""
    import collections

    sc = generate_scenario(dist="gaussian", n_tasks=60, n_robots=4, seed=5)
    sc.robot_soc = np.array([0.32, 0.31, 0.33, 0.34])
    cfg = ModelConfig()
    clean, _, _, _ = _real_time_loop(sc, cfg)
    summary, events, restarts, restores = _real_time_loop(sc, cfg, kill_at_delivered=kill_at)
    assert restarts == 1 and len(restores) == 1
    snap = restores[0]["snapshot"]
    assert any("task_id" in r or r["queued"] for r in snap["robots"])  # work was under way
    delivered = collections.Counter(e["task_id"] for e in events if e["event"] == "delivered")
    assert delivered == collections.Counter(sc.task_ids)  # each exactly once
    started = collections.Counter(e["task_id"] for e in events if e["event"] == "started")
    assert max(started.values()) == 1  # nothing started again: the rebuilt robots went on
    assert summary["final"] and summary["delivered"] == 60
    assert summary["charges"] == clean["charges"] >= 4
    assert summary["distance"] == pytest.approx(clean["distance"], rel=1e-3)


def test_real_time_restart_during_charging_keeps_the_dock():
    """A restart while a robot charges: the rebuilt simulator has it charging at the same
    dock (dock_occupant), the others queued, and the run ends with every task delivered."""
    sc = generate_scenario(dist="gaussian", n_tasks=60, n_robots=4, seed=5)
    sc.robot_soc = np.array([0.32, 0.31, 0.33, 0.34])
    for kill_at in range(1, 30):
        summary, events, _, restores = _real_time_loop(sc, ModelConfig(), kill_at_delivered=kill_at)
        docked = [r for r in restores[0]["snapshot"]["robots"] if r.get("state") == "charging"]
        if docked:
            assert all("dock" in r for r in docked)
            assert summary["delivered"] == 60
            return
    pytest.fail("no restart found a robot charging")


def test_latency_percentiles_exact():
    """The summary's latency_p50_ms / latency_p99_ms: linear-interpolated percentiles of the
    samples [s], in ms; none -> 0, 0. For 1..100 ms: p50 = 50.5, p99 = 99.01 (rank 0.99 * 99
    = 98.01 between 99 and 100)."""
    from mrta_ros.protocol.buffer_session import _percentiles_ms

    p50, p99 = _percentiles_ms([k / 1000 for k in range(100, 0, -1)])
    assert p50 == pytest.approx(50.5, abs=1e-9) and p99 == pytest.approx(99.01, abs=1e-9)
    assert _percentiles_ms([]) == (0.0, 0.0)
    assert _percentiles_ms([0.004]) == (pytest.approx(4.0), pytest.approx(4.0))


def _both_records(seen):
    """A stand-in for ``sim_node.session.fleet_state_record``: the shipped fast path, held to
    the value-by-value reference to the bit, its ``arrays`` to its columns."""
    def both(fleet, **kw):
        arrays = kw.pop("arrays", None)
        got = fleet_state_record(fleet, arrays=arrays, **kw)
        want = fleet_state_record_reference(fleet, **kw)
        assert same_bits(got, want)
        floats = {"x", "y", "vx", "vy", "soc", "free_time", "free_x", "free_y", "free_soc", "v_max", "a_max"}
        assert set(arrays) == floats | {"idle", "failed", "n_pending"}
        for k, v in arrays.items():
            col = got["robot_columns"][k]
            if k in floats:
                assert v.dtype == np.float64
                assert np.array_equal(v.view(np.int64), np.array(col, dtype=float).view(np.int64)), k
            else:
                assert v.dtype == (np.int64 if k == "n_pending" else bool)
                assert v.tolist() == col and [type(x) for x in v.tolist()] == [type(x) for x in col], k
        seen.append(got)
        return got
    return both


def test_fleet_state_record_is_the_reference_on_every_state_of_a_run(monkeypatch):
    """Every state of a lockstep run with charging stops: the fast ``fleet_state_record``
    equals the reference to the bit, and (``fleet_sim_sends``) every record fleet_sim sends
    validates and encodes to ``records.encode``'s text."""
    import sim_node.session as session_mod

    seen = []
    monkeypatch.setattr(session_mod, "fleet_state_record", _both_records(seen))
    sc = generate_scenario(dist="gaussian", n_tasks=40, n_robots=6, seed=3)
    sc.robot_soc = np.array([0.32, 0.9, 0.31, 0.5, 0.33, 0.8])
    cfg = ModelConfig()
    summary, _ = run_distributed(sc, "bfo", cfg, fleet_keyframe_every=7)
    offline = run_episode(sc, make_policy("bfo"), cfg, motion="lqr_apf")
    assert summary["cost"] == offline["cost"] and summary["charges"] == offline["charges"] >= 1
    assert len(seen) > 50
    assert any(q for rec in seen for q in rec["robot_columns"]["queued"])  # queued tasks were listed
    assert any(d is not None for rec in seen for d in rec["robot_columns"]["dock"])


def test_every_state_fleet_sim_builds_validates_through_faults_restore_and_resync(monkeypatch):
    """What ``records.encode_built`` relies on (its docstring): the states of every SimSession
    path (steps, assignments, charge orders, fail / recover / add / remove / withdraw, a
    refused order, restore, resync with history, finish), as keyframes and deltas, pass the
    validator and encode to the checked text; the fast record equals the reference."""
    import sim_node.session as session_mod

    seen = []
    monkeypatch.setattr(session_mod, "fleet_state_record", _both_records(seen))
    sc = generate_scenario(dist="gaussian", n_tasks=12, n_robots=4, seed=11)
    cfg = ModelConfig()
    sim = SimSession(SimFleet(sc, cfg), sc.robot_ids, sc.task_ids, lockstep=True)
    enc = FleetStateEncoder(5)
    twin = FleetStateEncoder(5, enc.stream)
    sends = [fleet_sim_sends(sim, enc, sim.state(), twin)]
    seq = iter(range(10_000))

    def task(i):
        return {"task_id": sc.task_ids[i], "origin": [float(v) for v in sc.task_origin[i]],
                "destination": [float(v) for v in sc.task_dest[i]]}

    epoch = iter(range(1, 10_000))
    steps = [
        lambda: sim.on_assignment({"seq": next(seq), "epoch": 1, "robot_id": "r0", "stamp": 0.0, "policy": "bfo",
                                   **task(0)}),
        lambda: sim.on_assignment({"seq": next(seq), "epoch": 2, "robot_id": "r0", "stamp": 0.0, "policy": "bfo",
                                   **task(1)}),  # queued behind task 0
        lambda: sim.on_assignment({"seq": next(seq), "epoch": 3, "robot_id": "r1", "stamp": 0.0, "policy": "bfo",
                                   **task(2)}),
        lambda: sim.on_command({"seq": next(seq), "command": "charge", "robot_id": "r2", "stamp": 0.0}),
        lambda: sim.on_step({"epoch": next(epoch), "until": 6.0}),
        lambda: sim.on_command({"seq": next(seq), "command": "fail", "robot_id": "r1", "stamp": 6.0}),
        lambda: sim.on_step({"epoch": next(epoch), "until": 9.0}),
        lambda: sim.on_command({"seq": next(seq), "command": "recover", "robot_id": "r1", "stamp": 9.0}),
        lambda: sim.on_command({"seq": next(seq), "command": "add", "robot_id": "r9", "x": 5.0, "y": 5.0,
                                "stamp": 9.0}),
        lambda: sim.on_command({"seq": next(seq), "command": "withdraw", "robot_id": "r0",
                                "task_id": sc.task_ids[1], "stamp": 9.0}),
        lambda: sim.on_command({"seq": next(seq), "command": "fail", "robot_id": "nobody", "stamp": 9.0}),
        lambda: sim.on_step({"epoch": next(epoch), "until": 15.0}),
        lambda: sim.on_command({"seq": next(seq), "command": "remove", "robot_id": "r3", "stamp": 15.0}),
        lambda: sim.on_step({"epoch": next(epoch), "until": 20.0}),
        lambda: sim.on_step({"epoch": next(epoch), "resync": True}),
        lambda: sim.on_step({"epoch": next(epoch), "until": 30.0}),
    ]
    for step in steps:
        sends.append(fleet_sim_sends(sim, enc, step(), twin))
    snap = decode("fleet_state", sends[-1])
    restored = SimSession(SimFleet(sc, cfg), sc.robot_ids, sc.task_ids, lockstep=True)
    enc2 = FleetStateEncoder(5)
    twin2 = FleetStateEncoder(5, enc2.stream)
    full = FleetStateDecoder()
    for text in sends:
        full_rec = full.apply(decode("fleet_state", text))
    assert full_rec is not None
    fleet_sim_sends(restored, enc2, restored.on_command(
        {"seq": 0, "command": "restore", "snapshot": {"stamp": full_rec["stamp"], "robots": robot_rows(full_rec)}}),
        twin2)
    sends.append(fleet_sim_sends(sim, enc, sim.on_step({"epoch": next(epoch), "finish": True}), twin))
    recs = [decode("fleet_state", t) for t in sends]
    assert any("base" in r for r in recs) and any("column_rows" in r for r in recs)
    assert any(r.get("history") for r in recs) and recs[-1]["done"]
    assert any("answer" in r for r in recs) and len(seen) >= len(sends)
    assert (snap["n_robots"] if "base" in snap else len(snap["robot_columns"]["id"])) == 5  # r9 added

_STATES = ("idle", "to_origin", "to_destination", "to_dock", "charging", "waiting_dock", "failed", "removed")


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_property_null_and_missing_columns_take_the_row_defaults(small, data):
    """``RemoteFleet.update`` on columns where n_pending / failed / removed / idle are absent,
    all null (fleet_sim's ``removed``), partly null or given: every robot whose value is left
    out takes the default the row format has (``len(queued)``, state == failed / removed /
    idle), the others their value, for any mix of states (none, some or all robots in each)."""
    sim = SimFleet(small, ModelConfig())
    rec = fleet_state_record(sim, robot_ids=small.robot_ids, task_ids=small.task_ids, stamp=0.0, seq=0, applied=-1)
    cols = dict(rec["robot_columns"])
    n = len(cols["id"])
    cols["state"] = data.draw(st.lists(st.sampled_from(_STATES), min_size=n, max_size=n))
    cols["queued"] = [[f"t{i}"] * data.draw(st.integers(0, 2)) for i in range(n)]
    want = {"n_pending": [len(q) for q in cols["queued"]]}
    for k in ("failed", "removed", "idle"):
        want[k] = [s == k for s in cols["state"]]
    for k, kind in (("n_pending", st.integers(0, 5)), ("failed", st.booleans()), ("removed", st.booleans()),
                    ("idle", st.booleans())):
        form = data.draw(st.sampled_from(["absent", "all null", "mixed", "given"]))
        cols.pop(k, None)
        if form == "all null":
            cols[k] = [None] * n
        elif form != "absent":
            values = data.draw(st.lists(kind, min_size=n, max_size=n))
            if form == "mixed":
                values = [v if data.draw(st.booleans()) else None for v in values]
            cols[k] = values
            want[k] = [w if v is None else v for v, w in zip(values, want[k], strict=True)]
    remote = RemoteFleet(small, ModelConfig())
    remote.update(wire("fleet_state", dict(rec, robot_columns=cols)))
    np.testing.assert_array_equal(remote.n_pending, np.array(want["n_pending"], dtype=int))
    for k, attr in (("failed", "failed"), ("removed", "removed"), ("idle", "_idle")):
        got = getattr(remote, attr)
        assert got.dtype == bool
        np.testing.assert_array_equal(got, np.array(want[k], dtype=bool), err_msg=k)
