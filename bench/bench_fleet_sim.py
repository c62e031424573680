"""fleet_sim's per-state work on the inputs of a real lockstep run, in one process (thread CPU).

    python bench/bench_fleet_sim.py [--robots 1000] [--tasks 1000] [--rounds 3]
                                    [--tree NAME=DIR ...] [--env plain rclpy dds] [--cprofile]

Corpus: every record the task_buffer sends to fleet_sim in the lockstep protocol run in one
process (``bench_scale.in_process_lockstep(capture=...)`` on ``bench_scale``'s scenario: step
requests, assignments, fleet commands, in order), written once to ``<out>/inputs-*.pkl``.

A round replays them on a fresh ``SimSession`` as fleet_sim does for each (``SimSession.on_*``,
then ``FleetStateEncoder.encode``, then ``records.encode``, or ``records.encode_built`` where the
tree's node uses it) and reports this thread's CPU time (``time.thread_time``; after
``gc.freeze()``, as the nodes) per stage: ``session`` (physics, ``SimFleet.refresh`` and the state,
of which ``refresh`` and ``state`` = ``fleet_state_record`` are also shown), ``delta`` and
``encode``, and a SHA-256 of every wire text in order (``boot`` and ``stream`` fixed, and
``extra.sim_seconds``, the simulator's wall time, set to 0), so that two code trees' texts can
be compared to the byte.

``--tree NAME=DIR`` (repeatable): each round runs one fresh process per tree (``PYTHONPATH=DIR``,
so that it imports that tree's code), trees alternating A B A B ...; the digests must agree.
``--env``: what else the replaying process holds, to find why the same simulation code
seemed to cost more CPU in the graph's fleet_sim than in ``mrta evaluate`` (docs/scale.md):
``plain``; ``rclpy`` = rclpy initialised and a node spun by a second thread, idle;
``dds`` = the same node also publishing a 100 kB ``std_msgs/String`` every 10 ms from a third
thread to its own subscription (Fast DDS's threads and the spin thread busy beside the main
thread). Needs the DDS lock and a ROS_DOMAIN_ID for ``rclpy`` / ``dds``.
``--cprofile``: also replay once under cProfile with each clock (``time.perf_counter``,
the default of ``python -m cProfile``, and ``time.thread_time``, ``bench/profile_hook``'s
``cpu`` clock), and print ``SimFleet.refresh``'s cumulative time and ``numpy.asarray``'s own
time under each, against the unprofiled thread CPU of the same replay.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import pickle
import subprocess
import sys
import time
from collections import defaultdict

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

SIM_INPUTS = ("step_done", "assignment", "fleet_command")


def capture_inputs(robots: int, tasks: int, out: str) -> tuple:
    """(scenario path, inputs path): the sim's inputs of a whole in-process lockstep run."""
    sys.path.insert(0, REPO)
    from bench.bench_scale import in_process_lockstep, scale_scenario
    from mrta_msgs_py.records import decode, encode

    os.makedirs(out, exist_ok=True)
    sc = scale_scenario(robots, tasks)
    path = os.path.join(out, f"{sc.name}.json")
    inputs = os.path.join(out, f"inputs-{sc.name}.pkl")
    if not os.path.exists(inputs):
        sc.save(path)
        captured: list = []
        in_process_lockstep(path, "bfo", capture=captured)
        # as fleet_sim gets them: through the wire codec
        rows = [(k, decode(k, encode(k, r))) for k, r in captured if k in SIM_INPUTS]
        with open(inputs + ".tmp", "wb") as f:
            pickle.dump(rows, f)
        os.replace(inputs + ".tmp", inputs)
    return path, inputs


