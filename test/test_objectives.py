"""The plant models' maps J(theta) (plant_sim/objectives.py) against hand-derived values.

Every reference here is worked out from the formula in the docstring of the test (roots of J'
by the quadratic formula, J'' signs, the Rosenbrock-like sum written term by term), not from
the code under test.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from plant_sim.objectives import CurvedValleyMap, PolynomialObjective, QuadraticMap


def test_example_1_has_the_papers_two_maxima_and_a_minimum_between():
    """J = 10 + 5/6 t^2 + 8/15 t^3 - t^4: J' = t (5/3 + 8/5 t - 4 t^2), so t = 0 and
    t = (8/5 +- sqrt(64/25 + 80/3)) / 8; J''(0) = 5/3 > 0 (a minimum), the other two are the
    paper's global (0.87577) and local (-0.47577) maxima."""
    j = PolynomialObjective((10.0, 0.0, 5.0 / 6.0, 8.0 / 15.0, -1.0))
    root = math.sqrt(64.0 / 25.0 + 80.0 / 3.0)
    expected = [((1.6 - root) / 8.0, "maximum"), (0.0, "minimum"), ((1.6 + root) / 8.0,
                                                                   "maximum")]
    points = j.stationary_points()
    assert [kind for _, kind in points] == [kind for _, kind in expected]
    np.testing.assert_allclose([x for x, _ in points], [x for x, _ in expected], atol=1e-12)
    assert j.global_maximizer() == pytest.approx(0.87577, abs=5e-6)
    assert points[0][0] == pytest.approx(-0.47577, abs=5e-6)


def test_complex_roots_of_the_derivative_are_no_stationary_points():
    """J' = -(t - 2)(t^2 + 1): one real root (a maximum, J''(2) = -5), two at +-i, which
    numpy lists before it. J' = -t (t^2 + 1/4): roots 0 and +-i/2, whose imaginary part is
    below 1 and must not count either."""
    j = PolynomialObjective((0.0, 2.0, -0.5, 2.0 / 3.0, -0.25))
    [(x, kind)] = j.stationary_points()
    assert x == pytest.approx(2.0, abs=1e-12) and kind == "maximum"
    assert j.global_maximizer() == pytest.approx(2.0, abs=1e-12)
    narrow = PolynomialObjective((0.0, 0.0, -0.125, 0.0, -0.25))
    assert narrow.stationary_points() == [(pytest.approx(0.0, abs=1e-12), "maximum")]


def test_a_stationary_point_is_a_minimum_whatever_the_size_of_its_curvature():
    """J = 1/4 t^2: J'' = 1/2, between 0 and 1, a minimum; J = t^3 + t has none; J = 1 + 2t,
    a valid map (two coefficients), has no maximum to name."""
    assert PolynomialObjective((0.0, 0.0, 0.25)).stationary_points() == [(0.0, "minimum")]
    assert PolynomialObjective((0.0, 1.0, 0.0, 1.0)).stationary_points() == []
    line = PolynomialObjective((1.0, 2.0), name="line")
    assert line(3.0) == 7.0 and line.derivative(3.0) == 2.0
    with pytest.raises(ValueError, match="^objective 'line' has no maximum$"):
        line.global_maximizer()


def test_a_double_root_of_the_derivative_is_an_inflection():
    """J = t^3: J' = 3 t^2 has the double root 0 with J''(0) = 0."""
    points = PolynomialObjective((0.0, 0.0, 0.0, 1.0)).stationary_points()
    assert points and all(x == 0.0 and kind == "inflection" for x, kind in points)


@pytest.mark.parametrize("coefficients", [(1.0,), (), (1.0, math.nan), (math.inf, 1.0, 2.0)])
def test_a_polynomial_needs_two_finite_coefficients(coefficients):
    message = f"objective coefficients {coefficients!r}: need at least two finite values"
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        PolynomialObjective(coefficients)


def _valley_by_hand(theta, centre, peak, valley):
    """J = peak - sum_i [(1 - u_i)^2 + valley (u_(i+1) - u_i^2)^2], u = theta - centre + 1,
    written out for three inputs."""
    u1, u2, u3 = (t - c + 1.0 for t, c in zip(theta, centre, strict=True))
    return peak - ((1.0 - u1) ** 2 + valley * (u2 - u1 ** 2) ** 2
                   + (1.0 - u2) ** 2 + valley * (u3 - u2 ** 2) ** 2)


@pytest.mark.parametrize("theta", [(0.5, -0.2, 1.0), (2.0, 2.0, 2.0), (-1.0, 0.3, 0.0)])
def test_the_curved_valley_of_three_inputs_is_its_formula(theta):
    centre = (0.5, 0.25, -0.5)
    j = CurvedValleyMap(centre=centre, peak=3.0, valley=7.0)
    assert j(theta) == pytest.approx(_valley_by_hand(theta, centre, 3.0, 7.0), rel=1e-14)
    assert j([1, 0, 0]) == pytest.approx(_valley_by_hand((1, 0, 0), centre, 3.0, 7.0),
                                         rel=1e-14)  # integers are numbers like any other
    assert j(centre) == 3.0
    optimum = j.global_maximizer()
    assert optimum.dtype == float and optimum.tolist() == list(centre)


@pytest.mark.parametrize(("arguments", "message"), [
    ({"centre": (1.0,)}, "parameter 'centre': the curved valley needs at least 2 inputs"),
    ({"centre": ()}, "parameter 'centre' = []: need finite numbers"),
    ({"centre": (0.0, 0.0), "valley": 0.0}, "parameter 'valley' = 0.0: must be > 0"),
    ({"centre": (0.0, 0.0), "valley": 0.5}, None),
    ({"centre": (0.0, 0.0), "valley": math.inf}, "parameter 'valley' = inf: must be > 0"),
    ({"centre": (0.0, 0.0), "valley": math.nan}, "parameter 'valley' = nan: must be > 0"),
])
def test_the_curved_valley_is_validated_naming_the_parameter(arguments, message):
    if message is None:
        assert CurvedValleyMap(**arguments).valley == 0.5  # a shallow valley is still one
        return
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        CurvedValleyMap(**arguments)


def test_a_quadratic_maps_optimum_is_its_centre_as_floats():
    j = QuadraticMap(centre=(1, 2), peak=4.0, hessian=(-2.0, 1.0, 1.0, -2.0))
    optimum = j.global_maximizer()
    assert optimum.dtype == float and optimum.tolist() == [1.0, 2.0]
    # J = peak + 1/2 d' H d at d = (1, -1): 1/2 (-2 - 1 - 1 - 2) = -3
    assert j((2.0, 1.0)) == pytest.approx(1.0, rel=1e-15)
