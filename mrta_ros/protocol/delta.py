"""Delta records with keyframes for the per-robot tables on the wire (/mrta/lookahead).

At 1000 robots a lookahead that lists every robot is ~180 kB of JSON and its codec costs
~36 ms per decision (docs/scale.md); between two decisions only the robots a commit or an
event touched change. So the task_buffer sends a **keyframe** (every robot, today's record)
now and then, and otherwise a **delta**: only the robots whose fields changed since the
previous record of the same stream. Every record of a stream carries

    stream   a random id of the sender's stream (a restarted task_buffer starts a new one)
    frame    the record's number in the stream: 0, 1, 2, ...
    base     (delta only) the frame it applies to: always frame - 1
    n_robots (delta only) the table's size after it (robots are only ever appended)

and a delta carries ``elig`` as ``elig_bits`` (one hex string per LA task: bit j =
robot j, ``codec.elig_bits``). A receiver (:class:`LookaheadDecoder`) applies a delta only
on top of exactly its base (same stream, frame = base); otherwise (a lost record, a late
joiner, a restarted sender) it ignores records until the next keyframe. Keyframes come

- every ``keyframe_every`` frames (:data:`KEYFRAME_EVERY`),
- whenever the task_buffer repeats an unanswered lookahead (``retry_s``, and after a
  refused selection), so a planner or executor that lost a delta, or joined late, has a
  full table at the next repeat and the epoch is decided,
- always with the plan policy's view (``lookahead_buffer``).

A change is any bit of a field (floats compared as their 64-bit patterns, so -0.0 and
0.0 differ and NaN equals NaN), so the receiver's table is bit-identical to the sender's
and the Observation rebuilt from it is the one the buffer's env computed
(``test_delta.py``, and the lockstep equality tests run with deltas).

Pure Python + numpy (no rclpy).
"""
from __future__ import annotations

import secrets
from typing import Optional

import numpy as np

from .codec import LA_ROBOT_FIELDS, elig_from_bits, lookahead_columns, lookahead_record

__all__ = ["KEYFRAME_EVERY", "FLEET_KEYFRAME_EVERY", "LookaheadEncoder", "LookaheadDecoder", "RobotTable",
           "changed_rows", "FleetStateEncoder", "FleetStateDecoder"]

#: A keyframe at least every this many lookahead frames (the rest are deltas).
KEYFRAME_EVERY = 256

_FLOAT = ("free_x", "free_y", "free_time", "soc", "v_max", "a_max")
_BOOL = ("eligible", "idle", "failed")


def changed_rows(old: dict, new: dict) -> np.ndarray:
    """Indices of the rows (robots) where any column of ``new`` differs bitwise from ``old``;
    rows beyond ``old``'s length (robots added) count as changed."""
    n_old = len(next(iter(old.values())))
    n = len(next(iter(new.values())))
    diff = np.zeros(n, dtype=bool)
    m = min(n_old, n)
    for k, v in new.items():
        a, b = np.asarray(old[k])[:m], np.asarray(v)[:m]
        if a.dtype.kind == "f":
            diff[:m] |= a.view(np.int64) != b.view(np.int64)
        else:
            diff[:m] |= a != b
    diff[m:] = True
    return np.flatnonzero(diff)


