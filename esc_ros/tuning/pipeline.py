"""From an experiment's samples to a verified design: identify, check, design, refine, and
test on the plant.

The same path for a live experiment (the tune node hands over its ``Experiment``) and for a
recording (``esc_ros tune --from``): both become ``Samples``, and from there everything is a
pure function of them, so a recording tuned twice gives the same files byte for byte. The
design's dither test (check.py) runs on the plant after the design: ``tune`` leaves it in
``TuneResult.next_test``; the tune node sends it, and ``advance`` judges its samples (and,
when the plant did not follow, designs again with a slower dither and plans the next test).
A recording keeps when each test began (``Samples.checks``), so ``tune`` replays them.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from esc_ros import topics
from esc_ros.sweep.outcome import LOSS_BAND
from esc_ros.tuning import check
from esc_ros.tuning.check import CheckRound, DitherTest, Validation, ValidationRound
from esc_ros.tuning.design import Design, design
from esc_ros.tuning.experiment import Experiment, ExperimentSettings
from esc_ros.tuning.identify import NoOptimum, PlantModel, check_optimum, identify, lagged
from esc_ros.tuning.predict import VARIANTS, Prediction, refine, theta_hat_band

METADATA_KEY = "tune"  # the tune node's record in a recording's esc_ros metadata


@dataclass(frozen=True)
class Samples:
    """Every sample of an experiment: y_k taken at t_k (s, from the first) and theta_k sent in
    answer; with what the experiment learned while running (when it is known)."""

    t: np.ndarray
    theta: np.ndarray
    y: np.ndarray
    settings: ExperimentSettings
    first_tau: float | None = None
    first_dead_time: float = 0.0
    floors: tuple[float, ...] = ()
    best_seen: float | None = None
    # (theta, mean y, steady: 1.0 if y had stopped moving, else 0.0, samples in the mean,
    # dwelt there for s, the time constant of its slow drift in s or 0) of the staircase's
    # levels
    levels: tuple[tuple[float, ...], ...] = ()
    notes: tuple[str, ...] = ()
    # the experiment's last sample's t (None: all are the experiment's); after it, the plant
    # time each dither test began (s, as t)
    experiment_end: float | None = None
    checks: tuple[float, ...] = ()
    # the step's slow drift's time constant (s) when it showed two time scales, else 0
    step_slow_tau: float = 0.0

    @classmethod
    def from_experiment(cls, experiment: Experiment) -> Samples:
        t, theta, y = experiment.samples()
        best = experiment.best_level()
        return cls(t - t[0], theta, y, experiment.settings, experiment.tau,
                   experiment.dead_time, tuple(experiment.floor_at),
                   None if best is None else best.theta,
                   tuple((level.theta, level.y, float(level.steady), float(level.count),
                          level.held, level.drift_tau) for level in experiment.levels),
                   tuple(experiment.notes), step_slow_tau=experiment.slow_tau)

    def estimates(self) -> dict:
        """What ``from_recording`` reads back from a recording's metadata."""
        s = self.settings
        return {"theta_start": s.theta_start, "max_duration": s.max_duration,
                "y_floor": s.y_floor, "check_duration": s.check_duration,
                "experiment_end": float(self.experiment().t[-1]),
                "checks": list(self.checks),
                "first_tau": self.first_tau, "first_dead_time": self.first_dead_time,
                "floors": list(self.floors), "best_seen": self.best_seen,
                "levels": [list(level) for level in self.levels], "notes": list(self.notes),
                "step_slow_tau": self.step_slow_tau}

    @classmethod
    def from_recording(cls, path: str | Path, theta_min: float, theta_max: float,
                       goal: str = "maximize", y_topic: str = topics.Y,
                       theta_topic: str = topics.THETA) -> Samples:
        """The samples of a recording: each y with the theta in effect until the next y (the
        last theta logged before it). A recording of the tune node's also brings back its
        settings and what its experiment learned."""
        from esc_ros.recording.reader import read_run

        run = read_run(path)
        y, theta = run[y_topic], run[theta_topic]
        if theta.values.ndim > 1 and theta.values.shape[1] != 1:
            raise ValueError(f"topic {theta_topic}: {theta.values.shape[1]} axes; tune "
                             "identifies one theta")
        theta_values = theta.values.reshape(-1)
        following = np.append(y.t_ns[1:], np.iinfo(np.int64).max)
        index = np.searchsorted(theta.t_ns, following, side="left") - 1
        keep = index >= 0
        if not keep.any():
            raise ValueError(f"{path}: no {theta_topic} message comes before the last "
                             f"{y_topic}: there is no experiment to identify")
        t = (y.t_ns[keep] - y.t_ns[keep][0]) / 1e9
        commands = theta_values[index[keep]]
        known = run.metadata.get(METADATA_KEY) or {}
        settings = ExperimentSettings(
            theta_min, theta_max, known.get("theta_start", float(commands[0])), goal,
            known.get("max_duration", max(float(t[-1]), 1e-9)), known.get("y_floor"),
            known.get("check_duration", 0.0))
        return cls(t, commands, y.values.reshape(-1)[keep], settings,
                   known.get("first_tau"), known.get("first_dead_time", 0.0),
                   tuple(known.get("floors", ())), known.get("best_seen"),
                   tuple(tuple(level) for level in known.get("levels", ())),
                   tuple(known.get("notes", ())), known.get("experiment_end"),
                   tuple(known.get("checks", ())), known.get("step_slow_tau", 0.0))

    def joined(self, after: list[tuple[float, float, float]],
               checks: tuple[float, ...]) -> Samples:
        """These (the experiment's) with the samples after it, (t, theta, y) rows with t on
        the same origin, and the begin of each test among them."""
        t, theta, y = np.array(after, dtype=float).reshape(-1, 3).T
        return dataclasses.replace(
            self, t=np.concatenate([self.t, t]), theta=np.concatenate([self.theta, theta]),
            y=np.concatenate([self.y, y]), experiment_end=float(self.t[-1]),
            checks=tuple(checks))

    def experiment(self) -> Samples:
        """The experiment's samples alone."""
        if self.experiment_end is None or self.experiment_end >= self.t[-1]:
            return self
        n = int(np.searchsorted(self.t, self.experiment_end, side="right"))
        return dataclasses.replace(self, t=self.t[:n], theta=self.theta[:n], y=self.y[:n],
                                   checks=())

    @property
    def steady_thetas(self) -> tuple[float, ...]:
        """The thetas of the levels held until y stopped moving (a recording of an older
        tune has no flag: every level counts as steady)."""
        return tuple(level[0] for level in self.steady_levels)

    @property
    def slow_tau(self) -> float:
        """The loop's time scale on a plant with two time scales (0: one): the slowest
        drift of the steady levels at the best one and its steady neighbours, where the loop
        will run (the step's drift was measured where the experiment started, and a plant
        can be far slower near its optimum: a culture near washout)."""
        if not self.step_slow_tau:
            return 0.0
        steady = [level for level in self.levels if len(level) > 5 and level[2]]
        thetas = sorted({level[0] for level in steady})
        if self.best_seen not in thetas:
            return self.step_slow_tau
        at = thetas.index(self.best_seen)
        near = set(thetas[max(at - 1, 0):at + 2])
        return max([self.step_slow_tau] + [level[5] for level in steady if level[0] in near])

    @property
    def steady_levels(self) -> tuple[tuple[float, float, int], ...]:
        """(theta, mean y, samples in the mean) of the steady levels (an older tune's
        recording has no counts: each level counts as one sample)."""
        return tuple((level[0], level[1], int(level[3]) if len(level) > 3 else 1)
                     for level in self.levels if len(level) < 3 or level[2])


