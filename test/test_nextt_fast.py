"""The fast paths of the "nextt" features equal their references to the bit (issue 16 part 3).

engine.pruned_scores (BFO rollouts with the proven robot pruning of engine.pruned_bfo_pair) against
engine.score_candidates with depth 1, and the features / decisions of the shipped default policy
with every fast path against the same with the reference paths (features.continuation_costs
``reference=True``, the whole-row stable argsort for the pair3 top-3), on random states that make
ties (robots at the same spot, equal free times, integer grids), robots that are failed, at their
unstarted-commitment limit, or too low on battery for some tasks, at ~10 and at 1000 robots
(hypothesis), and along whole episodes with charging.
"""
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mrta_ros.core.config import ModelConfig
from mrta_ros.core.env import build_observation
from mrta_ros.core.plan import engine as E
from mrta_ros.core.rl import features as F

torch = pytest.importorskip("torch")

SOCS = (1.0, 0.9, 0.5, 0.3, 0.12, 0.08, 0.06, 0.05)  # near the 0.05 reserve: eligible for some tasks only


@st.composite
def states(draw, n_min=1, n_max=12, grid=6):
    """An observation (build_observation, as the env and the nodes make it) of a random epoch:
    integer positions on a small grid (ties of distance and of pick-up time), free times from a
    few values (many robots idle at now), SOCs near the reserve, failures, unstarted commitments."""
    n = draw(st.integers(n_min, n_max))
    la = draw(st.integers(1, 5))
    behind = draw(st.integers(0, 7))
    q = draw(st.sampled_from([1, 2]))
    cfg = ModelConfig(battery_capacity_m=draw(st.sampled_from([40.0, 200.0, 2000.0])), max_unstarted=q)
    seed = draw(st.integers(0, 2 ** 31 - 1))
    rng = np.random.default_rng(seed)
    g = float(grid)
    now = 10.0
    pos = rng.integers(0, grid + 1, (n, 2)).astype(float)
    if draw(st.booleans()):
        pos[: max(1, n // 2)] = pos[0]  # half the fleet at one spot
    free_time = now + rng.choice([0.0, 0.0, 0.0, 1.0, 2.5, 7.0], n)
    n_pending = rng.integers(0, q + 1, n) * (free_time > now)
    failed = rng.random(n) < draw(st.sampled_from([0.0, 0.2]))
    soc = rng.choice(SOCS, n)
    v = rng.choice([1.0, 2.0] if draw(st.booleans()) else [2.0], n)
    a = rng.choice([0.5, 1.0] if draw(st.booleans()) else [1.0], n)
    origin = rng.integers(0, grid + 1, (la, 2)).astype(float)
    dest = rng.integers(0, grid + 1, (la, 2)).astype(float)
    beh = rng.integers(0, grid + 1, (behind, 4)).astype(float)
    return build_observation(now=now, cfg=cfg.replace(la_length=5), floor=(g, g), la_tasks=list(range(la)),
                             origin=origin, dest=dest, la_entry=now - rng.integers(0, 20, la).astype(float),
                             near_dock_m=rng.integers(0, 4, la).astype(float), free_pos=pos,
                             free_time=free_time, free_soc=soc, n_pending=n_pending, failed=failed,
                             idle=free_time <= now, v_max=v, a_max=a, behind=beh)


def both_scores(obs, k):
    """(reference, pruned) depth-1 scores of every eligible pair of the window's open epoch, or
    None when the epoch has no pair or pruned_scores refuses the state."""
    sn = F._cont_snapshot(obs)
    if sn.nla <= 0:
        return None
    s, j = np.nonzero(sn.elig[:sn.nla])
    cand_t, cand_r = sn.la_idx[s].astype(np.int64), j.astype(np.int64)
    ref, s2 = np.empty(len(s)), np.empty(len(s))
    E.score_candidates(sn.fl, sn.pend, sn.npend, sn.failed, sn.dk, sn.tk, sn.la, sn.st, sn.sc, sn.si, sn.cf,
                       sn.la_idx, cand_t, cand_r, 1, 1, 0, ref, s2, np.zeros(1, dtype=np.int64), 0)
    fast = np.full(len(s), -1.0)
    ok = E.pruned_scores(sn.fl, sn.pend, sn.npend, sn.failed, sn.dk, sn.tk, sn.la, sn.st, sn.sc, sn.si, sn.cf,
                         sn.la_idx, cand_t, cand_r, k, fast, np.zeros(1, dtype=np.int64))
    # the same from the state before its advance (advance_first): the root's pruned advance leaves
    # the state advance leaves (all but advance's (L, N) matrices) and the same scores
    raw, opened = F._cont_snapshot(obs, advance=False), F._cont_snapshot(obs)
    first = np.full(len(s), -1.0)
    ok2 = E.pruned_scores(raw.fl, raw.pend, raw.npend, raw.failed, raw.dk, raw.tk, raw.la, raw.st, raw.sc, raw.si,
                          raw.cf, raw.la_idx, cand_t, cand_r, k, first, np.zeros(1, dtype=np.int64), True)
    assert ok2 == ok
    if ok:
        np.testing.assert_array_equal(first, fast)
        for name in ("fl", "pend", "npend", "dk", "tk", "la", "st", "sc", "si", "la_idx"):
            np.testing.assert_array_equal(getattr(raw, name), getattr(opened, name))
    return (ref, fast) if ok else None


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(obs=states(), k=st.sampled_from([1, 2, 3, E.PRUNE_K, 32]))
def test_pruned_scores_equal_the_reference_to_the_bit(obs, k):
    """Lists of 1-3 robots fail the certificate often (the full scan) and pass it on others; 32
    holds every robot here. Every eligible pair of the epoch is a candidate."""
    got = both_scores(obs, k)
    if got is not None:
        np.testing.assert_array_equal(got[1], got[0])


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(obs=states(n_min=1000, n_max=1000, grid=20), k=st.sampled_from([2, E.PRUNE_K, 32]))
def test_pruned_scores_equal_the_reference_at_1000_robots(obs, k):
    got = both_scores(obs, k)
    if got is not None:
        np.testing.assert_array_equal(got[1], got[0])


@pytest.mark.parametrize("k", [1, 3, 32])
def test_the_candidate_lists_hold_the_smallest_keys(k):
    """pair_cache: each list is the k eligible-by-SOC robots of the smallest key (tt, and free
    time + tt), in key order, and thr the smallest key of those left out."""
    rng = np.random.default_rng(k)
    for _ in range(20):
        n = int(rng.integers(5, 60))
        fl = np.column_stack([10 + rng.choice([0.0, 1.0, 3.0], n), rng.integers(0, 5, (n, 2)),
                              rng.choice(SOCS, n), np.full(n, 2.0), np.ones(n)]).astype(float)
        tk = np.column_stack([rng.integers(0, 5, (4, 4)), np.full(4, -np.inf), np.zeros(4)]).astype(float)
        failed = (rng.random(n) < 0.2).astype(np.int64)
        cfg = ModelConfig(battery_capacity_m=40.0)
        cf = np.array([cfg.battery_capacity_m, cfg.charge_threshold, cfg.charge_rate_factor, cfg.reserve_soc,
                       cfg.pickup_s, cfg.dropoff_s, cfg.alpha, 5, 1], dtype=float)
        kk = min(k, n)
        tt, sok, key2 = np.empty((4, n)), np.empty((4, n), dtype=bool), np.empty((4, n))
        lst, thr = np.empty((4, 2, kk), dtype=np.int64), np.empty((4, 4))
        assert E.pair_cache(fl, failed, tk, cf, kk, tt, sok, key2, lst, thr)
        for t in range(4):
            ok = np.flatnonzero(sok[t])
            for h, key in ((0, tt[t]), (1, key2[t])):
                order = ok[np.argsort(key[ok], kind="stable")]
                cnt = int(thr[t, 2 + h])
                assert cnt == min(kk, len(ok))
                np.testing.assert_array_equal(lst[t, h, :cnt], order[:cnt])
                rest = key[order[cnt:]]
                assert thr[t, h] == (rest.min() if len(rest) else np.inf)
            np.testing.assert_array_equal(key2[t], fl[:, 0] + tt[t])


def reference_mode(monkeypatch):
    """Every fast path of features.py replaced by its reference."""
    fast_cc = F.continuation_costs
    monkeypatch.setattr(F, "continuation_costs", lambda obs, s, r: fast_cc(obs, s, r, reference=True))
    monkeypatch.setattr(F, "_first_stable", lambda x, k: np.argsort(x, axis=1, kind="stable")[:, :k])


def features_and_decisions(policy, obs):
    pi = F.planner_inputs(obs, policy.feature_spec)
    out = [pi.task_feats, pi.robot_feats, pi.task_mask, pi.robot_mask]
    for slot in np.flatnonzero(obs.task_mask):
        ei = F.executor_inputs(obs, int(slot), policy.feature_spec)
        out += [ei.robot_feats, ei.chosen_task_feat, ei.robot_mask]
    slot = policy.choose_task(obs)
    return out, (slot, policy.choose_robot(obs, slot))


@pytest.fixture(scope="module")
def default_policy():
    from mrta_ros.core.rl.agent import load_policy

    p = load_policy("mrtagent")
    assert p.feature_spec.layout == "nextt"
    return p


def assert_same_as_reference(policy, obs, monkeypatch):
    fast, dec = features_and_decisions(policy, obs)
    with monkeypatch.context() as m:
        reference_mode(m)
        ref, dec_ref = features_and_decisions(policy, obs)
    assert dec == dec_ref
    for a, b in zip(fast, ref, strict=True):
        assert a.dtype == b.dtype and a.shape == b.shape
        np.testing.assert_array_equal(a, b)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(obs=states(n_min=1, n_max=50))
def test_default_policy_features_and_decisions_equal_the_reference(obs, default_policy, monkeypatch):
    if obs.task_mask.any():
        assert_same_as_reference(default_policy, obs, monkeypatch)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                HealthCheck.function_scoped_fixture])
