"""Tests of the wire contract (mrta_msgs_py): no rclpy.init, no ROS graph.

Layers: exact unit tests (time, poses, odometry, battery, metrics, every
schema against a valid example and its breakages), then hypothesis
properties (valid records round-trip unchanged; junk is a record or a
WireError, never another exception), then the topic table and the docs.
"""
import contextlib
import copy
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from rclpy.qos import DurabilityPolicy, QoSCompatibility, QoSProfile, ReliabilityPolicy, qos_check_compatible
from sensor_msgs.msg import BatteryState
from std_msgs.msg import String

from mrta_msgs_py import convert, qos, records, topics
from mrta_msgs_py.records import KINDS, MAX_PAYLOAD_BYTES, WireError, decode, encode

DOCS = Path(__file__).resolve().parents[1] / "docs" / "topics.md"

# --------------------------------------------------------------------------
# one valid example per kind, with every optional field present
# --------------------------------------------------------------------------

EXAMPLES = {
    "task_request": {"id": "t17", "origin": [3.2, 60.0], "destination": [50.1, 7.7], "arrival": 512.31},
    "lookahead": {
        "epoch": 41, "stamp": 530.0, "padded_to": 5,
        "tasks": [
            {"id": "t17", "origin": [3.2, 60.0], "destination": [50.1, 7.7], "arrival": 512.31, "la_entry": 520.5},
            {"id": "t18", "origin": [10, 11], "destination": [12, 13], "arrival": 515.0, "la_entry": 530.0},
        ],
        "robots": [
            {"id": "r0", "free_x": 12.5, "free_y": 40.1, "free_time": 530.0, "soc": 0.8,
             "eligible": True, "idle": True, "failed": False},
            {"id": "r1", "free_x": 1.0, "free_y": 2.0, "free_time": 561.2, "soc": 0.31,
             "eligible": False, "idle": False, "failed": True},
        ],
        "elig": [[True, False], [False, False]],
    },
    "selection": {"epoch": 41, "task_id": "t17", "slot": 0, "policy": "mrtagent"},
    "assignment": {"epoch": 41, "task_id": "t17", "robot_id": "r0", "policy": "mrtagent", "stamp": 530.0},
    "task_event": {"task_id": "t17", "event": "delivered", "stamp": 601.25, "robot_id": "r0",
                   "detail": "ok", "trto": 23.4, "ttgt": 9.5, "exec_start": 530.0, "delivery": 601.25},
    "fleet_state": {"stamp": 530.0, "robots": [
        {"id": "r0", "x": 12.5, "y": 40.1, "vx": 0.0, "vy": -1.5, "soc": 0.8, "state": "to_origin",
         "task_id": "t17", "queued": ["t20"], "free_time": 640.0, "free_x": 50.1, "free_y": 7.7,
         "free_soc": 0.75}]},
    "fleet_command": {"command": "add", "robot_id": "r10", "x": 5.0, "y": 6.0, "soc": 0.9, "stamp": 100.0},
    "cancel": {"task_id": "t17"},
    "error": {"source": "task_buffer", "reason": "task_request: at $.id: '' should be non-empty",
              "input": "{\"id\": \"\"}", "stamp": 12.0},
    "step_done": {"stamp": 530.0, "node": "planner", "epoch": 41},
    "summary": {"cost_x1e3": 12.3, "sum_trto_m": 8000.5, "delivered": 505, "policy": "fifo",
                "per_robot": {"r0": {"tasks": 50}}, "ok": True},
}

#: optional top-level keys (everything else in the example is required)
OPTIONAL = {
    "task_request": {"arrival"},
    "task_event": {"robot_id", "detail", "trto", "ttgt", "exec_start", "delivery"},
    "fleet_command": {"soc", "stamp"},
}

#: where each example holds an id-like string (path of keys / indices)
ID_PATHS = {
    "task_request": [("id",)],
    "lookahead": [("tasks", 0, "id"), ("robots", 0, "id")],
    "selection": [("task_id",), ("policy",)],
    "assignment": [("task_id",), ("robot_id",), ("policy",)],
    "task_event": [("task_id",), ("robot_id",)],
    "fleet_state": [("robots", 0, "id"), ("robots", 0, "task_id"), ("robots", 0, "queued", 0)],
    "fleet_command": [("robot_id",)],
    "cancel": [("task_id",)],
    "error": [("source",)],
    "step_done": [("node",)],
}

#: where each example holds a number (for NaN / Infinity injection)
NUMBER_PATH = {
    "task_request": ("origin", 0), "lookahead": ("robots", 0, "free_x"), "selection": ("slot",),
    "assignment": ("stamp",), "task_event": ("trto",), "fleet_state": ("robots", 0, "vx"),
    "fleet_command": ("x",), "cancel": None, "error": ("stamp",), "step_done": ("stamp",),
    "summary": ("cost_x1e3",),
}


def _set(obj, path, value):
    obj = copy.deepcopy(obj)
    target = obj
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    return obj


def _get(obj, path):
    for key in path:
        obj = obj[key]
    return obj


def _reject(kind, text, *, path=None, match=None):
    with pytest.raises(WireError) as info:
        decode(kind, text)
    err = info.value
    assert err.kind == kind and str(err).startswith(f"{kind}: at ")
    if path is not None:
        assert err.path == path, str(err)
    if match is not None:
        assert re.search(match, err.reason), str(err)
    return err


# --------------------------------------------------------------------------
# records: each schema accepts its example and rejects breakages
# --------------------------------------------------------------------------

def test_every_kind_has_an_example_and_a_schema():
    assert set(EXAMPLES) == set(KINDS)
    for kind in KINDS:
        assert records.schema(kind)["$id"].endswith(f"/{kind}.json")


