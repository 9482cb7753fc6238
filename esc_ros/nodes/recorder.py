"""Recorder node: records topics to a rosbag2-style MCAP file (see recording/writer.py), or
to a folder of them split by size or duration (``max_file_size``, ``max_file_duration``).

Messages are taken raw, so the CDR bytes are written unchanged. log_time is the receive time
on the node clock; with ``use_sim_time`` that is the ``/clock`` time. In lockstep a message of
step k and the plant's next tick k+1 reach the recorder within microseconds of each other, in
either order, so stamping on arrival would give some of them the later tick. Instead every
message is taken with its DDS source timestamp, held ``reorder_window`` seconds, put in
publication order, and given the newest ``/clock`` time published before it: the time a
recorder that is never late would have received it at. Without sim time, log_time is the
middleware's wall-clock receive time.

The subscriptions are polled directly (no executor): the executors either drop the message
info (the events executor) or cost too much per message to keep up with a lockstep loop.

A kill loses at most about ``reorder_window + flush_interval`` seconds of data; SIGINT or
SIGTERM takes what is still queued, writes it, then the summary and index. The closing log
line gives the count per topic and the messages missing by publication sequence number.

When it records ``/clock`` it publishes its progress on ``~/recorded`` (rosgraph_msgs/Clock:
the newest ``/clock`` it has taken from DDS, at most every ``PROGRESS_PERIOD_S``): a lockstep
plant holds its next step while the recorder is more than ``RECORDER_LEAD_STEPS`` steps
behind, so a recorder that stalls (a slow disk, a busy machine) makes the run wait instead
of overflowing the topics' DDS history.

A full disk (or less than ``min_free_space`` left) ends the recording with one ERROR line
(where, what the file holds, how to continue or to salvage it) and exit status 3; the nodes
it records are not affected.
"""

from __future__ import annotations

import heapq
import itertools
import time
from collections.abc import Callable
from pathlib import Path

import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String

from esc_common.parameters import Parameter
from esc_ros.nodes.common import (
    LATCHED_QOS,
    PROGRESS_QOS,
    ClockCheck,
    NodeStartupError,
    clock_message,
    declare_settings,
    log_final,
    run_node,
)
from esc_ros.nodes.raw_topics import DEFAULT_TOPICS, RawTopics, ignore
from esc_ros.recording import metadata
from esc_ros.recording.metadata import METADATA_NAME
from esc_ros.recording.schemas import (
    decode_clock,
)
from esc_ros.recording.sequence import SequenceGaps
from esc_ros.recording.writer import (
    DEFAULT_MIN_FREE_SPACE,
    DISK_STOP_STATUS,
    BagWriter,
    RecordingStopped,
    SplitBagWriter,
    qos_profiles_yaml,
    split_folder,
)

PARAMETERS = (
    Parameter("output", "str", None, "path of the .mcap file to write (required)"),
    Parameter("topics", "strs", None, "topics to record (a list); 'name' for our known topics "
              "or 'name:pkg/msg/Type'"),
    Parameter("chunk_size", "int", 64 * 1024, "MCAP chunk size in bytes", minimum=1024),
    Parameter("flush_interval", default=0.5, description="seconds between forced chunk ends "
              "and file flushes", kind="float", minimum=0.0, exclusive_minimum=True),
    Parameter("reorder_window", default=0.2, description="seconds a message waits to be put "
              "in publication order", kind="float", minimum=0.0),
    Parameter("idle_timeout", default=0.0, description="stop after this many seconds without "
              "a message, once one came (0: never)", kind="float", minimum=0.0),
    Parameter("overwrite", "bool", False, "replace an existing output file (false: refuse to "
              "start)"),
    Parameter("max_file_size", "int", 0, "bytes per file: past it the next file starts, and "
              "output names a folder of NAME_0.mcap, NAME_1.mcap, ... and metadata.yaml "
              "(rosbag2's layout; a .mcap suffix is dropped; 0: one file)", minimum=0),
    Parameter("max_file_duration", default=0.0, description="s of the run's time (sim or wall) "
              "per file, as max_file_size (0: no limit)", kind="float", minimum=0.0),
    Parameter("min_free_space", "int", DEFAULT_MIN_FREE_SPACE, "bytes that must stay free on the "
              "output's filesystem: below it the file is finished and recording stops (exit 3; "
              "0: no check)", minimum=0),
)
POLL_PERIOD_S = 0.002
PROGRESS_PERIOD_S = 0.02
MATCH_CHECK_S = 0.1


def _policy_name(policy) -> str:
    return policy.name.lower()


