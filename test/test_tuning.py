"""The tune (esc_ros/tuning): the design rules against hand computations, identification
against plants whose parameters are known, the experiment's promises, and the whole path
(experiment -> model -> design -> verification -> params file -> controller) on three plants
unlike the paper's and unlike each other (tune_plants.py), ROS-free. The same path over ROS
topics is test_tune_live.py."""

from __future__ import annotations

import cmath
import math

import numpy as np
import pytest
from tune_plants import PLANTS, run_controller, run_experiment, time_to_1_percent

from esc_ros.core import EscConfig
from esc_ros.params import node_params
from esc_ros.tuning import design as rules
from esc_ros.tuning.experiment import Experiment, ExperimentError, ExperimentSettings
from esc_ros.tuning.identify import IdentifyError, NoOptimum, PlantModel, check_optimum, identify
from esc_ros.tuning.pipeline import Samples, tune
from esc_ros.tuning.report import write
from plant_sim.objectives import PolynomialObjective
from plant_sim.plants import StaticMapPlant


def _model(**changes) -> PlantModel:
    """J = 10 - 2 (theta - 3)^2 behind a lag: every number the rules need, known."""
    values = dict(tau=0.1, tau2=0.0, dead_time=0.0, map_coefficients=(-8.0, 12.0, -2.0), degree=2,
                  noise_std=0.01, noise_correlation=0.0, noise_white=True, fit_r2=1.0,
                  sample_period=0.01, theta_min=0.0, theta_max=10.0, goal="maximize",
                  theta_best=3.0, y_best=10.0, curvature=4.0, samples=1000)
    return PlantModel(**{**values, **changes})


# -- the rules, by hand ------------------------------------------------------------------

@pytest.mark.parametrize(("tau", "dead_time", "period", "expected"), [
    (0.2, 0.0, 0.001, math.tan(math.radians(45.0)) / 0.2),  # the lag alone: w tau = tan 45
    (0.0, 0.5, 0.001, math.radians(45.0) / 0.5),  # the dead time alone: w D = pi / 4
    (0.0, 0.0, 0.1, 2.0 * math.pi / (16 * 0.1)),  # no lag: 16 samples a period
])
def test_the_dither_frequency_puts_the_plant_at_45_degrees_or_16_samples_a_period(
        tau, dead_time, period, expected):
    assert rules.dither_frequency(tau, dead_time, period) == pytest.approx(expected, rel=1e-9)


def test_the_loop_gain_is_the_in_phase_part_of_plant_times_high_pass():
    """c_loop = Re(G(jw) H(jw)): the demodulated average of the dither's path, computed
    from the transfer functions, not from the rule's gain-and-phase formula."""
    omega, omega_h, tau, dead_time = 2.0, 0.4, 0.25, 0.1
    plant = cmath.exp(-1j * omega * dead_time) / (1.0 + 1j * omega * tau)
    high_pass = 1j * omega / (1j * omega + omega_h)
    assert rules.loop_gain(omega, omega_h, tau, dead_time) == pytest.approx(
        (plant * high_pass).real, rel=1e-12)


def test_the_loop_gain_with_a_second_lag_is_its_transfer_function_too():
    omega, omega_h, tau, tau2, dead_time = 1.5, 0.3, 0.8, 0.2, 0.05
    plant = cmath.exp(-1j * omega * dead_time) / ((1.0 + 1j * omega * tau) *
                                                   (1.0 + 1j * omega * tau2))
    high_pass = 1j * omega / (1j * omega + omega_h)
    assert rules.loop_gain(omega, omega_h, tau, dead_time, tau2=tau2) == pytest.approx(
        (plant * high_pass).real, rel=1e-12)
    # and the frequency rule puts the whole lag at 45 degrees
    w = rules.dither_frequency(tau, dead_time, 1e-3, tau2)
    assert math.atan(w * tau) + math.atan(w * tau2) + w * dead_time == pytest.approx(
        math.pi / 4, abs=1e-9)