@pytest.mark.parametrize("kind", KINDS)
def test_valid_example_round_trips_exactly(kind):
    text = encode(kind, EXAMPLES[kind])
    assert decode(kind, text) == EXAMPLES[kind]
    # compact and sorted: the dump is canonical
    assert text == json.dumps(EXAMPLES[kind], sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    # the same through std_msgs/String
    msg = records.to_string_msg(kind, EXAMPLES[kind])
    assert isinstance(msg, String) and msg.data == text
    assert records.from_string_msg(kind, msg) == EXAMPLES[kind]


@pytest.mark.parametrize("kind", KINDS)
def test_pretty_printed_input_is_accepted(kind):
    assert decode(kind, json.dumps(EXAMPLES[kind], indent=2)) == EXAMPLES[kind]


@pytest.mark.parametrize("kind", KINDS)
def test_broken_json_is_rejected(kind):
    text = encode(kind, EXAMPLES[kind])
    _reject(kind, text[:-1], path="$", match="invalid JSON")
    _reject(kind, "", path="$", match="invalid JSON")
    _reject(kind, text + "x", path="$", match="invalid JSON")


@pytest.mark.parametrize("kind", [k for k in KINDS if NUMBER_PATH[k] is not None])
@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity", "1e400", "-1e999"])
def test_non_finite_numbers_are_rejected(kind, literal):
    sentinel = 98765.4321
    text = json.dumps(_set(EXAMPLES[kind], NUMBER_PATH[kind], sentinel))
    assert text.count("98765.4321") == 1
    _reject(kind, text.replace("98765.4321", literal), path="$", match="non-finite|overflows")


@pytest.mark.parametrize("kind", [k for k in KINDS if NUMBER_PATH[k] is not None])
def test_encode_rejects_non_finite_numbers(kind):
    for bad in (math.nan, math.inf, np.float64("nan")):
        with pytest.raises(WireError, match="non-finite"):
            encode(kind, _set(EXAMPLES[kind], NUMBER_PATH[kind], bad))


def _wrong_type(value):
    if isinstance(value, bool):
        return "true"
    if isinstance(value, (int, float)):
        return str(value)
    if isinstance(value, str):
        return 5
    if isinstance(value, list):
        return {"0": value}
    return [value]


@pytest.mark.parametrize("kind", [k for k in KINDS if k != "summary"])
def test_wrong_type_of_each_top_level_field_is_rejected(kind):
    for key, value in EXAMPLES[kind].items():
        bad = _set(EXAMPLES[kind], (key,), _wrong_type(value))
        _reject(kind, json.dumps(bad), path=f"$.{key}")


@pytest.mark.parametrize("kind", [k for k in KINDS if k != "summary"])
def test_missing_required_keys_are_rejected_optional_ones_are_not(kind):
    for key in EXAMPLES[kind]:
        smaller = {k: v for k, v in EXAMPLES[kind].items() if k != key}
        if key in OPTIONAL.get(kind, set()):
            assert decode(kind, json.dumps(smaller)) == smaller
        else:
            _reject(kind, json.dumps(smaller), path="$", match=f"'{key}' is a required property")


@pytest.mark.parametrize("kind", [k for k in KINDS if k != "summary"])
def test_unknown_keys_are_rejected(kind):
    bad = dict(EXAMPLES[kind], surprise=1)
    _reject(kind, json.dumps(bad), match="Additional properties")


@pytest.mark.parametrize("kind", sorted(ID_PATHS))
def test_empty_overlong_and_control_char_ids_are_rejected(kind):
    for path in ID_PATHS[kind]:
        json_path = "$" + "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in path)
        _reject(kind, json.dumps(_set(EXAMPLES[kind], path, "")), path=json_path)
        _reject(kind, json.dumps(_set(EXAMPLES[kind], path, "a\n")), path=json_path)
        long_ok = "r" * (256 if path[-1] in ("policy", "source", "node") else 64)
        assert _get(decode(kind, json.dumps(_set(EXAMPLES[kind], path, long_ok))), path) == long_ok
        _reject(kind, json.dumps(_set(EXAMPLES[kind], path, long_ok + "r")), path=json_path)


def test_robot_ids_must_be_ros_name_tokens():
    for bad in ("3r", "r-1", "r 1", "r/1", "r0\n", "é"):
        _reject("assignment", json.dumps(_set(EXAMPLES["assignment"], ("robot_id",), bad)),
                path="$.robot_id", match="does not match")
    for good in ("r0", "R", "robot_12", "a" * 64):
        decode("assignment", json.dumps(_set(EXAMPLES["assignment"], ("robot_id",), good)))


def test_task_ids_may_be_any_printable_text():
    for good in ("t0", "order 17/b", "ä-😀", "x" * 64):
        assert decode("cancel", json.dumps({"task_id": good}))["task_id"] == good


@pytest.mark.parametrize("kind", KINDS)
def test_huge_payloads_are_rejected_before_parsing(kind):
    text = encode(kind, EXAMPLES[kind])
    padded = text[:-1] + " " * (MAX_PAYLOAD_BYTES - len(text) + 1) + text[-1]
    assert len(padded.encode()) == MAX_PAYLOAD_BYTES + 1
    _reject(kind, padded, path="$", match="larger than")
    # exactly at the limit is still fine
    assert decode(kind, padded[:-2] + padded[-1]) == EXAMPLES[kind]


def test_payload_limit_counts_utf8_bytes_not_characters():
    chars = (MAX_PAYLOAD_BYTES // 2) + 10  # 2 bytes each in UTF-8 -> over the limit
    text = json.dumps({"task_id": "t", "event": "failed", "stamp": 0, "detail": "é" * chars},
                      ensure_ascii=False)
    assert len(text) < MAX_PAYLOAD_BYTES < len(text.encode())
    _reject("task_event", text, path="$", match="larger than")


def test_decode_rejects_non_str_and_names_unknown_kinds():
    _reject("cancel", b'{"task_id":"t"}', path="$", match="must be a str, got bytes")
    with pytest.raises(ValueError, match="unknown record kind 'bogus'"):
        decode("bogus", "{}")
    with pytest.raises(ValueError, match="unknown record kind"):
        encode("bogus", {})


def test_error_messages_name_kind_path_and_problem():
    err = _reject("task_request", '{"tasks":[{"id":"a","origin":[1],"destination":[3,4]}]}')
    assert str(err) == "task_request: at $.tasks[0].origin: [1] is too short"
    err = _reject("selection", '{"epoch":1.0,"task_id":"t","slot":0,"policy":"fifo"}')
    assert str(err) == "selection: at $.epoch: 1.0 is not of type 'integer'"
    err = _reject("task_request", '{"id":"t","origin":[1,2],"destination":[3,4],"arival":5}')
    assert str(err) == ("task_request: at $: Additional properties are not allowed "
                        "('arival' was unexpected)")


def test_duplicate_keys_and_deep_nesting_are_rejected():
    _reject("cancel", '{"task_id":"a","task_id":"b"}', path="$", match="duplicate key 'task_id'")
    _reject("summary", "[" * 100_000 + "]" * 100_000, path="$", match="nested too deeply")
    _reject("summary", '{"n": ' + "9" * 5000 + "}", path="$", match="invalid JSON")


def test_lone_surrogates_are_rejected_pairs_are_fine():
    _reject("cancel", '{"task_id":"\\ud800"}', path="$", match="surrogate")
    assert decode("cancel", '{"task_id":"\\ud83d\\ude00"}') == {"task_id": "😀"}
    with pytest.raises(WireError, match="surrogate"):
        encode("cancel", {"task_id": "\ud800"})


def test_integers_are_strict_and_bools_are_not_numbers():
    _reject("selection", json.dumps(_set(EXAMPLES["selection"], ("slot",), True)), path="$.slot")
    _reject("assignment", json.dumps(_set(EXAMPLES["assignment"], ("stamp",), False)), path="$.stamp")
    _reject("assignment", json.dumps(_set(EXAMPLES["assignment"], ("stamp",), -0.5)), path="$.stamp")
    _reject("step_done", json.dumps(_set(EXAMPLES["step_done"], ("epoch",), 2**63)), path="$.epoch")
    assert decode("step_done", json.dumps(_set(EXAMPLES["step_done"], ("epoch",), 2**63 - 1)))


def test_encode_accepts_numpy_and_tuples():
    obj = {"id": "t1", "origin": np.array([1.5, 2.0]), "destination": (np.float32(3.25), np.int64(4)),
           "arrival": np.float64(7.0)}
    text = encode("task_request", obj)
    assert decode("task_request", text) == {"id": "t1", "origin": [1.5, 2.0], "destination": [3.25, 4],
                                            "arrival": 7.0}
    with pytest.raises(WireError, match=r"at \$\.origin: object is not a JSON type"):
        encode("task_request", dict(obj, origin=object()))


# --------------------------------------------------------------------------
# records: kind-specific rules
# --------------------------------------------------------------------------

def _task(i, **extra):
    return dict({"id": f"t{i}", "origin": [1.0, 2.0], "destination": [3.0, 4.0]}, **extra)


def test_task_request_batch_rules():
    batch = {"tasks": [_task(0), _task(1, arrival=5)]}
    assert decode("task_request", encode("task_request", batch)) == batch
    _reject("task_request", json.dumps({"tasks": []}), path="$.tasks", match="should be non-empty")
    _reject("task_request", json.dumps({"tasks": [_task(0), _task(0)]}), path="$.tasks[1].id",
            match="duplicate id 't0'")
    _reject("task_request", json.dumps({"tasks": [_task(0)], "x": 1}), match="Additional")
    _reject("task_request", json.dumps({"tasks": [_task(0, arival=1)]}), path="$.tasks[0]")
    _reject("task_request", json.dumps([_task(0)]), path="$", match="not of type 'object'")


def test_largest_batch_fits_the_payload_limit_and_one_more_is_rejected():
    long_id = "x" * 58
    big = {"tasks": [{"id": f"{long_id}{i:06d}", "origin": [-1.2345678901234567e+300, 1 / 3],
                      "destination": [2 / 3, -1.2345678901234567e-300], "arrival": 1e9 + 1 / 7}
                     for i in range(10000)]}
    text = encode("task_request", big)
    assert len(text.encode()) <= MAX_PAYLOAD_BYTES
    assert len(decode("task_request", text)["tasks"]) == 10000
    big["tasks"].append(_task(10001))
    _reject("task_request", json.dumps(big), path="$.tasks", match="too long")


def test_task_request_tasks_fills_arrival():
    single = decode("task_request", json.dumps(_task(0)))
    assert records.task_request_tasks(single, default_arrival_s=12.5) == [
        {"id": "t0", "origin": [1.0, 2.0], "destination": [3.0, 4.0], "arrival": 12.5}]
    batch = {"tasks": [_task(0, arrival=3.0), _task(1)]}
    assert [t["arrival"] for t in records.task_request_tasks(batch, default_arrival_s=9.0)] == [3.0, 9.0]
    with pytest.raises(ValueError, match="default_arrival_s"):
        records.task_request_tasks(single, default_arrival_s=math.nan)


def test_lookahead_consistency_checks():
    la = EXAMPLES["lookahead"]
    _reject("lookahead", json.dumps(_set(la, ("elig",), [[True, False]])), path="$.elig",
            match=r"1 rows, expected one per LA task \(2\)")
    _reject("lookahead", json.dumps(_set(la, ("elig", 1), [False])), path="$.elig[1]",
            match="1 entries, expected one per robot")
    _reject("lookahead", json.dumps(_set(la, ("elig", 0, 1), True)), path="$.elig[0][1]",
            match="'r1' is failed")
    not_eligible = _set(_set(la, ("robots", 1, "failed"), False), ("elig", 0, 1), True)
    _reject("lookahead", json.dumps(not_eligible), path="$.elig[0][1]", match="not eligible")
    _reject("lookahead", json.dumps(_set(la, ("tasks", 1, "id"), "t17")), path="$.tasks[1].id",
            match="duplicate")
    _reject("lookahead", json.dumps(_set(la, ("robots", 1, "id"), "r0")), path="$.robots[1].id")
    _reject("lookahead", json.dumps(_set(la, ("tasks", 0, "la_entry"), 500.0)),
            path="$.tasks[0].la_entry", match="before arrival")
    _reject("lookahead", json.dumps(_set(la, ("padded_to",), 1)), path="$.tasks", match="exceed padded_to")
    _reject("lookahead", json.dumps(_set(la, ("robots", 0, "soc"), 1.5)), path="$.robots[0].soc")
    empty = dict(la, tasks=[], elig=[])
    assert decode("lookahead", json.dumps(empty)) == empty


def test_fleet_state_and_command_rules():
    fs = EXAMPLES["fleet_state"]
    _reject("fleet_state", json.dumps(_set(fs, ("robots", 0, "state"), "dancing")),
            path="$.robots[0].state")
    _reject("fleet_state", json.dumps({"stamp": 1, "robots": fs["robots"] * 2}), path="$.robots[1].id",
            match="duplicate id 'r0'")
    _reject("fleet_state", json.dumps(_set(fs, ("robots", 0, "task_id"), None)), path="$.robots[0].task_id")
    add = {"command": "add", "robot_id": "r9"}
    _reject("fleet_command", json.dumps(add), path="$", match="'x' is a required property")
    for command in ("fail", "recover", "remove"):
        assert decode("fleet_command", json.dumps({"command": command, "robot_id": "r9"}))
    _reject("fleet_command", json.dumps({"command": "explode", "robot_id": "r9"}), path="$.command")


def test_task_event_enum():
    for event in ("requested", "accepted", "rejected", "queued", "lookahead", "assigned", "started",
                  "picked_up", "delivered", "cancelled", "withdrawn", "reassigned", "failed"):
        decode("task_event", json.dumps({"task_id": "t", "event": event, "stamp": 0}))
    _reject("task_event", json.dumps({"task_id": "t", "event": "lost", "stamp": 0}), path="$.event")
    _reject("task_event", json.dumps(_set(EXAMPLES["task_event"], ("ttgt",), -1.0)), path="$.ttgt")


def test_error_record_helper_truncates_and_validates():
    rec = records.error_record("task_buffer", "bad", "x" * 5000, 3)
    assert len(rec["input"]) == records.MAX_ERROR_INPUT_CHARS and rec["input"].endswith("...")
    assert decode("error", encode("error", rec)) == rec
    assert records.error_record("n", "", b"\x00", 0.0)["reason"] == "unknown"
    assert decode("error", encode("error", records.error_record("n", "r", b"\x00", 0.0)))["input"] == "b'\\x00'"


def test_summary_is_free_form_but_finite():
    assert decode("summary", '{"a": [1, {"b": null}], "c": "x"}') == {"a": [1, {"b": None}], "c": "x"}
    _reject("summary", '{"a": [NaN]}', match="non-finite")
    _reject("summary", "[1]", path="$", match="not of type 'object'")
    _reject("summary", json.dumps({"": 1}), path="$")


def test_records_module_needs_no_ros():
    import subprocess
    import sys

    code = ("import sys; from mrta_msgs_py import decode, encode; "
            "decode('cancel', encode('cancel', {'task_id': 't'})); "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('rclpy', 'std_msgs')]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).resolve().parents[1])


