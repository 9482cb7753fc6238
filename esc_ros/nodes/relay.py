"""Relay node: a lossy, slow link between a plant and a controller, for fault tests.

The kernel here has no netem qdisc, so link faults are made in the application: the relay
forwards ``upstream/y`` -> ``y`` (plant to controller) and ``theta`` -> ``upstream/theta``
(controller to plant), drops each message with probability ``loss`` (seeded) and delivers the
rest ``delay`` seconds later, in order. Start the plant with ``-r y:=upstream/y -r
theta:=upstream/theta``.
"""

from __future__ import annotations

import collections
import random
import time

from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.node import Node
from std_msgs.msg import Float64

from esc_common.parameters import Parameter
from esc_ros.nodes.common import (
    DATA_QOS,
    declare_settings,
    log_final,
    run_node,
)

PARAMETERS = (
    Parameter("loss", default=0.0, description="fraction of messages dropped", kind="float",
              minimum=0.0, maximum=1.0, exclusive_maximum=True),
    Parameter("delay", default=0.0, description="seconds each kept message is held back",
              kind="float", minimum=0.0),
    Parameter("seed", "int", 0, "seed of the drops"),
)
ROUTES = (("upstream/y", "y"), ("theta", "upstream/theta"))


class RelayNode(Node):
    NAME = "relay"
    PARAMETER_TABLES = (("", PARAMETERS, True),)  # start-up settings (declare_settings)

    def __init__(self) -> None:
        super().__init__(self.NAME)
        values = declare_settings(self, PARAMETERS)
        self._loss, self._delay = values["loss"], values["delay"]
        self._random = random.Random(values["seed"])
        self._queue: collections.deque = collections.deque()
        self.counts = {source: {"forwarded": 0, "dropped": 0} for source, _ in ROUTES}
        for source, target in ROUTES:
            publisher = self.create_publisher(Float64, target, DATA_QOS)
            self.create_subscription(
                Float64, source,
                lambda message, source=source, publisher=publisher:
                    self._on_message(source, publisher, message), DATA_QOS)
        self.create_timer(0.0005, self._deliver, clock=RosClock(clock_type=ClockType.STEADY_TIME))

    def _on_message(self, source: str, publisher, message: Float64) -> None:
        if self._random.random() < self._loss:
            self.counts[source]["dropped"] += 1
            return
        self._queue.append((time.monotonic() + self._delay, source, publisher, message))

    def _deliver(self) -> None:
        now = time.monotonic()
        while self._queue and self._queue[0][0] <= now:
            _due, source, publisher, message = self._queue.popleft()
            publisher.publish(message)
            self.counts[source]["forwarded"] += 1

    def close(self) -> None:
        log_final(self, "relay counts: " + ", ".join(
            f"{source} forwarded {c['forwarded']} dropped {c['dropped']}"
            for source, c in self.counts.items()))


def main(args: list[str] | None = None) -> int:
    return run_node(RelayNode, args)
