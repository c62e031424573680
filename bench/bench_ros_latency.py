"""Request -> assignment latency over DDS, and sustained assignments per hour, in real-time mode.

    python bench/bench_ros_latency.py [--robots 10 100] [--requests 200] [--burst 400]
                                      [--rtf 1] [--burst-rtf 100] [--gap 0.25]
                                      [--executors events single_threaded] [--stages] [--json FILE]
                                      [--plot PNG] [--modes separate composed] [--load N]

Modes (``--modes``, default both): ``separate``, task_buffer, planner and executor as three
processes; ``composed``, the three as nodes of one process on one executor (``mrta-dispatcher
--compose``, mrta_ros/nodes/composed.py). Each mode is measured against the relay chain of its
own topology (four relay processes, or four relay nodes in one process). ``--load N`` measures
everything a second time while N processes started by this bench each burn a core.

For each node executor (``--executors``, the nodes' ``executor`` parameter) and fleet size:
fleet_sim (real time at ``rtf``), task_buffer (requests only, expect_requests), planner and
executor (bfo) run as processes on a private ROS_DOMAIN_ID; this script publishes task
requests on /mrta/task_requests and listens to /mrta/assignments and /mrta/task_events.

- latency (fleet_sim at ``--rtf``, default 1 = real time, as it would stand in for a real
  fleet): one short request at a time, each ``--gap`` s after the previous one was assigned and
  only while some robot is idle by this client's count (so that it opens an epoch at once;
  every process has gone idle in between, as with requests seconds apart). From the wall
  time just before the request is published to the DDS reception time
  (``MessageInfo.received_timestamp``, same system clock) of its /mrta/assignments record
  in this client: request -> task_buffer -> lookahead -> planner -> planner_selection ->
  executor -> selection -> task_buffer -> assignment, five DDS hops and four callbacks. The
  ``at callback`` columns add this client's own executor dispatch (the instrument, not the
  system);
- throughput (a fresh graph, fleet_sim at ``--burst-rtf``, default 100): ``--burst`` short
  tasks (origin to destination < 1.5 m) at once, assignments per hour of wall time until all
  are assigned. An epoch needs an idle robot (the paper's Algorithm 1), so this also counts
  the fleet's service time at burst-rtf x real time; short tasks keep that small.

Baselines, measured in the same run:
- the same decision in one process (``BufferSession`` + the wire codec + policy, no DDS);
- a bare rclpy relay chain with the same five hops, QoS, a 2 kB payload (a lookahead's
  size at 10 robots) and the same executor: four relay processes, each republishing what
  it receives, requests spaced ``--chain-gap`` s apart. It is what the graph's path costs
  in DDS and process wake-ups alone, with none of our code in it; the table prints the
  graph's latency as a ratio to it.
Targets: p99 < 10 ms, >= 100 000 assignments/hour.

``--plot PNG`` draws the latency distributions (empirical CDFs, log time axis) of every graph
and relay chain measured, with the 10 ms target; ``--json`` also keeps every latency.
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
    """Per decision [s]: BufferSession.on_tasks -> lookahead codec -> policy -> the two selection
    records' codec -> on_selection, in one process (``bench_decision_stages.stage_times``)."""
    from bench.bench_decision_stages import STAGES as DECISION_STAGES
    from bench.bench_decision_stages import stage_times

    t = stage_times(n_robots, n)
    return sum(t[k] for k in DECISION_STAGES)


STAGES = ("request", "lookahead", "planner", "executor", "assignment")
STAGE_NAMES = ("request->lookahead", "->planner's selection", "->executor's selection", "->assignment")


def stage_deltas(traces: list) -> np.ndarray:
    """(requests, 4) [s]: time between consecutive protocol messages of each request, as
    received by the client (a request, the lookahead, the planner's and the executor's
    selection, the assignment); traces that do not show exactly this sequence are left out."""
    rows = []
    for trace in traces:
        names = tuple(n for n, _ in trace[:len(STAGES)])
        if names == STAGES:
            t = np.array([s for _, s in trace[:len(STAGES)]])
            rows.append(np.diff(t))
    return np.array(rows).reshape(-1, len(STAGES) - 1)


