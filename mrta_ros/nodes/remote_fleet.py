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
from mrta_ros.core.env import Observation, build_observation, init_fleet_records
from mrta_ros.core.kinematics import distance, nearest_dock_distance
from mrta_ros.core.scenario import Scenario
from sim_node.fleet import next_busy_event

__all__ = ["RemoteFleet", "NeedFleet", "fleet_state_record", "lookahead_record", "observation_from_lookahead",
           "plan_view_from_lookahead",
           "scenario_from_fleet_state", "TASK_EVENTS", "FAULT_COMMANDS"]

#: Fault orders the task buffer sends the fleet (with a seq); the fleet answers with
#: the tasks it gives back (fleet_state ``answer``).
FAULT_COMMANDS = ("fail", "recover", "add", "remove", "withdraw")


class NeedFleet(Exception):
    """A :class:`RemoteFleet` fault method has no answer from the real fleet yet.

    ``DispatchEnv.apply_fault`` / ``cancel`` call the fleet (``fail``, ``remove``,
    ``withdraw``, ...) before changing anything, so the caller can catch this, send
    ``order`` to the fleet, and apply the same fault again once the fleet's answer
    (the tasks it gives back) is loaded with :meth:`RemoteFleet.set_answer`.
    """

    def __init__(self, order: dict):
        super().__init__(f"fleet order {order['command']!r} needs the fleet's answer")
        self.order = order

#: SimFleet event names that carry a task and are forwarded to the buffer.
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


class RemoteFleet:
    """The fleet interface of ``KinematicFleet`` / ``SimFleet``, backed by fleet_state records.

    Built by ``DispatchEnv`` as ``RemoteFleet(scenario, cfg)``; ``update(rec)``
    loads a record. ``commit`` and ``plan_charge`` return / do what SimFleet
    would at decision time and queue an *order* (``pop_orders()``) for the
    real fleet; until the fleet's echo arrives the proxy is stale and the
    caller must not poll (``awaiting`` tells). ``advance`` and ``finish`` are
    the simulator's job and raise here.
    """

    def __init__(self, scenario: Scenario, cfg: ModelConfig):
        self.cfg = cfg
        self.scenario = scenario
        n, m = scenario.n_robots, scenario.n_tasks
        self.robot_ids = list(scenario.robot_ids)
        self._robot_index = {rid: j for j, rid in enumerate(self.robot_ids)}
        from mrta_ros.core.env import robot_limits

        self.v_max, self.a_max, self.radius = robot_limits(scenario, cfg)
        self.free_time = np.zeros(n)
        self.free_pos = scenario.robot_xy.astype(float).copy()
        self.free_soc = scenario.robot_soc.astype(float).copy()
        self.n_pending = np.zeros(n, dtype=int)
        self.failed = np.zeros(n, dtype=bool)
        self.removed = np.zeros(n, dtype=bool)
        self._idle = np.ones(n, dtype=bool)
        self.dock_xy = scenario.dock_xy.astype(float)
        self.dock_free = np.zeros(len(self.dock_xy))  # the simulator's reservation ledger
        self.dt = 0.05
        init_fleet_records(self, n, m)
        self.extra: dict = {}
        self.now = 0.0
        self.seq = -1
        self.applied = -1
        self.done = False
        self.states: list = ["idle"] * n
        self._orders: list = []
        self.awaiting = False
        self._xy = scenario.robot_xy.astype(float).copy()
        self._answer = None
        self.index_of = None  # task id -> env task index (set by BufferSession)

    # --- loading records ---------------------------------------------------------------
    def update(self, rec: dict, index_of=None) -> list:
        """Load a decoded fleet_state record; returns its task events (dicts).

        ``index_of(task_id)`` maps task ids to the env's task indices (for the
        per-task realised arrays); events of unknown tasks raise KeyError.
        """
        robots = rec["robots"]
        ids = [r["id"] for r in robots]
        if ids != self.robot_ids:
            if len(ids) <= len(self.robot_ids) or ids[:len(self.robot_ids)] != self.robot_ids:
                raise ValueError(f"fleet_state robots {ids} differ from the buffer's {self.robot_ids}")
            for rid in ids[len(self.robot_ids):]:  # robots added: the fleet only ever grows
                self._robot_index[rid] = len(self.robot_ids)
                self.robot_ids.append(rid)
        self._xy = np.array([[r["x"], r["y"]] for r in robots], dtype=float).reshape(-1, 2)
        self.free_time = np.array([r["free_time"] for r in robots], dtype=float)
        self.free_pos = np.array([[r["free_x"], r["free_y"]] for r in robots], dtype=float).reshape(-1, 2)
        self.free_soc = np.array([r["free_soc"] for r in robots], dtype=float)
        self.n_pending = np.array([r.get("n_pending", len(r["queued"])) for r in robots], dtype=int)
        self.failed = np.array([r.get("failed", r["state"] == "failed") for r in robots], dtype=bool)
        self.removed = np.array([r.get("removed", r["state"] == "removed") for r in robots], dtype=bool)
        self._idle = np.array([r.get("idle", r["state"] == "idle") for r in robots], dtype=bool)
        if all("v_max" in r for r in robots):
            self.v_max = np.array([r["v_max"] for r in robots], dtype=float)
            self.a_max = np.array([r["a_max"] for r in robots], dtype=float)
        self.states = [r["state"] for r in robots]
        if "dock_free" in rec:
            self.dock_free = np.array(rec["dock_free"], dtype=float)
        self.dt = float(rec.get("dt_s", self.dt))
        totals = rec.get("totals")
        if totals:
            self.charges = int(totals["charges"])
            self.distance_m = np.array(totals["distance_m"], dtype=float)
            self.empty_m = np.array(totals["empty_m"], dtype=float)
            self.task_time_s = np.array(totals["task_time_s"], dtype=float)
        self.extra = dict(rec.get("extra", self.extra))
        self.now = float(rec["stamp"])
        self.seq = int(rec.get("seq", self.seq + 1))
        self.applied = int(rec.get("applied", self.applied))
        self.done = bool(rec.get("done", False))
        events = rec.get("events", [])
        if index_of is not None:
            for ev in events:
                i = index_of(ev["task_id"])
                if ev["event"] == "started":
                    self.exec_start[i] = ev["stamp"]
                    self.start_pos[i] = ev["start"]
                elif ev["event"] == "picked_up":
                    self.pickup_time[i] = ev["stamp"]
                elif ev["event"] == "delivered":
                    self.delivery_time[i] = ev["stamp"]
        self.awaiting = False
        return events

    # --- the interface DispatchEnv uses ------------------------------------------------
    def robot_index(self, robot_id: str) -> int:
        return self._robot_index[robot_id]

    def idle(self, now: float) -> np.ndarray:
        return self._idle & ~self.failed

    def start(self, now: float) -> None:
        """Nothing: the simulator runs ``SimFleet.start(0)`` before its first state."""

    def commit(self, j: int, task: int, origin, dest, now: float):
        """SimFleet.commit's decision-time estimates; queues an ``assign`` order."""
        exec_est = max(now, float(self.free_time[j]))
        start_pos = self.free_pos[j].copy()
        trto_est = float(distance(start_pos, origin))
        self._orders.append({"kind": "assign", "robot": int(j), "task": int(task),
                             "origin": [float(v) for v in origin], "dest": [float(v) for v in dest],
                             "now": float(now)})
        self.awaiting = True
        return exec_est, start_pos, trto_est

    def plan_charge(self, j: int, ready_s: float) -> None:
        """Queues a ``charge`` order (the simulator reserves the dock)."""
        self._orders.append({"kind": "charge", "robot": int(j), "ready_s": float(ready_s)})
        self.awaiting = True

    @property
    def positions(self) -> np.ndarray:
        """Robot positions [m] of the latest state (the robots the env knows; for ``_free_spot``)."""
        return self._xy[:len(self.scenario.robot_ids)]

    # --- faults: answered by the real fleet -------------------------------------------
    def set_answer(self, answer: dict, rec: dict) -> None:
        """Hold the fleet's answer to the last fault order and the state it came with.

        The state is loaded (``update``) only when the env calls the fault method, as
        offline the fleet changes inside ``fail()``: the env validates the fault
        against the state before it (e.g. "already failed")."""
        self._answer = (answer, rec)

    def flush_answer(self) -> None:
        """Load a held state whose answer was not asked for (the env did not reach the fleet)."""
        if self._answer is not None:
            _, rec = self._answer
            self._answer = None
            self.update(rec)

    def _answered(self, command: str, **order) -> dict:
        held = self._answer
        if held is not None and held[0]["command"] == command:
            a, rec = held
            self._answer = None
            self.update(rec)
            if not a.get("found", True) and command != "withdraw":
                raise ValueError(f"the fleet refused {command}: {a.get('reason', 'no reason given')}")
            return a
        raise NeedFleet({"command": command, **order})

    def _given_back(self, answer: dict) -> list:
        """The answer's tasks as SimFleet returns them: (task index, state, position or None);
        their realised start / pick-up are void (as SimFleet resets them)."""
        out = []
        for t in answer["tasks"]:
            i = self.index_of(t["task_id"])
            self.exec_start[i] = self.pickup_time[i] = np.nan
            self.start_pos[i] = np.nan
            pos = np.asarray(t["position"], dtype=float) if "position" in t else None
            out.append((i, t["state"], pos))
        return out

    def fail(self, j: int, t: float) -> list:
        return self._given_back(self._answered("fail", robot=int(j), now=float(t)))

    def remove(self, j: int, t: float) -> list:
        return self._given_back(self._answered("remove", robot=int(j), now=float(t)))

    def recover(self, j: int, t: float) -> None:
        self._answered("recover", robot=int(j), now=float(t))

    def withdraw(self, task: int, t: float):
        a = self._answered("withdraw", task=int(task), now=float(t))
        if not a.get("found", False):
            return None
        self.exec_start[task] = self.pickup_time[task] = np.nan
        self.start_pos[task] = np.nan
        return int(a["robot"]), a["outcome"], self._given_back(a)

    def add_robot(self, xy, soc: float, t: float, *, v_max: float, a_max: float, radius: float) -> int:
        a = self._answered("add", xy=[float(xy[0]), float(xy[1])], now=float(t))
        return int(a["robot"])

    def pop_orders(self) -> list:
        orders, self._orders = self._orders, []
        return orders

    def next_event_after(self, now: float) -> float:
        """SimFleet's rule (``sim_node.fleet.next_busy_event``) on the proxied state."""
        return next_busy_event(self.free_time, self.idle(now), now, self.dt)

    def advance(self, now: float, until: float) -> float:
        raise RuntimeError("RemoteFleet cannot advance time: ask the fleet simulator (step_done until=...)")

    def finish(self) -> None:
        raise RuntimeError("RemoteFleet cannot finish: ask the fleet simulator (step_done finish=true)")

    def extra_summary(self) -> dict:
        return dict(self.extra)

    def state_names(self) -> list:
        return list(self.states)


