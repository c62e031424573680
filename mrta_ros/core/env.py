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

The fleet that executes commitments is pluggable: anything implementing
``mrta_ros.core.fleet.Fleet``: ``KinematicFleet`` (analytic, exact),
``sim_node.fleet.SimFleet`` (LQR + APF) for realised runs, and the task
buffer's ``mrta_ros.protocol.remote_fleet.RemoteFleet`` proxy.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import ModelConfig
from .faults import FAULT_KINDS, Fault, check_robot_fault, on_floor, parse_faults  # noqa: F401 (re-exported)
from .fleet import AwaitFleet, Fleet, KinematicFleet, init_fleet_records, motion_fleet, robot_limits  # noqa: F401 (re-exported)
from .kinematics import distance, nearest_dock_distance, travel_time
from .scenario import Scenario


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
    # (M, 4) origin x, y, destination x, y [m] of the buffer's tasks behind the LA, in buffer
    # order; None when the source does not carry them (a lookahead sent without lookahead_buffer).
    # Read only by the "buf" feature layout (core/rl/features.py), an extension of the paper.
    behind: np.ndarray | None = None
    # What a short kinematic continuation from this state needs (the "nextt" feature layout,
    # core/rl/features.py): the robots' speed limits (N,) [m/s, m/s^2], their unstarted
    # commitments (N,) int, the LA tasks' destination-to-nearest-dock distances (L,) [m] and the
    # model parameters. build_observation always fills them; None only in hand-built observations.
    v_max: np.ndarray | None = None
    a_max: np.ndarray | None = None
    n_pending: np.ndarray | None = None
    near_dock_m: np.ndarray | None = None
    cfg: ModelConfig | None = None

    @property
    def n_slots(self) -> int:
        return len(self.la_tasks)

    @property
    def n_robots(self) -> int:
        return len(self.robots)


