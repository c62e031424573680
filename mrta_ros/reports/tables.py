"""The paper's experiments re-run on this project's model: ``mrta tables -o docs/results.md``.

Every table is paired: each policy runs on the same scenario files as BFO, and a row gives,
over the files, the mean cost, the mean and median of cost / cost_BFO, the paired t of the
per-file differences ``d_i = 100 (c_i - c_BFO,i) / c_BFO,i``::

    t = mean(d) / (sd(d) / sqrt(n)),   sd with n - 1 (core.evaluate.paired_comparison)

and the wins (files where the policy's cost is below BFO's). Scenarios are generated from
seeds held out from every training and validation step (docs/training.md: training seeds
1_000_000+, validation 20000..20009; held-out 10000..10009, confirmation 30000..30019) as
``mrta scenario --dist D --tasks T --robots N --seed S`` makes them.

Work is a list of :class:`Job` (policy, options or checkpoint, scenario, motion, faults,
sampling seed). Each result is cached on disk (``runs/tables_cache/<key>.json``) under a key
that hashes the job, the model configuration, CACHE_VERSION, for a learned policy the
**content** (sha256) of its checkpoint file and for ``plan`` / ``clairvoyant`` the resolved
PlanConfig (every default filled in, the auto window resolved: :func:`plan_settings`), so a
rerun computes only what changed (e.g. the rows of a new default checkpoint, or of a new
planner default) and an interrupted run loses only the episodes in flight.
Bump CACHE_VERSION (or ``--fresh``) when the dispatch rules or a policy's code change.

The learned rows take their checkpoints from ``core.rl.agent.TRAINED`` (the same table the
name ``mrtagent`` resolves through), so shipping a new default and rerunning the command
regenerates exactly those rows.
"""
from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from dataclasses import asdict, dataclass, replace
from typing import Dict, Iterable, List, Optional, Sequence

import numpy as np

from ..core.config import ModelConfig
from ..core.plan.planner import AUTO_WINDOW, PlanConfig, resolve_window

CACHE_VERSION = 1
HELDOUT = tuple(range(10000, 10010))  # the tables' scenarios, both distributions
CONFIRM = tuple(range(30000, 30020))  # with HELDOUT: the default-checkpoint comparison
SAMPLE_SEEDS = (0, 1, 2)
PLAN_BUDGETS_MS = (100, 10)  # plan rows of the paper's tables; the first is the clairvoyant's
EXTRA_PLAN_MS = 10  # plan row of the other tables
FAULT_PLAN = ("fail:r3@560,fail:r7@600,recover:r3@750,add:r10@620,remove:r4@700,"
              "cancel:t60@500,cancel:t200@640,cancel:t400@580")
MASK_25_OF_30 = ",".join(f"fail:r{j}@0" for j in range(25, 30))
DISTS = ("gaussian", "uniform")
SUMMARY = ("cost", "trto", "ttgt", "delivered", "cancelled", "collisions", "decisions", "tasks")

# The paper's tables (cost x 10^3), rows = its 5 datasets; here only their means are shown.
PAPER = {
    ("uniform", "uniform"): {"mrtagent": [13.49, 14.85, 13.72, 14.83, 14.47],
                             "bfo": [16.03, 17.72, 15.75, 16.97, 15.95],
                             "fifo": [16.69, 18.35, 16.49, 17.21, 16.40]},
    ("gaussian", "gaussian"): {"mrtagent": [18.23, 18.66, 19.10, 18.40, 18.67],
                               "bfo": [18.60, 19.06, 19.77, 19.83, 19.04],
                               "fifo": [19.08, 19.43, 20.41, 20.67, 19.73]},
    ("uniform", "gaussian"): {"mrtagent": [18.89, 19.50, 18.88, 18.77, 18.53],
                              "bfo": [19.06, 20.15, 19.04, 19.58, 20.43],
                              "fifo": [19.43, 20.56, 19.73, 19.65, 21.03]},
    ("gaussian", "uniform"): {"mrtagent": [15.84, 14.84, 13.98, 14.37, 14.82],
                              "bfo": [17.72, 17.25, 15.75, 16.92, 15.95],
                              "fifo": [18.35, 17.83, 16.49, 17.31, 16.40]},
    "trto": {"mrtagent": [8.44, 8.03, 7.59, 7.70, 8.20], "bfo": [8.48, 8.59, 8.62, 8.08, 8.49],
             "fifo": [8.63, 8.93, 9.11, 8.30, 9.22]},
    "ttgt": {"mrtagent": [11.38, 11.09, 10.79, 10.90, 10.70], "bfo": [11.68, 11.18, 11.20, 10.96, 10.81],
             "fifo": [11.93, 11.48, 11.56, 11.43, 11.25]},
    "30": {"mrtagent": [8.41, 8.93, 8.19, 7.49, 8.19], "bfo": [8.64, 9.27, 8.34, 7.63, 8.43],
           "fifo": [8.81, 9.63, 9.05, 8.53, 9.61]},
    "25": {"mrtagent": [9.25, 10.05, 9.34, 8.95, 8.70], "bfo": [9.56, 10.37, 9.57, 9.42, 9.13],
           "fifo": [9.76, 10.44, 9.92, 9.69, 9.32]},
    "2005": {"mrtagent": [223.44, 215.81, 218.44, 217.31, 214.67], "bfo": [237.2, 229.54, 230.08, 232.45, 227.45],
             "fifo": [279.38, 274.59, 277.88, 276.56, 274.31]},
}


