"""B independent ESC loops of n axes stepped at once: the schemes' equations on arrays.

For sweeps and Monte-Carlo runs (``esc_ros sweep``) and the tuner's verification, where one
Python loop per run costs hours. Loop b of a batch computes what ``make_controller`` computes
for configuration b, to rounding: the same zero-order-hold equations (filters.py, the
schemes' modules, eqs. (12)-(15)), the same limits and anti-windup, the same supervisor
rules (supervisor.py) and scheme-1's Kalman filter of eq. (5) as batched array operations
(filterpy's Joseph-form update, the reference it is tested against). Every state field is an
array of shape (B, n), or (B,) where it is one per loop.

All loops take their samples at the same times. Any numeric parameter may differ from loop
to loop; the scheme, the number of axes and ``decay_coupling`` are the batch's. Not here:
hold / seek / reset / reconfigure / checkpoints, which belong to a live node.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from esc_ros.core.config import EscConfig
from esc_ros.core.supervisor import BASELINE_WINDOWS, Supervisor

SEEKING, SETTLED, PROBING = 0, 1, 2  # phase codes (supervisor.SEEKING, SETTLED, PROBING)
PER_AXIS = ("omega", "k", "a0", "theta_hat0", "xi0", "theta_min", "theta_max", "slew_rate")
PER_LOOP = ("omega_h", "omega_l", "decay_rate", "gamma", "eta0", "settle_amplitude",
            "reseek_drop", "reseek_sigmas", "reseek_amplitude", "probe_interval",
            "probe_amplitude", "probe_threshold")


class BatchError(ValueError):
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
        tracking = [config for config in configs if config.probe_tracking]
        if tracking:
            raise BatchError("parameter 'probe_tracking' = true: the batch core does not "
                             "track a drifting optimum; run these loops one at a time "
                             "(esc_ros simulate)")
        self.scheme = _same(configs, "scheme")
        self.axes = _same(configs, "axes")
        self._per_axis_measure = _same(configs, "decay_coupling") == "per_axis" and \
            self.axes > 1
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
        self._power = np.array([config.decay_power for config in configs])[:, None]
        self._linear_decay = bool((self._power == 1.0).all())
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
        windows = np.array([config.level_window for config in configs])
        self._level_window = np.where(windows > 0, windows, period)
        self._probe_length = np.array([config.probe_periods for config in configs]) * period
        # a probe's result is the per-loop supervisor's own least-squares code, run for the
        # few loops whose probe ends at a step
        self._supervisors = [Supervisor(config) if config.supervised else None
                             for config in configs]
        self._filtered = self.scheme != "tan"
        b, n = self.size, self.axes
        self.theta_hat = p["theta_hat0"].copy()
        self.theta = p["theta_hat0"].copy()
        self.amplitude = p["a0"].copy()
        self.xi = p["xi0"].copy()
        self.eta = p["eta0"].copy()
        self.windup = np.zeros((b, n))
        self.t_origin = np.full(b, math.nan)
        self._common_origin: float | None = None  # t0 while every loop's is the same
        self.t_last: float | None = None
        self.resuming = np.zeros(b, dtype=bool)
        self.phase = np.full(b, SEEKING)
        self.reseeks = np.zeros(b, dtype=np.int64)
        self.first_settled_at = np.full(b, math.nan)
        self.settled_at = np.zeros(b)
        self.level = np.zeros(b)
        self.level_m2 = np.zeros(b)
        self.level_samples = np.zeros(b)
        self.best_level = np.zeros(b)
        self.noise_std = np.zeros(b)
        self.next_probe_at = np.zeros(b)
        self.probe_start = np.zeros(b)
        self.probe_sums = np.zeros((b, (2 * n + 1) * (2 * n + 2) + 1))
        self.probe_statistic = np.zeros(b)
        self._coefficients_dt = None
        self.kalman = _BatchKalman(configs, p["omega"]) if self.scheme == "scheme1" else None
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
        self.eta = np.where(first, y_signed, self.eta)
        everyone_at_once = bool(rows.all()) and np.isnan(self.t_origin).all()
        self.t_origin = np.where(rows, t, self.t_origin)
        self._common_origin = t if everyone_at_once else None
        self.resuming = self.resuming & ~rows
        self._starts_pending = bool(np.isnan(self.t_origin).any() or self.resuming.any())

    def _coefficients(self, dt: float):
        """(high-pass gain, low-pass gain, w_old, w_input) of FirstOrderLag, per loop."""
        if self._coefficients_dt != dt:
            hot = self._hot
            high = -np.expm1(-hot["omega_h"] * dt)
            low = -np.expm1(-hot["omega_l"] * dt)
            old = low / hot["omega_l"]  # only filtered schemes ask: omega_l > 0 there
            self._coefficients_cache = (high, _column(low), _column(old), _column(dt - old))
            self._coefficients_dt = dt
        return self._coefficients_cache

    def _integrate(self, keep: _Selection, sine: np.ndarray, dt: float,
                   y_signed: np.ndarray) -> None:
        hot = self._hot
        if not self._filtered:  # Tan et al.: theta_hat' = w delta y sin(w t) (tan.py)
            # k sign y_raw = k y_signed exactly: a sign flip rounds nothing
            increment = self._unwound(hot["k"] * y_signed[:, None] * sine * dt)
            self.theta_hat = keep.added(self.theta_hat, increment)
            decayed = self._decay(_column(hot["decay_rate"]), dt)
            self.amplitude = keep(self._unless_clamped(decayed), self.amplitude)
            return
        high, low, old, new = self._coefficients(dt)
        self.eta = keep.added(self.eta, high * (y_signed - self.eta), per_loop=True)
        demodulated = (y_signed - self.eta)[:, None] * sine
        if self.scheme == "classical":
            demodulated = demodulated * self.amplitude
        increment = self._unwound(hot["k"] * (self.xi * old + demodulated * new))
        self.theta_hat = keep.added(self.theta_hat, increment)
        self.xi = keep.added(self.xi, low * (demodulated - self.xi))
        if self.scheme == "classical":
            return  # the amplitude stays a0 (classical.py)
        if self.kalman is not None:  # eq. (12): the Kalman |J'_hat|, fed the raw y
            self.kalman.step(keep, dt, self._sign * y_signed, self.amplitude)
            self.gradient_estimate = keep(self.kalman.magnitude(), self.gradient_estimate)
            measure = self.gradient_estimate
        else:  # eq. (13): |xi|
            measure = np.abs(self.xi)
        if not self._per_axis_measure and self.axes > 1:
            measure = np.sqrt((measure * measure).sum(axis=1))[:, None]
        # -gamma m and -rate dt as m (-gamma) and rate (-dt): a sign flip rounds nothing
        rate = _column(hot["decay_rate"]) * np.exp(measure * -_column(hot["gamma"]))
        self.amplitude = keep(self._unless_clamped(self._decay(rate, dt)), self.amplitude)

    def _decay(self, rate: np.ndarray, dt: float) -> np.ndarray:
        """filters.decay_amplitude: a exp(-rate dt) for g(a) = a, the power law otherwise."""
        a = self.amplitude
        linear = a * np.exp(rate * -dt)
        if self._linear_decay:
            return linear
        power = 1.0 - self._power
        with np.errstate(divide="ignore", invalid="ignore"):
            law = np.where(a > 0.0, (a ** power - power * rate * dt) ** (1.0 / power), 0.0)
        return np.where(self._power == 1.0, linear, law)

    def _unwound(self, increment: np.ndarray) -> np.ndarray:
        """No theta_hat increment that pushes further into a clamped limit (base.py)."""
        if not self._limited:
            return increment
        return np.where(increment * self.windup > 0, 0.0, increment)

    def _unless_clamped(self, amplitude: np.ndarray) -> np.ndarray:
        if not self._limited:
            return amplitude
        return np.where(self.windup != 0, self.amplitude, amplitude)

    def _send(self, raw: np.ndarray, dt: float | None) -> None:
        if not self._limited:
            self.theta = raw
            return
        theta = raw
        if dt is not None and self._slew_limited:
            step = self._p["slew_rate"] * dt
            theta = np.clip(theta, self.theta - step, self.theta + step)
        theta = np.clip(theta, self._p["theta_min"], self._p["theta_max"])
        self.windup = np.sign(raw - theta)
        self.theta = theta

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
        self.level = np.where(rows, y_signed, self.level)
        self.level_m2 = np.where(rows, 0.0, self.level_m2)

    def _settled(self, rows: np.ndarray, t: float, dt: float,
              y_signed: np.ndarray) -> np.ndarray | float:
        """Settled and probing loops: theta_hat frozen, the level watched for a drop, probes
        every probe_interval; returns the probes' dither offsets (0 elsewhere)."""
        probing = rows & (self.phase == PROBING)
        rows = rows & ~probing  # a probe that ends now is settled only from the next sample
        offset = self._probe(probing, t, y_signed) if probing.any() else 0.0
        baseline = rows & (t - self.settled_at < BASELINE_WINDOWS * self._level_window)
        if baseline.any():  # Welford mean and variance of the settled output
            samples = self.level_samples + 1.0
            delta = y_signed - self.level
            level = self.level + delta / samples
            self.level_m2 = np.where(baseline, self.level_m2 + delta * (y_signed - level),
                                     self.level_m2)
            self.level = np.where(baseline, level, self.level)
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
            self.best_level = np.where(ending, self.level, self.best_level)
            self.level_samples = np.where(ending, 0.0, self.level_samples)
        alpha = -np.expm1(-dt / self._level_window)
        self.level = np.where(watching, self.level + alpha * (y_signed - self.level), self.level)
        self.best_level = np.where(watching, np.maximum(self.best_level, self.level),
                                   self.best_level)
        p = self._p
        level_std = self.noise_std * np.sqrt(alpha / (2.0 - alpha))
        threshold = np.where(p["reseek_sigmas"] > 0,
                             np.maximum(p["reseek_drop"], p["reseek_sigmas"] * level_std),
                             p["reseek_drop"])
        drop = watching & (p["reseek_drop"] > 0) & (self.best_level - self.level > threshold)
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
            self._start_search(found, self.level)
        going = rows & ~ending
        angle = self._p["omega"] * tau[:, None]
        sines, cosines = np.sin(angle), np.cos(angle)
        regressors = np.empty((self.size, 2 * self.axes + 1))
        regressors[:, 0], regressors[:, 1::2], regressors[:, 2::2] = 1.0, sines, cosines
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
        if self._filtered:  # filtered.py: y - eta starts at the level's noise, xi at 0
            self.eta = np.where(rows, level, self.eta)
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


