"""The sweep spec (YAML) and the runs it stands for.

    base: esc_ros/config/example1_scheme2.yaml   # a params file with plant and controller
    duration: 2000          # s (default: the base file's)
    dt: 0.1                 # s (default: the base file's)
    set:                    # fixed overrides, node.parameter: value
      plant.noise_std: 0.05
    grid:                   # every combination
      controller.gamma: [4.0, 8.0, 16.0]
    random:                 # n draws, each range [low, high] or [low, high, log]
      n: 100
      seed: 1
      ranges: {controller.k_prime: [5.0, 30.0, log]}
    seeds: 128              # plant.seed = 0 .. seeds-1 for every point

A point is one combination of the grid (and one random draw, with both: every grid point
with every draw); a run is a point with one seed. Runs are numbered point by point, seeds
innermost. Every value is checked by the parameter tables before anything runs.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import random
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from esc_common.errors import EscRosError
from esc_common.parameters import closest_name
from esc_ros.core import ConfigError, EscConfig
from esc_ros.core.parameters import CONTROLLER_PARAMETERS
from esc_ros.params import existing_or_shipped, node_params
from plant_sim.config import PLANT_PARAMETERS, PlantConfig

KEYS = ("base", "duration", "dt", "set", "grid", "random", "seeds")
NODES = {"controller": {p.name for p in CONTROLLER_PARAMETERS},
         "plant": {p.name for p in PLANT_PARAMETERS}}
MAX_RUNS = 100_000  # more only with --yes


class SpecError(EscRosError, ValueError):
    """The spec is not usable; the message names the entry and what is allowed."""


@dataclass(frozen=True)
class Run:
    index: int
    point: int
    values: dict[str, Any]  # every swept and set name as written, and plant.seed


@dataclass
class Spec:
    path: Path
    base: Path
    duration: float
    dt: float
    set: dict[str, Any]
    grid: dict[str, list]
    random_ranges: dict[str, tuple[float, float, bool]]
    random_n: int
    random_seed: int
    seeds: int
    document: dict = field(repr=False, default_factory=dict)
    base_sections: dict = field(repr=False, default_factory=dict)  # node: base parameters

    @property
    def swept(self) -> list[str]:
        """The names that vary from point to point, in the spec's order."""
        return [*self.grid, *self.random_ranges]

    @property
    def columns(self) -> list[str]:
        """The parameter columns of a row: swept, then set, then the seed."""
        return [*self.swept, *(name for name in self.set if name not in self.swept),
                "plant.seed"]

    def points(self) -> list[dict[str, Any]]:
        grid = [dict(zip(self.grid, combination, strict=True))
                for combination in itertools.product(*self.grid.values())]
        draws = self._draws() if self.random_n else [{}]
        return [{**g, **d} for g in grid for d in draws]

    def _draws(self) -> list[dict[str, float]]:
        generator = random.Random(self.random_seed)
        draws = []
        for _ in range(self.random_n):
            draw = {}
            for name, (low, high, log) in self.random_ranges.items():
                u = generator.random()
                draw[name] = math.exp(math.log(low) + u * (math.log(high) - math.log(low))) \
                    if log else low + u * (high - low)
            draws.append(draw)
        return draws

    def runs(self) -> list[Run]:
        runs = []
        for point, values in enumerate(self.points()):
            for seed in range(self.seeds):
                runs.append(Run(len(runs), point, {**self.set, **values, "plant.seed": seed}))
        return runs

    def params(self, run: Run) -> tuple[dict, dict]:
        """(controller, plant) parameters of a run: the base file with the run's values."""
        controller = dict(self.base_sections["controller"])
        plant = {**self.base_sections["plant"], "duration": self.duration, "dt": self.dt}
        sections = {"controller": controller, "plant": plant}
        for name, value in run.values.items():
            node, parameter = name.split(".", 1)
            sections[node][parameter] = value
        return controller, plant

    def configs(self, run: Run) -> tuple[EscConfig, PlantConfig]:
        controller, plant = self.params(run)
        try:
            config = EscConfig.from_params(controller)
            if config.probe_tracking:  # core/batch.py has no tracking
                raise ValueError("parameter 'controller.probe_tracking' = true: a sweep runs "
                                 "on the batch core, which does not track; sweep without it, "
                                 "or run it alone (esc_ros simulate)")
            return config, PlantConfig.from_params(plant)
        except (ConfigError, ValueError, TypeError) as error:
            raise SpecError(f"{self.path}: run {run.index} ({_describe(run.values)}): "
                            f"{error}") from None

    def digest(self) -> str:
        """Identifies what the rows mean: the spec and the base file's contents."""
        text = json.dumps(self.document, sort_keys=True, default=str) + self.base.read_text()
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def _describe(values: dict[str, Any]) -> str:
    return ", ".join(f"{name} = {value!r}" for name, value in values.items())