# --- the look-ahead -----------------------------------------------------------------------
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
              "near_dock_m": float(env._near_dock[i])} for i in la]
    robots = [{"id": rid, "free_x": float(f.free_pos[j, 0]), "free_y": float(f.free_pos[j, 1]),
               "free_time": float(f.free_time[j]), "soc": float(f.free_soc[j]),
               "eligible": bool(obs.robot_ok[j]), "idle": bool(obs.idle[j]), "failed": bool(f.failed[j]),
               "n_pending": int(f.n_pending[j]), "v_max": float(f.v_max[j]), "a_max": float(f.a_max[j])}
              for j, rid in enumerate(s.robot_ids)]
    rec = {"epoch": int(epoch), "stamp": float(obs.now), "padded_to": int(env.cfg.la_length),
           "floor": [float(v) for v in s.floor], "tasks": tasks, "robots": robots,
           "elig": obs.elig[:n_real].tolist()}
    if plan_view:
        from mrta_ros.core.plan.engine import fleet_pending

        rec["behind"] = [{"id": s.task_ids[i],
                          "origin": [float(s.task_origin[i, 0]), float(s.task_origin[i, 1])],
                          "destination": [float(s.task_dest[i, 0]), float(s.task_dest[i, 1])],
                          "arrival": float(s.task_arrival[i]), "near_dock_m": float(env._near_dock[i]),
                          **({"la_entry": float(env.la_entry[i])} if np.isfinite(env.la_entry[i]) else {})}
                         for i in env.buffer[n_real:]]
        rec["docks"] = [[float(x), float(y), float(t)] for (x, y), t in zip(f.dock_xy, f.dock_free)]
        for r, p in zip(robots, fleet_pending(f)):
            r["pending"] = p
    return rec


def plan_view_from_lookahead(rec: dict):
    """The plan policy's PlanView (core/plan/engine.py) of a lookahead record sent with
    ``plan_view`` (the same numbers as ``view_from_env`` of the buffer's env)."""
    from mrta_ros.core.plan.engine import PlanView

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
    every pair matrix is bit-identical; only task indices are local.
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
        a_max=np.array([r.get("a_max", cfg.a_max_mps2) for r in robots], dtype=float))


def nearest_dock_m(dest, dock_xy) -> float:
    """Distance [m] from ``dest`` to the nearest dock (0 without docks)."""
    return float(nearest_dock_distance(np.asarray(dest, float), np.asarray(dock_xy, float)))


# --- the two protocol state machines (pure; the nodes only move their records) ---------------
def _percentiles_ms(values_s) -> tuple:
    if not len(values_s):
        return 0.0, 0.0
    arr = np.asarray(values_s, dtype=float) * 1e3
    return float(np.percentile(arr, 50)), float(np.percentile(arr, 99))


