"""Noisy and changing plants: settle, hold, seek again (core/supervisor.py), offline.

The targets are the paper's theta* = 0.87577 moved by the plant's own shift (a number we set),
never values from the code under test. Noise is seeded, so every number here is reproducible.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import PAPER, after_samples, close_the_loop, simulate

from esc_ros.core import ConfigError, EscConfig, EscState, make_controller
from esc_ros.core.checkpoint import load_checkpoint, save_checkpoint
from esc_ros.core.supervisor import Supervisor
from esc_ros.params import node_params, shipped_params_file
from plant_sim import (
    ExamplePlant,
    PlantChange,
    PolynomialObjective,
    StaticMapPlant,
    example_objective,
)

THETA_STAR = PAPER[1]["theta_star"]
PERIOD = 2 * math.pi / 0.1  # Example-1's dither period
NOISY = {"noise_std": 0.05, "seed": 3}  # 0.5 % of J* = 10.41
SETTLE = {"settle_amplitude": 0.02, "reseek_drop": 0.05}
PROBE = {"probe_interval": 1000.0, "probe_amplitude": 0.05}


PROBE_FIT = {"probe_interval": 10.0, "probe_amplitude": 0.2, "probe_periods": 2}


def _supervised(omega, **overrides) -> EscConfig:
    """A settling scheme-2 configuration for the supervisor's own tests (its gains matter
    only through omega, the dither whose period sets the windows)."""
    return EscConfig(**{"scheme": "scheme2", "omega": omega, "k": 0.1, "decay_rate": 0.1,
                        "omega_h": 1.0, "omega_l": 0.3, "a0": 1.0, "settle_amplitude": 0.1,
                        **overrides})


def _error(run, target=THETA_STAR) -> np.ndarray:
    return np.abs(run.theta_hat - target) / abs(target)


def _starts_of_new_searches(run) -> np.ndarray:
    """Times at which the phase goes from settled/probing back to seeking."""
    return run.t[1:][np.diff(run.seeking) > 0]


def _first_settle(run) -> float:
    return float(run.t[np.argmax(run.seeking == 0)])


@pytest.mark.parametrize(("scheme", "dt"), [("scheme2", 0.1), ("scheme1", 0.2)])
def test_settling_stops_the_random_walk_of_a_decayed_search(scheme, dt):
    settled = simulate(1, scheme, 40000.0, dt, controller_overrides=SETTLE,
                       plant_overrides=NOISY)
    start = _first_settle(settled)
    assert 2000.0 < start < 10000.0
    after = settled.t >= start
    assert _error(settled)[after].max() < 0.005
    assert len(_starts_of_new_searches(settled)) == 0  # no false re-seek in 36 000 s of noise
    held = after & (settled.t > start + 1.0)
    assert np.all(settled.theta[held] == settled.theta_hat[held])  # no dither while held
    assert np.all(settled.amplitude[held] == 0.0)
    # The paper's law on the same plant and noise: theta_hat leaves the band.
    paper = simulate(1, scheme, 40000.0, dt, plant_overrides=NOISY)
    assert _error(paper)[paper.t >= start].max() > 0.01


def test_a_moved_optimum_is_found_again_once():
    run = simulate(1, "scheme2", 32000.0, controller_overrides=SETTLE,
                   plant_overrides={**NOISY, "shift_at": 20000.0, "shift": 0.3})
    new_star = THETA_STAR + 0.3
    starts = _starts_of_new_searches(run)
    assert len(starts) == 1
    assert 20000.0 <= starts[0] <= 20000.0 + 3 * PERIOD
    before = run.t < 30000.0
    back = run.t[before & (_error(run, new_star) < 0.01)]
    assert len(back) and back[0] < 30000.0
    # settled again before 30 000 s, and holds within 1 % of the new optimum to the end
    settled_again = run.t[(run.t > starts[0]) & (run.seeking == 0)]
    assert settled_again[0] < 30000.0
    assert _error(run, new_star)[run.t >= settled_again[0]].max() < 0.01


def test_a_probe_finds_a_move_that_raised_the_output():
    shifted = {**NOISY, "shift_at": 20000.0, "shift": 0.3, "shift_offset": 0.5}
    # y at the old optimum rises, so a drop detector has nothing to see (independent check)
    j = example_objective(1)
    assert j(THETA_STAR - 0.3) + 0.5 > j(THETA_STAR) + 0.3
    drop_only = simulate(1, "scheme2", 30000.0, controller_overrides=SETTLE,
                         plant_overrides=shifted)
    assert len(_starts_of_new_searches(drop_only)) == 0
    assert _error(drop_only, THETA_STAR + 0.3)[-1] > 0.2  # left at the old optimum
    probing = simulate(1, "scheme2", 30000.0, controller_overrides={**SETTLE, **PROBE},
                       plant_overrides=shifted)
    starts = _starts_of_new_searches(probing)
    assert len(starts) == 1 and 20000.0 < starts[0] <= 20000.0 + PROBE["probe_interval"] + \
        3 * PERIOD
    assert _error(probing, THETA_STAR + 0.3)[-1] < 0.01


def test_probes_without_a_move_never_start_a_search():
    run = simulate(1, "scheme2", 30000.0, controller_overrides={**SETTLE, **PROBE},
                   plant_overrides=NOISY)
    assert len(_starts_of_new_searches(run)) == 0
    probing = (run.seeking == 0) & (run.theta != run.theta_hat)
    # a probe is a dither of probe_amplitude, about probe_periods long every probe_interval
    held = run.seeking == 0
    assert np.abs(run.theta - run.theta_hat)[held].max() == pytest.approx(0.05, rel=1e-3)
    assert probing[held].mean() == pytest.approx(3 * PERIOD / (1000.0 + 3 * PERIOD), rel=0.15)
    assert _error(run)[run.t >= _first_settle(run)].max() < 0.005


def test_a_drifting_optimum_is_tracked_with_bounded_error(capsys):
    drift = {**NOISY, "drift_rate": 1e-5, "drift_start": 5000.0}  # 0.35 over the run
    target = THETA_STAR + np.clip(np.arange(0.0, 40000.01, 0.1) - 5000.0, 0.0, None) * 1e-5
    tracking = simulate(1, "scheme2", 40000.0, plant_overrides=drift, controller_overrides={
        **SETTLE, **PROBE, "reseek_amplitude": 0.2})
    paper = simulate(1, "scheme2", 40000.0, plant_overrides=drift)
    late = tracking.t > 5000.0
    tracking_error = _error(tracking, target)[late]
    paper_error = _error(paper, target)[late]
    reseeks = len(_starts_of_new_searches(tracking))
    with capsys.disabled():
        print(f"\ndrift 1e-5/s: mean error {100 * tracking_error.mean():.2f} % with "
              f"{reseeks} new searches, {100 * paper_error.mean():.2f} % with the paper's law")
    assert tracking_error.mean() < 0.03 and tracking_error.max() < 0.08
    assert reseeks >= 2
    assert paper_error.mean() > 0.1


def test_static_map_plant_with_lag_settles_and_holds():
    """The issue's second measurement: a lagged static map with 2 % noise at 100 Hz."""
    params = {"scheme": "scheme2", "omega": 10.0, "k": 2.0, "omega_h": 2.0, "omega_l": 2.0,
              "decay_rate": 0.02, "gamma": 2.0, "a0": 0.3, "theta_hat0": 0.0}
    # J(z) = 1 - (z - 1)^2: optimum 1, peak 1; noise 2 % of the peak
    polynomial = (0.0, 2.0, -1.0)
    results = {}
    for label, extra in (("paper", {}), ("settle", {"settle_amplitude": 0.01,
                                                    "reseek_drop": 0.2})):
        controller = make_controller(EscConfig.from_params({**params, **extra}))
        plant = StaticMapPlant(PolynomialObjective(polynomial), lag_tau=0.05, noise_std=0.02,
                               seed=4)
        theta_hats = []
        output = plant.output()
        for k in range(100 * 600):
            theta = controller.step(k * 0.01, output.y)
            output = plant.step(theta, 0.01)
            theta_hats.append(controller.state.theta_hat)
        results[label] = (np.array(theta_hats), controller)
    settle_hat, settle_controller = results["settle"]
    assert settle_controller.phase == "settled"
    assert abs(settle_hat[-1] - 1.0) < 0.05
    tail = settle_hat[-10000:]
    assert np.ptp(tail) == 0.0  # held: no random walk over the last 100 s
    paper_hat = results["paper"][0]
    assert np.ptp(paper_hat[-10000:]) > 0.01  # still wandering
    assert abs(paper_hat[-1] - 1.0) > 0.05


