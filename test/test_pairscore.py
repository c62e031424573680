"""The pair-score rule (mrta_ros/core/rl/pairscore.py): exact features, BFO at w = 0, the search."""
import math
from types import SimpleNamespace

import numpy as np
import pytest

from mrta_ros.core.config import ConfigError
from mrta_ros.core.evaluate import run_episode
from mrta_ros.core.policies import BFOPolicy
from mrta_ros.core.rl.pairscore import (
    CEM_SEED_BASE,
    FEATURES,
    CEMConfig,
    PairScorePolicy,
    cem_search,
    chain_distance,
    pair_features,
)
from mrta_ros.core.rl.train import TrainConfig, make_teacher
from mrta_ros.core.scenario import generate_scenario


def small_obs():
    # 3 slots (the third a padded copy of slot 0), 3 robots
    tasks = np.array([[0.0, 0.0, 10.0, 0.0, 10.0, 5.0],
                      [13.0, 4.0, 20.0, 20.0, 17.5, 2.0],
                      [0.0, 0.0, 10.0, 0.0, 10.0, 5.0]])
    return SimpleNamespace(
        now=100.0, la_tasks=np.array([7, 8, 7]), tasks=tasks, task_real=np.array([True, True, False]),
        task_mask=np.array([True, True, False]),
        robots=np.array([[1.0, 1.0, 0.0, 1.0], [5.0, 5.0, 12.0, 1.0], [9.0, 9.0, 3.0, 1.0]]),
        elig=np.array([[True, True, True], [True, False, True], [True, True, True]]),
        pickup_s=np.array([[4.0, 20.0, 10.0], [12.0, 30.0, 8.0], [4.0, 20.0, 10.0]]),
        trto_m=np.array([[1.4, 7.1, 12.7], [12.4, 8.0, 6.4], [1.4, 7.1, 12.7]]),
        ttgt_s=np.zeros((3, 3)), floor=np.array([64.0, 64.0]))


def test_pair_features_exact():
    obs = small_obs()
    F, mask = pair_features(obs)
    assert F.shape == (3, 3, len(FEATURES)) and FEATURES[0] == "trto"
    np.testing.assert_array_equal(mask, [[True, True, True], [True, False, True], [False, False, False]])
    np.testing.assert_allclose(F[..., 0], obs.trto_m)
    np.testing.assert_allclose(F[0, :, 1], [0.0, 12.0, 3.0])           # delay = time until free
    np.testing.assert_allclose(F[:, 0, 2], [5.0, 2.0, 5.0])            # wait
    np.testing.assert_allclose(F[:2, 0, 3], [10.0 - 4.0, 12.0 - 8.0])  # regret: 2nd - 1st eligible pick-up
    np.testing.assert_allclose(F[:, 0, 4], [10.0, 17.5, 10.0])         # od
    # chain: slot 0's destination (10, 0) to slot 1's origin (13, 4) = 5; slot 1's (20, 20) to (0, 0)
    np.testing.assert_allclose(chain_distance(obs), [5.0, math.hypot(20, 20), 5.0])
    np.testing.assert_allclose(F[0, :, 5], 5.0)


def test_pairscore_choice_and_weights():
    obs = small_obs()
    assert PairScorePolicy([0] * 6).choose_task(obs) == 0          # BFO: slot 0, robot 0 (4 s)
    # a large regret weight prefers... slot 0 (regret 6 > 4) still; a heavy distance weight moves to slot 1
    pol = PairScorePolicy([10.0, 0, 0, 0, 0, 0])                       # s = pickup + 10 trto
    s = pol.scores(obs)
    assert np.isinf(s[1, 1]) and np.isinf(s[2]).all()
    assert pol.choose_task(obs) == 0 and pol.choose_robot(obs, 0) == 0
    pol = PairScorePolicy([0, 0, 0, 0, 0, 1.0])                        # s = pickup + chain
    assert pol.choose_task(obs) == 0
    pol = PairScorePolicy([0, 0, 5.0, 0, 0, 0])                        # s = pickup + 5 wait: slot 1 (waited less)
    assert pol.choose_task(obs) == 1 and pol.choose_robot(obs, 1) == 2
    assert pol.choose_robot(obs, 0) == 0                               # a slot it did not choose: its best robot
    for bad in ([0] * 5, [0, 0, 0, 0, 0, float("nan")], ["1"] * 6, [True] * 6, "abcdef", 5):
        with pytest.raises(ValueError, match="pair-score weights must be 6 finite numbers"):
            PairScorePolicy(bad)


