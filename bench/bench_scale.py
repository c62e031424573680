"""1000 robots live (issue 16, part 3): the graph's lockstep run against ``mrta evaluate``.

    python bench/bench_scale.py [--robots 1000] [--tasks 3000] [--policy bfo] [--modes offline inproc graph]
                                [--realtime-s 0] [--dispatcher-args ARGS] [--out runs/scale] [--offline-again]
                                [--profile-nodes DIR [--profile-clock cpu]]

The scenario (``scale_scenario``): N robots on a square floor of side 640 sqrt(N / 1000) m
(640 m at 1000 robots; the density of the shipped 10-robot, 64 m floor), docks every 40 m along
the bottom edge (y = 0), M tasks with uniform coordinates and arrivals uniform in
[0, M / N * 300] s (so each robot gets a task every ~300 s: busy, not saturated), seed 21.
It is written to ``<out>/scale-<N>r-<M>t.json`` so every mode runs the same file.

Modes, all in the same run, each a separate process so that its wall time and peak memory
(``ru_maxrss`` of that child, ``os.wait4``) are its own:

``offline``  ``mrta evaluate --motion lqr_apf --policy P FILE``: the baseline.
``inproc``   the graph's protocol without DDS: ``BufferSession`` <-> ``SimSession`` with the
             policy in place of planner + executor, every record through the wire codec and
             the lookahead through a ``LookaheadDecoder`` (``test_remote_fleet.run_distributed``'s
             loop); time per record kind (encode + decode) and per session call.
``graph``    ``mrta-dispatcher --lockstep --policy P --scenario FILE`` (5 processes over DDS;
             run the bench under the DDS lock, with ROS_DOMAIN_ID set); peak memory of each
             node from ``/proc/<pid>/status`` VmHWM, sampled every 0.5 s until it exits.

``--realtime-s T`` also runs the graph in real time (``--rtf 1``) for T s of wall time
(``--timeout-s``) and reports, from the task_buffer's /mrta/metrics in the recorded summary
and the dispatcher's JSON line, whether open decisions pile up: the run's per-request
latency percentiles and the look-ahead / buffer length at the end.

Every figure is printed with the command that made it; ratios are against ``offline`` of the
same run. Assignments of ``inproc`` and ``graph`` are checked equal to ``offline``'s.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import threading
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
VENV_BIN = os.path.join(REPO, ".venv", "bin")


def scale_scenario(n_robots: int, n_tasks: int, seed: int = 21):
    """The bench's world (module docstring)."""
    from mrta_ros.core.config import GeneratorConfig
    from mrta_ros.core.scenario import generate_scenario

    side = max(64.0, 640.0 * float(np.sqrt(n_robots / 1000.0)))
    docks = tuple(float(x) for x in np.arange(20.0, side, 40.0))
    gen = GeneratorConfig(floor_w_m=side, floor_h_m=side, dist="uniform", uniform_low_s=0.0,
                          uniform_high_s=300.0 * n_tasks / n_robots, dock_x_m=docks, dock_y_m=(0.0,) * len(docks))
    sc = generate_scenario(dist="uniform", n_tasks=n_tasks, n_robots=n_robots, seed=seed, gen=gen)
    sc.name = f"scale-{n_robots}r-{n_tasks}t"
    return sc


# --------------------------------------------------------------------------------------
# in process: the protocol without DDS
# --------------------------------------------------------------------------------------

