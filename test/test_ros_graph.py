"""Integration: the real node processes over real DDS on localhost (no mocks of rclpy).

(a) lockstep: the graph's assignments and cost equal run_episode(..., motion="lqr_apf");
(b) a task request from outside is accepted, assigned and delivered; a malformed one
    yields an error record and changes nothing;
(c) ament_index finds the package share directory, config and executables;
(d) the dispatcher's --json last line has the documented keys.

Each test uses its own ROS_DOMAIN_ID (21..29, 71..74). Run against the installed package
(``make setup``, then from test/).
"""
import json
import os
import subprocess
import sys
import time

import pytest
from conftest import live_processes

from mrta_ros.core.config import load_model_config
from mrta_ros.core.evaluate import SUMMARY_KEYS, run_episode
from mrta_ros.core.registry import make_policy
from mrta_ros.core.scenario import generate_scenario, load_scenario, scenario_from_dict

pytestmark = pytest.mark.ros

PY = sys.executable


def ros_env(domain: int) -> dict:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("ROS_LOG_DIR", os.path.join(os.environ.get("TMPDIR", "/tmp"), "mrta_ros_test_logs"))
    return env


@pytest.fixture(scope="module")
def small_scenario(tmp_path_factory):
    path = tmp_path_factory.mktemp("graph") / "s30.json"
    generate_scenario(dist="gaussian", n_tasks=30, n_robots=4, seed=7).save(str(path))
    return str(path)


def _mrtagent_available() -> bool:
    try:
        make_policy("mrtagent")
        return True
    except Exception:  # noqa: BLE001 - no torch or no checkpoint: skip that case
        return False


def run_dispatcher(tmp_path, scenario, policy, domain, *extra):
    summary_file = tmp_path / f"summary_{policy}.json"
    proc = subprocess.run([PY, "-m", "mrta_ros.launch.dispatcher", "--scenario", scenario, "--policy", policy,
                           "--lockstep", "--json", "--summary-file", str(summary_file), "--timeout-s", "100",
                           *extra],
                          env=ros_env(domain), capture_output=True, text=True, timeout=150)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    last = json.loads(proc.stdout.strip().splitlines()[-1])
    return last, json.loads(summary_file.read_text())


@pytest.mark.parametrize("policy,domain", [("fifo", 21), ("bfo", 22), ("mrtagent", 23), ("plan", 24)])
def test_lockstep_graph_equals_offline(tmp_path, small_scenario, policy, domain):
    if policy == "mrtagent" and not _mrtagent_available():
        pytest.skip("no loadable mrtagent checkpoint shipped")
    offline = run_episode(load_scenario(small_scenario), make_policy(policy), load_model_config(),
                          motion="lqr_apf")
    if policy == "plan":  # the planner really plans here: it departs from BFO
        bfo = run_episode(load_scenario(small_scenario), make_policy("bfo"), load_model_config(),
                          motion="lqr_apf")
        assert offline["assignments"] != bfo["assignments"]
    last, full = run_dispatcher(tmp_path, small_scenario, policy, domain)
    assert [tuple(a) for a in full["assignments"]] == [tuple(a) for a in offline["assignments"]]
    for key in ("cost", "trto", "ttgt", "delivered", "makespan", "charges", "distance", "wait_mean",
                "collisions"):
        assert full[key] == offline[key], key
    assert last["cost"] == offline["cost"] and last["policy"] == offline["policy"]
    # (d) the --json line: every key of `mrta evaluate --json`, plus the latencies
    expected = set(offline) - {"assignments"} | {"latency_p50_ms", "latency_p99_ms"}
    assert expected <= set(last), sorted(expected - set(last))
    assert set(SUMMARY_KEYS) <= set(last)
    assert last["latency_p99_ms"] >= last["latency_p50_ms"] > 0


def test_lockstep_graph_equals_offline_with_the_events_executor(tmp_path, small_scenario):
    """The nodes' opt-in executor (``executor:=events``, rclpy's EventsExecutor) gives the same run."""
    offline = run_episode(load_scenario(small_scenario), make_policy("bfo"), load_model_config(),
                          motion="lqr_apf")
    last, full = run_dispatcher(tmp_path, small_scenario, "bfo", 47, "--executor", "events")
    assert [tuple(a) for a in full["assignments"]] == [tuple(a) for a in offline["assignments"]]
    assert full["cost"] == offline["cost"]


