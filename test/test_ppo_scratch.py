"""PPO from scratch (issue 12 part 2): increment reward, SMDP GAE, normalisation, critic, workers, rel features."""
import csv
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

torch = pytest.importorskip("torch")

from conftest import scenario_doc  # noqa: E402

from mrta_ros.core.config import ConfigError, ModelConfig  # noqa: E402
from mrta_ros.core.env import DispatchEnv  # noqa: E402
from mrta_ros.core.policies import BFOPolicy, FIFOPolicy  # noqa: E402
from mrta_ros.core.rl.checkpoint import load_checkpoint  # noqa: E402
from mrta_ros.core.rl.collect import Collector, EpisodeJob, step_discounts  # noqa: E402
from mrta_ros.core.rl.critic import build_critics, global_features  # noqa: E402
from mrta_ros.core.rl.features import FeatureSpec, executor_inputs, planner_inputs  # noqa: E402
from mrta_ros.core.rl.networks import NumpyNet, build_networks  # noqa: E402
from mrta_ros.core.rl.normalise import ObsNormaliser, ReturnNormaliser, RunningMeanStd, apply, fold  # noqa: E402
from mrta_ros.core.rl.ppo import PPOConfig, RolloutBuffer, compute_gae, ppo_update  # noqa: E402
from mrta_ros.core.rl.rewards import IncrementReward, accrued_cost  # noqa: E402
from mrta_ros.core.rl.train import TrainConfig, train  # noqa: E402
from mrta_ros.core.scenario import generate_scenario, scenario_from_dict  # noqa: E402

SMALL = dict(n_tasks=30, n_robots=3, val_episodes=0, progress=False)
NEW = dict(layout="rel", reward="increment", critic="separate", gamma_per_s=0.995, obs_norm=True,
           reward_norm=True, time_scale_s=20.0)


# --------------------------------------------------------------------------- the increment reward

def _episode_rewards(env, policy, rng=None):
    """(increment rewards, step rewards, epoch times, infos) of one episode of ``policy``
    (a random valid pair when ``rng`` is given)."""
    inc = IncrementReward(env)
    obs = env.reset()
    out_inc, out_step, times, infos = [], [], [], []
    while obs is not None:
        if rng is None:
            slot = policy.choose_task(obs)
            robot = policy.choose_robot(obs, slot)
        else:
            slot = int(rng.choice(np.flatnonzero(obs.task_mask)))
            robot = int(rng.choice(np.flatnonzero(obs.elig[slot])))
        times.append(env.now)
        obs, r, info = env.step(slot, robot)
        out_step.append(r)
        out_inc.append(inc.after_step())
        infos.append(info)
    return out_inc, out_step, times, infos


def test_increment_reward_hand_computed_episode():
    """One robot at the origin, two tasks arriving at 0 (v 2 m/s, a 1 m/s^2: t(10 m) = 10/2 + 2/1 = 7 s).

    FIFO: t0 -> r0 at 0 (trto 10, ttgt 0); the robot is back at (10, 10) at 14, when t1 (waiting in
    the LA since 0) goes to it (trto 10, ttgt 14). Cost = 10 + 0 + 10 + 14 = 34.
    The paper's step rewards are -(10 + 0) and -(10 + 14): t1's 14 s of wait are charged to the
    decision at 14, which could not avoid them. The increment rewards are -(10 + 0 + 14), the first
    decision's own TRTO plus the wait it makes t1 accrue until the next epoch, and -(10 + 0).
    """
    cfg = ModelConfig(v_max_mps=2.0, a_max_mps2=1.0)
    sc = scenario_from_dict(scenario_doc(robots=[(0, 0)], docks=[(0, 0)], floor=(20.0, 20.0),
                                         tasks=[(0.0, (10, 0), (10, 10)), (0.0, (0, 10), (0, 0))]))
    env = DispatchEnv(sc, cfg)
    inc, step, times, _ = _episode_rewards(env, FIFOPolicy())
    assert times == [0.0, 14.0]
    assert step == [-10.0, -24.0]
    assert inc == [-24.0, -10.0]
    assert env.summary()["cost"] == 34.0 and sum(inc) == -34.0


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), n_tasks=st.integers(1, 40), n_robots=st.integers(1, 5),
       dist=st.sampled_from(["gaussian", "uniform"]), la=st.integers(1, 6))