def test_checkpoint_resumes_in_the_same_phase(tmp_path):
    config = EscConfig.from_params({**node_params(shipped_params_file(1, "scheme2"),
                                                  "controller"), **SETTLE, **PROBE})
    j = example_objective(1)
    rng = np.random.default_rng(1)
    controller = make_controller(config)
    close_the_loop(controller, lambda theta: j(theta) + rng.normal(0.0, 0.05),
                   lambda c: c.phase == "settled" and not c.state.level_samples)
    path = tmp_path / "state.json"
    save_checkpoint(path, controller)
    restored = make_controller(config)
    load_checkpoint(path, restored)
    assert restored.phase == "settled"
    for name in ("level", "best_level", "noise_std", "settled_at", "next_probe_at"):
        assert getattr(restored.state, name) == getattr(controller.state, name), name
    controller.hold()  # what a restore does: the next sample is taken as after a gap
    for k in range(controller.state.samples, controller.state.samples + 20000):
        y = j(controller.state.theta) + rng.normal(0.0, 0.05)
        assert restored.step(0.1 * k, y) == controller.step(0.1 * k, y)
    assert json.dumps(restored.get_state()) == json.dumps(controller.get_state())  # NaN too


def _example1_run(until, **overrides):
    """Example-1's scheme-2 controller (with ``overrides``) on J itself, a sample every 0.1 s
    (the k-th at 0.1 k), until ``until(controller)``."""
    controller = make_controller(EscConfig.from_params({
        **node_params(shipped_params_file(1, "scheme2"), "controller"), **overrides}))
    return close_the_loop(controller, example_objective(1), until)


