"""Plant node: wraps a ``plant_sim`` model; publishes ``y``, subscribes ``theta``.

The node holds what both modes share (parameters, the model, the topics, progress and the
closing lines); how time goes is a class of its own, chosen by ``mode``:

``LockstepLoop`` (simulation): the plant owns time. It publishes ``/clock`` = t_k and y_k,
waits for the controller's theta_k, integrates dt with theta_k held and repeats, so a run is
deterministic and as fast as DDS allows. It starts once the graph is there (matched events of
the ``y`` publisher and the ``theta`` subscription, no polling). While it waits it never hangs
silently: it resends ``/clock`` (its subscribers take it best effort) after a short pause,
warns every ``response_timeout`` wall seconds, and when a new controller appears (a restart,
or the controller that takes over from ``esc_ros tune``) it resends step k to it,
``start_delay`` after it saw it, as at the start: the new controller's own subscription may
match the plant later than the plant matched it, and would miss a y sent at once. The
sequence is the one ``esc_ros simulate`` runs offline. While a recorder (parameter
``recorder``) is connected, a step also waits until that recorder has taken the /clock of
the step ``RECORDER_LEAD_STEPS`` before it (its ``~/recorded``): the plant waits for the
controller, not for the recorder, so without this a recorder stalled for longer than the
topics' DDS history lasts (0.4 s at 2 500 steps/s) would lose messages.

``RealtimeLoop``: a wall-clock timer every dt integrates the interval it measured with the
latest theta received and publishes y; no ``/clock``. Its time is the wall time since it
started, so ``duration`` and ``shift_at`` are wall seconds: a loaded machine's timer skips
ticks (rcl does not call a late timer twice), which makes fewer samples, not a longer run.

A plant with several inputs (``model: quadratic`` or ``rosenbrock``) takes ``theta`` as a
std_msgs/Float64MultiArray of one entry per input; ``y`` stays one Float64.

``publish_input:=true`` also publishes the model's input u on ``~/u`` every step (for the
example plant, u = -x1 - 4 x2 + theta; for a static map, theta). It is off by default: it is
the simulator's internal signal, not part of the plant contract a real machine offers, and it
is one of the five messages of a lockstep step (see benchmarks/REPORT.md).

A theta of the wrong length or with a NaN or Inf in it (also a scalar one) is refused with a
counted, throttled warning and changes nothing: the plant keeps the theta it had, and in
lockstep goes on waiting for a usable one.
"""

from __future__ import annotations

import math
import time
from collections import deque

import numpy as np
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import InvalidTopicNameException
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64, Float64MultiArray, String

from esc_ros.core.clock import seconds, to_nanoseconds
from esc_ros.nodes.common import (
    DATA_QOS,
    LATCHED_QOS,
    PROGRESS_QOS,
    RECORDER_LEAD_STEPS,
    NodeStartupError,
    axis_array_message,
    clock_message,
    clock_ns,
    declare_table,
    log_final,
    refuse_undeclared_overrides,
    run_node,
    set_data,
    shared_topics,
)
from esc_ros.recording import metadata
from plant_sim.config import PLANT_PARAMETERS, PlantConfig

CLOCK_RESEND_S = 0.05
STATS_SAMPLES = 100_000
SOURCE_CHECK_S = 1.0
# a running plant outlasts a second one this long: that one refuses at its start (or never
# starts); one that stays is a foreign source, and both loops would stall on each other
OTHER_SOURCE_GRACE_S = 5.0


