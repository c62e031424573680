"""Tests for mrta_ros.core.rl: features, networks, PPO math, checkpoints, the policy."""
import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from mrta_ros.core.rl.agent import policy_from_checkpoint
from mrta_ros.core.rl.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from mrta_ros.core.rl.features import (
    FeatureSpec,
    collate,
    executor_batch,
    executor_inputs,
    planner_batch,
    planner_inputs,
)
from mrta_ros.core.rl.networks import ExecutorNet, MRTAgentPolicy, PlannerNet, build_networks
from mrta_ros.core.rl.ppo import PPOConfig, RolloutBuffer, compute_gae, minibatches, ppo_loss, ppo_update

# --------------------------------------------------------------------------- fake observations

def fake_obs(L: int, N: int, seed: int, n_real=None, p_elig: float = 0.5, floor=(64.0, 64.0)):
    """A random observation with the env's fields; at least one (real task, robot) pair is eligible."""
    rng = np.random.default_rng(seed)
    W, H = floor
    n_real = int(rng.integers(1, L + 1)) if n_real is None else n_real
    o = rng.uniform(0, 1, (L, 2)) * [W, H]
    d = rng.uniform(0, 1, (L, 2)) * [W, H]
    wait = rng.uniform(0, 200, L)
    tasks = np.column_stack([o, d, np.linalg.norm(o - d, axis=1), wait])
    tasks[n_real:] = tasks[0]
    real = np.arange(L) < n_real
    robots = np.column_stack([rng.uniform(0, 1, (N, 2)) * [W, H], rng.uniform(0, 60, N), rng.uniform(0.3, 1, N)])
    elig = rng.random((L, N)) < p_elig
    elig[0, rng.integers(N)] = True
    elig[n_real:] = elig[0]
    trto = np.linalg.norm(robots[None, :, :2] - o[:, None, :], axis=2)
    pickup = robots[None, :, 2] + trto / 2.0 + 1.0
    ttgt = wait[:, None] + robots[None, :, 2]
    return SimpleNamespace(now=1000.0, tasks=tasks, task_real=real, task_mask=real & elig.any(axis=1),
                           robots=robots, elig=elig, pickup_s=pickup, trto_m=trto, ttgt_s=ttgt,
                           floor=np.array(floor))


SPECS = [FeatureSpec("paper"), FeatureSpec("pair"), FeatureSpec("pair3")]


def nets_for(spec, seed=0, pool="sum"):
    return build_networks(spec, seed=seed, pool=pool)


# --------------------------------------------------------------------------- features

def test_paper_features_exact():
    obs = fake_obs(3, 2, seed=1, n_real=3, floor=(40.0, 30.0))
    obs.tasks = np.array([[4.0, 3.0, 40.0, 30.0, 50.0, 20.0]] * 3)
    obs.robots = np.array([[20.0, 15.0, 50.0, 0.8], [0.0, 30.0, 0.0, 1.0]])
    spec = FeatureSpec("paper", time_scale_s=100.0)
    tf, rf, tm = planner_inputs(obs, spec)
    np.testing.assert_allclose(tf[0], [0.1, 0.1, 1.0, 1.0, 1.0, 0.2], rtol=1e-6)
    np.testing.assert_allclose(rf, [[0.5, 0.5, 0.5, 0.8], [0.0, 1.0, 0.0, 1.0]], rtol=1e-6)
    assert tf.dtype == np.float32 and tm.dtype == bool
    ex = executor_inputs(obs, 1, spec)
    np.testing.assert_array_equal(ex.chosen_task_feat, ex.task_feats[1])
    np.testing.assert_array_equal(ex.robot_mask, obs.elig[1])
    assert spec.task_dim == 6 and spec.robot_dim == 4 and spec.executor_robot_dim == 4


