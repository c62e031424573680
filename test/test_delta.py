"""Lookahead keyframes and deltas (mrta_ros.protocol.delta), without ROS.

A decoder fed a stream through the wire codec holds exactly the sender's robot table
(so the Observation is the env's, bit for bit); a lost delta or a late join makes it
wait, and the next keyframe (periodic, or the task_buffer's repeat) makes it whole.
"""
import copy
import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mrta_msgs_py.records import WireError, decode, encode, robot_rows, rows_to_columns
from mrta_ros.core.config import ModelConfig
from mrta_ros.core.env import DispatchEnv
from mrta_ros.core.evaluate import run_episode
from mrta_ros.core.registry import make_policy
from mrta_ros.core.scenario import generate_scenario
from mrta_ros.protocol.codec import elig_bits, elig_from_bits, lookahead_columns, observation_from_lookahead
from mrta_ros.protocol.delta import (
    FleetStateDecoder,
    FleetStateEncoder,
    LookaheadDecoder,
    LookaheadEncoder,
    changed_rows,
)

OBS_FIELDS = ("tasks", "task_real", "task_mask", "la_entry", "robots", "robot_ok", "idle", "elig",
              "exec_start", "pickup_at", "pickup_s", "trto_m", "ttgt_s", "floor")


def wire(rec):
    return decode("lookahead", encode("lookahead", rec))


def epochs(sc, cfg, policy="bfo"):
    """(env, obs) at each decision epoch of an offline episode (the env's own fleet)."""
    env = DispatchEnv(copy.deepcopy(sc), cfg)
    pol = make_policy(policy)
    obs = env.reset()
    while obs is not None:
        yield env, obs
        slot = pol.choose_task(obs)
        obs, _, _ = env.step(slot, pol.choose_robot(obs, slot))


def same_obs(a, b):
    for name in OBS_FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


@pytest.fixture(scope="module")
def sc():
    return generate_scenario(dist="gaussian", n_tasks=40, n_robots=12, seed=3)