# --------------------------------------------------------------------------
# records: hypothesis properties
# --------------------------------------------------------------------------

_finite = st.floats(allow_nan=False, allow_infinity=False)
_number = st.one_of(_finite, st.integers(-(2**53), 2**53))
_nonneg = st.one_of(st.floats(min_value=0, allow_nan=False, allow_infinity=False),
                    st.integers(0, 2**53))
_soc = st.one_of(st.floats(min_value=0, max_value=1), st.sampled_from([0, 1]))
_seq = st.integers(0, 2**63 - 1)
_text_char = st.characters(blacklist_categories=("Cc", "Cs"))
_task_id = st.text(_text_char, min_size=1, max_size=64)
_name = st.text(_text_char, min_size=1, max_size=256)
_robot_id = st.from_regex(r"[A-Za-z][A-Za-z0-9_]{0,63}", fullmatch=True)
_point = st.lists(_number, min_size=2, max_size=2)


def _optional(required: dict, optional: dict):
    """Fixed dict of ``required`` strategies plus any subset of ``optional`` ones."""
    return st.fixed_dictionaries(required, optional=optional)


_task_st = _optional({"id": _task_id, "origin": _point, "destination": _point}, {"arrival": _nonneg})


@st.composite
def _lookahead(draw):
    n_tasks = draw(st.integers(0, 6))
    n_robots = draw(st.integers(0, 6))
    task_ids = draw(st.lists(_task_id, min_size=n_tasks, max_size=n_tasks, unique=True))
    robot_ids = draw(st.lists(_robot_id, min_size=n_robots, max_size=n_robots, unique=True))
    tasks = []
    for tid in task_ids:
        arrival = draw(_nonneg)
        tasks.append({"id": tid, "origin": draw(_point), "destination": draw(_point), "arrival": arrival,
                      "la_entry": arrival + draw(st.floats(0, 1e6))})
    robots = [{"id": rid, "free_x": draw(_number), "free_y": draw(_number), "free_time": draw(_nonneg),
               "soc": draw(_soc), "eligible": draw(st.booleans()), "idle": draw(st.booleans()),
               "failed": draw(st.booleans())} for rid in robot_ids]
    elig = [[draw(st.booleans()) and r["eligible"] and not r["failed"] for r in robots] for _ in tasks]
    padded_to = draw(st.integers(max(n_tasks, 1), 256))
    return {"epoch": draw(_seq), "stamp": draw(_nonneg), "tasks": tasks, "robots": robots,
            "elig": elig, "padded_to": padded_to}


@st.composite
def _fleet_state(draw):
    robot_ids = draw(st.lists(_robot_id, max_size=5, unique=True))
    states = ["idle", "to_origin", "to_destination", "to_dock", "charging", "waiting_dock", "failed", "removed"]
    robots = [draw(_optional(
        {"id": st.just(rid), "x": _number, "y": _number, "vx": _number, "vy": _number, "soc": _soc,
         "state": st.sampled_from(states), "queued": st.lists(_task_id, max_size=3),
         "free_time": _nonneg, "free_x": _number, "free_y": _number, "free_soc": _soc},
        {"task_id": _task_id})) for rid in robot_ids]
    return {"stamp": draw(_nonneg), "robots": robots}


_json_leaf = st.one_of(st.none(), st.booleans(), _finite, st.integers(-(2**63), 2**63), st.text(max_size=20))
_json_value = st.recursive(_json_leaf, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner, max_size=4)), max_leaves=20)

VALID = {
    "task_request": st.one_of(_task_st, st.lists(_task_st, min_size=1, max_size=5,
                                              unique_by=lambda t: t["id"]).map(lambda ts: {"tasks": ts})),
    "lookahead": _lookahead(),
    "selection": _optional({"epoch": _seq, "task_id": _task_id, "slot": st.integers(0, 255),
                            "policy": _name}, {}),
    "assignment": _optional({"epoch": _seq, "task_id": _task_id, "robot_id": _robot_id, "policy": _name,
                             "stamp": _nonneg}, {}),
    "task_event": _optional(
        {"task_id": _task_id, "event": st.sampled_from(["requested", "assigned", "delivered", "failed"]),
         "stamp": _nonneg},
        {"robot_id": _robot_id, "detail": st.text(max_size=50), "trto": _nonneg, "ttgt": _nonneg,
         "exec_start": _nonneg, "delivery": _nonneg}),
    "fleet_state": _fleet_state(),
    "fleet_command": st.one_of(
        _optional({"command": st.sampled_from(["fail", "recover", "remove"]), "robot_id": _robot_id},
                  {"x": _number, "y": _number, "soc": _soc, "stamp": _nonneg}),
        _optional({"command": st.just("add"), "robot_id": _robot_id, "x": _number, "y": _number},
                  {"soc": _soc, "stamp": _nonneg})),
    "cancel": _optional({"task_id": _task_id}, {}),
    "error": _optional({"source": _name, "reason": st.text(min_size=1, max_size=100),
                        "input": st.text(max_size=100), "stamp": _nonneg}, {}),
    "step_done": _optional({"stamp": _nonneg, "node": _name, "epoch": _seq}, {}),
    "summary": st.dictionaries(st.text(min_size=1, max_size=20), _json_value, max_size=6),
}


@pytest.mark.parametrize("kind", KINDS)
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_property_valid_records_round_trip_unchanged(kind, data):
    obj = data.draw(VALID[kind])
    text = encode(kind, obj)
    back = decode(kind, text)
    assert back == obj
    assert encode(kind, back) == text  # canonical: a second round trip is the identity on text


def _record_or_wire_error(kind, text):
    try:
        out = decode(kind, text)
    except WireError as err:
        assert err.kind == kind and str(err).startswith(f"{kind}: at $")
        return None
    assert isinstance(out, dict)
    assert decode(kind, encode(kind, out)) == out
    return out


@pytest.mark.parametrize("kind", KINDS)
@settings(max_examples=80, deadline=None)
@given(text=st.one_of(st.text(max_size=200), _json_value.map(json.dumps)))
def test_property_junk_is_a_record_or_a_wire_error(kind, text):
    _record_or_wire_error(kind, text)


@pytest.mark.parametrize("kind", KINDS)
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_property_mutated_valid_records_are_a_record_or_a_wire_error(kind, data):
    text = encode(kind, data.draw(VALID[kind]))
    i = data.draw(st.integers(0, len(text)))
    j = data.draw(st.integers(i, min(len(text), i + 5)))
    insert = data.draw(st.sampled_from(["", "0", "-", "\"", "{", "]", ",", "NaN", "1e999", "null", "\\u"]))
    _record_or_wire_error(kind, text[:i] + insert + text[j:])


# --------------------------------------------------------------------------
# standard-type conversions
# --------------------------------------------------------------------------

def test_time_exact_values():
    assert convert.s_to_time(0.0) == Time(sec=0, nanosec=0)
    assert convert.s_to_time(1.5) == Time(sec=1, nanosec=500_000_000)
    assert convert.s_to_time(0.1) == Time(sec=0, nanosec=100_000_000)
    assert convert.s_to_time(512.31) == Time(sec=512, nanosec=310_000_000)
    assert convert.s_to_time(2.9999999999) == Time(sec=3, nanosec=0)  # rounds up, carries
    assert convert.s_to_time(4e-10) == Time(sec=0, nanosec=0)
    assert convert.s_to_time(6e-10) == Time(sec=0, nanosec=1)
    assert convert.s_to_time(np.float32(0.5)) == Time(sec=0, nanosec=500_000_000)
    assert convert.time_to_s(Time(sec=12, nanosec=250_000_000)) == 12.25
    assert convert.clock(12.5).clock == Time(sec=12, nanosec=500_000_000)
    for bad in (-1e-9, math.nan, math.inf, float(2**31)):
        with pytest.raises(ValueError, match="stamp_s"):
            convert.s_to_time(bad)


@given(ns=st.one_of(st.integers(0, 2**23 * 1_000_000_000 - 1),
                    st.integers(2**23 * 1_000_000_000 - 10**6, 2**23 * 1_000_000_000 - 1)))
# below 2^23 s the float spacing is < 1 ns; above it a float of seconds cannot hold every ns
def test_property_time_seconds_time_is_exact(ns):
    t = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
    assert convert.s_to_time(convert.time_to_s(t)) == t


