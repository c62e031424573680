"""The buffer-summary observation extension (feature layout "buf", issue 12 part 3).

Exact feature values on a hand-made state, where the tasks behind the LA come from (the env,
the lookahead record), widening a checkpoint's nets to the new layout (exactly the same
decisions), and the fine-tuning options (critic warm-up, linear learning-rate decay).
"""
import dataclasses
import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from conftest import two_task_observation, widen_and_check  # noqa: E402

from mrta_ros.core.config import ConfigError, ModelConfig  # noqa: E402
from mrta_ros.core.env import DispatchEnv  # noqa: E402
from mrta_ros.core.evaluate import run_episode  # noqa: E402
from mrta_ros.core.rl.checkpoint import load_checkpoint  # noqa: E402
from mrta_ros.core.rl.features import FeatureSpec, executor_inputs, planner_inputs  # noqa: E402
from mrta_ros.core.rl.networks import MRTAgentPolicy  # noqa: E402
from mrta_ros.core.rl.train import TrainConfig, policy_lr, train, widen_networks  # noqa: E402
from mrta_ros.core.scenario import generate_scenario  # noqa: E402

CFG = ModelConfig()
BUF = FeatureSpec(layout="buf", time_scale_s=20.0)
REL = FeatureSpec(layout="rel", time_scale_s=20.0)
D = 12 * math.sqrt(2)  # floor diagonal of the hand-made state


hand_obs = two_task_observation  # conftest: the hand-made state both extensions are checked on


def buf_task_cols(obs):
    x = planner_inputs(obs, BUF).task_feats
    k = BUF.task_names.index("buf_chain")
    return x[:, k:k + 4].astype(np.float64)


def test_names_extend_rel():
    n = len(REL.task_names)
    assert BUF.task_names[:n] == REL.task_names
    assert BUF.task_names[n:] == ("buf_chain", "buf_isolation", "buf_near_dest", "buf_load")
    assert BUF.executor_robot_names[len(REL.executor_robot_names):] == ("buf_robot_near", "buf_robot_share")
    assert BUF.robot_names == REL.robot_names


def test_buffer_summary_exactly_on_a_hand_made_state():
    # behind: C (0, 3) -> (6, 0) and E (3, 2) -> (0, 0)
    obs = hand_obs([[0, 3, 6, 0], [3, 2, 0, 0]])
    f = buf_task_cols(obs)
    # chain: A's destination (0, 2) to the origins of B (3, 4) sqrt13, C (0, 3) 1, E (3, 2) 3 -> 1
    #        B's destination (3, 0) to A (0, 0) 3, C sqrt18, E 2 -> 2
    # isolation: A's origin (0, 0) to the destinations of B (3, 0) 3, C (6, 0) 6, E (0, 0) 0 -> 0
    #            B's origin (3, 4) to A (0, 2) sqrt13, C 5, E 5 -> sqrt13
    # near: behind origins within 0.1 D = 1.70 m of the destination: A: C (1 m) -> 1/2; B: none
    # load: M / (10 N) = 2 / 20
    want = np.array([[1 / D, 0.0, 0.5, 0.1], [2 / D, math.sqrt(13) / D, 0.0, 0.1], [1 / D, 0.0, 0.5, 0.1]])
    np.testing.assert_allclose(f, want, rtol=1e-6, atol=1e-7)
    # executor: robot (0, 1) to C 2, to E sqrt10 -> 2; robot (3, 0) to C sqrt18, to E 2 -> 2;
    # nearest robot of C is robot 0, of E robot 1 -> shares 1/2, 1/2
    r = executor_inputs(obs, 1, BUF).robot_feats[:, -2:].astype(np.float64)
    np.testing.assert_allclose(r, [[2 / D, 0.5], [2 / D, 0.5]], rtol=1e-6)
    obs.robot_active = np.array([True, False])  # an inactive robot is nobody's nearest
    r = executor_inputs(obs, 0, BUF).robot_feats[:, -2:].astype(np.float64)
    np.testing.assert_allclose(r, [[2 / D, 1.0], [2 / D, 0.0]], rtol=1e-6)


def test_buffer_summary_with_nothing_behind():
    obs = hand_obs(np.zeros((0, 4)))
    f = buf_task_cols(obs)
    # only the other LA task counts: A -> B's origin sqrt13, B -> A's origin 3; isolation A -> B's
    # destination (3, 0) 3, B -> A's destination (0, 2) sqrt13; nothing near; load 0
    np.testing.assert_allclose(f[:2], [[math.sqrt(13) / D, 3 / D, 0, 0], [3 / D, math.sqrt(13) / D, 0, 0]],
                               rtol=1e-6)
    r = executor_inputs(obs, 0, BUF).robot_feats[:, -2:]
    np.testing.assert_allclose(r, [[1.0, 0.0], [1.0, 0.0]])  # no behind task: D / D and no share


def test_layout_buf_refuses_an_observation_without_the_buffer():
    obs = hand_obs(None)
    assert obs.behind is None
    with pytest.raises(ValueError, match="lookahead_buffer"):
        planner_inputs(obs, BUF)
    with pytest.raises(ValueError, match="lookahead_buffer"):
        executor_inputs(obs, 0, BUF)
    planner_inputs(obs, REL)  # the other layouts never read it
    obs.behind = np.zeros((2, 3))
    with pytest.raises(ValueError, match=r"obs.behind must have shape \(M, 4\)"):
        planner_inputs(obs, BUF)


