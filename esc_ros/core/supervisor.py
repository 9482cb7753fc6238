"""Settle, hold and seek again: what a decayed ESC needs on a noisy plant that changes.

Beyond the paper (its law stays the default; all of this is off until ``settle_amplitude``
> 0). Once a(t) of eqs. (12)/(13) has decayed, theta_hat' = k xi integrates nothing but the
demodulated measurement noise (c(a) = 1 in the proposed schemes), so theta_hat random-walks;
and with a ~ 0 nothing can notice that the optimum moved. Phases:

* ``seeking``: the scheme's own equations. When the amplitude falls below
  ``settle_amplitude`` the search is over:
* ``settled``: the dither stops (amplitude 0), theta = theta_hat is held, and theta_hat, the
  filters and the Kalman estimate are frozen. Over the first ``BASELINE_WINDOWS`` level windows
  the goal-signed output is averaged into the settled level and its noise (standard
  deviation); from then on a first-order lag of time constant ``level_window`` (default one
  dither period) follows the output level. A new search starts when
    - the level falls more than max(``reseek_drop``, ``reseek_sigmas`` x the standard
      deviation of the level estimate) below the best settled level (the optimum moved, or
      the map fell), or
    - a probe finds a significant gradient, or ``seek()`` is called (``~/seek``).
* ``probing``: every ``probe_interval`` s while settled, a dither of ``probe_amplitude`` for
  ``probe_periods`` whole periods, theta_hat still frozen. y is fitted by least squares to
  c0 + c1 sin(w tau) + c2 cos(w tau) (the cosine takes the plant's phase lag); (c1, c2) ~ a J'
  for a small dither. If |(c1, c2)| is more than ``probe_threshold`` standard errors from zero
  (Wald test with the fit's own residual noise), a new search starts; else the hold goes on.
  A probe catches a move that a drop cannot: y rising everywhere while the optimum moves.
  With several axes every axis is dithered at its own frequency (periods of the slowest) and
  the fit has a sine and a cosine per axis; the Wald statistic takes all of them together.

A new search starts from the current theta_hat with amplitude ``reseek_amplitude`` (default
a0); the dither restarts at phase 0 (bumpless, as after a hold), the high-pass state starts at
the settled level and xi at 0, so the filters add no transient of their own.

Everything here is plain state in ``EscState``, so a checkpoint resumes in the same phase and a
replay of the recorded y reproduces every phase change.
"""

from __future__ import annotations

import math

import numpy as np

from esc_ros.core.config import EscConfig

SEEKING, SETTLED, PROBING = "seeking", "settled", "probing"
BASELINE_WINDOWS = 3.0


