"""Exact zero-order-hold discretizations shared by the schemes.

Samples arrive with varying dt, so every coefficient is a function of the actual interval and
every input is held at its newest sample over that interval. Under that hold the results below
are exact solutions of the continuous equations, which makes a run independent of the sampling
rate up to the hold itself.
"""

from __future__ import annotations

import math


class FirstOrderLag:
    """x' = -w x + w u with u held over dt: x <- x + (1 - exp(-w dt)) (u - x).

    ``integral_weights`` also gives the exact integral of x over the same interval,
    int_0^dt x ds = x0 * (1 - e)/w + u * (dt - (1 - e)/w),  e = exp(-w dt),
    which the theta_hat integrator (theta_hat' = k xi) needs.
    """

    __slots__ = ("_cached_dt", "_gain", "_integral_old", "_integral_input", "omega")

    def __init__(self, omega: float) -> None:
        self.omega = omega
        self._cached_dt = -1.0
        self._gain = self._integral_old = self._integral_input = 0.0

    def _coefficients(self, dt: float) -> None:
        if dt != self._cached_dt:
            gain = -math.expm1(-self.omega * dt)  # 1 - exp(-w dt) without cancellation
            self._gain = gain
            self._integral_old = gain / self.omega
            self._integral_input = dt - self._integral_old
            self._cached_dt = dt

    def step(self, x: float, u: float, dt: float) -> float:
        self._coefficients(dt)
        return x + self._gain * (u - x)

    def integral(self, x: float, u: float, dt: float) -> float:
        """int of x over the interval starting at x with input u (call before ``step``)."""
        self._coefficients(dt)
        return x * self._integral_old + u * self._integral_input


def decay_amplitude(a: float, rate: float, dt: float, exponent: float) -> float:
    """Exact solution over dt of a' = -rate g(a), g(a) = a**exponent, rate held.

    For exponent 1 (the paper's g(a) = a): a exp(-rate dt), so a stays positive. For p > 1,
    d(a^(1-p))/dt = (p - 1) rate gives a(dt) = (a^(1-p) + (p - 1) rate dt)^(1/(1-p)) > 0.
    """
    if a <= 0.0:
        return 0.0
    if exponent == 1.0:
        return a * math.exp(-rate * dt)
    power = 1.0 - exponent
    return (a**power - power * rate * dt) ** (1.0 / power)
