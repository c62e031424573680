"""The task buffer's durable store: accepted tasks and every state change, in sqlite (WAL).

Pure Python (``sqlite3`` from the standard library, no rclpy), so it is unit
tested on its own (``test/test_store.py``).

Tables
    ``tasks``  one row per accepted task: id, origin, destination, arrival [s],
               state (waiting | assigned | delivered | cancelled), robot, LA-entry
               time [s], delivery time [s], replayed (from the scenario file) or not;
               ``n`` = acceptance order.
    ``events`` the life-cycle events that matter for exactly-once accounting
               (assigned, delivered, cancelled, reassigned, ...), unique on
               (task, event, stamp, robot): the same fleet event seen twice (a
               repeated state, a resync after a restart) is stored once, while a
               second genuine delivery (another time or robot) would show.
    ``meta``   key -> JSON value: protocol counters (last epoch), the fault plan
               still to apply, the env's counters, the latest fleet snapshot (as
               columns: ``{stamp, robot_columns: {id, x, y, soc, failed, removed}}``,
               ``buffer_session.snapshot_columns``; a store with the older rows form,
               ``{stamp, robots: [...]}``, is read as well).

Durability: ``journal_mode=WAL``, ``synchronous=NORMAL``: a committed
transaction survives the process being killed (SIGKILL) at any point; only an
operating-system crash or power loss may lose the last transactions (then the
fleet's own record fills the gap on resume: see ``BufferSession.resume``).
Several changes made inside one :meth:`TaskStore.transaction` become visible
together or not at all: a transaction torn by a crash or an exception is rolled
back, never seen half-applied.
"""
from __future__ import annotations

import json
import math
import sqlite3
from contextlib import contextmanager

from mrta_msgs_py.records import dumps_plain

__all__ = ["TaskStore", "TASK_STATES", "StoreError", "persist_outputs"]

TASK_STATES = ("waiting", "assigned", "delivered", "cancelled")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS tasks (
    n INTEGER PRIMARY KEY AUTOINCREMENT,
    id TEXT NOT NULL UNIQUE,
    origin_x REAL NOT NULL, origin_y REAL NOT NULL,
    dest_x REAL NOT NULL, dest_y REAL NOT NULL,
    arrival REAL NOT NULL,
    state TEXT NOT NULL DEFAULT 'waiting',
    robot TEXT NOT NULL DEFAULT '',
    la_entry REAL,
    delivery REAL,
    replayed INTEGER NOT NULL DEFAULT 0
);
CREATE TABLE IF NOT EXISTS events (
    n INTEGER PRIMARY KEY AUTOINCREMENT,
    task_id TEXT NOT NULL, event TEXT NOT NULL, stamp REAL NOT NULL,
    robot TEXT NOT NULL DEFAULT '', detail TEXT NOT NULL DEFAULT '',
    UNIQUE (task_id, event, stamp, robot)
);
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
"""


class StoreError(RuntimeError):
    """The store file cannot be used (not a store, or damaged)."""


def _num(x) -> float | None:
    return None if x is None or (isinstance(x, float) and math.isnan(x)) else float(x)


class TaskStore:
    """The durable record of a task buffer (see the module docstring)."""

    def __init__(self, path: str):
        self.path = path
        try:
            self.db = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
            mode = self.db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
            self.db.execute("PRAGMA synchronous=NORMAL")
            self.db.executescript(_SCHEMA)
        except sqlite3.DatabaseError as exc:
            raise StoreError(f"task store {path!r}: {exc}") from None
        if str(mode).lower() != "wal":
            raise StoreError(f"task store {path!r}: cannot switch to WAL mode (got {mode!r})")
        self._depth = 0

    # --- transactions ------------------------------------------------------------------
    @contextmanager
    def transaction(self):
        """All writes inside are committed together, or (exception / crash) not at all."""
        if self._depth:
            self._depth += 1
            try:
                yield self
            finally:
                self._depth -= 1
            return
        self.db.execute("BEGIN IMMEDIATE")
        self._depth = 1
        try:
            yield self
        except BaseException:
            self._depth = 0
            self.db.execute("ROLLBACK")
            raise
        self._depth = 0
        self.db.execute("COMMIT")

    # --- writes ------------------------------------------------------------------------
    def add_task(self, task_id: str, origin, dest, arrival_s: float, *, replayed: bool = False) -> bool:
        """Record an accepted task (state waiting); False if the id is already stored."""
        cur = self.db.execute(
            "INSERT OR IGNORE INTO tasks (id, origin_x, origin_y, dest_x, dest_y, arrival, replayed) "
            "VALUES (?, ?, ?, ?, ?, ?, ?)",
            (task_id, float(origin[0]), float(origin[1]), float(dest[0]), float(dest[1]), float(arrival_s),
             int(bool(replayed))))
        return cur.rowcount == 1

    def add_tasks(self, rows, *, replayed: bool = False) -> None:
        """Many ``(task_id, origin, dest, arrival_s)`` at once, in one transaction."""
        with self.transaction():
            for task_id, origin, dest, arrival in rows:
                self.add_task(task_id, origin, dest, arrival, replayed=replayed)

    def set_state(self, task_id: str, state: str, *, robot: str | None = None,
                  delivery_s: float | None = None) -> None:
        if state not in TASK_STATES:
            raise ValueError(f"task state {state!r} is not one of {', '.join(TASK_STATES)}")
        cur = self.db.execute(
            "UPDATE tasks SET state = ?, robot = COALESCE(?, robot), delivery = COALESCE(?, delivery) "
            "WHERE id = ?", (state, robot, _num(delivery_s), task_id))
        if cur.rowcount != 1:
            raise KeyError(f"task store: unknown task {task_id!r}")

    def set_la_entry(self, task_id: str, t_s: float) -> None:
        """The task's first LA-entry time (kept if already set)."""
        self.db.execute("UPDATE tasks SET la_entry = COALESCE(la_entry, ?) WHERE id = ?", (float(t_s), task_id))

    def record_event(self, task_id: str, event: str, stamp_s: float, robot: str = "", detail: str = "") -> bool:
        """Append a life-cycle event; False if this exact event is already stored."""
        cur = self.db.execute("INSERT OR IGNORE INTO events (task_id, event, stamp, robot, detail) "
                              "VALUES (?, ?, ?, ?, ?)", (task_id, event, float(stamp_s), robot or "", detail or ""))
        return cur.rowcount == 1

    def set_meta(self, key: str, value) -> None:
        self.db.execute("INSERT INTO meta (key, value) VALUES (?, ?) ON CONFLICT(key) DO UPDATE SET "
                        "value = excluded.value", (key, dumps_plain(value)))

    # --- reads -------------------------------------------------------------------------
    def meta(self, key: str, default=None):
        row = self.db.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        return json.loads(row[0]) if row else default

    def all_meta(self) -> dict:
        return {k: json.loads(v) for k, v in self.db.execute("SELECT key, value FROM meta ORDER BY key")}

    def tasks(self) -> list:
        """Every stored task as a dict, in acceptance order."""
        cols = ("n", "id", "origin_x", "origin_y", "dest_x", "dest_y", "arrival", "state", "robot",
                "la_entry", "delivery", "replayed")
        rows = self.db.execute(f"SELECT {', '.join(cols)} FROM tasks ORDER BY n").fetchall()
        out = []
        for r in rows:
            d = dict(zip(cols, r, strict=True))
            d["origin"], d["destination"] = [d.pop("origin_x"), d.pop("origin_y")], [d.pop("dest_x"), d.pop("dest_y")]
            d["replayed"] = bool(d["replayed"])
            out.append(d)
        return out

    def task(self, task_id: str) -> dict | None:
        return next((t for t in self.tasks() if t["id"] == task_id), None)

    def events(self, event: str | None = None) -> list:
        q = "SELECT task_id, event, stamp, robot, detail FROM events"
        args = ()
        if event is not None:
            q, args = q + " WHERE event = ?", (event,)
        return [dict(zip(("task_id", "event", "stamp", "robot", "detail"), r, strict=True))
                for r in self.db.execute(q + " ORDER BY n", args)]

    @property
    def is_empty(self) -> bool:
        """True for a fresh store (nothing recorded yet)."""
        return self.db.execute("SELECT COUNT(*) FROM tasks").fetchone()[0] == 0 and \
            self.db.execute("SELECT COUNT(*) FROM meta").fetchone()[0] == 0

    def snapshot(self) -> dict:
        """Everything stored (for comparisons)."""
        return {"tasks": self.tasks(), "events": self.events(), "meta": self.all_meta()}

    def close(self) -> None:
        self.db.close()


