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

import itertools
import operator
import secrets
from typing import Optional

import numpy as np

from mrta_msgs_py.records import robot_columns, rows_to_columns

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


def _filled(values, n: int, default) -> list:
    """An optional column with ``None`` (or the whole column missing) as ``default``."""
    if values is None:
        return [default] * n
    return [default if v is None else v for v in values] if None in values else values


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
        return cls.from_columns(rows_to_columns(robots, ("id",) + LA_ROBOT_FIELDS))

    @classmethod
    def from_record(cls, rec: dict) -> RobotTable:
        """The table of a keyframe (``robots`` or ``robot_columns``)."""
        return cls.from_columns(robot_columns(rec))

    @classmethod
    def from_columns(cls, c: dict) -> RobotTable:
        """From ``robot_columns`` (lists; ``None`` = an optional field left out)."""
        n = len(c["id"])
        cols = {k: np.array(c[k], dtype=float).reshape(n) for k in ("free_x", "free_y", "free_time", "soc")}
        for k in _BOOL:
            cols[k] = np.array(c[k], dtype=bool).reshape(n)
        cols["n_pending"] = np.array(_filled(c.get("n_pending"), n, -1), dtype=int).reshape(n)
        for k in ("v_max", "a_max"):
            cols[k] = np.array(_filled(c.get(k), n, np.nan), dtype=float).reshape(n)
        return cls(c["id"], cols)

    def __len__(self) -> int:
        return len(self.ids)

    def set_rows(self, robots: list) -> None:
        """Overwrite (or append, for an id not seen before) the rows of these robot objects."""
        self.set_columns(rows_to_columns(robots, ("id",) + LA_ROBOT_FIELDS))

    def set_columns(self, c: dict) -> None:
        """Overwrite (or append, for an id not seen before) the rows of these ``robot_columns``."""
        try:  # each robot's row, None for one not seen before (one C pass)
            got = list(map(self.index.get, c["id"]))
        except TypeError:  # an unhashable id (decode() refuses it): fails below as it did
            got = None
        if got is not None and None not in got:  # no robot added: the rows as they are
            self._set_rows(np.array(got, dtype=int), c)
            return
        new = [rid for rid in c["id"] if rid not in self.index]
        if new:
            grow = len(new)
            for k, v in self.cols.items():
                fill = -1 if k == "n_pending" else (False if v.dtype == bool else np.nan)
                self.cols[k] = np.concatenate([v, np.full(grow, fill, dtype=v.dtype)])
            for rid in new:
                self.index[rid] = len(self.ids)
                self.ids.append(rid)
        self._set_rows(np.array([self.index[rid] for rid in c["id"]], dtype=int), c)

    def _set_rows(self, rows: np.ndarray, c: dict) -> None:
        n = len(rows)
        for k in LA_ROBOT_FIELDS:
            default = -1 if k == "n_pending" else (np.nan if k in ("v_max", "a_max") else None)
            values = c[k] if default is None else _filled(c.get(k), n, default)
            self.cols[k][rows] = values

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

    def record(self, env, obs, *, epoch: int, plan_view: bool = False, keyframe: bool = False,
               behind_max: int = 0) -> dict:
        """The next lookahead record of the stream for the env's open epoch ``obs``."""
        cols = lookahead_columns(env, obs)
        key = (keyframe or plan_view or self._last is None or self._since_key + 1 >= self.keyframe_every
               or len(cols["free_x"]) < len(self._last["free_x"]))
        rows = None if key else changed_rows(self._last, cols)
        rec = lookahead_record(env, obs, epoch=epoch, plan_view=plan_view, columns=cols, rows=rows,
                               behind_max=behind_max)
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

    def _wait_for_keyframe(self, reason: str) -> None:
        """A delta that cannot be applied: nothing after it is usable until the next keyframe."""
        self.reason = reason
        self.table = None
        self.missed += 1
        return None

    def apply(self, rec: dict) -> Optional[RobotTable]:
        if "base" not in rec:
            self.table = RobotTable.from_record(rec)
        else:
            if self.table is None or rec.get("stream") != self.stream or rec["base"] != self.frame:
                have = "nothing" if self.table is None else f"frame {self.frame} of stream {self.stream}"
                return self._wait_for_keyframe(
                    f"lookahead frame {rec.get('frame')} is a delta of frame {rec['base']} of stream "
                    f"{rec.get('stream')}, this node has {have}: waiting for a keyframe")
            self.table.set_columns(robot_columns(rec))
            if len(self.table) != rec["n_robots"]:
                return self._wait_for_keyframe(
                    f"lookahead frame {rec.get('frame')}: n_robots {rec['n_robots']} but the table has "
                    f"{len(self.table)} after the delta: waiting for a keyframe")
            bits = elig_from_bits(rec["elig_bits"], len(self.table))
            may = self.table.cols["eligible"] & ~self.table.cols["failed"]
            bad = np.argwhere(bits & ~may[None, :])
            if len(bad):
                i, j = (int(v) for v in bad[0])
                return self._wait_for_keyframe(
                    f"lookahead frame {rec.get('frame')}: elig_bits[{i}] marks robot "
                    f"{self.table.ids[j]!r} feasible but it is failed or not eligible: "
                    "waiting for a keyframe")
        self.stream, self.frame = rec.get("stream"), rec.get("frame")
        return self.table


