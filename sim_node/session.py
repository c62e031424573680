"""The fleet simulator's side of the distributed dispatch loop, without ROS (pure).

:class:`SimSession` holds a ``SimFleet`` and returns the fleet_state record to
publish for every input; ``sim_node.node`` only moves its records.
"""
from __future__ import annotations

import numpy as np

from mrta_ros.core.faults import ROBOT_FAULT_KINDS, check_robot_fault
from mrta_ros.protocol.codec import TASK_EVENTS, _f, fleet_state_record

__all__ = ["SimSession"]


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
        self._last_arrays = None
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
        arrays: dict = {}
        rec = fleet_state_record(f, robot_ids=self.robot_ids, task_ids=self.task_ids,
                                 stamp=self.now, seq=self.seq, applied=self.applied,
                                 done=self.done, events=events, arrays=arrays)
        rec["boot"] = self.boot
        rec["request"] = int(self.last_request)
        if answer is not None:
            rec["answer"] = answer
        if history:
            rec["events"], rec["history"] = self._history(), True
        self.last_state = rec
        self._last_arrays = arrays
        return rec

    def arrays_of(self, rec: dict):
        """The float robot columns of ``rec`` as arrays (``codec.fleet_state_record``'s
        ``arrays``) if ``rec`` is the last state this session made, else None: what
        ``FleetStateEncoder.encode(rec, arrays=...)`` takes."""
        return self._last_arrays if rec is self.last_state else None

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
        if cmd == "withdraw":
            i = self._task_index.get(rec["task_id"])
            held = f.withdraw(i, now) if i is not None else None
            if held is None:
                return {"found": False, "reason": f"task {rec['task_id']!r} is in no robot's plan"}
            j, outcome, others = held
            return {"found": True, "robot": int(j), "outcome": outcome, "tasks": self._given_back(others)}
        if cmd not in ROBOT_FAULT_KINDS:
            raise ValueError(f"unknown fleet command {cmd!r}")
        xy = np.array([rec["x"], rec["y"]], dtype=float) if cmd == "add" else None
        j = check_robot_fault(cmd, rid, self._robot_index, failed=f.failed, removed=f.removed, xy=xy,
                              floor=f.floor)
        if cmd == "add":
            cfg = f.cfg
            j = f.add_robot(xy, 1.0, now, v_max=cfg.v_max_mps, a_max=cfg.a_max_mps2, radius=cfg.robot_radius_m)
            self._robot_index[rid] = j
            self.robot_ids.append(rid)
            return {"found": True, "robot": int(j)}
        if cmd == "fail":
            return {"found": True, "tasks": self._given_back(f.fail(j, now))}
        if cmd == "remove":
            return {"found": True, "tasks": self._given_back(f.remove(j, now))}
        f.recover(j, now)  # recover
        return {"found": True}

    def restore(self, snap: dict) -> None:
        """A restarted simulator resumes from the task buffer's snapshot: time, robot
        positions, SOC, failed / removed, the fleet's totals; and, when the snapshot carries
        each robot's state (real time), the work under way (``SimFleet.rebuild``). Without
        it (lockstep) the robots are at rest with no work: the buffer re-dispatches what was
        not delivered."""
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
        totals = snap.get("totals") or {}
        n = len(f.jobs)
        for name in ("distance_m", "empty_m", "task_time_s"):
            values = totals.get(name)
            if isinstance(values, list) and len(values) == n:
                setattr(f, name, np.asarray(values, dtype=float))
        if isinstance(totals.get("charges"), int):
            f.charges = int(totals["charges"])
        if any("state" in r for r in snap["robots"]):
            self._rebuild(snap, now)
        f.refresh()

    def _rebuild(self, snap: dict, now: float) -> None:
        """The work under way in ``snap`` (real time): velocities, tasks, charging stops."""
        f = self.fleet
        details = {t["task_id"]: t for t in snap.get("tasks", [])}
        plans = {}
        for r in snap["robots"]:
            j = self._robot_index[r["id"]]
            if "vx" in r and "vy" in r and not f.failed[j]:
                f.dyn.state[j, 2:4] = (float(r["vx"]), float(r["vy"]))

            def task(tid):
                t = details[tid]
                i = self._task(tid)
                if "exec_start" in t:
                    f.exec_start[i] = float(t["exec_start"])
                    f.start_pos[i] = t.get("start", [np.nan, np.nan])
                if "pickup" in t:
                    f.pickup_time[i] = float(t["pickup"])
                return i, t["origin"], t["destination"]

            plans[j] = {"state": r.get("state"), "dock": r.get("dock"),
                        "task": task(r["task_id"]) if r.get("task_id") in details else None,
                        "queued": [task(t) for t in r.get("queued", []) if t in details]}
        f.rebuild(plans, now)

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
