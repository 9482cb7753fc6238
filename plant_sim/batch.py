"""B plants stepped at once, each with its own parameters and its own noise stream.

Plant b of a batch computes what ``PlantConfig.build()`` of configuration b computes, to
rounding: the same exact steps (plants.py), the same changes of the map, and noise from its
own generator seeded with its own ``seed``, drawn in blocks (numpy's generator gives the same
numbers in a block as one at a time), so run b of a batch is run b alone. One input per plant
(``example`` and ``static_map``); the models of several inputs run one at a time.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from plant_sim.config import PlantConfig
from plant_sim.plants import example_transition

NOISE_BLOCK = 1024  # noise samples drawn per plant at a time


def _best_point(objective, goal: float) -> float:
    """The global maximizer of goal * J, NaN when J has none."""
    kind = "maximum" if goal > 0 else "minimum"
    points = [x for x, found in objective.stationary_points() if found == kind]
    return max(points, key=lambda x: goal * objective(x)) if points else math.nan


class BatchPlantError(ValueError):
    """The plant configurations cannot run as one batch (the message names the parameter)."""


class BatchPlant:
    """``output()`` and ``step(theta, dt)`` return y of every plant, shape (B,)."""

    def __init__(self, configs: Sequence[PlantConfig],
                 goals: Sequence[float] | None = None) -> None:
        """``goals``: +1 where theta* is J's global maximizer (the default), -1 where it is
        the minimizer (a controller that minimizes y)."""
        models = {config.model for config in configs}
        if len(models) != 1 or models & {"quadratic", "rosenbrock"}:
            raise BatchPlantError(f"parameter 'model' = {', '.join(sorted(models))}: a batch "
                                  "runs one model of one input (example or static_map)")
        self.model = models.pop()
        self.size = len(configs)
        objectives = [config.objective().coefficients for config in configs]
        degree = max(map(len, objectives))
        # ascending coefficients, zero-padded at the top: Horner's extra steps add exact zeros
        padded = np.array([[*c, *(0.0,) * (degree - len(c))] for c in objectives])
        # highest power first, a float where every plant has the same coefficient
        self._horner = [float(column[0]) if (column == column[0]).all() else column
                        for column in padded.T[::-1]]
        goals = [1.0] * len(configs) if goals is None else list(goals)
        self._best = np.array([_best_point(config.objective(), goal)
                               for config, goal in zip(configs, goals, strict=True)])
        self._peaks = np.array([config.objective()(x) for config, x in
                                zip(configs, self._best, strict=True)])
        changes = [config.change() for config in configs]
        self._shift_at = np.array([c.shift_at for c in changes])
        self._shift = np.array([float(c.shift) for c in changes])
        self._offset = np.array([c.shift_offset for c in changes])
        self._drift = np.array([float(c.drift_rate) for c in changes])
        self._drift_start = np.array([c.drift_start for c in changes])
        self.changes = bool(np.any([c.active for c in changes]))  # does any map change?
        self._generators = [np.random.default_rng(config.seed) if config.noise_std > 0 else None
                            for config in configs]
        self._std = np.array([config.noise_std for config in configs])[:, None]
        self._noisy = bool((self._std > 0).any())
        self._block = np.zeros((self.size, NOISE_BLOCK))  # a row of samples per plant
        self._next = NOISE_BLOCK
        if self.model == "example":
            x0 = np.array([config.x0 for config in configs], dtype=float)
            self._x1, self._x2 = x0[:, 0].copy(), x0[:, 1].copy()
        else:
            self._z = np.array([config.x0[0] if config.x0 else 0.0 for config in configs])
            self._tau = np.array([config.lag_tau for config in configs])
        self._theta = np.zeros(self.size)
        self._dt = None
        self.t = 0.0

    def _moved(self) -> np.ndarray:
        """How far each optimum has moved at the plant's time (PlantChange.optimum_shift)."""
        t = self.t
        moved = np.where(t >= self._shift_at, self._shift, 0.0)
        return np.where((self._drift != 0) & (t > self._drift_start),
                        moved + self._drift * (t - self._drift_start), moved)

    def _offset_now(self) -> np.ndarray:
        return np.where(self.t >= self._shift_at, self._offset, 0.0)

    def _map(self, v: np.ndarray) -> np.ndarray:
        """J(v - shift(t)) + offset(t): plants._Measurement, per plant."""
        if self.changes:
            v = v - self._moved()
        value = 0.0
        for coefficient in self._horner:  # Horner, as PolynomialObjective, from value = 0
            value = value * v + coefficient
        if self.changes:
            value = value + self._offset_now()
        return value

    def optimum(self) -> np.ndarray:
        """theta*(t) of each plant at its time t (NaN for a map with no such extremum)."""
        return self._best + self._moved() if self.changes else self._best

    def optimum_value(self) -> np.ndarray:
        """J(theta*(t)) of each plant, noise-free: the best y it can give now."""
        return self._peaks + self._offset_now() if self.changes else self._peaks

    def _noise_sample(self) -> np.ndarray:
        if not self._noisy:
            return np.zeros(self.size)
        if self._next == NOISE_BLOCK:
            # normal(0, std) is 0 + std z of standard_normal's z: drawn in place, then scaled
            for row, generator in zip(self._block, self._generators, strict=True):
                if generator is not None:
                    generator.standard_normal(out=row)
            self._block *= self._std
            self._next = 0
        sample = self._block[:, self._next]
        self._next += 1
        return sample

    def output(self) -> np.ndarray:
        v = self._x1 + 3.0 * self._x2 if self.model == "example" else self._z
        return self._map(v) + self._noise_sample()

    def step(self, theta: np.ndarray, dt: float) -> np.ndarray:
        """Hold theta (B,) for dt, integrate exactly, return y at the end of the step."""
        theta = np.asarray(theta, dtype=float)
        if self.model == "example":
            if dt != self._dt:
                self._transition = example_transition(dt)
                self._dt = dt
            (p11, p12, p21, p22), (g1, g2) = self._transition
            x1, x2 = self._x1, self._x2
            self._x1 = p11 * x1 + p12 * x2 + g1 * theta
            self._x2 = p21 * x1 + p22 * x2 + g2 * theta
        else:
            with np.errstate(divide="ignore"):  # tau = 0: no lag, z = theta
                factor = np.exp(-dt / self._tau)
            self._z = np.where(self._tau == 0.0, theta, theta + (self._z - theta) * factor)
        self._theta = theta
        self.t += dt
        return self.output()
