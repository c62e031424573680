"""The paper's experiments re-run on this project's model: ``mrta tables -o docs/results.md``.

Every table evaluates MRTAgent beside BFO, FIFO and matching on generated
scenario sets whose seeds are printed with the table. MRTAgent is shown greedy
(the shipped behaviour) and as mean +- std over sampling seeds (the paper's
"evaluation seeds"). The paper's own figures stand beside ours where they exist.
"""
from __future__ import annotations

import time

import numpy as np

from ..core.config import ModelConfig
from ..core.env import DispatchEnv, Fault
from ..core.evaluate import run_episode
from ..core.registry import make_policy
from ..core.scenario import generate_scenario

DATASET_SEEDS = {"gaussian": [30000, 30001, 30002, 30003, 30004],
                 "uniform": [31000, 31001, 31002, 31003, 31004]}
SAMPLE_SEEDS = (0, 1, 2)

# The paper's tables (cost x 10^3), rows = its 5 datasets.
PAPER = {
    ("uniform", "uniform"): {"mrtagent": [13.49, 14.85, 13.72, 14.83, 14.47],
                             "bfo": [16.03, 17.72, 15.75, 16.97, 15.95],
                             "fifo": [16.69, 18.35, 16.49, 17.21, 16.40]},
    ("gaussian", "gaussian"): {"mrtagent": [18.23, 18.66, 19.10, 18.40, 18.67],
                               "bfo": [18.60, 19.06, 19.77, 19.83, 19.04],
                               "fifo": [19.08, 19.43, 20.41, 20.67, 19.73]},
    ("uniform", "gaussian"): {"mrtagent": [18.89, 19.50, 18.88, 18.77, 18.53],
                              "bfo": [19.06, 20.15, 19.04, 19.58, 20.43],
                              "fifo": [19.43, 20.56, 19.73, 19.65, 21.03]},
    ("gaussian", "uniform"): {"mrtagent": [15.84, 14.84, 13.98, 14.37, 14.82],
                              "bfo": [17.72, 17.25, 15.75, 16.92, 15.95],
                              "fifo": [18.35, 17.83, 16.49, 17.31, 16.40]},
    "trto": {"mrtagent": [8.44, 8.03, 7.59, 7.70, 8.20], "bfo": [8.48, 8.59, 8.62, 8.08, 8.49],
             "fifo": [8.63, 8.93, 9.11, 8.30, 9.22]},
    "ttgt": {"mrtagent": [11.38, 11.09, 10.79, 10.90, 10.70], "bfo": [11.68, 11.18, 11.20, 10.96, 10.81],
             "fifo": [11.93, 11.48, 11.56, 11.43, 11.25]},
    "30": {"mrtagent": [8.41, 8.93, 8.19, 7.49, 8.19], "bfo": [8.64, 9.27, 8.34, 7.63, 8.43],
           "fifo": [8.81, 9.63, 9.05, 8.53, 9.61]},
    "25": {"mrtagent": [9.25, 10.05, 9.34, 8.95, 8.70], "bfo": [9.56, 10.37, 9.57, 9.42, 9.13],
           "fifo": [9.76, 10.44, 9.92, 9.69, 9.32]},
    "2005": {"mrtagent": [223.44, 215.81, 218.44, 217.31, 214.67], "bfo": [237.2, 229.54, 230.08, 232.45, 227.45],
             "fifo": [279.38, 274.59, 277.88, 276.56, 274.31]},
}
BASELINES = ("bfo", "fifo", "matching")
FAULT_PLAN = ("fail:r3@560,fail:r7@600,recover:r3@750,add:r10@620,remove:r4@700,"
              "cancel:t60@500,cancel:t200@640,cancel:t400@580")


DIFFERENCES = """## Why our figures differ from the paper's

* **Same problem, not the same simulator.** We implement SPEC.md exactly (v_max 2 m/s, a_max 1 m/s^2,
  trapezoidal decision-time estimates, docs/model.md); the paper does not publish its code, time step or
  robot limits. Our TRTO sums are close to the paper's (~7.5e3 vs ~8.5e3 on gaussian data) but our TTGT
  sums are lower (~8.5e3 vs ~11e3), so every total is lower, for every policy.
* **FIFO is much worse than BFO here** (~28 % vs the paper's ~3 %). Both choose the robot the same way
  (earliest pick-up); the gap comes from the task choice. Arrivals overload the fleet for most of the
  episode (505 tasks in ~200 s for gaussian data, ~0.5 task/s for uniform, against ~0.3 task/s of fleet
  capacity), so the LA is always full and FIFO's oldest-first rule pays long empty trips (its TRTO is
  ~40 % above BFO's, where the paper's is ~5 % above). We cannot tell what in the paper's environment keeps
  its FIFO so close to BFO.
* **MRTAgent's margin over BFO is small.** In an always-full LA, BFO's earliest-pick-up rule is close to
  the best one-step choice; the Hungarian `matching` baseline, which looks at all LA tasks and robots at
  once, is only ~1-2 % better than BFO. Our learned policy is a behaviour clone of a six-weight pair-score
  rule learned by the cross-entropy method, then PPO on the executor (docs/training.md). On these
  5-dataset tables it is 0.4 % (gaussian) and 1.7 % (uniform) below BFO on data like its training data,
  and between +0.6 % and -1.0 % on the other distribution. On the 30-scenario sets of docs/training.md it
  is 2.2 % / 2.0 % below BFO (paired t -5 / -6). The paper reports 2-16 % below BFO; we reach only the
  low end of that. The paper's own recipe (its 6 / 4 features, PPO from scratch, 960 episodes) does not
  reach FIFO in our runs (docs/training.md, docs/learning_curve.png).
* **30 / 25 robots, 2005 tasks, faults** keep the paper's ordering of the baselines (BFO < FIFO), and the
  learned policy is 2-3.5 % below BFO on each. The 25-of-30 case masks five robots by failing them at
  t = 0 (the fault rules), which is what the paper does with a large time-until-free.
* **Realised on the simulator** the ordering is the same as on the kinematic model, and zero collisions
  were counted.
""".splitlines()