def _pair_obs():
    """Two LA tasks, four robots, with hand-set eligibility, pick-up times and distances (the
    pair and pair3 layouts' exact tests)."""
    obs = fake_obs(2, 4, seed=2, n_real=2)
    obs.elig = np.array([[True, False, True, True], [False, True, False, False]])
    obs.task_mask = np.array([True, True])
    obs.pickup_s = np.array([[30.0, 1.0, 10.0, 20.0], [5.0, 7.0, 9.0, 11.0]])
    obs.trto_m = np.array([[8.0, 1.0, 4.0, 6.0], [2.0, 3.0, 4.0, 5.0]])
    return obs


def test_pair_features_exact():
    obs = _pair_obs()
    obs.ttgt_s = np.full((2, 4), 50.0)
    spec = FeatureSpec("pair", time_scale_s=100.0)
    D = math.hypot(64.0, 64.0)
    p = planner_inputs(obs, spec)
    assert p.task_feats.shape == (2, 8)
    np.testing.assert_allclose(p.task_feats[:, 6], [0.10, 0.07], rtol=1e-6)   # min over eligible only
    np.testing.assert_allclose(p.task_feats[:, 7], [4.0 / D, 3.0 / D], rtol=1e-6)
    ex = executor_inputs(obs, 0, spec)
    assert ex.robot_feats.shape == (4, 8)
    np.testing.assert_allclose(ex.robot_feats[:, 4], [0.3, 0.01, 0.1, 0.2], rtol=1e-6)
    np.testing.assert_allclose(ex.robot_feats[:, 6], 0.5, rtol=1e-6)
    # ranks among eligible robots {0: 30 s, 2: 10 s, 3: 20 s} -> 2, 0, 1 over (3 - 1); ineligible -> 1
    np.testing.assert_allclose(ex.robot_feats[:, 7], [1.0, 1.0, 0.0, 0.5], rtol=1e-6)


def test_pair3_features_exact():
    obs = _pair_obs()
    obs.robots[:, 2] = [40.0, 0.0, 5.0, 15.0]
    spec = FeatureSpec("pair3", time_scale_s=100.0)
    D = math.hypot(64.0, 64.0)
    p = planner_inputs(obs, spec)
    assert p.task_feats.shape == (2, 17) and spec.task_dim == 17
    np.testing.assert_allclose(p.task_feats[:, :8], planner_inputs(obs, FeatureSpec("pair", 100.0)).task_feats)
    # task 0: eligible robots by pick-up 2 (10 s), 3 (20 s), 0 (30 s)
    np.testing.assert_allclose(p.task_feats[0, 8:], [0.10, 4 / D, 0.05, 0.20, 6 / D, 0.15, 0.30, 8 / D, 0.40],
                               rtol=1e-6)
    # task 1: one eligible robot (1), repeated
    np.testing.assert_allclose(p.task_feats[1, 8:], [0.07, 3 / D, 0.0] * 3, rtol=1e-6)
    ex = executor_inputs(obs, 0, spec)
    np.testing.assert_array_equal(ex.robot_feats, executor_inputs(obs, 0, FeatureSpec("pair", 100.0)).robot_feats)
    np.testing.assert_array_equal(ex.chosen_task_feat, p.task_feats[0])


def test_features_clip_nonfinite_and_planner_robot_pool():
    obs = fake_obs(3, 3, seed=3, n_real=3)
    obs.robots[1, 2] = np.inf          # failed robot, paper-style huge time-until-free
    obs.elig[:, 1] = False
    obs.elig[0, 0] = True
    obs.task_mask = obs.task_real & obs.elig.any(axis=1)
    spec = FeatureSpec("paper", clip=10.0)
    p = planner_inputs(obs, spec)
    assert np.isfinite(p.robot_feats).all() and p.robot_feats[1, 2] == 10.0
    assert not p.robot_mask[1]
    obs.robot_active = np.array([True, False, False])
    assert executor_inputs(obs, 0, spec).robot_mask.tolist() == [True, False, False]


