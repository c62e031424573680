"""Integration: the real node processes over real DDS on localhost (no mocks of rclpy).

(a) lockstep: the graph's assignments and cost equal run_episode(..., motion="lqr_apf");
(b) a task request from outside is accepted, assigned and delivered; a malformed one
    yields an error record and changes nothing;
(c) ament_index finds the package share directory, config and executables;
(d) the dispatcher's --json last line has the documented keys.

Each test has its own ROS_DOMAIN_ID (conftest.new_domain_id: a block above the caller's
ROS_DOMAIN_ID). Waits are on explicit conditions (matched subscriptions, started nodes,
received records); their limits only end a hung test. Run against the installed package
(``make setup``, then from test/).
"""
import json
import math
import os
import subprocess
import sys
import time

import pytest
from conftest import OwnProcesses, ros_env, started_by, wait_for

from mrta_ros.core.config import load_model_config
from mrta_ros.core.evaluate import SUMMARY_KEYS, run_episode
from mrta_ros.core.registry import make_policy
from mrta_ros.core.scenario import generate_scenario, load_scenario, scenario_from_dict

pytestmark = pytest.mark.ros

PY = sys.executable


@pytest.fixture(scope="module")
def small_scenario(tmp_path_factory):
    path = tmp_path_factory.mktemp("graph") / "s30.json"
    generate_scenario(dist="gaussian", n_tasks=30, n_robots=4, seed=7).save(str(path))
    return str(path)


