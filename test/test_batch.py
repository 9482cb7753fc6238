"""The batch core and batch plants: loop b of a batch is configuration b run alone.

The reference is the per-loop controller (``make_controller``, with filterpy's KalmanFilter
inside scheme-1) on the per-loop plant (``PlantConfig.build``), stepped by
``simulation.run``: an independent path through the same equations.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, event, given, reject, settings
from hypothesis import strategies as st

from esc_ros.core import EscConfig, make_controller
from esc_ros.core.axes import propose_frequencies
from esc_ros.core.base import SampleRejected
from esc_ros.core.batch import BatchError, BatchEsc, _Selection
from esc_ros.core.kalman import BatchGradientEstimator, GradientEstimator
from esc_ros.core.parameters import CONTROLLER_PARAMETERS
from esc_ros.offline.loop import run, run_batch, step_times
from esc_ros.params import node_params, shipped_params_file
from plant_sim.batch import BatchPlant, BatchPlantError
from plant_sim.config import PLANT_PARAMETERS, PlantConfig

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


def test_a_collapse_while_the_settled_level_is_measured_is_the_same_in_a_batch():
    """The map falls far below the noise 0.5 s after the loop settled, within the level's
    baseline: both forms start the new search at that sample (supervisor.settled_step,
    BatchEsc._settled) and go on alike."""
    config = EscConfig.from_params(_scheme_params("scheme2"))
    still = PlantConfig.from_params({**node_params(REALTIME, "plant"), "duration": 30.0,
                                     "shift": 0.0})
    phases = []
    run(make_controller(config), still.build(), step_times(still.dt, still.duration),
        lambda s: phases.append((s.t_ns / 1e9, s.signals.phase)))
    settled_at = next(t for t, phase in phases if phase == "settled")
    plant = PlantConfig.from_params({**still.to_params(), "shift_at": settled_at + 0.5,
                                     "shift": 0.8})
    batch, batch_plant = BatchEsc([config]), BatchPlant([plant])
    path = []
    run_batch(batch, batch_plant, step_times(plant.dt, plant.duration),
              lambda k, t, y: path.append(batch.theta[0, 0]))
    theta_hat, theta = _alone(config, plant)
    assert np.array(path) == pytest.approx(theta, abs=1e-12, rel=0)
    moved = []
    run(make_controller(config), plant.build(), step_times(plant.dt, plant.duration),
        lambda s: moved.append((s.t_ns / 1e9, s.signals.phase)))
    again = next(t for t, phase in moved if t > settled_at and phase == "seeking")
    assert settled_at + 0.5 < again <= settled_at + 0.6  # within the baseline's 3 periods
    assert int(batch.reseeks[0]) >= 1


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


# --- the guard: every rule of the per-loop form, on configurations drawn at random --------
# Drawn from a fixed seed (the same examples every run) and not shrunk: a failure prints the
# drawn configuration at once, where shrinking one takes many minutes of CI.
RUNAWAY = 100.0  # theta_hat this far from the maps' optima (all within 3): a runaway loop
GUARD = dict(derandomize=True, deadline=None, phases=(Phase.explicit, Phase.generate),
             suppress_health_check=[HealthCheck.too_slow])

def test_every_controller_and_plant_parameter_says_how_a_batch_takes_it():
    """A parameter without a role would be read by the per-loop form only: a sweep and a
    tune's verification would then silently run its default."""
    assert {p.name for p in (*CONTROLLER_PARAMETERS, *PLANT_PARAMETERS)
            if p.batch not in ("loop", "shared", "refused", "none")} == set()


def _uniform(draw, low: float, high: float) -> float:
    return draw(st.floats(low, high, allow_nan=False, allow_infinity=False))


def _per_axis(draw, axes: int, low: float, high: float):
    """One value for every axis, or one per axis (both forms are the user's)."""
    if axes == 1 or draw(st.booleans()):
        return _uniform(draw, low, high)
    return [_uniform(draw, low, high) for _ in range(axes)]


