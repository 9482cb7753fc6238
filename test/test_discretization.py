"""The sampled equations against independent continuous-time solutions."""

from __future__ import annotations

import math
import re
import warnings

import numpy as np
import pytest
from filterpy.common import van_loan_discretization
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from esc_ros.core import EscConfig, SampleRejected, make_controller
from esc_ros.core.filters import IntervalCache, decay_amplitude, lag_coefficients
from esc_ros.core.kalman import axes_process_noise, axes_transition
from plant_sim import ExamplePlant, StaticMapPlant, example_objective
from plant_sim.objectives import PolynomialObjective, QuadraticMap

OMEGA = 0.1


@pytest.mark.parametrize("dt", [0.01, 0.1, 0.73, 5.0])
def test_kalman_transition_and_process_noise_match_van_loan(dt):
    f = np.array([[0.0, OMEGA, 0.0], [-OMEGA, 0.0, 0.0], [0.0, 0.0, 0.0]])
    q = (0.01, 0.03, 0.02)
    phi, qd = van_loan_discretization(f, np.diag(np.sqrt(q)), dt)
    np.testing.assert_allclose(axes_transition((OMEGA,), dt), phi, atol=1e-12)
    np.testing.assert_allclose(axes_process_noise(q, (OMEGA,), dt), qd, atol=1e-12)


@pytest.mark.parametrize("dt", [0.01, 0.1, 0.73])
def test_the_several_axes_kalman_model_matches_van_loan(dt):
    """Pairs rotating at w_1, w_2, J held: the 5-state Phi and Qd of the extended model."""
    omegas, q = (0.7, 1.3), (0.01, 0.03, 0.02)
    f = np.zeros((5, 5))
    for i, w in enumerate(omegas):
        f[2 * i, 2 * i + 1], f[2 * i + 1, 2 * i] = w, -w
    phi, qd = van_loan_discretization(f, np.diag(np.sqrt([q[0], q[1], q[0], q[1], q[2]])), dt)
    np.testing.assert_allclose(axes_transition(omegas, dt), phi, atol=1e-12)
    np.testing.assert_allclose(axes_process_noise(q, omegas, dt), qd, atol=1e-12)


def test_first_order_lag_and_its_integral_are_exact():
    x0, u, dt = 2.0, -1.0, 0.3
    solution = solve_ivp(lambda t, s: [-0.7 * s[0] + 0.7 * u, s[0]], (0, dt), [x0, 0.0],
                         rtol=1e-12, atol=1e-12)
    gain, weight_old, weight_input = lag_coefficients(0.7, dt)
    assert x0 * weight_old + u * weight_input == pytest.approx(solution.y[1, -1], abs=1e-10)
    assert x0 + gain * (u - x0) == pytest.approx(solution.y[0, -1], abs=1e-10)


def test_a_steady_sample_rate_computes_each_interval_once():
    """t_k - t_(k-1) at 10 Hz over 1 000 s is a handful of floats, not one: each is
    discretized once (the per-sample cost of scheme-1's matrices), and each value is the one
    of its own dt."""
    times = [0.1 * k for k in range(10_000)]
    intervals = [later - earlier for earlier, later in zip(times, times[1:], strict=False)]
    computed = []
    cache = IntervalCache(lambda dt: computed.append(dt) or (dt, 2.0 * dt))
    assert all(cache(dt) == (dt, 2.0 * dt) for dt in intervals)
    assert 1 < len(set(intervals)) <= 16
    assert sorted(computed) == sorted(set(intervals))


@pytest.mark.parametrize("exponent", [1.0, 2.0, 3.5])
def test_amplitude_decay_is_exact_and_never_negative(exponent):
    rate, dt, a0 = 0.8, 2.0, 1.3
    solution = solve_ivp(lambda t, a: -rate * np.abs(a) ** exponent, (0, dt), [a0],
                         rtol=1e-12, atol=1e-14)
    assert decay_amplitude(a0, rate, dt, exponent) == pytest.approx(solution.y[0, -1], rel=1e-8)
    assert decay_amplitude(a0, 1e6, 1e3, exponent) >= 0.0


