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

Several axes: the truth model extended block-diagonally, psi = (J'_1 sin w_1 t, J'_1 cos w_1 t,
..., J'_n sin w_n t, J'_n cos w_n t, J), each pair rotating at its own w_i (process noise q1,
q2 per pair), y = [a_1, 0, ..., a_n, 0, 1] psi + v; |J'_i| = hypot of pair i. With one axis
the matrices are exactly the 3 x 3 ones above.
"""

from __future__ import annotations

import math

import numpy as np

from esc_ros.core.config import KalmanConfig


def rotation_transition(omega: float, dt: float) -> np.ndarray:
    c, s = math.cos(omega * dt), math.sin(omega * dt)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def _block_diagonal(blocks: list[np.ndarray], last: float) -> np.ndarray:
    """The 2 x 2 (psi_2i-1, psi_2i) blocks of every axis, then ``last`` for J."""
    size = 2 * len(blocks) + 1
    matrix = np.zeros((size, size))
    for i, block in enumerate(blocks):
        matrix[2 * i:2 * i + 2, 2 * i:2 * i + 2] = block
    matrix[-1, -1] = last
    return matrix


def axes_transition(omegas: tuple[float, ...], dt: float) -> np.ndarray:
    """Phi(dt) of the n-axis model: each pair rotated by its w_i dt, J held."""
    if len(omegas) == 1:
        return rotation_transition(omegas[0], dt)
    return _block_diagonal([rotation_transition(w, dt)[:2, :2] for w in omegas], 1.0)


def axes_process_noise(q: tuple[float, float, float], omegas: tuple[float, ...],
                       dt: float) -> np.ndarray:
    """Qd of the n-axis model: the pairs do not mix, so it is block diagonal too."""
    if len(omegas) == 1:
        return discrete_process_noise(q, omegas[0], dt)
    return _block_diagonal([discrete_process_noise(q, w, dt)[:2, :2] for w in omegas],
                           q[2] * dt)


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

    def __init__(self, omega: float | tuple[float, ...], config: KalmanConfig) -> None:
        self._omegas = omega if isinstance(omega, tuple) else (omega,)
        self._size = 2 * len(self._omegas) + 1
        self._config = config
        # imported here: filterpy's package imports scipy.stats (0.6-0.8 s), which every
        # process that only reads our parameter tables (plant, recorder, tools) would pay
        from filterpy.kalman import KalmanFilter

        self._filter = KalmanFilter(dim_x=self._size, dim_z=1)
        self._filter.P = np.eye(self._size) * config.p0
        self._cached_dt = -1.0
        self._measurement = np.zeros((1, self._size))
        self._measurement[0, -1] = 1.0
        self._noise = np.zeros((1, 1))

    @property
    def magnitude(self) -> float | np.ndarray:
        """|J'| (one axis), or |J'_i| per axis."""
        x = self._filter.x
        if self._size == 3:
            return math.hypot(x[0, 0], x[1, 0])
        return np.hypot(x[0:-1:2, 0], x[1:-1:2, 0])

    def predict(self, dt: float) -> None:
        if dt != self._cached_dt:
            self._filter.F = axes_transition(self._omegas, dt)
            self._filter.Q = axes_process_noise(self._config.q, self._omegas, dt)
            self._noise[0, 0] = self._config.r / dt
            self._cached_dt = dt
        self._filter.predict()

    def update(self, y: float, amplitude: float | np.ndarray) -> None:
        """Measurement y = a psi1 + psi3 + v (per axis: sum a_i psi_2i-1 + J), with the noise
        variance of the last ``predict``."""
        self._measurement[0, 0:-1:2] = amplitude
        self._filter.update(y, R=self._noise, H=self._measurement)

    def rotate(self, angle: float | np.ndarray) -> None:
        """Turn each (psi_2i-1, psi_2i) estimate and its covariance by its ``angle`` (rad)."""
        angles = np.atleast_1d(angle)
        rotation = axes_transition(tuple(angles.tolist()), 1.0)
        self._filter.x = rotation @ self._filter.x
        self._filter.P = rotation @ self._filter.P @ rotation.T

    def restart(self, level: float | None) -> None:
        """Back to the initial estimate psi = (0, ..., 0, level) with P = p0 I (None: 0)."""
        self._filter.x = np.zeros((self._size, 1))
        self._filter.x[-1, 0] = 0.0 if level is None else level
        self._filter.P = np.eye(self._size) * self._config.p0

    def reconfigure(self, config: KalmanConfig) -> None:
        """New noise densities from the next sample on; the estimate is kept."""
        self._config = config
        self._cached_dt = -1.0

    def get_state(self) -> dict[str, list]:
        return {"mean": self._filter.x.ravel().tolist(), "covariance": self._filter.P.tolist()}

    def set_state(self, state: dict[str, list]) -> None:
        mean = np.asarray(state["mean"], dtype=float).reshape(self._size, 1)
        covariance = np.asarray(state["covariance"], dtype=float).reshape(self._size,
                                                                          self._size)
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(covariance))):
            raise ValueError("Kalman filter state is not finite")
        self._filter.x, self._filter.P = mean, covariance
