"""The tune on a plant unlike the ones it was built beside: a chemostat (tune_plants.py), whose
output jumps one way at a step and then drifts the other way for hours, and which washes out
past a dilution rate and recovers far more slowly than it fell. What a user must be able to
count on there: the experiment never leaves the plant washed out, never goes back past a
point where y kept falling, and the tune either writes a controller that stays on the safe
side or writes no params file and says why."""

from __future__ import annotations

import re

import pytest
from tune_plants import Chemostat, experiment_on

from esc_ros.core import EscConfig, make_controller
from esc_ros.simulation import run, step_times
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
    with pytest.raises(NoOptimum, match=r"^max_duration \(8 s\) reached in the coarse phase, "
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
