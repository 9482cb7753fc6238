"""Verify a design offline on the fitted model, refine its gains, and predict what it does.

The designed controller runs on the fitted Hammerstein model (plant_sim's static_map with the
fitted polynomial, lag and dead time, and the measured noise) in one batch (core/batch.py,
the sweep's ``run_chunk``) over ``SEEDS`` noise seeds and the model's uncertainty:

* the start off by START_OFFSET of the range to either side (the model's optimum is wrong),
  and by FAR_OFFSET (a search across much of the range, as after a large move);
* the lag and dead time x0.5 and x2, the curvature x0.5 and x2 (the map scaled about its
  optimum), each started off to one side;
* the optimum moved by MOVE of the range, either way, half-way through (the search must
  start again and find it).

The score of a design is the 95th percentile time to 1 % (``t_1_theta``: from which theta, what
the plant gets, dither included, stays within 1 % of theta*; after a move, counted from the
move; inf for a run that never gets there) of the plant as identified: started off either
way, and with its optimum moved. Theta, not theta_hat: a search whose estimate is there but
whose dither still swings the plant has not delivered the optimum yet. The
lag and curvature variants are the uncertainty the design must survive: no run of any
variant may diverge or park on a limit, and at most NEVER_SHARE of them may end outside 5 %
(MARGIN x 1 % for the plant as identified: the real plant's noise is another draw). ``refine``
searches the gains around the rules' values and keeps the best design.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from esc_ros.core import EscConfig
from esc_ros.offline.loop import run_batch, step_times
from esc_ros.sweep.outcome import LOSS_BAND
from esc_ros.sweep.runner import run_chunk
from esc_ros.tuning.design import MOVE, Design
from esc_ros.tuning.identify import PlantModel

SEEDS = 32
SCORE = "t_1_theta"  # the outcome metric the score is the 95th percentile of
OUTPUT_SCORE = "t_loss_y"  # the same where the design aims for the output (Design.aim)
START_OFFSET = 0.1
FAR_OFFSET = 0.3
RUN_RATES = 25.0  # half a run: this many 1 / r (convergence time constants)
# where the design aims for the output (a flat top) the map's sides pull theta_hat more
# weakly than the quadratic at the top that r is computed from: half a run is longer
OUTPUT_RUN_FACTOR = 3.0
STEPS_PER_PERIOD = 32
NEVER_SHARE = 0.02  # of a design's runs may end outside their band (the noise's tail)
MARGIN = 0.8  # the plant as identified ends within this share of the 1 % band
RATE_FACTORS = (0.5, 2.0, 4.0)
DECAY_FACTORS = (0.5, 2.0, 4.0)
A0_FACTORS = (0.5, 1.5, 2.0)
OMEGA_FACTORS = (0.6, 1.5)


@dataclass(frozen=True)
class Variant:
    name: str
    start: float  # theta_hat0 offset, in shares of the range
    lag: float = 1.0  # factor on tau and D
    curvature: float = 1.0  # factor on J - J(theta*)
    move: float = 0.0  # optimum moved half-way, in shares of the range

    @property
    def scored(self) -> bool:
        """The plant as identified (started off, or with its optimum moved): what the
        score is made of; the lag and curvature variants only have to stay safe."""
        return self.lag == 1.0 and self.curvature == 1.0


VARIANTS = (
    Variant("nominal, started below", -START_OFFSET),
    Variant("nominal, started above", START_OFFSET),
    Variant("started far below", -FAR_OFFSET),
    Variant("started far above", FAR_OFFSET),
    Variant("lag x0.5", -START_OFFSET, lag=0.5),
    Variant("lag x2", START_OFFSET, lag=2.0),
    Variant("curvature x0.5", -START_OFFSET, curvature=0.5),
    Variant("curvature x2", START_OFFSET, curvature=2.0),
    Variant("optimum moved up", 0.0, move=MOVE),
    Variant("optimum moved down", 0.0, move=-MOVE),
)


@dataclass
class Prediction:
    """Per variant the rows of its runs (``move_at``: when the moved variants' optimum
    moved)."""

    rows: dict[str, list[dict]]
    duration: float
    move_at: float
    aim: str = "theta"  # Design.aim: what the score counts

    @property
    def metric(self) -> str:
        """The outcome the score is made of: theta within 1 %, or the loss of y within
        LOSS_BAND (a flat top)."""
        return SCORE if self.aim == "theta" else OUTPUT_SCORE

    def _runs(self, name: str):
        scored = {v.name for v in VARIANTS if v.scored}
        for variant, rows in self.rows.items():
            group = "scored" if variant in scored else "robustness"
            if name in ("all", variant, group):
                yield from ((variant, row) for row in rows)

    @property
    def failures(self) -> int:
        """Runs that diverged or parked on a limit (any variant)."""
        return sum(1 for _, row in self._runs("all") if row["diverged"] or row["parked"])

    def never(self, name: str = "all", metric: str = "t_1") -> int:
        """Runs that never came within the metric's band to stay."""
        return sum(1 for _, row in self._runs(name) if row[metric] is None)

    @property
    def misses(self) -> int:
        """Runs beyond NEVER_SHARE of their group that end outside MARGIN x 1 % of theta*
        (the plant as identified: a margin for the real plant's noise) or never stay within
        5 % (the lag and curvature variants)."""
        total = 0
        for name, band in (("scored", MARGIN * 0.01), ("robustness", 0.05)):
            runs = [row for _, row in self._runs(name)]
            if self.aim == "theta" or name == "robustness":
                outside = sum(1 for row in runs if not row["error_final"] <= band)
            else:  # the output: the loss of y is not within its band at the end
                outside = sum(1 for row in runs if row[OUTPUT_SCORE] is None)
            total += max(0, outside - int(NEVER_SHARE * len(runs)))
        return total

    @property
    def score(self) -> float:
        """The 95th percentile time for theta to stay within 1 % of the plant as identified
        (s), or for the loss of y within its band where the design aims for the output."""
        return self.percentiles("scored", self.metric)[1]

    @property
    def rank(self) -> tuple[int, bool, int, float]:
        """Lower is better: divergences and parkings, then whether the score is inf (a design
        whose own verification never holds the band is refused, pipeline.refusal: one that
        does is preferred to it whatever its misses), then misses, then the score."""
        return self.failures, math.isinf(self.score), self.misses, self.score

    def percentiles(self, name: str, metric: str) -> tuple[float, float]:
        """(median, 95th percentile) of a time over the runs of a variant, of ``scored`` or
        ``robustness`` ones, or of ``all`` (after a move counted from it; inf for a run that
        never got there)."""
        values = [self._time(variant, row, metric) for variant, row in self._runs(name)]
        # no interpolation: a run that never got there is inf, and inf - inf is NaN
        return tuple(float(np.percentile(values, q, method="inverted_cdf")) for q in (50, 95))

    def _time(self, variant: str, row: dict, metric: str) -> float:
        value = row[metric]
        if value is None:
            return math.inf
        return value - self.move_at if "moved" in variant else value

    def steady_loss(self) -> float:
        """The mean loss of y over the runs' last 10 % (settled), of the unmoved variants."""
        return float(np.mean([row["loss_y"] for variant, rows in self.rows.items()
                              if "moved" not in variant for row in rows]))