@pytest.mark.parametrize("exponent", [1.0, 2.0, 3.5])
def test_amplitude_decay_of_several_axes_is_each_axis_own_exact_solution(exponent):
    """One amplitude and one rate per axis (several parameters); an axis at 0 stays at 0
    (no warning: the guide's "never silent garbage" includes stray RuntimeWarnings)."""
    amplitudes, rates, dt = np.array([1.3, 0.2, 0.0]), np.array([0.8, 2.5, 1.0]), 2.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        decayed = decay_amplitude(amplitudes, rates, dt, exponent)
    for a0, rate, value in zip(amplitudes[:2], rates[:2], decayed[:2], strict=True):
        solution = solve_ivp(lambda t, a, r=rate: -r * np.abs(a) ** exponent, (0, dt), [a0],
                             rtol=1e-12, atol=1e-14)
        assert value == pytest.approx(solution.y[0, -1], rel=1e-8)
    assert decayed[2] == 0.0
    # one axis: the same exact solution, and 0 stays 0 (for p > 1, 0 ** (1 - p) is no number)
    for a0, rate, value in zip(amplitudes, rates, decayed, strict=True):
        assert decay_amplitude(float(a0), float(rate), dt, exponent) == pytest.approx(
            float(value), rel=1e-15)


def test_example_plant_step_matches_matrix_exponential_and_equilibrium():
    plant = ExamplePlant(example_objective(1), x0=(0.3, -0.2))
    a = np.array([[-1.0, 1.0], [-1.0, -3.0]])
    m = np.zeros((3, 3))
    m[:2, :2], m[1, 2] = a, 1.0
    expected = expm(m * 0.37) @ np.array([0.3, -0.2, 0.8])
    plant.step(0.8, 0.37)
    np.testing.assert_allclose(plant.state, expected[:2], atol=1e-14)
    for _ in range(200):
        out = plant.step(0.8, 0.1)  # settles: x1 + 3 x2 -> theta, y -> J(theta)
    assert out.y == pytest.approx(example_objective(1)(0.8), abs=1e-6)
    assert out.u == pytest.approx(-0.2 - 0.8 + 0.8, abs=1e-6)  # u = -x1 - 4 x2 + theta


def test_static_map_plant_lag_and_seeded_noise():
    j = example_objective(1)
    plant = StaticMapPlant(j, lag_tau=2.0, z0=0.0)
    plant.step(1.0, 2.0)
    assert plant.output().y == pytest.approx(j(1.0 - math.exp(-1.0)))
    noisy = [StaticMapPlant(j, noise_std=0.1, seed=3).step(0.5, 0.1).y for _ in range(2)]
    assert noisy[0] == noisy[1] != pytest.approx(j(0.5), abs=1e-6)


def _controller(scheme="scheme2"):
    return make_controller(EscConfig.from_params(dict(
        scheme=scheme, omega=OMEGA, delta=0.02, epsilon=0.1, k_prime=15.0, omega_h_prime=15.0,
        omega_l_prime=5.0, lambda_prime=5.0, gamma=8.0, a0=1.0, theta_hat0=-1.0)))


@pytest.mark.parametrize(
    ("t", "y"), [(1.0, math.nan), (1.0, math.inf), (math.nan, 10.0), (0.5, 10.0), (0.4, 10.0)]
)
def test_refused_sample_leaves_the_state_untouched(t, y):
    controller = _controller()
    controller.step(0.0, 10.0)
    controller.step(0.5, 10.2)
    before = controller.get_state()
    with pytest.raises(SampleRejected):
        controller.step(t, y)
    assert controller.get_state() == before


def test_dither_phase_comes_from_time_not_from_a_step_count():
    a, b = _controller(), _controller()
    a.step(100.0, 10.0)
    b.step(100.0, 10.0)
    times = [100.0 + 0.1 * k for k in range(1, 100)]
    for t in times:
        a.step(t, 10.0)
    b.step(times[-1], 10.0)  # one long interval reaching the same time
    phase = OMEGA * (times[-1] - 100.0)
    for controller in (a, b):
        s = controller.state
        assert s.theta - s.theta_hat == pytest.approx(s.amplitude * math.sin(phase), abs=1e-12)


