"""theta's limits on the core controller: theta_min / theta_max and the slew rate bound every
theta sent, theta_hat stays within them, and anti-windup stops exactly the increments into a
clamped limit (one axis and several)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import PAPER, after_samples, close_the_loop, example1_run, shipped_config

from esc_ros.core import ConfigError, EscConfig, make_controller
from plant_sim import example_objective


@pytest.mark.parametrize("scheme", ["scheme1", "scheme2", "tan"])
def test_while_clamped_theta_hat_never_moves_into_the_limit_and_a_does_not_decay(scheme):
    """Mutations: anti-windup off (``_unwound`` passes the increment through); the amplitude
    decays while clamped."""
    trace = example1_run(make_controller(shipped_config(scheme, theta_max=0.5)), 6000.0)
    above = trace["windup"][:-1] > 0  # the step before was clamped from above
    assert above.sum() > 100  # the limit is really hit
    step = np.diff(trace["theta_hat"])
    assert np.all(step[above] <= 0.0)  # never further into the limit
    assert np.all(np.diff(trace["amplitude"])[above] == 0.0)  # no decay while clamped
    assert trace["theta"].max() <= 0.5


def test_theta_min_bounds_theta_and_theta_hat_from_below():
    """Mutation: theta_min ignored. theta* = 0.876 is below theta_min = 1.2."""
    trace = example1_run(make_controller(shipped_config(theta_min=1.2, theta_hat0=2.0)), 4000.0)
    assert trace["theta"].min() >= 1.2
    assert trace["theta_hat"].min() >= 1.2
    below = trace["windup"][:-1] < 0
    assert below.sum() > 100 and np.all(np.diff(trace["theta_hat"])[below] >= 0.0)


def test_theta_never_exceeds_theta_max_and_theta_hat_does_not_wind_up():
    theta_max = 0.5  # below theta* = 0.87577: the optimum is out of reach
    controller = make_controller(shipped_config(theta_max=theta_max))
    trace = example1_run(controller, 6000.0)
    theta, theta_hat = trace["theta"], trace["theta_hat"]
    assert theta.max() <= theta_max
    # Without anti-windup theta_hat would integrate towards theta* and beyond the limit.
    assert theta_hat.max() < theta_max + 0.05
    unlimited = example1_run(make_controller(shipped_config()), 6000.0)
    assert unlimited["theta_hat"][-1] == pytest.approx(PAPER[1]["theta_star"], rel=0.01)


def test_slew_rate_bounds_every_step():
    controller = make_controller(shipped_config(slew_rate=0.01))
    trace = example1_run(controller, 500.0)
    t, theta = trace["t"], trace["theta"]
    assert np.max(np.abs(np.diff(theta)) / np.diff(t)) <= 0.01 + 1e-12
    steps = np.diff(theta)
    assert steps.min() < 0.0 < steps.max()  # it follows the dither down and up, only slower
    # a limit no step reaches (theta moves at most ~1/s here) changes nothing
    unlimited = example1_run(make_controller(shipped_config()), 500.0)["theta"]
    assert np.max(np.abs(np.diff(unlimited)) / 0.1) < 5.0
    loose = example1_run(make_controller(shipped_config(slew_rate=5.0)), 500.0)["theta"]
    np.testing.assert_array_equal(loose, unlimited)


def test_a_hold_sends_theta_hat_within_the_limits_and_so_nothing_is_clamped():
    """Held, theta = theta_hat (within the limits): no dither pushes into a limit, so the
    anti-windup memory of the last clamped sample is cleared with it."""
    controller = make_controller(shipped_config(theta_max=0.5))
    j = example_objective(1)
    close_the_loop(controller, j, lambda c: c.state.windup == 1)  # clamped at theta_max
    assert controller.hold() == min(controller.state.theta_hat, 0.5)
    assert controller.get_state()["windup"] == 0


@pytest.mark.parametrize("xi", [1.0, -1.0], ids=["into the limit", "away from it"])
def test_anti_windup_stops_only_the_increments_into_a_clamped_limit(xi):
    """The last theta was clamped at theta_max (windup +1): an increment of theta_hat towards
    the limit is dropped, one away from it (xi < 0: the gradient says go down) is not, and
    the amplitude does not decay while clamped."""
    controller = make_controller(shipped_config(theta_max=0.5))
    close_the_loop(controller, example_objective(1), after_samples(10))
    s = controller.state
    s.windup, s.xi = 1, xi
    theta_hat, amplitude = s.theta_hat, s.amplitude
    controller.step(s.t_last + 0.1, 10.0)
    if xi > 0:
        assert s.theta_hat == theta_hat
    else:
        assert s.theta_hat < theta_hat
    assert s.amplitude == amplitude


def _two_axes(**limits) -> EscConfig:
    return EscConfig(scheme="scheme2", omega=(0.5, 0.7), k=0.1, omega_h=0.05, omega_l=0.05,
                     decay_rate=0.01, a0=0.2, **limits)


def test_anti_windup_of_several_axes_acts_on_the_clamped_axis_alone():
    """Axis 1 clamped from above, axis 2 free, both integrating upwards: axis 1's theta_hat
    and amplitude are held, axis 2's move on (its amplitude decays)."""
    controller = make_controller(_two_axes(theta_max=(0.1, math.inf)))
    for k in range(10):
        controller.step(0.1 * k, 1.0)
    s = controller.state
    s.windup, s.xi = np.array([1, 0]), np.array([1.0, 1.0])
    theta_hat, amplitude = s.theta_hat.copy(), s.amplitude.copy()
    controller.step(s.t_last + 0.1, 1.0)
    assert s.theta_hat[0] == theta_hat[0] and s.theta_hat[1] > theta_hat[1]
    assert s.amplitude[0] == amplitude[0] and s.amplitude[1] < amplitude[1]


def test_limits_are_validated():

    with pytest.raises(ConfigError, match="'theta_max' = 0.0 is out of range: must be > "
                                          "theta_min = 1.0"):
        shipped_config(theta_min=1.0, theta_max=0.0)
    with pytest.raises(ConfigError, match="'slew_rate' = 0.0"):
        shipped_config(slew_rate=0.0)
    with pytest.raises(ConfigError, match="'theta_min' = nan"):
        shipped_config(theta_min=math.nan)


def test_a_fresh_controller_is_unclamped_with_a_value_per_axis():
    """Before any sample: nothing clamped (diagnostics say so), and with two axes every
    per-axis signal, the gradient estimate included, is an array of two."""
    one = make_controller(shipped_config(theta_max=0.5))
    assert one.state.windup == 0 and not one.clamped
    two = make_controller(_two_axes(theta_max=(1.0, 1.0)))
    assert two.state.windup.tolist() == [0, 0] and not two.clamped
    assert np.isnan(two.signals.gradient_estimate).tolist() == [True, True]
