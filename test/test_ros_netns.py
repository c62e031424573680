"""Many hosts on one machine: the graph split over network namespaces joined by veth pairs.

Topology (made here, removed in a ``finally`` even when a test fails)::

    fleet  (fleet_sim)                         10.216.0.1/24 --veth--+
    core   (task_buffer, planner, executor,    10.216.0.2/24 --veth--+-- bridge, in namespace "sw"
            and this test's watcher)                                 |
    record (recorder)                          10.216.0.3/24 --veth--+

Every address lives only inside these namespaces (none in the machine's own namespace, so no
packet of these tests can leave them). DDS: Fast DDS limited to UDPv4
(``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``: with shared memory on, processes on one machine bypass
the link and the test would prove nothing), discovery by multicast over the bridge
(``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET``; Fast DDS picks the interface itself, no route), as
docs/deployment.md describes for real hosts.

(a) a talker in one namespace reaches a listener in another, and nothing arrives while the
    talker's link is down (so the link, not shared memory, carries it); the same with
    ROS_STATIC_PEERS (unicast discovery) under the LOCALHOST range, which alone finds nothing;
(b) a lockstep run across the three namespaces equals offline evaluation (run_episode with
    motion lqr_apf), though the fleet's link is cut mid-run (``ip link set ... down``, 4 s,
    then up): the run stalls while it is down and then completes with nothing lost; the
    recorder's bag holds every assignment and delivery.

Needs root (``ip netns``); skipped with the reason where namespaces cannot be made.
"""
import json
import os
import shutil
import subprocess
import sys
import time

import pytest
from conftest import new_domain_id

from mrta_ros.core.config import config_dir, load_model_config
from mrta_ros.core.evaluate import run_episode
from mrta_ros.core.registry import make_policy
from mrta_ros.core.scenario import generate_scenario, load_scenario

pytestmark = pytest.mark.ros

PY = sys.executable
HERE = os.path.dirname(os.path.abspath(__file__))
SUBNET = "10.216.0"
DOMAIN = new_domain_id()  # inside its own namespaces, but never a domain another test or run uses


def _ip(*args, check=True):
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30, check=check)


class Hosts:
    """Network namespaces ``name -> 10.216.0.k`` on one bridge; ``remove()`` undoes all of it."""

    def __init__(self, names):
        tag = f"{os.getpid() % 100000}"
        self.sw = f"mrta{tag}sw"
        self.ns = {n: f"mrta{tag}{n}" for n in names}
        self.veth = {n: f"v{tag}h{k}" for k, n in enumerate(names)}
        self.made = []
        try:
            self._add(self.sw)
            self._in(self.sw, "link", "add", "br0", "type", "bridge")
            self._in(self.sw, "link", "set", "br0", "up")
            for k, n in enumerate(names):
                ns, dev, peer = self.ns[n], self.veth[n], f"v{tag}s{k}"
                self._add(ns)
                _ip("link", "add", dev, "type", "veth", "peer", "name", peer)
                _ip("link", "set", dev, "netns", ns)
                _ip("link", "set", peer, "netns", self.sw)
                self._in(self.sw, "link", "set", peer, "master", "br0", "up")
                self._in(ns, "link", "set", "lo", "up")
                self._in(ns, "addr", "add", f"{SUBNET}.{k + 1}/24", "dev", dev)
                self.link(n, up=True)
        except BaseException:
            self.remove()
            raise

    def _add(self, ns):
        _ip("netns", "add", ns)
        self.made.append(ns)

    def _in(self, ns, *args, check=True):
        return _ip("-n", ns, *args, check=check)

    def link(self, name, *, up: bool) -> None:
        """Bring host ``name``'s link up or cut it."""
        self._in(self.ns[name], "link", "set", self.veth[name], "up" if up else "down")

    def popen(self, name, cmd, env, log_path):
        log = open(log_path, "wb")
        proc = subprocess.Popen(["ip", "netns", "exec", self.ns[name], *cmd], env=env, stdout=log,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
        proc.log_path = log_path
        proc.log = log
        return proc

    def remove(self) -> None:
        for ns in reversed(self.made):  # processes left inside: only ours can be there
            pids = self._pids(ns)
            for pid in pids:
                try:
                    os.kill(pid, 9)
                except ProcessLookupError:
                    pass
            _ip("netns", "del", ns, check=False)
        self.made = []

    @staticmethod
    def _pids(ns):
        p = _ip("netns", "pids", ns, check=False)
        return [int(x) for x in p.stdout.split()] if p.returncode == 0 else []


def _why_no_namespaces():
    if shutil.which("ip") is None:
        return "the ip tool (iproute2) is not installed"
    if os.geteuid() != 0:
        return "network namespaces need root (ip netns add)"
    probe = f"mrta{os.getpid() % 100000}probe"
    p = _ip("netns", "add", probe, check=False)
    if p.returncode != 0:
        return f"cannot create a network namespace here: {p.stderr.strip()}"
    _ip("netns", "del", probe, check=False)
    return None


@pytest.fixture
def hosts(request):
    reason = _why_no_namespaces()
    if reason:
        pytest.skip(reason)
    h = Hosts(request.param)
    try:
        yield h
    finally:
        h.remove()
        assert not any(ns in _ip("netns", "list").stdout for ns in list(h.ns.values()) + [h.sw])


def dds_env(tmp_path) -> dict:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(DOMAIN), ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET",
               FASTDDS_BUILTIN_TRANSPORTS="UDPv4", ROS_LOG_DIR=str(tmp_path / "ros_log"),
               PYTHONUNBUFFERED="1")
    env.pop("ROS_STATIC_PEERS", None)
    return env


