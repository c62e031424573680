"""The task buffer's durable store (mrta_ros.protocol.store): sqlite in WAL mode.

Write, reopen, identical state; a transaction torn by an exception or by the
process being killed mid-way is never visible; exactly-once event keys.
"""
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mrta_ros.protocol.store import StoreError, TaskStore


def _fill(store):
    store.add_tasks([("t0", (1.0, 2.0), (3.0, 4.0), 0.0), ("t1", (5.5, 6.25), (7.0, 8.0), 1.5)], replayed=True)
    store.add_task("x/é", (0.1, 0.2), (0.3, 0.4), 2.0)
    with store.transaction():
        store.set_state("t0", "assigned", robot="r1")
        store.record_event("t0", "assigned", 3.0, "r1")
        store.set_la_entry("t0", 2.5)
        store.set_meta("epoch", 7)
        store.set_meta("snapshot", {"stamp": 3.0, "robots": [{"id": "r1", "x": 0.1, "y": 1e-300, "soc": 0.5}]})
    store.set_state("t0", "delivered", delivery_s=9.75)
    store.record_event("t0", "delivered", 9.75, "r1")


def test_write_reopen_identical(tmp_path):
    path = str(tmp_path / "s.sqlite")
    s = TaskStore(path)
    assert s.is_empty
    _fill(s)
    before = s.snapshot()
    s.close()
    s2 = TaskStore(path)
    assert s2.snapshot() == before
    assert not s2.is_empty
    t0 = s2.task("t0")
    assert (t0["state"], t0["robot"], t0["la_entry"], t0["delivery"]) == ("delivered", "r1", 2.5, 9.75)
    assert t0["origin"] == [1.0, 2.0] and t0["replayed"] and not s2.task("x/é")["replayed"]
    assert s2.meta("snapshot")["robots"][0]["y"] == 1e-300  # floats round-trip exactly
    assert s2.db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def test_duplicates_are_stored_once(tmp_path):
    s = TaskStore(str(tmp_path / "s.sqlite"))
    assert s.add_task("t0", (0, 0), (1, 1), 0.0)
    assert not s.add_task("t0", (9, 9), (9, 9), 5.0)  # an id is accepted once
    assert s.task("t0")["origin"] == [0.0, 0.0]
    assert s.record_event("t0", "delivered", 4.0, "r0")
    assert not s.record_event("t0", "delivered", 4.0, "r0")  # the same fleet event seen twice
    assert s.record_event("t0", "delivered", 5.0, "r0")  # a second genuine delivery shows
    assert len(s.events("delivered")) == 2


def test_bad_state_and_unknown_task_are_errors(tmp_path):
    s = TaskStore(str(tmp_path / "s.sqlite"))
    with pytest.raises(ValueError, match="task state 'lost'"):
        s.set_state("t0", "lost")
    with pytest.raises(KeyError, match="unknown task 't9'"):
        s.set_state("t9", "waiting")


def test_exception_inside_a_transaction_rolls_it_back(tmp_path):
    path = str(tmp_path / "s.sqlite")
    s = TaskStore(path)
    s.add_task("t0", (0, 0), (1, 1), 0.0)
    with pytest.raises(RuntimeError):
        with s.transaction():
            s.set_state("t0", "assigned", robot="r0")
            s.record_event("t0", "assigned", 1.0, "r0")
            s.set_meta("epoch", 1)
            raise RuntimeError("crash in the middle")
    s.close()
    s = TaskStore(path)
    assert s.task("t0")["state"] == "waiting" and s.events() == [] and s.meta("epoch") is None