# --------------------------------------------------------------------------------------
# /mrta/fleet_state: the same stream fields, on the simulator's per-robot objects
# --------------------------------------------------------------------------------------

#: A fleet_state keyframe at least every this many states (fleet_sim; at the real-time
#: state_period_s of 0.1 s: every 5 s).
FLEET_KEYFRAME_EVERY = 50

_TOTAL_ARRAYS = ("distance_m", "empty_m", "task_time_s")

#: fleet_state robot fields compared as 64-bit float patterns (the rest: by ``!=``).
_FLEET_FLOATS = ("x", "y", "vx", "vy", "soc", "free_time", "free_x", "free_y", "free_soc", "v_max", "a_max")
#: fleet_state robot fields a sender may give as bool / int arrays too (``encode``'s ``arrays``)
_FLEET_TYPED = ("idle", "failed", "n_pending")


def _differs(k: str, old, new: list) -> np.ndarray:
    """Per row, whether column ``k`` differs: floats bitwise (so -0.0 != 0.0; ``old`` may be
    the held float array), anything else (a column with nulls included) by ``!=`` or a
    different type (True is not 1), compared in C (``map``)."""
    m = len(new)
    if k in _FLEET_FLOATS:
        try:
            a = old if isinstance(old, np.ndarray) else np.array(old, dtype=float)
            b = np.array(new, dtype=float)
        except (TypeError, ValueError):  # nulls (an optional field some robots lack)
            pass
        else:
            return a.view(np.int64) != b.view(np.int64)
    if isinstance(old, np.ndarray):
        old = old.tolist()
    if old == new and all(map(operator.is_, map(type, old), map(type, new))):
        return np.zeros(m, dtype=bool)
    ne = np.fromiter(map(operator.ne, old, new), dtype=bool, count=m)
    ne |= np.fromiter(map(operator.is_not, map(type, old), map(type, new)), dtype=bool, count=m)
    return ne


#: fleet_state robot fields whose values ``codec.fleet_state_record`` writes as str, lists of
#: str, int (never bool), True or None: two such values of one column are equal only when their
#: types are, so ``!=`` alone is ``_differs`` on them (``encode`` with ``arrays``)
_FLEET_BUILT_LISTS = ("state", "queued", "task_id", "dock", "removed")


def _ne_built(old: list, new: list) -> np.ndarray:
    """Per row, ``old[j] != new[j]``, in C (``map``): ``_differs`` without its type check, for
    the ``_FLEET_BUILT_LISTS`` columns of two states both from ``fleet_state_record``."""
    if old == new:
        return np.zeros(len(new), dtype=bool)
    return np.fromiter(map(operator.ne, old, new), dtype=bool, count=len(new))


def _float_array(values: list):
    """``values`` as a float array if it holds no null and numpy takes it (as ``_differs``
    converts a float column), else None."""
    if None in values:
        return None
    try:
        return np.array(values, dtype=float)
    except (TypeError, ValueError):
        return None


