"""Compiled (numba) step kernel for sim_node.dynamics.FleetDynamics.

One call advances the whole fleet by dt: LQR input, the two norm clips, the pair terms
(APF repulsion, rotational push, parked yielding, fade near the target), the braking-
distance safety filter (with the wall rows when the walls are on), the frozen-robot brake,
semi-implicit Euler with the speed clip, the figures (peaks, distance driven), the
neighbour search for the next step (all pairs by a double loop up to
DynamicsParams.neighbour_search_above robots, a cell list above; the same pairs in the
same order either way), min separation and contact counting, the reached latch, the
stall detector and the deadlock breaker. The equations are those of the numpy reference in sim_node/dynamics.py
(its module docstring and docs/simulator.md); the kernel evaluates them in the same order,
pair by pair in the same pair order, with the same accumulation order as the reference's
np.add.at / np.minimum.at, so both back ends give the same trajectories up to rounding
(tested to 1e-9 in test/test_dynamics.py).

Why: at 10 robots the numpy step costs about 80-100 small array calls (1-2 us each); one
compiled call costs a few microseconds (bench/bench_sim.py --backend numpy|numba).

Back end selection: ``NUMBA_OK`` is False when numba cannot be imported or the environment
variable MRTA_NO_NUMBA=1 is set; FleetDynamics then uses the numpy reference.

Compile cache: kernels are compiled with cache=True. numba writes the cache next to this
module (sim_node/__pycache__) when that is writable, else in NUMBA_CACHE_DIR; if neither is
usable (read-only installed site-packages, NUMBA_CACHE_DIR unset) this module sets
NUMBA_CACHE_DIR to ~/.cache/mrta_ros/numba (or /tmp/mrta_ros_numba_<uid>) before importing
numba, and if caching still cannot be set up the kernels are compiled without a cache.
"""
from __future__ import annotations

import os
import sys
import tempfile

import numpy as np

__all__ = ["NUMBA_OK", "NUMBA_ERROR", "P", "pack_params", "pick_cache_dir", "step_kernel",
           "find_pairs_kernel", "reached_kernel"]

# indices into the float parameter vector (pack_params)
P = dict(dt=0, d_min=1, k_rep=2, d_tan=3, k_tan=4, d_yield=5, k_yield=6, margin=7,
         force_radius=8, reach_tol2=9, reach_speed2=10, subgoal_tol2=11, subgoal_tol=12,
         stall_progress=13, subgoal_offset=14, radius=15, break_deadlocks=16)
_DT, _DMIN, _KREP, _DTAN, _KTAN, _DY, _KY, _MARGIN, _FR, _RT2, _RS2, _SGT2, _SGT, _SP, \
    _SGO, _R, _BDL = range(17)


def pack_params(prm, interaction_radius_m: float) -> np.ndarray:
    """Float vector of the DynamicsParams the kernel needs (order: P)."""
    v = np.empty(17)
    v[_DT] = prm.dt_s
    v[_DMIN] = prm.d_min_m
    v[_KREP] = prm.k_rep
    v[_DTAN] = prm.d_tan_m
    v[_KTAN] = prm.k_tan_mps2
    v[_DY] = prm.d_yield_m
    v[_KY] = prm.k_yield_mps2
    v[_MARGIN] = prm.safety_margin_m
    v[_FR] = max(prm.d_min_m, prm.d_tan_m, prm.d_yield_m)
    v[_RT2] = prm.reach_tol_m ** 2
    v[_RS2] = prm.reach_speed_mps ** 2
    v[_SGT2] = prm.subgoal_tol_m ** 2
    v[_SGT] = prm.subgoal_tol_m
    v[_SP] = prm.stall_progress_m
    v[_SGO] = prm.subgoal_offset_m
    v[_R] = interaction_radius_m
    v[_BDL] = 1.0 if prm.break_deadlocks else 0.0
    return v