# ------------------------------------------------------------------------------ jobs
@dataclass(frozen=True)
class Job:
    """One episode: ``policy`` (registry name) with ``options`` (a learned policy's checkpoint,
    shipped name or path; plan / clairvoyant options KEY=VALUE,...) on the scenario
    (dist, seed, tasks, robots), under ``motion`` with the ``faults`` spec (parse_faults);
    ``sample`` >= 0: a learned policy sampling with that seed (-1: greedy)."""

    policy: str
    options: str = ""
    dist: str = "gaussian"
    seed: int = 10000
    tasks: int = 505
    robots: int = 10
    motion: str = "kinematic"
    faults: str = ""
    sample: int = -1

    @property
    def learned(self) -> bool:
        return self.policy.startswith("mrtagent")


def _sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def checkpoint_path(job: Job) -> Optional[str]:
    """The checkpoint file a learned job loads (None for the others)."""
    if not job.learned:
        return None
    from ..core.rl.agent import resolve_checkpoint

    path = resolve_checkpoint(job.policy, job.options or None)
    if not os.path.isfile(path):
        raise ValueError(f"checkpoint {job.options!r} of {job.policy}: no such file (a shipped name "
                         "as in `mrta checkpoints`, or a path)")
    return path


def plan_settings(job: Job) -> Optional[dict]:
    """What a ``plan`` / ``clairvoyant`` episode depends on beyond ``job.options``: its PlanConfig
    with every default filled in and ``window`` resolved (resolve_window, as PlanPolicy.window_for
    does). None for the other policies. So changing a planner default (as session 7 did the
    window's) changes exactly the keys of the plan rows it affects."""
    if job.policy not in ("plan", "clairvoyant"):
        return None
    items = [x for x in job.options.split(",") if x.strip() and x.partition("=")[0].strip() != "full"]
    pc = PlanConfig.parse(",".join(items))
    out = asdict(pc)
    out["window"] = resolve_window(pc.window)
    if job.policy == "clairvoyant":  # the trajectories it takes the cheapest of
        from ..core.plan.clairvoyant import TRAJECTORIES

        out["trajectories"] = list(TRAJECTORIES)
    return out


def job_key(job: Job, cfg: ModelConfig) -> str:
    """The cache key: job, model configuration, CACHE_VERSION, checkpoint content, and for the
    planners their resolved settings (plan_settings)."""
    ck = checkpoint_path(job)
    content = {"v": CACHE_VERSION, "job": asdict(job), "cfg": asdict(cfg),
               "checkpoint_sha256": _sha256(ck) if ck else None}
    plan = plan_settings(job)
    if plan is not None:  # absent for the other policies: their keys are unchanged
        content["plan"] = plan
    blob = json.dumps(content, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:24]


def run_job(item) -> dict:
    """The episode of ``item = (job, cfg)``: the summary fields of SUMMARY plus ``wall_s``
    (module level, for the process pool)."""
    job, cfg = item
    from ..core.config import load_generator_config
    from ..core.env import DispatchEnv, parse_faults
    from ..core.evaluate import run_episode
    from ..core.registry import make_policy
    from ..core.scenario import generate_scenario

    sc = generate_scenario(dist=job.dist, n_tasks=job.tasks, n_robots=job.robots, seed=job.seed,
                           gen=load_generator_config(None))
    if job.learned and job.sample >= 0:
        from ..core.rl.agent import LearnedPolicy

        pol = LearnedPolicy(job.policy, checkpoint_path(job), deterministic=False, seed=job.sample)
    else:
        pol = make_policy(job.policy, checkpoint=job.options or None)
    env = DispatchEnv(sc, cfg, motion=job.motion, faults=parse_faults(job.faults) if job.faults else None)
    t0 = time.perf_counter()
    r = run_episode(sc, pol, cfg, env=env)
    out = {k: r.get(k, 0) for k in SUMMARY}
    out["tasks"] = sc.n_tasks
    out["wall_s"] = time.perf_counter() - t0
    if job.policy == "clairvoyant":  # its plan trajectory is plan's own episode (same config)
        p = pol.summaries["plan"]
        out["derived_plan"] = {**{k: p.get(k, 0) for k in SUMMARY}, "tasks": sc.n_tasks, "wall_s": 0.0}
        out["source"] = pol.stats["source"]
        out["costs_by_source"] = {k: v.get("cost") for k, v in pol.summaries.items()}
    return out


def plan_twin(job: Job) -> Optional[Job]:
    """The ``plan`` job whose episode a clairvoyant job records on the way (same options)."""
    return replace(job, policy="plan") if job.policy == "clairvoyant" else None


