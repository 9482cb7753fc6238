"""The Krstic-Wang loop structure shared by scheme-1, scheme-2 and classical ESC (Figs. 1-2).

    eta' = -w_h eta + w_h y                      (high-pass filter: y - eta)
    xi'  = -w_l xi + w_l c(a) (y - eta) sin(w t)  (demodulation + low-pass filter)
    theta_hat' = k xi
    a'   = -lambda g(a) exp(-gamma m)             (the scheme's amplitude law)

with c(a) = 1 for the proposed schemes and c(a) = a for classical ESC (Section 2, step (c)),
and m the scheme's gradient measure (eq. 12: Kalman |J'_hat|; eq. 13: |xi|).
"""

from __future__ import annotations

import math
from abc import abstractmethod

from esc_ros.core.base import EscController
from esc_ros.core.config import EscConfig
from esc_ros.core.filters import FirstOrderLag, decay_amplitude


class FilteredEsc(EscController):
    demodulate_with_amplitude = False

    def _set_config(self, config: EscConfig) -> None:
        super()._set_config(config)
        self._high_pass = FirstOrderLag(config.omega_h)
        self._low_pass = FirstOrderLag(config.omega_l)
        self._k, self._decay_rate, self._gamma = config.k, config.decay_rate, config.gamma
        self._decay_power = config.decay_power

    def _integrate(self, tau: float, dt: float, y: float) -> None:
        s = self.state
        y = self._sign * y
        s.eta += self._high_pass.coefficients(dt)[0] * (y - s.eta)
        demodulated = (y - s.eta) * math.sin(self._omega * tau)
        if self.demodulate_with_amplitude:
            demodulated *= s.amplitude
        gain, weight_old, weight_input = self._low_pass.coefficients(dt)
        increment = self._k * (s.xi * weight_old + demodulated * weight_input)
        if s.windup:
            increment = self._unwound(increment)
        s.theta_hat += increment
        s.xi += gain * (demodulated - s.xi)
        measure = self._gradient_measure(dt, y)
        if not s.windup:  # a clamped plant does not see the dither: do not shrink it
            self._update_amplitude(dt, measure)

    def _restart_filters(self, level: float | None) -> None:
        if level is not None:
            self.state.eta = level  # y - eta starts at the settled level's noise
        self.state.xi = 0.0

    def _update_amplitude(self, dt: float, measure: float) -> None:
        """Eqs. (12)/(13): a' = -lambda g(a) exp(-gamma m), with m held over the interval."""
        s = self.state
        rate = self._decay_rate * math.exp(-self._gamma * measure)
        if self._decay_power == 1.0:  # g(a) = a: exact and the common case, so inlined
            s.amplitude *= math.exp(-rate * dt)
        else:
            s.amplitude = decay_amplitude(s.amplitude, rate, dt, self._decay_power)

    @abstractmethod
    def _gradient_measure(self, dt: float, y: float) -> float:
        """The non-negative gradient measure m driving the amplitude decay."""
