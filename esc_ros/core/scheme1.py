"""Scheme-1 (eqs. 12/14): amplitude decay driven by a Kalman-filter gradient estimate.

    a' = -lambda_1 g_1(a) exp(-gamma_1 |J'_hat(theta_hat)|),  |J'_hat| = hypot(psi1, psi2)

from the filter of eq. (5) (see kalman.py), which is fed the raw measurement y and H = [a, 0, 1]
with the amplitude that produced that measurement. Several axes: the filter has a pair per
axis, and the measure is the norm of the |J'_i| or each axis's own (``decay_coupling``).
"""

from __future__ import annotations

from esc_ros.core.config import EscConfig
from esc_ros.core.filtered import FilteredEsc
from esc_ros.core.kalman import GradientEstimator


class Scheme1(FilteredEsc):
    scheme = "scheme1"
    signal_names = (*FilteredEsc.signal_names, "gradient_estimate")

    def __init__(self, config: EscConfig) -> None:
        super().__init__(config)
        self.estimator = GradientEstimator(config.omega, config.kalman)
        self.state.gradient_estimate = self.estimator.magnitude

    def _gradient(self, dt: float, y_signed: float):
        # The estimator wants the raw y: its model has J itself, not the goal-signed output.
        self.estimator.predict(dt)
        self.estimator.update(self._sign * y_signed, self.state.amplitude)
        self.state.gradient_estimate = self.estimator.magnitude
        return self.state.gradient_estimate

    def _restart_dither(self, angle: float) -> None:
        # psi = (J' sin wt, J' cos wt): rotate the estimate to the dither's new angle 0
        self.estimator.rotate(-angle)

    def _restart_filters(self, level: float | None) -> None:
        super()._restart_filters(level)
        # The old gradient estimate belongs to the old map: start as the paper does, psi =
        # (0, 0, J) with P0, J at the settled level.
        self.estimator.restart(None if level is None else self._sign * level)
        self.state.gradient_estimate = self.estimator.magnitude

    def reconfigure(self, config: EscConfig) -> None:
        super().reconfigure(config)
        self.estimator.reconfigure(config.kalman)

    def reset(self, keep_theta_hat: bool = False) -> None:
        super().reset(keep_theta_hat)
        self.estimator = GradientEstimator(self.config.omega, self.config.kalman)
        self.state.gradient_estimate = self.estimator.magnitude

    def get_state(self) -> dict:
        return {**super().get_state(), "kalman": self.estimator.get_state()}

    def set_state(self, state: dict) -> None:
        state = dict(state)
        self.estimator.set_state(state.pop("kalman"))
        super().set_state(state)
