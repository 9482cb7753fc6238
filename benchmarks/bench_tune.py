"""esc_ros tune against cernml-extremum-seeking (Scheinker's ES), side by side.

Three plants the issue names: the paper's Example-1 plant without noise and with noise 0.05,
and a static concave map behind a 50 ms lag sampled at 50 Hz; and a map no polynomial fits,
a PV module's exponential knee behind 20 + 10 ms lags at 50 Hz (test/tune_plants.py KNEE);
and a slow plant with a steep side, a culture's pH against its growth rate behind a 30 s lag
and an 8 s dead time at 1 Hz (CULTURE).
Each controller starts from the same theta with the plant at rest there, on the same noise
seeds; a figure is the 95th percentile over SEEDS seeds of the time from which theta (what
the plant gets) stays within 1 % of theta* to the end of the run.

How each is tuned, fairly in the one direction that matters (cernml gets more help):
* esc_ros: ``esc_ros tune``'s experiment and tests on the plant (their own budget, counted
  apart), then the params file as written. The tune's wall time is measured too.
* cernml: a grid search on the true plant, knowing its curvature at theta*: oscillation
  samples per period x oscillation size (share of the range) x gain (for an averaged step of
  0.1-3 % of the distance per sample) x decay per step (none, or the amplitude falling by e
  over 5, 20 or 100 dither periods), SEARCH_SEEDS seeds each (the noisy case: the slow
  part of that grid on long runs, 2 seeds); the best 95th-percentile time
  among points whose every run got there wins, and is then measured on SEEDS seeds.

Prints figures; asserts nothing.
"""

from __future__ import annotations

import itertools
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "test"))  # the test plants
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # (no DDS here; as every bench)

from tune_plants import CULTURE, KNEE  # noqa: E402

from esc_ros.core import EscConfig, make_controller  # noqa: E402
from esc_ros.tuning.driver import tune_plant  # noqa: E402
from esc_ros.tuning.experiment import ExperimentSettings  # noqa: E402
from plant_sim.config import PlantConfig  # noqa: E402

SEEDS = 8
SEARCH_SEEDS = 3
# samples a dither period, size (share of the range), step a sample (share of the distance),
# decay (dither periods to fall by e; inf: none)
GRID = ((10, 20, 50, 100), (0.01, 0.03, 0.1), (0.001, 0.003, 0.01, 0.03), (math.inf, 100, 20, 5))
EXAMPLE1_STAR = 0.87577  # the paper's theta* (Section 4)

CASES = {
    "Example-1": dict(plant={"model": "example", "example": 1, "dt": 0.1}, range=(0.0, 2.0),
                      start=0.3, star=EXAMPLE1_STAR, curvature=4.74, budget=60.0,
                      duration=2000.0),
    "Example-1, noise 0.05": dict(plant={"model": "example", "example": 1, "dt": 0.1,
                                         "noise_std": 0.05},
                                  range=(0.0, 2.0), start=0.3, star=EXAMPLE1_STAR,
                                  curvature=4.74, budget=60.0, duration=25000.0,
                                  # long runs: the part of the grid that can hold the band
                                  # against this noise (slow decays, slow steps), 2 seeds
                                  grid=((20, 50, 100), (0.03, 0.1), (0.001, 0.003),
                                        (100, 20)), search_seeds=2),
    "concave map, 50 ms lag, 50 Hz": dict(plant={"model": "static_map",
                                                 "polynomial": [1.0, 4.0, -1.0],
                                                 "lag_tau": 0.05, "dt": 0.02,
                                                 "noise_std": 0.01},
                                          range=(0.0, 4.0), start=0.5, star=2.0,
                                          curvature=2.0, budget=20.0, duration=120.0),
}


def _table_case(plant, duration: float) -> dict:
    """A test plant whose map is a table (tune_plants): its optimum and curvature from the
    table itself (a second difference over one knot spacing each side, what cernml's grid
    is sized by)."""
    config = PlantConfig.from_params(plant.plant)
    objective, star = config.objective(), config.optimum(0.0)
    table = plant.plant["map_table"]
    h = table[2] - table[0]
    curvature = abs(objective(star + h) - 2.0 * objective(star) + objective(star - h)) / h**2
    return dict(plant=dict(plant.plant), range=(plant.theta_min, plant.theta_max),
                start=plant.theta_start, star=star, curvature=curvature,
                budget=plant.max_duration, duration=duration)


CASES["PV knee, 20 + 10 ms lags, 50 Hz"] = _table_case(KNEE, 60.0)
CASES["culture pH, 30 s lag + 8 s dead time, 1 Hz"] = _table_case(CULTURE, 6000.0)


def _plant(case: dict, seed: int):
    start = case["start"]
    x0 = [start / 4.0, start / 4.0] if case["plant"]["model"] == "example" else [start]
    return PlantConfig.from_params({**case["plant"], "x0": x0, "seed": seed}).build()