def _qos_dict(qos: QoSProfile) -> dict:
    return {
        "history": _policy_name(qos.history), "depth": qos.depth,
        "reliability": _policy_name(qos.reliability), "durability": _policy_name(qos.durability),
        "liveliness": _policy_name(qos.liveliness), "deadline_ns": qos.deadline.nanoseconds,
        "lifespan_ns": qos.lifespan.nanoseconds,
        "liveliness_lease_duration_ns": qos.liveliness_lease_duration.nanoseconds,
    }


def _take(subscription):
    """(data, message info) of the next message, or None: the executors' own take."""
    with subscription.handle:
        return subscription.handle.take_message(subscription.msg_type, subscription.raw)


class RecorderNode(Node):
    NAME = "recorder"
    PARAMETER_TABLES = (("", PARAMETERS, True),)  # start-up settings (declare_settings)

    def __init__(self) -> None:
        super().__init__(self.NAME)
        values = declare_settings(self, PARAMETERS)
        values["topics"] = values["topics"] or DEFAULT_TOPICS
        if not values.get("output"):
            raise NodeStartupError("parameter 'output' is missing: give the .mcap path")
        self.done = False
        self.exit_status = 0
        self._window_ns = round(float(values["reorder_window"]) * 1e9)
        self._idle_timeout = float(values["idle_timeout"])
        options = {"chunk_size": int(values["chunk_size"]),
                   "flush_interval": float(values["flush_interval"]),
                   "overwrite": values["overwrite"] is True,
                   "min_free_space": int(values["min_free_space"])}
        try:
            if values["max_file_size"] or values["max_file_duration"]:
                self.writer = SplitBagWriter(split_folder(values["output"]),
                                             int(values["max_file_size"]),
                                             float(values["max_file_duration"]), **options)
            else:
                self.writer = BagWriter(Path(values["output"]), **options)
        except (OSError, ValueError) as error:
            raise NodeStartupError(f"parameter 'output' = {values['output']!r}: {error}") from None
        self._clock_topic = self.resolve_topic_name("/clock")
        self._topics = RawTopics(self, values["topics"])
        self._config_sources = [
            (source, self.create_subscription(String, f"{source}/config", ignore, LATCHED_QOS))
            for source in ("controller", "plant")
        ]
        self._sim_time = bool(self.get_parameter("use_sim_time").value)
        self._clock_check = ClockCheck(self, timer=False)  # no executor: see spin()
        self._clock_from_topic = self._sim_time and self._clock_topic in self._topics.types
        self._progress_pub = (self.create_publisher(Clock, "~/recorded", PROGRESS_QOS)
                              if self._clock_topic in self._topics.types else None)
        self._taken_clock_ns = self._told_clock_ns = -1
        self._told_at = 0.0
        # a heap in publication order; a tick before what it stamps, then arrival order; a
        # tick carries its time (decoded once, when taken), other messages None
        self._pending: list[tuple[int, bool, int, str, bytes, int, int | None]] = []
        self._arrivals = itertools.count()
        self.gaps = SequenceGaps()
        self._last_clock_ns = 0
        self._last_receive: float | None = None
        self._run_config: dict[str, dict] = {}
        self._matched: set[str] = set()
        self._next_match_check = 0.0
        self.get_logger().info(
            f"recording {len(values['topics'])} topics to {values['output']} "
            f"({'sim' if self._clock_from_topic else 'wall'} time)"
        )

    def spin(self, stop_requested: Callable[[], bool]) -> None:
        """Take every waiting message, write those past the reorder window, repeat."""
        context = self.context
        try:
            while not stop_requested() and rclpy.ok(context=context) and not self.done:
                if not self._take_all():
                    self._check_idle()
                    self._clock_check.poll()
                self._tell_progress()
                self._report_matches()
                self._write_ready(time.time_ns() - self._window_ns)
                # Sleeping even when busy lets messages queue up (the DDS history is deep),
                # so each pass takes a batch instead of spinning on empty takes beside the
                # loop.
                time.sleep(POLL_PERIOD_S)
        except RecordingStopped as stopped:
            self._stopped(stopped)

    def _stopped(self, stopped: RecordingStopped) -> None:
        self.get_logger().error(str(stopped))
        self.exit_status = DISK_STOP_STATUS
        self.done = True

    def _take_all(self) -> bool:
        took = False
        for topic, subscription in self._topics.subscriptions:
            while (taken := _take(subscription)) is not None:
                data, info = taken
                self.gaps.add(topic, info["publication_sequence_number"])
                clock_ns = decode_clock(data) if topic == self._clock_topic else None
                if clock_ns is not None:
                    self._taken_clock_ns = max(self._taken_clock_ns, clock_ns)
                heapq.heappush(self._pending, (
                    info["source_timestamp"], clock_ns is None, next(self._arrivals),
                    topic, data, info["received_timestamp"], clock_ns))
                took = True
        for source, subscription in self._config_sources:
            taken = _take(subscription)
            if taken is not None:
                self._on_config(source, taken[0].data)
        if took:
            self._last_receive = time.monotonic()
        return took

    def _tell_progress(self) -> None:
        """Publish the newest /clock taken, when it moved and PROGRESS_PERIOD_S has passed:
        what is taken is out of DDS's history, safe from being overwritten."""
        if self._progress_pub is None or self._taken_clock_ns <= self._told_clock_ns:
            return
        now = time.monotonic()
        if now - self._told_at >= PROGRESS_PERIOD_S:
            self._progress_pub.publish(clock_message(self._taken_clock_ns))
            self._told_clock_ns, self._told_at = self._taken_clock_ns, now

    def _on_config(self, source: str, text: str) -> None:
        try:
            self._run_config[source] = metadata.loads(text)
        except ValueError:
            self.get_logger().warning(f"{source}/config is not JSON; not recorded")
            return
        self._write_metadata()

    def _write_metadata(self) -> None:
        """The run's record; the last one written wins, so the final one adds the losses."""
        self.writer.add_metadata(METADATA_NAME, {
            "source": metadata.dumps("live"),
            **{key: metadata.dumps(value) for key, value in self._run_config.items()},
        })

    def _write_ready(self, horizon_ns: int | None) -> None:
        """Write, in publication order, what was published before ``horizon_ns`` (None: all)."""
        pending = self._pending
        while pending and (horizon_ns is None or pending[0][0] <= horizon_ns):
            source_ns, _not_clock, _arrival, topic, data, received_ns, clock_ns = \
                heapq.heappop(pending)
            if self._clock_from_topic:
                if clock_ns is not None:
                    if clock_ns < self._last_clock_ns:
                        self._clock_check.went_back(self._last_clock_ns, clock_ns)
                    self._last_clock_ns = clock_ns
                log_ns = self._last_clock_ns
            else:
                log_ns = received_ns
            if topic not in self.writer.message_counts:
                self._add_channel(topic)
            # publish_time is the writer's source timestamp, as rosbag2 records it: the
            # publication order across topics, which replay needs where log times tie
            self.writer.write(topic, log_ns, data, publish_time_ns=source_ns)

    def _report_matches(self) -> None:
        """Subscribe topics whose publishers appeared; log each topic once it has a publisher,
        so a launcher can wait for the graph."""
        now = time.monotonic()
        if now < self._next_match_check:
            return
        self._next_match_check = now + MATCH_CHECK_S
        if self._topics.guessing:
            self._topics.discover()
        for topic, subscription in self._topics.subscriptions:
            if topic not in self._matched and subscription.get_publisher_count() > 0:
                self._matched.add(topic)
                self.get_logger().info(f"matched {topic}")

    def _check_idle(self) -> None:
        if self._idle_timeout <= 0 or self._last_receive is None or self.done:
            return
        if time.monotonic() - self._last_receive > self._idle_timeout:
            self.get_logger().info(f"no message for {self._idle_timeout} s; stopping")
            self.done = True

    def _add_channel(self, topic: str) -> None:
        profiles = [_qos_dict(info.qos_profile)
                    for info in self.get_publishers_info_by_topic(topic)]
        self.writer.add_topic(topic, self._topics.types[topic], qos_profiles_yaml(profiles))

    def close(self) -> None:
        """Take what DDS still holds for us, write it and what is held, then the summary and
        index. The context is still valid here: run_node handles the stop signals. A
        recording the disk stopped has said so already; nothing more goes to its file."""
        if self.writer.stopped is not None:
            return
        try:
            if self.context.ok():
                self._take_all()
            self._write_ready(None)
            self._run_config["recorder"] = {"missing": self.gaps.missing,
                                            "uncounted": sorted(self.gaps.uncounted),
                                            "writers": self.gaps.writers}
            self._write_metadata()
            self.writer.close()
        except RecordingStopped as stopped:
            self._stopped(stopped)
            return
        counts = ", ".join(f"{t} {n}" for t, n in sorted(self.writer.message_counts.items()))
        log_final(self, f"closed {self.writer.path}: {counts or 'no messages'}; "
                        f"{self.gaps.summary()}")


def main(args: list[str] | None = None) -> int:
    return run_node(RecorderNode, args)
