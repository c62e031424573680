"""Tests of the LQR + APF fleet dynamics (sim_node/dynamics.py).

Layers: exact answers (LQR closed form, integrator against a per-robot reference loop),
finite differences (APF gradient), agreement of the two neighbour searches (hypothesis),
and scenario runs that must end with every goal reached, no collision and every limit held.
"""
import math
import os
import tempfile

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_node.dynamics import DynamicsParams, FleetDynamics, lqr_gain, repulsion_gradient, repulsion_potential

EPS = 1e-9


# ---------------------------------------------------------------------------- helpers
def run_until_reached(fleet, max_steps):
    """Step until no robot is en route; returns the steps taken (fails if max reached)."""
    for k in range(max_steps):
        fleet.step()
        if not fleet.en_route.any():
            return k + 1
    pytest.fail(f"not all goals reached in {max_steps} steps: en_route={fleet.en_route}, "
                f"dist={np.linalg.norm(fleet.state[:, :2] - fleet.goals, axis=1)}")


def assert_safe(fleet):
    assert fleet.collisions == 0, f"collisions={fleet.collisions}, min sep {fleet.min_separation_m}"
    assert np.all(fleet.peak_speed_mps <= fleet.v_max_mps + EPS)
    assert np.all(fleet.peak_accel_mps2 <= fleet.a_max_mps2 + EPS)


def spaced_points(rng, n, side_m, gap_m, lo_m=0.0):
    pts = []
    while len(pts) < n:
        c = rng.uniform(lo_m, side_m, 2)
        if all(np.hypot(*(c - q)) >= gap_m for q in pts):
            pts.append(c)
    return np.array(pts)


def trapezoid_s(d_m, v_mps, a_mps2):
    if d_m >= v_mps**2 / a_mps2:
        return d_m / v_mps + v_mps / a_mps2
    return 2.0 * math.sqrt(d_m / a_mps2)


# ---------------------------------------------------------------------------- LQR
@pytest.mark.parametrize("qp,qv,r", [(4.0, 0.0, 1.0), (1.0, 1.0, 1.0), (10.0, 3.0, 0.5),
                                     (0.2, 5.0, 2.0)])
def test_lqr_gain_matches_double_integrator_closed_form(qp, qv, r):
    K = lqr_gain(qp, qv, r)
    k1 = math.sqrt(qp / r)
    k2 = math.sqrt((qv + 2.0 * math.sqrt(qp * r)) / r)
    expect = np.array([[k1, 0.0, k2, 0.0], [0.0, k1, 0.0, k2]])
    np.testing.assert_allclose(K, expect, rtol=1e-9, atol=1e-12)


def test_default_gain():
    prm = DynamicsParams()
    K = lqr_gain(prm.q_pos, prm.q_vel, prm.r)
    np.testing.assert_allclose(K[0, [0, 2]], [2.0, math.sqrt(6.0)], rtol=1e-9)


@pytest.mark.parametrize("args", [(0.0, 0.0, 1.0), (1.0, -1.0, 1.0), (1.0, 0.0, 0.0)])
def test_lqr_gain_rejects_bad_weights(args):
    with pytest.raises(ValueError):
        lqr_gain(*args)


# ---------------------------------------------------------------------------- APF
def test_repulsion_gradient_matches_finite_differences():
    rng = np.random.default_rng(3)
    p = spaced_points(rng, 12, 8.0, 0.8)        # dense: many pairs inside d_min
    kw = dict(k_rep=2.0, d_min_m=3.0)
    g = repulsion_gradient(p, **kw)
    h = 1e-6
    fd = np.zeros_like(p)
    for i in range(p.shape[0]):
        for a in range(2):
            pp, pm = p.copy(), p.copy()
            pp[i, a] += h
            pm[i, a] -= h
            fd[i, a] = (repulsion_potential(pp, **kw) - repulsion_potential(pm, **kw)) / (2 * h)
    assert np.abs(g).max() > 0.1                  # the configuration does interact
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-6)


def test_repulsion_two_points_exact():
    p = np.array([[0.0, 0.0], [2.0, 0.0]])
    g = repulsion_gradient(p, k_rep=2.0, d_min_m=3.0)
    mag = 2.0 * (1 / 2 - 1 / 3) / 4.0            # k (1/d - 1/d_min) / d^2
    np.testing.assert_allclose(g, [[mag, 0.0], [-mag, 0.0]], rtol=1e-12)
    # beyond d_min nothing
    assert not repulsion_gradient(np.array([[0, 0], [3.5, 0]]), k_rep=2.0, d_min_m=3.0).any()


def test_repulsion_rejects_coincident_points_and_bad_method():
    with pytest.raises(ValueError, match="coincide"):
        repulsion_gradient(np.zeros((2, 2)), k_rep=1.0, d_min_m=3.0)
    with pytest.raises(ValueError, match="method"):
        repulsion_gradient(np.zeros((1, 2)), k_rep=1.0, d_min_m=3.0, method="grid")


