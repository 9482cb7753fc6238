"""B independent ESC loops of n axes stepped at once: the schemes' equations on arrays.

For sweeps and Monte-Carlo runs (``esc_ros sweep``) and the tuner's verification, where one
Python loop per run costs hours. Loop b of a batch computes what ``make_controller`` computes
for configuration b, to rounding: the seeking step, the limits and anti-windup are the same
functions (equations.py) on (B, n) arrays, the supervisor's rules (supervisor.py) are applied
loop-wise with masks, and scheme-1's Kalman filter of eq. (5) is kalman.py's batched form
(filterpy's Joseph-form update, the reference it is tested against). Every state field is an
array of shape (B, n), or (B,) where it is one per loop (eta a (B, 1) column, as it meets
the axes).

Why the live controller is not a batch of one: a (1, n) array operation costs about a
microsecond, and a step has some thirty; the batch's step for B = 1 takes about 25 us
(scheme-2), the per-loop one about 2 us on floats, and the node's budget is 10 us.

All loops take their samples at the same times. Any numeric parameter may differ from loop
to loop; the scheme, the number of axes and ``decay_coupling`` are the batch's. Not here:
hold / seek / reset / reconfigure / checkpoints, which belong to a live node.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence

import numpy as np

from esc_common.errors import EscRosError
from esc_ros.core.axes import BATCH
from esc_ros.core.config import PER_AXIS, EscConfig
from esc_ros.core.equations import (
    KALMAN_GRADIENT,
    LAWS,
    Gains,
    collapsed,
    limited,
    probe_regressors,
    seeking_step,
    watch_level,
    welford,
)
from esc_ros.core.filters import IntervalCache, lag_coefficients
from esc_ros.core.kalman import BatchGradientEstimator
from esc_ros.core.parameters import CONTROLLER_PARAMETERS
from esc_ros.core.supervisor import BASELINE_WINDOWS, Supervisor

SEEKING, SETTLED, PROBING = 0, 1, 2  # phase codes (supervisor.SEEKING, SETTLED, PROBING)
# the table says how a batch takes each parameter (parameters.Parameter.batch); the arrays
# below are built from it, so a new parameter is placed by whoever adds it
_FIELDS = EscConfig.__dataclass_fields__
PER_LOOP = tuple(p.name for p in CONTROLLER_PARAMETERS
                 if p.batch == "loop" and p.kind == "float" and not p.per_axis
                 and p.name in _FIELDS)
SHARED = tuple(p.name for p in CONTROLLER_PARAMETERS if p.batch == "shared")
REFUSED = tuple(p for p in CONTROLLER_PARAMETERS if p.batch == "refused")


class BatchError(EscRosError, ValueError):
    """The configurations cannot run as one batch (the message names the parameter)."""


def _same(configs: Sequence[EscConfig], name: str):
    values = {getattr(config, name) for config in configs}
    if len(values) > 1:
        raise BatchError(f"parameter '{name}' differs between the loops of a batch "
                         f"({', '.join(sorted(map(str, values)))}): run one batch for each")
    return values.pop()


class BatchEsc:
    """``len(configs)`` loops; ``step(t, y)`` takes loop b's sample y[b] at time t."""

    def __init__(self, configs: Sequence[EscConfig]) -> None:
        if not configs:
            raise BatchError("a batch needs at least one configuration")
        for parameter in REFUSED:
            for config in configs:
                if (value := getattr(config, parameter.name)) != parameter.default:
                    raise BatchError(f"parameter '{parameter.name}' = {json.dumps(value)}: "
                                     "the batch core runs it only at "
                                     f"{json.dumps(parameter.default)}; run these "
                                     "loops one at a time (esc_ros simulate)")
        shared = {name: _same(configs, name) for name in (*SHARED, "axes")}
        self.scheme, self.axes = shared["scheme"], shared["axes"]
        coupling = shared["decay_coupling"]
        self.size = len(configs)
        p = {name: np.array([config.per_axis(name) for config in configs], dtype=float)
             for name in PER_AXIS}
        p.update({name: np.array([getattr(config, name) for config in configs], dtype=float)
                  for name in PER_LOOP})
        self._p = p
        # the gains every step uses, as a float where all loops share one: an array times a
        # float costs less than an array times an array, and broadcasts the same
        self._hot = {name: _uniform(p[name]) for name in ("omega", "k", "omega_h", "omega_l",
                                                          "decay_rate", "gamma")}
        self._sign = np.array([config.sign for config in configs])
        power = np.array([config.decay_power for config in configs])[:, None]
        self._law = LAWS[self.scheme]
        self._gains = Gains(
            k=self._hot["k"], decay_rate=_column(self._hot["decay_rate"]),
            gamma=_column(self._hot["gamma"]),
            decay_power=1.0 if (power == 1.0).all() else power,
            per_axis_measure=coupling == "per_axis" or self.axes == 1)
        self._eta_first_y = np.array([config.eta0_first_y for config in configs])
        self._limited = bool(np.isfinite(p["theta_min"]).any() or
                             np.isfinite(p["theta_max"]).any() or
                             np.isfinite(p["slew_rate"]).any())
        self._slew_limited = bool(np.isfinite(p["slew_rate"]).any())
        self._settles = p["settle_amplitude"] > 0
        self._supervised = bool(self._settles.any())
        self._all_maximize = bool((self._sign == 1.0).all())
        self._everyone = np.ones(len(configs), dtype=bool)
        self._starts_pending = True  # a loop has not started, or a new search will restart
        self._any_settled = False  # a loop is settled
        period = 2.0 * np.pi / p["omega"].min(axis=1)
        self._level_window = np.where(p["level_window"] > 0, p["level_window"], period)
        self._probe_length = np.array([config.probe_periods for config in configs]) * period
        # a probe's result is the per-loop supervisor's own least-squares code, run for the
        # few loops whose probe ends at a step
        self._supervisors = [Supervisor(config) if config.supervised else None
                             for config in configs]
        b, n = self.size, self.axes
        self.theta_hat = p["theta_hat0"].copy()
        self.theta = p["theta_hat0"].copy()
        self.amplitude = p["a0"].copy()
        self.xi = p["xi0"].copy()
        self.eta = p["eta0"][:, None].copy()  # one per loop, as a column against (B, n)
        self.windup = np.zeros((b, n))
        self.t_origin = np.full(b, math.nan)
        self._common_origin: float | None = None  # t0 while every loop's is the same
        self.t_last: float | None = None
        self.resuming = np.zeros(b, dtype=bool)
        self.phase = np.full(b, SEEKING)
        self.reseeks = np.zeros(b, dtype=np.int64)
        self.first_settled_at = np.full(b, math.nan)
        self.settled_at = np.zeros(b)
        self.settled_level = np.zeros(b)
        self.level_m2 = np.zeros(b)
        self.level_samples = np.zeros(b)
        self.best_level = np.zeros(b)
        self.noise_std = np.zeros(b)
        self.next_probe_at = np.zeros(b)
        self.probe_start = np.zeros(b)
        self.probe_sums = np.zeros((b, (2 * n + 1) * (2 * n + 2) + 1))
        self.probe_statistic = np.zeros(b)
        self._lags_at = IntervalCache(self._lag_columns)
        self.kalman = BatchGradientEstimator(configs, p["omega"]) \
            if self._law.amplitude == KALMAN_GRADIENT else None
        self.gradient_estimate = self.kalman.magnitude() if self.kalman else \
            np.full((b, n), math.nan)

    @property
    def sign(self) -> np.ndarray:
        """+1 for a loop that maximizes, -1 for one that minimizes, shape (B,)."""
        return self._sign

    def step(self, t: float, y: np.ndarray) -> np.ndarray:
        """Loop b's sample y[b] measured at time t (s); returns theta, shape (B, n)."""
        y = np.asarray(y, dtype=float)
        dt = None if self.t_last is None else t - self.t_last
        y_signed = y if self._all_maximize else self._sign * y
        if self._starts_pending or self._any_settled:
            seeking = self.phase == SEEKING
            starting = seeking & (np.isnan(self.t_origin) | self.resuming)
            integrating = seeking & ~starting
            if starting.any():
                self._start_dither(starting, t, y_signed)
        else:  # the common step: every loop seeking and integrating
            seeking = integrating = self._everyone
        sine = 0.0
        if integrating.any():
            keep = _Selection(integrating)
            omega = self._hot["omega"]
            if keep.everyone and self._common_origin is not None and isinstance(omega, float):
                sine = math.sin(omega * (t - self._common_origin))  # one for every loop
            else:
                sine = keep(np.sin(self._p["omega"] * (t - self.t_origin)[:, None]), 0.0)
            self._integrate(keep, sine, dt, y_signed)
            if self._limited:  # the integrator never leaves the range theta may take
                self.theta_hat = keep(np.clip(self.theta_hat, self._p["theta_min"],
                                              self._p["theta_max"]), self.theta_hat)
        offset = self._settled(~seeking, t, dt, y_signed) if self._any_settled else 0.0
        self._send(self.theta_hat + self.amplitude * sine + offset, dt)
        self.t_last = t
        if self._supervised:
            largest = self.amplitude[:, 0] if self.axes == 1 else self.amplitude.max(axis=1)
            settle = seeking & self._settles & (largest < self._p["settle_amplitude"])
            if settle.any():
                self._settle(settle, t, y_signed)
        return self.theta

    # seeking ------------------------------------------------------------------------------
    def _start_dither(self, rows: np.ndarray, t: float, y_signed: np.ndarray) -> None:
        """The first sample (time origin t0) or the first after a new search began: the
        dither starts at angle 0 (base.py, step)."""
        resuming = rows & self.resuming
        if resuming.any() and self.kalman is not None:
            angle = self._p["omega"] * (self.t_last - self.t_origin)[:, None]
            self.kalman.rotate(resuming, -angle)
        first = rows & ~self.resuming & self._eta_first_y
        self.eta = np.where(first[:, None], y_signed[:, None], self.eta)
        everyone_at_once = bool(rows.all()) and np.isnan(self.t_origin).all()
        self.t_origin = np.where(rows, t, self.t_origin)
        self._common_origin = t if everyone_at_once else None
        self.resuming = self.resuming & ~rows
        self._starts_pending = bool(np.isnan(self.t_origin).any() or self.resuming.any())

    def _lags(self, dt: float) -> tuple | None:
        """The high-pass's and the low-pass's filters.lag_coefficients at dt, per loop as
        (B, 1) columns (None: Tan et al., no filters)."""
        return self._lags_at(dt) if self._law.filtered else None

    def _lag_columns(self, dt: float) -> tuple:
        return tuple(tuple(map(_column, lag_coefficients(self._hot[name], dt)))
                     for name in ("omega_h", "omega_l"))

    def _integrate(self, keep: _Selection, sine: np.ndarray, dt: float,
                   y_signed: np.ndarray) -> None:
        gradient = None
        if self.kalman is not None:  # eq. (12): the Kalman |J'_hat|, fed the raw y
            self.kalman.step(keep, dt, self._sign * y_signed, self.amplitude)
            self.gradient_estimate = gradient = keep(self.kalman.magnitude(),
                                                     self.gradient_estimate)
        eta, xi, step, amplitude = seeking_step(
            self._law, BATCH, self._gains, self, sine, dt, y_signed[:, None], self._lags(dt),
            gradient, self.windup if self._limited else None)
        self.eta, self.xi = keep(eta, self.eta), keep(xi, self.xi)
        self.theta_hat = keep.added(self.theta_hat, step)
        self.amplitude = keep(amplitude, self.amplitude)

    def _send(self, raw: np.ndarray, dt: float | None) -> None:
        if not self._limited:
            self.theta = raw
            return
        p = self._p
        self.theta, self.windup = limited(BATCH, raw, self.theta, dt, p["slew_rate"],
                                          p["theta_min"], p["theta_max"], self._slew_limited)

    # supervisor (supervisor.py) -------------------------------------------------------------
    def _settle(self, rows: np.ndarray, t: float, y_signed: np.ndarray) -> None:
        self.phase = np.where(rows, SETTLED, self.phase)
        self._any_settled = True
        first_probe = t + np.maximum(self._p["probe_interval"],
                                     BASELINE_WINDOWS * self._level_window)
        self.next_probe_at = np.where(rows, first_probe, self.next_probe_at)
        self.amplitude = np.where(rows[:, None], 0.0, self.amplitude)
        self.settled_at = np.where(rows, t, self.settled_at)
        self.first_settled_at = np.where(rows & np.isnan(self.first_settled_at), t,
                                         self.first_settled_at)
        self.level_samples = np.where(rows, 1.0, self.level_samples)
        self.settled_level = np.where(rows, y_signed, self.settled_level)
        self.level_m2 = np.where(rows, 0.0, self.level_m2)

    def _settled(self, rows: np.ndarray, t: float, dt: float,
              y_signed: np.ndarray) -> np.ndarray | float:
        """Settled and probing loops: theta_hat frozen, the level watched for a drop, probes
        every probe_interval; returns the probes' dither offsets (0 elsewhere)."""
        probing = rows & (self.phase == PROBING)
        rows = rows & ~probing  # a probe that ends now is settled only from the next sample
        offset = self._probe(probing, t, y_signed) if probing.any() else 0.0
        p = self._p
        baseline = rows & (t - self.settled_at < BASELINE_WINDOWS * self._level_window)
        fell = baseline & collapsed(BATCH, self.settled_level, self.level_m2,
                                    self.level_samples, y_signed, p["reseek_drop"],
                                    p["reseek_sigmas"])
        if fell.any():  # supervisor.settled_step: a collapse during the baseline
            self._start_search(fell, y_signed)
            rows, baseline = rows & ~fell, baseline & ~fell
        if baseline.any():  # Welford mean and variance of the settled output
            samples = self.level_samples + 1.0
            level, m2 = welford(self.settled_level, self.level_m2, samples, y_signed)
            self.level_m2 = np.where(baseline, m2, self.level_m2)
            self.settled_level = np.where(baseline, level, self.settled_level)
            self.level_samples = np.where(baseline, samples, self.level_samples)
        watching = rows & ~baseline
        if not watching.any():
            return offset
        ending = watching & (self.level_samples > 0)
        if ending.any():
            n = self.level_samples
            with np.errstate(divide="ignore", invalid="ignore"):
                std = np.where(n > 1, np.sqrt(self.level_m2 / (n - 1)), 0.0)
            self.noise_std = np.where(ending, std, self.noise_std)
            self.best_level = np.where(ending, self.settled_level, self.best_level)
            self.level_samples = np.where(ending, 0.0, self.level_samples)
        level, best_level, dropped = watch_level(
            BATCH, self.settled_level, self.best_level, y_signed,
            -np.expm1(-dt / self._level_window), self.noise_std, p["reseek_drop"],
            p["reseek_sigmas"])
        self.settled_level = np.where(watching, level, self.settled_level)
        self.best_level = np.where(watching, best_level, self.best_level)
        drop = watching & dropped
        if drop.any():  # base.py _settled_step: restarted at the sample that showed the drop
            self._start_search(drop, y_signed)
        start = watching & ~drop & (p["probe_interval"] > 0) & (t >= self.next_probe_at)
        if start.any():
            self.phase = np.where(start, PROBING, self.phase)
            self.probe_start = np.where(start, t, self.probe_start)
            self.probe_sums[start] = 0.0
        return offset

    def _probe(self, rows: np.ndarray, t: float, y_signed: np.ndarray) -> np.ndarray:
        """supervisor._probe_step for the probing loops: accumulate the least-squares sums
        over [1, sin w tau, cos w tau, ...], or at the probe's end test its gradient."""
        p = self._p
        tau = t - self.probe_start
        ending = rows & (tau >= self._probe_length)
        for b in np.flatnonzero(ending):
            statistic, _gradient = self._supervisors[b].probe_result(
                self.probe_sums[b].tolist())
            self.probe_statistic[b] = statistic
        found = ending & (self.probe_statistic > p["probe_threshold"])
        quiet = ending & ~found
        self.phase = np.where(quiet, SETTLED, self.phase)
        self.next_probe_at = np.where(quiet, t + p["probe_interval"], self.next_probe_at)
        if found.any():  # a new search from the settled level (base.py _settled_step)
            self._start_search(found, self.settled_level)
        going = rows & ~ending
        regressors, sines = probe_regressors(self._p["omega"] * tau[:, None])
        m = regressors.shape[1]
        sums = self.probe_sums
        outer = (regressors[:, :, None] * regressors[:, None, :]).reshape(self.size, m * m)
        sums[going, :m * m] += outer[going]
        sums[going, m * m:-1] += y_signed[going, None] * regressors[going]
        sums[going, -1] += y_signed[going] * y_signed[going]
        return np.where(going[:, None], p["probe_amplitude"][:, None] * sines, 0.0)

    def _start_search(self, rows: np.ndarray, level: np.ndarray) -> None:
        p = self._p
        column = rows[:, None]
        self.phase = np.where(rows, SEEKING, self.phase)
        amplitude = np.where(p["reseek_amplitude"][:, None] > 0, p["reseek_amplitude"][:, None],
                             p["a0"])
        self.amplitude = np.where(column, amplitude, self.amplitude)
        self.reseeks = self.reseeks + rows
        if self._law.filtered:  # filtered.py: y - eta starts at the level's noise, xi at 0
            self.eta = np.where(column, level[:, None], self.eta)
            self.xi = np.where(column, 0.0, self.xi)
        if self.kalman is not None:
            self.kalman.restart(rows, self._sign * level)
            self.gradient_estimate = np.where(column, self.kalman.magnitude(),
                                              self.gradient_estimate)
        self.resuming = self.resuming | rows
        self._starts_pending = True
        self._any_settled = bool((self.phase != SEEKING).any())


