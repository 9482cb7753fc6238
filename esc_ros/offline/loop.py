"""Offline closed-loop simulation: plant and controller in one process, no ROS graph.

It follows the same lockstep protocol as the live plant node, so an offline run and a live
lockstep run of the same configuration produce the same numbers: at step k the plant's output
y_k at t_k = k dt is sampled, the controller answers theta_k, and the plant integrates dt with
theta_k held. Times are carried as integer nanoseconds, as on a ROS clock.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from esc_common.parameters import out_of_range
from esc_ros.core import EscController, EscSignals
from esc_ros.core.clock import seconds, to_nanoseconds
from plant_sim import Plant, PlantOutput


@dataclass(frozen=True)
class Sample:
    step: int
    t_ns: int
    plant: PlantOutput
    signals: EscSignals


def step_times(
    dt: float, duration: float, jitter: float = 0.0, seed: int = 0
) -> Iterator[int]:
    """Sample times in ns: k dt, or with each interval scaled by U(1 - jitter, 1 + jitter)."""
    dt_ns = to_nanoseconds(dt)
    end_ns = to_nanoseconds(duration, "duration")
    if not 0.0 <= jitter < 1.0:
        raise ValueError(out_of_range("jitter", jitter, "in [0, 1)"))
    rng = np.random.default_rng(seed)
    t_ns, k = 0, 0
    while t_ns <= end_ns:
        yield t_ns
        k += 1
        if jitter:
            t_ns += max(1, round(dt_ns * rng.uniform(1.0 - jitter, 1.0 + jitter)))
        else:
            t_ns = k * dt_ns


def run(
    controller: EscController,
    plant: Plant,
    times_ns: Iterator[int],
    on_sample: Callable[[Sample], None] | None = None,
) -> Sample:
    """Run the loop over ``times_ns``; returns the last sample."""
    output = plant.output()
    previous_ns = None
    sample = None
    for k, t_ns in enumerate(times_ns):
        if previous_ns is not None:
            output = plant.step(controller.state.theta, seconds(t_ns - previous_ns))
        controller.step(seconds(t_ns), output.y)
        sample = Sample(k, t_ns, output, controller.signals)
        if on_sample is not None:
            on_sample(sample)
        previous_ns = t_ns
    if sample is None:
        raise ValueError("no sample times: duration must be >= 0")
    return sample


def run_batch(controller, plant, times_ns: Iterator[int],
              on_step: Callable[[int, float, np.ndarray], None] | None = None) -> int:
    """``run`` for a batch (core/batch.py and plant_sim/batch.py): every loop at the same
    times, the same protocol step for step; ``on_step(k, t, y)`` after each controller step.
    Returns the number of steps."""
    y = plant.output()
    previous_ns = None
    steps = 0
    for k, t_ns in enumerate(times_ns):
        if previous_ns is not None:
            y = plant.step(controller.theta, seconds(t_ns - previous_ns))
        controller.step(seconds(t_ns), y)
        if on_step is not None:
            on_step(k, seconds(t_ns), y)
        previous_ns = t_ns
        steps = k + 1
    return steps
