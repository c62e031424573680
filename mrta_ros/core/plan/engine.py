"""A compiled (numba) copy of DispatchEnv's kinematic dispatch step, for rollouts.

The engine holds a snapshot of a :class:`~mrta_ros.core.env.DispatchEnv` with a
:class:`~mrta_ros.core.env.KinematicFleet` at an open decision epoch and replays the
environment's rules on flat arrays (SPEC.md "Queues and decisions", docs/model.md):

* buffer and LA: tasks in buffer order; the LA is the first L of them; a task's LA-entry
  time is set the first time it is in the LA; arrivals are admitted when ``now`` reaches
  them (cancelled ones never are, but their arrival still is an event, as in the env);
* epochs: the buffer is non-empty, some robot is idle (``free_time <= now``, not failed) and
  some (LA task, robot) pair is eligible: robot not failed, fewer than Q unstarted
  commitments, ``soc - (d1 + od + d_dock) / C >= reserve``;
* commit: ``exec_start = max(now, free_time)``, pick-up ``exec_start + t(d1) + pickup_s``,
  delivery ``pickup + t(od) + dropoff_s``, SOC drops by ``(d1 + od) / C``; below the
  threshold the robot reserves the dock where it starts charging earliest (dock reservations
  ``dock_free``); a commitment that starts later is an unstarted one until then;
* the stuck rule: at a poll with no eligible pair, an idle robot that can serve no LA task
  and is not full goes charging;
* time moves to the next arrival, the next moment a robot becomes free, or the next start
  of an unstarted commitment; none of these with work left is a deadlock.

The cost of a committed pair is the env's ``-reward``: ``TRTO + alpha * TTGT`` with
``TRTO = d1`` and ``TTGT = exec_start - la_entry``. Every expression is evaluated in the
same order as in env.py / kinematics.py, so decisions and costs equal the environment's to
rounding (test/test_plan.py checks decision for decision, costs to 1e-9).

Faults are not simulated after the snapshot (a planner cannot know them); failed robots
at the snapshot stay failed. Tasks are indexed locally: the buffer first (in buffer
order), then the not-yet-arrived tasks given to :func:`snapshot` (in arrival order), so
buffer order is index order throughout a rollout.

For the "nextt" features' continuation (a window of ~10 tasks, possibly 1000 robots),
:func:`continuation_scores` gives :func:`score_candidates`' depth-1 scores through
:func:`pruned_scores`: the same BFO commits with each epoch's pair found among a few robots per
task, with a proof that no other robot can be BFO's (:func:`pruned_bfo_pair`), equal to the bit.

Back end: numba ``njit(cache=True)``; with MRTA_NO_NUMBA=1 (or no numba) the same functions
run as plain Python (correct, about 100x slower).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, replace

import numpy as np

from ..kinematics import nearest_dock_distance

NUMBA_OK = False
if os.environ.get("MRTA_NO_NUMBA", "") in ("", "0"):
    try:
        from numba import njit as _njit
        NUMBA_OK = True
    except Exception:  # noqa: BLE001 - no numba or a broken llvmlite: plain Python
        NUMBA_OK = False


def _jit(fn):
    if not NUMBA_OK:
        return fn
    try:
        return _njit(cache=True, nogil=True)(fn)
    except RuntimeError:  # no cache locator
        return _njit(cache=False, nogil=True)(fn)


def _jit_inline(fn):
    """_jit with numba's IR inlining: for small helpers called in hot loops with array arguments
    (a call that is not inlined costs the arrays' reference counting, ~100 ns)."""
    if not NUMBA_OK:
        return fn
    try:
        return _njit(cache=True, nogil=True, inline="always")(fn)
    except RuntimeError:
        return _njit(cache=False, nogil=True, inline="always")(fn)


# columns of the robot table ``fl`` and the static task table ``tk``; the config vector ``cf``
FT, FX, FY, FS, FV, FA = range(6)
OX, OY, TX, TY, ARR, NEAR = range(6)
C_CAP, C_THR, C_RATE, C_RES, C_PICK, C_DROP, C_ALPHA, C_L, C_Q = range(9)
# task status
NOT_ARRIVED, WAITING, COMMITTED, CANCELLED = 0, 1, 2, 3
# integer scalars ``si``: next arrival index, head (first index that may still wait),
# charges, deadlock flag, decisions; float scalars ``sc``: now, accumulated cost
S_NEXT, S_HEAD, S_CHARGES, S_DEAD, S_DEC = range(5)
T_NOW, T_COST = range(2)
ADV_DONE, ADV_DEADLOCK = 0, -1
BIG = 1e18  # cost of a rollout that deadlocks (never chosen over a finished one)


# ------------------------------------------------------------------------------ kernels
@_jit
def _tt(d, v, a):
    """travel_time: trapezoid d/v + v/a if d >= v^2/a, else triangle 2 sqrt(d/a)."""
    if d >= v * v / a:
        return d / v + v / a
    return 2.0 * np.sqrt(d / a)


@_jit
def _plan_charge(j, ready, fl, dk, cf, si):
    """KinematicFleet.plan_charge: the dock where robot j starts charging earliest."""
    nd = dk.shape[0]
    if nd == 0:
        return
    best = -1
    best_start = np.inf
    best_d = 0.0
    for k in range(nd):
        dx = dk[k, 0] - fl[j, FX]
        dy = dk[k, 1] - fl[j, FY]
        d = np.sqrt(dx * dx + dy * dy)
        arrive = ready + _tt(d, fl[j, FV], fl[j, FA])
        start = max(arrive, dk[k, 2])
        if best < 0 or start < best_start:
            best, best_start, best_d = k, start, d
    soc_arrive = fl[j, FS] - best_d / cf[C_CAP]
    rate = cf[C_RATE] * fl[j, FV] / cf[C_CAP]
    end = best_start + (1.0 - soc_arrive) / rate
    dk[best, 2] = end
    si[S_CHARGES] += 1
    fl[j, FT] = end
    fl[j, FX] = dk[best, 0]
    fl[j, FY] = dk[best, 1]
    fl[j, FS] = 1.0


@_jit_inline
def _to_next_event(na, now, fl, pend, npend, tk, sc, si):
    """The tail of the event loop, shared by :func:`advance` and :func:`pruned_advance`: the
    clock moves to the next event after ``now`` (the next arrival ``tk[na]``, a robot's free
    time, a pending start) and the starts that have passed are dropped; returns False (and
    sets ``S_DEAD``) when no event is left."""
    M = tk.shape[0]
    N = fl.shape[0]
    t_next = np.inf
    if na < M:
        t_next = tk[na, ARR]
    for j in range(N):
        if fl[j, FT] > now and fl[j, FT] < t_next:
            t_next = fl[j, FT]
        for q in range(npend[j]):
            if pend[j, q] > now and pend[j, q] < t_next:
                t_next = pend[j, q]
    if not np.isfinite(t_next):
        si[S_DEAD] = 1
        return False
    sc[T_NOW] = t_next
    for j in range(N):  # _sync_pending: drop the starts that have passed
        n = 0
        for q in range(npend[j]):
            if pend[j, q] > t_next:
                pend[j, n] = pend[j, q]
                n += 1
        npend[j] = n
    return True


@_jit_inline
def _open_lookahead(tk, la, st, now, si, L, la_idx):
    """The head of the event loop at time ``now``, shared by :func:`advance` and
    :func:`pruned_advance`: tasks arrived by ``now`` become WAITING, the head moves past
    committed ones, and the first ``L`` waiting tasks are written to ``la_idx`` (a task's
    look-ahead entry time ``la`` set when it first enters); returns their number."""
    M = tk.shape[0]
    na = si[S_NEXT]
    while na < M and tk[na, ARR] <= now:
        if st[na] == NOT_ARRIVED:
            st[na] = WAITING
        na += 1
    si[S_NEXT] = na
    h = si[S_HEAD]
    while h < na and st[h] != WAITING:
        h += 1
    si[S_HEAD] = h
    nla = 0
    i = h
    while i < na and nla < L:
        if st[i] == WAITING:
            la_idx[nla] = i
            nla += 1
            if np.isnan(la[i]):
                la[i] = now
        i += 1
    return nla


@_jit
def advance(fl, pend, npend, failed, dk, tk, la, st, sc, si, cf, la_idx, pick, elig):
    """Run the event loop until a decision epoch; returns the number of real LA tasks there
    (``la_idx``, ``pick`` = estimated pick-up times, ``elig`` filled), ADV_DONE when every
    task is committed, ADV_DEADLOCK when no event is left but work is."""
    M = tk.shape[0]
    N = fl.shape[0]
    L = int(cf[C_L])
    Q = int(cf[C_Q])
    while True:
        now = sc[T_NOW]
        nla = _open_lookahead(tk, la, st, now, si, L, la_idx)
        na = si[S_NEXT]
        if na >= M and nla == 0:
            return ADV_DONE
        if nla > 0:
            any_idle = False
            for j in range(N):
                if fl[j, FT] <= now and failed[j] == 0:
                    any_idle = True
            if any_idle:
                any_ok = False
                for s in range(nla):
                    t = la_idx[s]
                    dox = tk[t, OX] - tk[t, TX]
                    doy = tk[t, OY] - tk[t, TY]
                    od = np.sqrt(dox * dox + doy * doy)
                    rest = od + tk[t, NEAR]
                    for j in range(N):
                        ex = max(now, fl[j, FT])
                        dx = fl[j, FX] - tk[t, OX]
                        dy = fl[j, FY] - tk[t, OY]
                        d1 = np.sqrt(dx * dx + dy * dy)
                        pick[s, j] = ex + _tt(d1, fl[j, FV], fl[j, FA])
                        need = (d1 + rest) / cf[C_CAP]
                        ok = npend[j] < Q and failed[j] == 0 and fl[j, FS] - need >= cf[C_RES]
                        elig[s, j] = ok
                        if ok:
                            any_ok = True
                if any_ok:
                    return nla
                for j in range(N):  # the stuck rule
                    if fl[j, FT] <= now and failed[j] == 0 and fl[j, FS] < 1.0:
                        e = False
                        for s in range(nla):
                            if elig[s, j]:
                                e = True
                        if not e:
                            _plan_charge(j, now, fl, dk, cf, si)
        if not _to_next_event(na, now, fl, pend, npend, tk, sc, si):
            return ADV_DEADLOCK


@_jit
def commit(t, j, fl, pend, npend, dk, tk, la, st, sc, si, cf):
    """Commit local task t to robot j at ``now``; returns the pair's cost TRTO + alpha TTGT."""
    now = sc[T_NOW]
    ex = max(now, fl[j, FT])
    dx = fl[j, FX] - tk[t, OX]
    dy = fl[j, FY] - tk[t, OY]
    d1 = np.sqrt(dx * dx + dy * dy)
    ex2 = tk[t, OX] - tk[t, TX]
    ey2 = tk[t, OY] - tk[t, TY]
    d2 = np.sqrt(ex2 * ex2 + ey2 * ey2)
    t1 = _tt(d1, fl[j, FV], fl[j, FA])
    t2 = _tt(d2, fl[j, FV], fl[j, FA])
    pickup = ex + t1 + cf[C_PICK]
    delivery = pickup + t2 + cf[C_DROP]
    if ex > now:
        if npend[j] < pend.shape[1]:
            pend[j, npend[j]] = ex
            npend[j] += 1
    fl[j, FT] = delivery
    fl[j, FX] = tk[t, TX]
    fl[j, FY] = tk[t, TY]
    fl[j, FS] -= (d1 + d2) / cf[C_CAP]
    if fl[j, FS] < cf[C_THR]:
        _plan_charge(j, delivery, fl, dk, cf, si)
    st[t] = COMMITTED
    si[S_DEC] += 1
    cost = d1 + cf[C_ALPHA] * (ex - la[t])
    sc[T_COST] += cost
    return cost


@_jit
def bfo_pair(nla, N, pick, elig):
    """BFO: the eligible pair with the earliest pick-up, row-major first (slot, robot)."""
    best = -1
    bt = np.inf
    for s in range(nla):
        for j in range(N):
            if elig[s, j] and (best < 0 or pick[s, j] < bt):
                best = s * N + j
                bt = pick[s, j]
    return best


@_jit
def top_pairs(nla, N, pick, elig, k, out):
    """The k eligible pairs in BFO's order (pick-up time, then slot, then robot) into
    ``out`` (flat s * N + j); returns how many."""
    n = 0
    for s in range(nla):
        for j in range(N):
            if not elig[s, j]:
                continue
            v = pick[s, j]
            f = s * N + j
            # insertion into the sorted first n (strictly later ones move back: stable order)
            pos = n
            while pos > 0 and pick[out[pos - 1] // N, out[pos - 1] % N] > v:
                pos -= 1
            if pos >= k:
                continue
            last = n if n < k else k - 1
            q = last
            while q > pos:
                out[q] = out[q - 1]
                q -= 1
            out[pos] = f
            if n < k:
                n += 1
    return n


@_jit
def _copy(src_fl, src_pend, src_npend, src_dk, src_la, src_st, src_sc, src_si,
          fl, pend, npend, dk, la, st, sc, si):
    fl[:, :] = src_fl
    pend[:, :] = src_pend
    npend[:] = src_npend
    dk[:, :] = src_dk
    la[:] = src_la
    st[:] = src_st
    sc[:] = src_sc
    si[:] = src_si


@_jit
def _scratch(fl, pend, npend, dk, la, st, sc, si, L):
    """Uninitialised arrays shaped like the state's, for one branch (filled by :func:`_copy`),
    plus the ``la_idx`` / ``pick`` / ``elig`` work arrays of an LA of ``L``."""
    N = fl.shape[0]
    return (np.empty_like(fl), np.empty_like(pend), np.empty_like(npend), np.empty_like(dk),
            np.empty_like(la), np.empty_like(st), np.empty_like(sc), np.empty_like(si),
            np.empty(L, dtype=np.int64), np.empty((L, N)), np.empty((L, N), dtype=np.bool_))


@_jit
def bfo_rollout(fl, pend, npend, failed, dk, tk, la, st, sc, si, cf, la_idx, pick, elig, work):
    """BFO from the state's open epoch (or its next one) to the end; returns the cost added.
    ``work[0]`` counts committed pairs."""
    N = fl.shape[0]
    c0 = sc[T_COST]
    while True:
        nla = advance(fl, pend, npend, failed, dk, tk, la, st, sc, si, cf, la_idx, pick, elig)
        if nla == ADV_DEADLOCK:
            return BIG
        if nla == ADV_DONE:
            return sc[T_COST] - c0
        f = bfo_pair(nla, N, pick, elig)
        commit(la_idx[f // N], f % N, fl, pend, npend, dk, tk, la, st, sc, si, cf)
        work[0] += 1


@_jit
def nested_rollout(fl, pend, npend, failed, dk, tk, la, st, sc, si, cf, la_idx, pick, elig,
                   k2, work, budget, h2):
    """The one-step rollout policy over BFO to the end: at each of the next ``h2`` epochs
    (all of them for h2 <= 0), each of the ``k2`` first pairs in BFO's order is committed on
    a copy and BFO rolled out to the end; the cheapest (ties: BFO's order) is committed; after
    those, BFO. Once ``work[0]`` would pass ``budget`` the rest is plain BFO as well (the
    trajectory stays a legal one). Returns the cost added."""
    N = fl.shape[0]
    L = la_idx.shape[0]
    c0 = sc[T_COST]
    cands = np.empty(max(k2, 1), dtype=np.int64)
    b_fl, b_pend, b_npend, b_dk, b_la, b_st, b_sc, b_si, b_idx, b_pick, b_elig = _scratch(
        fl, pend, npend, dk, la, st, sc, si, L)
    done = 0
    while True:
        nla = advance(fl, pend, npend, failed, dk, tk, la, st, sc, si, cf, la_idx, pick, elig)
        if nla == ADV_DEADLOCK:
            return BIG
        if nla == ADV_DONE:
            return sc[T_COST] - c0
        if h2 > 0 and done >= h2:
            v = bfo_rollout(fl, pend, npend, failed, dk, tk, la, st, sc, si, cf, la_idx, pick, elig, work)
            return BIG if v >= BIG else sc[T_COST] - c0
        done += 1
        nc = top_pairs(nla, N, pick, elig, k2, cands)
        choice = cands[0]
        left = si[S_NEXT] - si[S_HEAD]  # at most this many decisions remain per rollout
        if nc > 1 and work[0] + nc * left <= budget:
            best = np.inf
            for c in range(nc):
                _copy(fl, pend, npend, dk, la, st, sc, si, b_fl, b_pend, b_npend, b_dk, b_la, b_st,
                      b_sc, b_si)
                f = cands[c]
                v = commit(la_idx[f // N], f % N, b_fl, b_pend, b_npend, b_dk, tk, b_la, b_st, b_sc,
                           b_si, cf)
                v += bfo_rollout(b_fl, b_pend, b_npend, failed, b_dk, tk, b_la, b_st, b_sc, b_si, cf,
                                 b_idx, b_pick, b_elig, work)
                if v < best:
                    best = v
                    choice = f
        commit(la_idx[choice // N], choice % N, fl, pend, npend, dk, tk, la, st, sc, si, cf)
        work[0] += 1


@_jit
def _level2(t, j, fl, pend, npend, failed, dk, tk, la, st, sc, si, cf, b_fl, b_pend, b_npend, b_dk,
            b_la, b_st, b_sc, b_si, b_idx, b_pick, b_elig, k2, work, budget, h2):
    """One level-2 score: on the scratch copy ``b_*`` of the state, commit (t, j), then
    :func:`nested_rollout` to the end; returns the cost added."""
    _copy(fl, pend, npend, dk, la, st, sc, si, b_fl, b_pend, b_npend, b_dk, b_la, b_st, b_sc, b_si)
    v = commit(t, j, b_fl, b_pend, b_npend, b_dk, tk, b_la, b_st, b_sc, b_si, cf)
    work[0] += 1
    return v + nested_rollout(b_fl, b_pend, b_npend, failed, b_dk, tk, b_la, b_st, b_sc, b_si, cf,
                              b_idx, b_pick, b_elig, k2, work, budget, h2)


@_jit
def score_candidates(fl, pend, npend, failed, dk, tk, la, st, sc, si, cf, la_idx, cand_t,
                     cand_r, depth, k2, budget, scores1, scores2, work, h2):
    """Anytime scores of root candidates (local task, robot) at the state's open epoch.

    Level 1 for every candidate: commit it, BFO to the end (``scores1``). Then, best level-1
    score first, level 2 while ``work[0]`` (committed pairs, all levels) stays within
    ``budget``: commit it, then :func:`nested_rollout` with ``k2`` (``scores2``, NaN where not
    reached). ``depth`` 1 stops after level 1.
    """
    K = cand_t.shape[0]
    L = la_idx.shape[0]
    b_fl, b_pend, b_npend, b_dk, b_la, b_st, b_sc, b_si, b_idx, b_pick, b_elig = _scratch(
        fl, pend, npend, dk, la, st, sc, si, L)
    for c in range(K):
        _copy(fl, pend, npend, dk, la, st, sc, si, b_fl, b_pend, b_npend, b_dk, b_la, b_st, b_sc, b_si)
        v = commit(cand_t[c], cand_r[c], b_fl, b_pend, b_npend, b_dk, tk, b_la, b_st, b_sc, b_si, cf)
        work[0] += 1
        scores1[c] = v + bfo_rollout(b_fl, b_pend, b_npend, failed, b_dk, tk, b_la, b_st, b_sc, b_si,
                                     cf, b_idx, b_pick, b_elig, work)
        scores2[c] = np.nan
    if depth < 2:
        return
    order = np.argsort(scores1, kind="mergesort")
    for q in range(K):
        if work[0] >= budget:
            return
        c = order[q]
        scores2[c] = _level2(cand_t[c], cand_r[c], fl, pend, npend, failed, dk, tk, la, st, sc, si,
                             cf, b_fl, b_pend, b_npend, b_dk, b_la, b_st, b_sc, b_si, b_idx, b_pick,
                             b_elig, k2, work, budget, h2)


@_jit
def score_nested(fl, pend, npend, failed, dk, tk, la, st, sc, si, cf, la_idx, cand_t, cand_r, k2,
                 scores, work, h2):
    """Level-2 scores only: commit each candidate, then :func:`nested_rollout` (no budget)."""
    K = cand_t.shape[0]
    L = la_idx.shape[0]
    b_fl, b_pend, b_npend, b_dk, b_la, b_st, b_sc, b_si, b_idx, b_pick, b_elig = _scratch(
        fl, pend, npend, dk, la, st, sc, si, L)
    for c in range(K):
        scores[c] = _level2(cand_t[c], cand_r[c], fl, pend, npend, failed, dk, tk, la, st, sc, si,
                            cf, b_fl, b_pend, b_npend, b_dk, b_la, b_st, b_sc, b_si, b_idx, b_pick,
                            b_elig, k2, work, np.iinfo(np.int64).max, h2)


# ------------------------------------------------------------------------------ pruned BFO rollouts
# Exact, faster depth-1 scores (score_candidates with depth 1) for a window of few tasks and many
# robots: the "nextt" features' continuation (core/rl/features.py) at 1000 robots.
PRUNE_K = 8  # robots kept per task in each candidate list of :func:`pair_cache`
PRUNE_MIN_N = 32  # continuation_scores prunes only fleets larger than this


@_jit_inline
def _keep_smallest(t, j, v, key, lst, n, k, lo):
    """Insert robot j of key v into task t's list ``lst[t, :n]`` of the (at most k) smallest keys
    (sorted, ties: lower j first); returns (n, lo) with lo the smallest key left out so far."""
    if n == k:
        last = lst[t, k - 1]
        if v >= key[t, last]:
            return n, min(lo, v)
        lo = min(lo, key[t, last])
        pos = k - 1
    else:
        pos = n
        n += 1
    while pos > 0 and key[t, lst[t, pos - 1]] > v:
        lst[t, pos] = lst[t, pos - 1]
        pos -= 1
    lst[t, pos] = j
    return n, lo


@_jit
def pair_cache(fl, failed, tk, cf, k, tt, sok, key2, lst, thr):
    """Per (local task t, robot j) of the state: ``tt[t, j]`` = t(d1) of robot j's free position to
    t's origin, ``sok[t, j]`` = its static eligibility (not failed and ``soc - (d1 + od + d_dock) / C
    >= reserve``: advance's test without its ``npend < Q`` part), by the very expressions of
    :func:`advance` (equal to the bit), and ``key2[t, j]`` = fl(F_j + tt[t, j]), F_j the free time.
    Then per task two candidate lists among the sok robots: ``lst[t, 0, :]`` the (at most k) of the
    smallest tt, ``lst[t, 1, :]`` those of the smallest key2 (``thr[t, 2]`` counts: how many in
    each, as floats), and ``thr[t, 0]`` / ``thr[t, 1]`` = the smallest tt / key2 of the sok robots
    left out of that list (inf if none). Returns False if a tt or a free time is NaN (the pruned
    rollout's argument needs a total order; the caller then uses the reference)."""
    M = tk.shape[0]
    N = fl.shape[0]
    la = lst[:, 0, :]
    lb = lst[:, 1, :]
    for j in range(N):
        if np.isnan(fl[j, FT]):
            return False
    for t in range(M):
        dox = tk[t, OX] - tk[t, TX]
        doy = tk[t, OY] - tk[t, TY]
        od = np.sqrt(dox * dox + doy * doy)
        rest = od + tk[t, NEAR]
        na = 0
        nb = 0
        loa = np.inf
        lob = np.inf
        cuta = np.inf  # the largest key in a full list (a robot must be below it to enter)
        cutb = np.inf
        for j in range(N):
            dx = fl[j, FX] - tk[t, OX]
            dy = fl[j, FY] - tk[t, OY]
            d1 = np.sqrt(dx * dx + dy * dy)
            v = _tt(d1, fl[j, FV], fl[j, FA])
            if np.isnan(v):
                return False
            tt[t, j] = v
            w = fl[j, FT] + v
            key2[t, j] = w
            need = (d1 + rest) / cf[C_CAP]
            ok = failed[j] == 0 and fl[j, FS] - need >= cf[C_RES]
            sok[t, j] = ok
            if ok:  # (the test before each call rejects most robots without one)
                if v < cuta or na < k:
                    na, loa = _keep_smallest(t, j, v, tt, la, na, k, loa)
                    if na == k:
                        cuta = tt[t, la[t, k - 1]]
                elif v < loa:
                    loa = v
                if w < cutb or nb < k:
                    nb, lob = _keep_smallest(t, j, w, key2, lb, nb, k, lob)
                    if nb == k:
                        cutb = key2[t, lb[t, k - 1]]
                elif w < lob:
                    lob = w
        thr[t, 0] = loa
        thr[t, 1] = lob
        thr[t, 2] = na
        thr[t, 3] = nb
    return True


@_jit_inline
def _pair_fresh(t, j, now, fl, npend, failed, tk, cf):
    """(pick-up time, eligible) of (local task t, robot j) at ``now``, computed as
    :func:`advance` does (for a robot moved since :func:`pair_cache`)."""
    ex = max(now, fl[j, FT])
    dox = tk[t, OX] - tk[t, TX]
    doy = tk[t, OY] - tk[t, TY]
    od = np.sqrt(dox * dox + doy * doy)
    rest = od + tk[t, NEAR]
    dx = fl[j, FX] - tk[t, OX]
    dy = fl[j, FY] - tk[t, OY]
    d1 = np.sqrt(dx * dx + dy * dy)
    need = (d1 + rest) / cf[C_CAP]
    ok = npend[j] < int(cf[C_Q]) and failed[j] == 0 and fl[j, FS] - need >= cf[C_RES]
    return ex + _tt(d1, fl[j, FV], fl[j, FA]), ok


@_jit
def pruned_bfo_pair(nla, now, fl, npend, failed, tk, cf, la_idx, tt, sok, lst, thr, moved, mlist, nm):
    """:func:`bfo_pair` of the epoch :func:`advance` would open now (flat s * N + j, -1 if no pair
    is eligible), without the (L, N) matrices: the same pair, proven as follows.

    BFO takes the lexicographic minimum of (p_sj, s, j) over the eligible pairs (row-major scan,
    strict <; the first eligible pair is taken even at p = inf; no NaN, by pair_cache's check,
    so this is a total order), with p_sj = fl(max(now, F_j) + tt_sj). Per slot s (local task t)
    we take the minimum (p*, j*) of (p, j) over: the robots moved since the cache (``mlist``,
    computed afresh by _pair_fresh), the unmoved robots of t's two lists (from the cache: an
    unmoved robot's position, SOC, speed and failure are those of the cache, so its tt and sok
    are), and, unless certified, every unmoved robot. Certificate: an unmoved robot in neither
    list is sok (the others are never eligible while they do not move) with tt_tj >= thr_t0 and
    fl(F_j + tt_tj) >= thr_t1, so, rounding being monotone,

        p_sj = fl(max(now, F_j) + tt_tj) >= max(fl(now + tt_tj), fl(F_j + tt_tj))
             >= LB_t = max(fl(now + thr_t0), thr_t1)

    and LB_t > p* (strict) means no such robot beats or ties (p*, j*); otherwise (also when no
    robot was found, p* = inf) the slot scans every robot. The slots are then compared in order
    with strict <, as BFO does: the result is BFO's pair."""
    N = fl.shape[0]
    Q = int(cf[C_Q])
    best = -1
    bt = np.inf
    for s in range(nla):
        t = la_idx[s]
        bj = -1
        bv = np.inf
        dox = tk[t, OX] - tk[t, TX]
        doy = tk[t, OY] - tk[t, TY]
        od = np.sqrt(dox * dox + doy * doy)
        rest = od + tk[t, NEAR]
        for q in range(nm[0]):  # moved robots: advance's expressions (as _pair_fresh)
            j = mlist[q]
            ex = max(now, fl[j, FT])
            dx = fl[j, FX] - tk[t, OX]
            dy = fl[j, FY] - tk[t, OY]
            d1 = np.sqrt(dx * dx + dy * dy)
            need = (d1 + rest) / cf[C_CAP]
            if not (npend[j] < Q and failed[j] == 0 and fl[j, FS] - need >= cf[C_RES]):
                continue
            p = ex + _tt(d1, fl[j, FV], fl[j, FA])
            if bj < 0 or p < bv or (p == bv and j < bj):
                bj, bv = j, p
        for h in range(1 if thr[t, 0] == np.inf else 2):  # A holds every sok robot: B adds none
            for q in range(int(thr[t, 2 + h])):
                j = lst[t, h, q]
                if moved[j] or npend[j] >= Q:
                    continue
                p = max(now, fl[j, FT]) + tt[t, j]
                if bj < 0 or p < bv or (p == bv and j < bj):
                    bj, bv = j, p
        if not (bj >= 0 and max(now + thr[t, 0], thr[t, 1]) > bv):
            for j in range(N):
                if moved[j] or not sok[t, j] or npend[j] >= Q:
                    continue
                p = max(now, fl[j, FT]) + tt[t, j]
                if bj < 0 or p < bv or (p == bv and j < bj):
                    bj, bv = j, p
        if bj >= 0 and (best < 0 or bv < bt):
            best = s * N + bj
            bt = bv
    return best


@_jit_inline
def _mark(j, moved, mlist, nm):
    if not moved[j]:
        moved[j] = True
        mlist[nm[0]] = j
        nm[0] += 1


@_jit
def pruned_advance(fl, pend, npend, failed, dk, tk, la, st, sc, si, cf, la_idx, tt, sok, lst, thr,
                   moved, mlist, nm, out):
    """:func:`advance` with BFO's pair of the epoch it opens in ``out[0]`` (by
    :func:`pruned_bfo_pair`) instead of the (L, N) matrices: the same event loop, statement for
    statement, except that the stuck rule's per-robot eligibility comes from the cache (unmoved robots)
    or :func:`_pair_fresh`
    and a robot the rule sends charging is marked moved."""
    M = tk.shape[0]
    N = fl.shape[0]
    L = int(cf[C_L])
    while True:
        now = sc[T_NOW]
        nla = _open_lookahead(tk, la, st, now, si, L, la_idx)
        na = si[S_NEXT]
        if na >= M and nla == 0:
            return ADV_DONE
        if nla > 0:
            any_idle = False
            for j in range(N):
                if fl[j, FT] <= now and failed[j] == 0:
                    any_idle = True
                    break
            if any_idle:
                f = pruned_bfo_pair(nla, now, fl, npend, failed, tk, cf, la_idx, tt, sok, lst, thr,
                                    moved, mlist, nm)
                if f >= 0:
                    out[0] = f
                    return nla
                for j in range(N):  # the stuck rule
                    if fl[j, FT] <= now and failed[j] == 0 and fl[j, FS] < 1.0:
                        e = False
                        for s in range(nla):
                            if moved[j]:
                                if _pair_fresh(la_idx[s], j, now, fl, npend, failed, tk, cf)[1]:
                                    e = True
                            elif npend[j] < int(cf[C_Q]) and sok[la_idx[s], j]:
                                e = True
                        if not e:
                            _mark(j, moved, mlist, nm)
                            _plan_charge(j, now, fl, dk, cf, si)
        if not _to_next_event(na, now, fl, pend, npend, tk, sc, si):
            return ADV_DEADLOCK


@_jit
def pruned_bfo_rollout(fl, pend, npend, failed, dk, tk, la, st, sc, si, cf, la_idx, tt, sok, lst,
                       thr, moved, mlist, nm, work):
    """:func:`bfo_rollout` on the pruned epochs of :func:`pruned_advance` (the same commits, so
    the same cost to the bit); a committed robot is marked moved before its commit."""
    N = fl.shape[0]
    c0 = sc[T_COST]
    out = np.zeros(1, dtype=np.int64)
    while True:
        nla = pruned_advance(fl, pend, npend, failed, dk, tk, la, st, sc, si, cf, la_idx, tt, sok,
                             lst, thr, moved, mlist, nm, out)
        if nla == ADV_DEADLOCK:
            return BIG
        if nla == ADV_DONE:
            return sc[T_COST] - c0
        f = out[0]
        _mark(f % N, moved, mlist, nm)
        commit(la_idx[f // N], f % N, fl, pend, npend, dk, tk, la, st, sc, si, cf)
        work[0] += 1


@_jit
def pruned_scores(fl, pend, npend, failed, dk, tk, la, st, sc, si, cf, la_idx, cand_t, cand_r, k,
                  scores, work, advance_first=False):
    """``scores1`` of :func:`score_candidates` with depth 1 (commit each candidate, BFO to the
    end), equal to the bit, through :func:`pair_cache` (once for all candidates) and
    :func:`pruned_bfo_rollout`. ``advance_first``: the state is not at its open epoch yet; it is
    advanced to it first (by :func:`pruned_advance`: the state :func:`advance` leaves, without its
    (L, N) matrices), as score_candidates is called after :func:`advance`. Returns False, with the
    state and ``scores`` untouched, when pair_cache refuses the state (a NaN): the caller then runs
    the reference."""
    K = cand_t.shape[0]
    M = tk.shape[0]
    N = fl.shape[0]
    L = la_idx.shape[0]
    kk = max(1, min(k, N))
    tt = np.empty((M, N))
    sok = np.empty((M, N), dtype=np.bool_)
    key2 = np.empty((M, N))
    lst = np.empty((M, 2, kk), dtype=np.int64)
    thr = np.empty((M, 4))
    if not pair_cache(fl, failed, tk, cf, kk, tt, sok, key2, lst, thr):
        return False
    moved = np.zeros(N, dtype=np.bool_)
    mlist = np.empty(N, dtype=np.int64)
    nm = np.zeros(1, dtype=np.int64)
    if advance_first:
        pruned_advance(fl, pend, npend, failed, dk, tk, la, st, sc, si, cf, la_idx, tt, sok, lst, thr,
                       moved, mlist, nm, np.zeros(1, dtype=np.int64))
    nm0 = nm[0]  # robots the root's advance moved (the stuck rule's charging) stay moved
    b_fl, b_pend, b_npend, b_dk, b_la, b_st, b_sc, b_si, b_idx, b_pick, b_elig = _scratch(
        fl, pend, npend, dk, la, st, sc, si, L)
    for c in range(K):
        for q in range(nm0, nm[0]):
            moved[mlist[q]] = False
        nm[0] = nm0
        _copy(fl, pend, npend, dk, la, st, sc, si, b_fl, b_pend, b_npend, b_dk, b_la, b_st, b_sc, b_si)
        _mark(cand_r[c], moved, mlist, nm)
        v = commit(cand_t[c], cand_r[c], b_fl, b_pend, b_npend, b_dk, tk, b_la, b_st, b_sc, b_si, cf)
        work[0] += 1
        scores[c] = v + pruned_bfo_rollout(b_fl, b_pend, b_npend, failed, b_dk, tk, b_la, b_st, b_sc,
                                           b_si, cf, b_idx, tt, sok, lst, thr, moved, mlist, nm, work)
    return True


@_jit
def continuation_scores(fl, pend, npend, failed, dk, tk, la, st, sc, si, cf, la_idx, cand_t, cand_r,
                        k, scores, advance_first=False):
    """Depth-1 scores of the candidates (``scores1`` of :func:`score_candidates` with depth 1,
    after :func:`advance` when ``advance_first``): the same numbers to the bit either way
    (test_nextt_fast.py), by the way that costs less. The reference evaluates about
    K (M - 1) min(L, M) N pairs (K candidates, each a rollout over the M tasks' epochs, an LA of
    up to L), :func:`pruned_scores` with lists of k robots about M N once (its cache, ~2-4x a pair
    each) and little per epoch; so it is used for fleets of more than PRUNE_MIN_N robots when
    K (M - 1) min(L, M) > 4 M (e.g. 5 candidates, a 10-task window), the reference otherwise
    (and when pruned_scores refuses the state)."""
    work = np.zeros(1, dtype=np.int64)
    K = cand_t.shape[0]
    M = tk.shape[0]
    if fl.shape[0] > PRUNE_MIN_N and K * (M - 1) * min(la_idx.shape[0], M) > 4 * M:
        if pruned_scores(fl, pend, npend, failed, dk, tk, la, st, sc, si, cf, la_idx, cand_t, cand_r, k,
                         scores, work, advance_first):
            return
    if advance_first:
        L = la_idx.shape[0]
        N = fl.shape[0]
        advance(fl, pend, npend, failed, dk, tk, la, st, sc, si, cf, la_idx, np.empty((L, N)),
                np.empty((L, N), dtype=np.bool_))
    s2 = np.empty(cand_t.shape[0])
    score_candidates(fl, pend, npend, failed, dk, tk, la, st, sc, si, cf, la_idx, cand_t, cand_r, 1, 1,
                     0, scores, s2, work, 0)


@_jit
def window_scores(tasks, n_la, behind, near, la_entry, robots, v_max, a_max, npend, failed, now, cf,
                  cand_t, cand_r, k, scores):
    """:func:`continuation_scores` (advance first) of the engine state that features._cont_snapshot
    builds from a "nextt" observation with ``advance=False``, built here instead (the same arrays,
    element for element: the same copies and the one sum ``now + time until free``; test_nextt_fast
    checks the features against _cont_snapshot + score_candidates). tasks (L, >= 4) the LA, its
    first n_la real; behind (K, 4); near / la_entry (L,); robots (N, 4) free x, y, time until free,
    SOC; npend (N,) int; failed (N,) int; cf the config vector (its C_L = L)."""
    K = behind.shape[0]
    m = n_la + K
    N = robots.shape[0]
    tk = np.empty((m, 6))
    for i in range(n_la):
        for c in range(4):
            tk[i, c] = tasks[i, c]
        tk[i, NEAR] = near[i]
    for i in range(K):
        for c in range(4):
            tk[n_la + i, c] = behind[i, c]
        tk[n_la + i, NEAR] = 0.0
    for i in range(m):
        tk[i, ARR] = -np.inf
    st = np.full(m, WAITING, dtype=np.int64)
    la = np.full(m, np.nan)
    for i in range(n_la):
        la[i] = la_entry[i]
    fl = np.empty((N, 6))
    qmax = 0
    for j in range(N):
        fl[j, FT] = now + robots[j, 2]
        fl[j, FX] = robots[j, 0]
        fl[j, FY] = robots[j, 1]
        fl[j, FS] = robots[j, 3]
        fl[j, FV] = v_max[j]
        fl[j, FA] = a_max[j]
        qmax = max(qmax, npend[j])
    q = max(int(cf[C_Q]), qmax) + 1
    pend = np.zeros((N, q))
    for j in range(N):
        for c in range(npend[j]):
            pend[j, c] = fl[j, FT]
    sc = np.array([now, 0.0])
    si = np.array([m, 0, 0, 0, 0], dtype=np.int64)
    la_idx = np.zeros(int(cf[C_L]), dtype=np.int64)
    continuation_scores(fl, pend, npend.copy(), failed, np.zeros((0, 3)), tk, la, st, sc, si, cf, la_idx,
                        cand_t, cand_r, k, scores, True)


# ------------------------------------------------------------------------------ Python side
class Snapshot:
    """The engine's state: a kinematic DispatchEnv at an open epoch, as flat arrays.

    ``task_of`` maps local task indices to the environment's. The arrays are mutated by
    :meth:`advance` / :meth:`commit` (use :meth:`copy` to branch).
    """

    __slots__ = ("fl", "pend", "npend", "failed", "dk", "tk", "la", "st", "sc", "si", "cf",
                 "task_of", "la_idx", "pick", "elig", "nla")

    def copy(self) -> "Snapshot":
        new = Snapshot.__new__(Snapshot)
        for name in self.__slots__:
            v = getattr(self, name)
            setattr(new, name, v.copy() if isinstance(v, np.ndarray) else v)
        return new

    @property
    def now(self) -> float:
        return float(self.sc[T_NOW])

    @property
    def cost(self) -> float:
        """Sum of the costs of the pairs committed since the snapshot."""
        return float(self.sc[T_COST])

    @property
    def n_robots(self) -> int:
        return self.fl.shape[0]

    def advance(self) -> int:
        """To the next epoch: the number of real LA tasks, ADV_DONE (0) or ADV_DEADLOCK (-1)."""
        self.nla = int(advance(self.fl, self.pend, self.npend, self.failed, self.dk, self.tk, self.la,
                               self.st, self.sc, self.si, self.cf, self.la_idx, self.pick, self.elig))
        return self.nla

    def la_tasks(self) -> np.ndarray:
        """The environment's task indices in the LA at the open epoch."""
        return self.task_of[self.la_idx[:max(self.nla, 0)]]

    def commit(self, slot: int, robot: int) -> float:
        """Commit (LA slot, robot) at the open epoch; returns its cost."""
        if not (0 <= slot < self.nla) or not self.elig[slot, robot]:
            raise ValueError(f"engine: ({slot}, {robot}) is not an eligible pair of the open epoch")
        c = float(commit(int(self.la_idx[slot]), int(robot), self.fl, self.pend, self.npend, self.dk,
                         self.tk, self.la, self.st, self.sc, self.si, self.cf))
        self.nla = -2  # no epoch open until advance()
        return c

    def bfo_rollout(self) -> float:
        """BFO to the end of the snapshot's work (from the open epoch); the cost added."""
        work = np.zeros(1, dtype=np.int64)
        return float(bfo_rollout(self.fl, self.pend, self.npend, self.failed, self.dk, self.tk, self.la,
                                 self.st, self.sc, self.si, self.cf, self.la_idx, self.pick, self.elig,
                                 work))


@dataclass
class PlanView:
    """What the planner needs to know at an epoch (all of it is known to a deployed planner).

    Tasks: the buffer in order (the LA first), ``origin`` / ``dest`` (B, 2) [m], ``near_dock_m``
    (B,) destination to nearest dock [m], ``la_entry`` (B,) [s] (NaN behind the LA), ``ids``.
    Robots: ``free_time`` [s], ``free_pos`` (N, 2) [m], ``free_soc``, ``v_max``, ``a_max``,
    ``failed``, ``pending`` (per robot the start times [s] of its unstarted commitments).
    Docks: ``dock_xy`` (D, 2) [m], ``dock_free`` (D,) [s] end of each dock's latest reservation.
    """

    now: float
    ids: list
    origin: np.ndarray
    dest: np.ndarray
    near_dock_m: np.ndarray
    la_entry: np.ndarray
    free_time: np.ndarray
    free_pos: np.ndarray
    free_soc: np.ndarray
    v_max: np.ndarray
    a_max: np.ndarray
    failed: np.ndarray
    pending: list
    dock_xy: np.ndarray
    dock_free: np.ndarray


def fleet_pending(fleet) -> list:
    """Start times of each robot's unstarted commitments.

    KinematicFleet keeps them (``pending``): exact. A fleet that only counts them
    (SimFleet, the task buffer's RemoteFleet: ``n_pending``) gives ``free_time`` for each,
    i.e. the planner assumes such a robot takes nothing new until it is free (with Q = 1,
    the default, the robot is not eligible before then anyway).
    """
    if hasattr(fleet, "pending"):
        return [[float(t) for t in p] for p in fleet.pending]
    return [[float(fleet.free_time[j])] * int(fleet.n_pending[j]) for j in range(len(fleet.free_time))]


def window_view(view: PlanView, n: int) -> PlanView:
    """``view`` with only the first ``n`` tasks of its buffer (the LA first); n <= 0 or a buffer
    no longer than n: ``view`` itself. The rollouts of a snapshot of it end with those tasks."""
    if n <= 0 or len(view.ids) <= n:
        return view
    return replace(view, ids=list(view.ids[:n]), origin=view.origin[:n], dest=view.dest[:n],
                   near_dock_m=view.near_dock_m[:n], la_entry=view.la_entry[:n])


def view_from_env(env) -> PlanView:
    """The :class:`PlanView` of ``env`` now (any fleet: kinematic, LQR + APF, remote)."""
    s, f = env.scenario, env.fleet
    buf = np.asarray(env.buffer, dtype=np.int64)
    if not hasattr(f, "dock_free"):
        raise ValueError(f"the plan policy needs the docks' reservations (dock_free); "
                         f"{type(f).__name__} has none")
    return PlanView(
        now=float(env.now), ids=[s.task_ids[i] for i in buf],
        origin=s.task_origin[buf].reshape(-1, 2), dest=s.task_dest[buf].reshape(-1, 2),
        near_dock_m=np.array([env.near_dock_m(int(i)) for i in buf], dtype=float).reshape(-1),
        la_entry=env.la_entry[buf],
        free_time=np.asarray(f.free_time, float), free_pos=np.asarray(f.free_pos, float).reshape(-1, 2),
        free_soc=np.asarray(f.free_soc, float), v_max=np.asarray(f.v_max, float),
        a_max=np.asarray(f.a_max, float), failed=np.asarray(f.failed, bool),
        pending=fleet_pending(f), dock_xy=np.asarray(f.dock_xy, float).reshape(-1, 2),
        dock_free=np.asarray(f.dock_free, float))


def snapshot_view(view: PlanView, cfg, *, future=None) -> Snapshot:
    """The engine state of ``view``; ``future`` = (arrival (F,), origin (F, 2), dest (F, 2),
    near_dock_m (F,), cancelled (F,) bool) of tasks not arrived yet, in arrival order."""
    n_b = len(view.ids)
    n_f = 0 if future is None else len(future[0])
    m = n_b + n_f
    sn = Snapshot.__new__(Snapshot)
    tk = np.empty((m, 6))
    tk[:n_b, OX:OY + 1] = view.origin
    tk[:n_b, TX:TY + 1] = view.dest
    tk[:n_b, ARR] = -np.inf
    tk[:n_b, NEAR] = view.near_dock_m
    st = np.full(m, NOT_ARRIVED, dtype=np.int64)
    st[:n_b] = WAITING
    if n_f:
        arr, org, dst, near, cancelled = future
        tk[n_b:, OX:OY + 1] = org
        tk[n_b:, TX:TY + 1] = dst
        tk[n_b:, ARR] = arr
        tk[n_b:, NEAR] = near
        st[n_b:][np.asarray(cancelled, bool)] = CANCELLED
    sn.tk = tk
    sn.st = st
    sn.la = np.r_[np.asarray(view.la_entry, float), np.full(n_f, np.nan)]
    sn.task_of = np.arange(m, dtype=np.int64)
    n = len(view.free_time)
    sn.fl = np.column_stack([view.free_time, view.free_pos, view.free_soc, view.v_max,
                             view.a_max]).astype(float).reshape(n, 6)
    q = max(cfg.max_unstarted, max((len(p) for p in view.pending), default=0)) + 1
    sn.pend = np.zeros((n, q))
    for j, p in enumerate(view.pending):
        sn.pend[j, :len(p)] = p
    sn.npend = np.array([len(p) for p in view.pending], dtype=np.int64).reshape(n)
    sn.failed = np.asarray(view.failed, bool).astype(np.int64)
    sn.dk = np.column_stack([view.dock_xy, view.dock_free]).astype(float).reshape(-1, 3)
    sn.sc = np.array([view.now, 0.0])
    sn.si = np.array([n_b, 0, 0, 0, 0], dtype=np.int64)
    sn.cf = np.array([cfg.battery_capacity_m, cfg.charge_threshold, cfg.charge_rate_factor,
                      cfg.reserve_soc, cfg.pickup_s, cfg.dropoff_s, cfg.alpha, cfg.la_length,
                      cfg.max_unstarted], dtype=float)
    sn.la_idx = np.zeros(cfg.la_length, dtype=np.int64)
    sn.pick = np.zeros((cfg.la_length, n))
    sn.elig = np.zeros((cfg.la_length, n), dtype=np.bool_)
    sn.nla = -2
    return sn


def snapshot(env, *, future: str = "none", scenario=None, window: int = 0) -> Snapshot:
    """The engine state of ``env`` at its current time / open epoch (``task_of``: env indices).

    ``future``: "none" (the known work only: the buffer), "scenario" (also the not-yet-arrived
    tasks of ``env.scenario``, or of ``scenario`` if given, e.g. a resampled future; used by
    the equality tests). ``window`` n > 0: only the first n tasks in that order (the buffer
    first, LA first, then the future in arrival order; the clairvoyant's windowed search).
    Exact for a KinematicFleet (see :func:`fleet_pending` otherwise).
    """
    if future not in ("none", "scenario"):
        raise ValueError(f"snapshot: future must be 'none' or 'scenario', got {future!r}")
    s = env.scenario
    src = scenario if scenario is not None else s
    fut = np.arange(env.next_arrival, src.n_tasks, dtype=np.int64) if future == "scenario" else \
        np.zeros(0, dtype=np.int64)
    view = view_from_env(env)
    buf = np.asarray(env.buffer, dtype=np.int64)
    if window > 0:
        view = window_view(view, window)
        buf = buf[:len(view.ids)]
        fut = fut[:max(0, window - len(buf))]
    extra = None
    if len(fut):
        near = np.array([env.near_dock_m(int(i)) for i in fut]) if src is s else \
            nearest_dock_distance(src.task_dest[fut], src.dock_xy)
        cancelled = env.cancelled[fut] if src is s else np.zeros(len(fut), bool)
        extra = (src.task_arrival[fut], src.task_origin[fut], src.task_dest[fut], near, cancelled)
    sn = snapshot_view(view, env.cfg, future=extra)
    sn.task_of = np.r_[buf, fut].astype(np.int64)
    return sn


def local_task(sn: Snapshot, env_task: int) -> int:
    """The local index of environment task ``env_task`` (it must be in the snapshot)."""
    hit = np.flatnonzero(sn.task_of == env_task)
    if not len(hit):
        raise ValueError(f"task {env_task} is not in the snapshot")
    return int(hit[0])


__all__ = ["Snapshot", "PlanView", "snapshot", "snapshot_view", "view_from_env", "window_view", "fleet_pending",
           "local_task", "advance", "commit", "bfo_pair", "top_pairs", "bfo_rollout", "nested_rollout",
           "score_candidates", "score_nested", "pair_cache", "pruned_bfo_pair", "pruned_advance",
           "pruned_bfo_rollout", "pruned_scores", "continuation_scores", "window_scores", "PRUNE_K",
           "PRUNE_MIN_N", "NUMBA_OK",
           "ADV_DONE",
           "ADV_DEADLOCK", "BIG"]
