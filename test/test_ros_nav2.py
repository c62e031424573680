"""Integration over real DDS: the dispatcher drives fleet_sim's Nav2 stand-in through the
fleet_adapter (``mrta-dispatcher --fleet nav2``), real node processes, no mocks of rclpy.

(a) the default scenario at rtf 20: every task delivered once, 0 collisions (the
    adapter's observed count and the stand-in's ground truth), and the realised cost
    within 10 % of the direct interface on the same scenario, policy and rtf;
(b) a robot whose odom stops mid-run is failed by the adapter (stale_s) and a robot
    publishing garbage (NaN / off-floor poses, stamps going backwards, battery 1.7) gets
    error records with the reasons and is failed; every task is still delivered once;
(c) with --compose, a robot wedged on its leg is failed after stuck_s without progress, its
    work delivered by the others, and recovered when it moves again;
(d) composed node by node: a fleet_adapter started after the rest, Nav2 robots after it,
    and a robot not in the scenario that joins at its first pose;
(e) the markers node builds /mrta/markers only while it has a subscriber.

Each run gets its own ROS domain (conftest.new_domain_id). Run under the shared DDS lock.
"""
import collections
import glob
import json
import os
import re
import subprocess
import sys
import time

import pytest
from conftest import new_domain_id, ros_env, start_node, stop_processes

from mrta_ros.core.scenario import generate_scenario

pytestmark = pytest.mark.ros

PY = sys.executable


def nav2_env(tmp_path) -> dict:
    return ros_env(new_domain_id(), tmp_path / "ros_log")


def dispatch(tmp_path, name, *args, timeout_s=900):
    summary_file = tmp_path / f"{name}.json"
    proc = subprocess.run([PY, "-m", "mrta_ros.launch.dispatcher", "--json", "--summary-file", str(summary_file),
                           "--timeout-s", str(timeout_s - 60), *args],
                          env=nav2_env(tmp_path / name), capture_output=True, text=True, timeout=timeout_s)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-5000:]
    full = json.loads(summary_file.read_text())
    logs = {os.path.basename(p)[:-4]: open(p, encoding="utf-8", errors="replace").read()
            for p in glob.glob(str(tmp_path / name / "ros_log" / "mrta_dispatch_*" / "*.log"))}
    return json.loads(proc.stdout.strip().splitlines()[-1]), full, proc.stderr, logs


def delivered_once(full, n_tasks):
    assert full["delivered"] == n_tasks == full["tasks"]
    assigned = [a[0] for a in full["assignments"]]
    assert len(set(assigned)) == n_tasks  # every task committed (a reassigned one again)
    if not full["reassigned"]:
        assert len(assigned) == n_tasks


def standin_truth(logs) -> tuple:
    """(contacts, largest excursion past a wall [m]) from fleet_sim's closing line."""
    m = re.search(r"nav2 stand-in\): collisions (\d+), min separation .*largest excursion past a wall ([0-9.]+) m",
                  logs.get("fleet_sim", ""))
    assert m, "fleet_sim's closing line (stand-in ground truth) is missing:\n" + logs.get("fleet_sim", "")[-2000:]
    return int(m.group(1)), float(m.group(2))


def standin_collisions(logs) -> int:
    return standin_truth(logs)[0]


def test_default_scenario_nav2_delivers_once_without_collisions_near_direct_cost(tmp_path):
    nav2, full, _, logs = dispatch(tmp_path, "nav2", "--fleet", "nav2", "--rtf", "20", "--policy", "bfo")
    direct, _, _, _ = dispatch(tmp_path, "direct", "--rtf", "20", "--policy", "bfo")
    delivered_once(full, nav2["tasks"])
    assert nav2["fleet"] == "nav2" and nav2["failed_robots"] == 0 and nav2["rejected_inputs"] == 0
    ratio = nav2["cost"] / direct["cost"]
    print(f"\nrealised cost, default scenario, bfo, rtf 20: nav2 {nav2['cost']:.1f}, "
          f"direct {direct['cost']:.1f}, ratio {ratio:.4f}")
    assert abs(ratio - 1.0) <= 0.10, (nav2["cost"], direct["cost"])
    contacts, past_wall_m = standin_truth(logs)
    assert nav2["collisions"] == contacts == 0
    # the walls are inside the stand-in's safety filter (issue 13): no centre past one (the
    # closing line prints 3 decimals; bench/stress_nav2_walls.py measures 4e-22 m)
    assert past_wall_m <= 1e-3


