"""Validated controller configuration: the one place where defaults and ranges live.

Users give either the paper's normalized parameters (Section 3),
    w_h = w delta w'_H,  w_l = w delta w'_L,  k = w delta K',  lambda_i = w delta eps lambda'_i,
or the raw gains (``k``, ``omega_h``, ``omega_l``, ``decay_rate``) directly; mixing both for the
same gain is refused. For Tan et al. 2009 the paper's Remark fixes the gains to
theta_hat' = w delta y sin(w t) and a' = -w delta eps g(a), i.e. K' = lambda' = 1.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

SCHEMES = ("scheme1", "scheme2", "tan", "classical")
GOALS = ("maximize", "minimize")
DECAY_SHAPES = ("linear", "power")

NORMALIZED_GAINS = (
    "delta", "epsilon", "k_prime", "omega_h_prime", "omega_l_prime", "lambda_prime"
)
RAW_GAINS = ("k", "omega_h", "omega_l", "decay_rate")
NORMALIZED_FOR_RAW = ("k_prime", "omega_h_prime", "omega_l_prime", "lambda_prime")
REQUIRED_GAINS = {
    "scheme1": RAW_GAINS,
    "scheme2": RAW_GAINS,
    "classical": ("k", "omega_h", "omega_l"),
    "tan": ("k", "decay_rate"),
}


PARAMETER_DESCRIPTIONS = {
    "scheme": "ESC scheme: scheme1, scheme2 (the paper's), tan or classical (baselines)",
    "goal": "maximize (the paper's case) or minimize the measured output y",
    "omega": "dither frequency w in rad/s (> 0)",
    "a0": "initial dither amplitude a(t0) (> 0); the constant amplitude for classical",
    "theta_hat0": "initial estimate theta_hat(t0) of the optimizer",
    "eta0": "initial high-pass filter state eta(t0) (0 as in the paper's figures)",
    "xi0": "initial low-pass filter state xi(t0)",
    "gamma": "gamma_i of eqs. (12)/(13): how strongly the gradient measure holds the decay (>= 0)",
    "delta": "normalized time-scale parameter delta (> 0); gains are w delta times their ' value",
    "epsilon": "normalized decay time-scale eps (> 0): lambda = w delta eps lambda'",
    "k_prime": "normalized integrator gain K' (> 0): k = w delta K'",
    "omega_h_prime": "normalized high-pass corner w'_H (> 0): w_h = w delta w'_H",
    "omega_l_prime": "normalized low-pass corner w'_L (> 0): w_l = w delta w'_L",
    "lambda_prime": "normalized decay rate lambda'_i (> 0): lambda_i = w delta eps lambda'_i",
    "k": "raw integrator gain k (> 0), instead of k_prime",
    "omega_h": "raw high-pass corner w_h in rad/s (> 0), instead of omega_h_prime",
    "omega_l": "raw low-pass corner w_l in rad/s (> 0), instead of omega_l_prime",
    "decay_rate": "raw amplitude decay rate lambda_i in 1/s (> 0), instead of lambda_prime",
    "decay_shape": "g(a): linear (g = a, the paper's) or power (g = a**decay_exponent)",
    "decay_exponent": "exponent p of g(a) = a**p for decay_shape power (>= 1)",
    "kalman_q": "scheme-1 Kalman process noise density: one value or the 3 diagonal entries",
    "kalman_r": "scheme-1 Kalman measurement noise density r (> 0)",
    "kalman_p0": "scheme-1 Kalman initial covariance P0 = p0 I (> 0)",
    "theta_min": "lowest theta sent to the plant (-inf: none); must be < theta_max",
    "theta_max": "highest theta sent to the plant (inf: none); must be > theta_min",
    "slew_rate": "largest |d theta / dt| sent to the plant, in 1/s (> 0; inf: none)",
    "settle_amplitude": "settle and hold once the amplitude falls below this (0: never, the "
                        "paper's law; not for classical)",
    "level_window": "time constant in s of the settled output level filter (0: one dither "
                    "period)",
    "reseek_drop": "settled: seek again when the output level falls this far (y units) below "
                   "the settled level (0: never)",
    "reseek_sigmas": "settled: the drop must also exceed this many standard deviations of the "
                     "level estimate (0: no noise-relative bound)",
    "reseek_amplitude": "dither amplitude a new search starts with (0: a0)",
    "probe_interval": "settled: seconds between gradient probes (0: no probing)",
    "probe_amplitude": "dither amplitude of a probe (> 0 when probe_interval > 0)",
    "probe_periods": "length of a probe in dither periods (integer >= 1)",
    "probe_threshold": "a probe starts a new search when its gradient is this many standard "
                       "errors from zero (> 0)",
}
# Settle, hold and seek again (esc_ros/core/supervisor.py); all off by default.
SUPERVISOR_PARAMETERS = (
    "settle_amplitude", "level_window", "reseek_drop", "reseek_sigmas", "reseek_amplitude",
    "probe_interval", "probe_amplitude", "probe_periods", "probe_threshold",
)
# May change while running: gains and limits. The rest shapes the state or its meaning.
LIVE_PARAMETERS = (
    "gamma", "delta", "epsilon", "k_prime", "omega_h_prime", "omega_l_prime", "lambda_prime",
    "k", "omega_h", "omega_l", "decay_rate", "decay_exponent", "kalman_q", "kalman_r",
    "theta_min", "theta_max", "slew_rate", "a0", "theta_hat0", "eta0", "xi0", "kalman_p0",
    *SUPERVISOR_PARAMETERS,
)


class ConfigError(ValueError):
    """A parameter is missing, of the wrong type, or out of its allowed range."""


def closest_name(name: str, known: list[str]) -> str:
    """' (did you mean 'gamma'?)' for a near miss among ``known``, else ''."""
    match = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
    return f" (did you mean '{match[0]}'?)" if match else ""


def _require(name: str, value: Any, allowed: str, ok: bool) -> None:
    if not ok:
        raise ConfigError(f"parameter '{name}' = {value!r} is out of range: must be {allowed}")


def _finite(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"parameter '{name}' = {value!r} has the wrong type: must be a number")
    value = float(value)
    _require(name, value, "a finite number", math.isfinite(value))
    return value


def _limit(name: str, value: Any) -> float:
    """A number that may be infinite (no limit) but not NaN."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"parameter '{name}' = {value!r} has the wrong type: must be a number")
    value = float(value)
    _require(name, value, "a number or +-inf (not NaN)", not math.isnan(value))
    return value