class PlantNode(Node):
    NAME = "plant"
    PARAMETER_TABLES = (("", PLANT_PARAMETERS, None),)

    def __init__(self) -> None:
        super().__init__(self.NAME)
        values = declare_table(self, PLANT_PARAMETERS)
        refuse_undeclared_overrides(self)
        try:
            self.config = PlantConfig.from_params(values)
            self.plant = self.config.build()
            self.dt_ns = to_nanoseconds(self.config.dt)
        except ValueError as error:
            raise NodeStartupError(str(error)) from None
        self.end_ns = round(self.config.duration * 1e9)
        self.exit_status = 0
        self.done = False
        self.step = 0
        self.t_ns = 0
        self.started = self._progress_at = 0.0
        self.inputs = self.config.inputs
        self.thetas_rejected = 0
        self.initial_theta = 0.0 if self.inputs == 1 else np.zeros(self.inputs)
        theta_type = Float64 if self.inputs == 1 else Float64MultiArray
        # The plant's own timers run on the wall clock even if use_sim_time is set for it:
        # in lockstep it is the source of /clock, and in realtime it is the real process.
        self.wall = RosClock(clock_type=ClockType.STEADY_TIME)
        loop_class = LockstepLoop if self.config.mode == "lockstep" else RealtimeLoop
        self.y_pub = self.create_publisher(Float64, "y", DATA_QOS,
                                           event_callbacks=loop_class.y_events(self))
        self.u_pub = None
        if self.config.publish_input:
            self.u_pub = self.create_publisher(theta_type, "~/u", DATA_QOS)
            self._u_message = (Float64() if self.inputs == 1
                               else axis_array_message((), self.inputs))
        self.create_publisher(String, "~/config", LATCHED_QOS).publish(
            String(data=metadata.dumps(self.config.to_params())))
        self.theta_sub = self.create_subscription(
            theta_type, "theta", self._on_theta, DATA_QOS,
            event_callbacks=loop_class.theta_events(self))
        self.loop = loop_class(self)
        self.get_logger().info(
            f"{self.config.model} plant, {self.config.mode}, dt = {self.config.dt} s, "
            f"duration = {self.config.duration or 'unlimited'} s"
            + (f", {self.inputs} inputs" if self.inputs > 1 else "")
        )

    def _on_theta(self, message) -> None:
        if self.inputs == 1:
            theta = message.data
            problem = None if math.isfinite(theta) else f"theta = {theta!r} is not finite"
        else:
            theta = np.array(message.data, dtype=float)
            problem = (f"theta has {theta.size} entries, this plant has {self.inputs} inputs"
                       if theta.size != self.inputs else None if np.all(np.isfinite(theta))
                       else f"theta = {theta.tolist()!r} is not finite")
        if problem is not None:
            self.thetas_rejected += 1
            self.get_logger().warning(f"theta rejected: {problem}; keeping the last one "
                                      f"({self.thetas_rejected} rejected so far)",
                                      throttle_duration_sec=5.0)
            return
        self.loop.on_theta(theta)

    def publish_output(self, output) -> None:
        self.y_pub.publish(Float64(data=output.y))
        self.publish_u(output.u)

    def publish_u(self, u) -> None:
        if self.u_pub is None:
            return
        set_data(self._u_message, u)
        self.u_pub.publish(self._u_message)

    def log_progress(self, now: float) -> None:
        interval = self.config.progress_interval
        if interval and now - self._progress_at >= interval:
            rate = self.step / (now - self.started)
            self.get_logger().info(
                f"progress: t = {seconds(self.t_ns):.1f} s of {self.config.duration or '-'} s, "
                f"{rate:.0f} steps/s"
            )
            self._progress_at = now

    def start_clock(self) -> None:
        self.started = self._progress_at = time.monotonic()

    def finish(self, detail: str = "") -> None:
        elapsed = time.monotonic() - self.started
        self.get_logger().info(
            f"done: {self.step + 1} steps to t = {seconds(self.t_ns):.1f} s{detail}"
            f"{self._rejected_text()}, {self.step / elapsed:.0f} steps/s"
        )
        self.done = True

    def close(self) -> None:
        if not self.done:
            log_final(self, f"stopped at step {self.step} (t = {seconds(self.t_ns):.1f} s)"
                            f"{self.loop.summary()}{self._rejected_text()}")

    def _rejected_text(self) -> str:
        return f", {self.thetas_rejected} theta(s) rejected" if self.thetas_rejected else ""


