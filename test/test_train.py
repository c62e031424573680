"""MRTAgent training, shipped checkpoints and the training CLI (mrta_ros.core.rl.train / agent / plots)."""
import argparse
import csv
import dataclasses
import json
import math
import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

torch = pytest.importorskip("torch")

from mrta_ros.cli import rl as rl_commands  # noqa: E402
from mrta_ros.core.config import ConfigError  # noqa: E402
from mrta_ros.core.env import DispatchEnv  # noqa: E402
from mrta_ros.core.evaluate import run_episode  # noqa: E402
from mrta_ros.core.rl import agent  # noqa: E402
from mrta_ros.core.rl.checkpoint import CheckpointError, load_checkpoint  # noqa: E402
from mrta_ros.core.rl.features import FeatureSpec  # noqa: E402
from mrta_ros.core.rl.networks import MASKED_LOGIT, NumpyNet, build_networks  # noqa: E402
from mrta_ros.core.rl.plots import plot_training  # noqa: E402
from mrta_ros.core.rl.train import (  # noqa: E402
    LOG_KEYS,
    TrainConfig,
    behaviour_clone,
    choose,
    evaluate_greedy,
    load_train_config,
    scenario_seed,
    schedule,
    train,
)
from mrta_ros.core.scenario import generate_scenario  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TRAIN_DIR = os.path.join(REPO, "config", "train")
REQUIRED = ["mrtagent-gaussian-10.pt", "mrtagent-uniform-10.pt", "mrtagent-gaussian-30.pt",
            "mrtagent-paper-gaussian-10.pt", "mrtagent-paper-uniform-10.pt",
            "mrtagent-ppo-gaussian-10.pt", "mrtagent-ppo-uniform-10.pt",
            "mrtagent-nextt-gaussian-10.pt", "mrtagent-nextt-uniform-10.pt"]
# small problems for fast tests
SMALL = dict(n_tasks=40, n_robots=4, val_episodes=0, progress=False)


# --------------------------------------------------------------------------- config

def test_paper_yaml_equals_dataclass_defaults():
    cfg = load_train_config(os.path.join(TRAIN_DIR, "gaussian-paper.yaml"))
    assert cfg == TrainConfig()
    uni = load_train_config(os.path.join(TRAIN_DIR, "uniform-paper.yaml"))
    assert uni == dataclasses.replace(TrainConfig(), dist="uniform")
    assert cfg.episodes == 960 and cfg.n_tasks == 505 and cfg.n_robots == 10 and cfg.la_length == 5
    p = cfg.ppo()
    assert (p.lr, p.gamma, p.gae_lambda, p.ent_coef, p.vf_coef, p.minibatch_size) == (3e-4, 0.99, 0.95, 0.001,
                                                                                     0.0002, 32)


def test_our_yamls_differ_only_where_documented():
    g = load_train_config(os.path.join(TRAIN_DIR, "gaussian.yaml"))
    u = load_train_config(os.path.join(TRAIN_DIR, "uniform.yaml"))
    assert dataclasses.replace(u, dist="gaussian", pairscore_weights=g.pairscore_weights) == g
    # the schedule and the problem stay the paper's
    for k in ("n_tasks", "n_robots", "la_length", "block_episodes", "gamma", "gae_lambda",
              "minibatch_size"):
        assert getattr(g, k) == getattr(TrainConfig(), k), k
    assert g.layout == "pair3" and g.bc_teacher == "pairscore" and g.train_agents == "executor"
    assert len(g.pairscore_weights) == 6 and g.pairscore_weights != u.pairscore_weights
    gm = load_train_config(os.path.join(TRAIN_DIR, "gaussian-matching.yaml"))
    um = load_train_config(os.path.join(TRAIN_DIR, "uniform-matching.yaml"))
    assert dataclasses.replace(um, dist="gaussian") == gm
    assert gm.layout == "pair" and gm.bc_teacher == "matching" and gm.train_agents == "executor"
    r = load_train_config(os.path.join(TRAIN_DIR, "gaussian-30.yaml"))
    assert r.n_robots == 30 and r.train_agents == "executor"


