"""Validated controller configuration: the one place where defaults and ranges live.

Users give either the paper's normalized parameters (Section 3),
    w_h = w delta w'_H,  w_l = w delta w'_L,  k = w delta K',  lambda_i = w delta eps lambda'_i,
or the raw gains (``k``, ``omega_h``, ``omega_l``, ``decay_rate``) directly; mixing both for the
same gain is refused. For Tan et al. 2009 the paper's Remark fixes the gains to
theta_hat' = w delta y sin(w t) and a' = -w delta eps g(a), i.e. K' = lambda' = 1.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import MISSING, asdict, dataclass, field
from typing import Any

from esc_common.parameters import ConfigError, refuse_unknown, require, table_dataclass
from esc_ros.core.axes import check_frequencies
from esc_ros.core.parameters import (
    CONTROLLER,
    CONTROLLER_PARAMETERS,
    FILTERED,
    FIXED_WHILE_RUNNING,
    SCHEMES,
)

# The raw gain each normalized one stands for (Section 3).
RAW_FOR_NORMALIZED = {"k_prime": "k", "omega_h_prime": "omega_h",
                      "omega_l_prime": "omega_l", "lambda_prime": "decay_rate"}
NORMALIZED_GAINS = ("delta", "epsilon", *RAW_FOR_NORMALIZED)
KALMAN_FIELDS = {"kalman_q": "q", "kalman_r": "r", "kalman_p0": "p0"}
PER_AXIS = tuple(p.name for p in CONTROLLER_PARAMETERS if p.per_axis)


DOC = """Raw-gain configuration of one ESC scheme; see ``from_params`` for the normalized form.

