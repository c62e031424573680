"""mrta_ros/core/kinematics.py exactly: the trapezoid / triangle travel time on both sides of
v^2 / a (with a != 1, so that v / a and v * a differ), distances, the nearest dock with and
without docks, the charge rate, and the dock choice with its tie rule."""
import math

import numpy as np
import pytest

from mrta_ros.core.config import ModelConfig
from mrta_ros.core.kinematics import charge_rate_per_s, choose_dock, distance, nearest_dock_distance, travel_time


def test_travel_time_both_profiles():
    # v = 2, a = 0.5: v^2 / a = 8 m. Cruise: d / v + v / a; triangle: 2 sqrt(d / a)
    assert travel_time(10.0, 2.0, 0.5) == pytest.approx(10 / 2 + 2 / 0.5, abs=1e-12)  # 9
    assert travel_time(2.0, 2.0, 0.5) == pytest.approx(2 * math.sqrt(2 / 0.5), abs=1e-12)  # 4
    assert travel_time(8.0, 2.0, 0.5) == pytest.approx(8.0, abs=1e-12)  # both give 2 v / a at the boundary
    assert travel_time(0.0, 2.0, 0.5) == 0.0
    np.testing.assert_allclose(travel_time(np.array([2.0, 10.0]), np.array([2.0, 1.0]), np.array([0.5, 4.0])),
                               [4.0, 10.0 + 0.25], atol=1e-12)
    assert travel_time(np.ones((2, 3)), 1.0, 1.0).shape == (2, 3)


def test_distance_and_nearest_dock():
    assert distance((0, 0), (3, 4)) == 5.0
    np.testing.assert_array_equal(distance(np.array([[0, 0], [1, 1]]), (1, 1)), [math.sqrt(2), 0.0])
    docks = np.array([[0.0, 0.0], [10.0, 0.0]])
    np.testing.assert_array_equal(nearest_dock_distance(np.array([[1.0, 0.0], [7.0, 4.0]]), docks), [1.0, 5.0])
    assert nearest_dock_distance(np.array([13.0, 4.0]), docks) == 5.0  # one point: a scalar
    # no docks: +inf of the points' shape without the last axis
    none = np.zeros((0, 2))
    out = nearest_dock_distance(np.zeros((2, 3, 2)), none)
    assert out.shape == (2, 3) and out.dtype == float and np.all(out == np.inf)
    one = nearest_dock_distance(np.array([1.0, 2.0]), none)
    assert one.shape == () and one == np.inf


def test_charge_rate_and_dock_choice():
    cfg = ModelConfig(battery_capacity_m=400.0, charge_rate_factor=4.0)
    assert charge_rate_per_s(cfg, 2.0) == pytest.approx(4.0 * 2.0 / 400.0, abs=1e-15)
    np.testing.assert_allclose(charge_rate_per_s(cfg, np.array([1.0, 3.0])), [0.01, 0.03], atol=1e-15)
    docks = np.array([[0.0, 0.0], [10.0, 0.0]])
    # from (4, 0), ready at 1 s, v = a = 1 (t(d) = d + 1): d0 at 1 + 5 = 6, d1 at 1 + 7 = 8
    assert choose_dock((4.0, 0.0), 1.0, docks, np.zeros(2), 1.0, 1.0) == (0, 6.0, 6.0, 4.0)
    # d0 busy until 9: d1 starts earlier (8)
    assert choose_dock((4.0, 0.0), 1.0, docks, np.array([9.0, 0.0]), 1.0, 1.0) == (1, 8.0, 8.0, 6.0)
    # equal starts (both docks busy until 20): the lower index
    assert choose_dock((4.0, 0.0), 1.0, docks, np.array([20.0, 20.0]), 1.0, 1.0) == (0, 6.0, 20.0, 4.0)