def test_config_errors_name_the_key(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    layuot: pair\n")
    with pytest.raises(ConfigError, match="layuot"):
        load_train_config(str(bad))
    with pytest.raises(ConfigError, match="first_agent"):
        TrainConfig(first_agent="both")
    with pytest.raises(ConfigError, match="bc_episodes"):
        TrainConfig(bc_teacher="bfo", bc_episodes=0)


def test_schedule_and_scenario_seeds():
    assert schedule(TrainConfig(n_blocks=4)) == ["executor", "planner", "executor", "planner"]
    assert schedule(TrainConfig(n_blocks=3, first_agent="planner")) == ["planner", "executor", "planner"]
    assert schedule(TrainConfig(n_blocks=3, train_agents="executor", init_checkpoint="x.pt")) == ["executor"] * 3
    assert scenario_seed(0, 0) == 1_000_000 and scenario_seed(3, 959) == 1_030_959
    # training scenarios never meet the held-out set 10_000..10_009 nor the validation seeds
    seeds = {scenario_seed(s, k) for s in range(5) for k in range(960)}
    assert not seeds & set(range(10_000, 30_000))
    with pytest.raises(ValueError):
        scenario_seed(0, 10_000)


# --------------------------------------------------------------------------- acting

def test_choose_exact_logp_and_greedy():
    logits = np.array([1.0, MASKED_LOGIT, 0.0, 2.0], dtype=np.float32)
    a, lp = choose(logits, True, np.random.default_rng(0))
    z = np.array([1.0, 0.0, 2.0])
    assert a == 3 and lp == pytest.approx(2.0 - math.log(np.exp(z).sum()), abs=1e-12)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-20, 20), min_size=1, max_size=12), st.integers(0, 2**31 - 1), st.data())
def test_choose_sampling_never_masked(values, seed, data):
    logits = np.array(values, dtype=np.float32)
    mask = np.array(data.draw(st.lists(st.booleans(), min_size=len(values), max_size=len(values))))
    mask[data.draw(st.integers(0, len(values) - 1))] = True
    logits = np.where(mask, logits, np.float32(MASKED_LOGIT))
    rng = np.random.default_rng(seed)
    for _ in range(20):
        a, lp = choose(logits, False, rng)
        assert mask[a] and lp <= 1e-12


def test_choose_sampling_frequencies():
    logits = np.log(np.array([0.2, 0.5, 0.3], dtype=np.float32))
    rng = np.random.default_rng(1)
    counts = np.bincount([choose(logits, False, rng)[0] for _ in range(20_000)], minlength=3) / 20_000
    np.testing.assert_allclose(counts, [0.2, 0.5, 0.3], atol=0.015)


# --------------------------------------------------------------------------- training

def _small_cost(planner, executor, spec, seeds=range(40_000, 40_006)):
    cfg = TrainConfig(**SMALL)
    nets = {"planner": NumpyNet(planner), "executor": NumpyNet(executor)}
    return evaluate_greedy(nets, spec, cfg, cfg.model(), seeds)


@pytest.mark.slow
def test_behaviour_cloning_beats_untrained_net():
    """BC of BFO on small scenarios: the cloned net's cost is far below the untrained one's."""
    torch.set_num_threads(1)
    spec = FeatureSpec(layout="pair", time_scale_s=20.0)
    planner, executor = build_networks(spec, seed=0)
    before = _small_cost(planner, executor, spec)
    cfg = TrainConfig(layout="pair", time_scale_s=20.0, bc_teacher="bfo", bc_episodes=10, bc_epochs=30, bc_minibatch=32,
                      bc_lr=3e-3, **SMALL)
    stats = behaviour_clone(planner, executor, spec, cfg, cfg.model(), np.random.default_rng(0))
    after = _small_cost(planner, executor, spec)
    from mrta_ros.core.policies import BFOPolicy

    bfo = np.mean([run_episode(generate_scenario(dist="gaussian", n_tasks=40, n_robots=4, seed=s), BFOPolicy())["cost"]
                   for s in range(40_000, 40_006)])
    assert stats["bc/executor_agreement"] > 0.9
    assert after < 0.85 * before, (before, after)
    assert after < 1.1 * bfo, (before, after, bfo)


