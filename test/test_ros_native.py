"""The package as a ROS user meets it (issue 14), over real DDS on localhost.

Every test here starts real node processes (no mock of rclpy) on ROS_DOMAIN_ID from the
environment (run it under the shared DDS lock). What they hold:

- recorded runs (``dispatcher --lockstep --record``, several): the bag's task events are the
  run's, all of them (the summary's ``delivered`` and ``task_events``); the bag reads back
  with two independent readers (mcap, rosbags) and its metadata.yaml is rosbag2 version 9;
  /mrta/metrics carries exactly ``convert.METRICS_KEYS`` (= docs/topics.md); odometry frames
  follow REP 105; the per-robot namespace topics exist beside the /fleet/ ones;
  ``rejected_inputs`` equals the records on /mrta/errors; a clean run prints no warning;
- a graph composed by hand, node by node (each started alone with its documented
  parameters), with the planner started seconds after the rest: no stale selection (the
  start-up race), ``use_sim_time`` true on every node (read through the parameter services);
- every node started wrongly prints one line and exits 2.

The real-time SIGKILL of each node is in test_ros_realtime_kill.py (its own module, so that
no graph of this module is still up on the domain while it runs).
"""
import collections
import json
import os
import re
import subprocess
import sys
import time

import conftest
import pytest
import yaml
from conftest import new_domain_id, start_node, stop_processes

from mrta_msgs_py import convert, records, topics
from mrta_ros.core.scenario import generate_scenario

PY = sys.executable
DOMAIN = new_domain_id()  # this module's own id in the caller's block (conftest)
N_TASKS = 40
INJECT = "cancel:zz@10,fail:r9@20"  # two inputs the task buffer must reject (unknown task / robot)

pytestmark = pytest.mark.ros


def ros_env(tmp_path) -> dict:
    """This module's node environment (conftest.ros_env on its domain, logs under tmp_path)."""
    return conftest.ros_env(DOMAIN, tmp_path / "roslog")


@pytest.fixture(scope="module")
def scenario(tmp_path_factory):
    path = tmp_path_factory.mktemp("native") / "s40.json"
    generate_scenario(dist="gaussian", n_tasks=N_TASKS, n_robots=4, seed=11).save(str(path))
    return str(path)