class RobotTable:
    """A lookahead's robots as columns: ``ids`` and one array per ``LA_ROBOT_FIELDS``.

    Optional fields an external sender may leave out are held as ``n_pending = -1`` and
    ``v_max / a_max = NaN`` and filled from the model config by :meth:`observation_inputs`
    (the defaults ``observation_from_lookahead`` always used)."""

    def __init__(self, ids: list, cols: dict):
        self.ids = list(ids)
        self.index = {rid: j for j, rid in enumerate(self.ids)}
        self.cols = cols

    @classmethod
    def from_dicts(cls, robots: list) -> RobotTable:
        cols = {k: np.array([r[k] for r in robots], dtype=float) for k in ("free_x", "free_y", "free_time", "soc")}
        for k in _BOOL:
            cols[k] = np.array([r[k] for r in robots], dtype=bool)
        cols["n_pending"] = np.array([r.get("n_pending", -1) for r in robots], dtype=int)
        for k in ("v_max", "a_max"):
            cols[k] = np.array([r.get(k, np.nan) for r in robots], dtype=float)
        return cls([r["id"] for r in robots], cols)

    def __len__(self) -> int:
        return len(self.ids)

    def set_rows(self, robots: list) -> None:
        """Overwrite (or append, for an id not seen before) the rows of these robot objects."""
        new = [r["id"] for r in robots if r["id"] not in self.index]
        if new:
            grow = len(new)
            for k, v in self.cols.items():
                fill = -1 if k == "n_pending" else (False if v.dtype == bool else np.nan)
                self.cols[k] = np.concatenate([v, np.full(grow, fill, dtype=v.dtype)])
            for rid in new:
                self.index[rid] = len(self.ids)
                self.ids.append(rid)
        rows = [self.index[r["id"]] for r in robots]
        for k in LA_ROBOT_FIELDS:
            default = -1 if k == "n_pending" else (np.nan if k in ("v_max", "a_max") else None)
            self.cols[k][rows] = [r[k] if default is None else r.get(k, default) for r in robots]

    def observation_inputs(self, cfg) -> dict:
        """The robot keyword arguments of ``build_observation`` (copies: the table changes
        with the next delta, an Observation must not)."""
        c = self.cols
        n_pending = np.where(c["n_pending"] >= 0, c["n_pending"], np.where(c["eligible"], 0, cfg.max_unstarted))
        v_max = np.where(np.isnan(c["v_max"]), cfg.v_max_mps, c["v_max"])
        a_max = np.where(np.isnan(c["a_max"]), cfg.a_max_mps2, c["a_max"])
        return {"free_pos": np.column_stack([c["free_x"], c["free_y"]]).reshape(-1, 2),
                "free_time": c["free_time"].copy(), "free_soc": c["soc"].copy(), "n_pending": n_pending,
                "failed": c["failed"].copy(), "idle": c["idle"].copy(), "v_max": v_max, "a_max": a_max}


class LookaheadEncoder:
    """The task_buffer's side: lookahead records as keyframes and deltas (module docstring)."""

    def __init__(self, keyframe_every: int = KEYFRAME_EVERY, stream: Optional[str] = None):
        if int(keyframe_every) < 1:
            raise ValueError(f"keyframe_every must be >= 1, got {keyframe_every!r}")
        self.keyframe_every = int(keyframe_every)
        self.stream = stream or secrets.token_hex(6)
        self.frame = -1
        self._last: Optional[dict] = None
        self._since_key = 0
        self.keyframes = 0
        self.deltas = 0

    def record(self, env, obs, *, epoch: int, plan_view: bool = False, keyframe: bool = False) -> dict:
        """The next lookahead record of the stream for the env's open epoch ``obs``."""
        cols = lookahead_columns(env, obs)
        key = (keyframe or plan_view or self._last is None or self._since_key + 1 >= self.keyframe_every
               or len(cols["free_x"]) < len(self._last["free_x"]))
        rows = None if key else changed_rows(self._last, cols)
        rec = lookahead_record(env, obs, epoch=epoch, plan_view=plan_view, columns=cols, rows=rows)
        self.frame += 1
        rec["stream"], rec["frame"] = self.stream, self.frame
        if key:
            self._since_key = 0
            self.keyframes += 1
        else:
            rec["base"] = self.frame - 1
            self._since_key += 1
            self.deltas += 1
        self._last = cols
        return rec


