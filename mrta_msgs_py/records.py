"""JSON records on std_msgs/String topics: parse, validate, dump.

Records that no common_interfaces type fits (task requests, the look-ahead,
selections, assignments, task events, fleet state, ...) travel as one JSON
document per std_msgs/String message, validated against a JSON Schema
(draft 2020-12) shipped in ``mrta_msgs_py/schemas/<kind>.json``; shared
building blocks (ids, points, SOC, stamps) live in ``schemas/common.json``.

Decoding is defensive, in this order, and every failure is a ``WireError``
naming the record kind, the JSON path and what is wrong:

1. the payload is a ``str`` of at most ``MAX_PAYLOAD_BYTES`` UTF-8 bytes
   (checked before parsing);
2. it parses as JSON with every number finite: the literals ``NaN``,
   ``Infinity``, ``-Infinity`` and overflowing literals such as ``1e400``
   (which Python would read as ``inf``) are rejected, and so are duplicate
   object keys and nesting too deep for the parser;
3. it validates against the kind's schema (a compiled yes/no check,
   ``_fastcheck``, answers first; jsonschema explains a rejection), where a
   JSON integer must be an integer literal (``1.0`` is not an integer here,
   so a slot or epoch arrives as a Python ``int``) and a ``$`` in a pattern
   means end of string (ECMA-262 semantics; Python's ``$`` would also
   accept a trailing newline);
4. checks a schema cannot express (distinct ids in a batch, the ``elig``
   matrix shape of a look-ahead, ...) pass.

Encoding validates the same way and dumps compact JSON with sorted keys, so
``decode(kind, encode(kind, obj)) == obj`` for every valid ``obj`` made of
JSON types.

The parser and the dumper are orjson where it is installed (pinned in the Makefile's
DEPS), with the stdlib ``json`` as the reference: orjson's answer is used only where it
is provably the stdlib's (``_fast_parse``: no duplicate key, no integer literal of 19+
digits, which orjson would read as a float; ``_fast_dump``: a dump orjson refuses goes to
the stdlib, which names the problem); every refusal and every error message is the
stdlib path's. Floats are the same to the bit either way (both write the shortest text
that reads back to the same double); the text may differ from the stdlib's only in how
a float is spelled (orjson ``0.00001``, stdlib ``1e-05``), never in a value or in the
key order (sorted, by code point). Numpy scalars and arrays are accepted by ``encode`` and become
plain Python numbers and lists.

This module needs no ROS installation except for ``to_string_msg`` /
``from_string_msg``, which import std_msgs lazily.
"""
from __future__ import annotations

import functools
import itertools
import json
import math
import re
from importlib import resources
from typing import Any, Callable, Dict, List

import jsonschema
from jsonschema import Draft202012Validator

try:  # the fast codec (Makefile DEPS); without it the stdlib json does everything
    import orjson as _orjson
except ImportError:  # pragma: no cover
    _orjson = None
from jsonschema import validators as _validators
from jsonschema.exceptions import best_match
from referencing import Registry, Resource
from referencing.jsonschema import DRAFT202012

from . import _fastcheck

__all__ = [
    "WireError",
    "KINDS",
    "MAX_PAYLOAD_BYTES",
    "MAX_ERROR_INPUT_CHARS",
    "SCHEMA_BASE_URI",
    "decode",
    "encode",
    "encode_built",
    "validate",
    "same_bits",
    "schema",
    "to_string_msg",
    "from_string_msg",
    "task_request_tasks",
    "error_record",
    "COLUMN_KINDS",
    "rows_to_columns",
    "columns_to_rows",
    "robot_rows",
    "robot_columns",
    "n_robots_in",
]

#: Largest accepted payload [bytes of UTF-8]. A maximal valid task batch
#: (10000 tasks, 64-character ids, 17-digit coordinates) is about 2.5 MB,
#: so every valid record fits; anything bigger is rejected before parsing.
MAX_PAYLOAD_BYTES = 4 * 1024 * 1024

#: The ``input`` field of an ``error`` record holds at most this many characters.
MAX_ERROR_INPUT_CHARS = 1024

#: Longest reason text kept in a WireError message [characters].
_MAX_REASON_CHARS = 300

#: ``$id`` prefix of the shipped schemas.
SCHEMA_BASE_URI = "https://mrta-ros.local/schemas/"

#: Every record kind, in the order docs/topics.md lists them.
KINDS = (
    "task_request",
    "lookahead",
    "selection",
    "assignment",
    "task_event",
    "fleet_state",
    "fleet_command",
    "cancel",
    "error",
    "step_done",
    "summary",
)


class WireError(ValueError):
    """A record on the wire is malformed.

    ``str(err)`` reads ``"<kind>: at <json path>: <what is wrong>"``, e.g.
    ``"task_request: at $.tasks[3].origin: [1] is too short"``. The parts are
    also attributes: ``kind``, ``path`` (JSONPath, ``$`` is the whole
    document) and ``reason``.
    """

    def __init__(self, kind: str, path: str, reason: str):
        self.kind = kind
        self.path = path
        self.reason = reason
        super().__init__(f"{kind}: at {path}: {reason}")


# --------------------------------------------------------------------------
# schemas and validators
# --------------------------------------------------------------------------

def _load_schema_file(stem: str) -> dict:
    text = resources.files(__package__).joinpath("schemas", stem + ".json").read_text("utf-8")
    return json.loads(text)


@functools.lru_cache(maxsize=None)
def _registry() -> Registry:
    resources_ = []
    for stem in ("common",) + KINDS:
        doc = _load_schema_file(stem)
        if doc.get("$id") != SCHEMA_BASE_URI + stem + ".json":
            raise RuntimeError(f"schema {stem}.json has $id {doc.get('$id')!r}, "
                               f"expected {SCHEMA_BASE_URI + stem + '.json'!r}")
        resources_.append((doc["$id"], Resource.from_contents(doc, default_specification=DRAFT202012)))
    return Registry().with_resources(resources_)