def test_feature_spec_roundtrip_and_errors():
    for spec in SPECS:
        assert FeatureSpec.from_dict(spec.to_dict()) == spec
    with pytest.raises(ValueError, match="layout"):
        FeatureSpec("fancy")
    with pytest.raises(ValueError, match="version"):
        FeatureSpec.from_dict({**SPECS[0].to_dict(), "version": 99})
    with pytest.raises(ValueError, match="task_names"):
        FeatureSpec.from_dict({**SPECS[0].to_dict(), "task_names": ["a"]})
    with pytest.raises(ValueError, match="task_slot"):
        executor_inputs(fake_obs(2, 2, 0), 2, SPECS[0])


# --------------------------------------------------------------------------- networks

@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.layout)
@pytest.mark.parametrize("N", [5, 10, 30, 100])
def test_networks_any_size(spec, N):
    planner, executor = nets_for(spec)
    for L in range(1, 9):
        obs = fake_obs(L, N, seed=L * 1000 + N)
        dist, v = planner(**planner_batch([obs], spec))
        assert dist.logits.shape == (1, L) and v.shape == (1,)
        assert torch.isfinite(v).all()
        slot = int(np.flatnonzero(obs.task_mask)[0])
        dist, v = executor(**executor_batch([obs], [slot], spec))
        assert dist.logits.shape == (1, N) and v.shape == (1,)
        assert (dist.probs[0][torch.from_numpy(~obs.elig[slot])] == 0).all()


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.layout)
def test_padded_batch_equals_single(spec):
    """Stacking observations of different L and N with padding changes no output."""
    planner, executor = nets_for(spec, seed=4)
    obs = [fake_obs(L, N, seed=s) for s, (L, N) in enumerate([(1, 5), (5, 10), (8, 30), (3, 7)])]
    slots = [int(np.flatnonzero(o.task_mask)[-1]) for o in obs]
    pb = planner_batch(obs, spec)
    eb = executor_batch(obs, slots, spec)
    with torch.no_grad():
        dp, vp = planner(**pb)
        de, ve = executor(**eb)
        for b, o in enumerate(obs):
            d1, v1 = planner(**planner_batch([o], spec))
            L = o.tasks.shape[0]
            torch.testing.assert_close(dp.probs[b, :L], d1.probs[0], rtol=1e-5, atol=1e-6)
            assert (dp.probs[b, L:] == 0).all()
            torch.testing.assert_close(vp[b], v1[0], rtol=1e-5, atol=1e-6)
            d1, v1 = executor(**executor_batch([o], [slots[b]], spec))
            N = o.robots.shape[0]
            torch.testing.assert_close(de.probs[b, :N], d1.probs[0], rtol=1e-5, atol=1e-6)
            torch.testing.assert_close(ve[b], v1[0], rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.layout)