def _positive(name: str, value: Any) -> float:
    value = _finite(name, value)
    _require(name, value, "> 0", value > 0.0)
    return value


def _non_negative(name: str, value: Any) -> float:
    value = _finite(name, value)
    _require(name, value, ">= 0", value >= 0.0)
    return value


def _choice(name: str, value: Any, choices: tuple[str, ...]) -> str:
    _require(name, value, f"one of {', '.join(choices)}", value in choices)
    return value


@dataclass(frozen=True)
class KalmanConfig:
    """Scheme-1 gradient estimator (eq. 5). ``q`` and ``r`` are continuous-time densities."""

    q: tuple[float, float, float] = (0.01, 0.01, 0.01)
    r: float = 0.01
    p0: float = 1.0

    def __post_init__(self) -> None:
        q = self.q
        if isinstance(q, (int, float)):
            q = (q, q, q)
        if len(q) != 3:
            raise ConfigError(
                f"parameter 'kalman_q' = {self.q!r} is out of range: must be one number or "
                "three (diagonal of Q)"
            )
        object.__setattr__(self, "q", tuple(_non_negative("kalman_q", v) for v in q))
        object.__setattr__(self, "r", _positive("kalman_r", self.r))
        object.__setattr__(self, "p0", _positive("kalman_p0", self.p0))


