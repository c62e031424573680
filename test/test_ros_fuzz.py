"""Bad input thrown at the live nodes (hypothesis), over DDS (a domain of its own: conftest).

The graph runs a small lockstep episode with ``--expect-requests`` (so it stays
up after the replay). The test node publishes malformed or impossible records on
/mrta/task_requests, /mrta/fleet_commands, /mrta/cancel, /mrta/selection and
/mrta/assignments: broken JSON, wrong types, NaN / Infinity / overflowing
numbers, huge payloads, coordinates off the floor, duplicate ids, unknown
robots, cancels of unknown or delivered tasks, out-of-order sequence numbers.
Each must be answered by an error record on /mrta/errors whose ``input`` is that
input (truncated), every node keeps running, and the task store (every accepted
task and its state) is unchanged. The run tries a fixed number of inputs
(N_EXAMPLES, no time budget) and prints how many it tried; each reply is waited
for as long as it takes (a limit only ends a hung test).
"""
import json
import signal
import sqlite3
import subprocess
import sys
import time

import pytest
from conftest import OwnProcesses, new_domain_id, ros_env, started_by, wait_for
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mrta_ros.core.scenario import generate_scenario

pytestmark = pytest.mark.ros

PY = sys.executable
N_EXAMPLES = 300  # bad inputs tried
HUNG_S = 120.0  # [s wall] without the error record of one input: the graph is hung
N_TASKS, N_ROBOTS = 12, 3

NUMBERS = ["NaN", "Infinity", "-Infinity", "1e400", "-1e999"]


def _task(tid, ox=1.0, oy=1.0, dx=2.0, dy=2.0):
    return {"id": tid, "origin": [ox, oy], "destination": [dx, dy]}