def _weight(job: Job) -> float:
    """Rough relative cost of a job (order: longest first; the progress estimate)."""
    scale = job.tasks / 505 * (job.robots / 10) ** 0.5 * (3.0 if job.motion != "kinematic" else 1.0)
    if job.policy in ("plan", "clairvoyant"):
        budget = 100.0
        for item in job.options.split(","):
            if item.startswith("budget_ms="):
                budget = float(item.split("=", 1)[1])
        base = 3.0 + 0.45 * budget
        return scale * (base + 8.0 if job.policy == "clairvoyant" else base)
    if job.policy.startswith("rollout"):
        return 15.0 * scale
    return (1.0 if job.learned else 0.3) * scale


class ResultStore:
    """Results on disk, one JSON file per job key (``cache_dir`` None: memory only)."""

    def __init__(self, cache_dir: Optional[str], cfg: ModelConfig, fresh: bool = False):
        self.dir, self.cfg, self.fresh = cache_dir, cfg, fresh
        self.mem: Dict[str, dict] = {}
        self.computed = 0
        self.cached = 0
        if cache_dir:
            os.makedirs(cache_dir, exist_ok=True)

    def _path(self, key: str) -> str:
        return os.path.join(self.dir, key + ".json")

    def get(self, job: Job) -> Optional[dict]:
        key = job_key(job, self.cfg)
        if key in self.mem:
            return self.mem[key]
        if self.dir and not self.fresh and os.path.isfile(self._path(key)):
            with open(self._path(key), encoding="utf-8") as f:
                rec = json.load(f)
            if rec.get("job") == asdict(job):
                self.mem[key] = rec["result"]
                return rec["result"]
        return None

    def put(self, job: Job, result: dict) -> None:
        key = job_key(job, self.cfg)
        self.mem[key] = result
        if self.dir:
            tmp = self._path(key) + f".tmp{os.getpid()}"
            with open(tmp, "w", encoding="utf-8") as f:
                json.dump({"job": asdict(job), "result": result}, f, sort_keys=True)
            os.replace(tmp, self._path(key))

    def compute(self, jobs: Iterable[Job], *, workers: int = 1, stream=None) -> None:
        """Run every job without a stored result (longest first), storing each as it ends;
        one progress line per episode on ``stream``."""
        from ..core.parallel import parallel_imap

        todo, seen = [], set()
        for job in jobs:
            if job in seen:
                continue
            seen.add(job)
            if self.get(job) is None:
                todo.append(job)
            else:
                self.cached += 1
        # a plan job whose clairvoyant twin runs anyway comes from that twin's result
        twins = {plan_twin(j) for j in todo if j.policy == "clairvoyant"}
        later = [j for j in todo if j in twins]
        todo = [j for j in todo if j not in twins]
        todo.sort(key=_weight, reverse=True)
        total_w = sum(_weight(j) for j in todo) or 1.0
        if stream and todo:
            print(f"mrta tables: {len(todo)} episode(s) to run, {self.cached} from the cache "
                  f"({self.dir or 'no cache'}), {workers} worker(s)", file=stream, flush=True)
        t0 = time.perf_counter()
        done_w = 0.0
        for n, (i, res) in enumerate(parallel_imap(run_job, [(j, self.cfg) for j in todo],
                                                   workers=workers), start=1):
            job = todo[i]
            derived = res.pop("derived_plan", None)
            self.put(job, res)
            if derived is not None:
                self.put(plan_twin(job), derived)
            self.computed += 1
            done_w += _weight(job)
            if stream:
                el = time.perf_counter() - t0
                eta = el * (total_w - done_w) / done_w if done_w else float("nan")
                print(f"[{n}/{len(todo)}] {label_of(job)} {job.dist} s{job.seed} {job.tasks}x{job.robots}"
                      f"{' ' + job.motion if job.motion != 'kinematic' else ''}{' faults' if job.faults else ''}"
                      f": cost {res['cost'] / 1e3:.3f}e3 in {res['wall_s']:.1f} s; elapsed {el / 60:.1f} min, "
                      f"~{eta / 60:.1f} min left", file=stream, flush=True)
        missing = [j for j in later if self.get(j) is None]
        if missing:  # not expected: every twin stores its plan result
            self.compute(missing, workers=workers, stream=stream)

    def costs(self, jobs: Sequence[Job], key: str = "cost") -> np.ndarray:
        out = []
        for j in jobs:
            r = self.get(j)
            if r is None:
                raise KeyError(f"no result for {j}")
            out.append(r[key])
        return np.asarray(out, dtype=float)


def label_of(job: Job) -> str:
    if job.policy in ("plan", "clairvoyant"):
        return f"{job.policy}({job.options})" if job.options else job.policy
    if job.learned:
        s = f"{job.policy}={job.options}" if job.options else job.policy
        return s + (f"@sample{job.sample}" if job.sample >= 0 else "")
    return job.policy


# ------------------------------------------------------------------------------ statistics
def paired_row(costs: Sequence[float], ref: Sequence[float]) -> dict:
    """Paired statistics of ``costs`` against ``ref`` (same files, same order): mean cost,
    ratio mean / median of c / c_ref, the per-file differences' mean % and sd %, paired t,
    wins (c < c_ref) and n (core.evaluate.paired_comparison for d, sd, t, wins)."""
    from ..core.evaluate import paired_comparison

    c = np.asarray(costs, dtype=float)
    r = np.asarray(ref, dtype=float)
    row = paired_comparison({"x": c, "ref": r}, reference="ref")[0]
    ratio = c / r
    return {"mean": row["mean"], "ratio_mean": float(ratio.mean()), "ratio_median": float(np.median(ratio)),
            "diff_pct": row["diff_pct"], "sd_pct": row["sd_pct"], "t": row["t"], "wins": row["lower"],
            "n": row["n"]}


