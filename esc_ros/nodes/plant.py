"""Plant node: wraps a ``plant_sim`` model; publishes ``y`` and ``~/u``, subscribes ``theta``.

``mode: lockstep`` (simulation): the plant owns time. It publishes ``/clock`` = t_k and y_k,
waits for the controller's theta_k, integrates dt with theta_k held and repeats, so a run is
deterministic and as fast as DDS allows. While it waits it never hangs silently: it resends
``/clock`` (its subscribers take it best effort) after a short pause, warns every
``response_timeout`` wall seconds, and when a new controller appears (a restart) it resends
step k to it. The sequence is the one ``esc_ros simulate`` runs offline.

``mode: realtime``: a wall-clock timer every dt integrates with the latest theta received and
publishes y; no ``/clock``.
"""

from __future__ import annotations

import time
from collections import deque

from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64, String

from esc_ros.nodes.common import (
    DATA_QOS,
    LATCHED_QOS,
    NodeStartupError,
    clock_message,
    declare_table,
    log_final,
    refuse_undeclared_overrides,
    run_node,
)
from esc_ros.recording import metadata
from esc_ros.simulation import seconds, to_nanoseconds
from plant_sim.config import PLANT_PARAMETERS, PlantConfig

CLOCK_RESEND_S = 0.05
STATS_SAMPLES = 100_000