def test_elig_bits_round_trip_exactly():
    rng = np.random.default_rng(0)
    for n in (1, 7, 8, 9, 1000, 1024):
        e = rng.random((5, n)) < 0.5
        assert np.array_equal(elig_from_bits(elig_bits(e), n), e)
        assert all(len(row) == 2 * ((n + 7) // 8) for row in elig_bits(e))


def test_changed_rows_is_bitwise_and_counts_added_robots():
    old = {"a": np.array([0.0, 1.0, np.nan]), "b": np.array([True, False, True])}
    new = {"a": np.array([-0.0, 1.0, np.nan, 5.0]), "b": np.array([True, True, True, False])}
    assert changed_rows(old, new).tolist() == [0, 1, 3]  # -0.0 differs from 0.0; NaN equals NaN


def test_deltas_rebuild_the_env_observation_bit_for_bit(sc):
    cfg = ModelConfig()
    enc, dec = LookaheadEncoder(keyframe_every=10), LookaheadDecoder()
    kinds = []
    for k, (env, obs) in enumerate(epochs(sc, cfg)):
        rec = wire(enc.record(env, obs, epoch=k + 1))
        kinds.append("base" in rec)
        table = dec.apply(rec)
        assert table is not None, dec.reason
        same_obs(observation_from_lookahead(rec, cfg, table), obs)
        if "base" in rec:  # a delta lists only the robots that changed
            cols = lookahead_columns(env, obs)
            assert {r["id"] for r in robot_rows(rec)} <= set(env.scenario.robot_ids)
            ids = list(env.scenario.robot_ids)
            assert all(r["free_time"] == cols["free_time"][ids.index(r["id"])] for r in robot_rows(rec))
    assert kinds[0] is False and sum(kinds) > len(kinds) // 2  # the first is a keyframe, most are deltas
    assert [not d for d in kinds][::10] == [True] * len(kinds[::10])  # a keyframe every 10 frames


def test_deltas_are_small():
    sc = generate_scenario(dist="gaussian", n_tasks=30, n_robots=300, seed=5)
    cfg = ModelConfig()
    enc = LookaheadEncoder()
    sizes = [len(encode("lookahead", enc.record(env, obs, epoch=k + 1))) for k, (env, obs) in
             zip(range(12), epochs(sc, cfg), strict=False)]
    assert max(sizes[1:]) * 10 < sizes[0]  # the keyframe lists 300 robots, a delta a few


def test_a_lost_delta_waits_for_the_next_keyframe_then_recovers(sc):
    cfg = ModelConfig()
    enc, dec = LookaheadEncoder(keyframe_every=5), LookaheadDecoder()
    outcomes = []
    for k, (env, obs) in enumerate(epochs(sc, cfg)):
        rec = wire(enc.record(env, obs, epoch=k + 1))
        if k == 2:
            continue  # lost on the way
        table = dec.apply(rec)
        outcomes.append(table is not None)
        if table is not None:
            same_obs(observation_from_lookahead(rec, cfg, table), obs)
        else:
            assert "waiting for a keyframe" in dec.reason
        if k == 9:
            break
    # frames 3 and 4 are deltas on the lost frame 2: refused; frame 5 is a keyframe
    assert outcomes == [True, True, False, False, True, True, True, True, True]
    assert dec.missed == 2


def test_a_late_joiner_gets_a_full_table_from_the_repeat_keyframe(sc):
    """A planner that starts mid-run sees deltas it cannot use; the task_buffer's repeat of
    the open epoch (BufferSession.lookahead_keyframe, sent after retry_s) is a keyframe."""
    from mrta_ros.protocol.buffer_session import BufferSession
    from mrta_ros.protocol.remote_fleet import RemoteFleet
    from sim_node.fleet import SimFleet
    from sim_node.session import SimSession

    cfg = ModelConfig()
    sim = SimSession(SimFleet(copy.deepcopy(sc), cfg), sc.robot_ids, sc.task_ids, lockstep=True)
    buf = BufferSession(DispatchEnv(copy.deepcopy(sc), cfg, fleet=RemoteFleet), lockstep=True)
    pol = make_policy("bfo")
    early, late = LookaheadDecoder(), None
    q = [("fleet_state", sim.state())]
    joined = repeated = 0
    while q:
        kind, rec = q.pop(0)
        rec = decode(kind, encode(kind, rec))
        if kind == "fleet_state":
            q += buf.on_fleet_state(rec)
        elif kind == "step_done":
            q.append(("fleet_state", sim.on_step(rec)))
        elif kind == "assignment":
            q.append(("fleet_state", sim.on_assignment(rec)))
        elif kind == "lookahead":
            if rec["epoch"] == 6 and late is None:
                late = LookaheadDecoder()  # joins now: this first record it sees is a delta
                assert "base" in rec
                assert late.apply(rec) is None
                rec = wire(buf.lookahead_keyframe())  # the repeat
                assert "base" not in rec
                repeated += 1
            table = early.apply(rec)
            assert table is not None, early.reason
            if late is not None:
                t2 = late.apply(rec)
                assert t2 is not None, late.reason
                joined += 1
                assert t2.ids == table.ids
                for k, v in table.cols.items():
                    assert np.array_equal(t2.cols[k], v, equal_nan=True), k
            obs = observation_from_lookahead(rec, cfg, table)
            slot = pol.choose_task(obs)
            q += buf.on_selection(decode("selection", encode("selection", {
                "epoch": rec["epoch"], "slot": slot, "task_id": rec["tasks"][slot]["id"],
                "robot_id": table.ids[pol.choose_robot(obs, slot)], "policy": "bfo"})))
        elif kind == "summary" and rec.get("final"):
            summary = rec
    offline = run_episode(copy.deepcopy(sc), make_policy("bfo"), cfg, motion="lqr_apf")
    assert repeated == 1 and joined > 10
    assert [tuple(a) for a in summary["assignments"]] == [tuple(a) for a in offline["assignments"]]


def test_a_restarted_sender_starts_a_new_stream(sc):
    cfg = ModelConfig()
    gen = epochs(sc, cfg)
    (env, obs) = next(gen)
    dec = LookaheadDecoder()
    a, b = LookaheadEncoder(), LookaheadEncoder()
    assert dec.apply(wire(a.record(env, obs, epoch=1))) is not None
    b.record(env, obs, epoch=1)  # b's keyframe is lost: b's frame 1 is a delta of frame 0 of another stream
    env, obs = next(gen)
    assert dec.apply(wire(b.record(env, obs, epoch=2))) is None
    assert "stream" in dec.reason


@pytest.mark.parametrize("mutate, message", [
    (lambda r: r.pop("elig_bits"), "elig_bits"),
    (lambda r: r.update(base=r["frame"]), "base"),
    (lambda r: r.update(elig=[[True]]), "not elig"),
    (lambda r: r["elig_bits"].__setitem__(0, "00"), "hex digits"),
])
def test_malformed_deltas_are_refused_with_the_reason(sc, mutate, message):
    cfg = ModelConfig()
    gen = epochs(sc, cfg)
    enc = LookaheadEncoder()
    env, obs = next(gen)
    enc.record(env, obs, epoch=1)
    env, obs = next(gen)
    rec = enc.record(env, obs, epoch=2)
    assert "base" in rec
    mutate(rec)
    with pytest.raises(WireError, match=message):
        encode("lookahead", rec)


def test_a_keyframe_without_elig_is_refused(sc):
    env, obs = next(epochs(sc, ModelConfig()))
    rec = LookaheadEncoder().record(env, obs, epoch=1)
    del rec["elig"]
    with pytest.raises(WireError, match="'elig' is a required property"):
        encode("lookahead", rec)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), n_robots=st.integers(1, 40), every=st.integers(1, 6),
       lost=st.sets(st.integers(0, 30), max_size=5))
