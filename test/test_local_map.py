"""The optimum from the steady levels near the best one (tuning/local_map.py). Reference values
come from the maps' own equations (a dense grid), never from the fit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tune_plants import haldane_growth, pv_power

from esc_ros.tuning.local_map import fit_local_map


def _levels(function, thetas, count=1000):
    return [(float(theta), float(function(theta)), count) for theta in thetas]


def _grid_optimum(function, low, high):
    grid = np.linspace(low, high, 400_001)
    values = np.array([function(x) for x in grid])
    return float(grid[int(np.argmax(values))])


def test_a_quadratic_map_gives_its_vertex_and_curvature_exactly():
    def parabola(x):
        return 5.0 - 2.0 * (x - 3.7) ** 2

    local = fit_local_map(_levels(parabola, range(1, 8)), 1e-3, 1.0)
    assert local.theta_best == pytest.approx(3.7, abs=1e-9)
    assert local.curvature == pytest.approx(4.0, rel=1e-9)
    assert local.y_best == pytest.approx(5.0, abs=1e-9)
    assert local.residuals_like_noise and not local.flat and not local.clamped
    assert len(local.thetas) == 5  # the best, its neighbours and the next two nearest


@pytest.mark.parametrize("function, low, high, levels", [
    (pv_power, 0.0, 32.0, 17),  # the exponential knee: a polynomial over it put theta* 8 % low
    (haldane_growth, 1.0, 300.0, 40),  # the flat decline: a polynomial put theta* 53 % high
])
def test_on_maps_no_polynomial_fits_the_optimum_is_found_within_a_fifth_of_a_level(
        function, low, high, levels):
    thetas = np.linspace(low, high, levels)
    local = fit_local_map(_levels(function, thetas), 1e-4, 1.0)
    true = _grid_optimum(function, low, high)
    assert abs(local.theta_best - true) < 0.2 * (thetas[1] - thetas[0]), (local, true)
    # the knee is no parabola over five levels: the fit narrows to where it is one
    if function is pv_power:
        assert len(local.thetas) < 5


def test_levels_within_the_noise_of_the_best_make_a_flat_top():
    levels = [(10.0, 1.0, 100), (20.0, 1.0005, 100), (30.0, 1.0008, 100), (40.0, 1.0002, 100),
              (50.0, 0.99, 100)]
    local = fit_local_map(levels, 0.01, 1.0)  # a mean's standard error: 0.001
    assert local.flat
    assert 20.0 <= local.theta_best <= 40.0


def test_a_best_level_on_an_end_of_the_measured_ones_gives_no_local_map():
    """An optimum on a limit: nothing to fit between (identify's check_optimum says so)."""
    assert fit_local_map(_levels(lambda x: x, [1.0, 2.0, 3.0, 4.0]), 0.01, 1.0) is None
    assert fit_local_map(_levels(lambda x: x, [1.0, 2.0, 3.0, 4.0]), 0.01, -1.0) is None


def test_levels_at_one_theta_are_pooled_by_their_counts():
    levels = [(1.0, 0.0, 10), (2.0, 1.0, 10), (2.0, 4.0, 30), (3.0, 0.0, 10)]
    local = fit_local_map(levels, 0.01, 1.0)
    assert local.thetas == (1.0, 2.0, 3.0)
    assert local.ys[1] == pytest.approx((1.0 * 10 + 4.0 * 30) / 40)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-5.0, 5.0), min_size=3, max_size=12),
       st.floats(0.001, 1.0), st.sampled_from([1.0, -1.0]))
def test_the_optimum_is_never_an_extrapolation(values, noise, sign):
    """Whatever the levels, theta* lies between the best level's two neighbours."""
    thetas = np.cumsum(np.linspace(1.0, 2.0, len(values)))
    levels = [(float(t), v, 50) for t, v in zip(thetas, values, strict=True)]
    local = fit_local_map(levels, noise, sign)
    best = int(np.argmax(sign * np.array(values)))
    if best in (0, len(values) - 1):
        assert local is None
        return
    assert thetas[best - 1] <= local.theta_best <= thetas[best + 1]
    assert math.isfinite(local.y_best)
