"""The timed look-ahead observation extension (feature layout "nextt", issue 12 part 3, session 9).

Exact feature values on a hand-made state (docs/model.md, features.py docstring: J(i, j) = the
pair's cost plus BFO's over the other LA tasks and the first NEXT_K tasks behind, on the compiled
kinematic engine started from the observation; the pair's delivery time), the truncation to
NEXT_K, the refusal of an observation without the buffer or the engine's inputs, and widening a
"rel" checkpoint's nets to "nextt" (exactly the same decisions).
"""
import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from conftest import two_task_observation, widen_and_check  # noqa: E402

from mrta_ros.core.rl.features import NEXT_K, FeatureSpec, continuation_costs, executor_inputs, planner_inputs  # noqa: E402
from mrta_ros.core.rl.networks import build_networks  # noqa: E402
from mrta_ros.core.scenario import generate_scenario  # noqa: E402

T = 20.0
NEXTT = FeatureSpec(layout="nextt", time_scale_s=T)
REL = FeatureSpec(layout="rel", time_scale_s=T)
S18 = math.sqrt(18)
C = [[0, 3, 6, 0]]  # behind the LA: task C (0, 3) -> (6, 0)


def task_cols(obs):
    k = NEXTT.task_names.index("cont_regret")
    return planner_inputs(obs, NEXTT).task_feats[:, k:k + 2].astype(np.float64)


def test_names_extend_rel():
    n = len(REL.task_names)
    assert NEXTT.task_names[:n] == REL.task_names
    assert NEXTT.task_names[n:] == ("cont_regret", "cont_done")
    assert NEXTT.executor_robot_names == REL.executor_robot_names  # the executor reads rel's robot features


# The hand-made state (conftest.two_task_observation): now 10, L 3, v 1, a 1 (t(d) = d + 1 for d >= 1),
# alpha 1, no service times. A (0,0)->(0,2), LA entry 2; B (3,4)->(3,0), entry 6; robot 0 at (0,1)
# free at 8, robot 1 at (3,0) free at 15. C enters the LA at 10, when the pair is committed.
#
# J(A, r0): A: d1 1, exec 10, cost 1 + (10 - 2) = 9; r0 delivers at 10 + 2 + 3 = 15 at (0, 2).
#   No robot idle before 15. At 15: C by r0 (0,2)->(0,3) pick-up 17 (B: r0 19.61, r1 20; C: r1 20.24)
#   cost 1 + (15 - 10) = 6, r0 free at 17 + t(sqrt45); then B by r1 at 20: cost 4 + (15 - 6) = 13.  J = 28.
# J(B, r0): B: d1 sqrt18, cost sqrt18 + 4; r0 delivers at 10 + (sqrt18 + 1) + 5 = 20.24 at (3, 0).
#   At 15: A by r1 (pick-up 19; r0 24.24; C: r1 20.24, r0 25.49) cost 3 + 13 = 16, r1 free at 22 at
#   (0, 2); at 20.24 (r0 idle): C by r1 (22 + 2 = 24 < r0 25.49) exec 22, cost 1 + 12 = 13.
#   J = sqrt18 + 33.
# J(B, r1): exec 15 > now (an unstarted commitment until 15), cost 4 + 9 = 13, delivers at 25.
#   At 10 r0 is idle: A by r0 (pick-up 12; C 13) cost 9, r0 free at 15 at (0, 2); at 15 r1's
#   commitment has started: C by r0 (pick-up 17; r1 30.24) cost 6.  J = 28.
J_A0, J_B0, J_B1 = 28.0, S18 + 33.0, 28.0


def test_continuation_costs_exactly_on_a_hand_made_state():
    obs = two_task_observation(C)
    np.testing.assert_allclose(continuation_costs(obs, [0, 1, 1], [0, 0, 1]), [J_A0, J_B0, J_B1], rtol=1e-12)


def test_nextt_features_exactly_on_a_hand_made_state():
    obs = two_task_observation(C)
    # planner: b_A = b_B = robot 0 (pick-ups 12 and 15.24); slot 2 repeats A and is masked (clip)
    # cont_done: A by r0 delivered at 15, B by r0 at 10 + sqrt18 + 1 + 5
    want = np.array([[0.0, 5 / T], [(J_B0 - J_A0) / T, (S18 + 6) / T], [NEXTT.clip, 5 / T]])
    np.testing.assert_allclose(task_cols(obs), want, rtol=1e-6, atol=1e-6)
    # the executor's robot features are rel's; its chosen-task features are the planner's row
    for slot in (0, 1):
        x = executor_inputs(obs, slot, NEXTT)
        np.testing.assert_array_equal(x.robot_feats, executor_inputs(obs, slot, REL).robot_feats)
        np.testing.assert_array_equal(x.chosen_task_feat, planner_inputs(obs, NEXTT).task_feats[slot])
    n = REL.task_dim
    np.testing.assert_array_equal(planner_inputs(obs, NEXTT).task_feats[:, :n], planner_inputs(obs, REL).task_feats)


