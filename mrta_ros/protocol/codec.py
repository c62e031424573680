"""The distributed dispatch loop's codecs: fleet_state <-> fleet proxy, env <-> lookahead.

Pure Python + numpy (no rclpy), so every piece is unit-tested without a graph.

The offline loop (``mrta_ros.core.env.DispatchEnv`` driving a ``SimFleet``)::

    fleet.start(0)
    repeat: r = env.poll()
        Observation -> slot = choose_task(obs); robot = choose_robot(obs, slot); env.commit(slot, robot)
        float t     -> now = fleet.advance(now, t)
        None        -> fleet.finish(); stop

is split over processes: the fleet_sim hosts the ``SimFleet`` and publishes
:func:`fleet_state_record` after every change; the task_buffer hosts the
``DispatchEnv`` whose fleet is a :class:`RemoteFleet` rebuilt from those
records (every float travels as JSON ``repr`` and comes back bit-identical),
so ``env.poll()`` there computes exactly what it computes offline. The
planner and executor rebuild the Observation from :func:`lookahead_record`
with :func:`observation_from_lookahead`, which calls the same pure
``build_observation`` the environment calls.

What the buffer's env asks of its fleet, and where the proxy gets it:

=====================  =====================================================
``free_pos/time/soc``  fleet_state robots[j].free_x, free_y, free_time, free_soc
``n_pending, failed``  robots[j].n_pending, failed
``idle(now)``          robots[j].idle (= SimFleet.idle(now) at the state's stamp)
``v_max, a_max``       robots[j].v_max, a_max
``next_event_after``   SimFleet's rule on the above, with dt_s from the record
``commit(...)``        SimFleet's decision-time estimates from the free-state;
                       the order is queued (:meth:`RemoteFleet.pop_orders`)
``plan_charge(...)``   queued as a ``charge`` order
per-task realised      events (started + start point, picked_up, delivered)
totals, extra          totals / extra (charges, distance, SimFleet.extra_summary())
=====================  =====================================================
"""
from __future__ import annotations

import itertools

import numpy as np

from mrta_msgs_py.records import columns_to_rows, robot_columns, robot_rows
from mrta_ros.core.config import ModelConfig
from mrta_ros.core.env import Observation, build_observation
from mrta_ros.core.kinematics import nearest_dock_distance
from mrta_ros.core.scenario import Scenario

__all__ = ["fleet_state_record", "fleet_state_record_reference",
           "lookahead_record", "lookahead_columns", "robot_dicts", "robot_column_lists",
           "elig_bits", "elig_from_bits", "LA_ROBOT_FIELDS", "observation_from_lookahead", "plan_view_from_lookahead",
           "scenario_from_fleet_state", "nearest_dock_m", "TASK_EVENTS"]

TASK_EVENTS = ("started", "picked_up", "delivered")



def _f(x) -> float:
    return float(x)