@pytest.mark.parametrize("pool", ["sum", "mean"])
def test_permutation_equivariance(spec, pool):
    planner, executor = nets_for(spec, seed=5, pool=pool)
    obs = fake_obs(6, 12, seed=6, n_real=6, p_elig=0.8)
    slot = int(np.flatnonzero(obs.task_mask)[0])
    perm = np.random.default_rng(0).permutation(12)
    pobs = SimpleNamespace(**vars(obs))
    pobs.robots = obs.robots[perm]
    for k in ("elig", "pickup_s", "trto_m", "ttgt_s"):
        setattr(pobs, k, getattr(obs, k)[:, perm])
    with torch.no_grad():
        d, v = executor(**executor_batch([obs], [slot], spec))
        dp, vp = executor(**executor_batch([pobs], [slot], spec))
        torch.testing.assert_close(dp.logits[0], d.logits[0][perm], rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(vp, v, rtol=1e-5, atol=1e-5)
        # the planner is invariant to the robot order
        d, v = planner(**planner_batch([obs], spec))
        dp, vp = planner(**planner_batch([pobs], spec))
        torch.testing.assert_close(dp.logits, d.logits, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(vp, v, rtol=1e-5, atol=1e-5)
        # and equivariant to the task order
        tperm = np.random.default_rng(1).permutation(6)
        tobs = SimpleNamespace(**vars(obs))
        for k in ("tasks", "task_real", "task_mask", "elig", "pickup_s", "trto_m", "ttgt_s"):
            setattr(tobs, k, getattr(obs, k)[tperm])
        dt, vt = planner(**planner_batch([tobs], spec))
        torch.testing.assert_close(dt.logits[0], d.logits[0][tperm], rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(vt, v, rtol=1e-5, atol=1e-5)


@settings(max_examples=60, deadline=None)
@given(K=st.integers(1, 40), seed=st.integers(0, 2**31 - 1), scale=st.sampled_from([0.1, 1.0, 100.0]))
def test_masking_never_selects_invalid(K, seed, scale):
    rng = np.random.default_rng(seed)
    mask = rng.random(K) < rng.uniform(0.05, 0.95)
    mask[rng.integers(K)] = True
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = ExecutorNet(task_dim=6, robot_dim=4)
    feats = torch.from_numpy(rng.normal(0, scale, (1, K, 4)).astype(np.float32))
    inputs = dict(chosen_task_feat=torch.from_numpy(rng.normal(0, 1, (1, 6)).astype(np.float32)),
                  robot_feats=feats.expand(256, K, 4), robot_mask=torch.from_numpy(mask)[None].expand(256, K))
    inputs["chosen_task_feat"] = inputs["chosen_task_feat"].expand(256, 6)
    gen = torch.Generator().manual_seed(seed)
    a, logp, _ = net.act(deterministic=False, generator=gen, **inputs)
    assert mask[a.numpy()].all()
    assert torch.isfinite(logp).all()
    a, _, _ = net.act(deterministic=True, **inputs)
    assert mask[a.numpy()].all()
    dist, _ = net(**inputs)
    assert torch.isfinite(dist.entropy()).all()


def test_no_valid_candidate_raises():
    net = PlannerNet()
    with pytest.raises(ValueError, match="no valid candidate"):
        net(task_feats=torch.zeros(2, 3, 6), task_mask=torch.tensor([[True, False, False], [False] * 3]),
            robot_feats=torch.zeros(2, 4, 4), robot_mask=torch.ones(2, 4, dtype=torch.bool))


def test_act_unbatched_and_seeded():
    spec = SPECS[1]
    planner, _ = nets_for(spec)
    obs = fake_obs(5, 10, seed=7, n_real=5, p_elig=0.9)
    inp = planner_inputs(obs, spec).as_dict()
    draws = [int(planner.act(False, torch.Generator().manual_seed(3), **inp)[0]) for _ in range(3)]
    assert len(set(draws)) == 1
    a, logp, v = planner.act(True, **inp)
    assert a.ndim == 0 and obs.task_mask[int(a)] and logp <= 0


def test_build_networks_seeded_and_leaves_global_rng():
    torch.manual_seed(123)
    before = torch.rand(1)
    torch.manual_seed(123)
    p1, e1 = build_networks(SPECS[0], seed=9)
    after = torch.rand(1)
    p2, e2 = build_networks(SPECS[0], seed=9)
    assert before == after
    for a, b in zip(list(p1.parameters()) + list(e1.parameters()), list(p2.parameters()) + list(e2.parameters()),
                    strict=True):
        assert torch.equal(a, b)


# --------------------------------------------------------------------------- GAE

def test_gae_constant_value_exact():
    # V = 1, r = (1, 2, 3), gamma = lam = 0.5, episode ends at t = 2
    # t=2: delta = 3 - 1 = 2;              A = 2
    # t=1: delta = 2 + .5 - 1 = 1.5;       A = 1.5 + .25 * 2 = 2
    # t=0: delta = 1 + .5 - 1 = 0.5;       A = 0.5 + .25 * 2 = 1
    adv, ret = compute_gae([1.0, 2.0, 3.0], [1.0, 1.0, 1.0], [False, False, True], last_value=99.0,
                           gamma=0.5, lam=0.5)
    np.testing.assert_allclose(adv, [1.0, 2.0, 2.0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(ret, [2.0, 3.0, 3.0], rtol=0, atol=1e-12)


def test_gae_lambda_one_is_discounted_return_minus_value():
    r = np.array([1.0, 2.0, 3.0])
    v = np.array([0.3, -0.2, 0.7])
    adv, ret = compute_gae(r, v, [False, False, True], last_value=5.0, gamma=0.5, lam=1.0)
    G = np.array([1 + 0.5 * (2 + 0.5 * 3), 2 + 0.5 * 3, 3.0])   # 2.75, 3.5, 3
    np.testing.assert_allclose(ret, G, atol=1e-12)
    np.testing.assert_allclose(adv, G - v, atol=1e-12)


def test_gae_done_resets_and_bootstraps():
    # two segments: steps 0-1 end an episode; steps 2-3 are cut, bootstrapped with V = 10
    adv, ret = compute_gae(np.ones(4), np.zeros(4), [False, True, False, False], last_value=10.0,
                           gamma=0.9, lam=1.0)
    np.testing.assert_allclose(ret, [1.9, 1.0, 1 + 0.9 * (1 + 0.9 * 10), 1 + 0.9 * 10], atol=1e-12)
    # lam = 0: one-step TD errors
    adv0, _ = compute_gae([1.0, 1.0], [0.5, 2.0], [False, False], last_value=4.0, gamma=0.5, lam=0.0)
    np.testing.assert_allclose(adv0, [1 + 0.5 * 2 - 0.5, 1 + 0.5 * 4 - 2], atol=1e-12)
    # torch in -> torch out
    a_t, r_t = compute_gae(torch.ones(4), torch.zeros(4), torch.tensor([0, 1, 0, 0]), 10.0, 0.9, 1.0)
    assert isinstance(a_t, torch.Tensor)
    np.testing.assert_allclose(r_t.numpy(), ret)


# --------------------------------------------------------------------------- PPO loss, minibatches

def test_ppo_loss_ratio_one_exact():
    adv = torch.tensor([1.0, -2.0, 4.0])
    logp = torch.tensor([-0.1, -1.0, -2.0])
    v = torch.tensor([0.0, 1.0, 2.0])
    ret = torch.tensor([1.0, 1.0, 0.0])
    ent = torch.tensor([0.5, 0.5, 0.5])
    loss, s = ppo_loss(logp, logp, adv, v, ret, ent, clip=0.2, vf_coef=0.5, ent_coef=0.01, norm_adv=False)
    assert s["pg_loss"] == pytest.approx(-1.0)                  # -mean(adv) = -(1 - 2 + 4) / 3
    assert s["v_loss"] == pytest.approx(0.5 * (1 + 0 + 4) / 3)
    assert s["entropy"] == pytest.approx(0.5)
    assert s["approx_kl"] == 0.0 and s["clipfrac"] == 0.0
    assert float(loss) == pytest.approx(-1.0 - 0.01 * 0.5 + 0.5 * 0.5 * 5 / 3)


def test_ppo_loss_clipping_exact():
    old = torch.zeros(2)
    new = torch.log(torch.tensor([1.5, 0.5]))
    adv = torch.tensor([1.0, -1.0])
    _, s = ppo_loss(new, old, adv, torch.zeros(2), torch.zeros(2), torch.zeros(2), clip=0.2, norm_adv=False)
    # sample 0: max(-1.5, -1.2) = -1.2; sample 1: max(0.5, 0.8) = 0.8
    assert s["pg_loss"] == pytest.approx((-1.2 + 0.8) / 2)
    assert s["clipfrac"] == 1.0
    kl = ((1.5 - 1 - math.log(1.5)) + (0.5 - 1 - math.log(0.5))) / 2
    assert s["approx_kl"] == pytest.approx(kl)
    # normalised advantages at ratio 1 have mean 0 -> pg_loss 0
    z3 = torch.zeros(3)
    _, s = ppo_loss(z3, z3, torch.tensor([1.0, 2.0, 6.0]), z3, z3, z3)
    assert s["pg_loss"] == pytest.approx(0.0, abs=1e-6)


@settings(max_examples=100, deadline=None)
@given(n=st.integers(0, 300), bs=st.integers(1, 64), seed=st.integers(0, 2**31 - 1))
def test_minibatches_cover_each_sample_once(n, bs, seed):
    batches = list(minibatches(n, bs, np.random.default_rng(seed)))
    flat = np.concatenate(batches) if batches else np.array([], dtype=int)
    assert sorted(flat.tolist()) == list(range(n))
    assert all(len(b) == bs for b in batches[:-1])
    assert len(batches) == -(-n // bs)


def test_ppo_config_paper_values():
    c = PPOConfig()
    assert (c.lr, c.gamma, c.gae_lambda, c.ent_coef, c.vf_coef, c.minibatch_size) == (3e-4, 0.99, 0.95, 0.001,
                                                                                        0.0002, 32)
    assert (c.clip, c.update_epochs, c.max_grad_norm) == (0.2, 4, 0.5)


def test_rollout_buffer_and_ppo_update_learn_a_bandit():
    """Reward 1 for choosing the task with the largest wait: PPO must raise its probability."""
    spec = SPECS[0]
    planner, _ = nets_for(spec, seed=11)
    cfg = PPOConfig(lr=1e-2, reward_scale=1.0, ent_coef=0.0, vf_coef=0.5, update_epochs=4, minibatch_size=32)
    opt = torch.optim.Adam(planner.parameters(), lr=cfg.lr)
    gen = torch.Generator().manual_seed(0)
    rng = np.random.default_rng(0)
    obs_pool = [fake_obs(5, 6, seed=100 + k, n_real=5, p_elig=1.0) for k in range(64)]

    def p_best():
        batch = planner_batch(obs_pool, spec)
        with torch.no_grad():
            dist, _ = planner(**batch)
        best = torch.tensor([int(np.argmax(o.tasks[:, 5])) for o in obs_pool])
        return float(dist.probs[torch.arange(len(obs_pool)), best].mean())

    before = p_best()
    for _it in range(15):
        buf = RolloutBuffer()
        acts, logps, vals = planner.act(False, gen, **planner_batch(obs_pool, spec))
        for o, a, logp, v in zip(obs_pool, acts, logps, vals, strict=True):
            reward = 1.0 if int(a) == int(np.argmax(o.tasks[:, 5])) else 0.0
            buf.add(planner_inputs(o, spec).as_dict(), int(a), float(logp), float(v), reward, True)
        buf.finish(0.0, cfg)
        assert len(buf) == 64
        stats = ppo_update(planner, opt, buf, cfg, rng)
        assert stats["n_updates"] == 4 * 2
        assert {"pg_loss", "v_loss", "entropy", "approx_kl", "clipfrac", "explained_variance"} <= set(stats)
    after = p_best()
    assert after > before + 0.3, (before, after)


def test_rollout_buffer_errors_and_padding():
    spec = SPECS[1]
    buf = RolloutBuffer()
    with pytest.raises(RuntimeError, match="finish"):
        buf.batch(np.array([0]))
    with pytest.raises(ValueError, match="empty"):
        buf.finish(0.0, PPOConfig())
    for k, N in enumerate([5, 10]):                              # N differs between episodes
        o = fake_obs(5, N, seed=k)
        slot = int(np.flatnonzero(o.task_mask)[0])
        buf.add(executor_inputs(o, slot, spec).as_dict(), int(np.flatnonzero(o.elig[slot])[0]), -1.0, 0.0,
                -50.0, True)
    buf.finish(0.0, PPOConfig())
    mb = buf.batch(np.array([1, 0]))
    assert mb["inputs"]["robot_feats"].shape == (2, 10, spec.executor_robot_dim)
    assert not mb["inputs"]["robot_mask"][1, 5:].any()
    np.testing.assert_allclose(mb["returns"].numpy(), [-0.5, -0.5])   # -50 x reward_scale 0.01
    with pytest.raises(RuntimeError, match="clear"):
        buf.add({}, 0, 0.0, 0.0, 0.0, True)


# --------------------------------------------------------------------------- checkpoints and policy

def _save(tmp_path, spec=SPECS[1], name="ck.pt"):
    planner, executor = nets_for(spec, seed=21)
    path = tmp_path / name
    save_checkpoint(path, planner=planner, executor=executor, feature_spec=spec,
                    config={"ppo": {"lr": 3e-4}, "np_scalar": np.float64(1.5)}, meta={"seed": 21, "tag": "t"})
    return path, planner, executor


def test_checkpoint_roundtrip_identical(tmp_path):
    spec = SPECS[1]
    path, planner, executor = _save(tmp_path, spec)
    p2, e2, spec2, config, meta = load_checkpoint(path)
    assert spec2 == spec and config == {"ppo": {"lr": 3e-4}, "np_scalar": 1.5} and meta == {"seed": 21, "tag": "t"}
    obs = [fake_obs(5, 10, seed=s) for s in range(4)]
    slots = [int(np.flatnonzero(o.task_mask)[0]) for o in obs]
    with torch.no_grad():
        for a, b in ((planner, p2), (executor, e2)):
            batch = planner_batch(obs, spec) if a is planner else executor_batch(obs, slots, spec)
            (d1, v1), (d2, v2) = a(**batch), b(**batch)
            assert torch.equal(d1.logits, d2.logits) and torch.equal(v1, v2)
    doc = torch.load(path, map_location="cpu", weights_only=True)
    assert doc["format"] == "mrta_ros/mrtagent" and doc["version"] == 1
    assert set(doc) == {"format", "version", "planner_state", "executor_state", "planner_arch", "executor_arch",
                        "feature_spec", "config", "meta"}


def test_checkpoint_missing_and_truncated(tmp_path):
    with pytest.raises(CheckpointError, match="no such file"):
        load_checkpoint(tmp_path / "nope.pt")
    path, _, _ = _save(tmp_path)
    data = path.read_bytes()
    for cut in (10, len(data) // 2, len(data) - 7):
        bad = tmp_path / f"cut{cut}.pt"
        bad.write_bytes(data[:cut])
        with pytest.raises(CheckpointError, match=f"cut{cut}.pt.*cannot be read"):
            load_checkpoint(bad)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint at all" * 10)
    with pytest.raises(CheckpointError, match="garbage.pt"):
        load_checkpoint(garbage)


def _rewrite(path, **changes):
    doc = torch.load(path, map_location="cpu", weights_only=True)
    doc.update(changes)
    torch.save(doc, path)
    return doc


def test_checkpoint_wrong_version_and_format(tmp_path):
    path, _, _ = _save(tmp_path)
    _rewrite(path, version=2)
    with pytest.raises(CheckpointError, match=r"ck.pt: version 2 is not supported"):
        load_checkpoint(path)
    _rewrite(path, version=1, format="something/else")
    with pytest.raises(CheckpointError, match="format 'something/else'"):
        load_checkpoint(path)
    torch.save([1, 2, 3], path)
    with pytest.raises(CheckpointError, match="expected a dict"):
        load_checkpoint(path)


def test_checkpoint_shape_mismatch(tmp_path):
    path, _, _ = _save(tmp_path)
    doc = torch.load(path, map_location="cpu", weights_only=True)
    state = dict(doc["planner_state"])
    state["task_enc.net.0.weight"] = torch.zeros(16, 7)
    _rewrite(path, planner_state=state)
    with pytest.raises(CheckpointError, match=r"planner_state\['task_enc.net.0.weight'\] has shape \(16, 7\)"):
        load_checkpoint(path)
    state.pop("task_enc.net.0.weight")
    _rewrite(path, planner_state=state)
    with pytest.raises(CheckpointError, match="missing"):
        load_checkpoint(path)
    # architecture that does not fit the feature spec: paper-sized nets saved with a pair spec
    p, e = nets_for(SPECS[0])
    save_checkpoint(path, planner=p, executor=e, feature_spec=SPECS[0], config={}, meta={})
    _rewrite(path, feature_spec=SPECS[1].to_dict())
    with pytest.raises(CheckpointError, match="feature spec"):
        load_checkpoint(path)


def test_checkpoint_refuses_non_plain_config(tmp_path):
    p, e = nets_for(SPECS[0])
    with pytest.raises(TypeError, match="config.bad"):
        save_checkpoint(tmp_path / "x.pt", planner=p, executor=e, feature_spec=SPECS[0],
                        config={"bad": object()}, meta={})


@pytest.mark.parametrize("engine", ["numpy", "torch"])
@pytest.mark.parametrize("deterministic", [True, False])
def test_policy_choices_valid(tmp_path, deterministic, engine):
    path, _, _ = _save(tmp_path)
    pol = policy_from_checkpoint(path, deterministic=deterministic, seed=1, engine=engine)
    for s in range(40):
        obs = fake_obs(int(1 + s % 8), int(5 + s), seed=500 + s)
        slot = pol.choose_task(obs)
        assert isinstance(slot, int) and obs.task_mask[slot]
        robot = pol.choose_robot(obs, slot)
        assert isinstance(robot, int) and obs.elig[slot, robot]


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.layout)
@pytest.mark.parametrize("pool", ["sum", "mean"])
def test_numpy_engine_matches_torch(spec, pool):
    planner, executor = nets_for(spec, seed=31, pool=pool)
    np_pol = MRTAgentPolicy(planner, executor, spec, engine="numpy")
    th_pol = MRTAgentPolicy(planner, executor, spec, engine="torch")
    for s in range(30):
        obs = fake_obs(int(1 + s % 8), int(3 + 7 * s), seed=900 + s)
        slot0 = int(np.flatnonzero(obs.task_mask)[0])
        for kind, net, inp in (("planner", planner, planner_inputs(obs, spec).as_dict()),
                               ("executor", executor, executor_inputs(obs, slot0, spec).as_dict())):
            logits, value = np_pol._np[kind].logits_value(inp)
            probs = np.exp(logits.astype(np.float64) - logits.max())
            probs /= probs.sum()
            with torch.no_grad():
                dist, v = net(**{k: torch.from_numpy(x)[None] for k, x in inp.items()})
            np.testing.assert_allclose(probs, dist.probs[0].numpy(), rtol=1e-4, atol=1e-6)
            assert value == pytest.approx(float(v[0]), rel=1e-4, abs=1e-5)
        slot = np_pol.choose_task(obs)
        assert slot == th_pol.choose_task(obs)
        assert np_pol.choose_robot(obs, slot) == th_pol.choose_robot(obs, slot)


def test_policy_rejects_mismatched_spec():
    p, e = nets_for(SPECS[0])
    with pytest.raises(ValueError, match="feature spec"):
        MRTAgentPolicy(p, e, SPECS[1])


def test_collate_stacks_chosen_task():
    items = [executor_inputs(fake_obs(3, n, seed=n), 0, SPECS[0]).as_dict() for n in (2, 4)]
    out = collate(items)
    assert out["chosen_task_feat"].shape == (2, 6) and out["robot_feats"].shape == (2, 4, 4)
    assert out["robot_mask"].dtype == torch.bool