@given(s=st.floats(min_value=0, max_value=2**31 - 1, allow_nan=False))
def test_property_seconds_time_seconds_within_half_a_nanosecond(s):
    t = convert.s_to_time(s)
    assert 0 <= t.nanosec < 1_000_000_000
    assert abs(convert.time_to_s(t) - s) <= 0.5e-9 + 4 * np.spacing(s)


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


_coords = hnp.arrays(np.float64, st.tuples(st.integers(0, 12), st.just(2)),
                     elements=st.floats(-1e6, 1e6, allow_nan=False))


@given(xy=_coords, data=st.data())
def test_property_pose_array_round_trip(xy, data):
    yaw = data.draw(hnp.arrays(np.float64, (xy.shape[0],), elements=st.floats(-10, 10)))
    stamp = data.draw(st.floats(0, 1e6))
    msg = convert.poses_to_pose_array(xy, yaw, stamp)
    assert msg.header.frame_id == "map" and msg.header.stamp == convert.s_to_time(stamp)
    assert len(msg.poses) == xy.shape[0]
    back = convert.pose_array_to_xy(msg)
    assert back.shape == (xy.shape[0], 2) and np.array_equal(back, xy)  # exact
    assert np.all(np.abs(_wrap(convert.pose_array_to_yaw(msg) - yaw)) < 1e-12)
    norms = [p.orientation.z ** 2 + p.orientation.w ** 2 for p in msg.poses]
    assert np.allclose(norms, 1.0, atol=1e-15)


def test_pose_array_identity_orientation_and_errors():
    msg = convert.poses_to_pose_array(np.array([[1.0, 2.0]]), None, 3.0, frame_id="odom")
    q = msg.poses[0].orientation
    assert (q.x, q.y, q.z, q.w) == (0.0, 0.0, 0.0, 1.0) and msg.header.frame_id == "odom"
    q = convert.poses_to_pose_array(np.zeros((1, 2)), np.array([np.pi / 2]), 0.0).poses[0].orientation
    assert q.z == pytest.approx(math.sqrt(0.5)) and q.w == pytest.approx(math.sqrt(0.5))
    assert convert.pose_array_to_xy(convert.poses_to_pose_array(np.zeros((0, 2)), None, 0.0)).shape == (0, 2)
    with pytest.raises(ValueError, match=r"xy must have shape \(N, 2\)"):
        convert.poses_to_pose_array(np.zeros((3,)), None, 0.0)
    with pytest.raises(ValueError, match=r"yaw must have shape \(2,\)"):
        convert.poses_to_pose_array(np.zeros((2, 2)), np.zeros(3), 0.0)
    with pytest.raises(ValueError, match="non-finite"):
        convert.poses_to_pose_array(np.array([[np.nan, 0.0]]), None, 0.0)


def test_odometry_frames_and_exact_values():
    msg = convert.odometry("r3", 1.5, -2.0, 0.25, -1.0, 12.5)
    # REP 105 (issue 14, point 9): pose in the robot's odom frame, twist in its base_link
    assert msg.header.frame_id == "r3/odom" and msg.child_frame_id == "r3/base_link"
    assert (topics.odom_frame("r3"), topics.base_frame("r3")) == ("r3/odom", "r3/base_link")
    assert msg.header.stamp == Time(sec=12, nanosec=500_000_000)
    assert (msg.pose.pose.position.x, msg.pose.pose.position.y) == (1.5, -2.0)
    assert (msg.twist.twist.linear.x, msg.twist.twist.linear.y) == (0.25, -1.0)  # yaw 0: exact
    assert convert.odometry_to_state(msg) == (1.5, -2.0, 0.25, -1.0)
    # heading +90 deg: moving +y in the world is moving +x in the body frame
    turned = convert.odometry("r3", 0, 0, 0.0, 1.0, 0, child_frame_id="r3/base", yaw=math.pi / 2)
    assert turned.child_frame_id == "r3/base"
    assert turned.twist.twist.linear.x == pytest.approx(1.0) and abs(turned.twist.twist.linear.y) < 1e-15
    with pytest.raises(ValueError, match=r"\[r3\]"):
        convert.odometry("r3", math.nan, 0, 0, 0, 0)


@given(st.tuples(*[st.floats(-1e4, 1e4)] * 4), st.floats(-math.pi, math.pi))
def test_property_odometry_round_trip(state, yaw):
    back = convert.odometry_to_state(convert.odometry("r0", *state, 1.0, yaw=yaw))
    assert back[:2] == state[:2]
    assert np.allclose(back[2:], state[2:], rtol=1e-12, atol=1e-9)


def test_battery_state():
    msg = convert.battery_state(0.5, True, 7.0, "r2")
    assert isinstance(msg, BatteryState)
    assert msg.percentage == 0.5 and msg.present is True and msg.location == "r2"
    assert msg.power_supply_status == BatteryState.POWER_SUPPLY_STATUS_CHARGING
    assert msg.header.frame_id == "r2/base_link" and msg.header.stamp == Time(sec=7, nanosec=0)
    assert math.isnan(msg.voltage) and math.isnan(msg.capacity)
    assert convert.battery_to_soc(msg) == (0.5, True)
    off = convert.battery_state(1.0, False, 7.0, "r2")
    assert off.power_supply_status == BatteryState.POWER_SUPPLY_STATUS_DISCHARGING
    assert convert.battery_to_soc(off) == (1.0, False)
    for bad in (-0.01, 1.01, math.nan):
        with pytest.raises(ValueError, match=r"\[r2\]: soc must be in \[0, 1\]"):
            convert.battery_state(bad, False, 0.0, "r2")


@given(soc=st.floats(0, 1), charging=st.booleans())
def test_property_battery_round_trip_within_float32(soc, charging):
    back_soc, back_charging = convert.battery_to_soc(convert.battery_state(soc, charging, 0.0, "r0"))
    assert back_charging == charging
    assert back_soc == pytest.approx(soc, rel=2**-23, abs=1e-45)


def test_metrics_array_exact():
    values = {"cost": 1.5, "delivered": 3, "policy": "fifo", "done": False, "ratio": 0.1}
    msg = convert.metrics_array(values, 5.0)
    (status,) = msg.status
    assert status.name == "mrta" and status.level == status.OK
    assert [(kv.key, kv.value) for kv in status.values] == [
        ("cost", "1.5"), ("delivered", "3"), ("done", "false"), ("policy", "fifo"), ("ratio", "0.1")]
    assert convert.metrics_values(msg) == values
    with pytest.raises(KeyError, match="no diagnostic status named 'other'"):
        convert.metrics_values(msg, name="other")
    with pytest.raises(ValueError, match="metric 'x'"):
        convert.metrics_array({"x": [1]}, 0.0)


@given(st.dictionaries(st.from_regex(r"[a-z_]{1,12}", fullmatch=True),
                       st.one_of(st.floats(allow_nan=False), st.integers(-(2**70), 2**70), st.booleans()),
                       max_size=8))
def test_property_metrics_round_trip(values):
    assert convert.metrics_values(convert.metrics_array(values, 1.0)) == values


# --------------------------------------------------------------------------
# topics and QoS
# --------------------------------------------------------------------------

_ROS_NAME = re.compile(r"(/[A-Za-z_][A-Za-z0-9_]*|/\{robot_id\})+\Z")


def test_topic_table_is_complete_and_consistent():
    kinds = [spec.kind for spec in topics.TOPICS.values() if spec.kind]
    # one topic per record kind, but the selection's two halves (planner, executor)
    assert sorted(kinds) == sorted(KINDS + ("selection",))
    assert topics.TOPICS[topics.PLANNER_SELECTION].subscribers == ("executor", "recorder")
    assert "task_buffer" in topics.TOPICS[topics.SELECTION].subscribers
    for name, spec in topics.TOPICS.items():
        assert spec.name == name and _ROS_NAME.match(name), name
        assert (spec.msg_type == "std_msgs/msg/String") == (spec.kind is not None)
        assert spec.msg_class.__name__ == spec.msg_type.split("/")[-1]
        assert spec.publishers and spec.subscribers and spec.description
        assert set(spec.publishers + spec.subscribers) <= set(topics.NODES) | {"external"}


def test_per_robot_topics():
    assert topics.odom_topic("r3") == "/fleet/r3/odom"
    assert topics.battery_topic("robot_7") == "/fleet/robot_7/battery"
    for bad in ("", "3r", "r-3", "r/3", "r3\n", "a" * 65, None):
        with pytest.raises(ValueError, match="not a ROS name token"):
            topics.odom_topic(bad)
    spec = topics.spec_for("/fleet/r3/odom")
    assert spec.name == "/fleet/r3/odom" and spec.msg_type == "nav_msgs/msg/Odometry"
    assert topics.spec_for(topics.LOOKAHEAD).kind == "lookahead"
    for bad in ("/fleet/3r/odom", "/fleet/{robot_id}/odom", "/nope"):
        with pytest.raises(KeyError):
            topics.spec_for(bad)
    full = topics.expand(["r0", "r1"])
    assert "/fleet/r1/battery" in full and topics.POSES in full
    assert not any("{" in name for name in full)
    assert len(full) == len(topics.TOPICS) - 2 + 4


def test_qos_profiles():
    for name in (topics.TASK_REQUESTS, topics.ASSIGNMENTS, topics.TASK_EVENTS, topics.LOOKAHEAD,
                 topics.SELECTION):
        profile = topics.TOPICS[name].qos
        assert profile.reliability == ReliabilityPolicy.RELIABLE and profile.depth == 1000
        assert profile.durability == DurabilityPolicy.VOLATILE
    summary = topics.TOPICS[topics.SUMMARY].qos
    assert (summary.reliability, summary.durability, summary.depth) == (
        ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL, 1)
    for name in (topics.CLOCK, topics.POSES, topics.ODOM_TEMPLATE, topics.BATTERY_TEMPLATE):
        profile = topics.TOPICS[name].qos
        assert profile.reliability == ReliabilityPolicy.RELIABLE and profile.depth == 10
    assert qos.describe(qos.LATCHED) == "reliable, transient_local, keep_last 1"


