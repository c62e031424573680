"""Request -> assignment latency over DDS, and sustained assignments per hour, in real-time mode.

    python bench/bench_ros_latency.py [--robots 10 100] [--requests 200] [--burst 400] [--rtf 50]

For each fleet size: fleet_sim (real time, rtf), task_buffer (requests only,
expect_requests), planner and executor (bfo) run as processes on a private
ROS_DOMAIN_ID; this script publishes task requests on /mrta/task_requests and
listens to /mrta/task_events.

- latency: one request at a time, each after the previous task is delivered
  (so a robot is idle and the request opens an epoch at once): wall time
  from publish to the buffer's ``assigned`` event (p50 / p99) -- request ->
  task_buffer -> lookahead -> planner -> executor -> commit -> event, five
  DDS hops;
- throughput: ``--burst`` short tasks (origin to destination < 1.5 m) at
  once, assignments per hour of wall time until all are assigned. An epoch
  needs an idle robot (the paper's Algorithm 1), so this also counts the
  fleet's service time at rtf x real time; short tasks keep that small.

Baseline, measured in the same run: the same decision in one process
(``BufferSession`` + the wire codec + policy, no DDS); the table prints the
DDS latency as a ratio to it. Targets: p99 < 10 ms, >= 100 000 assignments/hour.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)


def world(n_robots: int, path: str) -> dict:
    side = int(np.ceil(np.sqrt(n_robots)))
    grid = [(3.0 + 58.0 * (i % side) / max(side - 1, 1), 3.0 + 58.0 * (i // side) / max(side - 1, 1))
            for i in range(n_robots)]  # apart, so no two start overlapping
    doc = {"floor": [64.0, 64.0],
           "robots": [{"id": f"r{i}", "x": x, "y": y, "soc": 1.0} for i, (x, y) in enumerate(grid)],
           "docks": [{"id": f"d{k}", "x": x, "y": 0.0} for k, x in enumerate((8.0, 24.0, 40.0, 56.0))],
           "tasks": []}
    with open(path, "w") as f:
        json.dump(doc, f)
    return doc


def in_process_baseline(n_robots: int, n: int = 200) -> np.ndarray:
    """Per decision [s]: BufferSession.on_tasks -> lookahead codec -> policy -> on_selection."""
    from mrta_msgs_py.records import decode, encode
    from mrta_ros.core.config import ModelConfig
    from mrta_ros.core.env import DispatchEnv
    from mrta_ros.core.policies import make_policy
    from mrta_ros.core.scenario import scenario_from_dict
    from mrta_ros.nodes.remote_fleet import BufferSession, RemoteFleet, observation_from_lookahead

    tmp = tempfile.mktemp(suffix=".json")
    doc = world(n_robots, tmp)
    env = DispatchEnv(scenario_from_dict(doc), ModelConfig(), fleet=RemoteFleet)
    buf = BufferSession(env, lockstep=False, expect_requests=True)
    buf.waiting_state = False
    pol = make_policy("bfo")
    rng = np.random.default_rng(1)
    out = []
    for i in range(n):
        t0 = time.perf_counter()
        o, d = rng.uniform(1, 63, 2).tolist(), rng.uniform(1, 63, 2).tolist()
        res = buf.on_tasks([{"id": f"b{i}", "origin": o, "destination": d, "arrival": 0.0}])
        la = [r for k, r in res if k == "lookahead"][0]
        la = decode("lookahead", encode("lookahead", la))
        obs = observation_from_lookahead(la, env.cfg)
        slot = pol.choose_task(obs)
        sel = decode("selection", encode("selection", {"epoch": la["epoch"], "slot": slot, "task_id": la["tasks"][slot]["id"],
                                                        "policy": "bfo"}))
        robot = pol.choose_robot(obs, slot)
        sel = decode("selection", encode("selection", dict(sel, robot_id=la["robots"][robot]["id"])))
        buf.on_selection(sel)
        out.append(time.perf_counter() - t0)
        buf.waiting_state = False  # no fleet: pretend the echo came back unchanged
        env.fleet._idle[:] = True
        env.fleet.n_pending[:] = 0
    return np.array(out)


STAGES = ("request", "lookahead", "selection", "selection", "assignment")
STAGE_NAMES = ("request->lookahead", "->planner's selection", "->executor's selection", "->assignment")


def stage_deltas(traces: list) -> np.ndarray:
    """(requests, 4) [s]: time between consecutive protocol messages of each request, as seen by
    the client (a request, the lookahead, the planner's and the executor's selection, the
    assignment); traces that do not show exactly this sequence are left out."""
    rows = []
    for trace in traces:
        names = tuple(n for n, _ in trace[:len(STAGES)])
        if names == STAGES:
            t = np.array([s for _, s in trace[:len(STAGES)]])
            rows.append(np.diff(t))
    return np.array(rows).reshape(-1, len(STAGES) - 1)


PONG = """
import rclpy
from rclpy.node import Node
from std_msgs.msg import String
from mrta_msgs_py import topics
rclpy.init()
node = Node("bench_pong")
qos = topics.TOPICS[topics.SELECTION].qos
pub = node.create_publisher(String, "/bench/pong", qos)
node.create_subscription(String, "/bench/ping", pub.publish, qos)
try:
    rclpy.spin(node)
