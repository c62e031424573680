"""Which half of a ``plan`` teacher helps the PPO networks? Task choice and robot choice swapped.

    PYTHONPATH=. python bench/distil_hybrid.py gaussian budget_ms=10,window=10 20000,20001,20002,20003

On each scenario (505 tasks, 10 robots, kinematic; use validation seeds 20000.., not the held-out
ones) it runs BFO and four policies: the task (LA slot) from the networks (mrtagent-ppo-DIST-10,
greedy) or from ``plan`` (the PlanConfig options given), and the robot for that slot from the
networks' executor or from ``plan`` (its robot when the slot is its own, else BFO's). It prints
each policy's cost / BFO per scenario and the mean, and how often the networks' slot is plan's
(``agree``, at the networks' own states). If "plan-task/nets-robot" is no better than the
networks, plan's task labels are worth something only with plan's robot, and refitting the
planner network alone to them cannot help (docs/training.md, session 7). The fifth policy,
"plan-over-nets-pairs", is plan scoring only the networks' own pairs (each feasible slot with the
executor's robot; the teacher of ``teacher_base: student``): the improvement available to the
planner network with its own executor.
"""
import sys

import numpy as np

from mrta_ros.core.env import DispatchEnv
from mrta_ros.core.evaluate import run_episode
from mrta_ros.core.plan.planner import PlanConfig, PlanPolicy
from mrta_ros.core.policies import BFOPolicy
from mrta_ros.core.rl.agent import resolve_checkpoint
from mrta_ros.core.rl.checkpoint import load_checkpoint
from mrta_ros.core.rl.networks import NumpyNet
from mrta_ros.core.rl.train import GreedyNets
from mrta_ros.core.scenario import generate_scenario

if len(sys.argv) != 4:
    sys.exit(__doc__)
dist, opts = sys.argv[1], sys.argv[2]
seeds = [int(s) for s in sys.argv[3].split(",")]
p, e, spec, _c, _m = load_checkpoint(resolve_checkpoint("mrtagent", f"mrtagent-ppo-{dist}-10"))
nets = GreedyNets({"planner": NumpyNet(p), "executor": NumpyNet(e)}, spec)


class Hybrid:
    def __init__(self, task_from, robot_from):
        self.plan = PlanPolicy(PlanConfig.parse(opts))
        self.t, self.r = task_from, robot_from
        self.agree = [0, 0]

    def attach(self, env):
        self.plan.attach(env)

    def choose_task(self, obs):
        ps = self.plan.choose_task(obs)
        ns = nets.choose_task(obs)
        self.agree[0] += ps == ns
        self.agree[1] += 1
        return ps if self.t == "plan" else ns

    def choose_robot(self, obs, slot):
        if self.r == "plan":
            return self.plan.choose_robot(obs, slot)
        return nets.choose_robot(obs, slot)


rows = {}
for s in seeds:
    sc = generate_scenario(dist=dist, n_tasks=505, n_robots=10, seed=s)
    bfo = run_episode(sc, BFOPolicy(), env=DispatchEnv(sc))["cost"]
    out = {}
    for t in ("nets", "plan"):
        for r in ("nets", "plan"):
            h = Hybrid(t, r)
            out[f"{t}-task/{r}-robot"] = run_episode(sc, h, env=DispatchEnv(sc))["cost"] / bfo
            if t == "nets" and r == "nets":
                out["agree"] = h.agree[0] / h.agree[1]
    pi = PlanPolicy(PlanConfig.parse(opts))
    pi.candidates = nets.slot_pairs
    out["plan-over-nets-pairs"] = run_episode(sc, pi, env=DispatchEnv(sc))["cost"] / bfo
    print(s, {k: round(v, 4) for k, v in out.items()}, flush=True)
    for k, v in out.items():
        rows.setdefault(k, []).append(v)
print("mean", {k: round(float(np.mean(v)), 4) for k, v in rows.items()})