@pytest.mark.parametrize("name", list(topics.TOPICS))
def test_every_publisher_serves_best_effort_and_reliable_subscribers(name):
    offered = topics.TOPICS[name].qos
    for reliability in (ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT):
        for durability in (DurabilityPolicy.VOLATILE, offered.durability):
            requested = QoSProfile(depth=1, reliability=reliability, durability=durability)
            compat, reason = qos_check_compatible(offered, requested)
            assert compat != QoSCompatibility.ERROR, reason


def test_clock_serves_rclpy_time_source_subscription():
    # the profile rclpy's TimeSource uses for /clock with use_sim_time (Jazzy)
    time_source = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
    assert qos_check_compatible(qos.CLOCK, time_source)[0] != QoSCompatibility.ERROR


# --------------------------------------------------------------------------
# docs/topics.md stays true
# --------------------------------------------------------------------------

def test_docs_list_every_topic_and_kind():
    text = DOCS.read_text("utf-8")
    for name, spec in topics.TOPICS.items():
        assert f"`{name}`" in text, name
        assert spec.msg_type in text
    for kind in KINDS:
        assert f"`{kind}`" in text, kind


def _doc_names(cell: str) -> set:
    """Node names of a docs table cell: comma-separated, annotations in parentheses dropped."""
    cell = re.sub(r"\([^)]*\)", "", cell).strip()
    return {name.strip() for name in cell.split(",") if name.strip()}


def test_docs_topic_tables_equal_the_topic_table():
    """The two tables in docs/topics.md say exactly what topics.TOPICS / ROBOT_NS_TOPICS /
    NAV2_TOPICS say: type, QoS, record kind, publishers and subscribers (a row's
    parenthesised notes aside). What the table says is checked against the running graph by
    test_ros_graph.test_the_topic_table_is_the_running_graph."""
    table = {**topics.TOPICS, **topics.ROBOT_NS_TOPICS}
    nav2 = topics.NAV2_TOPICS  # its publisher cells name robots' programs, not nodes: type only
    seen, seen_nav2 = set(), set()
    for line in DOCS.read_text("utf-8").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        head = re.match(r"`([^`]+)`", cells[0]) if line.startswith("| `") else None
        if not head:
            continue
        name = head.group(1)
        if name in table and len(cells) == 6:
            spec = table[name]
            assert cells[1] == f"`{spec.msg_type}`", name
            assert cells[2] == qos.describe(spec.qos), name
            assert cells[5] == (f"`{spec.kind}`" if spec.kind else "-"), name
            assert _doc_names(cells[3]) == set(spec.publishers), (name, "published by")
            assert _doc_names(cells[4]) == set(spec.subscribers), (name, "subscribed by")
            seen.add(name)
        elif name in nav2 and len(cells) == 5:
            spec = nav2[name]
            assert cells[1] == f"`{spec.msg_type}`", name
            seen_nav2.add(name)
    assert seen == set(table) and seen_nav2 == set(nav2)


def test_docs_echo_examples_are_valid_records():
    """Each ``data: '...'`` line in docs/topics.md decodes as the kind of the
    section (``### `/mrta/...` ``) it is in."""
    text = DOCS.read_text("utf-8")
    seen = set()
    section = None
    for line in text.splitlines():
        heading = re.match(r"### `(/[^`]+)`", line)
        if heading:
            section = heading.group(1)
        data = re.match(r"data: '(.*)'$", line)
        if data and section in topics.TOPICS and topics.TOPICS[section].kind:
            kind = topics.TOPICS[section].kind
            decode(kind, data.group(1).replace("''", "'"))
            seen.add(kind)
    assert seen == set(KINDS)


# --------------------------------------------------------------------------
# the compiled fast check agrees with jsonschema (the reference)
# --------------------------------------------------------------------------

def _paths(obj, prefix=()):
    yield prefix
    if isinstance(obj, dict):
        for key, value in obj.items():
            yield from _paths(value, prefix + (key,))
    elif isinstance(obj, list):
        for i, value in enumerate(obj):
            yield from _paths(value, prefix + (i,))


_edge_values = st.sampled_from([None, True, False, 0, -1, 1.0, 1.5, -0.0, 2**63, "", "r0", "r0\n", "a" * 65,
                                "é", [], [1], [1, 2], [1, 2, 3], {}, {"id": "x"}, 256, 10001])


def _agree(kind, obj):
    fast = records._fast_check(kind)(obj)
    reference = records._validator(kind).is_valid(obj)
    assert fast == reference, (kind, obj)


@pytest.mark.parametrize("kind", KINDS)
@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_property_fast_check_agrees_with_jsonschema(kind, data):
    obj = data.draw(VALID[kind])
    _agree(kind, obj)
    paths = list(_paths(obj))
    path = data.draw(st.sampled_from(paths))
    if path and data.draw(st.booleans()) and isinstance(_get(obj, path[:-1]), dict):
        mutated = copy.deepcopy(obj)
        del _get(mutated, path[:-1])[path[-1]]  # drop a key
    else:
        value = data.draw(st.one_of(_edge_values, _json_value))
        mutated = _set(obj, path, value) if path else value
    _agree(kind, mutated)
    _agree(kind, data.draw(_json_value))


def test_fast_check_refuses_unknown_keywords():
    from mrta_msgs_py import _fastcheck

    with pytest.raises(ValueError, match=r"does not support keywords \['oneOf'\]"):
        _fastcheck.compile_schema({"oneOf": [{"type": "string"}]}, records._resolve, records._ecma_pattern)


_EDGE_LIST = [None, True, 0, -1, 1.5, 2**63, "", "r0\n", "a" * 65, [], [1, 2, 3], {}, 256, 10001]


@pytest.mark.parametrize("kind", KINDS)
def test_fast_check_agrees_on_every_single_edit_of_the_example(kind):
    """Exhaustive: each path of the example replaced by each edge value, or deleted."""
    example = EXAMPLES[kind]
    for path in _paths(example):
        if not path:
            continue
        parent = _get(example, path[:-1])
        if isinstance(parent, dict):
            smaller = copy.deepcopy(example)
            del _get(smaller, path[:-1])[path[-1]]
            _agree(kind, smaller)
        for value in _EDGE_LIST:
            _agree(kind, _set(example, path, value))
    # arrays one past their bounds
    if kind == "task_request":
        _agree(kind, {"tasks": [_task(i) for i in range(10001)]})
    if kind == "lookahead":
        _agree(kind, dict(example, robots=example["robots"] * 513))


# --------------------------------------------------------------------------
# exact refusals, boundaries and the fast path (mutation testing of records.py)
# --------------------------------------------------------------------------

def _wire_error(fn, *args):
    with pytest.raises(WireError) as err:
        fn(*args)
    return err.value


def test_unknown_kind_names_the_known_kinds():
    with pytest.raises(ValueError) as err:
        records.validate("nope", {})
    assert str(err.value) == "unknown record kind 'nope'; known kinds: " + ", ".join(KINDS)


def test_validate_checks_an_already_parsed_record():
    records.validate("cancel", {"task_id": "t1"})
    e = _wire_error(records.validate, "cancel", {"task_id": ""})
    assert (e.kind, e.path) == ("cancel", "$.task_id") and "non-empty" in e.reason
    e = _wire_error(records.validate, "lookahead", dict(EXAMPLES["lookahead"], padded_to=1))
    assert (e.kind, e.path) == ("lookahead", "$.tasks")


def test_semantic_refusals_exactly():
    dup = {"tasks": [{"id": "a", "origin": [0, 0], "destination": [1, 1]},
                     {"id": "b", "origin": [0, 0], "destination": [1, 1]},
                     {"id": "a", "origin": [0, 0], "destination": [1, 1]}]}
    e = _wire_error(encode, "task_request", dup)
    assert str(e) == "task_request: at $.tasks[2].id: duplicate id 'a' (first at $.tasks[0])"
    la = copy.deepcopy(EXAMPLES["lookahead"])
    la["padded_to"] = 2  # as many tasks as slots: valid
    assert decode("lookahead", encode("lookahead", la)) == la
    la["padded_to"] = 1
    assert str(_wire_error(encode, "lookahead", la)) == ("lookahead: at $.tasks: 2 tasks exceed padded_to = 1 "
                                                         "(the LA length)")
    la = copy.deepcopy(EXAMPLES["lookahead"])
    la["robots"][1]["failed"] = False  # r1: not eligible, not failed
    la["elig"][0][1] = True
    assert str(_wire_error(encode, "lookahead", la)) == ("lookahead: at $.elig[0][1]: pair marked feasible but "
                                                         "robot 'r1' is not eligible")
    la["robots"][1]["failed"] = True
    assert str(_wire_error(encode, "lookahead", la)).endswith("robot 'r1' is failed")


def test_shorten_boundaries_exactly():
    assert records._shorten("a" * 10, 10) == "a" * 10
    assert records._shorten("a" * 11, 10) == "a" * 7 + "..."
    assert records._shorten_middle("x" * 30, 30) == "x" * 30
    text = "".join(chr(ord("a") + k % 26) for k in range(31))
    # limit 30: tail = 10 characters, head = 30 - 10 - 5 = 15, joined by " ... "
    assert records._shorten_middle(text, 30) == text[:15] + " ... " + text[-10:]
    assert len(records._shorten_middle("y" * 1000)) == records._MAX_REASON_CHARS