def _settled(controller) -> bool:
    return controller.phase == "settled"


def test_manual_seek_restarts_the_dither_bumplessly():
    controller = _example1_run(_settled, **SETTLE, reseek_amplitude=0.3)
    j = example_objective(1)
    k = controller.state.samples
    theta_hat, level = controller.state.theta_hat, controller.state.level
    controller.seek()
    assert controller.phase == "seeking" and controller.state.amplitude == 0.3
    assert controller.status.last_trigger == "manual"  # /diagnostics: "seeking (manual)"
    # the filters restart at the settled level: y - eta begins as noise, not as J itself
    assert controller.state.eta == level and controller.state.xi == 0.0
    first = controller.step(0.1 * k, j(theta_hat))
    assert first == theta_hat  # the dither restarts at phase 0
    thetas = [controller.step(0.1 * (k + n), j(theta_hat)) for n in range(1, 400)]
    assert max(thetas) - theta_hat == pytest.approx(0.3, rel=0.02)
    assert np.max(np.abs(np.diff([first, *thetas]))) < 0.3 * 0.1 * 0.1 * 1.01  # a w dt


@pytest.mark.parametrize(("reseek_amplitude", "restarted_at"), [(0.0, 1.0), (0.4, 0.4)])
def test_a_manual_seek_without_settling_restarts_at_reseek_amplitude_or_a0(reseek_amplitude,
                                                                            restarted_at):
    """``~/seek`` works with settling off too, and reseek_amplitude (0: a0 = 1) still says
    how wide the new search is."""
    controller = _example1_run(after_samples(3000), reseek_amplitude=reseek_amplitude)
    assert controller.state.amplitude < 0.96  # decayed: a restart to a0 is visible
    controller.seek()
    assert controller.state.amplitude == restarted_at
    assert controller.status.last_trigger == "manual"