def test_increment_rewards_sum_to_minus_the_episode_cost(seed, n_tasks, n_robots, dist, la):
    """Any policy (random pairs), any scenario: the rewards of an episode sum to minus its cost
    (telescoping of the accrued cost A), and each reward is the independent formula
    -(trto_k + alpha (exec_start_k - t_k) + alpha sum_{i waiting in the LA} (t_{k+1} - max(t_k, la_entry_i)))."""
    cfg = ModelConfig(la_length=la)
    sc = generate_scenario(dist=dist, n_tasks=n_tasks, n_robots=n_robots, seed=seed)
    rng = np.random.default_rng(seed)
    rewards, expected = [], []
    env = DispatchEnv(sc, cfg)
    inc = IncrementReward(env)
    obs = env.reset()
    while obs is not None:
        t_k = env.now
        slot = int(rng.choice(np.flatnonzero(obs.task_mask)))
        robot = int(rng.choice(np.flatnonzero(obs.elig[slot])))
        obs, _r, info = env.step(slot, robot)
        r = inc.after_step()
        rewards.append(r)
        t_next = env.now
        waiting = np.isfinite(env.la_entry) & (env.robot_of < 0)
        wait = float(np.sum(t_next - np.maximum(t_k, env.la_entry[waiting])))
        own = info["trto"] + cfg.alpha * (info["exec_start"] - t_k)
        if len(rewards) == 1:  # the first reward also carries the wait accrued before the first epoch
            committed = env.robot_of >= 0
            own += cfg.alpha * float(np.sum(np.maximum(0.0, t_k - env.la_entry[committed | waiting])))
        expected.append(-(own + cfg.alpha * wait))
    cost = env.summary()["cost"]
    assert math.isclose(sum(rewards), -cost, rel_tol=1e-9, abs_tol=1e-7)
    assert math.isclose(accrued_cost(env), cost, rel_tol=1e-12, abs_tol=1e-9)
    np.testing.assert_allclose(rewards, expected, rtol=1e-9, atol=1e-7)


def test_increment_reward_charges_no_wait_from_before_the_decision():
    """At every decision the increment reward is >= the step reward's value without the wait the
    committed task had accrued before the decision (-(trto + alpha (exec_start - t_k)) minus what the
    other waiting tasks accrue): in particular, for decisions with no sojourn (dt = 0) they agree."""
    sc = generate_scenario(dist="gaussian", n_tasks=60, n_robots=4, seed=3)
    env = DispatchEnv(sc)
    inc, step, times, infos = _episode_rewards(env, BFOPolicy())
    times = times + [times[-1]]
    for k, (ri, info) in enumerate(zip(inc, infos, strict=True)):
        if k and times[k + 1] == times[k]:
            assert math.isclose(ri, -(info["trto"] + info["exec_start"] - times[k]), rel_tol=1e-9, abs_tol=1e-9)
    # the step reward charges the accrued wait; summed, both are the cost
    assert math.isclose(sum(step), sum(inc), rel_tol=1e-9)


# --------------------------------------------------------------------------- SMDP GAE

def test_gae_with_per_step_discounts_hand_computed():
    """Three steps, gamma_t = 0.5, 1.0, (last unused), lam 0.5, values 1, 2, 3, rewards 1, 1, 1, done at the end.

    delta_2 = 1 - 3 = -2;  A_2 = -2
    delta_1 = 1 + 1.0 * 3 - 2 = 2;  A_1 = 2 + 1.0 * 0.5 * -2 = 1
    delta_0 = 1 + 0.5 * 2 - 1 = 1;  A_0 = 1 + 0.5 * 0.5 * 1 = 1.25
    """
    adv, ret = compute_gae([1.0, 1.0, 1.0], [1.0, 2.0, 3.0], [False, False, True], 99.0, 0.9, 0.5,
                           gammas=[0.5, 1.0, 0.25])
    assert adv.tolist() == [1.25, 1.0, -2.0]
    assert ret.tolist() == [2.25, 3.0, 1.0]
    with pytest.raises(ValueError, match="gammas"):
        compute_gae([1.0], [1.0], [True], 0.0, 0.9, 0.5, gammas=[0.5, 0.5])


