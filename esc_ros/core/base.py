"""What every scheme shares: sample validation, the time origin, the dither, the limits.

A controller takes one sample (t, y) and returns theta = theta_hat + a sin(w (t - t0)). The
first sample fixes the time origin t0 (the paper's t0), so the dither angle comes from time,
not from a step counter, and wall-clock times do not lose precision inside sin(). Every later
sample integrates the scheme's equations over dt = t - t_previous with y held (see filters.py).

Safety for a real plant: theta is clamped to [theta_min, theta_max] and its rate to
``slew_rate``. While the output is clamped, theta_hat does not integrate in the direction that
would wind it further and the amplitude does not decay (anti-windup), since the plant is not
seeing the dither the estimate assumes; theta_hat itself stays within the limits too.
``hold()`` sends theta_hat with the dither stopped and freezes the state (stale input,
disabled); the next sample resumes bumplessly: it starts the dither again at angle 0 instead
of integrating over the gap, so theta leaves theta_hat smoothly. A restored checkpoint
resumes the same way.

With ``settle_amplitude`` > 0 a supervisor (supervisor.py) ends the search once the amplitude
has decayed, keeps theta = theta_hat, and starts a new search when the plant changes; ``seek()``
starts one on request.

Several axes (axes.py): theta, theta_hat, the amplitude, xi, the clamping and the gradient
estimate are numpy arrays, one entry per axis, and every rule above applies per axis (the
supervisor's to the whole vector: it settles once every amplitude has decayed). y and eta stay
scalars: ESC has one output. With one axis they are floats, and the arithmetic is the scalar
one it always was; updates are written ``x = x + dx``, never in place, so an array handed out
in the signals is never changed afterwards.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from esc_common.errors import EscRosError
from esc_ros.core.axes import ops_for
from esc_ros.core.config import FIXED_WHILE_RUNNING, EscConfig
from esc_ros.core.equations import LAWS, Gains, limited, seeking_step
from esc_ros.core.supervisor import PROBING, SEEKING, SETTLED, TRACKING, Supervisor

AxisValue = float | np.ndarray  # a float for one axis, an array of one entry per axis


class SampleRejected(EscRosError, ValueError):
    """A sample that must not change the controller state (non-finite, or time not advancing)."""


@dataclass(slots=True)
class EscState:
    """Everything needed to continue a run exactly (a checkpoint holds this)."""

    theta_hat: AxisValue
    amplitude: AxisValue
    eta: float
    xi: AxisValue
    theta: AxisValue
    gradient_estimate: AxisValue = math.nan
    t_origin: float | None = None
    t_last: float | None = None
    samples: int = 0
    windup: int | np.ndarray = 0  # +1: the last theta was clamped from above, -1: from below
    resuming: bool = False  # the next sample restarts the dither instead of integrating
    # settle / keep theta_hat / seek again (supervisor.py); unused while settle_amplitude is 0
    phase: str = SEEKING
    reseeks: int = 0
    last_trigger: str = ""  # what started the last new search: drop, probe or manual
    settled_at: float = 0.0
    settled_level: float = 0.0  # goal-signed output level while settled (mean, then a lag)
    level_m2: float = 0.0
    level_samples: int = 0  # > 0 while the baseline is being averaged
    best_level: float = 0.0
    noise_std: float = 0.0  # of the output, measured over the baseline
    next_probe_at: float = 0.0
    probe_start: float = 0.0
    probe_sums: list[float] = field(default_factory=list)
    probe_statistic: float = 0.0
    probe_gradient: float = 0.0
    # probe tracking (probe_tracking, supervisor.py); unused while it is off
    tracking_stage: str = ""  # "", the curvature pair's pair_high / pair_low, or on
    tracking_pair: list[float] = field(default_factory=list)  # pair_high's (c1, c2), covariance
    tracking_weights: list[float] = field(default_factory=list)  # offset per (c1, c2)
    drift_rate: float = 0.0  # the drift rate theta_hat follows (theta units per s)
    # the estimate of (theta_hat - theta*, its rate of change) and its covariance (ee, er, rr)
    tracking_estimate: list[float] = field(default_factory=list)
    tracking_covariance: list[float] = field(default_factory=list)
    tracking_estimated_at: float = 0.0
    tracking_steps: int = 0
    last_step: float = 0.0  # the last step's offset (theta_hat moved by minus it)
    tracking_next_eval: float = 0.0
    probe_pause: float = 0.0


# The state's names before they were the status's words (checkpoint version 1, and the
# restored events of recordings made then): set_state reads them as the names they became.
FORMER_NAMES = {"level": "settled_level", "track_steps": "tracking_steps",
                "track_drift_rate": "drift_rate", "track_step": "last_step",
                "track_pause": "probe_pause",
                **{f"track_{name}": f"tracking_{name}" for name in (
                    "stage", "pair", "weights", "estimate", "covariance", "estimated_at",
                    "next_eval")}}


@dataclass(frozen=True)
class EscStatus:
    """What a node reports about a controller, without reaching into its state."""

    phase: str
    clamped: bool  # the last theta was clamped by theta_min, theta_max or slew_rate
    samples: int  # samples taken
    t_last: float | None  # time of the last sample taken (None: none yet)
    theta: AxisValue
    theta_hat: AxisValue
    amplitude: AxisValue
    reseeks: int
    settled_level: float  # the output level while settled (goal-signed back to y units)
    noise_std: float
    probe_statistic: float
    last_trigger: str  # what started the last new search: drop, probe or manual
    tracking_steps: int = 0  # steps of theta_hat by probe tracking, this run
    drift_rate: float = 0.0  # the drift theta_hat follows while settled (theta units per s)
    last_step: float = 0.0  # the last tracking step's offset (theta_hat moved by minus it)
    probe_pause: float = 0.0  # s from the last tracking window to the next


@dataclass(frozen=True)
class EscSignals:
    """The internal signals users watch; ``gradient_estimate`` is NaN except for scheme-1."""

    theta: AxisValue
    theta_hat: AxisValue
    amplitude: AxisValue
    xi: AxisValue
    eta: float
    gradient_estimate: AxisValue
    phase: str = SEEKING


# The signals of one value per axis (the rest, eta, filters the one output y); with several
# axes these and theta go out as std_msgs/Float64MultiArray. The state adds the anti-windup
# sign, also one per axis.
AXIS_SIGNALS = ("theta", "theta_hat", "amplitude", "xi", "gradient_estimate")
AXIS_STATE = (*AXIS_SIGNALS, "windup")


class EscController:
    scheme: str
    # the internal signals this scheme has (published and recorded as controller/<name>)
    signal_names: tuple[str, ...] = ("theta_hat", "amplitude", "xi", "eta")

    def __init__(self, config: EscConfig) -> None:
        if config.scheme != self.scheme:
            raise ValueError(f"{type(self).__name__} needs scheme {self.scheme!r}")
        self._set_config(config)
        self._omega = self._axis_value(config.omega)
        self.state = self.initial_state(config)

    def _set_config(self, config: EscConfig) -> None:
        self.config = config
        self.axes = config.axes
        self._ops = ops_for(config.axes)
        self._sign = config.sign
        self._law = LAWS[config.scheme]
        self._gains = Gains(
            k=self._axis_value(config.k), decay_rate=config.decay_rate, gamma=config.gamma,
            decay_power=config.decay_power,
            per_axis_measure=config.decay_coupling == "per_axis" or config.axes == 1)
        self._supervisor = Supervisor(config) if config.supervised else None
        self._settle_below = config.settle_amplitude
        self._theta_min = self._axis_value(config.theta_min)
        self._theta_max = self._axis_value(config.theta_max)
        self._slew_rate = self._axis_value(config.slew_rate)
        # most runs have no limits: then step() skips the clamping entirely
        self._slew_limited = any(map(math.isfinite, config.per_axis("slew_rate")))
        self._limited = self._slew_limited or any(
            map(math.isfinite, (*config.per_axis("theta_min"), *config.per_axis("theta_max"))))

    def _axis_value(self, value: float | tuple[float, ...]) -> AxisValue:
        """A per-axis parameter as the state holds it: a float, or an array for several."""
        return np.array(value, dtype=float) if isinstance(value, tuple) else value

    def initial_state(self, config: EscConfig) -> EscState:
        return EscState(
            theta_hat=self._axis_value(config.theta_hat0),
            amplitude=self._axis_value(config.a0), eta=config.eta0,
            xi=self._axis_value(config.xi0), theta=self._axis_value(config.theta_hat0),
            gradient_estimate=self._ops.full(math.nan, config.axes),
            windup=self._ops.no_windup(config.axes),
        )

    @property
    def signals(self) -> EscSignals:
        s = self.state
        return EscSignals(s.theta, s.theta_hat, s.amplitude, s.xi, s.eta, s.gradient_estimate,
                          s.phase)

    @property
    def status(self) -> EscStatus:
        s = self.state
        return EscStatus(s.phase, self.clamped, s.samples, s.t_last, s.theta, s.theta_hat,
                         s.amplitude, s.reseeks, self._sign * s.settled_level, s.noise_std,
                         s.probe_statistic, s.last_trigger, s.tracking_steps, s.drift_rate,
                         s.last_step, s.probe_pause)

    @property
    def clamped(self) -> bool:
        """The last theta was clamped, on any axis (``status.clamped``, without building the
        status)."""
        return self._ops.any(self.state.windup)

    @property
    def phase(self) -> str:
        """seeking, settled or probing (always seeking while settle_amplitude is 0)."""
        return self.state.phase

    def step(self, t: float, y: float) -> float:
        """Take the sample y measured at time t (seconds) and return the new theta.

        Raises SampleRejected, leaving the state untouched, for a non-finite t or y or a t that
        does not advance.
        """
        if not (math.isfinite(t) and math.isfinite(y)):
            raise SampleRejected(f"sample (t={t!r}, y={y!r}) is not finite")
        s = self.state
        t_last = s.t_last
        if t_last is not None and not t > t_last:
            raise SampleRejected(
                f"sample time t={t!r} does not advance past the previous {t_last!r}"
            )
        dt = None if t_last is None else t - t_last
        if s.phase != SEEKING:
            return self._settled_step(t, dt, y)
        if s.t_origin is None or s.resuming:
            if s.resuming:
                self._restart_dither(self._omega * (s.t_last - s.t_origin))
            else:
                self._first_sample(self._sign * y)
            s.t_origin, s.resuming = t, False
            sine = self._ops.sin(self._omega * 0.0)
        else:
            # sin(w tau) demodulates y and dithers theta at the same instant: computed once
            sine = self._ops.sin(self._omega * (t - s.t_origin))
            self._integrate(sine, dt, y)
            if self._limited:  # the integrator never leaves the range theta may take
                s.theta_hat = self._within_range(s.theta_hat)
        s.t_last = t
        s.samples += 1
        self._send(s.theta_hat + s.amplitude * sine, dt)
        if self._settle_below and self._ops.largest(s.amplitude) < self._settle_below:
            self._supervisor.settle(s, t, self._sign * y)  # from the next sample on, settled
        return s.theta

    def _settled_step(self, t: float, dt: float, y: float) -> float:
        """A sample while settled or probing: theta_hat frozen, the supervisor watches y."""
        s = self.state
        offset = 0.0
        if s.resuming:  # after a hold: a sample across the gap says nothing about a change
            s.resuming = False
            if s.phase in (PROBING, TRACKING):
                s.phase, s.next_probe_at = SETTLED, t + self._supervisor.probe_interval
        else:
            offset = self._supervisor.settled_step(s, t, dt, self._sign * y)
            if offset is None:
                # After a drop the level filter still lags far above the new output: started
                # there, the high-pass would pass y - eta ~ -drop, demodulated from angle 0
                # into a theta_hat run toward -theta, the wrong way half the time. The sample
                # that showed the drop is the best level estimate there is (one noise sigma).
                drop = s.last_trigger == "drop"
                self._start_search(self._sign * y if drop else s.settled_level)
                offset = 0.0
            elif self._limited and self.config.probe_tracking:  # tracking moves theta_hat
                s.theta_hat = self._within_range(s.theta_hat)
        s.t_last = t
        s.samples += 1
        return self._send(s.theta_hat + offset, dt)

    def _integrate(self, sine: AxisValue, dt: float, y: float) -> None:
        """Advance the state over (tau - dt, tau] with y held (equations.py); tau is the time
        since t0 and ``sine`` is sin(w tau), at the dither's angle w tau at the sample."""
        s = self.state
        y_signed = self._sign * y
        clamped = self._limited and self._ops.any(s.windup)
        s.eta, s.xi, step, s.amplitude = seeking_step(
            self._law, self._ops, self._gains, s, sine, dt, y_signed, self._lags(dt),
            self._gradient(dt, y_signed), s.windup if clamped else None)
        s.theta_hat = s.theta_hat + step

    def _lags(self, dt: float) -> tuple | None:
        """The high-pass's and the low-pass's coefficients at dt (None: no filters)."""
        return None

    def _gradient(self, dt: float, y_signed: float) -> AxisValue | None:
        """Scheme-1's gradient estimate after this sample (None: the scheme has none)."""
        return None

    def _send(self, raw: float, dt: float | None) -> float:
        """theta from the unlimited value: clamped to the limits, the clamping remembered for
        anti-windup (most runs have no limits and skip it)."""
        s = self.state
        if self._limited:
            s.theta, s.windup = limited(self._ops, raw, s.theta, dt, self._slew_rate,
                                        self._theta_min, self._theta_max, self._slew_limited)
        else:
            s.theta = raw
        return s.theta

    def seek(self) -> None:
        """Start a new search from theta_hat now (``~/seek``), in any phase: the amplitude
        becomes ``reseek_amplitude`` (a0 by default) and the dither restarts at angle 0."""
        s = self.state
        s.last_trigger = "manual"
        self._start_search(s.settled_level if s.phase != SEEKING else None)

    def _start_search(self, level: float | None) -> None:
        s = self.state
        s.phase = SEEKING
        # reseek_amplitude also serves a manual ~/seek when settling is off
        s.amplitude = self._ops.full(self.config.reseek_amplitude or self.config.a0, self.axes)
        s.reseeks += 1
        self._restart_filters(level)
        if s.t_origin is not None:
            s.resuming = True

    def _restart_filters(self, level: float | None) -> None:
        """A new search begins; schemes with filters start them at the settled ``level``
        (goal-signed y; None: unknown, keep them)."""

    def _within_range(self, theta: AxisValue) -> AxisValue:
        return self._ops.clip(theta, self._theta_min, self._theta_max)

    def hold(self) -> float:
        """Stop the dither and freeze the state; returns theta = theta_hat (within limits)."""
        s = self.state
        s.theta = self._within_range(s.theta_hat)
        s.windup = self._ops.no_windup(self.axes)
        if s.t_origin is not None:
            s.resuming = True
        return s.theta

    def _first_sample(self, y_signed: float) -> None:
        """The run's first sample (goal-signed y), from which time counts."""

    def _restart_dither(self, angle: float) -> None:  # most schemes need nothing
        """The dither restarts at angle 0 (it was at w tau = ``angle``) after a hold; schemes
        whose state turns with the dither follow."""

    def check_reconfigure(self, config: EscConfig) -> None:
        """ValueError if ``config`` changes what may not change while running."""
        for name in FIXED_WHILE_RUNNING:
            if getattr(config, name) != getattr(self.config, name):
                raise ValueError(f"parameter '{name}' cannot change while running")

    def reconfigure(self, config: EscConfig) -> None:
        """New gains or limits from the next sample on; the state (so theta) is unchanged."""
        self.check_reconfigure(config)
        changed_probe = (config.probe_amplitude, config.probe_periods) != (
            self.config.probe_amplitude, self.config.probe_periods)
        self._set_config(config)
        if config.probe_tracking and changed_probe and self.state.phase != SEEKING:
            self._supervisor.forget_tracking(self.state)  # learnt with the old probe
        if not config.supervised and self.state.phase != SEEKING:
            # nothing would end the settled phase any more
            self._start_search(self.state.settled_level)

    def reset(self, keep_theta_hat: bool = False) -> None:
        """Back to the initial state (optionally keeping theta_hat); the dither restarts."""
        theta_hat, t_last = self.state.theta_hat, self.state.t_last
        self.state = self.initial_state(self.config)
        self.state.t_last = t_last  # time still only goes forward
        if keep_theta_hat:
            self.state.theta_hat = self.state.theta = theta_hat

    def get_state(self) -> dict:
        """The state as plain data (lists for the per-axis values of several axes)."""
        return {name: self._ops.plain(value) if name in AXIS_STATE else value
                for name, value in asdict(self.state).items()}

    def set_state(self, state: dict) -> None:
        state = {FORMER_NAMES.get(name, name): value for name, value in state.items()}
        state = {name: self._ops.restore(value) if name in AXIS_SIGNALS else value
                 for name, value in state.items()}
        state["windup"] = self._ops.restore_windup(state["windup"])
        self.state = EscState(**state)
