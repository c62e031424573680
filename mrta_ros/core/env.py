"""The discrete-event dispatch environment (SPEC.md "Queues and decisions").

Arrived, unassigned tasks wait in the *buffer* in arrival order; the
*look-ahead* (LA) is its first L entries and a task's LA-entry time is the
moment it first enters the LA. A *decision epoch* is any moment at which the
LA is non-empty, some robot is idle and some (task, robot) pair is feasible.
At an epoch the policy picks an LA slot, then a robot eligible for it; the
pair is committed, the LA refilled at once, and this repeats at the same
instant while the three conditions hold. Between epochs time advances to the
next task arrival or the next moment a robot becomes idle or eligible.

Observation (:class:`Observation`), at an epoch
    LA tasks (L, 6): origin x, y; destination x, y; origin-destination
    distance [m]; wait since LA entry [s]. Slots past the real ones repeat
    slot 0 (the longest-waiting task, as the paper pads) and are masked.
    Robots (N, 4): position at the time it will be free [m], time until free
    [s], SOC at that time. Pair matrices (L, N): feasibility, estimated
    pick-up time, TRTO and TTGT if that pair were committed.
Action
    ``step(slot, robot)``: an LA slot with ``task_mask`` set and a robot with
    ``elig[slot, robot]`` set. Anything else raises :class:`InvalidAction`.
Reward
    -(TRTO + alpha * TTGT) of the committed pair, from the decision-time
    (kinematic) estimate. Under the kinematic model it is exact.
Termination
    When every task of the scenario has been committed; ``summary()`` then
    holds the episode's figures (realised ones under the lqr_apf model).

The fleet that executes commitments is pluggable: :class:`KinematicFleet`
(analytic, exact) here, ``sim_node.fleet.SimFleet`` (LQR + APF) for realised
runs. Both expose the attributes and methods documented on KinematicFleet.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import ModelConfig
from .kinematics import (charge_rate_per_s, choose_dock, distance, nearest_dock_distance,
                         travel_time)
from .scenario import Scenario


FAULT_KINDS = ("fail", "recover", "add", "remove", "cancel")


@dataclass(frozen=True)
class Fault:
    """A scheduled fault or cancellation: ``kind`` on ``target`` (robot or task id) at ``time``."""

    time: float
    kind: str
    target: str
    xy: tuple | None = None  # add: where the robot joins (default: a free spot near the centre)


def parse_faults(spec: str) -> list:
    """Parse ``fail:r3@400,recover:r3@700,add:r10@500,add:r11@600/12.5/40,remove:r4@800,
    cancel:t7@300`` (times in sim seconds) into sorted :class:`Fault` records."""
    out = []
    for i, item in enumerate(x.strip() for x in spec.split(",") if x.strip()):
        try:
            kind, rest = item.split(":", 1)
            target, when = rest.split("@", 1)
            parts = when.split("/")
            time_s = float(parts[0])
            xy = (float(parts[1]), float(parts[2])) if len(parts) == 3 else None
            if len(parts) not in (1, 3):
                raise ValueError
        except ValueError:
            raise ValueError(f"fault #{i + 1} {item!r}: expected KIND:ID@TIME "
                             f"(or add:ID@TIME/X/Y), KIND one of {', '.join(FAULT_KINDS)}") from None
        if kind not in FAULT_KINDS:
            raise ValueError(f"fault #{i + 1} {item!r}: unknown kind {kind!r} "
                             f"(one of {', '.join(FAULT_KINDS)})")
        if not np.isfinite(time_s) or time_s < 0 or not target:
            raise ValueError(f"fault #{i + 1} {item!r}: time must be a finite number >= 0 and the id "
                             "non-empty")
        out.append(Fault(time_s, kind, target, xy))
    return sorted(out, key=lambda f: f.time)


class InvalidAction(ValueError):
    """A policy chose a masked slot or an ineligible robot."""


class DeadlockError(RuntimeError):
    """No task can ever be served again (e.g. no robot has the battery for it)."""


@dataclass
class Observation:
    """What a policy sees at a decision epoch (raw units; see the module docstring)."""

    now: float
    la_tasks: np.ndarray  # (L,) int: task index per slot (padded slots repeat slot 0)
    tasks: np.ndarray  # (L, 6)
    task_real: np.ndarray  # (L,) bool
    task_mask: np.ndarray  # (L,) bool: real and some robot feasible
    la_entry: np.ndarray  # (L,) [s]
    robots: np.ndarray  # (N, 4)
    robot_ok: np.ndarray  # (N,) bool: fewer than Q unstarted commitments and not failed
    idle: np.ndarray  # (N,) bool
    elig: np.ndarray  # (L, N) bool
    exec_start: np.ndarray  # (N,) [s] absolute: when a new commitment would start
    pickup_at: np.ndarray  # (L, N) [s] absolute estimated pick-up time
    pickup_s: np.ndarray  # (L, N) [s] relative to now
    trto_m: np.ndarray  # (L, N)
    ttgt_s: np.ndarray  # (L, N)
    floor: np.ndarray  # (2,)
    alpha: float

    @property
    def n_slots(self) -> int:
        return len(self.la_tasks)

    @property
    def n_robots(self) -> int:
        return len(self.robots)


def robot_limits(scenario: Scenario, cfg: ModelConfig):
    """Per-robot (v_max, a_max, radius), scenario values over model defaults."""
    def pick(arr, default):
        return np.where(np.isnan(arr), default, arr).astype(float)

    return (pick(scenario.robot_v_max, cfg.v_max_mps), pick(scenario.robot_a_max, cfg.a_max_mps2),
            pick(scenario.robot_radius, cfg.robot_radius_m))


def _trapezoid_fraction(d: float, tau: float, v: float, a: float) -> float:
    """Share of a rest-to-rest trip of length d covered after tau seconds (trapezoid)."""
    if d <= 0:
        return 1.0
    total = float(travel_time(d, v, a))
    tau = min(max(tau, 0.0), total)
    if d >= v * v / a:
        ta = v / a
        if tau <= ta:
            s = 0.5 * a * tau * tau
        elif tau <= total - ta:
            s = 0.5 * v * ta + v * (tau - ta)
        else:
            r = total - tau
            s = d - 0.5 * a * r * r
    else:
        half = total / 2
        s = 0.5 * a * tau * tau if tau <= half else d - 0.5 * a * (total - tau) ** 2
    return min(1.0, max(0.0, s / d))


def build_observation(*, now: float, cfg: ModelConfig, floor, la_tasks, origin, dest, la_entry,
                      near_dock_m, free_pos, free_time, free_soc, n_pending, failed, idle,
                      v_max, a_max) -> Observation:
    """The observation at an epoch, from the real LA tasks (n <= L) and the fleet's free-state.

    Pure: the offline environment and the planner / executor nodes (which get
    these inputs over the wire) both call it, so they see identical numbers.
    The LA is padded to L by repeating slot 0 (the longest-waiting task).
    """
    n_real = len(la_tasks)
    pad = [0] * (cfg.la_length - n_real)
    idx = np.r_[np.arange(n_real), np.array(pad, dtype=int)].astype(int)
    slots = np.asarray(la_tasks, dtype=int)[idx] if n_real else np.zeros(cfg.la_length, dtype=int)
    real = np.arange(cfg.la_length) < n_real
    origin = np.asarray(origin, dtype=float).reshape(-1, 2)[idx]
    dest = np.asarray(dest, dtype=float).reshape(-1, 2)[idx]
    la_entry = np.asarray(la_entry, dtype=float)[idx]
    near = np.asarray(near_dock_m, dtype=float)[idx]
    free_pos = np.asarray(free_pos, dtype=float).reshape(-1, 2)
    free_time = np.asarray(free_time, dtype=float)
    free_soc = np.asarray(free_soc, dtype=float)
    od = distance(origin, dest)
    exec_start = np.maximum(now, free_time)
    d1 = distance(free_pos[None, :, :], origin[:, None, :])  # (L, N)
    pickup_at = exec_start[None, :] + travel_time(d1, np.asarray(v_max)[None, :],
                                                  np.asarray(a_max)[None, :])
    soc_need = (d1 + (od + near)[:, None]) / cfg.battery_capacity_m
    robot_ok = (np.asarray(n_pending) < cfg.max_unstarted) & ~np.asarray(failed, dtype=bool)
    elig = robot_ok[None, :] & (free_soc[None, :] - soc_need >= cfg.reserve_soc)
    tasks = np.column_stack([origin, dest, od, now - la_entry])
    robots = np.column_stack([free_pos, np.maximum(0.0, free_time - now), free_soc])
    return Observation(
        now=now, la_tasks=slots, tasks=tasks, task_real=real,
        task_mask=real & elig.any(axis=1), la_entry=la_entry, robots=robots,
        robot_ok=robot_ok, idle=np.asarray(idle, dtype=bool), elig=elig, exec_start=exec_start,
        pickup_at=pickup_at, pickup_s=pickup_at - now, trto_m=d1,
        ttgt_s=exec_start[None, :] - la_entry[:, None],
        floor=np.asarray(floor, dtype=float), alpha=cfg.alpha)


def init_fleet_records(fleet, n: int, m: int) -> None:
    """The figures every fleet keeps (the environment's summary reads them).

    Per robot (n): ``distance_m``, ``empty_m`` (no load: to origins and docks), ``task_time_s``
    (execution start to delivery). Per task (m), realised: ``exec_start``, ``start_pos``,
    ``pickup_time``, ``delivery_time`` (NaN until reached). ``charges``: charging stops.
    """
    fleet.charges = 0
    fleet.distance_m = np.zeros(n)
    fleet.empty_m = np.zeros(n)
    fleet.task_time_s = np.zeros(n)
    fleet.exec_start = np.full(m, np.nan)
    fleet.start_pos = np.full((m, 2), np.nan)
    fleet.pickup_time = np.full(m, np.nan)
    fleet.delivery_time = np.full(m, np.nan)


class KinematicFleet:
    """Executes commitments under the kinematic model, analytically.

    Per robot (arrays of length N): ``free_time`` [s] when it is free of all
    commitments, charging included; ``free_pos`` [m] and ``free_soc`` then;
    ``n_pending`` unstarted commitments; ``failed``. Per task (length M),
    realised: ``exec_start``, ``start_pos``, ``pickup_time``, ``delivery_time``.
    Totals: ``charges``, ``distance_m``, ``empty_m``, ``task_time_s`` (N,).
    """

    def __init__(self, scenario: Scenario, cfg: ModelConfig):
        self.cfg = cfg
        n, m = scenario.n_robots, scenario.n_tasks
        self.v_max, self.a_max, self.radius = robot_limits(scenario, cfg)
        self.free_time = np.zeros(n)
        self.free_pos = scenario.robot_xy.astype(float).copy()
        self.free_soc = scenario.robot_soc.astype(float).copy()
        self.pending: list = [[] for _ in range(n)]  # exec starts of unstarted commitments
        self.n_pending = np.zeros(n, dtype=int)
        self.next_start = np.full(n, np.inf)
        self.failed = np.zeros(n, dtype=bool)
        self.dock_xy = scenario.dock_xy.astype(float)
        self.dock_free = np.zeros(len(self.dock_xy))
        self.charge_log: list = []  # (robot, dock, arrive, start, end)
        init_fleet_records(self, n, m)
        self.now = 0.0
        # The plan, for faults and cancellations: per robot its legs
        # (t0, t1, p0, p1, soc0, soc1, kind, task) in time order, and its commitments
        # [task, exec_start, pickup, delivery, snapshot of the free-state before it].
        self.legs: list = [[] for _ in range(n)]
        self.commitments: list = [[] for _ in range(n)]
        self.removed = np.zeros(n, dtype=bool)

    # --- the interface the environment uses -------------------------------------------
    def idle(self, now: float) -> np.ndarray:
        return (self.free_time <= now) & ~self.failed

    def start(self, now: float) -> None:
        """Plan the charging stops of robots that begin below the threshold (index order)."""
        for j in np.flatnonzero(self.free_soc < self.cfg.charge_threshold):
            self.plan_charge(int(j), now)

    def commit(self, j: int, task: int, origin, dest, now: float):
        """Commit ``task`` to robot ``j``; returns (exec_start, start_pos, trto)."""
        self.now = now
        exec_start = max(now, float(self.free_time[j]))
        start_pos = self.free_pos[j].copy()
        d1 = float(distance(start_pos, origin))
        d2 = float(distance(origin, dest))
        t1 = float(travel_time(d1, self.v_max[j], self.a_max[j]))
        t2 = float(travel_time(d2, self.v_max[j], self.a_max[j]))
        pickup = exec_start + t1 + self.cfg.pickup_s
        delivery = pickup + t2 + self.cfg.dropoff_s
        self.commitments[j].append([task, exec_start, pickup, delivery])
        soc0 = float(self.free_soc[j])
        soc1 = soc0 - d1 / self.cfg.battery_capacity_m
        soc2 = soc1 - d2 / self.cfg.battery_capacity_m
        self.legs[j] += [(exec_start, exec_start + t1, start_pos, np.asarray(origin, float), soc0, soc1,
                          "to_origin", task),
                         (pickup, pickup + t2, np.asarray(origin, float), np.asarray(dest, float), soc1,
                          soc2, "to_destination", task)]
        self.exec_start[task] = exec_start
        self.start_pos[task] = start_pos
        self.pickup_time[task] = pickup
        self.delivery_time[task] = delivery
        self.distance_m[j] += d1 + d2
        self.empty_m[j] += d1
        self.task_time_s[j] += delivery - exec_start
        if exec_start > now:
            self.pending[j].append(exec_start)
            self._sync_pending(j)
        self.free_time[j] = delivery
        self.free_pos[j] = np.asarray(dest, dtype=float)
        self.free_soc[j] -= (d1 + d2) / self.cfg.battery_capacity_m
        if self.free_soc[j] < self.cfg.charge_threshold:
            self.plan_charge(j, delivery)
        return exec_start, start_pos, d1

    def plan_charge(self, j: int, ready_s: float) -> None:
        """Reserve the dock where robot ``j`` (free at ``ready_s``) starts charging earliest."""
        if not len(self.dock_xy):
            return
        k, arrive, start, d = choose_dock(self.free_pos[j], ready_s, self.dock_xy, self.dock_free,
                                          self.v_max[j], self.a_max[j])
        soc_arrive = self.free_soc[j] - d / self.cfg.battery_capacity_m
        end = start + (1.0 - soc_arrive) / float(charge_rate_per_s(self.cfg, self.v_max[j]))
        self.dock_free[k] = end
        self.charges += 1
        self.charge_log.append((j, k, arrive, start, end))
        soc0 = float(self.free_soc[j])
        self.legs[j] += [(ready_s, arrive, self.free_pos[j].copy(), self.dock_xy[k].copy(), soc0,
                          soc_arrive, "to_dock", -1),
                         (start, end, self.dock_xy[k].copy(), self.dock_xy[k].copy(), soc_arrive, 1.0,
                          "charging", -1)]
        self.distance_m[j] += d
        self.empty_m[j] += d
        self.free_time[j] = end
        self.free_pos[j] = self.dock_xy[k]
        self.free_soc[j] = 1.0

    def next_event_after(self, now: float) -> float:
        """The next moment > now at which a robot becomes idle or eligible."""
        times = np.concatenate([self.free_time[self.free_time > now],
                                self.next_start[self.next_start > now]])
        return float(times.min()) if len(times) else np.inf

    def advance(self, now: float, until: float) -> float:
        """Move time to ``until``; commitments whose start has passed are started."""
        self.now = until
        for j in np.flatnonzero(self.next_start <= until):
            self._sync_pending(int(j))
        return until

    def finish(self) -> None:
        """Run out all remaining work (nothing to do analytically)."""

    # --- faults and cancellations ---------------------------------------------------------
    def position_at(self, j: int, t: float):
        """Where robot j is at time t, and its SOC, on its planned (trapezoidal) legs."""
        pos, soc = None, None
        for (t0, t1, p0, p1, s0, s1, kind, _) in self.legs[j]:
            if t < t0:
                break
            pos, soc = p1, s1
            if t < t1:
                if kind == "charging":
                    return p0.copy(), s0 + (s1 - s0) * (t - t0) / (t1 - t0)
                frac = _trapezoid_fraction(float(distance(p0, p1)), t - t0,
                                           self.v_max[j], self.a_max[j])
                return p0 + frac * (p1 - p0), s0 + frac * (s1 - s0)
        if pos is None:  # no leg has begun: where the first leg starts, or where it rests
            if self.legs[j]:
                first = self.legs[j][0]
                return first[2].copy(), float(first[4])
            return self.free_pos[j].copy(), float(self.free_soc[j])
        return np.asarray(pos, float).copy(), float(soc)

    def truncate(self, j: int, t: float, *, keep_task_under_way: bool = False) -> list:
        """Drop robot j's plan after time t; returns the tasks it no longer does.

        Each entry is (task, state, position): state "unstarted" (its execution had not
        begun at t), "before_pickup" or "after_pickup" (under way at t; position = where
        the robot stopped). With keep_task_under_way the task under way is finished first.
        """
        cut = t
        if keep_task_under_way:
            for task, start, pickup, delivery in self.commitments[j]:
                if start <= t < delivery:
                    cut = delivery
        pos, soc = self.position_at(j, cut)
        affected, kept = [], []
        for c in self.commitments[j]:
            task, start, pickup, delivery = c
            if delivery <= cut:
                kept.append(c)
            elif start >= cut:
                affected.append((task, "unstarted", None))
            else:
                affected.append((task, "before_pickup" if cut < pickup else "after_pickup", pos.copy()))
        self.commitments[j] = kept
        legs = []
        for leg in self.legs[j]:
            t0, t1, p0, p1, s0, s1, kind, task = leg
            d = float(distance(p0, p1))
            if t0 >= cut:
                self.distance_m[j] -= d
                if kind in ("to_origin", "to_dock"):
                    self.empty_m[j] -= d
                if kind == "charging":
                    self.charges -= 1
                continue
            if t1 > cut:
                p_cut, s_cut = self.position_at(j, cut)
                done = float(distance(p0, p_cut))
                self.distance_m[j] -= d - done
                if kind in ("to_origin", "to_dock"):
                    self.empty_m[j] -= d - done
                leg = (t0, cut, p0, p_cut, s0, s_cut, kind, task)
            legs.append(leg)
        self.legs[j] = legs
        self.charge_log = [c for c in self.charge_log if not (c[0] == j and c[3] >= cut)]
        for task, state, _ in affected:
            start = self.exec_start[task]
            if np.isfinite(start):  # commit() counted it whole: keep only what was done before cut
                self.task_time_s[j] -= self.delivery_time[task] - start
                self.task_time_s[j] += max(0.0, cut - start)
            self.exec_start[task] = self.pickup_time[task] = self.delivery_time[task] = np.nan
            self.start_pos[task] = np.nan
        self.free_time[j] = max(cut, self.now)
        self.free_pos[j] = pos
        self.free_soc[j] = soc
        self.pending[j] = []
        self._sync_pending(j)
        return affected

    def fail(self, j: int, t: float) -> list:
        """Robot j stops where it is at time t and takes nothing until it recovers."""
        affected = self.truncate(j, t)
        self.failed[j] = True
        return affected

    def recover(self, j: int, t: float) -> None:
        if not self.removed[j]:
            self.failed[j] = False
        self.free_time[j] = max(self.free_time[j], t)

    def remove(self, j: int, t: float) -> list:
        """Robot j finishes the task under way, then leaves: its unstarted work is returned."""
        affected = self.truncate(j, t, keep_task_under_way=True)
        self.failed[j] = self.removed[j] = True
        return affected

    def withdraw(self, task: int, t: float):
        """Cancel a committed task: unstarted -> withdrawn; under way -> the robot stops.

        Returns (robot, state, other affected tasks) or None if no robot holds it.
        """
        for j, commitments in enumerate(self.commitments):
            for c_task, start, pickup, delivery in commitments:
                if c_task != task or delivery <= t:
                    continue
                if start > t:  # unstarted: cut the plan where this commitment would start
                    affected = self.truncate(j, start)
                    state = "withdrawn"
                else:
                    affected = self.truncate(j, t)
                    state = "stopped"
                return j, state, [a for a in affected if a[0] != task]
        return None

    def add_robot(self, xy, soc: float, t: float, *, v_max: float, a_max: float, radius: float) -> int:
        """A robot joins at time t at xy; returns its index."""
        grow = {"free_time": t, "free_soc": soc, "n_pending": 0, "next_start": np.inf,
                "failed": False, "removed": False, "distance_m": 0.0, "empty_m": 0.0,
                "task_time_s": 0.0, "v_max": v_max, "a_max": a_max, "radius": radius}
        for name, value in grow.items():
            setattr(self, name, np.append(getattr(self, name), value))
        self.free_pos = np.vstack([self.free_pos, np.asarray(xy, float)[None]])
        self.pending.append([])
        self.legs.append([])
        self.commitments.append([])
        return len(self.free_time) - 1

    # --- helpers ---------------------------------------------------------------------
    def _sync_pending(self, j: int) -> None:
        self.pending[j] = [t for t in self.pending[j] if t > self.now]
        self.n_pending[j] = len(self.pending[j])
        self.next_start[j] = min(self.pending[j]) if self.pending[j] else np.inf


def _put(a: np.ndarray, pos: int, value) -> np.ndarray:
    """``np.insert(a, pos, value, axis=0)``; at the end (a request arriving now) as a
    concatenate, which costs a copy but not np.insert's ~20 us of bookkeeping."""
    if pos == len(a):
        return np.concatenate((a, np.asarray(value, dtype=a.dtype).reshape((1,) + a.shape[1:])))
    return np.insert(a, pos, value, axis=0)


class DispatchEnv:
    """The dispatch problem as an environment (see the module docstring)."""

    def __init__(self, scenario: Scenario, cfg: ModelConfig | None = None, *,
                 motion: str = "kinematic", fleet=None, sim_options: dict | None = None,
                 faults: list | None = None):
        self.scenario = scenario
        self.cfg = cfg or ModelConfig()
        self.motion = motion
        self.open_ended = False  # True in the task_buffer node: more tasks may be requested
        self._fault_plan = sorted(faults or [], key=lambda f: f.time)
        self._fleet_arg = fleet
        self._sim_options = sim_options or {}
        self.reset_state()

    def _make_fleet(self):
        if self._fleet_arg is not None:
            return self._fleet_arg(self.scenario, self.cfg)
        if self.motion == "kinematic":
            return KinematicFleet(self.scenario, self.cfg)
        if self.motion == "lqr_apf":
            from sim_node.fleet import SimFleet  # numpy + scipy only

            return SimFleet(self.scenario, self.cfg, **self._sim_options)
        raise ValueError(f"unknown motion model {self.motion!r} (kinematic | lqr_apf)")

    def reset_state(self) -> None:
        s = self.scenario
        m = s.n_tasks
        self.fleet = self._make_fleet()
        self.now = 0.0
        self.next_arrival = 0
        self.buffer: list = []
        self.la_entry = np.full(m, np.nan)
        self.commit_time = np.full(m, np.nan)
        self.robot_of = np.full(m, -1, dtype=int)
        self.est_trto = np.full(m, np.nan)
        self.est_ttgt = np.full(m, np.nan)
        self.assignments: list = []  # (task_id, robot_id, commit_time) in commit order
        self.decisions = 0
        self.done = False
        self._obs = None
        self.cancelled = np.zeros(m, dtype=bool)
        self.faults: list = list(self._fault_plan)
        self.events: list = []  # (time, event, task id or "", robot id or "", detail)
        self.counters = {"failed_robots": 0, "reassigned": 0, "cancelled": 0, "rejected_inputs": 0,
                         "restarts": 0}
        self._near_dock = nearest_dock_distance(s.task_dest, s.dock_xy) if m else np.zeros(0)
        self._od = distance(s.task_origin, s.task_dest) if m else np.zeros(0)
        self._task_index = {tid: i for i, tid in enumerate(s.task_ids)}

    def reset(self) -> Observation | None:
        """Start the episode; returns the first epoch's observation (None if none)."""
        self.reset_state()
        self.fleet.start(0.0)
        self._obs = self._advance_to_epoch()
        return self._obs

    # --- queue -----------------------------------------------------------------------
    def _admit(self) -> None:
        arr = self.scenario.task_arrival
        while self.next_arrival < len(arr) and arr[self.next_arrival] <= self.now:
            if not self.cancelled[self.next_arrival]:
                self.buffer.append(self.next_arrival)
            self.next_arrival += 1
        for i in self.buffer[:self.cfg.la_length]:
            if np.isnan(self.la_entry[i]):
                self.la_entry[i] = self.now

    def _all_committed(self) -> bool:
        return self.next_arrival >= self.scenario.n_tasks and not self.buffer

    def poll(self):
        """One turn of the event loop at the current time, without moving time.

        Returns an :class:`Observation` (a decision epoch), a float (the time to
        advance the fleet to: the next arrival or the fleet's next event), or None
        when every task has been committed. Drives both the offline loop below and
        the task_buffer node, whose fleet lives in another process.
        """
        self._apply_due_faults()
        self._admit()
        if self._all_committed() and not self.faults:
            return None
        obs = self._try_epoch()
        if obs is not None:
            self._obs = obs
            return obs
        arr = self.scenario.task_arrival
        t_arrival = arr[self.next_arrival] if self.next_arrival < len(arr) else np.inf
        t_fault = self.faults[0].time if self.faults else np.inf
        t_next = min(t_arrival, self.fleet.next_event_after(self.now), t_fault)
        if not np.isfinite(t_next) and not self.open_ended:
            la = [self.scenario.task_ids[i] for i in self.buffer[:self.cfg.la_length]]
            raise DeadlockError(f"at t={self.now:.3f} s no robot can ever serve the look-ahead "
                                f"tasks {la} (battery reserve rule or failed robots)")
        return float(t_next)

    def _advance_to_epoch(self) -> Observation | None:
        while True:
            r = self.poll()
            if r is None:
                self.fleet.finish()
                self.done = True
                self._obs = None
                return None
            if isinstance(r, Observation):
                return r
            self.now = self.fleet.advance(self.now, r)

    def _try_epoch(self) -> Observation | None:
        if not self.buffer:
            return None
        idle = self.fleet.idle(self.now)
        if not idle.any():
            return None
        obs = self._observe(idle)
        if obs.task_mask.any():
            return obs
        # An idle robot that can serve no LA task for lack of charge goes charging, so
        # that the episode always progresses.
        stuck = idle & ~obs.elig[obs.task_real].any(axis=0) & (self.fleet.free_soc < 1.0)
        for j in np.flatnonzero(stuck):
            self.fleet.plan_charge(int(j), self.now)
        return None

    def _observe(self, idle: np.ndarray) -> Observation:
        s, f = self.scenario, self.fleet
        la = self.buffer[:self.cfg.la_length]
        return build_observation(
            now=self.now, cfg=self.cfg, floor=s.floor, la_tasks=la,
            origin=s.task_origin[la], dest=s.task_dest[la], la_entry=self.la_entry[la],
            near_dock_m=self._near_dock[la], free_pos=f.free_pos, free_time=f.free_time,
            free_soc=f.free_soc, n_pending=f.n_pending, failed=f.failed, idle=idle,
            v_max=f.v_max, a_max=f.a_max)

    def add_task(self, task_id: str, origin, dest, arrival: float) -> int:
        """Add a task while running (the task_buffer's requests); returns its index.

        The task is inserted in arrival order among the tasks that have not yet
        arrived (ties after existing ones). An arrival earlier than the current
        time is taken as now: the buffer cannot serve the past.
        """
        s = self.scenario
        if task_id in self._task_index:
            raise ValueError(f"duplicate task id {task_id!r}")
        arrival = max(float(arrival), self.now)
        pos = self.next_arrival + int(np.searchsorted(s.task_arrival[self.next_arrival:], arrival,
                                                      side="right"))
        origin, dest = np.asarray(origin, float), np.asarray(dest, float)
        s.task_ids.insert(pos, task_id)
        s.task_arrival = _put(s.task_arrival, pos, arrival)
        s.task_origin = _put(s.task_origin, pos, origin)
        s.task_dest = _put(s.task_dest, pos, dest)
        for name, value in (("la_entry", np.nan), ("commit_time", np.nan), ("robot_of", -1),
                            ("est_trto", np.nan), ("est_ttgt", np.nan), ("cancelled", False)):
            setattr(self, name, _put(getattr(self, name), pos, value))
        self._near_dock = _put(self._near_dock, pos, nearest_dock_distance(dest, s.dock_xy))
        self._od = _put(self._od, pos, distance(origin, dest))
        for name in ("exec_start", "pickup_time", "delivery_time"):
            setattr(self.fleet, name, _put(getattr(self.fleet, name), pos, np.nan))
        self.fleet.start_pos = _put(self.fleet.start_pos, pos, np.full(2, np.nan))
        for i in range(pos, len(s.task_ids)):  # a request arriving now is appended: one entry
            self._task_index[s.task_ids[i]] = i
        return pos

    def task_index(self, task_id: str) -> int:
        return self._task_index[task_id]

    # --- faults, a changing fleet, cancellation ------------------------------------------
    def _apply_due_faults(self) -> None:
        while self.faults and self.faults[0].time <= self.now:
            f = self.faults.pop(0)
            try:
                self.apply_fault(f.kind, f.target, xy=f.xy)
            except ValueError as exc:
                self.counters["rejected_inputs"] += 1
                self._event("rejected", task=f.target if f.kind == "cancel" else "",
                            robot=f.target if f.kind != "cancel" else "", detail=str(exc))

    def _event(self, event: str, *, task: str = "", robot: str = "", detail: str = "") -> None:
        self.events.append((self.now, event, task, robot, detail))

    def _robot(self, robot_id: str) -> int:
        try:
            return self.scenario.robot_ids.index(robot_id)
        except ValueError:
            raise ValueError(f"unknown robot {robot_id!r}") from None

    def apply_fault(self, kind: str, target: str, *, xy=None) -> None:
        """Apply a fault now: fail / recover / add / remove a robot, or cancel a task.

        Rules (docs/model.md "Faults"): a failed robot stops where it is; its unstarted
        commitments return to the front of the buffer and its task under way is re-dispatched,
        from the original origin before pick-up, or as a recovery task from where the robot
        stopped after pick-up. A removed robot finishes its task under way and takes nothing
        new. Raises ValueError (nothing changed) for an unknown id or an impossible command.
        """
        f, s = self.fleet, self.scenario
        if kind == "cancel":
            self.cancel(target)
            return
        if kind == "add":
            if target in s.robot_ids:
                raise ValueError(f"robot {target!r} already exists")
            xy = np.asarray(xy if xy is not None else self._free_spot(), dtype=float)
            if not (0 <= xy[0] <= s.floor[0] and 0 <= xy[1] <= s.floor[1]):
                raise ValueError(f"robot {target!r}: ({xy[0]}, {xy[1]}) is off the floor")
            f.add_robot(xy, 1.0, self.now, v_max=self.cfg.v_max_mps, a_max=self.cfg.a_max_mps2,
                        radius=self.cfg.robot_radius_m)
            s.robot_ids.append(target)
            s.robot_xy = np.vstack([s.robot_xy, xy[None]])
            for name, value in (("robot_soc", 1.0), ("robot_v_max", np.nan),
                                ("robot_a_max", np.nan), ("robot_radius", np.nan)):
                setattr(s, name, np.append(getattr(s, name), value))
            self._event("added", robot=target)
            return
        j = self._robot(target)
        if f.removed[j]:
            raise ValueError(f"robot {target!r} has been removed")
        if kind == "fail":
            if f.failed[j]:
                raise ValueError(f"robot {target!r} has already failed")
            self._requeue(f.fail(j, self.now), target)
            self.counters["failed_robots"] += 1
            self._event("failed", robot=target)
        elif kind == "recover":
            if not f.failed[j]:
                raise ValueError(f"robot {target!r} has not failed")
            f.recover(j, self.now)
            self._event("recovered", robot=target)
        elif kind == "remove":
            self._requeue(f.remove(j, self.now), target)
            self._event("removed", robot=target)
        else:
            raise ValueError(f"unknown fault kind {kind!r}")

    def cancel(self, task_id: str) -> str:
        """Cancel a task; returns what happened (dropped | withdrawn | stopped)."""
        i = self._task_index.get(task_id)
        if i is None:
            raise ValueError(f"unknown task {task_id!r}")
        if self.cancelled[i]:
            raise ValueError(f"task {task_id!r} is already cancelled")
        d = self.fleet.delivery_time[i]
        if self.robot_of[i] >= 0 and np.isfinite(d) and d <= self.now:
            raise ValueError(f"task {task_id!r} was already delivered at {d:.3f} s")
        if i in self.buffer or i >= self.next_arrival:
            if i in self.buffer:
                self.buffer.remove(i)
            outcome = "dropped"  # a task that has not arrived yet never will (see _admit)
        else:
            held = self.fleet.withdraw(i, self.now)
            if held is None:
                raise ValueError(f"task {task_id!r} is in no robot's plan")
            j, outcome, others = held
            self._requeue(others, self.scenario.robot_ids[j])
            self.robot_of[i] = -1
        self.cancelled[i] = True
        self.counters["cancelled"] += 1
        self._event("cancelled", task=task_id, detail=outcome)
        return outcome

    def _requeue(self, affected: list, robot_id: str) -> None:
        """Tasks a robot will not do go back to the front of the buffer, in order."""
        s = self.scenario
        for task, state, pos in reversed(affected):
            if state == "after_pickup":
                s.task_origin[task] = pos  # recovery task: the load is where the robot stopped
                self._od[task] = distance(pos, s.task_dest[task])
            self.robot_of[task] = -1
            self.commit_time[task] = self.est_trto[task] = self.est_ttgt[task] = np.nan
            if task not in self.buffer:
                self.buffer.insert(0, task)
            self.counters["reassigned"] += 1
            self._event("reassigned", task=s.task_ids[task], robot=robot_id, detail=state)

    def _free_spot(self):
        """The free point nearest the floor centre (2 m grid, >= 2 m from every robot)."""
        s, f = self.scenario, self.fleet
        pos = f.positions if hasattr(f, "positions") else f.free_pos
        W, H = s.floor
        grid = np.stack(np.meshgrid(np.arange(1.0, W, 2.0), np.arange(1.0, H, 2.0)), -1).reshape(-1, 2)
        grid = grid[np.argsort(distance(grid, (W / 2, H / 2)), kind="stable")]
        clear = distance(grid[:, None, :], np.asarray(pos)[None, :, :]).min(axis=1) >= 2.0
        return grid[np.argmax(clear)] if clear.any() else np.array([W / 2, H / 2])

    # --- acting ----------------------------------------------------------------------
    def commit(self, slot: int, robot: int) -> dict:
        """Commit (LA slot, robot) at the current epoch, without moving time."""
        obs = self._obs
        if obs is None:
            raise InvalidAction("no decision epoch is open (episode over, or reset() not called)")
        if not (0 <= slot < obs.n_slots) or not obs.task_mask[slot]:
            raise InvalidAction(f"LA slot {slot} is not a valid choice (valid: "
                                f"{np.flatnonzero(obs.task_mask).tolist()})")
        if not (0 <= robot < obs.n_robots) or not obs.elig[slot, robot]:
            raise InvalidAction(f"robot {robot} is not eligible for LA slot {slot} (eligible: "
                                f"{np.flatnonzero(obs.elig[slot]).tolist()})")
        task = int(obs.la_tasks[slot])
        s = self.scenario
        exec_start, _, trto = self.fleet.commit(robot, task, s.task_origin[task],
                                                s.task_dest[task], self.now)
        ttgt = exec_start - self.la_entry[task]
        self.commit_time[task] = self.now
        self.robot_of[task] = robot
        self.est_trto[task] = trto
        self.est_ttgt[task] = ttgt
        self.assignments.append((s.task_ids[task], s.robot_ids[robot], self.now))
        self.decisions += 1
        self.buffer.remove(task)
        self._obs = None
        reward = -(trto + self.cfg.alpha * ttgt)
        return {"task": task, "robot": robot, "trto": trto, "ttgt": ttgt,
                "exec_start": exec_start, "reward": reward}

    def step(self, slot: int, robot: int):
        """Commit (LA slot, robot); returns (next observation or None, reward, info)."""
        info = self.commit(slot, robot)
        self._obs = self._advance_to_epoch()
        return self._obs, info["reward"], info

    # --- figures ---------------------------------------------------------------------
    def task_table(self) -> dict:
        """Per-task realised figures (arrays of length M, NaN where not reached)."""
        s, f = self.scenario, self.fleet
        trto = distance(f.start_pos, s.task_origin)
        return {"arrival": s.task_arrival, "la_entry": self.la_entry, "commit": self.commit_time,
                "robot": self.robot_of, "exec_start": f.exec_start, "trto": trto,
                "ttgt": f.exec_start - self.la_entry, "pickup": f.pickup_time,
                "delivery": f.delivery_time}

    def summary(self) -> dict:
        """The episode's figures (SPEC.md "Cost"), realised under the fleet's motion model."""
        s, f, cfg = self.scenario, self.fleet, self.cfg
        t = self.task_table()
        live = ~self.cancelled
        done = np.isfinite(t["exec_start"]) & live
        delivered = np.isfinite(t["delivery"]) & live
        trto = float(np.sum(t["trto"][done]))
        ttgt = float(np.sum(t["ttgt"][done]))
        wait = (t["exec_start"] - s.task_arrival)[done]
        dwait = (t["delivery"] - s.task_arrival)[delivered]
        makespan = float(np.max(t["delivery"][delivered])) if delivered.any() else 0.0

        def stat(x, fn):
            return float(fn(x)) if len(x) else 0.0

        return {
            "scenario": s.name, "motion": self.motion, "tasks": s.n_tasks, "robots": s.n_robots,
            "cost": trto + cfg.alpha * ttgt, "trto": trto, "ttgt": ttgt,
            "assigned": int(np.sum((self.robot_of >= 0) & live)), "delivered": int(delivered.sum()),
            "makespan": makespan,
            "wait_mean": stat(wait, np.mean), "wait_p95": stat(wait, lambda x: np.percentile(x, 95)),
            "delivery_wait_mean": stat(dwait, np.mean),
            "delivery_wait_p95": stat(dwait, lambda x: np.percentile(x, 95)),
            "charges": int(f.charges), "distance": float(np.sum(f.distance_m)),
            "empty_distance": float(np.sum(f.empty_m)),
            "utilisation": float(np.sum(f.task_time_s) / (s.n_robots * makespan)) if makespan else 0.0,
            "decisions": int(self.decisions),
            **self.counters,
            **(f.extra_summary() if hasattr(f, "extra_summary") else {}),
        }