class PlantNode(Node):
    NAME = "plant"

    def __init__(self) -> None:
        super().__init__(self.NAME)
        values = declare_table(self, PLANT_PARAMETERS)
        refuse_undeclared_overrides(self)
        try:
            self.config = PlantConfig.from_params(values)
            self.plant = self.config.build()
            self._dt_ns = to_nanoseconds(self.config.dt)
        except ValueError as error:
            raise NodeStartupError(str(error)) from None
        self._end_ns = round(self.config.duration * 1e9)
        self.exit_status = 0
        self.done = False
        self.step = 0
        self.retries = 0
        self._t_ns = 0
        self._theta = 0.0
        self._output = self.plant.output()
        self._awaiting = False
        self._sent_at = 0.0
        self._warned_at = 0.0
        self._started = self._progress_at = 0.0
        self._ready_since: float | None = None
        self._controllers = self._y_readers = 0
        # The plant's own timers run on the wall clock even if use_sim_time is set for it:
        # in lockstep it is the source of /clock, and in realtime it is the real process.
        self._wall = RosClock(clock_type=ClockType.STEADY_TIME)

        self._y_pub = self.create_publisher(Float64, "y", DATA_QOS)
        self._u_pub = self.create_publisher(Float64, "~/u", DATA_QOS)
        config_pub = self.create_publisher(String, "~/config", LATCHED_QOS)
        config_pub.publish(String(data=metadata.dumps(self.config.to_params())))
        self._theta_sub = self.create_subscription(Float64, "theta", self._on_theta, DATA_QOS)
        if self.config.mode == "lockstep":
            self._clock_pub = self.create_publisher(Clock, "/clock", DATA_QOS)
            self.create_timer(0.01, self._watch, clock=self._wall)
        else:
            self._started = self._last_tick = time.monotonic()
            self._intervals: deque[float] = deque(maxlen=STATS_SAMPLES)
            self._latencies: deque[float] = deque(maxlen=STATS_SAMPLES)
            self._y_sent_at: float | None = None
            self.create_timer(self.config.dt, self._realtime_tick, clock=self._wall)
        self.get_logger().info(
            f"{self.config.model} plant, {self.config.mode}, dt = {self.config.dt} s, "
            f"duration = {self.config.duration or 'unlimited'} s"
        )

    # lockstep -------------------------------------------------------------------------------
    def _ready_to_start(self) -> bool:
        return (self._y_pub.get_subscription_count() >= self.config.wait_for_subscribers
                and self._theta_sub.get_publisher_count() >= 1)

    def _watch(self) -> None:
        """Start when subscribers are there; while waiting for theta, resend and warn."""
        now = time.monotonic()
        if self.step == 0 and not self._awaiting:
            if not self._ready_to_start():
                self._ready_since = None
            elif self._ready_since is None:
                self._ready_since = now
            elif now - self._ready_since >= self.config.start_delay:
                self._controllers = self._theta_sub.get_publisher_count()
                self._y_readers = self._y_pub.get_subscription_count()
                self._started = self._progress_at = now
                self._publish_sample()
            return
        self._log_progress(now)
        if not self._awaiting:
            return
        controllers = self._theta_sub.get_publisher_count()
        y_readers = self._y_pub.get_subscription_count()
        # A new controller shows as a new theta writer and a new y reader, discovered in
        # either order; step k is resent once both are there, or the resent y could reach
        # nobody. The baselines follow departures down, so a restart counts as new.
        if controllers > self._controllers and y_readers > self._y_readers:
            self.get_logger().info(f"a controller appeared; resending step {self.step}")
            self.retries += 1
            self._publish_sample()
            self._controllers, self._y_readers = controllers, y_readers
        else:
            self._controllers = min(self._controllers, controllers)
            self._y_readers = min(self._y_readers, y_readers)
        waited = now - self._sent_at
        if waited >= CLOCK_RESEND_S:
            self._publish_clock()
        if waited >= self.config.response_timeout and now - self._warned_at >= \
                self.config.response_timeout:
            self._warned_at = now
            self.get_logger().warning(
                f"no theta for step {self.step} (t = {seconds(self._t_ns):.3f} s) after "
                f"{waited:.1f} s; {controllers} controller(s) connected; waiting"
            )

    def _log_progress(self, now: float) -> None:
        interval = self.config.progress_interval
        if interval and now - self._progress_at >= interval:
            rate = self.step / (now - self._started)
            self.get_logger().info(
                f"progress: t = {seconds(self._t_ns):.1f} s of {self.config.duration or '-'} s, "
                f"{rate:.0f} steps/s"
            )
            self._progress_at = now

    def _publish_clock(self) -> None:
        self._clock_pub.publish(clock_message(self._t_ns))

    def _publish_sample(self) -> None:
        self._publish_clock()
        self._y_pub.publish(Float64(data=self._output.y))
        self._u_pub.publish(Float64(data=self._output.u))
        self._awaiting = True
        self._sent_at = time.monotonic()

    def _on_theta(self, message: Float64) -> None:
        self._theta = message.data
        if self.config.mode != "lockstep":
            if self._y_sent_at is not None:  # the first theta after a y answers it
                self._latencies.append(time.monotonic() - self._y_sent_at)
                self._y_sent_at = None
            return
        if not self._awaiting:
            self.get_logger().warning(
                "theta received while not waiting for one (more than one controller?)",
                throttle_duration_sec=5.0,
            )
            return
        self._awaiting = False
        if self._end_ns and self._t_ns >= self._end_ns:
            self._finish()
            return
        try:
            self._output = self.plant.step(self._theta, self._dt_ns / 1e9)
        except ValueError as error:
            self.get_logger().error(f"stopping: {error}")
            self.exit_status = 1
            self._finish()
            return
        self.step += 1
        self._t_ns = self.step * self._dt_ns
        self._publish_sample()

    def _realtime_statistics(self) -> str:
        """Timer jitter (|interval - dt|) and y -> theta latency, p50/p99 in ms."""
        def percentiles(values) -> str:
            if not values:
                return "no samples"
            ordered = sorted(values)
            pick = lambda q: 1e3 * ordered[min(len(ordered) - 1, int(q * len(ordered)))]  # noqa: E731
            return f"p50 {pick(0.5):.3f} ms, p99 {pick(0.99):.3f} ms"
        jitter = [abs(interval - self.config.dt) for interval in list(self._intervals)[1:]]
        return (f"realtime statistics: timer jitter {percentiles(jitter)}; "
                f"y->theta latency {percentiles(self._latencies)} "
                f"({len(self._latencies)} answered of {self.step} samples)")

    def _finish(self) -> None:
        if self.config.mode == "realtime":
            self.get_logger().info(self._realtime_statistics())
        elapsed = time.monotonic() - self._started
        self.get_logger().info(
            f"done: {self.step + 1} steps to t = {seconds(self._t_ns):.1f} s, "
            f"{self.retries} resend(s), {self.step / elapsed:.0f} steps/s"
        )
        self.done = True

    def close(self) -> None:
        if not self.done:
            log_final(self, f"stopped at step {self.step} (t = {seconds(self._t_ns):.1f} s), "
                            f"{self.retries} resend(s)")

    # realtime -------------------------------------------------------------------------------
    def _realtime_tick(self) -> None:
        now = time.monotonic()
        elapsed, self._last_tick = now - self._last_tick, now
        self._intervals.append(elapsed)
        output = self.plant.step(self._theta, elapsed)
        self._y_pub.publish(Float64(data=output.y))
        self._y_sent_at = time.monotonic()
        self._u_pub.publish(Float64(data=output.u))
        self.step += 1
        self._t_ns = self.step * self._dt_ns
        if self._end_ns and self.step * self._dt_ns >= self._end_ns:
            self._finish()


def main(args: list[str] | None = None) -> int:
    return run_node(PlantNode, args)