class HoldBack:
    """Which of the task buffer's outputs to publish now, and which to hold.

    While a decision is in flight (an epoch open), informational outputs (``task_event``,
    ``summary``) are held, in order, and released when the epoch closes: each message wakes
    every subscriber's process, and on a small machine those would take the cores the planner
    and executor need at that moment. Everything else (what another node waits on, and
    errors) goes out at once. Held outputs are never older than ``max_s`` [s]: ``due(now)``
    tells the node's timer to release them (a silent planner must not silence the events).
    """

    KINDS = ("task_event", "summary")

    def __init__(self, max_s: float = 0.05):
        self.max_s = float(max_s)
        self.held: list = []
        self.since = 0.0

    def route(self, outputs, *, deciding: bool, now: float) -> list:
        """The outputs to publish now, in order (held ones first where they must precede)."""
        out = []
        for kind, rec in outputs:
            if kind in self.KINDS:
                if deciding:
                    if not self.held:
                        self.since = now
                    self.held.append((kind, rec))
                    continue
                out += self.release()
            out.append((kind, rec))
        if not deciding:
            out += self.release()
        return out

    def release(self) -> list:
        held, self.held = self.held, []
        return held

    def due(self, now: float) -> bool:
        return bool(self.held) and now - self.since > self.max_s