class _Env:
    """The ``--env`` surroundings of the replay (module docstring)."""

    def __init__(self, kind: str):
        self.kind = kind
        self.threads = []
        if kind == "plain":
            return
        import threading

        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from std_msgs.msg import String

        rclpy.init()
        self.node = rclpy.create_node("bench_fleet_sim")
        self.ex = SingleThreadedExecutor()
        self.ex.add_node(self.node)
        self.stop = threading.Event()
        self.received = 0

        def spin():
            while not self.stop.is_set():
                self.ex.spin_once(timeout_sec=0.05)

        self.threads.append(threading.Thread(target=spin, daemon=True))
        if kind == "dds":
            pub = self.node.create_publisher(String, "/bench_fleet_sim/load", 10)

            def on_msg(_msg):
                self.received += 1

            self.node.create_subscription(String, "/bench_fleet_sim/load", on_msg, 10)
            payload = String(data="x" * 100_000)

            def load():
                while not self.stop.wait(0.01):
                    pub.publish(payload)

            self.threads.append(threading.Thread(target=load, daemon=True))
        for t in self.threads:
            t.start()

    def close(self) -> None:
        if self.kind == "plain":
            return
        import rclpy

        self.stop.set()
        for t in self.threads:
            t.join(5)
        self.node.destroy_node()
        rclpy.shutdown()


def replay(path: str, inputs: str, env_kind: str = "plain", profile_clock: str = "") -> dict:
    """One replay (module docstring); run inside the tree's own process."""
    import numpy as np  # noqa: F401  (imported before the clock starts, as in the node)

    from mrta_msgs_py import records

    encode = getattr(records, "encode_built", records.encode)  # what this tree's fleet_sim node calls
    from mrta_ros.core.config import ModelConfig
    from mrta_ros.core.scenario import load_scenario
    from mrta_ros.protocol.delta import FleetStateEncoder
    from sim_node.fleet import SimFleet
    from sim_node.session import SimSession

    with open(inputs, "rb") as f:
        rows = pickle.load(f)
    env = _Env(env_kind)
    clock = time.thread_time
    cpu = defaultdict(float)
    sc = load_scenario(path)
    sim = SimSession(SimFleet(sc, ModelConfig()), sc.robot_ids, sc.task_ids, lockstep=True)
    sim.boot = "1-1"
    enc = FleetStateEncoder(stream="be0c4")
    fleet = sim.fleet
    raw_refresh, raw_state = fleet.refresh, sim.state

    def refresh(*a, **k):
        c0 = clock()
        try:
            return raw_refresh(*a, **k)
        finally:
            cpu["refresh"] += clock() - c0

    def state(*a, **k):
        c0 = clock()
        try:
            return raw_state(*a, **k)
        finally:
            cpu["state"] += clock() - c0

    fleet.refresh, sim.state = refresh, state
    handlers = {"step_done": sim.on_step, "assignment": sim.on_assignment, "fleet_command": sim.on_command}
    digest = hashlib.sha256()
    n_bytes = 0
    prof = None
    if profile_clock:
        import cProfile

        prof = cProfile.Profile(time.thread_time) if profile_clock == "thread_time" else cProfile.Profile()
        prof.enable()
    import gc

    gc.collect()
    gc.freeze()  # as runtime.common.run_nodes before spinning: the collector scans only what the run makes
    c_all = clock()
    for kind, rec in [(None, None)] + rows:
        c0 = clock()
        out = sim.state() if kind is None else handlers[kind](rec)
        c1 = clock()
        if out is None:
            cpu["session"] += c1 - c0
            continue
        if "sim_seconds" in out.get("extra", ()):
            out["extra"]["sim_seconds"] = 0.0  # the simulator's own wall time: the one varying field
        arrays = getattr(sim, "arrays_of", None)  # fleet_sim's own float columns (this tree's node passes them)
        d = enc.encode(out, arrays=arrays(out)) if arrays is not None else enc.encode(out)
        c2 = clock()
        text = encode("fleet_state", d)
        c3 = clock()
        cpu["session"] += c1 - c0
        cpu["delta"] += c2 - c1
        cpu["encode"] += c3 - c2
        digest.update(text.encode())
        digest.update(b"\n")
        n_bytes += len(text)
    cpu["all"] = clock() - c_all
    result = {"cpu_s": dict(cpu), "digest": digest.hexdigest(), "states": enc.frame + 1, "bytes": n_bytes,
              "env": env_kind}
    if prof is not None:
        prof.disable()
        import pstats

        st = pstats.Stats(prof).stats
        for (file, _, fn), (_, _, tt, ct, _) in st.items():
            if fn == "refresh" and file.endswith("fleet.py") and "sim_node" in file:
                result["prof_refresh_s"] = ct
            if fn == "<built-in method numpy.asarray>" or fn.endswith("numpy.asarray>"):
                result["prof_asarray_s"] = tt
        result["profile_clock"] = profile_clock
    if env_kind == "dds":
        result["received"] = env.received
    env.close()
    return result


