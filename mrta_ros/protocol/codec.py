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

import numpy as np

from mrta_ros.core.config import ModelConfig
from mrta_ros.core.env import Observation, build_observation
from mrta_ros.core.kinematics import nearest_dock_distance
from mrta_ros.core.scenario import Scenario

__all__ = ["fleet_state_record", "lookahead_record", "observation_from_lookahead", "plan_view_from_lookahead",
           "scenario_from_fleet_state", "nearest_dock_m", "TASK_EVENTS"]

TASK_EVENTS = ("started", "picked_up", "delivered")



def _f(x) -> float:
    return float(x)



def fleet_state_record(fleet, *, robot_ids, task_ids, stamp: float, seq: int, applied: int,
                       done: bool = False, events=()) -> dict:
    """The ``fleet_state`` record of a ``SimFleet`` (duck-typed) at ``stamp`` [s].

    ``task_ids[i]`` names the fleet's task index i; ``events`` are SimFleet
    ``(time, event, robot, task)`` tuples to forward (only task events are
    kept). Free-state values are copied unrounded, so the receiver's
    :class:`RemoteFleet` holds bit-identical floats.
    """
    idle = fleet.idle(stamp)
    names = fleet.state_names()
    removed = getattr(fleet, "removed", None)
    vel = fleet.dyn.state[:, 2:4]
    pos = fleet.positions
    robots = []
    for j, rid in enumerate(robot_ids):
        q = fleet.jobs[j]
        head = q[0] if q else None
        rec = {"id": rid, "x": _f(pos[j, 0]), "y": _f(pos[j, 1]), "vx": _f(vel[j, 0]),
               "vy": _f(vel[j, 1]), "soc": min(1.0, max(0.0, _f(fleet.soc[j]))),
               "state": names[j],
               "queued": [task_ids[job.task] for job in list(q)[1:] if job.kind == "task"],
               "free_time": _f(fleet.free_time[j]), "free_x": _f(fleet.free_pos[j, 0]),
               "free_y": _f(fleet.free_pos[j, 1]), "free_soc": _f(fleet.free_soc[j]),
               "n_pending": int(fleet.n_pending[j]), "idle": bool(idle[j]),
               "failed": bool(fleet.failed[j]), "v_max": _f(fleet.v_max[j]), "a_max": _f(fleet.a_max[j])}
        if removed is not None and removed[j]:
            rec["removed"], rec["state"] = True, "removed"
        if head is not None and head.kind == "task":
            rec["task_id"] = task_ids[head.task]
        elif head is not None and head.kind == "charge":
            rec["dock"] = int(head.dock)
        robots.append(rec)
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
    nxt = fleet.next_event_after(stamp)
    rec = {"stamp": _f(stamp), "seq": int(seq), "applied": int(applied), "done": bool(done),
           "dt_s": _f(fleet.dt), "floor": [_f(v) for v in fleet.floor],
           "docks": [[_f(x), _f(y)] for x, y in fleet.dock_xy],
           "dock_free": [_f(v) for v in fleet.dock_free], "robots": robots,
           "totals": {"charges": int(fleet.charges), "distance_m": [_f(v) for v in fleet.distance_m],
                      "empty_m": [_f(v) for v in fleet.empty_m],
                      "task_time_s": [_f(v) for v in fleet.task_time_s]},
           "extra": fleet.extra_summary(), "events": out_events}
    if np.isfinite(nxt):
        rec["next_event"] = _f(nxt)
    return rec


def scenario_from_fleet_state(rec: dict, *, name: str = "requests") -> Scenario:
    """A task-less scenario (robots, docks, floor) from a fleet_state: the buffer's
    world when it serves requests only."""
    robots = rec["robots"]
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



def lookahead_record(env, obs: Observation, *, epoch: int, plan_view: bool = False) -> dict:
    """The ``lookahead`` record of the env's open epoch ``obs`` (real LA tasks only).

    ``plan_view``: also what the plan policy needs (:func:`plan_view_from_lookahead`): the
    tasks behind the LA, the docks' reservations and each robot's unstarted commitments."""
    s, f = env.scenario, env.fleet
    n_real = int(np.sum(obs.task_real))
    la = [int(i) for i in obs.la_tasks[:n_real]]
    tasks = [{"id": s.task_ids[i], "origin": [float(s.task_origin[i, 0]), float(s.task_origin[i, 1])],
              "destination": [float(s.task_dest[i, 0]), float(s.task_dest[i, 1])],
              "arrival": float(s.task_arrival[i]), "la_entry": float(env.la_entry[i]),
              "near_dock_m": env.near_dock_m(i)} for i in la]
    robots = [{"id": rid, "free_x": float(f.free_pos[j, 0]), "free_y": float(f.free_pos[j, 1]),
               "free_time": float(f.free_time[j]), "soc": float(f.free_soc[j]),
               "eligible": bool(obs.robot_ok[j]), "idle": bool(obs.idle[j]), "failed": bool(f.failed[j]),
               "n_pending": int(f.n_pending[j]), "v_max": float(f.v_max[j]), "a_max": float(f.a_max[j])}
              for j, rid in enumerate(s.robot_ids)]
    rec = {"epoch": int(epoch), "stamp": float(obs.now), "padded_to": int(env.cfg.la_length),
           "floor": [float(v) for v in s.floor], "tasks": tasks, "robots": robots,
           "elig": obs.elig[:n_real].tolist()}
    if plan_view:
        from mrta_ros.core.plan.engine import fleet_pending  # numba: only when planning

        rec["behind"] = [{"id": s.task_ids[i],
                          "origin": [float(s.task_origin[i, 0]), float(s.task_origin[i, 1])],
                          "destination": [float(s.task_dest[i, 0]), float(s.task_dest[i, 1])],
                          "arrival": float(s.task_arrival[i]), "near_dock_m": env.near_dock_m(i),
                          **({"la_entry": float(env.la_entry[i])} if np.isfinite(env.la_entry[i]) else {})}
                         for i in env.buffer[n_real:]]
        rec["docks"] = [[float(x), float(y), float(t)] for (x, y), t in zip(f.dock_xy, f.dock_free, strict=True)]
        for r, p in zip(robots, fleet_pending(f), strict=True):
            r["pending"] = p
    return rec