@dataclass(frozen=True)
class EscConfig:
    """Raw-gain configuration of one ESC scheme; see ``from_params`` for the normalized form.

    ``k`` is the theta_hat integrator gain (Tan: w delta), ``decay_rate`` is lambda_i of
    eqs. (12)/(13) (Tan: w delta eps; unused by classical, whose amplitude is constant a0).
    ``decay_shape`` selects g(a): ``linear`` g(a) = a (the paper's choice) or ``power``
    g(a) = a**decay_exponent with exponent >= 1 (locally Lipschitz, zero at zero).

    The supervisor parameters (``settle_amplitude`` ... ``probe_threshold``, see
    supervisor.py) are all off at their defaults, which is the paper's law unchanged.
    """

    scheme: str
    omega: float
    k: float
    decay_rate: float = 0.0
    omega_h: float = 0.0
    omega_l: float = 0.0
    gamma: float = 0.0
    a0: float = 1.0
    theta_hat0: float = 0.0
    eta0: float = 0.0
    xi0: float = 0.0
    goal: str = "maximize"
    decay_shape: str = "linear"
    decay_exponent: float = 1.0
    theta_min: float = -math.inf
    theta_max: float = math.inf
    slew_rate: float = math.inf
    settle_amplitude: float = 0.0
    level_window: float = 0.0
    reseek_drop: float = 0.0
    reseek_sigmas: float = 0.0
    reseek_amplitude: float = 0.0
    probe_interval: float = 0.0
    probe_amplitude: float = 0.0
    probe_periods: int = 3
    probe_threshold: float = 5.0
    kalman: KalmanConfig = field(default_factory=KalmanConfig)

    def __post_init__(self) -> None:
        _choice("scheme", self.scheme, SCHEMES)
        _choice("goal", self.goal, GOALS)
        _choice("decay_shape", self.decay_shape, DECAY_SHAPES)
        checked = {
            "omega": _positive("omega", self.omega),
            "k": _positive("k", self.k),
            "a0": _positive("a0", self.a0),
            "theta_hat0": _finite("theta_hat0", self.theta_hat0),
            "eta0": _finite("eta0", self.eta0),
            "xi0": _finite("xi0", self.xi0),
            "decay_exponent": _finite("decay_exponent", self.decay_exponent),
            "decay_rate": _non_negative("decay_rate", self.decay_rate),
            "gamma": _non_negative("gamma", self.gamma),
            "omega_h": _non_negative("omega_h", self.omega_h),
            "omega_l": _non_negative("omega_l", self.omega_l),
        }
        _require(
            "decay_exponent", self.decay_exponent, ">= 1 (g must be locally Lipschitz)",
            checked["decay_exponent"] >= 1.0,
        )
        if self.scheme in ("scheme1", "scheme2", "tan"):
            checked["decay_rate"] = _positive("decay_rate", self.decay_rate)
        if self.scheme in ("scheme1", "scheme2", "classical"):
            checked["omega_h"] = _positive("omega_h", self.omega_h)
            checked["omega_l"] = _positive("omega_l", self.omega_l)
        checked["theta_min"] = _limit("theta_min", self.theta_min)
        checked["theta_max"] = _limit("theta_max", self.theta_max)
        _require("theta_max", self.theta_max, f"> theta_min = {checked['theta_min']!r}",
                 checked["theta_max"] > checked["theta_min"])
        checked["slew_rate"] = _limit("slew_rate", self.slew_rate)
        _require("slew_rate", self.slew_rate, "> 0 (inf: no limit)", checked["slew_rate"] > 0)
        checked.update(self._checked_supervisor())
        for name, value in checked.items():
            object.__setattr__(self, name, value)
        if not isinstance(self.kalman, KalmanConfig):
            raise ConfigError(f"parameter 'kalman' = {self.kalman!r}: must be a KalmanConfig")

    def _checked_supervisor(self) -> dict[str, float | int]:
        checked: dict[str, float | int] = {
            name: _non_negative(name, getattr(self, name))
            for name in ("settle_amplitude", "level_window", "reseek_drop", "reseek_sigmas",
                         "reseek_amplitude", "probe_interval", "probe_amplitude")
        }
        checked["probe_threshold"] = _positive("probe_threshold", self.probe_threshold)
        periods = self.probe_periods
        _require("probe_periods", periods, "an integer >= 1",
                 isinstance(periods, int) and not isinstance(periods, bool) and periods >= 1)
        settle = checked["settle_amplitude"]
        if settle:
            _require("settle_amplitude", settle, "0 for scheme classical (its amplitude is "
                     "constant, it never settles)", self.scheme != "classical")
            _require("settle_amplitude", settle, f"< a0 = {self.a0!r} (0: never settle)",
                     settle < self.a0)
            restart = checked["reseek_amplitude"] or self.a0
            _require("reseek_amplitude", checked["reseek_amplitude"],
                     f"> settle_amplitude = {settle!r} (0: a0)", restart > settle)
        if checked["probe_interval"]:
            _require("probe_amplitude", checked["probe_amplitude"],
                     "> 0 when probe_interval > 0", checked["probe_amplitude"] > 0)
        return checked

    @property
    def decay_power(self) -> float:
        """p of g(a) = a**p: 1 for ``decay_shape: linear``, whatever ``decay_exponent`` says."""
        return 1.0 if self.decay_shape == "linear" else self.decay_exponent

    @property
    def supervised(self) -> bool:
        """Whether settle/hold/seek-again is on (``settle_amplitude`` > 0)."""
        return self.settle_amplitude > 0.0

    @property
    def sign(self) -> float:
        """+1 to maximize, -1 to minimize (Section 2: minimizing y is maximizing -y)."""
        return 1.0 if self.goal == "maximize" else -1.0

    def to_params(self) -> dict[str, Any]:
        """Flat raw-gain parameters; ``from_params(to_params())`` reproduces this config."""
        params = asdict(self)
        kalman = params.pop("kalman")
        params.update(kalman_q=list(kalman["q"]), kalman_r=kalman["r"], kalman_p0=kalman["p0"])
        return params

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> EscConfig:
        """Build from flat parameters (a ROS params file's ``controller`` section).

        Unknown keys are refused so that a typo does not silently fall back to a default.
        """
        params = dict(params)
        known = set(cls.__dataclass_fields__) - {"kalman"}
        known |= {"kalman_q", "kalman_r", "kalman_p0", *NORMALIZED_GAINS}
        unknown = sorted(set(params) - known)
        if unknown:
            hints = "".join(closest_name(name, sorted(known)) for name in unknown)
            raise ConfigError(
                f"unknown controller parameter(s) {', '.join(unknown)}{hints}; known: "
                f"{', '.join(sorted(known))}"
            )
        if "scheme" not in params:
            raise ConfigError(
                f"parameter 'scheme' is missing: must be one of {', '.join(SCHEMES)}"
            )
        scheme = _choice("scheme", params["scheme"], SCHEMES)
        if "omega" not in params:
            raise ConfigError("parameter 'omega' is missing: must be > 0")
        kalman = KalmanConfig(
            **{
                key: params.pop(f"kalman_{key}")
                for key in ("q", "r", "p0")
                if f"kalman_{key}" in params
            }
        )
        _positive("omega", params["omega"])
        normalized = {name: params.pop(name) for name in NORMALIZED_GAINS if name in params}
        if normalized:
            params.update(_raw_from_normalized(scheme, params, normalized))
        for raw_name, normalized_name in zip(RAW_GAINS, NORMALIZED_FOR_RAW, strict=True):
            if raw_name in REQUIRED_GAINS[scheme] and raw_name not in params:
                raise ConfigError(
                    f"parameter '{raw_name}' is missing for scheme {scheme}: give {raw_name} > 0, "
                    f"or {normalized_name} > 0 with delta (and epsilon for the decay rate)"
                )
        return cls(kalman=kalman, **params)