@dataclass
class TuneResult:
    samples: Samples
    model: PlantModel
    design: Design
    params: dict
    prediction: Prediction
    band: dict[str, np.ndarray]
    progress_lines: list[str] = field(default_factory=list)
    # why no params file is written (the report still is); None: tuned
    refused: str | None = None
    # the dither tests and validations judged, in order
    checks: tuple[CheckRound | ValidationRound, ...] = ()
    next_test: DitherTest | Validation | None = None  # to run on the plant before writing
    check_note: str | None = None  # why there is no test, or why it stopped

    def model_y(self) -> np.ndarray:
        """The fitted model's y at every sample (the figure's fit panel)."""
        z = lagged(self.samples.t, self.samples.theta, self.model.tau, self.model.dead_time,
                   self.model.tau2)
        return self.model.fitted_map(z)


def _second_lag(model: PlantModel) -> str:
    return f" and tau2 = {model.tau2:.4g} s" if model.tau2 else ""


def tune(samples: Samples, scheme: str = "scheme2",
         progress: Callable[[str], None] = print) -> TuneResult:
    """Identify, check there is an optimum to seek (NoOptimum otherwise), design, refine;
    then judge each dither test the samples hold (``advance``)."""
    settings = samples.settings
    measured = samples.experiment()
    progress(f"identifying from {len(measured.t)} samples over {measured.t[-1]:.4g} s")
    model = identify(measured.t, measured.theta, measured.y, settings.goal,
                     measured.first_tau, measured.first_dead_time, measured.floors,
                     measured.best_seen, measured.steady_thetas, measured.steady_levels,
                     measured.slow_tau)
    progress(f"model: lag tau = {model.tau:.4g} s{_second_lag(model)}, dead time "
             f"{model.dead_time:.4g} s, map of "
             f"degree {model.degree} (R^2 {model.fit_r2:.4f}), noise {model.noise_std:.3g}; "
             f"theta* = {model.theta_best:.6g}, y* = {model.y_best:.6g}")
    try:
        check_optimum(model, measured.floors)
    except NoOptimum as error:
        if ran_out := _ran_out(measured):
            raise NoOptimum(f"{ran_out}, before the map was measured: give a longer "
                            f"max_duration (on what was measured: {error})") from None
        raise
    result = _designed(samples, model, scheme, progress)
    while result.next_test is not None and len(result.checks) < len(samples.checks):
        result = advance(result, samples, progress)
    return result