def _k(x: float) -> str:
    return f"{x / 1e3:.2f}"


# ------------------------------------------------------------------------------ the document
@dataclass
class Spec:
    """What ``make_tables`` runs: seeds, sizes, which sections (tests shrink it)."""

    seeds: Sequence[int] = HELDOUT
    decision_seeds: Sequence[int] = HELDOUT + CONFIRM
    tasks: int = 505
    robots: int = 10
    tasks_long: int = 2005
    robots_big: int = 30
    plan_budgets_ms: Sequence[int] = PLAN_BUDGETS_MS
    extra_plan_ms: int = EXTRA_PLAN_MS
    sample_seeds: Sequence[int] = SAMPLE_SEEDS
    extra_tables: bool = True
    realised: bool = True
    paper: bool = True


def trained_checkpoints(overrides: Optional[dict] = None) -> dict:
    """{policy name: {"gaussian": file, "uniform": file, ["gaussian-30": file]}} from
    core.rl.agent.TRAINED, with ``overrides`` {("mrtagent", "gaussian"): PATH, ...}."""
    from ..core.rl.agent import PREVIOUS_DEFAULT, TRAINED

    out = {name: dict(v) for name, v in TRAINED.items() if name in ("mrtagent", "mrtagent-ppo")}
    out["previous"] = dict(PREVIOUS_DEFAULT)
    for (name, dist), path in (overrides or {}).items():
        out.setdefault(name, {})[dist] = path
    return out


