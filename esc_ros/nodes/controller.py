"""Controller node: subscribes ``y``, publishes ``theta`` and the scheme's internal signals.

The signals of a step go out as one ``~/state`` message (std_msgs/Float64MultiArray, its
entries named by its layout: topics.state_entries; the names also latched on
``~/state_layout``), or with ``signal_topics`` one topic per signal (``~/theta_hat``, ...).

Update policy: one controller step per received sample, at the node clock's time of arrival.
That is what makes the controller plant-agnostic: it needs no fixed rate, no lockstep and no
knowledge of who publishes ``y``; irregular sample intervals are integrated exactly by the core.
A fixed-rate timer on the latest sample would instead either drop samples (timer slower than
the plant) or integrate the same sample twice (timer faster), and add up to one period of delay.

With ``use_sim_time`` the time is the ``/clock`` time. A sample that arrives before the clock
has moved past the previous sample (its ``/clock`` tick is still in flight) is held, the newest
one only, and taken as soon as the clock advances; a held sample that a newer one replaces is
counted as rejected.

Running on a real plant:
* NaN/Inf samples change nothing; they are counted and logged at a throttled rate.
* No valid sample for ``input_timeout`` wall seconds (once one came): theta is held at
  theta_hat, the state frozen, WARN on /diagnostics; the next sample resumes bumplessly.
* ``~/enable`` (std_srvs/SetBool): disabled holds theta at theta_hat the same way.
* ``~/reset`` (std_srvs/Trigger): back to the initial state (``reset_keeps_theta_hat``).
* ``~/seek`` (std_srvs/Trigger): start a new search from theta_hat now (core ``seek()``).
* ``~/phase`` (std_msgs/String, latched): seeking, settled or probing, published when it
  changes, before the theta of the same step (see core/supervisor.py).
* Parameters are validated by the core when set live; a refused change names the parameter
  and its range, and the node keeps its old values. Accepted gains apply at the next sample.
* ``state_file``: the whole state is saved atomically every ``checkpoint_interval`` s and at
  shutdown, and restored at start; a bad file stops the node unless ``start_fresh_on_bad_state``.
  A sample at exactly the restored last sample time is the plant sending again the step
  whose answer the kill lost: it is answered with the restored theta, not integrated again.
* /diagnostics (diagnostic_msgs/DiagnosticArray) about once a second.

For replay (analysis/replay.py), which must recompute every step exactly from a recording of
any run, lockstep or on a real plant's wall clock: ``~/sample`` gives each sample taken (its
time as stepped and y), ``~/event`` what else changed the state (start or restore, hold, seek,
reset, a resent answer) and ``~/config`` each configuration; all are recorded by default.
"""

from __future__ import annotations

import math
import time
from array import array
from collections.abc import Callable
from operator import attrgetter
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType, JumpThreshold
from rclpy.duration import Duration
from rclpy.node import Node
from std_msgs.msg import Float64, Float64MultiArray, String
from std_srvs.srv import SetBool, Trigger

from esc_ros.core import ConfigError, EscConfig, SampleRejected, make_controller
from esc_ros.core.axes import number_text
from esc_ros.core.base import EscController
from esc_ros.core.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from esc_ros.core.parameters import (
    CONTROLLER,
    CONTROLLER_NODE_PARAMETERS,
    CONTROLLER_PARAMETERS,
    by_name,
)
from esc_ros.core.sample_gate import Decision, SampleGate
from esc_ros.core.supervisor import SEEKING
from esc_ros.nodes.common import (
    DATA_QOS,
    EVENT_QOS,
    LATCHED_QOS,
    ClockCheck,
    NodeStartupError,
    axis_array_message,
    declare_table,
    log_final,
    refuse_undeclared_overrides,
    run_node,
    set_data,
    state_message,
)
from esc_ros.recording import metadata
from esc_ros.simulation import seconds
from esc_ros.topics import (
    AXIS_SIGNALS,
    HOLD,
    KEEPING_THETA_HAT,
    RESENT,
    RESET,
    RESTORED,
    SAMPLE_ENTRIES,
    SEEK,
    STARTED,
    STATE,
    event_text,
    state_entries,
)

SETTINGS = by_name(CONTROLLER_NODE_PARAMETERS)
FIXED_SETTINGS = tuple(name for name, p in SETTINGS.items() if not p.live)
DIAGNOSTIC_PERIOD_S = 1.0


