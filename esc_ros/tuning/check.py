"""The dither test: before a design is written, is the plant seen to follow its dither?

The averaging analysis behind every design rule (design.py; the paper's Section 3) needs the
plant to look static to the dither apart from the lag the model knows: the demodulated,
low-passed signal is then xi ~ (a / 2) c_loop J'(theta_hat). A plant whose fast response
differs from its steady one (a fan whose power answers at once while the saving it buys comes
minutes later, a culture that jumps and then drifts back) breaks that, and a step response
fitted by one lag does not show it. So the tune sends the design's dither to the plant, off
the optimum where J' is not 0, and compares what it measures with what the model says:

* the test: theta ramps (over one lag) from where it is to ``centre``, the design's band
  (TEST_BANDS) away from theta* on the gentler side, twice as far while the gradient there
  would not stand out of the noise, never past the outermost steady level nor so near a
  limit that the dither leaves it; then theta = centre + a (sin(w s) + sin(w s / SLOW_RATIO))
  with a = a0, or half the distance where that is less (so the dither stays on its side of
  theta*, where the gradient has one sign), for the settling of the model's lag plus
  WINDOW_PERIODS periods of w (one of the slower dither), the window the response is
  measured over. The two frequencies do not meet in a quadratic map's products (2 w / 3,
  4 w / 3, 2 w), and a window of whole periods of both keeps them apart.
* the response at each frequency: y's complex amplitude over the window against the dither's
  (least squares, with a level and a slope for what the move left), and the same of the
  model's y (its lag and map, from the theta that was sent), so sampling, the hold and the
  window treat both alike. What ESC integrates is the part of it in phase with the dither
  after the high-pass's lead: the ratio of the measured to the model's (``ratio``) is the
  loop's gain against the design's at that point (negative: the loop would climb the wrong
  way).
* the verdict: the slower dither must climb the map the right way (ratio > 0; its size
  is the map's error at the test, which cancels when the design's dither is judged against
  it): the design's dither's ratio over the slower one's within GAIN_RANGE at one band from
  theta*, n times nearer 1 at n bands (the same shift of the loop's equilibrium is a smaller
  share of a longer distance: a culture's productivity, which jumps with the dilution
  rate before the biomass follows, showed a shift of 5 % of theta* as a relative gain of
  1.7 four bands out), widened by NOISE_SIGMAS of its standard error. The phases are
  reported, not judged: what shifts the loop's equilibrium is the in-phase part. A
  response below the noise says nothing; a test that saw nothing at all is run again twice
  as far out. When the slower one agrees and the design's does not, omega is lowered
  SLOW_RATIO-fold (to the frequency the plant was seen to follow); when the slower one
  climbs the wrong way, SLOW_RATIO^2-fold; then the design is made again and tested again,
  until it agrees, MAX_ROUNDS are spent or the next test does not fit in what is left of
  ``check_duration``.

Then the validation (``Validation``): the designed controller itself runs on the plant for
VALIDATION_PERIODS dither periods, from the last test's centre (where the plant is, off
theta*), and theta_hat's move over it (the mean of its last period against the start) is
compared with the same controller's on the model, without noise. A move outside MOVE_RANGE
of the predicted one slows the design (omega halved) and tests it again.

Pure functions of the model, the params and the samples (the controller's theta_hat is
computed again from the y it was given), so ``tune --from`` a recording replays the tests
the tune node ran and gives the same file.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from esc_ros.core import EscConfig, EscController, make_controller
from esc_ros.core.base import SampleRejected
from esc_ros.tuning.design import Design
from esc_ros.tuning.identify import PlantModel, lagged

SLOW_RATIO = 3
WINDOW_PERIODS = 3  # of the design's dither: one period of the slower one
SETTLE_TAUS = 5.0  # of the model's lag after the ramp, before the window opens
# The test's distance from theta*, in the design's bands: there the loop's gain is J''
# (e + b) / (J'' e) for a fast response that shifts the loop's equilibrium by b, so
# GAIN_RANGE catches a shift of more than half the band one way and the band the other
TEST_BANDS = 1.0
GAIN_RANGE = (0.5, 2.0)  # the loop's gain against the design's that a test accepts
NOISE_SIGMAS = 2.0  # standard errors of the relative gain that a verdict leaves to the noise
# The model's response at the centre is planned to stand this far out of the noise, and a
# response below SEEN_SIGMAS says nothing (at 5, a ratio's standard error is 0.2 or less)
PLAN_SIGMAS = 10.0
SEEN_SIGMAS = 5.0
MAX_ROUNDS = 4
VALIDATION_PERIODS = 4  # about 2.5 time constants of the designed loop (rate omega / 10)
MOVE_RANGE = (0.4, 2.5)  # theta_hat's move on the plant against the model's
VALIDATION_SLOWING = 2  # omega is divided by this after a validation that did not agree


@dataclass(frozen=True)
class DitherTest:
    """theta from ``start`` to ``centre`` over ``ramp`` s, then the two sinusoids of
    ``amplitude`` each; from ``begin`` (the plant time the test started and theta there:
    NaN until it is started)."""

    centre: float
    amplitude: float
    omega: float
    ramp: float
    settle: float  # s of dither before the window
    lead: float  # rad: the high-pass's phase lead at the dither, as the design's controller
    bands: float = 1.0  # the centre's distance from theta*, in the design's bands
    begin: float = math.nan
    start: float = math.nan

    @property
    def slow(self) -> float:
        return self.omega / SLOW_RATIO

    @property
    def window(self) -> float:
        return WINDOW_PERIODS * 2.0 * math.pi / self.omega

    @property
    def duration(self) -> float:
        return self.ramp + self.settle + self.window

    @property
    def end(self) -> float:
        return self.begin + self.duration

    def started(self, begin: float, start: float) -> DitherTest:
        return dataclasses.replace(self, begin=float(begin), start=float(start))

    def answerer(self):
        """A function (t, y) -> theta for the sample y at plant time t (the dither ignores
        y)."""
        return lambda t, y: self.theta(t)

    def plan_text(self) -> str:
        return (f"dither test around theta = {self.centre:.6g}, amplitude "
                f"{self.amplitude:.4g}, omega = {self.omega:.4g} and {self.slow:.4g} rad/s, "
                f"{self.duration:.4g} s of plant time")

    def theta(self, t: float) -> float:
        s = t - self.begin
        if s < self.ramp:
            return self.start + max(s, 0.0) / self.ramp * (self.centre - self.start)
        s -= self.ramp
        return self.centre + self.amplitude * (math.sin(self.omega * s) +
                                               math.sin(self.slow * s))


@dataclass(frozen=True)
class Response:
    """y's complex amplitude per unit of dither at one frequency (gain, and the phase lag as
    -angle), measured and the model's, over the test's window."""

    omega: float
    measured: complex
    model: complex
    error: float  # standard error of ``measured``'s in-phase (or quadrature) part
    lead: float

    def _in_phase(self, response: complex) -> float:
        return (response * complex(math.cos(self.lead), math.sin(self.lead))).real

    @property
    def model_in_phase(self) -> float:
        return self._in_phase(self.model)

    @property
    def seen(self) -> bool:
        return abs(self.model_in_phase) >= SEEN_SIGMAS * self.error

    @property
    def ratio(self) -> float:
        """The loop's gain at the test against the design's: what the controller's
        demodulation sees, measured over the model's."""
        model = self.model_in_phase
        return self._in_phase(self.measured) / model if model else math.nan

    def phase_lag(self, response: complex) -> float:
        """deg behind the dither, taken against the map's gradient (its sign is the model's
        in-phase part's)."""
        return -math.degrees(np.angle(response * math.copysign(1.0, self._in_phase(
            self.model))))

    def as_dict(self) -> dict:
        return {"omega": self.omega, "gain": abs(self.measured),
                "phase_lag_deg": self.phase_lag(self.measured),
                "model_gain": abs(self.model),
                "model_phase_lag_deg": self.phase_lag(self.model),
                "standard_error": self.error, "loop_gain_ratio": self.ratio,
                "seen": self.seen}


