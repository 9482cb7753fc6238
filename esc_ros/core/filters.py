"""Exact zero-order-hold discretizations shared by the schemes.

Samples arrive with varying dt, so every coefficient is a function of the actual interval and
every input is held at its newest sample over that interval. Under that hold the results below
are exact solutions of the continuous equations, which makes a run independent of the sampling
rate up to the hold itself.
"""

from __future__ import annotations

import math

import numpy as np


class FirstOrderLag:
    """x' = -w x + w u with u held over dt: x <- x + (1 - exp(-w dt)) (u - x).

    ``coefficients(dt)`` returns (gain, w_old, w_input) with gain = 1 - exp(-w dt) and the exact
    integral of x over the same interval, int_0^dt x ds = x0 w_old + u w_input, where
    w_old = (1 - e)/w and w_input = dt - (1 - e)/w, which theta_hat' = k xi needs. They are
    cached for the last dt, the common case of a steady sample rate.
    """

    __slots__ = ("_cached", "_cached_dt", "omega")

    def __init__(self, omega: float) -> None:
        self.omega = omega
        self._cached_dt = -1.0
        self._cached = (0.0, 0.0, 0.0)

    def coefficients(self, dt: float) -> tuple[float, float, float]:
        if dt != self._cached_dt:
            gain = -math.expm1(-self.omega * dt)  # 1 - exp(-w dt) without cancellation
            self._cached = (gain, gain / self.omega, dt - gain / self.omega)
            self._cached_dt = dt
        return self._cached


def decay_amplitude(a, rate, dt: float, exponent: float):
    """Exact solution over dt of a' = -rate g(a), g(a) = a**exponent, rate held.

    For exponent 1 (the paper's g(a) = a): a exp(-rate dt), so a stays positive. For p > 1,
    d(a^(1-p))/dt = (p - 1) rate gives a(dt) = (a^(1-p) + (p - 1) rate dt)^(1/(1-p)) > 0.
    ``a`` (and ``rate``) may be arrays, one entry per axis.
    """
    if isinstance(a, np.ndarray):
        if exponent == 1.0:
            return a * np.exp(-rate * dt)
        power = 1.0 - exponent
        with np.errstate(divide="ignore"):  # a = 0 stays 0: inf ** (1 / power) is 0
            return np.where(a > 0.0, (a**power - power * rate * dt) ** (1.0 / power), 0.0)
    if a <= 0.0:
        return 0.0
    if exponent == 1.0:
        return a * math.exp(-rate * dt)
    power = 1.0 - exponent
    return (a**power - power * rate * dt) ** (1.0 / power)
