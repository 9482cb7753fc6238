"""The tune on a plant unlike the ones it was built beside: a chemostat (tune_plants.py), whose
output jumps one way at a step and then drifts the other way for hours, and which washes out
past a dilution rate and recovers far more slowly than it fell. What a user must be able to
count on there: the experiment sees the two time scales and holds each level until the
culture is steady, never leaves the plant washed out, never goes back past a point where y
kept falling, and the tune either writes a controller that stays on the safe side and holds
the optimum or writes no params file and says why."""

from __future__ import annotations

import functools
import math
import re

import numpy as np
import pytest
from tune_plants import (
    CULTURE,
    Chemostat,
    LaggedMap,
    controller_run,
    experiment_on,
    haldane_growth,
    loss_times,
    pv_power,
    run_controller,
    time_to_1_percent,
)

from esc_ros.core import EscConfig, make_controller
from esc_ros.offline.loop import run, step_times
from esc_ros.tuning.driver import tune_plant
from esc_ros.tuning.experiment import ExperimentSettings
from esc_ros.tuning.identify import NoOptimum
from esc_ros.tuning.pipeline import Samples, tune
from plant_sim.config import PlantConfig

DT = 60.0  # s: one sample a minute
START = 0.3  # 1/h, the culture's steady state before the tune
RANGE = (0.05, 0.6)  # 1/h: the user allows rates past washout (D_crit = 0.490)
SETTINGS = ExperimentSettings(*RANGE, START, "maximize", 400 * 3600.0)
HOUR = 3600.0


@pytest.fixture(scope="module")
def experiment():
    plant = Chemostat(START)
    return plant, experiment_on(plant, DT, SETTINGS)


def _slow_time_constant(d: float) -> float:
    """The culture's time constant at dilution rate d (s), from its equations linearised at
    the steady state: on the manifold X = Y (S_in - S) the biomass follows
    X' = (mu(S) - D) X, whose slope in X is -mu'(S) X / Y."""
    c = Chemostat
    s = c.K * d / (0.5 - d)
    return c.YIELD / (0.5 * c.K / (c.K + s) ** 2 * c.YIELD * (c.S_IN - s)) * HOUR


def test_the_experiment_sees_two_time_scales_and_holds_each_level_until_it_is_steady(
        experiment):
    """The step's productivity jumps at once, then drifts back for half an hour: the
    experiment says so and the slow scale sets the holds. Near D* the culture takes hours
    (its time constant grows toward washout), and every level called steady is within 1 % of
    the steady productivity there (held 25 min each, the levels near the top read the jump
    and lay up to 13 % above it)."""
    plant, result = experiment
    assert any(note.startswith("two time scales") for note in result.notes), result.notes
    at_step = _slow_time_constant(result.levels[1].theta)
    assert 0.5 * at_step <= result.slow_tau <= 2.0 * at_step, (result.slow_tau, at_step)
    steady = [level for level in result.levels if level.steady]
    for level in steady:
        truth = plant.steady_productivity(level.theta)
        assert abs(level.y - truth) <= 0.01 * truth, (level, truth)
    near_top = [level for level in steady if abs(level.theta - Chemostat.D_STAR) < 0.03]
    assert len({level.theta for level in near_top}) >= 3, near_top
    assert max(level.held for level in near_top) >= _slow_time_constant(Chemostat.D_STAR)


def test_the_model_s_lag_is_the_slow_one_and_its_optimum_is_the_steady_map_s(experiment):
    """A lag fitted to every sample takes the jump for the plant's response (lag 0 s); the
    model's lag is the slow drift near the best level, within 1.5x of the culture's time
    constant at D*, and its optimum that of the steady levels, within 0.5 % of D*."""
    _plant, result = experiment
    try:
        model = tune(Samples.from_experiment(result), "scheme2", lambda line: None).model
    except NoOptimum as error:
        pytest.fail(f"the steady levels have an optimum: {error}")
    at_optimum = _slow_time_constant(Chemostat.D_STAR)
    assert at_optimum / 1.5 <= model.tau <= 1.5 * at_optimum, (model.tau, at_optimum)
    assert model.optimum_from == "local map"
    assert abs(model.theta_best - Chemostat.D_STAR) <= 0.005 * Chemostat.D_STAR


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

@functools.cache
def _tuned_chemostat(seed: int):
    """The whole tune on the culture (experiment, design, dither tests, validation)."""
    return tune_plant(Chemostat(START, seed=seed), DT, SETTINGS)