@dataclass(frozen=True)
class CheckRound:
    test: DitherTest
    fast: Response  # at the design's omega
    slow: Response  # at omega / SLOW_RATIO

    @property
    def seen(self) -> bool:
        return self.fast.seen or self.slow.seen

    @property
    def duration(self) -> float:
        return self.test.duration

    @property
    def slow_agrees(self) -> bool:
        """The slower dither climbs the map the right way (its gain says how far the map's
        gradient there is from the model's: a map error, not the plant's dynamics)."""
        return not self.slow.seen or self.slow.ratio > 0.0

    @property
    def relative_gain(self) -> float:
        """The fast loop's gain against the design's, taken relative to the slow one's where
        that was seen (so an error of the map's gradient at the test cancels)."""
        if self.slow.seen and self.slow.ratio > 0.0:
            return self.fast.ratio / self.slow.ratio
        return self.fast.ratio

    @property
    def relative_error(self) -> float:
        """The relative gain's standard error, from each ratio's."""
        shares = [self.fast.error / max(abs(self.fast.model_in_phase), 1e-300) /
                  max(abs(self.fast.ratio), 1e-300)]
        if self.slow.seen and self.slow.ratio > 0.0:
            shares.append(self.slow.error / max(abs(self.slow.model_in_phase), 1e-300) /
                          self.slow.ratio)
        return abs(self.relative_gain) * math.hypot(*shares)

    @property
    def gain_range(self) -> tuple[float, float]:
        """The relative gains accepted (module docstring): GAIN_RANGE at one band, n times
        nearer 1 at n bands, widened by NOISE_SIGMAS standard errors."""
        n = max(self.test.bands, 1.0)
        spread = NOISE_SIGMAS * self.relative_error
        return (1.0 - (1.0 - GAIN_RANGE[0]) / n - spread,
                1.0 + (GAIN_RANGE[1] - 1.0) / n + spread)

    @property
    def fast_agrees(self) -> bool:
        low, high = self.gain_range
        return not self.fast.seen or low <= self.relative_gain <= high

    @property
    def agrees(self) -> bool:
        return self.seen and self.slow_agrees and self.fast_agrees

    @property
    def lowering(self) -> int:
        """How many times lower the next omega is: 1 when the plant followed, or when the
        test saw nothing (it is run again farther out)."""
        if not self.slow_agrees:
            return SLOW_RATIO * SLOW_RATIO
        return 1 if self.fast_agrees else SLOW_RATIO

    def describe(self) -> str:
        def one(response: Response) -> str:
            if not response.seen:
                return (f"at {response.omega:.4g} rad/s below the noise (the model's response "
                        f"{abs(response.model):.3g} against a standard error "
                        f"{response.error:.3g})")
            return (f"at {response.omega:.4g} rad/s the loop's gain {response.ratio:.3g}x the "
                    f"design's (phase lag {response.phase_lag(response.measured):.0f} deg, "
                    f"the model's {response.phase_lag(response.model):.0f} deg)")

        low, high = self.gain_range
        relative = (f"; relative to the slower one {self.relative_gain:.3g}x (accepted "
                    f"{low:.3g}-{high:.3g} at {self.test.bands:.3g} bands from theta*)" if
                    self.fast.seen and self.slow.seen else "")
        return (f"dither test around theta = {self.test.centre:.6g} (amplitude "
                f"{self.test.amplitude:.4g}): {one(self.fast)}{relative}; {one(self.slow)}")

    def as_dict(self) -> dict:
        return {"kind": "dither test", "centre": self.test.centre,
                "amplitude": self.test.amplitude,
                "begin": self.test.begin, "duration": self.test.duration,
                "fast": self.fast.as_dict(), "slow": self.slow.as_dict(),
                "relative_gain": self.relative_gain, "accepted": list(self.gain_range),
                "agrees": self.agrees}


