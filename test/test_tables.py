"""mrta tables: the paired statistics (exact, hand-computed), the per-job disk cache (a rerun
computes only what changed), and the clairvoyant policy (offline only, never worse than plan
with the same budget)."""
import math
import os
import shutil

import numpy as np
import pytest

from mrta_ros.core.config import ModelConfig
from mrta_ros.core.env import DispatchEnv, parse_faults
from mrta_ros.core.evaluate import run_episode
from mrta_ros.core.plan.clairvoyant import OFFLINE_ONLY, ClairvoyantPolicy, make_clairvoyant_policy
from mrta_ros.core.plan.planner import PlanConfig, PlanPolicy
from mrta_ros.core.registry import make_policy
from mrta_ros.core.scenario import generate_scenario
from mrta_ros.reports import tables as T


# --------------------------------------------------------------------------- statistics
def test_paired_row_exact_hand_computed():
    # d = 100 (c - ref) / ref = [-10, +5, -10] %: mean -5, sd sqrt(((-5)^2 + 10^2 + (-5)^2) / 2)
    # = sqrt(75), t = -5 / (sqrt(75) / sqrt(3)) = -5 / 5 = -1; ratios 0.9, 1.05, 0.9
    st = T.paired_row([90.0, 210.0, 360.0], [100.0, 200.0, 400.0])
    assert st["diff_pct"] == pytest.approx(-5.0, abs=1e-12)
    assert st["sd_pct"] == pytest.approx(math.sqrt(75.0), abs=1e-12)
    assert st["t"] == pytest.approx(-1.0, abs=1e-12)
    assert st["wins"] == 2 and st["n"] == 3
    assert st["ratio_mean"] == pytest.approx(0.95, abs=1e-12)
    assert st["ratio_median"] == pytest.approx(0.9, abs=1e-12)
    assert st["mean"] == pytest.approx(220.0, abs=1e-12)
    # d = [-1, -2, -3, +4]: mean -0.5, sum of squared deviations 29, sd sqrt(29 / 3),
    # t = -0.5 / (sqrt(29 / 3) / 2) = -1 / sqrt(29 / 3); three files below the reference
    st = T.paired_row([99.0, 98.0, 97.0, 104.0], [100.0] * 4)
    assert st["t"] == pytest.approx(-1.0 / math.sqrt(29.0 / 3.0), abs=1e-12)
    assert st["sd_pct"] == pytest.approx(math.sqrt(29.0 / 3.0), abs=1e-12)
    assert st["wins"] == 3 and st["ratio_median"] == pytest.approx(0.985, abs=1e-12)
    # equal to the reference: sd 0, t reported as 0, no win (a tie is not a win)
    st = T.paired_row([5.0, 7.0], [5.0, 7.0])
    assert (st["t"], st["wins"], st["sd_pct"]) == (0.0, 0, 0.0)


def _store_with(costs: dict, seeds) -> T.ResultStore:
    """A memory-only store holding the given per-seed costs of Job(policy) on gaussian files."""
    store = T.ResultStore(None, ModelConfig())
    for policy, values in costs.items():
        for s, c in zip(seeds, values, strict=True):
            store.put(T.Job(policy, dist="gaussian", seed=s), {"cost": c, "trto": c / 2, "ttgt": c / 4})
    return store


def test_table_line_prints_the_paired_statistics():
    seeds = (1, 2, 3)
    store = _store_with({"bfo": [100.0, 200.0, 400.0], "matching": [90.0, 210.0, 360.0]}, seeds)
    tab = T.Tables(T.Spec(seeds=seeds), store, T.trained_checkpoints())
    lines, stats = tab._table([("matching", T.Job("matching")), ("BFO", T.Job("bfo"))], "gaussian")
    assert lines[2] == "| matching | 0.22 | 0.950 | 0.900 | -1.0 | 2/3 |"
    assert lines[3] == "| BFO | 0.23 | 1.000 | 1.000 | - | - |"
    assert stats["matching"]["costs"] == [90.0, 210.0, 360.0]
    # the TRTO table pairs the TRTO sums, not the costs (here c / 2 both: same ratios)
    lines, _ = tab._table([("matching", T.Job("matching"))], "gaussian", key="trto")
    assert lines[2] == "| matching | 0.11 | 0.950 | 0.900 | -1.0 | 2/3 |"


def test_a_missing_result_is_an_error_naming_the_job():
    tab = T.Tables(T.Spec(seeds=(1,)), T.ResultStore(None, ModelConfig()), T.trained_checkpoints())
    with pytest.raises(KeyError, match="no result for Job.policy=.bfo"):
        tab._table([("FIFO", T.Job("fifo"))], "gaussian")


# --------------------------------------------------------------------------- the cache
def _small(policy, options="", seed=1, **kw):
    return T.Job(policy, options, dist="gaussian", seed=seed, tasks=25, robots=3, **kw)


