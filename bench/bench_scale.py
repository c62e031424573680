"""1000 robots live (issue 16, part 3): the graph's lockstep run against ``mrta evaluate``.

    python bench/bench_scale.py [--robots 1000] [--tasks 3000] [--policy bfo] [--modes offline inproc graph]
                                [--realtime-s 0] [--out runs/scale]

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

def in_process_lockstep(path: str, policy: str) -> dict:
    """The lockstep protocol in one process (module docstring, ``inproc``)."""
    import copy
    from collections import defaultdict

    from mrta_msgs_py.records import decode, encode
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

    def timed(key, fn, *a):
        t0 = time.perf_counter()
        out = fn(*a)
        spent[key] += time.perf_counter() - t0
        return out

    queue = [("fleet_state", sim.state())]
    summary = None
    while queue:
        kind, rec = queue.pop(0)
        if kind == "log":
            continue
        if kind == "fleet_state":
            rec = timed("delta fleet_state", fs_enc.encode, rec)
        text = timed(f"encode {kind}", encode, kind, rec)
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
            t0 = time.perf_counter()
            table = decoder.apply(rec)
            obs = observation_from_lookahead(rec, cfg, table)
            slot = planner.choose_task(obs)
            robot = executor.choose_robot(obs, slot)
            sel = {"epoch": rec["epoch"], "slot": slot, "task_id": rec["tasks"][slot]["id"],
                   "robot_id": table.ids[robot], "policy": policy}
            spent["planner + executor"] += time.perf_counter() - t0
            out = timed("buffer.on_selection", buf.on_selection, decode("selection", encode("selection", sel)))
        elif kind == "summary":
            summary = rec
            out = []
        else:
            out = []
        queue.extend(out)
    wall = time.perf_counter() - t_start
    return {"wall_s": wall, "summary": summary, "spent_s": dict(spent), "count": dict(count),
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


def run_measured(cmd: list, env=None, *, watch_nodes: bool = False) -> dict:
    """Run ``cmd``; its wall time [s], peak RSS [MB] (``ru_maxrss``), stdout, return code,
    and with ``watch_nodes`` the peak RSS [MB] of each node process below it (VmHWM)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    peaks: dict = {}
    done = threading.Event()

    def watch():
        while not done.wait(0.5):
            stack = [proc.pid]
            while stack:
                p = stack.pop()
                kids = _children(p)
                stack += kids
                name = _node_name(p)
                if name:
                    peaks[name] = max(peaks.get(name, 0), _vm_hwm_kb(p))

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
            "stdout": out_box.get("out", ""), "stderr": out_box.get("err", ""),
            "node_peak_mb": {k: v / 1024.0 for k, v in peaks.items()}}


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
    ap.add_argument("--out", default=os.path.join(REPO, "runs", "scale"))
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    sc = scale_scenario(args.robots, args.tasks, args.seed)
    path = os.path.join(args.out, f"{sc.name}.json")
    sc.save(path)
    print(f"scenario {path}: {args.robots} robots, {args.tasks} tasks, floor {sc.floor[0]:.0f} m, "
          f"{len(sc.dock_ids)} docks, arrivals up to {float(sc.task_arrival.max()):.0f} s")
    results = {}
    if "offline" in args.modes:
        cmd = [os.path.join(VENV_BIN, "mrta"), "evaluate", "--motion", "lqr_apf", "--policy", args.policy, "--json",
               "--scenario", path]
        r = run_measured(cmd)
        if r["rc"] != 0:
            print(r["stderr"][-2000:])
            raise SystemExit(f"offline run failed: {' '.join(cmd)}")
        results["offline"] = r
        print(f"offline  {r['wall_s']:8.1f} s wall, peak {r['maxrss_mb']:.0f} MB   ({' '.join(cmd)})")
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
        print(f"inproc   {r['wall_s']:8.1f} s wall, peak {r['maxrss_mb']:.0f} MB   (bench_scale.in_process_lockstep)")
        print(f"         lookaheads: {detail['keyframes']} keyframes, {detail['deltas']} deltas; fleet states: "
              f"{detail['fleet_keyframes']} keyframes, {detail['fleet_deltas']} deltas")
        for k, v in sorted(detail["spent_s"].items(), key=lambda kv: -kv[1]):
            print(f"         {k:>24} {v:8.2f} s")
        for k, n in sorted(detail["count"].items()):
            print(f"         {k:>24} {n:8d} records, mean {detail['bytes'][k] / max(n, 1) / 1e3:8.1f} kB")
    if "graph" in args.modes:
        cmd = [os.path.join(VENV_BIN, "mrta-dispatcher"), "--lockstep", "--policy", args.policy, "--scenario", path,
               "--json", "--summary-file", os.path.join(args.out, "graph.json")]
        r = run_measured(cmd, watch_nodes=True)
        if r["rc"] != 0:
            print(r["stderr"][-3000:])
            raise SystemExit(f"graph run failed: {' '.join(cmd)}")
        results["graph"] = r
        print(f"graph    {r['wall_s']:8.1f} s wall, dispatcher peak {r['maxrss_mb']:.0f} MB   ({' '.join(cmd)})")
        for k, v in sorted(r["node_peak_mb"].items()):
            print(f"         {k:>12} peak {v:8.0f} MB")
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
            line += (f" {results[mode]['wall_s'] / results['offline']['wall_s']:.2f}x offline wall;"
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
               "--json", "--timeout-s", str(args.realtime_s), "--summary-file", os.path.join(args.out, "realtime.json")]
        r = run_measured(cmd, watch_nodes=True)
        print(f"realtime {r['wall_s']:8.1f} s wall, rc {r['rc']}   ({' '.join(cmd)})")
        for k, v in sorted(r["node_peak_mb"].items()):
            print(f"         {k:>12} peak {v:8.0f} MB")
        try:
            print("         " + json.dumps(last_json(r["stdout"]))[:2000])
        except ValueError:
            print(r["stdout"][-1500:], r["stderr"][-1500:])
    return 0


if __name__ == "__main__":
    sys.exit(main())
