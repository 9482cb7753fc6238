"""The core controller between samples: a hold and its bumpless resume, a live gain change,
reset, a rejected sample, and the config a scheme takes."""

from __future__ import annotations

import math

import pytest
from conftest import after_samples, close_the_loop, shipped_config

from esc_ros.core import SampleRejected, make_controller
from plant_sim import example_objective


def test_hold_stops_the_dither_and_resume_is_bumpless():
    controller = make_controller(shipped_config())
    j = example_objective(1)
    close_the_loop(controller, j, after_samples(3000))
    frozen = controller.get_state()
    held = controller.hold()
    assert held == frozen["theta_hat"]
    theta = controller.step(300.0 + 20.0, j(held))  # after 20 s without samples
    assert theta == pytest.approx(frozen["theta_hat"], abs=1e-12)  # dither restarts at 0
    assert controller.state.amplitude == frozen["amplitude"]  # nothing decayed in the gap
    following = controller.step(320.1, j(theta))
    assert abs(following - theta) < 0.02  # leaves theta_hat smoothly


def test_live_gain_change_does_not_move_theta():
    controller = make_controller(shipped_config())
    j = example_objective(1)
    close_the_loop(controller, j, after_samples(1000))
    before = controller.state.theta
    controller.reconfigure(shipped_config(k_prime=30.0, lambda_prime=2.0))
    assert controller.state.theta == before
    assert controller.config.k == pytest.approx(0.1 * 0.02 * 30.0)
    with pytest.raises(ValueError, match="'omega' cannot change"):
        controller.reconfigure(shipped_config(omega=0.2))


@pytest.mark.parametrize("scheme", ["scheme1", "scheme2", "tan"])
@pytest.mark.parametrize("keep_theta_hat", [False, True])
def test_reset_starts_the_search_again_as_a_new_controller_would(scheme, keep_theta_hat):
    """``~/reset``: every state a fresh controller has (scheme-1's Kalman estimate too), with
    time going on from where it was, and theta_hat kept only when asked for."""
    j = example_objective(1)
    controller = make_controller(shipped_config(scheme))
    close_the_loop(controller, j, after_samples(3000))
    t_last, theta_hat = controller.state.t_last, controller.state.theta_hat
    if keep_theta_hat:
        controller.reset(keep_theta_hat=True)
    else:
        controller.reset()  # ~/reset's default: theta_hat goes back too
    fresh = make_controller(shipped_config(scheme, **({"theta_hat0": theta_hat}
                                               if keep_theta_hat else {})))
    assert controller.get_state() == {**fresh.get_state(), "t_last": t_last}
    with pytest.raises(SampleRejected):  # time still only goes forward
        controller.step(t_last, 10.0)
    for k in range(1, 200):  # the same sample intervals (to rounding: other clock values)
        y = j(fresh.state.theta)
        assert controller.step(t_last + 0.1 * k, y) == pytest.approx(fresh.step(0.1 * k, y),
                                                                     abs=1e-12)


def test_a_rejected_sample_says_what_was_wrong_with_it():
    controller = make_controller(shipped_config())
    with pytest.raises(SampleRejected, match=r"^sample \(t=0\.0, y=nan\) is not finite$"):
        controller.step(0.0, math.nan)
    controller.step(1.0, 10.0)
    with pytest.raises(SampleRejected, match=r"^sample time t=1\.0 does not advance past the "
                                             r"previous 1\.0$"):
        controller.step(1.0, 10.0)


def test_a_scheme_class_refuses_another_schemes_config():
    from esc_ros.core.scheme2 import Scheme2

    with pytest.raises(ValueError, match="^Scheme2 needs scheme 'scheme2'$"):
        Scheme2(shipped_config("scheme1"))