Defaults and ranges come from the parameter table (parameters.py). ``k`` is the
theta_hat integrator gain (Tan: w delta), ``decay_rate`` is lambda_i of eqs. (12)/(13)
(Tan: w delta eps; unused by classical, whose amplitude is constant a0). ``decay_shape``
selects g(a): ``linear`` g(a) = a (the paper's choice) or ``power`` g(a) =
a**decay_exponent with exponent >= 1 (locally Lipschitz, zero at zero).

The supervisor parameters (``settle_amplitude`` ... ``probe_threshold``, see
supervisor.py) are all off at their defaults, which is the paper's law unchanged.

Several parameters at once (axes.py): the per-axis parameters (``omega``, ``a0``,
``theta_hat0``, ``xi0``, ``k``, ``theta_min``, ``theta_max``, ``slew_rate``) take one value
for every axis or a list, one per axis; the lists give the number of axes ``axes`` and
must agree. With one axis every one of them is a float, as it always was; with several,
a tuple of floats of that length. ``decay_coupling`` chooses the gradient measure of the
amplitude law for several axes (see filtered.py).

The fields are CONTROLLER_PARAMETERS' but the normalized gains (``from_params`` turns
them into raw ones) and the Kalman entries (``kalman``: a KalmanConfig).
"""


def _default(name: str) -> Any:
    return CONTROLLER[name].default


@dataclass(frozen=True)
class KalmanConfig:
    """Scheme-1 gradient estimator (eq. 5). ``q`` and ``r`` are continuous-time densities."""

    q: tuple[float, float, float] = tuple(_default("kalman_q"))
    r: float = _default("kalman_r")
    p0: float = _default("kalman_p0")

    def __post_init__(self) -> None:
        q = CONTROLLER["kalman_q"].check(self.q)
        object.__setattr__(self, "q", tuple(q * 3 if len(q) == 1 else q))
        object.__setattr__(self, "r", CONTROLLER["kalman_r"].check(self.r))
        object.__setattr__(self, "p0", CONTROLLER["kalman_p0"].check(self.p0))


class _EscConfigMethods:
    """What EscConfig does; its fields are generated from CONTROLLER_PARAMETERS below."""

    def __post_init__(self) -> None:
        CONTROLLER["scheme"].check(self.scheme)
        for name in self.__dataclass_fields__:
            if name == "kalman":
                continue
            parameter = CONTROLLER[name]
            required = self.scheme in parameter.required_for  # this scheme's gains are > 0
            value = parameter.check_axes(getattr(self, name), 0.0 if required else None,
                                         required)
            object.__setattr__(self, name, tuple(value) if isinstance(value, list) else value)
        self._broadcast_axes()
        for low, high in zip(self.per_axis("theta_min"), self.per_axis("theta_max"),
                             strict=True):
            if high <= low:
                raise ConfigError(f"parameter 'theta_max' = {self.theta_max!r} is out of "
                                  f"range: must be > theta_min = {self.theta_min!r}")
        if self.axes > 1:
            try:
                check_frequencies(self.omega, self.omega_l if self.scheme in FILTERED
                                  else None)
            except ValueError as error:
                raise ConfigError(str(error)) from None
        self._check_supervisor()
        if not isinstance(self.kalman, KalmanConfig):
            raise ConfigError(f"parameter 'kalman' = {self.kalman!r}: must be a KalmanConfig")

    def _broadcast_axes(self) -> None:
        """Every per-axis parameter as a tuple of ``axes`` values when there are several."""
        lengths = {name: len(value) for name in PER_AXIS
                   if isinstance(value := getattr(self, name), tuple)}
        if self.axis_names:
            lengths["axis_names"] = len(self.axis_names)
        axes = max(lengths.values(), default=1)
        for name, length in lengths.items():
            if length != axes:
                longest = max(lengths, key=lengths.get)
                raise ConfigError(
                    f"parameter '{name}' has {length} value(s) but '{longest}' has {axes}: "
                    "give one value (every axis) or one per axis")
        if len(set(self.axis_names)) != len(self.axis_names):
            raise ConfigError(f"parameter 'axis_names' = {list(self.axis_names)!r}: the names "
                              "must differ")
        if axes > 1:
            for name in PER_AXIS:
                value = getattr(self, name)
                if not isinstance(value, tuple):
                    object.__setattr__(self, name, (value,) * axes)

    @property
    def axes(self) -> int:
        """How many parameters theta has."""
        return len(self.omega) if isinstance(self.omega, tuple) else 1

    def per_axis(self, name: str) -> tuple[float, ...]:
        """A per-axis parameter as a tuple (one value per axis, also for one axis)."""
        value = getattr(self, name)
        return value if isinstance(value, tuple) else (value,)

    def _check_supervisor(self) -> None:
        settle = self.settle_amplitude
        if settle:
            require("settle_amplitude", settle, self.scheme != "classical",
                    "0 for scheme classical (its amplitude is constant, it never settles)")
            smallest_a0 = min(self.per_axis("a0"))
            require("settle_amplitude", settle, settle < smallest_a0,
                    f"< a0 = {self.a0!r} (0: never settle)")
            require("reseek_amplitude", self.reseek_amplitude,
                    (self.reseek_amplitude or smallest_a0) > settle,
                    f"> settle_amplitude = {settle!r} (0: a0)")
        if self.probe_interval:
            require("probe_amplitude", self.probe_amplitude, self.probe_amplitude > 0,
                    "> 0 when probe_interval > 0")
        if self.probe_tracking:
            require("probe_tracking", True, bool(self.probe_interval and settle),
                    "false unless probe_interval > 0 and settle_amplitude > 0 (tracking is "
                    "done by the probes of a settled controller)")
            require("probe_tracking", True, self.axes == 1,
                    f"false with {self.axes} axes (tracking follows one axis)")
            require("probe_interval_min", self.probe_interval_min,
                    self.probe_interval_min <= self.probe_interval,
                    f"<= probe_interval = {self.probe_interval!r}")

    @property
    def decay_power(self) -> float:
        """p of g(a) = a**p: 1 for ``decay_shape: linear``, whatever ``decay_exponent`` says."""
        return 1.0 if self.decay_shape == "linear" else self.decay_exponent

    @property
    def supervised(self) -> bool:
        """Whether the supervisor (settle, seek again, probes) is on (``settle_amplitude`` > 0)."""
        return self.settle_amplitude > 0.0

    @property
    def sign(self) -> float:
        """+1 to maximize, -1 to minimize (Section 2: minimizing y is maximizing -y)."""
        return 1.0 if self.goal == "maximize" else -1.0

    def to_params(self) -> dict[str, Any]:
        """Flat raw-gain parameters; ``from_params(to_params())`` reproduces this config."""
        params = asdict(self)
        kalman = params.pop("kalman")
        params.update({name: kalman[key] for name, key in KALMAN_FIELDS.items()})
        params["kalman_q"] = list(params["kalman_q"])
        params["axis_names"] = list(params["axis_names"])
        for name in PER_AXIS:
            if isinstance(params[name], tuple):
                params[name] = list(params[name])
        return params

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> EscConfig:
        """Build from flat parameters (a ROS params file's ``controller`` section).

        Unknown keys are refused so that a typo does not silently fall back to a default.
        """
        params = dict(params)
        refuse_unknown(params, CONTROLLER_PARAMETERS, "controller")
        if params.get("scheme") is None:
            raise ConfigError(f"parameter 'scheme' is missing: must be one of "
                              f"{', '.join(SCHEMES)}")
        scheme = CONTROLLER["scheme"].check(params["scheme"])
        if params.get("omega") is None:
            raise ConfigError("parameter 'omega' is missing: must be > 0")
        omega = params["omega"]
        for value in omega if isinstance(omega, (list, tuple)) else [omega]:
            CONTROLLER["omega"].check(value)
        kalman = KalmanConfig(**{key: value for name, key in KALMAN_FIELDS.items()
                                 if (value := params.pop(name, None)) is not None})
        normalized = {name: value for name in NORMALIZED_GAINS
                      if (value := params.pop(name, None)) is not None}
        if normalized:
            params.update(_raw_from_normalized(scheme, params, normalized))
        for normalized_name, raw_name in RAW_FOR_NORMALIZED.items():
            if scheme in CONTROLLER[raw_name].required_for and params.get(raw_name) is None:
                raise ConfigError(
                    f"parameter '{raw_name}' is missing for scheme {scheme}: give {raw_name} > 0, "
                    f"or {normalized_name} > 0 with delta (and epsilon for the decay rate)"
                )
        return cls(kalman=kalman, **{k: v for k, v in params.items() if v is not None})


def _raw_from_normalized(
    scheme: str, raw: Mapping[str, Any], normalized: Mapping[str, Any]
) -> dict[str, float]:
    """Section 3: every gain is w delta times its O(1) normalized value (decay also times eps)."""
    if isinstance(raw["omega"], (list, tuple)) and len(raw["omega"]) > 1:
        raise ConfigError(f"parameters {', '.join(sorted(normalized))}: normalized gains "
                          "need one dither frequency w; with several axes give the raw gains "
                          "(k, omega_h, omega_l, decay_rate)")
    omega = CONTROLLER["omega"].check(raw["omega"][0] if isinstance(raw["omega"], (list, tuple))
                                      else raw["omega"])
    if normalized.get("delta") is None:
        raise ConfigError("parameter 'delta' is missing: normalized gains need delta > 0")
    delta = CONTROLLER["delta"].check(normalized["delta"])
    normalized = dict(normalized)
    if scheme == "tan":
        for name in ("k_prime", "lambda_prime"):
            if normalized.get(name) is not None:
                raise ConfigError(
                    f"parameter '{name}' is not used by scheme tan: Tan et al. 2009 uses the "
                    "gains w delta and w delta eps (the paper's Remark on the differences)"
                )
        normalized.update(k_prime=1.0, lambda_prime=1.0)
    result = {}
    for norm_name, raw_name in RAW_FOR_NORMALIZED.items():
        if normalized.get(norm_name) is None:
            continue
        if raw.get(raw_name) is not None:
            raise ConfigError(
                f"parameters '{raw_name}' and '{norm_name}' both given: give the raw gain or "
                "the normalized one, not both"
            )
        gain = omega * delta * CONTROLLER[norm_name].check(normalized[norm_name])
        if raw_name == "decay_rate":
            if normalized.get("epsilon") is None:
                raise ConfigError("parameter 'epsilon' is missing: the decay rate needs eps > 0")
            gain *= CONTROLLER["epsilon"].check(normalized["epsilon"])
        result[raw_name] = gain
    return result


def _field_default(parameter) -> Any:
    """A table entry's EscConfig default: the table's; for an unset gain, required when every
    scheme needs it (scheme, omega, k), else 0.0 (the gain a scheme does not use)."""
    if parameter.default is not None:
        return parameter.default
    everyone = not parameter.required_for or set(parameter.required_for) == set(SCHEMES)
    return MISSING if everyone else 0.0


EscConfig = table_dataclass(
    "EscConfig", [p for p in CONTROLLER_PARAMETERS
                  if p.name not in NORMALIZED_GAINS and p.name not in KALMAN_FIELDS],
    (_EscConfigMethods,), __name__, DOC, _field_default,
    extra=[("kalman", KalmanConfig, field(default_factory=KalmanConfig))])


__all__ = ["FIXED_WHILE_RUNNING", "SCHEMES", "ConfigError", "EscConfig", "KalmanConfig"]