class BufferSession:
    """The task buffer's side of the handshake (docs/architecture.md), without ROS.

    Inputs are decoded records; every ``on_*`` method returns a list of
    ``(kind, record)`` outputs for the node to publish, with kind one of
    ``lookahead assignment fleet_command step_done task_event error summary``.

    States: waiting for a fleet state (after a request or an order), an open
    epoch (lookahead sent, waiting for the executor's selection), or idle
    (nothing to ask: waiting for requests, or in real time for the fleet).
    """

    def __init__(self, env, *, lockstep: bool, expect_requests: bool = False,
                 idle_advance_s: float = 1.0, source: str = "task_buffer", wall=None,
                 plan_view: bool = False):
        import time

        self.env = env
        self.plan_view = bool(plan_view)  # lookaheads carry the plan policy's view
        env.open_ended = True
        self.fleet = env.fleet
        self.lockstep = bool(lockstep)
        self.expect_requests = bool(expect_requests)
        self.idle_advance_s = float(idle_advance_s)
        self.source = source
        self.wall = wall or time.perf_counter
        self.epoch = 0  # last announced epoch
        self.open_epoch = None
        self.la_rec = None
        self.order_seq = -1  # last order (assignment / charge) issued
        self.request_seq = 0  # last step request issued
        self.last_request = None
        self.last_state_seq = -1
        self._events_seq = -1
        self.waiting_state = True  # the first state is awaited in both modes
        self.resume_float = False
        self.finishing = False
        self.finished = False
        self.summary = None
        self.policy = ""
        self._t0: dict = {}  # task id -> wall time of request receipt / admission [s]
        self._in_la: set = set()
        self._accepted: set = set()
        self.task_latency_s: list = []
        self.epoch_rtt_s: list = []
        self._la_wall = 0.0
        self.last_output_wall = self.wall()
        self.fleet.index_of = env.task_index
        self._env_ev = 0  # env.events forwarded so far
        self.fault_seq = None  # seq of the fault order awaiting the fleet's answer
        self._input_text: dict = {}  # target id -> the operator input that scheduled a fault on it
        self.boot = None  # the simulator incarnation the proxy follows
        self.snapshot = None  # latest fleet snapshot (restore order for a restarted simulator)
        self.restarts_seen = 0  # simulator restarts handled

    # --- helpers ---------------------------------------------------------------------
    def _event(self, task_id, event, stamp, **extra) -> tuple:
        rec = {"task_id": task_id, "event": event, "stamp": float(max(0.0, stamp))}
        rec.update({k: v for k, v in extra.items() if v is not None})
        return ("task_event", rec)

    def _error(self, reason: str, input_text: str = "") -> tuple:
        from mrta_msgs_py.records import error_record

        return ("error", error_record(self.source, reason, input_text, max(0.0, self.env.now)))

    def _request(self, **fields) -> list:
        self.request_seq += 1
        rec = {"stamp": float(self.env.now), "node": self.source, "epoch": self.request_seq, **fields}
        self.last_request = rec
        self.waiting_state = True
        return [("step_done", rec)]

    def sync_request(self) -> list:
        """Ask the simulator for its current state (start-up, or a lost reply)."""
        if self.last_request is not None and self.waiting_state:
            return [("step_done", self.last_request)]  # the simulator answers a repeat idempotently
        return self._request()

    @property
    def busy(self) -> bool:
        """True while an answer is awaited (a state, or a decision)."""
        return self.waiting_state or self.open_epoch is not None

    def _admissions(self, before: int) -> list:
        env, s, out = self.env, self.env.scenario, []
        now_wall = self.wall()
        for i in range(before, env.next_arrival):
            tid = s.task_ids[i]
            self._t0.setdefault(tid, now_wall)
            if tid not in self._accepted:
                self._accepted.add(tid)
                out.append(self._event(tid, "accepted", float(s.task_arrival[i]), detail="replayed"))
        for i in env.buffer[:env.cfg.la_length]:
            tid = s.task_ids[i]
            if tid not in self._in_la:
                self._in_la.add(tid)
                out.append(self._event(tid, "lookahead", float(env.la_entry[i])))
        return out

    # --- the loop --------------------------------------------------------------------
    def turn(self) -> list:
        """``env.poll()`` until something must be asked of another node."""
        from mrta_ros.core.env import Observation

        env = self.env
        before = env.next_arrival
        plan = list(env.faults)
        try:
            r = env.poll()
        except NeedFleet as need:  # a due fault needs the fleet's answer: order it, retry on the echo
            fault = plan[len(plan) - len(env.faults) - 1]
            env.faults.insert(0, fault)
            order = dict(need.order, kind="fault", target=fault.target)
            out = self._env_events() + self._send_orders([order])
            self.fault_seq = self.order_seq
            return out
        self.fleet.flush_answer()
        out = self._env_events() + self._admissions(before)
        orders = self.fleet.pop_orders()
        if orders:  # plan_charge inside poll: r was computed before the stops existed
            out += self._send_orders(orders)
            self.resume_float = True
            return out
        if isinstance(r, Observation):
            self.epoch += 1
            self.open_epoch = self.epoch
            self.la_rec = lookahead_record(env, r, epoch=self.epoch, plan_view=self.plan_view)
            self._la_wall = self.wall()
            return out + [("lookahead", self.la_rec)]
        if r is None:
            return out + self._all_committed()
        return out + self._on_float(float(r))

    def _t_next(self) -> float:
        """The rest of ``DispatchEnv.poll`` after a plan_charge: the next arrival or fleet event."""
        env = self.env
        arr = env.scenario.task_arrival
        t_arrival = arr[env.next_arrival] if env.next_arrival < len(arr) else np.inf
        return float(min(t_arrival, self.fleet.next_event_after(env.now)))

    def _on_float(self, t: float) -> list:
        if not self.lockstep:
            return []
        if np.isfinite(t):
            return self._request(until=t)
        if self.expect_requests:
            return []  # nothing can happen until a request arrives
        la = [self.env.scenario.task_ids[i] for i in self.env.buffer[:self.env.cfg.la_length]]
        out = [self._error(f"deadlock at t={self.env.now:.3f} s: no robot can ever serve the "
                           f"look-ahead tasks {la} (battery reserve rule or failed robots)")]
        self.finishing = True
        return out + self._request(finish=True)

    def _fleet_idle(self) -> bool:
        return bool(np.all(self.fleet.idle(self.env.now) | self.fleet.failed))

    def _all_committed(self) -> list:
        if self.lockstep and not self.expect_requests:
            self.finishing = True
            return self._request(finish=True)
        if not self._fleet_idle():
            return self._request(until=self.env.now + self.idle_advance_s) if self.lockstep else []
        delivered = np.isfinite(self.fleet.delivery_time)
        if np.sum(self.env.robot_of >= 0) == np.sum(delivered):
            return self._publish_summary(final=not self.expect_requests)
        return []

    def _send_orders(self, orders) -> list:
        out, s = [], self.env.scenario
        for order in orders:
            self.order_seq += 1
            if order["kind"] == "fault":
                out.append(("fleet_command", self._fault_command(order)))
                continue
            rid = s.robot_ids[order["robot"]]
            if order["kind"] == "charge":
                out.append(("fleet_command", {"command": "charge", "robot_id": rid, "seq": self.order_seq,
                                              "stamp": float(order["ready_s"])}))
            else:
                out.append(("assignment", {
                    "seq": self.order_seq, "epoch": self.open_epoch or self.epoch,
                    "task_id": s.task_ids[order["task"]], "robot_id": rid, "origin": order["origin"],
                    "destination": order["dest"], "stamp": order["now"], "policy": self.policy or "unknown"}))
        self.waiting_state = True
        return out

    def _fault_command(self, order: dict) -> dict:
        """The fleet_command record of a fault order (seq = this order's)."""
        s, env = self.env.scenario, self.env
        cmd = order["command"]
        rec = {"command": cmd, "seq": self.order_seq, "stamp": float(order["now"])}
        if cmd == "add":
            rec.update(robot_id=order["target"], x=order["xy"][0], y=order["xy"][1], soc=1.0)
        elif cmd == "withdraw":
            i = order["task"]
            holder = int(env.robot_of[i]) if env.robot_of[i] >= 0 else 0
            rec.update(task_id=s.task_ids[i], robot_id=s.robot_ids[holder])
        else:
            rec["robot_id"] = s.robot_ids[order["robot"]]
        return rec

    def _env_events(self) -> list:
        """The env's fault / cancellation events since the last call, as outputs."""
        out = []
        for t, event, task, robot, detail in self.env.events[self._env_ev:]:
            if event in ("reassigned", "cancelled"):
                out.append(self._event(task, event, t, robot_id=robot or None, detail=detail[:1024] or None))
            elif event == "rejected":
                what = f"cancel of task {task!r}" if task else f"fault on robot {robot!r}"
                out.append(self._error(f"{what} rejected: {detail}", self._input_text.pop(task or robot, "")))
                if task:
                    out.append(self._event(task, "rejected", t, detail=detail[:1024]))
            else:  # failed / recovered / added / removed: robot events, logged
                out.append(("log", f"robot {robot} {event} at t={t:.3f} s"))
        self._env_ev = len(self.env.events)
        return out

    def schedule_fault(self, fault) -> None:
        """Insert ``fault`` (a ``core.env.Fault``) into the env's plan, after faults due no later."""
        import bisect

        times = [f.time for f in self.env.faults]
        self.env.faults.insert(bisect.bisect_right(times, fault.time), fault)

    def _reject_input(self, reason: str, text: str, task_id: str = "") -> list:
        self.env.counters["rejected_inputs"] += 1
        out = [self._error(reason, text)]
        if task_id:
            out.append(self._event(task_id, "rejected", self.env.now, detail=reason[:1024]))
        return out

    def on_command(self, rec: dict, text: str = "") -> list:
        """A /mrta/fleet_commands record. With a seq it is an order to the fleet (ours):
        ignored. Without: fail / recover / add / remove requested by an operator, applied
        as a fault at ``stamp`` (absent or past: now) by the same rules as ``--inject``."""
        from mrta_ros.core.env import Fault

        if "seq" in rec:
            return []
        cmd = rec["command"]
        if cmd not in ("fail", "recover", "add", "remove"):
            return self._reject_input(f"fleet command {cmd!r} is issued by the task buffer only (with a seq)", text)
        if self.finished:
            return self._reject_input(f"fleet command {cmd} {rec['robot_id']}: the episode is over", text)
        xy = (float(rec["x"]), float(rec["y"])) if cmd == "add" else None
        t = max(float(self.env.now), float(rec.get("stamp", self.env.now)))
        self.schedule_fault(Fault(t, cmd, rec["robot_id"], xy))
        self._input_text[rec["robot_id"]] = text
        return self._kick()

    def on_cancel(self, rec: dict, text: str = "") -> list:
        """A /mrta/cancel record: the task is cancelled now (rules: docs/model.md "Faults")."""
        from mrta_ros.core.env import Fault

        if self.finished:
            return self._reject_input(f"cancel of task {rec['task_id']!r}: the episode is over", text,
                                      rec["task_id"])
        self.schedule_fault(Fault(float(self.env.now), "cancel", rec["task_id"]))
        self._input_text[rec["task_id"]] = text
        return self._kick()

    def _kick(self) -> list:
        if self.busy or self.finished or self.finishing:
            return []  # applied at the next turn (the plan is read at every poll)
        return self.turn()

    # --- inputs ----------------------------------------------------------------------
    def on_fleet_state(self, rec: dict) -> list:
        """A decoded fleet_state. Realised task events are always taken; the free-state
        only when it answers what was asked (seq newer, every order applied)."""
        boot = rec.get("boot")
        if boot is not None and boot != self.boot:
            if self.boot is not None:
                return self._fleet_restarted(rec)
            self.boot = boot
        seq = rec.get("seq", self.last_state_seq + 1)
        if seq <= self.last_state_seq:
            return []
        events = self._take_events(rec) if seq > self._events_seq else []
        self._events_seq = max(self._events_seq, seq)
        fresh = rec.get("applied", -1) >= self.order_seq and self.open_epoch is None
        if not fresh or (self.lockstep and not self.waiting_state) or self.finished:
            return events
        self.last_state_seq = rec.get("seq", self.last_state_seq + 1)
        if self.fault_seq is not None:
            ans = rec.get("answer")
            if ans is None or ans["seq"] != self.fault_seq:  # no answer: the fleet refused the order
                ans = {"seq": self.fault_seq, "command": self._pending_fault_command(), "tasks": [],
                       "found": False, "reason": "no answer from the fleet"}
            self.fleet.set_answer(ans, rec)  # loaded when the env applies the fault (turn)
            self.fault_seq = None
        else:
            self.fleet.update(rec)
        self.snapshot = {"stamp": float(rec["stamp"]), "robots": [
            {"id": r["id"], "x": r["x"], "y": r["y"], "soc": r["soc"], "failed": bool(r.get("failed", False)),
             "removed": bool(r.get("removed", False))} for r in rec["robots"]]}
        self.env.now = max(self.env.now, float(rec["stamp"])) if not self.lockstep else float(rec["stamp"])
        self.waiting_state = False
        self.last_output_wall = self.wall()
        if rec.get("done"):
            self.fleet.flush_answer()
            return events + self._publish_summary(final=True)
        if self.finishing:
            return events
        if self.resume_float:
            self.resume_float = False
            return events + self._on_float(self._t_next())
        return events + self.turn()

    def _fleet_restarted(self, rec: dict) -> list:
        """The simulator restarted (new ``boot``): what it held is gone. Every committed task
        not delivered goes back to the front of the buffer (after pick-up: a recovery task
        from where the robot was last seen), and the new simulator is ordered to resume
        from the latest snapshot (``restore``)."""
        env, f = self.env, self.fleet
        self.boot = rec["boot"]
        self.restarts_seen += 1
        self.last_state_seq = self._events_seq = int(rec.get("seq", 0))
        snap = self.snapshot or {"stamp": float(env.now), "robots": [
            {"id": rid, "x": float(f.free_pos[j, 0]), "y": float(f.free_pos[j, 1]), "soc": float(f.free_soc[j])}
            for j, rid in enumerate(f.robot_ids)]}
        pos = {r["id"]: np.array([r["x"], r["y"]], dtype=float) for r in snap["robots"]}
        lost = np.flatnonzero((env.robot_of >= 0) & ~env.cancelled & ~np.isfinite(f.delivery_time))
        by_robot: dict = {}
        for i in lost:
            j = int(env.robot_of[i])
            rid = env.scenario.robot_ids[j]
            if np.isfinite(f.pickup_time[i]):
                state, p = "after_pickup", pos.get(rid, f.free_pos[j]).copy()
            else:
                state, p = ("before_pickup" if np.isfinite(f.exec_start[i]) else "unstarted"), None
            f.exec_start[i] = f.pickup_time[i] = np.nan
            f.start_pos[i] = np.nan
            by_robot.setdefault(rid, []).append((int(i), state, p))
        for rid, affected in by_robot.items():
            env._requeue(affected, rid)
        env._obs = None
        self.open_epoch = None
        self.fault_seq = None
        f._answer = None
        f.pop_orders()
        self.resume_float = False
        self.order_seq += 1
        cmd = {"command": "restore", "robot_id": snap["robots"][0]["id"] if snap["robots"] else "r0",
               "seq": self.order_seq, "stamp": float(snap["stamp"]),
               "snapshot": dict(snap, request=int(self.request_seq))}
        self.waiting_state = True
        return self._env_events() + [("log", f"fleet_sim restarted (boot {self.boot}): {len(lost)} undelivered "
                                             f"tasks back to the buffer; restoring it to t={snap['stamp']:.3f} s"),
                                     ("fleet_command", cmd)]

    @classmethod
    def resume(cls, rec: dict, tasks: list, meta: dict, cfg, *, faults=(), **kwargs):
        """Rebuild a task buffer after its own crash.

        ``rec``: the simulator's answer to a ``resync`` request (world, robots, the whole
        task history, last order / request numbers); ``tasks``: the store's rows
        (``TaskStore.tasks()``); ``meta``: its meta values (epoch, counters, fault plan).
        A task the fleet delivered or holds stays with it; a cancelled one stays
        cancelled; one the store had committed but the fleet never got goes back to
        the buffer (nothing is lost, nothing assigned twice). Returns (session, outputs).
        """
        from mrta_ros.core.env import DispatchEnv, Fault

        sc = scenario_from_fleet_state(rec, name=meta.get("scenario_name", "resumed"))
        rows = sorted(tasks, key=lambda r: (r["arrival"], r["n"]))
        sc.task_ids = [r["id"] for r in rows]
        sc.task_arrival = np.array([r["arrival"] for r in rows], dtype=float)
        sc.task_origin = np.array([r["origin"] for r in rows], dtype=float).reshape(-1, 2)
        sc.task_dest = np.array([r["destination"] for r in rows], dtype=float).reshape(-1, 2)
        plan = [Fault(float(t), k, tg, tuple(xy) if xy else None) for t, k, tg, xy in meta.get("faults", [])]
        env = DispatchEnv(sc, cfg, fleet=RemoteFleet, motion="lqr_apf", faults=plan or list(faults))
        sess = cls(env, **kwargs)
        f = sess.fleet
        f.update(rec)
        sess.boot = rec.get("boot")
        env.now = float(rec["stamp"])
        sess.order_seq = int(rec.get("applied", -1))
        sess.request_seq = int(rec.get("request", 0))
        sess.epoch = int(meta.get("epoch", 0)) + 1  # never reuse an epoch the planner/executor may cache
        sess.last_state_seq = sess._events_seq = int(rec.get("seq", 0))
        sess.waiting_state = False
        env.counters.update({k: int(v) for k, v in meta.get("counters", {}).items() if k in env.counters})
        index = env._task_index
        holder: dict = {}
        for r in rec["robots"]:
            for tid in ([r["task_id"]] if "task_id" in r else []) + list(r["queued"]):
                holder[tid] = f.robot_index(r["id"])
        out = []
        delivered_by = {}
        for ev in rec.get("events", []):
            i = index.get(ev["task_id"])
            if i is None:
                out.append(sess._error(f"resync: the fleet reports task {ev['task_id']!r}, unknown to the store"))
                continue
            if ev["event"] == "started":
                f.exec_start[i], f.start_pos[i] = ev["stamp"], ev["start"]
            elif ev["event"] == "picked_up":
                f.pickup_time[i] = ev["stamp"]
            elif ev["event"] == "delivered":
                f.delivery_time[i] = ev["stamp"]
                delivered_by[ev["task_id"]] = ev
        n_arrived = int(np.searchsorted(sc.task_arrival, env.now, side="right"))
        front, waiting = [], []
        for i, row in enumerate(rows):
            tid = row["id"]
            sess._accepted.add(tid)
            if row["la_entry"] is not None:
                env.la_entry[i] = row["la_entry"]
                sess._in_la.add(tid)
            if row["state"] == "cancelled":
                env.cancelled[i] = True
            elif tid in delivered_by:
                env.robot_of[i] = f.robot_index(delivered_by[tid]["robot_id"])
                if row["state"] != "delivered":
                    ev = delivered_by[tid]
                    out.append(sess._event(tid, "delivered", ev["stamp"], robot_id=ev["robot_id"],
                                           delivery=ev["stamp"], detail="while the task buffer was down"))
            elif tid in holder:
                env.robot_of[i] = holder[tid]
            elif row["state"] == "delivered":  # delivered by a simulator that has restarted since
                env.robot_of[i] = f.robot_index(row["robot"]) if row["robot"] in f._robot_index else 0
                if row["delivery"] is not None:
                    f.delivery_time[i] = row["delivery"]
            elif row["state"] == "assigned":  # committed, but the fleet never got it
                f.exec_start[i] = f.pickup_time[i] = np.nan
                f.start_pos[i] = np.nan
                env.counters["reassigned"] += 1
                out.append(sess._event(tid, "reassigned", env.now, detail="the fleet never got it"))
                front.append(i)
            elif i < n_arrived:
                waiting.append(i)
        env.next_arrival = n_arrived
        env.buffer = front + waiting
        env.decisions = int(np.sum(env.robot_of >= 0))
        sess.snapshot = meta.get("fleet_snapshot")
        return sess, out

    def _pending_fault_command(self) -> str:
        f = self.env.faults[0] if self.env.faults else None
        return {"cancel": "withdraw"}.get(f.kind, f.kind) if f is not None else "fail"

    def _take_events(self, rec: dict) -> list:
        out = []
        for ev in rec.get("events", []):
            try:
                i = self.env.task_index(ev["task_id"])
            except KeyError:
                out.append(self._error(f"fleet_state event for unknown task {ev['task_id']!r}"))
                continue
            f = self.fleet
            extra = {"robot_id": ev["robot_id"]}
            if ev["event"] == "started":
                f.exec_start[i] = ev["stamp"]
                f.start_pos[i] = ev["start"]
                extra["exec_start"] = ev["stamp"]
                extra["trto"] = float(distance(np.asarray(ev["start"]), self.env.scenario.task_origin[i]))
                extra["ttgt"] = max(0.0, float(ev["stamp"] - self.env.la_entry[i]))
            elif ev["event"] == "picked_up":
                f.pickup_time[i] = ev["stamp"]
            elif ev["event"] == "delivered":
                f.delivery_time[i] = ev["stamp"]
                extra["delivery"] = ev["stamp"]
                if np.isfinite(f.exec_start[i]):
                    extra["exec_start"] = float(f.exec_start[i])
            out.append(self._event(ev["task_id"], ev["event"], ev["stamp"], **extra))
        return out

    def on_selection(self, rec: dict, text: str = "") -> list:
        """A decoded /mrta/selection record: the executor's complete decision, an assignment request."""
        if "robot_id" not in rec:
            return [self._error(f"selection for epoch {rec['epoch']} names no robot: /mrta/selection takes "
                                f"the executor's complete selection (the planner's half goes to "
                                f"/mrta/planner_selection); ignored", text)]
        env = self.env
        if self.open_epoch is None or rec["epoch"] != self.open_epoch:
            return [self._error(f"stale selection for epoch {rec['epoch']} (open epoch: "
                                f"{self.open_epoch}); ignored", text)]
        obs = env._obs
        slot = rec["slot"]
        if slot >= obs.n_slots:
            return self._reannounce(f"selection slot {slot} out of range (LA has {obs.n_slots} slots)", text)
        tid = env.scenario.task_ids[int(obs.la_tasks[slot])]
        if tid != rec["task_id"]:
            return self._reannounce(f"selection names task {rec['task_id']!r} but LA slot {slot} holds "
                                    f"{tid!r}", text)
        try:
            j = self.fleet.robot_index(rec["robot_id"])
        except KeyError:
            return self._reannounce(f"unknown robot {rec['robot_id']!r}", text)
        from mrta_ros.core.env import InvalidAction

        self.policy = rec.get("policy", self.policy)
        try:
            info = env.commit(slot, j)
        except InvalidAction as exc:
            return self._reannounce(f"assignment request refused: {exc}", text)
        now_wall = self.wall()
        self.epoch_rtt_s.append(now_wall - self._la_wall)
        if tid in self._t0:
            self.task_latency_s.append(now_wall - self._t0.pop(tid))
        out = [self._event(tid, "assigned", env.now, robot_id=rec["robot_id"], trto=float(info["trto"]),
                           ttgt=max(0.0, float(info["ttgt"])), exec_start=float(info["exec_start"]))]
        out += self._send_orders(self.fleet.pop_orders())
        self.open_epoch = None
        self.last_output_wall = now_wall
        return out

    def _reannounce(self, reason: str, text: str) -> list:
        return [self._error(reason + f"; epoch {self.open_epoch} stays open", text), ("lookahead", self.la_rec)]

    def on_tasks(self, tasks: list, text: str = "") -> list:
        """Requested tasks (``records.task_request_tasks`` dicts): accept or reject each."""
        env, out = self.env, []
        w, h = env.scenario.floor
        for t in tasks:
            tid = t["id"]
            reason = None
            pts = list(t["origin"]) + list(t["destination"]) + [t["arrival"]]
            if not all(np.isfinite(pts)):
                reason = "non-finite number"
            elif not all(0.0 <= p[0] <= w and 0.0 <= p[1] <= h for p in (t["origin"], t["destination"])):
                reason = f"origin or destination off the floor [0, {w}] x [0, {h}]"
            elif tid in env._task_index:
                reason = "task id already known"
            if reason is not None:
                out += self._reject_input(f"task {tid!r} rejected: {reason}", text, tid)
                continue
            env.add_task(tid, t["origin"], t["destination"], max(float(t["arrival"]), env.now))
            self._t0[tid] = self.wall()
            self._accepted.add(tid)
            out.append(self._event(tid, "accepted", env.now))
        if self.summary is not None and not self.finished:
            self.summary = None
        if not self.busy and not self.finished and not self.finishing:
            out += self.turn()
        return out

    def idle_kick(self) -> list:
        """Real time / waiting for requests: poll again with the latest state (a timer calls this)."""
        if self.busy or self.finished or self.finishing:
            return []
        return self.turn()

    # --- figures ---------------------------------------------------------------------
    def _publish_summary(self, *, final: bool) -> list:
        if not final and self.summary is not None and self.summary.get("decisions") == int(self.env.decisions):
            return []  # nothing new (asked on every idle kick): skip computing it
        s = self.env.summary()
        p50, p99 = _percentiles_ms(self.task_latency_s)
        e50, e99 = _percentiles_ms(self.epoch_rtt_s)
        s.update({"policy": self.policy or "unknown", "decide_seconds": float(np.sum(self.epoch_rtt_s)),
                  "latency_p50_ms": p50, "latency_p99_ms": p99, "epoch_rtt_p50_ms": e50,
                  "epoch_rtt_p99_ms": e99, "lockstep": self.lockstep, "final": bool(final),
                  "assignments": [[t, r, float(c)] for t, r, c in self.env.assignments]})
        s = {k: v for k, v in s.items() if v is not None}
        if self.summary is not None and self.summary.get("decisions") == s["decisions"] and not final:
            return []
        self.summary = s
        if final:
            self.finished = True
        return [("summary", s)]

    def metrics(self) -> dict:
        """Running figures for /mrta/metrics (realised so far)."""
        env, f = self.env, self.fleet
        started = np.isfinite(f.exec_start)
        trto = float(np.sum(distance(f.start_pos[started], env.scenario.task_origin[started]))) if started.any() else 0.0
        ttgt = float(np.sum(f.exec_start[started] - env.la_entry[started]))
        delivered = int(np.sum(np.isfinite(f.delivery_time)))
        horizon = max(env.now, 1e-9)
        return {"now_s": float(env.now), "cost": trto + env.cfg.alpha * ttgt, "sum_trto_m": trto,
                "sum_ttgt_s": ttgt, "buffer": len(env.buffer),
                "lookahead": min(len(env.buffer), env.cfg.la_length), "tasks": int(env.scenario.n_tasks),
                "assigned": int(np.sum(env.robot_of >= 0)), "delivered": delivered,
                "utilisation": float(np.sum(f.task_time_s) / (len(f.robot_ids) * horizon)) if len(f.robot_ids) else 0.0,
                "epoch": int(self.epoch), "finished": bool(self.finished)}


