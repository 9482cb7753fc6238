"""Managed controller: the controller as a lifecycle node (``rclpy.lifecycle``), for machines
where an operator or a lifecycle manager decides when a controller may drive the plant.

It has the standard lifecycle services (``~/change_state``, ``~/get_state``,
``~/get_available_states``, ``~/get_available_transitions``, ``~/get_transition_graph``) and
publishes ``~/transition_event``, so ``ros2 lifecycle set /controller activate`` and nav2's
lifecycle manager drive it as they drive any managed node. What each transition does:

* unconfigured (at start): parameters declared, nothing else; no topic but the lifecycle ones.
  Every parameter may be set, read-only ones included; they are checked at configure.
* configure: the parameters are checked as the plain controller checks them at start (a bad
  one fails the transition with the same message, and the node stays unconfigured);
  ``state_file`` is restored; publishers, services, timers and the ``y`` subscription are made.
  Nothing is sent to the plant yet: ``theta`` and the signals are lifecycle publishers.
* activate: samples are taken from now on. The newest ``y`` that came while inactive is
  answered at once (a lockstep plant is waiting for that answer); a restored or held state
  resumes bumplessly (the dither restarts at angle 0 from theta_hat).
* deactivate: theta = theta_hat is published once on ``theta``, as the plain controller's hold
  does, and integration stops. Once, not latched: a plant keeps its last input, and a latched
  ``theta`` would hand a plant that starts later a value it did not ask for, which a lockstep
  plant would take as the answer to its first step. /diagnostics says "inactive".
* cleanup: checkpoint, then everything configure made is destroyed (back to unconfigured).
* shutdown (from any state): checkpoint if configured, release, and the process exits.
* an exception in a transition is logged with its cause and goes to ErrorProcessing, which
  releases everything and returns to unconfigured.

Live parameters change as on the plain controller while configured; read-only ones only
while unconfigured.
"""

from __future__ import annotations

import functools
import time
import traceback

from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from esc_ros.core import ConfigError
from esc_ros.nodes.common import DATA_QOS, NodeStartupError, run_node
from esc_ros.nodes.controller import ControllerBehaviour

SUCCESS, FAILURE, ERROR = (TransitionCallbackReturn.SUCCESS, TransitionCallbackReturn.FAILURE,
                           TransitionCallbackReturn.ERROR)
EXIT_DELAY_S = 0.5  # after shutdown: time for the service response to leave


def _transition(method):
    """rclpy turns an exception in a transition into ERROR without a word: say what it was."""

    @functools.wraps(method)
    def logged(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            return method(self, state)
        except Exception as error:  # noqa: BLE001 (any failure must reach ErrorProcessing)
            self.get_logger().error(
                f"{method.__name__.removeprefix('on_')} failed: {type(error).__name__}: "
                f"{error}\n{traceback.format_exc(limit=4)}")
            return ERROR

    return logged


class ManagedControllerNode(ControllerBehaviour, LifecycleNode):
    # every parameter may change while unconfigured: the runtime is built at configure
    PARAMETER_TABLES = tuple((title, table, False)
                             for title, table, _ in ControllerBehaviour.PARAMETER_TABLES)

    def __init__(self) -> None:
        super().__init__(self.NAME)
        self._declare()
        self.done = False
        self.get_logger().info("unconfigured; configure, then activate, to start "
                               f"(services {self.get_fully_qualified_name()}/change_state)")

    def _publisher(self, message_type, topic: str, qos):
        if qos is not None:
            return super()._publisher(message_type, topic, qos)
        return self._own(self.destroy_lifecycle_publisher,
                         self.create_lifecycle_publisher(message_type, topic, DATA_QOS))

    @_transition
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self._start(*self._read_parameters(), active=False)
        except (ConfigError, NodeStartupError) as error:
            self.get_logger().error(f"configure failed: {error}")
            self._release()
            return FAILURE
        return SUCCESS

    @_transition
    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        result = super().on_activate(state)  # enables the lifecycle publishers
        self.runtime.activate(time.monotonic())
        self.get_logger().info("active: taking samples")
        return result

    @_transition
    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.runtime.deactivate()
        return super().on_deactivate(state)

    @_transition
    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._checkpoint(final=True)
        self._release()
        return super().on_cleanup(state)

    @_transition
    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.runtime is not None:
            if self.runtime.active:
                self.runtime.deactivate()
            self._checkpoint(final=True)
            self._release()
        self.get_logger().info("finalized; exiting")
        wall = RosClock(clock_type=ClockType.STEADY_TIME)
        self._exit_timer = self.create_timer(EXIT_DELAY_S, self._exit, clock=wall)
        return super().on_shutdown(state)

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.get_logger().error(f"error processing (from {state.label}): releasing "
                                "everything; back to unconfigured")
        try:
            self._release()
        except Exception as error:  # noqa: BLE001 (nothing left to do but finalize)
            self.get_logger().error(f"release failed: {error}; finalizing")
            return FAILURE
        return SUCCESS

    def _exit(self) -> None:
        self.done = True


def main(args: list[str] | None = None) -> int:
    return run_node(ManagedControllerNode, args)