def test_process_killed_mid_transaction_leaves_nothing_half_done(tmp_path):
    """A child writes half a transaction, then is SIGKILLed: after reopening, none of it is visible,
    while the transaction it committed before is."""
    path = str(tmp_path / "s.sqlite")
    code = textwrap.dedent(f"""
        import os, signal, sys
        sys.path.insert(0, {os.path.dirname(os.path.dirname(os.path.abspath(__file__)))!r})
        from mrta_ros.protocol.store import TaskStore
        s = TaskStore({path!r})
        with s.transaction():
            s.add_task("done", (0, 0), (1, 1), 0.0)
            s.set_meta("epoch", 1)
        with s.transaction():
            for i in range(500):
                s.add_task(f"t{{i}}", (i, 0), (1, i), float(i))
            s.set_state("done", "assigned", robot="r0")
            s.set_meta("epoch", 2)
            print("half", flush=True)
            os.kill(os.getpid(), signal.SIGKILL)
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == -signal.SIGKILL and "half" in proc.stdout, proc.stderr
    s = TaskStore(path)
    assert [t["id"] for t in s.tasks()] == ["done"]
    assert s.task("done")["state"] == "waiting" and s.meta("epoch") == 1


def test_damaged_file_is_refused_clearly(tmp_path):
    path = tmp_path / "junk.sqlite"
    path.write_bytes(b"this is not a database" * 100)
    with pytest.raises(StoreError, match="junk.sqlite"):
        TaskStore(str(path))


ops = st.lists(st.one_of(
    st.tuples(st.just("add"), st.sampled_from(["a", "b", "c", "d"]),
              st.floats(0, 100, allow_nan=False), st.floats(0, 1e6, allow_nan=False)),
    st.tuples(st.just("state"), st.sampled_from(["a", "b", "c", "d"]),
              st.sampled_from(["waiting", "assigned", "delivered", "cancelled"]), st.sampled_from(["r0", "r1"])),
    st.tuples(st.just("event"), st.sampled_from(["a", "b"]), st.sampled_from(["assigned", "delivered"]),
              st.floats(0, 1e6, allow_nan=False)),
    st.tuples(st.just("meta"), st.sampled_from(["k", "j"]), st.integers(-5, 5), st.booleans()),
), max_size=25)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(batches=st.lists(st.tuples(ops, st.booleans()), max_size=5))
def test_property_reopen_equals_committed_model(tmp_path, batches):
    """Random batches, each committed or aborted: the reopened store equals a model of the
    committed batches only."""
    path = str(tmp_path / f"p{abs(hash(str(batches)))}.sqlite")
    if os.path.exists(path):
        os.remove(path)
    s = TaskStore(path)
    model_tasks, model_events, model_meta = {}, set(), {}
    for batch, commit in batches:
        t, e, m = dict(model_tasks), set(model_events), dict(model_meta)
        try:
            with s.transaction():
                for op in batch:
                    if op[0] == "add":
                        s.add_task(op[1], (op[2], 0.0), (0.0, op[2]), op[3])
                        t.setdefault(op[1], ["waiting", ""])
                    elif op[0] == "state" and op[1] in t:
                        s.set_state(op[1], op[2], robot=op[3])
                        t[op[1]] = [op[2], op[3]]
                    elif op[0] == "event":
                        s.record_event(op[1], op[2], op[3], "r0")
                        e.add((op[1], op[2], op[3]))
                    elif op[0] == "meta":
                        s.set_meta(op[1], [op[2], op[3]])
                        m[op[1]] = [op[2], op[3]]
                if not commit:
                    raise KeyboardInterrupt  # any BaseException aborts the transaction
        except KeyboardInterrupt:
            continue
        model_tasks, model_events, model_meta = t, e, m
    s.close()
    s = TaskStore(path)
    assert {r["id"]: [r["state"], r["robot"]] for r in s.tasks()} == model_tasks
    assert {(r["task_id"], r["event"], r["stamp"]) for r in s.events()} == model_events
    assert s.all_meta() == model_meta
    s.close()
    assert sqlite3.connect(path).execute("PRAGMA integrity_check").fetchone()[0] == "ok"


# --- the fleet snapshot as the store keeps it (columns) -------------------------------------

_snap_robots = st.lists(st.fixed_dictionaries(
    {"id": st.text(min_size=1, max_size=6), "x": st.floats(-1e300, 1e300), "y": st.floats(-1e300, 1e300),
     "soc": st.floats(0.0, 1.0)},
    optional={"failed": st.booleans(), "removed": st.booleans()}), max_size=8)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(robots=_snap_robots, stamp=st.floats(0.0, 1e6), request=st.integers(0, 10**6))
def test_snapshot_columns_round_trip_through_the_store_exactly(tmp_path, robots, stamp, request):
    """rows -> columns -> store (JSON in sqlite) -> reopen -> rows is the identity to the bit,
    with ``failed`` / ``removed`` filled in as false where a robot had none (what the restore
    order always carried)."""
    from mrta_ros.protocol.buffer_session import snapshot_columns, snapshot_rows

    snap = {"stamp": stamp, "request": request, "robots": robots}
    stored = snapshot_columns(snap)
    assert "robots" not in stored and len(stored["robot_columns"]["id"]) == len(robots)
    path = str(tmp_path / f"snap{abs(hash(repr(snap)))}.sqlite")
    if os.path.exists(path):
        os.remove(path)
    s = TaskStore(path)
    s.set_meta("fleet_snapshot", stored)
    s.close()
    back = snapshot_rows(TaskStore(path).meta("fleet_snapshot"))
    want = dict(snap, robots=[{"failed": False, "removed": False, **r} for r in robots])
    assert back == want
    assert [[float.hex(r[k]) for k in ("x", "y", "soc")] for r in back["robots"]] == \
        [[float.hex(r[k]) for k in ("x", "y", "soc")] for r in robots]


def test_snapshot_rows_reads_the_older_rows_form_and_refuses_missing_columns():
    from mrta_ros.protocol.buffer_session import snapshot_rows

    old = {"stamp": 3.0, "robots": [{"id": "r1", "x": 0.1, "y": 2.0, "soc": 0.5, "failed": False}]}
    assert snapshot_rows(old) is old and snapshot_rows(None) is None
    with pytest.raises(KeyError, match="soc, removed"):
        snapshot_rows({"stamp": 1.0, "robot_columns": {"id": ["r1"], "x": [0.0], "y": [0.0], "failed": [False]}})


def test_buffer_session_stores_the_snapshot_its_restore_order_sends():
    """At every state of a lockstep run (fleet states through the delta codec, as in the
    graph), the stored columns read back equal the rows ``BufferSession.snapshot`` gives a
    restore order, and a changed fleet changes what is stored."""
    import copy

    from mrta_msgs_py.records import decode, encode
    from mrta_ros.core.config import ModelConfig
    from mrta_ros.core.env import DispatchEnv
    from mrta_ros.core.scenario import generate_scenario
    from mrta_ros.protocol.buffer_session import BufferSession, snapshot_rows
    from mrta_ros.protocol.codec import observation_from_lookahead
    from mrta_ros.protocol.delta import FleetStateDecoder, FleetStateEncoder, LookaheadDecoder
    from mrta_ros.protocol.remote_fleet import RemoteFleet
    from sim_node.fleet import SimFleet
    from sim_node.session import SimSession

    cfg = ModelConfig()
    sc = generate_scenario(dist="uniform", n_tasks=12, n_robots=5, seed=3)
    sim_sc = copy.deepcopy(sc)
    sim = SimSession(SimFleet(sim_sc, cfg), sim_sc.robot_ids, sim_sc.task_ids, lockstep=True)
    buf = BufferSession(DispatchEnv(copy.deepcopy(sc), cfg, fleet=RemoteFleet), lockstep=True)
    enc, dec, dec_la = FleetStateEncoder(), FleetStateDecoder(), LookaheadDecoder()
    queue, seen, states = [("fleet_state", sim.state())], [], 0
    while queue and states < 200:
        kind, rec = queue.pop(0)
        if kind == "fleet_state":
            rec = dec.apply(decode(kind, encode(kind, enc.encode(rec))))
            out = buf.on_fleet_state(rec)
            states += 1
            stored = buf.stored_snapshot()
            assert snapshot_rows(stored) == buf.snapshot
            seen.append(stored)
        elif kind == "step_done":
            out = [("fleet_state", sim.on_step(rec))]
        elif kind == "assignment":
            out = [("fleet_state", sim.on_assignment(rec))]
        elif kind == "lookahead":
            table = dec_la.apply(rec)
            obs = observation_from_lookahead(rec, cfg, table)
            slot = int(np.flatnonzero(obs.task_real)[0])
            robot = int(np.flatnonzero(obs.elig[slot])[0])
            out = buf.on_selection({"epoch": rec["epoch"], "slot": slot, "task_id": rec["tasks"][slot]["id"],
                                    "robot_id": table.ids[robot], "policy": "test"})
        else:
            out = []
        queue.extend(out)
    assert states > 20 and seen[0] != seen[-1]  # the robots moved: the stored value changed with them


_meta_leaf = st.one_of(st.none(), st.booleans(), st.integers(-(2**70), 2**70), st.floats(), st.text(max_size=6),
                       st.just("\ud800"), st.just("é:😀"))
_meta_value = st.recursive(_meta_leaf, lambda inner: st.lists(inner, max_size=5)
                           | st.dictionaries(st.text(max_size=4), inner, max_size=4), max_leaves=30)


@settings(max_examples=200, deadline=None)
@given(value=_meta_value)
def test_property_meta_values_read_back_to_the_bit_or_are_refused_as_before(value):
    """A meta value (``set_meta``: orjson for plain finite values, else the stdlib) reads back
    with ``json.loads`` exactly, floats to the bit; NaN / inf are refused with the stdlib's
    ValueError, as before orjson."""
    import json
    import math
    import struct

    from mrta_msgs_py.records import dumps_plain

    def finite(v):
        if isinstance(v, float):
            return math.isfinite(v)
        if isinstance(v, list):
            return all(map(finite, v))
        if isinstance(v, dict):
            return all(map(finite, v.values()))
        return True

    def bits(v):
        if isinstance(v, float):
            return ("f", struct.pack("<d", v))
        if isinstance(v, list):
            return [bits(x) for x in v]
        if isinstance(v, dict):
            return sorted((k, bits(x)) for k, x in v.items())
        return (type(v).__name__, v)

    if not finite(value):
        with pytest.raises(ValueError, match="Out of range float values are not JSON compliant"):
            dumps_plain(value)
        return
    text = dumps_plain(value)
    assert bits(json.loads(text)) == bits(value)
    if isinstance(value, dict):
        assert list(json.loads(text)) == sorted(value)  # keys sorted
