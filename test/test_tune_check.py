"""The dither test the tune runs on the plant before it writes a file (tuning/check.py).

What a user counts on: the test measures y's response to the dither as it is (checked here
against the closed-form response of a lag and a dead time), a design the plant does not follow
is not written as it was (the cooling tower, whose fan's power answers at once and whose
saving comes minutes later: the first design would park the fan a third below its optimum),
a plant the model fits keeps the design it had, and a plant that follows no dither that can
be tested within ``check_duration`` gets no file and a line saying what to change.
"""

from __future__ import annotations

import cmath
import functools
import math

import numpy as np
import pytest
from tune_plants import PLANTS, CoolingTower

from esc_ros.core import EscConfig, make_controller
from esc_ros.offline.loop import run, step_times
from esc_ros.tuning.check import DitherTest, ValidationRound, _responses
from esc_ros.tuning.driver import tune_plant
from esc_ros.tuning.experiment import ExperimentSettings
from esc_ros.tuning.pipeline import tune
from plant_sim.config import PlantConfig


def _lag_response(omega: float, tau: float, dead_time: float) -> complex:
    return cmath.exp(-1j * omega * dead_time) / (1.0 + 1j * omega * tau)


@pytest.mark.parametrize(("omega", "tau", "dead_time", "curvature"),
                         [(0.5, 1.0, 0.3, 0.0), (2.0, 0.2, 0.0, 0.4), (0.05, 30.0, 5.0, 0.0)])
def test_the_test_measures_the_response_of_a_lag_and_a_dead_time(omega, tau, dead_time,
                                                                 curvature):
    """y = g z + c z^2 + noise behind a first-order lag and a dead time, in its periodic
    steady state (closed form), sampled 40 times a period: the measured response at each
    frequency is g G(jw) within 4 standard errors, and the curvature's products do not move
    it."""
    test = DitherTest(centre=0.0, amplitude=0.5, omega=omega, ramp=0.0, settle=0.0, lead=0.0,
                      begin=0.0, start=0.0)
    gain, noise = -2.0, 0.01
    t = np.arange(0.0, test.window, 2.0 * math.pi / omega / 40.0)
    z = np.zeros_like(t)
    for frequency in (test.omega, test.slow):
        response = _lag_response(frequency, tau, dead_time)
        z += test.amplitude * abs(response) * np.sin(frequency * t + cmath.phase(response))
    y = 3.0 + gain * z + curvature * z ** 2 + noise * np.random.default_rng(1).standard_normal(
        len(t))
    measured, errors = _responses(t, y, test)
    for frequency, value, error in zip((test.omega, test.slow), measured, errors, strict=True):
        expected = gain * _lag_response(frequency, tau, dead_time)
        assert abs(value - expected) < 4.0 * error + 1e-9, (frequency, value, expected, error)
        assert error < 0.05 * abs(expected)


# The cooling tower, tuned as a user would: 8.3 h of experiment, 10 s samples, up to 28 h for
# the tests on the plant (its slow lag makes each a matter of hours); minimize the power.
TOWER = ExperimentSettings(0.2, 1.0, 0.4, "minimize", 30000.0, check_duration=100000.0)
TOWER_DT = 10.0


@functools.cache
def _tower():
    return tune_plant(CoolingTower(0.4), TOWER_DT, TOWER)