def _designed(samples: Samples, model: PlantModel, scheme: str,
              progress: Callable[[str], None], omega_cap: float = math.inf,
              checks: tuple[CheckRound | ValidationRound, ...] = ()) -> TuneResult:
    """The design for ``model`` (its dither at most ``omega_cap``), refined, with the next
    dither test to run (after ``checks``), or why none will be."""
    designed = design(model, scheme, omega_cap)
    lines: list[str] = []

    def report(line: str) -> None:
        lines.append(line)
        progress(f"verify: {line}")

    params, prediction = refine(designed, model, report, omega_cap=omega_cap)
    nominal = prediction.percentiles(VARIANTS[0].name, "t_1")[1]
    shown = min(prediction.move_at, 3.0 * max(nominal if math.isfinite(nominal) else 0.0,
                                              1.0 / designed.rate))
    band = theta_hat_band(params, designed, model, shown)
    result = TuneResult(samples, model, designed, params, prediction, band, lines,
                        refusal(samples.experiment(), prediction), checks)
    return result if result.refused else _with_next_test(result)


def _check_time_left(result: TuneResult) -> float:
    spent = sum(round_.duration for round_ in result.checks)
    return result.samples.settings.check_duration - spent


def _over_budget(result: TuneResult, what: str, duration: float) -> str | None:
    """Why ``what``, taking ``duration`` s of plant time, does not fit in what is left of
    check_duration; None when it does."""
    left = _check_time_left(result)
    if duration <= left:
        return None
    return (f"{what} needs {duration:.4g} s of plant time, more than the {max(left, 0.0):.4g} "
            f"s left of check_duration ({result.samples.settings.check_duration:g} s)")