def bad_inputs():
    """(topic kind, text) strategies, each an input some node must reject with a reason."""
    ident = st.text(st.characters(min_codepoint=97, max_codepoint=122), min_size=1, max_size=8)
    off = st.one_of(st.floats(-1e6, -0.001), st.floats(1000.5, 1e6))
    junk = st.one_of(st.text(max_size=50).filter(lambda s: not s.strip().startswith("{")),
                     st.just("{"), st.just('{"id": "t1",'), st.just("[]"), st.just("null"), st.just('"x"'))
    req_wrong_type = st.sampled_from([
        '{"id": 5, "origin": [1, 2], "destination": [3, 4]}',
        '{"id": "w1", "origin": "here", "destination": [3, 4]}',
        '{"id": "w2", "origin": [1, 2, 3], "destination": [3, 4]}',
        '{"id": "w3", "origin": [1, 2], "destination": [3, 4], "arrival": "soon"}',
        '{"id": "w4", "origin": [true, 2], "destination": [3, 4]}',
        '{"id": "w5", "origin": [1, 2], "destination": [3, 4], "arival": 3.0}',
        '{"id": "", "origin": [1, 2], "destination": [3, 4]}',
        '{"tasks": []}',
    ])
    non_finite = st.builds(lambda lit, pos: json.dumps(_task("nf", 1.0, 1.0, 2.0, 2.0)).replace(
        ["1.0", "2.0"][pos], lit, 1), st.sampled_from(NUMBERS), st.integers(0, 1))
    off_floor = st.builds(lambda tid, x, y: json.dumps(_task("off_" + tid, x, y, 3.0, 3.0)), ident, off, off)
    duplicate = st.builds(lambda i: json.dumps(_task(f"t{i}", 3.0, 3.0, 4.0, 4.0)), st.integers(0, N_TASKS - 1))
    dup_batch = st.just(json.dumps({"tasks": [_task("dd"), _task("dd")]}))
    huge = st.integers(5, 6).map(lambda mb: json.dumps({"tasks": [_task("h"), {"id": "x" * (mb << 20),
                                                                              "origin": [1, 1],
                                                                              "destination": [2, 2]}]}))
    unknown_robot = st.builds(lambda r, c: json.dumps({"command": c, "robot_id": "ghost_" + r}), ident,
                              st.sampled_from(["fail", "recover", "remove"]))
    add_off = st.builds(lambda r, x: json.dumps({"command": "add", "robot_id": "new_" + r, "x": x, "y": 1.0}),
                        ident, off)
    add_existing = st.builds(lambda j: json.dumps({"command": "add", "robot_id": f"r{j}", "x": 1.0, "y": 1.0}),
                             st.integers(0, N_ROBOTS - 1))
    recover_healthy = st.builds(lambda j: json.dumps({"command": "recover", "robot_id": f"r{j}"}),
                                st.integers(0, N_ROBOTS - 1))
    buffer_only = st.sampled_from([json.dumps({"command": "charge", "robot_id": "r0"})])
    cmd_bad = st.sampled_from(['{"command": "explode", "robot_id": "r0"}', '{"command": "add", "robot_id": "r9"}',
                               '{"command": "fail", "robot_id": "9r"}', '{"command": "fail"}',
                               '{"command": "fail", "robot_id": "r0", "soc": 2.0}'])
    cancel_unknown = st.builds(lambda t: json.dumps({"task_id": "nope_" + t}), ident)
    cancel_delivered = st.builds(lambda i: json.dumps({"task_id": f"t{i}"}), st.integers(0, N_TASKS - 1))
    stale_selection = st.builds(lambda e, s: json.dumps({"epoch": e, "slot": s, "task_id": "t0", "robot_id": "r0",
                                                         "policy": "fuzz"}), st.integers(0, 10_000), st.integers(0, 4))
    order_gap = st.builds(lambda k: json.dumps({"seq": 10_000 + k, "epoch": 1, "task_id": "g", "robot_id": "r0",
                                                "policy": "fuzz", "stamp": 1.0, "origin": [1, 1],
                                                "destination": [2, 2]}), st.integers(0, 10_000))
    order_replay = st.builds(lambda k: json.dumps({"seq": k, "epoch": 1, "task_id": f"t{(k + 1) % N_TASKS}x",
                                                   "robot_id": "r0", "policy": "fuzz", "stamp": 1.0,
                                                   "origin": [1, 1], "destination": [2, 2]}), st.integers(0, 5))
    return st.one_of(
        st.tuples(st.sampled_from(["task_request", "fleet_command", "cancel", "selection", "assignment"]), junk),
        st.tuples(st.just("task_request"), st.one_of(req_wrong_type, non_finite, off_floor, duplicate, dup_batch,
                                                     huge)),
        st.tuples(st.just("fleet_command"), st.one_of(unknown_robot, add_off, add_existing, recover_healthy,
                                                      buffer_only, cmd_bad)),
        st.tuples(st.just("cancel"), st.one_of(cancel_unknown, cancel_delivered)),
        st.tuples(st.just("selection"), stale_selection),
        st.tuples(st.just("assignment"), st.one_of(order_gap, order_replay)),
    )


def _store_state(path):
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=2.0)
    try:
        return db.execute("SELECT id, origin_x, origin_y, dest_x, dest_y, arrival, state, robot FROM tasks "
                          "ORDER BY n").fetchall()
    finally:
        db.close()