def test_a_seek_while_seeking_keeps_the_high_pass_and_restarts_the_amplitude():
    controller = _example1_run(after_samples(3000), **SETTLE)
    eta = controller.state.eta
    controller.seek()
    assert controller.state.eta == eta  # no settled level to restart the high-pass at
    controller.seek()
    assert controller.state.reseeks == 2  # /diagnostics' count of new searches
    assert controller.state.xi == 0.0  # the demodulated mean starts again with the dither
    assert controller.state.amplitude == 1.0  # a0, with no reseek_amplitude


def test_turning_settling_off_while_settled_starts_a_search_and_on_keeps_the_hold():
    """A settled controller whose settle_amplitude is set to 0 live would hold forever (no
    drop or probe test runs without settling): it searches again, from the settled level.
    A live change that keeps settling on leaves the hold alone."""
    params = {**node_params(shipped_params_file(1, "scheme2"), "controller"), **SETTLE}
    controller = _example1_run(_settled, **SETTLE)
    controller.reconfigure(EscConfig.from_params({**params, "reseek_drop": 0.2}))
    assert controller.phase == "settled" and controller.state.reseeks == 0
    level = controller.state.level
    controller.reconfigure(EscConfig.from_params({**params, "settle_amplitude": 0.0,
                                                  "reseek_drop": 0.0}))
    assert controller.phase == "seeking" and controller.state.reseeks == 1
    assert controller.state.amplitude == 1.0 and controller.state.eta == level


def test_a_live_change_while_seeking_leaves_the_search_as_it_is():
    params = node_params(shipped_params_file(1, "scheme2"), "controller")
    controller = _example1_run(after_samples(3000))
    before = controller.get_state()
    controller.reconfigure(EscConfig.from_params({**params, "k_prime": 10.0}))
    assert controller.get_state() == before and controller.state.reseeks == 0


def test_held_samples_after_a_hold_resume_without_a_bump_and_a_cut_probe_is_rescheduled():
    """Settled: the first sample after a hold sends theta_hat exactly and the next ones are
    watched again (a drop then starts a search at the level it revealed). A probe cut by a
    hold ends: settled again, the next probe a full interval later. Every held sample is
    counted. While probing, theta is theta_hat plus the probe's dither."""
    controller = _example1_run(_settled, **SETTLE, **PROBE)
    j = example_objective(1)
    s = controller.state
    close_the_loop(controller, j, lambda c: c.phase == "probing")
    t = s.t_last
    for _ in range(20):
        t += 0.1
        theta = controller.step(t, j(s.theta))
        tau = t - s.probe_start
        assert theta == pytest.approx(s.theta_hat + 0.05 * math.sin(0.1 * tau), abs=1e-12)
    samples = s.samples
    controller.hold()
    t += 50.0
    assert controller.step(t, j(s.theta_hat)) == s.theta_hat  # no bump after the gap
    assert controller.phase == "settled" and s.next_probe_at == pytest.approx(t + 1000.0)
    assert s.samples == samples + 1
    steps = 0
    while controller.phase == "settled" and steps < 5000:  # y 1 lower: >> reseek_drop 0.05
        steps += 1
        theta = controller.step(t + 0.1 * steps, j(s.theta_hat) - 1.0)
    assert controller.phase == "seeking" and s.reseeks == 1
    assert theta == s.theta_hat  # the sample that found the drop: the new dither's phase 0
    # the search starts its high-pass at the sample that showed the drop, not at the stale
    # settled level (test_high_pass_start.py)
    assert s.eta == j(s.theta_hat) - 1.0 and s.eta != s.level
    assert s.samples == samples + 1 + steps