def _lead(params: dict) -> float:
    omega_h = params.get("omega_h")
    return math.atan(omega_h / params["omega"]) if omega_h else 0.0


def plan(model: PlantModel, params: dict, designed: Design,
         steady_thetas: tuple[float, ...], at_least: float = 0.0) -> DitherTest | str:
    """The test of ``params`` (``designed``'s, refined, for ``model``), at least
    ``at_least`` from theta* (after a test that saw nothing: twice its distance); or why
    there can be none."""
    omega, a0 = float(params["omega"]), float(params["a0"])
    limits = (float(params["theta_min"]), float(params["theta_max"]))
    theta_star = model.theta_best
    lag = model.tau + model.tau2
    ramp = max(lag, model.sample_period)
    settle = max(model.dead_time + SETTLE_TAUS * lag, 2.0 * math.pi / omega)
    window_samples = WINDOW_PERIODS * 2.0 * math.pi / omega / model.sample_period
    # the standard error of a response's in-phase part over the window, per unit of dither
    error = model.noise_std * math.sqrt(2.0 / window_samples)
    candidates = []
    for side in (-1.0, 1.0):
        # at or between measured steady levels
        farthest = max((side * (x - theta_star) for x in steady_thetas), default=0.0)
        distance = max(TEST_BANDS * designed.band, at_least)
        while farthest > 0.0:
            d = min(distance, farthest)
            # the dither's swing (+-2 amplitude) on its side of theta*, and inside the limits
            amplitude = min(a0, 0.5 * d)
            centre = theta_star + side * d
            inside = limits[0] <= centre - 2.0 * amplitude and \
                centre + 2.0 * amplitude <= limits[1]
            gradient = abs(float(model.slope(centre)))
            if inside and gradient * abs(designed.loop_gain) * amplitude >= PLAN_SIGMAS * error:
                candidates.append((gradient / d, centre, amplitude))
                break
            if distance >= farthest or not inside:
                break
            distance *= 2.0
    if not candidates:
        return (f"no point off theta* between the measured steady levels and inside the "
                f"limits where the map's gradient stands out of the noise "
                f"({model.noise_std:.3g}) over a test of {WINDOW_PERIODS} periods")
    _, centre, amplitude = min(candidates)  # the gentler side: safer, and the model surer
    return DitherTest(centre, amplitude, omega, ramp, settle, _lead(params),
                      abs(centre - theta_star) / designed.band)


