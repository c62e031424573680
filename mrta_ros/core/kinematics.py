"""The kinematic motion model and the battery / dock arithmetic shared by both fleets.

Straight line, rest to rest, trapezoidal speed profile (SPEC.md "Motion")::

    t(d) = d / v_max + v_max / a_max     if d >= v_max^2 / a_max
    t(d) = 2 sqrt(d / a_max)             otherwise

Everything is vectorised: ``d``, ``v_max`` and ``a_max`` broadcast.
"""
from __future__ import annotations

import numpy as np


def travel_time(d_m, v_max_mps, a_max_mps2):
    """Rest-to-rest time [s] over distance ``d_m`` with a trapezoidal (or triangular) profile."""
    d = np.asarray(d_m, dtype=float)
    v = np.asarray(v_max_mps, dtype=float)
    a = np.asarray(a_max_mps2, dtype=float)
    cruise = d / v + v / a
    triangle = 2.0 * np.sqrt(d / a)
    return np.where(d >= v * v / a, cruise, triangle)


def distance(p, q):
    """Euclidean distance between points (..., 2), broadcasting."""
    diff = np.asarray(p, dtype=float) - np.asarray(q, dtype=float)
    return np.sqrt(diff[..., 0] ** 2 + diff[..., 1] ** 2)


def nearest_dock_distance(points, dock_xy):
    """Distance [m] from each point (..., 2) to its nearest dock; +inf with no docks."""
    points = np.asarray(points, dtype=float)
    if len(dock_xy) == 0:
        return np.full(points.shape[:-1], np.inf)
    return distance(points[..., None, :], np.asarray(dock_xy, dtype=float)).min(axis=-1)


def charge_rate_per_s(cfg, v_max_mps):
    """SOC per second while charging: factor x the discharge rate at v_max."""
    return cfg.charge_rate_factor * np.asarray(v_max_mps, dtype=float) / cfg.battery_capacity_m


def choose_dock(pos, ready_time_s, dock_xy, dock_free_s, v_max_mps, a_max_mps2):
    """The dock where a robot at ``pos``, ready at ``ready_time_s``, starts charging earliest.

    Each dock remembers when its latest reservation ends (``dock_free_s``); a stop
    there starts at max(arrival at the dock, that time). Ties go to the lower index.
    Returns (dock index, arrival time, charge start time, distance to dock).
    """
    d = distance(dock_xy, pos)
    arrive = ready_time_s + travel_time(d, v_max_mps, a_max_mps2)
    start = np.maximum(arrive, dock_free_s)
    k = int(np.argmin(start))
    return k, float(arrive[k]), float(start[k]), float(d[k])
