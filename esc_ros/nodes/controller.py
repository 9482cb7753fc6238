"""Controller node: subscribes ``y``, publishes ``theta`` and the scheme's internal signals.

What it publishes, and in which order: nodes/controller_outputs.py.

Update policy: one controller step per received sample, at the node clock's time of arrival.
That is what makes the controller plant-agnostic: it needs no fixed rate, no lockstep and no
knowledge of who publishes ``y``; irregular sample intervals are integrated exactly by the core.
A fixed-rate timer on the latest sample would instead either drop samples (timer slower than
the plant) or integrate the same sample twice (timer faster), and add up to one period of delay.

With ``use_sim_time`` the time is the ``/clock`` time; a sample that arrives before its
``/clock`` tick waits for the clock to move (core/sample_gate.py).

What it does with samples, a quiet input, ``~/enable`` (std_srvs/SetBool), ``~/reset`` and
``~/seek`` (std_srvs/Trigger), live parameter changes and ``state_file`` checkpoints is
core/runtime.py's (tested there offline); this node wires topics, services, timers and
parameters to it. A refused parameter change names the parameter and its range and keeps the
old values; accepted gains apply at the next sample. For exact replay of any run, lockstep or
on a real plant's wall clock, ``~/sample``, ``~/event`` and ``~/config`` say what was taken,
what else changed the state and each configuration (analysis/replay.py).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType, JumpThreshold
from rclpy.duration import Duration
from rclpy.node import Node
from std_msgs.msg import Float64
from std_srvs.srv import SetBool, Trigger

from esc_ros.core import ConfigError, EscConfig, make_controller
from esc_ros.core.base import EscSignals
from esc_ros.core.checkpoint import CheckpointError
from esc_ros.core.parameters import CONTROLLER, CONTROLLER_PARAMETERS
from esc_ros.core.runtime import (
    CONTROLLER_NODE_PARAMETERS,
    RESTORED,
    SETTINGS,
    STARTED,
    ControllerRuntime,
    check_settings,
)
from esc_ros.nodes.common import (
    DATA_QOS,
    ClockCheck,
    NodeStartupError,
    declare_table,
    log_final,
    refuse_undeclared_overrides,
    run_node,
)
from esc_ros.nodes.controller_outputs import ControllerOutputs
from esc_ros.recording import metadata

DIAGNOSTIC_PERIOD_S = 1.0
INPUT_CHECK_PERIOD_S = 0.1


class ControllerBehaviour:
    """The controller's topics, services, timers and parameters around its runtime (the
    runtime's Outlet); mixed into ``Node`` here and into ``LifecycleNode`` by the managed
    controller, which starts it at configure instead of at construction (``_start``) and
    releases it at cleanup."""

    NAME = "controller"
    # (title, table, read_only: None for each entry's own live flag), for --help and _declare
    PARAMETER_TABLES = ((" (the ESC core)", CONTROLLER_PARAMETERS, None),
                        (" (the node)", CONTROLLER_NODE_PARAMETERS, None))
    runtime: ControllerRuntime | None = None
    _clock_jump = None

    def _declare(self) -> None:
        """Declare every parameter; validated on set, applied once accepted (as ros2/demos
        set_parameters_callback.py)."""
        for _title, table, read_only in self.PARAMETER_TABLES:
            declare_table(self, table, read_only)
        refuse_undeclared_overrides(self)
        self._pending = None
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

    def _read_parameters(self) -> tuple[EscConfig, dict, dict]:
        """(config, core parameters, settings) from the node's parameters; ConfigError names
        the first bad one."""
        core = {name: _plain(self.get_parameter(name).value) for name in CONTROLLER
                if self.get_parameter(name).value is not None}
        settings = check_settings({name: self.get_parameter(name).value for name in SETTINGS})
        return EscConfig.from_params(core), core, settings

    def _start(self, config: EscConfig, core: dict, settings: dict, active: bool = True) -> None:
        """Build the runtime (restoring ``state_file``) and everything it talks through.
        NodeStartupError if the checkpoint is unusable."""
        self._entities: list[tuple[Callable, object]] = []
        controller = make_controller(config)
        self._outputs = ControllerOutputs(controller, self._publisher, settings["signal_topics"],
                                          signals_first=self.get_parameter("use_sim_time").value)
        self.runtime = ControllerRuntime(controller, core, settings, self, time.monotonic(),
                                         active)
        self._state_file = Path(settings["state_file"]) if settings["state_file"] else None
        try:
            restored = self.runtime.restore(self._state_file)
        except CheckpointError as error:
            raise NodeStartupError(str(error)) from None
        self._outputs.phase(controller.phase)
        self._outputs.config(config)
        if restored:  # the state replay must continue from (the file may not be at hand)
            self.event(RESTORED, metadata.dumps(controller.get_state()))
        else:
            self.event(STARTED)
        for kind, name, callback in ((Trigger, "~/reset", self._on_reset),
                                     (SetBool, "~/enable", self._on_enable),
                                     (Trigger, "~/seek", self._on_seek)):
            self._own(self.destroy_service, self.create_service(kind, name, callback))
        self._clock_check = ClockCheck(self, timer=False)
        timers = [(INPUT_CHECK_PERIOD_S, lambda: self.runtime.watch_input(time.monotonic())),
                  (DIAGNOSTIC_PERIOD_S, self._publish_diagnostics),
                  (1.0, self._clock_check.poll)]
        if self._state_file is not None:
            timers.append((settings["checkpoint_interval"], self._checkpoint))
        wall = RosClock(clock_type=ClockType.STEADY_TIME)
        for period, callback in timers:
            self._own(self.destroy_timer, self.create_timer(period, callback, clock=wall))
        self._own(self.destroy_subscription,
                  self.create_subscription(Float64, "y", self._on_y, DATA_QOS))
        self.get_logger().info(
            f"{config.scheme} ({config.goal}), w = {config.omega} rad/s, a0 = {config.a0}, "
            f"theta_hat0 = {config.theta_hat0}; one step per sample")

    def _own(self, destroy: Callable, entity):
        """Remember an entity ``_start`` made, so that ``_release`` can destroy it."""
        self._entities.append((destroy, entity))
        return entity

    def _publisher(self, message_type, topic: str, qos):
        """A publisher ``_release`` destroys; a data output (``theta``, the signals) when qos
        is None, which the managed controller makes a lifecycle publisher."""
        return self._own(self.destroy_publisher,
                         self.create_publisher(message_type, topic, qos or DATA_QOS))

    def _release(self) -> None:
        """Destroy what ``_start`` made; the node is left as before it (managed cleanup)."""
        self.wait_for_clock(False)
        for destroy, entity in reversed(getattr(self, "_entities", [])):
            destroy(entity)
        self._entities = []
        self.runtime = None

    # parameters -----------------------------------------------------------------------------
    def _validate_parameters(self, parameters) -> SetParametersResult:
        """The new values, all together, checked by the same code as at start; nothing is
        applied here (another callback may still refuse the change). A managed controller
        that is not configured takes any value: configure checks them all."""
        if self.runtime is None:
            return SetParametersResult(successful=True)
        try:
            self._pending = self.runtime.check_change(
                {parameter.name: _plain(parameter.value) for parameter in parameters})
        except (ConfigError, ValueError) as error:
            self.get_logger().warning(f"parameter change refused: {error}")
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, _parameters) -> None:
        if self._pending is not None:
            self.runtime.apply(self._pending)
            self._pending = None
            self._outputs.config(self.runtime.config)

    # samples, and the runtime's outlet --------------------------------------------------------
    def _on_y(self, message: Float64) -> None:
        self.runtime.receive(self.get_clock().now().nanoseconds, message.data, time.monotonic())

    def answer(self, theta, sample: tuple[float, float] | None, phase: str | None,
               signals: EscSignals) -> None:
        self._outputs.answer(theta, sample, phase, signals)

    def clock_went_back(self, from_ns: int, to_ns: int) -> None:
        self._clock_check.went_back(from_ns, to_ns)

    def event(self, kind: str, detail: str = "") -> None:
        self._outputs.event(kind, detail)

    def info(self, text: str) -> None:
        self.get_logger().info(text)

    def warning(self, text: str) -> None:  # a call site of its own: rclpy keys loggers by it
        self.get_logger().warning(text)

    def wait_for_clock(self, wait: bool) -> None:
        """Have the next clock advance call back, only while a sample waits: a jump callback
        on every /clock tick would cost a Python call per lockstep step. It is removed here,
        never inside the callback, where rcl is iterating over its callbacks."""
        if wait and self._clock_jump is None:
            self._clock_jump = self.get_clock().create_jump_callback(
                JumpThreshold(min_forward=Duration(nanoseconds=1), min_backward=None,
                              on_clock_change=False),
                post_callback=lambda _jump: self.runtime.clock_advanced(
                    self.get_clock().now().nanoseconds, time.monotonic()))
        elif not wait and self._clock_jump is not None:
            self._clock_jump.unregister()
            self._clock_jump = None

    # services, diagnostics and checkpoints ----------------------------------------------------
    def _on_reset(self, _request, response):
        response.success, response.message = True, self.runtime.reset()
        return response

    def _on_seek(self, _request, response):
        response.success, response.message = True, self.runtime.seek()
        return response

    def _on_enable(self, request, response):
        response.success, response.message = True, self.runtime.enable(request.data)
        return response

    def _publish_diagnostics(self) -> None:
        self._outputs.diagnostics(self.runtime.diagnostics(time.monotonic()),
                                  f"{self.get_fully_qualified_name()}: ESC",
                                  self.get_clock().now().to_msg())

    def _checkpoint(self, final: bool = False) -> None:
        """Save the state; a failed write (disk full, folder gone) is logged and retried at
        the next interval: losing a checkpoint must not stop a controller that runs a plant."""
        if self._state_file is None:
            return
        try:
            saved = self.runtime.save(self._state_file)
        except OSError as error:
            text = f"checkpoint to {self._state_file} failed: {error}"
            if final:
                log_final(self, text, error=True)
            else:
                self.get_logger().error(f"{text}; trying again in "
                                        f"{self.runtime.settings['checkpoint_interval']} s",
                                        throttle_duration_sec=60.0)
            return
        if final and saved:
            log_final(self, f"saved {self._state_file}")

    def close(self) -> None:
        if self.runtime is not None:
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
