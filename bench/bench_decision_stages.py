"""Where one decision's in-process time goes, stage by stage, at each fleet size.

    python bench/bench_decision_stages.py [--robots 10 100] [--decisions 300] [--policy bfo]
                                          [--keyframe-every 0 1]

The decision path of the real-time graph without DDS, timed per stage (``stage_times``; its
per-decision sum is ``bench_ros_latency``'s in-process baseline): the task_buffer's
``BufferSession.on_tasks`` (request -> lookahead record), the lookahead's wire ``encode``
(task_buffer) and ``decode`` (planner and executor each), ``observation_from_lookahead``,
the policy's ``choose_task`` and ``choose_robot``, the codec of the two selection records
(the planner's half and the complete selection), and ``BufferSession.on_selection``
(validate and commit). ``critical_path`` is the sum of the stage medians: the graph's path,
where the executor decodes the lookahead while the planner does.

Also, as a same-run reference for the codec: ``json.dumps`` / ``json.loads`` of the same
lookahead text with no validation and no parse hooks (what the wire codec adds on top of the
standard library is its duplicate-key and finite-number checks and the schema validation).
Medians in ms; the first 20 decisions are left out (warm-up).
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import tempfile
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

STAGES = ("on_tasks", "encode_lookahead", "decode_lookahead", "observation", "choose_task", "choose_robot",
          "selection_codec", "on_selection")


def stage_times(n_robots: int, n: int, policy: str = "bfo", keyframe_every: int | None = None) -> dict:
    """Per decision [s], an array for each of STAGES and of the stdlib references
    (``json_dumps``, ``json_loads``); and ``lookahead_bytes``, the last lookahead's size."""
    from bench.bench_ros_latency import world
    from mrta_msgs_py.records import decode, encode
    from mrta_ros.core.config import ModelConfig
    from mrta_ros.core.env import DispatchEnv
    from mrta_ros.core.registry import make_policy
    from mrta_ros.core.scenario import scenario_from_dict
    from mrta_ros.protocol.buffer_session import BufferSession
    from mrta_ros.protocol.codec import observation_from_lookahead
    from mrta_ros.protocol.delta import LookaheadDecoder
    from mrta_ros.protocol.remote_fleet import RemoteFleet

    doc = world(n_robots, tempfile.mktemp(suffix=".json"))
    env = DispatchEnv(scenario_from_dict(doc), ModelConfig(), fleet=RemoteFleet)
    kw = {} if keyframe_every is None else {"keyframe_every": keyframe_every}
    buf = BufferSession(env, lockstep=False, expect_requests=True, **kw)
    decoder = LookaheadDecoder()  # the planner's and executor's decoder (runtime.common.lookahead_observation)
    buf.waiting_state = False
    pol = make_policy(policy)
    rng = np.random.default_rng(1)
    t = {k: [] for k in STAGES + ("json_dumps", "json_loads", "cpu")}
    size = 0
    for i in range(n):
        o, d = rng.uniform(1, 63, 2).tolist(), rng.uniform(1, 63, 2).tolist()
        cpu0 = time.thread_time()
        ts = [time.perf_counter()]
        res = buf.on_tasks([{"id": f"b{i}", "origin": o, "destination": d, "arrival": 0.0}])
        ts.append(time.perf_counter())
        la = [r for k, r in res if k == "lookahead"][0]
        text = encode("lookahead", la)
        ts.append(time.perf_counter())
        la = decode("lookahead", text)
        table = decoder.apply(la)
        ts.append(time.perf_counter())
        obs = observation_from_lookahead(la, env.cfg, table)
        ts.append(time.perf_counter())
        slot = pol.choose_task(obs)
        ts.append(time.perf_counter())
        robot = pol.choose_robot(obs, slot)
        ts.append(time.perf_counter())
        half = decode("selection", encode("selection", {"epoch": la["epoch"], "slot": slot, "policy": policy,
                                                         "task_id": la["tasks"][slot]["id"]}))
        sel = decode("selection", encode("selection", dict(half, robot_id=table.ids[robot])))
        ts.append(time.perf_counter())
        buf.on_selection(sel)
        ts.append(time.perf_counter())
        t["cpu"].append(time.thread_time() - cpu0)
        for k, (a, b) in zip(STAGES, itertools.pairwise(ts), strict=True):
            t[k].append(b - a)
        a = time.perf_counter()
        json.dumps(la, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
        b = time.perf_counter()
        json.loads(text)
        t["json_dumps"].append(b - a)
        t["json_loads"].append(time.perf_counter() - b)
        size = len(text)
        buf.waiting_state = False  # no fleet: pretend the echo came back unchanged
        env.fleet._idle[:] = True
        env.fleet.n_pending[:] = 0
    out = {k: np.array(v) for k, v in t.items()}
    out["lookahead_bytes"] = size
    return out


def stages(n_robots: int, n: int, policy: str, keyframe_every: int | None = None) -> dict:
    """Median [ms] of each stage (the first 20 decisions left out), ``critical_path`` (the sum
    of the medians), and of the per-decision sum of the stages: ``p50``, ``p99``, ``max``."""
    t = stage_times(n_robots, n, policy, keyframe_every)
    out = {k: float(np.median(t[k][20:])) * 1e3 for k in STAGES + ("json_dumps", "json_loads")}
    out["lookahead_bytes"] = t["lookahead_bytes"]
    out["critical_path"] = sum(out[k] for k in STAGES)
    total = sum(t[k][20:] for k in STAGES) * 1e3
    out["p50"], out["p99"], out["max"] = (float(np.percentile(total, q)) for q in (50, 99, 100))
    cpu = t["cpu"][20:] * 1e3
    out["cpu_p50"], out["cpu_p99"], out["cpu_max"] = (float(np.percentile(cpu, q)) for q in (50, 99, 100))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[10, 100])
    ap.add_argument("--decisions", type=int, default=300)
    ap.add_argument("--policy", default="bfo")
    ap.add_argument("--keyframe-every", type=int, nargs="+", default=[0],
                    help="lookahead keyframe period(s), each a column of the same run (0: the task_buffer's "
                         "default, protocol.delta.KEYFRAME_EVERY; 1: every lookahead a keyframe listing every "
                         "robot, the wire format before deltas)")
    args = ap.parse_args(argv)
    cols = [(n, k) for n in args.robots for k in args.keyframe_every]
    rows = {(n, k): stages(n, args.decisions, args.policy, k or None) for n, k in cols}
    keys = STAGES + ("critical_path", "p50", "p99", "max", "cpu_p50", "cpu_p99", "cpu_max", "json_dumps",
                     "json_loads")
    print(f"in-process decision stages, policy {args.policy}, median ms over {args.decisions - 20} decisions "
          "(p50 / p99 / max: of the per-decision sum, wall; cpu_*: the same of the thread's CPU time, "
          "which a busy machine's preemption does not inflate)")
    print(f"{'robots':>18} " + " ".join(f"{n:>15}" for n, _ in cols))
    print(f"{'keyframe_every':>18} " + " ".join(f"{k or 'default':>15}" for _, k in cols))
    for k in keys:
        if k == "json_dumps":
            print("reference, same run: the standard library alone on the same (last) lookahead")
        print(f"{k:>18} " + " ".join(f"{rows[c][k]:>15.3f}" for c in cols))
    print(f"{'lookahead bytes':>18} " + " ".join(f"{rows[c]['lookahead_bytes']:>15d}" for c in cols))
    return 0


if __name__ == "__main__":
    sys.exit(main())
