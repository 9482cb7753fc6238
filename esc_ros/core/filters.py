"""Exact zero-order-hold discretizations shared by the schemes.

Samples arrive with varying dt, so every coefficient is a function of the actual interval and
every input is held at its newest sample over that interval. Under that hold the results below
are exact solutions of the continuous equations, which makes a run independent of the sampling
rate up to the hold itself.
"""

from __future__ import annotations

import math

import numpy as np


def lag_coefficients(omega, dt: float) -> tuple:
    """(gain, w_old, w_input) of x' = -w x + w u with u held over dt: x <- x + gain (u - x),
    gain = 1 - exp(-w dt), and the exact integral of x over the same interval,
    int_0^dt x ds = x0 w_old + u w_input with w_old = gain / w and w_input = dt - gain / w
    (theta_hat' = k xi needs it). ``omega`` a float, or an array of one per loop."""
    exponent = -omega * dt
    # 1 - exp(-w dt) without cancellation
    gain = -(np.expm1(exponent) if isinstance(exponent, np.ndarray) else math.expm1(exponent))
    weight_old = gain / omega
    return gain, weight_old, dt - weight_old


class IntervalCache:
    """What depends on the sample interval dt only (filter coefficients, the Kalman model's
    matrices), kept for the last few distinct dts. At a steady sample rate dt = t_k - t_(k-1)
    is not one float but rounds to one of a few (their last bits depend on t), so keeping only
    the last recomputes at a third to two thirds of the samples; keeping ``size`` of them
    computes each about once. Exact keys: a cached value is the value at that dt."""

    __slots__ = ("_compute", "_size", "_values")

    def __init__(self, compute, size: int = 16) -> None:
        self._compute, self._size, self._values = compute, size, {}

    def __call__(self, dt: float):
        value = self._values.get(dt)
        if value is None:
            if len(self._values) >= self._size:  # a changing rate: start again
                self._values.clear()
            value = self._values[dt] = self._compute(dt)
        return value


def decay_amplitude(a, rate, dt: float, exponent):
    """Exact solution over dt of a' = -rate g(a), g(a) = a**exponent, rate held.

    For exponent 1 (the paper's g(a) = a): a exp(-rate dt), so a stays positive. For p > 1,
    d(a^(1-p))/dt = (p - 1) rate gives a(dt) = (a^(1-p) + (p - 1) rate dt)^(1/(1-p)) > 0.
    ``a`` (and ``rate``) may be arrays, one entry per axis (or (B, n) for a batch, with
    ``exponent`` a (B, 1) column when the loops' laws differ).
    """
    if isinstance(a, np.ndarray):
        linear = a * np.exp(-rate * dt)
        if isinstance(exponent, float) and exponent == 1.0:
            return linear
        power = 1.0 - exponent
        # a = 0 stays 0: inf ** (1 / power) is 0 (and a batch's linear loops divide by 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            law = np.where(a > 0.0, (a**power - power * rate * dt) ** (1.0 / power), 0.0)
        return law if isinstance(exponent, float) else np.where(exponent == 1.0, linear, law)
    if a <= 0.0:
        return 0.0
    if exponent == 1.0:
        return a * math.exp(-rate * dt)
    power = 1.0 - exponent
    return (a**power - power * rate * dt) ** (1.0 / power)
