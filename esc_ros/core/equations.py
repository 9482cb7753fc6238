"""Each scheme's equations, written once for one loop and for a batch of loops.

The per-loop controller (base.py: a float per signal for one axis, an array of n for several)
and the batch (batch.py: arrays of shape (B, n), the per-loop signals eta and y as (B, 1)
columns) both step through these functions, so what a scheme computes is in one place. They
are pure: they take the state's values and the gains and return the new values; the caller
decides which loops take them (a batch keeps the old values of a loop that is not seeking) and
how the gains are held (a float where every loop shares one). ``ops`` spells the few
operations that differ between floats and arrays (axes.py).

Seeking, over one sample interval dt with y held (filters.py), tau the time since t0:

    eta <- eta + (1 - exp(-w_h dt)) (y - eta)                       high-pass: y - eta
    xi  <- xi + (1 - exp(-w_l dt)) (c(a) (y - eta) sin(w tau) - xi)  demodulation, low-pass
    theta_hat <- theta_hat + k int xi dt                            theta_hat' = k xi
    a   <- the scheme's amplitude law over dt (filters.decay_amplitude)

with c(a) = a for classical ESC and 1 for the proposed schemes (Section 2, step (c)). The
amplitude laws: eq. (12) a' = -lambda_1 g(a) exp(-gamma_1 |J'_hat|) (scheme-1, the Kalman
estimate, kalman.py), eq. (13) a' = -lambda_2 g(a) exp(-gamma_2 |xi|) (scheme-2), a = a0
(classical), and Tan et al.'s theta_hat' = w delta y sin(w t), a' = -w delta eps g(a) without
filters (``k`` holds w delta, ``decay_rate`` w delta eps).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from esc_ros.core.filters import decay_amplitude

# what drives a scheme's amplitude
KALMAN_GRADIENT = "kalman gradient"  # eq. (12): |J'_hat| of scheme-1's Kalman filter
FILTERED_GRADIENT = "filtered gradient"  # eq. (13): |xi|
OWN_DECAY = "own decay"  # Tan et al.: a decays on its own
CONSTANT = "constant"  # classical ESC: a = a0


@dataclass(frozen=True)
class Law:
    """What sets one scheme's seeking equations apart from the others'."""

    filtered: bool  # the Krstic-Wang loop of Figs. 1-2 (high-pass, low-pass); Tan et al. not
    amplitude_in_demodulation: bool  # c(a) = a (classical ESC) instead of 1
    amplitude: str  # KALMAN_GRADIENT, FILTERED_GRADIENT, OWN_DECAY or CONSTANT


LAWS = {
    "scheme1": Law(filtered=True, amplitude_in_demodulation=False, amplitude=KALMAN_GRADIENT),
    "scheme2": Law(filtered=True, amplitude_in_demodulation=False, amplitude=FILTERED_GRADIENT),
    "classical": Law(filtered=True, amplitude_in_demodulation=True, amplitude=CONSTANT),
    "tan": Law(filtered=False, amplitude_in_demodulation=False, amplitude=OWN_DECAY),
}


class Gains(NamedTuple):
    """The gains of the seeking step: per axis (k), per loop (the rest), each a float or an
    array that broadcasts against the state (a (B, 1) column in a batch)."""

    k: float | np.ndarray
    decay_rate: float | np.ndarray
    gamma: float | np.ndarray
    decay_power: float | np.ndarray
    # each axis's amplitude by its own measure; else by the norm over the axes (filtered.py)
    per_axis_measure: bool


def seeking_step(law: Law, ops, gains: Gains, state, sine, dt: float, y_signed,
                 lags: tuple | None, gradient=None, windup=None) -> tuple:
    """One sample interval of the scheme's equations (above) from ``state``'s eta, xi and
    amplitude: the new (eta, xi, theta_hat increment, amplitude). ``lags`` are the high-pass's
    and the low-pass's filters.lag_coefficients at this dt (None without filters),
    ``gradient`` scheme-1's |J'_hat| (per axis) after this sample, ``windup`` the last
    theta's clamping where a limit clamped it (None: nothing clamped, no anti-windup)."""
    eta, xi, amplitude = state.eta, state.xi, state.amplitude
    if law.filtered:
        high_pass, (gain, weight_old, weight_input) = lags
        eta = eta + high_pass[0] * (y_signed - eta)
        demodulated = (y_signed - eta) * sine
        if law.amplitude_in_demodulation:
            demodulated = demodulated * amplitude
        # theta_hat' = k xi integrated exactly over the interval as xi moves
        step = gains.k * (xi * weight_old + demodulated * weight_input)
        xi = xi + gain * (demodulated - xi)
    else:
        step = gains.k * y_signed * sine * dt
    if law.amplitude != CONSTANT:  # a = a0 is what leaves classical ESC's oscillation
        rate = gains.decay_rate
        if law.amplitude != OWN_DECAY:
            measure = gradient if law.amplitude == KALMAN_GRADIENT else abs(xi)
            if not gains.per_axis_measure:
                measure = ops.norm(measure)
            rate = rate * ops.exp(-gains.gamma * measure)  # m held over the interval
        amplitude = decay_amplitude(amplitude, rate, dt, gains.decay_power)
    if windup is not None:
        step = unwound(ops, step, windup)
        # a plant that is not seeing the dither the estimate assumes must not shrink it
        amplitude = ops.where(windup != 0, state.amplitude, amplitude)
    return eta, xi, step, amplitude


