"""plant_sim on its own: the maps J(theta), the plants' checks, noise and changes, the plant
configuration's build, and the realtime statistics' rule, against hand-derived values.

Every reference here is worked out from the formula in the docstring of the test (roots of J'
by the quadratic formula, J'' signs, the Rosenbrock-like sum written term by term, numpy's
seeded normal draws), not from the code under test.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from esc_ros.nodes.plant import percentiles_ms, percentiles_text
from plant_sim import ExamplePlant, PlantChange, StaticMapPlant, example_objective
from plant_sim.config import PlantConfig
from plant_sim.objectives import CurvedValleyMap, PolynomialObjective, QuadraticMap
from plant_sim.plants import PlantOutput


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
    assert CurvedValleyMap(centre=(1, 2)).global_maximizer().dtype == float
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
    ({"centre": (0.0, 0.0), "valley": math.inf}, "parameter 'valley' = inf: must be > 0"),
    ({"centre": (0.0, 0.0), "valley": math.nan}, "parameter 'valley' = nan: must be > 0"),
])
def test_the_curved_valley_is_validated_naming_the_parameter(arguments, message):
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        CurvedValleyMap(**arguments)


def test_a_shallow_curved_valley_is_still_one():
    assert CurvedValleyMap(centre=(0.0, 0.0), valley=0.5).valley == 0.5  # any valley > 0


def test_a_quadratic_maps_optimum_is_its_centre_as_floats():
    j = QuadraticMap(centre=(1, 2), peak=4.0, hessian=(-2.0, 1.0, 1.0, -2.0))
    optimum = j.global_maximizer()
    assert optimum.dtype == float and optimum.tolist() == [1.0, 2.0]
    # J = peak + 1/2 d' H d; d = (1, -1): 1/2 (-2 - 1 - 1 - 2) = -3; d = (2, -1/2):
    # H d = (-4.5, 3), d' H d = -9 - 1.5
    assert j((2.0, 1.0)) == pytest.approx(1.0, rel=1e-15)
    assert j((3.0, 1.5)) == pytest.approx(4.0 - 5.25, rel=1e-15)
    # no Hessian given: -I, so J = peak - |d|^2 / 2
    assert QuadraticMap(centre=(1.0, 2.0), peak=4.0)((3.0, 1.5)) == pytest.approx(
        4.0 - (4.0 + 0.25) / 2, rel=1e-15)


@pytest.mark.parametrize(("arguments", "message"), [
    ({"centre": ()}, "parameter 'centre' = []: need finite numbers"),
    ({"centre": (0.0, math.nan)}, "parameter 'centre' = [0.0, nan]: need finite numbers"),
    ({"centre": (0.0, 0.0), "hessian": (-1.0, 0.0, -1.0)},
     "parameter 'hessian' has 3 entries: 2 inputs (the length of centre) need 4, row-major"),
    ({"centre": (0.0, 0.0), "hessian": (-1.0, math.inf, 0.0, -1.0)},
     "parameter 'hessian' = [-1.0, inf, 0.0, -1.0]: need finite numbers"),
    ({"centre": (0.0, 0.0), "hessian": (-1.0, 0.5, 0.0, -1.0)},
     "parameter 'hessian' = [-1.0, 0.5, 0.0, -1.0] is not symmetric"),
    ({"centre": (0.0, 0.0), "hessian": (-1 / 3, 0.0, 0.0, 1 / 3)},
     "parameter 'hessian' is not definite (eigenvalues [-0.333333, 0.333333]): J has no "
     "optimum"),
    ({"centre": (0.0, 0.0), "hessian": (-1.0, 0.0, 0.0, 0.0)},  # semi-definite: a ridge
     "parameter 'hessian' is not definite (eigenvalues [-1.0, 0.0]): J has no optimum"),
    ({"centre": (0.0, 0.0), "hessian": (1.0, 0.0, 0.0, 0.0)},  # a valley floor
     "parameter 'hessian' is not definite (eigenvalues [0.0, 1.0]): J has no optimum"),
])
def test_a_quadratic_map_is_validated_naming_the_parameter(arguments, message):
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        QuadraticMap(**arguments)


def test_a_quadratic_map_with_a_minimum_has_any_positive_curvature():
    """A positive definite H (here eigenvalues 1/2 and 1/4, both below 1) is a minimum."""
    j = QuadraticMap(centre=(0.0, 0.0), hessian=(0.5, 0.0, 0.0, 0.25))
    assert j((2.0, 2.0)) == pytest.approx(0.5 * (0.5 * 4 + 0.25 * 4), rel=1e-15)


@pytest.mark.parametrize(("theta", "dt", "message"), [
    (math.nan, 0.1, "theta = nan is not finite"),
    (np.array([0.0, math.inf]), 0.1, "theta = array([ 0., inf]) is not finite"),
    (0.5, 0.0, "parameter 'dt' = 0.0 is out of range: must be finite and > 0"),
    (0.5, -0.1, "parameter 'dt' = -0.1 is out of range: must be finite and > 0"),
    (0.5, math.inf, "parameter 'dt' = inf is out of range: must be finite and > 0"),
])
def test_a_plant_step_refuses_a_bad_theta_or_dt_naming_it(theta, dt, message):
    plants = [ExamplePlant(example_objective(1)), StaticMapPlant(example_objective(1))]
    if np.ndim(theta):
        plants = [StaticMapPlant(QuadraticMap(centre=(0.0, 0.0)), z0=np.zeros(2))]
    for plant in plants:
        before = plant.output()
        with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
            plant.step(theta, dt)
        assert plant.output() == before


@pytest.mark.parametrize("std", [-0.1, math.inf, math.nan])
def test_the_noise_level_must_be_finite_and_not_negative(std):
    message = f"parameter 'noise_std' = {std!r} is out of range: must be >= 0"
    for build in (ExamplePlant, StaticMapPlant):
        with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
            build(example_objective(1), noise_std=std)


def test_measurement_noise_is_numpys_seeded_normal_draws_added_to_j():
    """y = J(z) + e_k with e_k the k-th draw of default_rng(seed).normal(0, std): a noisy run
    is reproducible from its seed, and two seeds differ."""
    j = example_objective(1)
    draws = np.random.default_rng(11).normal(0.0, 0.3, size=4)
    plant = StaticMapPlant(j, noise_std=0.3, seed=11)
    ys = [plant.output().y] + [plant.step(0.25 * k, 0.1).y for k in range(1, 4)]
    expected = [j(0.0)] + [j(0.25 * k) for k in range(1, 4)]
    np.testing.assert_allclose(ys, np.array(expected) + draws, rtol=0, atol=1e-12)
    example = ExamplePlant(j, noise_std=0.3, seed=11)
    assert example.output().y == pytest.approx(j(0.0) + draws[0], abs=1e-12)
    built = PlantConfig(model="example", noise_std=0.3, seed=11).build()
    assert built.output().y == pytest.approx(j(0.0) + draws[0], abs=1e-12)
    other = PlantConfig(model="example", noise_std=0.3, seed=12).build()
    assert other.output().y != built.output().y
    # a static map from its configuration, moved: the same draws on J(z - shift) + offset
    moved = PlantConfig(model="static_map", noise_std=0.3, seed=11, shift_at=0.0, shift=0.5,
                        shift_offset=2.0).build()
    assert moved.output().y == pytest.approx(j(-0.5) + 2.0 + draws[0], abs=1e-12)
    assert moved.step(0.25, 0.1).y == pytest.approx(j(0.25 - 0.5) + 2.0 + draws[1], abs=1e-12)
    assert type(moved.output().y) is float  # what std_msgs/Float64 takes


def test_a_static_map_without_a_start_starts_at_zero():
    j = example_objective(1)
    assert StaticMapPlant(j).output() == PlantOutput(j(0.0), 0.0)


def test_the_configured_plant_is_the_model_it_names_with_its_start_and_changes():
    j = example_objective(1)
    example = PlantConfig(model="example", x0=[0.3, -0.2]).build()
    assert isinstance(example, ExamplePlant) and example.state == (0.3, -0.2)
    assert example.output().y == pytest.approx(j(0.3 - 0.6), abs=1e-15)  # y = J(x1 + 3 x2)
    static = PlantConfig(model="static_map", x0=[0.4]).build()
    assert isinstance(static, StaticMapPlant) and static.output() == PlantOutput(j(0.4), 0.4)
    assert PlantConfig(model="static_map", x0=[]).build().output() == PlantOutput(j(0.0), 0.0)
    # from shift_at on, J(v - shift) + shift_offset: the change reaches the model (at rest
    # with theta = 0, v = x1 + 3 x2 stays 0)
    moved = PlantConfig(model="example", shift_at=0.05, shift=0.5, shift_offset=2.0).build()
    assert moved.output().y == j(0.0)
    assert moved.step(0.0, 0.1).y == pytest.approx(j(-0.5) + 2.0, abs=1e-15)
    quadratic = PlantConfig(model="quadratic", centre=[1.0, 2.0], x0=[1]).build()
    assert quadratic.output().u.tolist() == [1.0, 1.0] and quadratic.output().u.dtype == float


def test_the_configured_map_is_the_model_it_names():
    quadratic = PlantConfig(model="quadratic", centre=[0.0, 0.0], hessian=[-2.0, 0.0, 0.0, -1.0],
                            peak=1.0).objective()
    assert quadratic((1.0, 1.0)) == pytest.approx(1.0 - 1.5, rel=1e-15)  # 1/2 (-2 - 1)
    valley = PlantConfig(model="rosenbrock", centre=[0.5, 0.25, -0.5], peak=3.0, valley=7.0,
                         x0=[0.0]).objective()
    theta = (0.5, -0.2, 1.0)
    assert valley(theta) == pytest.approx(
        _valley_by_hand(theta, (0.5, 0.25, -0.5), 3.0, 7.0), rel=1e-14)
    polynomial = PlantConfig(model="static_map", polynomial=[1.0, 2.0]).objective()
    assert polynomial.name == "polynomial" and polynomial(3.0) == 7.0
    assert PlantConfig(model="static_map").objective() is example_objective(1)
    config = PlantConfig.from_params({"model": "quadratic", "centre": [1, 2], "x0": [0.5]})
    assert config.centre == (1.0, 2.0) and config.x0 == (0.5,)
    hash(config)


@pytest.mark.parametrize(("params", "message"), [
    ({"model": "quadratic", "centre": [0.0, 0.0], "shift": [1.0, 2.0, 3.0]},
     "parameter 'shift' has 3 values: the plant has 2 input(s); give one value or one per "
     "input"),
    ({"model": "quadratic", "centre": [0.0, 0.0], "x0": [1.0, 2.0, 3.0]},
     "parameter 'x0' has 3 values: quadratic with 2 inputs needs 1 or 2"),
    ({"model": "static_map", "example": 3},
     "parameter 'example' = 3 is out of range: must be an integer >= 1 and <= 2"),
])
def test_a_plant_configuration_is_refused_naming_the_parameter(params, message):
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        PlantConfig.from_params(params)


def test_only_the_papers_two_examples_have_objectives():
    with pytest.raises(ValueError, match=re.escape(
            "parameter 'example' = 3 is out of range: must be one of [1, 2]")):
        example_objective(3)


def test_an_unknown_plant_parameter_is_named_as_the_plants():
    with pytest.raises(ValueError, match=r"^unknown plant parameter\(s\) zzz; known: centre, "):
        PlantConfig.from_params({"zzz": 1})


def test_a_dead_time_delays_theta_by_whole_steps_exactly():
    """D = 3 dt: the plant is the plant without dead time fed theta three steps late (at
    rest at z0 until the first one arrives)."""
    objective = PolynomialObjective((1.0, 4.0, -1.0))
    delayed = StaticMapPlant(objective, lag_tau=0.4, z0=0.5, dead_time=0.3)
    reference = StaticMapPlant(objective, lag_tau=0.4, z0=0.5)
    thetas = [0.5 + 0.3 * math.sin(0.2 * k) + (k % 7 == 0) for k in range(200)]
    for k, theta in enumerate(thetas):
        y = delayed.step(theta, 0.1).y
        expected = reference.step(thetas[k - 3] if k >= 3 else 0.5, 0.1).y
        assert y == pytest.approx(expected, abs=1e-12)


def test_without_a_lag_y_is_the_map_of_theta_one_dead_time_ago():
    objective = PolynomialObjective((0.0, 1.0, 0.5))
    plant = StaticMapPlant(objective, dead_time=0.25, z0=2.0)
    thetas = [0.1 * k for k in range(40)]
    for k, theta in enumerate(thetas):
        y = plant.step(theta, 0.1).y
        # at t = (k + 1) dt the lag's input is the theta sent at the last t_j <= t - 0.25
        j = math.floor(round((k + 1) * 0.1 - 0.25, 9) / 0.1)
        assert y == pytest.approx(objective(thetas[j] if j >= 0 else 2.0), abs=1e-12)


def test_a_dead_time_is_refused_for_the_example_plant_and_when_negative():
    with pytest.raises(ValueError, match="parameter 'dead_time' = 0.5: the example plant"):
        PlantConfig.from_params({"model": "example", "dead_time": 0.5})
    with pytest.raises(ValueError, match="parameter 'dead_time' = -1.0 is out of range"):
        PlantConfig.from_params({"model": "static_map", "dead_time": -1.0})


@pytest.mark.parametrize(("tau1", "tau2"), [(1.0, 0.3), (0.4, 0.4), (0.3, 1.0)])
def test_two_lags_in_series_step_as_their_closed_form(tau1, tau2):
    """A unit step from rest: z2(t) = 1 - (tau1 e^(-t/tau1) - tau2 e^(-t/tau2)) / (tau1 -
    tau2), and 1 - (1 + t/tau) e^(-t/tau) for equal ones; y = J(z2) with J the identity."""
    plant = StaticMapPlant(PolynomialObjective((0.0, 1.0)), lag_tau=tau1, lag_tau2=tau2)
    for k in range(1, 60):
        t = 0.05 * k
        y = plant.step(1.0, 0.05).y
        if tau1 == tau2:
            expected = 1.0 - (1.0 + t / tau1) * math.exp(-t / tau1)
        else:
            expected = 1.0 - (tau1 * math.exp(-t / tau1) - tau2 * math.exp(-t / tau2)) / (
                tau1 - tau2)
        assert y == pytest.approx(expected, abs=1e-12)


def test_the_plant_changes_as_configured():
    j = example_objective(1)
    change = PlantChange(shift_at=10.0, shift=0.3, shift_offset=0.5, drift_rate=0.01,
                         drift_start=20.0)
    assert [change.optimum_shift(t) for t in (0.0, 9.9, 10.0, 30.0)] == \
        pytest.approx([0.0, 0.0, 0.3, 0.4])
    plant = ExamplePlant(j, x0=(0.2, 0.2), change=change)  # at rest for theta = 0.8
    for _ in range(9):
        out = plant.step(0.8, 1.0)
    assert out.y == pytest.approx(j(0.8), abs=1e-9)  # t = 9 s: before the shift
    out = plant.step(0.8, 1.0)
    assert out.y == pytest.approx(j(0.8 - 0.3) + 0.5, abs=1e-9)  # t = 10 s
    for _ in range(20):
        out = plant.step(0.8, 1.0)
    assert out.y == pytest.approx(j(0.8 - 0.4) + 0.5, abs=1e-9)  # t = 30 s: drifted 0.1
    static = StaticMapPlant(j, change=change)
    assert static.step(0.8, 10.0).y == pytest.approx(j(0.5) + 0.5)


def test_the_realtime_statistics_take_the_kth_smallest_at_k_int_q_n():
    """One rule for the realtime plant's p50/p99 and the benchmarks' floors beside them: of
    100 durations 1..100 ms, p50 is the 51st smallest and p99 the largest."""
    durations = [k * 1e-3 for k in range(100, 0, -1)]  # unsorted on purpose
    assert percentiles_ms(durations) == pytest.approx((51.0, 100.0))
    assert percentiles_text(durations[:3]) == "p50 99.000 ms, p99 100.000 ms"
    assert percentiles_text([]) == "no samples"