class ControllerBehaviour:
    """What the controller does with samples, parameters, services and checkpoints; mixed
    into ``Node`` here and into ``LifecycleNode`` by the managed controller, which starts it
    at configure instead of at construction (``_start``) and releases it at cleanup."""

    NAME = "controller"
    controller: EscController | None = None
    active = True  # False: a managed controller not active (samples are kept, not taken)
    _clock_jump = None

    def _declare(self, read_only: bool | None = None) -> None:
        """Declare every parameter; validated on set, applied once accepted (as ros2/demos
        set_parameters_callback.py)."""
        declare_table(self, CONTROLLER_PARAMETERS, read_only)
        declare_table(self, CONTROLLER_NODE_PARAMETERS, read_only)
        refuse_undeclared_overrides(self)
        self._pending: tuple[EscConfig, dict, dict] | None = None
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

    def _read_parameters(self) -> tuple[EscConfig, dict, dict]:
        """(config, core parameters, settings) from the node's parameters; ConfigError names
        the first bad one."""
        core = {name: _plain(self.get_parameter(name).value) for name in CONTROLLER
                if self.get_parameter(name).value is not None}
        settings = self._check_settings(
            {name: self.get_parameter(name).value for name in SETTINGS})
        return EscConfig.from_params(core), core, settings

    def _start(self, config: EscConfig, core: dict, settings: dict) -> None:
        """Build the controller (restoring ``state_file``) and everything it talks through.
        NodeStartupError if the checkpoint is unusable."""
        self.config, self._core_params, self._settings = config, core, settings
        self.controller = make_controller(config)
        self.samples_received = self.samples_rejected = 0
        self.enabled, self.held, self.clamped_samples = True, False, 0
        self._last_valid = time.monotonic()
        self._taken_any = False
        self._waiting: tuple[int, float] | None = None  # the newest sample while not active
        self._entities: list[tuple[Callable, object]] = []
        self._state_file = Path(settings["state_file"]) if settings["state_file"] else None
        restored = self._restore()
        t_last = self.controller.status.t_last  # a restored run: time must go on from there
        self._gate = SampleGate(None if t_last is None else round(t_last * 1e9))

        self._signals_first = bool(self.get_parameter("use_sim_time").value)
        self._theta_pub, self._theta_message = self._output("theta", per_axis=True)
        names = self.controller.signal_names
        if settings["signal_topics"]:
            self._signal_pubs = [
                (name, *self._output(f"~/{name}", per_axis=name in AXIS_SIGNALS))
                for name in names]
            self._state_pub = None
        else:
            self._signal_pubs = []
            entries = state_entries(names, self.controller.axes, config.axis_names)
            self._state_pub = self._output_publisher(f"~/{STATE}", Float64MultiArray)
            self._state_message = state_message(entries)
            self._state_fields = attrgetter(*names)
            layout = self._own(self.destroy_publisher,
                               self.create_publisher(String, f"~/{STATE}_layout", LATCHED_QOS))
            layout.publish(String(data=",".join(entries)))
        # one Float64 per axis too, for plants whose drivers take one setpoint each
        self._axis_pubs = [(i, *self._output(f"theta/{name}", per_axis=False))
                           for i, name in enumerate(config.axis_names)]
        self._phase_pub = self._own(self.destroy_publisher,
                                    self.create_publisher(String, "~/phase", EVENT_QOS))
        self._phase = ""
        self._publish_phase()
        self._config_pub = self._own(self.destroy_publisher,
                                     self.create_publisher(String, "~/config", LATCHED_QOS))
        self._publish_config()
        self._sample_pub = self._output_publisher("~/sample", Float64MultiArray)
        self._sample_message = state_message(SAMPLE_ENTRIES)
        self._event_pub = self._own(self.destroy_publisher,
                                    self.create_publisher(String, "~/event", EVENT_QOS))
        if restored:  # the state replay must continue from (the file may not be at hand)
            self._publish_event(RESTORED, metadata.dumps(self.controller.get_state()))
        else:
            self._publish_event(STARTED)
        self._diagnostics_pub = self._own(
            self.destroy_publisher, self.create_publisher(DiagnosticArray, "/diagnostics", 10))
        for kind, name, callback in ((Trigger, "~/reset", self._on_reset),
                                     (SetBool, "~/enable", self._on_enable),
                                     (Trigger, "~/seek", self._on_seek)):
            self._own(self.destroy_service, self.create_service(kind, name, callback))
        wall = RosClock(clock_type=ClockType.STEADY_TIME)
        timers = [(0.1, self._watch_input), (DIAGNOSTIC_PERIOD_S, self._publish_diagnostics)]
        if self._state_file is not None:
            timers.append((settings["checkpoint_interval"], self._checkpoint))
        for period, callback in timers:
            self._own(self.destroy_timer, self.create_timer(period, callback, clock=wall))
        self._own(self.destroy_subscription,
                  self.create_subscription(Float64, "y", self._on_y, DATA_QOS))
        self._clock_check = ClockCheck(self, timer=False)
        self._own(self.destroy_timer, self.create_timer(1.0, self._clock_check.poll, clock=wall))
        self.get_logger().info(
            f"{config.scheme} ({config.goal}), w = {config.omega} rad/s, a0 = {config.a0}, "
            f"theta_hat0 = {config.theta_hat0}; one step per sample"
        )

    def _own(self, destroy: Callable, entity):
        """Remember an entity ``_start`` made, so that ``_release`` can destroy it."""
        self._entities.append((destroy, entity))
        return entity

    def _output(self, topic: str, per_axis: bool):
        """(publisher, reused message) of an output: std_msgs/Float64, or for a per-axis
        value of several axes std_msgs/Float64MultiArray with its one dimension labelled
        (the ros2_controllers convention for command vectors)."""
        if per_axis and self.controller.axes > 1:
            return (self._output_publisher(topic, Float64MultiArray),
                    axis_array_message(self.config.axis_names, self.controller.axes))
        return self._output_publisher(topic, Float64), Float64()

    def _output_publisher(self, topic: str, message_type):
        return self._own(self.destroy_publisher,
                         self.create_publisher(message_type, topic, DATA_QOS))

    def _release(self) -> None:
        """Destroy what ``_start`` made; the node is left as before it (managed cleanup)."""
        self._watch_clock(False)
        for destroy, entity in reversed(getattr(self, "_entities", [])):
            destroy(entity)
        self._entities = []
        self.controller = None

    # parameters -----------------------------------------------------------------------------
    @staticmethod
    def _check_settings(settings: dict) -> dict:
        return {name: SETTINGS[name].check(value) for name, value in settings.items()}

    def _validate_parameters(self, parameters) -> SetParametersResult:
        """The new values, all together, checked by the same code as at start; nothing is
        applied here (another callback may still refuse the change). A managed controller
        that is not configured takes any value: configure checks them all."""
        if self.controller is None:
            return SetParametersResult(successful=True)
        core, settings = dict(self._core_params), dict(self._settings)
        for parameter in parameters:
            value = _plain(parameter.value)
            if parameter.name in CONTROLLER:
                core[parameter.name] = value
            elif parameter.name in settings:
                settings[parameter.name] = value
        try:
            config = EscConfig.from_params(core)
            settings = self._check_settings(settings)
            self.controller.check_reconfigure(config)
            for name in FIXED_SETTINGS:  # read-only descriptors refuse them on the plain node
                if settings[name] != self._settings[name]:
                    raise ValueError(f"parameter '{name}' cannot change while configured")
        except (ConfigError, ValueError) as error:
            self.get_logger().warning(f"parameter change refused: {error}")
            return SetParametersResult(successful=False, reason=str(error))
        self._pending = (config, core, settings)
        return SetParametersResult(successful=True)

    def _apply_parameters(self, _parameters) -> None:
        if self._pending is None:
            return
        (self.config, self._core_params, self._settings), self._pending = self._pending, None
        self.controller.reconfigure(self.config)
        self._publish_config()

    def _publish_config(self) -> None:
        self._config_pub.publish(String(data=metadata.dumps(self.config.to_params())))

    # samples --------------------------------------------------------------------------------
    def _on_y(self, message: Float64) -> None:
        self.samples_received += 1
        if not math.isfinite(message.data):
            self._reject(f"y = {message.data!r} is not finite")
            return
        if not self.active:  # taken at activation: a lockstep plant waits for its answer
            self._waiting = (self.get_clock().now().nanoseconds, message.data)
            return
        self._offer(self.get_clock().now().nanoseconds, message.data)

    def _offer(self, now_ns: int, y: float, in_jump_callback: bool = False) -> None:
        if self._gate.last_ns is not None and now_ns < self._gate.last_ns:
            self._clock_check.went_back(self._gate.last_ns, now_ns)
        decision = self._gate.offer(now_ns, y)
        if decision is Decision.ANSWER_RESTORED:
            # A plant that never got the answer to the step the checkpoint holds sends that
            # step again, and its clock will not move on until it is answered.
            self._last_valid, self._taken_any = time.monotonic(), True
            self._publish_event(RESENT)
            self._publish(self.controller.status.theta)
        elif decision is not Decision.TAKE:
            if decision is Decision.HOLD_REPLACING:
                self._reject("sample time does not advance (a newer sample replaced it)")
            self._watch_clock(True)
        else:
            if not in_jump_callback:
                self._watch_clock(False)
            self._take(now_ns, y)

    def _watch_clock(self, watch: bool) -> None:
        """Have the next clock advance call back, only while samples are being held: a jump
        callback on every /clock tick would cost a Python call per lockstep step. It is
        removed here, never inside the callback, where rcl is iterating over its callbacks."""
        if watch and self._clock_jump is None:
            self._clock_jump = self.get_clock().create_jump_callback(
                JumpThreshold(min_forward=Duration(nanoseconds=1), min_backward=None,
                              on_clock_change=False),
                post_callback=self._on_clock_advanced,
            )
        elif not watch and self._clock_jump is not None:
            self._clock_jump.unregister()
            self._clock_jump = None

    def _on_clock_advanced(self, _jump) -> None:
        y = self._gate.release()
        if y is not None:
            self._offer(self.get_clock().now().nanoseconds, y, in_jump_callback=True)

    def _reject(self, reason: str) -> None:
        self.samples_rejected += 1
        self.get_logger().warning(f"sample rejected: {reason} ({self.samples_rejected} so far)",
                                  throttle_duration_sec=5.0)

    def _take(self, t_ns: int, y: float) -> None:
        self._last_valid = time.monotonic()
        self._taken_any = True
        if not self.enabled:
            return
        if self.held:
            self.held = False
            self.get_logger().info("samples are back; resuming")
        t = seconds(t_ns)
        try:
            theta = self.controller.step(t, y)
        except SampleRejected as error:
            self._reject(str(error))
            return
        self._gate.taken(t_ns)
        self.clamped_samples += self.controller.clamped
        self._sample_message.data = array("d", (t, y))
        self._publish(theta, self._sample_message)

    def _publish_event(self, kind: str, detail: str = "") -> None:
        self._event_pub.publish(String(data=event_text(kind, detail)))

    def _hold(self, reason: str) -> None:
        """theta = theta_hat, dither stopped, state frozen until the next sample."""
        self._publish_event(HOLD, reason)
        self._publish(self.controller.hold())

    def _publish(self, theta: float, sample: Float64MultiArray | None = None) -> None:
        # On sim time the signals go first, so all of step k is published before the plant's
        # next /clock tick (a recorder stamps by that order); on the wall clock theta goes
        # first, for the shortest y -> theta latency. The sample taken, if any, always comes
        # before the state and the phase it led to (replay dates a phase by it).
        set_data(self._theta_message, theta)
        if not self._signals_first:
            self._publish_theta(theta)
        if sample is not None:
            self._sample_pub.publish(sample)
        signals = self.controller.signals
        if self._state_pub is not None:
            values = self._state_fields(signals)
            self._state_message.data = array(
                "d", values if self.controller.axes == 1 else np.hstack(values).tobytes())
            self._state_pub.publish(self._state_message)
        for field, publisher, message in self._signal_pubs:
            set_data(message, getattr(signals, field))
            publisher.publish(message)
        if signals.phase != self._phase:
            self._publish_phase()
        if self._signals_first:
            self._publish_theta(theta)

    def _publish_theta(self, theta) -> None:
        self._theta_pub.publish(self._theta_message)
        for axis, publisher, message in self._axis_pubs:
            message.data = float(theta[axis])
            publisher.publish(message)

    def _publish_phase(self) -> None:
        phase = self.controller.phase
        if self._phase and phase != self._phase:
            s = self.controller.status
            detail = f" ({s.last_trigger})" if phase == SEEKING and s.last_trigger else ""
            self.get_logger().info(f"phase: {self._phase} -> {phase}{detail} at theta_hat = "
                                   f"{number_text(s.theta_hat)}")
        self._phase = phase
        self._phase_pub.publish(String(data=phase))

    def _watch_input(self) -> None:
        # Armed by the first valid sample: before it there is nothing to hold, and a theta
        # sent then would be an answer to a sample nobody published.
        stale = time.monotonic() - self._last_valid > self._settings["input_timeout"]
        if stale and self._taken_any and not self.held and self.enabled and self.active:
            self.held = True
            self.get_logger().warning(
                f"no valid y for {self._settings['input_timeout']} s: holding theta at "
                f"theta_hat = {number_text(self.controller.status.theta_hat)}")
            self._hold("input timeout")

    # services -------------------------------------------------------------------------------
    def _on_reset(self, _request, response):
        keep = self._settings["reset_keeps_theta_hat"]
        self.controller.reset(keep)
        self._publish_event(RESET, KEEPING_THETA_HAT if keep else "")
        response.success = True
        status = self.controller.status
        response.message = f"reset; theta_hat = {number_text(status.theta_hat)}"
        self.get_logger().info(response.message)
        return response

    def _on_seek(self, _request, response):
        self.controller.seek()
        self._publish_event(SEEK)
        response.success = True
        status = self.controller.status
        response.message = (f"seeking from theta_hat = {number_text(status.theta_hat)} "
                            f"with amplitude {number_text(status.amplitude)}")
        self.get_logger().info(response.message)
        return response

    def _on_enable(self, request, response):
        if request.data and not self.enabled:
            self.enabled = True
            response.message = "enabled; resuming from theta_hat"
        elif not request.data and self.enabled:
            self.enabled = False
            self._hold("disabled")
            held = self.controller.status.theta
            response.message = f"disabled; theta held at {number_text(held)}"
        else:
            response.message = "enabled" if self.enabled else "disabled"
        response.success = True
        self.get_logger().info(response.message)
        return response

    # diagnostics and checkpoints -------------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        s = self.controller.status
        stale_s = time.monotonic() - self._last_valid
        converged = bool(np.all(s.amplitude <= self._settings["converged_amplitude"]))
        if not self.active:
            level, text = DiagnosticStatus.WARN, "inactive (lifecycle): theta held at theta_hat"
        elif not self.enabled:
            level, text = DiagnosticStatus.WARN, "disabled: theta held at theta_hat"
        elif self.held:
            level, text = DiagnosticStatus.WARN, f"stale input: no valid y for {stale_s:.1f} s"
        elif self.samples_received == 0:
            level, text = DiagnosticStatus.WARN, "waiting for the first y"
        else:
            level = DiagnosticStatus.OK
            text = s.phase if s.phase != SEEKING else "converged" if converged else SEEKING
        values = {
            "scheme": self.config.scheme, "theta_hat": number_text(s.theta_hat, ".9g"),
            "theta": number_text(s.theta, ".9g"), "amplitude": number_text(s.amplitude),
            "samples_received": str(self.samples_received),
            "samples_rejected": str(self.samples_rejected),
            "stale_seconds": f"{stale_s:.2f}", "clamped": str(s.clamped).lower(),
            "clamped_samples": str(self.clamped_samples),
            "converged": str(converged).lower(), "enabled": str(self.enabled).lower(),
            "active": str(self.active).lower(),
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
        status = DiagnosticStatus(level=level, name=f"{self.get_fully_qualified_name()}: ESC",
                                  message=text, hardware_id=self.config.scheme,
                                  values=[KeyValue(key=k, value=v) for k, v in values.items()])
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics_pub.publish(array)

    def _restore(self) -> bool:
        """Whether the state came from ``state_file``."""
        if self._state_file is None or not self._state_file.exists():
            return False
        try:
            load_checkpoint(self._state_file, self.controller)
        except CheckpointError as error:
            if not self._settings["start_fresh_on_bad_state"]:
                raise NodeStartupError(f"{error} (set start_fresh_on_bad_state:=true to start "
                                       "from the initial state instead)") from None
            self.get_logger().warning(f"{error}; starting from the initial state")
            return False
        s = self.controller.status
        self.get_logger().info(f"restored {self._state_file}: theta_hat = "
                               f"{number_text(s.theta_hat)}, amplitude = "
                               f"{number_text(s.amplitude)}")
        return True

    def _checkpoint(self, final: bool = False) -> None:
        """Save the state; a failed write (disk full, folder gone) is logged and retried at
        the next interval: losing a checkpoint must not stop a controller that runs a plant."""
        if self._state_file is None or not self.controller.status.samples:
            return
        try:
            save_checkpoint(self._state_file, self.controller)
        except OSError as error:
            text = f"checkpoint to {self._state_file} failed: {error}"
            if final:
                log_final(self, text, error=True)
            else:
                self.get_logger().error(f"{text}; trying again in "
                                        f"{self._settings['checkpoint_interval']} s",
                                        throttle_duration_sec=60.0)
            return
        if final:
            log_final(self, f"saved {self._state_file}")

    def close(self) -> None:
        if self.controller is not None:
            self._checkpoint(final=True)


class ControllerNode(ControllerBehaviour, Node):
    """The controller as a plain node: started at construction, stepping from the first y."""

    def __init__(self) -> None:
        super().__init__(self.NAME)
        self._declare()
        try:
            self._start(*self._read_parameters())
        except ConfigError as error:
            raise NodeStartupError(str(error)) from None


def _plain(value):
    """A parameter value as the config takes it (rclpy arrays become lists)."""
    return list(value) if isinstance(value, (list, tuple)) else value


def main(args: list[str] | None = None) -> int:
    return run_node(ControllerNode, args)
