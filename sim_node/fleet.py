"""Fleet execution on the LQR + APF dynamics: tasks, battery by distance driven, docks.

:class:`SimFleet` executes the commitments the dispatch environment makes,
with the same interface as ``mrta_ros.core.env.KinematicFleet``, so
``DispatchEnv(..., motion="lqr_apf")`` runs the same queue and decision logic on
simulated trajectories. Decisions still use kinematic *estimates* computed
from the live state (``free_time``, ``free_pos``, ``free_soc`` below), but
execution start, TRTO, TTGT, waits and makespan are the realised ones.

Per robot, a queue of jobs is executed in order:

* task: drive to the origin (``to_origin``), dwell ``pickup_s``, drive to the
  destination (``to_destination``), dwell ``dropoff_s``. The task's execution
  start is the moment the job starts (the commit time if the robot was idle),
  and its TRTO is the distance from where the robot then is to the origin.
* charge: when a task ends with SOC below the threshold (the realised SOC),
  the robot reserves the dock where its charging would start earliest
  (kinematic estimate over each dock's reservation ledger, ties to the lower
  index), drives there (``to_dock``), waits in that dock's queue at a waiting
  spot if another robot is charging (``waiting_dock``; one robot per dock, in
  reservation order), charges at ``charge_rate_factor * v_max / capacity`` SOC/s
  to 1.0 (``charging``), then, with nothing else to do, moves to a rest spot
  beside the dock so that the dock is free.

SOC falls by the distance actually driven / capacity, every step.
"""
from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from mrta_ros.core.fleet import init_fleet_records, next_busy_event, robot_limits
from mrta_ros.core.kinematics import charge_rate_per_s, choose_dock, distance, travel_time

from .dynamics import DynamicsParams, FleetDynamics

IDLE, TO_ORIGIN, DWELL_PICK, TO_DEST, DWELL_DROP, TO_DOCK, WAIT_DOCK, CHARGING = range(8)
PHASE_NAMES = ("idle", "to_origin", "to_origin", "to_destination", "to_destination", "to_dock",
               "waiting_dock", "charging")
MOVING = np.zeros(8, dtype=bool)  # phase -> drives to a waypoint
MOVING[[TO_ORIGIN, TO_DEST, TO_DOCK, WAIT_DOCK]] = True
EMPTY = np.zeros(8, dtype=bool)  # phase -> driving without a load
EMPTY[[TO_ORIGIN, TO_DOCK, WAIT_DOCK]] = True
DWELL = np.zeros(8, dtype=bool)
DWELL[[DWELL_PICK, DWELL_DROP]] = True


class SimulationError(RuntimeError):
    """The simulation could not finish its work (a robot stuck past the time limit)."""


@dataclass
class Job:
    kind: str  # "task" | "charge"
    task: int = -1
    origin: np.ndarray | None = None
    dest: np.ndarray | None = None
    dock: int = -1
    est_end: float = 0.0