def stop(procs, timeout_s=10.0):
    for sig in (2, 15, 9):
        alive = [p for p in procs if p.poll() is None]
        for p in alive:
            p.send_signal(sig)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and any(p.poll() is None for p in alive):
            time.sleep(0.05)
    for p in procs:
        p.log.close()


def tail(proc, n=20):
    with open(proc.log_path, "rb") as f:
        return "\n".join(f.read().decode("utf-8", "replace").splitlines()[-n:])


TALK = """
import sys, time, rclpy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node(sys.argv[1])
if sys.argv[1] == "talker":
    pub = node.create_publisher(String, "netns_chatter", 10)
    for i in range(int(float(sys.argv[2]) / 0.1)):
        pub.publish(String(data=f"hello {i}"))
        rclpy.spin_once(node, timeout_sec=0.1)
else:
    got = []
    node.create_subscription(String, "netns_chatter", lambda m: got.append(m.data), 10)
    deadline = time.monotonic() + float(sys.argv[2])
    while time.monotonic() < deadline and len(got) < 5:
        rclpy.spin_once(node, timeout_sec=0.1)
    print("received", len(got), flush=True)
rclpy.shutdown()
"""


def _talk(hosts, tmp_path, seconds, static_peers=None):
    script = tmp_path / "talk.py"
    script.write_text(TALK)
    env = dds_env(tmp_path)
    env_a, env_b = env, env
    if static_peers is not None:  # LOCALHOST range: other hosts only through their static peer address
        env_a = dict(env, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
        env_b = dict(env, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
        if static_peers:
            env_a["ROS_STATIC_PEERS"], env_b["ROS_STATIC_PEERS"] = f"{SUBNET}.2", f"{SUBNET}.1"
    talker = hosts.popen("a", [PY, str(script), "talker", str(seconds)], env_a, str(tmp_path / "talker.log"))
    listener = hosts.popen("b", [PY, str(script), "listener", str(seconds)], env_b, str(tmp_path / "listener.log"))
    try:
        listener.wait(timeout=seconds + 60)
        talker.wait(timeout=seconds + 60)
    finally:
        stop([talker, listener])
    return int(open(listener.log_path).read().split("received")[-1].split()[0])


@pytest.mark.parametrize("hosts", [("a", "b")], indirect=True)
def test_talker_and_listener_in_two_namespaces(hosts, tmp_path):
    assert _talk(hosts, tmp_path, 20.0) == 5
    hosts.link("a", up=False)  # the talker's host cut off: no other path (no shared memory)
    assert _talk(hosts, tmp_path, 5.0) == 0


@pytest.mark.parametrize("hosts", [("a", "b")], indirect=True)
def test_static_peers_without_multicast(hosts, tmp_path):
    """The other documented discovery: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, which alone
    finds no other host, plus ROS_STATIC_PEERS naming the other host's address (unicast)."""
    assert _talk(hosts, tmp_path, 5.0, static_peers=False) == 0
    assert _talk(hosts, tmp_path, 20.0, static_peers=True) == 5


def _node_cmd(name, module, params):
    files = os.path.join(config_dir(), f"{name}.yaml")
    extra = ["--params-file", files] if os.path.isfile(files) else []
    return [PY, "-m", module, "--ros-args", *extra, *params]


def _wait_file(path, procs, timeout_s, what, cond=lambda doc: True):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for p in procs:
            assert p.poll() is None, f"{p.args[3:6]} exited with {p.returncode}:\n{tail(p)}"
        try:
            with open(path) as f:
                doc = json.load(f)
            if cond(doc):
                return doc
        except (OSError, ValueError):
            pass
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.mark.parametrize("hosts", [("fleet", "core", "record")], indirect=True)
def test_lockstep_across_namespaces_equals_offline_through_a_link_cut(hosts, tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    # long enough that the cut lands mid-run on a fast machine too (40 tasks could finish in
    # 1.5 s, between two 0.25 s metrics samples, and the cut never happened)
    n_tasks = 200
    scenario = str(tmp_path / "s.json")
    sc = generate_scenario(dist="gaussian", n_tasks=n_tasks, n_robots=4, seed=7)
    sc.save(scenario)
    offline = run_episode(load_scenario(scenario), make_policy("bfo"), load_model_config(), motion="lqr_apf")
    env = dds_env(tmp_path)
    out, bag = tmp_path / "watch", tmp_path / "bag"
    out.mkdir()
    procs = []
    try:
        procs.append(hosts.popen("record", _node_cmd("recorder", "mrta_ros.nodes.recorder", [
            "-p", f"output_dir:={bag}", "-p", "robot_ids:=[" + ",".join(sc.robot_ids) + "]"]),
            env, str(tmp_path / "recorder.log")))
        watcher = hosts.popen("core", [PY, os.path.join(HERE, "netns_monitor.py"), str(out), "400"], env,
                              str(tmp_path / "watcher.log"))
        procs.append(watcher)
        _wait_file(str(out / "recorder_seen"), procs, 60, "the recorder (namespace record) to be discovered")
        # as --record sets it: every node's records wait until the recorder has subscribed (the
        # watcher seeing the recorder does not mean the task buffer has: a run that started
        # before had a bag without its first 66 deliveries)
        lock = ["-p", "lockstep:=true", "-p", "wait_for_recorder:=true"]
        procs.append(hosts.popen("fleet", _node_cmd("fleet_sim", "sim_node.node", [
            "-p", f"scenario:={scenario}", *lock]), env, str(tmp_path / "fleet_sim.log")))
        procs.append(hosts.popen("core", _node_cmd("task_buffer", "mrta_ros.nodes.task_buffer", [
            "-p", f"scenario:={scenario}", *lock, "-p", f"store:={tmp_path / 'store.sqlite'}"]),
            env, str(tmp_path / "task_buffer.log")))
        for name in ("planner", "executor"):
            cmd = _node_cmd(name, f"mrta_ros.nodes.{name}", ["-p", "policy:=bfo", *lock[2:]])
            procs.append(hosts.popen("core", cmd, env, str(tmp_path / f"{name}.log")))
        progress = str(out / "progress.json")
        before = _wait_file(progress, procs, 120, "5 deliveries",
                            lambda d: 5 <= d.get("delivered", 0) < n_tasks // 2)
        hosts.link("fleet", up=False)
        time.sleep(1.0)  # what was in flight lands
        cut_start = _wait_file(progress, procs, 10, "metrics while cut")
        time.sleep(4.0)
        cut_end = _wait_file(progress, procs, 10, "metrics while cut")
        hosts.link("fleet", up=True)
        # lockstep cannot advance without the fleet: the cut link was the only path
        assert cut_end["now_s"] == cut_start["now_s"] and cut_end["delivered"] == cut_start["delivered"] < n_tasks
        assert cut_start["delivered"] >= before["delivered"]
        assert watcher.wait(timeout=400) == 0, tail(watcher)
        summary = json.loads((out / "summary.json").read_text())
        time.sleep(2.0)  # let the recorder take the last records
    finally:
        stop(procs)
    assert [tuple(a) for a in summary["assignments"]] == [tuple(a) for a in offline["assignments"]]
    for key in ("cost", "trto", "ttgt", "delivered", "makespan", "charges", "distance", "wait_mean", "collisions"):
        assert summary[key] == offline[key], key
    assert summary["delivered"] == n_tasks
    # the recorder, a third host, holds every assignment and every delivery
    mcap = next(bag.glob("*.mcap"))
    assigned, delivered = set(), set()
    with open(mcap, "rb") as fh:
        msgs = [(channel.topic, json.loads(msg.data)) for _, channel, _, msg in
                make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                    topics=["/mrta/assignments", "/mrta/task_events"])]
    for topic, rec in msgs:
        if topic == "/mrta/assignments":
            assigned.add(rec["task_id"])
        elif rec.get("event") == "delivered":
            delivered.add(rec["task_id"])
    assert assigned == delivered == set(sc.task_ids)
