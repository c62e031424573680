"""The next-tasks look-ahead observation extension (feature layout "next", issue 12 part 3).

Exact feature values on a hand-made state (docs/model.md, features.py docstring: gain(i, j) of
sending robot j to task i over the next NEXT_K tasks behind the LA), the truncation to NEXT_K,
the empty buffer, the refusal of an observation without the buffer, and widening a "rel"
checkpoint's nets to "next" (exactly the same decisions).
"""
import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from conftest import two_task_observation, widen_and_check  # noqa: E402

from mrta_ros.core.config import ModelConfig  # noqa: E402
from mrta_ros.core.rl.features import NEXT_K, FeatureSpec, executor_inputs, planner_inputs  # noqa: E402
from mrta_ros.core.rl.networks import build_networks  # noqa: E402

CFG = ModelConfig()
NEXT = FeatureSpec(layout="next", time_scale_s=20.0)
REL = FeatureSpec(layout="rel", time_scale_s=20.0)
D = 12 * math.sqrt(2)  # floor diagonal of the hand-made state
S10, S18 = math.sqrt(10), math.sqrt(18)


hand_obs = two_task_observation  # conftest: the hand-made state both extensions are checked on


def next_task_cols(obs):
    x = planner_inputs(obs, NEXT).task_feats
    k = NEXT.task_names.index("next_gain")
    return x[:, k:k + 2].astype(np.float64)


def next_robot_col(obs, slot):
    return executor_inputs(obs, slot, NEXT).robot_feats[:, -1].astype(np.float64)


# behind: C (0, 3) -> (6, 0) and E (3, 2) -> (0, 0)
CE = [[0, 3, 6, 0], [3, 2, 0, 0]]


def test_names_extend_rel():
    n = len(REL.task_names)
    assert NEXT.task_names[:n] == REL.task_names
    assert NEXT.task_names[n:] == ("next_gain", "next_near")
    assert NEXT.executor_robot_names[len(REL.executor_robot_names):] == ("next_gain",)
    assert NEXT.executor_robot_names[:len(REL.executor_robot_names)] == REL.executor_robot_names
    assert NEXT.robot_names == REL.robot_names


def test_next_features_exactly_on_a_hand_made_state():
    obs = hand_obs(CE)
    # nearest-robot distances now: C: robot 0 (0, 1) 2, robot 1 (3, 0) sqrt18 -> m_C = 2;
    #                              E: robot 0 sqrt10, robot 1 2 -> m_E = 2
    # A to robot 0 (ends at (0, 2)): C min(sqrt18, |(0,2)-(0,3)| 1) = 1, E min(2, 3) = 2 -> gain 1 / (K D)
    # B to robot 0 (ends at (3, 0)): C min(sqrt18, sqrt18), E min(2, 2) -> gain (2 - sqrt18) / (K D)
    # next_near: A's destination to C 1, E 3 -> 1; B's to C sqrt18, E 2 -> 2
    want = np.array([[1 / (NEXT_K * D), 1 / D], [(2 - S18) / (NEXT_K * D), 2 / D], [1 / (NEXT_K * D), 1 / D]])
    np.testing.assert_allclose(next_task_cols(obs), want, rtol=1e-6, atol=1e-7)
    # executor, task B: robot 0 as above; robot 1 (ends at (3, 0)): C min(2, sqrt18) 2, E min(sqrt10, 2) 2 -> 0
    np.testing.assert_allclose(next_robot_col(obs, 1), [(2 - S18) / (NEXT_K * D), 0.0], rtol=1e-6, atol=1e-7)
    # task A: robot 1 (ends at (0, 2)): C min(2, 1) 1, E min(sqrt10, 3) 3 -> (1 + (2 - 3)) = 0
    np.testing.assert_allclose(next_robot_col(obs, 0), [1 / (NEXT_K * D), 0.0], rtol=1e-6, atol=1e-7)
    # the rel columns are those of layout rel
    n = REL.task_dim
    np.testing.assert_array_equal(planner_inputs(obs, NEXT).task_feats[:, :n], planner_inputs(obs, REL).task_feats)


def test_an_inactive_robot_is_nobodys_nearest():
    obs = hand_obs(CE)
    obs.robot_active = np.array([True, False])
    # m: C 2, E sqrt10 (robot 0 only); A to robot 0: C min(D, 1) 1, E min(D, 3) 3
    # -> gain (1 + (sqrt10 - 3)) / (K D)
    g = next_task_cols(obs)[0, 0]
    assert g == pytest.approx((1 + S10 - 3) / (NEXT_K * D), rel=1e-6)


def test_only_the_first_next_k_tasks_count_and_an_empty_buffer():
    far = [[11, 11, 11, 11]] * (NEXT_K - 2)
    near_a = [[0, 2.5, 0, 2.5]]  # right at A's destination: would change A's gain and next_near
    a = hand_obs(CE + far)
    b = hand_obs(CE + far + near_a * 3)
    np.testing.assert_array_equal(next_task_cols(a), next_task_cols(b))
    np.testing.assert_array_equal(next_robot_col(a, 0), next_robot_col(b, 0))
    c = hand_obs(near_a + CE + far)
    assert next_task_cols(c)[0, 1] == pytest.approx(0.5 / D, rel=1e-6)
    empty = hand_obs(np.zeros((0, 4)))
    np.testing.assert_allclose(next_task_cols(empty), [[0.0, 1.0]] * 3)
    np.testing.assert_allclose(next_robot_col(empty, 1), [0.0, 0.0])


def test_layout_next_refuses_an_observation_without_the_buffer():
    obs = hand_obs(None)
    with pytest.raises(ValueError, match="lookahead_buffer"):
        planner_inputs(obs, NEXT)
    with pytest.raises(ValueError, match="lookahead_buffer"):
        executor_inputs(obs, 0, NEXT)


def test_widened_nets_decide_exactly_as_the_original():
    seen = widen_and_check(NEXT, net_seed=4, dist="gaussian", scenario_seed=9)[0]
    nonzero = sum(bool(np.any(pn.task_feats[:, REL.task_dim] != 0)) for pn in seen)
    assert nonzero > 5  # the new inputs were not all zero, and still nothing changed


def test_the_dispatcher_sends_the_buffer_to_a_next_checkpoint(tmp_path):
    from mrta_ros.core.rl.checkpoint import save_checkpoint
    from mrta_ros.launch.dispatcher import _needs_buffer

    for spec, want in ((NEXT, True), (REL, False)):
        p, e = build_networks(spec, seed=0)
        path = str(tmp_path / f"{spec.layout}.pt")
        save_checkpoint(path, planner=p, executor=e, feature_spec=spec, config={}, meta={})
        assert _needs_buffer("mrtagent", path) is want
