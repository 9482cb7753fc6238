"""B plants stepped at once, each with its own parameters and its own noise stream.

Plant b of a batch computes what ``PlantConfig.build()`` of configuration b computes, to
rounding: the same exact steps (plants.py), the same changes of the map, and noise from its
own generator seeded with its own ``seed``, drawn in blocks (numpy's generator gives the same
numbers in a block as one at a time), so run b of a batch is run b alone. Every model:
``example`` and ``static_map`` (one input), ``quadratic`` and ``rosenbrock`` (several, each
lagged by the plant's own tau); all plants of a batch have the same model and inputs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from esc_common.errors import EscRosError
from plant_sim.config import PlantConfig
from plant_sim.objectives import TableObjective, pchip, pchip_slopes
from plant_sim.plants import (
    ARRIVAL_TOLERANCE,
    example_transition,
    second_lag_coefficients,
    second_lag_from,
)

NOISE_BLOCK = 1024  # noise samples drawn per plant at a time


def _best_point(objective, goal: float) -> float:
    """The global maximizer of goal * J, NaN when J has none."""
    kind = "maximum" if goal > 0 else "minimum"
    points = [x for x, found in objective.stationary_points() if found == kind]
    return max(points, key=lambda x: goal * objective(x)) if points else math.nan


def _best_points(configs: Sequence[PlantConfig], objectives: list,
                 goals: Sequence[float] | None) -> np.ndarray:
    """``_best_point`` of every plant, found once for each distinct map and goal: the plants
    of a batch mostly differ in their noise alone (a point's seeds)."""
    goals = [1.0] * len(configs) if goals is None else list(goals)
    found: dict[tuple, float] = {}
    best = []
    for config, objective, goal in zip(configs, objectives, goals, strict=True):
        key = (goal, config.example, config.polynomial, config.map_table)
        if key not in found:
            found[key] = _best_point(objective, goal)
        best.append(found[key])
    return np.array(best)


class BatchPlantError(EscRosError, ValueError):
    """The plant configurations cannot run as one batch (the message names the parameter)."""


class BatchPlant:
    """``output()`` and ``step(theta, dt)`` return y of every plant, shape (B,)."""

    def __init__(self, configs: Sequence[PlantConfig],
                 goals: Sequence[float] | None = None) -> None:
        """``goals``: +1 where theta* is J's global maximizer (the default), -1 where it is
        the minimizer (a controller that minimizes y)."""
        for name in ("model", "inputs"):
            values = {getattr(config, name) for config in configs}
            if len(values) != 1:
                raise BatchPlantError(f"parameter '{name}' differs between the plants of a "
                                      f"batch ({', '.join(sorted(map(str, values)))}): run "
                                      "one batch for each")
        self.model, self.inputs = configs[0].model, configs[0].inputs
        self.size = len(configs)
        objectives = [config.objective() for config in configs]
        tables = [o for o in objectives if isinstance(o, TableObjective)]
        self._table = None
        if tables:
            if len(tables) != len(objectives) or any(
                    not np.array_equal(o.knots[0], tables[0].knots[0]) for o in tables):
                raise BatchPlantError("parameter 'map_table' differs in its thetas between "
                                      "the plants of a batch (or some have a polynomial): "
                                      "run one batch for each")
            x = tables[0].knots[0]
            y = np.array([o.knots[1] for o in tables])
            self._table = (x, y, pchip_slopes(x, y))
            self._best = _best_points(configs, objectives, goals)
        elif self.inputs == 1:
            degree = max(len(o.coefficients) for o in objectives)
            # ascending coefficients, zero-padded at the top: Horner's extra steps add zeros
            padded = np.array([[*o.coefficients, *(0.0,) * (degree - len(o.coefficients))]
                               for o in objectives])
            # highest power first, a float where every plant has the same coefficient
            self._horner = [float(column[0]) if (column == column[0]).all() else column
                            for column in padded.T[::-1]]
            self._best = _best_points(configs, objectives, goals)
        else:  # the optimum is the centre (a maximum, or for a positive H the minimum)
            self._best = np.array([o.global_maximizer() for o in objectives])
            self._peak = np.array([o.peak for o in objectives])
            if self.model == "quadratic":
                self._hessian = np.array([o.hessian_matrix for o in objectives])
            else:
                self._valley = np.array([o.valley for o in objectives])
        self._peaks = np.array([o(x) for o, x in zip(objectives, self._best, strict=True)])
        changes = [config.change() for config in configs]
        self._shift_at = self._per_plant([c.shift_at for c in changes])
        self._shift = np.array([np.broadcast_to(c.shift, (self.inputs,)) for c in changes])
        self._offset = np.array([c.shift_offset for c in changes])
        self._offset_at = np.array([c.shift_at for c in changes])  # (B,): y is one value
        self._drift = np.array([np.broadcast_to(c.drift_rate, (self.inputs,)) for c in changes])
        self._drift_start = self._per_plant([c.drift_start for c in changes])
        if self.inputs == 1:
            self._shift, self._drift = self._shift[:, 0], self._drift[:, 0]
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
        elif self.inputs == 1:
            self._z = np.array([config.x0[0] if config.x0 else 0.0 for config in configs])
            self._tau = np.array([config.lag_tau for config in configs])
        else:
            self._z = np.array([np.broadcast_to(np.array(config.x0, dtype=float),
                                                (self.inputs,)) for config in configs])
            self._tau = self._per_plant([config.lag_tau for config in configs])
        self._dead_time = np.array([config.dead_time for config in configs])
        if self.model != "example":
            self._tau2 = self._per_plant([config.lag_tau2 for config in configs])
            self._second = bool((self._tau2 > 0).any())
            self._z2 = self._z.copy()  # the second lag's state, where a plant has one
        self._delayed = bool((self._dead_time > 0).any())
        self._rest = self._z.copy() if self.model != "example" else None
        self._dt = None
        self.t = 0.0
        self._moved_at = math.nan  # the time _moved_now is for (NaN: none yet)
        self._moved_now = np.zeros(0)

    def _per_plant(self, values) -> np.ndarray:
        """One value per plant, shaped to meet per-input arrays: (B,), or (B, 1)."""
        values = np.array(values, dtype=float)
        return values if self.inputs == 1 else values[:, None]

    def _moved(self) -> np.ndarray:
        """How far each optimum has moved at the plant's time (PlantChange.optimum_shift);
        worked out once per time, as y, theta*(t) and J(theta*) of a step all ask for it."""
        t = self.t
        if t != self._moved_at:
            moved = np.where(t >= self._shift_at, self._shift, 0.0)
            self._moved_now = np.where((self._drift != 0) & (t > self._drift_start),
                                       moved + self._drift * (t - self._drift_start), moved)
            self._moved_at = t
        return self._moved_now

    def _offset_now(self) -> np.ndarray:
        return np.where(self.t >= self._offset_at, self._offset, 0.0)

    def _map(self, v: np.ndarray) -> np.ndarray:
        """J(v - shift(t)) + offset(t): plants._Measurement, per plant."""
        if self.changes:
            v = v - self._moved()
        if self._table is not None:
            value = pchip(*self._table, v)
        elif self.inputs == 1:
            value = 0.0
            for coefficient in self._horner:  # Horner, as PolynomialObjective, from 0
                value = value * v + coefficient
        elif self.model == "quadratic":  # peak + 1/2 d^T H d (objectives.QuadraticMap)
            d = v - self._best
            value = self._peak + np.einsum("bi,bi->b",
                                           np.einsum("bi,bij->bj", 0.5 * d, self._hessian), d)
        else:  # objectives.CurvedValleyMap
            u = v - self._best + 1.0
            value = self._peak - np.sum((1.0 - u[:, :-1]) ** 2 + self._valley[:, None] *
                                        (u[:, 1:] - u[:, :-1] ** 2) ** 2, axis=1)
        if self.changes:
            value = value + self._offset_now()
        return value

    def value(self, theta: np.ndarray) -> np.ndarray:
        """J(theta) of each plant at its time, noise-free and past its lag: what y settles
        at with theta held (the loss a run gives away is optimum_value() - this)."""
        return self._map(self._inputs(theta))

    def _inputs(self, theta) -> np.ndarray:
        """theta as the map takes it: (B, inputs), or (B,) for one input ((B, 1) too)."""
        theta = np.asarray(theta, dtype=float)
        return theta[:, 0] if self.inputs == 1 and theta.ndim == 2 else theta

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
        if self.model == "example":
            v = self._x1 + 3.0 * self._x2
        else:
            v = np.where(self._tau2 > 0.0, self._z2, self._z) if self._second else self._z
        return self._map(v) + self._noise_sample()

    def _lag_coefficients(self, span) -> tuple:
        """Over ``span`` (s, or one per plant): the first lag's e^(-span / tau) and the
        second's plants.second_lag_coefficients (None without a second lag)."""
        with np.errstate(all="ignore"):  # tau = 0: no lag, tau2 = 0: the value unused
            factor = np.where(self._tau == 0.0, 0.0, np.exp(-span / self._tau))
            second = second_lag_coefficients(span, self._tau, self._tau2) \
                if self._second else None
        return factor, second

    def _lags(self, u: np.ndarray, coefficients: tuple) -> None:
        """Both lags over a span with input u held (the second first, from the first's
        value at the span's start)."""
        factor, second = coefficients
        if second is not None:
            with np.errstate(all="ignore"):  # tau2 = 0: no second lag, the value unused
                self._z2 = second_lag_from(second, self._z2, self._z, u)
        self._z = u + (self._z - u) * factor

    def step(self, theta: np.ndarray, dt: float) -> np.ndarray:
        """Hold theta, (B, inputs) or for one input (B,) too, for dt, integrate exactly,
        return y at the end of the step."""
        theta = self._inputs(theta)
        if self.model == "example":
            if dt != self._dt:
                self._transition = example_transition(dt)
                self._dt = dt
            (p11, p12, p21, p22), (g1, g2) = self._transition
            x1, x2 = self._x1, self._x2
            self._x1 = p11 * x1 + p12 * x2 + g1 * theta
            self._x2 = p21 * x1 + p22 * x2 + g2 * theta
        elif self._delayed:
            self._delayed_step(theta, dt)
        else:
            if dt != self._dt:
                self._coefficients, self._dt = self._lag_coefficients(dt), dt
            self._lags(theta, self._coefficients)
        self.t += dt
        return self.output()

    def _delayed_step(self, theta: np.ndarray, dt: float) -> None:
        """The lag behind dead times D = m dt + r (plants.StaticMapPlant): over a step the
        lag's input is the theta sent m + 1 steps ago for r s, then the one sent m steps ago
        (before the first arrives, the rest value x0). Needs one dt for the whole run."""
        if self._dt is None:
            self._dt = dt
            steps = np.floor(self._dead_time / dt + ARRIVAL_TOLERANCE)
            self._steps = steps.astype(np.int64)
            share = self._per_plant(np.maximum(self._dead_time - steps * dt, 0.0))
            self._coefficients = [self._lag_coefficients(span) for span in (share, dt - share)]
            self._sent = np.zeros((int(self._steps.max()) + 2, *theta.shape))
            self._count = 0
        elif dt != self._dt:
            raise BatchPlantError(f"parameter 'dead_time': a batch with a dead time steps at "
                                  f"one dt (it was {self._dt!r} s, now {dt!r} s)")
        size = len(self._sent)
        self._sent[self._count % size] = theta
        plants = np.arange(self.size)
        for ago, coefficients in zip((self._steps + 1, self._steps), self._coefficients,
                                     strict=True):
            index = self._count - ago
            arrived = index >= 0 if self.inputs == 1 else (index >= 0)[:, None]
            self._lags(np.where(arrived, self._sent[index % size, plants], self._rest),
                       coefficients)
        self._count += 1