def fleet_state_record(fleet, *, robot_ids, task_ids, stamp: float, seq: int, applied: int,
                       done: bool = False, events=(), arrays: dict | None = None) -> dict:
    """The ``fleet_state`` record of a ``SimFleet`` (duck-typed) at ``stamp`` [s].

    ``task_ids[i]`` names the fleet's task index i; ``events`` are SimFleet
    ``(time, event, robot, task)`` tuples to forward (only task events are
    kept). Free-state values are copied unrounded, so the receiver's
    :class:`RemoteFleet` holds bit-identical floats.

    ``arrays`` (a dict, filled here): the record's float robot columns
    (``protocol.delta._FLEET_FLOATS``) as float64 arrays of their own (copies), each equal to
    ``numpy.array(rec["robot_columns"][k], dtype=float)`` to the bit (``tolist`` gives the
    array's own floats), and ``idle`` / ``failed`` (bool) and ``n_pending`` (int64) arrays
    whose ``tolist()`` are those columns: what ``FleetStateEncoder.encode(rec, arrays=...)``
    diffs without converting the lists back.

    The same record, to the bit, as :func:`fleet_state_record_reference` (the value-by-value
    version); only the per-robot job lists are read differently: the robots with work are
    found by ``len`` in C, and only they are visited (at 1000 robots the job-list loop was
    ~1 ms of the ~1.2 ms per state).
    """
    idle_all = np.asarray(fleet.idle(stamp), dtype=bool)
    idle = idle_all.tolist()
    names = fleet.state_names()
    removed = getattr(fleet, "removed", None)
    n = len(robot_ids)
    pos = np.array(fleet.positions[:n], dtype=float)
    vel = np.array(fleet.dyn.state[:n, 2:4], dtype=float)
    f_arr = {"x": pos[:, 0].copy(), "y": pos[:, 1].copy(), "vx": vel[:, 0].copy(), "vy": vel[:, 1].copy(),
             "soc": np.clip(np.asarray(fleet.soc[:n], dtype=float), 0.0, 1.0),
             "free_time": np.array(fleet.free_time[:n], dtype=float),
             "free_x": np.array(fleet.free_pos[:n, 0], dtype=float),
             "free_y": np.array(fleet.free_pos[:n, 1], dtype=float),
             "free_soc": np.array(fleet.free_soc[:n], dtype=float),
             "v_max": np.array(fleet.v_max[:n], dtype=float), "a_max": np.array(fleet.a_max[:n], dtype=float)}
    lists = {k: v.tolist() for k, v in f_arr.items()}
    pend_arr = np.asarray(fleet.n_pending[:n]).astype(np.int64)
    failed_arr = np.array(fleet.failed[:n], dtype=bool)
    idle_arr = idle_all[:n].copy()
    if arrays is not None:
        arrays.clear()
        arrays.update(f_arr, n_pending=pend_arr, failed=failed_arr, idle=idle_arr)
    pend = pend_arr.tolist()
    failed = failed_arr.tolist()
    gone = np.asarray(removed[:n], dtype=bool).tolist() if removed is not None else [False] * n
    # The robots as columns (``robot_columns``, docs/topics.md): no object per robot; only the
    # plan heads and queues need the robots' job lists, and only those with work.
    state, task_id, dock = list(names[:n]), [None] * n, [None] * n
    # Robots with nothing queued share one empty list (of this record; a record is read, never
    # changed in place, by the delta encoder and the codec): 1000 fresh lists per state were
    # most of the objects Python's cyclic collector had to track and scan at every state.
    queued = [[]] * n
    jobs = fleet.jobs[:n]
    lens = np.fromiter(map(len, jobs), dtype=np.intp, count=len(jobs))
    for j in np.flatnonzero(lens).tolist():
        q = jobs[j]
        head = q[0]
        kind = head.kind
        if kind == "task":
            task_id[j] = task_ids[head.task]
        elif kind == "charge":
            dock[j] = int(head.dock)
        if len(q) > 1:
            queued[j] = [task_ids[job.task] for job in itertools.islice(q, 1, None) if job.kind == "task"]
    gone_col = [True if g else None for g in gone]
    for j in np.flatnonzero(gone).tolist():
        state[j] = "removed"
    robots = {"id": list(robot_ids), "x": lists["x"], "y": lists["y"], "vx": lists["vx"], "vy": lists["vy"],
              "soc": lists["soc"], "state": state, "queued": queued, "free_time": lists["free_time"],
              "free_x": lists["free_x"], "free_y": lists["free_y"], "free_soc": lists["free_soc"], "n_pending": pend,
              "idle": idle[:n], "failed": failed, "v_max": lists["v_max"], "a_max": lists["a_max"],
              "removed": gone_col, "task_id": task_id, "dock": dock}
    return _record(fleet, robots, stamp=stamp, seq=seq, applied=applied, done=done,
                   events=_task_events(fleet, task_ids, robot_ids, events))


def _record(fleet, robots: dict, *, stamp: float, seq: int, applied: int, done: bool, events: list) -> dict:
    """The ``fleet_state`` record around its ``robot_columns`` ``robots``: the header, the
    docks, the fleet's totals and extras, the task ``events`` and the next event's time."""
    rec = {"stamp": _f(stamp), "seq": int(seq), "applied": int(applied), "done": bool(done),
           "dt_s": _f(fleet.dt), "floor": [_f(v) for v in fleet.floor],
           "docks": [[_f(x), _f(y)] for x, y in fleet.dock_xy],
           "dock_free": [_f(v) for v in fleet.dock_free], "robot_columns": robots,
           "totals": {"charges": int(fleet.charges),
                      "distance_m": np.asarray(fleet.distance_m, dtype=float).tolist(),
                      "empty_m": np.asarray(fleet.empty_m, dtype=float).tolist(),
                      "task_time_s": np.asarray(fleet.task_time_s, dtype=float).tolist()},
           "extra": fleet.extra_summary(), "events": events}
    nxt = fleet.next_event_after(stamp)
    if np.isfinite(nxt):
        rec["next_event"] = _f(nxt)
    return rec


