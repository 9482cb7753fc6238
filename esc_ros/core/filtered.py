"""The Krstic-Wang loop structure shared by scheme-1, scheme-2 and classical ESC (Figs. 1-2).

    eta' = -w_h eta + w_h y                      (high-pass filter: y - eta)
    xi'  = -w_l xi + w_l c(a) (y - eta) sin(w t)  (demodulation + low-pass filter)
    theta_hat' = k xi
    a'   = -lambda g(a) exp(-gamma m)             (the scheme's amplitude law)

with c(a) = 1 for the proposed schemes and c(a) = a for classical ESC (Section 2, step (c)),
and m the scheme's gradient measure (eq. 12: Kalman |J'_hat|; eq. 13: |xi|). The equations
themselves are in equations.py (the same for one loop and a batch); here are the filters'
state and their starts.

Several axes: xi_i from (y - eta) sin(w_i t), theta_hat_i' = k_i xi_i, and every a_i decays
by the scheme's law. ``decay_coupling`` says with which measure. ``norm`` (the default): every
axis uses the norm of the gradient measure over all axes, so no axis stops searching while
another still moves; on a map that is not separable (an off-diagonal Hessian) the gradient of
an axis that is already near its own optimum grows again as the others move, and an amplitude
that had decayed on its own small component would leave that axis without a dither just when
it needs one. ``per_axis``: each a_i by its own |xi_i| (or |J'_i|), for separable maps.
"""

from __future__ import annotations

from esc_ros.core.base import EscController
from esc_ros.core.config import EscConfig
from esc_ros.core.filters import IntervalCache, lag_coefficients


class FilteredEsc(EscController):
    def _set_config(self, config: EscConfig) -> None:
        super()._set_config(config)
        self._lags_at = IntervalCache(lambda dt: (lag_coefficients(config.omega_h, dt),
                                                  lag_coefficients(config.omega_l, dt)))

    def _lags(self, dt: float) -> tuple:
        return self._lags_at(dt)

    def _first_sample(self, y_signed: float) -> None:
        if self.config.eta0_first_y:  # eta(t0) = y(t0): y - eta starts at 0
            self.state.eta = y_signed

    def _restart_filters(self, level: float | None) -> None:
        if level is not None:
            self.state.eta = level  # y - eta starts at the settled level's noise
        self.state.xi = self._ops.full(0.0, self.axes)  # one zero per axis
