"""Noisy and changing plants: settle, hold, seek again (core/supervisor.py), offline.

The targets are the paper's theta* = 0.87577 moved by the plant's own shift (a number we set),
never values from the code under test. Noise is seeded, so every number here is reproducible.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import PAPER, after_samples, close_the_loop, shipped_config, simulate

from esc_ros.core import EscConfig, make_controller
from esc_ros.core.checkpoint import load_checkpoint, save_checkpoint
from esc_ros.params import node_params, shipped_params_file
from plant_sim import (
    PolynomialObjective,
    StaticMapPlant,
    example_objective,
)

THETA_STAR = PAPER[1]["theta_star"]
PERIOD = 2 * math.pi / 0.1  # Example-1's dither period
# The long runs step at DT, coarse next to the dither's 63 s period (its phases are exact for
# any dt); the noise keeps its density: 0.05 (0.5 % of J* = 10.41) a sample at 0.1 s.
DT = 0.25
NOISY = {"noise_std": 0.05 * math.sqrt(0.1 / DT), "seed": 3}
SETTLE = {"settle_amplitude": 0.02, "reseek_drop": 0.05}
PROBE = {"probe_interval": 1000.0, "probe_amplitude": 0.05}


def _error(run, target=THETA_STAR) -> np.ndarray:
    return np.abs(run.theta_hat - target) / abs(target)


def _starts_of_new_searches(run) -> np.ndarray:
    """Times at which the phase goes from settled/probing back to seeking."""
    return run.t[1:][np.diff(run.seeking) > 0]


def _first_settle(run) -> float:
    return float(run.t[np.argmax(run.seeking == 0)])


@pytest.mark.parametrize(("scheme", "dt"), [("scheme2", DT), ("scheme1", 2 * DT)])
def test_settling_stops_the_random_walk_of_a_decayed_search(scheme, dt):
    noisy = {**NOISY, "noise_std": NOISY["noise_std"] * math.sqrt(DT / dt)}
    settled = simulate(1, scheme, 40000.0, dt, controller_overrides=SETTLE,
                       plant_overrides=noisy)
    start = _first_settle(settled)
    assert 2000.0 < start < 10000.0
    after = settled.t >= start
    assert _error(settled)[after].max() < 0.005
    assert len(_starts_of_new_searches(settled)) == 0  # no false re-seek in 36 000 s of noise
    held = after & (settled.t > start + 1.0)
    assert np.all(settled.theta[held] == settled.theta_hat[held])  # no dither while held
    assert np.all(settled.amplitude[held] == 0.0)
    # The paper's law on the same plant and noise: theta_hat leaves the band.
    paper = simulate(1, scheme, 40000.0, dt, plant_overrides=noisy)
    assert _error(paper)[paper.t >= start].max() > 0.01


def test_a_moved_optimum_is_found_again_once():
    run = simulate(1, "scheme2", 32000.0, DT, controller_overrides=SETTLE,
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
    drop_only = simulate(1, "scheme2", 30000.0, DT, controller_overrides=SETTLE,
                         plant_overrides=shifted)
    assert len(_starts_of_new_searches(drop_only)) == 0
    assert _error(drop_only, THETA_STAR + 0.3)[-1] > 0.2  # left at the old optimum
    probing = simulate(1, "scheme2", 30000.0, DT, controller_overrides={**SETTLE, **PROBE},
                       plant_overrides=shifted)
    starts = _starts_of_new_searches(probing)
    assert len(starts) == 1 and 20000.0 < starts[0] <= 20000.0 + PROBE["probe_interval"] + \
        3 * PERIOD
    assert _error(probing, THETA_STAR + 0.3)[-1] < 0.01


def test_probes_without_a_move_never_start_a_search():
    run = simulate(1, "scheme2", 30000.0, DT, controller_overrides={**SETTLE, **PROBE},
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
    tracking = simulate(1, "scheme2", 40000.0, DT, plant_overrides=drift, controller_overrides={
        **SETTLE, **PROBE, "reseek_amplitude": 0.2})
    paper = simulate(1, "scheme2", 40000.0, DT, plant_overrides=drift)
    target = THETA_STAR + np.clip(tracking.t - 5000.0, 0.0, None) * 1e-5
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
    config = shipped_config(**SETTLE, **PROBE)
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
    for name in ("settled_level", "best_level", "noise_std", "settled_at", "next_probe_at"):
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
    theta_hat, level = controller.state.theta_hat, controller.state.settled_level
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
    level = controller.state.settled_level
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
    assert s.eta == j(s.theta_hat) - 1.0 and s.eta != s.settled_level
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