except BaseException:
    pass
"""


def ping_pong(domain: int, n: int = 300, payload_bytes: int = 2000) -> np.ndarray:
    """Round trips [s] of a bare rclpy echo between two processes (same QoS as the protocol):
    what two DDS hops cost here, with none of our code in the loop."""
    import rclpy
    from std_msgs.msg import String

    from mrta_msgs_py import topics
    from mrta_ros.nodes.dispatcher import Child, stop_children

    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""))
    children = [Child("pong", [sys.executable, "-c", PONG], env, tempfile.mkdtemp(prefix="bench_pong_"))]
    rclpy.init(domain_id=domain)
    node = rclpy.create_node("bench_ping")
    qos = topics.TOPICS[topics.SELECTION].qos
    pub = node.create_publisher(String, "/bench/ping", qos)
    got: list = []
    node.create_subscription(String, "/bench/pong", lambda m: got.append(time.perf_counter()), qos)
    try:
        end = time.perf_counter() + 30
        while (pub.get_subscription_count() < 1 or node.count_publishers("/bench/pong") < 1) \
                and time.perf_counter() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        rtt = []
        msg = String(data="x" * payload_bytes)
        for _ in range(n + 20):
            got.clear()
            t0 = time.perf_counter()
            pub.publish(msg)
            while not got and time.perf_counter() - t0 < 5:
                rclpy.spin_once(node, timeout_sec=0.05)
            if got:
                rtt.append(got[0] - t0)
        return np.array(rtt[20:])
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        stop_children(children, 5.0)


def run_graph(n_robots: int, *, requests: int, burst: int, rtf: float, domain: int) -> dict:
    import rclpy
    from std_msgs.msg import String

    from mrta_msgs_py import topics
    from mrta_msgs_py.records import decode
    from mrta_ros.nodes.dispatcher import Child, stop_children

    tmpdir = tempfile.mkdtemp(prefix="bench_ros_")
    path = os.path.join(tmpdir, "world.json")
    world(n_robots, path)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.setdefault("ROS_LOG_DIR", os.path.join(tmpdir, "log"))
    specs = [("sim_node.node", ["-p", f"scenario:={path}", "-p", "lockstep:=false", "-p", f"rtf:={rtf}"]),
             ("mrta_ros.nodes.task_buffer", ["-p", "scenario:=''", "-p", "lockstep:=false",
                                             "-p", "expect_requests:=true"]),
             ("mrta_ros.nodes.planner", ["-p", "policy:=bfo"]), ("mrta_ros.nodes.executor", ["-p", "policy:=bfo"])]
    children = [Child(m, [sys.executable, "-m", m, "--ros-args", *p], env, tmpdir) for m, p in specs]
    rclpy.init(domain_id=domain)
    node = rclpy.create_node("bench_client")
    assigned: dict = {}
    delivered: set = set()
    spec = topics.TOPICS

    def on_event(msg):
        rec = decode("task_event", msg.data)
        if rec["event"] == "assigned":
            assigned.setdefault(rec["task_id"], time.perf_counter())
        elif rec["event"] == "delivered":
            delivered.add(rec["task_id"])

    node.create_subscription(String, topics.TASK_EVENTS, on_event, spec[topics.TASK_EVENTS].qos)
    # stage trace: when this client sees each protocol message of the request in flight
    stages: dict = {}
    current = [None]

    def seen(name):
        def cb(msg):
            if current[0] is not None:
                stages.setdefault(current[0], []).append((name, time.perf_counter()))
        return cb

    for name, topic in (("lookahead", topics.LOOKAHEAD), ("selection", topics.SELECTION),
                        ("assignment", topics.ASSIGNMENTS)):
        node.create_subscription(String, topic, seen(name), spec[topic].qos)
    pub = node.create_publisher(String, topics.TASK_REQUESTS, spec[topics.TASK_REQUESTS].qos)
    rng = np.random.default_rng(2)

    def request(tid, short=False):
        o = rng.uniform(1, 63, 2)
        d = np.clip(o + rng.uniform(-1, 1, 2), 0, 64) if short else rng.uniform(1, 63, 2)
        o, d = o.tolist(), d.tolist()
        pub.publish(String(data=json.dumps({"id": tid, "origin": o, "destination": d})))

    def spin_until(cond, timeout_s):
        end = time.perf_counter() + timeout_s
        while not cond() and time.perf_counter() < end:
            rclpy.spin_once(node, timeout_sec=0.05)  # returns at the first message; a short timeout
            # would busy-spin this client and steal a core from the graph it measures
        return cond()

    try:
        if not spin_until(lambda: pub.get_subscription_count() >= 1 and node.count_publishers(topics.TASK_EVENTS) >= 1, 60):
            raise RuntimeError("graph did not come up")
        spin_until(lambda: False, 2.0)
        # warm-up, then one request at a time
        lat = []
        for i in range(requests + 5):
            tid = f"L{i}"
            t0 = time.perf_counter()
            current[0] = tid
            stages[tid] = [("request", t0)]
            request(tid)
            if not spin_until(lambda: tid in assigned, 20):
                raise RuntimeError(f"request {tid} was never assigned")
            if i >= 5:
                lat.append(assigned[tid] - t0)
            spin_until(lambda: tid in delivered, 60)  # the next request finds the fleet idle
            current[0] = None
        t0 = time.perf_counter()
        for i in range(burst):
            request(f"B{i}", short=True)
        ok = spin_until(lambda: all(f"B{i}" in assigned for i in range(burst)), 600)
        elapsed = time.perf_counter() - t0
        n_done = sum(f"B{i}" in assigned for i in range(burst))
        return {"lat": np.array(lat), "per_hour": n_done / elapsed * 3600.0, "complete": ok,
                "stages": stage_deltas([stages[f"L{i}"] for i in range(5, requests + 5) if f"L{i}" in stages])}
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        stop_children(children, 10.0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[10, 100])
    ap.add_argument("--requests", type=int, default=200)
    ap.add_argument("--burst", type=int, default=400)
    ap.add_argument("--rtf", type=float, default=50.0)
    ap.add_argument("--domain", type=int, default=29)
    args = ap.parse_args(argv)
    rows, traces = [], []
    for k, n in enumerate(args.robots):
        base = in_process_baseline(n)
        res = run_graph(n, requests=args.requests, burst=args.burst, rtf=args.rtf, domain=args.domain)
        p50, p99 = np.percentile(res["lat"], [50, 99]) * 1e3
        b50 = float(np.median(base)) * 1e3
        rows.append((n, b50, p50, p99, p50 / b50, res["per_hour"], res["complete"]))
        traces.append((n, res["stages"]))
    pong = ping_pong(args.domain + 1) * 1e3
    print(f"real-time mode, rtf {args.rtf}, bfo; latency = request publish -> 'assigned' event ({args.requests} "
          f"sequential requests); throughput = {args.burst} requests at once")
    print(f"{'robots':>6} {'in-proc p50':>12} {'DDS p50':>9} {'DDS p99':>9} {'ratio p50':>10} {'assign/hour':>12}")
    for n, b50, p50, p99, ratio, per_hour, complete in rows:
        print(f"{n:>6} {b50:>10.2f}ms {p50:>7.2f}ms {p99:>7.2f}ms {ratio:>9.1f}x {per_hour:>12.0f}"
              + ("" if complete else "  (burst not finished)"))
    print("targets: p99 < 10 ms, >= 100000 assignments/hour")
    print(f"\nbaseline, same run: bare rclpy echo between two processes, round trip (two hops) "
          f"p50 {np.median(pong):.2f} ms, p99 {np.percentile(pong, 99):.2f} ms")
    print("stages as seen by the client, median [p90] in ms:")
    print(f"{'robots':>6} " + " ".join(f"{s:>24}" for s in STAGE_NAMES) + f" {'traced':>7}")
    for n, d in traces:
        cells = [f"{np.median(d[:, k]) * 1e3:>14.2f} [{np.percentile(d[:, k], 90) * 1e3:6.2f}]"
                 if len(d) else f"{'-':>24}" for k in range(d.shape[1])]
        print(f"{n:>6} " + " ".join(f"{c:>24}" for c in cells) + f" {len(d):>7}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