def _is_strict_integer(checker, instance) -> bool:
    """JSON integer = an integer literal; ``True`` and ``1.0`` are not integers."""
    return isinstance(instance, int) and not isinstance(instance, bool)


@functools.lru_cache(maxsize=None)
def _ecma_pattern(pattern: str) -> "re.Pattern[str]":
    """Compile a schema pattern so that a final ``$`` means end of string.

    ECMA-262 (the regex dialect JSON Schema specifies) has ``$`` match only
    at the end without the multiline flag; Python's ``$`` also matches
    before a trailing newline, which would let ``"r0\\n"`` pass as a robot id.
    """
    if pattern.endswith("$") and not pattern.endswith("\\$"):
        pattern = pattern[:-1] + r"\Z"
    return re.compile(pattern)


def _pattern_keyword(validator, patrn, instance, schema_):
    if validator.is_type(instance, "string") and not _ecma_pattern(patrn).search(instance):
        yield jsonschema.ValidationError(f"{instance!r} does not match {patrn!r}")


_Validator = _validators.extend(
    Draft202012Validator,
    validators={"pattern": _pattern_keyword},
    type_checker=Draft202012Validator.TYPE_CHECKER.redefine("integer", _is_strict_integer),
)


def _check_kind(kind: str) -> None:
    if kind not in KINDS:
        raise ValueError(f"unknown record kind {kind!r}; known kinds: {', '.join(KINDS)}")


@functools.lru_cache(maxsize=None)
def _validator(kind: str):
    _check_kind(kind)
    doc = _registry().contents(SCHEMA_BASE_URI + kind + ".json")
    _Validator.check_schema(doc)
    return _Validator(doc, registry=_registry())


def _resolve(ref: str, base_doc: dict):
    """``$ref`` -> (subschema, its document), for the compiled fast check."""
    doc_part, _, pointer = ref.partition("#")
    doc = base_doc if not doc_part else _registry().contents(SCHEMA_BASE_URI + doc_part)
    node = doc
    for part in filter(None, pointer.split("/")):
        node = node[part]
    return node, doc


@functools.lru_cache(maxsize=None)
def _fast_check(kind: str):
    return _fastcheck.compile_schema(_registry().contents(SCHEMA_BASE_URI + kind + ".json"),
                                     _resolve, _ecma_pattern)


def schema(kind: str) -> dict:
    """The JSON Schema (a dict, draft 2020-12) of record ``kind``."""
    _check_kind(kind)
    return _load_schema_file(kind)



# --------------------------------------------------------------------------
# robot tables as columns (fleet_state, lookahead: ``robot_columns``)
# --------------------------------------------------------------------------

#: Record kinds whose per-robot table may travel as ``robot_columns`` instead of ``robots``.
COLUMN_KINDS = ("lookahead", "fleet_state")


def rows_to_columns(rows: List[dict], fields=None) -> Dict[str, list]:
    """Robot objects as columns: one list per field, one entry per robot (in ``rows``' order),
    ``None`` where a robot lacks that (optional) field. ``fields``: the column names (default:
    every field any robot has, ``id`` first). ``columns_to_rows`` inverts it exactly."""
    if fields is None:
        seen: Dict[str, None] = {"id": None}
        for r in rows:
            seen.update(dict.fromkeys(r))
        fields = list(seen) if rows else []
    return {k: [r.get(k) for r in rows] for k in fields}


def columns_to_rows(cols: Dict[str, list]) -> List[dict]:
    """The robot objects of ``robot_columns`` (a ``None`` entry: the field is absent)."""
    if not cols:
        return []
    keys = list(cols)
    out = []
    for values in zip(*(cols[k] for k in keys), strict=True):
        out.append({k: v for k, v in zip(keys, values, strict=True) if v is not None})
    return out


def robot_rows(rec: dict) -> List[dict]:
    """The robots of a decoded fleet_state or lookahead as objects, whichever way they came
    (``robots`` or ``robot_columns``): the one reader for code that wants rows."""
    if "robots" in rec:
        return rec["robots"]
    return columns_to_rows(rec.get("robot_columns", {}))


def robot_columns(rec: dict) -> Dict[str, list]:
    """The robots of a decoded fleet_state or lookahead as columns (``rows_to_columns`` of
    ``robots`` if the record came as rows)."""
    if "robot_columns" in rec:
        return rec["robot_columns"]
    return rows_to_columns(rec.get("robots", []))


def n_robots_in(rec: dict) -> int:
    """How many robots a record lists (rows or columns)."""
    if "robots" in rec:
        return len(rec["robots"])
    cols = rec.get("robot_columns") or {}
    return len(cols.get("id", ()))


def _leaf(ref_node: dict) -> dict:
    node, doc = ref_node, ref_node
    while "$ref" in node:
        node, doc = _resolve(node["$ref"], doc)
    return node


_NUMERIC_KEYS = {"type", "minimum", "maximum", "description"}
_STR_ONLY = {str}
_INT_ONLY = {int}


def _number_fault_reference(values: list, allowed: set, lo, hi, row_check):
    """A number column's first fault (``_column_checker``): the first value of a type not in
    ``allowed``, else the first outside [``lo``, ``hi``] on a float array (an integer beyond a
    float: by ``row_check``), else None. The reference the checker's min / max shortcut is held
    to (``test_msgs.py``)."""
    import numpy as np  # only when a record has columns

    if not set(map(type, values)) <= allowed:
        return next(i for i, v in enumerate(values) if type(v) not in allowed)
    if lo is None and hi is None:
        return None
    try:
        a = np.array(values, dtype=float)
    except OverflowError:  # an integer beyond a float: the row check decides
        return next((i for i, v in enumerate(values) if not row_check(v)), None)
    bad = np.zeros(len(a), dtype=bool)
    if lo is not None:
        bad |= a < lo
    if hi is not None:
        bad |= a > hi
    hit = np.flatnonzero(bad)
    return int(hit[0]) if len(hit) else None