class Supervisor:
    """Stateless rules over ``EscState``; owned by an ``EscController``."""

    def __init__(self, config: EscConfig) -> None:
        period = 2.0 * math.pi / min(config.per_axis("omega"))
        self.level_window = config.level_window or period
        self.reseek_drop = config.reseek_drop
        self.reseek_sigmas = config.reseek_sigmas
        self.probe_interval = config.probe_interval
        self.probe_amplitude = config.probe_amplitude
        self.probe_length = config.probe_periods * period
        self.probe_threshold = config.probe_threshold
        self._omega = np.array(config.per_axis("omega"))
        self._axes = config.axes
        # least-squares sums of a probe over r = [1, sin w_1 tau, cos w_1 tau, ...]: the Gram
        # matrix sum r r^T (flat), sum y r, and sum y^2
        self._regressors = 2 * config.axes + 1

    def settle(self, state, t: float, y_signed: float) -> None:
        """Seeking -> settled at the sample (t, y): stop the dither, start the baseline."""
        state.phase = SETTLED
        state.amplitude = 0.0 if self._axes == 1 else np.zeros(self._axes)
        state.settled_at = t
        state.level_samples = 1
        state.level, state.level_m2 = y_signed, 0.0
        state.next_probe_at = t + max(self.probe_interval,
                                      BASELINE_WINDOWS * self.level_window)

    def hold_step(self, state, t: float, dt: float, y_signed: float) -> float | None:
        """One sample while settled or probing; returns the dither offset to add to theta_hat,
        or None when a new search must start."""
        if state.phase == PROBING:
            return self._probe_step(state, t, y_signed)
        if t - state.settled_at < BASELINE_WINDOWS * self.level_window:
            self._baseline(state, y_signed)
            return 0.0
        if state.level_samples:  # the baseline just ended
            self._end_baseline(state)
        state.level += -math.expm1(-dt / self.level_window) * (y_signed - state.level)
        state.best_level = max(state.best_level, state.level)
        if self.reseek_drop and state.best_level - state.level > self._drop_threshold(state, dt):
            state.last_trigger = "drop"
            return None
        if self.probe_interval and t >= state.next_probe_at:
            state.phase = PROBING
            state.probe_start = t
            state.probe_sums = [0.0] * (self._regressors * (self._regressors + 1) + 1)
        return 0.0

    def _baseline(self, state, y_signed: float) -> None:
        """Welford mean and variance of the settled output."""
        state.level_samples += 1
        delta = y_signed - state.level
        state.level += delta / state.level_samples
        state.level_m2 += delta * (y_signed - state.level)

    def _end_baseline(self, state) -> None:
        n = state.level_samples
        state.noise_std = math.sqrt(state.level_m2 / (n - 1)) if n > 1 else 0.0
        state.best_level = state.level
        state.level_samples = 0

    def _drop_threshold(self, state, dt: float) -> float:
        """reseek_drop, or the noise-relative bound: a first-order lag of white noise of
        standard deviation s has the standard deviation s sqrt(alpha / (2 - alpha))."""
        if not self.reseek_sigmas:
            return self.reseek_drop
        alpha = -math.expm1(-dt / self.level_window)
        level_std = state.noise_std * math.sqrt(alpha / (2.0 - alpha))
        return max(self.reseek_drop, self.reseek_sigmas * level_std)

    def _probe_step(self, state, t: float, y_signed: float) -> float | None:
        tau = t - state.probe_start
        if tau >= self.probe_length:
            state.probe_statistic, state.probe_gradient = self.probe_result(state.probe_sums)
            if state.probe_statistic > self.probe_threshold:
                state.last_trigger = "probe"
                return None
            state.phase = SETTLED
            state.next_probe_at = t + self.probe_interval
            return 0.0
        sines, cosines = np.sin(self._omega * tau), np.cos(self._omega * tau)
        regressors = np.empty(self._regressors)
        regressors[0], regressors[1::2], regressors[2::2] = 1.0, sines, cosines
        m = self._regressors
        sums = np.asarray(state.probe_sums)
        sums[:m * m] += np.outer(regressors, regressors).ravel()
        sums[m * m:-1] += y_signed * regressors
        sums[-1] += y_signed * y_signed
        state.probe_sums = sums.tolist()
        offset = self.probe_amplitude * sines
        return float(offset[0]) if self._axes == 1 else offset

    def probe_result(self, sums: list[float]) -> tuple[float, float]:
        """(Wald statistic of the sine and cosine terms in standard errors, |J'| estimate:
        the norm over the axes)."""
        m = self._regressors
        sums = np.asarray(sums)
        gram, moments, yy = sums[:m * m].reshape(m, m), sums[m * m:-1], float(sums[-1])
        n = gram[0, 0]
        if n < m + 1:
            return 0.0, 0.0
        try:
            coefficients = np.linalg.solve(gram, moments)
            inverse = np.linalg.inv(gram)
        except np.linalg.LinAlgError:
            return 0.0, 0.0
        residual = max(yy - float(coefficients @ moments), 0.0) / (n - m)
        harmonic = coefficients[1:]
        gradient = float(np.sqrt(harmonic @ harmonic)) / self.probe_amplitude
        if residual == 0.0:
            return (math.inf if gradient else 0.0), gradient
        wald = float(harmonic @ np.linalg.solve(inverse[1:, 1:] * residual, harmonic))
        return math.sqrt(max(wald, 0.0)), gradient
