"""The batch core and batch plants: loop b of a batch is configuration b run alone.

The reference is the per-loop controller (``make_controller``, with filterpy's KalmanFilter
inside scheme-1) on the per-loop plant (``PlantConfig.build``), stepped by
``simulation.run``: an independent path through the same equations.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from esc_ros.core import EscConfig, make_controller
from esc_ros.core.batch import BatchError, BatchEsc
from esc_ros.params import node_params, shipped_params_file
from esc_ros.simulation import run, run_batch, step_times
from plant_sim.batch import BatchPlant, BatchPlantError
from plant_sim.config import PlantConfig

REALTIME = Path(__file__).parent / "data" / "realtime_reseek.yaml"  # settles and seeks again
FILTERED_VARIANTS = [{}, {"k": 1.5}, {"a0": 0.3, "theta_max": 2.5}, {"slew_rate": 0.5},
                     {"goal": "minimize"}, {"eta0_first_y": True},
                     {"decay_shape": "power", "decay_exponent": 1.5, "gamma": 2.0},
                     {"reseek_sigmas": 3.0, "reseek_amplitude": 0.2},
                     {"probe_interval": 2.0, "probe_amplitude": 0.05, "probe_threshold": 3.0}]


def _scheme_params(scheme: str) -> dict:
    params = {**node_params(REALTIME, "controller"), "scheme": scheme}
    if scheme == "tan":
        params.update(k=0.3)
        del params["omega_h"], params["omega_l"]
    if scheme == "classical":
        for name in ("gamma", "decay_rate", "settle_amplitude", "reseek_drop"):
            del params[name]
    return params


def _variants(scheme: str) -> list[dict]:
    variants = [v for v in FILTERED_VARIANTS if scheme != "tan" or "eta0_first_y" not in v]
    if scheme == "classical":  # no decay and no supervisor to vary
        variants = [v for v in variants
                    if not {"decay_shape", "reseek_sigmas", "probe_interval"} & set(v)]
    return variants


def _alone(config: EscConfig, plant: PlantConfig) -> tuple[list, list]:
    theta_hat, theta = [], []
    run(make_controller(config), plant.build(), step_times(plant.dt, plant.duration),
        lambda s: (theta_hat.append(s.signals.theta_hat), theta.append(s.signals.theta)))
    return theta_hat, theta


@pytest.mark.parametrize("scheme", ["scheme1", "scheme2", "tan", "classical"])
def test_each_loop_of_a_batch_is_its_configuration_run_alone(scheme):
    base = _scheme_params(scheme)
    configs = [EscConfig.from_params({**base, **variant}) for variant in _variants(scheme)]
    plant_base = {**node_params(REALTIME, "plant"), "duration": 30.0}
    # a minimizing loop gets the map upside down (its minimum where the others' maximum is)
    plants = [PlantConfig.from_params({
        **plant_base, "seed": b, "noise_std": 0.002 * b, "lag_tau": 0.05 * (b % 3),
        "polynomial": [-1.0, -4.0, 1.0] if config.goal == "minimize" else [1.0, 4.0, -1.0]})
        for b, config in enumerate(configs)]
    batch, batch_plant = BatchEsc(configs), BatchPlant(plants)
    paths = {"theta_hat": [], "theta": []}
    run_batch(batch, batch_plant, step_times(0.02, 30.0),
              lambda k, t, y: (paths["theta_hat"].append(batch.theta_hat[:, 0].copy()),
                               paths["theta"].append(batch.theta[:, 0].copy())))
    reseeks = []
    for b, (config, plant) in enumerate(zip(configs, plants, strict=True)):
        theta_hat, theta = _alone(config, plant)
        assert np.array(paths["theta_hat"])[:, b] == pytest.approx(theta_hat, abs=1e-12, rel=0)
        assert np.array(paths["theta"])[:, b] == pytest.approx(theta, abs=1e-12, rel=0)
        reseeks.append(int(batch.reseeks[b]))
    if scheme in ("scheme2", "tan"):  # the supervisor's paths were taken, not skipped
        assert max(reseeks) >= 1 and (batch.first_settled_at > 0).any()
        assert batch.probe_statistic[-1] > 0  # the probing loop ran probes to their end


def test_two_axes_of_every_loop_as_alone():
    """n = 2 with the norm and the per-axis decay coupling, on a separable map by hand."""
    path = shipped_params_file(1, "scheme2").with_name("quadratic2_scheme2.yaml")
    base = node_params(path, "controller")
    for coupling in ("norm", "per_axis"):
        configs = [EscConfig.from_params({**base, "decay_coupling": coupling, "gamma": g})
                   for g in (2.0, 8.0)]
        singles = [make_controller(config) for config in configs]
        batch = BatchEsc(configs)

        def j(theta):
            return 5.0 - (theta[..., 0] - 1.0) ** 2 - 2.0 * (theta[..., 1] + 0.5) ** 2

        for k in range(3000):
            t = 0.1 * k
            ys = np.array([j(np.asarray(s.state.theta, dtype=float)) for s in singles])
            for single, y in zip(singles, ys, strict=True):
                single.step(t, float(y))
            batch.step(t, j(batch.theta) if k else ys)
        for b, single in enumerate(singles):
            assert batch.theta_hat[b] == pytest.approx(single.state.theta_hat, abs=1e-12)
            assert batch.amplitude[b] == pytest.approx(single.state.amplitude, abs=1e-12)


def test_plants_of_a_batch_are_the_plants_alone_with_their_own_noise():
    example = node_params(shipped_params_file(1, "scheme2"), "plant")
    configs = [PlantConfig.from_params({**example, "noise_std": 0.05, "seed": s, **extra})
               for s, extra in enumerate([{}, {"shift_at": 5.0, "shift": 0.3},
                                          {"drift_rate": 1e-3, "example": 2}, {"seed": 0}])]
    alone = [config.build() for config in configs]
    batch = BatchPlant(configs)
    ys = [batch.output()]
    expected = [[plant.output().y for plant in alone]]
    for k in range(3000):  # several noise blocks (NOISE_BLOCK = 1024)
        theta = np.array([0.5 + 0.1 * np.sin(0.01 * k * (b + 1)) for b in range(4)])
        ys.append(batch.step(theta, 0.1))
        expected.append([plant.step(float(theta[b]), 0.1).y for b, plant in enumerate(alone)])
    assert np.array(ys) == pytest.approx(np.array(expected), abs=1e-12, rel=0)
    ys = np.array(ys)
    assert not np.allclose(ys[:, 0], ys[:, 1])  # own streams: seed 0 and seed 1 differ
    assert batch.optimum()[1] == pytest.approx(configs[1].optimum(batch.t))
    assert batch.optimum()[2] == pytest.approx(configs[2].optimum(batch.t))


@pytest.mark.parametrize("model", ["quadratic", "rosenbrock"])
def test_plants_of_several_inputs_are_the_plants_alone(model):
    base = {"model": model, "centre": [1.0, -0.5], "peak": 3.0, "lag_tau": 0.3,
            "noise_std": 0.01, "x0": [0.2]}
    extras = [{}, {"shift_at": 2.0, "shift": [0.3, -0.1], "shift_offset": 0.5},
              {"drift_rate": [1e-2, 0.0], "seed": 4, "lag_tau": 0.0}]
    if model == "quadratic":
        extras.append({"hessian": [-2.0, 0.5, 0.5, -1.0]})
    else:
        extras.append({"valley": 3.0})
    configs = [PlantConfig.from_params({**base, **extra}) for extra in extras]
    alone = [config.build() for config in configs]
    batch = BatchPlant(configs)
    ys, expected = [batch.output()], [[plant.output().y for plant in alone]]
    for k in range(500):
        theta = np.array([[0.5 + 0.2 * np.sin(0.05 * k * (b + 1)), -0.2 * np.cos(0.03 * k)]
                          for b in range(len(configs))])
        ys.append(batch.step(theta, 0.1))
        expected.append([plant.step(theta[b], 0.1).y for b, plant in enumerate(alone)])
    assert np.array(ys) == pytest.approx(np.array(expected), abs=1e-12, rel=0)
    assert batch.optimum()[1] == pytest.approx(configs[1].optimum(batch.t))
    assert batch.optimum()[2] == pytest.approx(configs[2].optimum(batch.t))


def test_plants_with_dead_times_and_second_lags_are_the_plants_alone():
    """Dead times that are whole steps, fractions of one, none; with a lag and without; a
    second lag (order 2), equal to the first or not."""
    configs = [PlantConfig.from_params({"model": "static_map", "polynomial": [1.0, 4.0, -1.0],
                                        "lag_tau": tau, "lag_tau2": tau2, "dead_time": dead,
                                        "x0": [0.3], "noise_std": 0.01, "seed": b})
               for b, (tau, tau2, dead) in enumerate([
                   (0.5, 0.0, 0.0), (0.5, 0.0, 0.3), (0.0, 0.0, 0.25), (2.0, 0.0, 1.05),
                   (0.0, 0.0, 0.0), (1.0, 0.4, 0.0), (0.5, 0.5, 0.3), (0.0, 0.3, 0.0)])]
    alone = [config.build() for config in configs]
    batch = BatchPlant(configs)
    ys, expected = [batch.output()], [[plant.output().y for plant in alone]]
    rng = np.random.default_rng(0)
    for _ in range(300):
        theta = rng.uniform(-1.0, 3.0, len(configs))
        ys.append(batch.step(theta, 0.1))
        expected.append([plant.step(float(theta[b]), 0.1).y for b, plant in enumerate(alone)])
    assert np.array(ys) == pytest.approx(np.array(expected), abs=1e-12, rel=0)


@pytest.mark.parametrize(("build", "message"), [
    (lambda: BatchEsc([EscConfig.from_params(_scheme_params("scheme2")),
                       EscConfig.from_params(_scheme_params("tan"))]),
     "parameter 'scheme' differs between the loops of a batch"),
    (lambda: BatchPlant([PlantConfig.from_params({"model": "quadratic", "centre": [1, 2]}),
                         PlantConfig.from_params({"model": "static_map"})]),
     "parameter 'model' differs between the plants of a batch"),
])
def test_what_a_batch_cannot_run_is_refused_by_name(build, message):
    with pytest.raises((BatchError, BatchPlantError), match=message.replace("(", r"\(")):
        build()