def test_pairscore_zero_weights_is_bfo():
    sc = generate_scenario(dist="gaussian", n_tasks=120, n_robots=4, seed=11)
    a, b = run_episode(sc, BFOPolicy()), run_episode(sc, PairScorePolicy([0.0] * 6))
    assert a["assignments"] == b["assignments"] and a["cost"] == b["cost"]


@pytest.mark.slow
def test_cem_search_small_and_deterministic():
    cfg = CEMConfig(n_tasks=40, n_robots=3, n_scenarios=2, generations=2, popsize=4, elite=2, seed=1)
    rows = []
    r1 = cem_search(cfg, progress=rows.append)
    r2 = cem_search(cfg)
    assert r1["weights"] == r2["weights"] and len(r1["history"]) == 2 == len(rows)
    assert r1["features"] == list(FEATURES) and np.isfinite(r1["cost"]) and r1["bfo_cost"] > 0
    # generation 0 redone by hand: the same draws (seeded), each scored by run_episode on the
    # same training scenarios; best, median and the elite mean must be those numbers
    scenarios = [generate_scenario(dist="gaussian", n_tasks=40, n_robots=3, seed=CEM_SEED_BASE + 10_000 + k)
                 for k in range(2)]

    def cost_of(policy):
        return sum(run_episode(sc, policy)["cost"] for sc in scenarios) / 2

    draws = 0.5 * np.random.default_rng(1).standard_normal((4, len(FEATURES)))
    costs = [cost_of(PairScorePolicy(w)) for w in draws]
    h0 = r1["history"][0]
    assert h0["best_cost"] == pytest.approx(min(costs), rel=1e-12)
    assert h0["median_cost"] == pytest.approx(sorted(costs)[1] / 2 + sorted(costs)[2] / 2, rel=1e-12)
    elite = [draws[i] for i in sorted(range(4), key=lambda i: costs[i])[:2]]
    np.testing.assert_allclose(h0["mean_weights"], (elite[0] + elite[1]) / 2, rtol=1e-12)
    assert r1["bfo_cost"] == pytest.approx(cost_of(BFOPolicy()), rel=1e-12)
    assert r1["cost"] == pytest.approx(cost_of(PairScorePolicy(r1["weights"])), rel=1e-12)
    with pytest.raises(ValueError, match="elite"):
        CEMConfig(popsize=2, elite=3)


def test_train_config_pairscore_teacher():
    cfg = TrainConfig(bc_teacher="pairscore", bc_episodes=1, pairscore_weights=[0.1, 1, -0.5, -0.5, 0, 0])
    assert cfg.pairscore_weights == (0.1, 1.0, -0.5, -0.5, 0.0, 0.0)
    assert isinstance(make_teacher(cfg), PairScorePolicy)
    with pytest.raises(ConfigError, match="pairscore_weights"):
        TrainConfig(bc_teacher="pairscore", bc_episodes=1, pairscore_weights=[1.0, 2.0])


def test_load_pairscore_errors(tmp_path):
    from mrta_ros.core.registry import make_policy
    from mrta_ros.core.rl.pairscore import save_result

    path = save_result({"weights": [0.0] * 6, "features": list(FEATURES)}, str(tmp_path / "run"))
    assert isinstance(make_policy("pairscore", checkpoint=path), PairScorePolicy)
    with pytest.raises(ValueError, match="needs its weights"):
        make_policy("pairscore")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="is not JSON"):
        make_policy("pairscore", checkpoint=str(bad))
    bad.write_text('{"weights": [0, 0, 0, 0, 0, 0], "features": ["a"]}')
    with pytest.raises(ValueError, match="is for features"):
        make_policy("pairscore", checkpoint=str(bad))
    with pytest.raises(ValueError, match="No such file"):
        make_policy("pairscore", checkpoint=str(tmp_path / "missing.json"))
