"""A Hammerstein model of the plant from an experiment's samples: a lag, then a smooth map.

    z1' = (theta(t - D) - z1) / tau,  [z2' = (z1 - z2) / tau2],  y = J(z) + v

with z = z2 for a lag of order 2 (two first-order lags in series), z = z1 for order 1, and J a
polynomial of degree 2..MAX_DEGREE, fitted to every sample (t_k, theta_k, y_k) at once,
theta_k being the value sent in answer to y_k and held until the next sample (what the
controller and the lockstep plant do). For a given (tau, D, tau2) the lag's state z_k is
exact (zero-order hold, as plant_sim integrates it) and J is linear in its coefficients, so
the fit is separable: an outer search over the lag, a grid around the experiment's first
estimates then shrinking local grids (every candidate of a round in one pass over the
samples), and an inner linear least-squares fit of J (numpy's Polynomial.fit, scaled to the
range). The order of the lag and the degree of J are chosen by the Bayesian information
criterion. The residuals are the noise: their standard
deviation (of their differences: white noise, not the model's smooth misfit), and whether
they are white (lag-1 autocorrelation within 3/sqrt(N) of zero).

The map is only known where theta went, so the model's range is the visited one.

The experiment's steady levels measure J directly. Where that polynomial misses the levels
near the best one (an exponential knee, a long flat decline: one polynomial bends its top
to the rest of the range), the optimum and the curvature are those of a local quadratic
through those levels (local_map.py) and the model's map is the levels themselves, joined by
monotone cubics (``_on_local_map``).
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
from dataclasses import asdict, dataclass

import numpy as np

from esc_common.errors import EscRosError
from esc_ros.core.filters import IntervalCache
from esc_ros.tuning.local_map import LocalMap, fit_local_map, pooled_levels
from plant_sim.objectives import TableObjective
from plant_sim.plants import second_lag_coefficients, second_lag_from

MAX_DEGREE = 6
SEARCH_DEGREE = 5
MIN_SAMPLES = 30
FLAT_SIGMAS = 3.0  # a map whose values span less than this many noise std is flat
LIMIT_SHARE = 0.005  # an optimum within this share of the width of an end is on the limit
GRID_POINTS = 1001
SECOND_LAG_SHARES = (0.1, 0.3, 0.6, 1.0)  # tau2 / tau1 tried for a lag of order 2
REFINE_ROUNDS = 10
TOP_MISS = 0.5  # the polynomial misses the levels near the best by this share of their relief
TABLE_TOP_POINTS = 21  # the local quadratic's points in the map table, neighbour to neighbour


class IdentifyError(EscRosError, ValueError):
    """The samples do not determine a model (the message says what is missing)."""


@dataclass(frozen=True)
class PlantModel:
    """The fitted plant (``tau2`` 0: a lag of order 1). ``map_coefficients`` are ascending
    powers of theta (as plant_sim's ``polynomial`` takes them); ``theta_best``/``y_best`` the
    model's optimum over the range, ``curvature`` |J''| there; ``noise_std`` the white
    noise's standard deviation."""

    tau: float
    tau2: float  # a second lag in series (0: the lag is of order 1)
    dead_time: float
    map_coefficients: tuple[float, ...]
    degree: int
    noise_std: float
    noise_correlation: float
    noise_white: bool
    fit_r2: float
    sample_period: float
    theta_min: float
    theta_max: float
    goal: str
    theta_best: float
    y_best: float
    curvature: float
    samples: int
    # the quadratic through the steady levels near the best (tuning/local_map.py); None:
    # fewer than one steady level each side of the best
    local_map: LocalMap | None = None
    # where the polynomial misses those levels (TOP_MISS), the map the design and its
    # verification use instead: the steady levels joined by monotone cubics with the local
    # quadratic between the best level's neighbours, flat (theta, y) pairs (plant_sim's
    # map_table); the optimum, y* and abs(J'') are then the local quadratic's. (): the
    # polynomial is the map
    map_table: tuple[float, ...] = ()
    top_miss: float = 0.0  # the polynomial's worst miss of those levels / their relief

    @property
    def sign(self) -> float:
        return 1.0 if self.goal == "maximize" else -1.0

    @property
    def width(self) -> float:
        return self.theta_max - self.theta_min

    @functools.cached_property
    def _table(self) -> TableObjective:
        """The map table as an objective, built once (its knot slopes) for the many calls
        the design and its checks make."""
        return TableObjective(self.map_table)

    @property
    def optimum_from(self) -> str:
        return "local map" if self.map_table else "polynomial"

    def map(self, theta):
        if self.map_table:
            return self._table(theta)
        return np.polynomial.Polynomial(self.map_coefficients)(theta)

    def fitted_map(self, theta):
        """The polynomial fitted with the lag to every sample (the fit panel's model)."""
        return np.polynomial.Polynomial(self.map_coefficients)(theta)

    def slope(self, theta):
        if self.map_table:
            return self._table.derivative(theta)
        return np.polynomial.Polynomial(self.map_coefficients).deriv()(theta)

    def curvature_at(self, theta: float) -> float:
        """abs(J'') at theta; on a map table, whose cubics' J'' jumps at every knot, the
        secant curvature seen from theta*, 2 abs(J - J* - J'(theta*) d) / d^2 with d =
        theta - theta* (abs(J'') for a quadratic): what a dither of that reach averages."""
        if not self.map_table:
            return abs(float(np.polynomial.Polynomial(self.map_coefficients).deriv(2)(theta)))
        d = theta - self.theta_best
        if abs(d) < 1e-9 * self.width:
            return self.curvature
        table = self._table
        return 2.0 * abs(table(theta) - self.y_best - table.derivative(self.theta_best) * d) / (
            d * d)

    def as_dict(self) -> dict:
        values = asdict(self)
        values["map_coefficients"] = list(self.map_coefficients)
        values["local_map"] = self.local_map.as_dict() if self.local_map else None
        values["map_table"] = list(self.map_table)
        return values


def lagged_many(t: np.ndarray, theta: np.ndarray, taus: np.ndarray, dead_times: np.ndarray,
                taus2: np.ndarray) -> np.ndarray:
    """z_k of C candidate lags at once, (N, C): each starts at rest at theta_0 and follows
    theta_j from t_j + D on, through the exact first-order step (and the second lag's, where
    tau2 > 0: plant_sim.plants.second_lag) over every piece of constant input. Candidates
    are columns, so a search over them costs one pass over the samples."""
    taus, dead_times, taus2 = (np.asarray(a, dtype=float) for a in (taus, dead_times, taus2))
    z = np.full(len(taus), float(theta[0]))
    z2, u = z.copy(), z.copy()
    second = taus2 > 0.0
    out = np.empty((len(t), len(taus)))
    out[0] = z

    has_second = bool(second.any())
    taus2_or_1 = np.where(second, taus2, 1.0)
    lagging = taus > 0.0

    def lag_coefficients(key: bytes) -> tuple:
        span = np.frombuffer(key)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.exp(-span / taus), second_lag_coefficients(
                span, taus, taus2_or_1) if has_second else None

    # a uniform sampling has a few spans; a jittered one a new span each time (so bounded)
    coefficients = IntervalCache(lag_coefficients)

    def advance(span: np.ndarray) -> None:
        nonlocal z, z2
        factor, second_coefficients = coefficients(span.tobytes())
        if has_second:
            z2 = np.where(second, second_lag_from(second_coefficients, z2, z, u), z2)
        z = np.where(lagging, u + (z - u) * factor, u)  # tau = 0: the factor unused

    # reached[k, d]: the commands that reached a lag of the d-th dead time before t_k
    # (t_j + D < t_k); an interval's arrivals are the commands from reached[k - 1] on
    dead_values, dead_of = np.unique(dead_times, return_inverse=True)
    reached = np.stack([np.searchsorted(t + dead_time, t, side="left")
                        for dead_time in dead_values], axis=1)
    arrivals = np.diff(reached, axis=0).max(axis=1)  # usually 1 an interval; jitter: 2
    last = len(t) - 1
    for k in range(1, len(t)):
        start, end = t[k - 1], t[k]
        following, until = reached[k - 1][dead_of], reached[k][dead_of]
        for _ in range(arrivals[k - 1]):
            index = np.minimum(following, last)
            switching = following < until
            switch = np.where(switching, np.maximum(t[index] + dead_times, start), start)
            advance(switch - start)
            start = switch
            u = np.where(switching, theta[index], u)
            following = following + switching
        advance(end - start)
        out[k] = np.where(second, z2, z)
    return out


def lagged(t: np.ndarray, theta: np.ndarray, tau: float, dead_time: float,
           tau2: float = 0.0) -> np.ndarray:
    """``lagged_many`` for one lag."""
    return lagged_many(t, theta, np.array([tau]), np.array([dead_time]),
                       np.array([tau2]))[:, 0]


def _fit_map(z: np.ndarray, y: np.ndarray, degree: int, domain: tuple[float, float]):
    polynomial = np.polynomial.Polynomial.fit(z, y, degree, domain=list(domain))
    residual = y - polynomial(z)
    return polynomial, float(residual @ residual)


def _search_lag(t, theta, y, first_tau: float | None, first_dead_time: float,
                search_degree: int, domain: tuple[float, float]) -> tuple[float, float, float]:
    """(tau, D, tau2) of the lag that fits best with a map of ``search_degree``: a grid
    around the experiment's first estimates (or over every lag the samples can show), then
    shrinking local grids, for a lag of order 1 and of order 2; the order by BIC."""
    period = float(np.median(np.diff(t)))
    span = float(t[-1] - t[0])

    def costs(taus, deads, taus2) -> np.ndarray:
        zs = lagged_many(t, theta, taus, deads, taus2)
        return np.array([_fit_map(zs[:, c], y, search_degree, domain)[1]
                         for c in range(zs.shape[1])])

    if first_tau and first_tau > 0:  # the experiment's estimates: a decade either side
        taus = first_tau * np.logspace(-1.0, 1.0, 11)
        deads = np.concatenate([[0.0], first_dead_time * np.array([0.5, 1.0, 1.5]),
                                first_tau * np.array([0.25, 0.5, 1.0])])
    else:  # a recording of anything: every lag the samples can show
        taus = np.geomspace(max(0.5 * period, 1e-9), max(span / 3.0, period), 25)
        deads = np.concatenate([[0.0], np.geomspace(period, max(span / 5.0, period), 8)])
    deads = np.unique(deads[deads <= 0.5 * span])
    best = {}
    for order, shares in ((1, (0.0,)), (2, SECOND_LAG_SHARES)):
        # order 2: tau1 + tau2 spread around the first-order tau, tau2 <= tau1
        grid = [(tau / (1.0 + share), d, share * tau / (1.0 + share))
                for tau in taus for d in deads for share in shares]
        candidates = np.array(grid)
        values = costs(*candidates.T)
        point = candidates[int(np.argmin(values))]
        step = np.array([0.5, 0.5 * max(point[0] + point[2], period), 0.5])
        for _ in range(REFINE_ROUNDS):  # a shrinking local grid in log tau, D, log tau2
            around = []
            for a_, b_, c_ in itertools.product((-1, 0, 1), repeat=3):
                if order == 1 and c_:
                    continue
                around.append((point[0] * math.exp(a_ * step[0]),
                               max(0.0, point[1] + b_ * step[1]),
                               point[2] * math.exp(c_ * step[2])))
            around = np.array(around)
            values = costs(*around.T)
            point = around[int(np.argmin(values))]
            step = step / 2.0
        best[order] = (float(values.min()), point)
    n = len(y)
    # a lag of order 1 has 2 parameters (tau, D), of order 2 three
    bics = {order: n * math.log(max(rss / n, 1e-300)) + (search_degree + 1 + 1 + order) *
            math.log(n) for order, (rss, _) in best.items()}
    order = min(bics, key=bics.get)
    if best[2][1][2] < 0.5 * period:
        order = 1  # a second lag within half a sample is none the samples can show
    tau, dead_time, tau2 = (float(v) for v in best[order][1])
    if tau < 0.05 * period:
        tau = 0.0  # faster than a sample: no lag the samples can see
    return tau, dead_time, tau2


def identify(t, theta, y, goal: str = "maximize", first_tau: float | None = None,
             first_dead_time: float = 0.0, floors: tuple[float, ...] = (),
             best_seen: float | None = None, steady: tuple[float, ...] = (),
             steady_levels: tuple[tuple[float, float, int], ...] = (),
             slow_tau: float = 0.0) -> PlantModel:
    """Fit the model to the samples; ``first_tau``/``first_dead_time`` centre the search
    (the experiment's estimates). ``floors`` are thetas where y fell past the floor or kept
    falling: the model's range ends short of them, on the side of ``best_seen``, at the last
    of the ``steady`` levels' thetas before each (a level seen to hold), never past it.
    ``steady_levels`` ((theta, mean y, samples) of the steady levels) give the optimum and
    the curvature where there is one each side of the best (``_on_local_map``).

    ``slow_tau`` > 0: the experiment saw two time scales (a fast response, then a slow
    drift with this time constant near the best level). A lag and one map cannot hold both
    (a fit over every sample takes the fast response for the lag), and the loop must be
    slow against the slow one: the lag is ``slow_tau`` behind ``first_dead_time``, and the
    map is the steady levels' (``_on_local_map`` whatever the polynomial's miss)."""
    t, theta, y = (np.asarray(a, dtype=float) for a in (t, theta, y))
    good = np.isfinite(t) & np.isfinite(theta) & np.isfinite(y)
    t, theta, y = t[good], theta[good], y[good]
    if len(t) < MIN_SAMPLES:
        raise IdentifyError(f"{len(t)} usable samples: at least {MIN_SAMPLES} are needed")
    low, high = float(theta.min()), float(theta.max())
    if not high > low:
        raise IdentifyError(f"theta never moved (always {low:g}): the map cannot be fitted")
    levels = len(np.unique(theta))
    if levels < 3:
        raise IdentifyError(f"{levels} levels of theta: at least 3 are needed to fit a map "
                            "with an optimum")
    top = min(MAX_DEGREE, levels - 1)
    period = float(np.median(np.diff(t)))
    domain = (low, high)
    search_degree = min(SEARCH_DEGREE, top)
    if slow_tau > 0.0:
        tau, dead_time, tau2 = slow_tau, first_dead_time, 0.0
    else:
        tau, dead_time, tau2 = _search_lag(t, theta, y, first_tau, first_dead_time,
                                           search_degree, domain)
    n = len(y)
    z = lagged(t, theta, tau, dead_time, tau2)
    lag_parameters = 3 if tau2 else 2
    fits = []
    for degree in range(2, top + 1):
        polynomial, rss = _fit_map(z, y, degree, domain)
        bic = n * math.log(max(rss / n, 1e-300)) + (degree + 1 + lag_parameters) * math.log(n)
        fits.append((bic, degree, polynomial, rss))
    _, degree, polynomial, rss = min(fits, key=lambda fit: fit[0])
    residual = y - polynomial(z)
    # white measurement noise from the residuals' differences (var of a difference of two
    # independent draws is 2 sigma^2): a smooth misfit of the model's lag, which the plain
    # residuals would count as noise, hardly changes from one sample to the next
    noise = float(np.std(np.diff(residual)) / math.sqrt(2.0))
    centred = residual - residual.mean()
    correlation = float(centred[1:] @ centred[:-1] / max(centred @ centred, 1e-300))
    total = float(((y - y.mean()) ** 2).sum())
    coefficients = tuple(float(c) for c in polynomial.convert().coef)
    sign = 1.0 if goal == "maximize" else -1.0
    grid = np.linspace(low, high, GRID_POINTS)
    allowed = np.ones_like(grid, dtype=bool)
    values = sign * polynomial(grid)
    for floor in floors:
        side = np.sign(best_seen - floor)
        before = [x for x in steady if np.sign(x - floor) == side]
        edge = min(before, key=lambda x: abs(x - floor)) if before else floor
        allowed &= (grid - edge) * side >= 0.0 if before else np.sign(grid - floor) == side
    best = int(np.argmax(np.where(allowed, values, -np.inf)))
    theta_best = _refined(polynomial, float(grid[best]), grid[1] - grid[0])
    theta_min, theta_max = float(grid[allowed].min()), float(grid[allowed].max())
    model = PlantModel(
        tau=tau, tau2=tau2, dead_time=dead_time, map_coefficients=coefficients, degree=degree,
        noise_std=noise, noise_correlation=correlation,
        noise_white=bool(abs(correlation) < 3.0 / math.sqrt(n)),
        fit_r2=1.0 - rss / total if total > 0 else 0.0, sample_period=period,
        theta_min=theta_min, theta_max=theta_max, goal=goal,
        theta_best=theta_best, y_best=float(polynomial(theta_best)),
        curvature=float(abs(polynomial.deriv(2)(theta_best))), samples=n)
    inside = [level for level in steady_levels if theta_min <= level[0] <= theta_max]
    local = fit_local_map(inside, noise, sign)
    if local is None:
        return model
    return _on_local_map(model, local, inside, always=slow_tau > 0.0)


def _on_local_map(model: PlantModel, local: LocalMap, levels,
                  always: bool = False) -> PlantModel:
    """The model with the local map where the polynomial misses the steady levels near the
    best by more than TOP_MISS of their relief (and that relief stands out of the noise):
    the polynomial, fitted to every sample, then bends its top to the rest of the range
    (an exponential knee, a long flat decline) and does not resolve the optimum. Elsewhere
    the polynomial stays: fitted with the lag to every sample, it places the optimum better
    than a quadratic through a few coarse levels (the local map is kept for the report).
    ``always``: the levels' map whatever the miss (a polynomial fitted to two time scales)."""
    points = np.array(local.thetas)
    relief = float(np.ptp(local.ys))
    miss = float(np.max(np.abs(model.fitted_map(points) - np.array(local.ys)))) / max(
        relief, 1e-300)
    if not always and not (miss > TOP_MISS and relief > model.noise_std):
        return dataclasses.replace(model, local_map=local, top_miss=miss)
    thetas, ys, _ = pooled_levels(levels, model.noise_std)
    c0, c1, c2 = local.coefficients
    best = int(np.argmax(model.sign * ys))
    left, right = float(thetas[best - 1]), float(thetas[best + 1])
    inner = np.linspace(left, right, TABLE_TOP_POINTS)
    inner = np.unique(np.append(inner, local.theta_best))
    outer = [(x, y) for x, y in zip(thetas, ys, strict=True) if x < left or x > right]
    table = sorted(outer + [(float(x), float(c0 + c1 * (x - local.centre) +
                                              c2 * (x - local.centre) ** 2)) for x in inner])
    return dataclasses.replace(
        model, map_table=tuple(float(v) for pair in table for v in pair),
        theta_best=local.theta_best, y_best=local.y_best,
        curvature=local.curvature if local.curvature > 0.0 else model.curvature,
        local_map=local, top_miss=miss)


def _refined(polynomial, theta: float, spacing: float) -> float:
    """The stationary point of J next to a grid optimum (Newton on J'), if there is one
    within one grid spacing; else the grid point (an optimum on a limit)."""
    first, second = polynomial.deriv(), polynomial.deriv(2)
    x = theta
    for _ in range(20):
        curvature = float(second(x))
        if curvature == 0.0:
            return theta
        x -= float(first(x)) / curvature
    return float(x) if abs(x - theta) <= spacing else theta


class NoOptimum(EscRosError, ValueError):
    """The fitted map has no optimum worth seeking inside the range (flat, or on a limit)."""


def check_optimum(model: PlantModel, floors: tuple[float, ...] = ()) -> None:
    """NoOptimum with a one-line statement when ESC has nothing to find in the range.
    ``floors``: where the experiment saw y fall past its floor or keep falling; a limit they
    set is not to be widened."""
    grid = np.linspace(model.theta_min, model.theta_max, GRID_POINTS)
    values = model.sign * model.map(grid)
    spread = float(values.max() - values.min())
    ends = {"theta_min": model.theta_min, "theta_max": model.theta_max}
    better = max(ends, key=lambda name: model.sign * model.map(ends[name]))
    if spread < FLAT_SIGMAS * model.noise_std or spread <= 1e-9 * max(abs(model.y_best), 1.0):
        raise NoOptimum(
            f"the map is flat over [{model.theta_min:g}, {model.theta_max:g}]: y varies by "
            f"{spread:.3g}, within {FLAT_SIGMAS:g} noise std ({model.noise_std:.3g}); nothing "
            f"to seek. The better end is {better} = {ends[better]:g} (y = "
            f"{float(model.map(ends[better])):.6g})")
    edge = LIMIT_SHARE * model.width
    for name, value, outward in (("theta_min", model.theta_min, -1.0),
                                 ("theta_max", model.theta_max, 1.0)):
        if abs(model.theta_best - value) <= edge and \
                model.sign * outward * float(model.slope(value)) > 0.0:
            guard = [f for f in floors if (f - value) * outward >= 0.0]
            if guard:
                raise NoOptimum(
                    f"the best point is on the limit {name} = {value:g}, the last level held "
                    f"steady before theta = {min(guard, key=lambda f: abs(f - value)):g}, "
                    "where y kept falling or fell past the floor: do not widen the range. "
                    f"Hold theta at {value:g}, or tune again with a longer max_duration so "
                    "that the levels near it are held until y stops moving")
            raise NoOptimum(
                f"the best point is on the limit {name} = {value:g} (y = {model.y_best:.6g} "
                f"and still {'rising' if model.sign > 0 else 'falling'} past it): widen the "
                f"range beyond {name} if the plant allows it, or hold theta there; ESC has "
                "no optimum to find inside [theta_min, theta_max]")
