"""Settle, keep theta_hat and seek again: what a decayed ESC needs on a noisy plant that
changes.

Beyond the paper (its law stays the default; all of this is off until ``settle_amplitude``
> 0). Once a(t) of eqs. (12)/(13) has decayed, theta_hat' = k xi integrates nothing but the
demodulated measurement noise (c(a) = 1 in the proposed schemes), so theta_hat random-walks;
and with a ~ 0 nothing can notice that the optimum moved. Phases:

* ``seeking``: the scheme's own equations. When the amplitude falls below
  ``settle_amplitude`` the search is over:
* ``settled``: the dither stops (amplitude 0), theta = theta_hat is kept, and theta_hat, the
  filters and the Kalman estimate are frozen. Over the first ``BASELINE_WINDOWS`` level windows
  the goal-signed output is averaged into the settled level and its noise (standard
  deviation), and a single sample far below them (``equations.collapsed``: more than
  reseek_drop and 10 of their standard deviations) is a drop at once; from then on a
  first-order lag of time constant ``level_window`` (default one dither period) follows the
  output level. A new search starts when
    - the level falls more than max(``reseek_drop``, ``reseek_sigmas`` x the standard
      deviation of the level estimate) below the best settled level (the optimum moved, or
      the map fell), or
    - a probe finds a significant gradient, or ``seek()`` is called (``~/seek``).
* ``probing``: every ``probe_interval`` s while settled, a dither of ``probe_amplitude`` for
  ``probe_periods`` whole periods, theta_hat still frozen. y is fitted by least squares to
  c0 + c1 sin(w tau) + c2 cos(w tau) (the cosine takes the plant's phase lag); (c1, c2) ~ a J'
  for a small dither. If |(c1, c2)| is more than ``probe_threshold`` standard errors from zero
  (Wald test with the fit's own residual noise), a new search starts; else theta_hat is kept.
  A probe catches a move that a drop cannot: y rising everywhere while the optimum moves.
  With several axes every axis is dithered at its own frequency (periods of the slowest) and
  the fit has a sine and a cosine per axis; the Wald statistic takes all of them together.

* ``tracking`` (``probe_tracking``, one axis): the probes follow a drifting optimum instead
  of only starting new searches. The first tracking probe is a pair: probe_periods periods
  at theta_hat + h, then at theta_hat - h (h = ``probe_amplitude``; each block's first
  dither period, the plant's transient after the step of theta, is not fitted). The
  difference of their (c1, c2) is 2 h J'' times the plant's response to the dither (gain and
  phase), so any later (c1, c2) gives the offset theta_hat - theta* = 2 h (c . d) / |d|^2
  without knowing J'', the gain or the phase. Then windows of ``TRACK_WINDOW_PROBES`` probe
  lengths fit y to c0 + (c + d tau) . (sin w tau, cos w tau): the offset at the window's end
  and its rate of change. A Kalman filter on (offset, rate) gathers them from window to
  window. Until a drift shows, only a significant estimate acts (a Newton step of theta_hat
  by the offset beyond ``STEP_SIGMAS`` standard errors; a rate beyond ``probe_threshold``
  standard errors switches to following it), so a still plant's theta_hat stays where it
  settled; once a rate is significant, theta_hat moves at the learnt rate while settled and
  every window hands its estimate over in full (a type-2 loop: a steady drift is followed
  without a lag). An offset of more than h is a move to search for: a new search starts.
  After a window that acted the next starts ``probe_interval_min`` later; after a quiet one
  the pause doubles, up to ``probe_interval``.

A new search starts from the current theta_hat with amplitude ``reseek_amplitude`` (default
a0); the dither restarts at angle 0 (bumpless, as after a hold), the high-pass state starts at
the settled level and xi at 0, so the filters add no transient of their own.

Everything here is plain state in ``EscState``, so a checkpoint resumes in the same phase and a
replay of the recorded y reproduces every phase change.
"""

from __future__ import annotations

import math

import numpy as np

from esc_ros.core.axes import SCALAR, ops_for
from esc_ros.core.config import EscConfig
from esc_ros.core.equations import collapsed, probe_regressors, watch_level, welford

