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
the matrices are exactly the 3 x 3 ones above. ``BatchGradientEstimator`` is the same filter
for a batch of loops (batch.py), in batched array operations; the discretization is one for
both.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from esc_ros.core.axes import BATCH, SCALAR
from esc_ros.core.config import EscConfig, KalmanConfig
from esc_ros.core.filters import IntervalCache


def rotations(ops, angles: list, held) -> np.ndarray:
    """Phi of the pairs each turned by its angle (w_i dt gives the transition Phi(dt)), J
    held (``held`` is 1): the block-diagonal matrix of one loop (angles and ``held`` floats)
    or of a batch (each a (B,) array: (B, m, m)), m = 2 n + 1."""
    pairs = []
    for angle in angles:
        c, s = ops.cos(angle), ops.sin(angle)
        pairs.append((c, s, -s, c))
    return _block_diagonal(pairs, held)


def process_noise(ops, q: tuple, omegas: list, dt: float) -> np.ndarray:
    """Qd = int_0^dt Phi(s) diag(q) Phi(s)^T ds: the pairs do not mix, so it is block
    diagonal, in closed form per pair; q = (q1, q2, q3) and each w_i floats for one loop or
    (B,) arrays for a batch."""
    q1, q2, q3 = q
    pairs = []
    for w in omegas:
        cos_sq = 0.5 * dt + ops.sin(2.0 * w * dt) / (4.0 * w)  # int cos^2(ws) ds
        sin_sq = dt - cos_sq  # int sin^2(ws) ds
        off = (q2 - q1) * (ops.sin(w * dt) ** 2 / (2.0 * w))  # (q2 - q1) int cos sin ds
        pairs.append((q1 * cos_sq + q2 * sin_sq, off, off, q1 * sin_sq + q2 * cos_sq))
    return _block_diagonal(pairs, q3 * dt)


def _block_diagonal(pairs: list[tuple], last) -> np.ndarray:
    """The 2 x 2 blocks (upper left, upper right, lower left, lower right) of every axis, then
    ``last`` for J; entries floats (one matrix) or (B,) arrays (a batch of them)."""
    size = 2 * len(pairs) + 1
    if isinstance(last, float):  # one loop, often each sample: a nested list is the cheapest
        rows = [[0.0] * size for _ in range(size)]
        for i, (upper_left, upper_right, lower_left, lower_right) in enumerate(pairs):
            rows[2 * i][2 * i], rows[2 * i][2 * i + 1] = upper_left, upper_right
            rows[2 * i + 1][2 * i], rows[2 * i + 1][2 * i + 1] = lower_left, lower_right
        rows[-1][-1] = last
        return np.array(rows)
    matrix = np.zeros((len(last), size, size))
    for i, (upper_left, upper_right, lower_left, lower_right) in enumerate(pairs):
        matrix[:, 2 * i, 2 * i], matrix[:, 2 * i, 2 * i + 1] = upper_left, upper_right
        matrix[:, 2 * i + 1, 2 * i], matrix[:, 2 * i + 1, 2 * i + 1] = lower_left, lower_right
    matrix[:, -1, -1] = last
    return matrix


def axes_transition(omegas: tuple[float, ...], dt: float) -> np.ndarray:
    """Phi(dt) of one loop's n-axis model: each pair rotated by its w_i dt, J held."""
    return rotations(SCALAR, [w * dt for w in omegas], 1.0)