@settings(max_examples=60, deadline=None)
@given(n=st.integers(0, 40), side=st.floats(2.0, 40.0), seed=st.integers(0, 2**31 - 1),
       d_min=st.floats(0.5, 6.0))
def test_pairs_and_kdtree_repulsion_agree(n, side, seed, d_min):
    p = np.random.default_rng(seed).uniform(0.0, side, size=(n, 2))
    if n >= 2:
        dd = np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(n) * 1e9
        if dd.min() < 1e-3:
            return                                 # near-coincident: both raise or blow up
    a = repulsion_gradient(p, k_rep=2.0, d_min_m=d_min, method="pairs")
    b = repulsion_gradient(p, k_rep=2.0, d_min_m=d_min, method="kdtree")
    np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10)


# ---------------------------------------------------------------------------- integrator
def test_batched_step_equals_per_robot_reference_without_interactions():
    """Far-apart heterogeneous robots: step() == the documented per-robot equations."""
    rng = np.random.default_rng(7)
    n = 6
    p0 = np.c_[np.arange(n) * 200.0, np.zeros(n)]
    goals = p0 + rng.uniform(-30, 30, size=(n, 2))
    vmax = rng.uniform(0.5, 2.5, n)
    amax = rng.uniform(0.3, 1.5, n)
    prm = DynamicsParams()
    fleet = FleetDynamics(p0, params=prm, v_max_mps=vmax, a_max_mps2=amax, radius_m=0.5)
    fleet.set_goals(np.arange(n), goals)
    s = prm.gain_time_scale_s * amax / vmax           # documented gain scheduling
    gains = [lqr_gain(prm.q_pos * s[i] ** 4, prm.q_vel * s[i] ** 2, prm.r)[0, [0, 2]]
             for i in range(n)]
    ref = [(p0[i].copy(), np.zeros(2)) for i in range(n)]
    dt = prm.dt_s
    for _ in range(400):
        fleet.step()
        for i in range(n):
            p, v = ref[i]
            kp, kv = gains[i]
            u = kp * (goals[i] - p) - kv * v
            if np.linalg.norm(u) > amax[i]:
                u = u * amax[i] / np.linalg.norm(u)
            v = v + u * dt
            if np.linalg.norm(v) > vmax[i]:
                v = v * vmax[i] / np.linalg.norm(v)
            p = p + v * dt
            ref[i] = (p, v)
    np.testing.assert_allclose(fleet.state[:, :2], [r[0] for r in ref], rtol=0, atol=1e-9)
    np.testing.assert_allclose(fleet.state[:, 2:], [r[1] for r in ref], rtol=0, atol=1e-9)
    assert fleet.min_separation_m == np.inf and fleet.collisions == 0


def test_single_robot_30m_close_to_trapezoid(record_property):
    fleet = FleetDynamics(np.array([[0.0, 0.0]]))
    fleet.set_goal(0, [30.0, 0.0])
    steps = run_until_reached(fleet, 2000)
    t = steps * fleet.params.dt_s
    ratio = t / trapezoid_s(30.0, 2.0, 1.0)
    record_property("lqr_over_trapezoid_30m", ratio)
    assert 1.0 <= ratio <= 1.10, f"LQR took {t:.2f} s, {ratio:.3f} x the trapezoid"
    assert abs(fleet.distance_m[0] - 30.0) < 0.2
    assert fleet.max_speed_mps == pytest.approx(2.0)
    assert_safe(fleet)


def test_heterogeneous_fleet_respects_each_robots_limits():
    vmax = np.array([0.5, 1.0, 2.0, 3.0])
    amax = np.array([0.25, 0.5, 1.0, 2.0])
    p0 = np.c_[np.zeros(4), np.arange(4) * 50.0]
    fleet = FleetDynamics(p0, v_max_mps=vmax, a_max_mps2=amax)
    fleet.set_goals(np.arange(4), p0 + [40.0, 0.0])
    run_until_reached(fleet, 5000)
    assert_safe(fleet)
    np.testing.assert_allclose(fleet.peak_speed_mps, vmax, rtol=1e-6)   # each hits its own cap
    np.testing.assert_allclose(fleet.peak_accel_mps2, amax, rtol=1e-6)


def test_validation_errors():
    with pytest.raises(ValueError, match="shape"):
        FleetDynamics(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="v_max_mps"):
        FleetDynamics(np.zeros((2, 2)), v_max_mps=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="a_max_mps2"):
        FleetDynamics(np.zeros((1, 2)), a_max_mps2=0.0)
    with pytest.raises(ValueError, match="brake_frac"):
        DynamicsParams(brake_frac=1.0)
    f = FleetDynamics(np.zeros((1, 2)))
    with pytest.raises(IndexError):
        f.set_goal(1, [0, 0])
    with pytest.raises(ValueError):
        f.set_goals([0], [[0, 0], [1, 1]])


