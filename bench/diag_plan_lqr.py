"""Why ``plan`` was above BFO under ``--motion lqr_apf``: its scores against the simulator's.

    python bench/diag_plan_lqr.py --scenario runs/scen/gaussian/s10000.json --window 0 \\
        --from-epoch 150 --epochs 4
    python bench/diag_plan_lqr.py --scenario runs/scen/gaussian/s10000.json --window 20 \\
        --from-epoch 150 --epochs 4

Runs ``plan`` (``budget_ms``, ``window``) on the LQR + APF simulator. At the first ``epochs``
epochs from ``from_epoch`` on where plan departs from BFO, for each root candidate c it prints

* ``J1``: plan's level-1 score (commit c, BFO to the end of the known work, in the engine);
* ``eng``: the engine's score of c with the scenario's whole future (commit c, BFO to the end
  of the episode, kinematic, from the snapshot of the simulated fleet);
* ``sim``: the same trajectory realised: a deep copy of the environment commits c and BFO runs
  to the end of the episode **on the simulator** (the cost of the rest of the episode);

and, per epoch, ``sim - eng`` of BFO's own pair and of plan's pick. ``eng`` and ``sim`` start
from the same state and follow the same policy; they differ only by the simulator's motion
against the kinematic estimates. What it showed (docs/planning.md): the snapshot is right
(commit costs equal the environment's to the bit; free times within about a second), but
over a BFO tail of a few hundred tasks the per-task second of difference reorders later
decisions, ``eng`` and ``sim`` drift apart by hundreds of metres, and plan's pick is the
candidate whose engine score is the most optimistic (winner's curse): sim - eng is much larger
for plan's pick than for BFO's pair. With ``--window 20`` the scores are over 20 tasks and the
picks stop being the divergence.
"""
import argparse
import copy
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from mrta_ros.core.env import DispatchEnv  # noqa: E402
from mrta_ros.core.plan import engine as E  # noqa: E402
from mrta_ros.core.plan.planner import PlanConfig, PlanPolicy  # noqa: E402
from mrta_ros.core.policies import BFOPolicy  # noqa: E402
from mrta_ros.core.scenario import load_scenario  # noqa: E402


def bfo_pair(obs):
    b = BFOPolicy()
    s = b.choose_task(obs)
    return s, b.choose_robot(obs, s)


def sim_tail(env, obs) -> float:
    """Cost of BFO from ``obs`` to the end of the episode on ``env`` (mutated)."""
    total = 0.0
    while obs is not None:
        obs, reward, _ = env.step(*bfo_pair(obs))
        total -= reward
    return total


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--budget-ms", type=float, default=10.0)
    ap.add_argument("--window", type=int, default=0, help="plan's window (0: the whole buffer)")
    ap.add_argument("--from-epoch", type=int, default=150)
    ap.add_argument("--epochs", type=int, default=4)
    args = ap.parse_args(argv)
    env = DispatchEnv(load_scenario(args.scenario), motion="lqr_apf")
    obs = env.reset()
    plan = PlanPolicy(PlanConfig(budget_ms=args.budget_ms, window=args.window)).attach(env)
    k, shown, gaps = 0, 0, []
    while obs is not None and shown < args.epochs:
        pick = plan.decide(obs)
        base = bfo_pair(obs)
        if k >= args.from_epoch and pick != base:
            cands, j1, _ = plan.last
            print(f"epoch {k} t={env.now:.1f} s, buffer {len(env.buffer)}: plan {pick}, BFO {base}")
            gap = {}
            for c, score in zip(cands, j1, strict=True):
                sn = E.snapshot(env, future="scenario")
                sn.advance()
                eng = sn.commit(*c) + sn.bfo_rollout()
                e2 = copy.deepcopy(env)
                o2, reward, _ = e2.step(*c)
                sim = -reward + sim_tail(e2, o2)
                tag = " <- plan" if c == pick else (" <- BFO" if c == base else "")
                print(f"  {c}: J1 {score:9.1f}  eng {eng:9.1f}  sim {sim:9.1f}  sim-eng {sim - eng:7.1f}{tag}")
                gap[c] = sim - eng
            gaps.append((gap.get(base, np.nan), gap.get(pick, np.nan)))
            shown += 1
        obs, _, _ = env.step(*pick)
        k += 1
    if gaps:
        g = np.array(gaps)
        print(f"mean sim - eng: BFO's pair {np.nanmean(g[:, 0]):.1f}, plan's pick {np.nanmean(g[:, 1]):.1f} "
              f"over {len(g)} epochs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