def test_the_engine_state_is_snapshot_view_of_the_observations_window():
    """features._cont_snapshot builds the engine arrays directly, for speed: they must be exactly
    engine.snapshot_view of cont_view (the documented window) at its open epoch, on the states of
    an episode with charging and unstarted commitments."""
    from mrta_ros.core.config import ModelConfig
    from mrta_ros.core.env import DispatchEnv
    from mrta_ros.core.plan import engine as E
    from mrta_ros.core.policies import BFOPolicy
    from mrta_ros.core.rl import features as F

    cfg = ModelConfig(battery_capacity_m=400.0)  # small battery: charging stops within 120 tasks
    env = DispatchEnv(generate_scenario(dist="uniform", n_tasks=120, n_robots=4, seed=3), cfg)
    obs, bfo, pending, n = env.reset(), BFOPolicy(), 0, 0
    while obs is not None:
        got = F._cont_snapshot(obs)
        want = E.snapshot_view(F.cont_view(obs), obs.cfg)
        want.advance()
        for name in E.Snapshot.__slots__:
            a, b = getattr(got, name), getattr(want, name)
            if isinstance(a, np.ndarray):
                assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), name
            else:
                assert a == b, name
        pending += int(obs.n_pending.sum() > 0)
        n += 1
        slot = bfo.choose_task(obs)
        obs, _, _ = env.step(slot, bfo.choose_robot(obs, slot))
    assert env.summary()["charges"] > 0 and pending > 0 and n == 120


def test_only_the_first_next_k_tasks_count():
    far = [[11, 11, 11, 11]] * (NEXT_K - 1)
    near = [[0, 2.5, 0, 2.5]]
    a = two_task_observation(C + far)
    b = two_task_observation(C + far + near * 3)
    np.testing.assert_array_equal(task_cols(a), task_cols(b))
    assert not np.array_equal(task_cols(a), task_cols(two_task_observation(near + C + far)))


def test_layout_nextt_refuses_an_observation_without_the_buffer_or_the_engine_inputs():
    with pytest.raises(ValueError, match="lookahead_buffer"):
        planner_inputs(two_task_observation(None), NEXTT)
    obs = two_task_observation(C)
    obs.v_max = None
    with pytest.raises(ValueError, match="v_max"):
        planner_inputs(obs, NEXTT)


def test_widened_nets_decide_exactly_as_the_original():
    seen = widen_and_check(NEXTT, net_seed=4, dist="gaussian", scenario_seed=9)[0]
    k = NEXTT.task_names.index("cont_regret")
    assert sum(bool(np.any((pn.task_feats[:, k] != 0) & pn.task_mask)) for pn in seen) > 5  # inputs not all zero


def test_the_dispatcher_sends_the_buffer_to_a_nextt_checkpoint(tmp_path):
    from mrta_ros.core.rl.checkpoint import save_checkpoint
    from mrta_ros.launch.dispatcher import _needs_buffer

    p, e = build_networks(NEXTT, seed=0)
    path = str(tmp_path / "nextt.pt")
    save_checkpoint(path, planner=p, executor=e, feature_spec=NEXTT, config={}, meta={})
    assert _needs_buffer("mrtagent", path) is True


def test_a_lookahead_with_only_the_next_k_behind_gives_the_same_features():
    """lookahead_behind_max = NEXT_K (what the dispatcher sets for a nextt checkpoint): the
    record carries at most NEXT_K tasks behind the LA, and the planner and executor inputs the
    nodes rebuild from it equal those of the whole buffer, to the bit, at every epoch."""
    from mrta_msgs_py.records import decode, encode
    from mrta_ros.core.config import load_model_config
    from mrta_ros.core.env import DispatchEnv
    from mrta_ros.protocol.codec import lookahead_record, observation_from_lookahead

    cfg = load_model_config()
    sc = generate_scenario(dist="gaussian", n_tasks=60, n_robots=3, seed=5)
    env = DispatchEnv(sc, cfg)
    obs, cut = env.reset(), 0
    while obs is not None:
        full, short = (observation_from_lookahead(decode("lookahead", encode("lookahead", lookahead_record(
            env, obs, epoch=1, plan_view=True, behind_max=m))), cfg) for m in (0, NEXT_K))
        assert len(short.behind) == min(NEXT_K, len(full.behind))
        cut += len(full.behind) > NEXT_K
        slot = int(np.flatnonzero(obs.task_mask)[0])
        for a, b in ((planner_inputs(full, NEXTT), planner_inputs(short, NEXTT)),
                     (executor_inputs(full, slot, NEXTT), executor_inputs(short, slot, NEXTT))):
            for x, y in zip(a, b, strict=True):
                np.testing.assert_array_equal(x, y)
        obs, _, _ = env.step(slot, int(np.flatnonzero(obs.elig[slot])[0]))
    assert cut > 10  # the buffer did grow past the LA and the next K


def test_behind_read_covers_every_behind_layout_and_the_dispatcher_uses_it(tmp_path):
    from mrta_ros.core.rl.checkpoint import save_checkpoint
    from mrta_ros.core.rl.features import BEHIND_LAYOUTS, BEHIND_READ
    from mrta_ros.launch.dispatcher import _behind_max

    assert set(BEHIND_READ) == set(BEHIND_LAYOUTS)
    for layout, want in (("nextt", NEXT_K), ("next", NEXT_K), ("buf", 0), ("rel", 0)):
        spec = FeatureSpec(layout=layout, time_scale_s=T)
        p, e = build_networks(spec, seed=0)
        path = str(tmp_path / f"{layout}.pt")
        save_checkpoint(path, planner=p, executor=e, feature_spec=spec, config={}, meta={})
        assert _behind_max("mrtagent", path) == want, layout
    assert _behind_max("plan", "") == 0 and _behind_max("bfo", "") == 0
    assert _behind_max("mrtagent", "") == NEXT_K  # the shipped default is a nextt checkpoint