@functools.lru_cache(maxsize=None)
def _column_checker(kind: str, field: str):
    """``check(values) -> index of the first bad value or None`` for a ``robot_columns``
    column (``None`` entries already taken out), and the item's schema reference: the row
    schema's ``robots.items.properties.<field>``. Numbers by the type of every value, then
    their bounds by ``min`` / ``max`` (and, past a bound or with a NaN, on a numpy array:
    :func:`_number_fault_reference`), booleans by their types, anything else by the compiled
    row check on each distinct value (cached: the strings, and (type, value) pairs)."""
    ref = {"$ref": f"{kind}.json#/properties/robots/items/properties/{field}"}
    leaf = _leaf(ref)
    if leaf.get("type") in ("number", "integer") and set(leaf) <= _NUMERIC_KEYS and all(
            abs(leaf.get(b, 0)) < 2 ** 53 for b in ("minimum", "maximum")):
        allowed = {int} if leaf["type"] == "integer" else {int, float}
        lo, hi = leaf.get("minimum"), leaf.get("maximum")

        def check(values):
            if not set(map(type, values)) <= allowed:
                return _number_fault_reference(values, allowed, lo, hi, row_check)
            if lo is None and hi is None or not values:
                return None
            # every value within the bounds by Python's exact comparisons (a NaN that stops
            # min / max only sends the column on to the array): the array's answer too, since
            # rounding to a float is monotone and the bounds are floats exactly (< 2 ** 53)
            if (lo is None or min(values) >= lo) and (hi is None or max(values) <= hi):
                return None
            return _number_fault_reference(values, allowed, lo, hi, row_check)
    elif set(leaf) <= {"type", "description"} and leaf.get("type") == "boolean":
        def check(values):
            if not set(map(type, values)) <= {bool}:
                return next(i for i, v in enumerate(values) if type(v) is not bool)
            return None
    else:
        known_ok: set = set()  # (type, value) pairs already found valid: robot ids recur in every record
        known_str: set = set()  # the same for str values: (str, v) is v itself

        def check(values):
            if set(map(type, values)) == _STR_ONLY:  # ids, states: the set of the strings themselves
                distinct = set(values) - known_str
                if not distinct:
                    return None
                bad = {v for v in distinct if not row_check(v)}
                if len(known_str) > 100_000:
                    known_str.clear()
                known_str.update(distinct - bad)
                return next((i for i, v in enumerate(values) if v in bad), None) if bad else None
            try:  # by type and value: 1, 1.0 and True are one set element otherwise
                distinct = set(zip(map(type, values), values, strict=True))
            except TypeError:  # lists (queued, pending): each
                return next((i for i, v in enumerate(values) if not row_check(v)), None)
            distinct -= known_ok
            bad = {tv for tv in distinct if not row_check(tv[1])}
            if len(known_ok) > 100_000:
                known_ok.clear()
            known_ok.update(distinct - bad)
            return next((i for i, tv in enumerate(zip(map(type, values), values, strict=True)) if tv in bad),
                        None) if bad else None
    row_check = _fastcheck.compile_schema(ref, _resolve, _ecma_pattern)
    return check, {"$ref": SCHEMA_BASE_URI + ref["$ref"]}


def _check_robot_columns(kind: str, obj: dict) -> None:
    """``robots`` xor ``robot_columns``; the columns (``{}``: no robots): the row schema's fields
    only, every required one present, lists of one value per robot, ``None`` only in optional fields,
    each value valid as that field of a robot object (the error names column and index)."""
    has_rows, has_cols = "robots" in obj, "robot_columns" in obj
    if has_rows == has_cols:
        raise WireError(kind, "$", "'robots' is a required property (or robot_columns, not both)" if not has_rows
                        else "a record carries robots or robot_columns, not both")
    if has_rows:
        return
    cols = obj["robot_columns"]
    partial = obj.get("column_rows")
    if partial is not None:
        _check_column_rows(kind, obj, cols, partial)
    else:
        partial = {}
    if not cols:
        return  # no columns: no robots
    item = _registry().contents(SCHEMA_BASE_URI + kind + ".json")["properties"]["robots"]["items"]
    fields, required = item["properties"], item["required"]
    for k in cols:
        if k not in fields:
            raise WireError(kind, f"$.robot_columns.{k}",
                            f"unknown robot column {_shorten(repr(k), 80)} (robot fields: {', '.join(fields)})")
    for k in required:
        if k not in cols:
            raise WireError(kind, "$.robot_columns", f"required robot column {k!r} is missing")
    n = len(cols["id"]) if isinstance(cols["id"], list) else -1
    for k, values in cols.items():
        path = f"$.robot_columns.{k}"
        if not isinstance(values, list):
            raise WireError(kind, path, f"a column is an array (one value per robot), got {type(values).__name__}")
        if k in partial:
            if len(values) != len(partial[k]):
                raise WireError(kind, path, f"{len(values)} values, expected {len(partial[k])} (one per robot "
                                            f"that column_rows.{k} lists)")
        elif len(values) != n:
            raise WireError(kind, path, f"{len(values)} values, expected {n} (one per robot, as id)")
        if not values:  # nothing to check (a per-field delta's column no robot changed in): every check says None
            continue
        check, ref = _column_checker(kind, k)
        if None in values:
            if k in required:
                i = values.index(None)
                raise WireError(kind, f"{path}[{i}]", f"null in the required column {k!r}")
            at = [i for i, v in enumerate(values) if v is not None]
            bad = check([values[i] for i in at])
            bad = at[bad] if bad is not None else None
        else:
            bad = check(values)
        if bad is not None:
            error = best_match(_Validator(ref, registry=_registry()).iter_errors(values[bad]))
            raise WireError(kind, f"{path}[{bad}]", _shorten_middle(error.message) if error else "invalid value")
    _distinct_values(kind, cols["id"], "$.robot_columns.id")


