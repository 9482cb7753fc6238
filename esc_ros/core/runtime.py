"""The controller's operating policy around a scheme's step, ROS-free (the node wires it).

A ``ControllerRuntime`` takes what the controller node receives (a sample at a clock time, a
service call, a timer tick with the monotonic wall time, a parameter change) and decides what
to do with it; what it decides to send goes out through an ``Outlet`` (the node publishes).
So every rule of running on a real plant is tested here without DDS (test/test_runtime.py):

* one step per valid sample at its clock time; NaN/Inf samples change nothing and are counted;
* a sample that does not advance the clock waits for it (core/sample_gate.py), and a
  restored controller answers a resent step with the restored theta;
* **stalled**: no valid sample for ``input_timeout`` wall seconds once one came: theta is held
  at theta_hat (the scheme's ``hold()``) until the next sample, which resumes bumplessly;
* **disabled** (``~/enable`` false): held the same way, samples counted but not taken;
* **inactive** (a managed controller not active): the newest sample waits, taken at activation;
* ``~/reset`` and ``~/seek``; the converged rule and the diagnostics' level and message;
* **diverged**: a theta that is not a finite number, or more than ``RUNAWAY_AMPLITUDES``
  initial dither amplitudes from theta_hat0 (no search goes there: a gain too high for the
  plant, y far from eta0 at the start, a wild sample), is never sent. The state it came from
  is no use, so nothing more is sent or taken (the samples counted as rejected) until
  ``~/reset``; no hold is sent and no checkpoint overwritten.

"Hold" means one thing throughout: theta = theta_hat, the dither stopped, the state frozen
(``EscController.hold``, the recorded ``hold`` event). A stall, a disable and a deactivation
are the three reasons for one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from esc_common.parameters import Parameter, by_name
from esc_ros.core.axes import number_text
from esc_ros.core.base import AxisValue, EscController, EscSignals, SampleRejected
from esc_ros.core.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from esc_ros.core.clock import seconds
from esc_ros.core.config import EscConfig
from esc_ros.core.parameters import CONTROLLER
from esc_ros.core.sample_gate import Decision, SampleGate
from esc_ros.core.supervisor import SEEKING

# The controller node's own settings beside the core's (read by ControllerRuntime).
CONTROLLER_NODE_PARAMETERS: tuple[Parameter, ...] = (
    Parameter("input_timeout", default=5.0, description="wall seconds without a valid y "
              "before theta is held", kind="float", minimum=0.0, exclusive_minimum=True),
    Parameter("state_file", "str", "", "checkpoint file to restore at start and save to ('': "
              "none)", live=False),
    Parameter("checkpoint_interval", default=5.0, description="wall seconds between "
              "checkpoints", kind="float", minimum=0.0, exclusive_minimum=True),
    Parameter("start_fresh_on_bad_state", "bool", False, "start from the initial state if "
              "state_file is unusable", live=False),
    Parameter("reset_keeps_theta_hat", "bool", False, "~/reset keeps the current theta_hat"),
    Parameter("converged_amplitude", default=1e-3, description="diagnostics report converged "
              "below this amplitude", kind="float", minimum=0.0),
    Parameter("signal_topics", "bool", False, "publish each internal signal on a topic of its "
              "own (~/theta_hat, ...) instead of all of them in one ~/state message per step",
              live=False),
)

SETTINGS = by_name(CONTROLLER_NODE_PARAMETERS)
FIXED_SETTINGS = tuple(name for name, p in SETTINGS.items() if not p.live)
REJECT_LOG_PERIOD_S = 5.0  # a flood of bad samples is one warning per this many wall seconds
# A search explores a few dither amplitudes around theta_hat and walks to an optimum some way
# off; a million amplitudes from the start is a loop running away on any plant.
RUNAWAY_AMPLITUDES = 1e6

# What changes the state besides a sample (recorded on ~/event as "kind" or "kind: detail",
# and replayed by analysis/replay.py):
STARTED = "started"  # a new controller in its initial state (at start or configure)
RESTORED = "restored"  # started from a state file; the detail is the restored state as JSON
HOLD = "hold"  # theta held at theta_hat; the detail says why (STALLED, DISABLED, INACTIVE)
SEEK = "seek"  # ~/seek
RESET = "reset"  # ~/reset; detail KEEPING_THETA_HAT with reset_keeps_theta_hat
RESENT = "resent"  # the restored theta sent again for the step the state file holds
DIVERGED = "diverged"  # a theta not sent (not finite, or ran away); the detail says which
KEEPING_THETA_HAT = "keeping theta_hat"
STALLED, DISABLED, INACTIVE = "input timeout", "disabled", "inactive"


class Outlet(Protocol):
    """Where the runtime's decisions go (the controller node publishes and logs them)."""

    def answer(self, theta: AxisValue, sample: tuple[float, float] | None,
               phase: str | None, signals: EscSignals) -> None:
        """Publish theta and the controller's ``signals``: the answer to ``sample`` (t, y),
        or without a sample taken a hold's or a resent answer; ``phase`` if this step changed
        it. Everything a step publishes comes here at once: the node does not ask again."""

    def event(self, kind: str, detail: str = "") -> None:
        """Publish a change of the state that replay must know of."""

    def info(self, text: str) -> None:
        """Say what was done."""

    def warning(self, text: str) -> None:
        """Say what went wrong that the runtime copes with."""

    def wait_for_clock(self, wait: bool) -> None:
        """Call ``clock_advanced`` when the clock next moves (only while a sample waits)."""

    def clock_went_back(self, from_ns: int, to_ns: int) -> None:
        """A sample came at a clock time before the last one's (another plant's clock?)."""