def plan_view_from_lookahead(rec: dict):
    """The plan policy's PlanView (core/plan/engine.py) of a lookahead record sent with
    ``plan_view`` (the same numbers as ``view_from_env`` of the buffer's env)."""
    from mrta_ros.core.plan.engine import PlanView  # numba: only when planning

    if "behind" not in rec or "docks" not in rec:
        raise ValueError("the plan policy needs the lookahead's behind / docks fields (start the "
                         "task_buffer with lookahead_buffer:=true; mrta-dispatcher --policy plan does)")
    tasks = rec["tasks"] + rec["behind"]
    robots = rec["robots"]
    n, m = len(tasks), len(robots)
    docks = np.array(rec["docks"], dtype=float).reshape(-1, 3)
    return PlanView(
        now=float(rec["stamp"]), ids=[t["id"] for t in tasks],
        origin=np.array([t["origin"] for t in tasks], dtype=float).reshape(n, 2),
        dest=np.array([t["destination"] for t in tasks], dtype=float).reshape(n, 2),
        near_dock_m=np.array([t["near_dock_m"] for t in tasks], dtype=float),
        la_entry=np.array([t.get("la_entry", np.nan) for t in tasks], dtype=float),
        free_time=np.array([r["free_time"] for r in robots], dtype=float),
        free_pos=np.array([[r["free_x"], r["free_y"]] for r in robots], dtype=float).reshape(m, 2),
        free_soc=np.array([r["soc"] for r in robots], dtype=float),
        v_max=np.array([r["v_max"] for r in robots], dtype=float),
        a_max=np.array([r["a_max"] for r in robots], dtype=float),
        failed=np.array([r["failed"] for r in robots], dtype=bool),
        pending=[list(r.get("pending", [])) for r in robots],
        dock_xy=docks[:, :2], dock_free=docks[:, 2])


def observation_from_lookahead(rec: dict, cfg: ModelConfig) -> Observation:
    """The Observation a decoded lookahead describes (``la_tasks`` = 0..n-1, padded).

    Calls ``build_observation`` with the same inputs the buffer's env used, so
    every pair matrix is bit-identical; only task indices are local. ``obs.behind`` (the
    tasks behind the LA, read by the "buf" feature layout) comes from the record's ``behind``
    (sent with lookahead_buffer), else it is None.
    """
    tasks, robots = rec["tasks"], rec["robots"]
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
    m = len(robots)
    return build_observation(
        now=float(rec["stamp"]), cfg=cfg, floor=rec.get("floor", [0.0, 0.0]), la_tasks=np.arange(n),
        origin=origin, dest=dest, la_entry=np.array([t["la_entry"] for t in tasks], dtype=float),
        near_dock_m=near,
        free_pos=np.array([[r["free_x"], r["free_y"]] for r in robots], dtype=float).reshape(m, 2),
        free_time=np.array([r["free_time"] for r in robots], dtype=float),
        free_soc=np.array([r["soc"] for r in robots], dtype=float),
        n_pending=np.array([r.get("n_pending", 0 if r["eligible"] else cfg.max_unstarted)
                            for r in robots], dtype=int),
        failed=np.array([r["failed"] for r in robots], dtype=bool),
        idle=np.array([r["idle"] for r in robots], dtype=bool),
        v_max=np.array([r.get("v_max", cfg.v_max_mps) for r in robots], dtype=float),
        a_max=np.array([r.get("a_max", cfg.a_max_mps2) for r in robots], dtype=float),
        behind=(np.array([t["origin"] + t["destination"] for t in rec["behind"]], dtype=float).reshape(-1, 4)
                if "behind" in rec else None))


def nearest_dock_m(dest, dock_xy) -> float:
    """Distance [m] from ``dest`` to the nearest dock (0 without docks)."""
    return float(nearest_dock_distance(np.asarray(dest, float), np.asarray(dock_xy, float)))
