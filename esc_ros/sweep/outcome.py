"""What each run of a batch achieved, measured while it runs (nothing per step is kept).

Per run, against theta*(t) of its own plant (the map's maximizer moved by the plant's
changes); with several axes |.| is the Euclidean norm over them (as verify measures):

* ``theta_hat_final``, ``error_final``: theta_hat at the end (a list with several axes) and
  |theta_hat - theta*| / |theta*|;
* ``t_5``, ``t_1``, ``t_0.1``: the time from which theta_hat stays within 5 / 1 / 0.1 % of
  theta* to the end (verify's settle_time; empty when never);
* ``t_1_theta``: the same for theta, what the plant gets (the dither included): within 1 %
  only once the amplitude is below the band or the supervisor holds theta still;
* ``t_loss_y``: the time from which what theta gives away, J(theta*) - J(theta) (goal-signed,
  noise-free, past the lag: BatchPlant.value), stays within LOSS_BAND of abs(J(theta*)):
  what a user who watches y counts, and the goal where the map is flat near its top;
* ``swing_theta``, ``swing_y``: peak-to-peak of theta (the largest of the axes') and of y over
  the last 10 % of the run (the steady-state oscillation the paper attenuates);
* ``loss_y``: the mean of J(theta*) - y (goal-signed: what the run gives away) over the same
  last 10 %;
* ``first_settled``: when the supervisor first settled (empty: never), ``reseeks``: new
  searches;
* ``diverged``: theta_hat stopped being a finite number, or ended farther from theta* than
  |theta*| (error above 100 %); ``parked``: theta sat on a limit (clamped, on some axis)
  through the whole last 10 %.
"""

from __future__ import annotations

import math

import numpy as np

BANDS = {"t_5": 0.05, "t_1": 0.01, "t_0.1": 0.001}
THETA_BAND = "t_1"  # the band of t_1_theta
LOSS_BAND = 0.001  # t_loss_y: the loss of y within 0.1 % of abs(J(theta*))
TIMES = (*BANDS, "t_1_theta", "t_loss_y")  # the metrics that are times to a band (empty: never)
METRICS = ("theta_hat_final", "error_final", *TIMES, "swing_theta", "swing_y", "loss_y",
           "first_settled", "reseeks", "diverged", "parked")
TAIL = 0.1  # the share of the run at its end over which swings and the loss are measured


class Outcome:
    """Fed by ``simulation.run_batch``'s on_step; ``rows()`` at the end."""

    def __init__(self, controller, plant, times: np.ndarray) -> None:
        self.controller, self.plant, self.times = controller, plant, times
        size = controller.size
        self._tail_from = int(math.floor((1.0 - TAIL) * (len(times) - 1)))
        self._last_outside = {name: np.full(size, -1) for name in TIMES}
        self._finite = np.ones(size, dtype=bool)
        self._low = {"theta": np.full((size, controller.axes), math.inf),
                     "y": np.full(size, math.inf)}
        self._high = {name: -low for name, low in self._low.items()}
        self._loss = np.zeros(size)
        self._tail_steps = 0
        self._parked = np.ones(size, dtype=bool)
        self._sign = np.array(controller.sign)
        self._fixed_limits: dict[str, np.ndarray] | None = None

    def _theta_hat(self) -> np.ndarray:
        return _as_optimum(self.controller.theta_hat)

    def __call__(self, k: int, t: float, y: np.ndarray) -> None:
        theta_hat = self._theta_hat()
        optimum = self.plant.optimum()
        limits = self._limits()
        off = _length(theta_hat - optimum)
        theta_off = _length(_as_optimum(self.controller.theta) - optimum)
        for name, limit in limits.items():
            distance = theta_off if name == "t_1_theta" else off
            outside = ~(distance <= limit)  # NaN counts as outside
            self._last_outside[name] = np.where(outside, k, self._last_outside[name])
        best = self.plant.optimum_value()
        loss = self._sign * (best - self.plant.value(self.controller.theta))
        outside = ~(loss <= LOSS_BAND * np.abs(best))
        self._last_outside["t_loss_y"] = np.where(outside, k, self._last_outside["t_loss_y"])
        self._finite &= np.isfinite(theta_hat) if theta_hat.ndim == 1 else \
            np.isfinite(theta_hat).all(axis=1)
        if k < self._tail_from:
            return
        for name, value in (("theta", self.controller.theta), ("y", y)):
            self._low[name] = np.fmin(self._low[name], value)
            self._high[name] = np.fmax(self._high[name], value)
        self._loss += self._sign * (best - y)
        self._tail_steps += 1
        self._parked &= (self.controller.windup != 0).any(axis=1)

    def _limits(self) -> dict[str, np.ndarray]:
        """Each band's largest distance from theta*(t); computed once for plants that do not
        change."""
        if self._fixed_limits is not None:
            return self._fixed_limits
        scale = _length(self.plant.optimum())
        limits = {name: band * scale for name, band in BANDS.items()}
        limits["t_1_theta"] = limits[THETA_BAND]
        if not self.plant.changes:
            self._fixed_limits = limits
        return limits

    def rows(self) -> list[dict]:
        controller = self.controller
        theta_hat = self._theta_hat()
        star = self.plant.optimum()
        with np.errstate(invalid="ignore", divide="ignore"):
            error = _length(theta_hat - star) / _length(star)
        last = len(self.times) - 1
        rows = []
        for b in range(controller.size):
            settle = {}
            for name in TIMES:
                outside = int(self._last_outside[name][b])
                settle[name] = None if outside == last else float(self.times[outside + 1])
            first = float(controller.first_settled_at[b])
            rows.append({
                "theta_hat_final": theta_hat[b].tolist(), "error_final": float(error[b]),
                **settle,
                "swing_theta": float(np.max(self._high["theta"][b] - self._low["theta"][b])),
                "swing_y": float(self._high["y"][b] - self._low["y"][b]),
                "loss_y": float(self._loss[b] / max(self._tail_steps, 1)),
                "first_settled": None if math.isnan(first) else first,
                "reseeks": int(controller.reseeks[b]),
                "diverged": bool(not self._finite[b] or not error[b] <= 1.0),
                "parked": bool(self._parked[b] and self._tail_steps > 0),
            })
        return rows


def _as_optimum(values: np.ndarray) -> np.ndarray:
    """A (B, n) state shaped as the plant's theta*: (B,) for one axis, else (B, n)."""
    return values[:, 0] if values.shape[1] == 1 else values


def _length(values: np.ndarray) -> np.ndarray:
    """|v| per run: the absolute value (B,), or the norm over the axes of (B, n)."""
    return np.abs(values) if values.ndim == 1 else np.sqrt((values * values).sum(axis=1))
