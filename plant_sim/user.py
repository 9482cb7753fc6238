"""A plant written by the user, for ``esc_ros simulate --plant MODULE:NAME``: their own model
offline, through the same loop, recording and verification as ours.

NAME is either
* a function ``f(theta, t) -> y``: a static map that may change with time (theta a float,
  or an array with several axes; t in s), or
* a class whose instances have ``step(theta, dt) -> y`` (theta held for dt s, y at the
  end) and optionally ``output() -> y`` (y before the first step; without it the first y
  is ``step(theta0, 0.0)``); made with no arguments.

y must be one finite number; anything else is refused by name, with what came back.
MODULE is imported as Python imports it, the current folder first.
"""

from __future__ import annotations

import importlib
import inspect
import math
import sys
from pathlib import Path

import numpy as np

from esc_common.errors import EscRosError
from plant_sim.plants import PlantOutput


class UserPlantError(EscRosError, ValueError):
    """The user's plant cannot be loaded or gave something that is not one finite y."""


def load_user_plant(spec: str, theta0) -> UserPlant:
    """The plant named ``MODULE:NAME``, at rest at theta0."""
    module_name, _, name = spec.partition(":")
    if not module_name or not name:
        raise UserPlantError(f"--plant {spec!r}: expected MODULE:NAME (a function f(theta, t) "
                             "or a class with step(theta, dt))")
    if str(Path.cwd()) not in sys.path:
        sys.path.insert(0, str(Path.cwd()))
    try:
        module = importlib.import_module(module_name)
    except Exception as error:  # an import runs the user's code: any error may come of it
        raise UserPlantError(f"--plant {spec!r}: cannot import module {module_name!r} "
                             f"({type(error).__name__}: {error})") from None
    target = getattr(module, name, None)
    if target is None:
        raise UserPlantError(f"--plant {spec!r}: module {module_name!r} has no {name!r}")
    if inspect.isclass(target):
        try:
            instance = target()
        except Exception as error:
            raise UserPlantError(f"--plant {spec!r}: {name}() failed ({type(error).__name__}:"
                                 f" {error})") from None
        if not callable(getattr(instance, "step", None)):
            raise UserPlantError(f"--plant {spec!r}: {name} has no step(theta, dt) method")
        return UserPlant(spec, instance, None, theta0)
    if callable(target):
        return UserPlant(spec, None, target, theta0)
    raise UserPlantError(f"--plant {spec!r}: {name} is neither a function nor a class")


class UserPlant:
    """``output()`` and ``step(theta, dt)`` as plant_sim's plants, around the user's code."""

    def __init__(self, spec: str, instance, function, theta0) -> None:
        self.spec, self._instance, self._function = spec, instance, function
        self.t = 0.0
        self._theta = theta0
        if instance is not None and callable(getattr(instance, "output", None)):
            self._y = self._checked(instance.output(), "output()")
        elif instance is not None:
            self._y = self._checked(instance.step(theta0, 0.0), "step(theta0, 0.0)")
        else:
            self._y = self._checked(function(theta0, 0.0), "f(theta0, 0.0)")

    def _checked(self, value, call: str) -> float:
        try:
            y = float(np.asarray(value, dtype=float).reshape(()))
        except (TypeError, ValueError):
            raise UserPlantError(f"--plant {self.spec!r}: {call} returned {value!r}: y must "
                                 "be one finite number") from None
        if not math.isfinite(y):
            raise UserPlantError(f"--plant {self.spec!r}: {call} returned {y!r} at t = "
                                 f"{self.t:g} s: y must be one finite number")
        return y

    def output(self) -> PlantOutput:
        return PlantOutput(self._y, self._theta)

    def step(self, theta, dt: float) -> PlantOutput:
        self.t += dt
        self._theta = theta
        if self._instance is not None:
            self._y = self._checked(self._instance.step(theta, dt), "step(theta, dt)")
        else:
            self._y = self._checked(self._function(theta, self.t), "f(theta, t)")
        return PlantOutput(self._y, theta)