SEEKING, SETTLED, PROBING, TRACKING = "seeking", "settled", "probing", "tracking"
BASELINE_WINDOWS = 3.0
# probe tracking: the curvature pair's halves, then windows
PAIR_HIGH, PAIR_LOW, TRACK_ON, TRACK_DRIFT = "pair_high", "pair_low", "on", "drift"
PAIR = (PAIR_HIGH, PAIR_LOW)
PAIR_SHIFT = {PAIR_HIGH: 1.0, PAIR_LOW: -1.0}  # theta_hat + h, - h; 0 in the windows
PAIR_REGRESSORS = 3  # 1, sin w tau, cos w tau
TRACK_REGRESSORS = 5  # and tau sin w tau, tau cos w tau: the offset's trend
TRACK_WINDOW_PROBES = 4  # a tracking window: this many probe lengths, fitted at once
RATE_MEMORY = 1e6  # windows over which a learnt drift rate may change by its prior
# A tracking step needs its offset this many standard errors from zero: a step is small (at
# most a probe amplitude) and undone by the next if wrong, so it need not be as sure as a new
# search (probe_threshold); on a still plant one window in a few hundred steps by mistake.
STEP_SIGMAS = 3.0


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
        self._ops = ops_for(config.axes)
        # least-squares sums of a probe over r = [1, sin w_1 tau, cos w_1 tau, ...]: the Gram
        # matrix sum r r^T (flat), sum y r, and sum y^2
        self._regressors = 2 * config.axes + 1
        self.tracking = config.probe_tracking
        self.probe_interval_min = config.probe_interval_min
        self.transient = period  # the start of a tracking block, not fitted
        window = TRACK_WINDOW_PROBES * self.probe_length
        # the drift rate before any is seen: about a probe amplitude per window (the
        # fastest a window can follow), and how fast a learnt rate may change (its variance
        # per second: RATE_MEMORY windows to lose what it knew)
        self._rate_prior = (self.probe_amplitude / window) ** 2
        self._rate_noise = self._rate_prior / (RATE_MEMORY * window)

    def settle(self, state, t: float, y_signed: float) -> None:
        """Seeking -> settled at the sample (t, y): stop the dither, start the baseline."""
        state.phase = SETTLED
        state.amplitude = self._ops.full(0.0, self._axes)
        state.settled_at = t
        state.level_samples = 1
        state.settled_level, state.level_m2 = y_signed, 0.0
        state.next_probe_at = t + max(self.probe_interval,
                                      BASELINE_WINDOWS * self.level_window)
        if self.tracking:  # a new optimum: its curvature and drift are learnt again
            self._start_learning(state, t)
            state.next_probe_at = t + BASELINE_WINDOWS * self.level_window

    def _start_learning(self, state, t: float) -> None:
        state.tracking_stage, state.drift_rate = "", 0.0
        state.tracking_estimate = [0.0, 0.0]
        state.tracking_covariance = [self.probe_amplitude ** 2, 0.0, self._rate_prior]
        state.tracking_estimated_at = t

    def forget_tracking(self, state) -> None:
        """What tracking learnt, measured with another probe: learnt again from the next
        probe on (a running tracking probe ends)."""
        t = state.t_last or 0.0
        self._start_learning(state, t)
        if state.phase == TRACKING:
            self._pause(state, t, 0.0)

    def settled_step(self, state, t: float, dt: float, y_signed: float) -> float | None:
        """One sample while settled or probing; returns the dither offset to add to theta_hat,
        or None when a new search must start."""
        if state.phase == PROBING:
            return self._probe_step(state, t, y_signed)
        if state.phase == TRACKING:
            return self._track_step(state, t, dt, y_signed)
        if t - state.settled_at < BASELINE_WINDOWS * self.level_window:
            if collapsed(SCALAR, state.settled_level, state.level_m2, state.level_samples,
                         y_signed, self.reseek_drop, self.reseek_sigmas):
                state.last_trigger = "drop"
                return None
            self._baseline(state, y_signed)
            return 0.0
        if state.level_samples:  # the baseline just ended
            self._end_baseline(state)
        self._follow_drift(state, dt)
        state.settled_level, state.best_level, dropped = watch_level(
            SCALAR, state.settled_level, state.best_level, y_signed,
            -math.expm1(-dt / self.level_window), state.noise_std, self.reseek_drop,
            self.reseek_sigmas)
        if dropped:
            state.last_trigger = "drop"
            return None
        if self.probe_interval and t >= state.next_probe_at:
            if self.tracking:
                self._start_tracking(state, t)
                return self._track_step(state, t, 0.0, y_signed)
            state.phase = PROBING
            state.probe_start = t
            state.probe_sums = [0.0] * (self._regressors * (self._regressors + 1) + 1)
        return 0.0

    def _baseline(self, state, y_signed: float) -> None:
        """Welford mean and variance of the settled output."""
        state.level_samples += 1
        state.settled_level, state.level_m2 = welford(state.settled_level, state.level_m2,
                                                      state.level_samples, y_signed)

    def _end_baseline(self, state) -> None:
        n = state.level_samples
        state.noise_std = math.sqrt(state.level_m2 / (n - 1)) if n > 1 else 0.0
        state.best_level = state.settled_level
        state.level_samples = 0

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
        regressors, sines = probe_regressors(self._omega * tau)
        _accumulate(state, regressors.tolist(), y_signed)
        return self._ops.of_axes(self.probe_amplitude * sines)

    def probe_result(self, sums: list[float]) -> tuple[float, float]:
        """(Wald statistic of the sine and cosine terms in standard errors, |J'| estimate:
        the norm over the axes)."""
        fit = least_squares(sums, self._regressors)
        if fit is None:
            return 0.0, 0.0
        coefficients, covariance = fit
        harmonic = coefficients[1:]
        gradient = float(np.sqrt(harmonic @ harmonic)) / self.probe_amplitude
        return _wald(harmonic, covariance[1:, 1:]), gradient

    # probe tracking ---------------------------------------------------------------------
    def _start_tracking(self, state, t: float) -> None:
        """A tracking probe: the curvature pair until the curvature is known, then windows."""
        state.phase = TRACKING
        state.tracking_stage = state.tracking_stage or PAIR_HIGH
        self._new_block(state, t)

    def _new_block(self, state, t: float) -> None:
        m = _regressor_count(state.tracking_stage)
        state.probe_start = t
        state.probe_sums = [0.0] * (m * (m + 1) + 1)
        state.tracking_next_eval = t + self.transient + self.probe_length

    def _follow_drift(self, state, dt: float) -> None:
        """theta_hat moves at the learned drift rate while settled (0 until a step learnt
        one: a still plant's theta_hat stays frozen)."""
        if state.drift_rate:
            state.theta_hat = state.theta_hat + state.drift_rate * dt

    def _track_step(self, state, t: float, dt: float, y_signed: float) -> float | None:
        """One sample of a tracking probe; the offset to add to theta_hat, None for a new
        search. theta is theta_hat (+h or -h in the curvature pair) + probe_amplitude
        sin(w tau); the first ``transient`` s of each block (the plant's transient after a
        step of theta) are not fitted."""
        self._follow_drift(state, dt)
        if t >= state.tracking_next_eval:
            if not self._track_evaluate(state, t):
                return None
            if state.phase != TRACKING:
                return 0.0
        tau = t - state.probe_start
        sine = math.sin(self._omega[0] * tau)
        if tau >= self.transient:
            cosine = math.cos(self._omega[0] * tau)
            if state.tracking_stage in PAIR:
                regressors = [1.0, sine, cosine]
            else:
                regressors = [1.0, sine, cosine, tau * sine, tau * cosine]
            _accumulate(state, regressors, y_signed)
        return self.probe_amplitude * (PAIR_SHIFT.get(state.tracking_stage, 0.0) + sine)

    def _track_evaluate(self, state, t: float) -> bool:
        """At the end of a block: the pair's halves, or a window's test; False for a new
        search."""
        stage = state.tracking_stage
        fit = least_squares(state.probe_sums, _regressor_count(stage))
        if fit is None:  # no usable fit (a constant y): nothing learnt, try again later
            state.tracking_stage = "" if stage in PAIR else stage
            self._pause(state, t, self.probe_interval)
            return True
        coefficients, covariance = fit
        if stage == PAIR_HIGH:
            c, v = coefficients[1:3], covariance[1:3, 1:3]
            state.tracking_pair = [*c.tolist(), v[0, 0], v[0, 1], v[1, 1]]
            state.tracking_stage = PAIR_LOW
            self._new_block(state, t)
            return True
        if stage == PAIR_LOW:
            return self._end_pair(state, t, coefficients[1:3], covariance[1:3, 1:3])
        return self._end_block(state, t, coefficients, covariance)

    def _end_pair(self, state, t: float, low: np.ndarray, low_cov: np.ndarray) -> bool:
        """(c1, c2) at theta_hat + h and - h, h = probe_amplitude: their difference is
        2 h J'' times the plant's response to the dither at w (gain and phase), so
        offset = 2 h (c . d) / |d|^2 with d the difference, whatever that response is."""
        high = np.array(state.tracking_pair[:2])
        high_cov = np.array([[state.tracking_pair[2], state.tracking_pair[3]],
                             [state.tracking_pair[3], state.tracking_pair[4]]])
        difference = high - low
        state.probe_statistic = _wald(difference, high_cov + low_cov)
        if state.probe_statistic <= self.probe_threshold:  # no curvature seen: as a probe
            state.tracking_stage = ""
            self._pause(state, t, self.probe_interval)
            return True
        weights = 2.0 * self.probe_amplitude * difference / float(difference @ difference)
        state.tracking_weights = weights.tolist()
        state.tracking_stage = TRACK_ON
        offset = float(weights @ (high + low)) / 2.0  # at the pair's middle: theta_hat
        variance = float(weights @ (high_cov + low_cov) @ weights) / 4.0
        self._predict(state, t)
        self._update(state, np.array([offset]), np.array([[variance]]), np.array([[1.0, 0.0]]))
        return self._act(state, t)

    def _end_block(self, state, t: float, coefficients: np.ndarray,
                   covariance: np.ndarray) -> bool:
        """A tracking block's end: at the window's end its fit (the offset of theta_hat from
        theta* as a straight line in time) updates the estimate; before it, only a move
        too big to track (a new search) is looked for."""
        w1, w2 = state.tracking_weights
        length = t - state.probe_start
        at_end = np.array([0.0, w1, w2, w1 * length, w2 * length])
        rate = np.array([0.0, 0.0, 0.0, w1, w2])
        offset = float(at_end @ coefficients)
        if length - self.transient < TRACK_WINDOW_PROBES * self.probe_length:
            spread = math.sqrt(max(float(at_end @ covariance @ at_end), 1e-300))
            if abs(offset) > self.probe_amplitude and abs(offset) > self.probe_threshold * spread:
                state.probe_statistic = abs(offset) / spread
                state.last_trigger = "probe"
                return False
            state.tracking_next_eval = t + self.probe_length
            return True
        measured = np.array([offset, float(rate @ coefficients)])
        jacobian = np.stack([at_end, rate])
        self._predict(state, t)
        self._update(state, measured, jacobian @ covariance @ jacobian.T, np.eye(2))
        return self._act(state, t)

    def _predict(self, state, t: float) -> None:
        """The estimate carried to t: the offset grows at the rate, which may wander."""
        elapsed = t - state.tracking_estimated_at
        e, r = state.tracking_estimate
        pee, per, prr = state.tracking_covariance
        state.tracking_estimate = [e + r * elapsed, r]
        state.tracking_covariance = [pee + 2.0 * elapsed * per + elapsed * elapsed * prr,
                                     per + elapsed * prr, prr + self._rate_noise * elapsed]
        state.tracking_estimated_at = t

    @staticmethod
    def _update(state, measured: np.ndarray, noise: np.ndarray, h: np.ndarray) -> None:
        """Kalman update of (offset, rate) with measured = h (offset, rate) + noise."""
        x = np.array(state.tracking_estimate)
        pee, per, prr = state.tracking_covariance
        p = np.array([[pee, per], [per, prr]])
        innovation = measured - h @ x
        gain = p @ h.T @ np.linalg.inv(h @ p @ h.T + noise)
        x = x + gain @ innovation
        p = (np.eye(2) - gain @ h) @ p
        state.tracking_estimate = x.tolist()
        state.tracking_covariance = [p[0, 0], 0.5 * (p[0, 1] + p[1, 0]), p[1, 1]]

    def _act(self, state, t: float) -> bool:
        """What the estimate calls for. Until a drift is seen, only a significant estimate
        is acted on (STEP_SIGMAS for a step of theta_hat, probe_threshold for a drift rate):
        a still plant's theta_hat stays where it settled. Once a drift rate is significant
        theta_hat follows it, and from then on every window hands its estimate over in
        full (offset into a step, rate into the drift theta_hat follows): a type-2 loop,
        which follows a steady drift without a lag. A step is a Newton step (the offset is
        theta_hat - theta* from the probe's gradient and the pair's curvature); an optimum
        more than a probe amplitude away starts a new search instead (False)."""
        (offset, rate), (pee, _per, prr) = state.tracking_estimate, state.tracking_covariance
        state.probe_statistic = (abs(offset) / math.sqrt(pee) if pee > 0.0
                                 else math.inf if offset else 0.0)
        drifting = state.tracking_stage == TRACK_DRIFT
        if not drifting and abs(rate) > self.probe_threshold * math.sqrt(prr):
            state.tracking_stage = drifting = TRACK_DRIFT
        if drifting:
            state.drift_rate -= rate
            state.tracking_estimate[1] = 0.0
        if drifting or state.probe_statistic > STEP_SIGMAS:
            if abs(offset) > self.probe_amplitude:
                state.last_trigger = "probe"
                return False
            state.theta_hat = state.theta_hat - offset
            state.last_step = offset
            state.tracking_steps += 1
            state.tracking_estimate[0] = 0.0
            self._pause(state, t, self.probe_interval_min)
        else:  # quiet: a still optimum; probe less often
            self._pause(state, t, min(self.probe_interval,
                                      max(2.0 * state.probe_pause, self.probe_length)))
        return True

    def _pause(self, state, t: float, pause: float) -> None:
        state.phase = SETTLED
        state.probe_pause = pause
        state.next_probe_at = t + pause