def run_dispatcher(tmp_path, scenario, policy, domain, *extra):
    summary_file = tmp_path / f"summary_{policy}.json"
    # timeout: only ends a hung run (no --timeout-s: how fast it runs is not asserted)
    proc = subprocess.run([PY, "-m", "mrta_ros.launch.dispatcher", "--scenario", scenario, "--policy", policy,
                           "--lockstep", "--json", "--summary-file", str(summary_file), *extra],
                          env=ros_env(domain, tmp_path / "roslog"), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    last = json.loads(proc.stdout.strip().splitlines()[-1])
    return last, json.loads(summary_file.read_text())


@pytest.mark.parametrize("policy", [pytest.param("fifo", marks=pytest.mark.slow), "bfo",
                                    pytest.param("mrtagent", marks=pytest.mark.slow),
                                    pytest.param("plan", marks=pytest.mark.slow)])
def test_lockstep_graph_equals_offline(tmp_path, small_scenario, policy, ros_domain):
    # the shipped checkpoint must load: a failure to load it is a failure, not a skip
    offline = run_episode(load_scenario(small_scenario), make_policy(policy), load_model_config(),
                          motion="lqr_apf")
    if policy == "plan":  # the planner really plans here: it departs from BFO
        bfo = run_episode(load_scenario(small_scenario), make_policy("bfo"), load_model_config(),
                          motion="lqr_apf")
        assert offline["assignments"] != bfo["assignments"]
    last, full = run_dispatcher(tmp_path, small_scenario, policy, ros_domain)
    assert [tuple(a) for a in full["assignments"]] == [tuple(a) for a in offline["assignments"]]
    for key in ("cost", "trto", "ttgt", "delivered", "makespan", "charges", "distance", "wait_mean",
                "collisions"):
        assert full[key] == offline[key], key
    assert last["cost"] == offline["cost"] and last["policy"] == offline["policy"]
    # (d) the --json line: every key of `mrta evaluate --json`, plus the latencies
    expected = set(offline) - {"assignments"} | {"latency_p50_ms", "latency_p99_ms"}
    assert expected <= set(last), sorted(expected - set(last))
    assert set(SUMMARY_KEYS) <= set(last)
    # latencies were measured (their computation is tested exactly in test_remote_fleet)
    assert last["latency_p50_ms"] > 0 and math.isfinite(last["latency_p99_ms"])


def buf_checkpoint(path) -> str:
    """A checkpoint of the "buf" layout (the buffer-summary extension) whose new inputs matter:
    the shipped PPO checkpoint widened, its zero columns for the buffer summary set at random."""
    import torch

    from mrta_ros.core.rl.agent import resolve_checkpoint
    from mrta_ros.core.rl.checkpoint import load_checkpoint, save_checkpoint
    from mrta_ros.core.rl.train import widen_networks

    p, e, spec, config, meta = load_checkpoint(resolve_checkpoint("mrtagent", "mrtagent-ppo-gaussian-10"))
    n_task, n_robot = spec.task_dim, spec.executor_robot_dim
    p, e, spec = widen_networks(p, e, spec, "buf")
    gen = torch.Generator().manual_seed(3)
    with torch.no_grad():
        for net, cols in ((p, {"task_enc": n_task}), (e, {"task_enc": n_task, "robot_enc": n_robot})):
            for enc, n_old in cols.items():
                w = getattr(net, enc).net[0].weight
                w[:, n_old:] = 3.0 * torch.randn(w.shape[0], w.shape[1] - n_old, generator=gen)
    save_checkpoint(str(path), planner=p, executor=e, feature_spec=spec, config=config, meta=meta)
    return str(path)


@pytest.mark.slow
def test_lockstep_graph_equals_offline_with_a_buffer_summary_checkpoint(tmp_path, small_scenario, ros_domain):
    """A "buf" checkpoint reads the tasks behind the LA: the dispatcher has the task_buffer send
    them (lookahead_buffer) and the graph still equals the offline run, which they change."""
    ckpt = buf_checkpoint(tmp_path / "buf.pt")
    offline = run_episode(load_scenario(small_scenario), make_policy("mrtagent", checkpoint=ckpt),
                          load_model_config(), motion="lqr_apf")
    rel = run_episode(load_scenario(small_scenario), make_policy("mrtagent", checkpoint="mrtagent-ppo-gaussian-10"),
                      load_model_config(), motion="lqr_apf")
    assert offline["assignments"] != rel["assignments"]  # the buffer summary changed decisions
    last, full = run_dispatcher(tmp_path, small_scenario, "mrtagent", ros_domain, "--checkpoint", ckpt)
    assert [tuple(a) for a in full["assignments"]] == [tuple(a) for a in offline["assignments"]]
    assert full["cost"] == offline["cost"] and last["cost"] == offline["cost"]


@pytest.mark.slow
def test_lockstep_graph_equals_offline_with_the_events_executor(tmp_path, small_scenario, ros_domain):
    """The nodes' opt-in executor (``executor:=events``, rclpy's EventsExecutor) gives the same run."""
    offline = run_episode(load_scenario(small_scenario), make_policy("bfo"), load_model_config(),
                          motion="lqr_apf")
    last, full = run_dispatcher(tmp_path, small_scenario, "bfo", ros_domain, "--executor", "events")
    assert [tuple(a) for a in full["assignments"]] == [tuple(a) for a in offline["assignments"]]
    assert full["cost"] == offline["cost"]


@pytest.mark.parametrize("executor", ["single_threaded", pytest.param("events", marks=pytest.mark.slow)])
def test_composed_lockstep_equals_offline(tmp_path, small_scenario, executor, ros_domain):
    """--compose: task_buffer, planner and executor as nodes of one process, on one executor."""
    offline = run_episode(load_scenario(small_scenario), make_policy("bfo"), load_model_config(),
                          motion="lqr_apf")
    record = tmp_path / "rec"
    last, full = run_dispatcher(tmp_path, small_scenario, "bfo", ros_domain, "--compose", "--executor", executor,
                                "--record", str(record))
    assert [tuple(a) for a in full["assignments"]] == [tuple(a) for a in offline["assignments"]]
    for key in ("cost", "trto", "ttgt", "delivered", "makespan", "charges", "distance", "wait_mean"):
        assert full[key] == offline[key], key
    logs = sorted(os.listdir(record / "logs"))  # one log per process the dispatcher started
    assert "composed.log" in logs and "fleet_sim.log" in logs and "recorder.log" in logs
    assert not {"task_buffer.log", "planner.log", "executor.log"} & set(logs), logs


def test_composed_rejects_bad_node_arguments():
    from mrta_ros.nodes.composed import parse_nodes

    assert list(parse_nodes('{"executor": [], "task_buffer": ["--ros-args"]}')) == ["task_buffer", "executor"]
    for text, msg in (("[1]", "must be an object"), ('{"fleet_sim": []}', "'fleet_sim' is not a composable node"),
                      ('{"planner": "x"}', "must be a list of strings"), ("{", "is not JSON")):
        with pytest.raises(ValueError, match=msg):
            parse_nodes(text)


def test_a_bad_executor_parameter_is_a_clear_error(tmp_path, ros_domain):
    proc = subprocess.run([PY, "-m", "mrta_ros.nodes.planner", "--ros-args", "-p", "policy:=bfo",
                           "-p", "executor:=threaded"], env=ros_env(ros_domain, tmp_path / "roslog"),
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0
    assert "parameter 'executor': 'threaded' is not one of single_threaded, events" in proc.stderr


def test_external_task_request_is_served_and_bad_ones_change_nothing(tmp_path, ros_domain):
    import rclpy
    from std_msgs.msg import String

    from mrta_msgs_py import topics
    from mrta_msgs_py.records import decode
    from mrta_ros.launch.dispatcher import Child, stop_children

    domain = ros_domain
    doc = {"floor": [20, 20], "robots": [{"id": "r0", "x": 2.0, "y": 2.0, "soc": 1.0},
                                         {"id": "r1", "x": 15.0, "y": 15.0, "soc": 1.0}],
           "docks": [{"id": "d0", "x": 0.0, "y": 0.0}], "tasks": []}
    scenario_from_dict(doc)
    world = tmp_path / "world.json"
    world.write_text(json.dumps(doc))
    env = ros_env(domain, tmp_path / "roslog")
    nodes = [("sim_node.node", ["-p", f"scenario:={world}", "-p", "lockstep:=true"]),
             ("mrta_ros.nodes.task_buffer", ["-p", "scenario:=''", "-p", "lockstep:=true",
                                             "-p", "expect_requests:=true"]),
             ("mrta_ros.nodes.planner", ["-p", "policy:=bfo"]),
             ("mrta_ros.nodes.executor", ["-p", "policy:=bfo"])]
    children = [Child(module, [PY, "-m", module, "--ros-args", *params], env, str(tmp_path))
                for module, params in nodes]
    rclpy.init(domain_id=domain)
    node = rclpy.create_node("test_client")
    events, errors = [], []
    spec = topics.TOPICS
    ev_sub = node.create_subscription(String, topics.TASK_EVENTS,
                                      lambda m: events.append(decode("task_event", m.data)),
                                      spec[topics.TASK_EVENTS].qos)
    err_sub = node.create_subscription(String, topics.ERRORS, lambda m: errors.append(decode("error", m.data)),
                                       spec[topics.ERRORS].qos)
    pub = node.create_publisher(String, topics.TASK_REQUESTS, spec[topics.TASK_REQUESTS].qos)

    def spin_until(cond, what, limit_s=300):
        """Spin until ``cond()``; the limit only ends a hung test."""
        end = time.monotonic() + limit_s
        while not cond():
            rclpy.spin_once(node, timeout_sec=0.05)
            for c in children:
                assert c.proc.poll() is None, f"a node died: {c.name}\n{c.tail()}"
            if time.monotonic() > end:
                pytest.fail(f"hung: {what}; events {[e['event'] for e in events]}")

    try:
        # the requests go only once the buffer reads them and every writer we listen to is
        # matched: task events from the task_buffer, errors from all four nodes
        # (requests before the buffer's first fleet state are queued by the buffer itself)
        spin_until(lambda: pub.get_subscription_count() >= 1 and ev_sub.get_publisher_count() >= 1
                   and err_sub.get_publisher_count() >= 4, "the nodes never matched our endpoints")
        pub.publish(String(data='{"id": "bad", "origin": [1, 2]}'))  # no destination
        pub.publish(String(data='{"id": "far", "origin": [1, 2], "destination": [300, 4]}'))  # off the floor
        pub.publish(String(data='{"id": "good", "origin": [5.0, 5.0], "destination": [12.0, 9.0]}'))
        delivered = lambda: any(e["task_id"] == "good" and e["event"] == "delivered" for e in events)  # noqa: E731
        spin_until(delivered, "task 'good' never delivered")
        spin_until(lambda: len(errors) >= 2, "the two bad requests were not both answered")
        seen = [e["event"] for e in events if e["task_id"] == "good"]
        for step in ("accepted", "lookahead", "assigned", "started", "picked_up", "delivered"):
            assert step in seen, seen
        assert any("destination" in e["reason"] for e in errors), errors
        assert any("off the floor" in e["reason"] for e in errors), errors
        assert any(e["task_id"] == "far" and e["event"] == "rejected" for e in events)
        assert not any(e["task_id"] in ("bad", "far") and e["event"] in ("accepted", "assigned") for e in events)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        stop_children(children, 10.0)


def test_ament_index_finds_share_config_and_executables(monkeypatch):
    from ament_index_python.packages import get_package_prefix, get_package_share_directory

    prefix = sys.prefix
    env_path = os.environ.get("AMENT_PREFIX_PATH", "")
    monkeypatch.setenv("AMENT_PREFIX_PATH", prefix + (os.pathsep + env_path if env_path else ""))
    share = get_package_share_directory("mrta_ros")
    assert os.path.isfile(os.path.join(share, "package.xml"))
    for name in ("model.yaml", "task_buffer.yaml", "planner.yaml", "executor.yaml", "fleet_sim.yaml",
                 "dispatcher.yaml"):
        assert os.path.isfile(os.path.join(share, "config", name)), name
    lib = os.path.join(get_package_prefix("mrta_ros"), "lib", "mrta_ros")
    for exe in ("dispatcher", "task_buffer", "planner", "executor", "recorder", "fleet_sim"):
        path = os.path.join(lib, exe)
        assert os.path.isfile(path) and os.access(path, os.X_OK), path


def _running_dispatcher(small_scenario, domain, tmp_path, own, extra=(), n_nodes=4):
    """A dispatcher in real time (rtf 1: it would run for minutes), returned once its
    ``n_nodes`` node processes are up (each has its publishers in the graph) and the
    simulation is running (the fleet simulator's /clock ticks arrive): past start-up, on an
    explicit condition rather than a sleep."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    from mrta_msgs_py import topics

    proc = subprocess.Popen([PY, "-m", "mrta_ros.launch.dispatcher", "--scenario", small_scenario, "--policy",
                             "bfo", "--rtf", "1", *extra], env=ros_env(domain, tmp_path / "roslog"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    own.add(proc.pid)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("graph_probe", context=ctx)
    ticks = []
    clock = topics.TOPICS[topics.CLOCK]
    node.create_subscription(clock.msg_class, topics.CLOCK, ticks.append, clock.qos)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)

    def up():
        executor.spin_once(timeout_sec=0.05)
        own.track_children_of(proc.pid, domain)
        return (len(started_by(proc.pid, domain)) == n_nodes and len(ticks) >= 2
                and node.count_publishers(topics.ERRORS) >= n_nodes - ("--record" in extra))

    def alive():
        assert proc.poll() is None, proc.communicate()[1][-2000:]

    try:
        wait_for(up, 300, f"the dispatcher's {n_nodes} nodes up and the clock ticking", poll_s=0.0, check=alive)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    return proc


#: what the running graph of test_the_topic_table_is_the_running_graph cannot show, with why
_NOT_IN_THIS_GRAPH = {("/diagnostics", "publishers", "fleet_sim"): "only with interface nav2"}


def test_the_topic_table_is_the_running_graph(small_scenario, ros_domain, tmp_path):
    """The one topic table (mrta_msgs_py.topics, = docs/topics.md) against the graph: a
    dispatcher with its recorder and markers node, every node up; for every topic (per-robot
    ones expanded), the nodes of this graph that publish / subscribe it are exactly those the
    table lists (the table had fleet_sim publishing /mrta/task_events, the dispatcher
    publishing requests, commands and cancels, the planner and executor step_done, the
    recorder metrics and summaries: none of them does). Waits until the graph shows what the
    table says; on the limit, the difference is the failure."""
    import rclpy
    from rclpy.context import Context

    from mrta_msgs_py import topics

    own = OwnProcesses()
    ctx = None
    try:
        proc = _running_dispatcher(small_scenario, ros_domain, tmp_path, own,
                                   extra=("--record", str(tmp_path / "bag"), "--markers"), n_nodes=6)
        ctx = Context()
        rclpy.init(context=ctx, domain_id=ros_domain)
        probe = rclpy.create_node("table_probe", context=ctx)
        robots = load_scenario(small_scenario).robot_ids

        def difference():
            running = set(probe.get_node_names()) & set(topics.NODES)
            diff = []
            if running != {"task_buffer", "planner", "executor", "fleet_sim", "recorder", "markers", "dispatcher"}:
                return [("nodes", sorted(running))]
            for name in topics.expand(robots):
                spec = topics.spec_for(name)
                for side, infos in (("publishers", probe.get_publishers_info_by_topic(name)),
                                    ("subscribers", probe.get_subscriptions_info_by_topic(name))):
                    seen = {i.node_name for i in infos} & running
                    listed = {n for n in getattr(spec, side) if (spec.name, side, n) not in _NOT_IN_THIS_GRAPH}
                    if seen != listed & running:
                        diff.append((name, side, "graph", sorted(seen), "table", sorted(listed & running)))
            return diff

        last = []

        def agrees():
            assert proc.poll() is None, proc.communicate()[1][-2000:]
            last[:] = difference()
            return not last

        try:
            wait_for(agrees, 120, "the graph to show what the topic table says", poll_s=0.5)
        except pytest.fail.Exception:
            pytest.fail(f"topic table and running graph differ: {last}")
        probe.destroy_node()
    finally:
        if ctx is not None:
            rclpy.try_shutdown(context=ctx)
        own.kill_all()


@pytest.mark.slow
@pytest.mark.parametrize("sig", ["SIGTERM", "SIGHUP"])
def test_sigterm_or_sighup_to_the_dispatcher_stops_the_whole_graph(small_scenario, sig, ros_domain, tmp_path):
    # what kill, systemctl stop and docker stop send (SIGHUP: the terminal went away); before,
    # the dispatcher died at once and its nodes ran on
    import signal

    own = OwnProcesses()
    try:
        proc = _running_dispatcher(small_scenario, ros_domain, tmp_path, own)
        nodes = started_by(proc.pid, ros_domain)
        proc.send_signal(getattr(signal, sig))
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 128 + getattr(signal, sig), err[-2000:]
        assert f"interrupted ({sig})" in err
        assert "had to be killed" not in err, err[-2000:]  # each node stopped on its SIGINT
        # the dispatcher waits for its nodes before it exits: none is left once it has
        assert started_by(proc.pid, ros_domain) == [], "nodes left running"
        assert len(nodes) == 4
    finally:
        own.kill_all()


@pytest.mark.slow
def test_a_killed_dispatcher_leaves_no_node_running(small_scenario, ros_domain, tmp_path):
    # nobody is left to stop the nodes: each asked the kernel for a SIGINT when its parent dies
    own = OwnProcesses()
    try:
        proc = _running_dispatcher(small_scenario, ros_domain, tmp_path, own)
        proc.kill()
        proc.communicate(timeout=60)
        # the nodes are told at once and stop on their own; the limit only ends a hung test
        wait_for(lambda: not started_by(proc.pid, ros_domain), 300, "nodes of a killed dispatcher still running",
                 poll_s=0.2)
    finally:
        own.kill_all()


def test_task_events_held_back_when_the_node_stops_are_published(ros_domain):
    # an epoch still open at the stop: what HoldBack held goes out in on_shutdown, which
    # common.run_node calls after the spin loop, while the context is still valid
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String

    from mrta_msgs_py import topics
    from mrta_msgs_py.records import decode
    from mrta_ros.nodes.task_buffer import TaskBufferNode

    rclpy.init(domain_id=ros_domain)
    buf = client = None
    try:
        buf = TaskBufferNode()
        client = rclpy.create_node("held_events_client")
        got = []
        client.create_subscription(String, topics.TASK_EVENTS, lambda m: got.append(decode("task_event", m.data)),
                                   topics.TOPICS[topics.TASK_EVENTS].qos)
        executor = SingleThreadedExecutor()
        executor.add_node(buf)
        executor.add_node(client)

        def spin_until(cond, what):
            wait_for(lambda: executor.spin_once(timeout_sec=0.05) or cond(), 300, what, poll_s=0.0)

        spin_until(lambda: buf.pubs["task_event"].pub.get_subscription_count() >= 1, "client never matched")
        buf.hold.max_s = 1e9  # the node's timer would release them after 50 ms: not before the stop here
        events = [{"task_id": f"t{k}", "event": "accepted", "stamp": 1.5 + k} for k in range(3)]
        assert buf.hold.route([("task_event", e) for e in events], deciding=True, now=buf._wall()) == []
        # held, not published: a marker sent on the same reliable writer arrives alone (the
        # writer keeps its order, so anything published before it would have come first)
        marker = {"task_id": "marker", "event": "accepted", "stamp": 0.5}
        buf.pubs["task_event"].publish(marker)
        spin_until(lambda: len(got) >= 1, "the marker never arrived")
        assert got == [marker]
        buf.on_shutdown()
        spin_until(lambda: len(got) == 4, "the held events never arrived")
        assert got == [marker] + events and not buf.hold.held
    finally:
        for node in (client, buf):
            if node is not None:
                node.destroy_node()
        rclpy.try_shutdown()
