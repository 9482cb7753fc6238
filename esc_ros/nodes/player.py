"""Player node: plays a recording's y samples back onto the graph, like ``ros2 bag play``.

``mode: rate`` publishes each y at its recorded time, scaled by ``rate``, and ``/clock`` with
the recorded time, so a controller on ``use_sim_time`` sees the original timing.
``mode: lockstep`` publishes ``/clock`` = t_k and y_k, then waits for the controller's theta
before the next sample: the recorded run replayed exactly through a live controller.
"""

from __future__ import annotations

import time

from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64

from esc_common.parameters import Parameter
from esc_ros.nodes.common import (
    DATA_QOS,
    NodeStartupError,
    clock_message,
    declare_settings,
    run_node,
)
from esc_ros.recording.reader import RunReadError, read_run

PARAMETERS = (
    Parameter("input", "str", None, "the .mcap file to play (required)"),
    Parameter("topic", "str", "/y", "the recorded topic of the samples"),
    Parameter("mode", "str", "rate", "rate (recorded timing scaled by rate) or lockstep (wait "
              "for each theta)", choices=("rate", "lockstep")),
    Parameter("rate", default=1.0, description="playback speed factor for mode rate",
              kind="float", minimum=0.0, exclusive_minimum=True),
    Parameter("start_delay", default=1.0, description="wall seconds between finding a "
              "controller and the first sample", kind="float", minimum=0.0),
)


class PlayerNode(Node):
    NAME = "player"
    PARAMETER_TABLES = (("", PARAMETERS, True),)  # start-up settings (declare_settings)

    def __init__(self) -> None:
        super().__init__(self.NAME)
        values = declare_settings(self, PARAMETERS)
        if not values.get("input"):
            raise NodeStartupError("parameter 'input' is missing: give the .mcap path")
        rate = values["rate"]
        try:
            series = read_run(values["input"])[values["topic"]]
        except RunReadError as error:
            raise NodeStartupError(str(error)) from None
        self._times = series.t_ns.tolist()
        self._values = series.values.tolist()
        self._mode, self._rate = values["mode"], float(rate)
        self._start_delay = float(values["start_delay"])
        self.done = False
        self.exit_status = 0
        self._next = 0
        self._ready_since: float | None = None
        self._started_wall = 0.0
        self._y_pub = self.create_publisher(Float64, "y", DATA_QOS)
        self._clock_pub = self.create_publisher(Clock, "/clock", DATA_QOS)
        self._theta_sub = self.create_subscription(Float64, "theta", self._on_theta, DATA_QOS)
        wall = RosClock(clock_type=ClockType.STEADY_TIME)
        self._wall_clock = wall
        self.create_timer(0.001 if self._mode == "rate" else 0.05, self._tick, clock=wall)
        self.get_logger().info(f"playing {len(self._times)} samples of {values['topic']} from "
                               f"{values['input']} ({self._mode})")

    def _publish(self, k: int) -> None:
        self._clock_pub.publish(clock_message(self._times[k]))
        self._y_pub.publish(Float64(data=self._values[k]))

    def _tick(self) -> None:
        now = time.monotonic()
        if self._started_wall == 0.0:
            ready = self._theta_sub.get_publisher_count() > 0 and \
                self._y_pub.get_subscription_count() > 0
            self._ready_since = (self._ready_since or now) if ready else None
            if self._ready_since is None or now - self._ready_since < self._start_delay:
                return
            self._started_wall = now
            self._publish(0)
            self._next = 1
            return
        if self._mode != "rate":
            return
        elapsed_ns = (now - self._started_wall) * self._rate * 1e9
        while self._next < len(self._times) and \
                self._times[self._next] - self._times[0] <= elapsed_ns:
            self._publish(self._next)
            self._next += 1
        self._check_done()

    def _on_theta(self, _message: Float64) -> None:
        if self._mode == "lockstep" and self._started_wall and not self.done:
            if self._next < len(self._times):
                self._publish(self._next)
            self._next += 1
            self._check_done()

    def _check_done(self) -> None:
        if self._next >= len(self._times) + (self._mode == "lockstep"):
            self.get_logger().info(f"played {len(self._times)} samples")
            self.done = True


def main(args: list[str] | None = None) -> int:
    return run_node(PlayerNode, args)