def test_property_any_losses_never_give_a_wrong_table(seed, n_robots, every, lost):
    """Whatever is lost, a decoder either refuses or holds exactly the sender's table."""
    sc = generate_scenario(dist="uniform", n_tasks=25, n_robots=n_robots, seed=seed)
    cfg = ModelConfig()
    enc, dec = LookaheadEncoder(keyframe_every=every), LookaheadDecoder()
    for k, (env, obs) in zip(range(30), epochs(sc, cfg), strict=False):
        rec = wire(enc.record(env, obs, epoch=k + 1))
        if k in lost:
            continue
        table = dec.apply(rec)
        if table is not None:
            same_obs(observation_from_lookahead(rec, cfg, table), obs)
        elif "base" not in rec:
            raise AssertionError("a keyframe was refused")


# --------------------------------------------------------------------------------------
# fleet_state: robots as columns, diffed with numpy
# --------------------------------------------------------------------------------------

_STATES = ["idle", "to_origin", "to_destination", "to_dock", "charging", "waiting_dock", "failed", "removed"]


def _random_robot(rng, j, stamp):
    idle = bool(rng.random() < 0.4)
    r = {"id": f"r{j}", "x": float(rng.uniform(0, 50)), "y": float(rng.uniform(0, 50)),
         "vx": float(rng.choice([0.0, -0.0, rng.normal()])), "vy": float(rng.normal()),
         "soc": float(rng.uniform(0, 1)), "state": "idle" if idle else str(rng.choice(_STATES[1:])),
         "queued": [f"t{k}" for k in rng.integers(0, 9, rng.integers(0, 3))],
         "free_time": float(stamp - rng.uniform(0, 3)) if idle else float(stamp + rng.uniform(0, 50)),
         "free_x": float(rng.uniform(0, 50)), "free_y": float(rng.uniform(0, 50)), "free_soc": float(rng.uniform(0, 1)),
         "n_pending": int(rng.integers(0, 4)), "idle": idle, "failed": bool(rng.random() < 0.1),
         "v_max": 1.0, "a_max": 0.5}
    if not idle and rng.random() < 0.7:
        r["task_id"] = f"t{int(rng.integers(0, 99))}"
    elif rng.random() < 0.3:
        r["dock"] = int(rng.integers(0, 4))
    if rng.random() < 0.05:
        r["removed"] = True
    return r