@dataclass(frozen=True)
class Diagnostics:
    ok: bool  # False: a warning (not taking samples, holding, or none yet)
    message: str
    values: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class Change:
    """A checked parameter change, applied by ``ControllerRuntime.apply``."""

    config: EscConfig
    core: dict
    settings: dict


def check_settings(settings: dict) -> dict:
    """The node settings checked against their table (ValueError names the first bad one)."""
    return {name: SETTINGS[name].check(value) for name, value in settings.items()}


class ControllerRuntime:
    """One controller's policy: the scheme's step plus hold, enable, timeout and counters."""

    def __init__(self, controller: EscController, core: dict, settings: dict,
                 outlet: Outlet, wall: float, active: bool = True) -> None:
        self.controller = controller
        self.config = controller.config
        self.core_params, self.settings = core, settings
        self._out = outlet
        self.active = active
        self.enabled, self.stalled, self.diverged = True, False, False
        self._reach = _Reach(self.config)
        self.samples_received = self.samples_rejected = self.clamped_samples = 0
        self._last_valid = wall
        self._taken_any = False
        self._waiting: tuple[int, float] | None = None  # the newest sample while inactive
        self._next_reject_log = -math.inf
        self._phase = controller.phase
        self._gate = self._gate_from_state()
        self._clock_wait = False  # asked the outlet for clock_advanced (a sample waits)

    # start and checkpoints ------------------------------------------------------------------
    def restore(self, path) -> bool:
        """The state from checkpoint ``path`` if it exists; whether it came from there.
        CheckpointError (with the way out) if the file is unusable and starting fresh is not
        allowed."""
        restored = False
        if path is not None and path.exists():
            try:
                load_checkpoint(path, self.controller)
                restored = True
            except CheckpointError as error:
                if not self.settings["start_fresh_on_bad_state"]:
                    raise CheckpointError(f"{error} (set start_fresh_on_bad_state:=true to "
                                          "start from the initial state instead)") from None
                self._out.warning(f"{error}; starting from the initial state")
        self._gate = self._gate_from_state()
        self._phase = self.controller.phase
        if restored:
            s = self.controller.status
            self._out.info(f"restored {path}: theta_hat = {number_text(s.theta_hat)}, "
                           f"amplitude = {number_text(s.amplitude)}")
        return restored

    def _gate_from_state(self) -> SampleGate:
        t_last = self.controller.status.t_last  # a restored run: time goes on from there
        return SampleGate(None if t_last is None else round(t_last * 1e9))

    def save(self, path) -> bool:
        """Save the state to ``path`` (nothing before the first sample, nor a diverged state:
        the last good checkpoint stays); OSError if it fails."""
        if not self.controller.status.samples or self.diverged:
            return False
        save_checkpoint(path, self.controller)
        return True

    # samples --------------------------------------------------------------------------------
    def receive(self, now_ns: int, y: float, wall: float) -> None:
        """A sample arrived at clock time ``now_ns`` (monotonic wall time ``wall``)."""
        self.samples_received += 1
        last_ns = self._gate.last_ns
        if last_ns is not None and now_ns < last_ns:
            self._out.clock_went_back(last_ns, now_ns)
        if not math.isfinite(y):
            self._reject(f"y = {y!r} is not finite", wall)
        elif self.diverged:
            self._reject("the controller diverged; ~/reset starts it again", wall)
        elif not self.active:  # taken at activation: a lockstep plant waits for its answer
            self._waiting = (now_ns, y)
        else:
            self._offer(now_ns, y, wall)

    def clock_advanced(self, now_ns: int, wall: float) -> None:
        """The clock moved: a sample that waited for it is taken now."""
        y = self._gate.release()
        if y is not None:
            self._offer(now_ns, y, wall, from_clock=True)

    def _offer(self, now_ns: int, y: float, wall: float, from_clock: bool = False) -> None:
        decision = self._gate.offer(now_ns, y)
        if decision is Decision.TAKE:
            if self._clock_wait and not from_clock:  # never from inside the clock's callback
                self._clock_wait = False
                self._out.wait_for_clock(False)
            self._take(now_ns, y, wall)
        elif decision is Decision.ANSWER_RESTORED:
            # A plant that never got the answer to the step the checkpoint holds sends that
            # step again, and its clock will not move on until it is answered.
            self._last_valid, self._taken_any = wall, True
            self._out.event(RESENT)
            self._answer(self.controller.status.theta, None)
        else:
            if decision is Decision.WAIT_REPLACING:
                self._reject("sample time does not advance (a newer sample replaced it)", wall)
            if not self._clock_wait:
                self._clock_wait = True
                self._out.wait_for_clock(True)

    def _take(self, t_ns: int, y: float, wall: float) -> None:
        self._last_valid, self._taken_any = wall, True
        if not self.enabled:
            return
        if self.stalled:
            self.stalled = False
            self._out.info("samples are back; resuming")
        t = seconds(t_ns)
        try:
            theta = self.controller.step(t, y)
        except SampleRejected as error:
            self._reject(str(error), wall)
            return
        self._gate.taken(t_ns)
        if not self._reach.contains(theta):
            self._diverge(theta)
            return
        self.clamped_samples += self.controller.clamped
        self._answer(theta, (t, y))

    def _answer(self, theta: AxisValue, sample: tuple[float, float] | None) -> None:
        self._out.answer(theta, sample, self.new_phase(), self.controller.signals)

    def _diverge(self, theta: AxisValue) -> None:
        self.diverged = True
        detail = f"theta = {number_text(theta)} at sample {self.controller.status.samples}"
        self._out.event(DIVERGED, detail)
        self._out.warning(
            f"diverged: {detail}, not sent (not finite, or more than {RUNAWAY_AMPLITUDES:g} "
            f"dither amplitudes a0 = {number_text(self.config.a0)} from theta_hat0 = "
            f"{number_text(self.config.theta_hat0)}). Nothing is sent or taken until ~/reset. "
            "A gain too high for this plant, or y far from eta0 at the start "
            "(eta0_first_y:=true); theta_min/theta_max bound what is sent")

    def _reject(self, reason: str, wall: float) -> None:
        self.samples_rejected += 1
        if wall >= self._next_reject_log:
            self._next_reject_log = wall + REJECT_LOG_PERIOD_S
            self._out.warning(f"sample rejected: {reason} "
                              f"({self.samples_rejected} so far)")

    def new_phase(self) -> str | None:
        """The supervisor's phase if it changed since last asked (None: unchanged); a change
        is logged."""
        phase = self.controller.phase
        if phase == self._phase:
            return None
        s = self.controller.status
        why = f" ({s.last_trigger})" if phase == SEEKING and s.last_trigger else ""
        self._out.info(f"phase: {self._phase} -> {phase}{why} at theta_hat = "
                       f"{number_text(s.theta_hat)}")
        self._phase = phase
        return phase

    # holds ----------------------------------------------------------------------------------
    def watch_input(self, wall: float) -> None:
        """The input timeout, checked at monotonic time ``wall``. Armed by the first valid
        sample: before it there is nothing to hold, and a theta sent then would be an answer
        to a sample nobody published."""
        timeout = self.settings["input_timeout"]
        if (wall - self._last_valid > timeout and self._taken_any and not self.stalled
                and self.enabled and self.active and not self.diverged):
            self.stalled = True
            self._out.warning(f"no valid y for {timeout} s: holding theta at "
                              f"theta_hat = {number_text(self.controller.status.theta_hat)}")
            self._hold(STALLED)

    def _hold(self, reason: str) -> None:
        if self.diverged:  # theta_hat is no use either: nothing to hold at
            return
        self._out.event(HOLD, reason)
        self._answer(self.controller.hold(), None)

    def enable(self, on: bool) -> str:
        """``~/enable``: what it did, in words."""
        if on and not self.enabled:
            self.enabled = True
            text = "enabled; resuming from theta_hat"
        elif not on and self.enabled:
            self.enabled = False
            self._hold(DISABLED)
            text = f"disabled; theta held at {number_text(self.controller.status.theta)}"
        else:
            text = "enabled" if self.enabled else "disabled"
        self._out.info(text)
        return text

    def activate(self, wall: float) -> None:
        """A managed controller becomes active: the input timeout counts from now, and the
        sample that came while inactive is answered at once."""
        self.active, self._last_valid = True, wall
        waiting, self._waiting = self._waiting, None
        if waiting is not None:
            self._offer(*waiting, wall)

    def deactivate(self) -> None:
        """Hold once (while the node can still publish), then take no samples."""
        if self.active and self.controller.status.samples:
            self._hold(INACTIVE)
        self.active = False
        self._out.info("inactive: theta held at theta_hat = "
                       f"{number_text(self.controller.status.theta_hat)}")

    def reset(self) -> str:
        # a diverged theta_hat is not kept: the reset is the way back from it
        keep = self.settings["reset_keeps_theta_hat"] and not self.diverged
        self.diverged = False
        self.controller.reset(keep)
        self._out.event(RESET, KEEPING_THETA_HAT if keep else "")
        text = f"reset; theta_hat = {number_text(self.controller.status.theta_hat)}"
        self._out.info(text)
        return text

    def seek(self) -> str:
        if self.diverged:
            text = "diverged: ~/reset first"
            self._out.info(text)
            return text
        self.controller.seek()
        self._out.event(SEEK)
        s = self.controller.status
        text = (f"seeking from theta_hat = {number_text(s.theta_hat)} "
                f"with amplitude {number_text(s.amplitude)}")
        self._out.info(text)
        return text

    # parameters -----------------------------------------------------------------------------
    def check_change(self, updates: dict) -> Change:
        """The parameters with ``updates`` (name: value), all checked together as at start;
        ConfigError or ValueError names the first one refused. Nothing is applied."""
        core, settings = dict(self.core_params), dict(self.settings)
        for name, value in updates.items():
            if name in CONTROLLER:
                core[name] = value
            elif name in settings:
                settings[name] = value
        config = EscConfig.from_params(core)
        settings = check_settings(settings)
        self.controller.check_reconfigure(config)
        for name in FIXED_SETTINGS:
            if settings[name] != self.settings[name]:
                raise ValueError(f"parameter '{name}' cannot change while configured")
        return Change(config, core, settings)

    def apply(self, change: Change) -> None:
        """New gains from the next sample on (the state, so theta, unchanged)."""
        self.config, self.core_params, self.settings = (change.config, change.core,
                                                         change.settings)
        self.controller.reconfigure(self.config)
        self._reach = _Reach(self.config)

    # diagnostics ----------------------------------------------------------------------------
    def diagnostics(self, wall: float) -> Diagnostics:
        s = self.controller.status
        stale_s = wall - self._last_valid
        converged = bool(np.all(s.amplitude <= self.settings["converged_amplitude"]))
        ok = False
        if not self.active:
            text = "inactive (lifecycle): theta held at theta_hat"
        elif not self.enabled:
            text = "disabled: theta held at theta_hat"
        elif self.diverged:
            text = "diverged: nothing sent until ~/reset (see the log)"
        elif self.stalled:
            text = f"stale input: no valid y for {stale_s:.1f} s"
        elif self.samples_received == 0:
            text = "waiting for the first y"
        else:
            ok = True
            text = s.phase if s.phase != SEEKING else "converged" if converged else SEEKING
        values = {
            "scheme": self.config.scheme, "theta_hat": number_text(s.theta_hat, ".9g"),
            "theta": number_text(s.theta, ".9g"), "amplitude": number_text(s.amplitude),
            "samples_received": str(self.samples_received),
            "samples_rejected": str(self.samples_rejected),
            "stale_seconds": f"{stale_s:.2f}", "clamped": str(s.clamped).lower(),
            "clamped_samples": str(self.clamped_samples),
            "converged": str(converged).lower(), "enabled": str(self.enabled).lower(),
            "active": str(self.active).lower(), "diverged": str(self.diverged).lower(),
            "phase": s.phase, "reseeks": str(s.reseeks),
        }
        if s.phase != SEEKING:
            values.update(settled_level=f"{s.settled_level:.9g}",
                          noise_std=f"{s.noise_std:.6g}",
                          probe_statistic=f"{s.probe_statistic:.6g}")
        if self.config.probe_tracking:
            values.update(tracking_steps=str(s.tracking_steps),
                          drift_rate=f"{s.drift_rate:.6g}", last_step=f"{s.last_step:.6g}",
                          probe_pause=f"{s.probe_pause:.6g}")
        return Diagnostics(ok, text, values)


class _Reach:
    """Where a theta may be sent: finite, and within ``RUNAWAY_AMPLITUDES`` initial dither
    amplitudes of theta_hat0 on every axis. Checked at every step, so floats for one axis
    and arrays for several, as the state holds theta."""

    def __init__(self, config: EscConfig) -> None:
        radius = RUNAWAY_AMPLITUDES * np.array(config.per_axis("a0"))
        self._centre, self._radius = ((config.theta_hat0, float(radius[0])) if config.axes == 1
                                      else (np.array(config.theta_hat0), radius))

    def contains(self, theta: AxisValue) -> bool:
        within = abs(theta - self._centre) <= self._radius  # False for NaN too
        return within if isinstance(within, bool) else bool(within.all())