def _task_events(fleet, task_ids, robot_ids, events) -> list:
    """The record's ``events``: the task events of ``events`` whose time is still set."""
    out_events = []
    for _, event, j, task in events:
        if event not in TASK_EVENTS or task < 0:
            continue
        t_ev = {"started": fleet.exec_start, "picked_up": fleet.pickup_time,
                "delivered": fleet.delivery_time}[event][task]
        if not np.isfinite(t_ev):
            continue  # the task was given back (robot failed / cancelled) within this state's window
        ev = {"event": event, "task_id": task_ids[task], "robot_id": robot_ids[j]}
        if event == "started":
            ev["stamp"] = _f(fleet.exec_start[task])
            ev["start"] = [_f(fleet.start_pos[task, 0]), _f(fleet.start_pos[task, 1])]
        elif event == "picked_up":
            ev["stamp"] = _f(fleet.pickup_time[task])
        else:
            ev["stamp"] = _f(fleet.delivery_time[task])
        out_events.append(ev)
    return out_events


def fleet_state_record_reference(fleet, *, robot_ids, task_ids, stamp: float, seq: int, applied: int,
                                 done: bool = False, events=()) -> dict:
    """:func:`fleet_state_record` as it was written first, value by value: the oracle the
    fast path is held to (``test_remote_fleet.py``: equal to the bit on every state of runs).

    The ``fleet_state`` record of a ``SimFleet`` (duck-typed) at ``stamp`` [s].

    ``task_ids[i]`` names the fleet's task index i; ``events`` are SimFleet
    ``(time, event, robot, task)`` tuples to forward (only task events are
    kept). Free-state values are copied unrounded, so the receiver's
    :class:`RemoteFleet` holds bit-identical floats.
    """
    idle = np.asarray(fleet.idle(stamp), dtype=bool).tolist()
    names = fleet.state_names()
    removed = getattr(fleet, "removed", None)
    n = len(robot_ids)
    # Columns as Python floats at once (``tolist`` gives the same floats as ``float(x)``).
    x, y = fleet.positions[:n, 0].tolist(), fleet.positions[:n, 1].tolist()
    vx, vy = fleet.dyn.state[:n, 2].tolist(), fleet.dyn.state[:n, 3].tolist()
    soc = np.clip(np.asarray(fleet.soc[:n], dtype=float), 0.0, 1.0).tolist()
    ft, fs = np.asarray(fleet.free_time[:n], dtype=float).tolist(), np.asarray(fleet.free_soc[:n], dtype=float).tolist()
    fx, fy = fleet.free_pos[:n, 0].tolist(), fleet.free_pos[:n, 1].tolist()
    pend = np.asarray(fleet.n_pending[:n]).astype(int).tolist()
    failed = np.asarray(fleet.failed[:n], dtype=bool).tolist()
    vmax, amax = np.asarray(fleet.v_max[:n], dtype=float).tolist(), np.asarray(fleet.a_max[:n], dtype=float).tolist()
    gone = np.asarray(removed[:n], dtype=bool).tolist() if removed is not None else [False] * n
    # The robots as columns (``robot_columns``, docs/topics.md): no object per robot; only the
    # plan heads and queues need a pass over the robots' job lists.
    state, queued, task_id, dock = list(names[:n]), [], [None] * n, [None] * n
    for j, q in enumerate(fleet.jobs[:n]):
        queued.append([task_ids[job.task] for job in list(q)[1:] if job.kind == "task"] if len(q) > 1 else [])
        if q:
            head = q[0]
            if head.kind == "task":
                task_id[j] = task_ids[head.task]
            elif head.kind == "charge":
                dock[j] = int(head.dock)
    gone_col = [True if g else None for g in gone]
    for j in np.flatnonzero(gone).tolist():
        state[j] = "removed"
    robots = {"id": list(robot_ids), "x": x, "y": y, "vx": vx, "vy": vy, "soc": soc, "state": state,
              "queued": queued, "free_time": ft, "free_x": fx, "free_y": fy, "free_soc": fs, "n_pending": pend,
              "idle": idle[:n], "failed": failed, "v_max": vmax, "a_max": amax, "removed": gone_col,
              "task_id": task_id, "dock": dock}
    # The record's envelope and its task events are the fast path's own (:func:`_record`,
    # :func:`_task_events`): the fast path changed only how the robot columns are built.
    return _record(fleet, robots, stamp=stamp, seq=seq, applied=applied, done=done,
                   events=_task_events(fleet, task_ids, robot_ids, events))