# ---------------------------------------------------------------------------- interactions
@pytest.mark.parametrize("offset_m", [0.0, 0.3, -0.3])
def test_head_on_pair_swaps_without_collision(offset_m):
    p0 = np.array([[0.0, 0.0], [20.0, offset_m]])
    fleet = FleetDynamics(p0)
    fleet.set_goals([0, 1], p0[::-1])
    run_until_reached(fleet, 1200)
    assert_safe(fleet)
    assert fleet.reached().all()
    assert fleet.min_separation_m >= 1.0


def test_robot_crosses_a_parked_robot():
    fleet = FleetDynamics(np.array([[0.0, 0.0], [10.0, 0.0]]))
    fleet.set_goal(0, [20.0, 0.0])                 # robot 1 is parked exactly in the way
    run_until_reached(fleet, 1200)
    assert_safe(fleet)
    # the parked robot is back on its spot
    assert np.linalg.norm(fleet.state[1, :2] - [10.0, 0.0]) <= fleet.params.reach_tol_m
    for _ in range(400):
        fleet.step()
    assert fleet.reached().all()


def test_crowded_corner_grid():
    """Eight robots from afar to a 2 x 4 grid of goals 1.5 m apart in a corner."""
    rng = np.random.default_rng(0)
    goals = np.array([[x, y] for x in (1.0, 2.5, 4.0, 5.5) for y in (1.0, 2.5)])
    fleet = FleetDynamics(spaced_points(rng, 8, 40.0, 2.0, lo_m=10.0))
    fleet.set_goals(np.arange(8), goals)
    run_until_reached(fleet, 4000)
    for _ in range(200):              # neighbours nudged by the last arrival settle back
        fleet.step()
    assert_safe(fleet)
    assert fleet.reached().all()


def test_ring_swap_through_the_centre():
    """Eight robots on a circle, each to the antipode: all meet in the middle."""
    ang = np.arange(8) * 2 * np.pi / 8
    p0 = 10.0 * np.c_[np.cos(ang), np.sin(ang)]
    fleet = FleetDynamics(p0)
    fleet.set_goals(np.arange(8), -p0)
    run_until_reached(fleet, 3000)
    assert_safe(fleet)


@pytest.mark.parametrize("seed", range(6))
def test_random_crowded_swaps_all_reach(seed):
    rng = np.random.default_rng(seed)
    fleet = FleetDynamics(spaced_points(rng, 8, 20.0, 2.0))
    fleet.set_goals(np.arange(8), spaced_points(rng, 8, 20.0, 2.0))
    run_until_reached(fleet, 3000)
    assert_safe(fleet)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 7))
def test_no_collision_and_limits_hold_property(seed, n):
    rng = np.random.default_rng(seed)
    fleet = FleetDynamics(spaced_points(rng, n, 15.0, 1.5),
                          v_max_mps=rng.uniform(0.5, 2.5, n), a_max_mps2=rng.uniform(0.5, 1.5, n))
    fleet.set_goals(np.arange(n), spaced_points(rng, n, 15.0, 1.5))
    for _ in range(300):
        fleet.step()
    assert_safe(fleet)


def test_frozen_robot_stops_and_is_avoided():
    fleet = FleetDynamics(np.array([[0.0, 0.0], [-15.0, 0.0]]))
    fleet.set_goal(0, [30.0, 0.0])
    for _ in range(100):
        fleet.step()
    fleet.set_frozen(0, True)                      # fails at speed: brakes at a_max
    for _ in range(100):
        fleet.step()
    assert np.linalg.norm(fleet.state[0, 2:]) == 0.0
    assert fleet.peak_accel_mps2[0] <= 1.0 + EPS
    stop = fleet.state[0, :2].copy()
    fleet.set_goal(1, stop + [10.0, 0.0])          # straight through the failed robot
    for _ in range(2000):
        fleet.step()
        if not fleet.en_route[1]:
            break
    assert not fleet.en_route[1]
    np.testing.assert_array_equal(fleet.state[0, :2], stop)
    assert_safe(fleet)
    fleet.set_frozen(0, False)
    np.testing.assert_array_equal(fleet.goals[0], stop)


def test_neighbour_search_methods_give_the_same_motion():
    rng = np.random.default_rng(11)
    p0 = spaced_points(rng, 12, 20.0, 2.0)
    goals = spaced_points(rng, 12, 20.0, 2.0)
    fleets = [FleetDynamics(p0, params=DynamicsParams(neighbour_search_above=k)) for k in (64, 1)]
    assert not fleets[0]._use_kdtree and fleets[1]._use_kdtree
    for f in fleets:
        f.set_goals(np.arange(12), goals)
        for _ in range(300):
            f.step()
    np.testing.assert_allclose(fleets[0].state, fleets[1].state, rtol=0, atol=1e-8)


def test_add_robot_grows_the_fleet():
    fleet = FleetDynamics(np.array([[0.0, 0.0]]))
    i = fleet.add_robot([10.0, 0.0], v_max_mps=1.0, a_max_mps2=0.5, radius_m=0.4)
    assert i == 1 and fleet.n == 2 and fleet.state.shape == (2, 4)
    fleet.set_goal(i, [10.0, 8.0])
    fleet.set_goal(0, [20.0, 0.0])
    run_until_reached(fleet, 2000)
    assert fleet.peak_speed_mps[1] <= 1.0 + EPS
    assert_safe(fleet)


