"""The task buffer's side of the distributed dispatch loop, without ROS.

:class:`BufferSession` hosts the ``DispatchEnv`` whose fleet is a
:class:`~mrta_ros.protocol.remote_fleet.RemoteFleet`; every ``on_*`` method
returns the (kind, record) outputs the node publishes. Restart recovery
(``_fleet_restarted``, ``resume``) lives here too. Pure Python + numpy.
"""
from __future__ import annotations

import numpy as np

from mrta_msgs_py.records import robot_columns, robot_rows
from mrta_ros.core.fleet import AwaitFleet, record_task_event
from mrta_ros.core.kinematics import distance

from .codec import scenario_from_fleet_state
from .delta import KEYFRAME_EVERY, LookaheadEncoder
from .holdback import HoldBack
from .remote_fleet import FAULT_COMMANDS, RemoteFleet

#: The robot fields of a fleet snapshot (a ``restore`` order's ``snapshot.robots``), in order.
SNAPSHOT_FIELDS = ("id", "x", "y", "soc", "failed", "removed")


def snapshot_columns(snap):
    """A fleet snapshot ``{stamp, robots: [{id, x, y, soc, failed, removed}], ...}`` as the
    store keeps it: the same with ``robot_columns`` (one list per ``SNAPSHOT_FIELDS`` entry, a
    missing ``failed`` / ``removed`` as false) in place of ``robots``; None stays None.
    :func:`snapshot_rows` inverts it (with ``failed`` / ``removed`` then always present)."""
    if snap is None or "robots" not in snap:
        return snap
    robots = snap["robots"]
    cols = {k: [r[k] for r in robots] for k in ("id", "x", "y", "soc")}
    cols.update({k: [bool(r.get(k, False)) for r in robots] for k in ("failed", "removed")})
    out = {k: v for k, v in snap.items() if k != "robots"}
    out["robot_columns"] = cols
    return out


def snapshot_rows(stored):
    """A stored fleet snapshot back as the ``restore`` order's ``{stamp, robots: [...]}``:
    from ``robot_columns`` (what :func:`snapshot_columns` and ``BufferSession.stored_snapshot``
    write), or as it is if it has ``robots`` (a store written before the columns) or is None."""
    if stored is None or "robot_columns" not in stored:
        return stored
    cols = stored["robot_columns"]
    missing = [k for k in SNAPSHOT_FIELDS if k not in cols]
    if missing:
        raise KeyError(f"stored fleet snapshot lacks column(s) {', '.join(missing)}")
    out = {k: v for k, v in stored.items() if k != "robot_columns"}
    out["robots"] = [dict(zip(SNAPSHOT_FIELDS, values, strict=True))
                     for values in zip(*(cols[k] for k in SNAPSHOT_FIELDS), strict=True)]
    return out

__all__ = ["BufferSession", "HoldBack", "RemoteFleet", "FAULT_COMMANDS"]