def test_cache_rerun_computes_only_what_changed(tmp_path):
    from mrta_ros.core.rl.agent import resolve_checkpoint

    cfg = ModelConfig()
    ck = tmp_path / "candidate.pt"
    shutil.copy(resolve_checkpoint("mrtagent", "mrtagent-gaussian-10"), ck)
    jobs = [_small("bfo", seed=s) for s in (1, 2)] + [_small("fifo", seed=1), _small("mrtagent", str(ck))]
    first = T.ResultStore(str(tmp_path / "cache"), cfg)
    first.compute(jobs + jobs[:1])  # a repeated job runs once
    assert (first.computed, first.cached) == (4, 0)
    again = T.ResultStore(str(tmp_path / "cache"), cfg)
    again.compute(jobs)
    assert (again.computed, again.cached) == (0, 4)
    for j in jobs:
        assert again.get(j) == first.get(j)
    # the same path with other content (a new checkpoint shipped under the same name): only
    # that job runs again
    shutil.copy(resolve_checkpoint("mrtagent", "mrtagent-ppo-gaussian-10"), ck)
    third = T.ResultStore(str(tmp_path / "cache"), cfg)
    third.compute(jobs)
    assert (third.computed, third.cached) == (1, 3)
    # a different model configuration is a different key
    other = T.ResultStore(str(tmp_path / "cache"), ModelConfig(alpha=0.5))
    other.compute(jobs[:1])
    assert other.computed == 1
    # --fresh recomputes and overwrites
    fresh = T.ResultStore(str(tmp_path / "cache"), cfg, fresh=True)
    fresh.compute(jobs[:2])
    assert fresh.computed == 2


def test_plan_keys_follow_the_resolved_planner_settings(monkeypatch):
    """A plan / clairvoyant key hashes the resolved PlanConfig, so a new planner default (session
    7: the auto window on the kinematic fleet) recomputes those rows and no stale row is served;
    the other policies' keys are the ones computed before (their cache entries stay valid)."""
    import hashlib
    import json
    from dataclasses import asdict

    import mrta_ros.core.plan.planner as P

    cfg = ModelConfig()
    bfo, plan, cv = _small("bfo"), _small("plan", "budget_ms=10"), _small("clairvoyant", "budget_ms=10,full=true")
    old_rule = {"v": T.CACHE_VERSION, "job": asdict(bfo), "cfg": asdict(cfg), "checkpoint_sha256": None}
    assert T.job_key(bfo, cfg) == hashlib.sha256(json.dumps(old_rule, sort_keys=True, default=str)
                                                 .encode()).hexdigest()[:24]
    assert T.plan_settings(bfo) is None
    st = T.plan_settings(plan)
    assert st["window"] == P.AUTO_WINDOW and st["budget_ms"] == 10.0 and st["candidates"] == 4
    from mrta_ros.core.plan.clairvoyant import TRAJECTORIES

    cst = T.plan_settings(cv)  # full= is clairvoyant's own option, not a PlanConfig field
    assert cst.pop("trajectories") == list(TRAJECTORIES) and cst == st
    # the default spelled out is the same episode, hence the same settings
    assert T.plan_settings(_small("plan", f"budget_ms=10,window={P.AUTO_WINDOW}")) == st
    keys = {j: T.job_key(j, cfg) for j in (bfo, plan, cv)}
    monkeypatch.setattr(P, "AUTO_WINDOW", P.AUTO_WINDOW + 5)
    assert T.plan_settings(plan)["window"] == st["window"] + 5
    assert T.job_key(bfo, cfg) == keys[bfo]
    assert T.job_key(plan, cfg) != keys[plan] and T.job_key(cv, cfg) != keys[cv]
    with pytest.raises(ValueError, match="plan option"):
        T.plan_settings(_small("plan", "budget_ms=10,bogus=1"))


def test_cached_result_equals_a_direct_evaluation(tmp_path):
    job = _small("matching", seed=7, faults="fail:r1@30,recover:r1@60")
    res = T.run_job((job, ModelConfig()))
    sc = generate_scenario(dist="gaussian", n_tasks=25, n_robots=3, seed=7)
    direct = run_episode(sc, make_policy("matching"), ModelConfig(),
                         env=DispatchEnv(sc, ModelConfig(), faults=parse_faults("fail:r1@30,recover:r1@60")))
    assert res["cost"] == direct["cost"] and res["delivered"] == direct["delivered"]


def test_parallel_results_equal_serial(tmp_path):
    jobs = [_small("bfo", seed=s) for s in (1, 2, 3)] + [_small("plan", "budget_ms=1", seed=1)]
    serial = T.ResultStore(None, ModelConfig())
    serial.compute(jobs)
    par = T.ResultStore(None, ModelConfig())
    par.compute(jobs, workers=2)
    for j in jobs:
        assert par.get(j)["cost"] == serial.get(j)["cost"]