def _regressor_count(stage: str) -> int:
    """How many terms a tracking block fits: the pair's 1, sin, cos, or a window's with the
    trend too."""
    return PAIR_REGRESSORS if stage in PAIR else TRACK_REGRESSORS


def least_squares(sums: list[float], m: int) -> tuple[np.ndarray, np.ndarray] | None:
    """(coefficients, their covariance) of the fit whose sums ``_accumulate`` kept (the
    residual noise estimated from the fit itself); None without enough samples or for a
    singular fit."""
    sums = np.asarray(sums)
    gram, moments, yy = sums[:m * m].reshape(m, m), sums[m * m:-1], float(sums[-1])
    n = gram[0, 0]
    if n < m + 1:
        return None
    try:
        coefficients = np.linalg.solve(gram, moments)
        inverse = np.linalg.inv(gram)
    except np.linalg.LinAlgError:
        return None
    residual = max(yy - float(coefficients @ moments), 0.0) / (n - m)
    return coefficients, inverse * residual


def _wald(estimate: np.ndarray, covariance: np.ndarray) -> float:
    """How many standard errors ``estimate`` is from zero (the Wald statistic's root)."""
    if not estimate.any():
        return 0.0
    try:
        wald = float(estimate @ np.linalg.solve(covariance, estimate))
    except np.linalg.LinAlgError:
        return math.inf
    return math.sqrt(max(wald, 0.0)) if math.isfinite(wald) else math.inf


def _accumulate(state, regressors: list[float], y_signed: float) -> None:
    """Add a sample to the least-squares sums: the Gram matrix sum r r^T (flat), sum y r,
    and sum y^2. Plain floats: a probe's few regressors cost less so than as arrays."""
    sums = state.probe_sums
    k = 0
    for a in regressors:
        for b in regressors:
            sums[k] += a * b
            k += 1
    for r in regressors:
        sums[k] += y_signed * r
        k += 1
    sums[k] += y_signed * y_signed