def _pick(values: list, idx: list) -> list:
    """``[values[j] for j in idx]``, in C (``operator.itemgetter``)."""
    if len(idx) > 1:
        return list(operator.itemgetter(*idx)(values))
    return [values[j] for j in idx]


class FleetStateEncoder:
    """fleet_sim's side: fleet_state records as keyframes and deltas, robots as columns.

    The input is a fleet_state record (``robot_columns`` from ``codec.fleet_state_record``,
    or ``robots``); every output carries ``robot_columns``. A delta's columns are the robots
    that changed (any field, floats bitwise, found with numpy over the columns; an idle robot
    whose only change is a ``free_time`` at or before the stamp, on both sides, is left out)
    and its ``totals`` carries ``index`` (the robots whose distance / empty / task-time totals
    changed) with their values only. Per-field (``per_field``, the default): a column that
    changed for only some of the delta's robots lists only those (and any added robot), their
    positions in the delta's ``id`` in ``column_rows[field]``; the receiver's table after the
    delta is the same as with every field of every listed robot (a moving robot's position,
    velocity and SOC change at every state, its plan and free position mostly do not: at
    1000 robots with 300 busy, ~28% less text and ~1 ms less JSON encode + decode per state).
    Keyframes: the first state, every ``keyframe_every``, a repeated state (the same record
    object again: ``SimSession.on_step`` answering a repeated request), and every ``done`` or
    ``history`` state."""

    def __init__(self, keyframe_every: int = FLEET_KEYFRAME_EVERY, stream: Optional[str] = None, *,
                 per_field: bool = True):
        if int(keyframe_every) < 1:
            raise ValueError(f"keyframe_every must be >= 1, got {keyframe_every!r}")
        self.keyframe_every = int(keyframe_every)
        #: per-field deltas (``column_rows``); False: every column lists every robot of the delta
        self.per_field = bool(per_field)
        self.stream = stream or secrets.token_hex(6)
        self.frame = -1
        self._cols: Optional[dict] = None  # what a receiver in step holds (column lists)
        self._floats: dict = {}  # its float columns as arrays (no nulls)
        self._typed: dict = {}  # its idle / failed / n_pending as arrays, when the sender gave them
        self._built = False  # the held state came with arrays (from codec.fleet_state_record)
        self._totals: Optional[dict] = None
        self._last_rec = None
        self._since_key = 0
        self.keyframes = 0
        self.deltas = 0

    def encode(self, rec: dict, *, keyframe: bool = False, arrays: Optional[dict] = None) -> dict:
        """The next record of the stream for the fleet_state ``rec`` (class docstring).

        ``arrays`` (optional), as ``codec.fleet_state_record(..., arrays=...)`` fills it: float
        robot columns of ``rec`` (``_FLEET_FLOATS``) as float64 arrays, each equal to
        ``numpy.array(column, dtype=float)`` to the bit, and ``idle`` / ``failed`` (bool) and
        ``n_pending`` (int64) arrays whose ``tolist()`` is the column (its values of exactly
        those types); used in place of converting the lists back and comparing value by value
        (held as they are for the next diff: they must not change). Given ``arrays``, the record
        is taken to be ``fleet_state_record``'s: when the held state was too, its
        ``_FLEET_BUILT_LISTS`` columns are compared by ``!=`` alone. The output is the same with
        or without it (``test_remote_fleet.py``: every state of the lockstep runs)."""
        cols = robot_columns(rec)
        ids = cols.get("id", [])
        held = self._cols
        n_held = len(held["id"]) if held is not None else 0
        key = (keyframe or held is None or rec is self._last_rec or self._since_key + 1 >= self.keyframe_every
               or rec.get("done") or rec.get("history") or len(ids) < n_held or ids[:n_held] != held["id"])
        self._last_rec = rec
        self.frame += 1
        totals = rec.get("totals")
        base = {k: v for k, v in rec.items() if k not in ("robots", "robot_columns")}
        if key:
            out = dict(base, robot_columns=cols, stream=self.stream, frame=self.frame)
            self._cols = {k: list(v) for k, v in cols.items()}
            self._floats = ({k: v for k, v in arrays.items() if k in _FLEET_FLOATS and len(v) == len(ids)}
                            if arrays else {})
            self._typed = ({k: v for k, v in arrays.items() if k in _FLEET_TYPED and len(v) == len(ids)}
                           if arrays else {})
            self._built = arrays is not None
            self._totals = ({k: np.array(totals[k], dtype=float) for k in _TOTAL_ARRAYS if k in totals}
                            if totals else None)
            self._since_key = 0
            self.keyframes += 1
            return out
        n, m = len(ids), n_held
        stamp = float(rec["stamp"])
        keys = list(dict.fromkeys(list(held) + list(cols)))
        diff = np.zeros(n, dtype=bool)
        diff[m:] = True
        ft_diff = None
        floats, typed = self._floats, self._typed
        built = arrays is not None and self._built  # both states from fleet_state_record(arrays=)
        changed = {}  # column -> which of the held robots it changed for (bitwise, free_time raw)
        new_floats = {}  # the new state's float columns without nulls, as arrays (each made once)
        new_typed = {}  # the new state's bool / int columns given as arrays (``arrays``)
        for k in keys:
            if k == "id":
                continue  # ids[:m] are the held ids (else this is a keyframe): never a change
            new_t = arrays.get(k) if arrays and k in _FLEET_TYPED else None
            if new_t is not None:
                if len(new_t) != n:
                    raise ValueError(f"arrays[{k!r}] has {len(new_t)} values for {n} robots")
                new_typed[k] = new_t
                old_t = typed.get(k)
                if old_t is not None:  # both sides of one type (bool or int): != is _differs'
                    d = changed[k] = old_t != new_t[:m]
                    diff[:m] |= d
                    continue
            old = floats.get(k)
            if old is None:
                old = held.get(k) or [None] * m
            new = cols.get(k) or [None] * n
            arr = None
            if k in _FLEET_FLOATS:
                arr = arrays.get(k) if arrays else None
                if arr is None:
                    arr = _float_array(new)
                elif len(arr) != n:
                    raise ValueError(f"arrays[{k!r}] has {len(arr)} values for {n} robots")
            if arr is not None and isinstance(old, np.ndarray):  # _differs' float case, on the whole column
                d = old.view(np.int64) != arr[:m].view(np.int64)
            else:
                d = _ne_built(old, new[:m]) if built and k in _FLEET_BUILT_LISTS else _differs(k, old, new[:m])
            if arr is not None:
                new_floats[k] = arr
            changed[k] = d
            if k == "free_time":
                ft_diff = d
            else:
                diff[:m] |= d
        ft_old = None
        if ft_diff is not None and m:
            # an idle robot free already on both sides keeps its old free_time (module docstring)
            idle_old, idle_new = held.get("idle") or [None] * m, cols.get("idle") or [None] * n
            ft_old = floats.get("free_time")
            if ft_old is None:
                ft_old = np.array(held["free_time"], dtype=float)
            ft_new = new_floats["free_time"][:m] if "free_time" in new_floats else \
                np.array(cols["free_time"][:m], dtype=float)
            if "idle" in typed and "idle" in new_typed:  # bool arrays: True exactly where the value is True
                both_idle = typed["idle"] & new_typed["idle"][:m]
            else:
                both_idle = (np.fromiter(map(operator.is_, idle_old, itertools.repeat(True)), dtype=bool, count=m)
                             & np.fromiter(map(operator.is_, idle_new[:m], itertools.repeat(True)), dtype=bool,
                                           count=m))
            exempt = both_idle & (ft_old <= stamp) & (ft_new <= stamp)
            diff[:m] |= ft_diff & ~exempt
        rows = np.flatnonzero(diff)
        idx = rows.tolist()
        nulls = [None] * n
        out_cols = {}
        column_rows = {}
        held_rows = rows[rows < m]  # the delta's robots the receiver has (added ones come after)
        r = len(held_rows)
        field_keys = [k for k in keys if k != "id"] if self.per_field else []
        # per-field: which of the delta's held robots each column changed for, all columns at once
        sel = np.stack([changed[k] for k in field_keys])[:, held_rows] if field_keys and r else None
        full = sel.all(axis=1).tolist() if sel is not None else [True] * len(field_keys)
        added = list(range(r, len(idx)))
        i_field = 0
        for k in keys:
            col = cols.get(k) or nulls
            if k == "id" or not self.per_field:
                out_cols[k] = _pick(col, idx)
                continue
            # per-field: this column lists only the delta's robots it changed for (and added ones)
            if full[i_field]:
                out_cols[k] = _pick(col, idx)
            else:
                pos = np.flatnonzero(sel[i_field]).tolist() + added
                column_rows[k] = pos
                out_cols[k] = _pick(col, rows[pos].tolist())
            i_field += 1
        # the receiver's table after this delta: the new columns, but the exempt robots'
        # free_time as it was
        new_held = {k: list(cols.get(k) or nulls) for k in keys}
        exempt_rows = []
        ft_held = None  # the held free_time array with the exempt robots' old values
        if ft_diff is not None and m:
            exempt_rows = np.flatnonzero(ft_diff & ~diff[:m])  # the exempt robots
            if len(exempt_rows) and "free_time" in new_floats and "free_time" in floats:
                ft_held = new_floats["free_time"].copy()
                ft_held[exempt_rows] = floats["free_time"][exempt_rows]
                new_held["free_time"] = ft_held.tolist()  # the same floats as patching the list
            else:
                ft, old_ft = new_held["free_time"], held["free_time"]
                for j in exempt_rows.tolist():
                    ft[j] = old_ft[j]
        self._cols = new_held
        self._typed = new_typed
        self._built = arrays is not None
        self._floats = {}
        for k in _FLEET_FLOATS:  # the held float columns as arrays for the next diff
            v = new_held.get(k)
            if v is None or None in v:
                continue
            arr = new_floats.get(k)
            if arr is None:
                arr = np.array(v, dtype=float)
            elif k == "free_time" and len(exempt_rows):  # = np.array(v): v holds the old values there
                if ft_held is not None:
                    arr = ft_held
                else:
                    arr = arr.copy()
                    arr[exempt_rows] = ft_old[exempt_rows]
            self._floats[k] = arr
        out = dict(base, robot_columns=out_cols, stream=self.stream, frame=self.frame, base=self.frame - 1,
                   n_robots=n)
        if column_rows:
            out["column_rows"] = column_rows
        if totals:
            held_t = self._totals if self._totals is not None else {k: np.zeros(0) for k in _TOTAL_ARRAYS}
            new_t = {k: np.array(totals[k], dtype=float) for k in _TOTAL_ARRAYS}
            changed = np.zeros(n, dtype=bool)
            for k in _TOTAL_ARRAYS:
                h = held_t[k]
                k_n = min(len(h), n)
                changed[:k_n] |= new_t[k][:k_n] != h[:k_n]
                changed[k_n:] = True
            t_idx = np.flatnonzero(changed).tolist()
            self._totals = new_t
            out["totals"] = {"charges": totals["charges"], "index": t_idx,
                             **{k: _pick(totals[k], t_idx) for k in _TOTAL_ARRAYS}}
        self._since_key += 1
        self.deltas += 1
        return out