def read_bag(bag_dir):
    """(messages by topic as (channel metadata, ros_msg)) with the mcap reader."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    name = os.path.basename(os.path.normpath(bag_dir))
    got = collections.defaultdict(list)
    with open(os.path.join(bag_dir, f"{name}_0.mcap"), "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, channel, _, ros_msg in reader.iter_decoded_messages():
            got[channel.topic].append(ros_msg)
    return got


@pytest.fixture(scope="module")
def recorded_runs(tmp_path_factory, scenario):
    """Three identical recorded lockstep runs, with the per-robot namespace topics on."""
    runs = []
    for k in range(3):
        tmp = tmp_path_factory.mktemp(f"rec{k}")
        bag, summary_file = tmp / f"bag{k}", tmp / "summary.json"
        proc = subprocess.run([PY, "-m", "mrta_ros.launch.dispatcher", "--scenario", scenario, "--policy", "bfo",
                               "--lockstep", "--record", str(bag), "--json", "--summary-file", str(summary_file),
                               "--robot-namespaces", "--inject", INJECT, "--timeout-s", "120"],
                              env=ros_env(tmp), capture_output=True, text=True, timeout=200)
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
        runs.append({"bag": str(bag), "stderr": proc.stderr, "last": json.loads(proc.stdout.strip().splitlines()[-1]),
                     "summary": json.loads(summary_file.read_text()), "msgs": read_bag(str(bag))})
    return runs


def test_the_bag_holds_every_task_event_of_the_run(recorded_runs):
    """Point 2: per run, the bag's task events are the summary's: every task delivered once,
    as many task-event records as the task buffer published."""
    for run in recorded_runs:
        events = [records.decode("task_event", m.data) for m in run["msgs"][topics.TASK_EVENTS]]
        delivered = collections.Counter(e["task_id"] for e in events if e["event"] == "delivered")
        s = run["summary"]
        assert s["delivered"] == N_TASKS and len(delivered) == N_TASKS and set(delivered.values()) == {1}
        assert len(events) == s["task_events"] > 0
        for kind in ("accepted", "assigned", "started", "picked_up"):
            assert sum(1 for e in events if e["event"] == kind) == N_TASKS, kind


def test_the_bag_is_rosbag2_v9_and_two_readers_agree(recorded_runs):
    """Point 8: metadata.yaml version 9 with offered_qos_profiles as a YAML list; the mcap
    reader and rosbags (its own rosbag2 reader) give the same messages."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    run = recorded_runs[0]
    info = yaml.safe_load(open(os.path.join(run["bag"], "metadata.yaml")).read())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["ros_distro"] == "jazzy"
    metas = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    events = metas[topics.TASK_EVENTS]["topic_metadata"]["offered_qos_profiles"]
    assert isinstance(events, list) and events[0]["reliability"] == "reliable"
    # as the graph reports a remote publisher: history and depth unknown (rosbag2 writes the same)
    assert events[0]["durability"] == "volatile" and events[0]["history"] in ("keep_last", "unknown")
    store = get_typestore(Stores.ROS2_JAZZY)
    got = collections.defaultdict(list)
    with Reader(run["bag"]) as reader:
        for conn, _, raw in reader.messages():
            got[conn.topic].append(store.deserialize_cdr(raw, conn.msgtype))
        qos_events = {c.topic: c for c in reader.connections}[topics.TASK_EVENTS].ext.offered_qos_profiles
    assert qos_events[0].depth == events[0]["depth"]
    assert set(got) == set(run["msgs"])
    for topic, msgs in run["msgs"].items():
        assert len(got[topic]) == len(msgs) == metas[topic]["message_count"], topic
    assert [m.data for m in got[topics.TASK_EVENTS]] == [m.data for m in run["msgs"][topics.TASK_EVENTS]]
    odom = topics.odom_topic("r0")
    assert [m.pose.pose.position.x for m in got[odom]] == [m.pose.pose.position.x for m in run["msgs"][odom]]


def test_metrics_keys_are_the_documented_ones(recorded_runs):
    """Point 7: every /mrta/metrics message of a live run has exactly convert.METRICS_KEYS,
    and docs/topics.md lists exactly those keys."""
    msgs = [m for run in recorded_runs for m in run["msgs"][topics.METRICS]]
    assert msgs  # a short lockstep run may publish none (metrics wait while an epoch is open)
    for msg in msgs:
        assert set(convert.metrics_values(msg)) == set(convert.METRICS_KEYS)
    docs = open(os.path.join(os.path.dirname(__file__), "..", "docs", "topics.md"), encoding="utf-8").read()
    section = docs[docs.index("### `/mrta/metrics`"):]
    section = section[:section.index("\n### ")]
    assert tuple(re.findall(r"^\| `(\w+)` \|", section, flags=re.M)) == convert.METRICS_KEYS


def test_odometry_frames_and_namespaced_topics(recorded_runs):
    """Points 9 and 11: odometry in <robot>/odom with child <robot>/base_link (REP 105), on
    /fleet/<robot>/odom and, with --robot-namespaces, on /<robot>/odom too; the battery on
    /<robot>/battery_state as on /fleet/<robot>/battery."""
    msgs = recorded_runs[0]["msgs"]
    for rid in ("r0", "r3"):
        for name in (topics.odom_topic(rid), topics.ns_odom_topic(rid)):
            assert msgs[name], name
            assert {(m.header.frame_id, m.child_frame_id) for m in msgs[name]} == {(f"{rid}/odom", f"{rid}/base_link")}
        fleet, ns = msgs[topics.odom_topic(rid)], msgs[topics.ns_odom_topic(rid)]
        common = min(len(fleet), len(ns))
        assert common > 5
        stamps = {(m.header.stamp.sec, m.header.stamp.nanosec): m.pose.pose.position.x for m in fleet}
        assert all(stamps.get((m.header.stamp.sec, m.header.stamp.nanosec), m.pose.pose.position.x)
                   == m.pose.pose.position.x for m in ns)
        batt = msgs[topics.ns_battery_topic(rid)]
        assert batt and {m.location for m in batt} == {rid}
    assert {m.header.frame_id for m in msgs[topics.POSES]} == {"map"}