class Tables:
    """Builds the job lists and the markdown of docs/results.md from a ResultStore."""

    def __init__(self, spec: Spec, store: ResultStore, ck: dict, motion: str = "kinematic"):
        self.spec, self.store, self.ck, self.motion = spec, store, ck, motion

    # -- row definitions ---------------------------------------------------------------
    def comp_rows(self, train: str) -> List[tuple]:
        """(label, Job template or None for the sampled row, note) of the paper's tables."""
        sp = self.spec
        b0 = sp.plan_budgets_ms[0]
        rows = [(f"clairvoyant ({b0} ms; knows the future: never deployable)",
                 Job("clairvoyant", f"budget_ms={b0}"))]
        rows += [(f"plan ({b} ms)", Job("plan", f"budget_ms={b}")) for b in sp.plan_budgets_ms]
        rows += [(f"rollout (futures resampled as {train})",
                  Job("rollout" if train == "gaussian" else "rollout-uniform")),
                 (f"mrtagent (default: {_stem(self.ck['mrtagent'][train])})",
                  Job("mrtagent", _opt(self.ck["mrtagent"][train]))),
                 ("mrtagent, sampled", None),
                 (f"mrtagent-ppo ({_stem(self.ck['mrtagent-ppo'][train])})",
                  Job("mrtagent-ppo", _opt(self.ck["mrtagent-ppo"][train]))),
                 (f"{_stem(self.ck['previous'][train])} (the default until session 6)",
                  Job("mrtagent", _opt(self.ck["previous"][train]))),
                 ("matching", Job("matching")), ("BFO", Job("bfo")), ("FIFO", Job("fifo"))]
        return rows

    def _on(self, tmpl: Job, dist: str, seeds=None, **kw) -> List[Job]:
        seeds = self.spec.seeds if seeds is None else seeds
        return [replace(tmpl, dist=dist, seed=s, tasks=kw.get("tasks", self.spec.tasks),
                        robots=kw.get("robots", self.spec.robots), motion=kw.get("motion", self.motion),
                        faults=kw.get("faults", ""), sample=kw.get("sample", tmpl.sample)) for s in seeds]

    def extra_sets(self) -> List[dict]:
        sp = self.spec
        g30 = _opt(self.ck["mrtagent"].get("gaussian-30", "mrtagent-gaussian-30"))
        gm = _opt(self.ck["mrtagent"]["gaussian"])
        gp = _opt(self.ck["mrtagent-ppo"]["gaussian"])
        plan = (f"plan ({sp.extra_plan_ms} ms)", Job("plan", f"budget_ms={sp.extra_plan_ms}"))
        base = [("matching", Job("matching")), ("BFO", Job("bfo")), ("FIFO", Job("fifo"))]
        ten = [plan, (f"mrtagent (default: {_stem(gm)})", Job("mrtagent", gm)),
               (f"mrtagent-ppo ({_stem(gp)})", Job("mrtagent-ppo", gp))] + base
        big = [plan, (f"mrtagent ({_stem(g30)})", Job("mrtagent", g30))] + base
        nb, nm = sp.robots_big, max(1, sp.robots_big - 5)
        mask = ",".join(f"fail:r{j}@0" for j in range(nm, nb))  # MASK_25_OF_30 at 30 robots
        out = [dict(title=f"{nb} robots: executor retrained for 30 robots, planner frozen (gaussian)",
                    rows=big, kw=dict(robots=nb), paper="30"),
               dict(title=f"{nm} of those {nb} robots available, without retraining ({nb - nm} masked: "
                          "failed at t = 0)", rows=big, kw=dict(robots=nb, faults=mask), paper="25"),
               dict(title=f"{sp.tasks_long} tasks with the 10-robot policies (gaussian)", rows=ten,
                    kw=dict(tasks=sp.tasks_long), paper="2005"),
               dict(title="Under faults (issue 6): failures, a changing fleet, cancellations (gaussian, "
                          "10 robots)", rows=ten, kw=dict(faults=FAULT_PLAN), paper=None, faults=True)]
        if sp.realised:
            out.append(dict(title="Realised on the LQR + APF simulator (gaussian, 10 robots)",
                            rows=ten, kw=dict(motion="lqr_apf"), paper=None, realised=True))
        return out

    def decision_rows(self, test: str) -> List[tuple]:
        """(label, Job, train) of the distinct checkpoints: the session-5 default, mrtagent-ppo,
        the current default; trained on ``test`` first, then on the other distribution."""
        other = "uniform" if test == "gaussian" else "gaussian"
        out = []
        for train in (test, other):
            seen = []
            for key, what in (("previous", "the default until session 6"), ("mrtagent-ppo", "mrtagent-ppo"),
                              ("mrtagent", "the current default of mrtagent")):
                opt = _opt(self.ck[key][train])
                if opt in seen:
                    out[-1] = (out[-1][0] + f"; {what}", out[-1][1], train) if out[-1][1].options == opt \
                        else out[-1]
                    continue
                seen.append(opt)
                out.append((f"`{_stem(opt)}` ({what})", Job("mrtagent", opt), train))
        return out

    # -- all jobs ---------------------------------------------------------------------
    def jobs(self) -> List[Job]:
        sp = self.spec
        out: List[Job] = []
        for train in DISTS:
            for test in DISTS:
                for _, tmpl in self.comp_rows(train):
                    if tmpl is not None:
                        out += self._on(tmpl, test)
                stem = _opt(self.ck["mrtagent"][train])
                for s in sp.sample_seeds:
                    out += self._on(Job("mrtagent", stem), test, sample=s)
        for test in DISTS:
            out += self._on(Job("bfo"), test, sp.decision_seeds)
            for _, tmpl, _ in self.decision_rows(test):
                out += self._on(tmpl, test, sp.decision_seeds)
        if sp.extra_tables:
            for es in self.extra_sets():
                for _, tmpl in es["rows"]:
                    out += self._on(tmpl, "gaussian", **es["kw"])
        return out

    # -- markdown ---------------------------------------------------------------------
    def _table(self, rows, dist, *, key="cost", paper=None, sampled_train=None, kw=None):
        """A paired table: one line per row; returns (lines, {label: stats})."""
        kw = kw or {}
        ref = self.store.costs(self._on(Job("bfo"), dist, **kw), key)
        what = key.upper() if key != "cost" else "cost"
        head = f"| policy | mean {what} x 10^3 | ratio to BFO: mean | median | paired t | wins vs BFO |"
        lines = [head, "|---|---:|---:|---:|---:|---:|"]
        if paper:
            lines[0] += " paper (mean of its 5 datasets) |"
            lines[1] += "---:|"
        stats = {}
        for label, tmpl in rows:
            if tmpl is None:  # the sampled row: per file the mean over sampling seeds
                stem = _opt(self.ck["mrtagent"][sampled_train])
                per_seed = np.array([self.store.costs(self._on(Job("mrtagent", stem), dist, sample=s, **kw), key)
                                     for s in self.spec.sample_seeds])
                c = per_seed.mean(axis=0)
                sd = float(per_seed.std(axis=0).mean())
                label = (f"mrtagent, sampled (seeds {', '.join(map(str, self.spec.sample_seeds))}; "
                         f"+- {sd / 1e3:.2f} mean sd over seeds)")
            else:
                c = self.store.costs(self._on(tmpl, dist, **kw), key)
            st = paired_row(c, ref)
            stats[label] = {**st, "costs": c.tolist()}
            is_bfo = tmpl is not None and tmpl.policy == "bfo"
            line = (f"| {label} | {_k(st['mean'])} | {st['ratio_mean']:.3f} | {st['ratio_median']:.3f} | "
                    + ("- | - |" if is_bfo else f"{st['t']:.1f} | {st['wins']}/{st['n']} |"))
            if paper:
                pol = None if tmpl is None else tmpl.policy
                if pol == "mrtagent" and not (label.startswith("mrtagent (default") or "30" in tmpl.options):
                    pol = None  # the paper's MRTAgent figure stands beside the default only
                line += f" {np.mean(paper[pol]):.2f} |" if pol in paper else " |"
            lines.append(line)
        return lines + [""], stats

    def _per_file(self, rows, dist, key="cost", kw=None):
        kw = kw or {}
        seeds = self.spec.seeds
        lines = ["<details><summary>per file (cost x 10^3)</summary>", "",
                 "| policy | " + " | ".join(f"s{s}" for s in seeds) + " |",
                 "|---|" + "---:|" * len(seeds)]
        for label, tmpl in rows:
            if tmpl is None:
                continue
            c = self.store.costs(self._on(tmpl, dist, **kw), key)
            lines.append(f"| {label} | " + " | ".join(_k(x) for x in c) + " |")
        return lines + ["", "</details>", ""]

    def markdown(self, elapsed_s: float, command: str) -> str:
        sp = self.spec
        seeds = f"{sp.seeds[0]}..{sp.seeds[-1]}" if len(sp.seeds) > 1 else str(sp.seeds[0])
        ck_line = "; ".join(f"{n} {d}: `{_stem(f)}`" for n, v in self.ck.items() for d, f in v.items()
                            if n != "previous")
        out = ["# The paper's experiments on this project's model", "",
               f"Generated by `{command}` (cost = sum TRTO + alpha TTGT x 10^3 as in the paper; lower is "
               f"better). Scenarios: {sp.tasks} tasks, {sp.robots} robots, LA 5 unless stated, seeds "
               f"{seeds} of each distribution ({len(sp.seeds)} files per cell; `mrta scenario --dist D "
               f"--tasks T --robots N --seed S`), held out from every training and validation step "
               "(docs/training.md). Every row is paired with BFO on the same files: ratio = cost / "
               "cost_BFO per file (mean, median); paired t over the per-file differences 100 (c - c_BFO) "
               "/ c_BFO (n - 1 degrees of freedom; |t| > 2.26 is p < 0.05 two-sided at n = 10); wins = "
               "files below BFO. `plan (B ms)`: `--policy plan --checkpoint budget_ms=B` (work mode, "
               "deterministic: B x 600 engine steps per decision; rollouts over the first "
               f"{AUTO_WINDOW} tasks of the buffer, its default `window`, docs/planning.md); "
               "`clairvoyant`: the same planner given the scenario's true future "
               "(core/plan/clairvoyant.py, offline only: the headroom line, never deployable);"
               f" `rollout`: docs/training.md's rollout teacher. Checkpoints: {ck_line}. "
               "Results are cached per (policy, checkpoint content, scenario) in runs/tables_cache.", ""]
        out += ["## Table 'comp': trained on one distribution, tested on similar / other data", "",
                "Only the learned and rollout rows depend on the training distribution; the others are "
                "the same runs in both cells of a test distribution.", ""]
        summary = {}
        for train in DISTS[::-1]:
            for test in (train, "gaussian" if train == "uniform" else "uniform"):
                kind = "similar" if train == test else "totally different"
                rows = self.comp_rows(train)
                out += [f"**trained on {train}, tested on {test} ({kind})**", ""]
                lines, st = self._table(rows, test, paper=PAPER[(train, test)] if sp.paper else None,
                                        sampled_train=train)
                out += lines + self._per_file(rows, test)
                summary[(train, test)] = st
        out += ["## Table 'reward comparison': TRTO / TTGT breakdown (gaussian, gaussian-trained)", ""]
        rows = self.comp_rows("gaussian")
        for key in ("trto", "ttgt"):
            out += [f"**sum {key.upper()} x 10^3**", ""]
            lines, _ = self._table(rows, "gaussian", key=key, paper=PAPER[key] if sp.paper else None,
                                   sampled_train="gaussian")
            out += lines
        out += self._decision_section()
        if sp.extra_tables:
            for es in self.extra_sets():
                out += [f"## {es['title']}", ""]
                if es.get("faults"):
                    out += [f"Fault plan, applied identically to every policy (`--inject {FAULT_PLAN}`): "
                            "two robots fail in the rush and one recovers, one robot joins, one leaves, "
                            "three tasks are cancelled. Rules: docs/model.md \"Faults\".", ""]
                if es.get("realised"):
                    out += ["Same decision code, executed on simulated trajectories (`--motion lqr_apf`); "
                            "plan plans on the kinematic model from the fleet's estimates.", ""]
                lines, st = self._table(es["rows"], "gaussian", kw=es["kw"],
                                        paper=PAPER[es["paper"]] if sp.paper and es["paper"] else None)
                summary[("extra", es["title"])] = st
                out += lines + self._per_file(es["rows"], "gaussian", kw=es["kw"])
                jobs = [j for _, t in es["rows"] for j in self._on(t, "gaussian", **es["kw"])]
                res = [self.store.get(j) for j in jobs]
                if es.get("faults"):
                    ok = all(r["delivered"] == r["tasks"] - r["cancelled"] for r in res)
                    out += [f"Every non-cancelled task was delivered in every run above: {ok}.", ""]
                if es.get("realised"):
                    out += [f"Collisions over these {len(res)} simulated episodes: "
                            f"{int(sum(r['collisions'] for r in res))}.", ""]
        self.summary = summary
        every = [self.store.get(j) for j in dict.fromkeys(self.jobs())]
        cpu_min = sum(r.get("wall_s", 0.0) for r in every) / 60
        out += [f"_{len(every)} episodes ({self.store.computed} run now, {self.store.cached} from the cache; "
                f"this command took {elapsed_s:.0f} s; the episodes' own wall times sum to {cpu_min:.0f} min, "
                "measured when each was computed, on a shared machine)._", ""]
        out += differences(summary, self.spec)
        return "\n".join(out)

    def _decision_section(self) -> List[str]:
        sp = self.spec
        n = len(sp.decision_seeds)
        out = ["## Which checkpoint is the default of `mrtagent`", "",
               f"{n} files per distribution (seeds {_ranges(sp.decision_seeds)}), greedy, paired. Each "
               "checkpoint against the default until session 6 trained on the same distribution "
               "(d = 100 (c - c_ref) / c_ref; wins = files below it) and against BFO. The name `mrtagent` "
               "(and the dispatcher's default policy) loads the gaussian one of core/rl/agent.py TRAINED.",
               ""]
        for test in DISTS:
            ref_bfo = self.store.costs(self._on(Job("bfo"), test, sp.decision_seeds))
            out += [f"**tested on {test}**", "",
                    "| checkpoint | trained on | mean cost x 10^3 | vs the session-5 default: mean d | sd | "
                    "paired t | wins | vs BFO: ratio | paired t | wins |",
                    "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
            for label, tmpl, train in self.decision_rows(test):
                c = self.store.costs(self._on(tmpl, test, sp.decision_seeds))
                prev = _opt(self.ck["previous"][train])
                ref = self.store.costs(self._on(Job("mrtagent", prev), test, sp.decision_seeds))
                vs = paired_row(c, ref)
                vb = paired_row(c, ref_bfo)
                out.append(f"| {label} | {train} | {_k(vb['mean'])} | "
                           + ("- | - | - | - |" if tmpl.options == prev else
                              f"{vs['diff_pct']:+.2f} % | {vs['sd_pct']:.2f} % | {vs['t']:.1f} | "
                              f"{vs['wins']}/{vs['n']} |")
                           + f" {vb['ratio_mean']:.3f} | {vb['t']:.1f} | {vb['wins']}/{vb['n']} |")
            out.append("")
        pooled = []  # each candidate against the session-5 default of its training distribution,
        for train in DISTS:  # over the files of both test distributions together
            prev = _opt(self.ck["previous"][train])
            for label, tmpl, tr in self.decision_rows(train):
                if tr != train or tmpl.options == prev:
                    continue
                c = np.concatenate([self.store.costs(self._on(tmpl, te, sp.decision_seeds)) for te in DISTS])
                r = np.concatenate([self.store.costs(self._on(Job("mrtagent", prev), te, sp.decision_seeds))
                                    for te in DISTS])
                st = paired_row(c, r)
                pooled.append(f"{label} (trained on {train}) against `{_stem(prev)}` over all {st['n']} files: "
                              f"{st['diff_pct']:+.2f} % (sd {st['sd_pct']:.2f} %, t {st['t']:.1f}, "
                              f"{st['wins']}/{st['n']} below)")
        out += ["Both test distributions together: " + "; ".join(pooled) + ".", ""]
        return out


def _opt(path: str) -> str:
    """A checkpoint as a job option: a shipped file by its stem (``mrtagent-ppo-gaussian-10``),
    anything with a directory as an absolute path."""
    path = str(path)
    return _stem(path) if not os.path.dirname(path) else os.path.abspath(path)


def _stem(path: str) -> str:
    base = os.path.basename(str(path))
    return base[:-3] if base.endswith(".pt") else base


def _ranges(seeds: Sequence[int]) -> str:
    seeds = sorted(seeds)
    parts, start = [], seeds[0]
    for a, b in zip(seeds, seeds[1:] + [None], strict=True):
        if b != a + 1:
            parts.append(f"{start}..{a}" if a != start else str(a))
            start = b
    return ", ".join(parts)


def differences(summary: dict, spec: Spec) -> List[str]:
    """The closing notes, with the figures of this run (the claims follow the tables)."""
    def find(cell, prefix):
        for label, st in summary.get(cell, {}).items():
            if label.startswith(prefix):
                return st
        return None

    lines = ["## Reading the tables", ""]
    for train, test in (("gaussian", "gaussian"), ("uniform", "uniform"), ("gaussian", "uniform"),
                        ("uniform", "gaussian")):
        parts = []
        for prefix in ("clairvoyant", f"plan ({spec.plan_budgets_ms[0]} ms)",
                       f"plan ({spec.plan_budgets_ms[-1]} ms)", "rollout", "mrtagent (default",
                       "mrtagent-ppo", "matching", "FIFO"):
            st = find((train, test), prefix)
            if st:
                parts.append(f"{prefix.split(' (default')[0]} {st['ratio_mean']:.3f} "
                             f"(t {st['t']:.1f}, {st['wins']}/{st['n']})")
        if parts:
            lines.append(f"* trained on {train}, tested on {test}: mean ratio to BFO " + "; ".join(parts) + ".")
    for cell, st in summary.items():
        if cell[0] != "extra":
            continue
        parts = [f"{label.split(' (')[0]} {v['ratio_mean']:.3f} (t {v['t']:.1f}, {v['wins']}/{v['n']})"
                 for label, v in st.items() if not label.startswith(("BFO", "FIFO", "mrtagent-ppo"))]
        lines.append(f"* {cell[1].split(':')[0].split(' (')[0]}: " + "; ".join(parts) + ".")
    lines += ["", """* **Same problem, not the same simulator.** We implement SPEC.md exactly (v_max 2 m/s, a_max
  1 m/s^2, trapezoidal decision-time estimates, docs/model.md); the paper does not publish its code, time
  step or robot limits, so every total differs from the paper's, for every policy, and FIFO is much worse
  than BFO here (the LA is always full: arrivals overload the fleet for most of the episode, and FIFO's
  oldest-first rule pays long empty trips). The paper's columns are shown for the ordering only.
* **The headroom.** `clairvoyant` is the planner of `plan` with the same budget given every future
  arrival (and never worse than `plan` on a file, by construction); the gap between it and `plan` is what
  knowing the future is worth to this search, the gap between `plan` and the networks is what the
  networks leave on the table.
* **30 / 25 robots, 2005 tasks, faults, LQR + APF** keep the paper's ordering of the baselines
  (BFO < FIFO). The 25-of-30 case masks five robots by failing them at t = 0 (the fault rules), which is
  what the paper does with a large time-until-free.
"""]
    return lines


BLOCK_BEGIN = "<!-- mrta tables: summary (generated; edit reports/tables.py, not this block) -->"
BLOCK_END = "<!-- /mrta tables: summary -->"


def summary_block(summary: dict, spec: Spec, results_path: str = "docs/results.md") -> str:
    """The headline table of the paper's 'comp' cells, for README.md / docs/training.md."""
    cells = [("gaussian", "gaussian"), ("uniform", "uniform"), ("gaussian", "uniform"), ("uniform", "gaussian")]
    prefixes = [("clairvoyant", "clairvoyant (never deployable)")]
    prefixes += [(f"plan ({b} ms)", f"plan ({b} ms)") for b in spec.plan_budgets_ms]
    prefixes += [("rollout", "rollout (offline)"), ("mrtagent (default", "mrtagent (the default)"),
                 ("mrtagent-ppo", "mrtagent-ppo"), ("mrtagent, sampled", None),
                 ("*the default until session 6", "the session-5 default (pair-score clone)"),
                 ("matching", "matching"),
                 ("FIFO", "FIFO")]
    n = len(spec.seeds)
    lines = [BLOCK_BEGIN, "",
             f"Cost as a ratio to BFO on the same file (mean over {n} held-out files per cell, paired t, "
             f"files below BFO), from [{os.path.basename(results_path)}]({results_path}) (`mrta tables`):",
             "", "| policy | " + " | ".join(f"trained {tr}, tested {te}" for tr, te in cells) + " |",
             "|---|" + "---:|" * len(cells)]
    for prefix, name in prefixes:
        if name is None:
            continue
        row = []
        for cell in cells:
            st = next((v for k, v in summary.get(cell, {}).items()
                       if (prefix[1:] in k if prefix.startswith("*") else k.startswith(prefix))), None)
            row.append("" if st is None else f"{st['ratio_mean']:.3f} (t {st['t']:.1f}, {st['wins']}/{st['n']})")
        lines.append(f"| {name} | " + " | ".join(row) + " |")
    lines += ["", BLOCK_END]
    return "\n".join(lines)


def update_block(path: str, block: str) -> None:
    """Replace the text between BLOCK_BEGIN and BLOCK_END in ``path`` (both must be there)."""
    with open(path, encoding="utf-8") as f:
        text = f.read()
    a, b = text.find(BLOCK_BEGIN), text.find(BLOCK_END)
    if a < 0 or b < a:
        raise ValueError(f"{path}: no '{BLOCK_BEGIN}' ... '{BLOCK_END}' block to update")
    text = text[:a] + block + text[b + len(BLOCK_END):]
    with open(path, "w", encoding="utf-8") as f:
        f.write(text)


def make_tables(*, cfg: Optional[ModelConfig] = None, motion: str = "kinematic", spec: Optional[Spec] = None,
                workers: int = 1, cache_dir: Optional[str] = "runs/tables_cache", fresh: bool = False,
                checkpoints: Optional[dict] = None, stream=sys.stderr,
                command: str = "mrta tables -o docs/results.md", update_docs: Sequence[str] = (),
                results_path: str = "docs/results.md") -> str:
    """Run (or read from the cache) every episode of the document and return its markdown;
    ``update_docs``: files whose summary block (BLOCK_BEGIN .. BLOCK_END) is rewritten with
    the headline figures (README.md, docs/training.md)."""
    cfg = cfg or ModelConfig()
    spec = spec or Spec()
    for path in update_docs:  # fail before hours of episodes, not after
        with open(path, encoding="utf-8") as f:
            if BLOCK_BEGIN not in f.read():
                raise ValueError(f"{path}: no '{BLOCK_BEGIN}' block to update")
    store = ResultStore(cache_dir, cfg, fresh=fresh)
    tables = Tables(spec, store, trained_checkpoints(checkpoints), motion=motion)
    t0 = time.perf_counter()
    store.compute(tables.jobs(), workers=workers, stream=stream)
    text = tables.markdown(time.perf_counter() - t0, command)
    for path in update_docs:
        rel = os.path.relpath(results_path, os.path.dirname(os.path.abspath(path)) or ".")
        update_block(path, summary_block(tables.summary, spec, rel))
    return text


__all__ = ["Job", "Spec", "ResultStore", "Tables", "make_tables", "paired_row", "job_key", "run_job",
           "plan_settings",
           "summary_block", "update_block",
           "CACHE_VERSION", "HELDOUT", "CONFIRM"]
