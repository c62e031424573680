"""The fleet contract: what ``DispatchEnv`` asks of the fleet that executes its commitments.

:class:`Fleet` states it (a ``typing.Protocol``, checked structurally); three
fleets implement it: :class:`KinematicFleet` here (analytic, exact),
``sim_node.fleet.SimFleet`` (LQR + APF dynamics) and
``mrta_ros.protocol.remote_fleet.RemoteFleet`` (the task buffer's proxy of a
fleet in another process). A new fleet (e.g. a Nav2 adapter) implements the same
attributes and methods; ``test_fleet_contract.py`` checks every fleet against it.

Per robot (arrays of length N): ``free_time`` [s] when it is free of all
commitments, ``free_pos`` [m] and ``free_soc`` then; ``n_pending`` unstarted
commitments; ``failed``, ``removed``; ``v_max`` [m/s], ``a_max`` [m/s^2]. Per
task (length M), realised: ``exec_start``, ``start_pos``, ``pickup_time``,
``delivery_time`` (NaN until reached). Totals: ``charges``, ``distance_m``,
``empty_m``, ``task_time_s`` (:func:`init_fleet_records`).
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from .config import ModelConfig
from .kinematics import charge_rate_per_s, choose_dock, distance, travel_time
from .scenario import Scenario

__all__ = ["AwaitFleet", "Fleet", "KinematicFleet", "init_fleet_records", "next_busy_event", "record_task_event",
           "robot_limits", "FLEET_ATTRIBUTES", "TASK_EVENTS", "MOTION_MODELS", "motion_fleet"]

#: Per-robot / per-task / total arrays every fleet keeps (read by DispatchEnv and its summary).
FLEET_ATTRIBUTES = ("free_time", "free_pos", "free_soc", "n_pending", "failed", "removed", "v_max",
                    "a_max", "exec_start", "start_pos", "pickup_time", "delivery_time", "charges",
                    "distance_m", "empty_m", "task_time_s")


@dataclass(frozen=True)
class AwaitFleet:
    """A fault method's "not yet": the fleet must be asked before it can answer.

    A fleet in another process (``protocol.remote_fleet.RemoteFleet``) cannot say
    which tasks a robot gives back until the real fleet has applied the fault. Its
    fault methods then return this instead of their result, having changed nothing;
    ``DispatchEnv.poll`` puts the fault back at the front of its plan and returns
    this outcome with ``fault`` set, so the caller can send ``order`` (``command``,
    ``now`` and ``robot`` / ``task`` / ``xy``) to the fleet and poll again once the
    answer is loaded. Fleets that answer at once (KinematicFleet, SimFleet) never
    return it.
    """

    order: dict
    fault: object = None  # the core.faults.Fault being applied (set by DispatchEnv.poll)


@runtime_checkable
class Fleet(Protocol):
    """What ``DispatchEnv`` calls on its fleet (times in s, positions in m, SOC in [0, 1]).

    Fault methods return the tasks the robot gives back as ``(task, state, pos)`` with
    ``state`` "before_pickup" | "after_pickup" (pos: where the load now is), or an
    :class:`AwaitFleet` (nothing changed) when the fleet must be asked first.
    ``positions`` (optional, current positions) and ``extra_summary()`` (optional) are
    read with ``getattr`` defaults, as not every fleet has a live position.
    """

    free_time: np.ndarray
    free_pos: np.ndarray
    free_soc: np.ndarray
    n_pending: np.ndarray
    failed: np.ndarray
    removed: np.ndarray
    v_max: np.ndarray
    a_max: np.ndarray
    exec_start: np.ndarray
    start_pos: np.ndarray
    pickup_time: np.ndarray
    delivery_time: np.ndarray
    distance_m: np.ndarray
    empty_m: np.ndarray
    task_time_s: np.ndarray
    charges: int

    def idle(self, now: float) -> np.ndarray:
        """Bool (N,): robots free of all commitments at ``now`` and not failed."""

    def start(self, now: float) -> None:
        """Begin the episode (plan the charging of robots below the threshold)."""

    def commit(self, j: int, task: int, origin, dest, now: float):
        """Commit ``task`` to robot ``j``; returns (exec_start, start_pos, trto_m)."""

    def plan_charge(self, j: int, ready_s: float) -> None:
        """Reserve a dock for robot ``j``, free at ``ready_s``."""

    def next_event_after(self, now: float) -> float:
        """The next moment > now at which a robot may become idle or eligible (inf: none)."""

    def advance(self, now: float, until: float) -> float:
        """Move time towards ``until``; returns the time reached (<= until)."""

    def finish(self) -> None:
        """Run out all remaining work."""

    def fail(self, j: int, t: float) -> list:
        """Robot ``j`` stops at ``t``; returns the tasks it gives back."""

    def recover(self, j: int, t: float) -> None:
        """A failed robot ``j`` is back at ``t``."""

    def remove(self, j: int, t: float) -> list:
        """Robot ``j`` finishes its task under way and takes nothing new; returns the rest."""

    def withdraw(self, task: int, t: float):
        """Take ``task`` out of the plan: (robot, outcome, tasks given back) or None."""

    def add_robot(self, xy, soc: float, t: float, *, v_max: float, a_max: float, radius: float) -> int:
        """A robot joins at ``t`` at ``xy``; returns its index."""


#: Realised task events a fleet reports ("started" carries the start point).
TASK_EVENTS = ("started", "picked_up", "delivered")


def record_task_event(fleet, i: int, event: str, stamp_s: float, start=None) -> None:
    """Write one realised task event into the fleet's per-task records (the one place it is done):
    started -> ``exec_start[i]``, ``start_pos[i]`` (= ``start`` [m]); picked_up -> ``pickup_time[i]``;
    delivered -> ``delivery_time[i]``. Other events are ignored."""
    if event == "started":
        fleet.exec_start[i] = stamp_s
        fleet.start_pos[i] = start
    elif event == "picked_up":
        fleet.pickup_time[i] = stamp_s
    elif event == "delivered":
        fleet.delivery_time[i] = stamp_s


#: Motion models by name -> "module:class" of the Fleet that executes them. Named by string, so
#: the pure core does not import the simulator (a higher layer); the class is imported only
#: when that motion model is asked for. A new fleet (e.g. a Nav2 adapter) is added here.
MOTION_MODELS = {"kinematic": "mrta_ros.core.fleet:KinematicFleet", "lqr_apf": "sim_node.fleet:SimFleet"}


def motion_fleet(motion: str):
    """The Fleet class of motion model ``motion`` (see MOTION_MODELS); ValueError if unknown."""
    if motion not in MOTION_MODELS:
        raise ValueError(f"unknown motion model {motion!r} ({' | '.join(MOTION_MODELS)})")
    module, name = MOTION_MODELS[motion].split(":")
    return getattr(importlib.import_module(module), name)


def next_busy_event(free_time, idle, now: float, dt_s: float) -> float:
    """When to look again: the earliest estimated free time > now of a busy robot; one step
    ahead if a busy robot is already past its estimate; inf if no robot is busy. (The physics
    stops earlier by itself when a robot becomes idle or starts a task.)"""
    busy = ~np.asarray(idle, dtype=bool)
    if not busy.any():
        return np.inf
    later = np.asarray(free_time)[busy]
    later = later[later > now]
    return float(later.min()) if len(later) else now + dt_s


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

    #: the per-robot / per-task numpy arrays a step or a fault mutates (copied by :meth:`clone`)
    _ARRAYS = ("free_time", "free_pos", "free_soc", "n_pending", "next_start", "failed", "dock_free",
               "distance_m", "empty_m", "task_time_s", "exec_start", "start_pos", "pickup_time",
               "delivery_time", "removed", "v_max", "a_max", "radius")

    def clone(self) -> KinematicFleet:
        """An independent copy (arrays copied, the plan's lists copied per robot; ``cfg`` and
        ``dock_xy`` are shared, as nothing writes them). Equivalent to ``copy.deepcopy`` for
        everything the fleet's methods read or write, and much faster (the rollout teacher)."""
        new = type(self).__new__(type(self))
        new.__dict__.update(self.__dict__)
        for name in self._ARRAYS:
            setattr(new, name, getattr(self, name).copy())
        new.pending = [list(p) for p in self.pending]
        new.legs = [list(legs) for legs in self.legs]
        new.commitments = [[list(c) for c in cs] for cs in self.commitments]
        new.charge_log = list(self.charge_log)
        return new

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
            for _task, start, _pickup, delivery in self.commitments[j]:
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
        for task, _state, _ in affected:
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
            for c_task, start, _pickup, delivery in commitments:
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
