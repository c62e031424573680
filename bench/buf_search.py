"""Direct search (cross-entropy method) over how a widened "buf" / "next" network uses its new inputs.

Start: a "rel" checkpoint widened to layout "buf" (train.widen_networks: the new input columns
are zero, so it decides exactly as the checkpoint). The new columns of the planner's task
encoder and of the executor's robot encoder are set to rank-one blocks

    W_new(planner)  = u_p w_p^T      (16 x 4: buf_chain, buf_isolation, buf_near_dest, buf_load)
    W_new(executor) = u_e w_e^T      (16 x 2: buf_robot_near, buf_robot_share)

where u_p (u_e) is the direction of the first-layer pre-activations that raises a candidate's
logit most, on average over states the start visits (the mean gradient of the candidate's
logit with respect to them, scaled so that one unit of w moves a logit by about one), and
w = (w_p, w_e), 6 numbers, is searched by CEM on the mean episode cost over fixed training
scenarios (seeds 3_500_000 + 1000 seed + k, disjoint from validation, held-out and
confirmation). So w = 0 is the start, and the search can only add what the summary explains.
With ``--layout next`` the new columns are the next-tasks look-ahead (planner: next_gain,
next_near; executor: next_gain), w has 3 numbers.

    PYTHONPATH=. python bench/buf_search.py --dist gaussian --init mrtagent-ppo-gaussian-10 \
        --out runs/buf-search-gaussian [--generations 8 --popsize 10 --elite 3 --scenarios 6]
    PYTHONPATH=. python bench/buf_search.py --layout next --dist gaussian --init mrtagent-ppo-gaussian-10 \
        --out runs/distil3/next-search-gaussian --generations 6 --popsize 8 --elite 3 --scenarios 8 --feature-std

Writes OUT/search.json (history per generation) and OUT/model.pt (the final mean w) with the
recipe in its metadata. Not a test: nothing is asserted.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np
import torch

from mrta_ros.core.env import DispatchEnv
from mrta_ros.core.evaluate import run_episode
from mrta_ros.core.rl.agent import resolve_checkpoint
from mrta_ros.core.rl.checkpoint import load_checkpoint, save_checkpoint
from mrta_ros.core.rl.features import collate, executor_inputs, planner_inputs
from mrta_ros.core.rl.networks import MRTAgentPolicy
from mrta_ros.core.rl.train import widen_networks
from mrta_ros.core.scenario import generate_scenario

SEED_BASE = 3_500_000


def directions(planner, executor, spec, scenarios, n_old_task: int, n_old_robot: int):
    """(u_p, u_e, sd): mean gradient of each valid candidate's logit w.r.t. the first-layer
    pre-activations of its encoder, over the states the (widened) start visits on ``scenarios``,
    scaled so that u . grad averages 1 in absolute value; sd the new features' standard deviations
    over the valid candidates (planner's, then executor's)."""
    pol = MRTAgentPolicy(planner, executor, spec)
    p_in, e_in = [], []
    for sc in scenarios:
        env = DispatchEnv(sc)
        obs = env.reset()
        while obs is not None:
            slot = pol.choose_task(obs)
            p_in.append(planner_inputs(obs, spec).as_dict())
            e_in.append(executor_inputs(obs, slot, spec).as_dict())
            obs, _, _ = env.step(slot, pol.choose_robot(obs, slot))
    out, sds = [], []
    for net, items, enc, cand, n_old, key in ((planner, p_in, "task_enc", "task_mask", n_old_task, "task_feats"),
                                              (executor, e_in, "robot_enc", "robot_mask", n_old_robot,
                                               "robot_feats")):
        x = collate(items)
        sds.append(x[key][x[cand]][:, n_old:].std(0))
        lin = getattr(net, enc).net[0]
        acts = []

        def keep(_module, _inputs, output, acts=acts):
            output.retain_grad()
            acts.append(output)

        handle = lin.register_forward_hook(keep)
        dist, _ = net(**x)
        handle.remove()
        mask = x[cand]
        (dist.logits * mask).sum().backward()
        g = acts[-1].grad[mask]                                # (K, 16) per valid candidate
        u = g.mean(0)
        u = u / (g @ u).abs().mean().clamp(min=1e-9)
        out.append(u.detach())
        net.zero_grad()
    return out[0], out[1], torch.cat(sds).numpy().astype(np.float64)


def apply_w(planner, executor, u_p, u_e, w, n_old_task, n_old_robot):
    """w[:k] -> the planner's k new task columns, the rest -> the executor's new robot columns."""
    k = planner.task_enc.net[0].weight.shape[1] - n_old_task
    with torch.no_grad():
        planner.task_enc.net[0].weight[:, n_old_task:] = torch.outer(u_p, torch.as_tensor(w[:k], dtype=torch.float32))
        executor.robot_enc.net[0].weight[:, n_old_robot:] = torch.outer(u_e, torch.as_tensor(w[k:],
                                                                                          dtype=torch.float32))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dist", choices=["gaussian", "uniform"], required=True)
    ap.add_argument("--init", required=True, help="a rel checkpoint (path or shipped name)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--generations", type=int, default=8)
    ap.add_argument("--popsize", type=int, default=10)
    ap.add_argument("--elite", type=int, default=3)
    ap.add_argument("--scenarios", type=int, default=6)
    ap.add_argument("--init-std", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--layout", choices=["buf", "next"], default="buf", help="the wider layout [buf]")
    ap.add_argument("--feature-std", action="store_true",
                    help="w in standard deviations of each new feature (on the start's states), not feature units")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    os.makedirs(args.out, exist_ok=True)
    path = resolve_checkpoint("mrtagent", args.init)
    p0, e0, spec0, config, meta0 = load_checkpoint(path)
    n_t, n_r = spec0.task_dim, spec0.executor_robot_dim
    planner, executor, spec = widen_networks(p0, e0, spec0, args.layout)
    n_w = (spec.task_dim - n_t) + (spec.executor_robot_dim - n_r)
    scen = [generate_scenario(dist=args.dist, n_tasks=505, n_robots=10, seed=SEED_BASE + 1000 * args.seed + k)
            for k in range(args.scenarios)]
    u_p, u_e, feat_sd = directions(planner, executor, spec, scen[:1], n_t, n_r)
    # --feature-std: one unit of w is one standard deviation of its feature (else one feature unit)
    unit = 1.0 / np.maximum(feat_sd, 1e-6) if args.feature_std else np.ones(n_w)

    def cost(w):
        apply_w(planner, executor, u_p, u_e, w * unit, n_t, n_r)
        pol = MRTAgentPolicy(planner, executor, spec)
        return float(np.mean([run_episode(sc, pol)["cost"] for sc in scen]))

    rng = np.random.default_rng(args.seed)
    mu, sd = np.zeros(n_w), np.full(n_w, args.init_std)
    t0 = time.perf_counter()
    start = cost(mu)
    hist = [{"generation": -1, "mean_w": mu.tolist(), "cost": start}]
    best = (start, mu.copy())
    for gen in range(args.generations):
        draws = mu + sd * rng.standard_normal((args.popsize, n_w))
        costs = np.array([cost(w) for w in draws])
        for c, w in zip(costs, draws, strict=True):
            if c < best[0]:
                best = (float(c), w.copy())
        el = draws[np.argsort(costs, kind="stable")[:args.elite]]
        mu, sd = el.mean(0), el.std(0) + 0.05
        row = {"generation": gen, "best_cost": float(costs.min()), "median_cost": float(np.median(costs)),
               "vs_start": float(costs.min() / start - 1), "mean_w": mu.tolist(), "wall_s": time.perf_counter() - t0}
        hist.append(row)
        print(json.dumps(row), flush=True)
        with open(os.path.join(args.out, "search.json"), "w") as f:
            json.dump({"args": vars(args), "w_unit": unit.tolist(), "u_p": u_p.tolist(), "u_e": u_e.tolist(),
                       "history": hist,
                       "best": {"cost": best[0], "w": best[1].tolist()}}, f, indent=1)
    final = cost(mu)
    choice = mu if final <= best[0] else best[1]
    apply_w(planner, executor, u_p, u_e, choice * unit, n_t, n_r)
    n_episodes = args.scenarios * (2 + args.generations * args.popsize) + 1
    search = {"init": os.path.basename(path), "w": list(map(float, choice)), "w_unit": unit.tolist(),
              "u_p": u_p.tolist(),
              "u_e": u_e.tolist(), "train_cost": min(final, best[0]), "start_cost": start,
              "scenario_seeds": [SEED_BASE + 1000 * args.seed, SEED_BASE + 1000 * args.seed + args.scenarios - 1],
              "episodes": n_episodes, "wall_s": time.perf_counter() - t0,
              "command": "python bench/buf_search.py " + " ".join(sys.argv[1:])}
    meta = {**meta0, "buf_search": search, "teacher": None, "from_scratch": False,
            "init_checkpoint": os.path.basename(path), "episodes": int(meta0.get("episodes", 0)) + n_episodes,
            "wall_s": float(meta0.get("wall_s", 0.0)) + search["wall_s"],
            "recipe": {"start": f"{os.path.basename(path)} (PPO from scratch, layout rel)",
                       "layout": f"{args.layout} (widened: zero new columns)",
                       "search": f"CEM over {n_w} rank-one weights, {args.generations} generations x {args.popsize}, "
                                 f"elite {args.elite}, {args.scenarios} scenarios (bench/buf_search.py)"}}
    save_checkpoint(os.path.join(args.out, "model.pt"), planner=planner, executor=executor, feature_spec=spec,
                    config=config, meta=meta)
    print(json.dumps({"start": start, "final_mean": final, "best": best[0]}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