def _responses(t: np.ndarray, y: np.ndarray, test: DitherTest) -> tuple[np.ndarray, np.ndarray]:
    """Each dither's complex amplitude per unit of dither and its standard error, by least
    squares over the window (a level and a slope beside the sinusoids)."""
    s = t - (test.begin + test.ramp)
    span = max(float(t[-1] - t[0]), 1e-300)
    columns = [np.ones_like(t), (t - t[0]) / span]
    # the two dithers, then what a curved map makes of them (2 w_s = w - w_s, w + w_s, 2 w):
    # responses too, not noise
    for omega in (test.omega, test.slow, 2.0 * test.slow, test.omega + test.slow,
                  2.0 * test.omega):
        columns += [np.sin(omega * s), np.cos(omega * s)]
    design = np.column_stack(columns)
    coefficients, *_ = np.linalg.lstsq(design, y, rcond=None)
    residual = y - design @ coefficients
    dof = max(len(y) - design.shape[1], 1)
    covariance = np.linalg.pinv(design.T @ design) * float(residual @ residual) / dof
    variances = np.diag(covariance)
    responses = (coefficients[2:6:2] + 1j * coefficients[3:6:2]) / test.amplitude
    errors = np.sqrt(0.5 * (variances[2:6:2] + variances[3:6:2])) / test.amplitude
    return responses, errors


def measure(test: DitherTest, t: np.ndarray, theta: np.ndarray, y: np.ndarray,
            model: PlantModel) -> CheckRound:
    """The round of ``test`` from its samples (t from its begin to its end, theta as sent)."""
    z = lagged(t, theta, model.tau, model.dead_time, model.tau2)
    expected = np.asarray(model.map(z), dtype=float)
    window = t >= test.end - test.window
    measured, errors = _responses(t[window], y[window], test)
    modelled, _ = _responses(t[window], expected[window], test)
    fast, slow = (Response(omega, complex(measured[i]), complex(modelled[i]),
                           float(errors[i]), test.lead)
                  for i, omega in enumerate((test.omega, test.slow)))
    return CheckRound(test, fast, slow)


@dataclass(frozen=True)
class Validation:
    """The designed controller (``params``) on the plant from theta_hat0 = ``start`` for
    ``duration`` s, from ``begin`` (NaN until started)."""

    params: dict
    start: float
    duration: float
    begin: float = math.nan

    @property
    def end(self) -> float:
        return self.begin + self.duration

    def started(self, begin: float, start: float) -> Validation:  # noqa: ARG002 - as a test's
        return dataclasses.replace(self, begin=float(begin))

    def plan_text(self) -> str:
        return (f"validation: the designed controller from theta_hat = {self.start:.6g}, "
                f"{self.duration:.4g} s of plant time")

    def controller(self) -> EscController:
        return make_controller(EscConfig.from_params({**self.params, "theta_hat0": self.start}))

    def answerer(self):
        """A function (t, y) -> theta: a fresh controller run from ``begin`` on."""
        return _ControllerRun(self).answer