class LookaheadDecoder:
    """A planner's or executor's side: the robot table a stream of lookaheads describes.

    :meth:`apply` returns the :class:`RobotTable` after a record, or None when the record
    is a delta whose base this receiver does not hold (``reason`` says why); it then waits
    for the next keyframe. A record without ``frame`` (an external sender) is a keyframe."""

    def __init__(self):
        self.stream: Optional[str] = None
        self.frame: Optional[int] = None
        self.table: Optional[RobotTable] = None
        self.reason = ""
        self.missed = 0

    def apply(self, rec: dict) -> Optional[RobotTable]:
        if "base" not in rec:
            self.table = RobotTable.from_dicts(rec["robots"])
        else:
            if self.table is None or rec.get("stream") != self.stream or rec["base"] != self.frame:
                have = "nothing" if self.table is None else f"frame {self.frame} of stream {self.stream}"
                self.reason = (f"lookahead frame {rec.get('frame')} is a delta of frame {rec['base']} of stream "
                               f"{rec.get('stream')}, this node has {have}: waiting for a keyframe")
                self.table = None  # nothing after a gap is usable until the next keyframe
                self.missed += 1
                return None
            self.table.set_rows(rec["robots"])
            if len(self.table) != rec["n_robots"]:
                self.reason = (f"lookahead frame {rec.get('frame')}: n_robots {rec['n_robots']} but the table has "
                               f"{len(self.table)} after the delta: waiting for a keyframe")
                self.table = None
                self.missed += 1
                return None
            bits = elig_from_bits(rec["elig_bits"], len(self.table))
            may = self.table.cols["eligible"] & ~self.table.cols["failed"]
            bad = np.argwhere(bits & ~may[None, :])
            if len(bad):
                i, j = (int(v) for v in bad[0])
                self.reason = (f"lookahead frame {rec.get('frame')}: elig_bits[{i}] marks robot "
                               f"{self.table.ids[j]!r} feasible but it is failed or not eligible: "
                               "waiting for a keyframe")
                self.table = None
                self.missed += 1
                return None
        self.stream, self.frame = rec.get("stream"), rec.get("frame")
        return self.table


# --------------------------------------------------------------------------------------
# /mrta/fleet_state: the same stream fields, on the simulator's per-robot objects
# --------------------------------------------------------------------------------------

#: A fleet_state keyframe at least every this many states (fleet_sim; at the real-time
#: state_period_s of 0.1 s: every 5 s).
FLEET_KEYFRAME_EVERY = 50

_TOTAL_ARRAYS = ("distance_m", "empty_m", "task_time_s")


def _same_robot(a: dict, b: dict, stamp: float) -> bool:
    """``b`` needs no row in a delta whose receiver holds ``a``: equal, or both idle with only
    ``free_time`` differing and both at or before ``stamp`` (free already: every reader takes
    ``max(stamp, free_time)`` or only busy robots' free_time, so the old value serves)."""
    if a == b:
        return True
    if not (a.get("idle") and b.get("idle")) or a["free_time"] > stamp or b["free_time"] > stamp:
        return False
    return a == {**b, "free_time": a["free_time"]}


class FleetStateEncoder:
    """fleet_sim's side: fleet_state records as keyframes and deltas.

    A delta's ``robots`` are the robots that changed (``_same_robot``) and its ``totals``
    carries ``index`` (the robots whose distance / empty / task-time totals changed) with
    their values only. Keyframes: the first state, every ``keyframe_every``, a repeated
    state (the same record object again: ``SimSession.on_step`` answering a repeated
    request), and every ``done`` or ``history`` state."""

    def __init__(self, keyframe_every: int = FLEET_KEYFRAME_EVERY, stream: Optional[str] = None):
        if int(keyframe_every) < 1:
            raise ValueError(f"keyframe_every must be >= 1, got {keyframe_every!r}")
        self.keyframe_every = int(keyframe_every)
        self.stream = stream or secrets.token_hex(6)
        self.frame = -1
        self._rows: Optional[list] = None  # what a receiver in step holds
        self._totals: Optional[dict] = None
        self._last_rec = None
        self._since_key = 0
        self.keyframes = 0
        self.deltas = 0

    def encode(self, rec: dict, *, keyframe: bool = False) -> dict:
        robots = rec["robots"]
        rows = self._rows
        key = (keyframe or rows is None or rec is self._last_rec or self._since_key + 1 >= self.keyframe_every
               or rec.get("done") or rec.get("history") or len(robots) < len(rows)
               or any(robots[j]["id"] != rows[j]["id"] for j in (0, len(rows) - 1) if rows))
        self._last_rec = rec
        self.frame += 1
        totals = rec.get("totals")
        if key:
            out = dict(rec, stream=self.stream, frame=self.frame)
            self._rows = list(robots)
            self._totals = ({k: list(totals[k]) for k in _TOTAL_ARRAYS if k in totals} if totals else None)
            self._since_key = 0
            self.keyframes += 1
            return out
        stamp = float(rec["stamp"])
        changed = []
        for j, r in enumerate(robots):
            if j >= len(rows) or not _same_robot(rows[j], r, stamp):
                changed.append(r)
                if j < len(rows):
                    rows[j] = r
                else:
                    rows.append(r)
        out = {k: v for k, v in rec.items() if k not in ("robots", "totals")}
        out.update(robots=changed, stream=self.stream, frame=self.frame, base=self.frame - 1, n_robots=len(robots))
        if totals:
            held = self._totals if self._totals is not None else {k: [] for k in _TOTAL_ARRAYS}
            n = len(robots)
            idx = [j for j in range(n) if j >= len(held["distance_m"])
                   or any(totals[k][j] != held[k][j] for k in _TOTAL_ARRAYS)]
            for k in _TOTAL_ARRAYS:
                held[k] = held[k] + [None] * (n - len(held[k]))
                for j in idx:
                    held[k][j] = totals[k][j]
            self._totals = held
            out["totals"] = {"charges": totals["charges"], "index": idx,
                             **{k: [totals[k][j] for j in idx] for k in _TOTAL_ARRAYS}}
        self._since_key += 1
        self.deltas += 1
        return out