def axes_process_noise(q: tuple[float, float, float], omegas: tuple[float, ...],
                       dt: float) -> np.ndarray:
    """Qd of one loop's n-axis model."""
    return process_noise(SCALAR, q, omegas, dt)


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
        self._model = IntervalCache(self._discretized)
        self._measurement = np.zeros((1, self._size))
        self._measurement[0, -1] = 1.0

    @property
    def magnitude(self) -> float | np.ndarray:
        """|J'| (one axis), or |J'_i| per axis."""
        x = self._filter.x
        if self._size == 3:
            return math.hypot(x[0, 0], x[1, 0])
        return np.hypot(x[0:-1:2, 0], x[1:-1:2, 0])

    def _discretized(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Phi(dt), Qd(dt) and the measurement noise variance r / dt."""
        return (axes_transition(self._omegas, dt),
                axes_process_noise(self._config.q, self._omegas, dt),
                np.array([[self._config.r / dt]]))

    def predict(self, dt: float) -> None:
        self._filter.F, self._filter.Q, self._noise = self._model(dt)
        self._filter.predict()

    def update(self, y: float, amplitude: float | np.ndarray) -> None:
        """Measurement y = a psi1 + psi3 + v (per axis: sum a_i psi_2i-1 + J), with the noise
        variance of the last ``predict``."""
        self._measurement[0, 0:-1:2] = amplitude
        self._filter.update(y, R=self._noise, H=self._measurement)

    def rotate(self, angle: float | np.ndarray) -> None:
        """Turn each (psi_2i-1, psi_2i) estimate and its covariance by its ``angle`` (rad)."""
        rotation = rotations(SCALAR, np.atleast_1d(angle).tolist(), 1.0)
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
        self._model = IntervalCache(self._discretized)

    def get_state(self) -> dict[str, list]:
        return {"mean": self._filter.x.ravel().tolist(), "covariance": self._filter.P.tolist()}

    def set_state(self, state: dict[str, list]) -> None:
        mean = np.asarray(state["mean"], dtype=float).reshape(self._size, 1)
        covariance = np.asarray(state["covariance"], dtype=float).reshape(self._size,
                                                                          self._size)
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(covariance))):
            raise ValueError("Kalman filter state is not finite")
        self._filter.x, self._filter.P = mean, covariance


class BatchGradientEstimator:
    """``GradientEstimator`` for B loops: psi (B, m), P (B, m, m) with m = 2 n + 1, the
    continuous-discrete filter of eq. (5) with filterpy's Joseph-form update as batched array
    operations (filterpy's KalmanFilter is the reference it is tested against)."""

    def __init__(self, configs: Sequence[EscConfig], omega: np.ndarray) -> None:
        b, n = omega.shape
        self._omega = omega
        self._q = np.array([config.kalman.q for config in configs])
        self._r = np.array([config.kalman.r for config in configs])
        self._p0 = np.array([config.kalman.p0 for config in configs])
        self.size = 2 * n + 1
        self.mean = np.zeros((b, self.size))
        self.covariance = np.eye(self.size) * self._p0[:, None, None]
        self._model = IntervalCache(self._discretized)

    def magnitude(self) -> np.ndarray:
        return np.hypot(self.mean[:, 0:-1:2], self.mean[:, 1:-1:2])

    def _discretized(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Phi(dt), Qd(dt) and r / dt of every loop."""
        return (self._rotations(self._omega * dt),
                process_noise(BATCH, tuple(self._q.T), list(self._omega.T), dt), self._r / dt)

    def _rotations(self, angles: np.ndarray) -> np.ndarray:
        """Every loop's pairs turned by its angles (B, n): (B, m, m)."""
        return rotations(BATCH, list(angles.T), np.ones(len(angles)))

    def step(self, keep, dt: float, y: np.ndarray, amplitude: np.ndarray) -> None:
        """predict(dt) then update(y) with H = [a_1, 0, ..., a_n, 0, 1], for the loops
        ``keep`` (batch.py's selection of loops) takes."""
        f, process, measurement_noise = self._model(dt)
        mean = np.einsum("bij,bj->bi", f, self.mean)
        covariance = f @ self.covariance @ np.swapaxes(f, 1, 2) + process
        h = np.zeros((len(y), self.size))
        h[:, 0:-1:2], h[:, -1] = amplitude, 1.0
        residual = y - np.einsum("bi,bi->b", h, mean)
        pht = np.einsum("bij,bj->bi", covariance, h)
        s = np.einsum("bi,bi->b", h, pht) + measurement_noise
        gain = pht * (1.0 / s)[:, None]
        mean = mean + gain * residual[:, None]
        i_kh = np.eye(self.size) - gain[:, :, None] * h[:, None, :]
        weighted = gain * measurement_noise[:, None]  # K R, then (K R) K^T
        covariance = (i_kh @ covariance @ np.swapaxes(i_kh, 1, 2) +
                      weighted[:, :, None] * gain[:, None, :])
        self.mean = keep(mean, self.mean)
        self.covariance = keep.matrices(covariance, self.covariance)

    def rotate(self, rows: np.ndarray, angles: np.ndarray) -> None:
        rotation = self._rotations(angles)
        mean = np.einsum("bij,bj->bi", rotation, self.mean)
        covariance = rotation @ self.covariance @ np.swapaxes(rotation, 1, 2)
        self.mean = np.where(rows[:, None], mean, self.mean)
        self.covariance = np.where(rows[:, None, None], covariance, self.covariance)

    def restart(self, rows: np.ndarray, level: np.ndarray) -> None:
        mean = np.zeros_like(self.mean)
        mean[:, -1] = level
        self.mean = np.where(rows[:, None], mean, self.mean)
        self.covariance = np.where(rows[:, None, None],
                                   np.eye(self.size) * self._p0[:, None, None], self.covariance)