RELAY = """
import sys
import rclpy
from rclpy.node import Node
from std_msgs.msg import String
from mrta_msgs_py import topics
from mrta_ros.runtime.common import create_publisher, spin
rclpy.init(args=sys.argv)
src, dst = sys.argv[1], sys.argv[2]
node = Node("bench_relay_" + src.strip("/").replace("/", "_"))
qos = topics.TOPICS[topics.SELECTION].qos
pub = create_publisher(node, String, dst, qos)
node.create_subscription(String, src, pub.publish, qos)
try:
    spin(node)
except BaseException:
    pass
"""


# The four relays as nodes of one process on one executor (the composed chain).
RELAYS_COMPOSED = """
import sys
import rclpy
from rclpy.node import Node
from std_msgs.msg import String
from mrta_msgs_py import topics
from mrta_ros.runtime.common import create_publisher, spin
rclpy.init(args=sys.argv)
hops = sys.argv[1].split(",")
qos = topics.TOPICS[topics.SELECTION].qos
nodes = []
for src, dst in zip(hops[:-1], hops[1:]):
    node = Node("bench_relay_" + src.strip("/").replace("/", "_"))
    pub = create_publisher(node, String, dst, qos)
    node.create_subscription(String, src, pub.publish, qos)
    nodes.append(node)
try:
    spin(nodes)
except BaseException:
    pass
"""


def start_load(n: int) -> list:
    """``n`` processes that each burn one core (pure-Python loop) until stopped: the bench's own
    background load."""
    import subprocess

    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def stop_load(procs: list) -> None:
    for p in procs:
        p.kill()
        p.wait()


def _env(domain: int, tmpdir: str) -> dict:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.setdefault("ROS_LOG_DIR", os.path.join(tmpdir, "log"))
    return env


def _spin_until(node, cond, timeout_s: float) -> bool:
    import rclpy

    end = time.perf_counter() + timeout_s
    while not cond() and time.perf_counter() < end:
        rclpy.spin_once(node, timeout_sec=0.05)  # returns at the first message; a short timeout
        # would busy-spin this client and steal a core from the graph it measures
    return cond()


def relay_chain(domain: int, executor: str, *, n: int = 200, gap_s: float = 0.1,
                payload_bytes: int = 2000, composed: bool = False) -> np.ndarray:
    """Latencies [s] through a bare five-hop rclpy relay chain (client -> 4 relays -> client),
    each message sent ``gap_s`` after the previous one came back. ``composed``: the four relays
    are nodes of one process on one executor (the topology of ``--compose``), else four
    processes."""
    import rclpy
    from std_msgs.msg import String

    from mrta_msgs_py import topics
    from mrta_ros.launch.dispatcher import Child, stop_children

    hops = [f"/bench/hop{k}" for k in range(5)]
    tmpdir = tempfile.mkdtemp(prefix="bench_chain_")
    env = _env(domain, tmpdir)
    if composed:
        children = [Child("relays", [sys.executable, "-c", RELAYS_COMPOSED, ",".join(hops), "--ros-args", "-p",
                                     f"executor:={executor}"], env, tmpdir)]
    else:
        children = [Child(f"relay{k}", [sys.executable, "-c", RELAY, hops[k], hops[k + 1], "--ros-args", "-p",
                                        f"executor:={executor}"], env, tmpdir) for k in range(4)]
    rclpy.init(domain_id=domain)
    node = rclpy.create_node("bench_chain")
    qos = topics.TOPICS[topics.SELECTION].qos
    pub = node.create_publisher(String, hops[0], qos)
    got: list = []
    node.create_subscription(String, hops[-1], lambda m, info: got.append(info["received_timestamp"]), qos)
    try:
        if not _spin_until(node, lambda: pub.get_subscription_count() >= 1 and node.count_publishers(hops[-1]) >= 1
                           and all(node.count_publishers(h) >= 1 for h in hops[1:]), 60):
            raise RuntimeError("relay chain did not come up")
        _spin_until(node, lambda: False, 1.0)
        lat = []
        msg = String(data="x" * payload_bytes)
        for i in range(n + 10):
            got.clear()
            t0 = time.time_ns()
            pub.publish(msg)
            if _spin_until(node, lambda: bool(got), 5.0) and i >= 10:
                lat.append((got[0] - t0) * 1e-9)
            _spin_until(node, lambda: False, gap_s)
        return np.array(lat)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        stop_children(children, 5.0)