def _percentiles_ms(values_s) -> tuple:
    if not len(values_s):
        return 0.0, 0.0
    arr = np.asarray(values_s, dtype=float) * 1e3
    return float(np.percentile(arr, 50)), float(np.percentile(arr, 99))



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
                 plan_view: bool = False, keyframe_every: int = KEYFRAME_EVERY, behind_max: int = 0):
        import time

        self.env = env
        self.plan_view = bool(plan_view)  # lookaheads carry the plan policy's view
        self.behind_max = int(behind_max)  # > 0: only that many tasks behind the LA in it
        if self.behind_max < 0:
            raise ValueError(f"behind_max must be >= 0 (0: the whole buffer), got {behind_max}")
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
        self.la_encoder = LookaheadEncoder(keyframe_every)  # keyframes and deltas (protocol.delta)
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
        self._snapshot = None  # latest fleet snapshot (restore order for a restarted simulator)
        self._snapshot_rec = None  # the fleet_state it is built from, when read
        self.restarts_seen = 0  # simulator restarts handled
        self.last_rec = None  # the newest fleet_state taken (real time: a restart rebuilds from it)
        self.dead_boots: set = set()  # incarnations replaced by a restart: their late states are ignored

    @property
    def snapshot(self):
        """The latest fleet snapshot ``{stamp, robots: [{id, x, y, soc, failed, removed}]}`` (the
        restore order for a restarted simulator; persisted by the store), built from the last
        fleet_state taken only when read: at 1000 robots building it for every state cost
        ~10 ms, and only a restart and the store (with ``store`` set: at every state) read it."""
        if self._snapshot is None and self._snapshot_rec is not None:
            rec = self._snapshot_rec
            c = robot_columns(rec)  # straight from the columns (the store writes it at every state)
            none = [None] * len(c["id"])
            self._snapshot = {"stamp": float(rec["stamp"]), "robots": [
                {"id": rid, "x": x, "y": y, "soc": soc, "failed": bool(failed), "removed": bool(removed)}
                for rid, x, y, soc, failed, removed in zip(c["id"], c["x"], c["y"], c["soc"], c.get("failed") or none,
                                                           c.get("removed") or none, strict=True)]}
        return self._snapshot

    @snapshot.setter
    def snapshot(self, value) -> None:
        self._snapshot, self._snapshot_rec = value, None

    def stored_snapshot(self):
        """The latest fleet snapshot as the store keeps it (``meta`` key ``fleet_snapshot``):
        ``{stamp, robot_columns: {id, x, y, soc, failed, removed}}``, one list per field
        (:func:`snapshot_columns`), copied straight from the last fleet_state's columns. The
        store writes it at every state: at 1000 robots the rows form cost ~1.5 ms per state
        to build, compare with the last one written and dump as JSON (1000 objects)."""
        if self._snapshot is None and self._snapshot_rec is not None:
            rec = self._snapshot_rec
            c = robot_columns(rec)
            n = len(c["id"])
            none = [None] * n
            # copies: a delta decoder may update its columns in place, and the store compares
            # this value with the last one it wrote
            return {"stamp": float(rec["stamp"]), "robot_columns": {
                "id": list(c["id"]), "x": list(c["x"]), "y": list(c["y"]), "soc": list(c["soc"]),
                "failed": list(map(bool, c.get("failed") or none)),
                "removed": list(map(bool, c.get("removed") or none))}}
        return snapshot_columns(self._snapshot)

    # --- helpers ---------------------------------------------------------------------
    def _requeue_all(self, env, f, by_robot: dict) -> None:
        """Put every robot's affected tasks back in the buffer, close the open epoch and drop
        the orders and answers in flight (a restore starts a new order sequence)."""
        for rid, affected in by_robot.items():
            env.requeue(affected, rid)
        env.close_epoch()
        self.open_epoch = None
        self.fault_seq = None
        f._answer = None
        f.pop_orders()
        self.resume_float = False
        self.order_seq += 1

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
        r = env.poll()
        if isinstance(r, AwaitFleet):  # a due fault needs the fleet's answer: order it, poll again on the echo
            order = dict(r.order, kind="fault", target=r.fault.target)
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
            self.la_rec = self.la_encoder.record(env, r, epoch=self.epoch, plan_view=self.plan_view,
                                                 behind_max=self.behind_max)
            self._la_wall = self.wall()
            return out + [("lookahead", self.la_rec)]
        if r is None:
            return out + self._all_committed()
        return out + self._on_float(float(r))

    def _t_next(self) -> float:
        """The rest of ``DispatchEnv.poll`` after a plan_charge: the next arrival or fleet event."""
        return self.env.next_event_time()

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
        from mrta_ros.core.faults import Fault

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
        from mrta_ros.core.faults import Fault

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
            if boot in self.dead_boots:
                return []  # still in flight from a simulator that has since been replaced
            if self.boot is not None:
                self.dead_boots.add(self.boot)
                return self._fleet_restarted(rec)
            self.boot = boot
        seq = rec.get("seq", self.last_state_seq + 1)
        if seq <= self.last_state_seq:
            return []
        events = self._take_events(rec) if seq > self._events_seq else []
        if seq > self._events_seq:
            self.last_rec = rec  # the newest state taken: what a restarted simulator is rebuilt from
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
        self._snapshot_rec, self._snapshot = rec, None  # built when read (``snapshot``)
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
        """The simulator restarted (new ``boot``): what it held is gone.

        Real time: the new simulator is ordered to rebuild the fleet from the newest state
        the dead one published (``restore`` with each robot's pose, velocity, SOC, state, task
        under way, queued tasks and dock, the tasks' details from the buffer and the
        fleet's totals) and continues: that work stays where it was. Only a task committed
        after that state (the fleet may never have got it) goes back to the buffer.

        Lockstep: every committed task not delivered goes back to the front of the buffer
        (after pick-up: a recovery task from where the robot was last seen), and the new
        simulator resumes from the latest snapshot at rest.
        """
        env, f = self.env, self.fleet
        if not self.lockstep and self.last_rec is not None:
            return self._fleet_rebuilt(rec)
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
        self._requeue_all(env, f, by_robot)
        cmd = {"command": "restore", "robot_id": snap["robots"][0]["id"] if snap["robots"] else "r0",
               "seq": self.order_seq, "stamp": float(snap["stamp"]),
               "snapshot": dict(snap, request=int(self.request_seq))}
        self.waiting_state = True
        return self._env_events() + [("log", f"fleet_sim restarted (boot {self.boot}): {len(lost)} undelivered "
                                             f"tasks back to the buffer; restoring it to t={snap['stamp']:.3f} s"),
                                     ("fleet_command", cmd)]

    def _fleet_rebuilt(self, rec: dict) -> list:
        """``_fleet_restarted`` in real time: rebuild from ``self.last_rec`` (see there)."""
        env, f, s = self.env, self.fleet, self.env.scenario
        last = self.last_rec
        self.boot = rec["boot"]
        self.restarts_seen += 1
        self.last_state_seq = self._events_seq = int(rec.get("seq", 0))
        live = (env.robot_of >= 0) & ~env.cancelled & ~np.isfinite(f.delivery_time)

        def mine(tid, rid):
            i = env.find_task(tid)
            return i is not None and live[i] and s.robot_ids[int(env.robot_of[i])] == rid

        robots, tasks, kept = [], [], set()
        for r in robot_rows(last):
            snap = {k: r[k] for k in ("id", "x", "y", "vx", "vy", "soc", "state") if k in r}
            snap.update(failed=bool(r.get("failed", False)), removed=bool(r.get("removed", False)))
            if "task_id" in r and mine(r["task_id"], r["id"]):
                snap["task_id"] = r["task_id"]
            snap["queued"] = [t for t in r.get("queued", []) if mine(t, r["id"])]
            if "dock" in r:
                snap["dock"] = r["dock"]
            for tid in ([snap["task_id"]] if "task_id" in snap else []) + snap["queued"]:
                i = env.task_index(tid)
                kept.add(i)
                t = {"task_id": tid, "origin": [float(v) for v in s.task_origin[i]],
                     "destination": [float(v) for v in s.task_dest[i]]}
                if np.isfinite(f.exec_start[i]):
                    t["exec_start"] = float(f.exec_start[i])
                    t["start"] = [float(v) for v in f.start_pos[i]]
                if np.isfinite(f.pickup_time[i]):
                    t["pickup"] = float(f.pickup_time[i])
                tasks.append(t)
            robots.append(snap)
        by_robot: dict = {}
        for i in np.flatnonzero(live):
            if int(i) in kept:
                continue
            j = int(env.robot_of[i])
            f.exec_start[i] = f.pickup_time[i] = np.nan
            f.start_pos[i] = np.nan
            by_robot.setdefault(s.robot_ids[j], []).append((int(i), "unstarted", None))
        self._requeue_all(env, f, by_robot)
        snapshot = {"stamp": float(last["stamp"]), "request": int(self.request_seq), "robots": robots,
                    "tasks": tasks, "totals": last.get("totals", {})}
        cmd = {"command": "restore", "robot_id": robots[0]["id"] if robots else "r0", "seq": self.order_seq,
               "stamp": float(last["stamp"]), "snapshot": snapshot}
        self.waiting_state = True
        n_lost = sum(len(a) for a in by_robot.values())
        return self._env_events() + [("log", f"fleet_sim restarted (boot {self.boot}): rebuilding it at "
                                             f"t={last['stamp']:.3f} s with {len(kept)} tasks under way or "
                                             f"queued; {n_lost} committed after that state back to the buffer"),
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
        from mrta_ros.core.env import DispatchEnv
        from mrta_ros.core.faults import Fault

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
        sess.last_rec = rec
        env.now = float(rec["stamp"])
        sess.order_seq = int(rec.get("applied", -1))
        sess.request_seq = int(rec.get("request", 0))
        sess.epoch = int(meta.get("epoch", 0)) + 1  # never reuse an epoch the planner/executor may cache
        sess.last_state_seq = sess._events_seq = int(rec.get("seq", 0))
        sess.waiting_state = False
        env.counters.update({k: int(v) for k, v in meta.get("counters", {}).items() if k in env.counters})
        holder: dict = {}
        for r in robot_rows(rec):
            for tid in ([r["task_id"]] if "task_id" in r else []) + list(r["queued"]):
                holder[tid] = f.robot_index(r["id"])
        out = []
        delivered_by = {}
        for ev in rec.get("events", []):
            i = env.find_task(ev["task_id"])
            if i is None:
                out.append(sess._error(f"resync: the fleet reports task {ev['task_id']!r}, unknown to the store"))
                continue
            record_task_event(f, i, ev["event"], ev["stamp"], ev.get("start"))
            if ev["event"] == "delivered":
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
                env.robot_of[i] = f.robot_index(row["robot"]) if f.has_robot(row["robot"]) else 0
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
        sess.snapshot = snapshot_rows(meta.get("fleet_snapshot"))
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
            record_task_event(f, i, ev["event"], ev["stamp"], ev.get("start"))
            if ev["event"] == "started":
                extra["exec_start"] = ev["stamp"]
                extra["trto"] = float(distance(np.asarray(ev["start"]), self.env.scenario.task_origin[i]))
                extra["ttgt"] = max(0.0, float(ev["stamp"] - self.env.la_entry[i]))
            elif ev["event"] == "delivered":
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
        obs = env.observation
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
        return [self._error(reason + f"; epoch {self.open_epoch} stays open", text),
                ("lookahead", self.lookahead_keyframe())]

    def lookahead_keyframe(self) -> dict:
        """The open epoch's lookahead again, as a keyframe (every robot): what a repeat sends,
        so that a planner or executor that lost a delta, or joined late, can decide."""
        if self.open_epoch is None:
            raise RuntimeError("no epoch is open: there is no lookahead to repeat")
        self.la_rec = self.la_encoder.record(self.env, self.env.observation, epoch=self.open_epoch,
                                             plan_view=self.plan_view, keyframe=True,
                                             behind_max=self.behind_max)
        return self.la_rec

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
            elif env.find_task(tid) is not None:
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
        """Running figures for /mrta/metrics (realised so far); the keys are
        ``mrta_msgs_py.convert.METRICS_KEYS``, documented in docs/topics.md."""
        env, f = self.env, self.fleet
        started = np.isfinite(f.exec_start)
        trto = (float(np.sum(distance(f.start_pos[started], env.scenario.task_origin[started])))
                if started.any() else 0.0)
        ttgt = float(np.sum(f.exec_start[started] - env.la_entry[started]))
        delivered = int(np.sum(np.isfinite(f.delivery_time)))
        horizon = max(env.now, 1e-9)
        return {"now_s": float(env.now), "cost": trto + env.cfg.alpha * ttgt, "sum_trto_m": trto,
                "sum_ttgt_s": ttgt, "buffer_len": len(env.buffer),
                "lookahead_len": min(len(env.buffer), env.cfg.la_length), "tasks": int(env.scenario.n_tasks),
                "assigned": int(np.sum(env.robot_of >= 0)), "delivered": delivered,
                "utilisation": float(np.sum(f.task_time_s) / (len(f.robot_ids) * horizon)) if len(f.robot_ids) else 0.0,
                "epoch": int(self.epoch), "finished": bool(self.finished)}