def test_rejected_inputs_and_restarts_have_one_source(recorded_runs):
    """Point 5: the summary's rejected_inputs is the number of records on /mrta/errors (here
    the two injected bad inputs), the same on /mrta/summary and in --json; restarts 0."""
    for run in recorded_runs:
        errors = [records.decode("error", m.data) for m in run["msgs"][topics.ERRORS]]
        assert len(errors) == 2, [e["reason"] for e in errors]
        latched = [json.loads(m.data) for m in run["msgs"][topics.SUMMARY]]
        final = [s for s in latched if s.get("final")][-1]
        assert final["rejected_inputs"] == run["last"]["rejected_inputs"] == len(errors)
        # restarts: one figure, the task buffer's, the same on /mrta/summary and in --json
        assert "restarts_seen" not in final and final["restarts"] == run["last"]["restarts"] == 0


def test_a_clean_run_prints_no_warning(recorded_runs):
    """Point 10 (and make run): no [WARN] / [ERROR] line and no stale selection on stderr."""
    for run in recorded_runs:
        bad = [line for line in run["stderr"].splitlines()
               if "[WARN]" in line or "[ERROR]" in line or "stale selection" in line]
        # the two injected rejections are the only warnings the dispatcher may echo
        assert all("unknown task 'zz'" in line or "unknown robot 'r9'" in line for line in bad), bad


def test_a_late_recorder_still_gets_the_odometry_from_the_first_state(tmp_path, scenario):
    """Point 2 / 9, the cause of a bag without /fleet/<id>/odom: fleet_sim publishes odometry
    only to matched subscribers, and a short lockstep run could be over before it had
    discovered the recorder's subscriptions. With wait_for_recorder (the dispatcher's --record)
    time stands until the recorder has subscribed to every topic fleet_sim publishes: here the
    recorder starts 4 s after the rest of a lockstep graph is up, and the bag still has every robot's
    odometry from t=0, and every task event."""
    env = ros_env(tmp_path)
    names = ("fleet_sim", "task_buffer", "planner", "executor", "recorder")
    logs = {n: open(tmp_path / f"{n}.log", "wb") for n in names}
    procs = {}
    probe = Probe()
    try:
        procs["fleet_sim"] = start_node("sim_node.node", f"scenario:={scenario}", "wait_for_recorder:=true",
                                        env=env, log=logs["fleet_sim"])
        procs["task_buffer"] = start_node("mrta_ros.nodes.task_buffer", f"scenario:={scenario}",
                                          "wait_for_recorder:=true", env=env, log=logs["task_buffer"])
        procs["planner"] = start_node("mrta_ros.nodes.planner", "policy:=bfo", env=env, log=logs["planner"])
        procs["executor"] = start_node("mrta_ros.nodes.executor", "policy:=bfo", env=env, log=logs["executor"])
        deadline = time.monotonic() + 180
        while not {"fleet_sim", "task_buffer", "planner", "executor"} <= set(probe.node.get_node_names()):
            assert time.monotonic() < deadline, "the four nodes did not come up"
            probe.spin(0.1)
        probe.spin(4.0)  # without the gate, the whole lockstep run is over in about 2.5 s
        procs["recorder"] = start_node("mrta_ros.nodes.recorder", f"output_dir:={tmp_path / 'bag'}",
                                       "robot_ids:=['r0','r1','r2','r3']", env=env, log=logs["recorder"])
        deadline = time.monotonic() + 180
        while not any(s.get("final") for s in probe.summaries):
            for name, p in procs.items():
                assert p.poll() is None, f"{name} exited:\n" + (tmp_path / f"{name}.log").read_text()[-2000:]
            assert time.monotonic() < deadline, "no final summary"
            probe.spin(0.1)
    finally:
        # the recorder last: it drains what the others published
        stop_processes([procs.get(name) for name in names], logs.values(), one_by_one=True)
        probe.close()
    msgs = read_bag(str(tmp_path / "bag"))
    states = [json.loads(m.data)["stamp"] for m in msgs[topics.FLEET_STATE]]
    assert states and states[0] == 0.0
    for rid in ("r0", "r1", "r2", "r3"):
        odom = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in msgs[topics.odom_topic(rid)]]
        assert odom and odom[0] == 0.0, (rid, odom[:3])
    events = [records.decode("task_event", m.data) for m in msgs[topics.TASK_EVENTS]]
    assert sum(1 for e in events if e["event"] == "delivered") == N_TASKS