# --------------------------------------------------------------------------- clairvoyant
@pytest.mark.parametrize("seed,budget", [(0, 10), (1, 10), (2, 2), (3, 40)])
def test_clairvoyant_never_worse_than_plan_with_the_same_budget(seed, budget):
    sc = generate_scenario(dist="uniform" if seed % 2 else "gaussian", n_tasks=60, n_robots=4, seed=seed)
    cfg = PlanConfig(budget_ms=budget)
    plan = run_episode(sc, PlanPolicy(cfg))["cost"]
    pol = ClairvoyantPolicy(cfg)
    cv = run_episode(sc, pol)["cost"]
    assert cv <= plan + 1e-9 * plan
    # its recorded plan trajectory is plan's own episode (the tables store it as the plan row)
    assert pol.summaries["plan"]["cost"] == pytest.approx(plan, rel=1e-12)
    # and it replays the cheapest recorded trajectory, whose cost it reports exactly
    best = min(s["cost"] for s in pol.summaries.values())
    assert cv == pytest.approx(best, rel=1e-12)


def test_clairvoyant_scores_plans_window_with_the_true_arrivals():
    """T_FW (plan's windowed search, the window filled with the true next arrivals) is one of
    the trajectories by default and not with window=0; on these files it beats plan's own
    trajectory at least once (measured: the clairvoyant row equalled plan on every held-out
    file without it)."""
    sources, below = [], 0
    for seed in (0, 1, 2, 3):
        sc = generate_scenario(dist="uniform" if seed % 2 else "gaussian", n_tasks=60, n_robots=4, seed=seed)
        pol = ClairvoyantPolicy(PlanConfig(budget_ms=10))
        cv = run_episode(sc, pol)["cost"]
        assert set(pol.summaries) == {"plan", "future-depth1", "future-window"}
        assert pol.stats["future_window_cost"] == pytest.approx(pol.summaries["future-window"]["cost"], rel=1e-12)
        sources.append(pol.stats["source"])
        below += cv < pol.stats["plan_cost"] - 1e-6
    assert below >= 1 and "future-window" in sources
    whole = ClairvoyantPolicy(PlanConfig(budget_ms=10, window=0))
    run_episode(generate_scenario(dist="gaussian", n_tasks=60, n_robots=4, seed=0), whole)
    assert set(whole.summaries) == {"plan", "future-depth1"}


def test_clairvoyant_takes_the_future_trajectory_when_cheaper():
    """Seed 2 (measured): with full=true the nested search over the true future (T_F) beats
    plan's own trajectory (2769.2 vs 2786.8), so the episode is T_F and strictly below plan."""
    sc = generate_scenario(dist="gaussian", n_tasks=60, n_robots=4, seed=2)
    pol = make_clairvoyant_policy("budget_ms=100,full=true")
    cv = run_episode(sc, pol)["cost"]
    plan = run_episode(sc, PlanPolicy(PlanConfig(budget_ms=100)))["cost"]
    assert pol.stats["source"] == "future" and cv < plan - 1.0


def test_clairvoyant_is_offline_only():
    from mrta_ros.runtime.params import POLICY_CHOICES

    assert "clairvoyant" not in POLICY_CHOICES  # the nodes' policy parameter refuses it
    pol = make_policy("clairvoyant", checkpoint="budget_ms=1")
    with pytest.raises(ValueError, match="offline only"):
        pol.set_view(None, None)
    assert "never in the node graph" in OFFLINE_ONLY
    sc = generate_scenario(dist="gaussian", n_tasks=20, n_robots=3, seed=0)
    with pytest.raises(ValueError, match="kinematic"):
        run_episode(sc, make_policy("clairvoyant"), motion="lqr_apf")
    env = DispatchEnv(sc, ModelConfig(), faults=parse_faults("fail:r1@5"))
    with pytest.raises(ValueError, match="faults"):
        run_episode(sc, make_policy("clairvoyant"), env=env)
    with pytest.raises(ValueError, match="full must be"):
        make_clairvoyant_policy("full=maybe")
    with pytest.raises(ValueError, match="future"):
        make_clairvoyant_policy("future=resample")


# --------------------------------------------------------------------------- the command
def test_tables_command_refuses_a_bad_checkpoint_option(tmp_path, capsys):
    from mrta_ros.cli.main import main

    assert main(["tables", "-o", str(tmp_path / "r.md"), "--checkpoint", "mrtagent=x.pt"]) == 2
    assert "NAME:DIST=FILE" in capsys.readouterr().err