@pytest.mark.xdist_group("chemostat")
@pytest.mark.parametrize("seed", [3, 4, 5])
def test_the_tune_never_writes_a_controller_that_goes_past_the_washout(seed):
    """Either no params file, with a line that says what to change, or one whose limits and
    start stay short of the washout, and which, run for 600 h on the plant, never washes it
    out: the steady productivity of the rate it sends stays within 2 % of the best, and
    within 0.5 % of it on average over the last 300 h."""
    try:
        tuned = _tuned_chemostat(seed)
    except NoOptimum:
        return  # no file, exit 3: safe
    if tuned.refused:
        assert "give a longer" in tuned.refused, tuned.refused
        return
    params = tuned.params
    assert params["theta_max"] < Chemostat.D_CRIT and params["theta_hat0"] < Chemostat.D_CRIT
    plant = Chemostat(params["theta_hat0"], seed=9)
    y = []
    run(make_controller(EscConfig.from_params(params)), plant, step_times(DT, 600 * HOUR),
        lambda sample: y.append(plant.steady_productivity(plant.d)))
    best = plant.steady_productivity(Chemostat.D_STAR)
    assert min(y) >= 0.98 * best and np.mean(y[len(y) // 2:]) >= 0.995 * best


@pytest.mark.xdist_group("chemostat")
def test_a_written_controller_holds_d_star_and_finds_a_fall_of_mu_max_again():
    """Where the tune writes a file (seed 4): the first design's dither is faster than the
    culture follows (its productivity's jump beside the slow drift shifts the loop's
    equilibrium: the relative gain is out of range four bands from D*), so omega is lowered;
    the file's controller holds theta_hat within 1 % of D* from its start over 800 h, and
    after mu_max falls by 5 % (D* falls by 5 %) it finds the new D* within 600 h (a level
    window and a search, on a plant with a 2.3 h time constant), its productivity never
    below 80 % of the new best (no washout). (A 15 % fall puts the old D* past the new
    washout point: the culture washes out within 40 h, faster than any loop on this time
    scale moves.)"""
    tuned = _tuned_chemostat(4)
    assert tuned.refused is None, tuned.refused
    first = tuned.checks[0]
    assert not first.agrees and first.relative_gain > first.gain_range[1], first.describe()
    assert tuned.params["omega"] <= first.test.omega / 3.0 * (1.0 + 1e-12)
    moved_at = 800 * HOUR
    plant = Chemostat(tuned.params["theta_hat0"], seed=9, shift_at=moved_at, mu_factor=0.95)
    before, after = plant.optimum(0.5), plant.optimum(0.475)
    rows = []
    run(make_controller(EscConfig.from_params(tuned.params)), plant,
        step_times(DT, 1600 * HOUR),
        lambda sample: rows.append((sample.t_ns / 1e9, sample.signals.theta_hat,
                                    plant.d * plant.x)))
    t, theta_hat, productivity = np.array(rows).T
    early = t < moved_at
    assert np.all(np.abs(theta_hat[early] - before) <= 0.01 * before)
    outside = np.nonzero(np.abs(theta_hat - after) > 0.01 * after)[0]
    assert t[outside[-1]] - moved_at <= 600 * HOUR
    assert productivity[~early].min() >= 0.8 * plant.steady_productivity(after, 0.475)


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
@pytest.mark.parametrize("name", sorted(UNSEEN))
def test_tune_from_a_recording_of_a_map_no_polynomial_fits_gives_the_same_file(name, tmp_path):
    """The levels and the local map come back from the recording; the params agree to the
    last digits only, since a recording keeps times in ns and these experiments' float times
    (k x 0.01 s) are not (the tune node's own samples are, and give the same bytes:
    test_tune_live.py, test_install.py)."""
    _function, _plant, _dt, span, tuned = _tuned_on(name)
    again = _tuned_from_its_recording(tuned, tmp_path / "tune.mcap", span)
    assert again.samples.levels == tuned.samples.levels
    assert again.model.optimum_from == tuned.model.optimum_from
    assert again.params == pytest.approx(tuned.params, rel=1e-9)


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
        before, after = loss_times(run.t, run.theta, function, y_star, shift, run.moved_at)
        assert before <= 90.0 and after <= 90.0, (seed, before, after)
        assert run.y.min() > 0.9 * y_star


def _tuned_from_its_recording(tuned, path, span: tuple[float, float]):
    """The tune of ``tuned``'s samples as the tune node records them (every y with the theta
    sent in answer, and what the experiment learnt) and ``tune --from`` reads them back."""
    from esc_ros.recording.metadata import write_run_metadata
    from esc_ros.recording.schemas import FLOAT64, encode_float64
    from esc_ros.recording.writer import BagWriter
    from esc_ros.tuning.pipeline import METADATA_KEY

    samples = tuned.samples
    with BagWriter(path) as writer:
        for topic in ("/y", "/theta"):
            writer.add_topic(topic, FLOAT64)
        for t_k, theta_k, y_k in zip(samples.t, samples.theta, samples.y, strict=True):
            writer.write("/y", int(round(t_k * 1e9)), encode_float64(float(y_k)))
            writer.write("/theta", int(round(t_k * 1e9)) + 1, encode_float64(float(theta_k)))
        write_run_metadata(writer, "tune", **{METADATA_KEY: samples.estimates()})
    return tune(Samples.from_recording(path, *span), "scheme2", lambda line: None)


@pytest.mark.xdist_group("chemostat")
def test_tune_from_a_recording_of_the_chemostat_s_tune_gives_the_same_file(tmp_path):
    """Read back as ``tune --from`` does, what the tune node records of the chemostat (the
    step's slow drift, each level's with the samples): the same tests judged and the same
    params; the report says where the lag came from and lists each level's drift."""
    from esc_ros.tuning.report import write

    tuned = _tuned_chemostat(4)
    again = _tuned_from_its_recording(tuned, tmp_path / "tune.mcap", RANGE)
    assert again.samples.slow_tau == tuned.samples.slow_tau > 0.0
    assert [r.as_dict() for r in again.checks] == [r.as_dict() for r in tuned.checks]
    assert again.params == tuned.params
    write(again, tmp_path / "tuned.yaml", False, False)
    report = (tmp_path / "tuned.md").read_text()
    assert "(two time scales: the slowest drift of the steady levels" in report
    assert "| theta | y | samples | held | steady | drift tau |" in report


# A culture's pH against its growth rate (tune_plants.CULTURE): a slow plant (a 30 s lag and
# an 8 s dead time), a map with a steep side and no growth at all past pH 7.5.

@functools.cache
def _tuned_culture():
    config = PlantConfig.from_params({**CULTURE.plant, "x0": [CULTURE.theta_start]})
    return tune_plant(config.build(), config.dt, ExperimentSettings(
        CULTURE.theta_min, CULTURE.theta_max, CULTURE.theta_start, "maximize",
        CULTURE.max_duration))


@pytest.mark.xdist_group("culture")
def test_the_culture_s_tuned_controller_holds_its_ph_optimum_and_finds_a_move_again(tmp_path):
    """theta* from the steady levels within 0.5 %; the written controller, from where the
    tune left the plant, within 1 % of pH* at once and staying, and within 1 % of the moved
    optimum (15 % of the range lower) within 60 of the plant's lag-plus-dead-time after the
    move, on 4 noise seeds, never past the range's pH 7.45 (the culture stops growing at
    7.5); and ``tune --from`` its recording gives the same file."""
    tuned = _tuned_culture()
    optimum = PlantConfig.from_params(CULTURE.plant).optimum(0.0)
    assert tuned.refused is None, tuned.refused
    assert abs(tuned.model.theta_best - optimum) <= 0.005 * optimum
    assert tuned.params["theta_max"] <= CULTURE.theta_max
    scale = CULTURE.plant["lag_tau"] + CULTURE.plant["dead_time"]
    moved_at = 4000.0
    for seed in range(4):
        run = run_controller(CULTURE, tuned.params, moved_at, seed=20 + seed)
        assert run.time_to(0.01, optimum, 0.0, moved_at) == 0.0, seed
        assert run.time_to(0.01, optimum + CULTURE.shift, moved_at) <= 60 * scale, seed
        assert run.theta.max() <= CULTURE.theta_max
    again = _tuned_from_its_recording(tuned, tmp_path / "tune.mcap",
                                      (CULTURE.theta_min, CULTURE.theta_max))
    assert again.params == tuned.params


@pytest.mark.xdist_group("culture")
def test_the_culture_s_tuned_gains_reach_1_percent_no_later_than_1_5x_the_hand_grid_s():
    """From where the plant was before the tune (pH 6.2), the same 8 noise seeds: the 95th
    percentile time to 1 % of the tuned gains against the best of scripts/hand_tuning.py's
    grid on the true plant (256 settings, 32 seeds from 3 starts each)."""
    tuned = _tuned_culture()
    times = {name: time_to_1_percent(CULTURE, gains, 6000.0)
             for name, gains in (("tuned", tuned.params), ("hand", CULTURE.hand))}
    assert times["tuned"] <= 1.5 * times["hand"] < math.inf, times
