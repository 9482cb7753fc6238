"""The Krstic-Wang loop structure shared by scheme-1, scheme-2 and classical ESC (Figs. 1-2).

    eta' = -w_h eta + w_h y                      (high-pass filter: y - eta)
    xi'  = -w_l xi + w_l c(a) (y - eta) sin(w t)  (demodulation + low-pass filter)
    theta_hat' = k xi
    a'   = -lambda g(a) exp(-gamma m)             (the scheme's amplitude law)

with c(a) = 1 for the proposed schemes and c(a) = a for classical ESC (Section 2, step (c)),
and m the scheme's gradient measure (eq. 12: Kalman |J'_hat|; eq. 13: |xi|).

Several axes: xi_i from (y - eta) sin(w_i t), theta_hat_i' = k_i xi_i, and every a_i decays
by the scheme's law. ``decay_coupling`` says with which measure. ``norm`` (the default): every
axis uses the norm of the gradient measure over all axes, so no axis stops searching while
another still moves; on a map that is not separable (an off-diagonal Hessian) the gradient of
an axis that is already near its own optimum grows again as the others move, and an amplitude
that had decayed on its own small component would leave that axis without a dither just when
it needs one. ``per_axis``: each a_i by its own |xi_i| (or |J'_i|), for separable maps.
"""

from __future__ import annotations

import math
from abc import abstractmethod

import numpy as np

from esc_ros.core.base import AxisValue, EscController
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
        self._k = self._axis_value(config.k)
        self._per_axis = config.decay_coupling == "per_axis"
        # the measure is one number unless each of several axes has its own
        self._measure_exp = np.exp if self._per_axis and config.axes > 1 else math.exp

    def _integrate(self, sine: AxisValue, dt: float, y: float) -> None:
        s = self.state
        y_signed = self._sign * y
        s.eta += self._high_pass.coefficients(dt)[0] * (y_signed - s.eta)
        demodulated = (y_signed - s.eta) * sine
        if self.demodulate_with_amplitude:
            demodulated = demodulated * s.amplitude
        gain, weight_old, weight_input = self._low_pass.coefficients(dt)
        increment = self._unwound(self._k * (s.xi * weight_old + demodulated * weight_input))
        s.theta_hat = s.theta_hat + increment
        s.xi = s.xi + gain * (demodulated - s.xi)
        measure = self._gradient_measure(dt, y_signed)
        s.amplitude = self._unless_clamped(self._decayed(dt, measure))

    def _first_sample(self, y_signed: float) -> None:
        if self.config.eta0_first_y:  # eta(t0) = y(t0): y - eta starts at 0
            self.state.eta = y_signed

    def _restart_filters(self, level: float | None) -> None:
        if level is not None:
            self.state.eta = level  # y - eta starts at the settled level's noise
        self.state.xi = 0.0

    def _decayed(self, dt: float, measure: AxisValue) -> AxisValue:
        """Eqs. (12)/(13): a' = -lambda g(a) exp(-gamma m), with m held over the interval."""
        s = self.state
        exp = self._measure_exp
        rate = self._decay_rate * exp(-self._gamma * measure)
        if self._decay_power == 1.0:  # g(a) = a: exact and the common case, so inlined
            return s.amplitude * exp(-rate * dt)
        return decay_amplitude(s.amplitude, rate, dt, self._decay_power)

    def _coupled(self, measures: AxisValue) -> AxisValue:
        """The measure each axis's amplitude law uses (``decay_coupling``): the norm over the
        axes, or each axis its own (the same for one axis)."""
        return measures if self._per_axis else self._ops.norm(measures)

    @abstractmethod
    def _gradient_measure(self, dt: float, y_signed: float) -> AxisValue:
        """The non-negative gradient measure m driving the amplitude decay (from the goal-
        signed sample ``y_signed``)."""