@pytest.mark.parametrize("executor,domain", [("single_threaded", 49), ("events", 50)])
def test_composed_lockstep_equals_offline(tmp_path, small_scenario, executor, domain):
    """--compose: task_buffer, planner and executor as nodes of one process, on one executor."""
    offline = run_episode(load_scenario(small_scenario), make_policy("bfo"), load_model_config(),
                          motion="lqr_apf")
    record = tmp_path / "rec"
    last, full = run_dispatcher(tmp_path, small_scenario, "bfo", domain, "--compose", "--executor", executor,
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


def test_a_bad_executor_parameter_is_a_clear_error(tmp_path):
    proc = subprocess.run([PY, "-m", "mrta_ros.nodes.planner", "--ros-args", "-p", "policy:=bfo",
                           "-p", "executor:=threaded"], env=ros_env(48), capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode != 0
    assert "parameter 'executor': 'threaded' is not one of single_threaded, events" in proc.stderr


def test_external_task_request_is_served_and_bad_ones_change_nothing(tmp_path):
    import rclpy
    from std_msgs.msg import String

    from mrta_msgs_py import topics
    from mrta_msgs_py.records import decode
    from mrta_ros.launch.dispatcher import Child, stop_children

    domain = 24
    doc = {"floor": [20, 20], "robots": [{"id": "r0", "x": 2.0, "y": 2.0, "soc": 1.0},
                                         {"id": "r1", "x": 15.0, "y": 15.0, "soc": 1.0}],
           "docks": [{"id": "d0", "x": 0.0, "y": 0.0}], "tasks": []}
    scenario_from_dict(doc)
    world = tmp_path / "world.json"
    world.write_text(json.dumps(doc))
    env = ros_env(domain)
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
    node.create_subscription(String, topics.TASK_EVENTS, lambda m: events.append(decode("task_event", m.data)),
                             spec[topics.TASK_EVENTS].qos)
    node.create_subscription(String, topics.ERRORS, lambda m: errors.append(decode("error", m.data)),
                             spec[topics.ERRORS].qos)
    pub = node.create_publisher(String, topics.TASK_REQUESTS, spec[topics.TASK_REQUESTS].qos)

    def spin_until(cond, timeout_s):
        deadline = time.monotonic() + timeout_s
        while not cond() and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
            for c in children:
                assert c.proc.poll() is None, f"a node died: {c.name}\n{c.tail()}"
        return cond()

    try:
        assert spin_until(lambda: pub.get_subscription_count() >= 1 and
                          node.count_publishers(topics.TASK_EVENTS) >= 1, 60), "task_buffer never subscribed"
        spin_until(lambda: False, 1.0)  # let the buffer finish its first handshake
        pub.publish(String(data='{"id": "bad", "origin": [1, 2]}'))  # no destination
        pub.publish(String(data='{"id": "far", "origin": [1, 2], "destination": [300, 4]}'))  # off the floor
        pub.publish(String(data='{"id": "good", "origin": [5.0, 5.0], "destination": [12.0, 9.0]}'))
        delivered = lambda: any(e["task_id"] == "good" and e["event"] == "delivered" for e in events)  # noqa: E731
        assert spin_until(delivered, 60), [e["event"] for e in events]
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


def test_ament_index_finds_share_config_and_executables():
    from ament_index_python.packages import get_package_prefix, get_package_share_directory

    prefix = sys.prefix
    env_path = os.environ.get("AMENT_PREFIX_PATH", "")
    os.environ["AMENT_PREFIX_PATH"] = prefix + (os.pathsep + env_path if env_path else "")
    try:
        share = get_package_share_directory("mrta_ros")
        assert os.path.isfile(os.path.join(share, "package.xml"))
        for name in ("model.yaml", "task_buffer.yaml", "planner.yaml", "executor.yaml", "fleet_sim.yaml",
                     "dispatcher.yaml"):
            assert os.path.isfile(os.path.join(share, "config", name)), name
        lib = os.path.join(get_package_prefix("mrta_ros"), "lib", "mrta_ros")
        for exe in ("dispatcher", "task_buffer", "planner", "executor", "recorder", "fleet_sim"):
            path = os.path.join(lib, exe)
            assert os.path.isfile(path) and os.access(path, os.X_OK), path
    finally:
        os.environ["AMENT_PREFIX_PATH"] = env_path


def _started_by(pid: int) -> list:
    """Live processes that ``pid`` started through dispatcher.Child (MRTA_PARENT_PID)."""
    return live_processes(f"MRTA_PARENT_PID={pid}")


def _wait(cond, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < deadline:
        time.sleep(0.2)
    return cond()


def _running_dispatcher(small_scenario, domain):
    """A dispatcher in real time (rtf 1: it would run for minutes) once its four nodes are up."""
    proc = subprocess.Popen([PY, "-m", "mrta_ros.launch.dispatcher", "--scenario", small_scenario, "--policy",
                             "bfo", "--rtf", "1"], env=ros_env(domain), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert _wait(lambda: len(_started_by(proc.pid)) == 4 or proc.poll() is not None, 60), \
        f"the dispatcher did not start its four nodes: {_started_by(proc.pid)}"
    assert proc.poll() is None, proc.communicate()[1][-2000:]
    time.sleep(3.0)  # the nodes are past start-up and running the graph
    return proc


@pytest.mark.parametrize("sig,domain", [("SIGTERM", 71), ("SIGHUP", 73)])
@pytest.mark.slow
def test_sigterm_or_sighup_to_the_dispatcher_stops_the_whole_graph(small_scenario, sig, domain):
    # what kill, systemctl stop and docker stop send (SIGHUP: the terminal went away); before,
    # the dispatcher died at once and its nodes ran on
    import signal

    proc = _running_dispatcher(small_scenario, domain)
    nodes = _started_by(proc.pid)
    try:
        proc.send_signal(getattr(signal, sig))
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 128 + getattr(signal, sig), err[-2000:]
        assert f"interrupted ({sig})" in err
        assert "had to be killed" not in err, err[-2000:]  # each node stopped on its SIGINT
        assert _wait(lambda: not _started_by(proc.pid), 5), f"nodes left running: {_started_by(proc.pid)}"
    finally:
        for pid in _started_by(proc.pid):
            os.kill(pid, signal.SIGKILL)
        if proc.poll() is None:
            proc.kill()
    assert len(nodes) == 4


@pytest.mark.slow
def test_a_killed_dispatcher_leaves_no_node_running(small_scenario):
    # nobody is left to stop the nodes: each asked the kernel for a SIGINT when its parent dies
    import signal

    proc = _running_dispatcher(small_scenario, 72)
    try:
        proc.kill()
        proc.communicate(timeout=30)
        assert _wait(lambda: not _started_by(proc.pid), 30), f"nodes left running: {_started_by(proc.pid)}"
    finally:
        for pid in _started_by(proc.pid):
            os.kill(pid, signal.SIGKILL)


def test_task_events_held_back_when_the_node_stops_are_published():
    # an epoch still open at the stop: what HoldBack held goes out in on_shutdown, which
    # common.run_node calls after the spin loop, while the context is still valid
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String

    from mrta_msgs_py import topics
    from mrta_msgs_py.records import decode
    from mrta_ros.nodes.task_buffer import TaskBufferNode

    os.environ.setdefault("ROS_LOG_DIR", ros_env(74)["ROS_LOG_DIR"])
    rclpy.init(domain_id=74)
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

        def spin_until(cond, timeout_s):
            deadline = time.monotonic() + timeout_s
            while not cond() and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
            return cond()

        assert spin_until(lambda: buf.pubs["task_event"].pub.get_subscription_count() >= 1, 30)
        buf.hold.max_s = 1e9  # the node's timer would release them after 50 ms: not before the stop here
        events = [{"task_id": f"t{k}", "event": "accepted", "stamp": 1.5 + k} for k in range(3)]
        assert buf.hold.route([("task_event", e) for e in events], deciding=True, now=buf._wall()) == []
        assert spin_until(lambda: False, 0.3) is False and got == []  # held, not published
        buf.on_shutdown()
        assert spin_until(lambda: len(got) == 3, 10), got
        assert got == events and not buf.hold.held
    finally:
        for node in (client, buf):
            if node is not None:
                node.destroy_node()
        rclpy.try_shutdown()
