"""Every parameter declared once: type, default, allowed range or choices, live or not.

A table of ``Parameter`` entries is the one source the rest is generated from (as
ros2_controllers does with generate_parameter_library): the config dataclasses' defaults and
validation (``table_dataclass``), the rclpy ParameterDescriptors (ranges, read-only), which
parameters may change while running, which a checkpoint must match, the unknown-parameter
check and the README's parameter tables (``scripts/parameter_table.py``). The tables
themselves sit with their owners: the controller's in esc_ros/core/parameters.py, the plant's
in plant_sim/config.py, each node's with its node.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import MISSING, dataclass, field, make_dataclass
from typing import Any

from esc_common.errors import EscRosError


class ConfigError(EscRosError, ValueError):
    """A parameter is missing, of the wrong type, or out of its allowed range."""


@dataclass(frozen=True)
class Parameter:
    """One parameter. ``kind`` is float, int, bool, str, floats or strs (lists).

    ``minimum``/``maximum`` bound the value (``exclusive_*``: strictly); ``finite`` False lets
    a float be +-inf (no limit) but never NaN. ``default`` None means unset: the parameter
    has no value unless given (a required one, or one of two alternatives). ``live`` False
    means it cannot change while running. ``schemes`` lists the schemes that use it (empty:
    all), ``required_for`` those for which it must be given and > 0, ``per_axis`` that it
    takes one value or one per axis. ``batch`` says how a batch of loops (core/batch.py,
    plant_sim/batch.py) takes it: ``loop`` each loop its own value, ``shared`` one value for
    the whole batch, ``refused`` only at its default (the batch refuses it by name), ``none``
    the batch's step never reads it (converted before, or a node's setting); '' for tables
    no batch runs. Every controller and plant parameter has one, so a new parameter is
    placed by its author, not forgotten by the batch (test_batch.py).
    """

    name: str
    kind: str
    default: Any
    description: str
    minimum: float | None = None
    maximum: float | None = None
    exclusive_minimum: bool = False
    exclusive_maximum: bool = False
    finite: bool = True
    choices: tuple[str, ...] = ()
    live: bool = True
    schemes: tuple[str, ...] = ()
    required_for: tuple[str, ...] = ()
    per_axis: bool = False
    sizes: tuple[int, ...] = ()  # allowed lengths of a floats value (empty: any)
    batch: str = ""

    @property
    def allowed(self) -> str:
        """The allowed values in words (README, descriptors)."""
        if self.choices:
            return f"one of {', '.join(self.choices)}"
        if self.kind == "bool":
            return "true or false"
        if self.kind == "str":
            return "a string"
        if self.kind == "strs":
            return "a list of strings"
        return " ".join([self._number_text(), self._bounds_text()]).strip()

    @property
    def default_text(self) -> str:
        """The default as a params file would spell it ('unset' for none)."""
        value = self.default
        if value is None:
            return "unset"
        if isinstance(value, float) and math.isinf(value):
            return "inf" if value > 0 else "-inf"
        if isinstance(value, bool):
            return str(value).lower()
        if isinstance(value, str):
            return f"'{value}'" if value == "" else value
        return str(value)

    @property
    def kind_text(self) -> str:
        return f"{self.kind} or list (per axis)" if self.per_axis else self.kind

    @property
    def range_text(self) -> str:
        """Just the bounds ('> 0'), what a value of the right type and out of range breaks."""
        return self._bounds_text() or self.allowed

    def _number_text(self) -> str:
        number = {"int": "an integer", "float": "a finite number",
                  "floats": "finite numbers"}[self.kind]
        if not self.finite:
            number = "a number or +-inf (not NaN)"
        if self.kind == "floats" and self.sizes:
            number = f"{' or '.join(map(str, self.sizes))} {number}"
        return number

    def _bounds_text(self) -> str:
        bounds = []
        if self.minimum is not None:
            bounds.append(f"{'>' if self.exclusive_minimum else '>='} {self.minimum:g}")
        if self.maximum is not None:
            bounds.append(f"{'<' if self.exclusive_maximum else '<='} {self.maximum:g}")
        return " and ".join(bounds)

    def _require(self, value: Any, ok: bool, allowed: str | Callable[[], str] | None = None
                 ) -> None:
        """ConfigError unless ``ok``; the allowed text (or what makes it) is built only then:
        a check that passes costs no formatting, and a sweep checks a million values."""
        if not ok:
            text = allowed() if callable(allowed) else allowed
            require(self.name, value, ok, text or self.allowed)

    def check(self, value: Any, minimum: float | None = None, exclusive: bool = False) -> Any:
        """The value, normalized (numbers as float); ConfigError naming it and the range.

        ``minimum``/``exclusive`` tighten the lower bound for one use (a gain required > 0)."""
        if self.choices:
            self._require(value, value in self.choices)
            return value
        if self.kind == "bool":
            self._require(value, isinstance(value, bool))
            return value
        if self.kind == "str":
            self._require(value, isinstance(value, str))
            return value
        if self.kind == "strs":
            self._require(value, isinstance(value, (list, tuple)) and
                          all(isinstance(item, str) for item in value))
            return list(value)
        if self.kind == "floats":
            values = list(value) if isinstance(value, (list, tuple)) else [value]
            self._require(value, not self.sizes or len(values) in self.sizes,
                          self._number_text)
            return [self._number(value, item, minimum, exclusive) for item in values]
        if self.kind == "int":
            ok = isinstance(value, int) and not isinstance(value, bool)
            self._require(value, ok)
            self._bounds(value, float(value), minimum, exclusive)
            return value
        return self._number(value, value, minimum, exclusive)

    def check_axes(self, value: Any, minimum: float | None = None,
                   exclusive: bool = False) -> Any:
        """``check``, and for a per-axis parameter also a list: one value per axis, returned
        as a tuple (a list of one as that one value)."""
        if not (self.per_axis and isinstance(value, (list, tuple))):
            return self.check(value, minimum, exclusive)
        self._require(value, bool(value), "one number or a non-empty list of numbers")
        values = tuple(self.check(item, minimum, exclusive) for item in value)
        return values[0] if len(values) == 1 else values

    def _number(self, shown: Any, value: Any, minimum: float | None, exclusive: bool) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"parameter '{self.name}' = {shown!r} has the wrong type: must "
                              f"be {'numbers' if self.kind == 'floats' else 'a number'}")
        number = float(value)
        usable = not math.isnan(number) and (math.isfinite(number) or not self.finite)
        self._require(shown, usable,
                      "a finite number" if self.finite else "a number or +-inf (not NaN)")
        self._bounds(shown, number, minimum, exclusive)
        return number

    def _bounds(self, shown: Any, number: float, minimum: float | None, exclusive: bool) -> None:
        low, strict = self.minimum, self.exclusive_minimum
        if minimum is not None:
            low, strict = minimum, exclusive
            if not (number > low if strict else number >= low):
                raise ConfigError(out_of_range(self.name, shown,
                                               f"{'>' if strict else '>='} {low:g}"))
        ok = (low is None or (number > low if strict else number >= low)) and (
            self.maximum is None or (number < self.maximum if self.exclusive_maximum
                                     else number <= self.maximum))
        self._require(shown, ok, lambda: (f"an integer {self._bounds_text()}"
                                          if self.kind == "int" else self._bounds_text()))


def out_of_range(name: str, value: Any, allowed: str) -> str:
    """The one wording of a parameter's value outside what it allows."""
    return f"parameter '{name}' = {value!r} is out of range: must be {allowed}"