def scenario_from_fleet_state(rec: dict, *, name: str = "requests") -> Scenario:
    """A task-less scenario (robots, docks, floor) from a fleet_state: the buffer's
    world when it serves requests only."""
    robots = robot_rows(rec)
    n = len(robots)
    docks = rec.get("docks", [])
    return Scenario(
        floor=tuple(rec["floor"]), robot_ids=[r["id"] for r in robots],
        robot_xy=np.array([[r["x"], r["y"]] for r in robots], dtype=float).reshape(n, 2),
        robot_soc=np.array([r["soc"] for r in robots], dtype=float),
        robot_v_max=np.array([r.get("v_max", np.nan) for r in robots], dtype=float),
        robot_a_max=np.array([r.get("a_max", np.nan) for r in robots], dtype=float),
        robot_radius=np.full(n, np.nan), dock_ids=[f"d{k}" for k in range(len(docks))],
        dock_xy=np.array(docks, dtype=float).reshape(-1, 2), task_ids=[],
        task_arrival=np.zeros(0), task_origin=np.zeros((0, 2)), task_dest=np.zeros((0, 2)),
        name=name)



#: The per-robot fields of a lookahead record, in the order of :func:`lookahead_columns`.
LA_ROBOT_FIELDS = ("free_x", "free_y", "free_time", "soc", "eligible", "idle", "failed", "n_pending",
                   "v_max", "a_max")


def lookahead_columns(env, obs: Observation) -> dict:
    """The lookahead's per-robot fields as columns (one numpy array per field of
    ``LA_ROBOT_FIELDS``, one entry per robot the env knows): what :func:`lookahead_record`
    writes per robot, computed without a Python loop (``protocol.delta`` compares them)."""
    f, n = env.fleet, len(env.scenario.robot_ids)
    return {"free_x": np.array(f.free_pos[:n, 0], dtype=float), "free_y": np.array(f.free_pos[:n, 1], dtype=float),
            "free_time": np.array(f.free_time[:n], dtype=float), "soc": np.array(f.free_soc[:n], dtype=float),
            "eligible": np.array(obs.robot_ok[:n], dtype=bool), "idle": np.array(obs.idle[:n], dtype=bool),
            "failed": np.array(f.failed[:n], dtype=bool), "n_pending": np.array(f.n_pending[:n], dtype=int),
            "v_max": np.array(f.v_max[:n], dtype=float), "a_max": np.array(f.a_max[:n], dtype=float)}


def robot_dicts(ids, cols: dict, rows=None) -> list:
    """The lookahead's robot objects of ``rows`` (robot indices; None = all) from
    :func:`lookahead_columns`; ``tolist`` gives the same Python floats as ``float(x)``."""
    return columns_to_rows(robot_column_lists(ids, cols, rows))


def robot_column_lists(ids, cols: dict, rows=None) -> dict:
    """The lookahead's ``robot_columns`` of ``rows`` (robot indices; None = all) from
    :func:`lookahead_columns`: ``id`` and one list per ``LA_ROBOT_FIELDS``."""
    if rows is None:
        return {"id": list(ids), **{k: np.asarray(cols[k]).tolist() for k in LA_ROBOT_FIELDS}}
    rows = np.asarray(rows, dtype=int)
    return {"id": [ids[j] for j in rows.tolist()], **{k: np.asarray(cols[k])[rows].tolist() for k in LA_ROBOT_FIELDS}}