def _fleet_states(seed, n0, steps):
    """A random sequence of fleet_state records: each step a few robots change (some only an
    idle free_time still before the stamp), now and then one is added; totals change too."""
    rng = np.random.default_rng(seed)
    stamp = 10.0
    robots = [_random_robot(rng, j, stamp) for j in range(n0)]
    totals = {k: [float(v) for v in rng.uniform(0, 10, n0)] for k in ("distance_m", "empty_m", "task_time_s")}
    for step in range(steps):
        stamp += float(rng.uniform(0, 2))
        robots = [dict(r) for r in robots]
        for j in rng.choice(len(robots), size=int(rng.integers(0, len(robots) + 1)), replace=False):
            if robots[j]["idle"] and rng.random() < 0.5:  # only the idle free time moves (to "now")
                robots[j]["free_time"] = stamp if rng.random() < 0.5 else robots[j]["free_time"]
            elif rng.random() < 0.5:  # one field only (from a new random robot; -0.0 for a 0.0)
                field = str(rng.choice(list(_random_robot(rng, j, stamp))))
                value = _random_robot(rng, j, stamp).get(field, robots[j].get(field))
                if field != "id" and field in robots[j]:
                    robots[j][field] = -0.0 if value == 0.0 and type(value) is float and rng.random() < 0.5 else value
            else:
                robots[j] = _random_robot(rng, j, stamp)
        if rng.random() < 0.2:
            robots.append(_random_robot(rng, len(robots), stamp))
            for v in totals.values():
                v.append(0.0)
        totals = {k: [v[j] + (float(rng.uniform(0, 1)) if rng.random() < 0.3 else 0.0) for j in range(len(v))]
                  for k, v in totals.items()}
        yield {"stamp": stamp, "seq": step, "applied": -1, "robots": robots,
               "totals": {"charges": int(step), **{k: list(v) for k, v in totals.items()}}}


def _same_fleet_table(got, want):
    """The decoder's robots equal the sender's, to the bit (repr), except an idle robot's
    free_time at or before the stamp, which may be an older value at or before it."""
    stamp = want["stamp"]
    rows = robot_rows(got)
    assert len(rows) == len(want["robots"])
    for a, b in zip(rows, want["robots"], strict=True):
        if b["idle"] and b["free_time"] <= stamp:
            assert a["idle"] and a["free_time"] <= stamp, (a, b)
            a, b = dict(a, free_time=0.0), dict(b, free_time=0.0)
        assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    assert got["totals"] == want["totals"]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), n0=st.integers(1, 12), every=st.integers(1, 8),
       lost=st.sets(st.integers(0, 25), max_size=5), columns=st.booleans())
def test_property_fleet_state_column_deltas_rebuild_the_table_exactly(seed, n0, every, lost, columns):
    """Whatever is lost, the task_buffer's decoder either waits for a keyframe or holds the
    simulator's table exactly; the input in rows or in columns gives the same wire."""
    enc, dec = FleetStateEncoder(keyframe_every=every), FleetStateDecoder()
    for k, rec in enumerate(_fleet_states(seed, n0, 26)):
        sent = dict(rec)
        if columns:
            sent["robot_columns"] = rows_to_columns(sent.pop("robots"))
        out = decode("fleet_state", encode("fleet_state", enc.encode(sent)))
        assert "robot_columns" in out and "robots" not in out
        if "base" in out:
            assert len(out["robot_columns"]["id"]) <= len(rec["robots"])
        if k in lost:
            continue
        full = dec.apply(out)
        if full is None:
            assert "base" in out, "a keyframe was refused"
            continue
        _same_fleet_table(full, rec)


def test_fleet_state_delta_lists_only_the_changed_robots_and_floats_bitwise():
    enc = FleetStateEncoder()
    rec = next(_fleet_states(1, 5, 1))
    assert "base" not in enc.encode(rec)

    def with_vy(value):
        out = dict(rec, robots=[dict(r) for r in rec["robots"]])
        if value is not None:
            out["robots"][3]["vy"] = value
        return out

    assert enc.encode(with_vy(None))["robot_columns"]["id"] == []  # nothing changed: an empty delta
    out = enc.encode(with_vy(0.0))
    assert out["robot_columns"]["id"] == ["r3"] and out["n_robots"] == len(rec["robots"])
    assert out["base"] == out["frame"] - 1
    assert enc.encode(with_vy(-0.0))["robot_columns"]["id"] == ["r3"]  # == 0.0, but not the same bits
    assert enc.encode(with_vy(-0.0))["robot_columns"]["id"] == []


def test_malformed_fleet_state_deltas_are_refused_with_the_reason():
    enc = FleetStateEncoder()
    states = _fleet_states(2, 4, 3)
    enc.encode(next(states))
    delta = enc.encode(next(states))
    assert "base" in delta and delta["robot_columns"]["id"]
    bad = copy.deepcopy(delta)
    bad["robot_columns"]["soc"] = [1.5] * len(bad["robot_columns"]["id"])
    bad.get("column_rows", {}).pop("soc", None)  # soc for every robot of the delta
    with pytest.raises(WireError, match=r"robot_columns\.soc\[0\]: 1\.5 is greater than the maximum of 1"):
        encode("fleet_state", bad)
    with pytest.raises(WireError, match="exceed n_robots"):
        encode("fleet_state", dict(delta, n_robots=0))
    bad = copy.deepcopy(delta)
    bad["robot_columns"]["x"] = bad["robot_columns"]["x"] + [1.0]
    with pytest.raises(WireError, match=r"robot_columns\.x: \d+ values, expected"):
        encode("fleet_state", bad)


