"""Controller node: subscribes ``y``, publishes ``theta`` and the scheme's internal signals.

Update policy: one controller step per received sample, at the node clock's time of arrival.
That is what makes the controller plant-agnostic: it needs no fixed rate, no lockstep and no
knowledge of who publishes ``y``; irregular sample intervals are integrated exactly by the core.
A fixed-rate timer on the latest sample would instead either drop samples (timer slower than
the plant) or integrate the same sample twice (timer faster), and add up to one period of delay.

With ``use_sim_time`` the time is the ``/clock`` time. A sample that arrives before the clock
has moved past the previous sample (its ``/clock`` tick is still in flight) is held, the newest
one only, and taken as soon as the clock advances; it is not integrated over a zero interval.
"""

from __future__ import annotations

import json

from rclpy.clock import JumpThreshold
from rclpy.duration import Duration
from rclpy.node import Node
from std_msgs.msg import Float64, String

from esc_ros.core import ConfigError, EscConfig, SampleRejected, make_controller
from esc_ros.core.config import PARAMETER_DESCRIPTIONS
from esc_ros.nodes.common import (
    DATA_QOS,
    LATCHED_QOS,
    NodeStartupError,
    declare_parameters,
    run_node,
)
from esc_ros.topics import CONTROLLER_SIGNALS


class ControllerNode(Node):
    NAME = "controller"

    def __init__(self) -> None:
        super().__init__(self.NAME)
        params = declare_parameters(self, PARAMETER_DESCRIPTIONS)
        try:
            self.config = EscConfig.from_params(params)
        except ConfigError as error:
            raise NodeStartupError(str(error)) from None
        self.controller = make_controller(self.config)
        self.samples_received = 0
        self.samples_rejected = 0
        self.samples_held = 0
        self._last_ns: int | None = None
        self._held_y: float | None = None

        self._theta_pub = self.create_publisher(Float64, "theta", DATA_QOS)
        self._theta_message = Float64()
        self._signal_pubs = [
            (field, self.create_publisher(Float64, f"~/{name}", DATA_QOS), Float64())
            for name, field in CONTROLLER_SIGNALS.items()
            if name != "gradient_estimate" or self.config.scheme == "scheme1"
        ]
        self._config_pub = self.create_publisher(String, "~/config", LATCHED_QOS)
        self._config_pub.publish(String(data=json.dumps(self.config.to_params())))
        self._clock_jump = self.get_clock().create_jump_callback(
            JumpThreshold(min_forward=Duration(nanoseconds=1), min_backward=None,
                          on_clock_change=False),
            post_callback=self._on_clock_advanced,
        )
        self.create_subscription(Float64, "y", self._on_y, DATA_QOS)
        self.get_logger().info(
            f"{self.config.scheme} ({self.config.goal}), w = {self.config.omega} rad/s, "
            f"a0 = {self.config.a0}, theta_hat0 = {self.config.theta_hat0}; one step per sample"
        )

    def _on_y(self, message: Float64) -> None:
        self.samples_received += 1
        now_ns = self.get_clock().now().nanoseconds
        if self._last_ns is not None and now_ns <= self._last_ns:
            self._held_y = message.data
            self.samples_held += 1
            return
        self._take(now_ns, message.data)

    def _on_clock_advanced(self, _jump) -> None:
        if self._held_y is not None:
            y, self._held_y = self._held_y, None
            self._take(self.get_clock().now().nanoseconds, y)

    def _take(self, t_ns: int, y: float) -> None:
        try:
            theta = self.controller.step(t_ns / 1e9, y)
        except SampleRejected as error:
            self.samples_rejected += 1
            self.get_logger().warning(f"sample rejected: {error}", throttle_duration_sec=5.0)
            return
        self._last_ns = t_ns
        # Signals first: a recorder then receives all of step k before the plant's next tick.
        signals = self.controller.signals
        for field, publisher, message in self._signal_pubs:
            message.data = getattr(signals, field)
            publisher.publish(message)
        self._theta_message.data = theta
        self._theta_pub.publish(self._theta_message)


def main(args: list[str] | None = None) -> int:
    return run_node(ControllerNode, args)