# --- a graph composed by hand -----------------------------------------------------------------
class Probe:
    """A test node: collects /mrta/errors and /mrta/summary, reads and sets parameters."""

    def __init__(self):
        import rclpy
        from rclpy.node import Node
        from std_msgs.msg import String

        self.rclpy = rclpy
        self.ctx = rclpy.context.Context()
        rclpy.init(context=self.ctx, domain_id=DOMAIN)
        self.node = Node("native_probe", context=self.ctx)
        self.errors, self.summaries = [], []
        self.node.create_subscription(String, topics.ERRORS, lambda m: self.errors.append(json.loads(m.data)),
                                      topics.TOPICS[topics.ERRORS].qos)
        self.node.create_subscription(String, topics.SUMMARY, lambda m: self.summaries.append(json.loads(m.data)),
                                      topics.TOPICS[topics.SUMMARY].qos)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)

    def spin(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.05)

    def call(self, node_name, srv_type, srv, request, timeout_s=20.0):
        client = self.node.create_client(srv_type, f"/{node_name}/{srv}")
        try:
            deadline = time.monotonic() + timeout_s
            while not client.wait_for_service(timeout_sec=0.1):
                self.spin(0.05)
                assert time.monotonic() < deadline, f"no service /{node_name}/{srv}"
            future = client.call_async(request)
            while not future.done():
                self.spin(0.05)
                assert time.monotonic() < deadline, f"/{node_name}/{srv} did not answer"
            return future.result()
        finally:
            self.node.destroy_client(client)

    def get(self, node_name, names):
        from rcl_interfaces.srv import GetParameters

        res = self.call(node_name, GetParameters, "get_parameters", GetParameters.Request(names=list(names)))
        from rclpy.parameter import parameter_value_to_python

        return {n: parameter_value_to_python(v) for n, v in zip(names, res.values, strict=True)}

    def describe(self, node_name, names):
        from rcl_interfaces.srv import DescribeParameters

        res = self.call(node_name, DescribeParameters, "describe_parameters",
                        DescribeParameters.Request(names=list(names)))
        return {d.name: d for d in res.descriptors}

    def set(self, node_name, name, value):
        """(successful, reason) of a SetParameters call for one parameter."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        res = self.call(node_name, SetParameters, "set_parameters",
                        SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()]))
        return res.results[0].successful, res.results[0].reason

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.ctx)


GRAPH_NODES = ("fleet_sim", "task_buffer", "planner", "executor", "recorder")


@pytest.fixture(scope="module")
def hand_graph(tmp_path_factory, scenario):
    """fleet_sim, task_buffer (retry_s 0.2 s), executor and recorder started alone; the
    planner 3 s later. Real time, rtf 20, requests kept open (the graph stays up)."""
    tmp = tmp_path_factory.mktemp("hand")
    env = ros_env(tmp)
    logs = {n: open(tmp / f"{n}.log", "wb") for n in GRAPH_NODES}
    procs = {}
    probe = Probe()
    try:
        procs["recorder"] = start_node("mrta_ros.nodes.recorder", f"output_dir:={tmp / 'bag'}", "robot_ids:=['r0']",
                                       env=env, log=logs["recorder"])
        procs["fleet_sim"] = start_node("sim_node.node", f"scenario:={scenario}", "lockstep:=false", "rtf:=20.0",
                                        env=env, log=logs["fleet_sim"])
        procs["task_buffer"] = start_node("mrta_ros.nodes.task_buffer", f"scenario:={scenario}", "lockstep:=false",
                                          "expect_requests:=true", "retry_s:=0.2", env=env, log=logs["task_buffer"])
        procs["executor"] = start_node("mrta_ros.nodes.executor", "policy:=bfo", env=env, log=logs["executor"])
        probe.spin(3.0)
        procs["planner"] = start_node("mrta_ros.nodes.planner", "policy:=bfo", env=env, log=logs["planner"])
        yield {"probe": probe, "procs": procs, "tmp": tmp}
    finally:
        stop_processes(procs.values(), logs.values(), timeout_s=20.0)
        probe.close()


def _wait_delivered(probe, procs, tmp, n, timeout_s=120.0):
    from diagnostic_msgs.msg import DiagnosticArray

    seen = {}
    sub = probe.node.create_subscription(DiagnosticArray, topics.METRICS,
                                         lambda m: seen.update(convert.metrics_values(m)),
                                         topics.TOPICS[topics.METRICS].qos)
    try:
        deadline = time.monotonic() + timeout_s
        while seen.get("delivered", 0) < n:
            for name, p in procs.items():
                assert p.poll() is None, f"{name} exited {p.returncode}:\n" + (tmp / f"{name}.log").read_text()[-2000:]
            assert time.monotonic() < deadline, f"delivered {seen.get('delivered')} of {n}"
            probe.spin(0.1)
    finally:
        probe.node.destroy_subscription(sub)
    return seen


def test_a_graph_composed_node_by_node_runs_without_the_start_up_race(hand_graph):
    """Points 6 and 10: each node started alone with its documented parameters makes a working
    graph; the planner coming 3 s late (15 retry periods) gives no stale selection: a
    look-ahead still waiting for its subscribers is not repeated."""
    probe, procs, tmp = hand_graph["probe"], hand_graph["procs"], hand_graph["tmp"]
    _wait_delivered(probe, procs, tmp, N_TASKS)
    assert not [e for e in probe.errors if "stale selection" in e["reason"]], probe.errors
    assert probe.errors == [], probe.errors
    text = (tmp / "task_buffer.log").read_text()
    assert "stale selection" not in text


def test_every_node_uses_sim_time(hand_graph):
    """Point 3: use_sim_time reads true on every node, through its parameter service."""
    probe = hand_graph["probe"]
    for name in GRAPH_NODES:
        assert probe.get(name, ["use_sim_time"]) == {"use_sim_time": True}, name


def test_parameters_are_described_ranged_and_refused_with_a_reason(hand_graph):
    """Point 4: every parameter of every node has its description and constraint and the
    read_only flag of NODE_SPECS (DescribeParameters); a set out of range, of a choice not
    offered, or of a read-only parameter is refused with the reason and changes nothing."""
    from mrta_ros.runtime.params import NODE_PARAMETERS, NODE_SPECS

    probe = hand_graph["probe"]
    for name in GRAPH_NODES:
        got = probe.describe(name, list(NODE_PARAMETERS[name]))
        for key, spec in NODE_SPECS[name].items():
            d = got[key]
            assert d.description == spec.description and d.read_only == (not spec.live), (name, key)
            if spec.choices:
                assert d.additional_constraints == "one of: " + ", ".join(spec.choices)
            if spec.low is not None:
                r = (d.floating_point_range or d.integer_range)[0]
                assert (r.from_value, r.to_value) == (spec.low, spec.high), (name, key)
    ok, reason = probe.set("planner", "policy", "bogus")
    assert not ok and "'bogus' is not one of" in reason
    assert probe.get("planner", ["policy"]) == {"policy": "bfo"}  # "bogus" does not read back
    ok, reason = probe.set("fleet_sim", "rtf", -1.0)
    assert not ok and reason
    ok, reason = probe.set("fleet_sim", "scenario", "/elsewhere.json")
    assert not ok and "read-only" in reason
    ok, reason = probe.set("task_buffer", "lockstep", True)
    assert not ok and "read-only" in reason
    ok, reason = probe.set("fleet_sim", "rtf", "fast")
    assert not ok and reason  # wrong type
    assert probe.get("fleet_sim", ["rtf"]) == {"rtf": 20.0}


def _sim_rate(probe, wall_s=3.0):
    """Sim seconds per wall second on /clock over ``wall_s``."""
    from rosgraph_msgs.msg import Clock

    stamps = []
    sub = probe.node.create_subscription(Clock, topics.CLOCK, lambda m: stamps.append(
        (time.monotonic(), m.clock.sec + 1e-9 * m.clock.nanosec)), topics.TOPICS[topics.CLOCK].qos)
    try:
        probe.spin(wall_s)
    finally:
        probe.node.destroy_subscription(sub)
    (w0, t0), (w1, t1) = stamps[0], stamps[-1]
    return (t1 - t0) / (w1 - w0)


def test_live_parameters_take_effect(hand_graph):
    """Point 4: rtf set live changes the simulator's speed (the /clock rate doubles: a ratio
    within this run); policy set live makes the next decisions with it; a learned policy
    whose checkpoint cannot be loaded falls back to fallback_policy, as at start-up."""
    from std_msgs.msg import String

    probe, tmp = hand_graph["probe"], hand_graph["tmp"]
    before = _sim_rate(probe)
    assert probe.set("fleet_sim", "rtf", 40.0) == (True, "")
    after = _sim_rate(probe)
    assert 1.5 < after / before < 2.5, (before, after)
    assert probe.get("fleet_sim", ["rtf"]) == {"rtf": 40.0}

    picked = []
    probe.node.create_subscription(String, topics.PLANNER_SELECTION, lambda m: picked.append(json.loads(m.data)),
                                   topics.TOPICS[topics.PLANNER_SELECTION].qos)
    req = probe.node.create_publisher(String, topics.TASK_REQUESTS, topics.TOPICS[topics.TASK_REQUESTS].qos)

    def decide(task_id):
        while req.get_subscription_count() < 1:
            probe.spin(0.05)
        req.publish(String(data=json.dumps({"id": task_id, "origin": [2.0, 3.0], "destination": [9.0, 8.0]})))
        deadline = time.monotonic() + 30
        while not any(p["task_id"] == task_id for p in picked):
            assert time.monotonic() < deadline, f"no decision for {task_id}"
            probe.spin(0.05)
        return next(p for p in picked if p["task_id"] == task_id)["policy"]

    assert probe.set("planner", "policy", "fifo") == (True, "")
    assert decide("live-1") == "fifo"
    bad = tmp / "broken.pt"
    bad.write_bytes(b"not a checkpoint")
    assert probe.set("planner", "checkpoint", str(bad))[0]
    assert probe.set("planner", "policy", "mrtagent")[0]
    assert decide("live-2") == "bfo"  # fallback_policy, and said so in the log
    log = (tmp / "planner.log").read_text(errors="replace")
    assert "cannot load policy 'mrtagent'" in log and "using fallback_policy 'bfo' instead" in log


@pytest.mark.parametrize("module,params,says", [
    ("sim_node.node", [], "fleet_sim: error: parameter 'scenario' (robots and docks) is required"),
    ("sim_node.node", ["scenario:=/nonexistent.json"], "fleet_sim: error: "),
    ("mrta_ros.nodes.task_buffer", ["inject:=explode:r1@3"], "task_buffer: error: parameter 'inject'"),
    ("mrta_ros.nodes.task_buffer", ["lockstep:=maybe"], "task_buffer: error: "),
    ("mrta_ros.nodes.planner", ["executor:=threaded"], "planner: error: parameter 'executor'"),
    ("mrta_ros.nodes.executor", ["model_config:=/nonexistent.yaml"], "executor: error: "),
    ("mrta_ros.nodes.recorder", ["compression:=gzip"], "recorder: error: parameter 'compression': 'gzip'"),
    ("mrta_ros.nodes.planner", ["policy:=bogus"], "planner: error: parameter 'policy': 'bogus' is not one of"),
    ("sim_node.node", ["rtf:=-1.0"], "fleet_sim: error: "),
])
def test_a_node_started_wrongly_says_why_in_one_line_and_exits_2(tmp_path, module, params, says):
    """Point 6: one line on stderr naming what is wrong, no traceback, exit status 2."""
    cmd = [PY, "-m", module, "--ros-args"] + [a for p in params for a in ("-p", p)]
    proc = subprocess.run(cmd, env=ros_env(tmp_path), capture_output=True, text=True, timeout=90, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if ": error: " in line]
    assert len(lines) == 1 and lines[0].startswith(says), proc.stderr