def test_parse_refusals_exactly():
    big = "1" + "0" * 400
    e = _wire_error(decode, "summary", '{"x": ' + big + '.5}')
    assert e.reason == f"invalid JSON: number {big[:37]}... overflows a 64-bit float"
    key = "k" * 100
    e = _wire_error(decode, "summary", f'{{"{key}": 1, "{key}": 2}}')
    assert e.reason == f"invalid JSON: duplicate key {repr(key)[:77]}..."
    e = _wire_error(decode, "summary", "[" * 100_000 + "]" * 100_000)
    assert (e.kind, e.path, e.reason) == ("summary", "$", "invalid JSON: nested too deeply")
    e = _wire_error(decode, "summary", '{"x": ' + "7" * 5000 + "}")
    assert e.reason.startswith("invalid JSON: Exceeds the limit (4300 digits) for integer string conversion")
    assert len(e.reason) == len("invalid JSON: ") + 120 and e.reason.endswith("...")
    e = _wire_error(decode, "cancel", '{"task_id": "\\ud800"}')
    assert (e.kind, e.path, e.reason) == ("cancel", "$", "string with a lone UTF-16 surrogate escape is not "
                                                         "valid Unicode")


def test_encode_refusals_name_kind_and_path_exactly():
    e = _wire_error(encode, "summary", {"a": {"b": [1.0, float("nan")]}})
    assert (e.kind, e.path, e.reason) == ("summary", "$.a.b[1]", "non-finite number nan is not allowed")
    e = _wire_error(encode, "summary", {"a": np.array([1.0, np.inf])})
    assert (e.kind, e.path, e.reason) == ("summary", "$.a[1]", "non-finite number inf is not allowed")
    e = _wire_error(encode, "summary", {"a": {1: 2}})
    assert (e.kind, e.path, e.reason) == ("summary", "$.a", "object key 1 is not a str")
    e = _wire_error(encode, "summary", {"a": {3}})
    assert (e.kind, e.path, e.reason) == ("summary", "$.a", "set is not a JSON type")

    class NotNumpy:  # has tolist() but is not numpy: refused, not converted
        def tolist(self):
            return [1]

    e = _wire_error(encode, "summary", {"a": NotNumpy()})
    assert (e.kind, e.path, e.reason) == ("summary", "$.a", "NotNumpy is not a JSON type")
    e = _wire_error(encode, "cancel", {"task_id": "t\ud800"})
    assert (e.kind, e.path, e.reason) == ("cancel", "$", "string with a lone UTF-16 surrogate is not valid Unicode")


def test_encode_size_limit_exactly_at_the_boundary():
    """An encoded record of exactly MAX_PAYLOAD_BYTES is accepted, one byte more is refused
    with its size."""
    frame = len(encode("summary", {"x": ""}))
    fits = {"x": "a" * (MAX_PAYLOAD_BYTES - frame)}
    assert len(encode("summary", fits).encode("utf-8")) == MAX_PAYLOAD_BYTES
    e = _wire_error(encode, "summary", {"x": "a" * (MAX_PAYLOAD_BYTES - frame + 1)})
    assert (e.kind, e.path, e.reason) == ("summary", "$", f"encoded record is {MAX_PAYLOAD_BYTES + 1} bytes, "
                                                          f"larger than {MAX_PAYLOAD_BYTES}")


def test_from_string_msg_refuses_what_has_no_data():
    e = _wire_error(records.from_string_msg, "cancel", object())
    assert (e.kind, e.path, e.reason) == ("cancel", "$", "expected a std_msgs/String, got object")
    assert records.from_string_msg("cancel", String(data='{"task_id":"t1"}')) == {"task_id": "t1"}


def test_task_request_default_arrival_bounds():
    req = {"id": "t1", "origin": [0, 0], "destination": [1, 1]}
    assert records.task_request_tasks(req, default_arrival_s=0.0)[0]["arrival"] == 0.0
    assert records.task_request_tasks(req, default_arrival_s=0.5)[0]["arrival"] == 0.5
    for bad in (-1e-9, math.inf, math.nan):
        with pytest.raises(ValueError, match="default_arrival_s must be finite and >= 0"):
            records.task_request_tasks(req, default_arrival_s=bad)


def test_error_record_truncation_exactly():
    r = records.error_record("n", "x" * 4096, "raw text", 1.0)
    assert r["reason"] == "x" * 4096 and r["input"] == "raw text"  # a str stays as it is (no repr)
    assert records.error_record("n", "x" * 4097, b"\x00", 1.0)["reason"] == "x" * 4093 + "..."
    assert records.error_record("n", "", b"\x00", 1.0)["input"] == "b'\\x00'"
    assert records.error_record("n", "", "", 2)["reason"] == "unknown"


def test_valid_records_are_decided_by_the_compiled_check_alone(monkeypatch):
    """The fast path: a valid record never reaches jsonschema (the reference explains only a
    rejection), and encode takes an already plain object as it is."""
    monkeypatch.setattr(records, "_validator", lambda kind: pytest.fail(f"jsonschema asked about a valid {kind}"))
    for kind, obj in EXAMPLES.items():
        assert decode(kind, encode(kind, obj)) == obj
    plain = copy.deepcopy(EXAMPLES["summary"])
    assert records._is_plain(plain) and records._is_plain([1, "a", None, True, 2.5, {"k": []}])
    for not_plain in ({"a": (1, 2)}, {"a": np.float64(1.0)}, {1: 2}, {"a": float("nan")}, [math.inf], (1,),
                      np.int64(3)):
        assert not records._is_plain(not_plain), not_plain


_flat_scalar = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**400, 10**400),
                         st.booleans(), st.none(), st.text(max_size=3))


@settings(max_examples=400, deadline=None)
@given(value=st.lists(_flat_scalar, max_size=12))
def test_is_plain_of_a_flat_list_is_finiteness_of_its_floats(value):
    """A flat list (a column) is plain exactly when none of its floats is inf or nan (or when
    the floats' sum overflows, which only sends it through ``_plain``), whatever else it holds:
    the C-level sums give the answer of a sum over its floats alone."""
    floats = [v for v in value if type(v) is float]
    assert records._is_plain(value) == math.isfinite(sum(floats)), value
    if all(math.isfinite(v) for v in floats):
        assert records._plain("k", value, "$") == value


def test_schemas_and_compiled_checks_built_afresh_agree_with_the_reference():
    """The registry, the validators and the compiled checks are built once per process
    (lru_cache); built again from the files they give the same answers, through every
    $ref into common.json."""
    caches = (records._registry, records._validator, records._fast_check)
    for cache in caches:
        cache.cache_clear()
    try:
        for kind, obj in EXAMPLES.items():
            assert records._fast_check(kind)(obj) and records._validator(kind).is_valid(obj), kind
            bad = copy.deepcopy(obj)
            bad["__unexpected__" if kind != "summary" else ""] = 1
            assert records._fast_check(kind)(bad) is records._validator(kind).is_valid(bad) is False, kind
        la = copy.deepcopy(EXAMPLES["lookahead"])
        la["robots"][0]["soc"] = 1.5  # common.json's SOC range, through a $ref
        assert not records._fast_check("lookahead")(la) and not records._validator("lookahead").is_valid(la)
    finally:
        for cache in caches:
            cache.cache_clear()


def _la_delta(**over):
    la = copy.deepcopy(EXAMPLES["lookahead"])
    del la["elig"]
    la.update(base=6, frame=7, stream="ab12", n_robots=3, robots=la["robots"][:1], elig_bits=["00", "01"])
    la.update(over)
    return la


def _fs_delta(**over):
    fs = copy.deepcopy(EXAMPLES["fleet_state"])
    fs.update(base=6, frame=7, stream="ab12", n_robots=2,
              totals={"index": [0, 1], "distance_m": [1.0, 2.0], "empty_m": [0.5, 0.0], "task_time_s": [3.0, 4.0]})
    fs.update(over)
    return fs


def test_delta_records_valid_boundaries():
    """A lookahead delta may carry every robot (len(robots) == n_robots), 2 hex digits per 8
    robots in each elig_bits row; a fleet_state delta's totals index every robot in
    [0, n_robots)."""
    for obj in (_la_delta(), _la_delta(n_robots=1), _la_delta(n_robots=8),
                _la_delta(n_robots=9, elig_bits=["0000", "0100"])):
        assert decode("lookahead", encode("lookahead", obj)) == obj
    for obj in (_fs_delta(), _fs_delta(n_robots=1, totals={"index": [0], "distance_m": [1.0], "empty_m": [0.0],
                                                              "task_time_s": [0.0]})):
        assert decode("fleet_state", encode("fleet_state", obj)) == obj


