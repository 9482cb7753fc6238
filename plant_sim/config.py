"""Validated plant configuration, loadable from the ``plant`` section of a ROS params file."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

from plant_sim.objectives import PolynomialObjective, example_objective
from plant_sim.plants import ExamplePlant, Plant, PlantChange, StaticMapPlant

PARAMETER_DESCRIPTIONS = {
    "model": "example (the Section 4 plant) or static_map (y = J(z), z a first-order lag)",
    "example": "objective of Section 4: 1 or 2 (ignored when polynomial is given)",
    "polynomial": "objective J as ascending polynomial coefficients, instead of example",
    "dt": "plant step in s: the lockstep step, or the realtime publishing period",
    "duration": "simulated seconds before the plant stops (0: run until stopped)",
    "x0": "initial state: (x1, x2) for example, (z) for static_map",
    "lag_tau": "static_map lag time constant in s (0: no lag)",
    "noise_std": "standard deviation of additive measurement noise on y",
    "seed": "seed of the measurement noise",
    "mode": "lockstep (the plant owns /clock and waits for each theta) or realtime (wall clock)",
    "response_timeout": "lockstep: wall seconds without theta before a warning (> 0)",
    "wait_for_subscribers": "lockstep: subscribers of y to wait for before step 0 (>= 1)",
    "progress_interval": "wall seconds between progress log lines (0: none)",
    "start_delay": "lockstep: wall seconds between finding the subscribers and step 0, so the "
                   "other nodes (a recorder and the controller) discover each other too (>= 0)",
    "shift_at": "plant time in s from which the map is J(theta - shift) (inf: never)",
    "shift": "how far the optimum moves at shift_at, in theta units",
    "shift_offset": "added to y from shift_at on (a move that comes with a rise of y)",
    "drift_rate": "the optimum moves steadily by this many theta units per second",
    "drift_start": "plant time in s from which the drift runs (>= 0)",
}
MODELS = ("example", "static_map")
MODES = ("lockstep", "realtime")


def _number(name: str, value: Any, allowed: str, ok) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"parameter '{name}' = {value!r} is out of range: must be {allowed}")
    if not ok(float(value)):
        raise ValueError(f"parameter '{name}' = {value!r} is out of range: must be {allowed}")
    return float(value)


@dataclass(frozen=True)
class PlantConfig:
    """``model: example`` is the Section 4 plant with objective ``example`` (1 or 2);
    ``model: static_map`` is y = J(z) with lag ``lag_tau`` and J from ``polynomial`` (ascending
    coefficients) or from ``example``. ``duration`` 0 runs until stopped."""

    model: str = "example"
    example: int = 1
    polynomial: tuple[float, ...] = ()
    dt: float = 0.1
    duration: float = 0.0
    x0: tuple[float, ...] = (0.0, 0.0)
    lag_tau: float = 0.0
    noise_std: float = 0.0
    seed: int = 0
    mode: str = "lockstep"
    response_timeout: float = 5.0
    wait_for_subscribers: int = 1
    progress_interval: float = 0.0
    start_delay: float = 1.0
    shift_at: float = math.inf
    shift: float = 0.0
    shift_offset: float = 0.0
    drift_rate: float = 0.0
    drift_start: float = 0.0

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ValueError(f"parameter 'model' = {self.model!r}: must be one of {MODELS}")
        if self.mode not in MODES:
            raise ValueError(f"parameter 'mode' = {self.mode!r}: must be one of {MODES}")
        _number("dt", self.dt, "finite and >= 1e-6 s", lambda v: v >= 1e-6)
        _number("duration", self.duration, "finite and >= 0 s (0: no end)", lambda v: v >= 0)
        _number("lag_tau", self.lag_tau, "finite and >= 0 s", lambda v: v >= 0)
        _number("noise_std", self.noise_std, "finite and >= 0", lambda v: v >= 0)
        _number("response_timeout", self.response_timeout, "finite and > 0 s", lambda v: v > 0)
        _number("progress_interval", self.progress_interval, "finite and >= 0 s",
                lambda v: v >= 0)
        _number("start_delay", self.start_delay, "finite and >= 0 s", lambda v: v >= 0)
        if not (isinstance(self.shift_at, (int, float)) and not isinstance(self.shift_at, bool)
                and self.shift_at >= 0):
            raise ValueError(f"parameter 'shift_at' = {self.shift_at!r} is out of range: must "
                             "be >= 0 s (inf: never)")
        for name in ("shift", "shift_offset", "drift_rate"):
            _number(name, getattr(self, name), "a finite number", lambda v: True)
        _number("drift_start", self.drift_start, "finite and >= 0 s", lambda v: v >= 0)
        if not isinstance(self.wait_for_subscribers, int) or self.wait_for_subscribers < 1:
            raise ValueError(
                f"parameter 'wait_for_subscribers' = {self.wait_for_subscribers!r} is out of "
                "range: must be an integer >= 1"
            )
        object.__setattr__(self, "x0", tuple(float(v) for v in self.x0))
        object.__setattr__(self, "polynomial", tuple(float(v) for v in self.polynomial))
        self.objective()  # validates example / polynomial

    def objective(self) -> PolynomialObjective:
        if self.polynomial:
            return PolynomialObjective(self.polynomial, name="polynomial")
        return example_objective(self.example)

    def change(self) -> PlantChange:
        return PlantChange(float(self.shift_at), float(self.shift), float(self.shift_offset),
                           float(self.drift_rate), float(self.drift_start))

    def optimum(self, t: float) -> float:
        """theta* at plant time t: the objective's global maximizer, moved by the change."""
        return self.objective().global_maximizer() + self.change().optimum_shift(t)

    def build(self) -> Plant:
        if self.model == "example":
            return ExamplePlant(self.objective(), tuple(self.x0), self.noise_std, self.seed,
                                self.change())
        z0 = self.x0[0] if self.x0 else 0.0
        return StaticMapPlant(self.objective(), self.lag_tau, z0, self.noise_std, self.seed,
                              self.change())

    def to_params(self) -> dict[str, Any]:
        params = asdict(self)
        params["x0"], params["polynomial"] = list(self.x0), list(self.polynomial)
        return params

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> PlantConfig:
        unknown = sorted(set(params) - set(cls.__dataclass_fields__))
        if unknown:
            raise ValueError(
                f"unknown plant parameter(s) {', '.join(unknown)}; known: "
                f"{', '.join(sorted(cls.__dataclass_fields__))}"
            )
        return cls(**params)
