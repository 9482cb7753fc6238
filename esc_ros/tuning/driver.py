"""The whole tune against a plant object in lockstep, as the tune node runs it on a lockstep
plant: the experiment, the design, then each dither test and validation it asks for,
judged, until it is done. For a simulated plant or a user's model (``output()`` and
``step(theta, dt)``, each with ``.y``, as plant_sim's plants): the tests' and the
benchmarks' tune, ROS-free.
"""

from __future__ import annotations

from collections.abc import Callable

from esc_ros.tuning.experiment import Experiment, ExperimentSettings
from esc_ros.tuning.pipeline import Samples, TuneResult, advance, tune


def run_experiment(plant, dt: float, settings: ExperimentSettings) -> tuple[Experiment, float]:
    """The experiment on ``plant``, stepped every dt s; with the y that answered its last
    theta (the next sample)."""
    experiment = Experiment(settings)
    y, k = plant.output().y, 0
    while not experiment.done:
        y = plant.step(experiment.step(k * dt, y), dt).y
        k += 1
    return experiment, y


def tune_plant(plant, dt: float, settings: ExperimentSettings, scheme: str = "scheme2",
               progress: Callable[[str], None] = lambda line: None) -> TuneResult:
    """The tune on ``plant`` (NoOptimum as ``tune`` raises it)."""
    experiment, y = run_experiment(plant, dt, settings)
    measured = Samples.from_experiment(experiment)
    result = tune(measured, scheme, progress)
    origin, k = experiment.t[0], len(experiment.t)
    after: list[tuple[float, float, float]] = []
    checks: list[float] = []
    theta = experiment.theta[-1]
    while result.next_test is not None:
        test = result.next_test.started(k * dt - origin, theta)
        answer = test.answerer()
        checks.append(test.begin)
        while not after or after[-1][0] < test.end:
            t = k * dt - origin
            theta = answer(t, y)
            after.append((t, theta, y))
            y = plant.step(theta, dt).y
            k += 1
        result = advance(result, measured.joined(after, tuple(checks)), progress)
    return result
