"""Tan et al. 2009 as the paper describes it (Remark on the differences), without filters:

    theta_hat' = w delta y sin(w t),   a' = -w delta eps g(a)

``k`` holds w delta and ``decay_rate`` holds w delta eps. With y near J(theta*) != 0, theta_hat
keeps oscillating with amplitude about delta J(theta*), which is the baseline's weakness.
"""

from __future__ import annotations

from esc_ros.core.base import EscController
from esc_ros.core.filters import decay_amplitude


class Tan(EscController):
    scheme = "tan"

    def _integrate(self, sine, dt: float, y: float) -> None:
        s = self.state
        s.theta_hat = s.theta_hat + self._unwound(self._k * self._sign * y * sine * dt)
        s.amplitude = self._unless_clamped(decay_amplitude(
            s.amplitude, self.config.decay_rate, dt, self.config.decay_power))

    def _set_config(self, config) -> None:
        super()._set_config(config)
        self._k = self._axis_value(config.k)