@pytest.mark.slow
def test_short_training_run_writes_everything(tmp_path):
    cfg = TrainConfig(n_blocks=2, block_episodes=2, **SMALL)
    path = train(cfg, str(tmp_path / "run"), seed=3)
    run = tmp_path / "run"
    assert path == str(run / "model.pt")
    with open(run / "log.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == list(LOG_KEYS)
    assert [r["agent"] for r in rows] == ["executor", "executor", "planner", "planner"]
    assert [int(r["scenario_seed"]) for r in rows] == [scenario_seed(3, k) for k in range(4)]
    assert all(math.isfinite(float(r["losses/pg_loss"])) and float(r["charts/episode_cost"]) > 0 for r in rows)
    doc = json.loads((run / "config.json").read_text())
    assert doc["train"]["seed"] == 3 and doc["ppo"]["lr"] == 3e-4
    planner, executor, spec, config, meta = load_checkpoint(path)
    assert meta["seed"] == 3 and meta["episodes"] == 4 and meta["schedule"] == ["executor", "planner"]
    assert config["train"]["n_tasks"] == 40
    out = tmp_path / "curve.png"
    plot_training([str(run), str(run)], str(out))
    check_png(out, (504, 960))  # figsize 8 x 4.2 in at 120 dpi


def check_png(path, shape_hw):
    """A PNG of exactly that size [px] that is a drawing, not a blank canvas."""
    import matplotlib.image as mpimg

    img = mpimg.imread(str(path))
    assert img.shape[:2] == shape_hw, img.shape
    colours = np.unique((img[..., :3] * 255).astype(np.uint8).reshape(-1, 3), axis=0)
    assert len(colours) > 50, len(colours)  # lines, bands, text: many colours


def test_moving_average_and_read_log_exact(tmp_path):
    from mrta_ros.core.rl.plots import _moving_average, read_log

    np.testing.assert_allclose(_moving_average(np.array([1.0, 2.0, 3.0, 4.0, 10.0]), 3),
                               [1.0, 1.5, 2.0, 3.0, 17.0 / 3])
    with pytest.raises(ValueError, match="no training log"):  # a clear CLI error, not a traceback
        read_log(str(tmp_path))
    (tmp_path / "log.csv").write_text("episode,agent\n")
    with pytest.raises(ValueError, match="no rows yet"):
        read_log(str(tmp_path))
    (tmp_path / "log.csv").write_text("episode,agent\n0,planner\n")
    with pytest.raises(ValueError, match="column 'charts/episode_cost' missing"):
        read_log(str(tmp_path))
    (tmp_path / "log.csv").write_text("episode,agent,charts/episode_cost\n0,planner,12.5\n1,executor,11\n")
    log = read_log(str(tmp_path))
    assert log["episode"].tolist() == [0, 1] and log["cost"].tolist() == [12.5, 11.0]
    assert log["agent"].tolist() == ["planner", "executor"]


@pytest.mark.slow
def test_training_is_reproducible(tmp_path):
    cfg = TrainConfig(n_blocks=1, block_episodes=2, **SMALL)
    a = load_checkpoint(train(cfg, str(tmp_path / "a"), seed=5))
    b = load_checkpoint(train(cfg, str(tmp_path / "b"), seed=5))
    for net_a, net_b in ((a[0], b[0]), (a[1], b[1])):
        for (k, va), vb in zip(net_a.state_dict().items(), net_b.state_dict().values(), strict=True):
            assert torch.equal(va, vb), k


@pytest.mark.slow
def test_executor_retraining_keeps_planner_frozen(tmp_path):
    base = train(TrainConfig(n_blocks=1, block_episodes=1, layout="pair", **SMALL), str(tmp_path / "base"))
    cfg = TrainConfig(n_blocks=2, block_episodes=1, train_agents="executor", init_checkpoint=base,
                      **dict(SMALL, n_robots=7))
    new = train(cfg, str(tmp_path / "retrain"))
    p0, e0, spec0, _, _ = load_checkpoint(base)
    p1, e1, spec1, config, meta = load_checkpoint(new)
    assert spec1 == spec0 and meta["n_robots"] == 7 and meta["schedule"] == ["executor", "executor"]
    for k, v in p0.state_dict().items():
        assert torch.equal(v, p1.state_dict()[k]), k
    assert any(not torch.equal(v, e1.state_dict()[k]) for k, v in e0.state_dict().items())


# --------------------------------------------------------------------------- CLI and shipped checkpoints

def _parser():
    p = argparse.ArgumentParser(prog="mrta")
    rl_commands.register(p.add_subparsers(dest="command"))
    return p


def test_checkpoints_command_lists_existing_files(capsys):
    args = _parser().parse_args(["checkpoints"])
    assert args.func(args) == 0
    lines = capsys.readouterr().out.split()
    assert lines and all(os.path.isabs(p) and os.path.isfile(p) for p in lines)
    assert sorted(os.path.basename(p) for p in lines) == sorted(os.path.basename(p)
                                                                for p in agent.shipped_checkpoints())
    for name in REQUIRED:
        assert name in {os.path.basename(p) for p in lines}, name


@pytest.mark.slow
def test_train_command(tmp_path, capsys):
    cfg = tmp_path / "t.yaml"
    cfg.write_text("/**:\n  ros__parameters:\n    n_tasks: 30\n    n_robots: 3\n    val_episodes: 0\n")
    args = _parser().parse_args(["train", "--config", str(cfg), "--out", str(tmp_path / "r"), "--seed", "1",
                                 "--episodes", "2", "--no-progress"])
    assert args.func(args) == 0
    assert capsys.readouterr().out.strip() == str(tmp_path / "r" / "model.pt")
    bc = _parser().parse_args(["train", "--config", str(cfg), "--out", str(tmp_path / "bc"), "--blocks", "0",
                               "--set", "bc_teacher=bfo", "--set", "bc_episodes=1", "--set", "layout=pair",
                               "--no-progress"])
    assert bc.func(bc) == 0
    _p, _e, spec, config, meta = load_checkpoint(str(tmp_path / "bc" / "model.pt"))
    assert spec.layout == "pair" and meta["episodes"] == 0 and meta["bc"]["bc/samples"] == 30
    assert config["train"]["bc_teacher"] == "bfo"
    capsys.readouterr()
    typo = _parser().parse_args(["train", "--config", str(cfg), "--out", str(tmp_path / "t"), "--set", "lr"])
    assert typo.func(typo) == 2 and "KEY=VALUE" in capsys.readouterr().err
    bad = _parser().parse_args(["train", "--config", str(cfg), "--out", str(tmp_path / "r2"),
                                "--train", "executor", "--no-progress"])
    assert bad.func(bad) == 2
    assert "--init" in capsys.readouterr().err


@pytest.mark.parametrize("path", agent.shipped_checkpoints(), ids=os.path.basename)
def test_shipped_checkpoint_loads_and_acts_validly(path):
    base = os.path.basename(path)
    name = next((n for n in ("mrtagent-paper", "mrtagent-ppo") if base.startswith(n + "-")), "mrtagent")
    policy = agent.load_policy(name, checkpoint=path)
    # trained on at least one episode: PPO episodes, or (a distilled file, no PPO) labelled ones
    assert policy.name == name and policy.meta["episodes"] + policy.meta.get("bc_episodes", 0) >= 1
    n_robots = 30 if "-30" in os.path.basename(path) else 10
    sc = generate_scenario(dist="uniform", n_tasks=120, n_robots=n_robots, seed=77)
    env = DispatchEnv(sc)
    obs = env.reset()
    while obs is not None:  # check each choice here (the env would raise InvalidAction too)
        slot = policy.choose_task(obs)
        robot = policy.choose_robot(obs, slot)
        assert obs.task_mask[slot] and obs.elig[slot, robot]
        obs, _, _ = env.step(slot, robot)
    assert env.summary()["assigned"] == 120


def test_default_checkpoints_and_errors(tmp_path):
    from mrta_ros.core.registry import make_policy

    for name, fname in agent.DEFAULT_CHECKPOINTS.items():
        pol = make_policy(name)
        assert pol.name == name and os.path.basename(pol.checkpoint) == fname
    assert agent.load_policy("mrtagent", checkpoint="mrtagent-uniform-10").checkpoint.endswith("uniform-10.pt")
    damaged = tmp_path / "damaged.pt"
    damaged.write_bytes(open(agent.shipped_checkpoints()[0], "rb").read()[:500])
    with pytest.raises(CheckpointError, match="damaged.pt"):
        agent.load_policy("mrtagent", checkpoint=str(damaged))
    with pytest.raises(CheckpointError, match="no such file"):
        agent.load_policy("mrtagent", checkpoint=str(tmp_path / "missing.pt"))
    with pytest.raises(ValueError, match="unknown learned policy"):
        agent.load_policy("mrtagnet")


@pytest.mark.slow
@pytest.mark.parametrize("dist", ["gaussian", "uniform"])
def test_shipped_checkpoint_is_below_bfo_on_the_heldout_seeds(dist):
    """A guard against shipping a broken checkpoint (e.g. a diverged fit): on the 10 held-out
    scenarios of docs/training.md (seeds 10000..10009, fixed before this recipe existed) the
    shipped mrtagent-<dist>-10 has a lower mean cost than BFO (documented: -3.46 % / -1.81 %)."""
    from mrta_ros.core.policies import BFOPolicy

    policy = agent.load_policy("mrtagent", checkpoint=f"mrtagent-{dist}-10")
    assert policy.feature_spec.layout == "pair3"
    learned, bfo = [], []
    for seed in range(10000, 10010):
        sc = generate_scenario(dist=dist, n_tasks=505, n_robots=10, seed=seed)
        learned.append(run_episode(sc, policy)["cost"])
        bfo.append(run_episode(sc, BFOPolicy())["cost"])
    assert np.mean(learned) < 0.99 * np.mean(bfo), (np.mean(learned), np.mean(bfo))


# --------------------------------------------------------------------------- distilling the planner

def test_regret_from_soft_inverts_the_soft_target():
    from mrta_ros.core.rl.teacher import soft_slot_target
    from mrta_ros.core.rl.train import regret_from_soft

    cands = [(0, 1), (2, 0), (2, 3), (4, 2)]
    costs = np.array([30.0, 10.0, 12.0, 2000.0])  # slot 4: underflows to 0 in float32
    p = soft_slot_target(cands, costs, 5, tau=5.0)
    rho = regret_from_soft(torch.as_tensor(p[None], dtype=torch.float32))[0].numpy()
    assert np.all(np.isfinite(rho))
    np.testing.assert_allclose(rho[[0, 2]], [(30 - 10) / 5.0, 0.0], atol=1e-4)
    # slots the teacher did not score (1, 3) and the underflowed one (4) get the row's largest rho
    assert rho[1] == rho[3] == rho.max() >= rho[0]
    # a subnormal target probability gives a large finite regret, not inf / nan
    sub = torch.tensor([[1.0, 1e-45, 0.0]])
    r = regret_from_soft(sub)[0]
    assert torch.isfinite(r).all() and r[1] > 100 and r[2] == r[1]


def test_plan_teacher_soft_targets_peak_at_its_choice():
    from mrta_ros.core.plan.planner import PlanConfig, PlanPolicy
    from mrta_ros.core.rl.teacher import soft_slot_target
    from mrta_ros.core.rl.train import teacher_candidate_costs

    sc = generate_scenario(dist="gaussian", n_tasks=40, n_robots=4, seed=5)
    env = DispatchEnv(sc)
    teacher = PlanPolicy(PlanConfig(budget_ms=2))
    obs = env.reset()
    teacher.attach(env)
    n = 0
    while obs is not None and n < 15:
        slot = teacher.choose_task(obs)
        robot = teacher.choose_robot(obs, slot)
        cands, j = teacher_candidate_costs(teacher)
        assert (slot, robot) in cands and j[cands.index((slot, robot))] == j.min()
        p = soft_slot_target(cands, j, len(obs.task_mask), 10.0)
        assert abs(p.sum() - 1) < 1e-12 and int(np.argmax(p)) == slot
        assert np.all(p[~(obs.task_mask & obs.elig.any(axis=1))] == 0)  # only feasible slots
        obs, _, _ = env.step(slot, robot)
        n += 1
    assert n == 15


def test_distil_config_errors():
    with pytest.raises(ConfigError, match="bc_loss"):
        TrainConfig(bc_teacher="plan", bc_episodes=1, bc_loss="regret")
    with pytest.raises(ConfigError, match="bc_soft_tau"):
        TrainConfig(bc_teacher="pairscore", bc_episodes=1, pairscore_weights=(0,) * 6, bc_soft_tau=1.0)
    with pytest.raises(ConfigError, match="bc_student_init"):
        TrainConfig(bc_teacher="plan", bc_episodes=1, bc_student_init=True)
    with pytest.raises(ConfigError, match="plan_options"):
        TrainConfig(bc_teacher="plan", bc_episodes=1, plan_options="budget=3")
    for d in ("gaussian", "uniform"):
        cfg = load_train_config(os.path.join(TRAIN_DIR, f"{d}-plan.yaml"))
        assert cfg.bc_teacher == "plan" and cfg.init_checkpoint == f"mrtagent-{d}-10" and cfg.n_blocks == 0
        cfg = load_train_config(os.path.join(TRAIN_DIR, f"{d}-distil.yaml"))
        assert cfg.bc_teacher == "plan" and cfg.init_checkpoint == f"mrtagent-ppo-{d}-10" and cfg.bc_val_rounds
        from mrta_ros.core.plan.planner import PlanConfig
        assert PlanConfig.parse(cfg.plan_options).window == 10 and cfg.layout == "rel"


def test_plan_window_reaches_the_teacher():
    """plan_options window=n: the cloning teacher's rollouts cover the first n buffer tasks, so its
    labels are exactly those of PlanPolicy(window=n) acting alone, and differ from the whole buffer's."""
    from mrta_ros.core.plan.planner import PlanConfig, PlanPolicy
    from mrta_ros.core.rl.train import collect_teacher_data, make_teacher

    spec = FeatureSpec(layout="rel")
    labels = {}
    for w in (6, 0):
        cfg = TrainConfig(**SMALL, bc_teacher="plan", bc_episodes=1, plan_options=f"budget_ms=2,window={w}")
        teacher = make_teacher(cfg)
        assert isinstance(teacher, PlanPolicy) and teacher.cfg.window == w
        _data, actions, _ret = collect_teacher_data(teacher, spec, cfg, cfg.model(), [7])
        labels[w] = list(zip(actions["planner"], actions["executor"], strict=True))
        assert teacher.window_for(teacher.env) == w
        alone = PlanPolicy(PlanConfig(budget_ms=2, window=w))
        sc = generate_scenario(dist="gaussian", n_tasks=40, n_robots=4, seed=7)
        env = DispatchEnv(sc)
        alone.attach(env)
        obs, pairs = env.reset(), []
        while obs is not None:
            pairs.append(alone.decide(obs))
            obs, _, _ = env.step(*pairs[-1])
        assert pairs == labels[w]
    assert labels[6] != labels[0]


def _teacher_over_a_student(cfg, spec):
    """``cfg``'s teacher over a student of fresh networks (seed 1), attached to a 30-task episode:
    (teacher, the student's greedy policy, its networks, the env, the first observation)."""
    from mrta_ros.core.rl.train import GreedyNets, make_teacher, set_student

    nets = {k: NumpyNet(v) for k, v in zip(("planner", "executor"), build_networks(spec, seed=1), strict=True)}
    teacher = make_teacher(cfg)
    set_student(teacher, cfg, nets, spec)
    pol = GreedyNets(nets, spec)
    env = DispatchEnv(generate_scenario(dist="gaussian", n_tasks=30, n_robots=4, seed=3))
    obs = env.reset()
    teacher.attach(env)
    return teacher, pol, nets, env, obs


def test_plan_teacher_over_the_student_scores_the_students_own_pairs():
    from mrta_ros.core.rl.train import make_teacher, set_student, teacher_candidate_costs

    cfg = TrainConfig(**SMALL, bc_teacher="plan", bc_episodes=1, teacher_base="student",
                      plan_options="budget_ms=2,window=8", bc_soft_tau=5.0)
    spec = FeatureSpec(layout="rel")
    teacher, pol, nets, env, obs = _teacher_over_a_student(cfg, spec)
    for _ in range(8):
        slot, robot = teacher.decide(obs)
        cands, j = teacher_candidate_costs(teacher)
        assert cands == pol.slot_pairs(obs)  # each feasible slot once, with the student's robot
        assert robot == pol.choose_robot(obs, slot) and j[cands.index((slot, robot))] == j.min()
        obs, _, _ = env.step(slot, robot)
    # the other teachers are untouched
    plain = make_teacher(dataclasses.replace(cfg, teacher_base="bfo"))
    set_student(plain, dataclasses.replace(cfg, teacher_base="bfo"), nets, spec)
    assert plain.candidates is None


def test_bc_val_rounds_validate_start_and_every_fit_and_keep_the_best(tmp_path):
    base = train(TrainConfig(n_blocks=1, block_episodes=1, layout="rel", **SMALL), str(tmp_path / "base"))
    cfg = TrainConfig(**dict(SMALL, val_episodes=2), n_blocks=0, init_checkpoint=base, train_agents="planner",
                      bc_teacher="plan", plan_options="budget_ms=1,window=6", bc_student_init=True,
                      bc_episodes=1, bc_epochs=2, bc_lr=0.01, bc_dagger_rounds=2, bc_dagger_episodes=1,
                      bc_soft_tau=10.0, bc_loss="regret", bc_val_rounds=True, keep="best")
    path = train(cfg, str(tmp_path / "distil"))
    with open(tmp_path / "distil" / "val.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["agent"] for r in rows] == ["start", "bc", "dagger0", "dagger1"]
    costs = [float(r["val_cost"]) for r in rows]
    p, e, spec, _c, meta = load_checkpoint(path)
    assert meta["val_agent"] == ["start", "bc", "dagger0", "dagger1"]
    assert meta["episodes"] == 0 and meta["bc_episodes"] == 3 and meta["teacher"] == "plan"
    assert meta["recipe"]["plan_options"] == "budget_ms=1,window=6" and meta["recipe"]["bc_val_rounds"] is True
    assert meta["best_val_cost"] == min(costs) and meta["best_val_agent"] == rows[int(np.argmin(costs))]["agent"]
    # model.pt is the best-validated fit: its greedy cost on the validation seeds is that minimum
    seeds = meta["val_scenario_seeds"]
    nets = {"planner": NumpyNet(p), "executor": NumpyNet(e)}
    assert evaluate_greedy(nets, spec, cfg, cfg.model(), seeds) == min(costs)
    p0, e0, _s0, _c0, _m0 = load_checkpoint(base)
    start = {"planner": NumpyNet(p0), "executor": NumpyNet(e0)}
    assert evaluate_greedy(start, spec, cfg, cfg.model(), seeds) == costs[0]  # "start" is the init checkpoint
    for k, v in e0.state_dict().items():  # planner only: the executor is the start's
        assert torch.equal(v, e.state_dict()[k]), k


def test_bc_cache_reuses_labels_and_refuses_another_key(tmp_path):
    cache = str(tmp_path / "labels.pkl")
    cfg = TrainConfig(**SMALL, n_blocks=0, bc_teacher="bfo", bc_episodes=2, bc_epochs=1, bc_cache=cache)
    torch.manual_seed(0)
    a = build_networks(FeatureSpec(), seed=0)
    s1 = behaviour_clone(*a, FeatureSpec(), cfg, cfg.model(), np.random.default_rng(0))
    assert os.path.isfile(cache)
    torch.manual_seed(0)
    b = build_networks(FeatureSpec(), seed=0)
    s2 = behaviour_clone(*b, FeatureSpec(), cfg, cfg.model(), np.random.default_rng(0))
    assert s1 == s2  # same labels from the file, same fit
    other = dataclasses.replace(cfg, bc_teacher="fifo")
    with pytest.raises(ConfigError, match="bc_cache"):
        behaviour_clone(*build_networks(FeatureSpec(), seed=0), FeatureSpec(), other, other.model(),
                        np.random.default_rng(0))


def test_student_rollout_teacher_scores_the_students_own_pairs():
    cfg = TrainConfig(**SMALL, bc_teacher="rollout", bc_episodes=1, teacher_base="student", teacher_horizon=3,
                      bc_soft_tau=5.0)
    spec = FeatureSpec()
    teacher, pol, nets, env, obs = _teacher_over_a_student(cfg, spec)
    for _ in range(5):
        slot, robot = teacher.decide(obs)
        cands, costs = teacher.last
        feasible = [s for s in range(len(obs.task_mask)) if obs.task_mask[s] and obs.elig[s].any()]
        assert sorted(c[0] for c in cands) == feasible and cands[0][0] == pol.choose_task(obs)
        assert all(r == pol.choose_robot(obs, s) for s, r in cands)
        assert (slot, robot) == cands[int(np.argmin(costs))]
        obs, _, _ = env.step(slot, robot)
