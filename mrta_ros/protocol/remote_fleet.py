"""The task buffer's fleet: a proxy rebuilt from the fleet_sim's fleet_state records.

:class:`RemoteFleet` implements ``mrta_ros.core.fleet.Fleet`` on the last
``fleet_state`` record (see :mod:`mrta_ros.protocol.codec` for the table of
what comes from where); its commitments and fault calls become orders the task
buffer publishes. Pure Python + numpy (no rclpy).
"""
from __future__ import annotations

import itertools
import operator

import numpy as np

from mrta_msgs_py.records import rows_to_columns
from mrta_ros.core.config import ModelConfig
from mrta_ros.core.fleet import AwaitFleet, init_fleet_records, next_busy_event, record_task_event
from mrta_ros.core.kinematics import distance
from mrta_ros.core.scenario import Scenario

__all__ = ["RemoteFleet", "FAULT_COMMANDS"]

#: Fault orders the task buffer sends the fleet (with a seq); the fleet answers with
#: the tasks it gives back (fleet_state ``answer``).
FAULT_COMMANDS = ("fail", "recover", "add", "remove", "withdraw")

#: The fleet_state robot fields the proxy reads.
_ROBOT_FIELDS = ("id", "x", "y", "state", "queued", "free_time", "free_x", "free_y", "free_soc", "n_pending",
                 "failed", "removed", "idle", "v_max", "a_max")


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
        from mrta_ros.core.fleet import robot_limits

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
        cols = rec.get("robot_columns")
        if cols is None:
            cols = rows_to_columns(rec["robots"], _ROBOT_FIELDS)
        ids = cols["id"]
        if ids != self.robot_ids:
            if len(ids) <= len(self.robot_ids) or ids[:len(self.robot_ids)] != self.robot_ids:
                raise ValueError(f"fleet_state robots {ids} differ from the buffer's {self.robot_ids}")
            for rid in ids[len(self.robot_ids):]:  # robots added: the fleet only ever grows
                self._robot_index[rid] = len(self.robot_ids)
                self.robot_ids.append(rid)
        # Straight from the columns (the floats are the record's); optional fields an external
        # sender leaves out (null or no column) take the defaults the row format always had.
        n = len(ids)
        states = cols["state"]

        def column(k, dtype, defaults):
            """Column ``k``; a missing column or null entries take ``defaults()`` (every
            robot's default, as an array) there. fleet_sim's ``removed`` is null for every robot
            not removed: at 1000 robots a per-robot default call cost ~1 ms per state."""
            v = cols.get(k)
            if v is None or (n and len(v) == n and v[0] is None and v.count(None) == n):  # no column, or all null
                return np.asarray(defaults(), dtype=dtype).reshape(n)
            if None in v:
                missing = np.fromiter(map(operator.is_, v, itertools.repeat(None)), dtype=bool, count=n)
                filled = np.array(v, dtype=object)
                filled[missing] = np.asarray(defaults(), dtype=object)[missing]
                return filled.astype(dtype).reshape(n)
            return np.array(v, dtype=dtype).reshape(n)

        state_arr = None

        def state_is(name):
            def defaults():
                nonlocal state_arr
                if len(states) == n and name not in states:  # the same == per robot, in C: none in that state
                    return np.zeros(n, dtype=bool)
                if state_arr is None:
                    state_arr = np.array(states, dtype=object)
                return state_arr == name
            return defaults

        self._xy = np.column_stack([np.array(cols["x"], dtype=float), np.array(cols["y"], dtype=float)]).reshape(n, 2)
        self.free_time = np.array(cols["free_time"], dtype=float).reshape(n)
        self.free_pos = np.column_stack([np.array(cols["free_x"], dtype=float),
                                         np.array(cols["free_y"], dtype=float)]).reshape(n, 2)
        self.free_soc = np.array(cols["free_soc"], dtype=float).reshape(n)
        self.n_pending = column("n_pending", int, lambda: np.fromiter(map(len, cols["queued"]), dtype=int, count=n))
        self.failed = column("failed", bool, state_is("failed"))
        self.removed = column("removed", bool, state_is("removed"))
        self._idle = column("idle", bool, state_is("idle"))
        vm, am = cols.get("v_max"), cols.get("a_max")
        if vm is not None and am is not None and None not in vm and None not in am:
            self.v_max = np.array(vm, dtype=float).reshape(n)
            self.a_max = np.array(am, dtype=float).reshape(n)
        self.states = list(states)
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
                record_task_event(self, index_of(ev["task_id"]), ev["event"], ev["stamp"], ev.get("start"))
        self.awaiting = False
        return events

    # --- the interface DispatchEnv uses ------------------------------------------------
    def has_robot(self, robot_id: str) -> bool:
        return robot_id in self._robot_index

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

    def _answered(self, command: str, **order) -> dict | AwaitFleet:
        """The fleet's held answer to ``command`` (its state loaded), or, with none held, an
        :class:`~mrta_ros.core.fleet.AwaitFleet` carrying the order to send (nothing changed)."""
        held = self._answer
        if held is not None and held[0]["command"] == command:
            a, rec = held
            self._answer = None
            self.update(rec)
            if not a.get("found", True) and command != "withdraw":
                raise ValueError(f"the fleet refused {command}: {a.get('reason', 'no reason given')}")
            return a
        return AwaitFleet({"command": command, **order})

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

    def fail(self, j: int, t: float) -> list | AwaitFleet:
        a = self._answered("fail", robot=int(j), now=float(t))
        return a if isinstance(a, AwaitFleet) else self._given_back(a)

    def remove(self, j: int, t: float) -> list | AwaitFleet:
        a = self._answered("remove", robot=int(j), now=float(t))
        return a if isinstance(a, AwaitFleet) else self._given_back(a)

    def recover(self, j: int, t: float) -> AwaitFleet | None:
        a = self._answered("recover", robot=int(j), now=float(t))
        return a if isinstance(a, AwaitFleet) else None

    def withdraw(self, task: int, t: float):
        a = self._answered("withdraw", task=int(task), now=float(t))
        if isinstance(a, AwaitFleet):
            return a
        if not a.get("found", False):
            return None
        self.exec_start[task] = self.pickup_time[task] = np.nan
        self.start_pos[task] = np.nan
        return int(a["robot"]), a["outcome"], self._given_back(a)

    def add_robot(self, xy, soc: float, t: float, *, v_max: float, a_max: float,
                  radius: float) -> int | AwaitFleet:
        a = self._answered("add", xy=[float(xy[0]), float(xy[1])], now=float(t))
        return a if isinstance(a, AwaitFleet) else int(a["robot"])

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