class LockstepLoop:
    """One step per theta; the plant is the source of ``/clock``."""

    def __init__(self, node: PlantNode) -> None:
        self.node = node
        self.retries = 0
        self.held = 0
        self._theta = node.initial_theta
        self._output = node.plant.output()
        self._awaiting = False
        self._sent_at = self._warned_at = 0.0
        self._controllers = self._y_readers = 0  # what the step in flight was sent to
        self._start_timer = None
        self._resend_timer = None
        self._clock_pub = node.create_publisher(Clock, "/clock", DATA_QOS)
        self._topics = (self._clock_pub.topic_name, node.y_pub.topic_name)
        self._other_since: float | None = None
        self._recorded_ns: int | None = None  # the recorder's newest /clock; None: no recorder
        self._held_at: float | None = None  # when the step in hand began to wait for it
        if node.config.recorder:
            self._follow_recorder(node.config.recorder)
        node.create_timer(CLOCK_RESEND_S, self._watch, clock=node.wall)
        node.create_timer(SOURCE_CHECK_S, self._check_sources, clock=node.wall)

    def _follow_recorder(self, name: str) -> None:
        node = self.node
        try:
            node.create_subscription(
                Clock, f"{name}/recorded", self._on_recorded, PROGRESS_QOS,
                event_callbacks=SubscriptionEventCallbacks(matched=self._recorder_matched))
        except (InvalidTopicNameException, ValueError):
            raise NodeStartupError(f"parameter 'recorder' = {name!r}: not a node name "
                                   "(letters, digits and _, optionally a namespace; '' for "
                                   "none)") from None

    def _recorder_matched(self, info) -> None:
        """A recorder came (its progress counts from the step in hand) or went (nothing to
        wait for: a recorder stopped by a full disk must not stop the run)."""
        if info.current_count == 0:
            self._recorded_ns = None
            self._release()
        elif self._recorded_ns is None:
            self._recorded_ns = self.node.t_ns

    def _on_recorded(self, message: Clock) -> None:
        self._recorded_ns = max(self._recorded_ns or 0, clock_ns(message))
        self._release()

    def _recorder_behind(self) -> bool:
        node = self.node
        return (self._recorded_ns is not None
                and node.t_ns - self._recorded_ns > RECORDER_LEAD_STEPS * node.dt_ns)

    def _release(self) -> None:
        """Publish the held step once the recorder has caught up (or gone)."""
        if self._held_at is not None and not self._recorder_behind() and not self.node.done:
            self._held_at = None
            self._publish_sample()

    @staticmethod
    def y_events(node: PlantNode) -> PublisherEventCallbacks:
        return PublisherEventCallbacks(matched=lambda _info: node.loop.graph_changed())

    @staticmethod
    def theta_events(node: PlantNode) -> SubscriptionEventCallbacks:
        return SubscriptionEventCallbacks(matched=lambda _info: node.loop.graph_changed())

    def graph_changed(self) -> None:
        """A y reader or theta writer came or went: start, or resend to a new controller."""
        node = self.node
        y_readers = node.y_pub.get_subscription_count()
        controllers = node.theta_sub.get_publisher_count()
        if node.step == 0 and not self._awaiting:
            ready = y_readers >= node.config.wait_for_subscribers and controllers >= 1
            if ready and self._start_timer is None:
                # let the other nodes (the recorder and the controller) discover each other
                self._start_timer = node.create_timer(node.config.start_delay or 1e-3,
                                                      self._start, clock=node.wall)
            elif not ready and self._start_timer is not None:
                self._start_timer.cancel()
                self._start_timer = None
            return
        # A new controller shows as a new theta writer and a new y reader, discovered in
        # either order; step k is resent once both are there, or the resent y could reach
        # nobody. The baselines follow departures down, so a restart counts as new.
        if self._awaiting and controllers > self._controllers and y_readers > self._y_readers:
            node.get_logger().info(f"a controller appeared; resending step {node.step}")
            self._controllers, self._y_readers = controllers, y_readers
            if self._resend_timer is None:
                self._resend_timer = node.create_timer(node.config.start_delay or 1e-3,
                                                       self._resend, clock=node.wall)
        else:
            self._controllers = min(self._controllers, controllers)
            self._y_readers = min(self._y_readers, y_readers)

    def _resend(self) -> None:
        self._resend_timer.cancel()  # one shot, as _start's
        self._resend_timer = None
        if self._awaiting:
            self.retries += 1
            self._publish_sample()

    def _other_sources(self) -> list[str]:
        """'topic (its publishers)' for /clock and y where another node publishes them too."""
        return [f"{topic} (publishers: {', '.join(names)})"
                for topic, names in shared_topics(self.node, list(self._topics))]

    def _stop_for_other_sources(self, others: list[str]) -> None:
        node = self.node
        node.get_logger().error(
            f"stopping: another node publishes {' and '.join(others)} on this domain; two "
            "lockstep loops on one domain interleave their steps until both stall. Give "
            "each session its own ROS_DOMAIN_ID (or namespace)")
        node.exit_status = 1
        node.done = True

    def _check_sources(self) -> None:
        """While running: a second source that stays OTHER_SOURCE_GRACE_S stops this plant
        (a second plant of ours stops itself at its start, well within that)."""
        node = self.node
        if node.done or not (node.step or self._awaiting):
            return
        others = self._other_sources()
        if not others:
            self._other_since = None
            return
        now = time.monotonic()
        self._other_since = self._other_since or now
        if now - self._other_since >= OTHER_SOURCE_GRACE_S:
            self._stop_for_other_sources(others)

    def _start(self) -> None:
        node = self.node
        self._start_timer.cancel()  # one shot (cancelled, not destroyed, inside its callback)
        if node.step or self._awaiting:
            return
        others = self._other_sources()
        if others:
            self._stop_for_other_sources(others)
            return
        self._controllers = node.theta_sub.get_publisher_count()
        self._y_readers = node.y_pub.get_subscription_count()
        node.start_clock()
        self._publish_sample()

    def _watch(self) -> None:
        """While waiting for theta: resend /clock, warn every response_timeout (also while
        a step waits for the recorder)."""
        node = self.node
        now = time.monotonic()
        if self._held_at is not None:
            self._warn_held(now)
        if not self._awaiting:
            return
        node.log_progress(now)
        waited = now - self._sent_at
        if waited >= CLOCK_RESEND_S:
            self._publish_clock()
        timeout = node.config.response_timeout
        if waited >= timeout and now - self._warned_at >= timeout:
            self._warned_at = now
            node.get_logger().warning(
                f"no theta for step {node.step} (t = {seconds(node.t_ns):.3f} s) after "
                f"{waited:.1f} s; {node.theta_sub.get_publisher_count()} controller(s) "
                "connected; waiting"
            )

    def _warn_held(self, now: float) -> None:
        node = self.node
        timeout = node.config.response_timeout
        waited = now - self._held_at
        if waited >= timeout and now - self._warned_at >= timeout:
            self._warned_at = now
            node.get_logger().warning(
                f"step {node.step} (t = {seconds(node.t_ns):.3f} s) waits for the recorder "
                f"'{node.config.recorder}': it has taken t = {seconds(self._recorded_ns):.3f}"
                f" s, more than {RECORDER_LEAD_STEPS} steps behind, for {waited:.1f} s; "
                "waiting (recorder:='' runs without it)")

    def _publish_clock(self) -> None:
        self._clock_pub.publish(clock_message(self.node.t_ns))

    def _publish_sample(self) -> None:
        self._publish_clock()
        self.node.publish_output(self._output)
        self._awaiting = True
        self._sent_at = time.monotonic()

    def on_theta(self, theta: float) -> None:
        node = self.node
        self._theta = theta
        if not self._awaiting:
            node.get_logger().warning(
                "theta received while not waiting for one (more than one controller?)",
                throttle_duration_sec=5.0,
            )
            return
        self._awaiting = False
        if node.end_ns and node.t_ns >= node.end_ns:
            node.finish(self.summary())
            return
        try:
            self._output = node.plant.step(self._theta, node.dt_ns / 1e9)
        except ValueError as error:
            node.get_logger().error(f"stopping: {error}")
            node.exit_status = 1
            node.finish(self.summary())
            return
        node.step += 1
        node.t_ns = node.step * node.dt_ns
        if self._recorder_behind():
            self._held_at = time.monotonic()
            self.held += 1
            return
        self._publish_sample()
        node.log_progress(self._sent_at)

    def summary(self) -> str:
        held = f", {self.held} step(s) waited for the recorder" if self.held else ""
        return f", {self.retries} resend(s){held}"