def run_length(design: Design, model: PlantModel) -> float:
    """Half a run is RUN_RATES convergence time constants (OUTPUT_RUN_FACTOR times that for
    a flat top), and at least 50 samples."""
    rates = RUN_RATES * (OUTPUT_RUN_FACTOR if design.aim == "output" else 1.0)
    return max(rates / design.rate, 50 * model.sample_period)


def simulation_step(design: Design, model: PlantModel) -> float:
    """The runs' dt: the plant's sample period, or coarser down to STEPS_PER_PERIOD steps a
    dither period (the schemes' steps are exact for any dt, and the noise is scaled to keep
    its density, so a slow plant's runs cost what a fast one's do)."""
    period = 2.0 * math.pi / float(design.get("omega"))
    return max(model.sample_period, period / STEPS_PER_PERIOD)


def _moved_map(model: PlantModel, shift: float) -> bool:
    """Whether the map moved by ``shift`` still has its optimum inside the range at
    theta* + shift (a polynomial may rise past the range it was fitted over)."""
    target = model.theta_best + shift
    if not model.theta_min < target < model.theta_max:
        return False
    grid = np.linspace(model.theta_min, model.theta_max, 801)
    best = grid[np.argmax(model.sign * model.map(grid - shift))]
    return abs(best - target) <= 2.0 * (grid[1] - grid[0])