def _raw_from_normalized(
    scheme: str, raw: Mapping[str, Any], normalized: Mapping[str, Any]
) -> dict[str, float]:
    """Section 3: every gain is w delta times its O(1) normalized value (decay also times eps)."""
    omega = _positive("omega", raw["omega"])
    if "delta" not in normalized:
        raise ConfigError("parameter 'delta' is missing: normalized gains need delta > 0")
    delta = _positive("delta", normalized["delta"])
    normalized = dict(normalized)
    if scheme == "tan":
        for name in ("k_prime", "lambda_prime"):
            if name in normalized:
                raise ConfigError(
                    f"parameter '{name}' is not used by scheme tan: Tan et al. 2009 uses the "
                    "gains w delta and w delta eps (the paper's Remark on the differences)"
                )
        normalized.update(k_prime=1.0, lambda_prime=1.0)
    result = {}
    for raw_name, norm_name in zip(RAW_GAINS, NORMALIZED_FOR_RAW, strict=True):
        if norm_name not in normalized:
            continue
        if raw_name in raw:
            raise ConfigError(
                f"parameters '{raw_name}' and '{norm_name}' both given: give the raw gain or "
                "the normalized one, not both"
            )
        gain = omega * delta * _positive(norm_name, normalized[norm_name])
        if raw_name == "decay_rate":
            if "epsilon" not in normalized:
                raise ConfigError("parameter 'epsilon' is missing: the decay rate needs eps > 0")
            gain *= _positive("epsilon", normalized["epsilon"])
        result[raw_name] = gain
    return result