@pytest.mark.parametrize("kind, obj, path, reason", [
    ("lookahead", _la_delta(elig=[[True], [False]]), "$",
     "a delta (with base) carries frame, n_robots and elig_bits, not elig"),
    ("lookahead", {k: v for k, v in _la_delta().items() if k != "elig_bits"}, "$",
     "a delta (with base) carries frame, n_robots and elig_bits, not elig"),
    ("lookahead", {k: v for k, v in _la_delta().items() if k != "n_robots"}, "$",
     "a delta (with base) carries frame, n_robots and elig_bits, not elig"),
    ("lookahead", {k: v for k, v in _la_delta().items() if k != "frame"}, "$",
     "a delta (with base) carries frame, n_robots and elig_bits, not elig"),
    ("lookahead", _la_delta(base=5), "$.base", "base 5 is not frame - 1 = 6"),
    ("lookahead", _la_delta(n_robots=0), "$.robots", "1 robots exceed n_robots = 0"),
    ("lookahead", _la_delta(elig_bits=["00"]), "$.elig_bits",
     "elig_bits has 1 rows, expected one per LA task (2)"),
    ("lookahead", _la_delta(elig_bits=["00", "0000"]), "$.elig_bits[1]", "4 hex digits, expected 2 for 3 robots"),
    ("lookahead", _la_delta(n_robots=9), "$.elig_bits[0]", "2 hex digits, expected 4 for 9 robots"),
    ("lookahead", {k: v for k, v in EXAMPLES["lookahead"].items() if k != "elig"}, "$",
     "'elig' is a required property (a keyframe: no base)"),
    ("lookahead", dict(EXAMPLES["lookahead"], n_robots=2), "$",
     "elig_bits and n_robots belong to a delta (with base) only"),
    ("lookahead", dict(EXAMPLES["lookahead"], elig_bits=["00", "00"]), "$",
     "elig_bits and n_robots belong to a delta (with base) only"),
    ("fleet_state", {k: v for k, v in _fs_delta().items() if k != "frame"}, "$",
     "a delta (with base) carries frame and n_robots"),
    ("fleet_state", {k: v for k, v in _fs_delta().items() if k != "n_robots"}, "$",
     "a delta (with base) carries frame and n_robots"),
    ("fleet_state", _fs_delta(base=8), "$.base", "base 8 is not frame - 1 = 6"),
    ("fleet_state", _fs_delta(n_robots=0, totals={"index": [], "distance_m": [], "empty_m": [], "task_time_s": []}),
     "$.robots", "1 robots exceed n_robots = 0"),
    ("fleet_state", _fs_delta(totals={"index": [0, 2], "distance_m": [1.0, 2.0], "empty_m": [0.5, 0.0],
                                      "task_time_s": [3.0, 4.0]}),
     "$.totals.index", "a delta's totals carry index: robot indices in [0, n_robots)"),
    ("fleet_state", _fs_delta(totals={"index": [0, -1], "distance_m": [1.0, 2.0], "empty_m": [0.5, 0.0],
                                      "task_time_s": [3.0, 4.0]}),
     "$.totals.index", "a delta's totals carry index: robot indices in [0, n_robots)"),
    ("fleet_state", _fs_delta(totals={"index": [0, True], "distance_m": [1.0, 2.0], "empty_m": [0.5, 0.0],
                                      "task_time_s": [3.0, 4.0]}),
     "$.totals.index", "a delta's totals carry index: robot indices in [0, n_robots)"),
    ("fleet_state", _fs_delta(totals={"distance_m": [1.0]}),
     "$.totals.index", "a delta's totals carry index: robot indices in [0, n_robots)"),
    ("fleet_state", _fs_delta(totals={"index": [0, 1], "distance_m": [1.0], "empty_m": [0.5, 0.0],
                                      "task_time_s": [3.0, 4.0]}),
     "$.totals.distance_m", "expected 2 values, one per index"),
    ("fleet_state", _fs_delta(totals={"index": [0, 1], "distance_m": [1.0, 2.0], "empty_m": [0.5],
                                      "task_time_s": [3.0, 4.0]}),
     "$.totals.empty_m", "expected 2 values, one per index"),
    ("fleet_state", _fs_delta(totals={"index": [0, 1], "distance_m": [1.0, 2.0], "empty_m": [0.5, 0.0]}),
     "$.totals.task_time_s", "expected 2 values, one per index"),
    ("fleet_state", dict(EXAMPLES["fleet_state"], n_robots=1), "$.n_robots",
     "n_robots belongs to a delta (with base) only"),
])
def test_delta_refusals_exactly(kind, obj, path, reason):
    e = _wire_error(encode, kind, obj)
    assert (e.kind, e.path, e.reason) == (kind, path, reason)


# --------------------------------------------------------------------------
# robot_columns: the per-robot table as one array per field (docs/topics.md)
# --------------------------------------------------------------------------

def _robot_fields(kind):
    return tuple(records.schema(kind)["properties"]["robots"]["items"]["properties"])


def _as_columns(obj, fields=None):
    out = {k: v for k, v in obj.items() if k != "robots"}
    out["robot_columns"] = records.rows_to_columns(obj["robots"], fields)
    return out


@pytest.mark.parametrize("kind", records.COLUMN_KINDS)
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data(), every_field=st.booleans())
def test_property_robot_columns_round_trip_exactly(kind, data, every_field):
    """rows -> columns -> wire -> columns -> rows is the identity, to the bit (repr of every
    float, -0.0 included), with the columns of the fields present or of every schema field
    (then null where a robot lacks one)."""
    obj = data.draw(VALID[kind])
    cols = _as_columns(obj, ("id",) + tuple(f for f in _robot_fields(kind) if f != "id") if every_field else None)
    text = encode(kind, cols)
    back = decode(kind, text)
    assert back == cols and encode(kind, back) == text
    rows = records.columns_to_rows(back["robot_columns"])
    assert json.dumps(rows, sort_keys=True) == json.dumps(obj["robots"], sort_keys=True)
    assert records.robot_rows(back) == obj["robots"] == records.robot_rows(obj)
    assert records.robot_columns(obj) == records.rows_to_columns(obj["robots"])
    assert records.n_robots_in(back) == len(obj["robots"])


_junk = st.one_of(st.none(), st.booleans(), _finite, st.integers(-(2**63), 2**63), st.text(max_size=8),
                  st.lists(st.one_of(st.integers(-3, 3), st.text(max_size=4)), max_size=3), st.just(-1),
                  st.just(1.5), st.just(2**80))


@pytest.mark.parametrize("kind", records.COLUMN_KINDS)
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_property_columns_are_accepted_exactly_when_the_rows_are(kind, data):
    """The column checks (derived from the row schema, numbers checked with numpy) agree with
    the row schema's own validation: one robot field set to junk (None = left out) is refused
    in columns exactly when it is refused in rows."""
    obj = data.draw(VALID[kind])
    if not obj["robots"]:
        return
    j = data.draw(st.integers(0, len(obj["robots"]) - 1))
    field = data.draw(st.sampled_from(_robot_fields(kind)))
    value = data.draw(_junk)
    bad = copy.deepcopy(obj)
    if value is None:
        bad["robots"][j].pop(field, None)
    else:
        bad["robots"][j][field] = value
    fields = ("id",) + tuple(f for f in _robot_fields(kind) if f != "id")

    def accepted(o):
        try:
            decode(kind, json.dumps(o))
        except WireError:
            return False
        return True

    assert accepted(bad) == accepted(_as_columns(bad, fields))


def _fs_columns():
    return _as_columns(EXAMPLES["fleet_state"])


@pytest.mark.parametrize("column, value, path, match", [
    ("soc", [1.5], "$.robot_columns.soc[0]", "greater than the maximum of 1"),
    ("state", ["dancing"], "$.robot_columns.state[0]", "is not one of"),
    ("x", [True], "$.robot_columns.x[0]", "is not of type 'number'"),
    ("x", ["1"], "$.robot_columns.x[0]", "is not of type 'number'"),
    ("queued", [[3]], "$.robot_columns.queued[0]", "is not of type 'string'"),
    ("id", ["r 0"], "$.robot_columns.id[0]", "does not match"),
    ("id", [None], "$.robot_columns.id[0]", "null in the required column 'id'"),
    ("x", [1.0, 2.0], "$.robot_columns.x", r"2 values, expected 1 \(one per robot, as id\)"),
    ("x", 1.0, "$.robot_columns.x", "a column is an array"),
    ("speed", [1.0], "$.robot_columns.speed", "unknown robot column 'speed'"),
    ("free_x", "DELETE", "$.robot_columns", "required robot column 'free_x' is missing"),
    ("dock", [-1], "$.robot_columns.dock[0]", "less than the minimum of 0"),
    ("n_pending", [1.0], "$.robot_columns.n_pending[0]", "is not of type 'integer'"),
])
def test_malformed_robot_columns_are_refused_with_the_column_and_the_reason(column, value, path, match):
    cols = _fs_columns()
    if value == "DELETE":
        del cols["robot_columns"][column]
    else:
        cols["robot_columns"][column] = value
    _reject("fleet_state", json.dumps(cols), path=path, match=match)
    with pytest.raises(WireError, match=re.escape(path)):
        encode("fleet_state", cols)


def test_robots_and_robot_columns_are_exclusive_and_ids_distinct():
    fs = EXAMPLES["fleet_state"]
    _reject("fleet_state", json.dumps(dict(_fs_columns(), robots=fs["robots"])), path="$", match="not both")
    two = _as_columns({"stamp": 1.0, "robots": fs["robots"] * 2})
    _reject("fleet_state", json.dumps(two), path="$.robot_columns.id[1]", match="duplicate id 'r0'")
    la = _as_columns(EXAMPLES["lookahead"])
    assert decode("lookahead", json.dumps(la)) == la
    la["robot_columns"]["failed"] = [False, False]
    _reject("lookahead", json.dumps(_set(la, ("elig", 0, 1), True)), path="$.elig[0][1]", match="not eligible")


def test_number_literals_that_may_overflow_still_take_the_checked_parser():
    # the C parser's float would give inf for these; the fast path must not see them
    for literal in ("1e400", "1E+400", "-1e0400", "1" + "0" * 299 + "e99", "9" * 400 + ".0"):
        _reject("step_done", '{"stamp":%s,"node":"n","epoch":1}' % literal, path="$", match="overflows")
    assert decode("step_done", '{"stamp":1e-400,"node":"n","epoch":1}')["stamp"] == 0.0
    assert decode("step_done", '{"stamp":1.5e+300,"node":"n","epoch":1}')["stamp"] == 1.5e300


# --------------------------------------------------------------------------
# the fast codec (orjson) against the stdlib json, the reference (records docstring)
# --------------------------------------------------------------------------

@contextlib.contextmanager
def _stdlib_only():
    """records with the stdlib json alone (as without orjson installed)."""
    saved = records._orjson
    records._orjson = None
    try:
        yield
    finally:
        records._orjson = saved