def _tower_loss(params: dict, hours: float = 100.0) -> float:
    """The plant's mean power above its optimum's over the last half of a run of ``params``
    from its theta_hat0 (kW)."""
    plant = CoolingTower(params["theta_hat0"], seed=9)
    powers = []
    run(make_controller(EscConfig.from_params(params)), plant,
        step_times(TOWER_DT, hours * 3600.0),
        lambda sample: powers.append(plant.steady(plant.s)))
    return float(np.mean(powers[len(powers) // 2:])) - plant.steady(CoolingTower.S_STAR)


@pytest.mark.xdist_group("tune_check")
def test_a_dither_the_plant_does_not_follow_is_lowered_until_it_does():
    """The first design's dither: the fan's own power answers it before the water cools, so
    the demodulated gradient's sign is wrong; the design is made again with a slower
    dither until its test agrees and its controller, run on the plant, moves theta_hat as
    on the model. That controller holds the plant within 0.1 % of its least power over
    100 h; the first design's would have lost more than 0.5 % (the fan parked far below its
    optimum)."""
    result = _tower()
    assert result.refused is None and result.next_test is None
    first, last = result.checks[0], result.checks[-1]
    assert not first.agrees and first.fast.ratio < 0.0, first.describe()
    assert isinstance(last, ValidationRound) and last.agrees, last.describe()
    assert result.checks[-2].agrees, result.checks[-2].describe()
    # a validation the plant did not bear out halves omega, and that design is tested again
    failed = [i for i, r in enumerate(result.checks)
              if isinstance(r, ValidationRound) and not r.agrees]
    assert failed, [r.describe() for r in result.checks]
    for i in failed:
        retest = result.checks[i + 1]
        assert retest.test.omega == pytest.approx(
            result.checks[i].validation.params["omega"] / 2.0, rel=1e-12)
    assert result.params["omega"] <= first.test.omega / 3.0 * (1.0 + 1e-12)
    y_star = CoolingTower(0.5).steady(CoolingTower.S_STAR)
    assert _tower_loss(result.params) < 0.001 * y_star
    untested = tune(result.samples.experiment(), "scheme2", lambda line: None)
    assert untested.params["omega"] == first.test.omega
    assert _tower_loss(untested.params) > 0.005 * y_star


@pytest.mark.xdist_group("tune_check")
def test_recorded_tests_replay_and_no_time_left_for_a_slower_one_is_a_refusal():
    """What ``tune --from`` does with a recording of the tower's tune, had it been given
    room for the first test only: that test judged from the samples, the design made again,
    and no time for its test: no file, and the line says what was measured and what to
    change."""
    import dataclasses

    samples = _tower().samples
    short = dataclasses.replace(samples, settings=dataclasses.replace(
        samples.settings, check_duration=6000.0))
    result = tune(short, "scheme2", lambda line: None)
    assert result.refused is not None
    assert result.refused.startswith("the plant did not follow the design as the model says")
    assert "give a longer check_duration" in result.refused
    assert [r.as_dict() for r in result.checks] == [_tower().checks[0].as_dict()]


def test_a_plant_the_model_fits_keeps_its_design_and_check_duration_0_tests_nothing():
    """The valve (a lag the experiment measures): one dither test, it agrees, the
    validation's theta_hat moves on the plant as on the model, and the params are the
    design's as it was before the test, which is what check_duration 0 writes, saying that
    nothing was tested. Its samples, tuned again as ``tune --from`` does, judge the same test
    and validation and give the same params."""
    import dataclasses

    plant = PLANTS["valve"]
    config = PlantConfig.from_params({**plant.plant, "x0": [plant.theta_start]})
    result = tune_plant(config.build(), config.dt, ExperimentSettings(
        plant.theta_min, plant.theta_max, plant.theta_start, "maximize", plant.max_duration))
    test, validation = result.checks
    assert test.agrees and 0.5 <= test.relative_gain <= 2.0, test.describe()
    assert result.params["omega"] == test.test.omega
    # the designed controller on the plant moved theta_hat as it did on the model
    assert validation.agrees and 0.8 <= validation.ratio <= 1.25, validation.describe()
    assert validation.validation.start == test.test.centre
    again = tune(result.samples, "scheme2", lambda line: None)  # tune --from its recording
    assert again.params == result.params
    assert [r.as_dict() for r in again.checks] == [r.as_dict() for r in result.checks]
    measured = result.samples.experiment()
    untested = tune(dataclasses.replace(measured, settings=dataclasses.replace(
        measured.settings, check_duration=0.0)), "scheme2", lambda line: None)
    assert untested.params == result.params
    assert untested.checks == () and untested.next_test is None
    assert untested.check_note.startswith("not tested on the plant: the dither test needs")


def test_check_duration_must_be_a_number_of_seconds_at_least_0():
    from esc_ros.tuning.experiment import ExperimentError

    with pytest.raises(ExperimentError, match=r"^parameter 'check_duration' = -1\.0 is out of "
                       r"range: must be a finite number >= 0 s"):
        ExperimentSettings(0.0, 1.0, check_duration=-1.0)