def test_the_scheme2_rules_by_hand():
    model = _model()
    params = rules.design(model, "scheme2").params()
    omega = 1.0 / 0.1  # tan 45 deg / tau; 2 pi / (16 Ts) = 39 is above it
    corner = omega / 5.0
    c_loop = (1.0 / (1.0 + 1j * omega * 0.1) * (1j * omega / (1j * omega + corner))).real
    rate = corner / 2.0
    band = 0.01 * (3.0 - 0.15 * 10.0)  # 1 % of theta* after a move of 15 % of the range to 0
    a0 = 0.05 * 10.0  # the quadratic map has no steep side; the noise asks for less:
    assert 4.0 * 0.01 * math.sqrt(rate * 0.01 * 4.0) / (c_loop * 4.0 * band) < a0
    assert params["omega"] == pytest.approx(omega)
    assert params["omega_h"] == params["omega_l"] == pytest.approx(corner)
    assert params["a0"] == pytest.approx(a0)
    assert params["k"] == pytest.approx(2.0 * rate / (a0 * c_loop * 4.0))
    assert params["decay_rate"] == pytest.approx(rate / 8.0)
    assert params["gamma"] == pytest.approx(3.0 / (0.5 * a0 * 4.0 * 5.0 * band * c_loop))
    assert params["settle_amplitude"] == pytest.approx(a0 / 4.0)
    assert params["reseek_drop"] == pytest.approx(0.5 * 4.0 * (2.0 * band) ** 2)
    assert params["level_window"] == pytest.approx(4.0 * 2.0 * math.pi / omega)
    assert (params["theta_hat0"], params["theta_min"], params["theta_max"]) == (3.0, 0.0, 10.0)
    assert params["eta0_first_y"] is True


def test_the_amplitude_keeps_off_a_steep_side_and_grows_for_noise():
    """J'' grows steeply past theta* (a quartic term): a0 shrinks until |J''| over theta* +-
    2 a0 is within 3x its value at theta*; on a noisy plant it grows past 5 % of the range."""
    x = np.polynomial.Polynomial([-3.0, 1.0])
    j = 10.0 - 2.0 * x**2 - 2.0 * x**4  # J''(3) = -4 as before, -4 - 24 (theta - 3)^2 away
    steep = _model(map_coefficients=tuple(j.coef))
    j2 = j.deriv(2)
    a0 = rules.design(steep).get("a0")
    points = np.linspace(3.0 - 2.0 * a0, 3.0 + 2.0 * a0, 101)
    assert a0 < 0.5 and np.abs(j2(points)).max() <= 3.0 * steep.curvature + 1e-9
    noisy = rules.design(_model(noise_std=0.2)).get("a0")
    assert 0.5 < noisy <= min(0.25 * 10.0, 0.8 * 3.0)  # the range share, the limit


@pytest.mark.parametrize("scheme", ["scheme1", "scheme2", "classical", "tan"])
def test_every_scheme_gets_a_valid_configuration(scheme):
    params = rules.design(_model(), scheme).params()
    config = EscConfig.from_params(params)
    assert config.scheme == scheme and config.theta_min == 0.0 and config.theta_max == 10.0


# -- identification against known plants ------------------------------------------------

@pytest.mark.parametrize(("tau", "dead_time", "coefficients", "noise", "star"), [
    (0.5, 0.0, (1.0, 4.0, -1.0), 0.01, 2.0),
    (0.05, 0.2, (0.0, 0.0, 3.0, -1.0), 0.02, 2.0),  # cubic: asymmetric
    (3.0, 1.0, (5.0, 0.0, 0.5, 0.0, -0.125), 0.005, math.sqrt(2.0)),  # quartic, in [0.5, 3]
])
def test_identification_recovers_lag_dead_time_map_and_noise(tau, dead_time, coefficients,
                                                            noise, star):
    objective = PolynomialObjective(coefficients)
    plant = StaticMapPlant(objective, tau, 1.0, noise, 3, dead_time=dead_time)
    dt = 0.01 if tau < 0.1 else 0.05 if tau < 1.0 else 0.2  # ten samples or more a tau
    experiment = Experiment(ExperimentSettings(0.5, 3.0, 1.0, "maximize", 120.0 * max(tau, 0.1)))
    y, k = plant.output().y, 0
    while not experiment.done:
        y = plant.step(experiment.step(k * dt, y), dt).y
        k += 1
    t, theta, ys = experiment.samples()
    model = identify(t, theta, ys, "maximize", experiment.tau, experiment.dead_time)
    assert model.tau2 == 0.0 and model.tau == pytest.approx(tau, rel=0.1)  # order 1
    assert model.dead_time == pytest.approx(dead_time, abs=max(0.1 * tau, 2 * dt))
    assert model.theta_best == pytest.approx(star, abs=0.01 * 2.5)
    assert model.curvature == pytest.approx(abs(objective._poly.deriv(2)(star)), rel=0.1)
    assert model.noise_std == pytest.approx(noise, rel=0.2) and model.noise_white
    assert model.y_best == pytest.approx(objective(star), abs=3 * noise)