class _BatchKalman:
    """Scheme-1's gradient estimator (kalman.py) for B loops: psi (B, m), P (B, m, m) with
    m = 2 n + 1, the continuous-discrete filter of eq. (5) with filterpy's Joseph-form update."""

    def __init__(self, configs: Sequence[EscConfig], omega: np.ndarray) -> None:
        b, n = omega.shape
        self._omega = omega
        self._q = np.array([config.kalman.q for config in configs])
        self._r = np.array([config.kalman.r for config in configs])
        self._p0 = np.array([config.kalman.p0 for config in configs])
        self.size = 2 * n + 1
        self.mean = np.zeros((b, self.size))
        self.covariance = np.eye(self.size) * self._p0[:, None, None]
        self._dt = None

    def magnitude(self) -> np.ndarray:
        return np.hypot(self.mean[:, 0:-1:2], self.mean[:, 1:-1:2])

    def _rotations(self, angles: np.ndarray) -> np.ndarray:
        """Block-diagonal rotations by angle (B, n) (kalman.axes_transition), (B, m, m)."""
        b, n = angles.shape
        c, s = np.cos(angles), np.sin(angles)
        matrix = np.zeros((b, self.size, self.size))
        for i in range(n):
            matrix[:, 2 * i, 2 * i], matrix[:, 2 * i, 2 * i + 1] = c[:, i], s[:, i]
            matrix[:, 2 * i + 1, 2 * i], matrix[:, 2 * i + 1, 2 * i + 1] = -s[:, i], c[:, i]
        matrix[:, -1, -1] = 1.0
        return matrix

    def _noise(self, dt: float) -> np.ndarray:
        """Qd of kalman.discrete_process_noise per pair, q3 dt for J."""
        w = self._omega
        q1, q2, q3 = (self._q[:, i:i + 1] for i in range(3))
        cos_sq = 0.5 * dt + np.sin(2.0 * w * dt) / (4.0 * w)
        sin_sq = dt - cos_sq
        off = (q2 - q1) * (np.sin(w * dt) ** 2 / (2.0 * w))
        noise = np.zeros((len(w), self.size, self.size))
        for i in range(w.shape[1]):
            noise[:, 2 * i, 2 * i] = q1[:, 0] * cos_sq[:, i] + q2[:, 0] * sin_sq[:, i]
            noise[:, 2 * i, 2 * i + 1] = noise[:, 2 * i + 1, 2 * i] = off[:, i]
            noise[:, 2 * i + 1, 2 * i + 1] = q1[:, 0] * sin_sq[:, i] + q2[:, 0] * cos_sq[:, i]
        noise[:, -1, -1] = q3[:, 0] * dt
        return noise

    def step(self, keep: _Selection, dt: float, y: np.ndarray, amplitude: np.ndarray) -> None:
        """predict(dt) then update(y) with H = [a_1, 0, ..., a_n, 0, 1], for the loops
        ``keep`` selects."""
        if self._dt != dt:
            self._transition = self._rotations(self._omega * dt)
            self._process = self._noise(dt)
            self._measurement_noise = self._r / dt
            self._dt = dt
        f = self._transition
        mean = np.einsum("bij,bj->bi", f, self.mean)
        covariance = f @ self.covariance @ np.swapaxes(f, 1, 2) + self._process
        h = np.zeros((len(y), self.size))
        h[:, 0:-1:2], h[:, -1] = amplitude, 1.0
        residual = y - np.einsum("bi,bi->b", h, mean)
        pht = np.einsum("bij,bj->bi", covariance, h)
        s = np.einsum("bi,bi->b", h, pht) + self._measurement_noise
        gain = pht * (1.0 / s)[:, None]
        mean = mean + gain * residual[:, None]
        i_kh = np.eye(self.size) - gain[:, :, None] * h[:, None, :]
        weighted = gain * self._measurement_noise[:, None]  # K R, then (K R) K^T
        covariance = (i_kh @ covariance @ np.swapaxes(i_kh, 1, 2) +
                      weighted[:, :, None] * gain[:, None, :])
        self.mean = keep(mean, self.mean)
        self.covariance = keep.matrices(covariance, self.covariance)

    def rotate(self, rows: np.ndarray, angles: np.ndarray) -> None:
        rotation = self._rotations(angles)
        mean = np.einsum("bij,bj->bi", rotation, self.mean)
        covariance = rotation @ self.covariance @ np.swapaxes(rotation, 1, 2)
        self.mean = np.where(rows[:, None], mean, self.mean)
        self.covariance = np.where(rows[:, None, None], covariance, self.covariance)

    def restart(self, rows: np.ndarray, level: np.ndarray) -> None:
        mean = np.zeros_like(self.mean)
        mean[:, -1] = level
        self.mean = np.where(rows[:, None], mean, self.mean)
        self.covariance = np.where(rows[:, None, None],
                                   np.eye(self.size) * self._p0[:, None, None], self.covariance)