@given(obs=states(n_min=1000, n_max=1000, grid=20))
def test_default_policy_features_and_decisions_equal_the_reference_at_1000_robots(obs, default_policy,
                                                                                   monkeypatch):
    if obs.task_mask.any():
        assert_same_as_reference(default_policy, obs, monkeypatch)


def test_an_episode_with_charging_decides_as_the_reference(default_policy, monkeypatch):
    """Every epoch of an episode of 40 robots (above PRUNE_MIN_N: the pruned kernel runs) with a small
    battery (charging, unstarted commitments): the same features and decisions; the run follows
    the fast path's decisions, so a difference anywhere shows."""
    from mrta_ros.core.config import GeneratorConfig
    from mrta_ros.core.env import DispatchEnv
    from mrta_ros.core.scenario import generate_scenario

    assert 40 > E.PRUNE_MIN_N
    gen = GeneratorConfig(dist="uniform", uniform_low_s=0.0, uniform_high_s=10.0)  # a backlog: full windows
    env = DispatchEnv(generate_scenario(dist="uniform", n_tasks=150, n_robots=40, seed=5, gen=gen),
                      ModelConfig(battery_capacity_m=300.0))
    obs, n, pruned = env.reset(), 0, 0
    while obs is not None:
        assert_same_as_reference(default_policy, obs, monkeypatch)
        pruned += uses_pruned(obs)
        slot = default_policy.choose_task(obs)
        obs, _, _ = env.step(slot, default_policy.choose_robot(obs, slot))
        n += 1
    assert n == 150 and env.summary()["charges"] > 0 and pruned > 20


