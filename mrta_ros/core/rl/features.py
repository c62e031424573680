"""Observation -> network input features for the MRTAgent planner and executor.

The environment (``mrta_ros.core.env``) hands the policy one observation per
decision epoch in raw units (see SPEC.md "The learned dispatcher")::

    obs.now        float          [s]
    obs.tasks      (L, 6)         origin x, y, dest x, dest y [m], origin-dest distance [m],
                                  wait = now - la_entry [s]  (padded slots repeat slot 0)
    obs.task_real  (L,)  bool     slot holds a real task (not a padded copy)
    obs.task_mask  (L,)  bool     real AND some robot feasible -> valid planner actions
    obs.robots     (N, 4)         x, y at free time [m], time until free [s], SOC at free [-]
    obs.elig       (L, N) bool    robot j may take task i -> valid executor actions
    obs.pickup_s   (L, N)         estimated pick-up time relative to now [s]
    obs.trto_m     (L, N)         distance free position -> origin [m]
    obs.ttgt_s     (L, N)         execution start - LA entry [s]
    obs.floor      (2,)           floor W, H [m]
    obs.robot_active (N,) bool    OPTIONAL: robot not failed / withdrawn

Normalisation (recorded in :class:`FeatureSpec`, stored in every checkpoint)::

    x / W, y / H                          positions                 -> [0, 1]
    d / D,  D = sqrt(W^2 + H^2)           distances                 -> [0, 1]
    t / time_scale_s                      times (default 100 s)
    soc                                   as is                     -> [0, 1]

and every normalised value is clipped to [-clip, clip] (default 10) so that a
non-finite or huge raw value (e.g. a failed robot whose time-until-free is set
to 1e9, the paper's trick) cannot blow up the network.

Layouts
-------
``"paper"``  exactly the paper's features: 6 per task, 4 per robot (planner
             and executor alike).
``"pair"``   the paper's features plus per-pair information the environment
             already computes:

             planner task + [min_j pickup_s[i, j] / T, min_j trto_m[i, j] / D]
                            (minimum over robots eligible for task i; over
                            all robots when none is eligible)
             executor robot + [pickup_s[i, j] / T, trto_m[i, j] / D,
                               ttgt_s[i, j] / T, rank_j]
                            for the chosen task i, where rank_j is the rank of
                            robot j's pick-up time among the eligible robots
                            divided by max(1, n_eligible - 1) (0 = earliest,
                            1 = latest; ineligible robots get 1).

``"pair3"``  "pair" plus, per task, the pick-up time, distance to the origin and delay
             (time until the robot is free) of its 3 eligible robots with the earliest
             pick-up (``pickup_r, trto_r, delay_r``, r = 0, 1, 2; /T, /D, /T; fewer
             eligible robots repeat the last one): enough for the planner to compare
             the best pairs of each task on more than pick-up time (the executor's
             features are those of "pair").

``"rel"``    "pair3" plus relational features that compare a candidate with the others
             (the networks only see one entity at a time before pooling):

             planner task + [(b_i - min_{i' valid} b_i') / T, (s_i - b_i) / T, c_i]
                            b_i, s_i = earliest and second-earliest pick-up of task i
                            over its eligible robots (s_i = b_i with one robot);
                            c_i = fraction of the other valid LA tasks whose
                            earliest-pick-up robot is task i's too (contention)
             executor robot + [(pickup_ij - min_j' pickup_ij') / T,
                               (trto_ij - min_j' trto_ij') / D, n_j / max(1, L - 1)]
                            minima over the robots eligible for the chosen task i;
                            n_j = number of the other valid LA tasks whose
                            earliest-pick-up robot is j (what taking j costs them)

``"buf"``    "rel" plus a summary of the buffer behind the LA (``obs.behind``, (M, 4) origins
             and destinations of the M waiting tasks behind the LA), an EXTENSION of the
             paper's LA-only observation (docs/model.md): what planning over the known
             buffer (the ``plan`` policy) values and the LA alone cannot show. With K_i =
             the real LA tasks other than slot i's task plus the M tasks behind:

             planner task + [chain_i / D, iso_i / D, near_i, load]
                            chain_i = min(D, min_{k in K_i} |dest_i - origin_k|)  (a robot
                                      finishing task i is near more work)
                            iso_i   = min(D, min_{k in K_i} |origin_i - dest_k|)  (some robot
                                      will pass near task i's origin later)
                            near_i  = #{k behind : |dest_i - origin_k| <= 0.1 D} / max(1, M)
                            load    = M / (10 N)  (the same for every slot)
             executor robot + [near_j / D, share_j]
                            near_j  = min(D, min_{k behind} |p_j - origin_k|), p_j the robot's
                                      free position
                            share_j = #{k behind : j is the active robot with the nearest
                                      free position to origin_k} / max(1, M) (0 when M = 0)

             An observation without ``behind`` (None) is refused with a ValueError.

``"next"``   "rel" plus what committing a pair does to the next K = NEXT_K tasks behind the LA
             (the first K rows of ``obs.behind``, Q = their origins o_k; an EXTENSION of the
             paper's observation like "buf", docs/model.md): per candidate pair a one-step
             look-ahead on the fleet's free positions p_j (active robots). With
             m_k = min(D, min_j |p_j - o_k|) the nearest-robot distance of the next task k, and
             m_k(j -> i) = min(D, min_{j' != j} |p_j' - o_k|, |dest_i - o_k|) the same after
             robot j is sent to task i (it ends at dest_i)::

                 gain(i, j) = sum_{k in Q} (m_k - m_k(j -> i)) / (K D)
                              (> 0: the pair brings the fleet nearer the next K tasks)

             planner task + [next_gain_i = gain(i, b_i), next_near_i = min(D, min_k |dest_i - o_k|) / D]
                            b_i = task i's earliest-pick-up eligible robot (as in "rel")
             executor robot + [next_gain_j = gain(i, j)]   for the chosen task i

             With fewer than K tasks behind, Q is what there is (the sums still divide by K);
             with none, every "next" feature is 0 except next_near = 1.

``"nextt"``  "rel" plus a TIMED look-ahead (an EXTENSION of the paper's observation like "buf",
             docs/model.md): per candidate pair (LA slot i, robot j) the cost of the pair followed
             by BFO over the other real LA tasks and the first K = NEXT_K tasks behind the LA (the
             known work of a 10-task window), on the project's compiled kinematic engine
             (core/plan/engine.py: the same pick-up, delivery, free-time, SOC, LA-refill and
             epoch-timing rules as DispatchEnv) started from the observation alone::

                 J(i, j) = c(i, j) + sum of the costs c of BFO's pairs until the window is served
                 c = TRTO + alpha TTGT   (the environment's -reward; TTGT of a task behind the LA
                                          counts from the moment it enters the LA in the rollout)

             What the observation does not carry is left out: no charging stop is planned in the
             continuation (no docks; the SOC reserve rule still applies, with the LA tasks' real
             destination-to-dock distances and 0 for the tasks behind), and a robot's unstarted
             commitments start at its free time (engine.fleet_pending's rule for fleets that only
             count them). Then with d(i, j) = the pair's delivery time (pick-up estimate + pickup_s
             + t(origin-destination) + dropoff_s)::

             planner task + [cont_regret_i = (J(i, b_i) - min_{i' valid} J(i', b_i')) / T,
                             cont_done_i = (d(i, b_i) - now) / T]
             executor robot: those of "rel" (none added: measured, choosing the robot by
                             this 10-task J is worse than the earliest pick-up, docs/training.md)

             b_i as in "rel"; invalid slots get cont_regret = clip. A continuation that
             deadlocks (the reserve rule without charging) costs clip.
             Needs obs.behind (refused without it, like "buf" / "next") and the fields
             build_observation fills (v_max, a_max, n_pending, near_dock_m, cfg).

Masks
-----
Planner: candidates = ``obs.task_mask``; task pooling over the same slots
(padded copies are never pooled twice); robot pooling over robots that are
active and eligible for at least one LA task (all active robots if none is).
Executor: candidates = pooled robots = ``obs.elig[task_slot] & active``.

Batched versions (:func:`planner_batch`, :func:`executor_batch`,
:func:`collate`) stack B observations into padded tensors with boolean masks
(padding entries are zero features and False masks), the keyword arguments
that :class:`~mrta_ros.core.rl.networks.PlannerNet` and
:class:`~mrta_ros.core.rl.networks.ExecutorNet` take.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Dict, Iterator, List, Sequence

import numpy as np

FEATURE_VERSION = 1
LAYOUTS = ("paper", "pair", "pair3", "rel", "buf", "next", "nextt")

_PAPER_TASK = ("origin_x", "origin_y", "dest_x", "dest_y", "od_dist", "wait")
_PAPER_ROBOT = ("free_x", "free_y", "time_until_free", "soc")
_PAIR_TASK_EXTRA = ("best_pickup", "best_trto")
_PAIR_ROBOT_EXTRA = ("pickup", "trto", "ttgt", "pickup_rank")
TOPK = 3
_PAIR3_TASK_EXTRA = tuple(f"{name}_{r}" for r in range(TOPK) for name in ("pickup", "trto", "delay"))
_REL_TASK_EXTRA = ("rel_best_pickup", "pickup_regret", "best_robot_conflict")
_REL_ROBOT_EXTRA = ("pickup_regret", "trto_regret", "best_for_others")
_BUF_TASK_EXTRA = ("buf_chain", "buf_isolation", "buf_near_dest", "buf_load")
_BUF_ROBOT_EXTRA = ("buf_robot_near", "buf_robot_share")
BUF_NEAR_FRACTION = 0.1   # buf_near_dest counts behind-LA origins within this fraction of D
BUF_LOAD_PER_ROBOT = 10.0  # buf_load = M / (BUF_LOAD_PER_ROBOT * N)
_NEXT_TASK_EXTRA = ("next_gain", "next_near")
_NEXT_ROBOT_EXTRA = ("next_gain",)
NEXT_K = 5  # "next": the tasks behind the LA the look-ahead features cover (plan's 10-task window = LA 5 + 5)
#: how many tasks behind the LA each behind-reading layout reads (0 = the whole buffer): the
#: task_buffer's lookahead_behind_max, which mrta-dispatcher sets from the checkpoint's layout
BEHIND_READ = {"buf": 0, "next": NEXT_K, "nextt": NEXT_K}
BEHIND_LAYOUTS = tuple(BEHIND_READ)  # layouts that read obs.behind (the node graph must send it)
_NEXTT_TASK_EXTRA = ("cont_regret", "cont_done")
_REL_LAYOUTS = ("rel", "buf", "next", "nextt")
_PAIR_LAYOUTS = ("pair", "pair3") + _REL_LAYOUTS


@dataclass(frozen=True)
class FeatureSpec:
    """How raw observations become network inputs; serialisable with :meth:`to_dict`.

    Attributes:
        layout: ``"paper"`` or ``"pair"`` (see module docstring).
        time_scale_s: divisor for every time feature [s].
        clip: normalised features are clipped to [-clip, clip].
        version: feature code version; a checkpoint with another version is refused.
    """

    layout: str = "paper"
    time_scale_s: float = 100.0
    clip: float = 10.0
    version: int = FEATURE_VERSION
    task_names: tuple = field(init=False)
    robot_names: tuple = field(init=False)
    executor_robot_names: tuple = field(init=False)

    def __post_init__(self):
        if self.layout not in LAYOUTS:
            raise ValueError(f"FeatureSpec.layout must be one of {LAYOUTS}, got {self.layout!r}")
        if not (np.isfinite(self.time_scale_s) and self.time_scale_s > 0):
            raise ValueError(f"FeatureSpec.time_scale_s must be a positive number [s], got {self.time_scale_s!r}")
        if not (np.isfinite(self.clip) and self.clip > 0):
            raise ValueError(f"FeatureSpec.clip must be positive, got {self.clip!r}")
        if self.version != FEATURE_VERSION:
            raise ValueError(f"FeatureSpec version {self.version} is not supported (this code: {FEATURE_VERSION})")
        pair = self.layout in _PAIR_LAYOUTS
        rel = self.layout in _REL_LAYOUTS
        buf = self.layout == "buf"
        nxt = self.layout == "next"
        nxtt = self.layout == "nextt"
        task_extra = ((_PAIR_TASK_EXTRA if pair else ())
                      + (_PAIR3_TASK_EXTRA if self.layout in ("pair3",) + _REL_LAYOUTS else ())
                      + (_REL_TASK_EXTRA if rel else ()) + (_BUF_TASK_EXTRA if buf else ())
                      + (_NEXT_TASK_EXTRA if nxt else ()) + (_NEXTT_TASK_EXTRA if nxtt else ()))
        object.__setattr__(self, "task_names", _PAPER_TASK + task_extra)
        object.__setattr__(self, "robot_names", _PAPER_ROBOT)
        object.__setattr__(self, "executor_robot_names", _PAPER_ROBOT + (_PAIR_ROBOT_EXTRA if pair else ())
                           + (_REL_ROBOT_EXTRA if rel else ()) + (_BUF_ROBOT_EXTRA if buf else ())
                           + (_NEXT_ROBOT_EXTRA if nxt else ()))

    @property
    def task_dim(self) -> int:
        """Features per task (planner candidates and the executor's chosen task)."""
        return len(self.task_names)

    @property
    def robot_dim(self) -> int:
        """Features per robot in the planner."""
        return len(self.robot_names)

    @property
    def executor_robot_dim(self) -> int:
        """Features per robot in the executor."""
        return len(self.executor_robot_names)

    def to_dict(self) -> Dict[str, Any]:
        """Plain-type dict (stored in checkpoints); names included for the reader."""
        d = asdict(self)
        for k in ("task_names", "robot_names", "executor_robot_names"):
            d[k] = list(d[k])
        return d

    @classmethod
    def from_dict(cls, d: Dict[str, Any]) -> "FeatureSpec":
        """Inverse of :meth:`to_dict`; the derived name lists are checked, not trusted."""
        try:
            spec = cls(layout=d["layout"], time_scale_s=float(d["time_scale_s"]),
                       clip=float(d["clip"]), version=int(d["version"]))
        except KeyError as e:
            raise ValueError(f"feature spec dict lacks key {e.args[0]!r}") from None
        for k in ("task_names", "robot_names", "executor_robot_names"):
            if k in d and tuple(d[k]) != getattr(spec, k):
                raise ValueError(f"feature spec {k} {list(d[k])} does not match layout "
                                 f"{spec.layout!r} of version {spec.version}: {list(getattr(spec, k))}")
        return spec


# --------------------------------------------------------------------------- single observation

def _scales(obs, spec: FeatureSpec):
    W, H = (float(v) for v in np.asarray(obs.floor, dtype=np.float64)[:2])
    if not (W > 0 and H > 0):
        raise ValueError(f"obs.floor must be two positive sizes [m], got {obs.floor!r}")
    return W, H, float(np.hypot(W, H)), spec.time_scale_s


def _finish(x: np.ndarray, spec: FeatureSpec) -> np.ndarray:
    """NaN -> 0, then clipped to [-clip, clip] (so +-inf -> +-clip), as float32.

    The same values as ``np.clip(np.nan_to_num(x, nan=0, posinf=clip, neginf=-clip), -clip, clip)``
    (clip maps +-inf to +-clip, and a NaN, which clip keeps, is set to +0.0 after it), without
    nan_to_num's passes over the array (test_nextt_fast checks the two agree)."""
    y = np.clip(x, -spec.clip, spec.clip)
    nan = np.isnan(y)
    if nan.any():
        y[nan] = 0.0
    return y.astype(np.float32)


def _active(obs, n: int) -> np.ndarray:
    act = getattr(obs, "robot_active", None)
    return np.ones(n, dtype=bool) if act is None else np.asarray(act, dtype=bool)


def _task_paper(obs, W, H, D, T) -> np.ndarray:
    t = np.asarray(obs.tasks, dtype=np.float64)
    if t.ndim != 2 or t.shape[1] != 6:
        raise ValueError(f"obs.tasks must have shape (L, 6), got {t.shape}")
    return t / np.array([W, H, W, H, D, T])


def _robot_paper(obs, W, H, T) -> np.ndarray:
    r = np.asarray(obs.robots, dtype=np.float64)
    if r.ndim != 2 or r.shape[1] != 4:
        raise ValueError(f"obs.robots must have shape (N, 4), got {r.shape}")
    return r / np.array([W, H, T, 1.0])


def _masked_min(x: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Row-wise min of x (L, N) over mask; rows with no True use all columns."""
    use = np.where(mask.any(axis=1, keepdims=True), mask, True)
    return np.where(use, x, np.inf).min(axis=1)


def _first_stable(x: np.ndarray, k: int) -> np.ndarray:
    """``np.argsort(x, axis=1, kind="stable")[:, :k]`` of a 2-D x, without sorting whole rows.

    Exact: with v_r = the k-th smallest value of row r (np.partition, exact), the first k of the
    stable order are the k smallest of row r by (value, index), all of value <= v_r, so they are
    the first k of the stable order of the subset {c : x[r, c] <= v_r} (taken in index order).
    Rows with a NaN (where <= is no total order) and short rows (up to 64 entries, where the
    whole sort is the cheaper) are sorted whole."""
    L, N = x.shape
    if N <= max(k, 64) or np.isnan(x).any():
        return np.argsort(x, axis=1, kind="stable")[:, :k]
    v = np.partition(x, k - 1, axis=1)[:, k - 1]
    below = x <= v[:, None]
    if np.count_nonzero(below) == L * k:  # no ties at v_r: exactly k per row (row-major, by index)
        idx = np.nonzero(below)[1].reshape(L, k)
        return np.take_along_axis(idx, np.argsort(np.take_along_axis(x, idx, axis=1), axis=1, kind="stable"),
                                  axis=1)
    out = np.empty((L, k), dtype=np.int64)
    for r in range(L):
        idx = np.flatnonzero(x[r] <= v[r])
        out[r] = idx[np.argsort(x[r, idx], kind="stable")[:k]]
    return out


def _pair_task_extra(obs, e: np.ndarray, D: float, T: float, layout: str) -> np.ndarray:
    """Per-task pair features (L, 2) for "pair", (L, 2 + 3 TOPK) for "pair3"; e = eligible & active."""
    pick = np.asarray(obs.pickup_s, dtype=np.float64)
    trto = np.asarray(obs.trto_m, dtype=np.float64)
    cols = [_masked_min(pick, e)[:, None] / T, _masked_min(trto, e)[:, None] / D]
    if layout in ("pair3",) + _REL_LAYOUTS:
        use = np.where(e.any(axis=1, keepdims=True), e, True)
        order = _first_stable(np.where(use, pick, np.inf), TOPK)
        n_use = use.sum(axis=1)
        delay = np.broadcast_to(np.asarray(obs.robots, dtype=np.float64)[:, 2][None, :], pick.shape)
        rows = np.arange(pick.shape[0])
        for r in range(TOPK):
            j = order[rows, np.minimum(r, n_use - 1)]
            cols += [pick[rows, j][:, None] / T, trto[rows, j][:, None] / D, delay[rows, j][:, None] / T]
    if layout in _REL_LAYOUTS:
        cols += list(_rel_task_extra(obs, e, T).T[:, :, None])
    if layout == "buf":
        cols.append(_buf_task_extra(obs, D))
    if layout == "next":
        cols.append(_next_task_extra(obs, e, D))
    if layout == "nextt":
        cols.append(_nextt_task_extra(obs, e, T))
    return np.concatenate(cols, axis=1)


def _behind(obs) -> np.ndarray:
    """obs.behind as float (M, 4), or a ValueError saying how to get it."""
    b = getattr(obs, "behind", None)
    if b is None:
        raise ValueError(f"feature layouts {BEHIND_LAYOUTS} need the tasks behind the LA (obs.behind), which this "
                         "observation lacks: in the node graph start the task_buffer with "
                         "lookahead_buffer:=true (mrta-dispatcher does for such a checkpoint)")
    b = np.asarray(b, dtype=np.float64)
    if b.ndim != 2 or b.shape[1] != 4:
        raise ValueError(f"obs.behind must have shape (M, 4), got {b.shape}")
    return b


def _buf_task_extra(obs, D: float) -> np.ndarray:
    """The "buf" planner extras (L, 4): a summary of the known work around each LA task (docstring).

    One (L, L + M) matrix of squared distances per quantity, the LA columns masked to the other
    real tasks: few numpy calls, since at these sizes their overhead dominates."""
    t = np.asarray(obs.tasks, dtype=np.float64)
    b = _behind(obs)
    L, M, N = t.shape[0], b.shape[0], np.asarray(obs.robots).shape[0]
    real = np.asarray(obs.task_real, dtype=bool)
    la = np.asarray(obs.la_tasks)
    known = np.concatenate([t[:, :4], b], axis=0)                               # (L + M, 4)
    other = np.ones((L, L + M), dtype=bool)
    other[:, :L] = real[None, :] & (la[:, None] != la[None, :])
    chain2 = ((t[:, None, 2:4] - known[None, :, 0:2]) ** 2).sum(axis=2)         # dest_i - origin_k
    iso2 = ((t[:, None, 0:2] - known[None, :, 2:4]) ** 2).sum(axis=2)           # origin_i - dest_k
    big = D * D
    chain = np.sqrt(np.where(other, chain2, big).min(axis=1, initial=big))
    iso = np.sqrt(np.where(other, iso2, big).min(axis=1, initial=big))
    near = (chain2[:, L:] <= (BUF_NEAR_FRACTION * D) ** 2).sum(axis=1) / max(1, M)
    load = np.full(L, M / (BUF_LOAD_PER_ROBOT * max(1, N)))
    return np.stack([chain / D, iso / D, near, load], axis=1)


def _buf_robot_extra(obs, active: np.ndarray, D: float) -> np.ndarray:
    """The "buf" executor extras (N, 2): each robot's distance to the nearest behind-LA origin and
    its share of the behind-LA origins it is the nearest active robot to (docstring)."""
    b = _behind(obs)
    r = np.asarray(obs.robots, dtype=np.float64)
    M, N = b.shape[0], r.shape[0]
    d2 = ((r[:, None, 0:2] - b[None, :, 0:2]) ** 2).sum(axis=2)                # (N, M)
    near = np.sqrt(d2.min(axis=1, initial=D * D))
    share = np.zeros(N)
    if M and active.any():
        j = np.argmin(d2 if active.all() else np.where(active[:, None], d2, np.inf), axis=0)
        share = np.bincount(j, minlength=N)[:N] / M
    return np.stack([near / D, share], axis=1)


def _next_excl(obs, D: float):
    """For the "next" features: (m (K',), excl (N, K'), dd (L, K')) over the first K' = min(NEXT_K, M)
    tasks behind the LA. m_k = min(D, nearest active free position to origin o_k); excl[j, k] the
    same without robot j; dd[i, k] = |dest_i - o_k|."""
    q = _behind(obs)[:NEXT_K, 0:2]
    r = np.asarray(obs.robots, dtype=np.float64)[:, 0:2]
    t = np.asarray(obs.tasks, dtype=np.float64)
    N = r.shape[0]
    act = _active(obs, N)
    d = np.sqrt(((r[:, None, :] - q[None, :, :]) ** 2).sum(axis=2))           # (N, K')
    d = np.where(act[:, None], np.minimum(d, D), D)
    if N > 1:
        part = np.sort(d, axis=0)
        first, second = part[0], part[1]
    else:
        first = d.min(axis=0, initial=D)
        second = np.full_like(first, D)
    arg = np.argmin(d, axis=0) if N else np.zeros(q.shape[0], dtype=int)
    excl = np.where(np.arange(N)[:, None] == arg[None, :], second[None, :], first[None, :])
    dd = np.sqrt(((t[:, None, 2:4] - q[None, :, :]) ** 2).sum(axis=2))        # (L, K')
    return first, excl, dd


def _next_task_extra(obs, e: np.ndarray, D: float) -> np.ndarray:
    """The "next" planner extras (L, 2): gain(i, b_i) and next_near_i (module docstring)."""
    m, excl, dd = _next_excl(obs, D)
    b = _best_robots(obs, e)
    after = np.minimum(excl[b], dd)                                             # (L, K')
    gain = (m[None, :] - after).sum(axis=1) / (NEXT_K * D)
    near = np.minimum(D, dd.min(axis=1, initial=D)) / D
    return np.stack([gain, near], axis=1)


def _next_robot_extra(obs, i: int, D: float) -> np.ndarray:
    """The "next" executor extras (N, 1): gain(i, j) of each robot j for the chosen task i."""
    m, excl, dd = _next_excl(obs, D)
    after = np.minimum(excl, dd[i][None, :])                                    # (N, K')
    return ((m[None, :] - after).sum(axis=1) / (NEXT_K * D))[:, None]



def _window_behind(obs) -> np.ndarray:
    """The first NEXT_K tasks behind the LA (float (K, 4)) of an observation that carries what the
    "nextt" continuation needs, or a ValueError naming what it lacks."""
    need = [k for k in ("v_max", "a_max", "n_pending", "near_dock_m", "cfg") if getattr(obs, k, None) is None]
    if need:
        raise ValueError(f"feature layout 'nextt' needs the observation's {need} (core.env.build_observation "
                         "fills them)")
    return _behind(obs)[:NEXT_K]


def cont_view(obs):
    """The :class:`~mrta_ros.core.plan.engine.PlanView` of the observation's known window: the real
    LA tasks and the first NEXT_K behind the LA, the fleet's free-state, no docks (module
    docstring, "nextt")."""
    from ..plan import engine as E

    b = _window_behind(obs)
    cfg = obs.cfg
    real = np.flatnonzero(np.asarray(obs.task_real, dtype=bool))
    t = np.asarray(obs.tasks, dtype=np.float64)
    r = np.asarray(obs.robots, dtype=np.float64)
    N, K = r.shape[0], b.shape[0]
    npend = np.asarray(obs.n_pending, dtype=np.int64)
    failed = (~np.asarray(obs.robot_ok, dtype=bool) & (npend < cfg.max_unstarted)) | ~_active(obs, N)
    free_time = obs.now + r[:, 2]
    return E.PlanView(
        now=float(obs.now), ids=list(range(len(real) + K)),
        origin=np.concatenate([t[real, 0:2], b[:, 0:2]]), dest=np.concatenate([t[real, 2:4], b[:, 2:4]]),
        near_dock_m=np.concatenate([np.asarray(obs.near_dock_m, dtype=np.float64)[real], np.zeros(K)]),
        la_entry=np.concatenate([np.asarray(obs.la_entry, dtype=np.float64)[real], np.full(K, np.nan)]),
        free_time=free_time, free_pos=r[:, 0:2].copy(), free_soc=r[:, 3].copy(),
        v_max=np.asarray(obs.v_max, dtype=np.float64), a_max=np.asarray(obs.a_max, dtype=np.float64),
        failed=failed, pending=[[float(free_time[j])] * int(npend[j]) for j in range(N)],
        dock_xy=np.zeros((0, 2)), dock_free=np.zeros(0))


def _cont_snapshot(obs, advance: bool = True):
    """The engine state of :func:`cont_view` at its open epoch, built directly (the arrays
    ``engine.snapshot_view`` makes of that view, without its per-field bookkeeping: this runs at
    every decision; test_nextt_obs checks the two are equal). ``advance=False``: before the
    advance to that epoch (``pick`` / ``elig`` None, ``nla`` -2)."""
    from ..plan import engine as E

    b = _window_behind(obs)
    cfg = obs.cfg
    real = np.asarray(obs.task_real, dtype=bool)
    n_la = int(real.sum())
    t = np.asarray(obs.tasks, dtype=np.float64)
    r = np.asarray(obs.robots, dtype=np.float64)
    N, K = r.shape[0], b.shape[0]
    m = n_la + K
    npend = np.asarray(obs.n_pending, dtype=np.int64).reshape(N)
    sn = E.Snapshot.__new__(E.Snapshot)
    tk = np.empty((m, 6))
    tk[:n_la, 0:4] = t[:n_la, 0:4]  # real slots come first (padding repeats slot 0 after them)
    tk[n_la:, 0:4] = b
    tk[:, E.ARR] = -np.inf
    tk[:n_la, E.NEAR] = np.asarray(obs.near_dock_m, dtype=np.float64)[:n_la]
    tk[n_la:, E.NEAR] = 0.0
    sn.tk = tk
    sn.st = np.full(m, E.WAITING, dtype=np.int64)
    la = np.full(m, np.nan)
    la[:n_la] = np.asarray(obs.la_entry, dtype=np.float64)[:n_la]
    sn.la = la
    sn.task_of = np.arange(m, dtype=np.int64)
    fl = np.empty((N, 6))
    fl[:, E.FT] = obs.now + r[:, 2]
    fl[:, E.FX:E.FY + 1] = r[:, 0:2]
    fl[:, E.FS] = r[:, 3]
    fl[:, E.FV] = np.asarray(obs.v_max, dtype=np.float64)
    fl[:, E.FA] = np.asarray(obs.a_max, dtype=np.float64)
    sn.fl = fl
    q = max(cfg.max_unstarted, int(npend.max(initial=0))) + 1
    sn.pend = np.where(np.arange(q)[None, :] < npend[:, None], fl[:, E.FT:E.FT + 1], 0.0)
    sn.npend = npend.copy()
    sn.failed = ((~np.asarray(obs.robot_ok, dtype=bool) & (npend < cfg.max_unstarted))
                 | ~_active(obs, N)).astype(np.int64)
    sn.dk = np.zeros((0, 3))
    sn.sc = np.array([float(obs.now), 0.0])
    sn.si = np.array([m, 0, 0, 0, 0], dtype=np.int64)
    sn.cf = np.array([cfg.battery_capacity_m, cfg.charge_threshold, cfg.charge_rate_factor, cfg.reserve_soc,
                      cfg.pickup_s, cfg.dropoff_s, cfg.alpha, cfg.la_length, cfg.max_unstarted], dtype=float)
    L = cfg.la_length
    sn.la_idx = np.zeros(L, dtype=np.int64)
    sn.pick = np.zeros((L, N)) if advance else None
    sn.elig = np.zeros((L, N), dtype=np.bool_) if advance else None
    sn.nla = -2
    if advance:
        sn.advance()
    return sn


def _engine_cf(cfg) -> np.ndarray:
    """The engine's config vector ``cf`` of a ModelConfig (as engine.snapshot_view builds it)."""
    return np.array([cfg.battery_capacity_m, cfg.charge_threshold, cfg.charge_rate_factor, cfg.reserve_soc,
                     cfg.pickup_s, cfg.dropoff_s, cfg.alpha, cfg.la_length, cfg.max_unstarted], dtype=float)


def continuation_costs(obs, slots, robots, *, reference: bool = False) -> np.ndarray:
    """J(i, j) [m + s] of each candidate pair (LA slot slots[c], robot robots[c]): the pair's cost
    plus BFO's over the rest of the observation's known window (module docstring, "nextt");
    engine.BIG where the continuation deadlocks. The pairs must be eligible (obs.elig).

    By ``engine.continuation_scores`` (for large fleets and windows the same BFO commits with an
    exact, proven pruning of the robots: equal to the bit); ``reference=True`` runs
    ``engine.score_candidates`` with depth 1 (the oracle of test_nextt_fast.py)."""
    from ..plan import engine as E

    cand_t = np.asarray(slots, dtype=np.int64)  # local task s = real LA slot s (the LA first, in order)
    cand_r = np.asarray(robots, dtype=np.int64)
    if not reference:  # the state of _cont_snapshot(obs, advance=False), built in the kernel
        b = _window_behind(obs)
        cfg = obs.cfg
        r = np.asarray(obs.robots, dtype=np.float64)
        N = r.shape[0]
        npend = np.asarray(obs.n_pending, dtype=np.int64).reshape(N)
        failed = ((~np.asarray(obs.robot_ok, dtype=bool) & (npend < cfg.max_unstarted))
                  | ~_active(obs, N)).astype(np.int64)
        out = np.empty(len(cand_t))
        c = np.ascontiguousarray  # one compiled signature whatever the observation's arrays' layout
        E.window_scores(c(obs.tasks, dtype=np.float64), int(np.count_nonzero(obs.task_real)), c(b),
                        c(obs.near_dock_m, dtype=np.float64), c(obs.la_entry, dtype=np.float64), c(r),
                        c(obs.v_max, dtype=np.float64), c(obs.a_max, dtype=np.float64), c(npend), failed,
                        float(obs.now), _engine_cf(cfg), c(cand_t), c(cand_r), E.PRUNE_K, out)
        return out
    sn = _cont_snapshot(obs)
    s1 = np.empty(len(cand_t))  # score_candidates fills it
    s2 = np.empty(len(cand_t))
    E.score_candidates(sn.fl, sn.pend, sn.npend, sn.failed, sn.dk, sn.tk, sn.la, sn.st, sn.sc, sn.si, sn.cf,
                       sn.la_idx, cand_t, cand_r, 1, 1, 0, s1, s2, np.zeros(1, dtype=np.int64), 0)
    return s1


def pair_delivery_s(obs, slots, robots) -> np.ndarray:
    """Delivery time relative to now [s] of each pair (slot, robot) if committed now: the pick-up
    estimate obs.pickup_s + pickup_s + t(origin-destination) + dropoff_s (KinematicFleet.commit)."""
    from ..kinematics import travel_time

    slots, robots = np.asarray(slots, dtype=np.int64), np.asarray(robots, dtype=np.int64)
    od = np.asarray(obs.tasks, dtype=np.float64)[slots, 4]
    t2 = travel_time(od, np.asarray(obs.v_max)[robots], np.asarray(obs.a_max)[robots])
    return np.asarray(obs.pickup_s, dtype=np.float64)[slots, robots] + obs.cfg.pickup_s + t2 + obs.cfg.dropoff_s


def _nextt_task_extra(obs, e: np.ndarray, T: float) -> np.ndarray:
    """The "nextt" planner extras (L, 2): cont_regret_i and cont_done_i of the pair (i, b_i)."""
    L = e.shape[0]
    valid = np.asarray(obs.task_mask, dtype=bool)
    b = _best_robots(obs, e)
    out = np.zeros((L, 2))
    out[:, 0] = np.inf  # invalid slots: clipped
    v = np.flatnonzero(valid & e[np.arange(L), b])
    if len(v):
        j = continuation_costs(obs, v, b[v])
        out[v, 0] = (j - j.min()) / T
    out[:, 1] = pair_delivery_s(obs, np.arange(L), b) / T
    return out


def _best_robots(obs, e: np.ndarray) -> np.ndarray:
    """Per LA slot, the eligible robot of the earliest pick-up (over all robots when none is eligible)."""
    pick = np.asarray(obs.pickup_s, dtype=np.float64)
    use = np.where(e.any(axis=1, keepdims=True), e, True)
    return np.argmin(np.where(use, pick, np.inf), axis=1)


def _rel_task_extra(obs, e: np.ndarray, T: float) -> np.ndarray:
    """The "rel" planner extras (L, 3), comparisons across the valid LA tasks (see module docstring)."""
    pick = np.asarray(obs.pickup_s, dtype=np.float64)
    valid = np.asarray(obs.task_mask, dtype=bool)
    use = np.where(e.any(axis=1, keepdims=True), e, True)
    srt = np.sort(np.where(use, pick, np.inf), axis=1)
    best = srt[:, 0]
    second = np.where(np.isfinite(srt[:, 1]), srt[:, 1], best) if srt.shape[1] > 1 else best
    ref = best[valid].min() if valid.any() else best.min()
    j = _best_robots(obs, e)
    same = (j[:, None] == j[None, :]) & valid[None, :]
    np.fill_diagonal(same, False)
    n_other = max(1, int(valid.sum()) - 1)
    return np.stack([(best - ref) / T, (second - best) / T, same.sum(axis=1) / n_other], axis=1)


@dataclass
class PlannerInputs:
    """Planner inputs of one observation. Iterating yields ``(task_feats, robot_feats, task_mask)``.

    Attributes:
        task_feats: (L, Ft) float32
        robot_feats: (N, Fr) float32
        task_mask: (L,) bool, valid candidate tasks (also the task pooling mask)
        robot_mask: (N,) bool, robots pooled
    """

    task_feats: np.ndarray
    robot_feats: np.ndarray
    task_mask: np.ndarray
    robot_mask: np.ndarray

    def __iter__(self) -> Iterator[np.ndarray]:
        return iter((self.task_feats, self.robot_feats, self.task_mask))

    def as_dict(self) -> Dict[str, np.ndarray]:
        """Keyword arguments of ``PlannerNet.forward`` (unbatched numpy)."""
        return {"task_feats": self.task_feats, "task_mask": self.task_mask,
                "robot_feats": self.robot_feats, "robot_mask": self.robot_mask}


@dataclass
class ExecutorInputs:
    """Executor inputs of one observation and chosen task slot.

    Iterating yields ``(task_feats, chosen_task_feat, robot_feats, robot_mask)``.

    Attributes:
        task_feats: (L, Ft) float32, all LA tasks (not used by ExecutorNet; kept for analysis)
        chosen_task_feat: (Ft,) float32
        robot_feats: (N, Fr') float32
        robot_mask: (N,) bool, valid candidate robots (= pooled robots)
    """

    task_feats: np.ndarray
    chosen_task_feat: np.ndarray
    robot_feats: np.ndarray
    robot_mask: np.ndarray

    def __iter__(self) -> Iterator[np.ndarray]:
        return iter((self.task_feats, self.chosen_task_feat, self.robot_feats, self.robot_mask))

    def as_dict(self) -> Dict[str, np.ndarray]:
        """Keyword arguments of ``ExecutorNet.forward`` (unbatched numpy)."""
        return {"chosen_task_feat": self.chosen_task_feat, "robot_feats": self.robot_feats,
                "robot_mask": self.robot_mask}


def planner_inputs(obs, spec: FeatureSpec) -> PlannerInputs:
    """Planner features of one observation (see module docstring for the layout)."""
    W, H, D, T = _scales(obs, spec)
    tf = _task_paper(obs, W, H, D, T)
    rf = _robot_paper(obs, W, H, T)
    L, N = tf.shape[0], rf.shape[0]
    elig = np.asarray(obs.elig, dtype=bool)
    if elig.shape != (L, N):
        raise ValueError(f"obs.elig must have shape (L, N) = {(L, N)}, got {elig.shape}")
    active = _active(obs, N)
    task_mask = np.asarray(obs.task_mask, dtype=bool)
    if task_mask.shape != (L,):
        raise ValueError(f"obs.task_mask must have shape ({L},), got {task_mask.shape}")
    if spec.layout in _PAIR_LAYOUTS:
        tf = np.concatenate([tf, _pair_task_extra(obs, elig & active[None, :], D, T, spec.layout)], axis=1)
    robot_mask = active & elig[task_mask].any(axis=0)
    if not robot_mask.any():
        robot_mask = active if active.any() else np.ones(N, dtype=bool)
    return PlannerInputs(_finish(tf, spec), _finish(rf, spec), task_mask.copy(), robot_mask)


def executor_inputs(obs, task_slot: int, spec: FeatureSpec, task_feats: np.ndarray | None = None) -> ExecutorInputs:
    """Executor features of one observation given the planner's chosen LA slot.

    ``task_feats``: the planner's ``planner_inputs(obs, spec).task_feats`` of this same
    observation, if the caller has them (the policy does): the task features are the same
    for both agents, so they are not computed twice."""
    W, H, D, T = _scales(obs, spec)
    tf = _task_paper(obs, W, H, D, T)
    L = tf.shape[0]
    if not (0 <= int(task_slot) < L):
        raise ValueError(f"task_slot {task_slot} outside the look-ahead of length {L}")
    i = int(task_slot)
    rf = _robot_paper(obs, W, H, T)
    N = rf.shape[0]
    elig = np.asarray(obs.elig, dtype=bool)
    if elig.shape != (L, N):
        raise ValueError(f"obs.elig must have shape (L, N) = {(L, N)}, got {elig.shape}")
    active = _active(obs, N)
    mask = elig[i] & active
    if spec.layout in _PAIR_LAYOUTS:
        pick = np.asarray(obs.pickup_s, dtype=np.float64)[i]
        trto = np.asarray(obs.trto_m, dtype=np.float64)[i]
        if task_feats is None:
            tf = np.concatenate([tf, _pair_task_extra(obs, elig & active[None, :], D, T, spec.layout)], axis=1)
        # the columns are written into one array (the values of the concatenation of the paper's,
        # the pair's and rel's column blocks, without building each block)
        width = 8 + (3 if spec.layout in _REL_LAYOUTS else 0)
        x = np.empty((N, width))
        x[:, :4] = rf
        # rank among eligible robots: stable argsort, ineligible pushed to the end
        n_e = int(np.count_nonzero(mask))
        order = np.argsort(np.where(mask, pick, np.inf), kind="stable")
        rank = np.empty(N, dtype=np.float64)
        rank[order] = np.arange(N, dtype=np.float64)
        x[:, 4] = pick / T
        x[:, 5] = trto / D
        x[:, 6] = np.asarray(obs.ttgt_s, dtype=np.float64)[i] / T
        x[:, 7] = np.where(mask, rank / max(1, n_e - 1), 1.0)
        if spec.layout in _REL_LAYOUTS:
            if n_e:
                p0, d0 = pick[mask].min(), trto[mask].min()
            else:
                p0, d0 = pick.min(), trto.min()
            others = np.asarray(obs.task_mask, dtype=bool).copy()
            others[i] = False
            best = _best_robots(obs, elig & active[None, :])[others]
            x[:, 8] = (pick - p0) / T
            x[:, 9] = (trto - d0) / D
            x[:, 10] = np.bincount(best, minlength=N)[:N] / max(1, L - 1)
        rf = x
        if spec.layout == "buf":
            rf = np.concatenate([rf, _buf_robot_extra(obs, active, D)], axis=1)
        if spec.layout == "next":
            rf = np.concatenate([rf, _next_robot_extra(obs, i, D)], axis=1)
    if task_feats is not None:
        if task_feats.shape != (L, spec.task_dim):
            raise ValueError(f"task_feats must have shape {(L, spec.task_dim)}, got {task_feats.shape}")
        tf = task_feats
    else:
        tf = _finish(tf, spec)
    return ExecutorInputs(tf, tf[i].copy(), _finish(rf, spec), mask)


# --------------------------------------------------------------------------- batching

def collate(items: Sequence[Dict[str, np.ndarray]]):
    """Stack unbatched input dicts into padded torch tensors.

    Arrays with a leading entity axis (``*_feats`` of ndim 2, ``*_mask`` of ndim 1)
    are padded along it to the longest in the batch with zeros / False; other
    arrays (``chosen_task_feat``) are stacked. Returns a dict of tensors
    (float32 features, bool masks) with a leading batch axis B.
    """
    import torch

    if len(items) == 0:
        raise ValueError("collate needs at least one item")
    out = {}
    for key in items[0]:
        arrs = [np.asarray(it[key]) for it in items]
        if arrs[0].ndim == 0 or key == "chosen_task_feat":
            stacked = np.stack(arrs)
        else:
            n_max = max(a.shape[0] for a in arrs)
            shape = (len(arrs), n_max) + arrs[0].shape[1:]
            stacked = np.zeros(shape, dtype=arrs[0].dtype)
            for b, a in enumerate(arrs):
                stacked[b, : a.shape[0]] = a
        out[key] = torch.from_numpy(stacked)
    return out


def planner_batch(observations: Sequence[Any], spec: FeatureSpec):
    """Padded planner tensors for B observations (keyword args of ``PlannerNet``)."""
    return collate([planner_inputs(o, spec).as_dict() for o in observations])


def executor_batch(observations: Sequence[Any], task_slots: Sequence[int], spec: FeatureSpec):
    """Padded executor tensors for B (observation, chosen slot) pairs (kwargs of ``ExecutorNet``)."""
    if len(observations) != len(task_slots):
        raise ValueError(f"{len(observations)} observations but {len(task_slots)} task slots")
    return collate([executor_inputs(o, s, spec).as_dict() for o, s in zip(observations, task_slots, strict=True)])


__all__: List[str] = ["FeatureSpec", "FEATURE_VERSION", "LAYOUTS", "BEHIND_LAYOUTS", "BEHIND_READ", "NEXT_K",
                      "PlannerInputs",
                      "ExecutorInputs", "planner_inputs", "continuation_costs", "pair_delivery_s", "cont_view",
                      "executor_inputs", "collate", "planner_batch", "executor_batch"]