def percentiles_ms(values) -> tuple[float, float]:
    """(p50, p99) in ms of durations in seconds: the k-th smallest, k = int(q n)."""
    ordered = sorted(values)
    return tuple(1e3 * ordered[min(len(ordered) - 1, int(q * len(ordered)))]
                 for q in (0.5, 0.99))


def percentiles_text(values) -> str:
    """The realtime statistics' form of ``percentiles_ms`` (the benchmarks parse it)."""
    if not values:
        return "no samples"
    p50, p99 = percentiles_ms(values)
    return f"p50 {p50:.3f} ms, p99 {p99:.3f} ms"


class RealtimeLoop:
    """The real process: a wall-clock timer every dt with the latest theta received."""

    def __init__(self, node: PlantNode) -> None:
        self.node = node
        self._theta = node.initial_theta
        node.start_clock()
        self._last_tick = node.started
        self._intervals: deque[float] = deque(maxlen=STATS_SAMPLES)
        self._latencies: deque[float] = deque(maxlen=STATS_SAMPLES)
        self._y_sent_at: float | None = None
        node.create_timer(node.config.dt, self._tick, clock=node.wall)

    @staticmethod
    def y_events(_node: PlantNode) -> None:
        return None

    @staticmethod
    def theta_events(_node: PlantNode) -> None:
        return None

    def on_theta(self, theta: float) -> None:
        self._theta = theta
        if self._y_sent_at is not None:  # the first theta after a y answers it
            self._latencies.append(time.monotonic() - self._y_sent_at)
            self._y_sent_at = None

    def _tick(self) -> None:
        node = self.node
        now = time.monotonic()
        elapsed, self._last_tick = now - self._last_tick, now
        self._intervals.append(elapsed)
        output = node.plant.step(self._theta, elapsed)
        node.y_pub.publish(Float64(data=output.y))
        self._y_sent_at = time.monotonic()
        node.publish_u(output.u)
        node.step += 1
        node.t_ns = round((now - node.started) * 1e9)  # the time the model has integrated
        node.log_progress(now)
        if node.end_ns and node.t_ns >= node.end_ns:
            node.get_logger().info(self._statistics())
            node.finish()

    def _statistics(self) -> str:
        """Timer jitter (|interval - dt|) and y -> theta latency, p50/p99 in ms."""
        jitter = [abs(interval - self.node.config.dt) for interval in list(self._intervals)[1:]]
        return (f"realtime statistics: timer jitter {percentiles_text(jitter)}; "
                f"y->theta latency {percentiles_text(self._latencies)} "
                f"({len(self._latencies)} answered of {self.node.step} samples)")

    def summary(self) -> str:
        return ""


def main(args: list[str] | None = None) -> int:
    return run_node(PlantNode, args)