class _ControllerRun:
    """The validation's controller answering samples, on the plant and again from its
    recording (so both see the same theta_hat): a sample it rejects (not a number) gets the
    last theta again."""

    def __init__(self, validation: Validation) -> None:
        self._controller = validation.controller()
        self._begin = validation.begin
        self._theta = validation.start

    def answer(self, t: float, y: float) -> float:
        try:
            self._theta = self._controller.step(t - self._begin, y)
        except SampleRejected:
            pass
        return self._theta

    @property
    def theta_hat(self) -> float:
        return _first_axis(self._controller.signals.theta_hat)


def _first_axis(value) -> float:
    return float(np.asarray(value).reshape(-1)[0])


@dataclass(frozen=True)
class ValidationRound:
    validation: Validation
    measured_move: float  # theta_hat's mean over the last dither period, minus its start
    predicted_move: float
    measured_y: float  # y's mean over that period
    predicted_y: float

    @property
    def duration(self) -> float:
        return self.validation.duration

    @property
    def ratio(self) -> float:
        return self.measured_move / self.predicted_move if self.predicted_move else math.nan

    @property
    def agrees(self) -> bool:
        return MOVE_RANGE[0] <= self.ratio <= MOVE_RANGE[1]

    @property
    def lowering(self) -> int:
        return 1 if self.agrees else VALIDATION_SLOWING

    def describe(self) -> str:
        return (f"validation from theta_hat = {self.validation.start:.6g} over "
                f"{self.validation.duration:.4g} s: theta_hat moved {self.measured_move:.4g} "
                f"on the plant, {self.predicted_move:.4g} on the model ({self.ratio:.3g}x); "
                f"y {self.measured_y:.6g} against {self.predicted_y:.6g}")

    def as_dict(self) -> dict:
        return {"kind": "validation", "start": self.validation.start,
                "begin": self.validation.begin,
                "duration": self.validation.duration, "measured_move": self.measured_move,
                "predicted_move": self.predicted_move, "ratio": self.ratio,
                "measured_y": self.measured_y, "predicted_y": self.predicted_y,
                "agrees": self.agrees}


def plan_validation(params: dict, start: float) -> Validation:
    return Validation(dict(params), float(start),
                      VALIDATION_PERIODS * 2.0 * math.pi / float(params["omega"]))


def _last_period_means(t: np.ndarray, columns: list[np.ndarray], end: float,
                       omega: float) -> list[float]:
    last = t >= end - 2.0 * math.pi / omega
    return [float(np.mean(column[last])) for column in columns]


def validate(validation: Validation, model: PlantModel, t: np.ndarray,
             y: np.ndarray) -> ValidationRound:
    """The round of ``validation`` from its samples (t from its begin to its end)."""
    from esc_ros.offline.loop import run, step_times
    from esc_ros.tuning.predict import VARIANTS, plant_params
    from plant_sim.config import PlantConfig

    replay, theta_hat = _ControllerRun(validation), []
    for t_k, y_k in zip(t, y, strict=True):
        replay.answer(t_k, y_k)
        theta_hat.append(replay.theta_hat)
    omega = float(validation.params["omega"])
    measured_hat, measured_y = _last_period_means(
        t - validation.begin, [np.array(theta_hat), np.asarray(y, dtype=float)],
        validation.duration, omega)
    plant = PlantConfig.from_params({**plant_params(
        model, VARIANTS[0], validation.start, 0, validation.duration, model.sample_period),
        "noise_std": 0.0}).build()
    rows: list[tuple[float, float, float]] = []
    run(validation.controller(), plant, step_times(model.sample_period, validation.duration),
        lambda sample: rows.append((sample.t_ns / 1e9, _first_axis(sample.signals.theta_hat),
                                    sample.plant.y)))
    t_model, hat_model, y_model = (np.array(column) for column in zip(*rows, strict=True))
    predicted_hat, predicted_y = _last_period_means(t_model, [hat_model, y_model],
                                                    validation.duration, omega)
    return ValidationRound(validation, measured_hat - validation.start,
                           predicted_hat - validation.start, measured_y, predicted_y)