def plant_params(model: PlantModel, variant: Variant, start: float, seed: int,
                 duration: float, dt: float) -> dict:
    """The plant of one run: the model changed as ``variant`` says, at rest at ``start``,
    sampled every dt with the measured noise density."""
    if model.map_table:  # the curvature scaled about y*: J* + c (J - J*)
        pairs = np.array(model.map_table).reshape(-1, 2)
        pairs[:, 1] = model.y_best + variant.curvature * (pairs[:, 1] - model.y_best)
        shape = {"map_table": pairs.ravel().tolist()}
    else:
        coefficients = np.array(model.map_coefficients) * variant.curvature
        coefficients[0] += (1.0 - variant.curvature) * model.y_best
        shape = {"polynomial": coefficients.tolist()}
    params = {"model": "static_map", **shape,
              "lag_tau": model.tau * variant.lag, "lag_tau2": model.tau2 * variant.lag,
              "dead_time": model.dead_time * variant.lag,
              "noise_std": model.noise_std * math.sqrt(model.sample_period / dt),
              "seed": seed, "x0": [start], "dt": dt, "duration": duration}
    if variant.move:
        params.update(shift_at=duration / 2.0, shift=variant.move * model.width)
    return params


def _start(model: PlantModel, variant: Variant, a0: float) -> float:
    low, high = model.theta_min + a0, model.theta_max - a0  # the dither inside the range
    return float(min(max(model.theta_best + variant.start * model.width, min(low, high)),
                     max(low, high)))


def predict(candidates: list[dict], design: Design, model: PlantModel,
            seeds: int = SEEDS) -> list[Prediction]:
    """Every candidate design x variant x seed in one batch (one step of the array core
    costs about as much for thousands of loops as for hundreds)."""
    half = run_length(design, model)
    duration = 2.0 * half
    dt = simulation_step(design, model)
    variants = [v for v in VARIANTS if not v.move or _moved_map(model, v.move * model.width)]
    entries, keys = [], []
    for number, params in enumerate(candidates):
        for variant in variants:
            start = _start(model, variant, float(params["a0"]))
            controller = {**params, "theta_hat0": start}
            for seed in range(seeds):
                entries.append((len(entries), controller,
                                plant_params(model, variant, start, seed, duration, dt)))
                keys.append((number, variant.name))
    rows: list[dict[str, list[dict]]] = [{v.name: [] for v in variants} for _ in candidates]
    for (number, name), row in zip(keys, run_chunk(entries), strict=True):
        rows[number][name].append(row)
    return [Prediction(candidate_rows, duration, half, design.aim) for candidate_rows in rows]


def _scaled(params: dict, **factors: float) -> dict:
    scaled = dict(params)
    for name, factor in factors.items():
        if name in scaled:
            scaled[name] = scaled[name] * factor
    return scaled


def _stages(rules: dict, omega_cap: float = math.inf) -> list[list[tuple[str, dict]]]:
    """The refinement's stages: (description, factors) of each candidate; a stage's
    factors apply to the best design of the stages before it. No dither faster than
    ``omega_cap`` (the plant was not seen to follow it)."""
    first = [(f"rate x{rate:g}, a0 x{a0:g}", {"k": rate / a0, "decay_rate": rate, "a0": a0,
                                             "gamma": 1.0 / a0, "settle_amplitude": a0})
             for a0 in (1.0, *A0_FACTORS) for rate in (1.0, *RATE_FACTORS)]
    decay = [(f"decay x{factor:g}{', no hold' if not hold else ''}",
              {"decay_rate": factor, "gamma": 1.0 if hold else 0.0})
             for factor in (1.0, *DECAY_FACTORS) for hold in (True, False)][1:]
    frequency = [(f"omega x{factor:g}", {"omega": factor, "omega_h": factor,
                                         "omega_l": factor, "level_window": 1.0 / factor})
                 for factor in OMEGA_FACTORS if rules["omega"] * factor <= omega_cap]
    return [first, decay, frequency]