def uses_pruned(obs) -> bool:
    """engine.continuation_scores' choice for this observation's nextt features (its docstring)."""
    e = np.asarray(obs.elig, dtype=bool)
    b = F._best_robots(obs, e)
    k = int((obs.task_mask & e[np.arange(len(b)), b]).sum())
    m = int(obs.task_real.sum()) + min(F.NEXT_K, len(obs.behind))
    return len(obs.robots) > E.PRUNE_MIN_N and k * (m - 1) * min(obs.cfg.la_length, m) > 4 * m


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                HealthCheck.function_scoped_fixture])
@given(obs=states(n_min=1000, n_max=1000, grid=20).filter(uses_pruned))
def test_default_policy_equals_the_reference_at_1000_robots_where_it_prunes(obs, default_policy, monkeypatch):
    assert_same_as_reference(default_policy, obs, monkeypatch)


def test_a_tie_at_the_bound_falls_back_to_the_full_scan():
    """Hand-made: the certificate's bound equals the best listed pick-up, and a robot outside both
    lists of 1 ties it with a lower index, so BFO's pair is that robot (a certificate with >=
    instead of > would return the listed one). v 1, a 4: t(d) = d + 1/4 for d >= 1/4; now 10.

        robot 0: free at 10.5, d 1.25, tt 1.5, free + tt 12, pick-up max(10, 10.5) + 1.5 = 12
        robot 1: free at 5,    d 2.75, tt 3,   free + tt 8  (list B), pick-up 13
        robot 2: free at 11,   d 0.75, tt 1,   free + tt 12, pick-up 12 (list A)

    Lists A = {2}, B = {1}; bound max(10 + 1.5, 12) = 12 = the best listed pick-up (robot 2)."""
    fl = np.array([[10.5, 1.25, 0, 1, 1, 4], [5, 2.75, 0, 1, 1, 4], [11, 0.75, 0, 1, 1, 4]], dtype=float)
    tk = np.array([[0, 0, 0, 1, -np.inf, 0]], dtype=float)
    cf = np.array([1e6, 0.0, 1.0, 0.05, 0.0, 0.0, 1.0, 1, 1], dtype=float)
    failed, npend = np.zeros(3, dtype=np.int64), np.zeros(3, dtype=np.int64)
    tt, sok, key2 = np.empty((1, 3)), np.empty((1, 3), dtype=bool), np.empty((1, 3))
    lst, thr = np.empty((1, 2, 1), dtype=np.int64), np.empty((1, 4))
    assert E.pair_cache(fl, failed, tk, cf, 1, tt, sok, key2, lst, thr)
    np.testing.assert_array_equal(tt[0], [1.5, 3.0, 1.0])
    assert lst[0, 0, 0] == 2 and lst[0, 1, 0] == 1 and tuple(thr[0, :2]) == (1.5, 12.0)
    la_idx = np.zeros(1, dtype=np.int64)
    moved, mlist, nm = np.zeros(3, dtype=bool), np.zeros(3, dtype=np.int64), np.zeros(1, dtype=np.int64)
    got = E.pruned_bfo_pair(1, 10.0, fl, npend, failed, tk, cf, la_idx, tt, sok, lst, thr, moved, mlist, nm)
    pick, elig = np.zeros((1, 3)), np.zeros((1, 3), dtype=bool)
    sc, si = np.array([10.0, 0.0]), np.array([1, 0, 0, 0, 0], dtype=np.int64)
    nla = E.advance(fl.copy(), np.zeros((3, 2)), npend.copy(), failed, np.zeros((0, 3)), tk, np.array([0.0]),
                    np.array([E.WAITING]), sc, si, cf, la_idx, pick, elig)
    assert nla == 1 and pick[0].tolist() == [12.0, 13.0, 12.0]
    assert got == E.bfo_pair(1, 3, pick, elig) == 0