def test_collisions_are_counted_per_contact():
    fleet = FleetDynamics(np.array([[0.0, 0.0], [0.8, 0.0]]))   # overlapping from the start
    assert fleet.collisions == 1 and fleet.min_separation_m == pytest.approx(0.8)
    for _ in range(5):
        fleet.step()
    assert fleet.collisions == 1                   # the same contact, not one per step
    fleet.state[1, :2] = [5.0, 0.0]
    fleet.step()
    assert fleet.collisions == 1
    fleet.state[1, :2] = [0.9, 0.0]                # a new contact
    fleet.step()
    assert fleet.collisions == 2


# ---------------------------------------------------------------------------- walls
# FleetDynamics(..., floor_m=(W, H)) keeps centres in [0, W] x [0, H] inside the safety
# filter (issue 13). Tolerance for "not past a wall": 1e-9 m. The filter and the final
# clamp keep every step's outward travel within the predicted gap g_w' exactly; what is left
# is the rounding of p + v dt (about 1e-15 m at |p| <= 20 m, measured 4e-22 m on
# bench/stress_nav2_walls.py).
WALL_TOL_M = 1e-9
FLOOR = (20.0, 12.0)


def clip_after_step(fleet, floor=FLOOR):
    """The Nav2 stand-in's walls before the fix: after the step, a centre past an edge put
    back on it and its outward speed zeroed, outside the safety filter."""
    z = fleet.state
    p, v = z[:, :2], z[:, 2:]
    below, above = p < 0.0, p > np.asarray(floor)
    v[below & (v < 0.0)] = 0.0
    v[above & (v > 0.0)] = 0.0
    np.clip(p, 0.0, floor, out=p)


def off_floor_m(fleet, floor=FLOOR) -> float:
    p = fleet.state[:, :2]
    return max(float(np.max(-p)), float(np.max(p - np.asarray(floor))))


# three robots sent to goals on the bottom wall, two of them pushed along it by the third
# (found by a search over small random cases near a wall; goals at least 1.3 m apart)
PUSH_P0 = np.array([[7.64, 0.09], [11.54, 1.81], [4.66, 2.0]])
PUSH_GOALS = np.array([[11.46, 0.0], [9.56, 0.0], [3.04, 0.0]])


def test_old_post_step_clip_makes_a_contact_in_the_push_case():
    """The reference for the next test: the same dynamics without walls, clipped after every
    step as the stand-in did, make a contact (0.75 m centre distance for 1.0 m discs)."""
    fleet = FleetDynamics(PUSH_P0)
    fleet.set_goals(np.arange(3), PUSH_GOALS)
    for _ in range(600):
        fleet.step()
        clip_after_step(fleet)
    assert fleet.collisions >= 1 and fleet.min_separation_m < 0.8


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_walls_in_the_filter_push_case_no_contact_no_excursion(backend):
    """The push case with the walls inside the safety filter: no contact, the safety margin
    held (min separation >= 2 r + margin - 1e-3), no centre past a wall (WALL_TOL_M) at
    any step, the limits held, and every goal reached."""
    if backend == "numba" and not _kernels.NUMBA_OK:
        pytest.skip(_kernels.NUMBA_ERROR)
    fleet = FleetDynamics(PUSH_P0, floor_m=FLOOR, backend=backend)
    fleet.set_goals(np.arange(3), PUSH_GOALS)
    for _ in range(1200):
        fleet.step()
        assert off_floor_m(fleet) <= WALL_TOL_M
        if not fleet.en_route.any():
            break
    assert not fleet.en_route.any(), np.linalg.norm(fleet.state[:, :2] - fleet.goals, axis=1)
    assert_safe(fleet)
    assert fleet.min_separation_m >= 1.0 + fleet.params.safety_margin_m - 1e-3
    assert fleet.max_off_floor_m <= WALL_TOL_M


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_goals_and_stall_subgoals_are_clipped_onto_the_floor(backend):
    """A goal past a corner is clipped onto it. A robot driving along the bottom wall of a
    4 x 3 m floor towards a frozen robot standing on that wall stalls; its perpendicular
    sub-goals (the first to its right, off the floor; later ones longer than the floor is
    high) are clipped onto the floor, and it gets round and reaches its goal, on the floor
    throughout."""
    if backend == "numba" and not _kernels.NUMBA_OK:
        pytest.skip(_kernels.NUMBA_ERROR)
    lone = FleetDynamics(np.array([[1.0, 1.0]]), floor_m=(4.0, 3.0), backend=backend)
    lone.set_goal(0, (9.0, -2.0))
    assert list(lone.goals[0]) == [4.0, 0.0]
    fleet = FleetDynamics(np.array([[0.6, 0.0], [2.2, 0.0]]), floor_m=(4.0, 3.0), backend=backend)
    fleet.set_frozen(1, True)
    fleet.set_goal(0, (3.6, 0.0))
    for _ in range(2000):
        fleet.step()
        assert np.all(fleet._sub_xy >= 0.0) and np.all(fleet._sub_xy <= [4.0, 3.0])
        assert off_floor_m(fleet, (4.0, 3.0)) <= WALL_TOL_M
        if not fleet.en_route[0]:
            break
    assert fleet.stalls >= 2 and fleet.reached()[0]
    assert_safe(fleet)
    with pytest.raises(ValueError, match="floor_m"):
        FleetDynamics(np.zeros((1, 2)), floor_m=(4.0, -1.0))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 6), floor=st.sampled_from([(8.0, 6.0), (20.0, 12.0)]))
