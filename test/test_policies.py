"""The baselines' decision rules on hand-made observations, where each rule's answer is known:
FIFO with a masked first slot and ties, BFO with an ineligible but nearer robot, matching
with a commit rule that matters (earliest vs cheapest matched pair), its robot for a
matched slot it did not commit, for an unmatched slot, and an infeasible pair that is
cheaper than the only feasible one."""
from types import SimpleNamespace

import numpy as np
import pytest

from mrta_ros.core.policies import BFOPolicy, FIFOPolicy, MatchingPolicy


def obs(task_mask, elig, pickup_at, trto=None, ttgt=None, la_entry=None, alpha=1.0):
    elig = np.array(elig, dtype=bool)
    L, N = elig.shape
    return SimpleNamespace(
        task_mask=np.array(task_mask, dtype=bool), elig=elig, pickup_at=np.array(pickup_at, dtype=float),
        trto_m=np.zeros((L, N)) if trto is None else np.array(trto, dtype=float),
        ttgt_s=np.zeros((L, N)) if ttgt is None else np.array(ttgt, dtype=float),
        la_entry=np.zeros(L) if la_entry is None else np.array(la_entry, dtype=float),
        alpha=alpha, n_robots=N, n_slots=L)


def test_fifo_skips_a_masked_first_slot_and_breaks_ties_by_position():
    o = obs([False, True, True], [[False, False], [True, True], [True, False]], [[1, 1], [9, 4], [2, 3]],
            la_entry=[0.0, 5.0, 3.0])
    assert FIFOPolicy().choose_task(o) == 2  # entered at 3 s; slot 0 (0 s) has no robot
    assert FIFOPolicy().choose_robot(o, 2) == 0  # the only eligible one, though not the nearest
    o.la_entry = np.array([0.0, 3.0, 3.0])
    assert FIFOPolicy().choose_task(o) == 1
    assert FIFOPolicy().choose_robot(o, 1) == 1  # earliest pick-up (4 < 9)


def test_bfo_counts_only_eligible_pairs():
    # the earliest pick-up overall is slot 0 / robot 1 (1 s), but robot 1 is not eligible for it
    o = obs([True, True], [[True, False], [True, True]], [[10, 1], [5, 6]])
    assert BFOPolicy().choose_task(o) == 1 and BFOPolicy().choose_robot(o, 1) == 0
    # ties: the earlier slot, then the lower robot
    o = obs([True, True], [[True, True], [True, True]], [[4, 4], [4, 4]])
    assert BFOPolicy().choose_task(o) == 0 and BFOPolicy().choose_robot(o, 0) == 0


def test_matching_commit_rules_and_its_robot_choices():
    """Costs (alpha 1, TTGT 0) = TRTO [[1, 3], [3, 2], [50, 50]]: the matching of the three
    valid slots with the two robots is {0-0, 1-1} (cost 3 < 6; slot 2 unmatched). Earliest
    commits slot 1 / robot 1 (pick-up 5 < 10), cheapest slot 0 / robot 0 (cost 1 < 2)."""
    o = obs([True, True, True], np.ones((3, 2)), [[10, 2], [8, 5], [7, 9]], trto=[[1, 3], [3, 2], [50, 50]])
    m = MatchingPolicy()
    assert m.choose_task(o) == 1 and m.choose_robot(o, 1) == 1
    assert m.choose_robot(o, 0) == 0  # its matched robot, not the earliest pick-up (robot 1)
    assert m.choose_robot(o, 2) == 0  # unmatched: its earliest pick-up (7 < 9)
    c = MatchingPolicy("cheapest")
    assert c.choose_task(o) == 0 and c.choose_robot(o, 0) == 0
    with pytest.raises(ValueError, match="commit_rule must be 'earliest' or 'cheapest', got 'soonest'"):
        MatchingPolicy("soonest")


def test_matching_never_commits_an_infeasible_pair():
    """Slot 0 is eligible for robot 0 only (TRTO 5), slot 1 for both (0.25, 3). Feasible
    matching {0-0, 1-1} costs 8; {0-1 infeasible, 1-0} costs big + 0.25, so the big cost of an
    infeasible pair must exceed 7.75: it is the sum of all feasible costs (8.25) + 1. The
    committed pair is the earlier pick-up of the matched ones: slot 0 / robot 0 (6 < 9)."""
    o = obs([True, True], [[True, False], [True, True]], [[6, 2], [1, 9]], trto=[[5, 1], [0.25, 3]])
    m = MatchingPolicy()
    assert m.choose_task(o) == 0 and m.choose_robot(o, 0) == 0 and m.choose_robot(o, 1) == 1


def test_warm_up_leaves_the_policy_it_warms_untouched():
    """evaluate.warm_up runs a deep copy: a stochastic learned policy warmed up decides, draw
    for draw, as an unwarmed one with the same seed (the nodes warm up before they subscribe)."""
    from mrta_ros.core.evaluate import run_episode, warm_up
    from mrta_ros.core.rl.agent import load_policy
    from mrta_ros.core.scenario import generate_scenario

    scen = generate_scenario(dist="gaussian", n_tasks=30, n_robots=4, seed=3)
    warmed = load_policy("mrtagent", deterministic=False, seed=5)
    assert warm_up(warmed) > 0.0
    a = run_episode(scen, warmed)
    b = run_episode(scen, load_policy("mrtagent", deterministic=False, seed=5))
    assert a["assignments"] == b["assignments"] and a["cost"] == b["cost"]


def test_warm_up_compiles_the_plan_engine_for_the_default_network():
    """In a fresh process, after warm_up of the default mrtagent (layout nextt) the engine's
    window_scores kernel (the one the nextt features call; it holds both the pruned and the
    score_candidates path) has its compiled signature: the first real decision does not compile."""
    import subprocess
    import sys

    code = ("from mrta_ros.core.plan import engine as E\n"
            "from mrta_ros.core.evaluate import warm_up\n"
            "from mrta_ros.core.rl.agent import load_policy\n"
            "p = load_policy('mrtagent')\n"
            "assert p.feature_spec.layout == 'nextt', p.feature_spec.layout\n"
            "sig = getattr(E.window_scores, 'signatures', None)\n"
            "before = len(sig) if sig is not None else None\n"
            "warm_up(p)\n"
            "after = len(E.window_scores.signatures) if sig is not None else None\n"
            "print(before, after)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    before, after = out.stdout.split()
    if before == "None":
        pytest.skip("numba is off (MRTA_NO_NUMBA): nothing to compile")
    assert (before, after) == ("0", "1")
