"""The best gains found by hand for the tune's test plants (test/tune_plants.py), and how.

What an engineer who knows ESC and knows the plant (its true lag and curvature) would do with
``esc_ros sweep``: scheme-2 with omega_h = omega_l = omega / 5, settle at a0 / 4, gamma 0; a
grid of 4 dither frequencies (around the one whose plant phase lag is 45 deg) x 4 amplitudes
(3-30 % of the range) x 4 integrator gains (an averaged rate of omega / 20 ... omega / 2.5
from the true curvature) x 4 decay rates (that rate / 16 ... / 2), HAND_SEEDS noise seeds
(default 8) from each of three starts (theta_start, and a tenth of the range either side of
theta*), on the true plant at its own sample rate. The best point is the one with the lowest
95th-percentile time to 1 % among those whose every run got there and stayed.

    HAND_SEEDS=32 python scripts/hand_tuning.py [heater tracker valve culture knee]

prints each plant's best gains, pasted into its TunePlant's hand_gains.
"""

from __future__ import annotations

import itertools
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "test"))

from tune_plants import CULTURE, KNEE, PLANTS, TunePlant  # noqa: E402

from esc_ros.sweep.runner import run_chunk  # noqa: E402
from plant_sim.config import PlantConfig  # noqa: E402

HANDED = {**PLANTS, CULTURE.name: CULTURE, KNEE.name: KNEE}

SEEDS = int(__import__("os").environ.get("HAND_SEEDS", "8"))


def grid(plant: TunePlant) -> list[dict]:
    tau, dead = plant.plant["lag_tau"], plant.plant.get("dead_time", 0.0)
    # 45 deg of plant phase: atan(w tau) + w D = pi / 4, by bisection
    low, high = 0.0, 2.0 * math.pi / (4 * plant.plant["dt"])
    for _ in range(100):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if math.atan(middle * tau) + middle * dead < math.pi / 4 \
            else (low, middle)
    width = plant.theta_max - plant.theta_min
    # |J''(theta*)| of the true map (a polynomial or a table), by central differences
    objective, h = PlantConfig.from_params(plant.plant).objective(), 1e-3 * width
    curvature = abs(float(objective(plant.theta_star + h) - 2.0 * objective(plant.theta_star)
                          + objective(plant.theta_star - h))) / h ** 2
    points = []
    for omega, share, rate, decay in itertools.product(
            low * np.array([0.25, 0.5, 1.0, 1.5]), (0.03, 0.1, 0.2, 0.3),
            (1 / 20, 1 / 10, 1 / 5, 1 / 2.5), (1 / 16, 1 / 8, 1 / 4, 1 / 2)):
        omega = min(float(omega), 2.0 * math.pi / (8 * plant.plant["dt"]))
        a0 = share * width
        k = 2.0 * rate * omega / (a0 * curvature)
        points.append({"scheme": "scheme2", "omega": omega, "omega_h": omega / 5,
                       "omega_l": omega / 5, "a0": a0, "k": k,
                       "decay_rate": decay * rate * omega, "gamma": 0.0,
                       "settle_amplitude": a0 / 4, "eta0_first_y": True,
                       "theta_min": plant.theta_min,
                       "theta_max": plant.theta_max})
    return points


def starts(plant: TunePlant) -> list[float]:
    """Where the plant may be when the controller starts: where it was before the tune, and
    a tenth of the range either side of theta* (gains that only work from one start are
    not gains anyone keeps)."""
    width = plant.theta_max - plant.theta_min
    return [plant.theta_start, *(min(max(plant.theta_star + side * 0.1 * width,
                                         plant.theta_min), plant.theta_max)
                                 for side in (-1.0, 1.0))]


def best(plant: TunePlant, duration: float) -> tuple[dict, float]:
    points = grid(plant)
    runs = [(point, start, seed) for point in points for start in starts(plant)
            for seed in range(SEEDS)]
    entries = [(i, {**point, "theta_hat0": start},
                {**plant.plant, "x0": [start], "seed": seed, "duration": duration,
                 "mode": "lockstep"}) for i, (point, start, seed) in enumerate(runs)]
    rows = run_chunk(entries)
    per_point = len(rows) // len(points)
    scores = []
    for i in range(len(points)):
        times = [row["t_1"] for row in rows[i * per_point:(i + 1) * per_point]]
        scores.append(math.inf if None in times else float(np.percentile(times, 95)))
    index = int(np.argmin(scores))
    return points[index], scores[index]


DURATIONS = {"heater": 20000.0, "tracker": 40.0, "valve": 300.0, "culture": 6000.0,
             "knee": 200.0}


def main(names: list[str]) -> int:
    for name in names or list(HANDED):
        point, score = best(HANDED[name], DURATIONS[name])
        print(f"{name}: 95th percentile time to 1 % {score:.4g} s with")
        print(f"    {point!r}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