def _moving_fleet(n, steps, seed=5):
    """fleet_state records (rows) of ``n`` robots over ``steps`` states: most robots move (x,
    y, vx, vy, soc, free_soc change), their plans (state, queued, task_id, free_x / free_y)
    now and then, a robot joins at step 4."""
    rng = np.random.default_rng(seed)
    robots = [_random_robot(rng, j, 10.0) for j in range(n)]
    for step in range(steps):
        stamp = 10.0 + step
        robots = [dict(r) for r in robots]
        for j, r in enumerate(robots):
            if rng.random() < 0.7:
                r.update(x=float(rng.uniform(0, 50)), y=float(rng.uniform(0, 50)), vx=float(rng.normal()),
                         vy=float(rng.normal()), soc=float(rng.uniform(0, 1)), free_soc=float(rng.uniform(0, 1)))
            if rng.random() < 0.1:
                robots[j] = _random_robot(rng, j, stamp)
        if step == 4:
            robots.append(_random_robot(rng, len(robots), stamp))
        zeros = [0.0] * len(robots)
        yield {"stamp": stamp, "seq": step, "applied": -1, "robots": robots,
               "totals": {"charges": 0, "distance_m": zeros, "empty_m": zeros, "task_time_s": zeros}}


def test_per_field_deltas_list_only_the_changed_fields_and_rebuild_the_same_table():
    """With column_rows a delta's column lists only the robots whose value of that field
    changed (and added robots); the decoder's table after every record is the one the
    delta without column_rows (every field of every changed robot) gives, to the bit, and
    the text is smaller."""
    per, full = FleetStateEncoder(), FleetStateEncoder(per_field=False)
    full.stream = per.stream
    dec_per, dec_full = FleetStateDecoder(), FleetStateDecoder()
    saw_partial = False
    for rec in _moving_fleet(30, 12):
        a, b = per.encode(rec), full.encode(rec)
        assert "column_rows" not in b
        ta, tb = encode("fleet_state", a), encode("fleet_state", b)
        if "base" in a:
            assert a["robot_columns"]["id"] == b["robot_columns"]["id"] and a["n_robots"] == b["n_robots"]
            for k, rows in a.get("column_rows", {}).items():
                saw_partial = True
                assert k != "id" and len(a["robot_columns"][k]) == len(rows) < len(a["robot_columns"]["id"])
                assert a["robot_columns"][k] == [b["robot_columns"][k][p] for p in rows]
            if "column_rows" in a:
                assert len(ta) < len(tb)
        ga, gb = dec_per.apply(decode("fleet_state", ta)), dec_full.apply(decode("fleet_state", tb))
        assert json.dumps(ga["robot_columns"], sort_keys=True) == json.dumps(gb["robot_columns"], sort_keys=True)
        _same_fleet_table(ga, rec)
    assert saw_partial


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d.pop("base") and d.pop("n_robots"), "column_rows belongs to a delta"),
    (lambda d: d["column_rows"].update(id=[0]), "id lists every robot"),
    (lambda d: d["column_rows"].update(nope=[0]), "not a robot column"),
    (lambda d: d["column_rows"].update(x=[1, 0]), r"column_rows\.x\[1\]: positions must increase strictly"),
    (lambda d: d["column_rows"].update(x=[0, 99]), r"column_rows\.x\[1\]: position 99 is past"),
    (lambda d: d["column_rows"].update(x=[-1]), r"column_rows\.x\[0\]: positions must increase"),
    (lambda d: d["column_rows"].update(x=[0.0]), r"column_rows\.x\[0\]: a position is an integer"),
    (lambda d: d["column_rows"].update(x=[True]), r"column_rows\.x\[0\]: a position is an integer"),
    (lambda d: d["column_rows"].update(x="0"), "arrays of positions"),
    (lambda d: d["column_rows"].update(x=[0]),
     r"robot_columns\.x: 2 values, expected 1 \(one per robot that column_rows"),
])
def test_malformed_column_rows_are_refused_with_the_reason(mutate, message):
    enc = FleetStateEncoder()
    states = _moving_fleet(3, 2)
    enc.encode(next(states))
    rec = next(states)
    delta = dict(enc.encode(rec), robot_columns=rows_to_columns(rec["robots"][:2]), n_robots=3)
    delta["column_rows"] = {"soc": [1]}
    delta["robot_columns"]["soc"] = [0.5]
    encode("fleet_state", delta)  # valid as it is
    bad = copy.deepcopy(delta)
    mutate(bad)
    with pytest.raises(WireError, match=message):
        encode("fleet_state", bad)