def in_process_lockstep(path: str, policy: str, *, capture=None, max_records: int = 0) -> dict:
    """The lockstep protocol in one process (module docstring, ``inproc``). With ``capture`` (a
    list), every record sent is appended to it as ``(kind, record)`` (fleet states as the delta
    encoder made them, as they go to the wire), and the run stops after ``max_records``
    (``bench/bench_codec.py``'s corpus)."""
    import copy
    from collections import defaultdict

    from mrta_msgs_py.records import decode, encode, encode_built
    from mrta_ros.core.config import ModelConfig
    from mrta_ros.core.env import DispatchEnv
    from mrta_ros.core.registry import make_policy
    from mrta_ros.core.scenario import load_scenario
    from mrta_ros.protocol.buffer_session import BufferSession
    from mrta_ros.protocol.codec import observation_from_lookahead
    from mrta_ros.protocol.delta import FleetStateDecoder, FleetStateEncoder, LookaheadDecoder
    from mrta_ros.protocol.remote_fleet import RemoteFleet
    from sim_node.fleet import SimFleet
    from sim_node.session import SimSession

    t_start = time.perf_counter()
    cfg = ModelConfig()
    sc = load_scenario(path)
    sim_sc = copy.deepcopy(sc)
    sim = SimSession(SimFleet(sim_sc, cfg), sim_sc.robot_ids, sim_sc.task_ids, lockstep=True)
    buf = BufferSession(DispatchEnv(copy.deepcopy(sc), cfg, fleet=RemoteFleet), lockstep=True)
    planner, executor = make_policy(policy), make_policy(policy)
    decoder = LookaheadDecoder()
    fs_enc, fs_dec = FleetStateEncoder(), FleetStateDecoder()  # as fleet_sim and the task_buffer
    spent = defaultdict(float)
    count = defaultdict(int)
    size = defaultdict(int)

    cpu = defaultdict(float)  # the same in thread CPU time (what preemption does not inflate)

    def timed(key, fn, *a):
        t0, c0 = time.perf_counter(), time.thread_time()
        out = fn(*a)
        spent[key] += time.perf_counter() - t0
        cpu[key] += time.thread_time() - c0
        return out

    queue = [("fleet_state", sim.state())]
    summary = None
    while queue:
        kind, rec = queue.pop(0)
        if kind == "log":
            continue
        if kind == "fleet_state":
            rec = timed("delta fleet_state", lambda r: fs_enc.encode(r, arrays=sim.arrays_of(r)), rec)
        if capture is not None:
            capture.append((kind, rec))
            if max_records and len(capture) >= max_records:
                break
        text = timed(f"encode {kind}", encode_built if kind == "fleet_state" else encode, kind, rec)  # as the nodes
        rec = timed(f"decode {kind}", decode, kind, text)
        if kind == "fleet_state":
            rec = timed("delta fleet_state", fs_dec.apply, rec)
        count[kind] += 1
        size[kind] += len(text)
        if kind == "fleet_state":
            out = timed("buffer.on_fleet_state", buf.on_fleet_state, rec)
        elif kind == "step_done":
            out = [("fleet_state", timed("sim.on_step", sim.on_step, rec))]
        elif kind == "assignment":
            out = [("fleet_state", timed("sim.on_assignment", sim.on_assignment, rec))]
        elif kind == "fleet_command":
            out = [("fleet_state", timed("sim.on_command", sim.on_command, rec))]
        elif kind == "lookahead":
            t0, c0 = time.perf_counter(), time.thread_time()
            table = decoder.apply(rec)
            obs = observation_from_lookahead(rec, cfg, table)
            slot = planner.choose_task(obs)
            robot = executor.choose_robot(obs, slot)
            sel = {"epoch": rec["epoch"], "slot": slot, "task_id": rec["tasks"][slot]["id"],
                   "robot_id": table.ids[robot], "policy": policy}
            spent["planner + executor"] += time.perf_counter() - t0
            cpu["planner + executor"] += time.thread_time() - c0
            out = timed("buffer.on_selection", buf.on_selection, decode("selection", encode("selection", sel)))
        elif kind == "summary":
            summary = rec
            out = []
        else:
            out = []
        queue.extend(out)
    wall = time.perf_counter() - t_start
    return {"wall_s": wall, "summary": summary, "spent_s": dict(spent), "cpu_s": dict(cpu), "count": dict(count),
            "bytes": dict(size), "keyframes": buf.la_encoder.keyframes, "deltas": buf.la_encoder.deltas,
            "fleet_keyframes": fs_enc.keyframes, "fleet_deltas": fs_enc.deltas}


