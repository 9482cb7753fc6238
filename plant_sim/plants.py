"""Plants stepped with a zero-order-held reference theta.

``ExamplePlant`` is the SISO system of Section 4:
    x1' = -x1 + x2,  x2' = x2 + u,  u = -x1 - 4 x2 + theta,  y = J(x1 + 3 x2).
With u substituted the closed loop is linear in x with theta as input, so one step of length dt
is exact: [x; theta]' = M [x; theta] with M = [[A, B], [0, 0]] gives x(t+dt) from expm(M dt).
The equilibrium is x1 = x2 = theta/4, so x1 + 3 x2 = theta and J is the equilibrium map.

A has the double eigenvalue -2 and N = A + 2I is nilpotent (N^2 = 0), so the step is closed form:
    expm(A dt) = e^(-2 dt) (I + N dt),
    int_0^dt expm(A s) B ds = (1 - e^(-2 dt))/2 B + (1 - e^(-2 dt)(1 + 2 dt))/4 N B,
which costs no matrix exponential when dt varies from step to step.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from esc_common.errors import EscRosError
from esc_common.parameters import ConfigError, out_of_range
from plant_sim.objectives import Objective


class PlantInputError(EscRosError, ValueError):
    """A step's theta or dt that no plant can take (not finite, or dt <= 0)."""


ARRIVAL_TOLERANCE = 1e-9  # in steps: how near a step's end a dead time's arrival counts as at it


@dataclass(frozen=True)
class PlantChange:
    """How the plant changes over time (all off by default: a plant that never changes).

    From ``shift_at`` on the equilibrium map is J(theta - shift) and ``shift_offset`` is added
    to y (a move that comes with a rise or fall of y everywhere); from ``drift_start`` on the
    optimum also moves steadily by ``drift_rate`` theta units per second. For a plant with
    several inputs ``shift`` and ``drift_rate`` may be arrays, one entry per input.
    """

    shift_at: float = math.inf
    shift: float | np.ndarray = 0.0
    shift_offset: float = 0.0
    drift_rate: float | np.ndarray = 0.0
    drift_start: float = 0.0

    @property
    def active(self) -> bool:
        return bool((self.shift_at < math.inf and (np.any(self.shift) or self.shift_offset))
                    or np.any(self.drift_rate))

    def optimum_shift(self, t: float) -> float | np.ndarray:
        """How far the optimum has moved at time t (theta units)."""
        moved = self.shift if t >= self.shift_at else 0.0
        if np.any(self.drift_rate) and t > self.drift_start:
            moved = moved + self.drift_rate * (t - self.drift_start)
        return moved

    def output_offset(self, t: float) -> float:
        return self.shift_offset if t >= self.shift_at else 0.0


@dataclass(frozen=True)
class PlantOutput:
    y: float
    u: float


class Plant(Protocol):
    def output(self) -> PlantOutput: ...

    def step(self, theta: float, dt: float) -> PlantOutput: ...


def _check_step(theta, dt: float) -> None:
    # math for one input: numpy's per-call cost (about 2 us) was almost half of a model step
    if not (math.isfinite(theta) if isinstance(theta, float) else np.all(np.isfinite(theta))):
        raise PlantInputError(f"theta = {theta!r} is not finite")
    if not (dt > 0.0 and math.isfinite(dt)):
        raise PlantInputError(out_of_range("dt", dt, "finite and > 0"))


class _Measurement:
    """y = J(v - shift(t)) + offset(t) + noise: the map, its changes, and seeded noise."""

    def __init__(self, objective: Objective, change: PlantChange | None, noise_std: float,
                 seed: int) -> None:
        self._objective = objective
        self._change = change if change is not None and change.active else None
        self._noise = _MeasurementNoise(noise_std, seed)
        self.t = 0.0

    def __call__(self, v: float) -> float:
        change = self._change
        if change is None:
            return self._objective(v) + self._noise.sample()
        return (self._objective(v - change.optimum_shift(self.t))
                + change.output_offset(self.t) + self._noise.sample())


