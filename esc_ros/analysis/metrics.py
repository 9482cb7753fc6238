"""Pure measures of a time series of theta_hat and friends; no file or ROS knowledge.

A series is (N,) for one axis or (N, axes) for several; with several axes distances are
Euclidean norms over the axes and a swing is the largest of the axes'.
"""

from __future__ import annotations

import datetime
import math

import numpy as np


def start_time_text(epoch_s: float) -> str:
    """A wall-clock run's start, as verify, replay and plot print it once."""
    moment = datetime.datetime.fromtimestamp(epoch_s, tz=datetime.timezone.utc)
    return f"{moment:%Y-%m-%d %H:%M:%S.%f} UTC (epoch {epoch_s:.6f} s)"


def settle_time(t: np.ndarray, values: np.ndarray, target: float, band: float) -> float | None:
    """First time from which every later value is within ``band`` (relative) of ``target``.

    None when the last value is still outside.
    """
    outside = np.nonzero(_outside(values, target, band))[0]
    if len(outside) == 0:
        return float(t[0])
    if outside[-1] == len(t) - 1:
        return None
    return float(t[outside[-1] + 1])


def _outside(values: np.ndarray, target, band: float) -> np.ndarray:
    if values.ndim == 1:
        return np.abs(values - target) > band * np.abs(target)
    target = np.broadcast_to(target, values.shape)
    return np.linalg.norm(values - target, axis=1) > band * np.linalg.norm(target, axis=1)


def moving_mean(t: np.ndarray, values: np.ndarray, window: float) -> tuple[np.ndarray, np.ndarray]:
    """Trailing mean over ``window`` seconds (time-weighted, so irregular samples are fine).

    Returns the times from ``t[0] + window`` on and the means at those times.
    """
    if len(t) < 2 or t[-1] - t[0] < window:
        return np.array([]), np.array([])
    if values.ndim == 2:  # each axis on its own
        columns = [moving_mean(t, column, window) for column in values.T]
        return columns[0][0], np.column_stack([mean for _, mean in columns])
    # integral of the zero-order-held signal, then differences over the window
    area = np.concatenate(([0.0], np.cumsum(values[:-1] * np.diff(t))))
    start = np.interp(t - window, t, area)
    keep = t >= t[0] + window
    return t[keep], (area[keep] - start[keep]) / window


def peak_to_peak(t: np.ndarray, values: np.ndarray, last_seconds: float) -> float:
    window = values[t >= t[-1] - last_seconds]
    return float(np.max(np.ptp(window, axis=0))) if len(window) else math.nan


def time_gaps(t: np.ndarray, factor: float = 1.5) -> list[tuple[float, float]]:
    """(start, length) of every interval longer than ``factor`` times the median interval."""
    if len(t) < 3:
        return []
    intervals = np.diff(t)
    median = float(np.median(intervals))
    return [(float(t[i]), float(intervals[i])) for i in np.nonzero(intervals > factor * median)[0]]