class Runner:
    """Evaluates (policy, scenario) pairs, with progress."""

    def __init__(self, cfg: ModelConfig, motion: str, progress=None):
        self.cfg, self.motion, self.progress = cfg, motion, progress
        self.episodes = 0
        self.t0 = time.perf_counter()

    def run(self, sc, policy, faults=None) -> dict:
        env = DispatchEnv(sc, self.cfg, motion=self.motion, faults=faults)
        r = run_episode(sc, policy, self.cfg, env=env)
        self.episodes += 1
        if self.progress:
            self.progress(self.episodes)
        return r

    def learned(self, sc, checkpoint, faults=None, sample_seeds=SAMPLE_SEEDS) -> dict:
        """Greedy figures plus mean/std of cost over sampling seeds."""
        from ..core.rl.agent import LearnedPolicy, resolve_checkpoint

        path = resolve_checkpoint("mrtagent", checkpoint)
        greedy = self.run(sc, LearnedPolicy("mrtagent", path), faults)
        sampled = [self.run(sc, LearnedPolicy("mrtagent", path, deterministic=False, seed=s), faults)["cost"]
                   for s in sample_seeds] or [np.nan]
        greedy["sampled_mean"] = float(np.mean(sampled))
        greedy["sampled_std"] = float(np.std(sampled))
        return greedy


def _k(x):
    return f"{x / 1e3:.2f}"


def _pct(a, b):
    return f"{100.0 * (a - b) / b:+.1f} %"


def comparison_table(title, rows, paper=None, key="cost"):
    """rows: list of (dataset label, {policy: result}); markdown lines."""
    head = ("| dataset | MRTAgent (greedy) | MRTAgent sampled (mean +- std) | BFO | FIFO | matching "
            "| MRTAgent vs BFO |")
    lines = [f"**{title}**", "", head, "|" + "---|" * 7]
    if paper:
        lines[2] += " paper: MRTAgent / BFO / FIFO |"
        lines[3] += "---|"
    means = {p: [] for p in ("mrtagent", "bfo", "fifo", "matching")}
    for i, (label, res) in enumerate(rows):
        m = res["mrtagent"]
        sampled = (f"{_k(m['sampled_mean'])} +- {m['sampled_std'] / 1e3:.2f}"
                   if key == "cost" and np.isfinite(m["sampled_mean"]) else "")
        line = (f"| {label} | {_k(m[key])} | {sampled} | "
                f"{_k(res['bfo'][key])} | {_k(res['fifo'][key])} | {_k(res['matching'][key])} | "
                f"{_pct(m[key], res['bfo'][key])} |")
        if paper:
            line += f" {paper['mrtagent'][i]:.2f} / {paper['bfo'][i]:.2f} / {paper['fifo'][i]:.2f} |"
        lines.append(line)
        for p in means:
            means[p].append(res[p][key])
    mean = {p: float(np.mean(v)) for p, v in means.items()}
    line = (f"| **mean** | **{_k(mean['mrtagent'])}** | | {_k(mean['bfo'])} | {_k(mean['fifo'])} | "
            f"{_k(mean['matching'])} | {_pct(mean['mrtagent'], mean['bfo'])} |")
    if paper:
        pm = {p: np.mean(v) for p, v in paper.items()}
        line += f" {pm['mrtagent']:.2f} / {pm['bfo']:.2f} / {pm['fifo']:.2f} |"
    lines += [line, ""]
    return lines, mean