def test_identification_finds_a_lag_of_order_two():
    """Two lags in series (1 s and 0.4 s) behind 0.2 s: the fit takes order 2. How the lag
    splits between tau, tau2 and D the samples hardly say; what the design uses, the phase
    and gain of the lag at the dither frequency, they do."""
    objective = PolynomialObjective((1.0, 4.0, -1.0))
    plant = StaticMapPlant(objective, 1.0, 1.0, 0.005, 7, dead_time=0.2, lag_tau2=0.4)
    experiment = Experiment(ExperimentSettings(0.5, 3.5, 1.0, "maximize", 200.0))
    y, k = plant.output().y, 0
    while not experiment.done:
        y = plant.step(experiment.step(k * 0.1, y), 0.1).y
        k += 1
    model = identify(*experiment.samples(), "maximize", experiment.tau, experiment.dead_time)
    assert model.tau2 > 0.0
    omega = rules.dither_frequency(model.tau, model.dead_time, 0.1, model.tau2)
    true_phase = math.atan(omega * 1.0) + math.atan(omega * 0.4) + omega * 0.2
    assert math.degrees(rules.phase_lag(omega, model.tau, model.dead_time, model.tau2)) == \
        pytest.approx(math.degrees(true_phase), abs=5.0)
    true_gain = 1.0 / (math.hypot(1.0, omega) * math.hypot(1.0, 0.4 * omega))
    model_gain = 1.0 / (math.hypot(1.0, omega * model.tau) * math.hypot(1.0, omega * model.tau2))
    assert model_gain == pytest.approx(true_gain, rel=0.05)
    assert model.theta_best == pytest.approx(2.0, abs=0.02)


def test_identification_from_a_recording_needs_no_first_guess():
    """What --from does with someone else's recording: no lag estimate to start from."""
    objective = PolynomialObjective((1.0, 4.0, -1.0))
    plant = StaticMapPlant(objective, 0.3, 1.0, 0.01, 5)
    experiment = Experiment(ExperimentSettings(0.0, 4.0, 1.0, "maximize", 40.0))
    y, k = plant.output().y, 0
    while not experiment.done:
        y = plant.step(experiment.step(k * 0.02, y), 0.02).y
        k += 1
    model = identify(*experiment.samples(), "maximize")
    assert model.tau == pytest.approx(0.3, rel=0.1) and model.theta_best == pytest.approx(
        2.0, abs=0.03)


# -- what the experiment promises --------------------------------------------------------

@pytest.mark.parametrize("name", list(PLANTS))
def test_the_experiment_stays_in_range_and_in_time(name):
    plant = PLANTS[name]
    experiment = run_experiment(plant)
    t, theta, _ = experiment.samples()
    assert plant.theta_min <= theta.min() and theta.max() <= plant.theta_max
    assert t[-1] - t[0] <= plant.max_duration
    # once the step has shown the lag, every move is a ramp of at least one tau: theta goes
    # no faster than across the whole range in tau
    known = t > experiment.stage_started["coarse"]
    width = plant.theta_max - plant.theta_min
    assert np.all(np.abs(np.diff(theta))[known[1:]] <=
                  width * np.diff(t)[known[1:]] / experiment.tau + 1e-9)