def test_walls_property_no_contact_no_excursion(seed, n, floor):
    """Random robots on a small floor, sent to random points on the walls and corners (or
    anywhere, one in four), three rounds of goals: no contact, no centre past a wall
    (WALL_TOL_M), limits held."""
    rng = np.random.default_rng(seed)
    W, H = floor
    p0 = []
    while len(p0) < n:
        c = rng.uniform(0.0, 1.0, 2) * floor
        if all(np.hypot(*(c - q)) >= 1.3 for q in p0):
            p0.append(c)
    p0 = np.array(p0)
    fleet = FleetDynamics(p0, floor_m=floor)
    for _ in range(3):
        side = rng.integers(0, 5, n)
        t = rng.uniform(0.0, 1.0, n)
        goals = np.stack([np.where(side == 0, 0.0, np.where(side == 1, W, t * W)),
                          np.where(side == 2, 0.0, np.where(side == 3, H, t * H))], axis=1)
        goals[side == 4] = rng.uniform(0.0, 1.0, (int((side == 4).sum()), 2)) * floor
        fleet.set_goals(np.arange(n), goals)
        for _ in range(200):
            fleet.step()
    assert_safe(fleet)
    assert fleet.max_off_floor_m <= WALL_TOL_M


# ---------------------------------------------------------------------------- back ends
# The numba kernel (sim_node/_kernels.py) must reproduce the numpy reference. Its neighbour
# search always yields the row-major all-pairs order, so above neighbour_search_above it is
# compared with the numpy all-pairs search (neighbour_search_above raised), whose rounding
# it shares; the numpy cKDTree order differs from both by rounding only.
from sim_node import _kernels  # noqa: E402

needs_numba = pytest.mark.skipif(not _kernels.NUMBA_OK, reason=_kernels.NUMBA_ERROR or "numba")
FIGURES = ("state", "goals", "en_route", "frozen", "peak_speed_mps", "peak_accel_mps2",
           "distance_m", "_sub_active", "_sub_xy", "_stall_count")


def twin(p0, *, params=None, numpy_params=None, **kw):
    """(numpy fleet, numba fleet) from the same start."""
    a = FleetDynamics(p0, params=numpy_params or params, backend="numpy", **kw)
    b = FleetDynamics(p0, params=params, backend="numba", **kw)
    return a, b


def assert_same(a, b, tol=1e-9, where=""):
    for name in FIGURES:
        x, y = getattr(a, name), getattr(b, name)
        if x.dtype == bool:
            np.testing.assert_array_equal(x, y, err_msg=f"{name} {where}")
        else:
            np.testing.assert_allclose(x, y, rtol=0, atol=tol, err_msg=f"{name} {where}")
    assert (a.collisions, a.stalls, a.steps) == (b.collisions, b.stalls, b.steps), where
    np.testing.assert_array_equal(a.reached(), b.reached(), err_msg=f"reached {where}")
    assert a.min_separation_m == pytest.approx(b.min_separation_m, abs=tol), where


def run_twin(fleets, steps, events=None):
    """Step both fleets, apply events {step: fn(fleet)} to both, compare after every step."""
    events = events or {}
    for k in range(steps):
        if k in events:
            for f in fleets:
                events[k](f)
        for f in fleets:
            f.step()
        assert_same(*fleets, where=f"after step {k + 1}")


def test_backend_selection_and_errors():
    assert FleetDynamics(np.zeros((1, 2)), backend="numpy").backend == "numpy"
    with pytest.raises(ValueError, match="backend"):
        FleetDynamics(np.zeros((1, 2)), backend="cuda")
    expect = "numba" if _kernels.NUMBA_OK else "numpy"
    assert FleetDynamics(np.zeros((1, 2))).backend == expect


def test_mrta_no_numba_forces_the_numpy_fallback():
    import os
    import subprocess
    import sys
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    code = ("from sim_node import _kernels; from sim_node.dynamics import FleetDynamics\n"
            "import numpy as np\n"
            "assert not _kernels.NUMBA_OK and 'MRTA_NO_NUMBA' in _kernels.NUMBA_ERROR\n"
            "f = FleetDynamics(np.zeros((2, 2)) + [[0, 0], [5, 0]]); f.step()\n"
            "assert f.backend == 'numpy'\n"
            "try:\n    FleetDynamics(np.zeros((1, 2)), backend='numba')\n"
            "except ValueError as e:\n    assert 'unavailable' in str(e)\n"
            "else:\n    raise SystemExit('backend=numba accepted without numba')\n")
    env = dict(os.environ, MRTA_NO_NUMBA="1", PYTHONPATH=root)
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr


def test_cache_dir_choice():
    home_cache = os.path.join(os.path.expanduser("~"), ".cache", "mrta_ros", "numba")
    assert _kernels.pick_cache_dir("/m", {"NUMBA_CACHE_DIR": "/x"}, lambda p: False) is None
    assert _kernels.pick_cache_dir("/m", {}, lambda p: p == "/m/__pycache__") is None
    assert _kernels.pick_cache_dir("/m", {}, lambda p: p == home_cache) == home_cache
    tmp = _kernels.pick_cache_dir("/m", {}, lambda p: p.startswith(tempfile.gettempdir()))
    assert tmp is not None and tmp.startswith(tempfile.gettempdir()) and "mrta_ros_numba" in tmp
    assert _kernels.pick_cache_dir("/m", {}, lambda p: False) is None


@needs_numba
@pytest.mark.parametrize("offset_m", [0.0, 0.3])
def test_backends_agree_head_on(offset_m):
    fleets = twin(np.array([[0.0, 0.0], [20.0, offset_m]]))
    for f in fleets:
        f.set_goals([0, 1], [[20.0, 0.0], [0.0, offset_m]])
    run_twin(fleets, 320)
    assert not fleets[1].en_route.any()


@needs_numba
def test_backends_agree_through_parked_robot_and_frozen_robot():
    fleets = twin(np.array([[0.0, 0.0], [10.0, 0.1], [14.0, -0.4]]))
    for f in fleets:
        f.set_goal(0, [20.0, 0.0])
    run_twin(fleets, 500, events={
        60: lambda f: f.set_frozen(2, True),      # a robot fails in the way ...
        300: lambda f: f.set_frozen(2, False),    # ... and recovers
        320: lambda f: f.set_goal(2, [0.0, 0.0])})
    assert fleets[1].collisions == 0


@needs_numba
def test_backends_agree_crowded_corner_with_stalls():
    rng = np.random.default_rng(4)
    p0 = spaced_points(rng, 8, 20.0, 2.5, lo_m=4.0)
    xs, ys = np.meshgrid(np.arange(4) * 1.5, np.arange(2) * 1.5)
    goals = np.c_[xs.ravel(), ys.ravel()]
    fleets = twin(p0)
    for f in fleets:
        f.set_goals(np.arange(8), goals)
    run_twin(fleets, 1100)
    assert fleets[1].stalls > 0                      # the sub-goal path was exercised


@needs_numba
def test_backends_agree_heterogeneous_limits_and_add_robot():
    rng = np.random.default_rng(8)
    p0 = spaced_points(rng, 6, 16.0, 2.5)
    kw = dict(v_max_mps=rng.uniform(0.5, 2.5, 6), a_max_mps2=rng.uniform(0.3, 1.5, 6),
              radius_m=rng.uniform(0.3, 0.6, 6))
    fleets = twin(p0, **kw)
    goals = spaced_points(rng, 6, 16.0, 2.5)
    for f in fleets:
        f.set_goals(np.arange(6), goals)
    run_twin(fleets, 600, events={
        100: lambda f: f.add_robot([8.0, 8.0], v_max_mps=1.2, a_max_mps2=0.6, radius_m=0.4),
        101: lambda f: f.set_goal(6, [0.0, 16.0])})


@needs_numba
def test_backends_agree_on_contacts():
    fleets = twin(np.array([[0.0, 0.0], [0.8, 0.0], [30.0, 0.0]]))   # 0 and 1 overlap
    assert fleets[1].collisions == 1
    def teleport(xy):
        def ev(f):
            f.state[1, :2] = xy
        return ev
    run_twin(fleets, 12, events={5: teleport([5.0, 0.0]), 8: teleport([0.9, 0.0])})
    assert fleets[1].collisions == 2


@needs_numba
def test_backends_agree_above_the_search_threshold_with_buffer_growth():
    """100 robots in a dense block: the kernel's cell list (and its pair buffer growing past
    16 N) against the numpy all-pairs search."""
    xs, ys = np.meshgrid(np.arange(10) * 1.3, np.arange(10) * 1.3)
    p0 = np.c_[xs.ravel(), ys.ravel()]
    rng = np.random.default_rng(2)
    goals = p0[rng.permutation(100)] + [25.0, 5.0]
    fleets = twin(p0, numpy_params=DynamicsParams(neighbour_search_above=10_000))
    assert fleets[1]._grid and not fleets[0]._use_kdtree
    for f in fleets:
        f.set_goals(np.arange(100), goals)
    run_twin(fleets, 150)
    assert fleets[1]._pI.size > 16 * 100
    # and the numpy cKDTree path stays within rounding for a short horizon
    kd = FleetDynamics(p0, backend="numpy")
    kd.set_goals(np.arange(100), goals)
    for _ in range(20):
        kd.step()
    ref = FleetDynamics(p0, backend="numba")
    ref.set_goals(np.arange(100), goals)
    for _ in range(20):
        ref.step()
    np.testing.assert_allclose(kd.state, ref.state, rtol=0, atol=1e-8)