class Graph:
    """fleet_sim (real time, ``rtf``), task_buffer (requests only), planner and executor (bfo) as
    processes on ``domain``, and this client's publisher / subscribers."""

    def __init__(self, n_robots: int, *, rtf: float, domain: int, executor: str, trace: bool,
                 composed: bool = False):
        import rclpy
        from std_msgs.msg import String

        from mrta_msgs_py import topics
        from mrta_msgs_py.records import decode
        from mrta_ros.launch.dispatcher import Child

        self.n_robots = n_robots
        self.tmpdir = tempfile.mkdtemp(prefix="bench_ros_")
        path = os.path.join(self.tmpdir, "world.json")
        world(n_robots, path)
        env = _env(domain, self.tmpdir)
        ex = ["-p", f"executor:={executor}"]
        specs = [("sim_node.node", ["-p", f"scenario:={path}", "-p", "lockstep:=false", "-p", f"rtf:={rtf}"]),
                 ("mrta_ros.nodes.task_buffer", ["-p", "scenario:=''", "-p", "lockstep:=false",
                                                 "-p", "expect_requests:=true"]),
                 ("mrta_ros.nodes.planner", ["-p", "policy:=bfo"]),
                 ("mrta_ros.nodes.executor", ["-p", "policy:=bfo"])]
        if composed:  # as mrta-dispatcher --compose: the decision side in one process
            names = {"mrta_ros.nodes.task_buffer": "task_buffer", "mrta_ros.nodes.planner": "planner",
                     "mrta_ros.nodes.executor": "executor"}
            nodes = {names[m]: ["--ros-args", *p, *ex] for m, p in specs if m in names}
            self.children = [Child("sim_node.node", [sys.executable, "-m", "sim_node.node", "--ros-args",
                                                     *specs[0][1], *ex], env, self.tmpdir),
                             Child("composed", [sys.executable, "-m", "mrta_ros.nodes.composed", "--nodes-json",
                                                json.dumps(nodes)], env, self.tmpdir)]
        else:
            self.children = [Child(m, [sys.executable, "-m", m, "--ros-args", *p, *ex], env, self.tmpdir)
                             for m, p in specs]
        rclpy.init(domain_id=domain)
        self.node = node = rclpy.create_node("bench_client")
        self.assigned: dict = {}  # task id -> (DDS reception, client callback) [ns]
        self.robot_of: dict = {}  # task id -> robot id
        self.delivered: set = set()
        spec = topics.TOPICS

        def on_assignment(msg, info):
            rec = decode("assignment", msg.data)
            self.assigned.setdefault(rec["task_id"], (info["received_timestamp"], time.time_ns()))
            self.robot_of[rec["task_id"]] = rec["robot_id"]

        def on_event(msg):
            rec = decode("task_event", msg.data)
            if rec["event"] == "delivered":
                self.delivered.add(rec["task_id"])

        node.create_subscription(String, topics.ASSIGNMENTS, on_assignment, spec[topics.ASSIGNMENTS].qos)
        node.create_subscription(String, topics.TASK_EVENTS, on_event, spec[topics.TASK_EVENTS].qos)
        # stage trace: when each protocol message of the request in flight reaches this client
        self.stages: dict = {}
        self.current = None

        def seen(name):
            def cb(msg, info):
                if self.current is not None:
                    self.stages.setdefault(self.current, []).append((name, info["received_timestamp"] * 1e-9))
            return cb

        if trace:  # every subscription wakes this process too, and it competes for the 2 cores
            for name, topic in (("lookahead", topics.LOOKAHEAD), ("planner", topics.PLANNER_SELECTION),
                                ("executor", topics.SELECTION), ("assignment", topics.ASSIGNMENTS)):
                node.create_subscription(String, topic, seen(name), spec[topic].qos)
        self.String = String
        self.pub = node.create_publisher(String, topics.TASK_REQUESTS, spec[topics.TASK_REQUESTS].qos)
        self.rng = np.random.default_rng(2)
        if not _spin_until(node, lambda: self.pub.get_subscription_count() >= 1
                           and node.count_publishers(topics.ASSIGNMENTS) >= 1, 60):
            self.close()
            raise RuntimeError("graph did not come up")
        _spin_until(node, lambda: False, 2.0)

    def request(self, tid: str, short: bool = False) -> int:
        """Publish one task request; returns the wall time [ns] just before publishing."""
        o = self.rng.uniform(1, 63, 2)
        d = np.clip(o + self.rng.uniform(-1, 1, 2), 0, 64) if short else self.rng.uniform(1, 63, 2)
        text = json.dumps({"id": tid, "origin": o.tolist(), "destination": d.tolist()})
        t0 = time.time_ns()
        self.pub.publish(self.String(data=text))
        return t0

    def busy_robots(self) -> int:
        return len({r for t, r in self.robot_of.items() if t not in self.delivered})

    def latency(self, requests: int, gap_s: float) -> dict:
        """One request at a time: each ``gap_s`` after the previous one was assigned, and only
        while some robot is idle (by this client's count), so that it opens an epoch at once."""
        node, lat, lat_cb = self.node, [], []
        for i in range(requests + 5):  # 5 warm-up requests
            _spin_until(node, lambda: False, gap_s)
            if not _spin_until(node, lambda: self.busy_robots() < self.n_robots, 300):
                raise RuntimeError("no robot became idle")
            tid = f"L{i}"
            self.current = tid
            t0 = self.request(tid, short=True)  # short: the robots free up sooner, the record is the same
            self.stages[tid] = [("request", t0 * 1e-9)]
            if not _spin_until(node, lambda tid=tid: tid in self.assigned, 20):
                raise RuntimeError(f"request {tid} was never assigned")
            self.current = None
            if i >= 5:
                lat.append((self.assigned[tid][0] - t0) * 1e-9)
                lat_cb.append((self.assigned[tid][1] - t0) * 1e-9)
        traced = [self.stages[f"L{i}"] for i in range(5, requests + 5) if f"L{i}" in self.stages]
        return {"lat": np.array(lat), "lat_cb": np.array(lat_cb), "stages": stage_deltas(traced)}

    def throughput(self, burst: int) -> dict:
        t0 = time.perf_counter()
        for i in range(burst):
            self.request(f"B{i}", short=True)
        ok = _spin_until(self.node, lambda: all(f"B{i}" in self.assigned for i in range(burst)), 600)
        elapsed = time.perf_counter() - t0
        n_done = sum(f"B{i}" in self.assigned for i in range(burst))
        return {"per_hour": n_done / elapsed * 3600.0, "complete": ok}

    def close(self) -> None:
        import rclpy

        from mrta_ros.launch.dispatcher import stop_children

        self.node.destroy_node()
        rclpy.try_shutdown()
        stop_children(self.children, 10.0)


