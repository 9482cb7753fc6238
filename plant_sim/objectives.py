"""Objective functions J(theta) (the reference-to-output equilibrium maps of Section 4)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from esc_common.parameters import ConfigError, out_of_range


class Objective(Protocol):
    """A scalar map J(theta) with its derivative, as used by plants and verification."""

    def __call__(self, theta: float) -> float: ...

    def derivative(self, theta: float) -> float: ...


@dataclass(frozen=True)
class PolynomialObjective:
    """J(theta) = sum_i coefficients[i] * theta**i (ascending powers).

    ``global_maximum`` and ``local_maxima`` are the paper's stated values where known; for a
    user polynomial they are computed from the real roots of J'.
    """

    coefficients: tuple[float, ...]
    name: str = "polynomial"
    _poly: np.polynomial.Polynomial = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if len(self.coefficients) < 2 or not all(np.isfinite(self.coefficients)):
            raise ConfigError(
                f"objective coefficients {self.coefficients!r}: need at least two finite values"
            )
        object.__setattr__(self, "_poly", np.polynomial.Polynomial(self.coefficients))

    def __call__(self, theta: float) -> float:
        c = self.coefficients
        value = 0.0
        for coefficient in reversed(c):  # Horner: this runs once per plant step
            value = value * theta + coefficient
        return value

    def derivative(self, theta: float) -> float:
        return float(self._poly.deriv()(theta))

    def stationary_points(self) -> list[tuple[float, str]]:
        """Real stationary points with their kind ('maximum', 'minimum' or 'inflection')."""
        points = []
        second = self._poly.deriv(2)
        for root in self._poly.deriv().roots():
            if abs(root.imag) > 1e-9:
                continue
            curvature = float(second(root.real))
            kind = "maximum" if curvature < 0 else "minimum" if curvature > 0 else "inflection"
            points.append((float(root.real), kind))
        return sorted(points)

    def global_maximizer(self) -> float:
        maxima = [x for x, kind in self.stationary_points() if kind == "maximum"]
        if not maxima:
            raise ConfigError(f"objective {self.name!r} has no maximum")
        return max(maxima, key=self)


def pchip_slopes(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The knot slopes of the monotone piecewise cubic through (x, y) along the last axis
    (Fritsch & Carlson 1980, with Fritsch & Butland's weighted harmonic mean): zero where the
    secants change sign, so no segment overshoots its knots and an extremum lies on a knot.
    The ends take the neighbouring secant (the data say nothing beyond)."""
    h = np.diff(x)
    secant = np.diff(y, axis=-1) / h
    slopes = np.empty_like(y)
    left, right = secant[..., :-1], secant[..., 1:]
    w1 = 2.0 * h[1:] + h[:-1]
    w2 = h[1:] + 2.0 * h[:-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        inner = (w1 + w2) / (w1 / left + w2 / right)
    slopes[..., 1:-1] = np.where(left * right > 0.0, inner, 0.0)
    slopes[..., 0], slopes[..., -1] = secant[..., 0], secant[..., -1]
    return slopes


def pchip(x: np.ndarray, y: np.ndarray, slopes: np.ndarray, v):
    """The monotone cubic through (x, y) with knot ``slopes`` at v (beyond the knots: the
    end slope's straight line). ``y``/``slopes`` (K,) or one row per v, (B, K)."""
    v = np.asarray(v, dtype=float)
    # the segment each v falls in (np.clip would look up the integer limits on every call)
    i = np.minimum(np.maximum(np.searchsorted(x, v, side="right") - 1, 0), len(x) - 2)
    h = x[i + 1] - x[i]
    t = (v - x[i]) / h
    if y.ndim == 1:
        y0, y1, m0, m1 = y[i], y[i + 1], slopes[i], slopes[i + 1]
    else:  # row b's knots at its own v[b]
        rows = np.arange(len(y))
        y0, y1, m0, m1 = y[rows, i], y[rows, i + 1], slopes[rows, i], slopes[rows, i + 1]
    t2, t3 = t**2, t**3
    cubic = ((2 * t3 - 3 * t2 + 1) * y0 + (t3 - 2 * t2 + t) * h * m0 +
             (-2 * t3 + 3 * t2) * y1 + (t3 - t2) * h * m1)
    first = y[..., 0] + slopes[..., 0] * (v - x[0])
    last = y[..., -1] + slopes[..., -1] * (v - x[-1])
    return np.where(v < x[0], first, np.where(v > x[-1], last, cubic))


@dataclass(frozen=True)
class TableObjective:
    """J(theta) through measured points (theta_i, J_i), joined by monotone cubics (pchip):
    a map no polynomial fits (a knee, a sharp rise and a long flat decline) as a plant of
    its own. ``points`` are the pairs flat, theta_0, J_0, theta_1, J_1, ..., theta
    increasing. An extremum of it lies on a knot."""

    points: tuple[float, ...]
    name: str = "map_table"
    _x: np.ndarray = field(init=False, repr=False, compare=False)
    _y: np.ndarray = field(init=False, repr=False, compare=False)
    _m: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        values = np.asarray(self.points, dtype=float)
        if values.size < 6 or values.size % 2 or not np.all(np.isfinite(values)):
            raise ConfigError(f"parameter 'map_table' = {list(self.points)!r}: need (theta, J) "
                             "pairs, at least 3, finite")
        x, y = values[0::2], values[1::2]
        if not np.all(np.diff(x) > 0.0):
            raise ConfigError(f"parameter 'map_table': theta must increase from pair to pair "
                             f"(got {x.tolist()!r})")
        object.__setattr__(self, "_x", x)
        object.__setattr__(self, "_y", y)
        object.__setattr__(self, "_m", pchip_slopes(x, y))

    @property
    def knots(self) -> tuple[np.ndarray, np.ndarray]:
        return self._x, self._y

    def __call__(self, theta):
        value = pchip(self._x, self._y, self._m, theta)
        return float(value) if np.ndim(value) == 0 else value

    def derivative(self, theta: float) -> float:
        h = 1e-6 * max(self._x[-1] - self._x[0], 1e-300)
        return (self(theta + h) - self(theta - h)) / (2.0 * h)

    def stationary_points(self) -> list[tuple[float, str]]:
        """The inner knots where J turns (pchip puts every extremum on one)."""
        y = self._y
        return [(float(self._x[i]), "maximum" if y[i] > y[i - 1] else "minimum")
                for i in range(1, len(y) - 1) if (y[i] - y[i - 1]) * (y[i + 1] - y[i]) < 0.0]

    def global_maximizer(self) -> float:
        maxima = [x for x, kind in self.stationary_points() if kind == "maximum"]
        if not maxima:
            raise ConfigError(f"objective {self.name!r} has no maximum")
        return max(maxima, key=self)


EXAMPLE_OBJECTIVES: dict[int, PolynomialObjective] = {
    # Example-1, eq. (objective function - 1): -t^4 + 8/15 t^3 + 5/6 t^2 + 10
    1: PolynomialObjective((10.0, 0.0, 5.0 / 6.0, 8.0 / 15.0, -1.0), name="example1"),
    # Example-2, eq. (objective function - 2): -t^4 - t^3 + 20 t^2 - 3 t - 4
    2: PolynomialObjective((-4.0, -3.0, 20.0, -1.0, -1.0), name="example2"),
}


def example_objective(example: int) -> PolynomialObjective:
    try:
        return EXAMPLE_OBJECTIVES[example]
    except KeyError:
        raise ConfigError(out_of_range("example", example,
                                      f"one of {sorted(EXAMPLE_OBJECTIVES)}")) from None


def _vector(values, name: str) -> np.ndarray:
    array = np.asarray(values, dtype=float).ravel()
    if array.size == 0 or not np.all(np.isfinite(array)):
        raise ConfigError(f"parameter '{name}' = {list(values)!r}: need finite numbers")
    return array


@dataclass(frozen=True)
class QuadraticMap:
    """J(theta) = peak + 1/2 (theta - centre)^T H (theta - centre), several inputs.

    H is the Hessian of J, given row-major as a flat list (a ROS parameter cannot be a
    matrix); it must be symmetric and definite: negative for a maximum at ``centre`` (the
    default, -I), positive for a minimum. Off-diagonal entries make the map non-separable.
    """

    centre: tuple[float, ...]
    peak: float = 0.0
    hessian: tuple[float, ...] = ()
    name: str = "quadratic"
    _h: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        centre = _vector(self.centre, "centre")
        n = centre.size
        h = -np.eye(n) if not self.hessian else _vector(self.hessian, "hessian")
        if h.size != n * n:
            raise ConfigError(f"parameter 'hessian' has {h.size} entries: {n} inputs (the "
                             f"length of centre) need {n * n}, row-major")
        h = h.reshape(n, n)
        if not np.allclose(h, h.T):
            raise ConfigError(f"parameter 'hessian' = {h.ravel().tolist()!r} is not symmetric")
        eigenvalues = np.linalg.eigvalsh(h)
        if not (np.all(eigenvalues < 0) or np.all(eigenvalues > 0)):
            raise ConfigError(f"parameter 'hessian' is not definite (eigenvalues "
                             f"{np.round(eigenvalues, 6).tolist()}): J has no optimum")
        object.__setattr__(self, "_h", h)

    @property
    def inputs(self) -> int:
        return len(self.centre)

    @property
    def hessian_matrix(self) -> np.ndarray:
        """H as an n x n matrix (-I when ``hessian`` is not given)."""
        return self._h

    def __call__(self, theta) -> float:
        d = np.asarray(theta, dtype=float) - self.centre
        return float(self.peak + 0.5 * d @ self._h @ d)

    def global_maximizer(self) -> np.ndarray:
        """The optimum (a maximum for a negative definite H, else the minimum)."""
        return np.array(self.centre, dtype=float)


@dataclass(frozen=True)
class CurvedValleyMap:
    """A Rosenbrock-like map with its optimum at ``centre``: with u = theta - centre + 1,
    J = peak - sum_i [(1 - u_i)^2 + valley (u_(i+1) - u_i^2)^2]. The maximum sits in a
    curved, narrow valley (narrower for a larger ``valley``): hard for a gradient method,
    which is what it is for."""

    centre: tuple[float, ...]
    peak: float = 0.0
    valley: float = 10.0
    name: str = "rosenbrock"

    def __post_init__(self) -> None:
        if _vector(self.centre, "centre").size < 2:
            raise ConfigError("parameter 'centre': the curved valley needs at least 2 inputs")
        if not (self.valley > 0.0 and np.isfinite(self.valley)):
            raise ConfigError(f"parameter 'valley' = {self.valley!r}: must be > 0")

    @property
    def inputs(self) -> int:
        return len(self.centre)

    def __call__(self, theta) -> float:
        u = np.asarray(theta, dtype=float) - self.centre + 1.0
        return float(self.peak - np.sum((1.0 - u[:-1]) ** 2
                                        + self.valley * (u[1:] - u[:-1] ** 2) ** 2))

    def global_maximizer(self) -> np.ndarray:
        return np.array(self.centre, dtype=float)
