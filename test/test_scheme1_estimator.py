"""Scheme-1's Kalman gradient estimate (core/kalman.py) inside the controller: against the
true |J'|, at any sampling rate, across a hold, at a new search, and with new noise
densities."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import after_samples, close_the_loop, shipped_config

from esc_ros.core import EscConfig, make_controller
from plant_sim import example_objective

J = example_objective(1)


@pytest.mark.parametrize("t_first", [0.0, 1000.3])
def test_scheme1_hold_and_resume_keep_the_kalman_estimate_on_the_dither_phase(t_first):
    """Mutations: the estimate's rotation to the restarted dither removed, its sign flipped,
    or its phase taken from t_last + t_origin (the same as t_last - t_origin only when the
    first sample is at t = 0; a plant's clock rarely starts there).

    On a linear map y = 5 + 0.7 theta with a constant dither the eq. (5) model is exact:
    psi = (0.7 sin wt, 0.7 cos wt, J). After a hold of 7.3 s (not a whole number of periods)
    the dither restarts at phase 0; the estimate must stay at |J'| = 0.7 from the first
    sample on, which it does only if (psi1, psi2) is turned to the new phase."""
    controller = make_controller(EscConfig(scheme="scheme1", omega=1.0, k=1e-9, omega_h=0.5,
                                           omega_l=0.5, decay_rate=1e-9, a0=0.2))
    y = lambda theta: 5.0 + 0.7 * theta  # noqa: E731
    for k in range(3000):
        controller.step(t_first + 0.05 * k, y(controller.state.theta))
    assert controller.state.gradient_estimate == pytest.approx(0.7, abs=1e-6)
    controller.hold()
    resumed = t_first + 0.05 * 2999 + 7.3
    for k in range(1, 400):
        controller.step(resumed + 0.05 * k, y(controller.state.theta))
        assert controller.state.gradient_estimate == pytest.approx(0.7, abs=1e-6)


def test_scheme1_estimator_tracks_at_the_same_speed_at_any_sampling_rate():
    """Mutation: measurement noise r instead of r/dt (the filter gain would change with dt).

    The continuous-discrete filter converges to one Kalman-Bucy filter as dt -> 0, so how
    fast the estimate follows a change of J' is a property of the plant and Q, r, not of dt:
    the time to move halfway after the slope steps from 0.7 to 0.3 agrees to within the
    coarsest step (0.2 s of about 8 s)."""
    def halfway_time(dt: float) -> float:
        controller = make_controller(EscConfig(scheme="scheme1", omega=1.0, k=1e-9,
                                               omega_h=0.5, omega_l=0.5, decay_rate=1e-9,
                                               a0=0.2))
        for k in range(int(400 / dt)):
            t = dt * k
            controller.step(t, 5.0 + (0.7 if t < 200.0 else 0.3) * controller.state.theta)
            if t >= 200.0 and controller.state.gradient_estimate < 0.5:
                return t - 200.0
        raise AssertionError("the estimate never followed the change")

    times = [halfway_time(dt) for dt in (0.2, 0.1, 0.02)]
    assert max(times) - min(times) <= 0.2 + 1e-9, times


def test_the_kalman_estimate_follows_the_true_gradient_once_the_dither_is_small():
    """|J'(theta_hat)| from the polynomial, against the estimate, where a is small enough
    for the eq. (5) model (the dither's J'' a^2 terms are outside it)."""
    controller = make_controller(shipped_config("scheme1"))
    samples = {}
    for k in range(40001):
        t = 0.1 * k
        controller.step(t, J(controller.state.theta))
        if k in (30000, 40000):
            samples[k] = (controller.state.amplitude, controller.state.theta_hat,
                          controller.state.gradient_estimate)
    for amplitude, theta_hat, estimate in samples.values():
        true = abs(J.derivative(theta_hat))
        assert amplitude < 0.15
        assert abs(estimate - true) < 0.5 * true + 2e-3, (theta_hat, estimate, true)


def test_a_new_scheme1_search_restarts_its_estimate_at_the_settled_level():
    """psi = (0, 0, J) with P = p0 I, as eq. (5)'s filter starts, J at the settled level; with
    no level (a new search while seeking) J starts at 0."""
    j = example_objective(1)
    controller = make_controller(shipped_config("scheme1", settle_amplitude=0.02, kalman_p0=2.0))
    assert controller.estimator.get_state() == {"mean": [0.0, 0.0, 0.0],
                                                "covariance": (2.0 * np.eye(3)).tolist()}
    close_the_loop(controller, j, lambda c: c.phase == "settled")
    level = controller.state.settled_level
    controller.seek()
    assert controller.state.eta == level  # the high-pass restarts there too, as in scheme-2
    restarted = controller.estimator.get_state()
    assert restarted["mean"] == [0.0, 0.0, level]
    assert restarted["covariance"] == (2.0 * np.eye(3)).tolist()
    assert controller.state.gradient_estimate == 0.0
    close_the_loop(controller, j, after_samples(controller.state.samples + 1))
    controller.seek()  # now seeking: no settled level
    assert controller.estimator.get_state()["mean"] == [0.0, 0.0, 0.0]


@pytest.mark.parametrize("dt", [0.1, 1.0])
def test_new_kalman_noise_densities_apply_from_the_next_sample_with_the_estimate_kept(dt):
    """Whatever the sample interval was (1 s included, as in the reference bags), the next
    one is discretized with the new densities."""
    j = example_objective(1)
    live = make_controller(shipped_config("scheme1"))
    close_the_loop(live, j, after_samples(500), dt)
    estimate = live.estimator.get_state()
    changed = shipped_config("scheme1", kalman_q=[0.1, 0.1, 0.001], kalman_r=0.05)
    reference = make_controller(changed)  # the new densities from the start, same state
    reference.set_state(live.get_state())
    live.reconfigure(changed)
    assert live.estimator.get_state() == estimate
    for k in range(500, 600):
        y = j(live.state.theta)
        assert live.step(dt * k, y) == reference.step(dt * k, y)
        assert live.state.gradient_estimate == reference.state.gradient_estimate
