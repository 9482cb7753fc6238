"""The supervisor's own rules (core/supervisor.py), on hand-fed samples: the probe's fit
against an independent least-squares fit, the settled baseline and level, the drop bounds,
when probes start, and the parameters' checks.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from esc_ros.core import ConfigError, EscConfig, EscState
from esc_ros.core.axes import BATCH, SCALAR
from esc_ros.core.equations import drop_threshold
from esc_ros.core.supervisor import Supervisor
from esc_ros.params import node_params, shipped_params_file

PROBE_FIT = {"probe_interval": 10.0, "probe_amplitude": 0.2, "probe_periods": 2}


def _supervised(omega, **overrides) -> EscConfig:
    """A settling scheme-2 configuration for the supervisor's own tests (its gains matter
    only through omega, the dither whose period sets the windows)."""
    return EscConfig(**{"scheme": "scheme2", "omega": omega, "k": 0.1, "decay_rate": 0.1,
                        "omega_h": 1.0, "omega_l": 0.3, "a0": 1.0, "settle_amplitude": 0.1,
                        **overrides})


@pytest.mark.parametrize("omegas", [(0.7,), (0.7, 1.1)], ids=["one axis", "two axes"])
@pytest.mark.parametrize("harmonic", [0.04, 0.0], ids=["a gradient", "noise alone"])
def test_probe_statistic_matches_an_independent_least_squares_fit(omegas, harmonic):
    """The Wald statistic from the running sums equals the one from numpy's lstsq, with a
    gradient in y and with noise alone."""
    omega = omegas if len(omegas) > 1 else omegas[0]
    config = _supervised(omega, **PROBE_FIT)
    supervisor = Supervisor(config)
    rng = np.random.default_rng(2)
    t = np.sort(rng.uniform(0.0, 17.0, 300))
    y = 3.0 + harmonic * np.sin(0.7 * t - 0.4) + rng.normal(0.0, 0.05, t.size)
    design = np.column_stack([np.ones_like(t)] + [f(w * t) for w in omegas
                                                   for f in (np.sin, np.cos)])
    state = EscState(theta_hat=0.0, amplitude=0.0, eta=0.0, xi=0.0, theta=0.0)
    state.probe_sums = [0.0] * (design.shape[1] * (design.shape[1] + 1) + 1)
    for tau, value in zip(t, y, strict=True):
        supervisor._probe_step(state, float(tau), float(value))  # probe_start 0: tau = t
    statistic, gradient = supervisor.probe_result(state.probe_sums)
    beta, residual, *_ = np.linalg.lstsq(design, y, rcond=None)
    variance = residual[0] / (t.size - design.shape[1])
    covariance = variance * np.linalg.inv(design.T @ design)[1:, 1:]
    expected = math.sqrt(beta[1:] @ np.linalg.solve(covariance, beta[1:]))
    assert statistic == pytest.approx(expected, rel=1e-9)
    assert gradient == pytest.approx(np.linalg.norm(beta[1:]) / 0.2, rel=1e-9)
    if harmonic:
        assert expected > 5.0
    elif len(omegas) == 1:
        assert expected < 1.0  # the range where a wrong floor under the statistic shows


def test_a_probe_too_short_or_degenerate_for_a_fit_says_nothing_was_found():
    """Fewer samples than the fit needs, or all at one phase (a singular fit): statistic and
    gradient 0, so no search starts on them. An exact fit: an infinite statistic if there is
    a harmonic at all. One axis: m = 3 regressors (1, sin, cos)."""
    config = _supervised(0.7, **PROBE_FIT)
    supervisor = Supervisor(config)
    rng = np.random.default_rng(4)

    def result(taus):
        state = EscState(theta_hat=0.0, amplitude=0.0, eta=0.0, xi=0.0, theta=0.0)
        state.probe_sums = [0.0] * 13
        for tau in taus:
            supervisor._probe_step(state, float(tau), 3.0 + rng.normal(0.0, 0.05))
        return supervisor.probe_result(state.probe_sums)

    assert result([0.1, 0.9, 2.0]) == (0.0, 0.0)  # n = m: no residual left to judge by
    statistic, gradient = result([0.1, 0.9, 2.0, 3.1])  # n = m + 1: one degree of freedom
    assert statistic > 0.0 and gradient > 0.0
    assert result([0.0] * 8) == (0.0, 0.0)  # one phase only: sin and cos not told apart
    # sums of an exact fit y = 3 + 1 sin (gram diag(10, 5, 5)), and of y = 3 exactly
    gram = np.diag([10.0, 5.0, 5.0]).ravel().tolist()
    assert supervisor.probe_result([*gram, 30.0, 5.0, 0.0, 95.0]) == (math.inf, 5.0)
    assert supervisor.probe_result([*gram, 30.0, 0.0, 0.0, 90.0]) == (0.0, 0.0)


def _probe(omegas: tuple[float, ...], y):
    """A probe of 2 periods of the slowest dither, sampled every 0.05 s, fed y(tau) + noise;
    (state, [(tau, what the step returned)]), the last sample the first at its end."""
    config = _supervised(omegas if len(omegas) > 1 else omegas[0], **PROBE_FIT)
    supervisor = Supervisor(config)
    state = EscState(theta_hat=0.0, amplitude=0.0, eta=0.0, xi=0.0, theta=0.0, phase="probing")
    state.probe_sums = [0.0] * ((2 * len(omegas) + 1) * (2 * len(omegas) + 2) + 1)
    rng = np.random.default_rng(2)
    length = 2 * 2 * math.pi / min(omegas)
    steps = []
    for tau in np.arange(0.0, length + 0.05, 0.05):
        steps.append((tau, supervisor._probe_step(state, tau, y(tau) + rng.normal(0.0, 0.05))))
        if tau >= length:
            break
    return state, steps


@pytest.mark.parametrize("omegas", [(0.7,), (0.7, 1.1)], ids=["one axis", "two axes"])
def test_a_probe_dithers_each_axis_then_starts_a_search_only_on_a_gradient(omegas):
    """While it lasts, each axis gets its own probe dither; at its end a clear harmonic in y
    starts a search (trigger "probe"), noise alone goes back to settled until the next."""
    state, steps = _probe(omegas, lambda tau: 3.0 + 0.04 * math.sin(0.7 * tau))
    *during, (end, result) = steps
    for tau, offset in during:
        expected = 0.2 * np.sin(np.array(omegas) * tau)
        np.testing.assert_allclose(offset, expected if len(omegas) > 1 else expected[0],
                                   atol=1e-12)
    assert result is None  # a new search starts
    assert state.last_trigger == "probe" and state.probe_statistic > 5.0
    quiet, steps = _probe(omegas, lambda tau: 3.0)
    assert steps[-1][1] == 0.0 and quiet.phase == "settled" and quiet.last_trigger == ""
    assert quiet.next_probe_at == pytest.approx(end + 10.0)
    assert quiet.probe_statistic < 5.0


def _settled_at_100(**overrides):
    """A supervisor with a 10 s level window (baseline 3 windows = 30 s) and a state that
    settled at t = 100 s with y = 10."""
    config = _supervised(0.1, reseek_drop=0.05, level_window=10.0, **overrides)
    supervisor = Supervisor(config)
    state = EscState(theta_hat=0.0, amplitude=0.0, eta=0.0, xi=0.0, theta=0.0)
    supervisor.settle(state, 100.0, 10.0)
    return supervisor, state


def test_the_settled_level_is_the_baseline_mean_then_a_lag_and_a_drop_ends_the_hold():
    """Baseline: every sample with t - 100 < 30 s is averaged (the settling one included);
    its mean and sample standard deviation (numpy's, ddof 1) are the level and noise from
    then on. After it, the level is a first-order lag, x += (1 - e^(-dt/10)) (y - x), and a
    level 0.3 below its best starts a search once 0.3 (1 - e^(-k/10)) > 0.05: at the second
    sample (k > 10 ln(6/5) = 1.82), with the trigger "drop"."""
    supervisor, state = _settled_at_100()
    assert state.amplitude == 0.0  # the dither stops
    baseline = [10.0] + [10.0 + 0.1 * (-1) ** k for k in range(1, 30)]  # t = 100 ... 129
    for k in range(1, 30):
        assert supervisor.settled_step(state, 100.0 + k, 1.0, baseline[k]) == 0.0
    assert state.level_samples == 30
    assert state.settled_level == pytest.approx(np.mean(baseline), rel=1e-14)
    mean = np.mean(baseline)
    assert supervisor.settled_step(state, 130.0, 1.0, mean + 1.0) == 0.0  # the baseline is over
    assert state.level_samples == 0
    assert state.noise_std == pytest.approx(np.std(baseline, ddof=1), rel=1e-12)
    assert state.settled_level == pytest.approx(mean - math.expm1(-0.1) * 1.0, rel=1e-14)
    best = state.best_level = state.settled_level
    assert supervisor.settled_step(state, 131.0, 1.0, best - 0.3) == 0.0
    assert supervisor.settled_step(state, 132.0, 1.0, best - 0.3) is None
    assert state.last_trigger == "drop"


@pytest.mark.parametrize(("later", "noise"), [([], 0.0), ([(101.0, 10.6)], 0.6 / math.sqrt(2))])
def test_a_baseline_of_one_or_two_samples_has_the_noise_they_show(later, noise):
    """Samples 30 s apart (a slow plant): the settling sample alone has no spread; with one
    more, the sample standard deviation of two values a, b is |a - b| / sqrt(2)."""
    supervisor, state = _settled_at_100()
    for t, y in later:
        supervisor.settled_step(state, t, t - 100.0, y)
    supervisor.settled_step(state, 130.0, 29.0, 10.0)
    assert state.noise_std == pytest.approx(noise, rel=1e-12)


def test_several_axes_settle_with_every_amplitude_at_zero():
    config = _supervised((0.5, 0.7), omega_l=0.1)  # below the dither spacing 0.2
    state = EscState(theta_hat=np.zeros(2), amplitude=np.full(2, 0.05), eta=0.0,
                     xi=np.zeros(2), theta=np.zeros(2))
    Supervisor(config).settle(state, 100.0, 10.0)
    assert isinstance(state.amplitude, np.ndarray) and state.amplitude.tolist() == [0.0, 0.0]


@pytest.mark.parametrize(("interval", "first_probe"), [(50.0, 150.0), (10.0, 130.0)])
def test_the_first_probe_waits_for_the_baseline(interval, first_probe):
    """next probe at settled_at + max(probe_interval, the 30 s baseline)."""
    supervisor, state = _settled_at_100(probe_interval=interval, probe_amplitude=0.1)
    assert state.next_probe_at == first_probe


def test_a_probe_starts_at_its_time_with_empty_sums():
    """next probe at settled_at + max(probe_interval, the 30 s baseline) = 150 s."""
    supervisor, state = _settled_at_100(probe_interval=50.0, probe_amplitude=0.1)
    for t in range(101, 150):
        supervisor.settled_step(state, float(t), 1.0, 10.0)
    assert state.phase == "settled"
    supervisor.settled_step(state, 150.0, 1.0, 10.0)
    assert state.phase == "probing" and state.probe_start == 150.0
    assert state.probe_sums == [0.0] * (3 * 4 + 1)


def test_the_noise_relative_drop_bound_applies_to_held_samples():
    """reseek_sigmas 4 with the baseline's noise 0.5: after a 10 s window and 1 s samples
    (alpha = 1 - e^(-0.1)) the bound is 4 x 0.5 sqrt(alpha / (2 - alpha)) = 0.458, above
    reseek_drop: a level 0.3 down holds, one 1.0 down does not (1.0 x alpha = 0.095 at the
    first sample is below, so it takes several)."""
    supervisor, state = _settled_at_100(reseek_sigmas=4.0)
    for k in range(1, 30):
        supervisor.settled_step(state, 100.0 + k, 1.0, 10.0 + 0.5 * (-1) ** k)
    supervisor.settled_step(state, 130.0, 1.0, state.settled_level)
    alpha = -math.expm1(-0.1)
    bound = 4.0 * state.noise_std * math.sqrt(alpha / (2.0 - alpha))
    assert bound > 0.3
    best = state.best_level
    for k in range(1, 200):
        assert supervisor.settled_step(state, 130.0 + k, 1.0, best - 0.3) == 0.0
    taken = next(k for k in range(1, 200)
                 if supervisor.settled_step(state, 330.0 + k, 1.0, best - 1.0) is None)
    level_after = best - 0.3 + (-0.7) * (1 - math.exp(-taken / 10.0))  # lag from best - 0.3
    assert best - level_after > bound  # and one sample earlier it was not
    assert best - (best - 0.3 - 0.7 * (1 - math.exp(-(taken - 1) / 10.0))) <= bound


def test_the_noise_relative_drop_bound_is_the_settled_level_filters_own_spread():
    """reseek_sigmas: the drop must exceed that many standard deviations of the level
    estimate, a first-order lag (time constant level_window) of the output noise: measured
    here on 200 000 samples of white noise through that lag, independent of the formula."""
    dt = 0.1
    rng = np.random.default_rng(5)
    noise = rng.normal(0.0, 0.5, 200_000)
    alpha = 1.0 - math.exp(-dt / 0.5)
    level, levels = 0.0, np.empty(noise.size)
    for i, value in enumerate(noise):
        level += alpha * (value - level)
        levels[i] = level
    spread = float(np.std(levels[10_000:]))
    # (the settled rule's threshold, of one loop or of a batch: equations.py)
    assert drop_threshold(SCALAR, 0.5, alpha, 0.01, 4.0) == pytest.approx(4.0 * spread,
                                                                          rel=0.03)
    batch = drop_threshold(BATCH, np.array([0.5, 0.001, 0.5]), alpha, np.full(3, 0.01),
                           np.array([4.0, 4.0, 0.0]))
    assert batch[0] == pytest.approx(4.0 * spread, rel=0.03)
    # quieter than the fixed drop, or no reseek_sigmas: the fixed drop holds
    assert drop_threshold(SCALAR, 0.001, alpha, 0.01, 4.0) == 0.01 == batch[1] == batch[2]
    assert drop_threshold(SCALAR, 0.5, alpha, 0.01, 0.0) == 0.01


@pytest.mark.parametrize(("overrides", "message"), [
    ({"scheme": "classical", "settle_amplitude": 0.1}, "'settle_amplitude' = 0.1 is out of "
                                                       "range: must be 0 for scheme classical"),
    ({"settle_amplitude": 1.0}, "must be < a0 = 1.0"),
    ({"settle_amplitude": 0.1, "reseek_amplitude": 0.05}, "'reseek_amplitude' = 0.05 is out"),
    ({"settle_amplitude": -0.1}, "'settle_amplitude' = -0.1 is out of range: must be >= 0"),
    ({"probe_interval": 100.0}, "'probe_amplitude' = 0.0 is out of range: must be > 0 when"),
    ({"probe_periods": 2.5}, "'probe_periods' = 2.5 is out of range: must be an integer"),
    ({"probe_threshold": 0.0}, "'probe_threshold' = 0.0 is out of range: must be > 0"),
    ({"setle_amplitude": 0.1}, "did you mean 'settle_amplitude'"),
])
def test_supervisor_parameters_are_validated(overrides, message):
    params = {**node_params(shipped_params_file(1, "scheme2"), "controller"), **overrides}
    if params["scheme"] == "classical":
        params.pop("lambda_prime")
        params.pop("gamma")
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        EscConfig.from_params(params)


def test_a_collapse_while_the_settled_level_is_measured_starts_a_search_at_once():
    """During the baseline (30 s here) nothing smooths the level yet, so only a sample that
    no noise explains counts: after 10 baseline samples, one more than reseek_drop and more
    than 10 of their standard deviations below their mean starts a search (trigger "drop");
    one 9 standard deviations below is a baseline sample like the others, and before 10
    samples nothing is judged."""
    rng = np.random.default_rng(4)
    noise = [10.0 + 0.1 * v for v in rng.standard_normal(12)]
    supervisor, state = _settled_at_100()
    for k, y in enumerate(noise[:8], start=1):  # 9 samples with the settling one
        supervisor.settled_step(state, 100.0 + k, 1.0, y)
    assert supervisor.settled_step(state, 109.0, 1.0, 0.0) == 0.0  # too few to judge
    supervisor, state = _settled_at_100()
    for k, y in enumerate(noise, start=1):
        assert supervisor.settled_step(state, 100.0 + k, 1.0, y) == 0.0
    values = [10.0, *noise]
    mean, std = float(np.mean(values)), float(np.std(values, ddof=1))
    assert supervisor.settled_step(state, 113.0, 1.0, mean - 9.0 * std) == 0.0
    assert state.level_samples == 14 and state.last_trigger == ""
    values.append(mean - 9.0 * std)
    mean, std = float(np.mean(values)), float(np.std(values, ddof=1))
    assert supervisor.settled_step(state, 114.0, 1.0, mean - 10.5 * std) is None
    assert state.last_trigger == "drop"