@st.composite
def _loop(draw, scheme: str, omegas: list[float], coupling: str,
          dt: float) -> tuple[dict, dict]:
    """One loop's controller parameters and its plant's, the plant shaped so the loop
    settles, seeks again and probes within the run often enough to cover those paths."""
    axes = len(omegas)
    params = {"scheme": scheme, "omega": omegas if axes > 1 else omegas[0],
              "goal": draw(st.sampled_from(["maximize", "minimize"])),
              "a0": _per_axis(draw, axes, 0.08, 0.5),
              "theta_hat0": _per_axis(draw, axes, -0.5, 1.0),
              "xi0": _per_axis(draw, axes, -0.05, 0.05)}
    spacing = min((b - a for a, b in zip(omegas, omegas[1:], strict=False)), default=math.inf)
    if scheme != "tan":
        params["omega_l"] = _uniform(draw, 0.2, min(1.5, 0.9 * spacing))
        params["omega_h"] = _uniform(draw, 0.2, 2.0)
        if draw(st.booleans()):
            params["eta0_first_y"] = True
        else:
            params["eta0"] = _uniform(draw, -1.0, 1.0)
    if scheme != "classical":
        params["decay_rate"] = _uniform(draw, 0.2, 2.0)
        if draw(st.booleans()):
            params.update(decay_shape="power", decay_exponent=_uniform(draw, 1.0, 2.0))
    if scheme in ("scheme1", "scheme2"):
        params["gamma"] = _uniform(draw, 0.0, 10.0)
        params["decay_coupling"] = coupling
    if scheme == "scheme1":
        params.update(kalman_q=[_uniform(draw, 1e-3, 0.1)
                                for _ in range(draw(st.sampled_from([1, 3])))],
                      kalman_r=_uniform(draw, 1e-3, 0.1), kalman_p0=_uniform(draw, 0.1, 10.0))
    if draw(st.booleans()):  # limits: a box around the start, or only a slew rate
        low = _uniform(draw, 0.1, 1.0)
        params.update(theta_min=-0.5 - low, theta_max=_uniform(draw, 1.2, 3.0))
    if draw(st.booleans()):
        params["slew_rate"] = _per_axis(draw, axes, 0.2, 3.0)
    if scheme != "classical" and draw(st.integers(0, 3)):  # the supervisor, mostly on
        smallest = min(np.atleast_1d(params["a0"]))
        settle = smallest * _uniform(draw, 0.3, 0.8)
        params.update(settle_amplitude=settle, reseek_drop=_uniform(draw, 0.0, 0.2),
                      reseek_sigmas=draw(st.sampled_from([0.0, 2.0])),
                      level_window=draw(st.sampled_from([0.0, 0.5])))
        if draw(st.booleans()):
            params["reseek_amplitude"] = settle * _uniform(draw, 1.2, 3.0)
        if draw(st.booleans()):
            params.update(probe_interval=_uniform(draw, 0.5, 3.0),
                          probe_amplitude=_uniform(draw, 0.01, 0.1),
                          probe_periods=draw(st.integers(1, 4)),
                          probe_threshold=_uniform(draw, 1.0, 6.0))
    sign = 1.0 if params["goal"] == "maximize" else -1.0
    optimum = [_uniform(draw, 0.5, 2.0) for _ in range(axes)]
    # lags well inside a dither period, as a designed loop has them: a loop whose phase
    # lag passes 90 degrees climbs the wrong way and grows every rounding difference
    radian = 1.0 / max(omegas)  # s per radian of the fastest dither
    plant = {"noise_std": draw(st.sampled_from([0.0, 0.005])), "seed": draw(st.integers(0, 9)),
             "lag_tau": draw(st.sampled_from([0.0, 0.1, 0.3])) * radian,
             "lag_tau2": draw(st.sampled_from([0.0, 0.1])) * radian,
             "dead_time": draw(st.sampled_from([0.0, 0.4 * dt, dt])),  # a part of a step, one
             "shift_at": draw(st.sampled_from([math.inf, 6.0])),
             "shift": _per_axis(draw, axes, -0.6, 0.6),
             "drift_rate": draw(st.sampled_from([0.0, 0.02]))}
    if axes == 1:
        peak, curvature = _uniform(draw, 0.0, 5.0), _uniform(draw, 0.3, 3.0)
        steepest = curvature
        c = optimum[0]
        plant.update(model="static_map", polynomial=[sign * (peak - curvature * c * c),
                                                     sign * 2.0 * curvature * c,
                                                     -sign * curvature])
    else:
        root = np.array([[_uniform(draw, -1.0, 1.0) for _ in range(axes)]
                         for _ in range(axes)])
        hessian = -sign * (root @ root.T + 0.5 * np.eye(axes))
        steepest = float(np.max(np.abs(np.linalg.eigvalsh(hessian))))
        plant.update(model="quadratic", centre=optimum, peak=_uniform(draw, 0.0, 5.0), x0=[0.0],
                     hessian=hessian.ravel().tolist())
    # k for an averaged rate k a |J''| / 2 up to half the low-pass corner (a tenth of the
    # dither for tan), as a designed loop has it: a faster loop runs away, and a loop that
    # runs away grows every rounding difference past any tolerance
    slowest = params.get("omega_l", min(omegas) / 5.0) / 2.0
    a0 = np.broadcast_to(params["a0"], (axes,))
    k = [_uniform(draw, 0.1, 1.0) * 2.0 * slowest / (a * steepest) for a in a0]
    params["k"] = k[0] if axes == 1 or draw(st.booleans()) else k
    return params, plant


