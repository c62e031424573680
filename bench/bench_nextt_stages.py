"""Where one in-process decision of a checkpoint spends its CPU time, stage by stage.

On bench_policy.py's random observations (L 5, 100 tasks behind, ``--robots`` N), times the
whole decision (``choose_task`` + ``choose_robot``, numpy engine) and each stage alone:
the planner's features and their parts (the pair / pair3 / rel extras, the nextt
continuation extras, of which the engine state of ``_cont_snapshot``), the executor's
features, both networks. Each figure: the minimum over 5 rounds of the median of 60 calls
of the thread's CPU time [us]. The stages overlap (a part is inside its parent) and are timed
alone, so they do not add up to the decision exactly. Not a test: nothing is asserted.

    OMP_NUM_THREADS=1 PYTHONPATH=. python bench/bench_nextt_stages.py [--robots 1000] [--checkpoint C]
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_policy import make_obs  # noqa: E402

from mrta_ros.core.rl import features as F  # noqa: E402
from mrta_ros.core.rl.agent import resolve_checkpoint  # noqa: E402
from mrta_ros.core.rl.checkpoint import load_checkpoint  # noqa: E402
from mrta_ros.core.rl.networks import MRTAgentPolicy  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=1000)
    ap.add_argument("--checkpoint", default="mrtagent-nextt-gaussian-10")
    args = ap.parse_args(argv)
    pl, ex, spec, _, _ = load_checkpoint(resolve_checkpoint("mrtagent", args.checkpoint))
    pol = MRTAgentPolicy(pl, ex, spec)
    rng = np.random.default_rng(0)
    obs = [make_obs(5, args.robots, rng, M=100) for _ in range(30)]
    W, H = obs[0].floor
    D, T = float(np.hypot(W, H)), spec.time_scale_s
    pis = {id(o): F.planner_inputs(o, spec) for o in obs}
    eis = {id(o): F.executor_inputs(o, 0, spec, task_feats=pis[id(o)].task_feats) for o in obs}

    def e(o):
        return np.asarray(o.elig, dtype=bool)

    stages = [("decision", lambda o: pol.choose_robot(o, pol.choose_task(o))),
              ("planner features", lambda o: F.planner_inputs(o, spec)),
              ("  pair extras only", lambda o: F._pair_task_extra(o, e(o), D, T, "pair")),
              ("  pair3 extras", lambda o: F._pair_task_extra(o, e(o), D, T, "pair3")),
              ("  rel extras", lambda o: F._rel_task_extra(o, e(o), T))]
    if spec.layout == "nextt":
        stages += [("  nextt extras", lambda o: F._nextt_task_extra(o, e(o), T)),
                   ("    reference engine state (_cont_snapshot)", lambda o: F._cont_snapshot(o))]
    stages += [("executor features", lambda o: F.executor_inputs(o, 0, spec, task_feats=pis[id(o)].task_feats)),
               ("planner network", lambda o: pol._np["planner"].logits_value(pis[id(o)].as_dict())),
               ("executor network", lambda o: pol._np["executor"].logits_value(eis[id(o)].as_dict()))]
    lines = [f"{args.checkpoint} (layout {spec.layout}), N {args.robots}, load average {os.getloadavg()[0]:.2f}; "
             "CPU us, min over 5 rounds of the median of 60"]
    for name, fn in stages:
        fn(obs[0])
        meds = []
        for _ in range(5):
            ts = []
            for r in range(60):
                o = obs[r % len(obs)]
                t0 = time.thread_time_ns()
                fn(o)
                ts.append(time.thread_time_ns() - t0)
            meds.append(np.median(ts) / 1e3)
        lines.append(f"{name:<46} {min(meds):>9.1f}")
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
