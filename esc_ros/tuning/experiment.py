"""The identification experiment: which theta to send for each y, and what was learned online.

A pure state machine (``Experiment.step(t, y) -> theta``) that the tune node drives with every
sample it receives, on the wall clock or on /clock, and that a test drives with a simulated
plant. It never leaves [theta_min, theta_max] and never moves theta faster than the plant
follows once its lag is known. The stages, each a list of dwells (a target theta, reached by a
ramp, then held):

1. ``rest``: hold ``theta_start`` for ``REST_SHARE`` of the budget: the level and the noise.
2. ``step``: one step of ``STEP_SHARE`` of the range toward the wider side, held until the
   response has levelled off (a first-order-plus-dead-time fit of it, tau and D, stands out
   of the noise by ``RESPONSE_SIGMAS`` standard errors and has had D + ``LEVELLED_TAUS``
   tau), or
   ``STEP_CAP_SHARE`` of the budget is spent, and at least as long as the rest. A response
   lost in the noise is tried once more with a step twice as large. The fit's tau and D pace
   the rest; a slow drift after the fast response (two time scales: TAIL_TAUS, SLOW_RATIO)
   paces them by its own time constant instead, and each level is then held as long as the
   budget allows and judged by its own drift.
3. ``coarse``: a staircase over the range, each level held D + ``SETTLE_TAUS`` tau (shorter
   when the budget cannot hold at least ``MIN_COARSE`` levels that long), entered by a ramp
   of one tau: first from where theta is toward the nearer end, then across to the other end.
4. ``fine``: four levels around the best coarse level, a quarter and half a spacing each side.
5. ``return``: to the best level seen (the mean of the settled part of each hold), held
   D + 3 tau; then ``done``.

``y_floor``: when the goal-signed y falls past it, the levels beyond theta in that direction
are dropped, theta goes back to the best level seen, and the experiment goes on without that
side; ``floor_at`` keeps where it happened, so the design keeps the controller away from it.

The model is fitted afterwards from every sample (identify.py); what is estimated here is just
enough to pace the experiment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from esc_common.errors import EscRosError
from esc_common.parameters import out_of_range

REST_SHARE = 0.05
STEP_SHARE = 0.1
STEP_CAP_SHARE = 0.25
LEVELLED_TAUS = 4.0  # a first-order response is within 2 % of its end after 4 tau
RESPONSE_SIGMAS = 6.0  # a step's change smaller than this many standard errors is not seen
SETTLE_TAUS = 5.0
MIN_COARSE = 5
MAX_COARSE = 17
FINE_OFFSETS = (-0.5, -0.25, 0.25, 0.5)  # in coarse spacings around the best coarse level
COARSE_SHARE = 0.6  # of what is left after the step: the rest is the fine scan and return
MIN_SAMPLES = 25  # per hold, whatever the lag: a level's mean against the noise
MAX_BAD_SAMPLES = 20  # NaN or infinite y in a row before the experiment gives up
# A hold is steady when the mean of its last third differs from that of its middle third by
# no more than STEADY_SIGMAS standard errors, or by less than STEADY_SHARE of the change that
# entered it (a first-order tail that small does not move a map level that matters).
STEADY_SIGMAS = 3.0
STEADY_SHARE = 0.05
STEADY_CAP = 4.0  # a level is held at most this many times its planned hold for steadiness
# Two time scales: after the step's first-order fit has had TAIL_TAUS of its tau, a drift
# y = a + b exp(-t / tau_slow) that stands out of the noise (its fit takes more than
# RESPONSE_SIGMAS^2 noise variances off the residuals) with tau_slow >= SLOW_RATIO tau is a
# slow response of its own. A level is then steady when, beside its thirds, the change its
# drift still has to come is within the same tolerance (or no drift stands out:
# DRIFT_SIGMAS): a short window's thirds cannot see a drift with a time constant of hours,
# its fit can.
TAIL_TAUS = 6.0
SLOW_RATIO = 4.0
DRIFT_SIGMAS = 5.0


class ExperimentError(EscRosError, ValueError):
    """The experiment cannot go on (the message says why, naming the parameter or topic)."""


@dataclass(frozen=True)
class ExperimentSettings:
    """What the user allows (the tune node's parameters of the same names)."""

    theta_min: float
    theta_max: float
    theta_start: float | None = None  # None: the middle of the range
    goal: str = "maximize"
    max_duration: float = 60.0
    y_floor: float | None = None
    # s of plant time the dither tests after the design may take (check.py); None: as long
    # as max_duration, 0: no test
    check_duration: float | None = None

    def __post_init__(self) -> None:
        for name in ("theta_min", "theta_max", "max_duration"):
            if not math.isfinite(getattr(self, name)):
                raise ExperimentError(f"parameter '{name}' = {getattr(self, name)!r} is out "
                                      "of range: must be a finite number")
        if not self.theta_max > self.theta_min:
            raise ExperimentError(f"parameters 'theta_min' = {self.theta_min:g} and "
                                  f"'theta_max' = {self.theta_max:g}: the range must have a "
                                  "width > 0 (theta_max > theta_min)")
        if self.theta_start is None:
            object.__setattr__(self, "theta_start", 0.5 * (self.theta_min + self.theta_max))
        if not self.theta_min <= self.theta_start <= self.theta_max:
            raise ExperimentError(f"parameter 'theta_start' = {self.theta_start:g} is out of "
                                  f"range: must be within [theta_min, theta_max] = "
                                  f"[{self.theta_min:g}, {self.theta_max:g}]")
        if self.goal not in ("maximize", "minimize"):
            raise ExperimentError(out_of_range("goal", self.goal,
                                               "one of maximize, minimize"))
        if not self.max_duration > 0.0:
            raise ExperimentError(f"parameter 'max_duration' = {self.max_duration:g} is out "
                                  "of range: must be > 0 s")
        if self.y_floor is not None and not math.isfinite(self.y_floor):
            raise ExperimentError(out_of_range("y_floor", self.y_floor, "a finite number"))
        if self.check_duration is None:
            object.__setattr__(self, "check_duration", self.max_duration)
        if not (math.isfinite(self.check_duration) and self.check_duration >= 0.0):
            raise ExperimentError(out_of_range("check_duration", self.check_duration,
                                               "a finite number >= 0 s (0: no dither test)"))

    @property
    def width(self) -> float:
        return self.theta_max - self.theta_min

    @property
    def sign(self) -> float:
        return 1.0 if self.goal == "maximize" else -1.0


@dataclass
class Dwell:
    """A planned level of the experiment: theta ramps from ``start`` to ``target`` over
    ``ramp`` s, then stays for ``duration`` s (longer while y still moves)."""

    stage: str  # the experiment stage that planned it, or "back" after y_floor
    target: float
    duration: float
    ramp: float = 0.0
    start: float = math.nan
    began: float = math.nan  # plant time the ramp began
    samples: list[tuple[float, float]] = field(default_factory=list)  # (t, y) of the dwell
    steady_since: float = math.nan  # the step: when it first looked steady
    levelled: bool = False  # the step: its response's fit has levelled off
    # Experiment._drift's answer and the sample count it was made from: a hold's end asks
    # for it from _fell, _steady and _close alike
    drift_fit: tuple[int, Drift | None] = (-1, None)

    @property
    def ends(self) -> float:
        return self.began + self.ramp + self.duration

    def theta(self, t: float) -> float:
        if self.ramp <= 0.0 or t >= self.began + self.ramp:
            return self.target
        share = max(0.0, (t - self.began) / self.ramp)
        return self.start + share * (self.target - self.start)


@dataclass(frozen=True)
class Level:
    """A level of the staircase: its theta, the mean y of its settled part, how many samples
    that is, whether y had stopped moving when it ended (``steady``), how long it dwelt
    there (s), and the time constant of the slow drift its hold showed (s; 0: none stood
    out, or the plant showed one time scale)."""

    theta: float
    y: float
    count: int
    steady: bool = True
    held: float = 0.0
    drift_tau: float = 0.0


@dataclass(frozen=True)
class Drift:
    """The fit y = final + b exp(-(t - t_0) / tau) of a hold's samples: ``to_come`` = the
    change still to come after the last sample (final - the fit there), ``explained`` how
    much of the residuals' sum of squares the drift takes off a constant's."""

    tau: float
    final: float
    to_come: float
    explained: float


def fit_drift(times: np.ndarray, values: np.ndarray) -> Drift | None:
    """The best drift by least squares over a grid of tau from a sample period to ten times
    the window (final and b are linear: solved for each tau); None with fewer than 3
    samples."""
    if len(times) < 3:
        return None
    elapsed = times - times[0]
    span = max(float(elapsed[-1]), 1e-9)
    period = span / (len(times) - 1)
    taus = np.geomspace(period, 10.0 * span, 60)[:, None]
    shapes = np.exp(-elapsed[None, :] / taus)
    centred = shapes - shapes.mean(axis=1, keepdims=True)
    deviation = values - values.mean()
    along = centred @ deviation
    norms = np.maximum(np.einsum("ij,ij->i", centred, centred), 1e-300)
    explained = along * along / norms
    best = int(np.argmax(explained))
    b = along[best] / norms[best]
    final = float(values.mean() - b * shapes[best].mean())
    return Drift(float(taus[best, 0]), final, float(-b * shapes[best, -1]),
                 float(explained[best]))


STAGES = ("rest", "step", "coarse", "fine", "return")


class Experiment:
    """``step(t, y)`` for each sample; ``done`` when over; ``samples()`` gives every (t,
    theta, y), theta the value sent in answer to that y (held until the next sample)."""

    def __init__(self, settings: ExperimentSettings) -> None:
        self.settings = settings
        self.t: list[float] = []
        self.theta: list[float] = []
        self.y: list[float] = []
        self.levels: list[Level] = []
        self.tau: float | None = None  # the first lag estimate (step stage)
        self.dead_time = 0.0
        # how long the step's response took to become steady, when that is much longer than
        # the first-order fit says (a jump, then a slow drift): the slow time scale
        self.slow_settle = 0.0
        # the slow drift's time constant after the step's fast response (two time scales;
        # 0: none stood out): the levels' steadiness is then judged by their drifts
        self.slow_tau = 0.0
        self.noise = math.nan  # the rest stage's standard deviation of y about its trend
        self.floor_at: list[float] = []
        self._floor_sides: list[float] = []  # +1: what is past a floor lies above it
        self.notes: list[str] = []
        self.done = False
        self.stage = "rest"
        self.stage_started: dict[str, float] = {}  # plant time each stage began
        self._t0: float | None = None
        self._bad_in_row = 0
        self._step_tries = 1
        self._spacing = STEP_SHARE * settings.width
        self._level_dwell = 0.0
        self._rest_level = math.nan
        self._rest_count = 1
        self._next_fit = MIN_SAMPLES
        self._queue: list[Dwell] = []
        self._dwell = Dwell("rest", settings.theta_start, REST_SHARE * settings.max_duration)
        self._theta = settings.theta_start

    # -- what a caller reads -------------------------------------------------------------

    @property
    def activity(self) -> str:
        """What theta is doing now: a stage's name, ``back`` (after y_floor) or ``done``."""
        return "done" if self.done else self._dwell.stage

    @property
    def elapsed(self) -> float:
        return 0.0 if self._t0 is None or not self.t else self.t[-1] - self._t0

    @property
    def time_left(self) -> float:
        return max(0.0, self.settings.max_duration - self.elapsed)

    def best_level(self) -> Level | None:
        """The level with the best mean y (goal-signed), levels at one theta pooled; of
        the steady levels when there are any (a level still moving when it ended is no map
        point: its mean has the fast response in it)."""
        pooled: dict[float, list[Level]] = {}
        usable = [level for level in self.levels if self._allowed(level.theta)]
        steady = [level for level in usable if level.steady]
        for level in steady or usable:
            pooled.setdefault(level.theta, []).append(level)
        means = [Level(theta, sum(lv.y * lv.count for lv in group) /
                       sum(lv.count for lv in group), sum(lv.count for lv in group))
                 for theta, group in pooled.items()]
        return max(means, key=lambda level: self.settings.sign * level.y, default=None)

    def samples(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.array(self.t), np.array(self.theta), np.array(self.y)

    # -- one sample ----------------------------------------------------------------------

    def step(self, t: float, y: float) -> float:
        """The theta to send in answer to the sample y taken at plant time t (s)."""
        if self.done:
            return self._theta
        if not math.isfinite(y):
            self._bad_in_row += 1
            if self._bad_in_row >= MAX_BAD_SAMPLES:
                raise ExperimentError(f"topic y: {self._bad_in_row} samples in a row are not "
                                      f"finite numbers (last {y!r}): the plant's output is "
                                      "unusable, no model can be fitted")
            return self._theta
        self._bad_in_row = 0
        if self.t and t <= self.t[-1]:
            return self._theta  # a repeated time integrates nothing (as the controller)
        if self._t0 is None:
            self._t0 = t
            self._dwell.began = t
            self.stage_started["rest"] = t
        dwell = self._dwell
        if t >= dwell.began + dwell.ramp:
            dwell.samples.append((t, y))
        self.t.append(t)
        if self._below_floor(y) and dwell.stage in ("step", "coarse", "fine"):
            self._floor(t)
        elif self.elapsed >= self.settings.max_duration:
            self._close(dwell)
            self.notes.append(f"max_duration ({self.settings.max_duration:g} s) reached in "
                              f"the {dwell.stage} stage")
            self.done = True
        elif t >= dwell.ends and len(dwell.samples) >= MIN_SAMPLES and self._finished(dwell, t):
            self._next(t)
        if not self.done:
            self._theta = min(max(self._dwell.theta(t), self.settings.theta_min),
                              self.settings.theta_max)
        self.theta.append(self._theta)
        self.y.append(y)
        return self._theta

    def _below_floor(self, y: float) -> bool:
        floor = self.settings.y_floor
        return floor is not None and self.settings.sign * (y - floor) < 0.0

    def _finished(self, dwell: Dwell, t: float) -> bool:
        """A hold ends once its planned time is over and y has stopped moving (steady), or
        at its cap; the step's response must also have levelled off by its fit."""
        if dwell.stage in ("rest", "back"):
            return True
        if dwell.stage == "step":
            if t - dwell.began >= STEP_CAP_SHARE * self.settings.max_duration:
                return True
            dwell.levelled = dwell.levelled or self._levelled(dwell, t)
            if not (dwell.levelled and self._steady(dwell)):
                dwell.steady_since = math.nan
                return False
            # a slow drift hides in the noise of a short window: steady again after twice
            # as long is steady on the longer time scale too
            if math.isnan(dwell.steady_since):
                dwell.steady_since = t
            # and as long as the rest at least: a slow drift after a fast response needs
            # room to show (two time scales)
            return t - dwell.began >= max(2.0 * (dwell.steady_since - dwell.began),
                                          REST_SHARE * self.settings.max_duration)
        capped = t - dwell.began >= dwell.ramp + STEADY_CAP * max(dwell.duration,
                                                                  self._sample_period)
        return capped or self._steady(dwell)

    @property
    def _sample_period(self) -> float:
        return (self.t[-1] - self.t[0]) / (len(self.t) - 1) if len(self.t) > 1 else 0.0

    def _thirds(self, dwell: Dwell) -> tuple[float, float, float] | None:
        """(mean of the hold's middle third, mean of its last third, the standard error of
        their difference); None with too few samples."""
        values = [y for _, y in dwell.samples]
        third = len(values) // 3
        if third < 3:
            return None
        middle, last = values[third:2 * third], values[2 * third:]
        noise = self.noise if math.isfinite(self.noise) else float(np.std(last))
        error = noise * math.sqrt(1.0 / len(middle) + 1.0 / len(last))
        return float(np.mean(middle)), float(np.mean(last)), error

    def _steady(self, dwell: Dwell) -> bool:
        """y has stopped moving: the last third's mean is within STEADY_SIGMAS standard errors
        of the middle third's, or within STEADY_SHARE of the change that entered the hold;
        on a plant with two time scales, the change its drift has still to come is
        (``_still_to_come``) as well: one exponential fitted to a hold that began off the
        last level's steady state can take a faster part for the whole."""
        thirds = self._thirds(dwell)
        if thirds is None:
            return False
        middle, last, error = thirds
        before = self.levels[-1].y if self.levels else self._rest_level
        entered = abs(last - before) if math.isfinite(before) else 0.0
        tolerance = max(STEADY_SIGMAS * error, STEADY_SHARE * entered)
        if abs(last - middle) > tolerance:
            return False
        return not self.slow_tau or dwell.stage == "step" or \
            abs(self._still_to_come(dwell)) <= tolerance

    def _drift(self, dwell: Dwell) -> Drift | None:
        """The drift of the hold once the fast response is over (TAIL_TAUS of the step's
        lag after the ramp and the dead time); None when it does not stand out of the noise
        (DRIFT_SIGMAS) or there are too few samples."""
        if dwell.drift_fit[0] == len(dwell.samples):
            return dwell.drift_fit[1]
        after = dwell.began + dwell.ramp + self.dead_time + TAIL_TAUS * (self.tau or 0.0)
        tail = [(t, y) for t, y in dwell.samples if t >= after]
        drift = None
        if len(tail) >= MIN_SAMPLES:
            times, values = (np.array(column) for column in zip(*tail, strict=True))
            drift = fit_drift(times, values)
            if drift is not None and drift.explained <= (DRIFT_SIGMAS * self.noise) ** 2:
                drift = None
        dwell.drift_fit = (len(dwell.samples), drift)
        return drift

    def _still_to_come(self, dwell: Dwell) -> float:
        drift = self._drift(dwell)
        return 0.0 if drift is None else drift.to_come

    def _fell(self, dwell: Dwell) -> bool:
        """y was still falling (goal-signed) when the hold ended, after longer than the
        plant's measured lag takes to settle (a shorter hold's fall is the lag's own
        approach to the new level): a washout, a stall."""
        settled = max(self.dead_time + SETTLE_TAUS * (self.tau or 0.0), self.slow_settle)
        if not dwell.samples or dwell.samples[-1][0] - dwell.began - dwell.ramp < settled:
            return False
        thirds = self._thirds(dwell)
        if thirds is None or self._steady(dwell):
            return False
        return self.settings.sign * (thirds[1] - thirds[0]) < 0.0 or (
            bool(self.slow_tau) and self.settings.sign * self._still_to_come(dwell) < 0.0)

    def _levelled(self, dwell: Dwell, t: float) -> bool:
        """The step response has had D + LEVELLED_TAUS tau of a first-order-plus-dead-time fit
        (refitted each time the hold has grown by a tenth), and stands out of the noise."""
        if len(dwell.samples) < self._next_fit:
            return False
        self._next_fit = int(len(dwell.samples) * 1.1) + 1
        tau, dead_time, change = self._step_fit(dwell)
        return abs(change) >= RESPONSE_SIGMAS * self._change_error(dwell) and\
            t - dwell.began >= dead_time + LEVELLED_TAUS * tau

    def _change_error(self, dwell: Dwell) -> float:
        """The standard error of a step's change: the noise of the rest level's mean and of
        the mean of the step's second half (the fit's change rests on about those)."""
        after = max(len(dwell.samples) // 2, 1)
        return self.noise * math.sqrt(1.0 / self._rest_count + 1.0 / after)

    def _step_fit(self, dwell: Dwell) -> tuple[float, float, float]:
        """(tau, D, change) of y = rest + change (1 - exp(-(t - D) / tau)) for t > D, by least
        squares over a grid of tau and D (change is linear: solved for each pair)."""
        times = np.array([s[0] for s in dwell.samples]) - dwell.began
        values = np.array([s[1] for s in dwell.samples]) - self._rest_level
        span = max(float(times[-1]), 1e-9)
        period = float(np.median(np.diff(times))) if len(times) > 1 else span
        taus = np.geomspace(max(0.5 * period, 1e-9), span, 40)[:, None, None]
        deads = np.linspace(0.0, 0.5 * span, 21)[None, :, None]
        after = np.clip(times[None, None, :] - deads, 0.0, None)
        basis = -np.expm1(-after / taus)
        along = basis @ values
        norm = np.maximum((basis * basis).sum(axis=2), 1e-300)
        best = np.unravel_index(np.argmax(along * along / norm), norm.shape)
        return (float(taus[best[0], 0, 0]), float(deads[0, best[1], 0]),
                float(along[best] / norm[best]))

    # -- moving on -----------------------------------------------------------------------

    def _close(self, dwell: Dwell) -> None:
        """Keep the settled part of a finished hold as a level."""
        # the settled part: after D + 3 tau of the lag's D + 5 tau hold, or the same 3/5 of
        # the slow time scale's hold
        settle = max(self.dead_time + 3.0 * (self.tau or 0.0), 0.6 * self.slow_settle)
        settled = [y for t, y in dwell.samples if t >= dwell.began + dwell.ramp + settle]
        if len(settled) < 3:
            settled = [y for _, y in dwell.samples[len(dwell.samples) // 2:]]
        if not settled:
            return
        held = dwell.samples[-1][0] - dwell.began if dwell.samples else 0.0
        drift = self._drift(dwell) if self.slow_tau else None
        if drift is None:
            self.levels.append(Level(dwell.target, float(np.mean(settled)), len(settled),
                                     self._steady(dwell), held))
        else:  # the drift's end, not a mean that has the drift in it; a hold shorter than
            # the map's levels (the return, the way back) is too short to tell a slow drift
            steady = self._steady(dwell) and dwell.duration >= self._level_dwell
            self.levels.append(Level(dwell.target, drift.final, max(len(settled) // 3, 1),
                                     steady, held, drift.tau))

    def _next(self, t: float) -> None:
        finished = self._dwell
        fell = finished.stage in ("coarse", "fine", "return") and self._fell(finished)
        self._close(finished)  # (after _fell: both judge by the level before this one)
        if fell:
            self._floor(t, f"y was still falling after {t - finished.began:.4g} s at theta = "
                        f"{finished.target:.6g} (a washout or a stall)")
            return
        if finished.stage == "rest":
            self._learn_noise(finished)
        elif finished.stage == "step" and not self._learn_lag(finished):
            self._queue = [self._step_hold()]
        while not self._queue:
            if self.stage == "return":
                self.done = True
                return
            self.stage = STAGES[STAGES.index(self.stage) + 1]
            self.stage_started[self.stage] = t
            self._queue = self._plan(self.stage, t)
        self._start(self._queue.pop(0), t)

    def _start(self, dwell: Dwell, t: float, ramp: bool = True) -> None:
        dwell.start, dwell.began = self._theta, t
        if ramp and self.tau is not None and dwell.target != self._theta:
            dwell.ramp = self.tau  # the plant follows a ramp of one lag without falling behind
        self._dwell = dwell

    def _plan(self, stage: str, t: float) -> list[Dwell]:
        if stage == "step":
            return [self._step_hold()]
        if stage == "coarse":
            return self._coarse_dwells(t)
        if stage == "fine":
            return self._fine_dwells()
        return [self._return_hold()]

    def _learn_noise(self, dwell: Dwell) -> None:
        times = np.array([s for s, _ in dwell.samples])
        values = np.array([y for _, y in dwell.samples])
        centred = times - times.mean()
        trend = values.mean() + centred * (centred @ (values - values.mean()) /
                                           max(centred @ centred, 1e-300))
        self.noise = float(np.std(values - trend, ddof=2)) if len(values) > 2 else 0.0
        self._rest_level = float(values[len(values) // 2:].mean())
        self._rest_count = len(values) - len(values) // 2

    def _step_hold(self) -> Dwell:
        s = self.settings
        size = min(STEP_SHARE * s.width * 2 ** (self._step_tries - 1), 0.3 * s.width)
        up = s.theta_max - s.theta_start >= s.theta_start - s.theta_min
        return Dwell("step", s.theta_start + (size if up else -size), 0.0)

    def _learn_lag(self, dwell: Dwell) -> bool:
        """tau and D of the step's fit; False when the response is lost in the noise and a
        step twice as large is worth a try."""
        tau, dead_time, change = self._step_fit(dwell)
        if abs(change) < RESPONSE_SIGMAS * self._change_error(dwell) or change == 0.0:
            if self._step_tries < 2:
                self._step_tries += 1
                last = dwell.samples[-max(len(dwell.samples) // 2, 1):]
                self._rest_level = float(np.mean([y for _, y in last]))
                self._rest_count = len(last)
                self._next_fit = MIN_SAMPLES
                return False
            tau = (dwell.samples[-1][0] - dwell.began) / LEVELLED_TAUS
            self.notes.append(f"the step responses ({change:.3g}) are lost in the noise "
                              f"({self.noise:.3g}): the lag is taken as the step's length "
                              f"/ {LEVELLED_TAUS:g} = {tau:.3g} s")
            dead_time = 0.0
        self.tau, self.dead_time = tau, dead_time
        took = dwell.samples[-1][0] - dwell.began
        first_steady = dwell.steady_since - dwell.began  # NaN when the step hit its cap
        drift = self._drift(dwell)
        if drift is not None and drift.tau >= SLOW_RATIO * tau and \
                drift.explained > (RESPONSE_SIGMAS * self.noise) ** 2:
            self.slow_tau = drift.tau
            self.slow_settle = dead_time + SETTLE_TAUS * drift.tau
            self.notes.append(
                f"two time scales: the step's response fits a lag of {tau:.4g} s, then y "
                f"drifts {'up' if drift.to_come > 0.0 else 'down'} with a "
                f"time constant of {drift.tau:.4g} s: the slow one sets the holds (D + "
                f"{SETTLE_TAUS:g} x {drift.tau:.4g} s, longer while a level's drift has "
                "more than its noise to come) and the loop's time scale")
        elif not first_steady <= 2.0 * max(dead_time + LEVELLED_TAUS * tau,
                                           MIN_SAMPLES * self._sample_period):
            self.slow_settle = took
            self.notes.append(f"two time scales: the step's response fits a lag of {tau:.4g} "
                              f"s, but y kept moving until {took:.4g} s: the slow one sets "
                              "the holds and the loop's time scale")
        return True

    def _return_time(self) -> float:
        return max(self.dead_time + 3.0 * (self.tau or 0.0), self.slow_settle)

    def _coarse_dwells(self, t: float) -> list[Dwell]:
        s = self.settings
        budget = COARSE_SHARE * (s.max_duration - (t - self._t0) - self._return_time())
        duration = max(self.dead_time + SETTLE_TAUS * self.tau, self.slow_settle)
        visits = 1.5  # levels are visited 1.5 times on average: toward one end, then across
        count = int(min(MAX_COARSE, max(MIN_COARSE, budget / (visits * (duration + self.tau)))))
        if self.slow_tau:
            # the slow scale the step showed may be the fast end of what the range holds
            # (near a washout a culture slows): each level gets what the budget allows
            duration = max(duration, budget / (visits * count) - self.tau)
        elif count * visits * (duration + self.tau) > budget:
            duration = max(budget / (visits * count) - self.tau, 0.0)
            settled = max(self.dead_time + SETTLE_TAUS * self.tau, self.slow_settle)
            self.notes.append(f"max_duration leaves {duration:.3g} s per map level, less than D + "
                              f"{SETTLE_TAUS:g} tau = {settled:.3g} s: the map points are "
                              "taken before the lag has settled (the fit takes the lag into "
                              "account)")
        points = [float(p) for p in np.linspace(s.theta_min, s.theta_max, count)]
        self._spacing = points[1] - points[0]
        self._level_dwell = duration
        here = self._theta
        if here - s.theta_min <= s.theta_max - here:
            order = [p for p in points[::-1] if p < here] + points
        else:
            order = [p for p in points if p > here] + points[::-1]
        return [Dwell("coarse", p, duration) for p in order if self._allowed(p)]

    def _fine_dwells(self) -> list[Dwell]:
        s = self.settings
        best = self.best_level()
        centre = best.theta if best is not None else self._theta
        targets = sorted({min(max(centre + offset * self._spacing, s.theta_min), s.theta_max)
                          for offset in FINE_OFFSETS} - {centre})
        targets = [x for x in targets if self._allowed(x)]
        if targets and abs(targets[-1] - self._theta) < abs(targets[0] - self._theta):
            targets.reverse()
        left = self.time_left - self._return_time()
        per_level = min(self._level_dwell, max(left / max(len(targets), 1) - self.tau, 0.0))
        return [Dwell("fine", x, per_level) for x in targets]

    def _return_hold(self) -> Dwell:
        best = self.best_level()
        target = best.theta if best is not None else self.settings.theta_start
        return Dwell("return", target, min(self._return_time(), self.time_left))

    def _allowed(self, theta: float) -> bool:
        """Not at or beyond a point where y fell past the floor or kept falling, seen from
        where the experiment stood when it found it."""
        return all((theta - floor) * side < 0.0
                   for floor, side in zip(self.floor_at, self._floor_sides, strict=True))

    def _floor(self, t: float, why: str = "") -> None:
        here, dwell = self._theta, self._dwell
        best = self.best_level()
        centre = best.theta if best is not None and best.theta != here else\
            self.settings.theta_start
        self.floor_at.append(here)
        self._floor_sides.append(1.0 if here >= centre else -1.0)
        why = why or f"y fell past y_floor = {self.settings.y_floor:g} at theta = {here:.6g}"
        self.notes.append(f"{why} (t = {t - self._t0:.3g} s): straight back to the best "
                          "level, nothing at or beyond that theta is tried")
        # the interrupted hold is no level: its end is below the floor
        if dwell.stage == "step":
            self._step_tries = 2  # no larger step: this one went too far already
            self._learn_lag(dwell)
        self._queue = [h for h in self._queue if self._allowed(h.target)]
        best = self.best_level()
        target = best.theta if best is not None else self.settings.theta_start
        # no ramp: past the floor the plant is where it must not stay
        self._start(Dwell("back", target, max(self.dead_time + SETTLE_TAUS * (self.tau or 0.0),
                                             self.slow_settle)), t, ramp=False)