@needs_numba
@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 12),
       side=st.floats(6.0, 40.0), kd=st.sampled_from([64, 1]))
def test_backends_agree_property(seed, n, side, kd):
    """Random fleets (limits, radii, start, goals, a frozen robot) follow the same path in
    both back ends; kd=1 exercises the kernel's cell list against the numpy all-pairs."""
    rng = np.random.default_rng(seed)
    p0 = spaced_points(rng, n, side, 1.5)
    kw = dict(v_max_mps=rng.uniform(0.5, 2.5, n), a_max_mps2=rng.uniform(0.3, 1.5, n),
              radius_m=rng.uniform(0.3, 0.6, n))
    fleets = twin(p0, params=DynamicsParams(neighbour_search_above=kd),
                  numpy_params=DynamicsParams(neighbour_search_above=64), **kw)
    goals = rng.uniform(0.0, side, size=(n, 2))
    for f in fleets:
        f.set_goals(np.arange(n), goals)
    fz = int(rng.integers(0, n))
    run_twin(fleets, 200, events={40: lambda f: f.set_frozen(fz, True)})


@needs_numba
@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 8), kd=st.sampled_from([64, 1]))
def test_backends_agree_with_walls_property(seed, n, kd):
    """With floor_m (the wall rows of the filter, the wall clamp, clipped sub-goals) both back
    ends follow the same path: random limits, goals on the walls of a 10 x 7 m floor, a
    robot frozen mid-way."""
    rng = np.random.default_rng(seed)
    floor = (10.0, 7.0)
    p0 = np.clip(spaced_points(rng, n, 10.0, 1.5), 0.0, floor)
    if n > 1 and np.min(np.linalg.norm(p0[:, None] - p0[None], axis=2) + 9 * np.eye(n)) < 1.2:
        return
    kw = dict(v_max_mps=rng.uniform(0.5, 2.5, n), a_max_mps2=rng.uniform(0.3, 1.5, n),
              radius_m=rng.uniform(0.3, 0.6, n), floor_m=floor)
    fleets = twin(p0, params=DynamicsParams(neighbour_search_above=kd),
                  numpy_params=DynamicsParams(neighbour_search_above=64), **kw)
    goals = np.stack([rng.uniform(0.0, 10.0, n), rng.choice([0.0, 7.0], n)], axis=1)
    for f in fleets:
        f.set_goals(np.arange(n), goals)
    fz = int(rng.integers(0, n))
    run_twin(fleets, 200, events={60: lambda f: f.set_frozen(fz, True)})
    assert fleets[0].max_off_floor_m == fleets[1].max_off_floor_m


@needs_numba
@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(0, 150),
       side=st.sampled_from([1.0, 30.0, 300.0, 1e5]), R=st.floats(0.5, 12.0),
       lattice=st.booleans())
