"""Objective functions J(theta) (the reference-to-output equilibrium maps of Section 4)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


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
            raise ValueError(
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
            raise ValueError(f"objective {self.name!r} has no maximum")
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
        raise ValueError(
            f"parameter 'example' = {example!r} is out of range: must be one of "
            f"{sorted(EXAMPLE_OBJECTIVES)}"
        ) from None
