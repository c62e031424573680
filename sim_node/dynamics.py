"""LQR + APF fleet dynamics: the physics under the fleet simulator (SPEC "Motion: lqr_apf").

Every robot is a planar double integrator with state z = (p, v) in R^4,

    dz/dt = A z + B u,   A = [[0, I2], [0, 0]],   B = [[0], [I2]],

driven by

    u = -K (z - z_des) - grad_p U_rep + u_tan + u_yield        (nominal input)

with K the infinite-horizon LQR gain (continuous algebraic Riccati equation, solved once per
configuration with scipy), z_des = (target, 0), U_rep the artificial-potential-field
repulsion of SPEC, and u_tan / u_yield the local-minimum escape terms described below.
The nominal input is clipped to the robot's own a_max (norm clip) and then passed through a
braking-distance safety filter, after which it is norm-clipped to a_max again (so
|u| <= a_max holds exactly). Integration is semi-implicit (symplectic) Euler with the fixed
step dt:

    v' = clip_norm(v + u dt, v_max),    p' = p + v' dt.

Because the speed clip is the Euclidean projection onto the ball |v| <= v_max (which holds
v), |v' - v| <= |u| dt: the realised acceleration never exceeds a_max either.

Safety filter (why no collisions). For every pair (i, j) closer than the interaction radius,
with n the unit vector from i to j and gap g = |p_j - p_i| - r_i - r_j - margin, robot i
keeps its own approach speed s_i = v_i . n below

    s_i <= L_i(g) = sqrt(b_i g),     b_i = brake_frac * a_max_i,

i.e. each robot claims half the gap as its braking distance (s_i^2 / (2 b_i) <= g / 2). If
both robots respect their share, the closing speed s_i + s_j <= L_i + L_j and
dL_i/dt = -b_i (s_i + s_j) / (2 L_i) >= -b_i, so the constraint can always be kept by
braking with b_i < a_max: the gap never closes. Discretely the constraint is imposed one
step ahead, (v_i + u_i dt) . n <= L_i(g - (s_i + s_j) dt), a half-space in u, solved for all
pairs at once by a few rounds of alternating projections (half-spaces, then the a_max ball).
A frozen (failed) robot brakes at a_max and is a fixed obstacle; the others respect it.

Walls (optional, FleetDynamics(..., floor_m=(W, H)); the Nav2 stand-in's floor, off for the
direct interface). Every robot centre is kept inside [0, W] x [0, H] by the same filter:
each wall w (outward unit normal n_w, gap g_w = distance of the centre to it) is a fixed
obstacle whose whole gap the robot may use, so with s_w = v_i . n_w and the one-step
prediction g_w' = max(g_w - max(s_w, 0) dt, 0) robot i keeps

    s_w <= L_w = min(sqrt(2 b_i g_w'), g_w' / dt),

the first term the braking distance s_w^2 / (2 b_i) <= g_w', the second so that one step
of travel cannot cross the wall (it binds only in the last 2 b_i dt^2 = 2.5 mm). The wished
velocity is projected onto s_w <= L_w after the pairs' projection in each round (so a robot
slides along a wall), and the speed cap along the heading gets the wall terms
V_i <= min(sqrt(2 b_i g_w' / cos_w), g_w' / (dt cos_w)), cos_w = h_i . n_w > 0; last, the
normal component of u is clamped so that v' . n_w <= L_w holds exactly (_wall_clamp). A step
then moves no centre past a wall unless that would need more than a_max along the wall's
normal (test_dynamics.py, walls section); the largest excursion is measured
(max_off_floor_m). Walls off (floor_m None): no wall code runs. There is no wall repulsion:
goals lie on the walls (docks, wall points), and a repulsion would hold robots off them.

Local minima (why every goal is reached); details and tuning in docs/simulator.md:
* rotational field u_tan: a robot driving toward a neighbour that lies between it and its
  target gets a push to its right, perpendicular to the line between them, so a head-on pair
  both veer right and pass (the rule is antisymmetric, no tie to break);
* parked yielding u_yield: a robot that has reached its goal ("parked") and lies in the path
  of an approaching moving robot is pushed sideways out of that path (to the mover's left,
  opposite the side the mover veers to); its LQR brings it back afterwards. Repulsion is
  applied only to pairs with at least one moving robot, so parked neighbours never push
  each other off their goals;
* stall detector: a moving robot that has not come stall_progress_m closer to its target in
  stall_time_s gets a temporary perpendicular sub-goal (alternating right / left, growing
  with each stall), held until reached or for stall_time_s, then resumes its goal.
* deadlock breaker (FleetDynamics._break_deadlocks): two goals closer than two bodies can
  stand (|g_i - g_j| < r_i + r_j + margin) can leave both robots en route for ever, each
  standing on the other's goal, short of its own by more than reach_tol_m but within
  subgoal_tol_m (so the stall detector is silent and the field has faded). Checked with
  the stall detector: when two such robots, standing and without progress for their stall
  time, each lie within r_i + r_j + margin of the other's goal, the one nearer its goal
  (ties: lower index) counts as arrived where it stands (its goal becomes its position):
  arrival within subgoal_tol_m when the goal is physically occupied, like a real robot's
  goal tolerance. No other motion changes; deadlocks_broken counts the latches.

Safety figures (min separation, collisions per contact, peak speed and acceleration,
distance driven) are measured on the integrated positions after every step; the collision
count is the physics' own, nothing is suppressed.

Back ends: this module's vectorised numpy code is the reference; by default each step runs
instead as one compiled numba kernel (sim_node/_kernels.py) that evaluates the same
expressions in the same order (bit-identical in the tests). MRTA_NO_NUMBA=1, a missing
numba or FleetDynamics(..., backend="numpy") selects the reference.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from scipy.spatial import cKDTree

from . import _kernels

__all__ = [
    "lqr_gain",
    "DynamicsParams",
    "FleetDynamics",
    "repulsion_gradient",
    "repulsion_potential",
]


def lqr_gain(q_pos: float, q_vel: float, r: float) -> np.ndarray:
    """LQR state-feedback gain K (2, 4) for the planar double integrator.

    State z = [px, py, vx, vy], input u = [ax, ay]; minimises
    J = int (z^T Q z + u^T R u) dt with Q = diag(q_pos, q_pos, q_vel, q_vel), R = r I2, by
    solving the continuous algebraic Riccati equation A^T P + P A - P B R^-1 B^T P + Q = 0
    (scipy.linalg.solve_continuous_are) and K = R^-1 B^T P. Per axis the closed form is

        K_axis = [sqrt(q_pos / r), sqrt((q_vel + 2 sqrt(q_pos r)) / r)].

    Args:
        q_pos: position weight [1/m^2] (> 0).
        q_vel: velocity weight [s^2/m^2] (>= 0).
        r: input weight [s^4/m^2] (> 0).
    """
    if not (q_pos > 0.0):
        raise ValueError(f"lqr_gain: q_pos must be > 0, got {q_pos!r}")
    if not (q_vel >= 0.0):
        raise ValueError(f"lqr_gain: q_vel must be >= 0, got {q_vel!r}")
    if not (r > 0.0):
        raise ValueError(f"lqr_gain: r must be > 0, got {r!r}")
    Z2, I2 = np.zeros((2, 2)), np.eye(2)
    A = np.block([[Z2, I2], [Z2, Z2]])
    B = np.vstack([Z2, I2])
    Q = np.diag([q_pos, q_pos, q_vel, q_vel])
    R = r * I2
    P = scipy.linalg.solve_continuous_are(A, B, Q, R)
    return np.linalg.solve(R, B.T @ P)


@dataclass(frozen=True)
class DynamicsParams:
    """Parameters of the LQR + APF fleet dynamics (defaults are the tuned, documented ones).

    Control and integration:
        dt_s: fixed integration step [s].
        q_pos, q_vel, r: LQR weights (see lqr_gain). Defaults give K_axis = [2, sqrt(6)]
            [1/s^2, 1/s]: at 2 m/s, 1 m/s^2 braking starts k2/k1 v = 2.45 m before the goal
            (the bang-bang point is v^2/(2 a_max) = 2 m), no overshoot, and a lone 30 m trip
            takes ~1.02x the trapezoidal time (docs/simulator.md).
        gain_time_scale_s: the robot time scale v_max / a_max [s] that q_pos, q_vel, r are
            tuned for. A robot with time scale T_i gets the LQR gain of the weights
            (q_pos s^4, q_vel s^2, r), s = gain_time_scale_s / T_i, i.e. K_axis =
            [s^2 k1, s k2]: the same trajectory shape in its own time units, so slow or
            weak robots do not overshoot. 0 disables the scheduling (one K for all).
    Artificial potential field (SPEC):
        k_rep: repulsion gain in U_rep = 0.5 k_rep (1/d - 1/d_min)^2 [m^4/s^2].
        d_min_m: repulsion range (centre distance) [m].
    Waypoints:
        reach_tol_m: a goal is reached within this distance [m] ...
        reach_speed_mps: ... at a speed below this [m/s].
    Neighbour search:
        neighbour_search_above: above this many robots pairs come from a cKDTree
            (query_pairs), below from all pairs; same result.
    Safety filter:
        brake_frac: share of a_max a robot reserves for braking (b_i = brake_frac a_max_i);
            must be < 1 so that the constraint stays feasible next to the other terms.
        safety_margin_m: extra clearance kept between discs [m].
    Local-minimum escape:
        k_tan_mps2: strength of the rotational (veer-right) push [m/s^2].
        d_tan_m: centre distance below which it acts [m].
        k_yield_mps2: strength of the parked robot's sideways yield [m/s^2].
        d_yield_m: centre distance below which a parked robot yields [m].
        stall_time_s: no progress for this long counts as a stall [s].
        stall_progress_m: progress smaller than this is no progress [m].
        subgoal_offset_m: first perpendicular sub-goal offset; grows by this each stall [m].
        subgoal_tol_m: a sub-goal is done within this distance [m].
        break_deadlocks: resolve mutual blocks at the goals (module doc, "deadlock
            breaker"); False leaves such pairs en route for ever (for tests).
    """

    dt_s: float = 0.05
    q_pos: float = 4.0
    q_vel: float = 2.0
    r: float = 1.0
    gain_time_scale_s: float = 2.0
    k_rep: float = 2.0
    d_min_m: float = 3.0
    reach_tol_m: float = 0.1
    reach_speed_mps: float = 0.1
    neighbour_search_above: int = 64
    brake_frac: float = 0.5
    safety_margin_m: float = 0.1
    k_tan_mps2: float = 0.6
    d_tan_m: float = 6.0
    k_yield_mps2: float = 0.8
    d_yield_m: float = 3.5
    stall_time_s: float = 4.0
    stall_progress_m: float = 0.25
    subgoal_offset_m: float = 2.0
    subgoal_tol_m: float = 0.5
    break_deadlocks: bool = True

    def __post_init__(self) -> None:
        positive = ("dt_s", "q_pos", "r", "d_min_m", "reach_tol_m", "reach_speed_mps",
                    "d_tan_m", "d_yield_m", "stall_time_s", "stall_progress_m",
                    "subgoal_offset_m", "subgoal_tol_m")
        for name in positive:
            if not getattr(self, name) > 0.0:
                raise ValueError(f"DynamicsParams.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("q_vel", "gain_time_scale_s", "k_rep", "safety_margin_m", "k_tan_mps2", "k_yield_mps2"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"DynamicsParams.{name} must be >= 0, got {getattr(self, name)!r}")
        if not 0.0 < self.brake_frac < 1.0:
            raise ValueError(f"DynamicsParams.brake_frac must be in (0, 1), got {self.brake_frac!r}")
        if int(self.neighbour_search_above) < 1:
            raise ValueError("DynamicsParams.neighbour_search_above must be >= 1, "
                             f"got {self.neighbour_search_above!r}")


# ---------------------------------------------------------------------------- repulsion
def _pairs_all(p: np.ndarray, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """All index pairs i < j with |p_i - p_j| < radius_m (O(N^2), for small N)."""
    n = p.shape[0]
    I, J = np.triu_indices(n, k=1)
    d = p[J] - p[I]
    close = (d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) < radius_m * radius_m
    return I[close], J[close]


def _pairs_kdtree(p: np.ndarray, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs i < j with |p_i - p_j| < radius_m from cKDTree.query_pairs.

    query_pairs includes pairs at distance exactly radius_m (<=); they are dropped so the
    result matches _pairs_all (strict <).
    """
    if p.shape[0] < 2:
        e = np.zeros(0, dtype=np.intp)
        return e, e
    pr = cKDTree(p).query_pairs(radius_m, output_type="ndarray")
    if pr.shape[0] == 0:
        e = np.zeros(0, dtype=np.intp)
        return e, e
    I, J = pr[:, 0].astype(np.intp), pr[:, 1].astype(np.intp)
    d = p[J] - p[I]
    keep = (d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) < radius_m * radius_m
    return I[keep], J[keep]


def _find_pairs(p: np.ndarray, radius_m: float, method: str) -> tuple[np.ndarray, np.ndarray]:
    if method == "pairs":
        return _pairs_all(p, radius_m)
    if method == "kdtree":
        return _pairs_kdtree(p, radius_m)
    raise ValueError(f"repulsion method must be 'pairs' or 'kdtree', got {method!r}")


def _check_points(p) -> np.ndarray:
    p = np.asarray(p, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"positions must have shape (N, 2), got {p.shape}")
    return p


def repulsion_potential(p, *, k_rep: float, d_min_m: float) -> float:
    """Total APF energy U = sum_{i<j, d_ij < d_min} 0.5 k_rep (1/d_ij - 1/d_min)^2 [m^2/s^2].

    Reference for repulsion_gradient (finite differences in the tests); O(N^2).
    """
    p = _check_points(p)
    I, J = _pairs_all(p, d_min_m)
    d = np.linalg.norm(p[J] - p[I], axis=1)
    return float(np.sum(0.5 * k_rep * (1.0 / d - 1.0 / d_min_m) ** 2))


def repulsion_gradient(p, *, k_rep: float, d_min_m: float, method: str = "pairs") -> np.ndarray:
    """Gradient with respect to every position of U = sum_{i<j} U_rep(d_ij) (SPEC APF).

    U_rep(d) = 0.5 k_rep (1/d - 1/d_min)^2 for d < d_min, else 0, so

        dU/dp_i = sum_{j: d_ij < d_min} -k_rep (1/d_ij - 1/d_min) / d_ij^2 * (p_i - p_j) / d_ij,

    and the repulsive acceleration is its negative. method="pairs" examines all N(N-1)/2
    pairs, method="kdtree" only those from cKDTree.query_pairs(d_min); both give the same
    result. Coincident points (d = 0) are an error: the direction is undefined.

    Args:
        p: positions (N, 2) [m].
        k_rep: gain [m^4/s^2]; d_min_m: range [m].
        method: "pairs" | "kdtree".
    Returns:
        (N, 2) gradient [m/s^2].
    """
    p = _check_points(p)
    if not d_min_m > 0.0:
        raise ValueError(f"repulsion_gradient: d_min_m must be > 0, got {d_min_m!r}")
    I, J = _find_pairs(p, d_min_m, method)
    grad = np.zeros_like(p)
    if I.size == 0:
        return grad
    dv = p[I] - p[J]
    d = np.sqrt(dv[:, 0] ** 2 + dv[:, 1] ** 2)
    if np.any(d == 0.0):
        k = int(np.flatnonzero(d == 0.0)[0])
        raise ValueError(f"repulsion_gradient: robots {I[k]} and {J[k]} coincide")
    g = (-k_rep * (1.0 / d - 1.0 / d_min_m) / d**3)[:, None] * dv
    np.add.at(grad, I, g)
    np.add.at(grad, J, -g)
    return grad


# ---------------------------------------------------------------------------- fleet
_WALL_SIGN = np.array([-1.0, 1.0, -1.0, 1.0])   # outward normal sign of walls x=0, x=W, y=0, y=H
def _per_robot(value, n: int, name: str) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.shape != (n,):
        raise ValueError(f"{name} must be a float or shape ({n},), got shape {a.shape}")
    if not np.all(np.isfinite(a)) or np.any(a <= 0.0):
        raise ValueError(f"{name} must be finite and > 0, got {a}")
    return a.copy()


def _xy(xy, what: str) -> np.ndarray:
    a = np.asarray(xy, dtype=float).reshape(-1)
    if a.shape != (2,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{what} must be a finite (x, y) pair, got {xy!r}")
    return a


class FleetDynamics:
    """N robots (discs) under LQR tracking + APF repulsion + safety filter; see module doc.

    State:
        state: (N, 4) [px, py, vx, vy] [m, m/s]; goals: (N, 2) [m]. A robot without a goal
        holds where it is: its goal is its position at construction / when it last stopped.
    Action (per step, from the caller): set_goal / set_goals / set_frozen / add_robot.
    Figures (updated after every step, and once at construction):
        min_separation_m: smallest centre distance seen between any two robots [m]
            (inf while no two robots have come within the interaction radius);
        collisions: number of contacts (a pair's distance dropping below r_i + r_j after
            being above; an initial overlap counts as one);
        max_speed_mps, max_accel_mps2: fleet-wide peaks [m/s, m/s^2];
        peak_speed_mps, peak_accel_mps2: (N,) per-robot peaks;
        steps: steps taken; time_s = steps * dt_s;
        distance_m: (N,) path length driven per robot [m];
        max_off_floor_m: largest distance of a centre past a wall seen [m] (0.0 without
            walls).
        stalls: stall sub-goals issued; deadlocks_broken: goal deadlocks latched (module
            doc, deadlock breaker).
    Walls (``floor_m=(W, H)`` [m]): the safety filter keeps every centre inside
    [0, W] x [0, H] (module doc); goals and stall sub-goals are clipped onto that floor.
    None (default): no walls, the motion is the same as before walls existed.
    Back end (``backend=``): "numba" runs each step as one compiled kernel
    (sim_node/_kernels.py, same equations and evaluation order), "numpy" the vectorised
    reference below; None picks numba when it is importable and MRTA_NO_NUMBA is not set.
    Both give the same trajectories up to rounding (tested to 1e-9); ``backend`` holds the
    one in use.
    """

    def __init__(self, positions_m, *, params: DynamicsParams | None = None,
                 v_max_mps=2.0, a_max_mps2=1.0, radius_m=0.5, backend: str | None = None,
                 floor_m=None):
        self.params = params if params is not None else DynamicsParams()
        if floor_m is None:
            self.floor_m = None
        else:
            fl = np.asarray(floor_m, dtype=float).reshape(-1)
            if fl.shape != (2,) or not np.all(np.isfinite(fl)) or np.any(fl <= 0.0):
                raise ValueError(f"FleetDynamics: floor_m must be None or a finite (W, H) > 0 [m], "
                                 f"got {floor_m!r}")
            self.floor_m = fl
        self.max_off_floor_m = 0.0
        self._floor_vec = self.floor_m if self.floor_m is not None else np.zeros(2)   # kernel arg
        if backend is None:
            backend = "numba" if _kernels.NUMBA_OK else "numpy"
        if backend not in ("numpy", "numba"):
            raise ValueError(f"FleetDynamics: backend must be 'numpy', 'numba' or None, got {backend!r}")
        if backend == "numba" and not _kernels.NUMBA_OK:
            raise ValueError(f"FleetDynamics: backend 'numba' unavailable ({_kernels.NUMBA_ERROR})")
        self.backend = backend
        p0 = _check_points(positions_m)
        if not np.all(np.isfinite(p0)):
            raise ValueError("positions_m must be finite")
        n = p0.shape[0]
        prm = self.params
        self.K = lqr_gain(prm.q_pos, prm.q_vel, prm.r)   # reference gain (2, 4)
        self._gain_cache: dict[float, tuple[float, float]] = {}
        self.state = np.zeros((n, 4))
        self.state[:, :2] = p0
        self.goals = p0.copy()
        self.v_max_mps = _per_robot(v_max_mps, n, "v_max_mps")
        self.a_max_mps2 = _per_robot(a_max_mps2, n, "a_max_mps2")
        self.radius_m = _per_robot(radius_m, n, "radius_m")
        self.frozen = np.zeros(n, dtype=bool)
        self.en_route = np.zeros(n, dtype=bool)    # has a goal it has not yet reached
        self.distance_m = np.zeros(n)
        self.peak_speed_mps = np.zeros(n)
        self.peak_accel_mps2 = np.zeros(n)
        # stall detector / sub-goals
        self._sub_active = np.zeros(n, dtype=bool)
        self._sub_xy = np.zeros((n, 2))
        self._sub_deadline_s = np.zeros(n)
        self._best_dist_m = np.full(n, np.inf)
        self._best_time_s = np.zeros(n)
        self._stall_count = np.zeros(n, dtype=np.int64)
        self.stalls = 0                               # sub-goals issued (diagnostic)
        self.deadlocks_broken = 0                     # goal deadlocks latched (diagnostic)
        # figures
        self.min_separation_m = np.inf
        self.collisions = 0
        self.steps = 0
        self._contacts = np.zeros(0, dtype=np.int64)  # pair keys i*2^32+j in contact
        self._configure()
        self._pairs = self._neighbour_pairs()
        self._record_pairs(self._pairs)
        self._load_pair_buffers()
        self._record_off_floor()

    # ------------------------------------------------------------------ configuration
    def _configure(self) -> None:
        """Derived constants that change only when the fleet does (add_robot)."""
        prm = self.params
        n = self.n
        self._brake_mps2 = prm.brake_frac * self.a_max_mps2
        v = float(self.v_max_mps.max()) if n else 0.0
        b = float(self._brake_mps2.min()) if n else 1.0
        r2 = 2.0 * float(self.radius_m.max()) if n else 0.0
        # a pair matters to the safety filter while L_i(g) < v_max (+ one step of travel)
        safe_m = r2 + prm.safety_margin_m + v * v / b + 2.0 * v * prm.dt_s
        self.interaction_radius_m = max(safe_m, prm.d_min_m, prm.d_tan_m, prm.d_yield_m)
        kp, kv = np.empty(n), np.empty(n)
        scale = (prm.gain_time_scale_s * self.a_max_mps2 / self.v_max_mps
                 if prm.gain_time_scale_s > 0.0 else np.ones(n))
        for s in np.unique(scale):
            s = float(s)
            if s not in self._gain_cache:
                K = lqr_gain(prm.q_pos * s**4, prm.q_vel * s**2, prm.r)
                self._gain_cache[s] = (float(K[0, 0]), float(K[0, 2]))
            kp[scale == s], kv[scale == s] = self._gain_cache[s]
        # a robot slower (in time scale) than the reference gets proportionally longer to
        # show progress before it counts as stalled
        self._stall_time_s = prm.stall_time_s * np.maximum(1.0, 1.0 / scale)
        self._kp = kp[:, None]            # (N, 1) position gain [1/s^2]
        self._kv = kv[:, None]            # (N, 1) velocity gain [1/s]
        self._force_radius_m = max(prm.d_min_m, prm.d_tan_m, prm.d_yield_m)
        self._a2 = self.a_max_mps2 ** 2
        self._v2 = self.v_max_mps ** 2
        self._stall_check_steps = max(1, int(round(0.25 / prm.dt_s)))   # every 0.25 s
        self._use_kdtree = n > int(prm.neighbour_search_above)
        if not self._use_kdtree and n >= 2:
            self._triu = np.triu_indices(n, k=1)
        else:
            self._triu = None
        if self.backend == "numba":
            # per-robot constants for the kernel: v_max, a_max, radius, b_i, kp, kv,
            # stall time, a_max^2, v_max^2
            self._rob = np.ascontiguousarray(np.stack(
                [self.v_max_mps, self.a_max_mps2, self.radius_m, self._brake_mps2, kp, kv,
                 self._stall_time_s, self._a2, self._v2], axis=1).reshape(n, 9))
            self._prm_vec = _kernels.pack_params(prm, self.interaction_radius_m)
            self._reach2 = (prm.reach_tol_m ** 2, prm.reach_speed_mps ** 2)
            # the kernel's own neighbour search: all pairs up to neighbour_search_above
            # robots, a cell list above (same pairs, same order); buffers grow on demand
            self._grid = self._use_kdtree
            self._grow_pair_buffers(n * (n - 1) // 2 if not self._grid else 16 * n)
            self._npairs = 0

    @property
    def n(self) -> int:
        """Number of robots."""
        return self.state.shape[0]

    @property
    def time_s(self) -> float:
        """Simulated time [s]."""
        return self.steps * self.params.dt_s

    # ------------------------------------------------------------------ commands
    def set_goal(self, i: int, xy) -> None:
        """Send robot i to xy [m]. A frozen robot keeps the goal but does not move."""
        self._check_index(i)
        self.set_goals(np.array([i]), _xy(xy, f"goal of robot {i}")[None, :])

    def set_goals(self, idx, xy) -> None:
        """Send robots idx (M,) to xy (M, 2) [m]."""
        idx = np.asarray(idx, dtype=np.intp).reshape(-1)
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        if xy.shape[0] != idx.shape[0]:
            raise ValueError(f"set_goals: {idx.shape[0]} indices but {xy.shape[0]} goals")
        if idx.size and (idx.min() < 0 or idx.max() >= self.n):
            raise IndexError(f"set_goals: robot index out of range 0..{self.n - 1}: {idx}")
        if not np.all(np.isfinite(xy)):
            raise ValueError("set_goals: goals must be finite")
        if self.floor_m is not None:
            xy = np.clip(xy, 0.0, self.floor_m)
        self.goals[idx] = xy
        self.en_route[idx] = True
        self._sub_active[idx] = False
        self._best_dist_m[idx] = np.inf
        self._best_time_s[idx] = self.time_s
        self._stall_count[idx] = 0

    def set_frozen(self, i: int, frozen: bool) -> None:
        """Fail (frozen=True) or recover robot i.

        A frozen robot brakes at its a_max until it stands, then stays put; it remains an
        obstacle that the others respect. On recovery its goal is where it stands.
        """
        self._check_index(i)
        self.frozen[i] = bool(frozen)
        self._sub_active[i] = False
        if not frozen:
            self.goals[i] = self.state[i, :2]
            self.en_route[i] = False

    def add_robot(self, xy, *, v_max_mps: float = 2.0, a_max_mps2: float = 1.0,
                  radius_m: float = 0.5) -> int:
        """Add a robot at rest at xy [m] (goal = xy); returns its index."""
        p = _xy(xy, "add_robot position")
        for name, val in (("v_max_mps", v_max_mps), ("a_max_mps2", a_max_mps2),
                          ("radius_m", radius_m)):
            if not (np.isfinite(val) and val > 0.0):
                raise ValueError(f"add_robot: {name} must be finite and > 0, got {val!r}")
        self.state = np.vstack([self.state, np.r_[p, 0.0, 0.0][None, :]])
        self.goals = np.vstack([self.goals, p[None, :]])
        self.v_max_mps = np.r_[self.v_max_mps, float(v_max_mps)]
        self.a_max_mps2 = np.r_[self.a_max_mps2, float(a_max_mps2)]
        self.radius_m = np.r_[self.radius_m, float(radius_m)]
        self.frozen = np.r_[self.frozen, False]
        self.en_route = np.r_[self.en_route, False]
        self.distance_m = np.r_[self.distance_m, 0.0]
        self.peak_speed_mps = np.r_[self.peak_speed_mps, 0.0]
        self.peak_accel_mps2 = np.r_[self.peak_accel_mps2, 0.0]
        self._sub_active = np.r_[self._sub_active, False]
        self._sub_xy = np.vstack([self._sub_xy, p[None, :]])
        self._sub_deadline_s = np.r_[self._sub_deadline_s, 0.0]
        self._best_dist_m = np.r_[self._best_dist_m, np.inf]
        self._best_time_s = np.r_[self._best_time_s, self.time_s]
        self._stall_count = np.r_[self._stall_count, 0]
        self._configure()
        self._pairs = self._neighbour_pairs()
        self._record_pairs(self._pairs)
        self._load_pair_buffers()
        self._record_off_floor()
        return self.n - 1

    def _check_index(self, i) -> None:
        if not (0 <= int(i) < self.n):
            raise IndexError(f"robot index {i} out of range 0..{self.n - 1}")

    # ------------------------------------------------------------------ queries
    def reached(self) -> np.ndarray:
        """(N,) bool: |p - goal| <= reach_tol_m and |v| < reach_speed_mps."""
        if self.backend == "numba":
            return _kernels.reached_kernel(self.state, self.goals, *self._reach2)
        prm = self.params
        e = self.state[:, :2] - self.goals
        v = self.state[:, 2:]
        return ((e[:, 0] ** 2 + e[:, 1] ** 2 <= prm.reach_tol_m ** 2)
                & (v[:, 0] ** 2 + v[:, 1] ** 2 < prm.reach_speed_mps ** 2))

    # ------------------------------------------------------------------ internals
    def _neighbour_pairs(self):
        """Pairs (I, J, n_hat (from I to J), d) within the interaction radius, I < J."""
        p = self.state[:, :2]
        R = self.interaction_radius_m
        if self._triu is not None:
            I, J = self._triu
            dv = p[J] - p[I]
            d2 = dv[:, 0] * dv[:, 0] + dv[:, 1] * dv[:, 1]
            close = d2 < R * R
            if not close.any():
                return None
            I, J, dv, d2 = I[close], J[close], dv[close], d2[close]
        elif self._use_kdtree:
            I, J = _pairs_kdtree(p, R)
            if I.size == 0:
                return None
            dv = p[J] - p[I]
            d2 = dv[:, 0] * dv[:, 0] + dv[:, 1] * dv[:, 1]
        else:
            return None
        d = np.sqrt(d2)
        nh = dv / np.maximum(d, 1e-12)[:, None]
        return I, J, nh, d

    def _record_pairs(self, pairs) -> None:
        """Update min separation and contact-based collision count from current pairs."""
        if pairs is None:
            if self._contacts.size:
                self._contacts = self._contacts[:0]
            return
        I, J, _, d = pairs
        self.min_separation_m = min(self.min_separation_m, float(d.min()))
        touching = d < self.radius_m[I] + self.radius_m[J]
        if touching.any():
            keys = (I[touching].astype(np.int64) << 32) | J[touching].astype(np.int64)
            new = ~np.isin(keys, self._contacts, assume_unique=True)
            self.collisions += int(new.sum())
            self._contacts = keys
        elif self._contacts.size:
            self._contacts = self._contacts[:0]

    # ------------------------------------------------------------------ step
    def _grow_pair_buffers(self, m: int) -> None:
        """(Re)allocate the kernel's pair buffers for at least m pairs."""
        m = max(1, int(m))
        self._pI = np.zeros(m, dtype=np.intp)
        self._pJ = np.zeros(m, dtype=np.intp)
        self._pnh = np.zeros((m, 2))
        self._pd = np.zeros(m)

    def _load_pair_buffers(self) -> None:
        """Copy the current pairs (self._pairs, from the numpy search) into the kernel's
        buffers, in the kernel's (row-major i < j) order."""
        if self.backend != "numba":
            return
        self._contacts = np.sort(self._contacts)
        pr = self._pairs
        m = 0 if pr is None else pr[0].size
        if m:
            I, J, nh, d = pr
            o = np.lexsort((J, I))
            if m > self._pI.size:
                self._grow_pair_buffers(2 * m)
            self._pI[:m], self._pJ[:m], self._pnh[:m], self._pd[:m] = I[o], J[o], nh[o], d[o]
        self._npairs = m

    def step(self) -> None:
        """Advance every robot by dt_s (see the module docstring)."""
        if self.backend == "numba":
            self._step_numba()
        else:
            self._step_numpy()
        if self.floor_m is not None:
            self._record_off_floor()

    def _record_off_floor(self) -> None:
        """max_off_floor_m <- max(itself, max_i max(-x_i, -y_i, x_i - W, y_i - H)) [m]."""
        if self.floor_m is None or self.n == 0:
            return
        p = self.state[:, :2]
        ex = max(float(np.max(-p)), float(np.max(p - self.floor_m)))
        if ex > self.max_off_floor_m:
            self.max_off_floor_m = ex

    def _step_numba(self) -> None:
        """One step as one compiled kernel call (sim_node/_kernels.py)."""
        m, dmin, new, keys, issued, broken = _kernels.step_kernel(
            self.state, self.goals, self._rob, self.frozen, self.en_route, self._sub_active,
            self._sub_xy, self._sub_deadline_s, self._best_dist_m, self._best_time_s,
            self._stall_count, self.peak_speed_mps, self.peak_accel_mps2, self.distance_m,
            self._pI, self._pJ, self._pnh, self._pd, self._npairs, self._contacts,
            self._prm_vec, self.steps, self._stall_check_steps, self._grid, self._floor_vec,
            self.floor_m is not None)
        self.steps += 1
        self.stalls += issued
        self.deadlocks_broken += broken
        while m > self._pI.size:        # more pairs than buffer: grow, search again
            self._grow_pair_buffers(2 * m)
            m, dmin, new, keys = _kernels.find_pairs_kernel(
                self.state[:, :2], self._rob[:, 2], self._prm_vec[_kernels.P["radius"]],
                self._pI, self._pJ, self._pnh, self._pd, self._contacts, self._grid)
        self._npairs = m
        if m:
            self.min_separation_m = min(self.min_separation_m, dmin)
        self.collisions += new
        self._contacts = keys

    def _step_numpy(self) -> None:
        """Advance every robot by dt_s (vectorised numpy reference)."""
        prm = self.params
        dt = prm.dt_s
        p = self.state[:, :2]
        v = self.state[:, 2:]
        a_max = self.a_max_mps2
        moving = self.en_route & ~self.frozen
        any_sub = self._sub_active.any()

        # targets: the sub-goal while one is active, else the goal
        target = np.where(self._sub_active[:, None], self._sub_xy, self.goals) if any_sub \
            else self.goals
        e = target - p                                   # [m]

        # LQR: u = -K (z - z_des), z_des = (target, 0); K = [[kp I, kv I]]
        u = self._kp * e - self._kv * v                 # [m/s^2]

        # norm clip to a_max: first the LQR term alone (far from the goal kp |e| is many
        # times a_max and would drown the field terms), then the sum with the field terms
        pairs = self._pairs
        for stage in range(2):
            un2 = np.einsum("ij,ij->i", u, u)
            over = un2 > self._a2
            if over.any():
                u[over] *= (a_max[over] / np.sqrt(un2[over]))[:, None]
            if stage == 1 or pairs is None:
                break
            I, J, nh, d = pairs
            near = d < self._force_radius_m
            if not near.any():
                break
            u += self._pair_forces(I[near], J[near], nh[near], d[near], e, moving)

        if pairs is not None:
            u = self._safety_filter(u, I, J, nh, d)
        elif self.floor_m is not None:
            e0 = np.zeros(0, dtype=np.intp)
            u = self._safety_filter(u, e0, e0, np.zeros((0, 2)), np.zeros(0))
        if self.floor_m is not None:
            self._wall_clamp(u)

        # frozen robots: brake at a_max until standing
        if self.frozen.any():
            fz = self.frozen
            sp = np.sqrt(np.einsum("ij,ij->i", v[fz], v[fz]))
            brake = np.minimum(a_max[fz], sp / dt)
            u[fz] = -(brake / np.maximum(sp, 1e-12))[:, None] * v[fz]

        # semi-implicit Euler: v' = clip(v + u dt, v_max), p' = p + v' dt
        v_new = v + u * dt
        sp2 = np.einsum("ij,ij->i", v_new, v_new)
        fast = sp2 > self._v2
        if fast.any():
            v_new[fast] *= (self.v_max_mps[fast] / np.sqrt(sp2[fast]))[:, None]
            sp2[fast] = self._v2[fast]
        dv = v_new - v
        acc = np.sqrt(np.einsum("ij,ij->i", dv, dv)) * (1.0 / dt)
        speed = np.sqrt(sp2)
        v[...] = v_new
        p += v_new * dt
        self.steps += 1

        # figures
        np.maximum(self.peak_speed_mps, speed, out=self.peak_speed_mps)
        np.maximum(self.peak_accel_mps2, acc, out=self.peak_accel_mps2)
        self.distance_m += speed * dt
        self._pairs = self._neighbour_pairs()
        self._record_pairs(self._pairs)

        # reached latch (every step) and stall detector (every stall_check_steps)
        if moving.any():
            eg = self.goals - p
            done = (moving & ~self._sub_active
                    & (np.einsum("ij,ij->i", eg, eg) <= prm.reach_tol_m ** 2)
                    & (sp2 < prm.reach_speed_mps ** 2))
            if done.any():
                self.en_route[done] = False
                moving &= ~done
            if self.steps % self._stall_check_steps == 0 and moving.any():
                self._update_progress(moving, self.time_s)

    @property
    def max_speed_mps(self) -> float:
        """Fleet-wide peak speed so far [m/s]."""
        return float(self.peak_speed_mps.max()) if self.n else 0.0

    @property
    def max_accel_mps2(self) -> float:
        """Fleet-wide peak realised acceleration |dv|/dt so far [m/s^2]."""
        return float(self.peak_accel_mps2.max()) if self.n else 0.0

    def _pair_forces(self, I, J, nh, d, e, moving) -> np.ndarray:
        """Repulsion (pairs with a moving robot), rotational push and parked yielding.

        Pairs here are the ones closer than max(d_min, d_tan, d_yield); e = target - p.
        """
        prm = self.params
        mI, mJ = moving[I], moving[J]
        rsum = self.radius_m[I] + self.radius_m[J]
        fI = np.zeros((I.size, 2))      # acceleration on I from the pair [m/s^2]
        fJ = np.zeros((I.size, 2))      # acceleration on J

        # APF repulsion (SPEC), only if at least one of the two is moving:
        # -dU/dd = k_rep (1/d - 1/d_min) / d^2, pushing I along -n and J along +n
        mag = np.where((d < prm.d_min_m) & (mI | mJ),
                       prm.k_rep * (1.0 / d - 1.0 / prm.d_min_m) / (d * d), 0.0)
        f = mag[:, None] * nh
        fI -= f
        fJ += f

        # rotational field: a moving robot heading at a neighbour that lies before its
        # target is pushed to its right; right of I is n rotated by -90 deg, right of J -that
        if (mI | mJ).any():
            dist_t = np.sqrt(np.einsum("ij,ij->i", e, e))
            h = np.clip((prm.d_tan_m - d) / np.maximum(prm.d_tan_m - rsum, 1e-9), 0.0, 1.0)
            cw = np.stack([nh[:, 1], -nh[:, 0]], axis=1)
            eI, eJ = e[I], e[J]
            gI = np.einsum("ij,ij->i", eI, nh) / np.maximum(dist_t[I], 1e-9)
            gJ = -np.einsum("ij,ij->i", eJ, nh) / np.maximum(dist_t[J], 1e-9)
            wI = np.where(mI & (dist_t[I] > d - rsum), np.maximum(gI, 0.0), 0.0) * h
            wJ = np.where(mJ & (dist_t[J] > d - rsum), np.maximum(gJ, 0.0), 0.0) * h
            fI += (prm.k_tan_mps2 * wI)[:, None] * cw
            fJ -= (prm.k_tan_mps2 * wJ)[:, None] * cw

        # a moving robot near its own target stops listening to the field (factor
        # dist_to_target / d_min), else neighbours parked within d_min of that target would
        # hold it outside reach_tol_m for ever; the safety filter still keeps them apart
        dist_t = np.sqrt(np.einsum("ij,ij->i", e, e))
        fade = np.where(moving, np.minimum(1.0, dist_t / prm.d_min_m), 1.0)
        fI *= fade[I][:, None]
        fJ *= fade[J][:, None]

        # parked robot yields sideways out of an approaching mover's path
        parked = ~self.en_route & ~self.frozen
        yI = (d < prm.d_yield_m) & parked[I] & mJ
        yJ = (d < prm.d_yield_m) & parked[J] & mI
        if yI.any() or yJ.any():
            v = self.state[:, 2:]
            h = np.clip((prm.d_yield_m - d) / np.maximum(prm.d_yield_m - rsum, 1e-9), 0.0, 1.0)
            for ysel, mover, rel_sign, out in ((yI, J, -1.0, fI), (yJ, I, 1.0, fJ)):
                if not ysel.any():
                    continue
                k = np.flatnonzero(ysel)
                mv = v[mover[k]]
                sp = np.sqrt(np.einsum("ij,ij->i", mv, mv))
                vh = mv / np.maximum(sp, 1e-9)[:, None]
                rel = rel_sign * nh[k] * d[k][:, None]          # parked minus mover [m]
                along = np.einsum("ij,ij->i", rel, vh)
                perp = rel - along[:, None] * vh
                pn = np.sqrt(np.einsum("ij,ij->i", perp, perp))
                left = np.stack([-vh[:, 1], vh[:, 0]], axis=1)  # the mover's left
                side = np.where((pn > 0.05)[:, None], perp / np.maximum(pn, 1e-9)[:, None], left)
                inway = (sp > 0.05) & (along > 0.0) & (pn < rsum[k] + prm.safety_margin_m + 0.5)
                out[k] += (prm.k_yield_mps2 * h[k] * inway)[:, None] * side

        acc = np.zeros((self.n, 2))
        np.add.at(acc, I, fI)
        np.add.at(acc, J, fJ)
        return acc

    def _safety_filter(self, u, I, J, nh, d) -> np.ndarray:
        """Limit each robot's speed so it can stop within its half of every gap ahead.

        With heading h_i = unit(v_i + u_i dt) (the velocity the nominal input asks for) and,
        per neighbour j, cos_ij = h_i . n_ij and predicted gap g' = g - (s_i + s_j) dt, the
        stopping distance along the heading, |v|^2 / (2 b_i), may close at most half the gap:

            |v_i'| <= V_i = min_j sqrt(b_i g' / cos_ij)      over j with cos_ij > 0.

        The new speed is capped at V_i by changing u along h_i only; if that leaves |u| above
        a_max, the component along h_i (the braking) is kept, clamped to [-a_max, a_max], and
        the perpendicular (steering) part is shortened. Braking along one's own heading
        shrinks every approach at once, so crowded (squeezed) robots are never asked for
        conflicting manoeuvres.

        Walls (floor_m set): each wall w with outward normal n_w = sigma e_axis and
        g_w' = max(g_w - max(v . n_w, 0) dt, 0) adds the half-space v_des . n_w <= L_w =
        min(sqrt(2 b_i g_w'), g_w' / dt) (projected onto after the pairs in each round, so
        the wish slides along the wall) and the cap V_i <= min(sqrt(2 b_i g_w' / cos_w),
        g_w' / (dt cos_w)) for cos_w = h_i . n_w > 0 (module doc). Walls are rows (robot,
        wall) in robot-major order, walls x = 0, x = W, y = 0, y = H.
        """
        prm = self.params
        dt = prm.dt_s
        v = self.state[:, 2:]
        a_max = self.a_max_mps2
        g = d - self.radius_m[I] - self.radius_m[J] - prm.safety_margin_m
        sI = v[I, 0] * nh[:, 0] + v[I, 1] * nh[:, 1]         # I's speed toward J
        sJ = -(v[J, 0] * nh[:, 0] + v[J, 1] * nh[:, 1])      # J's speed toward I
        g1 = np.maximum(g - (np.maximum(sI, 0.0) + np.maximum(sJ, 0.0)) * dt, 0.0)
        v_des = v + u * dt
        # gate: V_i >= sqrt(b_i g') and the slide bound is sqrt(b_i g'), so a pair can only
        # bind if one of its robots wishes a speed above sqrt(b g')
        sp2 = np.einsum("ij,ij->i", v_des, v_des)
        bg = self._brake_mps2[I] * g1, self._brake_mps2[J] * g1
        bind = (bg[0] < sp2[I]) | (bg[1] < sp2[J])
        walls = self._wall_rows(sp2) if self.floor_m is not None else None
        if not bind.any() and walls is None:
            return u
        I, J, nh, g1 = I[bind], J[bind], nh[bind], g1[bind]
        # shape the wish: slide along close neighbours (and walls) instead of pushing into them
        Lc = np.sqrt(self._brake_mps2[I] * g1), np.sqrt(self._brake_mps2[J] * g1)
        touched = np.zeros(self.n, dtype=bool)
        for _ in range(2):
            xI = v_des[I, 0] * nh[:, 0] + v_des[I, 1] * nh[:, 1] - Lc[0]
            xJ = -(v_des[J, 0] * nh[:, 0] + v_des[J, 1] * nh[:, 1]) - Lc[1]
            xI = np.maximum(xI, 0.0)
            xJ = np.maximum(xJ, 0.0)
            slid = bool(xI.any() or xJ.any())
            if slid:
                touched[I[xI > 0.0]] = True
                touched[J[xJ > 0.0]] = True
                np.add.at(v_des, I, -xI[:, None] * nh)
                np.add.at(v_des, J, xJ[:, None] * nh)
            if walls is not None:
                rw, aw, sw, _, Lw = walls
                xw = np.maximum(sw * v_des[rw, aw] - Lw, 0.0)
                if xw.any():
                    slid = True
                    touched[rw[xw > 0.0]] = True
                    np.add.at(v_des, (rw, aw), -sw * xw)
            if not slid:
                break
        sp = np.sqrt(v_des[:, 0] ** 2 + v_des[:, 1] ** 2)
        h = v_des / np.maximum(sp, 1e-12)[:, None]
        cosI = h[I, 0] * nh[:, 0] + h[I, 1] * nh[:, 1]
        cosJ = -(h[J, 0] * nh[:, 0] + h[J, 1] * nh[:, 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            VI = np.where(cosI > 0.0, np.sqrt(self._brake_mps2[I] * g1 / cosI), np.inf)
            VJ = np.where(cosJ > 0.0, np.sqrt(self._brake_mps2[J] * g1 / cosJ), np.inf)
        V = np.full(self.n, np.inf)
        np.minimum.at(V, I, VI)
        np.minimum.at(V, J, VJ)
        if walls is not None:
            rw, aw, sw, g1w, _ = walls
            cw = sw * h[rw, aw]
            with np.errstate(divide="ignore", invalid="ignore"):
                VW = np.where(cw > 0.0, np.minimum(np.sqrt(2.0 * self._brake_mps2[rw] * g1w / cw),
                                                   g1w / (dt * cw)), np.inf)
            np.minimum.at(V, rw, VW)
        lim = (touched | (sp > V)) & ~self.frozen
        if not lim.any():
            return u
        k = np.flatnonzero(lim)
        hk = h[k]
        uk = (v_des[k] * np.minimum(1.0, V[k] / np.maximum(sp[k], 1e-12))[:, None] - v[k]) / dt
        along = uk[:, 0] * hk[:, 0] + uk[:, 1] * hk[:, 1]
        perp = uk - along[:, None] * hk
        ak = a_max[k]
        along = np.clip(along, -ak, ak)
        pn = np.sqrt(perp[:, 0] ** 2 + perp[:, 1] ** 2)
        room = np.sqrt(np.maximum(ak * ak - along * along, 0.0))
        perp *= np.minimum(1.0, room / np.maximum(pn, 1e-12))[:, None]
        u[k] = along[:, None] * hk + perp
        return u

    def _wall_rows(self, sp2):
        """The binding wall constraints, or None if none binds.

        For every robot i and wall w in (x = 0, x = W, y = 0, y = H): outward normal
        sigma e_a (a = 0, 0, 1, 1; sigma = -1, +1, -1, +1), gap g_w = (x, W - x, y, H - y),
        g_w' = max(g_w - max(sigma v_a, 0) dt, 0) and L_w = min(sqrt(2 b_i g_w'), g_w' / dt).
        A row binds when L_w^2 < |v_des|^2 = sp2[i] (else neither the slide nor the cap can
        act on it). Returns (robot (R,), axis (R,), sigma (R,), g_w' (R,), L_w (R,)).
        """
        g1w, Lw = self._wall_limits()
        bind = Lw * Lw < sp2[:, None]
        if not bind.any():
            return None
        rw, kw = np.nonzero(bind)
        return rw, kw // 2, _WALL_SIGN[kw], g1w[rw, kw], Lw[rw, kw]

    def _wall_limits(self):
        """(g_w', L_w), both (N, 4), walls x = 0, x = W, y = 0, y = H (see _wall_rows)."""
        dt = self.params.dt_s
        p = self.state[:, :2]
        v = self.state[:, 2:]
        W, H = self.floor_m
        gw = np.stack([p[:, 0], W - p[:, 0], p[:, 1], H - p[:, 1]], axis=1)         # [m]
        sw = np.stack([-v[:, 0], v[:, 0], -v[:, 1], v[:, 1]], axis=1)              # [m/s]
        g1w = np.maximum(gw - np.maximum(sw, 0.0) * dt, 0.0)
        Lw = np.minimum(np.sqrt(2.0 * self._brake_mps2[:, None] * g1w), g1w / dt)
        return g1w, Lw

    def _wall_clamp(self, u) -> None:
        """The walls' last word on the input (in place): for every robot not frozen and
        wall w (in the order x = 0, x = W, y = 0, y = H), if v' = v + u dt leaves
        sigma v'_a > L_w, the normal component becomes

            u_a = clip((sigma L_w - v_a) / dt, -a_max, a_max)      (so sigma v'_a = L_w)

        and the tangential one is clipped to +-sqrt(a_max^2 - u_a^2), keeping |u| <= a_max.
        The speed cap of the filter shortens the steering part when |u| is at a_max, which
        could leave a tiny outward speed on a robot sliding along a wall (1e-7 m past it,
        measured before this clamp); after it, s'_w <= L_w <= g_w' / dt, so no step crosses
        a wall unless that needs more than a_max along its normal."""
        _, Lw = self._wall_limits()
        dt = self.params.dt_s
        v = self.state[:, 2:]
        live = ~self.frozen
        for kw in range(4):
            ax, sg = kw // 2, _WALL_SIGN[kw]
            bad = live & (sg * (v[:, ax] + u[:, ax] * dt) > Lw[:, kw])
            if not bad.any():
                continue
            a = self.a_max_mps2[bad]
            ua = np.clip((sg * Lw[bad, kw] - v[bad, ax]) / dt, -a, a)
            u[bad, ax] = ua
            room = np.sqrt(np.maximum(self._a2[bad] - ua * ua, 0.0))
            u[bad, 1 - ax] = np.clip(u[bad, 1 - ax], -room, room)

    def _update_progress(self, moving, t_s: float) -> None:
        """Stall detector: retire finished sub-goals, issue perpendicular ones on a stall."""
        prm = self.params
        p = self.state[:, :2]
        # sub-goal finished (reached or timed out): back to the goal
        sa = self._sub_active & moving
        if sa.any():
            es = p - self._sub_xy
            fin = sa & ((np.einsum("ij,ij->i", es, es) < prm.subgoal_tol_m ** 2)
                        | (t_s >= self._sub_deadline_s))
            if fin.any():
                self._sub_active[fin] = False
                self._best_dist_m[fin] = np.inf
                self._best_time_s[fin] = t_s
        target = np.where(self._sub_active[:, None], self._sub_xy, self.goals)
        et = target - p
        dist = np.sqrt(np.einsum("ij,ij->i", et, et))
        better = moving & (dist < self._best_dist_m - prm.stall_progress_m)
        self._best_dist_m[better] = dist[better]
        self._best_time_s[better] = t_s
        stalled = (moving & ~self._sub_active & (dist > prm.subgoal_tol_m)
                   & (t_s - self._best_time_s > self._stall_time_s))
        if stalled.any():
            k = np.flatnonzero(stalled)
            gvec = self.goals[k] - p[k]
            gn = np.linalg.norm(gvec, axis=1)
            gh = gvec / np.maximum(gn, 1e-9)[:, None]
            right = np.stack([gh[:, 1], -gh[:, 0]], axis=1)
            cnt = self._stall_count[k]
            side = np.where(cnt % 2 == 0, 1.0, -1.0)                # right first, then left
            off = prm.subgoal_offset_m * (1.0 + cnt // 2)
            self._sub_xy[k] = p[k] + (side * off)[:, None] * right
            if self.floor_m is not None:
                self._sub_xy[k] = np.clip(self._sub_xy[k], 0.0, self.floor_m)
            self._sub_active[k] = True
            self._sub_deadline_s[k] = t_s + self._stall_time_s[k]
            self._stall_count[k] += 1
            self._best_dist_m[k] = np.inf
            self._best_time_s[k] = t_s
            self.stalls += int(k.size)
        if prm.break_deadlocks:
            v = self.state[:, 2:]
            near = (moving & ~self._sub_active & (dist <= prm.subgoal_tol_m)
                    & (t_s - self._best_time_s > self._stall_time_s)
                    & (v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] < prm.reach_speed_mps ** 2))
            if np.count_nonzero(near) >= 2:
                self._break_deadlocks(np.flatnonzero(near), dist)

    def _break_deadlocks(self, k, dist) -> None:
        """Deadlock breaker: latch the nearer robot of every mutual block at its position.

        Candidates k (ascending) are en route with no sub-goal, within subgoal_tol_m of their
        goal, standing (|v| < reach_speed_mps) and without stall_progress_m of progress for
        their stall time. Robots i < j of k block each other when each stands on the other's
        goal,

            |p_j - g_i| < r_i + r_j + margin   and   |p_i - g_j| < r_i + r_j + margin,

        so neither can come within reach_tol_m while the other holds its place (the safety
        filter keeps their centres r_i + r_j + margin apart), and the field, faded near the
        target, and the stall detector, silent within subgoal_tol_m, never move them. Then
        the one nearer its goal (dist, ties: i) counts as arrived: its goal becomes the
        position it holds and it leaves en_route (reached() holds there), i.e. arrival
        within subgoal_tol_m when the goal is physically occupied, like a real robot's goal
        tolerance. Pairs are taken in row-major order, a latched robot pairs no further.
        """
        prm = self.params
        p = self.state[:, :2]
        g = self.goals
        r = self.radius_m
        done = np.zeros(k.size, dtype=bool)
        for a in range(k.size):
            i = int(k[a])
            for b in range(a + 1, k.size):
                if done[a]:
                    break
                j = int(k[b])
                if done[b]:
                    continue
                s = r[i] + r[j] + prm.safety_margin_m
                ei0, ei1 = p[j, 0] - g[i, 0], p[j, 1] - g[i, 1]
                ej0, ej1 = p[i, 0] - g[j, 0], p[i, 1] - g[j, 1]
                if ei0 * ei0 + ei1 * ei1 < s * s and ej0 * ej0 + ej1 * ej1 < s * s:
                    c, w = (a, i) if dist[i] <= dist[j] else (b, j)
                    done[c] = True
                    self.goals[w] = p[w]
                    self.en_route[w] = False
                    self.deadlocks_broken += 1