class FleetStateDecoder:
    """The task_buffer's (and the markers node's) side: full fleet_state records again.

    :meth:`apply` returns the complete record (every robot, full totals; no ``base`` /
    ``n_robots``) after a keyframe or a delta on exactly its base, else None (``reason``):
    the receiver then waits for a keyframe (the task_buffer's repeat of its request gets
    one, and fleet_sim sends one every ``FLEET_KEYFRAME_EVERY`` states anyway). A record
    without ``base`` (a keyframe, or the Nav2 fleet adapter's, which has no stream) is
    taken as it is."""

    def __init__(self):
        self.stream: Optional[str] = None
        self.frame: Optional[int] = None
        self._rows: Optional[list] = None
        self._index: dict = {}
        self._totals: Optional[dict] = None
        self.reason = ""
        self.missed = 0

    def apply(self, rec: dict) -> Optional[dict]:
        if "base" not in rec:
            self._rows = list(rec["robots"])
            self._index = {r["id"]: j for j, r in enumerate(self._rows)}
            totals = rec.get("totals")
            self._totals = {k: list(totals[k]) for k in _TOTAL_ARRAYS if k in totals} if totals else None
            self.stream, self.frame = rec.get("stream"), rec.get("frame")
            return rec
        if self._rows is None or rec.get("stream") != self.stream or rec["base"] != self.frame:
            have = "nothing" if self._rows is None else f"frame {self.frame} of stream {self.stream}"
            self.reason = (f"fleet_state frame {rec.get('frame')} is a delta of frame {rec['base']} of stream "
                           f"{rec.get('stream')}, this node has {have}: waiting for a keyframe")
            self._rows = None
            self.missed += 1
            return None
        rows = list(self._rows)
        for r in rec["robots"]:
            j = self._index.get(r["id"])
            if j is None:
                self._index[r["id"]] = len(rows)
                rows.append(r)
            else:
                rows[j] = r
        if len(rows) != rec["n_robots"]:
            self.reason = (f"fleet_state frame {rec.get('frame')}: n_robots {rec['n_robots']} but {len(rows)} "
                           "robots after the delta: waiting for a keyframe")
            self._rows = None
            self.missed += 1
            return None
        out = {k: v for k, v in rec.items() if k not in ("base", "n_robots")}
        out["robots"] = rows
        totals = rec.get("totals")
        if totals is not None and "index" in totals:
            held = self._totals or {k: [] for k in _TOTAL_ARRAYS}
            held = {k: list(v) + [0.0] * (len(rows) - len(v)) for k, v in held.items()}
            for k in _TOTAL_ARRAYS:
                for j, v in zip(totals["index"], totals[k], strict=True):
                    held[k][j] = v
            self._totals = held
            out["totals"] = {"charges": totals["charges"], **{k: list(v) for k, v in held.items()}}
        self._rows = rows
        self.stream, self.frame = rec.get("stream"), rec.get("frame")
        return out