def elig_bits(elig: np.ndarray) -> list:
    """``elig`` rows (bool, one column per robot) as hex strings: bit j of a row is
    ``(byte[j // 8] >> (j % 8)) & 1`` (``numpy.packbits(..., bitorder="little")``)."""
    packed = np.packbits(np.asarray(elig, dtype=bool).reshape(len(elig), -1), axis=1, bitorder="little")
    return [row.tobytes().hex() for row in packed]


def elig_from_bits(rows: list, n_robots: int) -> np.ndarray:
    """Inverse of :func:`elig_bits`: a (len(rows), n_robots) bool array."""
    if not rows:
        return np.zeros((0, n_robots), dtype=bool)
    raw = np.frombuffer(bytes.fromhex("".join(rows)), dtype=np.uint8).reshape(len(rows), -1)
    return np.unpackbits(raw, axis=1, count=n_robots, bitorder="little").astype(bool)


def lookahead_record(env, obs: Observation, *, epoch: int, plan_view: bool = False, columns=None,
                     rows=None, behind_max: int = 0) -> dict:
    """The ``lookahead`` record of the env's open epoch ``obs`` (real LA tasks only).

    ``plan_view``: also what the plan policy needs (:func:`plan_view_from_lookahead`): the
    tasks behind the LA, the docks' reservations and each robot's unstarted commitments.
    ``rows`` (robot indices, a delta record of ``protocol.delta.LookaheadEncoder``): only
    those robots, and ``elig`` as ``elig_bits`` (one hex string per LA task, every robot);
    ``columns``: :func:`lookahead_columns`, if already computed. ``behind_max`` > 0: only the
    first that many tasks behind the LA (what a "next" / "nextt" checkpoint reads)."""
    s, f = env.scenario, env.fleet
    n_real = int(np.sum(obs.task_real))
    la = [int(i) for i in obs.la_tasks[:n_real]]
    tasks = [{"id": s.task_ids[i], "origin": [float(s.task_origin[i, 0]), float(s.task_origin[i, 1])],
              "destination": [float(s.task_dest[i, 0]), float(s.task_dest[i, 1])],
              "arrival": float(s.task_arrival[i]), "la_entry": float(env.la_entry[i]),
              "near_dock_m": env.near_dock_m(i)} for i in la]
    cols = lookahead_columns(env, obs) if columns is None else columns
    robots = robot_column_lists(s.robot_ids, cols, rows)
    rec = {"epoch": int(epoch), "stamp": float(obs.now), "padded_to": int(env.cfg.la_length),
           "floor": [float(v) for v in s.floor], "tasks": tasks, "robot_columns": robots}
    if rows is None:
        rec["elig"] = obs.elig[:n_real].tolist()
    else:
        rec["elig_bits"] = elig_bits(obs.elig[:n_real])
        rec["n_robots"] = len(s.robot_ids)
    if plan_view:
        if rows is not None:
            raise ValueError("a plan-view lookahead is always a keyframe (every robot's pending list)")
        from mrta_ros.core.plan.engine import fleet_pending  # numba: only when planning

        rec["behind"] = [{"id": s.task_ids[i],
                          "origin": [float(s.task_origin[i, 0]), float(s.task_origin[i, 1])],
                          "destination": [float(s.task_dest[i, 0]), float(s.task_dest[i, 1])],
                          "arrival": float(s.task_arrival[i]), "near_dock_m": env.near_dock_m(i),
                          **({"la_entry": float(env.la_entry[i])} if np.isfinite(env.la_entry[i]) else {})}
                         for i in (env.buffer[n_real:n_real + behind_max] if behind_max > 0 else env.buffer[n_real:])]
        rec["docks"] = [[float(x), float(y), float(t)] for (x, y), t in zip(f.dock_xy, f.dock_free, strict=True)]
        robots["pending"] = [list(p) for p in fleet_pending(f)]
        if len(robots["pending"]) != len(robots["id"]):
            raise ValueError(f"fleet_pending gave {len(robots['pending'])} lists for {len(robots['id'])} robots")
    return rec