def test_classical_amplitude_is_constant_and_scheme1_reports_a_gradient():
    classical = make_controller(EscConfig(scheme="classical", omega=OMEGA, k=0.03,
                                          omega_h=0.03, omega_l=0.01, a0=0.2))
    scheme1 = make_controller(EscConfig(scheme="scheme1", omega=OMEGA, k=0.03, omega_h=0.03,
                                        omega_l=0.01, decay_rate=0.0008, gamma=5.0))
    j = example_objective(1)
    for k in range(2000):
        t = 0.1 * k
        classical.step(t, j(classical.state.theta))
        scheme1.step(t, j(scheme1.state.theta))
    assert classical.state.amplitude == 0.2
    assert math.isnan(classical.signals.gradient_estimate)
    # scheme-1 alone reports one (its accuracy against |J'| is in test_claims.py)
    assert scheme1.signals.gradient_estimate > 0.0


@pytest.mark.parametrize("scheme", ["scheme2", "tan"])
def test_decay_shape_linear_ignores_decay_exponent(scheme):
    """g(a) = a for decay_shape linear whatever decay_exponent says; power uses it.

    a' = -rate g(a) with a0 = 0.5, rate 1, over 1 s: linear 0.5 e^-1 = 0.184; power with
    p = 2: 1/a = 1/a0 + rate t = 3, a = 0.333 (solved by hand, not by the core).
    """
    base = {"scheme": scheme, "omega": 1.0, "k": 1e-9, "decay_rate": 1.0, "a0": 0.5,
            "decay_exponent": 2.0}
    if scheme == "scheme2":
        base.update(omega_h=1.0, omega_l=1.0)
    for shape, expected in (("linear", 0.5 * math.exp(-1.0)), ("power", 1.0 / 3.0)):
        controller = make_controller(EscConfig.from_params({**base, "decay_shape": shape}))
        controller.step(0.0, 0.0)
        controller.step(1.0, 0.0)  # y = 0: xi = 0, so nothing holds the decay
        assert controller.state.amplitude == pytest.approx(expected, rel=1e-12), shape


@pytest.mark.parametrize("name, value", [("lag_tau", -1.0), ("lag_tau", math.inf),
                                         ("lag_tau", math.nan), ("z0", math.nan)])
def test_static_map_refuses_a_bad_lag_or_start_naming_it(name, value):
    allowed = "is out of range: must be finite and >= 0" if name == "lag_tau" else \
        "is not finite"
    with pytest.raises(ValueError, match=re.escape(f"parameter '{name}' = {value!r} {allowed}")):
        StaticMapPlant(example_objective(1), **{name: value})


def test_static_map_of_one_input_gives_floats_and_reports_the_theta_it_holds():
    """What the plant node puts into std_msgs/Float64: y and u as Python floats; u is the
    input held over the step (for a static map, theta itself)."""
    plant = StaticMapPlant(PolynomialObjective((1.0, 4.0, -1.0)), lag_tau=2.0, z0=0.5)
    start = plant.output()
    assert isinstance(start.y, float) and isinstance(start.u, float) and start.u == 0.5
    assert start.y == 1.0 + 4.0 * 0.5 - 0.25
    out = plant.step(1.5, 0.4)
    z = 1.5 + (0.5 - 1.5) * math.exp(-0.4 / 2.0)  # the lag's exact step, theta held
    assert isinstance(out.y, float) and out.u == 1.5
    assert out.y == pytest.approx(1.0 + 4.0 * z - z * z, rel=1e-12)


@pytest.mark.parametrize("x0", [(0.0, 0.0, 0.0), (math.nan, 0.0), (0.0,)])
def test_the_example_plant_refuses_a_start_that_is_not_two_finite_numbers(x0):
    with pytest.raises(ValueError, match="parameter 'x0' .* must be two finite numbers"):
        ExamplePlant(example_objective(1), x0=x0)


def test_a_static_map_of_several_inputs_holds_floats_whatever_its_start_is_given_as():
    """z0 from a user's list of integers: u, which the node publishes in a
    Float64MultiArray, must still be floats."""
    plant = StaticMapPlant(QuadraticMap((0.5, -0.3), 0.0, ()), z0=np.array([0, 1]))
    assert plant.output().u.dtype == np.float64
    np.testing.assert_array_equal(plant.output().u, [0.0, 1.0])
