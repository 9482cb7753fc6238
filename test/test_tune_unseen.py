"""The tune on a plant unlike the ones it was built beside: a chemostat (tune_plants.py), whose
output jumps one way at a step and then drifts the other way for hours, and which washes out
past a dilution rate and recovers far more slowly than it fell. What a user must be able to
count on there: the experiment never leaves the plant washed out, never goes back past a
point where y kept falling, and the tune either writes a controller that stays on the safe
side or writes no params file and says why."""

from __future__ import annotations

import functools
import re

import numpy as np
import pytest
from tune_plants import (
    Chemostat,
    LaggedMap,
    controller_run,
    experiment_on,
    haldane_growth,
    pv_power,
)

from esc_ros.core import EscConfig, make_controller
from esc_ros.offline.loop import run, step_times
from esc_ros.tuning.experiment import ExperimentSettings
from esc_ros.tuning.identify import NoOptimum
from esc_ros.tuning.pipeline import Samples, tune

DT = 60.0  # s: one sample a minute
START = 0.3  # 1/h, the culture's steady state before the tune
RANGE = (0.05, 0.6)  # 1/h: the user allows rates past washout (D_crit = 0.490)


@pytest.fixture(scope="module")
def experiment():
    plant = Chemostat(START)
    result = experiment_on(plant, DT, ExperimentSettings(*RANGE, START, "maximize",
                                                         400 * 3600.0))
    return plant, result


def test_the_experiment_ends_on_a_steady_level_short_of_the_washout(experiment):
    plant, result = experiment
    final = result.theta[-1]
    assert final < Chemostat.D_CRIT, final
    # the culture is still there: its productivity near its steady value at the final rate
    assert plant.d * plant.x > 0.8 * plant.steady_productivity(final)
    assert result.floor_at, "no point where y kept falling was found"
    # from the first floor on the washout side, nothing at or past it was tried again
    washout_side = [f for f in result.floor_at if f > START]
    assert washout_side, result.floor_at
    backs = [float(re.search(r"\(t = ([0-9.e+]+) s\): straight back", note).group(1))
             for note in result.notes if "straight back" in note]
    t, theta, _ = result.samples()
    after = theta[t > backs[result.floor_at.index(washout_side[0])]]
    assert after.max() < washout_side[0], (after.max(), washout_side[0])

