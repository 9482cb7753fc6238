"""Validated plant configuration, loadable from the ``plant`` section of a ROS params file."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict
from typing import Any

import numpy as np

from esc_common.parameters import ConfigError, Parameter, by_name, refuse_unknown, table_dataclass
from plant_sim.objectives import (
    CurvedValleyMap,
    PolynomialObjective,
    QuadraticMap,
    TableObjective,
    example_objective,
)
from plant_sim.plants import ExamplePlant, Plant, PlantChange, StaticMapPlant

MODELS = ("example", "static_map", "quadratic", "rosenbrock")
MULTI_INPUT = ("quadratic", "rosenbrock")  # theta has one entry per entry of centre
MODES = ("lockstep", "realtime")
_SECONDS = dict(kind="float", minimum=0.0, live=False)
# The plant's parameters (esc_ros.core.parameters: one table, the checks and the ROS
# descriptors come from it). None of them changes while the plant runs.
PLANT_PARAMETERS: tuple[Parameter, ...] = (
    Parameter("model", "str", "example", "example (the Section 4 plant), static_map (y = "
              "J(z), z a first-order lag), or for several inputs quadratic or rosenbrock (a "
              "curved valley), lagged the same way", choices=MODELS, live=False, batch="shared"),
    Parameter("example", "int", 1, "objective of Section 4: 1 or 2 (ignored when polynomial "
              "is given)", minimum=1, maximum=2, live=False, batch="loop"),
    Parameter("polynomial", "floats", [], "objective J as ascending polynomial coefficients, "
              "instead of example", live=False, batch="loop"),
    Parameter("map_table", "floats", [], "static_map: J through measured points, as flat "
              "(theta, J) pairs with theta increasing, joined by monotone cubics, instead of "
              "polynomial (a map no polynomial fits)", live=False, batch="loop"),
    Parameter("dt", default=0.1, description="plant step in s: the lockstep step, or the "
              "realtime publishing period", kind="float", minimum=1e-6, live=False, batch="none"),
    Parameter("duration", default=0.0, description="seconds of plant time before the plant "
              "stops (lockstep: simulated, realtime: wall seconds since it started; 0: until "
              "stopped)", **_SECONDS, batch="none"),
    Parameter("x0", "floats", [0.0, 0.0], "initial state: (x1, x2) for example, (z) for "
              "static_map, z (1 value, or 1 per input) for quadratic and rosenbrock",
              live=False, batch="loop"),
    Parameter("centre", "floats", [0.0, 0.0], "quadratic, rosenbrock: the optimum; its length "
              "is the number of inputs", live=False, batch="loop"),
    Parameter("peak", default=0.0, description="quadratic, rosenbrock: J at the optimum",
              kind="float", live=False, batch="loop"),
    Parameter("hessian", "floats", [], "quadratic: the Hessian of J, row-major, n x n values, "
              "symmetric and definite ([]: -I)", live=False, batch="loop"),
    Parameter("valley", default=10.0, description="rosenbrock: steepness of the valley walls "
              "(larger: narrower)", kind="float", minimum=0.0, exclusive_minimum=True,
              live=False, batch="loop"),
    Parameter("lag_tau", default=0.0, description="static_map lag time constant in s (0: no "
              "lag)", **_SECONDS, batch="loop"),
    Parameter("lag_tau2", default=0.0, description="static_map, quadratic, rosenbrock: time "
              "constant in s of a second lag after the first (0: none; a lag of order 2)",
              **_SECONDS, batch="loop"),
    Parameter("dead_time", default=0.0, description="static_map, quadratic, rosenbrock: s "
              "from a theta sent to its reaching the lag (0: none)", **_SECONDS, batch="loop"),
    Parameter("noise_std", default=0.0, description="standard deviation of additive "
              "measurement noise on y", **_SECONDS, batch="loop"),
    Parameter("seed", "int", 0, "seed of the measurement noise", live=False, batch="loop"),
    Parameter("mode", "str", "lockstep", "lockstep (the plant owns /clock and waits for each "
              "theta) or realtime (wall clock)", choices=MODES, live=False, batch="none"),
    Parameter("response_timeout", default=5.0, description="lockstep: wall seconds without "
              "theta before a warning", kind="float", minimum=0.0, exclusive_minimum=True,
              live=False, batch="none"),
    Parameter("wait_for_subscribers", "int", 1, "lockstep: subscribers of y to wait for "
              "before step 0", minimum=1, live=False, batch="none"),
    Parameter("recorder", "str", "recorder", "lockstep: the recorder node whose progress "
              "(its ~/recorded) paces the plant: a step waits while that recorder has taken "
              "less than the step half a DDS history before it, so a recorder that falls "
              "behind loses nothing ('': never wait)", live=False, batch="none"),
    Parameter("progress_interval", default=0.0, description="wall seconds between progress "
              "log lines (0: none)", **_SECONDS, batch="none"),
    Parameter("publish_input", "bool", False, "also publish the model's input u on ~/u each "
              "step (one more message per step)", live=False, batch="none"),
    Parameter("start_delay", default=1.0, description="lockstep: wall seconds between finding "
              "the subscribers and step 0, so the other nodes (a recorder and the controller) "
              "discover each other too", **_SECONDS, batch="none"),
    Parameter("shift_at", "float", math.inf, "plant time in s from which the map is J(theta - "
              "shift) (inf: never)", minimum=0.0, finite=False, live=False, batch="loop"),
    Parameter("shift", default=0.0, description="how far the optimum moves at shift_at, in "
              "theta units", kind="float", live=False, per_axis=True, batch="loop"),
    Parameter("shift_offset", default=0.0, description="added to y from shift_at on (a move "
              "that comes with a rise of y)", kind="float", live=False, batch="loop"),
    Parameter("drift_rate", default=0.0, description="the optimum moves steadily by this many "
              "theta units per second", kind="float", live=False, per_axis=True, batch="loop"),
    Parameter("drift_start", default=0.0, description="plant time in s from which the drift "
              "runs", **_SECONDS, batch="loop"),
)
PLANT = by_name(PLANT_PARAMETERS)


class _PlantConfigMethods:
    """What PlantConfig does; its fields are generated from PLANT_PARAMETERS below."""

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            value = PLANT[name].check_axes(getattr(self, name))
            object.__setattr__(self, name, tuple(value) if isinstance(value, list) else value)
        self.objective()  # validates example / polynomial / centre and hessian
        n = self.inputs
        for name in ("shift", "drift_rate"):
            value = getattr(self, name)
            if isinstance(value, tuple) and len(value) != n:
                raise ConfigError(f"parameter '{name}' has {len(value)} values: the plant has "
                                 f"{n} input(s); give one value or one per input")
        for name in ("dead_time", "lag_tau2"):
            if self.model == "example" and getattr(self, name) > 0.0:
                raise ConfigError(f"parameter '{name}' = {getattr(self, name):g}: the example "
                                 "plant has none (static_map, quadratic and rosenbrock have)")
        if self.model in MULTI_INPUT and len(self.x0) not in (1, n):
            raise ConfigError(f"parameter 'x0' has {len(self.x0)} values: {self.model} with "
                             f"{n} inputs needs 1 or {n}")

    @property
    def inputs(self) -> int:
        """How many entries theta has for this plant."""
        return len(self.centre) if self.model in MULTI_INPUT else 1

    def objective(self) -> (PolynomialObjective | TableObjective | QuadraticMap |
                            CurvedValleyMap):
        if self.model == "quadratic":
            return QuadraticMap(self.centre, self.peak, self.hessian)
        if self.model == "rosenbrock":
            return CurvedValleyMap(self.centre, self.peak, self.valley)
        if self.map_table:
            if self.polynomial or self.model != "static_map":
                raise ConfigError("parameter 'map_table' is for model static_map, without "
                                 "polynomial: give one of the two")
            return TableObjective(self.map_table)
        if self.polynomial:
            return PolynomialObjective(self.polynomial, name="polynomial")
        return example_objective(self.example)

    def change(self) -> PlantChange:
        def per_input(value):
            return np.array(value) if isinstance(value, tuple) else float(value)

        return PlantChange(float(self.shift_at), per_input(self.shift),
                           float(self.shift_offset), per_input(self.drift_rate),
                           float(self.drift_start))

    def optimum(self, t: float) -> float | np.ndarray:
        """theta* at plant time t: the objective's global maximizer, moved by the change."""
        return self.objective().global_maximizer() + self.change().optimum_shift(t)

    def build(self) -> Plant:
        if self.model == "example":
            return ExamplePlant(self.objective(), tuple(self.x0), self.noise_std, self.seed,
                                self.change())
        z0 = self.x0[0] if self.x0 else 0.0
        if self.model in MULTI_INPUT:
            z0 = np.broadcast_to(np.array(self.x0, dtype=float), (self.inputs,)).copy()
        return StaticMapPlant(self.objective(), self.lag_tau, z0, self.noise_std, self.seed,
                              self.change(), self.dead_time, self.lag_tau2)

    def to_params(self) -> dict[str, Any]:
        params = asdict(self)
        for name, value in params.items():
            if isinstance(value, tuple):
                params[name] = list(value)
        return params

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> PlantConfig:
        refuse_unknown(params, PLANT_PARAMETERS, "plant")
        return cls(**params)


PlantConfig = table_dataclass("PlantConfig", PLANT_PARAMETERS, (_PlantConfigMethods,), __name__,
                              """A validated plant configuration. ``model: example`` is the
Section 4 plant with objective ``example`` (1 or 2); ``model: static_map`` is y = J(z) with lag
``lag_tau`` (behind a dead time ``dead_time``) and J from ``polynomial`` (ascending
coefficients) or from ``example``. ``duration`` 0 runs until stopped. The fields are
PLANT_PARAMETERS'.""")