class _MeasurementNoise:
    """Seeded additive Gaussian noise so noisy runs are reproducible."""

    def __init__(self, std: float, seed: int) -> None:
        if not (std >= 0.0 and np.isfinite(std)):
            raise ConfigError(out_of_range("noise_std", std, ">= 0"))
        self._std = std
        self._rng = np.random.default_rng(seed)

    def sample(self) -> float:
        return float(self._rng.normal(0.0, self._std)) if self._std > 0.0 else 0.0


def example_transition(dt: float) -> tuple[tuple[float, ...], tuple[float, float]]:
    """(Phi as p11, p12, p21, p22; Gamma as g1, g2) of the exact step of length dt (module
    docstring), as plain floats: a 2x2 step in Python costs less than numpy's call overhead."""
    a, b = ExamplePlant.A, ExamplePlant.B
    nilpotent = a + 2.0 * np.eye(2)
    decay = np.exp(-2.0 * dt)
    phi = decay * (np.eye(2) + nilpotent * dt)
    gamma = (1.0 - decay) / 2.0 * b + (1.0 - decay * (1.0 + 2.0 * dt)) / 4.0 * (nilpotent @ b)
    return tuple(map(float, phi.ravel())), (float(gamma[0]), float(gamma[1]))


class ExamplePlant:
    """The Section 4 plant with objective J; state x = (x1, x2)."""

    A = np.array([[-1.0, 1.0], [-1.0, -3.0]])  # closed-loop A with u = -x1 - 4x2 + theta
    B = np.array([0.0, 1.0])

    def __init__(
        self,
        objective: Objective,
        x0: tuple[float, float] = (0.0, 0.0),
        noise_std: float = 0.0,
        seed: int = 0,
        change: PlantChange | None = None,
    ) -> None:
        if len(x0) != 2 or not all(np.isfinite(x0)):
            raise ConfigError(f"parameter 'x0' = {x0!r}: must be two finite numbers")
        self._measure = _Measurement(objective, change, noise_std, seed)
        self._x = (float(x0[0]), float(x0[1]))
        self._theta = 0.0
        self._dt_cached = None
        self._phi = (1.0, 0.0, 0.0, 1.0)
        self._gamma = (0.0, 0.0)

    @property
    def state(self) -> tuple[float, float]:
        return self._x

    def _transition(self, dt: float) -> None:
        if dt != self._dt_cached:
            self._phi, self._gamma = example_transition(dt)
            self._dt_cached = dt

    def output(self) -> PlantOutput:
        x1, x2 = self._x
        u = -x1 - 4.0 * x2 + self._theta  # FEEDBACK @ x + theta
        return PlantOutput(y=self._measure(x1 + 3.0 * x2), u=u)

    def step(self, theta: float, dt: float) -> PlantOutput:
        """Hold theta for dt, integrate exactly, return the output at the end of the step."""
        _check_step(theta, dt)
        self._transition(dt)
        (p11, p12, p21, p22), (g1, g2) = self._phi, self._gamma
        x1, x2 = self._x
        self._x = (p11 * x1 + p12 * x2 + g1 * theta, p21 * x1 + p22 * x2 + g2 * theta)
        self._theta = theta
        self._measure.t += dt
        return self.output()


def second_lag(z2, z1, u, span, tau1, tau2):
    """The second of two first-order lags in series after ``span`` s, input u held:
    z1' = (u - z1) / tau1, z2' = (z1 - z2) / tau2, exact. With e_i = z_i - u,

        e2(h) = e2 e^(-h/tau2) + e1 (e^(-h/tau1) - e^(-h/tau2)) / (tau2 d),  d = 1/tau2 - 1/tau1,

    which tends to e1 (h / tau2) e^(-h/tau2) as tau1 -> tau2 (the expm1 form keeps that
    limit exact) and to e2 e^(-h/tau2) as tau1 -> 0 (z1 is at u at once). Floats or arrays
    (one value per plant)."""
    return second_lag_from(second_lag_coefficients(span, tau1, tau2), z2, z1, u)


def second_lag_from(coefficients, z2, z1, u):
    """``second_lag`` with its span's (decay2, coupling) worked out (a batch stepping at one
    dt works them out once)."""
    decay2, coupling = coefficients
    return u + (z2 - u) * decay2 + (z1 - u) * coupling


