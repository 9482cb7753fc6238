"""Recorder node: records topics to one rosbag2-style MCAP file (see recording/writer.py).

Messages are taken raw, so the CDR bytes are written unchanged, in the order they arrive (the
events executor keeps one queue for all subscriptions). log_time is the receive time on the
node clock. With ``use_sim_time`` that is the ``/clock`` time, taken from the recorder's own
reliable ``/clock`` subscription in arrival order rather than from the node clock: the node
clock follows a best-effort, depth-1 subscription, which skips ticks whenever the recorder is
a moment behind and would stamp a backlog with a later tick than it arrived in.

A kill loses at most about ``flush_interval`` seconds of data; SIGINT or SIGTERM writes the
summary and index.
"""

from __future__ import annotations

import importlib
import json
import time
from pathlib import Path

from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile
from std_msgs.msg import String

from esc_ros.nodes.common import (
    DATA_QOS,
    LATCHED_QOS,
    NodeStartupError,
    declare_parameters,
    run_node,
)
from esc_ros.recording.reader import METADATA_NAME
from esc_ros.recording.schemas import CLOCK, DIAGNOSTIC_ARRAY, FLOAT64, decode_clock
from esc_ros.recording.writer import BagWriter, qos_profiles_yaml

DEFAULT_TOPICS = [
    "/clock", "y", "theta", "plant/u", "controller/theta_hat", "controller/amplitude",
    "controller/xi", "controller/eta", "controller/gradient_estimate", "/diagnostics",
]
KNOWN_TYPES = {"/clock": CLOCK, "/diagnostics": DIAGNOSTIC_ARRAY}
PARAMETERS = {
    "output": "path of the .mcap file to write (required)",
    "topics": "topics to record; 'name' for our known topics or 'name:pkg/msg/Type'",
    "chunk_size": "MCAP chunk size in bytes (>= 1024)",
    "flush_interval": "seconds between forced chunk ends and file flushes (> 0)",
    "idle_timeout": "stop after this many seconds without a message, once one came (0: never)",
}
DEFAULTS = {"topics": DEFAULT_TOPICS, "chunk_size": 64 * 1024, "flush_interval": 0.5,
            "idle_timeout": 0.0}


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


def _message_class(type_name: str):
    package, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), name)


class RecorderNode(Node):
    def __init__(self) -> None:
        super().__init__("recorder")
        values = {**DEFAULTS, **declare_parameters(self, PARAMETERS, DEFAULTS,
                                                   read_only=PARAMETERS)}
        if not values.get("output"):
            raise NodeStartupError("parameter 'output' is missing: give the .mcap path")
        self.exit_status = 0
        self.done = False
        self._idle_timeout = float(values["idle_timeout"])
        try:
            self.writer = BagWriter(
                Path(values["output"]), chunk_size=int(values["chunk_size"]),
                flush_interval=float(values["flush_interval"]),
            )
        except (OSError, ValueError) as error:
            raise NodeStartupError(f"parameter 'output' = {values['output']!r}: {error}") from None
        self._sim_time = self.get_parameter("use_sim_time").value
        self._clock_topic = self.resolve_topic_name("/clock")
        self._last_clock_ns = 0
        self._last_receive = None
        self._types: dict[str, str] = {}
        self._run_config: dict[str, dict] = {}
        for entry in values["topics"]:
            self._subscribe(entry)
        for source in ("controller", "plant"):
            self.create_subscription(
                String, f"{source}/config",
                lambda message, source=source: self._on_config(source, message), LATCHED_QOS,
            )
        self._clock_from_topic = self._sim_time and self._clock_topic in self._types
        if self._idle_timeout > 0:
            self._wall = RosClock(clock_type=ClockType.STEADY_TIME)
            self.create_timer(0.1, self._check_idle, clock=self._wall)
        self.get_logger().info(
            f"recording {len(self._types)} topics to {values['output']} "
            f"({'sim' if self._sim_time else 'wall'} time)"
        )

    def _subscribe(self, entry: str) -> None:
        name, _, type_name = entry.partition(":")
        topic = self.resolve_topic_name(name)
        if not type_name:
            type_name = KNOWN_TYPES.get(name, FLOAT64)
        try:
            message_class = _message_class(type_name)
        except (ValueError, ImportError, AttributeError):
            raise NodeStartupError(
                f"parameter 'topics': entry {entry!r} has unknown type {type_name!r} "
                "(expected pkg/msg/Type of an installed package)"
            ) from None
        self._types[topic] = type_name
        self.create_subscription(
            message_class, topic,
            lambda data, topic=topic: self._on_message(topic, data),
            DATA_QOS, raw=True,
        )

    def _on_message(self, topic: str, data: bytes) -> None:
        self._last_receive = time.monotonic()
        if self._clock_from_topic:
            if topic == self._clock_topic:
                self._last_clock_ns = decode_clock(data)
            log_ns = self._last_clock_ns
        else:
            log_ns = self.get_clock().now().nanoseconds
        if topic not in self.writer.message_counts:
            self._add_channel(topic)
        self.writer.write(topic, log_ns, data)

    def _on_config(self, source: str, message: String) -> None:
        try:
            self._run_config[source] = json.loads(message.data)
        except ValueError:
            self.get_logger().warning(f"{source}/config is not JSON; not recorded")
            return
        self.writer.add_metadata(METADATA_NAME, {
            "source": json.dumps("live"),
            **{key: json.dumps(value) for key, value in self._run_config.items()},
        })

    def _check_idle(self) -> None:
        idle = self._last_receive is not None and \
            time.monotonic() - self._last_receive > self._idle_timeout
        if idle and not self.done:
            self.get_logger().info(f"no message for {self._idle_timeout} s; stopping")
            self.done = True

    def _add_channel(self, topic: str) -> None:
        profiles = [_qos_dict(info.qos_profile)
                    for info in self.get_publishers_info_by_topic(topic)]
        self.writer.add_topic(topic, self._types[topic], qos_profiles_yaml(profiles))

    def close(self) -> None:
        """Write the summary and index."""
        self.writer.close()
        counts = ", ".join(f"{t} {n}" for t, n in sorted(self.writer.message_counts.items()))
        self.get_logger().info(f"closed {self.writer.path}: {counts}")


def main(args: list[str] | None = None) -> int:
    return run_node(RecorderNode, args)