def test_constant_gammas_equal_the_scalar_gamma():
    rng = np.random.default_rng(0)
    r, v = rng.normal(size=20), rng.normal(size=20)
    d = np.zeros(20, bool)
    d[[6, 19]] = True
    a1, r1 = compute_gae(r, v, d, 0.3, 0.97, 0.9)
    a2, r2 = compute_gae(r, v, d, 0.3, 0.0, 0.9, gammas=np.full(20, 0.97))
    assert a1.tolist() == a2.tolist() and r1.tolist() == r2.tolist()


def test_step_discounts():
    assert step_discounts([0.0, 0.0, 10.0], 0.99, 0.0).tolist() == [0.99, 0.99, 0.99]
    np.testing.assert_allclose(step_discounts([0.0, 0.0, 10.0, 12.5], 0.99, 0.9),
                               [1.0, 0.9 ** 10, 0.9 ** 2.5, 1.0], rtol=1e-15)


# --------------------------------------------------------------------------- normalisation

@settings(max_examples=30, deadline=None)
@given(chunks=st.lists(st.integers(1, 30), min_size=1, max_size=6), seed=st.integers(0, 1000))
def test_running_moments_equal_the_batch_moments(chunks, seed):
    rng = np.random.default_rng(seed)
    data = [rng.normal(3.0, 2.0, size=(n, 4)) for n in chunks]
    rms = RunningMeanStd(4)
    for x in data:
        rms.update(x)
    allx = np.concatenate(data)
    np.testing.assert_allclose(rms.mean, allx.mean(0), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(rms.var, allx.var(0), rtol=1e-9, atol=1e-12)
    assert rms.count == len(allx)


def test_folded_normaliser_equals_normalised_inputs():
    """fold(net) on raw features == net on (x - mu) / sigma, for both agents (float32 rounding)."""
    spec = FeatureSpec("rel", 20.0)
    planner, executor = build_networks(spec, seed=4)
    sc = generate_scenario(dist="uniform", n_tasks=50, n_robots=6, seed=9)
    env = DispatchEnv(sc)
    obs = env.reset()
    items = {"planner": [], "executor": []}
    while obs is not None:
        items["planner"].append(planner_inputs(obs, spec).as_dict())
        slot = BFOPolicy().choose_task(obs)
        items["executor"].append(executor_inputs(obs, slot, spec).as_dict())
        obs, _, _ = env.step(slot, BFOPolicy().choose_robot(obs, slot))
    for name, net in (("planner", planner), ("executor", executor)):
        dims = {k: np.asarray(items[name][0][k]).shape[-1] for k in items[name][0] if not k.endswith("mask")}
        norm = ObsNormaliser(name, dims)
        norm.update(items[name])
        snap = norm.snapshot()
        assert all(np.any(np.abs(mu) > 1e-3) for mu, _sd in snap.values())
        folded = NumpyNet(fold(net, name, snap))
        plain = NumpyNet(net)
        for x in items[name][::7]:
            l1, v1 = folded.logits_value(x)
            l2, v2 = plain.logits_value(apply(x, snap))
            np.testing.assert_allclose(l1, l2, rtol=1e-4, atol=1e-4)
            assert v1 == pytest.approx(v2, rel=1e-4, abs=1e-4)


def test_return_normaliser_scale():
    rn = ReturnNormaliser()
    assert rn.scale == 1.0
    rn.update([1.0, 1.0, 1.0], [0.5, 0.5, 0.5])  # returns 1, 1.5, 1.75
    rets = np.array([1.0, 1.5, 1.75])
    assert rn.scale == pytest.approx(1.0 / math.sqrt(rets.var() + 1e-8), rel=1e-12)


# --------------------------------------------------------------------------- critic

def test_separate_critic_fits_returns_and_policy_value_head_is_untouched():
    """ppo_update with a critic: the critic's value loss falls over repeated updates on one buffer,
    and the policy network's own value head gets no gradient (vf term dropped)."""
    spec = FeatureSpec("rel", 20.0)
    planner, executor = build_networks(spec, seed=1)
    critics = build_critics(spec, seed=1)
    sc = generate_scenario(dist="gaussian", n_tasks=60, n_robots=4, seed=2)
    env = DispatchEnv(sc)
    inc = IncrementReward(env)
    obs = env.reset()
    buf = RolloutBuffer()
    while obs is not None:
        slot = BFOPolicy().choose_task(obs)
        e_in = executor_inputs(obs, slot, spec).as_dict()
        robot = BFOPolicy().choose_robot(obs, slot)
        g = global_features(env)
        obs, _, _ = env.step(slot, robot)
        buf.add(e_in, robot, math.log(1.0 / max(1, int(e_in["robot_mask"].sum()))), 0.0, inc.after_step(),
                obs is None, gamma=0.9, glob=g)
    cfg = PPOConfig(gamma=0.9, reward_scale=0.01)
    buf.finish(0.0, cfg)
    head0 = {k: v.clone() for k, v in executor.value_head.state_dict().items()}
    opt = torch.optim.Adam(executor.parameters(), lr=3e-4)
    copt = torch.optim.Adam(critics["executor"].parameters(), lr=3e-3)
    losses = [ppo_update(executor, opt, buf, cfg, np.random.default_rng(0), critics["executor"], copt)["v_loss"]
              for _ in range(15)]
    assert losses[-1] < 0.5 * losses[0], losses
    for k, v in executor.value_head.state_dict().items():
        assert torch.equal(v, head0[k]), k
    with pytest.raises(ValueError, match="together"):
        ppo_update(executor, opt, buf, cfg, np.random.default_rng(0), critics["executor"], None)


# --------------------------------------------------------------------------- rel features

@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 5000), n_robots=st.integers(1, 6))
def test_rel_features_identify_bfo(seed, n_robots):
    """rel_best_pickup is 0 exactly at BFO's task, pickup_regret 0 exactly at its robot (ties aside)."""
    spec = FeatureSpec("rel", 20.0)
    sc = generate_scenario(dist="gaussian", n_tasks=25, n_robots=n_robots, seed=seed)
    env = DispatchEnv(sc)
    obs = env.reset()
    ti = spec.task_names.index("rel_best_pickup")
    ri = spec.executor_robot_names.index("pickup_regret")
    bfo = BFOPolicy()
    while obs is not None:
        slot = bfo.choose_task(obs)
        robot = bfo.choose_robot(obs, slot)
        p = planner_inputs(obs, spec)
        assert p.task_feats[slot, ti] == 0.0
        assert np.all(p.task_feats[p.task_mask, ti] >= 0.0)
        e = executor_inputs(obs, slot, spec)
        assert e.robot_feats[robot, ri] == 0.0
        assert np.all(e.robot_feats[e.robot_mask, ri] >= 0.0)
        obs, _, _ = env.step(slot, robot)
    assert spec.task_dim == 6 + 2 + 9 + 3 and spec.executor_robot_dim == 4 + 4 + 3


