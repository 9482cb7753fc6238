"""Scheme-1 gradient estimator: a Kalman filter on the truth model of eq. (5).

State psi = (J' sin wt, J' cos wt, J): psi' = F psi + w(t), y = [a, 0, 1] psi + v(t),
F = [[0, w, 0], [-w, 0, 0], [0, 0, 0]]; the gradient magnitude is |J'| = hypot(psi1, psi2).

The paper states Q and r for the continuous model, so they are noise densities. A sampled
filter uses the continuous-discrete form, which makes it converge to the Kalman-Bucy filter
as dt -> 0 and keeps its gain independent of the sampling rate:
  * transition Phi(dt) = expm(F dt): the exact rotation by w dt in (psi1, psi2), psi3 held;
  * process noise Qd = int_0^dt Phi(s) Q Phi(s)^T ds, in closed form below for diagonal Q
    (the same as Van Loan's method, which the tests use as the independent check);
  * measurement noise variance r / dt (white noise of density r averaged over one sample).
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import KalmanFilter

from esc_ros.core.config import KalmanConfig


def rotation_transition(omega: float, dt: float) -> np.ndarray:
    c, s = math.cos(omega * dt), math.sin(omega * dt)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def discrete_process_noise(q: tuple[float, float, float], omega: float, dt: float) -> np.ndarray:
    """Qd = int_0^dt Phi(s) diag(q) Phi(s)^T ds for the rotation Phi of eq. (5)."""
    q1, q2, q3 = q
    cos_sq = 0.5 * dt + math.sin(2.0 * omega * dt) / (4.0 * omega)  # int cos^2(ws) ds
    sin_sq = dt - cos_sq  # int sin^2(ws) ds
    cross = math.sin(omega * dt) ** 2 / (2.0 * omega)  # int cos(ws) sin(ws) ds
    off = (q2 - q1) * cross
    return np.array(
        [[q1 * cos_sq + q2 * sin_sq, off, 0.0], [off, q1 * sin_sq + q2 * cos_sq, 0.0],
         [0.0, 0.0, q3 * dt]]
    )


class GradientEstimator:
    """Kalman-filter estimate of |J'(theta_hat)| from raw y and the dither amplitude."""

    def __init__(self, omega: float, config: KalmanConfig) -> None:
        self._omega = omega
        self._config = config
        self._filter = KalmanFilter(dim_x=3, dim_z=1)
        self._filter.P = np.eye(3) * config.p0
        self._cached_dt = -1.0
        self._measurement = np.zeros((1, 3))
        self._measurement[0, 2] = 1.0
        self._noise = np.zeros((1, 1))

    @property
    def magnitude(self) -> float:
        x = self._filter.x
        return math.hypot(x[0, 0], x[1, 0])

    def predict(self, dt: float) -> None:
        if dt != self._cached_dt:
            self._filter.F = rotation_transition(self._omega, dt)
            self._filter.Q = discrete_process_noise(self._config.q, self._omega, dt)
            self._noise[0, 0] = self._config.r / dt
            self._cached_dt = dt
        self._filter.predict()

    def update(self, y: float, amplitude: float) -> None:
        """Measurement y = a psi1 + psi3 + v, with the noise variance of the last ``predict``."""
        self._measurement[0, 0] = amplitude
        self._filter.update(y, R=self._noise, H=self._measurement)

    def rotate(self, angle: float) -> None:
        """Turn the (psi1, psi2) estimate and its covariance by ``angle`` radians."""
        rotation = rotation_transition(1.0, angle)
        self._filter.x = rotation @ self._filter.x
        self._filter.P = rotation @ self._filter.P @ rotation.T

    def restart(self, level: float | None) -> None:
        """Back to the initial estimate psi = (0, 0, level) with P = p0 I (level None: 0)."""
        self._filter.x = np.array([[0.0], [0.0], [0.0 if level is None else level]])
        self._filter.P = np.eye(3) * self._config.p0

    def reconfigure(self, config: KalmanConfig) -> None:
        """New noise densities from the next sample on; the estimate is kept."""
        self._config = config
        self._cached_dt = -1.0

    def get_state(self) -> dict[str, list]:
        return {"mean": self._filter.x.ravel().tolist(), "covariance": self._filter.P.tolist()}

    def set_state(self, state: dict[str, list]) -> None:
        mean = np.asarray(state["mean"], dtype=float).reshape(3, 1)
        covariance = np.asarray(state["covariance"], dtype=float).reshape(3, 3)
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(covariance))):
            raise ValueError("Kalman filter state is not finite")
        self._filter.x, self._filter.P = mean, covariance