def _check_column_rows(kind: str, obj: dict, cols: dict, partial: dict) -> None:
    """``column_rows`` (a per-field delta, ``mrta_ros.protocol.delta``): only in a delta with
    ``robot_columns``; each entry names a column of the record other than ``id`` and lists
    strictly increasing positions into ``robot_columns.id``."""
    if "base" not in obj:
        raise WireError(kind, "$.column_rows", "column_rows belongs to a delta (with base) only")
    n = len(cols.get("id") or []) if isinstance(cols.get("id", []), list) else 0
    for k, rows in partial.items():
        path = f"$.column_rows.{k}"
        if k == "id":
            raise WireError(kind, path, "id lists every robot of the delta; it has no column_rows")
        if k not in cols:
            raise WireError(kind, path, f"column_rows names {_shorten(repr(k), 80)}, which is not a robot column "
                                        "of this record")
        if not isinstance(rows, list):
            raise WireError(kind, path, f"column_rows entries are arrays of positions, got {type(rows).__name__}")
        fault = _positions_fault(rows, n)
        if fault is not None:
            raise WireError(kind, f"{path}[{fault[0]}]", fault[1])


def _positions_fault_reference(rows: list, n: int):
    """The first fault of a ``column_rows`` entry, value by value: ``(index, reason)`` of the
    first position that is not an ``int``, else of the first that is past the delta's ``n``
    robots or not above the one before it (-1 before the first), else None. The reference
    that :func:`_positions_fault` is held to (``test_delta.py``)."""
    if not set(map(type, rows)) <= {int}:
        i = next(i for i, v in enumerate(rows) if type(v) is not int)
        return i, f"a position is an integer, got {_shorten(repr(rows[i]), 40)}"
    for i, (a, b) in enumerate(itertools.pairwise([-1] + rows)):
        if b >= n:
            return i, f"position {b} is past the delta's {n} robots"
        if b <= a:
            return i, f"positions must increase strictly ({a} then {b})"
    return None


def _positions_fault(rows: list, n: int):
    """:func:`_positions_fault_reference`, with numpy over the whole list: the first index
    ``i`` where ``rows[i] >= n`` or ``rows[i] <= rows[i - 1]`` (``rows[-1]`` read as -1) is
    the first the reference loop stops at, and the reason is the one it gives there (past
    ``n`` first). Lists the reference must read value by value go to it: a non-``int``
    entry, or an integer beyond 64 bits. First, in C: integers that are their own sorted set
    (strictly increasing) from above -1 to below ``n`` have no fault (exactly when the
    reference finds none)."""
    if not set(map(type, rows)) <= _INT_ONLY:
        return _positions_fault_reference(rows, n)
    if not rows or (rows[0] > -1 and rows[-1] < n and rows == sorted(set(rows))):
        return None
    if len(rows) < 16:
        return _positions_fault_reference(rows, n)
    import numpy as np  # only when a record has per-field deltas

    try:
        a = np.array(rows, dtype=np.int64)
    except OverflowError:
        return _positions_fault_reference(rows, n)
    bad = a >= n
    bad[0] |= a[0] <= -1
    bad[1:] |= a[1:] <= a[:-1]
    hit = np.flatnonzero(bad)
    if not len(hit):
        return None
    i = int(hit[0])
    b, prev = rows[i], (rows[i - 1] if i else -1)
    if b >= n:
        return i, f"position {b} is past the delta's {n} robots"
    return i, f"positions must increase strictly ({prev} then {b})"


def _distinct_values(kind: str, values: list, path: str) -> None:
    if len(set(values)) == len(values):
        return
    seen: Dict[Any, int] = {}
    for i, value in enumerate(values):
        if value in seen:
            raise WireError(kind, f"{path}[{i}]", f"duplicate id {value!r} (first at {path}[{seen[value]}])")
        seen[value] = i


# --------------------------------------------------------------------------
# checks a JSON Schema cannot express
# --------------------------------------------------------------------------

def _distinct(kind: str, items: List[dict], key: str, path: str) -> None:
    seen: Dict[Any, int] = {}
    for i, item in enumerate(items):
        value = item[key]
        if value in seen:
            raise WireError(kind, f"{path}[{i}].{key}",
                            f"duplicate {key} {value!r} (first at {path}[{seen[value]}])")
        seen[value] = i


def _check_task_request(obj: dict) -> None:
    if "tasks" in obj:
        _distinct("task_request", obj["tasks"], "id", "$.tasks")