def require(name: str, value: Any, ok: bool, allowed: str) -> None:
    """ConfigError (``out_of_range``) unless ``ok``."""
    if not ok:
        raise ConfigError(out_of_range(name, value, allowed))


def closest_name(name: str, known: Iterable[str]) -> str:
    """' (did you mean 'gamma'?)' for a near miss among ``known``, else ''."""
    match = difflib.get_close_matches(name, list(known), n=1, cutoff=0.6)
    return f" (did you mean '{match[0]}'?)" if match else ""


def refuse_unknown(params: Mapping[str, Any], table: Iterable[Parameter], what: str) -> None:
    """ConfigError naming every key of ``params`` that is not in ``table``."""
    known = sorted(parameter.name for parameter in table)
    unknown = sorted(set(params) - set(known))
    if unknown:
        hints = "".join(closest_name(name, known) for name in unknown)
        raise ConfigError(f"unknown {what} parameter(s) {', '.join(unknown)}{hints}; known: "
                          f"{', '.join(known)}")


_FIELD_TYPES = {"str": str, "int": int, "float": float, "bool": bool,
                "floats": tuple[float, ...], "strs": tuple[str, ...]}


def table_dataclass(name: str, table: Iterable[Parameter], bases: tuple[type, ...],
                    module: str, doc: str,
                    default: Callable[[Parameter], Any] = lambda parameter: parameter.default,
                    extra: Iterable[tuple] = ()) -> type:
    """A frozen dataclass with a keyword field per table entry (PlantConfig, EscConfig): a
    parameter is declared once, in its table, and is a field from then on. ``default`` gives
    an entry's field default (dataclasses.MISSING: a required field; lists become tuples:
    frozen and hashable); ``extra`` adds fields as make_dataclass takes them."""
    fields = []
    for parameter in table:
        value = default(parameter)
        kind = _FIELD_TYPES[parameter.kind]
        if parameter.per_axis:
            kind = kind | tuple[float, ...]
        if value is MISSING:
            fields.append((parameter.name, kind))
        else:
            value = tuple(value) if isinstance(value, list) else value
            fields.append((parameter.name, kind, field(default=value)))
    generated = make_dataclass(name, [*fields, *extra], bases=bases, frozen=True, kw_only=True)
    generated.__module__, generated.__doc__ = module, doc
    return generated


def by_name(table: Iterable[Parameter]) -> dict[str, Parameter]:
    return {parameter.name: parameter for parameter in table}