# --------------------------------------------------------------------------- workers and the loop

def test_workers_give_the_same_result_as_one_worker(tmp_path):
    """--workers 2 and 1, same seeds: identical weights and identical log rows (but the timing)."""
    cfg = TrainConfig(n_blocks=2, block_episodes=3, episodes_per_update=3, **NEW, **SMALL)
    a = load_checkpoint(train(cfg, str(tmp_path / "w1"), seed=2))
    b = load_checkpoint(train(TrainConfig(**{**cfg.__dict__, "workers": 2}), str(tmp_path / "w2"), seed=2))
    for net_a, net_b in ((a[0], b[0]), (a[1], b[1])):
        for (k, va), vb in zip(net_a.state_dict().items(), net_b.state_dict().values(), strict=True):
            assert torch.equal(va, vb), k

    def rows(d):
        with open(tmp_path / d / "log.csv", newline="") as f:
            return [{k: v for k, v in r.items() if k != "charts/SPS"} for r in csv.DictReader(f)]
    assert rows("w1") == rows("w2") and len(rows("w1")) == 6
    jobs_meta = a[4]
    assert jobs_meta["from_scratch"] is True and jobs_meta["teacher"] is None
    assert jobs_meta["recipe"]["reward"] == "increment" and set(jobs_meta["obs_norm"]) == {"planner", "executor"}