@settings(max_examples=200, deadline=None)
@given(x=st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=1, max_size=40),
       clip=st.sampled_from([10.0, 1.0, 3.5]))
def test_finish_equals_nan_to_num_then_clip(x, clip):
    x = np.asarray(x, dtype=np.float64)
    spec = F.FeatureSpec(layout="rel", clip=clip)
    want = np.clip(np.nan_to_num(x, nan=0.0, posinf=clip, neginf=-clip), -clip, clip).astype(np.float32)
    got = F._finish(x, spec)
    assert got.dtype == want.dtype and np.array_equal(got.view(np.int32), want.view(np.int32))


@settings(max_examples=300, deadline=None)
@given(vals=st.lists(st.sampled_from([0.0, 1.0, 1.5, 2.0, 7.0, np.inf, -np.inf, np.nan, -0.0]), min_size=1,
                     max_size=9), rows=st.integers(1, 5), n=st.sampled_from([6, 64, 65, 200]),
       k=st.integers(1, 4), seed=st.integers(0, 1000))
def test_first_stable_is_the_head_of_the_stable_argsort(vals, rows, n, k, seed):
    """Rows drawn from a few values (ties at the k-th value, infinities, NaN), short rows (sorted
    whole) and rows over 64 (the partition path); also random rows without ties."""
    rng = np.random.default_rng(seed)
    tied = rng.choice(np.asarray(vals, dtype=np.float64), size=(rows, n))
    if rng.random() < 0.5:
        tied[np.isnan(tied)] = 3.0  # some draws without NaN, so the partition path meets the ties
    for a in (tied, rng.normal(size=(rows, n))):
        want = np.argsort(a, axis=1, kind="stable")[:, :k]
        np.testing.assert_array_equal(F._first_stable(a, k), want)