def refine(design: Design, model: PlantModel, progress: Callable[[str], None] = print,
           seeds: int = SEEDS, omega_cap: float = math.inf) -> tuple[dict, Prediction]:
    """The rules' design and its neighbours, in stages (``_stages``): the rate (k with
    decay_rate) x a0 (k and gamma scaled back, so the rate and the hold stay the rules'),
    then the decay rate with and without the hold, then the dither frequency; each stage's
    candidates in one batch. The best ``Prediction.rank`` wins, the rules' design on a tie."""
    rules = design.params()
    EscConfig.from_params(rules)  # the rules' values are valid parameters
    best_params, best, best_name = rules, None, "rules' design"
    for stage in _stages(rules, omega_cap):
        candidates = [_scaled(best_params, **factors) for _, factors in stage]
        if best is None:
            names = [best_name if not i else name for i, (name, _) in enumerate(stage)]
        else:
            names = [f"{best_name}, {name}" for name, _ in stage]
        predictions = predict(candidates, design, model, seeds)
        for name, prediction in zip(names, predictions, strict=True):
            progress(f"{name}: {_summary(prediction)}")
        for name, params, prediction in zip(names, candidates, predictions, strict=True):
            if best is None or prediction.rank < best.rank:
                best_params, best, best_name = params, prediction, name
    return best_params, best


def _summary(prediction: Prediction) -> str:
    metric = prediction.metric
    median, p95 = prediction.percentiles("scored", metric)
    goal = "theta within 1 %" if metric == SCORE else \
        f"the loss of y within {100 * LOSS_BAND:g} % of y*"
    text = f"{goal} after: median {median:.3g} s, 95th percentile {p95:.3g} s"
    never = prediction.never("scored", metric)
    if never:
        text += f", {never} never within {'1 %' if metric == SCORE else 'it'}"
    robust = prediction.never("robustness", "t_5" if metric == SCORE else metric)
    if robust:
        text += (f", {robust} with a wrong lag or curvature never within "
                 f"{'5 %' if metric == SCORE else 'it'}")
    if prediction.failures:
        text += f", {prediction.failures} diverged or parked"
    return text


def theta_hat_band(design_params: dict, design: Design, model: PlantModel, duration: float,
                   seeds: int = SEEDS, points: int = 200) -> dict[str, np.ndarray]:
    """theta_hat(t) over seeds for the nominal model started below: the 5 / 50 / 95 %
    quantiles at ``points`` times (the report's convergence band)."""
    from esc_ros.core.batch import BatchEsc
    from plant_sim.batch import BatchPlant
    from plant_sim.config import PlantConfig

    variant = VARIANTS[0]
    start = _start(model, variant, float(design_params["a0"]))
    controller = {**design_params, "theta_hat0": start}
    configs = [EscConfig.from_params(controller)] * seeds
    dt = simulation_step(design, model)
    plants = [PlantConfig.from_params(plant_params(model, variant, start, seed, duration, dt))
              for seed in range(seeds)]
    batch = BatchEsc(configs)
    plant = BatchPlant(plants, [config.sign for config in configs])
    times_ns = list(step_times(dt, duration))
    every = max(1, len(times_ns) // points)
    kept_t, kept = [], []

    def keep(k: int, t: float, _y) -> None:
        if k % every == 0:
            kept_t.append(t)
            kept.append(np.percentile(batch.theta_hat[:, 0], [5.0, 50.0, 95.0]))

    with np.errstate(all="ignore"):
        run_batch(batch, plant, iter(times_ns), keep)
    quantiles = np.array(kept)
    return {"t": np.array(kept_t), "low": quantiles[:, 0], "median": quantiles[:, 1],
            "high": quantiles[:, 2]}