def test_a_probe_is_slew_limited_like_the_search():
    """slew_rate bounds theta while probing too: a probe dither of 0.05 at 0.1 rad/s moves
    theta up to 0.0005 per 0.1 s sample, a slew rate of 0.002/s lets it move 0.0002."""
    params = {**node_params(shipped_params_file(1, "scheme2"), "controller"), **SETTLE, **PROBE}
    controller = _example1_run(_settled, **SETTLE, **PROBE)
    controller.reconfigure(EscConfig.from_params({**params, "slew_rate": 0.002}))
    j = example_objective(1)
    s = controller.state
    t, thetas = s.t_last, [s.theta]
    while controller.phase != "seeking" and len(thetas) < 20000:
        t += 0.1
        thetas.append(controller.step(t, j(s.theta)))
        if s.phase == "probing" and t - s.probe_start > PERIOD:
            break
    assert s.phase == "probing"
    steps = np.abs(np.diff(thetas))
    assert steps.max() == pytest.approx(0.0002, rel=1e-9)  # reached: the limit binds
    assert steps.max() <= 0.0002 * (1 + 1e-9)


def test_a_hold_while_settled_does_not_count_the_gap_as_a_drop():
    controller = _example1_run(lambda c: _settled(c) and  # and past the 3-window baseline
                               c.state.t_last >= c.state.settled_at + 4 * PERIOD, **SETTLE)
    j = example_objective(1)
    controller.hold()
    # one sample after the gap is far below the level: a drop test would fire on it
    controller.step(0.1 * controller.state.samples + 100.0, j(controller.state.theta) - 1.0)
    assert controller.phase == "settled" and controller.state.reseeks == 0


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
        assert supervisor.hold_step(state, 100.0 + k, 1.0, baseline[k]) == 0.0
    assert state.level_samples == 30
    assert state.level == pytest.approx(np.mean(baseline), rel=1e-14)
    mean = np.mean(baseline)
    assert supervisor.hold_step(state, 130.0, 1.0, mean + 1.0) == 0.0  # the baseline is over
    assert state.level_samples == 0
    assert state.noise_std == pytest.approx(np.std(baseline, ddof=1), rel=1e-12)
    assert state.level == pytest.approx(mean - math.expm1(-0.1) * 1.0, rel=1e-14)
    best = state.best_level = state.level
    assert supervisor.hold_step(state, 131.0, 1.0, best - 0.3) == 0.0
    assert supervisor.hold_step(state, 132.0, 1.0, best - 0.3) is None
    assert state.last_trigger == "drop"


@pytest.mark.parametrize(("later", "noise"), [([], 0.0), ([(101.0, 10.6)], 0.6 / math.sqrt(2))])
def test_a_baseline_of_one_or_two_samples_has_the_noise_they_show(later, noise):
    """Samples 30 s apart (a slow plant): the settling sample alone has no spread; with one
    more, the sample standard deviation of two values a, b is |a - b| / sqrt(2)."""
    supervisor, state = _settled_at_100()
    for t, y in later:
        supervisor.hold_step(state, t, t - 100.0, y)
    supervisor.hold_step(state, 130.0, 29.0, 10.0)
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
        supervisor.hold_step(state, float(t), 1.0, 10.0)
    assert state.phase == "settled"
    supervisor.hold_step(state, 150.0, 1.0, 10.0)
    assert state.phase == "probing" and state.probe_start == 150.0
    assert state.probe_sums == [0.0] * (3 * 4 + 1)


def test_the_noise_relative_drop_bound_applies_to_held_samples():
    """reseek_sigmas 4 with the baseline's noise 0.5: after a 10 s window and 1 s samples
    (alpha = 1 - e^(-0.1)) the bound is 4 x 0.5 sqrt(alpha / (2 - alpha)) = 0.458, above
    reseek_drop: a level 0.3 down holds, one 1.0 down does not (1.0 x alpha = 0.095 at the
    first sample is below, so it takes several)."""
    supervisor, state = _settled_at_100(reseek_sigmas=4.0)
    for k in range(1, 30):
        supervisor.hold_step(state, 100.0 + k, 1.0, 10.0 + 0.5 * (-1) ** k)
    supervisor.hold_step(state, 130.0, 1.0, state.level)
    alpha = -math.expm1(-0.1)
    bound = 4.0 * state.noise_std * math.sqrt(alpha / (2.0 - alpha))
    assert bound > 0.3
    best = state.best_level
    for k in range(1, 200):
        assert supervisor.hold_step(state, 130.0 + k, 1.0, best - 0.3) == 0.0
    taken = next(k for k in range(1, 200)
                 if supervisor.hold_step(state, 330.0 + k, 1.0, best - 1.0) is None)
    level_after = best - 0.3 + (-0.7) * (1 - math.exp(-taken / 10.0))  # lag from best - 0.3
    assert best - level_after > bound  # and one sample earlier it was not
    assert best - (best - 0.3 - 0.7 * (1 - math.exp(-(taken - 1) / 10.0))) <= bound