def _child(tree: str, path: str, inputs: str, env_kind: str, profile_clock: str = "") -> dict:
    code = ("import json, sys; sys.path.insert(0, %r); sys.path.insert(0, %r); "
            "from bench_fleet_sim import replay; print(json.dumps(replay(%r, %r, %r, %r)))"
            % (os.path.join(REPO, "bench"), tree, path, inputs, env_kind, profile_clock))
    env = dict(os.environ, PYTHONPATH=tree, OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "1"))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tree)
    if out.returncode != 0:
        raise SystemExit(f"replay in {tree} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=1000)
    ap.add_argument("--tasks", type=int, default=1000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--tree", action="append", default=[], metavar="NAME=DIR",
                    help="a code tree to replay with (repeatable; default: this one)")
    ap.add_argument("--env", nargs="+", default=["plain"], choices=["plain", "rclpy", "dds"])
    ap.add_argument("--cprofile", action="store_true")
    ap.add_argument("--out", default=os.path.join(REPO, "runs", "fleet_sim_bench"))
    args = ap.parse_args(argv)
    trees = [t.split("=", 1) for t in args.tree] or [["this", REPO]]
    trees = [(name, os.path.abspath(d)) for name, d in trees]
    path, inputs = capture_inputs(args.robots, args.tasks, args.out)
    print(f"corpus {inputs}; trees {', '.join(f'{n}={d}' for n, d in trees)}; envs {' '.join(args.env)}; "
          f"{args.rounds} rounds")
    res = defaultdict(list)
    for r in range(args.rounds):
        for env_kind in args.env:
            for name, d in trees:
                out = _child(d, path, inputs, env_kind)
                res[(name, env_kind)].append(out)
                print(f"round {r} {name:>8} {env_kind:>6}: " + " ".join(
                    f"{k} {v:.2f}" for k, v in sorted(out["cpu_s"].items())) + f"  [{out['digest'][:12]}]",
                    flush=True)
    digests = {o["digest"] for v in res.values() for o in v}
    print(f"states per replay: {next(iter(res.values()))[0]['states']}, wire text "
          f"{next(iter(res.values()))[0]['bytes'] / 1e6:.1f} MB; wire texts "
          f"{'IDENTICAL in every replay' if len(digests) == 1 else 'DIFFER: ' + ', '.join(sorted(digests))}")
    stages = ("all", "session", "refresh", "state", "delta", "encode")
    print(f"{'tree':>8} {'env':>6} " + " ".join(f"{s:>9}" for s in stages) + "   (thread CPU s, median of rounds)")
    med = {}
    for (name, env_kind), outs in res.items():
        med[(name, env_kind)] = {s: sorted(o["cpu_s"].get(s, 0.0) for o in outs)[len(outs) // 2] for s in stages}
        print(f"{name:>8} {env_kind:>6} " + " ".join(f"{med[(name, env_kind)][s]:9.2f}" for s in stages))
    base = trees[0][0]
    for name, _ in trees[1:]:
        for env_kind in args.env:
            a, b = med[(base, env_kind)], med[(name, env_kind)]
            print(f"{name} / {base} ({env_kind}): " + " ".join(
                f"{s} {b[s] / max(a[s], 1e-12):.3f}" for s in stages))
    for env_kind in args.env[1:]:
        for name, _ in trees:
            a, b = med[(name, args.env[0])], med[(name, env_kind)]
            print(f"{name}: {env_kind} / {args.env[0]}: " + " ".join(
                f"{s} {b[s] / max(a[s], 1e-12):.3f}" for s in stages))
    if args.cprofile:
        name, d = trees[-1]
        for clock in ("perf_counter", "thread_time"):
            out = _child(d, path, inputs, "plain", clock)
            print(f"cProfile ({clock} clock), {name}: refresh {out.get('prof_refresh_s', 0):.2f} s, numpy.asarray "
                  f"{out.get('prof_asarray_s', 0):.2f} s; unprofiled thread CPU of refresh (median above) "
                  f"{med[(name, 'plain')]['refresh'] if (name, 'plain') in med else float('nan'):.2f} s "
                  f"(this replay's own refresh, timed with the profiler on: {out['cpu_s']['refresh']:.2f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