def executor_rel_reference(obs, i, spec):
    """The executor's robot features of a rel-family layout as executor_inputs computed them before
    its columns were written into one array (the code of commit eda6d56), unclipped."""
    W, H, D, T = F._scales(obs, spec)
    rf = F._robot_paper(obs, W, H, T)
    N = rf.shape[0]
    L = obs.tasks.shape[0]
    elig = np.asarray(obs.elig, dtype=bool)
    mask = elig[i] & F._active(obs, N)
    pick = np.asarray(obs.pickup_s, dtype=np.float64)[i]
    n_e = int(mask.sum())
    order = np.argsort(np.where(mask, pick, np.inf), kind="stable")
    rank = np.empty(N, dtype=np.float64)
    rank[order] = np.arange(N, dtype=np.float64)
    rank = np.where(mask, rank / max(1, n_e - 1), 1.0)
    extra = np.stack([pick / T, np.asarray(obs.trto_m, dtype=np.float64)[i] / D,
                      np.asarray(obs.ttgt_s, dtype=np.float64)[i] / T, rank], axis=1)
    rf = np.concatenate([rf, extra], axis=1)
    trto = np.asarray(obs.trto_m, dtype=np.float64)[i]
    any_e = mask.any()
    p0 = pick[mask].min() if any_e else pick.min()
    d0 = trto[mask].min() if any_e else trto.min()
    e_all = elig & F._active(obs, N)[None, :]
    others = np.asarray(obs.task_mask, dtype=bool).copy()
    others[i] = False
    best = F._best_robots(obs, e_all)[others]
    need = np.bincount(best, minlength=N)[:N] / max(1, L - 1)
    return np.concatenate([rf, np.stack([(pick - p0) / T, (trto - d0) / D, need], axis=1)], axis=1)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(obs=states(n_min=1, n_max=40))
def test_executor_features_equal_the_previous_code(obs):
    spec = F.FeatureSpec(layout="nextt")
    for i in range(obs.tasks.shape[0]):
        got = F.executor_inputs(obs, i, spec).robot_feats
        np.testing.assert_array_equal(got, F._finish(executor_rel_reference(obs, i, spec), spec))


def test_the_nodes_observations_take_the_same_kernel_signature_and_features(default_policy, monkeypatch):
    """The planner / executor nodes rebuild observations from the lookahead record (protocol.codec):
    on those too (40 robots, a backlog, the pruned kernel) the fast features equal the reference's,
    and window_scores has one compiled signature for both kinds of observation (warm_up's, so a
    live node's first decision does not compile)."""
    from mrta_msgs_py.records import decode, encode
    from mrta_ros.core.config import GeneratorConfig, load_model_config
    from mrta_ros.core.env import DispatchEnv
    from mrta_ros.core.scenario import generate_scenario
    from mrta_ros.protocol.codec import lookahead_record, observation_from_lookahead

    cfg = load_model_config()
    gen = GeneratorConfig(dist="uniform", uniform_low_s=0.0, uniform_high_s=10.0)
    env = DispatchEnv(generate_scenario(dist="uniform", n_tasks=60, n_robots=40, seed=7, gen=gen), cfg)
    obs, pruned = env.reset(), 0
    while obs is not None:
        node_obs = observation_from_lookahead(decode("lookahead", encode("lookahead", lookahead_record(
            env, obs, epoch=1, plan_view=True, behind_max=F.NEXT_K))), cfg)
        assert_same_as_reference(default_policy, node_obs, monkeypatch)
        spec = default_policy.feature_spec
        np.testing.assert_array_equal(F.planner_inputs(obs, spec).task_feats,
                                      F.planner_inputs(node_obs, spec).task_feats)
        pruned += uses_pruned(node_obs)
        slot = default_policy.choose_task(obs)
        obs, _, _ = env.step(slot, default_policy.choose_robot(obs, slot))
    assert pruned > 10
    if E.NUMBA_OK:
        assert len(E.window_scores.signatures) == 1, E.window_scores.signatures