class SimSession:
    """The fleet simulator's side of the handshake, without ROS.

    Holds a ``SimFleet`` and the offline loop's ``now``; every ``on_*`` returns
    the fleet_state record to publish (or None). Orders (assignments, charge
    commands) carry the buffer's seq and are applied once each, in order;
    step requests carry a request number (``epoch``) and a repeat is
    answered with the last state unchanged.
    """

    def __init__(self, fleet, robot_ids, task_ids=(), *, lockstep: bool):
        self.fleet = fleet
        self.robot_ids = list(robot_ids)
        self._robot_index = {rid: j for j, rid in enumerate(self.robot_ids)}
        self.task_ids = list(task_ids)
        self._task_index = {tid: i for i, tid in enumerate(self.task_ids)}
        self.lockstep = bool(lockstep)
        self.now = 0.0
        self.seq = -1
        self.applied = -1
        self.last_request = 0
        self.done = False
        self.last_state = None
        self._ev = 0
        import os
        import time

        self.boot = f"{os.getpid()}-{time.time_ns()}"  # this incarnation (a restart changes it)
        self._applied_keys: dict = {}  # seq -> what that order was (repeats must match)
        fleet.start(0.0)

    def state(self, *, answer: dict | None = None, history: bool = False) -> dict:
        f = self.fleet
        events = f.events[self._ev:]
        self._ev = len(f.events)
        self.seq += 1
        rec = fleet_state_record(f, robot_ids=self.robot_ids, task_ids=self.task_ids,
                                 stamp=self.now, seq=self.seq, applied=self.applied,
                                 done=self.done, events=events)
        rec["boot"] = self.boot
        rec["request"] = int(self.last_request)
        if answer is not None:
            rec["answer"] = answer
        if history:
            rec["events"], rec["history"] = self._history(), True
        self.last_state = rec
        return rec

    def _history(self) -> list:
        """Every task's realised events so far (started, picked_up, delivered), exact times."""
        f = self.fleet
        robot_of = {}
        for _, event, j, task in f.events:
            if event in TASK_EVENTS and task >= 0:
                robot_of[task] = j
        out = []
        for i, tid in enumerate(self.task_ids):
            if i not in robot_of or not np.isfinite(f.exec_start[i]):
                continue
            rid = self.robot_ids[robot_of[i]]
            out.append({"event": "started", "task_id": tid, "robot_id": rid, "stamp": _f(f.exec_start[i]),
                        "start": [_f(f.start_pos[i, 0]), _f(f.start_pos[i, 1])]})
            for event, arr in (("picked_up", f.pickup_time), ("delivered", f.delivery_time)):
                if np.isfinite(arr[i]):
                    out.append({"event": event, "task_id": tid, "robot_id": rid, "stamp": _f(arr[i])})
        return out

    def held_tasks(self) -> set:
        """Task ids in some robot's plan (under way or queued)."""
        return {self.task_ids[job.task] for q in self.fleet.jobs for job in q if job.kind == "task"}

    def on_step(self, rec: dict):
        """A step request: until -> advance; finish -> run everything out; resync -> the state
        with the whole task history; else -> state."""
        if rec.get("resync"):
            self.last_request = max(self.last_request, rec["epoch"])
            return self.state(history=True)
        if rec["epoch"] <= self.last_request and self.last_state is not None:
            return self.last_state
        self.last_request = rec["epoch"]
        if rec.get("finish"):
            self.fleet.finish()
            self.now = max(self.now, float(self.fleet.now))
            self.done = True
        elif "until" in rec:
            self.now = self.fleet.advance(self.now, float(rec["until"]))
        return self.state()

    def _order_ok(self, seq, key=None) -> bool:
        """True: apply (the next seq); False: a repeat of an applied order (answer the last
        state). Raises ValueError for a gap, or a seq already used by a different order."""
        if seq is None:
            raise ValueError("order without seq (charge commands and assignments come from the task buffer)")
        if seq <= self.applied:
            seen = self._applied_keys.get(seq)
            if key is not None and seen is not None and seen != key:
                raise ValueError(f"order seq {seq} was applied to {seen}, not {key}: refused (out of order)")
            return False
        if seq != self.applied + 1:
            raise ValueError(f"order seq {seq} skips {self.applied + 1}: an earlier order was lost")
        if key is not None:
            self._applied_keys[seq] = key
            if len(self._applied_keys) > 100_000:
                self._applied_keys.pop(next(iter(self._applied_keys)))
        return True

    def _task(self, task_id: str) -> int:
        i = self._task_index.get(task_id)
        if i is None:
            f = self.fleet
            i = len(self.task_ids)
            self.task_ids.append(task_id)
            self._task_index[task_id] = i
            if len(f.exec_start) <= i:
                for name in ("exec_start", "pickup_time", "delivery_time"):
                    setattr(f, name, np.append(getattr(f, name), np.full(i + 1 - len(getattr(f, name)), np.nan)))
                f.start_pos = np.vstack([f.start_pos, np.full((i + 1 - len(f.start_pos), 2), np.nan)])
        return i

    def on_assignment(self, rec: dict):
        if not self._order_ok(rec.get("seq"), ("assign", rec["task_id"], rec["robot_id"])):
            return self.last_state
        j = self._robot_index.get(rec["robot_id"])
        if j is None:
            raise ValueError(f"assignment seq {rec['seq']}: unknown robot {rec['robot_id']!r}")
        if "origin" not in rec or "destination" not in rec:
            raise ValueError(f"assignment of task {rec['task_id']!r} lacks origin/destination")
        w, h = self.fleet.floor
        if not all(0.0 <= p[0] <= w and 0.0 <= p[1] <= h for p in (rec["origin"], rec["destination"])):
            raise ValueError(f"assignment of task {rec['task_id']!r}: origin or destination off the floor")
        tid = rec["task_id"]
        i = self._task_index.get(tid)
        if i is not None and (np.isfinite(self.fleet.delivery_time[i]) or tid in self.held_tasks()):
            self.applied = rec["seq"]  # consumed, so that the sender moves on; the task is not done twice
            self.state()
            raise ValueError(f"assignment seq {rec['seq']}: task {tid!r} is already "
                             f"{'delivered' if np.isfinite(self.fleet.delivery_time[i]) else 'in a robot plan'}; "
                             "refused (a task is done once)")
        i = self._task(tid)
        now = float(rec["stamp"]) if self.lockstep else self.now
        self.fleet.commit(j, i, np.asarray(rec["origin"], float), np.asarray(rec["destination"], float), now)
        self.applied = rec["seq"]
        return self.state()

    def on_command(self, rec: dict):
        """An order from the task buffer (with seq): charge, a fault (fail / recover / add /
        remove / withdraw: answered with the tasks given back) or restore. A command without
        seq is an operator's request to the task buffer (the owner of the fault plan): None."""
        if "seq" not in rec:
            return None
        cmd = rec["command"]
        if cmd == "restore":
            if rec["seq"] <= self.applied:
                return self.last_state
            self.restore(rec["snapshot"])
            self.applied = rec["seq"]
            return self.state(answer={"seq": rec["seq"], "command": "restore", "tasks": []})
        if not self._order_ok(rec.get("seq"), (cmd, rec["robot_id"], rec.get("task_id", ""))):
            return self.last_state
        if cmd != "charge":
            now = float(rec.get("stamp", self.now)) if self.lockstep else self.now
            answer = {"seq": rec["seq"], "command": cmd, "tasks": []}
            try:
                answer.update(self._fault(cmd, rec, now))
            except (ValueError, KeyError) as exc:
                answer.update(found=False, reason=f"{type(exc).__name__}: {exc}"[:1024])
            self.applied = rec["seq"]
            return self.state(answer=answer)
        j = self._robot_index.get(rec["robot_id"])
        if j is None:
            raise ValueError(f"charge seq {rec['seq']}: unknown robot {rec['robot_id']!r}")
        ready = float(rec.get("stamp", self.now)) if self.lockstep else max(self.now, float(rec.get("stamp", 0.0)))
        self.fleet.plan_charge(j, ready)
        self.applied = rec["seq"]
        return self.state()

    def _given_back(self, affected) -> list:
        out = []
        for task, state, pos in affected:
            t = {"task_id": self.task_ids[task], "state": state}
            if pos is not None:
                t["position"] = [_f(pos[0]), _f(pos[1])]
            out.append(t)
        return out

    def _fault(self, cmd: str, rec: dict, now: float) -> dict:
        """Apply one fault order to the SimFleet; returns the answer's fields."""
        f = self.fleet
        rid = rec["robot_id"]
        if cmd == "add":
            if rid in self._robot_index:
                raise ValueError(f"robot {rid!r} already exists")
            xy = np.array([rec["x"], rec["y"]], dtype=float)
            if not (0.0 <= xy[0] <= f.floor[0] and 0.0 <= xy[1] <= f.floor[1]):
                raise ValueError(f"robot {rid!r}: ({xy[0]}, {xy[1]}) is off the floor")
            cfg = f.cfg
            j = f.add_robot(xy, 1.0, now, v_max=cfg.v_max_mps, a_max=cfg.a_max_mps2, radius=cfg.robot_radius_m)
            self._robot_index[rid] = j
            self.robot_ids.append(rid)
            return {"found": True, "robot": int(j)}
        if cmd == "withdraw":
            i = self._task_index.get(rec["task_id"])
            held = f.withdraw(i, now) if i is not None else None
            if held is None:
                return {"found": False, "reason": f"task {rec['task_id']!r} is in no robot's plan"}
            j, outcome, others = held
            return {"found": True, "robot": int(j), "outcome": outcome, "tasks": self._given_back(others)}
        j = self._robot_index.get(rid)
        if j is None:
            raise ValueError(f"unknown robot {rid!r}")
        if cmd == "fail":
            if f.failed[j]:
                raise ValueError(f"robot {rid!r} has already failed")
            return {"found": True, "tasks": self._given_back(f.fail(j, now))}
        if cmd == "remove":
            return {"found": True, "tasks": self._given_back(f.remove(j, now))}
        if cmd == "recover":
            f.recover(j, now)
            return {"found": True}
        raise ValueError(f"unknown fleet command {cmd!r}")

    def restore(self, snap: dict) -> None:
        """A restarted simulator resumes from the task buffer's latest fleet snapshot: time,
        robot positions (at rest), SOC, failed / removed; no work (the buffer re-dispatches
        what was not delivered)."""
        f = self.fleet
        now = float(snap["stamp"])
        for j in range(len(f.jobs)):
            f._drop_jobs(j, now, keep_head=False)
        f.dock_queue = [[] for _ in f.dock_queue]
        f.dock_occupant[:] = -1
        f.dock_free[:] = now
        cfg = f.cfg
        for r in snap["robots"]:
            j = self._robot_index.get(r["id"])
            if j is None:
                j = f.add_robot(np.array([r["x"], r["y"]], float), float(r["soc"]), now, v_max=cfg.v_max_mps,
                                a_max=cfg.a_max_mps2, radius=cfg.robot_radius_m)
                self._robot_index[r["id"]] = j
                self.robot_ids.append(r["id"])
            xy = np.array([r["x"], r["y"]], dtype=float)
            f.dyn.state[j, :2] = xy
            f.dyn.state[j, 2:4] = 0.0
            f.dyn.set_goal(j, xy)
            f.soc[j] = float(r["soc"])
            f.removed[j] = bool(r.get("removed", False))
            f.failed[j] = bool(r.get("failed", False)) or f.removed[j]
            f.dyn.set_frozen(j, bool(f.failed[j] and not f.removed[j]))
        f.dyn.steps = int(round(now / f.dt))
        f.now = self.now = now
        self.last_request = max(self.last_request, int(snap.get("request", 0)))
        self.done = False
        f.refresh()

    def run_for(self, sim_s: float) -> list:
        """Real time: advance ``sim_s`` [s]; returns a state per event stop (robot idle / task start)."""
        out = []
        target = self.now + float(sim_s)
        while self.now < target - 1e-12:
            before = self.now
            self.now = self.fleet.advance(self.now, target)
            if self.now < target - 1e-12:
                out.append(self.state())
            if self.now <= before:
                break
        return out