@st.composite
def _batch(draw, scheme: str, dt: float) -> tuple[list[dict], list[dict]]:
    """1-3 loops of one scheme, axes and decay coupling (what a batch shares)."""
    axes = draw(st.integers(1, 3))
    omegas = propose_frequencies(axes, _uniform(draw, 4.0, 12.0))
    coupling = draw(st.sampled_from(["norm", "per_axis"]))
    loops = draw(st.lists(_loop(scheme, omegas, coupling, dt), min_size=1, max_size=3))
    return [params for params, _ in loops], [plant for _, plant in loops]


@pytest.mark.parametrize("scheme", ["scheme1", "scheme2", "tan", "classical"])
@settings(max_examples=30, **GUARD)
@given(data=st.data(), dt=st.sampled_from([0.02, 0.05]))
def test_any_batch_of_loops_is_each_loop_run_alone(scheme, data, dt):
    """Every scheme; one to three axes; limits; the supervisor's settling, seeking again and
    probes; lags, dead times, noise and moving maps: loop b of the batch is loop b alone,
    theta, theta_hat, the amplitude and xi at every step."""
    controller_params, plant_params = data.draw(_batch(scheme, dt))
    duration = 12.0
    configs = [EscConfig.from_params(params) for params in controller_params]
    plants = [PlantConfig.from_params({**params, "dt": dt, "duration": duration})
              for params in plant_params]
    batch, batch_plant = BatchEsc(configs), BatchPlant(plants, [c.sign for c in configs])
    paths = {"theta_hat": [], "theta": [], "amplitude": [], "xi": []}
    ys = []
    run_batch(batch, batch_plant, step_times(dt, duration),
              lambda k, t, y: [ys.append(y.copy())] + [paths[name].append(
                  getattr(batch, name).copy()) for name in paths])
    for b, (config, plant) in enumerate(zip(configs, plants, strict=True)):
        alone = {name: [] for name in paths}

        def record(sample, alone=alone):
            for name, path in alone.items():
                path.append(np.atleast_1d(getattr(sample.signals, name)))

        try:
            run(make_controller(config), plant.build(), step_times(dt, duration), record)
        except SampleRejected:  # a drawn loop that diverges: the batch's does at that step
            assert not np.isfinite(ys[len(alone["theta"])][b])
            event("diverged")
        if np.max(np.abs(alone["theta_hat"])) > RUNAWAY:  # rounding grows with it: no guard
            reject()
        for name, path in paths.items():
            steps = len(alone[name])
            # 1e-12, relative where a drawn loop has run away to large values
            assert np.array(path)[:steps, b] == pytest.approx(np.array(alone[name]),
                                                              abs=1e-12, rel=1e-12), (b, name)
    event(f"{batch.axes} axes, {batch.size} loops")
    for path, taken in [("settled", (batch.first_settled_at > 0).any()),
                        ("sought again", (batch.reseeks > 0).any()),
                        ("probed", (batch.probe_statistic != 0).any()),
                        ("limited", any(math.isfinite(c.per_axis("theta_max")[0])
                                        or math.isfinite(c.per_axis("slew_rate")[0])
                                        for c in configs))]:
        if taken:
            event(path)