# positions: mostly increasing runs (valid lists, long enough for the numpy path), with
# faults spliced in: repeats, steps back, values past n, negatives, bools, floats, huge ints
_POSITION = st.one_of(st.integers(-3, 70), st.integers(-2 ** 70, 2 ** 70), st.booleans(),
                      st.floats(allow_nan=True), st.just(None))


@st.composite
def _positions(draw):
    n = draw(st.integers(0, 60))
    rows = sorted(draw(st.sets(st.integers(0, max(n - 1, 0)), max_size=n))) if n else []
    for _ in range(draw(st.integers(0, 3))):
        at = draw(st.integers(0, len(rows)))
        rows.insert(at, draw(_POSITION))
    if rows and draw(st.booleans()):
        rows[draw(st.integers(0, len(rows) - 1))] = draw(_POSITION)
    return rows, draw(st.sampled_from([n, n + 1, max(n - 1, 0), 0, 2 ** 64]))


@settings(max_examples=400, deadline=None)
@given(_positions())
def test_the_vectorised_column_rows_check_refuses_exactly_what_the_reference_refuses(case):
    """``records._positions_fault`` (numpy over the list) gives the value-by-value reference's
    answer: the same first faulty index and the same reason, or no fault for the same lists."""
    from mrta_msgs_py.records import _positions_fault, _positions_fault_reference

    rows, n = case
    assert _positions_fault(rows, n) == _positions_fault_reference(rows, n)


@settings(max_examples=300, deadline=None)
@given(st.lists(_POSITION, max_size=40), st.integers(0, 80))
def test_the_totals_index_check_is_the_reference_check(idx, n):
    from mrta_msgs_py.records import _indices_below

    assert _indices_below(idx, n) == all(type(j) is int and 0 <= j < n for j in idx)


def test_a_long_column_rows_entry_is_refused_at_its_first_fault_by_the_decoder():
    """Through ``decode``: the numpy path (20+ positions) names the same index and reason as
    the short lists of the test above."""
    enc = FleetStateEncoder()
    states = _moving_fleet(30, 2)
    enc.encode(next(states))
    rec = next(states)
    delta = dict(enc.encode(rec), robot_columns=rows_to_columns(rec["robots"]), n_robots=30)
    delta.pop("column_rows", None)
    for rows, message in (([*range(20), 19, 25], r"column_rows\.soc\[20\]: positions must increase strictly "
                                                   r"\(19 then 19\)"),
                          ([*range(20), 30], r"column_rows\.soc\[20\]: position 30 is past the delta's 30 robots")):
        bad = copy.deepcopy(delta)
        bad["column_rows"] = {"soc": rows}
        bad["robot_columns"]["soc"] = [0.5] * len(rows)
        with pytest.raises(WireError, match=message):
            decode("fleet_state", json.dumps(bad))


def test_a_per_field_delta_that_leaves_out_an_added_robot_waits_for_a_keyframe():
    """An added robot must be in every column (the decoder has no value of its own for it):
    a column_rows entry without it is refused and the decoder waits for a keyframe."""
    enc, dec = FleetStateEncoder(), FleetStateDecoder()
    for step, rec in enumerate(_moving_fleet(3, 5)):
        out = decode("fleet_state", encode("fleet_state", enc.encode(rec)))
        if step < 4:
            assert dec.apply(out) is not None
    ids = out["robot_columns"]["id"]
    assert ids[-1] == rec["robots"][-1]["id"] and out["n_robots"] == 4  # the added robot, last
    rows = out.get("column_rows", {}).get("soc", list(range(len(ids))))
    out.setdefault("column_rows", {})["soc"] = rows[:-1]
    out["robot_columns"]["soc"] = out["robot_columns"]["soc"][:-1]
    assert dec.apply(decode("fleet_state", encode("fleet_state", out))) is None
    assert "column_rows.soc leaves out a robot the delta adds" in dec.reason