def test_env_and_lookahead_carry_the_buffer_behind_the_la():
    from mrta_msgs_py.records import decode, encode
    from mrta_ros.protocol.codec import lookahead_record, observation_from_lookahead

    sc = generate_scenario(dist="gaussian", n_tasks=60, n_robots=3, seed=5)
    env = DispatchEnv(sc, CFG)
    obs, seen = env.reset(), 0
    while obs is not None:
        rest = env.buffer[CFG.la_length:]
        want = np.concatenate([sc.task_origin[rest], sc.task_dest[rest]], axis=1).reshape(-1, 4)
        np.testing.assert_array_equal(obs.behind, want)
        seen += len(rest) > 0
        rec = decode("lookahead", encode("lookahead", lookahead_record(env, obs, epoch=1, plan_view=True)))
        np.testing.assert_array_equal(observation_from_lookahead(rec, CFG).behind, want)
        plain = decode("lookahead", encode("lookahead", lookahead_record(env, obs, epoch=1)))
        assert observation_from_lookahead(plain, CFG).behind is None
        obs, _, _ = env.step(0, int(np.flatnonzero(obs.elig[0])[0]))
    assert seen > 10  # the buffer did grow past the LA


def test_widened_nets_decide_exactly_as_the_original():
    _, (planner, executor), (p2, e2), spec, sc = widen_and_check(BUF, net_seed=3, dist="uniform", scenario_seed=8)
    same = [run_episode(sc, MRTAgentPolicy(n, x, s))["cost"] for n, x, s in ((planner, executor, REL), (p2, e2, spec))]
    assert same[0] == same[1]
    with pytest.raises(ValueError, match="cannot widen layout 'rel' to 'pair3'"):
        widen_networks(planner, executor, REL, "pair3")


def test_fine_tuning_options(tmp_path):
    with pytest.raises(ConfigError, match="init_layout"):
        TrainConfig(init_layout="buf")
    with pytest.raises(ConfigError, match="critic_warmup_updates needs critic: separate"):
        TrainConfig(critic_warmup_updates=2)
    small = dict(n_tasks=30, n_robots=3, val_episodes=0, progress=False)
    base = train(TrainConfig(n_blocks=1, block_episodes=1, layout="rel", **small), str(tmp_path / "base"))
    cfg = TrainConfig(n_blocks=2, block_episodes=2, init_checkpoint=base, init_layout="buf", first_agent="planner",
                      critic="separate", critic_warmup_updates=2, reward="increment", **small)
    out = train(cfg, str(tmp_path / "ft"))
    p0, e0, _, _, _ = load_checkpoint(base)
    p1, e1, spec, conf, meta = load_checkpoint(out)
    assert spec.layout == "buf" and conf["train"]["init_layout"] == "buf"
    wp, we, _ = widen_networks(p0, e0, load_checkpoint(base)[2], "buf")
    # the planner's two updates and the executor's two were critic-only: the policies did not move
    for a, b in ((wp, p1), (we, e1)):
        for (k, v), (_, w) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
            assert torch.equal(v, w), k
    critic = torch.load(str(tmp_path / "ft" / "critic-planner.pt"))
    from mrta_ros.core.rl.critic import build_critics

    fresh = build_critics(spec, cfg.critic_embed, cfg.critic_hidden, cfg.seed)["planner"].state_dict()
    assert any(not torch.equal(critic[k], fresh[k]) for k in fresh)  # while the critic learned
    out2 = train(dataclasses.replace(cfg, n_blocks=1, critic_warmup_updates=1), str(tmp_path / "ft2"))
    p2 = load_checkpoint(out2)[0]
    assert any(not torch.equal(v, w) for v, w in zip(wp.state_dict().values(), p2.state_dict().values(),
                                                      strict=True))  # after the warm-up the policy learns



def test_policy_lr_warmup_then_linear_decay(tmp_path):
    cfg = TrainConfig(lr=1e-4, lr_decay=True, critic="separate", critic_warmup_updates=2)
    # 6 updates: 2 critic-only, then lr (1 - j / 4) for j = 0..3
    assert [policy_lr(cfg, k, 6) for k in range(6)] == pytest.approx([0.0, 0.0, 1e-4, 0.75e-4, 0.5e-4, 0.25e-4],
                                                                     abs=1e-18)
    assert [policy_lr(dataclasses.replace(cfg, lr_decay=False), k, 6) for k in range(6)] == [0.0, 0.0] + [1e-4] * 4
    assert [policy_lr(TrainConfig(lr=2e-4, lr_decay=True), k, 2) for k in range(2)] == [2e-4, 1e-4]
    # the rates the run used are logged per update: 2 updates per block (3 episodes, 2 per update: ceil),
    # executor only for 2 blocks = 4 updates, the first one critic-only
    small = dict(n_tasks=30, n_robots=3, val_episodes=0, progress=False)
    base = train(TrainConfig(n_blocks=1, block_episodes=1, layout="rel", **small), str(tmp_path / "base"))
    out = tmp_path / "ft"
    train(TrainConfig(n_blocks=2, block_episodes=3, episodes_per_update=2, init_checkpoint=base,
                      train_agents="executor", critic="separate", critic_warmup_updates=1, reward="increment",
                      lr=3e-4, lr_decay=True, **small), str(out))
    import csv

    with open(out / "log.csv", encoding="utf-8") as f:
        rates = [float(r["charts/learning_rate"]) for r in csv.DictReader(f)]
    # episodes 0,1 | 2 | 3,4 | 5  ->  updates 0 | 1 | 2 | 3
    assert rates == pytest.approx([0.0, 0.0, 3e-4, 2e-4, 2e-4, 1e-4], abs=1e-15)