def _writable(path: str) -> bool:
    try:
        os.makedirs(path, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
        return True
    except OSError:
        return False


def pick_cache_dir(module_dir: str, environ, writable=None) -> str | None:
    """The NUMBA_CACHE_DIR to set, or None to leave numba's default.

    None when NUMBA_CACHE_DIR is already set or module_dir/__pycache__ is writable (numba
    caches next to the module); else the first writable of ~/.cache/mrta_ros/numba and
    <tmp>/mrta_ros_numba_<uid>; None if neither is (the kernels then compile uncached).
    """
    writable = _writable if writable is None else writable
    if environ.get("NUMBA_CACHE_DIR"):
        return None
    if writable(os.path.join(module_dir, "__pycache__")):
        return None
    for cand in (os.path.join(os.path.expanduser("~"), ".cache", "mrta_ros", "numba"),
                 os.path.join(tempfile.gettempdir(), f"mrta_ros_numba_{os.getuid()}")):
        if writable(cand):
            return cand
    return None


def _ensure_cache_dir() -> None:
    """Set NUMBA_CACHE_DIR (before numba is imported) if the in-tree cache is not writable."""
    if "numba" in sys.modules:
        return
    d = pick_cache_dir(os.path.dirname(os.path.abspath(__file__)), os.environ)
    if d is not None:
        os.environ["NUMBA_CACHE_DIR"] = d


NUMBA_ERROR = ""
if os.environ.get("MRTA_NO_NUMBA", "") not in ("", "0"):
    NUMBA_OK = False
    NUMBA_ERROR = "disabled by MRTA_NO_NUMBA"
else:
    try:
        _ensure_cache_dir()
        import numba  # noqa: F401
        from numba import njit as _njit
        NUMBA_OK = True
    except Exception as exc:  # ImportError, or a broken numba/llvmlite install
        NUMBA_OK = False
        NUMBA_ERROR = f"numba not importable: {exc!r}"


def _jit(fn):
    """njit(cache=True), falling back to no cache if no cache location can be used."""
    if not NUMBA_OK:
        return fn
    try:
        return _njit(cache=True, nogil=True)(fn)
    except RuntimeError:      # "cannot cache function ...: no locator available"
        return _njit(cache=False, nogil=True)(fn)


# ---------------------------------------------------------------------------- kernels
def _emit(p, i, j, m, pI, pJ, pnh, pd):
    """Write pair (i, j) at slot m if it fits; returns d = |p_j - p_i|."""
    dx = p[j, 0] - p[i, 0]
    dy = p[j, 1] - p[i, 1]
    d = np.sqrt(dx * dx + dy * dy)
    if m < pI.shape[0]:
        dd = max(d, 1e-12)
        pI[m] = i
        pJ[m] = j
        pnh[m, 0] = dx / dd
        pnh[m, 1] = dy / dd
        pd[m] = d
    return d


def _find_pairs(p, radius, R, pI, pJ, pnh, pd, grid):
    """All pairs i < j with |p_j - p_i|^2 < R^2, in row-major (i, j) order (= np.triu_indices
    order, the numpy reference's "pairs" search).

    grid=False: double loop over all N(N-1)/2 pairs. grid=True: uniform cell list with cell
    side R (1 + 1e-6) (so a pair closer than R lies in the same or an adjacent cell despite
    rounding): robots are sorted by cell key cx * W + cy + 1, the occupied cells go into an
    open-addressing hash table, each cell's 3 x 3 neighbourhood is looked up once, every
    robot scans those cells and keeps its partners j > i in increasing j, so the output is
    the same list in the same order as the double loop; O(N log N) for the sort, O(N) else.

    Writes I, J, n_hat = (p_j - p_i) / max(d, 1e-12), d into the buffers (as many as fit)
    and returns (npairs found, min d (inf if none), pairs with d < r_i + r_j). npairs larger
    than the buffers means they must grow and the search be repeated.
    """
    n = p.shape[0]
    R2 = R * R
    m = 0
    dmin = np.inf
    ntouch = 0
    if not grid:
        for i in range(n):
            xi = p[i, 0]
            yi = p[i, 1]
            for j in range(i + 1, n):
                dx = p[j, 0] - xi
                dy = p[j, 1] - yi
                if dx * dx + dy * dy < R2:
                    d = _emit(p, i, j, m, pI, pJ, pnh, pd)
                    if d < dmin:
                        dmin = d
                    if d < radius[i] + radius[j]:
                        ntouch += 1
                    m += 1
        return m, dmin, ntouch
    if n < 2:
        return 0, dmin, 0
    cell = R * (1.0 + 1e-6)
    xmin = p[0, 0]
    ymin = p[0, 1]
    ymax = p[0, 1]
    for i in range(1, n):
        xmin = min(xmin, p[i, 0])
        ymin = min(ymin, p[i, 1])
        ymax = max(ymax, p[i, 1])
    W = np.int64((ymax - ymin) / cell) + 3
    keys = np.empty(n, dtype=np.int64)
    for i in range(n):
        keys[i] = (np.int64((p[i, 0] - xmin) / cell) * W
                   + np.int64((p[i, 1] - ymin) / cell) + 1)
    # robots sorted by cell; run-length -> cells (key, first slot); cell of every robot
    order = np.argsort(keys)
    ckey = np.empty(n, dtype=np.int64)
    cstart = np.empty(n + 1, dtype=np.int64)
    cell_of = np.empty(n, dtype=np.int64)
    nc = 0
    for t in range(n):
        k = keys[order[t]]
        if t == 0 or k != ckey[nc - 1]:
            ckey[nc] = k
            cstart[nc] = t
            nc += 1
        cell_of[order[t]] = nc - 1
    cstart[nc] = n
    # open-addressing hash of the occupied cells, then each cell's 3 x 3 neighbourhood
    H = 1
    while H < 2 * nc:
        H <<= 1
    mask = H - 1
    table = np.full(H, -1, dtype=np.int64)
    for c in range(nc):
        h = (ckey[c] * 2654435761) & mask
        while table[h] != -1:
            h = (h + 1) & mask
        table[h] = c
    nbr = np.full((nc, 9), -1, dtype=np.int64)
    for c in range(nc):
        q = 0
        for ox in range(-1, 2):
            for oy in range(-1, 2):
                kk = ckey[c] + ox * W + oy
                h = (kk * 2654435761) & mask
                while table[h] != -1:
                    if ckey[table[h]] == kk:
                        nbr[c, q] = table[h]
                        break
                    h = (h + 1) & mask
                q += 1
    cand = np.empty(n, dtype=np.int64)
    for i in range(n):
        xi = p[i, 0]
        yi = p[i, 1]
        ci = cell_of[i]
        c = 0
        for q in range(9):
            cc = nbr[ci, q]
            if cc < 0:
                continue
            for t in range(cstart[cc], cstart[cc + 1]):
                j = order[t]
                if j <= i:
                    continue
                dx = p[j, 0] - xi
                dy = p[j, 1] - yi
                if dx * dx + dy * dy < R2:
                    cand[c] = j          # insertion sort: partners in increasing j
                    s = c
                    while s > 0 and cand[s - 1] > j:
                        cand[s] = cand[s - 1]
                        s -= 1
                    cand[s] = j
                    c += 1
        # The same six lines as in the double loop above, on purpose: folded into a jitted
        # helper returning (m, dmin, ntouch), the search got slower (numba calls such a helper
        # instead of inlining it), in a one-off comparison that is not in the repository.
        for t in range(c):
            j = cand[t]
            d = _emit(p, i, j, m, pI, pJ, pnh, pd)
            if d < dmin:
                dmin = d
            if d < radius[i] + radius[j]:
                ntouch += 1
            m += 1
    return m, dmin, ntouch


def _record_contacts(m, ntouch, pI, pJ, pd, radius, contacts):
    """Count new contacts among the first m pairs; returns (new, sorted keys)."""
    keys = np.empty(ntouch, dtype=np.int64)
    k = 0
    for a in range(m):
        i = pI[a]
        j = pJ[a]
        if pd[a] < radius[i] + radius[j]:
            keys[k] = (np.int64(i) << 32) | np.int64(j)
            k += 1
    keys.sort()
    new = 0
    nc = contacts.shape[0]
    for a in range(ntouch):
        pos = np.searchsorted(contacts, keys[a])
        if not (pos < nc and contacts[pos] == keys[a]):
            new += 1
    return new, keys


def _step(state, goals, rob, frozen, en_route, sub_active, sub_xy, sub_deadline, best_dist,
          best_time, stall_count, peak_speed, peak_accel, distance, pI, pJ, pnh, pd, npairs,
          contacts, prm, steps, check_steps, grid, floor, walls):
    """One step of the fleet (see module docstring); mutates the state arrays in place.

    rob: (N, 9) per-robot constants [v_max, a_max, radius, brake b_i, kp, kv, stall_time,
    a_max^2, v_max^2]. pI, pJ, pnh, pd, npairs: the pairs found after the previous step.
    grid: neighbour search by cell list (True) or double loop (False); same result.
    floor, walls: (W, H) [m] and whether the walls around [0, W] x [0, H] are on (the
    safety filter's wall rows, sub-goals clipped onto the floor; FleetDynamics floor_m).
    Returns (npairs_new, min separation of the new pairs, new contacts, contact keys,
    sub-goals issued, deadlocks broken). If npairs_new exceeds the buffers, contacts are
    not recorded (0, the old keys): the caller grows the buffers and calls
    find_pairs_kernel.
    """
    n = state.shape[0]
    dt = prm[_DT]
    d_min = prm[_DMIN]
    margin = prm[_MARGIN]
    m = npairs

    moving = np.empty(n, dtype=np.bool_)
    u = np.empty((n, 2))
    e = np.empty((n, 2))
    dist_t = np.empty(n)
    for i in range(n):
        moving[i] = en_route[i] and not frozen[i]
        if sub_active[i]:
            tx = sub_xy[i, 0]
            ty = sub_xy[i, 1]
        else:
            tx = goals[i, 0]
            ty = goals[i, 1]
        e0 = tx - state[i, 0]
        e1 = ty - state[i, 1]
        e[i, 0] = e0
        e[i, 1] = e1
        dist_t[i] = np.sqrt(e0 * e0 + e1 * e1)
        kp = rob[i, 4]
        kv = rob[i, 5]
        u0 = kp * e0 - kv * state[i, 2]
        u1 = kp * e1 - kv * state[i, 3]
        un2 = u0 * u0 + u1 * u1
        if un2 > rob[i, 7]:
            s = rob[i, 1] / np.sqrt(un2)
            u0 *= s
            u1 *= s
        u[i, 0] = u0
        u[i, 1] = u1

    # ---------------------------------------------------------------- pair terms
    any_near = False
    fr = prm[_FR]
    for a in range(m):
        if pd[a] < fr:
            any_near = True
            break
    if any_near:
        d_tan = prm[_DTAN]
        k_tan = prm[_KTAN]
        d_y = prm[_DY]
        k_y = prm[_KY]
        k_rep = prm[_KREP]
        fI = np.zeros((m, 2))
        fJ = np.zeros((m, 2))
        for a in range(m):
            d = pd[a]
            if not d < fr:
                continue
            i = pI[a]
            j = pJ[a]
            n0 = pnh[a, 0]
            n1 = pnh[a, 1]
            mi = moving[i]
            mj = moving[j]
            rsum = rob[i, 2] + rob[j, 2]
            # APF repulsion, only with a moving robot in the pair
            if d < d_min and (mi or mj):
                mag = k_rep * (1.0 / d - 1.0 / d_min) / (d * d)
            else:
                mag = 0.0
            f0 = mag * n0
            f1 = mag * n1
            fi0 = -f0
            fi1 = -f1
            fj0 = f0
            fj1 = f1
            # rotational field (veer right)
            if mi or mj:
                h = (d_tan - d) / max(d_tan - rsum, 1e-9)
                h = min(max(h, 0.0), 1.0)
                cw0 = n1
                cw1 = -n0
                gi = (e[i, 0] * n0 + e[i, 1] * n1) / max(dist_t[i], 1e-9)
                gj = -(e[j, 0] * n0 + e[j, 1] * n1) / max(dist_t[j], 1e-9)
                wi = max(gi, 0.0) * h if (mi and dist_t[i] > d - rsum) else 0.0 * h
                wj = max(gj, 0.0) * h if (mj and dist_t[j] > d - rsum) else 0.0 * h
                fi0 += (k_tan * wi) * cw0
                fi1 += (k_tan * wi) * cw1
                fj0 -= (k_tan * wj) * cw0
                fj1 -= (k_tan * wj) * cw1
            # fade near the own target
            fa_i = min(1.0, dist_t[i] / d_min) if mi else 1.0
            fa_j = min(1.0, dist_t[j] / d_min) if mj else 1.0
            fi0 *= fa_i
            fi1 *= fa_i
            fj0 *= fa_j
            fj1 *= fa_j
            # parked robot yields out of an approaching mover's path
            parked_i = not en_route[i] and not frozen[i]
            parked_j = not en_route[j] and not frozen[j]
            yi = d < d_y and parked_i and mj
            yj = d < d_y and parked_j and mi
            if yi or yj:
                h = (d_y - d) / max(d_y - rsum, 1e-9)
                h = min(max(h, 0.0), 1.0)
                for side_k in range(2):
                    if side_k == 0:
                        if not yi:
                            continue
                        mover = j
                        rel_sign = -1.0
                    else:
                        if not yj:
                            continue
                        mover = i
                        rel_sign = 1.0
                    mv0 = state[mover, 2]
                    mv1 = state[mover, 3]
                    sp = np.sqrt(mv0 * mv0 + mv1 * mv1)
                    spc = max(sp, 1e-9)
                    vh0 = mv0 / spc
                    vh1 = mv1 / spc
                    rel0 = rel_sign * n0 * d
                    rel1 = rel_sign * n1 * d
                    along = rel0 * vh0 + rel1 * vh1
                    perp0 = rel0 - along * vh0
                    perp1 = rel1 - along * vh1
                    pn = np.sqrt(perp0 * perp0 + perp1 * perp1)
                    if pn > 0.05:
                        pnc = max(pn, 1e-9)
                        s0 = perp0 / pnc
                        s1 = perp1 / pnc
                    else:
                        s0 = -vh1
                        s1 = vh0
                    inway = sp > 0.05 and along > 0.0 and pn < rsum + margin + 0.5
                    w = k_y * h * (1.0 if inway else 0.0)
                    if side_k == 0:
                        fi0 += w * s0
                        fi1 += w * s1
                    else:
                        fj0 += w * s0
                        fj1 += w * s1
            fI[a, 0] = fi0
            fI[a, 1] = fi1
            fJ[a, 0] = fj0
            fJ[a, 1] = fj1
        # accumulate like np.add.at(acc, I, fI); np.add.at(acc, J, fJ); u += acc
        acc = np.zeros((n, 2))
        for a in range(m):
            if pd[a] < fr:
                acc[pI[a], 0] += fI[a, 0]
                acc[pI[a], 1] += fI[a, 1]
        for a in range(m):
            if pd[a] < fr:
                acc[pJ[a], 0] += fJ[a, 0]
                acc[pJ[a], 1] += fJ[a, 1]
        for i in range(n):
            u0 = u[i, 0] + acc[i, 0]
            u1 = u[i, 1] + acc[i, 1]
            un2 = u0 * u0 + u1 * u1
            if un2 > rob[i, 7]:
                s = rob[i, 1] / np.sqrt(un2)
                u0 *= s
                u1 *= s
            u[i, 0] = u0
            u[i, 1] = u1

    # ---------------------------------------------------------------- safety filter
    if m > 0 or walls:
        _safety_filter(state, u, rob, frozen, pI, pJ, pnh, pd, m, dt, margin, floor, walls)
    if walls:
        _wall_clamp(state, u, rob, frozen, dt, floor)

    # ---------------------------------------------------------------- integrate
    dmin_new = np.inf
    for i in range(n):
        v0 = state[i, 2]
        v1 = state[i, 3]
        a_max = rob[i, 1]
        if frozen[i]:
            sp = np.sqrt(v0 * v0 + v1 * v1)
            brake = min(a_max, sp / dt)
            c = -(brake / max(sp, 1e-12))
            u[i, 0] = c * v0
            u[i, 1] = c * v1
        w0 = v0 + u[i, 0] * dt
        w1 = v1 + u[i, 1] * dt
        sp2 = w0 * w0 + w1 * w1
        if sp2 > rob[i, 8]:
            s = rob[i, 0] / np.sqrt(sp2)
            w0 *= s
            w1 *= s
            sp2 = rob[i, 8]
        dv0 = w0 - v0
        dv1 = w1 - v1
        acc_i = np.sqrt(dv0 * dv0 + dv1 * dv1) * (1.0 / dt)
        speed = np.sqrt(sp2)
        state[i, 2] = w0
        state[i, 3] = w1
        state[i, 0] += w0 * dt
        state[i, 1] += w1 * dt
        if speed > peak_speed[i]:
            peak_speed[i] = speed
        if acc_i > peak_accel[i]:
            peak_accel[i] = acc_i
        distance[i] += speed * dt
        dist_t[i] = sp2          # reuse: |v'|^2 for the reached latch
    steps += 1

    # ---------------------------------------------------------------- pairs for next step
    new_contacts = 0
    keys = contacts
    m_new, dmin_new, ntouch = _find_pairs(state[:, :2], rob[:, 2], prm[_R], pI, pJ, pnh, pd,
                                          grid)
    if m_new <= pI.shape[0]:
        new_contacts, keys = _record_contacts(m_new, ntouch, pI, pJ, pd, rob[:, 2], contacts)

    # ---------------------------------------------------------------- latch + stalls
    issued = 0
    broken = 0
    any_moving = False
    for i in range(n):
        if moving[i]:
            eg0 = goals[i, 0] - state[i, 0]
            eg1 = goals[i, 1] - state[i, 1]
            if (not sub_active[i] and eg0 * eg0 + eg1 * eg1 <= prm[_RT2]
                    and dist_t[i] < prm[_RS2]):
                en_route[i] = False
                moving[i] = False
            else:
                any_moving = True
    if any_moving and steps % check_steps == 0:
        t_s = steps * dt
        cand = np.empty(n, dtype=np.intp)
        cdist = np.empty(n)
        ncand = 0
        for i in range(n):
            if not moving[i]:
                continue
            px = state[i, 0]
            py = state[i, 1]
            if sub_active[i]:
                es0 = px - sub_xy[i, 0]
                es1 = py - sub_xy[i, 1]
                if es0 * es0 + es1 * es1 < prm[_SGT2] or t_s >= sub_deadline[i]:
                    sub_active[i] = False
                    best_dist[i] = np.inf
                    best_time[i] = t_s
            if sub_active[i]:
                et0 = sub_xy[i, 0] - px
                et1 = sub_xy[i, 1] - py
            else:
                et0 = goals[i, 0] - px
                et1 = goals[i, 1] - py
            dist = np.sqrt(et0 * et0 + et1 * et1)
            if dist < best_dist[i] - prm[_SP]:
                best_dist[i] = dist
                best_time[i] = t_s
            if (not sub_active[i] and dist > prm[_SGT]
                    and t_s - best_time[i] > rob[i, 6]):
                g0 = goals[i, 0] - px
                g1 = goals[i, 1] - py
                gn = max(np.sqrt(g0 * g0 + g1 * g1), 1e-9)
                gh0 = g0 / gn
                gh1 = g1 / gn
                cnt = stall_count[i]
                side = 1.0 if cnt % 2 == 0 else -1.0
                off = prm[_SGO] * (1.0 + cnt // 2)
                so = side * off
                sub_xy[i, 0] = px + so * gh1
                sub_xy[i, 1] = py + so * (-gh0)
                if walls:
                    sub_xy[i, 0] = min(max(sub_xy[i, 0], 0.0), floor[0])
                    sub_xy[i, 1] = min(max(sub_xy[i, 1], 0.0), floor[1])
                sub_active[i] = True
                sub_deadline[i] = t_s + rob[i, 6]
                stall_count[i] = cnt + 1
                best_dist[i] = np.inf
                best_time[i] = t_s
                issued += 1
            # deadlock-breaker candidate (FleetDynamics._break_deadlocks)
            if (prm[_BDL] != 0.0 and not sub_active[i] and dist <= prm[_SGT]
                    and t_s - best_time[i] > rob[i, 6]
                    and state[i, 2] * state[i, 2] + state[i, 3] * state[i, 3] < prm[_RS2]):
                cand[ncand] = i
                cdist[ncand] = dist
                ncand += 1
        if ncand >= 2:
            broken = _break_deadlocks(state, goals, rob, en_route, cand, cdist, ncand,
                                      prm[_MARGIN])
    return m_new, dmin_new, new_contacts, keys, issued, broken


def _break_deadlocks(state, goals, rob, en_route, cand, cdist, ncand, margin):
    """Latch the nearer robot of every mutual block among the candidates (ascending) at
    its position (FleetDynamics._break_deadlocks, same pair order); returns the count."""
    done = np.zeros(ncand, dtype=np.bool_)
    broken = 0
    for a in range(ncand):
        i = cand[a]
        for b in range(a + 1, ncand):
            if done[a]:
                break
            j = cand[b]
            if done[b]:
                continue
            s = rob[i, 2] + rob[j, 2] + margin
            ei0 = state[j, 0] - goals[i, 0]
            ei1 = state[j, 1] - goals[i, 1]
            ej0 = state[i, 0] - goals[j, 0]
            ej1 = state[i, 1] - goals[j, 1]
            if ei0 * ei0 + ei1 * ei1 < s * s and ej0 * ej0 + ej1 * ej1 < s * s:
                if cdist[a] <= cdist[b]:
                    c = a
                    w = i
                else:
                    c = b
                    w = j
                done[c] = True
                goals[w, 0] = state[w, 0]
                goals[w, 1] = state[w, 1]
                en_route[w] = False
                broken += 1
    return broken


def _safety_filter(state, u, rob, frozen, pI, pJ, pnh, pd, m, dt, margin, floor, walls):
    """Braking-distance speed cap (FleetDynamics._safety_filter, with its wall rows when
    walls is True: robot-major, walls x = 0, x = W, y = 0, y = H), in place on u."""
    n = state.shape[0]
    g1 = np.empty(m)
    vd = np.empty((n, 2))
    sp2 = np.empty(n)
    for i in range(n):
        a0 = state[i, 2] + u[i, 0] * dt
        a1 = state[i, 3] + u[i, 1] * dt
        vd[i, 0] = a0
        vd[i, 1] = a1
        sp2[i] = a0 * a0 + a1 * a1
    bind = np.empty(m, dtype=np.intp)
    nb = 0
    for a in range(m):
        i = pI[a]
        j = pJ[a]
        n0 = pnh[a, 0]
        n1 = pnh[a, 1]
        g = pd[a] - rob[i, 2] - rob[j, 2] - margin
        si = state[i, 2] * n0 + state[i, 3] * n1
        sj = -(state[j, 2] * n0 + state[j, 3] * n1)
        gg = max(g - (max(si, 0.0) + max(sj, 0.0)) * dt, 0.0)
        g1[a] = gg
        if rob[i, 3] * gg < sp2[i] or rob[j, 3] * gg < sp2[j]:
            bind[nb] = a
            nb += 1
    # wall rows (FleetDynamics._wall_rows): robot, axis, outward sign, g_w', L_w
    nw = 0
    wr = np.empty(4 * n if walls else 0, dtype=np.intp)
    wa = np.empty(4 * n if walls else 0, dtype=np.intp)
    ws = np.empty(4 * n if walls else 0)
    wg = np.empty(4 * n if walls else 0)
    wL = np.empty(4 * n if walls else 0)
    if walls:
        for i in range(n):
            for k in range(4):
                gg, L = _wall_limit(state, rob, i, k, dt, floor)
                if L * L < sp2[i]:
                    wr[nw] = i
                    wa[nw] = k // 2
                    ws[nw] = 1.0 if k % 2 == 1 else -1.0
                    wg[nw] = gg
                    wL[nw] = L
                    nw += 1
    if nb == 0 and nw == 0:
        return
    LcI = np.empty(nb)
    LcJ = np.empty(nb)
    for b in range(nb):
        a = bind[b]
        LcI[b] = np.sqrt(rob[pI[a], 3] * g1[a])
        LcJ[b] = np.sqrt(rob[pJ[a], 3] * g1[a])
    touched = np.zeros(n, dtype=np.bool_)
    xI = np.empty(nb)
    xJ = np.empty(nb)
    xw = np.empty(nw)
    for _ in range(2):
        anyx = False
        for b in range(nb):
            a = bind[b]
            i = pI[a]
            j = pJ[a]
            n0 = pnh[a, 0]
            n1 = pnh[a, 1]
            x = max(vd[i, 0] * n0 + vd[i, 1] * n1 - LcI[b], 0.0)
            y = max(-(vd[j, 0] * n0 + vd[j, 1] * n1) - LcJ[b], 0.0)
            xI[b] = x
            xJ[b] = y
            if x > 0.0:
                touched[i] = True
                anyx = True
            if y > 0.0:
                touched[j] = True
                anyx = True
        if anyx:
            for b in range(nb):
                a = bind[b]
                i = pI[a]
                vd[i, 0] += -xI[b] * pnh[a, 0]
                vd[i, 1] += -xI[b] * pnh[a, 1]
            for b in range(nb):
                a = bind[b]
                j = pJ[a]
                vd[j, 0] += xJ[b] * pnh[a, 0]
                vd[j, 1] += xJ[b] * pnh[a, 1]
        if nw > 0:              # walls after the pairs, from the wish the pairs left
            anyw = False
            for r in range(nw):
                x = max(ws[r] * vd[wr[r], wa[r]] - wL[r], 0.0)
                xw[r] = x
                if x > 0.0:
                    touched[wr[r]] = True
                    anyw = True
            if anyw:
                anyx = True
                for r in range(nw):
                    vd[wr[r], wa[r]] += -ws[r] * xw[r]
        if not anyx:
            break
    sp = np.empty(n)
    hd = np.empty((n, 2))
    V = np.full(n, np.inf)
    for i in range(n):
        s = np.sqrt(vd[i, 0] * vd[i, 0] + vd[i, 1] * vd[i, 1])
        sp[i] = s
        sc = max(s, 1e-12)
        hd[i, 0] = vd[i, 0] / sc
        hd[i, 1] = vd[i, 1] / sc
    for b in range(nb):       # np.minimum.at(V, I, VI)
        a = bind[b]
        i = pI[a]
        c = hd[i, 0] * pnh[a, 0] + hd[i, 1] * pnh[a, 1]
        if c > 0.0:
            x = np.sqrt(rob[i, 3] * g1[a] / c)
            if x < V[i]:
                V[i] = x
    for b in range(nb):       # np.minimum.at(V, J, VJ)
        a = bind[b]
        j = pJ[a]
        c = -(hd[j, 0] * pnh[a, 0] + hd[j, 1] * pnh[a, 1])
        if c > 0.0:
            x = np.sqrt(rob[j, 3] * g1[a] / c)
            if x < V[j]:
                V[j] = x
    for r in range(nw):       # np.minimum.at(V, rw, VW)
        i = wr[r]
        c = ws[r] * hd[i, wa[r]]
        if c > 0.0:
            x = min(np.sqrt(2.0 * rob[i, 3] * wg[r] / c), wg[r] / (dt * c))
            if x < V[i]:
                V[i] = x
    for k in range(n):
        if frozen[k] or not (touched[k] or sp[k] > V[k]):
            continue
        h0 = hd[k, 0]
        h1 = hd[k, 1]
        f = min(1.0, V[k] / max(sp[k], 1e-12))
        uk0 = (vd[k, 0] * f - state[k, 2]) / dt
        uk1 = (vd[k, 1] * f - state[k, 3]) / dt
        along = uk0 * h0 + uk1 * h1
        perp0 = uk0 - along * h0
        perp1 = uk1 - along * h1
        ak = rob[k, 1]
        along = min(max(along, -ak), ak)
        pn = np.sqrt(perp0 * perp0 + perp1 * perp1)
        room = np.sqrt(max(ak * ak - along * along, 0.0))
        c = min(1.0, room / max(pn, 1e-12))
        perp0 *= c
        perp1 *= c
        u[k, 0] = along * h0 + perp0
        u[k, 1] = along * h1 + perp1


def _wall_limit(state, rob, i, k, dt, floor):
    """L_w of robot i and wall k (x = 0, x = W, y = 0, y = H): FleetDynamics._wall_limits."""
    if k == 0:
        gw = state[i, 0]
        sw = -state[i, 2]
    elif k == 1:
        gw = floor[0] - state[i, 0]
        sw = state[i, 2]
    elif k == 2:
        gw = state[i, 1]
        sw = -state[i, 3]
    else:
        gw = floor[1] - state[i, 1]
        sw = state[i, 3]
    gg = max(gw - max(sw, 0.0) * dt, 0.0)
    return gg, min(np.sqrt(2.0 * rob[i, 3] * gg), gg / dt)


def _wall_clamp(state, u, rob, frozen, dt, floor):
    """The walls' last word on u, in place (FleetDynamics._wall_clamp, same order)."""
    n = state.shape[0]
    for k in range(4):
        ax = k // 2
        sg = 1.0 if k % 2 == 1 else -1.0
        for i in range(n):
            if frozen[i]:
                continue
            _, L = _wall_limit(state, rob, i, k, dt, floor)
            if not sg * (state[i, 2 + ax] + u[i, ax] * dt) > L:
                continue
            a = rob[i, 1]
            ua = min(max((sg * L - state[i, 2 + ax]) / dt, -a), a)
            u[i, ax] = ua
            room = np.sqrt(max(rob[i, 7] - ua * ua, 0.0))
            u[i, 1 - ax] = min(max(u[i, 1 - ax], -room), room)


def _find_pairs_entry(p, radius, R, pI, pJ, pnh, pd, contacts, grid):
    """Neighbour search + contact record (after the pair buffers had to grow).

    Returns (npairs, min d, new contacts, sorted contact keys); npairs > buffer size means
    the buffers are still too small (nothing recorded).
    """
    m, dmin, ntouch = _find_pairs(p, radius, R, pI, pJ, pnh, pd, grid)
    if m > pI.shape[0]:
        return m, dmin, 0, contacts
    new, keys = _record_contacts(m, ntouch, pI, pJ, pd, radius, contacts)
    return m, dmin, new, keys


def _reached(state, goals, reach_tol2, reach_speed2):
    """(N,) bool: |p - goal|^2 <= reach_tol^2 and |v|^2 < reach_speed^2 (FleetDynamics.reached)."""
    n = state.shape[0]
    out = np.empty(n, dtype=np.bool_)
    for i in range(n):
        e0 = state[i, 0] - goals[i, 0]
        e1 = state[i, 1] - goals[i, 1]
        out[i] = (e0 * e0 + e1 * e1 <= reach_tol2
                  and state[i, 2] * state[i, 2] + state[i, 3] * state[i, 3] < reach_speed2)
    return out


# compile: helpers first so the entry points call the compiled versions
_emit = _jit(_emit)
_find_pairs = _jit(_find_pairs)
_record_contacts = _jit(_record_contacts)
_wall_limit = _jit(_wall_limit)
_wall_clamp = _jit(_wall_clamp)
_safety_filter = _jit(_safety_filter)
_break_deadlocks = _jit(_break_deadlocks)
step_kernel = _jit(_step)
find_pairs_kernel = _jit(_find_pairs_entry)
reached_kernel = _jit(_reached)