def test_kernel_cell_list_equals_all_pairs(seed, n, side, R, lattice):
    """The kernel's cell list returns exactly the double loop's pairs, in the same order,
    also for points on cell boundaries (lattice: coordinates at multiples of R)."""
    rng = np.random.default_rng(seed)
    p = rng.uniform(-side, side, size=(n, 2))
    if lattice:
        p = np.round(p / R) * R + rng.choice([0.0, 1e-12, -1e-12], size=(n, 2))
    radius = np.full(n, 0.25)
    out = []
    for grid in (False, True):
        m = max(1, n * (n - 1) // 2)
        bufs = (np.zeros(m, np.intp), np.zeros(m, np.intp), np.zeros((m, 2)), np.zeros(m))
        k, dmin, touch = _kernels._find_pairs(p, radius, R, *bufs, grid)
        out.append((k, dmin, touch) + tuple(b[:k] for b in bufs))
    assert out[0][:3] == out[1][:3]
    for a, b in zip(out[0][3:], out[1][3:], strict=True):
        np.testing.assert_array_equal(a, b)
    if n >= 2:                                   # and the double loop is the brute force
        I, J = np.triu_indices(n, k=1)
        dv = p[J] - p[I]
        close = dv[:, 0] * dv[:, 0] + dv[:, 1] * dv[:, 1] < R * R
        np.testing.assert_array_equal(out[0][3], I[close])
        np.testing.assert_array_equal(out[0][4], J[close])


# ---------------------------------------------------------------------------- goal deadlocks
# Two goals closer than two bodies can stand (0.74 m < r_i + r_j + margin = 1.1 m; tasks
# t475 / t482 of the default scenario): each robot stands on the other's goal, short of its
# own by more than reach_tol_m and less than subgoal_tol_m, and nothing moves either (the
# hang of a real-time fleet_sim run, 503/505 delivered). "report": started where the two
# robots of that run stood (0.13 m and 0.23 m short); "line" / "perp": driven there.
DEADLOCK_GOALS = np.array([[10.0, 10.0], [10.74, 10.0]])
DEADLOCK_STARTS = {
    "report": [[9.87, 10.0], [10.97, 10.0]],
    "line": [[0.0, 10.0], [20.74, 10.0]],
    "perp": [[10.0, 0.0], [10.74, 20.0]],
}


def deadlock_fleet(start, backend=None, **prm):
    f = FleetDynamics(np.array(DEADLOCK_STARTS[start]), params=DynamicsParams(**prm),
                      backend=backend)
    f.set_goals([0, 1], DEADLOCK_GOALS)
    return f


@pytest.mark.parametrize("start", sorted(DEADLOCK_STARTS))
def test_goal_deadlock_stays_en_route_without_the_breaker(start):
    f = deadlock_fleet(start, break_deadlocks=False)
    for _ in range(3000):                             # 150 s
        f.step()
    dist = np.linalg.norm(f.state[:, :2] - f.goals, axis=1)
    assert f.en_route.all() and not f.reached().any()
    assert np.all((dist > f.params.reach_tol_m) & (dist < f.params.subgoal_tol_m)), dist
    assert f.deadlocks_broken == 0 and f.stalls == 0 and f.collisions == 0


@pytest.mark.parametrize("start", sorted(DEADLOCK_STARTS))
def test_goal_deadlock_breaker_latches_the_nearer_robot(start):
    off = deadlock_fleet(start, break_deadlocks=False)
    f = deadlock_fleet(start)
    prm = f.params
    latched = None
    for k in range(2000):
        f.step()
        if k < 1000:
            off.step()
        if f.deadlocks_broken and latched is None:
            latched = int(np.flatnonzero(~f.en_route)[0])
            other = 1 - latched
            # the latch fires where the robot stands: nearer its goal, standing, within
            # subgoal_tol_m of the original goal; the other keeps its goal
            d0 = np.linalg.norm(f.state[:, :2] - DEADLOCK_GOALS, axis=1)
            assert d0[latched] <= d0[other] and prm.reach_tol_m < d0[latched] < prm.subgoal_tol_m
            np.testing.assert_array_equal(f.goals[latched], f.state[latched, :2])
            np.testing.assert_array_equal(f.goals[other], DEADLOCK_GOALS[other])
            assert f.reached()[latched] and f.en_route[other]
            # until then both runs were the same
            assert off.steps == f.steps and off.en_route.all()
            np.testing.assert_array_equal(off.state[other], f.state[other])
        if latched is not None and not f.en_route.any():
            break
    # the other then reaches its own goal (pushing the parked one aside, which is now
    # held off its spot by the other's body: both parked, nothing en route)
    assert latched is not None, "no deadlock broken"
    assert f.deadlocks_broken == 1 and not f.en_route.any() and f.reached()[1 - latched]
    np.testing.assert_array_equal(f.goals[1 - latched], DEADLOCK_GOALS[1 - latched])
    assert np.linalg.norm(f.goals[latched] - DEADLOCK_GOALS[latched]) < prm.subgoal_tol_m
    assert_safe(f)


@needs_numba
@pytest.mark.parametrize("start", sorted(DEADLOCK_STARTS))
def test_backends_agree_on_goal_deadlocks(start):
    fleets = deadlock_fleet(start, backend="numpy"), deadlock_fleet(start, backend="numba")
    run_twin(fleets, 700)
    assert fleets[0].deadlocks_broken == fleets[1].deadlocks_broken == 1
    assert not fleets[1].en_route.any()


@pytest.mark.parametrize("backend", ["numpy", pytest.param("numba", marks=needs_numba)])
def test_deadlock_breaker_leaves_completing_runs_bit_identical(backend):
    """The breaker acts only on a mutual block; runs that complete without one (here the
    crowded corner grid, with stalls, and a ring swap through the centre) are the same
    to the last bit with it on and off."""
    rng = np.random.default_rng(4)
    corner = spaced_points(rng, 8, 20.0, 2.5, lo_m=4.0)
    xs, ys = np.meshgrid(np.arange(4) * 1.5, np.arange(2) * 1.5)
    ang = np.arange(8) * (2 * np.pi / 8)
    ring = 10.0 * np.c_[np.cos(ang), np.sin(ang)]
    for p0, goals, steps in ((corner, np.c_[xs.ravel(), ys.ravel()], 1100), (ring, -ring, 450)):
        fleets = [FleetDynamics(p0, params=DynamicsParams(break_deadlocks=b), backend=backend)
                  for b in (True, False)]
        for f in fleets:
            f.set_goals(np.arange(8), goals)
            for _ in range(steps):
                f.step()
        a, b = fleets
        assert not a.en_route.any() and a.deadlocks_broken == 0
        for name in FIGURES:
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        assert (a.collisions, a.stalls, a.min_separation_m) == (b.collisions, b.stalls, b.min_separation_m)