def make_tables(*, cfg: ModelConfig | None = None, motion: str = "kinematic", progress=None,
                checkpoints: dict | None = None, quick: bool = False,
                include_realised: bool = True) -> str:
    """Run every experiment; returns the markdown document."""
    cfg = cfg or ModelConfig()
    ck = {"gaussian": "mrtagent-buf-gaussian-10", "uniform": "mrtagent-buf-uniform-10",
          "gaussian-30": "mrtagent-gaussian-30", **(checkpoints or {})}
    runner = Runner(cfg, motion, progress)
    seeds = {d: s[:2] if quick else s for d, s in DATASET_SEEDS.items()}
    baselines = {p: make_policy(p) for p in BASELINES}
    out = ["# The paper's experiments on this project's model", "",
           f"Generated by `mrta tables -o docs/results.md` (motion model: {motion}; cost x 10^3 as in the "
           "paper; lower is better). Scenarios: 505 tasks, 10 robots, LA 5 unless stated; dataset seeds "
           f"gaussian {seeds['gaussian']}, uniform {seeds['uniform']} (`mrta scenario --dist D --seed S`). "
           f"MRTAgent greedy is the shipped behaviour; 'sampled' is the stochastic policy over sampling "
           f"seeds {list(SAMPLE_SEEDS)} (the paper's +- std). Checkpoints: {ck}.", ""]

    def episode_set(dist, n_tasks=505, n_robots=10, checkpoint=None, faults=None, run=None,
                    sample_seeds=SAMPLE_SEEDS):
        run = run or runner
        rows = []
        for s in seeds[dist]:
            sc = generate_scenario(dist=dist, n_tasks=n_tasks, n_robots=n_robots, seed=s)
            res = {p: run.run(sc, pol, faults) for p, pol in baselines.items()}
            res["mrtagent"] = run.learned(sc, checkpoint, faults, sample_seeds)
            rows.append((f"{dist} seed {s}", res))
        return rows

    cache = {}
    out += ["## Table 'comp': trained on one distribution, tested on similar / other data", ""]
    summary = []
    for train in ("uniform", "gaussian"):
        for test in (train, "gaussian" if train == "uniform" else "uniform"):
            rows = episode_set(test, checkpoint=ck[train])
            cache[(train, test)] = rows
            kind = "similar" if train == test else "totally different"
            lines, mean = comparison_table(f"trained on {train}, tested on {test} ({kind})", rows,
                                           PAPER[(train, test)] if not quick else None)
            out += lines
            summary.append((train, test, mean))
    out += ["## Table 'reward comparison': TRTO / TTGT breakdown (gaussian, gaussian-trained)", ""]
    rows = cache[("gaussian", "gaussian")]
    for key in ("trto", "ttgt"):
        lines, _ = comparison_table(f"sum {key.upper()} x 10^3", rows, PAPER[key] if not quick else None,
                                    key=key)
        out += lines
    out += ["## 30 robots: executor retrained for 30 robots, planner frozen (gaussian)", ""]
    rows30 = episode_set("gaussian", n_robots=30, checkpoint=ck["gaussian-30"])
    lines, _ = comparison_table("30 robots", rows30, PAPER["30"] if not quick else None)
    out += lines
    out += ["## 25 of those 30 robots available, without retraining (5 masked: failed at t = 0)", ""]
    masked = [Fault(0.0, "fail", f"r{j}") for j in range(25, 30)]
    rows25 = episode_set("gaussian", n_robots=30, checkpoint=ck["gaussian-30"], faults=masked)
    lines, _ = comparison_table("25 of 30 robots", rows25, PAPER["25"] if not quick else None)
    out += lines
    out += ["## 2005 tasks with the 10-robot policies (gaussian)", ""]
    rows2005 = episode_set("gaussian", n_tasks=2005, checkpoint=ck["gaussian"])
    lines, _ = comparison_table("2005 tasks", rows2005, PAPER["2005"] if not quick else None)
    out += lines
    out += ["## Under faults (issue 6): failures, a changing fleet, cancellations (gaussian, 10 robots)", "",
            f"Fault plan, applied identically to every policy (`--inject {FAULT_PLAN}`): two robots fail "
            "in the rush and one recovers, one robot joins, one leaves, three tasks are cancelled. "
            "Rules: docs/model.md \"Faults\".", ""]
    from ..core.env import parse_faults

    rows_f = episode_set("gaussian", checkpoint=ck["gaussian"], faults=parse_faults(FAULT_PLAN))
    lines, _ = comparison_table("faults injected (kinematic)", rows_f)
    out += lines
    out += ["Every non-cancelled task was delivered in every run above: "
            f"{all(r[p]['delivered'] == 505 - r[p]['cancelled'] for _, r in rows_f for p in r)}.", ""]
    if include_realised:
        out += ["## Realised on the LQR + APF simulator (gaussian, 10 robots, gaussian-trained)", "",
                "Same decisions code, executed on simulated trajectories (`--motion lqr_apf`); MRTAgent "
                "greedy only.", ""]
        sim = Runner(cfg, "lqr_apf", progress)
        rows_s = episode_set("gaussian", checkpoint=ck["gaussian"], run=sim, sample_seeds=())
        lines, _ = comparison_table("realised cost (lqr_apf)", rows_s)
        out += lines
        coll = sum(r[p]["collisions"] for _, r in rows_s for p in r)
        out += [f"Collisions over these {len(rows_s) * 4} simulated episodes: {coll}.", ""]
        runner.episodes += sim.episodes
    out += [f"_{runner.episodes} episodes in {time.perf_counter() - runner.t0:.0f} s._", ""]
    out += DIFFERENCES
    return "\n".join(out)