def _time_to_band(t: np.ndarray, theta: np.ndarray, star: float) -> float:
    outside = np.nonzero(np.abs(theta - star) > 0.01 * abs(star))[0]
    if not len(outside):
        return 0.0
    return math.inf if outside[-1] == len(t) - 1 else float(t[outside[-1] + 1])


def esc_ros_run(args) -> float:
    case, params, seed = args
    controller = make_controller(EscConfig.from_params({**params, "theta_hat0": case["start"]}))
    plant = _plant(case, seed)
    dt = case["plant"]["dt"]
    steps = int(case["duration"] / dt)
    thetas, y = np.empty(steps), plant.output().y
    for k in range(steps):
        theta = controller.step(k * dt, y)
        thetas[k] = theta
        y = plant.step(theta, dt).y
    return _time_to_band(np.arange(steps) * dt, thetas, case["star"])


def cernml_run(args) -> float:
    from cernml.extremum_seeking import ExtremumSeeker

    case, (samples, size, gain, decay), seed = args
    seeker = ExtremumSeeker(gain=-gain, oscillation_size=size, oscillation_sampling=samples,
                            decay_rate=decay)
    low, high = case["range"]
    plant = _plant(case, seed)
    dt = case["plant"]["dt"]
    steps = int(case["duration"] / dt)
    thetas = np.empty(steps)
    generator = seeker.make_generator(np.array([case["start"]]),
                                      bounds=(np.array([low]), np.array([high])))
    step = next(generator)
    y = plant.output().y
    for k in range(steps):
        step = generator.send(y)
        theta = float(step.params[0])
        thetas[k] = theta
        y = plant.step(theta, dt).y
    return _time_to_band(np.arange(steps) * dt, thetas, case["star"])


def cernml_grid(case: dict) -> list[tuple]:
    low, high = case["range"]
    width = high - low
    points = []
    for samples, share, per_sample, periods in itertools.product(*case.get("grid", GRID)):
        size = share * width
        # Scheinker's ES averages to theta' = -(gain size^2 w / 2) J'(theta): a step of
        # per_sample of the distance to theta* per sample
        gain = per_sample * samples / (math.pi * size * size * case["curvature"])
        decay = 1.0 if periods == math.inf else math.exp(-1.0 / (periods * samples))
        points.append((samples, size, gain, decay))
    return points


def tune_case(case: dict) -> tuple[dict, float, float]:
    """The tune's params for the case (its tests on the plant included), its wall time and
    its plant time (the experiment's and the tests')."""
    low, high = case["range"]
    plant = _plant(case, 100)
    started = time.perf_counter()
    result = tune_plant(plant, case["plant"]["dt"], ExperimentSettings(
        low, high, case["start"], "maximize", case["budget"]))
    plant_time = float(result.samples.t[-1])
    return result.params, time.perf_counter() - started, plant_time


def _p95(times: list[float]) -> float:
    return float(np.percentile(times, 95, method="inverted_cdf"))


def _seconds(value: float) -> str:
    return "never" if not math.isfinite(value) else f"{value:.4g} s"


def collect(workers: int = 2) -> list[tuple[str, str, str, str]]:
    rows = []
    with ProcessPoolExecutor(workers) as pool:
        for name, case in CASES.items():
            params, wall, plant_time = tune_case(case)
            ours = _p95(list(pool.map(esc_ros_run, [(case, params, s) for s in range(SEEDS)])))
            grid = cernml_grid(case)
            started = time.perf_counter()
            seeds = case.get("search_seeds", SEARCH_SEEDS)
            times = list(pool.map(cernml_run, [(case, point, s) for point in grid
                                               for s in range(seeds)], chunksize=4))
            search = time.perf_counter() - started
            scores = [_p95(times[i * seeds:(i + 1) * seeds]) for i in range(len(grid))]
            best = grid[int(np.argmin(scores))]
            theirs = _p95(list(pool.map(cernml_run, [(case, best, s) for s in range(SEEDS)])))
            ratio = ours / theirs if math.isfinite(theirs) and theirs > 0 else math.nan
            rows.append((f"tune, {name}", f"{wall:.1f} s wall ({plant_time:.4g} s of plant "
                         "time)", "-", "-"))
            rows.append((f"time to 1 %, {name}: esc_ros tuned vs cernml best of "
                         f"{len(grid)} ({search:.0f} s of search)",
                         f"{_seconds(ours)} vs {_seconds(theirs)}",
                         f"{ratio:.2f}x" if math.isfinite(ratio) else "-",
                         "<= 1x (as fast or faster)"))
            print(f"  {name}: cernml best samples {best[0]}, size {best[1]:.3g}, gain "
                  f"{best[2]:.3g}, decay {best[3]:.6f}", flush=True)
    return rows


if __name__ == "__main__":
    for row in collect():
        print(" | ".join(row), flush=True)