def build_observation(*, now: float, cfg: ModelConfig, floor, la_tasks, origin, dest, la_entry,
                      near_dock_m, free_pos, free_time, free_soc, n_pending, failed, idle,
                      v_max, a_max, behind=None) -> Observation:
    """The observation at an epoch, from the real LA tasks (n <= L) and the fleet's free-state.

    ``behind``: the (M, 4) origins and destinations of the buffer's tasks behind the LA, or None
    (kept as given, float (M, 4)).

    Pure: the offline environment and the planner / executor nodes (which get
    these inputs over the wire) both call it, so they see identical numbers.
    The LA is padded to L by repeating slot 0 (the longest-waiting task). An observation
    exists only at a decision epoch: no real LA task, or more than L, is a ValueError.
    """
    n_real = len(la_tasks)
    if not 1 <= n_real <= cfg.la_length:
        raise ValueError(f"build_observation: {n_real} look-ahead tasks; an observation needs 1 to "
                         f"la_length={cfg.la_length} (none is not a decision epoch)")
    pad = [0] * (cfg.la_length - n_real)
    idx = np.r_[np.arange(n_real), np.array(pad, dtype=int)].astype(int)
    slots = np.asarray(la_tasks, dtype=int)[idx]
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
        floor=np.asarray(floor, dtype=float), alpha=cfg.alpha,
        behind=None if behind is None else np.asarray(behind, dtype=float).reshape(-1, 4),
        v_max=np.broadcast_to(np.asarray(v_max, dtype=float), free_time.shape).copy(),
        a_max=np.broadcast_to(np.asarray(a_max, dtype=float), free_time.shape).copy(),
        n_pending=np.asarray(n_pending, dtype=np.int64).reshape(free_time.shape), near_dock_m=near, cfg=cfg)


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
        return motion_fleet(self.motion)(self.scenario, self.cfg, **self._sim_options)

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
        advance the fleet to: the next arrival or the fleet's next event), None
        when every task has been committed, or a ``core.fleet.AwaitFleet`` when a
        due fault needs the answer of a fleet in another process first (the fault
        is back at the front of ``faults``; poll again once the answer is loaded).
        Drives both the offline loop below and the task_buffer node, whose fleet
        lives in another process.
        """
        pending = self._apply_due_faults()
        if pending is not None:
            return pending
        self._admit()
        if self._all_committed() and not self.faults:
            return None
        obs = self._try_epoch()
        if obs is not None:
            self._obs = obs
            return obs
        t_next = self.next_event_time(faults=True)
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
            if isinstance(r, AwaitFleet):
                raise RuntimeError(f"fleet order {r.order['command']!r} needs the fleet's answer: "
                                   "a fleet in another process is driven by poll(), not step()")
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
        rest = self.buffer[self.cfg.la_length:]
        return build_observation(
            now=self.now, cfg=self.cfg, floor=s.floor, la_tasks=la,
            origin=s.task_origin[la], dest=s.task_dest[la], la_entry=self.la_entry[la],
            near_dock_m=self._near_dock[la], free_pos=f.free_pos, free_time=f.free_time,
            free_soc=f.free_soc, n_pending=f.n_pending, failed=f.failed, idle=idle,
            v_max=f.v_max, a_max=f.a_max,
            behind=np.concatenate([s.task_origin[rest], s.task_dest[rest]], axis=1) if rest else np.zeros((0, 4)))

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

    # --- the public API the task buffer's session drives the environment through -------------
    def find_task(self, task_id: str) -> int | None:
        """The index of task ``task_id``, or None if the environment does not know it."""
        return self._task_index.get(task_id)

    @property
    def observation(self) -> Observation | None:
        """The open decision epoch's observation (None when no epoch is open)."""
        return self._obs

    def close_epoch(self) -> None:
        """Forget the open epoch (the fleet changed under it); the next ``poll`` opens a new one."""
        self._obs = None

    def near_dock_m(self, i: int) -> float:
        """Distance [m] from task ``i``'s destination to the nearest dock (0 without docks)."""
        return float(self._near_dock[i])

    def next_event_time(self, *, faults: bool = False) -> float:
        """The next moment something happens [s]: min(next task arrival, the fleet's
        ``next_event_after(now)``, and with ``faults`` the next scheduled fault); inf if none."""
        arr = self.scenario.task_arrival
        t_arrival = arr[self.next_arrival] if self.next_arrival < len(arr) else np.inf
        t_fault = self.faults[0].time if faults and self.faults else np.inf
        return float(min(t_arrival, self.fleet.next_event_after(self.now), t_fault))

    def replace_scenario(self, scenario: Scenario) -> None:
        """Run on ``scenario`` from now on (same tasks so far, e.g. a resampled future: the rollout
        teacher's clones); the per-task distances derived from it are recomputed."""
        self.scenario = scenario
        self._near_dock = nearest_dock_distance(scenario.task_dest, scenario.dock_xy)
        self._od = distance(scenario.task_origin, scenario.task_dest)

    def requeue(self, affected: list, robot_id: str) -> None:
        """Tasks robot ``robot_id`` will not do, ``(task, state, pos)`` as the fleet's fault methods
        return them, go back to the front of the buffer, in order (see ``_requeue``)."""
        self._requeue(affected, robot_id)

    #: per-task numpy arrays a step or a fault mutates (copied by :meth:`clone`)
    _TASK_ARRAYS = ("la_entry", "commit_time", "robot_of", "est_trto", "est_ttgt", "cancelled")

    def clone(self, *, scenario: Scenario | None = None) -> DispatchEnv:
        """A fast independent copy, open epoch included (the rollout teacher's what-ifs).

        Equivalent to ``copy.deepcopy(self)`` for everything ``commit`` / ``step`` / ``poll``
        read or write, but the scenario (and the per-task distances derived from it) is
        shared: steps never modify it; ``add_task`` and faults do, so do not call those on a
        clone that shares it. With ``scenario`` given (same task count, same tasks up to
        ``next_arrival``), the clone runs on that scenario instead (``replace_scenario``):
        a resampled future. The fleet must provide ``clone()`` (``KinematicFleet`` does);
        otherwise TypeError.
        """
        clone_fleet = getattr(self.fleet, "clone", None)
        if clone_fleet is None:
            raise TypeError(f"DispatchEnv.clone needs a fleet with clone(), got {type(self.fleet).__name__} "
                            "(rollouts run under the kinematic model only)")
        if scenario is not None and scenario.n_tasks != self.scenario.n_tasks:
            raise ValueError(f"clone: the replacement scenario has {scenario.n_tasks} tasks, "
                             f"the environment {self.scenario.n_tasks}")
        new = type(self).__new__(type(self))
        new.__dict__.update(self.__dict__)
        for name in self._TASK_ARRAYS:
            setattr(new, name, getattr(self, name).copy())
        new.buffer = list(self.buffer)
        new.assignments = list(self.assignments)
        new.faults = list(self.faults)
        new.events = list(self.events)
        new.counters = dict(self.counters)
        new.fleet = clone_fleet()
        if scenario is not None:
            new.replace_scenario(scenario)
        return new

    # --- faults, a changing fleet, cancellation ------------------------------------------
    def _apply_due_faults(self) -> AwaitFleet | None:
        """Apply the faults due by now, in order; stop at one the fleet must be asked about
        first (it goes back to the front of the plan) and return that ``AwaitFleet``."""
        while self.faults and self.faults[0].time <= self.now:
            f = self.faults.pop(0)
            try:
                pending = self.apply_fault(f.kind, f.target, xy=f.xy)
            except ValueError as exc:
                self.counters["rejected_inputs"] += 1
                self._event("rejected", task=f.target if f.kind == "cancel" else "",
                            robot=f.target if f.kind != "cancel" else "", detail=str(exc))
                continue
            if pending is not None:
                self.faults.insert(0, f)
                return AwaitFleet(pending.order, fault=f)
        return None

    def _event(self, event: str, *, task: str = "", robot: str = "", detail: str = "") -> None:
        self.events.append((self.now, event, task, robot, detail))

    def _robot(self, robot_id: str) -> int:
        try:
            return self.scenario.robot_ids.index(robot_id)
        except ValueError:
            raise ValueError(f"unknown robot {robot_id!r}") from None

    def apply_fault(self, kind: str, target: str, *, xy=None) -> AwaitFleet | None:
        """Apply a fault now: fail / recover / add / remove a robot, or cancel a task.

        Rules (docs/model.md "Faults"): a failed robot stops where it is; its unstarted
        commitments return to the front of the buffer and its task under way is re-dispatched,
        from the original origin before pick-up, or as a recovery task from where the robot
        stopped after pick-up. A removed robot finishes its task under way and takes nothing
        new. Raises ValueError (nothing changed) for an unknown id or an impossible command.
        Returns None, or the fleet's ``AwaitFleet`` (nothing changed) when it must be asked first.
        """
        f, s = self.fleet, self.scenario
        if kind == "cancel":
            outcome = self.cancel(target)
            return outcome if isinstance(outcome, AwaitFleet) else None
        if kind == "add":
            xy = np.asarray(xy if xy is not None else self._free_spot(), dtype=float)
        j = check_robot_fault(kind, target, s.robot_ids, failed=f.failed, removed=f.removed, xy=xy,
                              floor=s.floor)
        if kind == "add":
            added = f.add_robot(xy, 1.0, self.now, v_max=self.cfg.v_max_mps, a_max=self.cfg.a_max_mps2,
                                radius=self.cfg.robot_radius_m)
            if isinstance(added, AwaitFleet):
                return added
            s.robot_ids.append(target)
            s.robot_xy = np.vstack([s.robot_xy, xy[None]])
            for name, value in (("robot_soc", 1.0), ("robot_v_max", np.nan),
                                ("robot_a_max", np.nan), ("robot_radius", np.nan)):
                setattr(s, name, np.append(getattr(s, name), value))
            self._event("added", robot=target)
        elif kind == "fail":
            given = f.fail(j, self.now)
            if isinstance(given, AwaitFleet):
                return given
            self._requeue(given, target)
            self.counters["failed_robots"] += 1
            self._event("failed", robot=target)
        elif kind == "recover":
            answer = f.recover(j, self.now)
            if isinstance(answer, AwaitFleet):
                return answer
            self._event("recovered", robot=target)
        else:  # remove
            given = f.remove(j, self.now)
            if isinstance(given, AwaitFleet):
                return given
            self._requeue(given, target)
            self._event("removed", robot=target)
        return None

    def cancel(self, task_id: str) -> str | AwaitFleet:
        """Cancel a task; returns what happened (dropped | withdrawn | stopped), or the
        fleet's ``AwaitFleet`` (nothing changed) when it must be asked first."""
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
            if isinstance(held, AwaitFleet):
                return held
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
        pos = getattr(f, "positions", f.free_pos)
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
            **(f.extra_summary() if callable(getattr(f, "extra_summary", None)) else {}),
        }
