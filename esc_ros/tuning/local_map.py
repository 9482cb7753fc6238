"""The map near its optimum, from the steady levels the experiment measured there.

A steady level is a direct measurement of the static map J(theta): the plant's lag is over,
so its mean has no model in it. The optimum, the curvature and their uncertainty are taken
from the levels nearest the best one, not from one curve over the whole range: a polynomial
that has to follow an exponential knee or a long flat decline as well bends its top to
them (on a knee-shaped map it put the optimum 8 % low, on a flat decline 18 %).

The choice is a weighted local quadratic (each level weighted by its mean's standard error,
sigma / sqrt(count)): near a smooth optimum J is a quadratic to second order, which is the
very thing the design rules use (|J''| at theta*), its three coefficients give the optimum
and the curvature in closed form, and their covariance gives the uncertainties. A spline or
a Gaussian process would follow the levels further out, where ESC's design does not look.
It starts from the best level, its two neighbours and the next nearest (at most MAX_POINTS)
and drops the farthest while the residuals are larger than the levels' noise explains
(chi^2 per degree of freedom beyond CHI2_LIMIT), so a map that is no parabola over the wider
span is fitted over the narrower one; three levels always fit exactly (and then nothing is
said of the residuals). The optimum is kept between the best level's two neighbours: never an
extrapolation.

The top is *flat* when the best level's neighbours are within the noise of it
(FLAT_SIGMAS standard errors of the difference): the map does not say where in that span
theta* lies, only that y is within the noise there.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

MIN_POINTS = 3
MAX_POINTS = 5
CHI2_LIMIT = 4.0  # chi^2 / dof of residuals the levels' own noise would give (about 1)
FLAT_SIGMAS = 2.0


@dataclass(frozen=True)
class LocalMap:
    """A quadratic y = c0 + c1 (theta - centre) + c2 (theta - centre)^2 through the levels at
    ``thetas`` (their pooled means ``ys``), and what it says of the optimum."""

    thetas: tuple[float, ...]
    ys: tuple[float, ...]
    centre: float
    coefficients: tuple[float, float, float]
    theta_best: float
    theta_std: float  # the optimum's standard error (delta method), inf when not curved
    y_best: float
    curvature: float  # |J''| = 2 |c2|
    curvature_std: float
    chi2_per_dof: float | None  # None: as many coefficients as levels (an exact fit)
    flat: bool  # the best level's neighbours are within the noise of it
    clamped: bool  # the vertex lay beyond a neighbour of the best level and was kept there

    @property
    def residuals_like_noise(self) -> bool | None:
        return None if self.chi2_per_dof is None else self.chi2_per_dof <= CHI2_LIMIT

    def as_dict(self) -> dict:
        values = asdict(self)
        for name in ("thetas", "ys", "coefficients"):
            values[name] = list(values[name])
        return values


def pooled_levels(levels, noise_std: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(theta, mean y, standard error of the mean) per distinct theta, sorted by theta, from
    (theta, mean y, count) triples: the levels held at one theta pooled by their counts."""
    groups: dict[float, list[tuple[float, int]]] = {}
    for theta, y, count in levels:
        groups.setdefault(float(theta), []).append((float(y), max(int(count), 1)))
    thetas = np.array(sorted(groups))
    means, errors = [], []
    for theta in thetas:
        group = groups[float(theta)]
        total = sum(count for _, count in group)
        means.append(sum(y * count for y, count in group) / total)
        errors.append(max(noise_std, 1e-300) / math.sqrt(total))
    return thetas, np.array(means), np.array(errors)


def fit_local_map(levels, noise_std: float, sign: float) -> LocalMap | None:
    """The local quadratic around the best of ``levels`` ((theta, mean y, count), the steady
    ones); ``sign`` 1 to maximize, -1 to minimize. None when the best level has no measured
    level on each side (an optimum on a limit: nothing to fit between)."""
    thetas, ys, errors = pooled_levels(levels, noise_std)
    if len(thetas) < MIN_POINTS:
        return None
    best = int(np.argmax(sign * ys))
    if best == 0 or best == len(thetas) - 1:
        return None
    around = [best - 1, best, best + 1]
    others = [i for i in np.argsort(np.abs(thetas - thetas[best]), kind="stable").tolist()
              if i not in around]
    chosen = sorted(around + others[:MAX_POINTS - MIN_POINTS])
    while True:
        fit = _weighted_quadratic(thetas[chosen], ys[chosen], errors[chosen], thetas[best])
        chi2 = fit[3]
        if len(chosen) <= MIN_POINTS or chi2 is None or chi2 <= CHI2_LIMIT:
            break
        chosen.remove(max((i for i in chosen if i not in around),
                          key=lambda i: abs(thetas[i] - thetas[best])))
    coefficients, covariance, centre, chi2 = fit
    c0, c1, c2 = coefficients
    low, high = float(thetas[best - 1]), float(thetas[best + 1])
    with np.errstate(all="ignore"):  # a c2 of the size of a float's rounding: not curved
        # d vertex / d(c1, c2) = (-1 / (2 c2), c1 / (2 c2^2))
        gradient = np.array([0.0, -1.0 / (2.0 * c2), c1 / (2.0 * c2 * c2)])
        variance = float(gradient @ covariance @ gradient)
    curved = bool(sign * c2 < 0.0) and math.isfinite(variance)
    vertex = centre - c1 / (2.0 * c2) if curved else float(thetas[best])
    theta_best = min(max(vertex, low), high)
    theta_std = math.sqrt(max(variance, 0.0)) if curved else math.inf
    offset = theta_best - centre
    flat = all(bool(abs(ys[best] - ys[i]) <= FLAT_SIGMAS * math.hypot(errors[best], errors[i]))
               for i in (best - 1, best + 1))
    return LocalMap(
        tuple(float(x) for x in thetas[chosen]), tuple(float(y) for y in ys[chosen]),
        float(centre), (float(c0), float(c1), float(c2)), float(theta_best), theta_std,
        float(c0 + c1 * offset + c2 * offset * offset), float(2.0 * abs(c2)),
        float(2.0 * math.sqrt(max(covariance[2, 2], 0.0))), chi2, flat,
        bool(theta_best != vertex))


def _weighted_quadratic(x: np.ndarray, y: np.ndarray, error: np.ndarray, centre: float):
    """(coefficients c0..c2 about ``centre``, their covariance, centre, chi^2 per degree of
    freedom or None for an exact fit), weighted least squares with weights 1 / error^2."""
    basis = np.vander(x - centre, 3, increasing=True) / error[:, None]
    target = y / error
    coefficients, *_ = np.linalg.lstsq(basis, target, rcond=None)
    covariance = np.linalg.pinv(basis.T @ basis)
    dof = len(x) - 3
    residual = target - basis @ coefficients
    chi2 = float(residual @ residual) / dof if dof > 0 else None
    if chi2 is not None and chi2 > 1.0:  # the levels scatter more than their noise says
        covariance = covariance * chi2
    return coefficients, covariance, centre, chi2
