"""The task_buffer's, planner's and executor's per-state work, replayed on the texts of a real run.

    python bench/bench_buffer_state.py --capture FILE [--robots 1000] [--tasks 1000]
    python bench/bench_buffer_state.py --tree old=DIR --tree new=DIR [--corpus FILE] [--rounds 3]

``--capture`` runs the lockstep protocol in one process on ``bench_scale``'s scenario
(``bench_scale.in_process_lockstep(capture=...)``) and writes every fleet_state it sends, as
the wire text (``records.encode`` of the delta encoder's record), to ``FILE`` (one JSON line
each; the first line names the scenario file). At 1000 x 1000 the tasks arrive at the full
scenario's rate, so each state carries the full size's load.

The replay (``--replay FILE``, what each ``--tree`` run does in a child process with
``PYTHONPATH=DIR``, so it imports that tree's code) feeds those texts, in order, to what the
task_buffer node does with a fleet state without rclpy: ``records.decode``,
``FleetStateDecoder.apply``, ``BufferSession.on_fleet_state``, ``store.persist_outputs`` into a
fresh sqlite ``TaskStore`` (as ``TaskBufferNode._emit``: the store is on by default) and
``records.encode`` of every output (what ``RecordPublisher.publish`` does). A lookahead output
goes through the planner's and the executor's side (each: ``records.decode`` of the text,
its own ``LookaheadDecoder.apply``, ``observation_from_lookahead``, then BFO), and the
selection back to ``BufferSession.on_selection`` (decoded, persisted, its outputs encoded).
CPU time of the thread (``time.thread_time``) per stage, summed over the run.

Every replay prints a digest of every output text (the lookahead stream id fixed), of the
selections and of the store at the end: both trees must print the same digests (the same
wire text, the same decisions, the same store), which the driver checks. The driver runs the
trees alternating (A B A B ...) in ``--rounds`` rounds, each a fresh process, and prints per
stage the median over the rounds and the ratio.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from collections import defaultdict

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
#: summary fields measured in wall time (left out of the digest)
_WALL_KEYS = ("decide_seconds", "latency_p50_ms", "latency_p99_ms", "epoch_rtt_p50_ms", "epoch_rtt_p99_ms")


def capture(path: str, n_robots: int, n_tasks: int) -> None:
    sys.path.insert(0, REPO)
    from bench.bench_scale import in_process_lockstep, scale_scenario
    from mrta_msgs_py.records import encode

    sc = scale_scenario(n_robots, n_tasks)
    scen = os.path.abspath(os.path.splitext(path)[0] + f"-{sc.name}.json")
    sc.save(scen)
    captured: list = []
    res = in_process_lockstep(scen, "bfo", capture=captured)
    with open(path, "w") as f:
        f.write(json.dumps({"scenario": scen, "robots": n_robots, "tasks": n_tasks,
                            "cost": res["summary"]["cost"]}) + "\n")
        n = 0
        for kind, rec in captured:
            if kind == "fleet_state":
                f.write(json.dumps(encode(kind, rec)) + "\n")
                n += 1
    print(f"captured {n} fleet states of {n_robots} x {n_tasks} to {path} (cost {res['summary']['cost']})")


def replay(path: str) -> dict:
    """The node-side work on the captured texts (module docstring); JSON-able result."""
    from mrta_msgs_py.records import decode, encode
    from mrta_ros.core.config import ModelConfig
    from mrta_ros.core.env import DispatchEnv
    from mrta_ros.core.registry import make_policy
    from mrta_ros.core.scenario import load_scenario
    from mrta_ros.protocol.buffer_session import BufferSession
    from mrta_ros.protocol.codec import observation_from_lookahead
    from mrta_ros.protocol.delta import FleetStateDecoder, LookaheadDecoder
    from mrta_ros.protocol.remote_fleet import RemoteFleet
    from mrta_ros.protocol.store import TaskStore, persist_outputs

    with open(path) as f:
        head = json.loads(f.readline())
        texts = [json.loads(line) for line in f]
    cfg = ModelConfig()
    sc = load_scenario(head["scenario"])
    cpu = defaultdict(float)
    digest = hashlib.sha256()
    sel_digest = hashlib.sha256()
    tmp = tempfile.mkdtemp(prefix="bench_buffer_state_")
    store = TaskStore(os.path.join(tmp, "task_buffer.sqlite"))
    written: dict = {}
    clock = time.thread_time

    buf = BufferSession(DispatchEnv(sc, cfg, fleet=RemoteFleet, motion="lqr_apf"), lockstep=True)
    buf.la_encoder.stream = "0"  # the digest compares texts across processes
    s = buf.env.scenario
    with store.transaction():
        store.add_tasks(zip(s.task_ids, s.task_origin.tolist(), s.task_dest.tolist(), s.task_arrival.tolist(),
                            strict=True), replayed=True)
        store.set_meta("scenario_name", s.name)
    fs_dec = FleetStateDecoder()
    sides = {name: (LookaheadDecoder(), make_policy("bfo")) for name in ("planner", "executor")}
    n_states = n_la = 0

    def emit(outputs):
        """TaskBufferNode._emit without rclpy: persist, then encode each output (the publish)."""
        outputs = list(outputs)
        c0 = clock()
        if outputs:
            persist_outputs(store, buf, outputs, written)
        c1 = clock()
        cpu["buffer: store"] += c1 - c0
        las = []
        for kind, rec in outputs:
            if kind == "log":
                continue
            c1 = clock()
            text = encode(kind, rec)
            cpu[f"buffer: encode {kind}"] += clock() - c1
            if kind == "summary":  # its latency figures are wall times: the rest is compared
                text = encode(kind, {k: v for k, v in rec.items() if k not in _WALL_KEYS})
            digest.update(kind.encode() + b"\0" + text.encode() + b"\0")
            if kind == "lookahead":
                las.append(text)
        return las

    def decide(text):
        """The planner's and the executor's side of one lookahead; the selection record."""
        choice = {}
        for name, (dec, policy) in sides.items():
            c0 = clock()
            rec = decode("lookahead", text)
            c1 = clock()
            table = dec.apply(rec)
            c2 = clock()
            obs = observation_from_lookahead(rec, cfg, table)
            c3 = clock()
            if name == "planner":
                choice["slot"] = int(policy.choose_task(obs))
            else:
                choice["robot"] = table.ids[int(policy.choose_robot(obs, choice["slot"]))]
            c4 = clock()
            cpu[f"{name}: decode lookahead"] += c1 - c0
            cpu[f"{name}: LookaheadDecoder.apply"] += c2 - c1
            cpu[f"{name}: observation"] += c3 - c2
            cpu[f"{name}: policy"] += c4 - c3
        return {"epoch": rec["epoch"], "slot": choice["slot"], "task_id": rec["tasks"][choice["slot"]]["id"],
                "robot_id": choice["robot"], "policy": "bfo"}

    pending = emit(buf.sync_request())
    c_all = clock()
    for text in texts:
        c0 = clock()
        rec = decode("fleet_state", text)
        c1 = clock()
        full = fs_dec.apply(rec)
        c2 = clock()
        out = buf.on_fleet_state(full)
        c3 = clock()
        cpu["buffer: decode fleet_state"] += c1 - c0
        cpu["buffer: FleetStateDecoder.apply"] += c2 - c1
        cpu["buffer: session.on_fleet_state"] += c3 - c2
        n_states += 1
        pending = emit(out)
        while pending:
            la = pending.pop(0)
            n_la += 1
            sel = decide(la)
            sel_digest.update(json.dumps(sel, sort_keys=True).encode())
            c0 = clock()
            sel_text = encode("selection", sel)
            out = buf.on_selection(decode("selection", sel_text), sel_text)
            cpu["buffer: selection"] += clock() - c0
            pending += emit(out)
    total = clock() - c_all
    snap = store.snapshot()
    store_digest = hashlib.sha256(json.dumps(snap, sort_keys=True).encode()).hexdigest()
    store.close()
    return {"states": n_states, "lookaheads": n_la, "cpu_s": dict(cpu), "total_s": total,
            "outputs": digest.hexdigest()[:16], "selections": sel_digest.hexdigest()[:16],
            "store": store_digest[:16]}


def drive(trees: list, corpus: str, rounds: int) -> int:
    import statistics

    results = defaultdict(list)
    for r in range(rounds):
        for name, tree in trees:
            env = dict(os.environ, PYTHONPATH=os.path.abspath(tree))
            out = subprocess.run([sys.executable, os.path.abspath(__file__), "--replay", corpus], env=env,
                                 capture_output=True, text=True, cwd=tempfile.gettempdir())
            if out.returncode:
                print(out.stderr, file=sys.stderr)
                raise SystemExit(f"replay of {name} failed")
            res = json.loads(out.stdout.strip().splitlines()[-1])
            results[name].append(res)
            print(f"round {r + 1} {name}: {res['total_s']:.2f} s CPU, outputs {res['outputs']} "
                  f"selections {res['selections']} store {res['store']}", flush=True)
    first = results[trees[0][0]][0]
    for name, _ in trees:
        for res in results[name]:
            for k in ("states", "lookaheads", "outputs", "selections", "store"):
                if res[k] != first[k]:
                    print(f"DIFFERENT {k}: {name} {res[k]} against {first[k]}")
    same = all(res[k] == first[k] for name, _ in trees for res in results[name]
               for k in ("outputs", "selections", "store"))
    print(f"corpus {corpus}: {first['states']} fleet states, {first['lookaheads']} lookaheads; "
          f"same outputs, selections and store on every run: {same}")
    stages = sorted({k for name, _ in trees for res in results[name] for k in res["cpu_s"]})
    names = [n for n, _ in trees]
    print(f"{'stage (CPU s, median of ' + str(rounds) + ')':<42}" + "".join(f"{n:>10}" for n in names)
          + (f"{'ratio':>8}" if len(names) == 2 else ""))
    for st in stages + ["total"]:
        vals = [statistics.median(res["cpu_s"].get(st, 0.0) if st != "total" else res["total_s"]
                                  for res in results[n]) for n in names]
        line = f"{st:<42}" + "".join(f"{v:10.3f}" for v in vals)
        if len(names) == 2:
            line += f"{vals[0] / max(vals[1], 1e-9):8.2f}"
        print(line)
    return 0 if same else 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--capture", metavar="FILE")
    ap.add_argument("--robots", type=int, default=1000)
    ap.add_argument("--tasks", type=int, default=1000)
    ap.add_argument("--replay", metavar="FILE")
    ap.add_argument("--tree", action="append", default=[], metavar="NAME=DIR")
    ap.add_argument("--corpus", default=os.path.join(REPO, "runs", "buffer_state", "states.jsonl"))
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args(argv)
    if args.capture:
        os.makedirs(os.path.dirname(os.path.abspath(args.capture)), exist_ok=True)
        capture(args.capture, args.robots, args.tasks)
        return 0
    if args.replay:
        print(json.dumps(replay(args.replay)))
        return 0
    if not args.tree:
        ap.error("give --capture, --replay or --tree NAME=DIR (one or two)")
    return drive([tuple(t.split("=", 1)) for t in args.tree], args.corpus, args.rounds)


if __name__ == "__main__":
    sys.exit(main())