class FleetStateDecoder:
    """The task_buffer's (and the markers node's) side: full fleet_state records again.

    :meth:`apply` returns the complete record (every robot as ``robot_columns``, full
    totals; no ``base`` / ``n_robots``) after a keyframe or a delta on exactly its base, else
    None (``reason``): the receiver then waits for a keyframe (the task_buffer's repeat of
    its request gets one, and fleet_sim sends one every ``FLEET_KEYFRAME_EVERY`` states
    anyway). A record without ``base`` (a keyframe, or the Nav2 fleet adapter's, which has no
    stream and lists ``robots`` as objects) is taken as it is. Readers that want robot objects
    call ``mrta_msgs_py.records.robot_rows`` on the output."""

    def __init__(self):
        self.stream: Optional[str] = None
        self.frame: Optional[int] = None
        self._cols: Optional[dict] = None
        self._index: dict = {}
        self._totals: Optional[dict] = None
        self.reason = ""
        self.missed = 0

    def _wait_for_keyframe(self, reason: str) -> None:
        """A delta that cannot be applied: nothing after it is usable until the next keyframe."""
        self.reason = reason
        self._cols = None
        self._index = {}
        self.missed += 1
        return None

    def apply(self, rec: dict) -> Optional[dict]:
        if "base" not in rec:
            self._cols = {k: list(v) for k, v in robot_columns(rec).items()}
            self._index = {rid: j for j, rid in enumerate(self._cols.get("id", []))}
            totals = rec.get("totals")
            self._totals = {k: list(totals[k]) for k in _TOTAL_ARRAYS if k in totals} if totals else None
            self.stream, self.frame = rec.get("stream"), rec.get("frame")
            return rec
        if self._cols is None or rec.get("stream") != self.stream or rec["base"] != self.frame:
            have = "nothing" if self._cols is None else f"frame {self.frame} of stream {self.stream}"
            return self._wait_for_keyframe(
                f"fleet_state frame {rec.get('frame')} is a delta of frame {rec['base']} of stream "
                f"{rec.get('stream')}, this node has {have}: waiting for a keyframe")
        delta = robot_columns(rec)
        partial = rec.get("column_rows") or {}
        delta_ids = delta.get("id", [])
        try:  # each robot's row in the table held, None for a robot the delta adds (one C pass)
            known = list(map(self._index.get, delta_ids))
        except TypeError:  # an unhashable id (decode() refuses it): the loops below fail as they did
            known = None
        if partial:
            if known is None:
                added = {p for p, rid in enumerate(delta_ids) if rid not in self._index}
            else:
                added = {p for p, j in enumerate(known) if j is None} if None in known else set()
            short = next((k for k, rows in partial.items() if not added <= set(rows)), None) if added else None
            if short is not None:
                return self._wait_for_keyframe(
                    f"fleet_state frame {rec.get('frame')}: column_rows.{short} leaves out a robot the "
                    "delta adds: waiting for a keyframe")
        n_old = len(self._cols.get("id", []))
        cols = {k: list(v) for k, v in self._cols.items()}
        for k in delta:
            if k not in cols:
                cols[k] = [None] * n_old
        pos = known  # every robot known (the rule)
        if pos is None or None in pos:  # robots added: appended in the order the delta lists them
            pos = []
            for rid in delta_ids:
                j = self._index.get(rid)
                if j is None:
                    j = self._index[rid] = len(cols["id"])
                    for v in cols.values():
                        v.append(None)
                pos.append(j)
        for k, v in cols.items():
            vals = delta.get(k)
            targets = pos
            if vals is None:  # a column the delta leaves out: absent in its robots
                vals = [None] * len(pos)
            elif k in partial:  # per-field: only the robots it lists; the others keep their value
                targets = _pick(pos, partial[k])
            for j, x in zip(targets, vals, strict=True):
                v[j] = x
        n = len(cols.get("id", []))
        if n != rec["n_robots"]:
            return self._wait_for_keyframe(
                f"fleet_state frame {rec.get('frame')}: n_robots {rec['n_robots']} but {n} "
                "robots after the delta: waiting for a keyframe")
        out = {k: v for k, v in rec.items() if k not in ("base", "n_robots", "robot_columns", "column_rows")}
        out["robot_columns"] = cols
        totals = rec.get("totals")
        if totals is not None and "index" in totals:
            held = self._totals or {k: [] for k in _TOTAL_ARRAYS}
            held = {k: list(v) + [0.0] * (n - len(v)) for k, v in held.items()}
            for k in _TOTAL_ARRAYS:
                for j, v in zip(totals["index"], totals[k], strict=True):
                    held[k][j] = v
            self._totals = held
            out["totals"] = {"charges": totals["charges"], **{k: list(v) for k, v in held.items()}}
        self._cols = cols
        self.stream, self.frame = rec.get("stream"), rec.get("frame")
        return out