@pytest.mark.parametrize(("tau", "change"), [(300.0, 0.5), (2000.0, -0.3)])
def test_a_hold_s_drift_is_the_exponential_it_follows(tau, change):
    """y = 2 + b exp(-t / tau) sampled every 10 s over 1500 s, without noise (the drift
    after a fast response, two time scales): the fit's tau is the grid point nearest tau
    (60 points, 13 % apart), and a tau that near leaves the change still to come,
    b exp(-1490 / tau), within 30 % and the end 2 within twice that; noise alone (standard
    deviation 0.01) explains less than 5^2 of its variances."""
    from esc_ros.tuning.experiment import fit_drift

    t = np.arange(150) * 10.0
    drift = fit_drift(t, 2.0 + change * np.exp(-t / tau))
    assert abs(math.log(drift.tau / tau)) <= 0.5 * math.log(1500.0) / 59 + 1e-9
    still = change * math.exp(-t[-1] / tau)
    assert drift.to_come == pytest.approx(-still, rel=0.3)
    assert abs(drift.final - 2.0) <= 2.0 * abs(still)
    noise = 0.01 * np.random.default_rng(5).standard_normal(len(t))
    assert fit_drift(t, 2.0 + noise).explained < (5.0 * 0.01) ** 2


def test_past_the_floor_nothing_more_is_tried():
    """y_floor: once y falls past it, theta goes straight back and never again reaches the
    theta where it happened, or beyond it; the model's range ends short of it."""
    plant = PLANTS["tracker"]  # y < 420 W below about 6 V and above about 42.7 V
    experiment = run_experiment(plant, y_floor=420.0)
    t, theta, y = experiment.samples()
    assert len(experiment.floor_at) == 2, experiment.notes
    for floor in experiment.floor_at:
        crossed = next(i for i in range(1, len(y)) if theta[i - 1] == floor and y[i] < 420.0)
        side = np.sign(floor - plant.theta_star)
        assert np.all(side * (theta[crossed:] - floor) < 0.0)
    low, high = sorted(experiment.floor_at)
    model = identify(t, theta, y, "maximize", experiment.tau, experiment.dead_time,
                     tuple(experiment.floor_at), experiment.best_level().theta)
    assert low < model.theta_min and model.theta_max < high
    assert model.theta_best == pytest.approx(30.0, abs=0.3)


@pytest.mark.parametrize(("settings", "message"), [
    (dict(theta_min=1.0, theta_max=1.0), "the range must have a width > 0"),
    (dict(theta_min=0.0, theta_max=1.0, theta_start=2.0), "'theta_start' = 2 is out of range"),
    (dict(theta_min=0.0, theta_max=1.0, max_duration=0.0), "'max_duration' = 0 is out of"),
    (dict(theta_min=0.0, theta_max=math.inf), "'theta_max' = inf is out of range"),
    (dict(theta_min=0.0, theta_max=1.0, goal="up"), "'goal' = 'up' is out of range"),
])
def test_bad_settings_are_refused_by_name(settings, message):
    with pytest.raises(ExperimentError, match=message):
        ExperimentSettings(**settings)


def test_a_y_that_is_not_a_number_ends_the_experiment_with_a_line():
    experiment = Experiment(ExperimentSettings(0.0, 1.0))
    for k in range(5):
        experiment.step(0.1 * k, 1.0)
    with pytest.raises(ExperimentError, match="topic y: 20 samples in a row are not finite"):
        for k in range(5, 40):
            experiment.step(0.1 * k, math.nan)


def test_a_flat_map_and_an_optimum_on_a_limit_are_stated():
    t = np.arange(0.0, 20.0, 0.05)
    theta = 0.2 + 0.15 * np.floor(t / 4.0)  # five levels, 0.2 ... 0.8
    rng = np.random.default_rng(1)
    with pytest.raises(NoOptimum, match=r"flat over \[0.2, 0.8\].*better end is theta_"):
        check_optimum(identify(t, theta, 5.0 + 0.01 * rng.standard_normal(len(t))))
    ramp = np.repeat(np.linspace(0.0, 1.0, 20), 20)
    t = np.arange(len(ramp)) * 0.05
    with pytest.raises(NoOptimum, match="best point is on the limit theta_max = 1"):
        check_optimum(identify(t, ramp, 3.0 * ramp + 0.001 * rng.standard_normal(len(t))))
    with pytest.raises(IdentifyError, match="theta never moved"):
        identify(t, np.full(len(t), 0.5), rng.standard_normal(len(t)))
    with pytest.raises(IdentifyError, match="2 levels of theta: at least 3"):
        identify(t, np.where(t < 10.0, 0.2, 0.8), rng.standard_normal(len(t)))


