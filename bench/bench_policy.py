"""Decision latency of the MRTAgent policy (planner + executor, one observation, in process).

For N robots in {10, 100, 1000} and LA length L (default 5), times one full
decision, ``choose_task(obs)`` then ``choose_robot(obs, slot)`` (feature
computation + both networks; engine "numpy" = frozen numpy copies, engine
"torch" = the modules under torch.inference_mode with 1 torch thread), and
as a baseline in the same run a numpy BFO-like decision: the masked argmin of
the (L, N) pick-up time matrix. Prints p50 / p99 [us] and the ratio to the
baseline. Not a test: nothing is asserted.

    PYTHONPATH=. python bench/bench_policy.py [--reps 2000] [--la 5] [--layout paper|pair|pair3|rel|buf]
        [--behind M] [--clock wall|cpu]
    PYTHONPATH=. python bench/bench_policy.py --checkpoint mrtagent-ppo-gaussian-10 --robots 10 --clock cpu

``--checkpoint`` (a shipped name or a path) times that checkpoint's networks and feature layout
(e.g. the default of ``mrtagent``) instead of fresh networks of ``--layout``. ``--behind M``: each
observation has M tasks behind the LA (read by the "buf" layout only).
"""
from __future__ import annotations

import argparse
import sys
import time
from types import SimpleNamespace

import numpy as np
import torch

from mrta_ros.core.rl.features import LAYOUTS, FeatureSpec
from mrta_ros.core.rl.networks import MRTAgentPolicy, build_networks


def make_obs(L: int, N: int, rng: np.random.Generator, W: float = 64.0, H: float = 64.0,
             M: int = 0) -> SimpleNamespace:
    """A random observation with every robot eligible with probability 0.8 and M random tasks
    behind the LA (read by the "buf", "next" and "nextt" layouts only), robot 0 idle, and the
    fields the "nextt" continuation reads (v_max 2, a_max 1, no unstarted commitments, the
    default model with this L)."""
    from mrta_ros.core.config import ModelConfig

    o = rng.uniform(0, 1, (L, 2)) * [W, H]
    d = rng.uniform(0, 1, (L, 2)) * [W, H]
    tasks = np.column_stack([o, d, np.linalg.norm(o - d, axis=1), rng.uniform(0, 200, L)])
    robots = np.column_stack([rng.uniform(0, 1, (N, 2)) * [W, H], rng.uniform(0, 60, N), rng.uniform(0.3, 1, N)])
    robots[0, 2] = 0.0
    elig = rng.random((L, N)) < 0.8
    elig[:, 0] = True
    trto = np.linalg.norm(robots[None, :, :2] - o[:, None, :], axis=2)
    pickup = robots[None, :, 2] + trto / 2.0 + 1.0
    return SimpleNamespace(now=0.0, tasks=tasks, task_real=np.ones(L, bool), task_mask=elig.any(1), robots=robots,
                           elig=elig, pickup_s=pickup, trto_m=trto, ttgt_s=tasks[:, 5:6] + robots[None, :, 2],
                           floor=np.array([W, H]), la_tasks=np.arange(L),
                           behind=rng.uniform(0, 1, (M, 4)) * [W, H, W, H], la_entry=-tasks[:, 5],
                           robot_ok=np.ones(N, bool), v_max=np.full(N, 2.0), a_max=np.full(N, 1.0),
                           n_pending=np.zeros(N, np.int64), near_dock_m=np.zeros(L), cfg=ModelConfig(la_length=L))


def bfo_like(obs) -> tuple:
    """Masked argmin over (L, N) pick-up times (ties: earlier slot, lower robot, as BFO)."""
    cost = np.where(obs.elig & obs.task_mask[:, None], obs.pickup_s, np.inf)
    k = int(np.argmin(cost))
    return divmod(k, cost.shape[1])


def timed(fn, observations, reps: int, clock) -> np.ndarray:
    """Per-call durations [us] measured with ``clock`` (a *_ns function)."""
    out = np.empty(reps)
    for r in range(reps):
        obs = observations[r % len(observations)]
        t0 = clock()
        fn(obs)
        out[r] = (clock() - t0) / 1e3
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=2000)
    ap.add_argument("--la", type=int, default=5)
    ap.add_argument("--layout", choices=list(LAYOUTS), default="paper")
    ap.add_argument("--checkpoint", default=None, help="time this checkpoint (shipped name or path)")
    ap.add_argument("--behind", type=int, default=100, help="tasks behind the LA in each observation [100]")
    ap.add_argument("--robots", type=int, nargs="+", default=[10, 100, 1000])
    ap.add_argument("--clock", choices=["wall", "cpu"], default="wall",
                    help="wall = perf_counter (what a caller sees); cpu = this thread's CPU time "
                         "(excludes time the OS gave to other processes: use on a busy machine)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    if args.checkpoint:
        from mrta_ros.core.rl.agent import resolve_checkpoint
        from mrta_ros.core.rl.checkpoint import load_checkpoint

        planner, executor, spec, _, _ = load_checkpoint(resolve_checkpoint("mrtagent", args.checkpoint))
        args.layout = f"{spec.layout} (checkpoint {args.checkpoint})"
    else:
        spec = FeatureSpec(args.layout)
        planner, executor = build_networks(spec, seed=0)
    policies = {e: MRTAgentPolicy(planner, executor, spec, deterministic=True, engine=e)
                for e in MRTAgentPolicy.ENGINES}
    rng = np.random.default_rng(0)
    clock = time.perf_counter_ns if args.clock == "wall" else time.thread_time_ns

    def decider(policy):
        def decide(obs):
            slot = policy.choose_task(obs)
            return slot, policy.choose_robot(obs, slot)
        return decide

    lines = [f"torch {torch.__version__}, threads {torch.get_num_threads()}, layout {args.layout}, "
             f"L {args.la}, behind {args.behind}, reps {args.reps}, clock {args.clock}",
             f"{'N':>6} {'engine':>7} {'policy p50':>11} {'p99':>9} {'bfo p50':>9} {'p99':>8} {'p50 ratio':>10} "
             f"{'p99 ratio':>10}   [us]"]
    for N in args.robots:
        observations = [make_obs(args.la, N, rng, M=args.behind) for _ in range(50)]
        base = timed(bfo_like, observations, args.reps, clock)
        bp50, bp99 = np.percentile(base, [50, 99])
        for engine, policy in policies.items():
            decide = decider(policy)
            for o in observations[:20]:          # warm-up
                decide(o)
            pol = timed(decide, observations, args.reps, clock)
            pp50, pp99 = np.percentile(pol, [50, 99])
            lines.append(f"{N:>6} {engine:>7} {pp50:>11.1f} {pp99:>9.1f} {bp50:>9.1f} {bp99:>8.1f} "
                         f"{pp50 / bp50:>10.1f} {pp99 / bp99:>10.1f}")
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