_same_bits = records.same_bits


def _outcome(fn, *args):
    try:
        return "ok", fn(*args)
    except WireError as err:
        return "refused", str(err)


_json_keys = st.text(st.characters(codec="utf-8", exclude_categories=("Cs",)), max_size=6) | st.sampled_from(
    ["a", "id", "x:y", "é", "\u2028", "z", "A", "\x7f"])
_json_leaf = st.one_of(
    st.none(), st.booleans(), st.integers(-(2**70), 2**70), st.integers(-(2**63), 2**63 - 1),
    st.floats(allow_nan=False, allow_infinity=False), st.floats(min_value=-1e-3, max_value=1e-3),
    st.text(st.characters(codec="utf-8", exclude_categories=("Cs",)), max_size=8),
    st.sampled_from(["a:b", "\\u", "\"", "\n", "😀", "\x00"]))
_json_value = st.recursive(_json_leaf, lambda inner: st.lists(inner, max_size=6)
                           | st.dictionaries(_json_keys, inner, max_size=5), max_leaves=40)


@pytest.mark.skipif(records._orjson is None, reason="orjson not installed (Makefile DEPS)")
@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(value=_json_value, indent=st.sampled_from([None, 1]), data=st.data())
def test_property_fast_parse_is_the_stdlib_parse_to_the_bit(value, indent, data):
    """Any JSON text (compact or pretty, with colons, escapes, big integers, tiny and huge
    floats, duplicate keys spliced in, or a character cut out or put in) parses with orjson
    exactly as with the stdlib alone: the same value to the bit, or the same refusal."""
    text = json.dumps(value, indent=indent, ensure_ascii=data.draw(st.booleans()))
    edit = data.draw(st.sampled_from(["none", "dup", "cut", "insert"]))
    if edit == "dup" and text.startswith("{") and len(text) > 2:
        text = '{"k":1,"k":2,' + text[1:]
    elif edit == "cut" and text:
        i = data.draw(st.integers(0, len(text) - 1))
        text = text[:i] + text[i + 1:]
    elif edit == "insert":
        i = data.draw(st.integers(0, len(text)))
        text = text[:i] + data.draw(st.sampled_from(list(':,{}[]"\\ 0.e-') + ["NaN", "1e400", "\ud800"])) + text[i:]
    fast = _outcome(records._parse, "summary", text)
    with _stdlib_only():
        ref = _outcome(records._parse, "summary", text)
    assert fast[0] == ref[0]
    assert _same_bits(fast[1], ref[1]) if fast[0] == "ok" else fast[1] == ref[1]


@pytest.mark.skipif(records._orjson is None, reason="orjson not installed (Makefile DEPS)")
@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(value=_json_value)
def test_property_fast_dump_reads_back_as_the_stdlib_dump(value):
    """orjson's dump of any plain value, where it dumps at all, reads back (with the stdlib
    parser) to the value to the bit, keys sorted by code point as the stdlib sorts them: the
    same record as the stdlib's text carries. Where it refuses (an integer past 64 bits) the
    stdlib dumps it."""
    data = records._fast_dump(value)
    ref = json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    if data is None:  # only for an integer orjson cannot hold
        assert re.search(r"\d{19}", ref)
        return
    assert _same_bits(json.loads(data.decode("utf-8")), json.loads(ref))


@pytest.mark.skipif(records._orjson is None, reason="orjson not installed (Makefile DEPS)")
@pytest.mark.parametrize("kind", records.COLUMN_KINDS)
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_property_records_encode_and_decode_alike_with_either_codec(kind, data):
    """A valid record (rows or columns) encodes and decodes with orjson to exactly what the
    stdlib alone gives (each codec's text read by the other, too), and a float-free text is
    byte for byte the stdlib's."""
    obj = data.draw(VALID[kind])
    if data.draw(st.booleans()):
        obj = _as_columns(obj)
    fast_text = encode(kind, obj)
    with _stdlib_only():
        ref_text = encode(kind, obj)
        from_fast = decode(kind, fast_text)
    assert _same_bits(decode(kind, ref_text), from_fast)
    assert _same_bits(from_fast, json.loads(ref_text, object_pairs_hook=dict))
    assert _same_bits(decode(kind, fast_text), from_fast)


@pytest.mark.skipif(records._orjson is None, reason="orjson not installed (Makefile DEPS)")
def test_fast_codec_refusals_are_the_stdlib_ones():
    for text in ('{"task_id":"a","task_id":"b"}', '{"task_id":NaN}', '{"task_id":Infinity}',
                 '{"task_id":"\\ud800"}', '{"task_id":1e400}', '{"task_id":"a",}'):
        fast = _outcome(decode, "cancel", text)
        with _stdlib_only():
            assert _outcome(decode, "cancel", text) == fast
        assert fast[0] == "refused"
    # a 64-bit-overflowing integer is an int, as the stdlib reads it (orjson alone: a float),
    # wherever it stands; a digit run inside a string (a stream id) keeps the fast path
    for text in ('{"n":123456789012345678901234567890}', '{"a":"x", "n": -12345678901234567890}',
                 '[12345678901234567890]', '-12345678901234567890', '{"s":"31534-1797450414830197780",'
                 '"n":[1,\n99999999999999999999]}'):
        ref = json.loads(text)
        assert _same_bits(records._parse("summary", text), ref)
    assert records._fast_parse('{"s":"31534-1797450414830197780","n":1}') == {"s": "31534-1797450414830197780", "n": 1}
    assert records._fast_parse('{"s":"a:b"}') is records._NOT_PARSED  # a colon in a string: the stdlib
    with pytest.raises(WireError, match="surrogate"):
        encode("cancel", {"task_id": "\ud800"})
    big = {"n": 2**70, "x": 1e-05}  # orjson refuses the integer: the stdlib text, byte for byte
    text = encode("summary", big)
    assert text == '{"n":1180591620717411303424,"x":1e-05}' and decode("summary", text) == big


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(value=_json_value, extra_braces=st.integers(0, 3))
def test_property_member_count_reading_lists_only_while_needed_is_the_full_count(value, extra_braces):
    """``_n_members_known`` (what ``_fast_parse`` compares with the text's colons) is the full
    walk's ``_n_members`` for any JSON value, given the text's ``{`` count (objects plus any
    ``{`` inside strings, here also more): it stops reading lists only once every object is
    found."""
    if not isinstance(value, (dict, list)):
        value = [value]
    n_braces = json.dumps(value).count("{") + extra_braces
    assert records._n_members_known(value, n_braces) == records._n_members(value)


def test_duplicate_key_in_an_object_behind_long_columns_is_refused():
    """An object inside a list is still read when the columns are long and come first: the
    duplicate key in it is refused, with the stdlib's reason."""
    cols = {k: [0.5] * 300 for k in ("x", "y", "soc")}
    text = json.dumps({"robot_columns": cols, "events": [{"a": 1}, {"b": 2}]})
    assert records._fast_parse(text) == json.loads(text)
    dup = text.replace('{"b": 2}', '{"b": 2, "b": 3}')
    assert records._fast_parse(dup) is records._NOT_PARSED
    with pytest.raises(WireError, match="duplicate key 'b'"):
        decode("summary", dup)


def _row_reference(kind, field, values):
    """The first value of a column the row schema's compiled check refuses (the reference of
    ``_column_checker``), or None."""
    check = records._fastcheck.compile_schema(
        {"$ref": f"{kind}.json#/properties/robots/items/properties/{field}"}, records._resolve, records._ecma_pattern)
    return next((i for i, v in enumerate(values) if not check(v)), None)


_column_number = st.one_of(st.floats(), st.floats(-0.01, 1.01), st.integers(-3, 3), st.integers(-(2**1100), 2**1100),
                           st.sampled_from([0.0, -0.0, 1.0, 1, 0, -1e-300, 1 + 2**-52, float("nan"), float("inf"),
                                            True, False, "1", 2**53 + 1, -(2**53) - 1]))


@settings(max_examples=500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kind=st.sampled_from(records.COLUMN_KINDS), data=st.data())
def test_property_column_checks_find_the_first_value_the_row_check_refuses(kind, data):
    """Every robot column check names the value its reference does: for numbers (min / max,
    then the array) the session-10 check (the first of a wrong type, else the first past a
    bound: ``_number_fault_reference``), for the rest (strings by the set of the strings,
    cached across calls; else by (type, value)) the first the row schema refuses; for columns
    of numbers near and past their bounds, NaN, inf, -0.0,
    huge integers, bools, strings and valid / invalid ids, checked twice (the caches)."""
    item = records._registry().contents(records.SCHEMA_BASE_URI + kind + ".json")["properties"]["robots"]["items"]
    field = data.draw(st.sampled_from(sorted(item["properties"])))
    strings = st.sampled_from(["r0", "r1", "r_2", "", "r0\n", "0r", "idle", "charging", "nope", "t1", "a" * 300])
    values = data.draw(st.lists(st.one_of(_column_number, strings, st.lists(strings, max_size=3)), max_size=40)
                       | st.lists(_column_number, max_size=40) | st.lists(strings, max_size=40))
    check, _ = records._column_checker(kind, field)
    leaf = records._leaf({"$ref": f"{kind}.json#/properties/robots/items/properties/{field}"})
    if leaf.get("type") in ("number", "integer"):  # types first, then the bounds on an array
        row_check = records._fastcheck.compile_schema(
            {"$ref": f"{kind}.json#/properties/robots/items/properties/{field}"}, records._resolve,
            records._ecma_pattern)
        ref = records._number_fault_reference(values, {int} if leaf["type"] == "integer" else {int, float},
                                              leaf.get("minimum"), leaf.get("maximum"), row_check)
    else:
        ref = _row_reference(kind, field, values)
    assert check(values) == ref
    assert check(values) == ref