def _check_lookahead(obj: dict) -> None:
    _check_robot_columns("lookahead", obj)
    tasks = obj["tasks"]
    n_rows = n_robots_in(obj)
    if "base" in obj:  # a delta (mrta_ros.protocol.delta): only the changed robots, elig as bits
        if "elig" in obj or "elig_bits" not in obj or "n_robots" not in obj or "frame" not in obj:
            raise WireError("lookahead", "$", "a delta (with base) carries frame, n_robots and elig_bits, not elig")
        if obj["base"] != obj["frame"] - 1:
            raise WireError("lookahead", "$.base", f"base {obj['base']} is not frame - 1 = {obj['frame'] - 1}")
        if n_rows > obj["n_robots"]:
            raise WireError("lookahead", _rows_path(obj), f"{n_rows} robots exceed n_robots = {obj['n_robots']}")
        width = 2 * ((obj["n_robots"] + 7) // 8)
        if len(obj["elig_bits"]) != len(tasks):
            raise WireError("lookahead", "$.elig_bits",
                            f"elig_bits has {len(obj['elig_bits'])} rows, expected one per LA task ({len(tasks)})")
        for i, row in enumerate(obj["elig_bits"]):
            if len(row) != width:
                raise WireError("lookahead", f"$.elig_bits[{i}]",
                                f"{len(row)} hex digits, expected {width} for {obj['n_robots']} robots")
    elif "elig" not in obj:
        raise WireError("lookahead", "$", "'elig' is a required property (a keyframe: no base)")
    elif "elig_bits" in obj or "n_robots" in obj:
        raise WireError("lookahead", "$", "elig_bits and n_robots belong to a delta (with base) only")
    if len(tasks) > obj["padded_to"]:
        raise WireError("lookahead", "$.tasks",
                        f"{len(tasks)} tasks exceed padded_to = {obj['padded_to']} (the LA length)")
    _distinct("lookahead", tasks, "id", "$.tasks")
    if "robots" in obj:
        _distinct("lookahead", obj["robots"], "id", "$.robots")
    for i, task in enumerate(tasks):
        if task["la_entry"] < task["arrival"]:
            raise WireError("lookahead", f"$.tasks[{i}].la_entry",
                            f"la_entry {task['la_entry']!r} is before arrival {task['arrival']!r}")
    if "base" in obj:
        return
    elig = obj["elig"]
    if len(elig) != len(tasks):
        raise WireError("lookahead", "$.elig",
                        f"elig has {len(elig)} rows, expected one per LA task ({len(tasks)})")
    cols = robot_columns(obj)
    failed = cols.get("failed", [])
    may_take = [ok and not bad for ok, bad in zip(cols.get("eligible", []), failed, strict=True)]
    for i, row in enumerate(elig):
        if len(row) != n_rows:
            raise WireError("lookahead", f"$.elig[{i}]",
                            f"row has {len(row)} entries, expected one per robot ({n_rows})")
        for j, ok in enumerate(row):
            if ok and not may_take[j]:
                raise WireError("lookahead", f"$.elig[{i}][{j}]",
                                f"pair marked feasible but robot {cols['id'][j]!r} is "
                                + ("failed" if failed[j] else "not eligible"))


def _check_fleet_state(obj: dict) -> None:
    _check_robot_columns("fleet_state", obj)
    if "robots" in obj:
        _distinct("fleet_state", obj["robots"], "id", "$.robots")
    n_rows = n_robots_in(obj)
    if "base" in obj:  # a delta (mrta_ros.protocol.delta)
        if "frame" not in obj or "n_robots" not in obj:
            raise WireError("fleet_state", "$", "a delta (with base) carries frame and n_robots")
        if obj["base"] != obj["frame"] - 1:
            raise WireError("fleet_state", "$.base", f"base {obj['base']} is not frame - 1 = {obj['frame'] - 1}")
        if n_rows > obj["n_robots"]:
            raise WireError("fleet_state", _rows_path(obj), f"{n_rows} robots exceed n_robots = {obj['n_robots']}")
        totals = obj.get("totals")
        if totals is not None:
            idx = totals.get("index")
            if not isinstance(idx, list) or not _indices_below(idx, obj["n_robots"]):
                raise WireError("fleet_state", "$.totals.index",
                                "a delta's totals carry index: robot indices in [0, n_robots)")
            for k in ("distance_m", "empty_m", "task_time_s"):
                if len(totals.get(k, ())) != len(idx):
                    raise WireError("fleet_state", f"$.totals.{k}", f"expected {len(idx)} values, one per index")
    elif "n_robots" in obj:
        raise WireError("fleet_state", "$.n_robots", "n_robots belongs to a delta (with base) only")


def _indices_below(idx: list, n: int) -> bool:
    """``all(type(j) is int and 0 <= j < n for j in idx)``, in C passes over the list."""
    if not set(map(type, idx)) <= {int}:
        return False
    return not idx or (min(idx) >= 0 and max(idx) < n)


def _rows_path(obj: dict) -> str:
    return "$.robots" if "robots" in obj else "$.robot_columns.id"


_SEMANTIC_CHECKS: Dict[str, Callable[[dict], None]] = {
    "task_request": _check_task_request,
    "lookahead": _check_lookahead,
    "fleet_state": _check_fleet_state,
}


# --------------------------------------------------------------------------
# parse / validate / dump
# --------------------------------------------------------------------------

def _shorten(text: str, limit: int = _MAX_REASON_CHARS) -> str:
    """Keep ``text`` within ``limit`` characters by cutting the end ("...")."""
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _shorten_middle(text: str, limit: int = _MAX_REASON_CHARS) -> str:
    """Keep head and tail of ``text``: jsonschema messages start with the
    offending value and end with the complaint (``[...] is too long``)."""
    if len(text) <= limit:
        return text
    tail = limit // 3
    return text[: limit - tail - 5] + " ... " + text[-tail:]


class _ParseFault(Exception):
    """Internal: carries a reason out of the json hooks."""


def _reject_constant(name: str):
    raise _ParseFault(f"non-finite number {name} is not allowed")


def _finite_float(literal: str) -> float:
    value = float(literal)
    if not math.isfinite(value):
        raise _ParseFault(f"number {_shorten(literal, 40)} overflows a 64-bit float")
    return value


def _no_duplicate_keys(pairs):
    obj = {}
    for key, value in pairs:
        if key in obj:
            raise _ParseFault(f"duplicate key {_shorten(repr(key), 80)}")
        obj[key] = value
    return obj


def _check_size(kind: str, text: str) -> None:
    # len(text) <= bytes <= 4 * len(text): encode only when it can matter.
    if len(text) > MAX_PAYLOAD_BYTES or (
            4 * len(text) > MAX_PAYLOAD_BYTES
            and len(text.encode("utf-8", "surrogatepass")) > MAX_PAYLOAD_BYTES):
        raise WireError(kind, "$", f"payload larger than {MAX_PAYLOAD_BYTES} bytes")


#: A number literal may overflow a float only with an exponent of 3+ digits or 200+ digits in
#: a row (199 digits and e+99 stay below 1e308). Without either, every float literal is finite
#: and the parser's own ``float`` serves (the value ``_finite_float`` gives, without a Python
#: call per number). Found on the UTF-8 bytes with every digit mapped to 0 (``bytes.translate``
#: and substring search run in C; a regex over the text cost ~1 ms per 30 kB).
_DIGITS_AS_ZERO = bytes.maketrans(b"123456789", b"000000000")
_LONG_RUN = b"0" * 200
_BIG_EXPONENT = re.compile(r"[eE]\+?0*[1-9][0-9]{2}")


def _may_overflow(text: str) -> bool:
    t = text.encode("utf-8", "surrogatepass").translate(_DIGITS_AS_ZERO)
    if _LONG_RUN in t:
        return True
    if b"e0" in t or b"E0" in t or b"e+" in t or b"E+" in t:  # some exponent: is one 3+ digits?
        return _BIG_EXPONENT.search(text) is not None
    return False


#: 19 digits in a row (digits mapped to 0): an integer literal that may not fit 64 bits, which
#: orjson reads as a float where the stdlib reads an int; such a text goes to the stdlib.
_INT64_RUN = b"0" * 19
#: What may stand before a number literal (or before its minus sign) in JSON.
_BEFORE_NUMBER = frozenset(b",:[ \t\n\r")
_NOT_PARSED = object()


def _may_hold_big_integer(t: bytes) -> bool:
    """True if the UTF-8 text ``t`` (digits mapped to 0) has a run of 19+ digits where a number
    literal may start: after ``, : [``, whitespace or the start, with or without a minus. A run
    inside a string (a stream id ``"31534-1797450414830197780"``) is then passed over in C
    search steps; a string that happens to look like the start of a number only costs the
    stdlib parse, never a wrong answer."""
    i = t.find(_INT64_RUN)
    while i >= 0:
        j = i - 1
        if j >= 0 and t[j] == 0x2D:  # '-'
            j -= 1
        if j < 0 or t[j] in _BEFORE_NUMBER:
            return True
        end = i + len(_INT64_RUN)
        while end < len(t) and t[end] == 0x30:
            end += 1
        i = t.find(_INT64_RUN, end)
    return False


def _n_members(value: Any) -> int:
    """Members of every object in the parsed ``value`` (a dict or list), reading all of it
    (:func:`_walk_members`): the reference :func:`_n_members_known` (what ``_fast_parse``
    compares with the text's colons) is held to (``test_msgs.py``)."""
    return _walk_members(value)[0]


_CONTAINERS = {dict, list}


def _walk_members(value: Any) -> tuple:
    """(members, objects) of every object in the parsed ``value`` (a dict or list), all of it."""
    n = d = 0
    if type(value) is dict:
        n, d = len(value), 1
        items = value.values()
    else:
        items = value
        if _CONTAINERS.isdisjoint(set(map(type, value))):
            return 0, 0
    for item in items:
        t = type(item)
        if t is dict or t is list:
            m, k = _walk_members(item)
            n += m
            d += k
    return n, d


def _n_members_known(value: Any, n_braces: int) -> int:
    """:func:`_n_members`, reading the lists only while an object may still hide in one.
    ``n_braces``: the ``{`` characters of the text ``value`` was parsed from, at least its
    objects (each object has its own ``{`` outside any string). First the objects reachable
    through objects; once the objects found are ``n_braces``, every object is found and no
    list can hold another, so the rest (the columns: most of the values) is not read. Lists
    are read shortest first (events, tasks before the columns)."""
    n = d = 0
    lists = []
    stack = [value]
    while stack:
        v = stack.pop()
        if type(v) is dict:
            n += len(v)
            d += 1
            for item in v.values():
                t = type(item)
                if t is dict:
                    stack.append(item)
                elif t is list:
                    lists.append(item)
        else:
            lists.append(v)
    if d < n_braces:
        lists.sort(key=len)
        for lst in lists:
            if d >= n_braces:
                break
            m, k = _walk_members(lst)
            n += m
            d += k
    return n


def _fast_parse(text: str) -> Any:
    """orjson's parse of ``text`` where it is provably the stdlib path's answer, else
    ``_NOT_PARSED`` (then the stdlib parses, refuses and explains).

    orjson refuses what the stdlib path refuses (NaN / Infinity, overflowing literals, lone
    surrogates, bad syntax, deep nesting: all errors here), except two things it reads
    differently: a duplicate key (orjson keeps the last) and an integer of 2^64 or more (a
    float). No duplicate: a text's colons are its object members plus the colons inside its
    strings, so if they are exactly the parsed members, no string holds a colon and no member
    was dropped (a ``\\u`` escape could spell a colon: such a text goes to the stdlib). Big
    integers: no run of 19 digits where a number may start (``_may_hold_big_integer``)."""
    if "\\u" in text:
        return _NOT_PARSED
    if _may_hold_big_integer(text.encode("utf-8", "surrogatepass").translate(_DIGITS_AS_ZERO)):
        return _NOT_PARSED
    try:
        obj = _orjson.loads(text)
    except Exception:  # noqa: BLE001 - any refusal: the stdlib path gives the reason
        return _NOT_PARSED
    t = type(obj)
    n_colons = text.count(":")
    if t is dict or t is list:
        if _n_members_known(obj, text.count("{")) != n_colons:
            return _NOT_PARSED
    elif n_colons:
        return _NOT_PARSED
    return obj


def _parse(kind: str, text: str) -> Any:
    if _orjson is not None:
        obj = _fast_parse(text)
        if obj is not _NOT_PARSED:
            return obj
    parse_float = _finite_float if _may_overflow(text) else None
    try:
        return json.loads(text, parse_constant=_reject_constant, parse_float=parse_float,
                          object_pairs_hook=_no_duplicate_keys)
    except _ParseFault as err:
        raise WireError(kind, "$", f"invalid JSON: {err}") from None
    except json.JSONDecodeError as err:
        raise WireError(kind, "$", f"invalid JSON: {err.msg} at line {err.lineno} "
                                   f"column {err.colno}") from None
    except RecursionError:
        raise WireError(kind, "$", "invalid JSON: nested too deeply") from None
    except ValueError as err:  # e.g. an integer literal longer than Python's 4300-digit limit
        raise WireError(kind, "$", f"invalid JSON: {_shorten(str(err), 120)}") from None


#: A JSON escape of a UTF-16 surrogate; only then can a parsed str be invalid Unicode.
_SURROGATE_ESCAPE = re.compile(r"\\u[dD][89a-fA-F]")


def _check_utf8(kind: str, obj: Any) -> None:
    """Reject lone surrogates (``"\\ud800"``): they cannot be sent as UTF-8 again."""
    try:
        json.dumps(obj, ensure_ascii=False).encode("utf-8")
    except UnicodeEncodeError:
        raise WireError(kind, "$", "string with a lone UTF-16 surrogate escape is not valid Unicode") from None


def _validate_parsed(kind: str, obj: Any) -> None:
    # Fast compiled yes/no first; jsonschema (the reference) explains a "no".
    if not _fast_check(kind)(obj):
        error = best_match(_validator(kind).iter_errors(obj))
        if error is not None:
            raise WireError(kind, error.json_path, _shorten_middle(error.message))
    check = _SEMANTIC_CHECKS.get(kind)
    if check is not None:
        check(obj)


def validate(kind: str, obj: Any) -> None:
    """Raise ``WireError`` unless ``obj`` (already plain JSON types) is a valid ``kind`` record."""
    _check_kind(kind)
    _validate_parsed(kind, obj)


def decode(kind: str, text: str) -> dict:
    """Parse and validate one ``kind`` record from JSON ``text``.

    Returns the record as a dict of plain JSON types (str, int, float, bool,
    list, dict). Raises ``WireError`` for any bad input (never another
    exception for any ``str``), ``ValueError`` for an unknown ``kind``.
    """
    _check_kind(kind)
    if not isinstance(text, str):
        raise WireError(kind, "$", f"payload must be a str, got {type(text).__name__}")
    _check_size(kind, text)
    obj = _parse(kind, text)
    if "\\u" in text and _SURROGATE_ESCAPE.search(text):  # no escape at all: no regex over the text
        _check_utf8(kind, obj)
    _validate_parsed(kind, obj)
    return obj


def _plain(kind: str, value: Any, path: str) -> Any:
    """Copy ``value`` into plain JSON types (numpy scalars/arrays, tuples allowed)."""
    if value is None or isinstance(value, (str, bool, int)):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise WireError(kind, path, f"non-finite number {value!r} is not allowed")
        return float(value)  # also turns numpy.float64 (a float subclass) into float
    if isinstance(value, dict):
        out = {}
        for key, item in value.items():
            if not isinstance(key, str):
                raise WireError(kind, path, f"object key {key!r} is not a str")
            out[key] = _plain(kind, item, f"{path}.{key}")
        return out
    if isinstance(value, (list, tuple)):
        return [_plain(kind, item, f"{path}[{i}]") for i, item in enumerate(value)]
    tolist = getattr(value, "tolist", None)  # numpy arrays and scalars, without importing numpy
    if callable(tolist) and type(value).__module__ == "numpy":
        return _plain(kind, tolist(), path)
    raise WireError(kind, path, f"{type(value).__name__} is not a JSON type")


def _is_plain(value: Any) -> bool:
    """True if ``value`` is already plain JSON types (exact ``dict``/``list``/``str``/``int``/
    ``bool``/``float``, finite, str keys): then ``_plain`` would return an equal copy, so
    ``encode`` uses it as it is. Anything else (numpy, tuples, subclasses, NaN) is False and
    goes through ``_plain``, which converts it or names the offending path."""
    t = type(value)
    if t is float:
        return value - value == 0.0  # False for inf and nan
    if t is str or t is int or t is bool or value is None:
        return True
    if t is dict:
        for key, item in value.items():
            if type(key) is not str or not _is_plain(item):
                return False
        return True
    if t is list:
        types = set(map(type, value))
        if types <= _SCALARS:  # a flat list (a column): one C-level pass, finiteness by its sum
            return float not in types or _finite_sum(value, types)
        for item in value:
            if not _is_plain(item):
                return False
        return True
    return False


_SCALARS = {float, int, str, bool, type(None)}
_NUMBERS = {float, int, bool}
_NUMBERS_OR_NULL = {float, int, bool, type(None)}


def _finite_sum(value: list, types: set) -> bool:
    """True if the sum of the floats of the flat list ``value`` (its element ``types``) is
    finite, i.e. (barring an overflow of the sum, which only sends the list through the exact
    ``_plain``) no float is inf or nan. Summed in C where the other elements allow it: numbers
    as they are, nulls dropped by ``filter`` (which drops zeros too, which add nothing); a
    generator over the floats only with strings in the list, or an int too large for a float."""
    try:
        if types <= _NUMBERS:
            return math.isfinite(sum(value))
        if types <= _NUMBERS_OR_NULL:
            return math.isfinite(sum(filter(None, value)))
    except OverflowError:
        pass
    return math.isfinite(sum(v for v in value if type(v) is float))


def _fast_dump(plain: Any):
    """orjson's compact sorted-keys UTF-8 dump of the plain record, or None where orjson
    refuses (an integer beyond 64 bits, a lone surrogate, nesting past its limit): then the
    stdlib dumps it or names the problem. ``plain`` holds only finite floats (``_is_plain`` /
    ``_plain``), so orjson's NaN-as-null never applies."""
    try:
        return _orjson.dumps(plain, option=_orjson.OPT_SORT_KEYS)
    except Exception:  # noqa: BLE001 - orjson.JSONEncodeError (a TypeError)
        return None


def same_bits(a: Any, b: Any) -> bool:
    """Equal as decoded JSON to the bit: exact types, floats by their 64-bit pattern (-0.0 is not
    0.0, NaN equals a NaN of the same pattern), object keys in the same order. What the orjson
    path of :func:`decode` / :func:`encode` is held to against the stdlib's (test_msgs,
    bench/bench_codec.py)."""
    import struct

    if type(a) is not type(b):
        return False
    if type(a) is float:
        return struct.pack("<d", a) == struct.pack("<d", b)
    if type(a) is dict:
        return list(a) == list(b) and all(same_bits(a[k], b[k]) for k in a)
    if type(a) is list:
        return len(a) == len(b) and all(map(same_bits, a, b))
    return a == b


def dumps_plain(value: Any) -> str:
    """``value`` as compact JSON with sorted keys, for a reader that uses ``json.loads`` (the
    task store's meta values): orjson where ``value`` is plain finite JSON types
    (``_is_plain``) and orjson takes it, else the stdlib ``json.dumps(..., sort_keys=True,
    allow_nan=False)``, which raises ``ValueError`` for NaN / inf and ``TypeError`` for a
    non-JSON type. The text reads back to the same value either way, floats to the bit."""
    if _orjson is not None and _is_plain(value):
        data = _fast_dump(value)
        if data is not None:
            return data.decode("utf-8")
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


def encode(kind: str, obj: dict) -> str:
    """Validate ``obj`` as a ``kind`` record and dump it as compact JSON, sorted keys.

    Raises ``WireError`` if ``obj`` is not a valid record (including
    non-finite numbers, or a result over ``MAX_PAYLOAD_BYTES``).
    """
    _check_kind(kind)
    plain = obj if _is_plain(obj) else _plain(kind, obj, "$")
    _validate_parsed(kind, plain)
    return _dump_record(kind, plain)


def encode_built(kind: str, obj: dict) -> str:
    """:func:`encode` without the schema and semantic checks: the same text to the byte, for
    a sender whose records are all made by one builder that tests hold to :func:`validate`.

    Only fleet_sim uses it, for its /mrta/fleet_state (``sim_node.node``): every state there is
    ``protocol.codec.fleet_state_record`` of the simulator's own arrays, through
    ``protocol.delta.FleetStateEncoder``; ``test_remote_fleet.py`` (``fleet_sim_sends``)
    validates every record that pair makes over whole lockstep runs and a session driven
    through every order (keyframes, deltas, per-field deltas, charging, faults, an added and a
    removed robot, restore, resync, finish), and the receiver (the task_buffer, the markers node) decodes and validates
    every record as before, refusing a bad one with the reason. What is still checked here:
    plain JSON types (anything else is converted or refused, with the path), every number
    finite, the payload size. The sender-side schema check of its own state was ~0.4 ms of
    fleet_sim's CPU per state at 1000 robots (docs/scale.md, Session 11, s11-scale)."""
    _check_kind(kind)
    plain = obj if _is_plain(obj) else _plain(kind, obj, "$")
    return _dump_record(kind, plain)


def _dump_record(kind: str, plain: Any) -> str:
    """The wire text of a plain record: compact, sorted keys (:func:`encode`)."""
    if _orjson is not None:
        data = _fast_dump(plain)
        if data is not None:
            if len(data) > MAX_PAYLOAD_BYTES:
                raise WireError(kind, "$", f"encoded record is {len(data)} bytes, larger than {MAX_PAYLOAD_BYTES}")
            return data.decode("utf-8")
    # ASCII first (the C encoder's fast path, ~1.5x faster at 30 kB); only a text with a
    # ``\u`` escape can differ from the canonical ensure_ascii=False form, so only then redo.
    text = json.dumps(plain, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)
    if "\\u" in text:
        text = json.dumps(plain, sort_keys=True, separators=(",", ":"), ensure_ascii=False,
                          allow_nan=False)
    try:
        n_bytes = len(text.encode("utf-8"))
    except UnicodeEncodeError:
        raise WireError(kind, "$", "string with a lone UTF-16 surrogate is not valid Unicode") from None
    if n_bytes > MAX_PAYLOAD_BYTES:
        raise WireError(kind, "$", f"encoded record is {n_bytes} bytes, larger than {MAX_PAYLOAD_BYTES}")
    return text


def to_string_msg(kind: str, obj: dict):
    """``encode`` into a ``std_msgs.msg.String``."""
    from std_msgs.msg import String

    return String(data=encode(kind, obj))


def from_string_msg(kind: str, msg) -> dict:
    """``decode`` the ``data`` of a ``std_msgs.msg.String`` (anything with ``.data``)."""
    data = getattr(msg, "data", None)
    if data is None:
        raise WireError(kind, "$", f"expected a std_msgs/String, got {type(msg).__name__}")
    return decode(kind, data)


# --------------------------------------------------------------------------
# small helpers for nodes
# --------------------------------------------------------------------------

def task_request_tasks(obj: dict, *, default_arrival_s: float) -> List[dict]:
    """The tasks of a decoded ``task_request`` (single or batch) as a list.

    Each is a new dict ``{"id", "origin", "destination", "arrival"}`` with
    ``arrival`` [s] filled in as ``default_arrival_s`` (the time the request
    was received) where the request left it out.
    """
    if not math.isfinite(default_arrival_s) or default_arrival_s < 0:
        raise ValueError(f"default_arrival_s must be finite and >= 0, got {default_arrival_s!r}")
    tasks = obj["tasks"] if "tasks" in obj else [obj]
    return [{"id": t["id"], "origin": list(t["origin"]), "destination": list(t["destination"]),
             "arrival": t.get("arrival", default_arrival_s)} for t in tasks]


def error_record(source: str, reason: str, input_text: Any, stamp_s: float) -> dict:
    """An ``error`` record: ``input_text`` (coerced with ``str``) truncated to
    ``MAX_ERROR_INPUT_CHARS``, ``reason`` to 4096 characters; ``stamp_s`` [s]."""
    text = input_text if isinstance(input_text, str) else repr(input_text)
    return {"source": source, "reason": _shorten(reason or "unknown", 4096),
            "input": _shorten(text, MAX_ERROR_INPUT_CHARS), "stamp": float(stamp_s)}