# -- the whole path on three plants -----------------------------------------------------

@pytest.fixture(scope="module", params=list(PLANTS))
def tuned(request, tmp_path_factory):
    plant = PLANTS[request.param]
    result = tune(Samples.from_experiment(run_experiment(plant)), progress=lambda _: None)
    folder = tmp_path_factory.mktemp(plant.name)
    write(result, folder / "tuned.yaml", overwrite=False, use_sim_time=True)
    return plant, result, node_params(folder / "tuned.yaml", "controller"), folder


def test_the_params_file_is_what_the_controller_takes(tuned):
    _plant, result, params, folder = tuned
    assert "    use_sim_time: true" in (folder / "tuned.yaml").read_text()
    assert params == result.params  # every value exactly, floats as written
    EscConfig.from_params(params)
    report = (folder / "tuned.md").read_text()
    assert "## Model" in report and "## Predicted" in report and "tuned.png" in report
    assert (folder / "tuned.png").stat().st_size > 10_000


def test_the_tuned_controller_converges_holds_and_finds_a_moved_optimum(tuned):
    """From where the tune left the plant: within 1 % of theta* and staying, a mean loss of
    y below 0.5 % of |y*| while settled, and after the optimum moves (inside the range)
    within 1 % of the new one."""
    plant, result, params, _ = tuned
    params = {k: v for k, v in params.items() if k != "use_sim_time"}
    moved_at = result.prediction.move_at
    run = run_controller(plant, params, moved_at)
    assert run.time_to(0.01, plant.theta_star, 0.0, moved_at) < 0.5 * moved_at
    settled = run.settled & (run.t < moved_at)
    assert settled.any()
    assert plant.y_star - run.y[settled].mean() < 0.005 * abs(plant.y_star)
    assert run.time_to(0.01, plant.theta_star + plant.shift, moved_at) < 0.5 * moved_at
    # zero steady oscillation once settled: theta is held still
    assert np.ptp(run.theta[settled][-10:]) == 0.0


def test_the_tuned_gains_reach_1_percent_within_3x_the_best_found_by_hand(tuned):
    """From where the plant was before the tune, the same 8 noise seeds: the 95th percentile
    time to 1 % of the tuned gains against the best gains found by hand for this plant
    (tune_plants.HAND: scripts/hand_tuning.py's grid search on the true plant)."""
    plant, result, params, _ = tuned
    duration = result.prediction.move_at  # both settle well within it
    times = {name: time_to_1_percent(plant, gains, duration)
             for name, gains in (("tuned", params), ("hand", plant.hand))}
    assert times["tuned"] <= 3.0 * times["hand"] < math.inf, times


def test_a_design_the_verification_says_holds_the_band_beats_one_it_says_never_does():
    """Two designs on the model: one whose runs all get theta within 1 % by 5 s, a tenth of
    them ending 0.9 % off; one that never stops dithering (theta never stays within 1 %,
    theta_hat ends 0.1 % off in every run). The second would be refused (its score is inf);
    the first is ranked before it, whatever their misses (a realtime tracker's tune chose
    the second and wrote no file)."""
    from esc_ros.tuning.predict import VARIANTS, Prediction

    def rows(t_1, error_final):
        return [{"t_1_theta": t_1, "t_1": t_1, "error_final": error_final(i),
                 "diverged": False, "parked": False, "loss_y": 0.0} for i in range(32)]

    holds = Prediction({v.name: rows(5.0, lambda i: 0.009 if i % 10 == 0 else 0.001)
                        for v in VARIANTS}, 100.0, 50.0)
    swings = Prediction({v.name: rows(None, lambda i: 0.001) for v in VARIANTS}, 100.0, 50.0)
    assert holds.misses > swings.misses == 0 and math.isinf(swings.score)
    assert holds.rank < swings.rank