def _uniform(values: np.ndarray) -> float | np.ndarray:
    """The value as a float when every loop (and axis) has the same one."""
    first = values.flat[0]
    return float(first) if (values == first).all() else values


def _column(value: float | np.ndarray) -> float | np.ndarray:
    """A per-loop value against per-axis arrays: (B,) -> (B, 1); a float as it is."""
    return value if isinstance(value, float) else value[:, None]


class _Selection:
    """The new value for the selected loops, the old one for the rest; without a copy when
    every loop is selected (the common case: every loop seeking)."""

    def __init__(self, rows: np.ndarray) -> None:
        self.everyone = bool(rows.all())
        self._rows = rows

    def __call__(self, new, old):
        """Per-axis values, (B, n)."""
        return new if self.everyone else np.where(self._rows[:, None], new, old)

    def added(self, old: np.ndarray, increment, per_loop: bool = False) -> np.ndarray:
        """old + increment: in place (the same arithmetic, no new array) when every loop is
        selected."""
        if self.everyone:
            old += increment
            return old
        rows = self._rows if per_loop else self._rows[:, None]
        return np.where(rows, old + increment, old)

    def matrices(self, new, old):
        """Per-loop matrices, (B, m, m)."""
        return new if self.everyone else np.where(self._rows[:, None, None], new, old)
