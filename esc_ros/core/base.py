"""What every scheme shares: sample validation, the time origin, the dither, the signals.

A controller takes one sample (t, y) and returns theta = theta_hat + a sin(w (t - t0)). The
first sample fixes the time origin t0 (the paper's t0), so the dither phase comes from time,
not from a step counter, and wall-clock times do not lose precision inside sin(). Every later
sample integrates the scheme's equations over dt = t - t_previous with y held (see filters.py).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass

from esc_ros.core.config import EscConfig


class SampleRejected(ValueError):
    """A sample that must not change the controller state (non-finite, or time not advancing)."""


@dataclass
class EscState:
    """Everything needed to continue a run exactly (a checkpoint holds this)."""

    theta_hat: float
    amplitude: float
    eta: float
    xi: float
    theta: float
    gradient_estimate: float = math.nan
    t_origin: float | None = None
    t_last: float | None = None
    samples: int = 0


@dataclass(frozen=True)
class EscSignals:
    """The internal signals users watch; ``gradient_estimate`` is NaN except for scheme-1."""

    theta: float
    theta_hat: float
    amplitude: float
    xi: float
    eta: float
    gradient_estimate: float


class EscController(ABC):
    scheme: str

    def __init__(self, config: EscConfig) -> None:
        if config.scheme != self.scheme:
            raise ValueError(f"{type(self).__name__} needs scheme {self.scheme!r}")
        self.config = config
        self._sign = config.sign
        self._omega = config.omega
        self.state = self.initial_state(config)

    @staticmethod
    def initial_state(config: EscConfig) -> EscState:
        return EscState(
            theta_hat=config.theta_hat0, amplitude=config.a0, eta=config.eta0, xi=config.xi0,
            theta=config.theta_hat0,
        )

    @property
    def signals(self) -> EscSignals:
        s = self.state
        return EscSignals(s.theta, s.theta_hat, s.amplitude, s.xi, s.eta, s.gradient_estimate)

    def step(self, t: float, y: float) -> float:
        """Take the sample y measured at time t (seconds) and return the new theta.

        Raises SampleRejected, leaving the state untouched, for a non-finite t or y or a t that
        does not advance.
        """
        if not (math.isfinite(t) and math.isfinite(y)):
            raise SampleRejected(f"sample (t={t!r}, y={y!r}) is not finite")
        s = self.state
        if s.t_origin is None:
            s.t_origin = t
        else:
            dt = t - s.t_last
            if not dt > 0.0:
                raise SampleRejected(
                    f"sample time t={t!r} does not advance past the previous {s.t_last!r}"
                )
            self._integrate(t - s.t_origin, dt, y)
        s.t_last = t
        s.samples += 1
        s.theta = s.theta_hat + s.amplitude * math.sin(self._omega * (t - s.t_origin))
        return s.theta

    @abstractmethod
    def _integrate(self, tau: float, dt: float, y: float) -> None:
        """Advance the state over (tau - dt, tau] with y held; tau is time since t0."""

    def get_state(self) -> dict:
        return asdict(self.state)

    def set_state(self, state: dict) -> None:
        self.state = EscState(**state)