_EVENT_STATE = {"assigned": "assigned", "delivered": "delivered", "cancelled": "cancelled",
                "reassigned": "waiting"}


def persist_outputs(store: TaskStore, session, outputs, written: dict) -> None:
    """Commit, in one transaction, what a ``BufferSession``'s ``outputs`` announce.

    Task events set the task's state (accepted -> row, lookahead -> LA entry,
    assigned / delivered / cancelled / reassigned -> state + an ``events`` row);
    a lookahead record sets ``epoch``; the env's counters, the fault plan still to
    apply and the latest fleet snapshot are written when they changed (``written``
    holds what was last written). Raises KeyError for an event of a task that was
    never accepted (the transaction is then rolled back).
    """
    env = session.env
    with store.transaction():
        for kind, rec in outputs:
            if kind == "lookahead":
                store.set_meta("epoch", rec["epoch"])
            elif kind == "task_event":
                tid, ev, t = rec["task_id"], rec["event"], rec["stamp"]
                robot = rec.get("robot_id", "")
                if ev == "accepted":
                    i = env.task_index(tid)
                    s = env.scenario
                    store.add_task(tid, s.task_origin[i], s.task_dest[i], s.task_arrival[i],
                                   replayed=rec.get("detail") == "replayed")
                elif ev == "lookahead":
                    store.set_la_entry(tid, t)
                elif ev in _EVENT_STATE:
                    store.set_state(tid, _EVENT_STATE[ev], robot=robot or None, delivery_s=rec.get("delivery"))
                if ev in ("assigned", "delivered", "cancelled", "reassigned", "rejected"):
                    store.record_event(tid, ev, t, robot, rec.get("detail", ""))
        for key, value in (("counters", dict(env.counters)),
                           ("faults", [[f.time, f.kind, f.target, list(f.xy) if f.xy else None]
                                       for f in env.faults]),
                           ("fleet_snapshot", session.stored_snapshot())):
            if value is not None and written.get(key) != value:
                store.set_meta(key, value)
                written[key] = value