def run_graph(n_robots: int, *, requests: int, burst: int, rtf: float, burst_rtf: float, gap_s: float,
              domain: int, executor: str, trace: bool, composed: bool = False) -> dict:
    """The latency phase at ``rtf``, then the throughput phase at ``burst_rtf`` (the same graph
    if they are equal, else a fresh one)."""
    g = Graph(n_robots, rtf=rtf, domain=domain, executor=executor, trace=trace, composed=composed)
    try:
        res = g.latency(requests, gap_s)
        if burst_rtf != rtf:
            g.close()
            g = Graph(n_robots, rtf=burst_rtf, domain=domain, executor=executor, trace=False, composed=composed)
        res.update(g.throughput(burst))
        return res
    finally:
        g.close()


def plot_cdfs(rows: list, chains: dict, out_png: str, title: str) -> None:
    """Empirical CDFs of the request -> assignment latencies (solid) and of the relay chains
    (dashed), one colour per executor, with the 10 ms target."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    colours = {"single_threaded": "tab:blue", "events": "tab:orange"}
    styles = {10: "-", 100: "-."}
    fig, ax = plt.subplots(figsize=(8, 4.8))
    for r in rows:
        lat = np.sort(r["lat_ms"])
        ax.step(lat, np.arange(1, len(lat) + 1) / len(lat), where="post",
                color=colours.get(r["executor"], "k"), ls=styles.get(r["robots"], ":"),
                label=f"graph, {r['executor']}, {r['mode']}, load {r['load']}, {r['robots']} robots "
                      f"(p99 {r['p99_ms']:.1f} ms)")
    for (ex, mode, load), c in chains.items():
        lat = np.sort(c["lat_ms"])
        ax.step(lat, np.arange(1, len(lat) + 1) / len(lat), where="post", color=colours.get(ex, "k"), ls="--",
                alpha=0.6, label=f"bare 5-hop relay chain, {ex}, {mode}, load {load} (p99 {c['p99_ms']:.1f} ms)")
    ax.axvline(10.0, color="red", lw=1)
    ax.text(10.3, 0.03, "target p99 < 10 ms", color="red", fontsize=8)
    ax.axhline(0.99, color="grey", lw=0.6, ls=":")
    ax.set_xscale("log")
    ax.xaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
    ax.set_xticks([1, 2, 5, 10, 20, 50, 100])
    ax.set_xlabel("request published -> assignment received [ms]")
    ax.set_ylabel("fraction of requests")
    ax.set_ylim(0, 1.01)
    ax.set_title(title, fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(out_png, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    from mrta_ros.runtime.process import EXECUTORS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[10, 100])
    ap.add_argument("--requests", type=int, default=200)
    ap.add_argument("--burst", type=int, default=400)
    ap.add_argument("--rtf", type=float, default=1.0,
                    help="fleet_sim's real-time factor in the latency phase (default 1: real time)")
    ap.add_argument("--burst-rtf", type=float, default=100.0,
                    help="... and in the throughput phase, where the fleet's service time would "
                         "otherwise bound the rate (default 100)")
    ap.add_argument("--gap", type=float, default=0.25,
                    help="seconds between a request's assignment and the next request (latency phase)")
    ap.add_argument("--domain", type=int, default=29)
    ap.add_argument("--executors", nargs="+", choices=EXECUTORS, default=["single_threaded"],
                    help="node executors to measure, each with its own relay-chain baseline (default: "
                         "single_threaded, the nodes' default)")
    ap.add_argument("--chain-gap", type=float, default=0.1, help="seconds between relay-chain messages")
    ap.add_argument("--modes", nargs="+", choices=["separate", "composed"], default=["separate", "composed"],
                    help="separate: task_buffer, planner, executor as three processes; composed: one process "
                         "(mrta-dispatcher --compose), each against the relay chain of the same topology")
    ap.add_argument("--load", type=int, default=0, metavar="N",
                    help="also measure everything again while N processes of this bench burn a core each")
    ap.add_argument("--stages", action="store_true",
                    help="also trace when the client receives each protocol message (adds a subscriber "
                         "to every hop, which itself slows the graph: a diagnostic, not the measurement)")
    ap.add_argument("--chain-only", action="store_true", help="only the relay-chain baseline")
    ap.add_argument("--json", metavar="FILE", help="also write the figures (and every latency) as JSON")
    ap.add_argument("--plot", metavar="PNG", help="also draw the latency distributions (CDFs)")
    args = ap.parse_args(argv)
    rows, traces, chains = [], [], {}
    loads = [0, args.load] if args.load else [0]
    for load in loads:
        procs = start_load(load)
        try:
            for ex in args.executors:
                for mode in args.modes:
                    composed = mode == "composed"
                    for n in ([] if args.chain_only else args.robots):
                        base = in_process_baseline(n)
                        res = run_graph(n, requests=args.requests, burst=args.burst, rtf=args.rtf,
                                        burst_rtf=args.burst_rtf, gap_s=args.gap, domain=args.domain, executor=ex,
                                        trace=args.stages, composed=composed)
                        rows.append({"executor": ex, "mode": mode, "load": load, "robots": n,
                                     "in_process_p50_ms": float(np.median(base)) * 1e3,
                                     "p50_ms": float(np.percentile(res["lat"], 50)) * 1e3,
                                     "p99_ms": float(np.percentile(res["lat"], 99)) * 1e3,
                                     "cb_p50_ms": float(np.percentile(res["lat_cb"], 50)) * 1e3,
                                     "cb_p99_ms": float(np.percentile(res["lat_cb"], 99)) * 1e3,
                                     "per_hour": res["per_hour"], "burst_complete": bool(res["complete"]),
                                     "lat_ms": (res["lat"] * 1e3).tolist()})
                        traces.append((f"{ex}/{mode}/load{load}", n, res["stages"]))
                    chain = relay_chain(args.domain + 1, ex, n=args.requests, gap_s=args.chain_gap,
                                        composed=composed) * 1e3
                    chains[(ex, mode, load)] = {"p50_ms": float(np.median(chain)),
                                                "p99_ms": float(np.percentile(chain, 99)), "lat_ms": chain.tolist()}
        finally:
            stop_load(procs)
    print(f"real-time mode, bfo; latency (rtf {args.rtf:g}) = request publish -> its /mrta/assignments record "
          f"received ({args.requests} requests, {args.gap:g} s after the previous assignment); throughput "
          f"(rtf {args.burst_rtf:g}) = {args.burst} requests at once; load = busy processes this bench ran "
          f"meanwhile; chain = bare relay chain of the same topology, same executor, same load")
    print(f"{'executor':>15} {'mode':>9} {'load':>4} {'robots':>6} {'in-proc p50':>12} {'DDS p50':>9} "
          f"{'DDS p99':>9} {'chain p50':>10} {'chain p99':>10} {'p99/chain':>10} {'at callback p50/p99':>20} "
          f"{'assign/hour':>12}")
    for r in rows:
        c = chains[(r["executor"], r["mode"], r["load"])]
        print(f"{r['executor']:>15} {r['mode']:>9} {r['load']:>4} {r['robots']:>6} {r['in_process_p50_ms']:>10.2f}ms "
              f"{r['p50_ms']:>7.2f}ms {r['p99_ms']:>7.2f}ms {c['p50_ms']:>8.2f}ms {c['p99_ms']:>8.2f}ms "
              f"{r['p99_ms'] / c['p99_ms']:>9.2f}x {r['cb_p50_ms']:>9.2f} / {r['cb_p99_ms']:>5.2f}ms "
              f"{r['per_hour']:>12.0f}" + ("" if r["burst_complete"] else "  (burst not finished)"))
    print("targets: p99 < 10 ms, >= 100000 assignments/hour; p99 within 1.3x of the chain; composed p99 below "
          "separate p99")
    by = {(r["executor"], r["mode"], r["load"], r["robots"]): r for r in rows}
    for (ex, mode, load, n), r in by.items():
        sep = by.get((ex, "separate", load, n))
        if mode == "composed" and sep is not None:
            print(f"composed / separate p99, {ex}, load {load}, {n} robots: {r['p99_ms']:.2f} / "
                  f"{sep['p99_ms']:.2f} ms = {r['p99_ms'] / sep['p99_ms']:.2f}x")
    print(f"\nbaseline, same run: bare rclpy relay chain, five hops, gap {args.chain_gap} s:")
    for (ex, mode, load), c in chains.items():
        print(f"{ex:>15} {mode:>9} load {load}: p50 {c['p50_ms']:.2f} ms, p99 {c['p99_ms']:.2f} ms")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"args": vars(args), "rows": rows,
                       "chain": {"/".join(map(str, k)): v for k, v in chains.items()}}, f, indent=1)
    if args.plot:
        plot_cdfs(rows, chains, args.plot,
                  f"bench_ros_latency.py: bfo, fleet_sim rtf {args.rtf:g}, {args.requests} requests each, "
                  f"{args.gap:g} s apart; chain: one message every {args.chain_gap:g} s")
        print(f"plot: {args.plot}")
    if not args.stages:
        return 0
    print("stages as received by the client, median [p90] in ms:")
    print(f"{'executor':>15} {'robots':>6} " + " ".join(f"{s:>24}" for s in STAGE_NAMES) + f" {'traced':>7}")
    for ex, n, d in traces:
        cells = [f"{np.median(d[:, k]) * 1e3:>14.2f} [{np.percentile(d[:, k], 90) * 1e3:6.2f}]"
                 if len(d) else f"{'-':>24}" for k in range(d.shape[1])]
        print(f"{ex:>15} {n:>6} " + " ".join(f"{c:>24}" for c in cells) + f" {len(d):>7}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