def test_silent_and_garbage_robots_are_failed_and_their_tasks_delivered(tmp_path):
    path = tmp_path / "s30.json"
    generate_scenario(dist="gaussian", n_tasks=30, n_robots=4, seed=7).save(str(path))
    last, full, stderr, logs = dispatch(tmp_path, "faults", "--scenario", str(path), "--fleet", "nav2", "--rtf", "20",
                                        "--policy", "bfo", "--nav2-faults", "silent:r1@600,garbage:r2@610",
                                        timeout_s=600)
    delivered_once(full, 30)
    assert last["failed_robots"] == 2
    adapter = logs.get("fleet_adapter", "") + stderr
    assert re.search(r"\[r1\] no valid pose for \d+\.\d s \(stale_s 100\): failed", adapter), adapter[-3000:]
    for reason in ("pose/twist not finite", "is off the floor", "stamp went backwards", "outside [0, 1]"):
        assert re.search(r"\[fleet_adapter\] \[r2\] [^\n]*" + re.escape(reason), stderr), reason
    assert "requesting fail from the task buffer" in logs.get("fleet_adapter", "")
    # nothing the fleet had accepted was lost: r1 / r2's work went back to the buffer and was delivered
    assert last["reassigned"] >= 1
    assert standin_collisions(logs) == 0


def test_stuck_robot_is_failed_its_tasks_delivered_and_recovered_when_it_moves(tmp_path):
    """--fleet nav2 --compose (task_buffer, planner and executor as one process, the
    fleet_adapter and the stand-in beside it) and stuck_s over DDS: r1 wedged (the stand-in's
    ``stuck`` knob: it stands, its odom goes on) from the start until t=850 s of the stand-in's
    clock. The knob runs on the stand-in's /clock, which starts before the session time the
    adapter counts from the task buffer's first request (a start-up offset of some tens of
    seconds, more under load), hence the wide window: r1 gets its first task at ~500 s of
    session time (bfo, offline), the adapter fails it stuck_s (120 s) later without progress,
    its work is delivered by the others (every task once), and when it is freed (driven 1.5 m
    clear) it moves again and is recovered, well before the last of the 60 tasks (~950 s
    offline)."""
    path = tmp_path / "s60.json"
    generate_scenario(dist="gaussian", n_tasks=60, n_robots=4, seed=7).save(str(path))
    last, full, stderr, logs = dispatch(tmp_path, "stuck", "--scenario", str(path), "--fleet", "nav2", "--rtf", "20",
                                        "--policy", "bfo", "--nav2-faults", "stuck:r1@0-850", "--compose",
                                        timeout_s=600)
    delivered_once(full, 60)
    adapter = logs.get("fleet_adapter", "") + stderr
    assert re.search(r"\[r1\] no progress towards its goal for \d+\.\d s \(stuck_s 120\): failed", adapter), \
        adapter[-3000:]
    assert last["failed_robots"] == 1 and last["reassigned"] >= 1
    assert "[r1] moves again: recover requested" in logs.get("fleet_adapter", ""), adapter[-3000:]
    assert standin_collisions(logs) == 0


# --- graphs composed by hand ----------------------------------------------------------------------
class _Probe:
    """A test node on ``domain``: spins, collects what its subscriptions get."""

    def __init__(self, domain):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.rclpy = rclpy
        self.ctx = rclpy.context.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("nav2_probe", context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)

    def spin(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)

    def spin_until(self, cond, limit_s, what, procs=None, logs_dir=None):
        end = time.monotonic() + limit_s
        while not cond():
            for name, p in (procs or {}).items():
                assert p.poll() is None, f"{name} exited {p.returncode}:\n" + \
                    (logs_dir / f"{name}.log").read_text(errors="replace")[-2000:]
            assert time.monotonic() < end, f"hung: {what} (gave up after {limit_s:.0f} s)"
            self.spin(0.05)

    def node_names(self):
        return set(self.node.get_node_names())

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.ctx)


def _stop(procs, logs):
    stop_processes(procs.values(), logs.values())