@st.composite
def _plants(draw) -> tuple[str, int, list[dict]]:
    """1-4 plants of one model and input count, everything else drawn per plant."""
    model = draw(st.sampled_from(["example", "polynomial", "map_table", "quadratic",
                                  "rosenbrock"]))
    inputs = draw(st.integers(2, 3)) if model in ("quadratic", "rosenbrock") else 1
    gaps = draw(st.lists(st.floats(0.2, 1.5), min_size=2, max_size=5))  # measured points
    table_thetas = list(-2.0 + np.concatenate([[0.0], np.cumsum(gaps)]))
    plants = []
    for _ in range(draw(st.integers(1, 4))):
        plant = {"noise_std": draw(st.sampled_from([0.0, 0.01])), "seed": draw(st.integers(0, 5)),
                 "shift_at": draw(st.sampled_from([math.inf, 0.0, 1.3])),
                 "shift": _per_axis(draw, inputs, -1.0, 1.0),
                 "shift_offset": draw(st.sampled_from([0.0, 0.4])),
                 "drift_rate": _per_axis(draw, inputs, -0.05, 0.05),
                 "drift_start": draw(st.sampled_from([0.0, 1.0]))}
        if model == "example":
            plant.update(model="example", example=draw(st.integers(1, 2)),
                         x0=[_uniform(draw, -1.0, 1.0), _uniform(draw, -1.0, 1.0)])
        else:
            plant.update(lag_tau=draw(st.sampled_from([0.0, 0.05, 0.5])),
                         lag_tau2=draw(st.sampled_from([0.0, 0.05, 0.3])))
        if model in ("polynomial", "map_table"):
            plant.update(model="static_map", x0=[_uniform(draw, -1.0, 1.0)])
            if model == "polynomial":
                # even degree, negative leading coefficient: J has its global maximum
                degree = draw(st.sampled_from([2, 4]))
                plant["polynomial"] = [*(_uniform(draw, -3.0, 3.0) for _ in range(degree)),
                                       _uniform(draw, -3.0, -0.2)]
            else:
                values = [_uniform(draw, -2.0, 2.0) for _ in table_thetas]
                values[len(values) // 2] = max(values) + _uniform(draw, 0.1, 1.0)  # a top
                plant["map_table"] = [value for pair in zip(table_thetas, values, strict=True)
                                      for value in pair]
        if model in ("quadratic", "rosenbrock"):
            plant.update(model=model, centre=[_uniform(draw, -1.0, 1.0) for _ in range(inputs)],
                         peak=_uniform(draw, -2.0, 2.0), x0=[_uniform(draw, -0.5, 0.5)])
            if model == "quadratic":
                root = np.array([[_uniform(draw, -1.0, 1.0) for _ in range(inputs)]
                                 for _ in range(inputs)])
                plant["hessian"] = (-(root @ root.T) - 0.3 * np.eye(inputs)).ravel().tolist()
            else:
                plant["valley"] = _uniform(draw, 0.5, 20.0)
        plants.append(plant)
    return model, inputs, plants


@settings(max_examples=60, **GUARD)
@given(data=st.data(), dt=st.sampled_from([0.01, 0.05, 0.1]))
def test_any_batch_of_plants_is_each_plant_alone(data, dt):
    """Every model; lags of order 1 and 2; dead times of whole steps, parts of a step and
    several steps; noise; shifts and drifts: y of plant b, at every step, and its optimum."""
    model, inputs, params = data.draw(_plants())
    if model != "example":
        for plant in params:
            plant["dead_time"] = data.draw(st.sampled_from([0.0, 0.3 * dt, dt, 2.5 * dt]))
    configs = [PlantConfig.from_params({**plant, "dt": dt}) for plant in params]
    alone = [config.build() for config in configs]
    batch = BatchPlant(configs)
    ys, expected = [batch.output()], [[plant.output().y for plant in alone]]
    rng = np.random.default_rng(data.draw(st.integers(0, 100)))
    for _ in range(120):
        theta = rng.uniform(-2.0, 3.0, (len(configs), inputs))
        ys.append(batch.step(theta[:, 0] if inputs == 1 else theta, dt))
        expected.append([plant.step(float(row[0]) if inputs == 1 else row, dt).y
                         for plant, row in zip(alone, theta, strict=True)])
    assert np.array(ys) == pytest.approx(np.array(expected), abs=1e-12, rel=1e-12)
    for b, config in enumerate(configs):
        assert batch.optimum()[b] == pytest.approx(config.optimum(batch.t), abs=1e-12,
                                                   nan_ok=True)
    event(model)


@settings(max_examples=40, **GUARD)
@given(data=st.data(), axes=st.integers(1, 3), size=st.integers(1, 4))
def test_the_batch_kalman_step_is_filterpys_for_every_loop(data, axes, size):
    """Eq. (5)'s estimator: random noise densities, sample intervals, measurements and
    amplitudes; some loops skip a step (settled), some turn (a resumed dither) or restart (a
    new search): every loop's mean and covariance are filterpy's for that loop alone."""
    omegas = propose_frequencies(axes, data.draw(st.floats(2.0, 20.0)))
    configs = [EscConfig.from_params({
        "scheme": "scheme1", "omega": omegas, "k": 1.0, "omega_h": 0.1, "omega_l": 0.1,
        "decay_rate": 0.1, "kalman_r": data.draw(st.floats(1e-4, 1.0)),
        "kalman_p0": data.draw(st.floats(1e-2, 10.0)),
        "kalman_q": data.draw(st.lists(st.floats(1e-4, 1.0), min_size=3, max_size=3)),
        }) for _ in range(size)]
    batch = BatchGradientEstimator(configs, np.array([omegas] * size))
    alone = [GradientEstimator(tuple(omegas) if axes > 1 else omegas[0], config.kalman)
             for config in configs]
    rows = st.lists(st.booleans(), min_size=size, max_size=size).map(np.array)
    for _ in range(data.draw(st.integers(5, 60))):
        action = data.draw(st.sampled_from(["step", "step", "step", "rotate", "restart"]))
        chosen = data.draw(rows)
        if action == "step":
            dt = data.draw(st.sampled_from([0.001, 0.01, 0.05, 0.3]))
            y = np.array([data.draw(st.floats(-5.0, 5.0)) for _ in range(size)])
            amplitude = np.array([[data.draw(st.floats(0.0, 1.0)) for _ in range(axes)]
                                  for _ in range(size)])
            batch.step(_Selection(chosen), dt, y, amplitude)
            for b in np.flatnonzero(chosen):
                alone[b].predict(dt)
                alone[b].update(float(y[b]), amplitude[b] if axes > 1 else amplitude[b, 0])
        elif action == "rotate":
            angles = np.array([[data.draw(st.floats(-7.0, 7.0)) for _ in range(axes)]
                               for _ in range(size)])
            batch.rotate(chosen, angles)
            for b in np.flatnonzero(chosen):
                alone[b].rotate(angles[b] if axes > 1 else float(angles[b, 0]))
        else:
            level = np.array([data.draw(st.floats(-3.0, 3.0)) for _ in range(size)])
            batch.restart(chosen, level)
            for b in np.flatnonzero(chosen):
                alone[b].restart(float(level[b]))
        for b, estimator in enumerate(alone):
            state = estimator.get_state()
            assert batch.mean[b] == pytest.approx(state["mean"], abs=1e-12, rel=1e-12)
            assert batch.covariance[b] == pytest.approx(np.array(state["covariance"]),
                                                        abs=1e-12, rel=1e-12)
        event(action)