# --------------------------------------------------------------------------------------
# subprocesses: wall time and peak memory
# --------------------------------------------------------------------------------------

def _vm_hwm_kb(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def _cpu_s(pid: int) -> float:
    """utime + stime [s] of a process so far (/proc/<pid>/stat)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0.0


def _node_name(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            args = f.read().split(b"\0")
    except OSError:
        return ""
    for a in args:
        a = a.decode(errors="replace")
        for name in ("fleet_sim", "task_buffer", "planner", "executor", "recorder", "composed", "markers"):
            if a.endswith(f"{name}.py") or a.endswith(f".{name}") or a == f"__node:={name}":
                return name
        if "sim_node.node" in a or a.endswith("sim_node/node.py"):
            return "fleet_sim"
    return ""


def _children(pid: int) -> list:
    out = []
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{tid}/children") as f:
                out += [int(c) for c in f.read().split()]
    except OSError:
        pass
    return out


def _watch_tree(pid: int, peaks: dict, cpu: dict, done: threading.Event) -> None:
    """Every 0.5 s until ``done``: the peak RSS [kB] (VmHWM) and CPU time [s] of each node
    process below ``pid``, by node name, and of ``pid`` itself (``dispatcher``: its own CPU, not
    its children's)."""
    while not done.wait(0.5):
        stack = [pid]
        while stack:
            p = stack.pop()
            stack += _children(p)
            name = _node_name(p) or ("dispatcher" if p == pid else "")  # the root: mrta-dispatcher's own process
            if name:
                peaks[name] = max(peaks.get(name, 0), _vm_hwm_kb(p))
                cpu[name] = max(cpu.get(name, 0.0), _cpu_s(p))


def realtime_run(cmd: list, wall_s: float) -> dict:
    """Run the real-time graph ``cmd`` for ``wall_s`` s (then SIGTERM: the dispatcher stops
    the graph), sampling the task_buffer's /mrta/metrics: ``samples`` = [(wall s, metrics)],
    and each node's peak memory / CPU time."""
    import signal

    import rclpy

    from mrta_msgs_py import topics
    from mrta_msgs_py.convert import metrics_values

    rclpy.init()
    node = rclpy.create_node("bench_scale_metrics")
    spec = topics.TOPICS[topics.METRICS]
    samples = []
    t0 = time.perf_counter()

    def on_metrics(msg):
        try:
            samples.append((time.perf_counter() - t0, metrics_values(msg)))
        except KeyError:
            pass

    node.create_subscription(spec.msg_class, topics.METRICS, on_metrics, spec.qos)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    peaks, cpu, done = {}, {}, threading.Event()
    watcher = threading.Thread(target=_watch_tree, args=(proc.pid, peaks, cpu, done), daemon=True)
    watcher.start()
    out = []
    reader = threading.Thread(target=lambda: out.append(proc.stdout.read()), daemon=True)
    reader.start()
    while time.perf_counter() - t0 < wall_s and proc.poll() is None:
        rclpy.spin_once(node, timeout_sec=0.2)
    finished = proc.poll() is not None
    if not finished:
        proc.send_signal(signal.SIGTERM)
    proc.wait(120)
    done.set()
    reader.join(10)
    node.destroy_node()
    rclpy.shutdown()
    return {"wall_s": time.perf_counter() - t0, "finished": finished, "rc": proc.returncode, "samples": samples,
            "node_peak_mb": {k: v / 1024.0 for k, v in peaks.items()}, "node_cpu_s": cpu,
            "output": out[0] if out else ""}


def backlog_table(samples: list, bin_s: float = 10.0) -> list:
    """Per ``bin_s`` of wall time: (wall end, sim time, tasks known, assigned, max buffer_len):
    open decisions pile up if buffer_len grows bin after bin while tasks keep arriving."""
    rows = []
    if not samples:
        return rows
    end = samples[-1][0]
    edge = bin_s
    while edge <= end + bin_s:
        chunk = [m for t, m in samples if edge - bin_s <= t < edge]
        if chunk:
            last = chunk[-1]
            rows.append((edge, float(last.get("now_s", 0.0)), int(last.get("tasks", 0)), int(last.get("assigned", 0)),
                         max(int(m.get("buffer_len", 0)) for m in chunk)))
        edge += bin_s
    return rows


def run_measured(cmd: list, env=None, *, watch_nodes: bool = False) -> dict:
    """Run ``cmd``; its wall time [s], peak RSS [MB] (``ru_maxrss``), stdout, return code,
    and with ``watch_nodes`` the peak RSS [MB] of each node process below it (VmHWM)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    peaks: dict = {}
    cpu: dict = {}
    done = threading.Event()

    def watch():
        _watch_tree(proc.pid, peaks, cpu, done)

    watcher = threading.Thread(target=watch, daemon=True)
    if watch_nodes:
        watcher.start()
    out_box = {}
    readers = [threading.Thread(target=lambda k=k, f=f: out_box.update({k: f.read()}), daemon=True)
               for k, f in (("out", proc.stdout), ("err", proc.stderr))]
    for r in readers:
        r.start()
    _, status, usage = os.wait4(proc.pid, 0)  # this child's own rusage (ru_maxrss)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    for r in readers:
        r.join()
    done.set()
    return {"wall_s": wall, "maxrss_mb": usage.ru_maxrss / 1024.0, "rc": proc.returncode,
            "cpu_s": usage.ru_utime + usage.ru_stime,  # the child and every descendant it waited for
            "stdout": out_box.get("out", ""), "stderr": out_box.get("err", ""),
            "node_peak_mb": {k: v / 1024.0 for k, v in peaks.items()}, "node_cpu_s": cpu}


def last_json(text: str) -> dict:
    for line in reversed(text.strip().splitlines()):
        line = line.strip()
        if line.startswith("{"):
            return json.loads(line)
    raise ValueError("no JSON line in the output")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=1000)
    ap.add_argument("--tasks", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=21)
    ap.add_argument("--policy", default="bfo")
    ap.add_argument("--modes", nargs="+", default=["offline", "inproc", "graph"],
                    choices=["offline", "inproc", "graph"])
    ap.add_argument("--realtime-s", type=float, default=0.0)
    ap.add_argument("--profile-nodes", default="", metavar="DIR",
                    help="graph mode: cProfile each node process into DIR/<module>.<pid>.prof "
                         "(bench/profile_hook; wall-clock profiles, so only where each node's time goes)")
    ap.add_argument("--profile-clock", default="wall", choices=["wall", "cpu"],
                    help="with --profile-nodes: the profiler's clock (cpu: each node's main-thread CPU time)")
    ap.add_argument("--dispatcher-args", default="", metavar="ARGS",
                    help="extra mrta-dispatcher flags for graph mode and the real-time run, one string "
                         "(e.g. \"--executor events\" or \"--compose\")")
    ap.add_argument("--offline-again", action="store_true",
                    help="run offline once more after the other modes: its spread within the run, and the "
                         "ratios against the mean of the two offline runs too")
    ap.add_argument("--out", default=os.path.join(REPO, "runs", "scale"))
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    sc = scale_scenario(args.robots, args.tasks, args.seed)
    path = os.path.join(args.out, f"{sc.name}.json")
    sc.save(path)
    print(f"scenario {path}: {args.robots} robots, {args.tasks} tasks, floor {sc.floor[0]:.0f} m, "
          f"{len(sc.dock_ids)} docks, arrivals up to {float(sc.task_arrival.max()):.0f} s")
    results = {}
    offline_cmd = [os.path.join(VENV_BIN, "mrta"), "evaluate", "--motion", "lqr_apf", "--policy", args.policy,
                   "--json", "--scenario", path]

    def run_offline(label: str) -> dict:
        r = run_measured(offline_cmd)
        if r["rc"] != 0:
            print(r["stderr"][-2000:])
            raise SystemExit(f"offline run failed: {' '.join(offline_cmd)}")
        print(f"{label:<8} {r['wall_s']:8.1f} s wall, {r['cpu_s']:8.1f} s CPU, peak {r['maxrss_mb']:.0f} MB   "
              f"({' '.join(offline_cmd)})")
        return r

    if "offline" in args.modes:
        results["offline"] = run_offline("offline")
    if "inproc" in args.modes:
        cmd = [sys.executable, "-c", "import json, sys; sys.path.insert(0, %r); from bench.bench_scale import "
               "in_process_lockstep as f; r = f(%r, %r); print(json.dumps(r))" % (REPO, path, args.policy)]
        r = run_measured(cmd)
        if r["rc"] != 0:
            print(r["stderr"][-2000:])
            raise SystemExit("in-process run failed")
        detail = last_json(r["stdout"])
        r["detail"] = detail
        results["inproc"] = r
        print(f"inproc   {r['wall_s']:8.1f} s wall, {r['cpu_s']:8.1f} s CPU, peak {r['maxrss_mb']:.0f} MB   "
              "(bench_scale.in_process_lockstep)")
        print(f"         lookaheads: {detail['keyframes']} keyframes, {detail['deltas']} deltas; fleet states: "
              f"{detail['fleet_keyframes']} keyframes, {detail['fleet_deltas']} deltas")
        print(f"         {'':>24} {'wall s':>8} {'CPU s':>8}")
        for k, v in sorted(detail["cpu_s"].items(), key=lambda kv: -kv[1]):
            print(f"         {k:>24} {detail['spent_s'][k]:8.2f} {v:8.2f}")
        for k, n in sorted(detail["count"].items()):
            print(f"         {k:>24} {n:8d} records, mean {detail['bytes'][k] / max(n, 1) / 1e3:8.1f} kB")
    if "graph" in args.modes:
        cmd = [os.path.join(VENV_BIN, "mrta-dispatcher"), "--lockstep", "--policy", args.policy, "--scenario", path,
               "--json", "--summary-file", os.path.join(args.out, "graph.json")] + shlex.split(args.dispatcher_args)
        env = None
        if args.profile_nodes:
            os.makedirs(args.profile_nodes, exist_ok=True)
            hook = os.path.join(REPO, "bench", "profile_hook")
            env = dict(os.environ, MRTA_PROFILE_DIR=os.path.abspath(args.profile_nodes),
                       MRTA_PROFILE_CLOCK=args.profile_clock,
                       PYTHONPATH=os.pathsep.join(filter(None, [hook, os.environ.get("PYTHONPATH", "")])))
        r = run_measured(cmd, env, watch_nodes=True)
        if r["rc"] != 0:
            print(r["stderr"][-3000:])
            raise SystemExit(f"graph run failed: {' '.join(cmd)}")
        results["graph"] = r
        print(f"graph    {r['wall_s']:8.1f} s wall, {r['cpu_s']:8.1f} s CPU (every process), largest process "
              f"{r['maxrss_mb']:.0f} MB (ru_maxrss)   "
              f"({' '.join(cmd)})")
        for k, v in sorted(r["node_peak_mb"].items()):
            print(f"         {k:>12} peak {v:8.0f} MB, CPU {r['node_cpu_s'].get(k, 0.0):8.1f} s (last sample)")
    if args.offline_again and "offline" in results:
        again = run_offline("offline2")
        first = results["offline"]
        a, b = last_json(first["stdout"]), last_json(again["stdout"])
        same = all(a[k] == b[k] for k in ("cost", "trto", "ttgt", "delivered", "makespan", "charges"))
        print(f"         offline twice: CPU {first['cpu_s']:.1f} / {again['cpu_s']:.1f} s, "
              f"wall {first['wall_s']:.1f} / {again['wall_s']:.1f} s; results {'identical' if same else 'DIFFER'}")
        for mode in ("inproc", "graph"):
            if mode in results:
                r = results[mode]
                print(f"{mode:>8}: CPU {r['cpu_s'] / first['cpu_s']:.2f}x / {r['cpu_s'] / again['cpu_s']:.2f}x / "
                      f"{2 * r['cpu_s'] / (first['cpu_s'] + again['cpu_s']):.2f}x, wall "
                      f"{r['wall_s'] / first['wall_s']:.2f}x / {r['wall_s'] / again['wall_s']:.2f}x / "
                      f"{2 * r['wall_s'] / (first['wall_s'] + again['wall_s']):.2f}x "
                      "(against the first offline / the second / their mean)")
    keys = ("cost", "trto", "ttgt", "delivered", "makespan", "charges")
    summaries = {}
    if "offline" in results:
        summaries["offline"] = last_json(results["offline"]["stdout"])
    if "inproc" in results:
        summaries["inproc"] = results["inproc"]["detail"]["summary"]
    if "graph" in results:
        with open(os.path.join(args.out, "graph.json")) as f:
            summaries["graph"] = json.load(f)
    for mode in ("inproc", "graph"):
        if mode not in summaries:
            continue
        line = f"{mode:>8}:"
        if "offline" in summaries:
            same = all(summaries[mode][k] == summaries["offline"][k] for k in keys)
            line += (f" {results[mode]['wall_s'] / results['offline']['wall_s']:.2f}x offline wall,"
                     f" {results[mode]['cpu_s'] / results['offline']['cpu_s']:.2f}x offline CPU;"
                     f" {', '.join(keys)} {'equal to' if same else 'DIFFER from'} offline's")
        if mode == "graph" and "inproc" in summaries:
            same = [tuple(a) for a in summaries["graph"]["assignments"]] == \
                [tuple(a) for a in summaries["inproc"]["assignments"]]
            line += f"; assignments {'equal to' if same else 'DIFFER from'} inproc's"
        print(line)
    if "offline" in summaries:
        o = summaries["offline"]
        print(f"         offline: cost {o['cost']:.1f}, delivered {o['delivered']}, makespan {o['makespan']:.1f} s")
    if args.realtime_s > 0:
        cmd = [os.path.join(VENV_BIN, "mrta-dispatcher"), "--rtf", "1", "--policy", args.policy, "--scenario", path,
               "--json", "--summary-file", os.path.join(args.out, "realtime.json")] + shlex.split(args.dispatcher_args)
        r = realtime_run(cmd, args.realtime_s)
        print(f"realtime {r['wall_s']:8.1f} s wall ({'finished' if r['finished'] else 'stopped by SIGTERM'}), "
              f"rc {r['rc']}   ({' '.join(cmd)})")
        for k, v in sorted(r["node_peak_mb"].items()):
            print(f"         {k:>12} peak {v:8.0f} MB, CPU {r['node_cpu_s'].get(k, 0.0):8.1f} s (last sample)")
        print(f"         /mrta/metrics samples: {len(r['samples'])}; per 10 s of wall time:")
        print(f"         {'wall s':>8} {'sim s':>8} {'tasks':>6} {'assigned':>8} {'max buffer_len':>14}")
        for row in backlog_table(r["samples"]):
            print(f"         {row[0]:8.0f} {row[1]:8.1f} {row[2]:6d} {row[3]:8d} {row[4]:14d}")
        if r["samples"]:
            t_w, m = r["samples"][-1]
            print(f"         last sample: wall {t_w:.1f} s, sim {float(m.get('now_s', 0)):.1f} s "
                  f"(rtf achieved {float(m.get('now_s', 0)) / max(t_w, 1e-9):.2f} incl. start-up)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