def _with_next_test(result: TuneResult, at_least: float = 0.0) -> TuneResult:
    """``result`` with the dither test of its design planned (``at_least``: check.plan), or
    the note why there is none; after a round the plant did not follow, a test that cannot
    be run is a refusal."""
    measured = result.samples.experiment()
    planned = check.plan(result.model, result.params, result.design, measured.steady_thetas,
                         at_least)
    failed = result.checks and result.checks[-1].lowering > 1
    why = planned if isinstance(planned, str) else \
        _over_budget(result, "the dither test", planned.duration)
    if why is None and sum(isinstance(r, CheckRound) for r in result.checks) >= \
            check.MAX_ROUNDS:
        why = f"{check.MAX_ROUNDS} dither tests were run"
    if why is None:
        return dataclasses.replace(result, next_test=planned)
    if not failed:
        return dataclasses.replace(result, check_note=f"not tested on the plant: {why}")
    return dataclasses.replace(result, refused=(
        f"the plant did not follow the design as the model says ({result.checks[-1].describe()}"
        f"), and a slower one cannot be tested: {why}; give a longer check_duration, or a "
        "longer max_duration so that the levels show the plant's slow response"))


def advance(result: TuneResult, samples: Samples,
            progress: Callable[[str], None] = print) -> TuneResult:
    """Judge the test or validation ``result`` planned, begun at
    ``samples.checks[len(result.checks)]`` and in ``samples``; a dither test that agrees is
    followed by the validation; when the plant did not follow, design again with a slower
    dither (and plan its test)."""
    n = len(samples.experiment().t)
    t, theta, y = samples.t[n:], samples.theta[n:], samples.y[n:]
    begin = samples.checks[len(result.checks)]
    before = samples.theta[:n + int(np.searchsorted(t, begin))]  # theta where it began
    test = result.next_test.started(begin, before[-1])
    inside = (t >= test.begin) & (t <= test.end)
    result = dataclasses.replace(result, samples=samples, next_test=None)
    if not len(t) or t[-1] < test.end - 0.5 * result.model.sample_period:
        return dataclasses.replace(result, check_note=(
            f"not tested on the plant: the test begun at t = {test.begin:.6g} s was cut "
            "short"))
    if isinstance(test, Validation):
        round_ = check.validate(test, result.model, t[inside], y[inside])
    else:
        round_ = check.measure(test, t[inside], theta[inside], y[inside], result.model)
    progress(round_.describe())
    result = dataclasses.replace(result, checks=(*result.checks, round_))
    if isinstance(round_, CheckRound) and round_.lowering == 1:
        if round_.agrees:
            return _with_validation(result, test.centre)
        # nothing stood out of the noise: twice as far, same design
        return _with_next_test(result, 2.0 * abs(test.centre - result.model.theta_best))
    if round_.lowering == 1:
        return result  # validated
    cap = result.params["omega"] / round_.lowering
    progress(f"the plant did not follow the design as the model says: designing again with "
             f"omega <= {cap:.4g} rad/s")
    return _designed(samples, result.model, result.design.scheme, progress, cap,
                     result.checks)


def _with_validation(result: TuneResult, start: float) -> TuneResult:
    """``result`` with its validation planned from ``start``, or the note why there is none
    (the dither test agreed: the design stands)."""
    planned = check.plan_validation(result.params, start)
    if why := _over_budget(result, "the validation", planned.duration):
        return dataclasses.replace(result, check_note=f"not validated on the plant: {why}")
    return dataclasses.replace(result, next_test=planned)


def _ran_out(samples: Samples) -> str | None:
    """The experiment's note that max_duration ended it before the map was measured."""
    return next((note for note in samples.notes if note.startswith("max_duration (") and
                 note.endswith(("in the step stage", "in the coarse stage"))), None)


def refusal(samples: Samples, prediction: Prediction) -> str | None:
    """Why the design must not be written as tuned, with what to change; None when it may.
    A file the controller takes is a promise: not made when the experiment did not measure
    the map, or when the design's own verification says it never holds the optimum."""
    if ran_out := _ran_out(samples):
        return (f"{ran_out}, before the map was measured: give a longer max_duration "
                "(each level is held until y stops moving)")
    if not math.isfinite(prediction.score):
        goal = ("theta_hat within 1 % of theta*" if prediction.aim == "theta" else
                f"the loss of y within {100 * LOSS_BAND:g} % of y* (the map is flat near its "
                "top: the design aims for the output)")
        return (f"the design's verification on the fitted model never holds {goal} (95th "
                "percentile of its runs): the noise against the map's curvature, or a model "
                "that does not fit; give a longer max_duration or a narrower range around "
                "the optimum")
    return None