def second_lag_coefficients(span, tau1, tau2):
    """(e^(-h/tau2), the coupling of e1 into e2) of ``second_lag`` over h = ``span``."""
    with np.errstate(all="ignore"):  # tau1 = 0 is 1 / tau1 = inf, and its terms vanish
        decay2 = np.exp(-span / tau2)
        rate1 = np.where(tau1 > 0.0, np.divide(1.0, tau1), np.inf)
        d = 1.0 / tau2 - rate1
        plain = (np.exp(-span * rate1) - decay2) / (tau2 * d)
        small = decay2 * np.expm1(span * d) / (tau2 * d)  # no cancellation where hd is small
        coupling = np.where(d == 0.0, decay2 * span / tau2,
                            np.where(np.abs(span * d) <= 1.0, small, plain))
        coupling = np.where(np.isinf(rate1), 0.0, coupling)
    return decay2, coupling


class StaticMapPlant:
    """y = J(z) + noise with a first-order lag z' = (theta(t - D) - z) / tau (tau = 0: no lag)
    behind a dead time D (0: none), and optionally a second lag in series, z2' = (z - z2) /
    tau2 with y = J(z2) (a stable lag of order 2).

    A stand-in for a user's own process: any objective, any lag and dead time, seeded
    measurement noise. With several inputs (a ``QuadraticMap`` or ``CurvedValleyMap``) z0, z
    and theta are arrays, each input lagged by the same tau. A theta sent at plant time t
    reaches the lag at t + D; until the first one does, the lag's input is z0 (at rest).
    """

    def __init__(
        self,
        objective: Objective,
        lag_tau: float = 0.0,
        z0: float | np.ndarray = 0.0,
        noise_std: float = 0.0,
        seed: int = 0,
        change: PlantChange | None = None,
        dead_time: float = 0.0,
        lag_tau2: float = 0.0,
    ) -> None:
        for name, value in (("lag_tau", lag_tau), ("dead_time", dead_time),
                            ("lag_tau2", lag_tau2)):
            if not (value >= 0.0 and np.isfinite(value)):
                raise ConfigError(out_of_range(name, value, "finite and >= 0"))
        if not np.all(np.isfinite(z0)):
            raise ConfigError(f"parameter 'z0' = {z0!r} is not finite")
        self._measure = _Measurement(objective, change, noise_std, seed)
        self._tau = lag_tau
        self._tau2 = lag_tau2
        self._dead_time = dead_time
        self._z = np.array(z0, dtype=float) if np.ndim(z0) else float(z0)
        self._z2 = self._z  # the second lag's state (y's argument when there is one)
        self._theta = self._z
        self._input = self._z  # what reaches the lag now (behind the dead time)
        self._pending: collections.deque = collections.deque()  # (arrives at, theta)

    def output(self) -> PlantOutput:
        return PlantOutput(y=self._measure(self._z2 if self._tau2 else self._z), u=self._theta)

    def _lagged(self, z, u, span: float):
        """z after ``span`` s with the lag's input held at u (exact)."""
        if self._tau == 0.0:
            return u
        return u + (z - u) * float(np.exp(-span / self._tau))

    def _advance(self, u, span: float) -> None:
        """Both lags over ``span`` s with the first one's input held at u."""
        if self._tau2:
            z2 = second_lag(self._z2, self._z, u, span, self._tau, self._tau2)
            self._z2 = float(z2) if np.ndim(z2) == 0 else z2
        self._z = self._lagged(self._z, u, span)

    def step(self, theta: float, dt: float) -> PlantOutput:
        _check_step(theta, dt)
        if self._dead_time == 0.0:
            self._advance(theta, dt)
        else:
            t = self._measure.t
            end = t + dt
            self._pending.append((t + self._dead_time, theta))
            # a theta due at the step's end (a dead time of whole steps, to rounding) arrives
            # with the next step, whatever the rounding of the accumulated times
            while self._pending and self._pending[0][0] < end - ARRIVAL_TOLERANCE * dt:
                arrives, value = self._pending.popleft()
                if arrives > t:
                    self._advance(self._input, arrives - t)
                    t = arrives
                self._input = value
            self._advance(self._input, end - t)
        self._theta = theta
        self._measure.t += dt
        return self.output()