def plan_view_from_lookahead(rec: dict):
    """The plan policy's PlanView (core/plan/engine.py) of a lookahead record sent with
    ``plan_view`` (the same numbers as ``view_from_env`` of the buffer's env)."""
    from mrta_ros.core.plan.engine import PlanView  # numba: only when planning

    if "behind" not in rec or "docks" not in rec:
        raise ValueError("the plan policy needs the lookahead's behind / docks fields (start the "
                         "task_buffer with lookahead_buffer:=true; mrta-dispatcher --policy plan does)")
    tasks = rec["tasks"] + rec["behind"]
    robots = robot_columns(rec)
    m = len(robots["id"])
    n = len(tasks)
    docks = np.array(rec["docks"], dtype=float).reshape(-1, 3)
    return PlanView(
        now=float(rec["stamp"]), ids=[t["id"] for t in tasks],
        origin=np.array([t["origin"] for t in tasks], dtype=float).reshape(n, 2),
        dest=np.array([t["destination"] for t in tasks], dtype=float).reshape(n, 2),
        near_dock_m=np.array([t["near_dock_m"] for t in tasks], dtype=float),
        la_entry=np.array([t.get("la_entry", np.nan) for t in tasks], dtype=float),
        free_time=np.array(robots["free_time"], dtype=float),
        free_pos=np.column_stack([np.array(robots["free_x"], dtype=float),
                                  np.array(robots["free_y"], dtype=float)]).reshape(m, 2),
        free_soc=np.array(robots["soc"], dtype=float),
        v_max=np.array(robots["v_max"], dtype=float),
        a_max=np.array(robots["a_max"], dtype=float),
        failed=np.array(robots["failed"], dtype=bool),
        pending=[list(p or []) for p in robots.get("pending", [None] * m)],
        dock_xy=docks[:, :2], dock_free=docks[:, 2])


def observation_from_lookahead(rec: dict, cfg: ModelConfig, table=None) -> Observation:
    """The Observation a decoded lookahead describes (``la_tasks`` = 0..n-1, padded).

    Calls ``build_observation`` with the same inputs the buffer's env used, so
    every pair matrix is bit-identical; only task indices are local. ``table``: the
    robots as a ``protocol.delta.RobotTable`` (what a ``LookaheadDecoder`` holds after
    this record, keyframe or delta); without it they are read from ``rec["robots"]``
    (then the record must be a keyframe: every robot). ``obs.behind`` (the tasks
    behind the LA, read by the "buf" feature layout) comes from the record's ``behind`` (sent
    with lookahead_buffer), else it is None.
    """
    tasks = rec["tasks"]
    n = len(tasks)
    if n == 0:
        raise ValueError("lookahead has no tasks: not a decision epoch")
    if rec["padded_to"] != cfg.la_length:
        raise ValueError(f"lookahead padded_to={rec['padded_to']} but this node's model config has "
                         f"la_length={cfg.la_length}: the nodes were started with different model configs")
    origin = np.array([t["origin"] for t in tasks], dtype=float)
    dest = np.array([t["destination"] for t in tasks], dtype=float)
    if all("near_dock_m" in t for t in tasks):
        near = np.array([t["near_dock_m"] for t in tasks], dtype=float)
    else:
        raise ValueError("lookahead tasks lack near_dock_m (needed for the battery rule)")
    if table is None:
        if "base" in rec:
            raise ValueError(f"lookahead frame {rec.get('frame')} is a delta (of frame {rec['base']}): "
                             "its robots are only the changed ones; decode it with protocol.delta.LookaheadDecoder")
        from .delta import RobotTable

        table = RobotTable.from_record(rec)
    c = table.observation_inputs(cfg)
    return build_observation(
        now=float(rec["stamp"]), cfg=cfg, floor=rec.get("floor", [0.0, 0.0]), la_tasks=np.arange(n),
        origin=origin, dest=dest, la_entry=np.array([t["la_entry"] for t in tasks], dtype=float),
        near_dock_m=near, **c,
        behind=(np.array([t["origin"] + t["destination"] for t in rec["behind"]], dtype=float).reshape(-1, 4)
                if "behind" in rec else None))


def nearest_dock_m(dest, dock_xy) -> float:
    """Distance [m] from ``dest`` to the nearest dock (0 without docks)."""
    return float(nearest_dock_distance(np.asarray(dest, float), np.asarray(dock_xy, float)))