def test_the_tune_never_writes_a_controller_that_goes_past_the_washout(experiment):
    """Either no params file (the tune says why), or one whose limits and start stay short of
    the washout, and which, run for 600 h on the plant, never washes it out."""
    _plant, result = experiment
    try:
        tuned = tune(Samples.from_experiment(result), "scheme2", lambda line: None)
    except NoOptimum:
        return  # no file, exit 3: safe
    if tuned.refused:
        assert "max_duration" in tuned.refused or "never holds" in tuned.refused
        return
    params = tuned.params
    assert params["theta_max"] < Chemostat.D_CRIT and params["theta_hat0"] < Chemostat.D_CRIT
    plant = Chemostat(params["theta_hat0"], seed=9)
    lowest = []
    run(make_controller(EscConfig.from_params(params)), plant,
        step_times(DT, 600 * 3600.0), lambda sample: lowest.append(sample.plant.y))
    assert min(lowest[len(lowest) // 10:]) > 0.5 * plant.steady_productivity(Chemostat.D_STAR)


def test_a_tune_that_ran_out_of_max_duration_writes_no_params_file_and_says_why():
    """The valve with 8 s where the experiment needs about 100: the map is not measured, so
    no optimum is claimed from the part that was (its best point lies on the last level
    reached), and the line says what to change."""
    from tune_plants import PLANTS, run_experiment

    experiment = run_experiment(PLANTS["valve"], max_duration=8.0)
    with pytest.raises(NoOptimum, match=r"^max_duration \(8 s\) reached in the coarse stage, "
                       "before the map was measured: give a longer max_duration"):
        tune(Samples.from_experiment(experiment), "scheme2", lambda line: None)


def test_a_refused_design_writes_the_report_but_no_file_a_controller_takes(tmp_path):
    """When the design's own verification never reaches the 1 % band, the report (.md,
    .json, .png) says so and why; the params file is not written."""
    import dataclasses
    import json

    from tune_plants import PLANTS, run_experiment

    from esc_ros.tuning.report import write

    tuned = tune(Samples.from_experiment(run_experiment(PLANTS["valve"])), "scheme2",
                 lambda line: None)
    assert tuned.refused is None  # the valve itself tunes
    refused = dataclasses.replace(tuned, refused="the design's verification never holds it")
    paths = write(refused, tmp_path / "tuned.yaml", False, False)
    assert not (tmp_path / "tuned.yaml").exists()
    assert [path.name for path in paths] == ["tuned.md", "tuned.json", "tuned.png"]
    assert "**Not tuned: no params file was written.** the design's verification never " \
           "holds it." in (tmp_path / "tuned.md").read_text()
    assert json.loads((tmp_path / "tuned.json").read_text())["refused"].startswith(
        "the design's verification")


# Two maps no polynomial fits, each behind two lags (tune_plants.LaggedMap): what the tune got
# wrong on them before the local map (theta* 8 % low on the knee, 18-53 % off on the flat
# decline). Reference optima from the maps' own equations, on a dense grid.

def _true_optimum(function, low: float, high: float) -> tuple[float, float]:
    grid = np.linspace(low, high, 400_001)
    values = np.array([function(x) for x in grid])
    return float(grid[int(np.argmax(values))]), float(values.max())


def _loss_times(run, function, y_star: float, shift: float) -> tuple[float, float]:
    """From when the loss of y that theta gives away (the true map, past the lag) stays within
    0.1 % of y*: before the move, and after it (counted from the move)."""
    moved = run.t >= run.moved_at
    loss = y_star - np.array([function(x - (shift if m else 0.0))
                              for x, m in zip(run.theta, moved, strict=True)])
    times = []
    for window in (~moved, moved):
        t, inside = run.t[window], loss[window] <= 1e-3 * y_star
        outside = np.nonzero(~inside)[0]
        start = run.moved_at if window is moved else 0.0
        times.append(np.inf if len(outside) and outside[-1] == len(t) - 1 else
                     0.0 if not len(outside) else float(t[outside[-1] + 1] - start))
    return times[0], times[1]


UNSEEN = {
    # name: map, lags (s), dt (s), noise, range, start, budget (s)
    "knee": (pv_power, (0.02, 0.01), 0.02, 1.0, (0.0, 32.0), 15.0, 60.0),
    "flat decline": (haldane_growth, (0.05, 0.005), 0.01, 0.001, (1.0, 300.0), 100.0, 60.0),
}


@functools.cache
def _tuned_on(name: str):
    """(map, plant factory, dt, range, tune result) of an UNSEEN plant, tuned once."""
    function, (tau1, tau2), dt, noise, span, start, budget = UNSEEN[name]

    def plant(theta0, seed, **change):
        return LaggedMap(function, theta0, tau1, tau2, 0.0, noise, seed=seed, **change)

    experiment = experiment_on(plant(start, 3), dt, ExperimentSettings(*span, start,
                                                                       "maximize", budget))
    tuned = tune(Samples.from_experiment(experiment), "scheme2", lambda line: None)
    return function, plant, dt, span, tuned


@pytest.mark.xdist_group("tune_unseen")  # one worker: each plant is tuned once
@pytest.mark.parametrize("name", sorted(UNSEEN))
def test_on_a_map_no_polynomial_fits_the_optimum_comes_from_the_steady_levels(name):
    function, _plant, _dt, span, tuned = _tuned_on(name)
    theta_star, _ = _true_optimum(function, *span)
    model = tuned.model
    assert model.optimum_from == "local map", model.top_miss
    assert abs(model.theta_best - theta_star) < {"knee": 0.005, "flat decline": 0.03}[name] * \
        theta_star, (model.theta_best, theta_star)
    # theta_hat0 at or between measured steady levels: never an extrapolation
    steady = sorted(tuned.samples.steady_thetas)
    below = max(x for x in steady if x <= tuned.params["theta_hat0"])
    above = min(x for x in steady if x >= tuned.params["theta_hat0"])
    assert below <= tuned.params["theta_hat0"] <= above
    assert tuned.refused is None


@pytest.mark.xdist_group("tune_unseen")
def test_the_knee_s_tuned_controller_holds_theta_within_1_percent_and_refinds_a_move():
    """The PV module behind a 20 ms and a 10 ms lag at 50 Hz: theta_hat within 1 % of the
    maximum power point within 3 s (100 of its lags), a 15 % move (the MPP voltage falls with
    the cells' temperature) found again within 10 s, on 4 noise seeds."""
    function, plant, dt, span, tuned = _tuned_on("knee")
    theta_star, _ = _true_optimum(function, *span)
    shift = -0.15 * theta_star
    for seed in range(4):
        run = controller_run(plant(tuned.params["theta_hat0"], 20 + seed, shift_at=20.0,
                                   shift=shift), dt, tuned.params, 20.0)
        assert run.time_to(0.01, theta_star, 0.0, 20.0) <= 3.0, seed
        assert run.time_to(0.01, theta_star + shift, 20.0) <= 10.0, seed


@pytest.mark.xdist_group("tune_unseen")
def test_the_flat_decline_s_design_aims_for_the_output_and_keeps_y_within_0_1_percent(
        tmp_path):
    """Substrate inhibition, flat near its top: theta within 1 % would take a loop far slower
    than the plant's lag allows while y cannot tell, so the design aims for the loss of y
    (within 0.1 % of y*), says so, and reaches it on the true plant within 90 s, and again
    within 90 s after the optimum moved by 15 %, never dropping y below 90 % of y*."""
    from esc_ros.tuning.report import write

    function, plant, dt, span, tuned = _tuned_on("flat decline")
    theta_star, y_star = _true_optimum(function, *span)
    assert tuned.design.aim == "output"
    write(tuned, tmp_path / "tuned.yaml", False, False)
    report = (tmp_path / "tuned.md").read_text()
    assert "the design aims for the output" in report and "## Levels held" in report
    shift = 0.15 * theta_star
    for seed in range(3):
        run = controller_run(plant(tuned.params["theta_hat0"], 30 + seed, shift_at=150.0,
                                   shift=shift), dt, tuned.params, 150.0)
        before, after = _loss_times(run, function, y_star, shift)
        assert before <= 90.0 and after <= 90.0, (seed, before, after)
        assert run.y.min() > 0.9 * y_star