def _base_path(text: Any, spec_path: Path) -> Path:
    if not isinstance(text, str) or not text:
        raise SpecError(f"{spec_path}: 'base' must name a params file with plant and "
                        "controller sections")
    path = Path(text)
    if not path.is_absolute() and (spec_path.parent / path).is_file():
        return spec_path.parent / path
    found = existing_or_shipped(path)
    if found is None:
        raise SpecError(f"{spec_path}: base = {text!r}: no such file")
    return found


def _name(name: Any, where: str) -> str:
    """``node.parameter`` of a known parameter; SpecError with the closest name otherwise."""
    node, _, parameter = str(name).partition(".")
    if node not in NODES or not parameter:
        raise SpecError(f"{where}: {name!r} must be controller.NAME or plant.NAME")
    if parameter not in NODES[node]:
        hint = closest_name(parameter, NODES[node])
        raise SpecError(f"{where}: unknown {node} parameter {parameter!r}{hint}")
    if name == "plant.seed":
        raise SpecError(f"{where}: plant.seed is set by 'seeds' (0 .. seeds-1)")
    return name


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise SpecError(f"{where}: {value!r} must be a finite number")
    return float(value)


def load_spec(path: str | Path, max_runs: int | None = MAX_RUNS) -> tuple[Spec, list[Run]]:
    """The spec and its runs, every run's configuration checked; SpecError names what is
    wrong. ``max_runs`` None: no limit (``--yes``)."""
    path = existing_or_shipped(Path(path), "sweeps") or Path(path)
    try:
        document = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as error:
        raise SpecError(f"{path}: cannot be read ({error})") from None
    if not isinstance(document, dict):
        raise SpecError(f"{path}: expected a mapping with {', '.join(KEYS)}")
    for key in document:
        if key not in KEYS:
            raise SpecError(f"{path}: unknown entry {key!r}{closest_name(str(key), KEYS)}; "
                            f"known: {', '.join(KEYS)}")
    base = _base_path(document.get("base"), path)
    plant = node_params(base, "plant")
    duration = _number(document.get("duration", plant.get("duration", 0.0)), f"{path}: duration")
    dt = _number(document.get("dt", plant.get("dt", 0.1)), f"{path}: dt")
    if duration <= 0 or dt <= 0 or dt > duration:
        raise SpecError(f"{path}: duration = {duration:g} and dt = {dt:g} must be > 0 with "
                        "dt <= duration")
    set_values = {_name(name, f"{path}: set"): value
                  for name, value in (document.get("set") or {}).items()}
    grid = {}
    for name, values in (document.get("grid") or {}).items():
        _name(name, f"{path}: grid")
        if not isinstance(values, list) or not values:
            raise SpecError(f"{path}: grid {name}: give a non-empty list of values")
        grid[name] = values
    ranges, n, seed = _random(document.get("random"), path)
    seeds = document.get("seeds", 1)
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise SpecError(f"{path}: seeds = {seeds!r} must be an integer >= 1")
    both = sorted(set(grid) & set(ranges))
    if both:
        raise SpecError(f"{path}: {', '.join(both)} both in grid and in random")
    spec = Spec(path, base, duration, dt, set_values, grid, ranges, n, seed, seeds, document,
                {"controller": node_params(base, "controller"), "plant": plant})
    points = len(spec.points())
    total = points * seeds
    if max_runs is not None and total > max_runs:
        raise SpecError(f"{path}: {total} runs ({points} points x {seeds} seeds) is more than "
                        f"{max_runs}: give --yes to run them")
    runs = spec.runs()
    for run in runs[::seeds]:  # every point once; the seed cannot make a value invalid
        spec.configs(run)
    return spec, runs


def _random(section: Any, path: Path) -> tuple[dict, int, int]:
    if not section:
        return {}, 0, 0
    where = f"{path}: random"
    if not isinstance(section, dict) or set(section) - {"n", "seed", "ranges"}:
        raise SpecError(f"{where}: expected n, seed and ranges")
    n = section.get("n")
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise SpecError(f"{where}: n = {n!r} must be an integer >= 1")
    seed = section.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise SpecError(f"{where}: seed = {seed!r} must be an integer")
    ranges = {}
    for name, entry in (section.get("ranges") or {}).items():
        _name(name, f"{where} ranges")
        if not isinstance(entry, list) or len(entry) not in (2, 3) or \
                (len(entry) == 3 and entry[2] not in ("log", "linear")):
            raise SpecError(f"{where} ranges {name}: expected [low, high] or [low, high, log]")
        low, high = (_number(v, f"{where} ranges {name}") for v in entry[:2])
        log = len(entry) == 3 and entry[2] == "log"
        if low > high:
            raise SpecError(f"{where} ranges {name}: low = {low:g} > high = {high:g}")
        if log and low <= 0:
            raise SpecError(f"{where} ranges {name}: a log range needs low > 0 (low = {low:g})")
        ranges[name] = (low, high, log)
    if not ranges:
        raise SpecError(f"{where}: ranges is empty")
    return ranges, n, seed