@pytest.fixture(scope="module")
def live_graph(tmp_path_factory):
    t_setup = time.monotonic()
    tmp = tmp_path_factory.mktemp("fuzz")
    scenario = str(tmp / "s.json")
    generate_scenario(dist="gaussian", n_tasks=N_TASKS, n_robots=N_ROBOTS, seed=11).save(scenario)
    store = str(tmp / "store.sqlite")
    domain = new_domain_id()  # a domain no other test uses: nothing left from elsewhere joins this graph
    own = OwnProcesses()
    proc = subprocess.Popen([PY, "-m", "mrta_ros.launch.dispatcher", "--scenario", scenario, "--policy", "bfo",
                             "--lockstep", "--expect-requests", "--store", store, "--max-restarts", "0"],
                            env=ros_env(domain, tmp / "roslog"), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    own.add(proc.pid)
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String

    from mrta_msgs_py import topics

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("fuzzer", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    errors = []
    err_sub = node.create_subscription(String, topics.ERRORS, lambda m: errors.append(json.loads(m.data)),
                                       topics.TOPICS[topics.ERRORS].qos)
    pubs = {spec.kind: node.create_publisher(String, name, spec.qos) for name, spec in topics.TOPICS.items()
            if spec.kind in ("task_request", "fleet_command", "cancel", "selection", "assignment")
            and name != topics.PLANNER_SELECTION}  # selections: the task_buffer's input, /mrta/selection
    g = {"proc": proc, "node": node, "executor": executor, "pubs": pubs, "errors": errors, "store": store,
         "domain": domain, "ctx": ctx, "own": own}

    def ready():
        executor.spin_once(timeout_sec=0.1)
        own.track_children_of(proc.pid, domain)
        try:
            done = sum(1 for r in _store_state(store) if r[6] == "delivered") == N_TASKS
        except sqlite3.Error:
            done = False
        # the replay is delivered (the store says so), every publisher of ours is matched and
        # our error subscription is matched by all four nodes
        return done and all(p.get_subscription_count() >= 1 for p in pubs.values()) \
            and err_sub.get_publisher_count() >= 4

    def alive():
        if proc.poll() is not None:
            _stop(g)
            pytest.fail(proc.communicate()[1][-3000:])

    wait_for(ready, 600, "the graph did not deliver its replay", poll_s=0.0, check=alive)
    g["nodes"] = sorted(started_by(proc.pid, domain))
    print(f"\nfuzz: graph up and replay delivered after {time.monotonic() - t_setup:.1f} s")
    yield g
    t_down = time.monotonic()
    _stop(g)
    print(f"fuzz: graph stopped in {time.monotonic() - t_down:.1f} s")


def _stop(g) -> None:
    """Stop the fuzzer's node and the dispatcher, then whatever of our own processes is left
    (the dispatcher's nodes, found by MRTA_PARENT_PID and our domain; nobody else's)."""
    import rclpy

    proc = g["proc"]
    g["executor"].shutdown()
    g["node"].destroy_node()
    rclpy.try_shutdown(context=g["ctx"])
    g["own"].track_children_of(proc.pid, g["domain"])
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
    g["own"].kill_all()


def _wait_error(g, text):
    want = text.split("\x00", 1)[0][:200]  # a String travels as a C string: it ends at a NUL
    found = []

    def answered():
        g["executor"].spin_once(timeout_sec=0.01)
        found.extend(e for e in g["errors"] if e["input"][:200] == want)
        return bool(found)

    wait_for(answered, HUNG_S, f"no error record for {text[:80]!r}", poll_s=0.0,
             check=lambda: g["proc"].poll() is None or pytest.fail("the dispatcher died"))
    return found[0]


@pytest.mark.slow
def test_malformed_inputs_are_rejected_and_change_nothing(live_graph):
    from std_msgs.msg import String

    g = live_graph
    before = _store_state(g["store"])
    assert len(before) == N_TASKS
    tried = []
    t0 = time.monotonic()

    @settings(max_examples=N_EXAMPLES, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    @given(bad_inputs())
    def fuzz(item):
        kind, text = item
        g["errors"].clear()
        g["pubs"][kind].publish(String(data=text))
        tried.append(kind)
        err = _wait_error(g, text)
        assert err["reason"], err

    fuzz()
    counts = {k: tried.count(k) for k in sorted(set(tried))}
    print(f"\nfuzz: tried {len(tried)} bad inputs in {time.monotonic() - t0:.0f} s: {counts}")
    assert len(tried) >= N_EXAMPLES // 2  # hypothesis ran (it may stop early on a small space)
    assert g["proc"].poll() is None, "the dispatcher died"
    assert sorted(started_by(g["proc"].pid, g["domain"])) == g["nodes"], "a node died or was restarted"
    assert _store_state(g["store"]) == before  # nothing already accepted changed