class SimFleet:
    """Executes commitments on simulated LQR + APF trajectories (see the module docstring)."""

    def __init__(self, scenario, cfg, *, params: DynamicsParams | None = None,
                 max_sim_s: float = 200_000.0, trace_every_s: float = 0.0):
        self.cfg = cfg
        self.scenario = scenario
        self.params = params or DynamicsParams()
        self.dt = self.params.dt_s
        self.max_sim_s = max_sim_s
        n, m = scenario.n_robots, scenario.n_tasks
        self.v_max, self.a_max, self.radius = robot_limits(scenario, cfg)
        self.dyn = FleetDynamics(scenario.robot_xy.astype(float), params=self.params,
                                 v_max_mps=self.v_max, a_max_mps2=self.a_max, radius_m=self.radius)
        self.floor = np.asarray(scenario.floor, dtype=float)
        self.rate = charge_rate_per_s(cfg, self.v_max)
        self.soc = scenario.robot_soc.astype(float).copy()
        self.jobs = [deque() for _ in range(n)]
        self.phase = np.zeros(n, dtype=int)
        self.dwell_until = np.zeros(n)
        self.failed = np.zeros(n, dtype=bool)
        self.removed = np.zeros(n, dtype=bool)
        self.dock_xy = scenario.dock_xy.astype(float)
        k = len(self.dock_xy)
        self.dock_queue = [[] for _ in range(k)]
        self.dock_occupant = np.full(k, -1)
        self.dock_free = np.zeros(k)  # reservation ledger: estimated end of the latest stop
        self.charge_log: list = []  # (robot, dock, arrive, start, end), realised
        self._charge_arrive = np.zeros(n)
        self._charge_start = np.zeros(n)
        init_fleet_records(self, n, m)
        self.events: list = []  # (time, event, robot index, task index) for nodes to publish
        self.now = 0.0
        self.sim_wall_s = 0.0
        self._event = False
        self._last_dist = np.zeros(n)
        # optional trajectory trace for plots: (time [s], positions (N, 2), SOC (N,), phase (N,))
        self.trace: list = []
        self._trace_steps = int(round(trace_every_s / self.dt)) if trace_every_s > 0 else 0
        self.refresh()

    # --- the interface DispatchEnv uses --------------------------------------------------
    @property
    def positions(self) -> np.ndarray:
        return self.dyn.state[:, :2]

    def idle(self, now: float) -> np.ndarray:
        return np.array([not q for q in self.jobs], dtype=bool) & ~self.failed

    def start(self, now: float) -> None:
        for j in np.flatnonzero(self.soc < self.cfg.charge_threshold):
            self.plan_charge(int(j), now)

    def commit(self, j: int, task: int, origin, dest, now: float):
        exec_est = max(now, float(self.free_time[j]))
        start_pos = self.free_pos[j].copy()
        trto_est = float(distance(start_pos, origin))
        self.jobs[j].append(Job("task", task, np.asarray(origin, float), np.asarray(dest, float)))
        if len(self.jobs[j]) == 1:
            self._start_head(j, now)
        self.refresh()
        return exec_est, start_pos, trto_est

    def plan_charge(self, j: int, ready_s: float) -> None:
        """Queue a charging stop for robot ``j`` (first, if it is idle)."""
        if not len(self.dock_xy):
            return
        self.jobs[j].appendleft(self._reserve_dock(j, self.positions[j], ready_s, self.soc[j]))
        if len(self.jobs[j]) == 1 or self.phase[j] == IDLE:
            self._start_head(j, ready_s)
        self.refresh()

    def next_event_after(self, now: float) -> float:
        return next_busy_event(self.free_time, self.idle(now), now, self.dt)

    def advance(self, now: float, until: float) -> float:
        """Step the physics until ``until`` or until a robot becomes idle or starts a task."""
        self._event = False
        t0 = time.perf_counter()
        while self.dyn.time_s + self.dt <= until + 1e-9:
            self._step()
            if self._event:
                break
            if self.dyn.time_s > self.max_sim_s:
                self._stuck()
        self.sim_wall_s += time.perf_counter() - t0
        self.now = self.dyn.time_s if self._event else max(until, self.now)
        self.refresh()
        return self.now

    def finish(self) -> None:
        """Run until every robot has done all its work."""
        t0 = time.perf_counter()
        while any(self.jobs):
            self._step()
            if self.dyn.time_s > self.max_sim_s:
                self._stuck()
        self.sim_wall_s += time.perf_counter() - t0
        self.now = max(self.now, self.dyn.time_s)
        self.refresh()

    def extra_summary(self) -> dict:
        d = self.dyn
        return {"collisions": int(d.collisions),
                "min_separation": float(d.min_separation_m) if np.isfinite(d.min_separation_m) else None,
                "max_speed": float(d.max_speed_mps), "max_accel": float(d.max_accel_mps2),
                "sim_steps": int(d.steps), "sim_seconds": float(self.sim_wall_s)}

    def state_names(self) -> list:
        """Each robot's state name: ``"failed"``, else its phase's name (``PHASE_NAMES``); the
        phases read once with ``tolist`` (not one numpy scalar per robot: ~0.2 ms per fleet state
        at 1000 robots)."""
        names = [PHASE_NAMES[p] for p in self.phase.tolist()]
        for j in np.flatnonzero(self.failed[:len(names)]).tolist():
            names[j] = "failed"
        return names

    # --- faults, a changing fleet, cancellation (same contract as KinematicFleet) ---------
    def fail(self, j: int, t: float) -> list:
        """Robot j stops where it is (it brakes, then stays an obstacle); its work is returned."""
        affected = self._drop_jobs(j, t, keep_head=False)
        self.dyn.set_frozen(j, True)
        self.failed[j] = True
        self.events.append((t, "failed", j, -1))
        self.refresh()
        return affected

    def recover(self, j: int, t: float) -> None:
        self.dyn.set_frozen(j, False)
        if not self.removed[j]:
            self.failed[j] = False
        self.refresh()

    def remove(self, j: int, t: float) -> list:
        """Robot j finishes its task under way, then takes nothing new."""
        affected = self._drop_jobs(j, t, keep_head=True)
        self.failed[j] = self.removed[j] = True
        self.refresh()
        return affected

    def withdraw(self, task: int, t: float):
        """Cancel a committed task: a queued one is dropped; one under way stops the robot."""
        for j, q in enumerate(self.jobs):
            for idx, job in enumerate(q):
                if job.kind != "task" or job.task != task:
                    continue
                state = "withdrawn"
                if idx == 0 and self.phase[j] in (TO_ORIGIN, DWELL_PICK, TO_DEST, DWELL_DROP):
                    state = "stopped"
                    self.task_time_s[j] += t - self.exec_start[task]
                    self.dyn.set_goal(j, self.positions[j].copy())
                del q[idx]
                self.exec_start[task] = self.pickup_time[task] = np.nan
                self.start_pos[task] = np.nan
                if idx == 0:
                    self._start_head(j, t)
                self.refresh()
                return j, state, []
        return None

    def add_robot(self, xy, soc: float, t: float, *, v_max: float, a_max: float, radius: float) -> int:
        j = self.dyn.add_robot(xy, v_max_mps=v_max, a_max_mps2=a_max, radius_m=radius)
        grow = {"soc": soc, "phase": IDLE, "dwell_until": 0.0, "failed": False, "removed": False,
                "_charge_arrive": 0.0, "_charge_start": 0.0, "distance_m": 0.0, "empty_m": 0.0,
                "task_time_s": 0.0, "_last_dist": 0.0, "v_max": v_max, "a_max": a_max,
                "radius": radius}
        for name, value in grow.items():
            setattr(self, name, np.append(getattr(self, name), value))
        self.rate = charge_rate_per_s(self.cfg, self.v_max)
        self.jobs.append(deque())
        self.refresh()
        return j

    def _drop_jobs(self, j: int, t: float, *, keep_head: bool) -> list:
        """Take robot j's work away (all, or all but a task under way); returns it."""
        affected, keep = [], deque()
        pos = self.positions[j].copy()
        for idx, job in enumerate(self.jobs[j]):
            head = idx == 0
            if job.kind == "charge":
                if head and keep_head and keep:
                    keep.append(job)
                    continue
                k = job.dock
                if j in self.dock_queue[k]:
                    self.dock_queue[k].remove(j)
                if self.dock_occupant[k] == j:
                    self.dock_occupant[k] = -1
                    self.charge_log.append((j, k, self._charge_start[j], self._charge_start[j], t))
                else:
                    self.charges -= 1  # a stop that will not happen
                continue
            started = head and self.phase[j] in (TO_ORIGIN, DWELL_PICK, TO_DEST, DWELL_DROP)
            if started and keep_head:
                keep.append(job)
                continue
            if started:
                state = "before_pickup" if self.phase[j] in (TO_ORIGIN, DWELL_PICK) else "after_pickup"
                affected.append((job.task, state, pos.copy()))
                self.task_time_s[j] += t - self.exec_start[job.task]
            else:
                affected.append((job.task, "unstarted", None))
            self.exec_start[job.task] = self.pickup_time[job.task] = np.nan
            self.start_pos[job.task] = np.nan
        self.jobs[j] = keep
        if not keep:
            self.phase[j] = IDLE
            self.dyn.set_goal(j, pos)
        return affected

    def rebuild(self, plans: dict, now: float) -> None:
        """Give robots back the work they had in a published state (a restarted simulator):
        ``plans[j] = {"state", "task": (i, origin, dest) | None, "queued": [(i, origin, dest)],
        "dock": k | None}``. A task under way continues from its phase (``to_origin``:
        drives to the origin; ``to_destination``: already picked up, drives to the
        destination), without a second ``started`` event (``exec_start`` / ``start_pos`` /
        ``pickup_time`` of its index are the caller's to set); queued tasks follow; a
        charging stop at the head keeps its dock: the charging robot holds the dock, the
        others queue for it (to_dock before waiting_dock, nearest first). Every robot's
        jobs must be empty (``_drop_jobs`` first)."""
        queue_of = {}
        for j, plan in plans.items():
            q = self.jobs[j]
            state, dock = plan.get("state"), plan.get("dock")
            if dock is not None and state in ("to_dock", "waiting_dock", "charging") and 0 <= dock < len(self.dock_xy):
                travel = float(travel_time(float(distance(self.positions[j], self.dock_xy[dock])),
                                           self.v_max[j], self.a_max[j]))
                end = now + (0.0 if state == "charging" else travel) + (1.0 - self.soc[j]) / float(self.rate[j])
                q.append(Job("charge", dock=int(dock), est_end=end))
                self.dock_free[dock] = max(self.dock_free[dock], end)
                rank = (0 if state == "charging" else 1 if state == "to_dock" else 2,
                        float(distance(self.positions[j], self.dock_xy[dock])))
                queue_of.setdefault(int(dock), []).append((rank, j, state))
            task = plan.get("task")
            if task is not None:
                i, origin, dest = task
                q.append(Job("task", int(i), np.asarray(origin, float), np.asarray(dest, float)))
                if state == "to_destination":
                    self.phase[j] = TO_DEST
                    self.dyn.set_goal(j, q[0].dest)
                else:
                    self.phase[j] = TO_ORIGIN
                    self.dyn.set_goal(j, q[0].origin)
            for i, origin, dest in plan.get("queued", ()):
                q.append(Job("task", int(i), np.asarray(origin, float), np.asarray(dest, float)))
            if q and task is None and q[0].kind == "task":
                self._start_head(j, now)  # queued work only: it starts now (a started event)
        for k, entries in queue_of.items():
            entries.sort()
            self.dock_queue[k] = [j for _, j, _ in entries]
            for _, j, state in entries:
                if state == "charging" and self.dock_occupant[k] == -1:
                    self.dock_occupant[k] = j
                    self.phase[j] = CHARGING
                    self._charge_start[j] = now
                    self.dyn.set_goal(j, self.dock_xy[k])
                else:
                    self._route_to_dock(j)
        self.refresh()

    # --- estimates (decision-time, kinematic from the live state) ------------------------
    def refresh(self) -> None:
        """Recompute free_time / free_pos / free_soc / n_pending from the live state."""
        n = len(self.jobs)
        cfg = self.cfg
        self.free_time = np.full(n, self.now)
        self.free_pos = self.positions.copy()
        self.free_soc = self.soc.copy()
        self.n_pending = np.zeros(n, dtype=int)
        ledger = self.dock_free.copy()
        for j in range(n):
            q = self.jobs[j]
            if not q:
                continue
            t, p, s = max(self.now, self.dyn.time_s), self.positions[j].copy(), float(self.soc[j])
            v, a = self.v_max[j], self.a_max[j]
            for idx, job in enumerate(q):
                head = idx == 0
                if job.kind == "task":
                    if not head:
                        self.n_pending[j] += 1
                    legs = []
                    if not head or self.phase[j] in (TO_ORIGIN,):
                        legs.append(float(distance(p, job.origin)))
                        p = job.origin
                    if head and self.phase[j] == DWELL_PICK:
                        t = max(t, self.dwell_until[j])
                    elif not head or self.phase[j] == TO_ORIGIN:
                        t += cfg.pickup_s
                    if self.phase[j] == DWELL_DROP and head:
                        t = max(t, self.dwell_until[j])
                    else:
                        legs.append(float(distance(p, job.dest)))
                        t += cfg.dropoff_s
                    t += float(np.sum(travel_time(np.array(legs), v, a))) if legs else 0.0
                    s -= sum(legs) / cfg.battery_capacity_m
                    p = job.dest
                    nxt = q[idx + 1] if idx + 1 < len(q) else None
                    if s < cfg.charge_threshold and len(self.dock_xy) and (nxt is None or nxt.kind != "charge"):
                        k, _, start, d = choose_dock(p, t, self.dock_xy, ledger, v, a)
                        s -= d / cfg.battery_capacity_m
                        t = start + (1.0 - s) / float(self.rate[j])
                        ledger[k] = t
                        p, s = self.dock_xy[k], 1.0
                else:
                    k = job.dock
                    if head and self.phase[j] == CHARGING:
                        t += (1.0 - s) / float(self.rate[j])
                    else:
                        d = float(distance(p, self.dock_xy[k]))
                        s -= d / cfg.battery_capacity_m
                        t = max(t + float(travel_time(d, v, a)), job.est_end - (1.0 - s) / float(self.rate[j]))
                        t += (1.0 - s) / float(self.rate[j])
                    p, s = self.dock_xy[k], 1.0
            self.free_time[j], self.free_pos[j], self.free_soc[j] = t, p, s

    # --- internals ---------------------------------------------------------------------
    def _reserve_dock(self, j: int, pos, ready_s: float, soc: float) -> Job:
        k, _, start, d = choose_dock(pos, ready_s, self.dock_xy, self.dock_free,
                                     self.v_max[j], self.a_max[j])
        end = start + (1.0 - (soc - d / self.cfg.battery_capacity_m)) / float(self.rate[j])
        self.dock_free[k] = end
        self.dock_queue[k].append(j)
        self.charges += 1
        return Job("charge", dock=k, est_end=end)

    def _waiting_spot(self, k: int, j: int) -> np.ndarray:
        q = self.dock_queue[k]
        rank = q.index(j) if j in q else len(q)
        dock = self.dock_xy[k]
        inward = 1.0 if dock[1] < self.floor[1] / 2 else -1.0
        spot = dock + np.array([0.0, inward * 2.5 * max(rank, 1)])
        return np.clip(spot, 0.0, self.floor)

    def _rest_spot(self, k: int, j: int) -> np.ndarray:
        dock = self.dock_xy[k]
        inward = 1.0 if dock[1] < self.floor[1] / 2 else -1.0
        side = 1.0 if j % 2 == 0 else -1.0
        return np.clip(dock + np.array([side * 3.0, inward * 1.5]), 0.0, self.floor)

    def _start_head(self, j: int, t: float) -> None:
        """Begin robot j's first job at time t (or go idle)."""
        q = self.jobs[j]
        if not q:
            self.phase[j] = IDLE
            self._event = True
            self.events.append((t, "idle", j, -1))
            return
        job = q[0]
        if job.kind == "task":
            self.exec_start[job.task] = t
            self.start_pos[job.task] = self.positions[j]
            self.phase[j] = TO_ORIGIN
            self.dyn.set_goal(j, job.origin)
            self._event = True
            self.events.append((t, "started", j, job.task))
        else:
            self._charge_arrive[j] = np.nan
            self.phase[j] = TO_DOCK
            self._route_to_dock(j)
            self.events.append((t, "to_dock", j, -1))

    def _dock_ready_for(self, j: int, k: int) -> bool:
        return self.dock_occupant[k] == -1 and self.dock_queue[k] and self.dock_queue[k][0] == j

    def _route_to_dock(self, j: int) -> None:
        k = self.jobs[j][0].dock
        if self._dock_ready_for(j, k):
            self.phase[j] = TO_DOCK
            self.dyn.set_goal(j, self.dock_xy[k])
        else:
            self.phase[j] = WAIT_DOCK
            self.dyn.set_goal(j, self._waiting_spot(k, j))

    def _step(self) -> None:
        d = self.dyn
        d.step()
        t = d.time_s
        moved = d.distance_m - self._last_dist
        self._last_dist = d.distance_m.copy()
        self.soc -= moved / self.cfg.battery_capacity_m
        self.distance_m += moved
        self.empty_m += np.where(EMPTY[self.phase], moved, 0.0)
        charging = self.phase == CHARGING
        if charging.any():
            self.soc[charging] = np.minimum(1.0, self.soc[charging] + self.rate[charging] * self.dt)
        reached = d.reached()
        todo = np.flatnonzero(
            (reached & MOVING[self.phase])
            | (charging & (self.soc >= 1.0))
            | (DWELL[self.phase] & (self.dwell_until <= t + 1e-9))
            | (self.phase == WAIT_DOCK))
        for j in todo:
            self._on_waypoint(int(j), t, bool(reached[j]))
        if self._trace_steps and d.steps % self._trace_steps == 0:
            self.trace.append((t, self.positions.copy(), self.soc.copy(), self.phase.copy()))

    def _on_waypoint(self, j: int, t: float, reached: bool) -> None:
        ph = self.phase[j]
        job = self.jobs[j][0]
        cfg = self.cfg
        if ph == TO_ORIGIN:
            self.phase[j] = DWELL_PICK
            self.dwell_until[j] = t + cfg.pickup_s
            if cfg.pickup_s <= 0:
                self._on_waypoint(j, t, reached)
        elif ph == DWELL_PICK:
            self.pickup_time[job.task] = t
            self.events.append((t, "picked_up", j, job.task))
            self.phase[j] = TO_DEST
            self.dyn.set_goal(j, job.dest)
        elif ph == TO_DEST:
            self.phase[j] = DWELL_DROP
            self.dwell_until[j] = t + cfg.dropoff_s
            if cfg.dropoff_s <= 0:
                self._on_waypoint(j, t, reached)
        elif ph == DWELL_DROP:
            self.delivery_time[job.task] = t
            self.task_time_s[j] += t - self.exec_start[job.task]
            self.events.append((t, "delivered", j, job.task))
            self.jobs[j].popleft()
            if self.soc[j] < cfg.charge_threshold and len(self.dock_xy):
                self.jobs[j].appendleft(self._reserve_dock(j, self.positions[j], t, self.soc[j]))
            self._start_head(j, t)
        elif ph == WAIT_DOCK:
            if self._dock_ready_for(j, job.dock):
                self._route_to_dock(j)
            elif reached:
                self.dyn.set_goal(j, self._waiting_spot(job.dock, j))
        elif ph == TO_DOCK:
            k = job.dock
            if not self._dock_ready_for(j, k):
                self._route_to_dock(j)
                return
            self.dock_occupant[k] = j
            self._charge_start[j] = t
            self.phase[j] = CHARGING
            self.events.append((t, "charging", j, -1))
        elif ph == CHARGING:
            k = job.dock
            self.dock_occupant[k] = -1
            self.dock_queue[k].remove(j)
            if not self.dock_queue[k]:
                self.dock_free[k] = min(self.dock_free[k], t)
            self.charge_log.append((j, k, self._charge_start[j], self._charge_start[j], t))
            self.soc[j] = 1.0
            self.jobs[j].popleft()
            if not self.jobs[j]:
                self.dyn.set_goal(j, self._rest_spot(k, j))
            self._start_head(j, t)

    def _stuck(self) -> None:
        busy = [f"r{j}:{PHASE_NAMES[self.phase[j]]}" for j in range(len(self.jobs)) if self.jobs[j]]
        raise SimulationError(f"simulation passed {self.max_sim_s:.0f} s with work left: {busy}")