def test_late_adapter_late_fleet_and_a_late_robot_join(tmp_path):
    """Composed node by node: task_buffer, planner and executor first; the fleet_adapter once
    they are up; the Nav2 robots (the stand-in) seconds after it. The stand-in has a fifth robot,
    r4, that is in the adapter's ``robots`` but not in the scenario the task buffer and adapter
    were given: it joins at its first pose (an ``add`` request). Every task delivered once, r4
    among the robots that delivered."""
    from std_msgs.msg import String

    from mrta_msgs_py import topics

    sc = generate_scenario(dist="gaussian", n_tasks=30, n_robots=4, seed=7)
    four, five = tmp_path / "four.json", tmp_path / "five.json"
    sc.save(str(four))
    doc = json.loads(four.read_text())
    doc["robots"].append({"id": "r4", "x": 32.0, "y": 30.0, "soc": 1.0})
    doc["tasks"] = []
    five.write_text(json.dumps(doc))
    domain = new_domain_id()
    env = ros_env(domain, tmp_path / "ros_log")
    names = ("task_buffer", "planner", "executor", "fleet_adapter", "fleet_sim")
    logs = {n: open(tmp_path / f"{n}.log", "wb") for n in names}
    procs = {}
    probe = _Probe(domain)
    summaries, events = [], []
    probe.node.create_subscription(String, topics.SUMMARY, lambda m: summaries.append(json.loads(m.data)),
                                   topics.TOPICS[topics.SUMMARY].qos)
    probe.node.create_subscription(String, topics.TASK_EVENTS, lambda m: events.append(json.loads(m.data)),
                                   topics.TOPICS[topics.TASK_EVENTS].qos)
    try:
        procs["task_buffer"] = start_node("mrta_ros.nodes.task_buffer", f"scenario:={four}", "lockstep:=false",
                                          "fleet_node:=fleet_adapter", env=env, log=logs["task_buffer"])
        procs["planner"] = start_node("mrta_ros.nodes.planner", "policy:=bfo", env=env, log=logs["planner"])
        procs["executor"] = start_node("mrta_ros.nodes.executor", "policy:=bfo", env=env, log=logs["executor"])
        probe.spin_until(lambda: {"task_buffer", "planner", "executor"} <= probe.node_names(), 120,
                         "task_buffer, planner and executor up", procs, tmp_path)
        probe.spin(2.0)  # the task buffer's first requests wait for the fleet node
        procs["fleet_adapter"] = start_node("nav2_adapter.node", f"scenario:={four}", "use_sim_time:=true",
                                            "robots:=[r0,r1,r2,r3,r4]", "stale_s:=40.0", env=env,
                                            log=logs["fleet_adapter"])
        probe.spin_until(lambda: "fleet_adapter" in probe.node_names(), 120, "fleet_adapter up", procs, tmp_path)
        probe.spin(3.0)  # no robot reports yet (and no /clock: the adapter's time stands)
        procs["fleet_sim"] = start_node("sim_node.node", f"scenario:={five}", "interface:=nav2", "lockstep:=false",
                                        "rtf:=20.0", env=env, log=logs["fleet_sim"])
        probe.spin_until(lambda: any(s.get("final") for s in summaries), 400, "the final summary", procs, tmp_path)
        # the summary and the task events are separate topics with no order between them: the
        # last delivered events may reach the probe after the final summary (seen under load)
        probe.spin_until(lambda: sum(e["event"] == "delivered" for e in events) >= 30, 60,
                         "the task events of all 30 deliveries")
    finally:
        _stop(procs, logs)
        probe.close()
    final = [s for s in summaries if s.get("final")][-1]
    delivered = collections.Counter(e["task_id"] for e in events if e["event"] == "delivered")
    assert final["delivered"] == 30 and len(delivered) == 30 and set(delivered.values()) == {1}, final
    by = {e["robot_id"] for e in events if e["event"] == "delivered"}
    assert "r4" in by, by
    adapter = (tmp_path / "fleet_adapter.log").read_text(errors="replace")
    assert "requesting add from the task buffer" in adapter, adapter[-3000:]


def test_markers_are_built_only_while_subscribed(tmp_path):
    """The markers node publishes (and builds) /mrta/markers only while it has a subscriber:
    4 s without one, a subscription until 5 frames arrived, 4 s without again (at 10 Hz, 80
    frames would be built if it ignored subscribers); its closing line counts what it built."""
    from visualization_msgs.msg import MarkerArray

    from mrta_msgs_py import topics

    path = tmp_path / "s.json"
    generate_scenario(dist="gaussian", n_tasks=5, n_robots=2, seed=3).save(str(path))
    domain = new_domain_id()
    log = open(tmp_path / "markers.log", "wb")
    procs = {"markers": start_node("mrta_ros.nodes.markers", f"scenario:={path}", "rate_hz:=10.0",
                                   env=ros_env(domain, tmp_path / "ros_log"), log=log)}
    probe = _Probe(domain)
    got = []
    try:
        probe.spin_until(lambda: probe.node.count_publishers(topics.MARKERS) >= 1, 120, "the markers node up",
                         procs, tmp_path)
        probe.spin(4.0)
        sub = probe.node.create_subscription(MarkerArray, topics.MARKERS, got.append, topics.TOPICS[topics.MARKERS].qos)
        probe.spin_until(lambda: len(got) >= 5, 120, "5 marker frames", procs, tmp_path)
        probe.node.destroy_subscription(sub)
        n_got = len(got)
        probe.spin(4.0)
    finally:
        _stop(procs, {"markers": log})
        probe.close()
    text = (tmp_path / "markers.log").read_text(errors="replace")
    m = re.search(r"markers: (\d+) frames published \(only while subscribed\)", text)
    assert m, text[-2000:]
    built = int(m.group(1))
    # the frames in flight when the subscription matched or went away: a few at most
    assert n_got <= built <= n_got + 4, (n_got, built)
    assert got[0].markers  # a real frame: the floor, docks, robots