def test_the_noise_relative_drop_bound_is_the_settled_level_filters_own_spread():
    """reseek_sigmas: the drop must exceed that many standard deviations of the level
    estimate, a first-order lag (time constant level_window) of the output noise: measured
    here on 200 000 samples of white noise through that lag, independent of the formula."""
    config = _supervised(0.1, reseek_drop=0.01, reseek_sigmas=4.0, level_window=0.5)
    supervisor = Supervisor(config)
    state = EscState(theta_hat=0.0, amplitude=0.0, eta=0.0, xi=0.0, theta=0.0, noise_std=0.5)
    dt = 0.1
    rng = np.random.default_rng(5)
    noise = rng.normal(0.0, 0.5, 200_000)
    alpha = 1.0 - math.exp(-dt / 0.5)
    level, levels = 0.0, np.empty(noise.size)
    for i, value in enumerate(noise):
        level += alpha * (value - level)
        levels[i] = level
    spread = float(np.std(levels[10_000:]))
    assert supervisor._drop_threshold(state, dt) == pytest.approx(4.0 * spread, rel=0.03)
    state.noise_std = 0.001  # quieter than the fixed drop: the fixed drop holds
    assert supervisor._drop_threshold(state, dt) == 0.01
    fixed_only = Supervisor(_supervised(0.1, reseek_drop=0.01, level_window=0.5))
    state.noise_std = 0.5
    assert fixed_only._drop_threshold(state, dt) == 0.01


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


def test_simulate_records_the_phases_and_plot_shades_the_searches(tmp_path):
    from esc_ros.analysis.plot import plot_runs, seeking_periods
    from esc_ros.cli import main as cli
    from esc_ros.recording.reader import read_run

    params = shipped_params_file(1, "scheme2").with_name("example1_scheme2_reseek.yaml")
    out = tmp_path / "reseek.mcap"
    assert cli(["simulate", "--params", str(params), "--out", str(out)]) == 0
    run = read_run(out)
    events = run.events["/controller/phase"]
    assert [phase for _, phase in events] == ["seeking", "settled", "seeking", "settled"]
    times = [t_ns / 1e9 for t_ns, _ in events]
    assert 8000.0 < times[2] < 8000.0 + 3 * PERIOD  # the optimum moved at 8000 s
    assert seeking_periods(run) == [(0.0, times[1]), (times[2], times[3])]
    # every settled sample holds theta = theta_hat, every seeking one after the first dithers
    theta, theta_hat = run["/theta"], run["/controller/theta_hat"]
    held = (theta.t > times[1]) & (theta.t < times[2])
    assert np.all(theta.values[held] == theta_hat.values[held])
    assert "/controller/theta_hat" in plot_runs([run], tmp_path / "figure.png")


def test_tan_settles_and_holds_too():
    run = simulate(1, "tan", 20000.0, 0.5, controller_overrides={"settle_amplitude": 0.1},
                   plant_overrides=NOISY)
    held = run.seeking == 0
    assert held[-1] and held.sum() > 1000  # settled, and stayed so
    assert np.ptp(run.theta_hat[held]) == 0.0 and np.all(run.theta[held][1:] ==
                                                          run.theta_hat[held][1:])
    # the amplitude fell by its own law a' = -w delta eps a: 1 -> 0.1 takes ln 10 / 2e-4 s
    assert _first_settle(run) == pytest.approx(math.log(10.0) / (0.1 * 0.02 * 0.1), abs=1.0)