def test_collector_jobs_are_independent_of_order_and_pool():
    spec = FeatureSpec("rel", 20.0)
    p, e = build_networks(spec, seed=0)
    nets = {"planner": NumpyNet(p), "executor": NumpyNet(e)}
    jobs = [EpisodeJob(nets=nets, spec=spec, model=ModelConfig(), dist="uniform", n_tasks=20, n_robots=3,
                       scenario_seed=100 + k, learner=("planner", "executor")[k % 2], run_seed=1, episode=k,
                       reward="increment") for k in range(4)]
    one = Collector(1).run(jobs)
    with Collector(2) as c:
        two = c.run(jobs)
    rev = Collector(1).run(jobs[::-1])[::-1]
    for x, y, z in zip(one, two, rev, strict=True):
        assert x["actions"] == y["actions"] == z["actions"]
        assert x["rewards"] == y["rewards"] == z["rewards"]
        assert math.isclose(sum(x["rewards"]), -x["summary"]["cost"], rel_tol=1e-9)


def test_new_config_errors():
    with pytest.raises(ConfigError, match="reward"):
        TrainConfig(reward="cost")
    with pytest.raises(ConfigError, match="gamma_per_s"):
        TrainConfig(gamma_per_s=1.5)
    with pytest.raises(ConfigError, match="workers"):
        TrainConfig(workers=0)


# --------------------------------------------------------------------------- the shipped checkpoints

@pytest.mark.parametrize("dist", ["gaussian", "uniform"])
def test_shipped_ppo_checkpoints_are_from_scratch_and_below_bfo(dist):
    """mrtagent-ppo-<dist>-10: trained by PPO from random weights (no teacher, no init checkpoint,
    no cloning), on the paper's alternating schedule; a guard against shipping a broken file: on the
    10 held-out scenarios (seeds 10000..10009) its mean cost is below 0.99 x BFO's (documented in
    docs/training.md)."""
    from mrta_ros.core.evaluate import run_episode
    from mrta_ros.core.registry import make_policy

    policy = make_policy("mrtagent-ppo", checkpoint=f"mrtagent-ppo-{dist}-10")
    m = policy.meta
    assert m["from_scratch"] is True and m["teacher"] is None and m["init_checkpoint"] == "" and m["bc"] == {}
    assert policy.config["train"]["bc_teacher"] == "" and policy.config["train"]["dist"] == dist
    assert set(m["schedule"]) == {"planner", "executor"} and m["schedule"][0] == "executor"
    assert m["recipe"]["reward"] == "increment" and m["recipe"]["critic"] == "separate"
    assert policy.feature_spec.layout == "rel" and m["wall_s"] > 0
    learned, bfo = [], []
    for seed in range(10000, 10010):
        sc = generate_scenario(dist=dist, n_tasks=505, n_robots=10, seed=seed)
        learned.append(run_episode(sc, policy)["cost"])
        bfo.append(run_episode(sc, BFOPolicy())["cost"])
    assert np.mean(learned) < 0.99 * np.mean(bfo), (np.mean(learned), np.mean(bfo))


def test_checkpoints_command_meta_names_teacher_and_recipe(capsys):
    import argparse

    from mrta_ros.cli import rl as rl_cli

    p = argparse.ArgumentParser(prog="mrta")
    rl_cli.register(p.add_subparsers(dest="command"))
    args = p.parse_args(["checkpoints", "--meta"])
    assert args.func(args) == 0
    lines = capsys.readouterr().out.splitlines()
    i = next(k for k, line in enumerate(lines) if line.endswith("mrtagent-ppo-gaussian-10.pt"))
    meta = lines[i + 1]
    assert "teacher=none" in meta and "from_scratch=yes" in meta and "reward:increment" in meta, meta
    j = next(k for k, line in enumerate(lines) if line.endswith("mrtagent-gaussian-10.pt"))
    assert "teacher=pairscore" in lines[j + 1] and "from_scratch=no" in lines[j + 1]