def unwound(ops, step, windup):
    """Anti-windup: no theta_hat increment that pushes further into a clamped limit."""
    return ops.where(step * windup > 0, 0.0, step)


def limited(ops, raw, previous, dt: float | None, slew_rate, low, high,
            slew_limited: bool):
    """(theta, windup): the unlimited ``raw`` theta rate-limited to ``slew_rate`` from the
    ``previous`` one and clamped to [low, high]; windup +1 where it was clamped from above,
    -1 from below, 0 elsewhere."""
    theta = raw
    if dt is not None and slew_limited:
        step = slew_rate * dt
        theta = ops.clip(theta, previous - step, previous + step)
    theta = ops.clip(theta, low, high)
    return theta, ops.windup(raw, theta)


# settled (supervisor.py) -----------------------------------------------------------------------
def welford(level, m2, samples, y_signed):
    """(mean, sum of squared deviations) with the sample y added; ``samples`` counts it."""
    delta = y_signed - level
    level = level + delta / samples
    return level, m2 + delta * (y_signed - level)


COLLAPSE_SAMPLES = 10  # baseline samples before a single one far below them is a collapse
COLLAPSE_SIGMAS = 10.0  # ... that far below, in the baseline's standard deviations


def collapsed(ops, mean, m2, samples, y_signed, reseek_drop, reseek_sigmas):
    """Whether the sample y lies so far below the ``samples`` baseline samples before it
    (their Welford mean and m2) that it is no noise: more than reseek_drop and more than
    max(reseek_sigmas, COLLAPSE_SIGMAS) of their standard deviations (only with reseek_drop
    > 0, after COLLAPSE_SAMPLES). Without it a plant that collapses while the settled level
    is still being measured (BASELINE_WINDOWS level windows) would go unseen until then."""
    with np.errstate(divide="ignore", invalid="ignore"):
        std = ops.sqrt(m2 / ops.maximum(samples - 1.0, 1.0))
    threshold = ops.maximum(reseek_drop, ops.maximum(reseek_sigmas, COLLAPSE_SIGMAS) * std)
    return (reseek_drop > 0) & (samples >= COLLAPSE_SAMPLES) & (mean - y_signed > threshold)


def watch_level(ops, level, best_level, y_signed, alpha, noise_std, reseek_drop,
                reseek_sigmas) -> tuple:
    """(level, best level, dropped) after the sample y: the first-order lag of gain ``alpha``
    that follows the settled output, the best it has been, and whether it now lies more than
    ``drop_threshold`` below that (only with reseek_drop > 0)."""
    level = level + alpha * (y_signed - level)
    best_level = ops.maximum(best_level, level)
    threshold = drop_threshold(ops, noise_std, alpha, reseek_drop, reseek_sigmas)
    return level, best_level, (reseek_drop > 0) & (best_level - level > threshold)


def drop_threshold(ops, noise_std, alpha, reseek_drop, reseek_sigmas):
    """reseek_drop, or the noise-relative bound if more: ``reseek_sigmas`` standard deviations
    of the level; a first-order lag (gain ``alpha``) of white noise of standard deviation s
    has the standard deviation s sqrt(alpha / (2 - alpha))."""
    level_std = noise_std * ops.sqrt(alpha / (2.0 - alpha))
    return ops.where(reseek_sigmas > 0, ops.maximum(reseek_drop, reseek_sigmas * level_std),
                     reseek_drop)


def probe_regressors(angle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """([1, sin w_1 tau, cos w_1 tau, ...], sin w tau) of a probe at the dither angles
    w tau (n per loop, the last axis): the probe's least-squares regressors and its dither."""
    sines, cosines = np.sin(angle), np.cos(angle)
    regressors = np.empty((*angle.shape[:-1], 2 * angle.shape[-1] + 1))
    regressors[..., 0], regressors[..., 1::2], regressors[..., 2::2] = 1.0, sines, cosines
    return regressors, sines