def test_tables_rows_follow_the_trained_table(monkeypatch):
    """The learned rows load what core.rl.agent.TRAINED names: shipping a new default there
    changes exactly those jobs."""
    from mrta_ros.core.rl import agent

    spec = T.Spec(seeds=(1,), decision_seeds=(1,))
    before = set(T.Tables(spec, T.ResultStore(None, ModelConfig()), T.trained_checkpoints()).jobs())
    monkeypatch.setitem(agent.TRAINED, "mrtagent", {**agent.TRAINED["mrtagent"],
                                                    "gaussian": "some-new-gaussian-10.pt"})
    after = set(T.Tables(spec, T.ResultStore(None, ModelConfig()), T.trained_checkpoints()).jobs())
    changed = before ^ after
    assert changed and all(j.policy == "mrtagent" for j in changed)
    assert {j.options for j in after - before} == {"some-new-gaussian-10"}
    assert os.path.basename(agent.DEFAULT_CHECKPOINTS["mrtagent"]) == "mrtagent-nextt-gaussian-10.pt"
    assert np.all([j.seed == 1 for j in after])


def test_summary_block_rewrites_only_the_marked_block(tmp_path):
    seeds = (1, 2, 3)
    store = _store_with({"bfo": [100.0, 200.0, 400.0], "matching": [90.0, 210.0, 360.0]}, seeds)
    tab = T.Tables(T.Spec(seeds=seeds), store, T.trained_checkpoints())
    _, st = tab._table([("matching", T.Job("matching"))], "gaussian")
    block = T.summary_block({("gaussian", "gaussian"): st}, T.Spec(seeds=seeds))
    assert "| matching | 0.950 (t -1.0, 2/3) |  |  |  |" in block
    doc = tmp_path / "README.md"
    doc.write_text(f"before\n{T.BLOCK_BEGIN}\nold figures\n{T.BLOCK_END}\nafter\n")
    T.update_block(str(doc), block)
    text = doc.read_text()
    assert text.startswith("before\n") and text.endswith("\nafter\n") and "old figures" not in text
    assert "0.950 (t -1.0, 2/3)" in text
    bare = tmp_path / "bare.md"
    bare.write_text("no block here\n")
    with pytest.raises(ValueError, match="bare.md: no"):
        T.update_block(str(bare), block)


def test_a_checkpoint_path_override_runs_that_file(tmp_path):
    """``mrta tables --checkpoint mrtagent:gaussian=PATH``: the rows load PATH itself (not a
    shipped file of the same stem); a missing file is a clear error before any episode."""
    spec = T.Spec(seeds=(1,), decision_seeds=(1,))
    path = str(tmp_path / "mine-gaussian-10.pt")
    ck = T.trained_checkpoints({("mrtagent", "gaussian"): path})
    jobs = T.Tables(spec, T.ResultStore(None, ModelConfig()), ck).jobs()
    assert any(j.options == path for j in jobs) and not any(j.options == "mine-gaussian-10" for j in jobs)
    with pytest.raises(ValueError, match="mine-gaussian-10.pt.*no such file"):
        T.ResultStore(None, ModelConfig()).compute([j for j in jobs if j.options == path][:1])


def test_make_tables_end_to_end_on_a_tiny_spec(tmp_path):
    """Every required row and section is in the document, every cell is paired with BFO, and
    a second run comes entirely from the cache with the same text (but the timing footer)."""
    spec = T.Spec(seeds=(1, 2), decision_seeds=(1, 2), tasks=25, robots=3, tasks_long=40, robots_big=4,
                  plan_budgets_ms=(2, 1), extra_plan_ms=1, sample_seeds=(0,), realised=False, paper=True)
    cache = str(tmp_path / "cache")
    text = T.make_tables(spec=spec, cache_dir=cache, stream=None)
    for row in ("| clairvoyant (2 ms; knows the future: never deployable) |", "| plan (2 ms) |", "| plan (1 ms) |",
                "| rollout (futures resampled as gaussian) |", "| mrtagent (default: mrtagent-nextt-gaussian-10) |",
                "| mrtagent-ppo (mrtagent-ppo-gaussian-10) |", "| matching |", "| BFO |", "| FIFO |",
                "| mrtagent-gaussian-10 (the default until session 6) |"):
        assert row in text, row
    for title in ("trained on gaussian, tested on uniform (totally different)", "sum TRTO x 10^3", "sum TTGT x 10^3",
                  "Which checkpoint is the default of `mrtagent`", "4 robots: executor", "1 of those 4", "40 tasks",
                  "Under faults"):
        assert title in text, title
    assert "Every non-cancelled task was delivered in every run above: True." in text
    again = T.make_tables(spec=spec, cache_dir=cache, stream=None)
    strip = lambda s: [ln for ln in s.splitlines() if not ln.startswith("_")]  # noqa: E731
    assert strip(again) == strip(text) and "(0 run now," in again
