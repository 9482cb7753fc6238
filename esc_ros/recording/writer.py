"""A rosbag2-style MCAP writer that survives being killed.

Profile ``ros2``, ``ros2msg`` schemas, ``cdr`` messages, channel metadata
``offered_qos_profiles`` and ``topic_type_hash``, and at the end the ``rosbag2`` metadata
record (``serialized_metadata``: the bag metadata, version 9, as Jazzy's rosbag2_storage_mcap
writes it, so ``ros2 bag info`` reads the QoS strings with the right version), as rosbag2's
MCAP storage writes them.

The mcap library keeps a chunk in memory until it exceeds ``chunk_size`` (1 MiB by default),
and a process killed before ``finish()`` loses every unwritten chunk. So chunks are small, and
a chunk is also ended and the file flushed (``Writer.flush()``) once ``flush_interval`` seconds
of wall time have passed since the last one: a kill loses at most about that much, at any
message rate (the kill tests guard it).

An existing file is not overwritten unless ``overwrite`` is set: a recording is data.
"""

from __future__ import annotations

import importlib.util
import os
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import BinaryIO

import yaml
from mcap.writer import CompressionType, Writer

from esc_ros.recording.schemas import message_definition, type_hash
from esc_ros.topics import DATA_QOS_SETTINGS

PROFILE = "ros2"
ROSBAG2_METADATA_VERSION = 9  # Jazzy
ROS_DISTRO = "jazzy"
DEFAULT_CHUNK_SIZE = 64 * 1024
DEFAULT_FLUSH_INTERVAL = 0.5



def _duration_yaml(name: str, nanoseconds: int) -> str:
    sec, nsec = divmod(int(nanoseconds), 1_000_000_000)
    return f"  {name}:\n    sec: {sec}\n    nsec: {nsec}\n"


def qos_profiles_yaml(profiles: list[dict]) -> str:
    """rosbag2's ``offered_qos_profiles``: one YAML list entry per publisher of the topic.

    Each profile has history, depth, reliability, durability, liveliness (lower-case policy
    names) and deadline_ns, lifespan_ns, liveliness_lease_duration_ns. The keys come in
    rosbag2's order, and like yaml-cpp's ``Dump`` the text has no final newline.
    """
    entries = []
    for p in profiles:
        entries.append(
            f"- history: {p['history']}\n  depth: {p['depth']}\n"
            f"  reliability: {p['reliability']}\n  durability: {p['durability']}\n"
            + _duration_yaml("deadline", p["deadline_ns"])
            + _duration_yaml("lifespan", p["lifespan_ns"])
            + f"  liveliness: {p['liveliness']}\n"
            + _duration_yaml("liveliness_lease_duration", p["liveliness_lease_duration_ns"])
            + "  avoid_ros_namespace_conventions: false\n"
        )
    return "".join(entries).rstrip("\n") or "[]"


OUR_PUBLISHER_QOS = {  # what our nodes offer (an offline file records it as theirs)
    **DATA_QOS_SETTINGS, "liveliness": "automatic", "deadline_ns": 0, "lifespan_ns": 0,
    "liveliness_lease_duration_ns": 0,
}
RELIABLE_QOS_YAML = qos_profiles_yaml([OUR_PUBLISHER_QOS])


class BagWriter:
    """Write CDR messages on named topics; use as a context manager or call ``close``."""

    def __init__(
        self,
        path: str | os.PathLike,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        flush_interval: float = DEFAULT_FLUSH_INTERVAL,
        compression: str = "zstd",
        overwrite: bool = False,
    ) -> None:
        self.path = Path(path)
        if self.path.parent and not self.path.parent.is_dir():
            raise FileNotFoundError(f"output folder {self.path.parent} does not exist")
        try:
            self._stream: BinaryIO = open(self.path, "wb" if overwrite else "xb")
        except FileExistsError:
            raise FileExistsError(f"{self.path} exists; not overwriting a recording (remove it, "
                                  "or allow it: overwrite:=true / --overwrite)") from None
        if compression == "zstd" and importlib.util.find_spec("zstandard") is None:
            print(f"esc_ros: zstandard is not installed; writing {self.path} uncompressed",
                  file=sys.stderr)
            compression = "none"
        self._writer = Writer(
            self._stream,
            chunk_size=chunk_size,
            compression={"zstd": CompressionType.ZSTD, "none": CompressionType.NONE}[compression],
        )
        self._writer.start(profile=PROFILE, library="esc_ros")
        self._flush_interval = flush_interval
        self._last_flush = time.monotonic()
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[str, int] = {}
        self._topics: dict[str, tuple[str, str]] = {}  # topic -> (type, offered QoS YAML)
        self.message_counts: dict[str, int] = {}
        self._first_ns: int | None = None
        self._last_ns = 0
        self._closed = False

    def add_topic(self, topic: str, type_name: str, qos_yaml: str = RELIABLE_QOS_YAML) -> None:
        if topic in self._channels:
            return
        if type_name not in self._schemas:
            self._schemas[type_name] = self._writer.register_schema(
                name=type_name, encoding="ros2msg",
                data=message_definition(type_name).encode(),
            )
        self._channels[topic] = self._writer.register_channel(
            topic=topic, message_encoding="cdr", schema_id=self._schemas[type_name],
            metadata={"offered_qos_profiles": qos_yaml, "topic_type_hash": type_hash(type_name)},
        )
        self._sequence[topic] = 0
        self._topics[topic] = (type_name, qos_yaml)
        self.message_counts[topic] = 0

    def write(self, topic: str, log_time_ns: int, data: bytes, publish_time_ns: int | None = None):
        if self._closed:
            raise ValueError(f"{self.path} is closed")
        self._writer.add_message(
            channel_id=self._channels[topic], log_time=log_time_ns, data=data,
            publish_time=log_time_ns if publish_time_ns is None else publish_time_ns,
            sequence=self._sequence[topic],
        )
        self._sequence[topic] += 1
        self.message_counts[topic] += 1
        if self._first_ns is None or log_time_ns < self._first_ns:
            self._first_ns = log_time_ns
        if log_time_ns > self._last_ns:
            self._last_ns = log_time_ns
        if time.monotonic() - self._last_flush >= self._flush_interval:
            self.flush()

    def flush(self) -> None:
        """End the chunk in progress and push everything to the file."""
        self._writer.flush()
        self._last_flush = time.monotonic()

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})
        self.flush()

    def close(self) -> None:
        """Write the summary and index; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.add_metadata("rosbag2", {"serialized_metadata": self._bag_metadata()})
            self._writer.finish()
        finally:
            self._stream.close()

    def _bag_metadata(self) -> str:
        """rosbag2_storage's BagMetadata as YAML, the fields in its order."""
        start = self._first_ns or 0
        duration = self._last_ns - start if self._first_ns is not None else 0
        total = sum(self.message_counts.values())
        topics = [
            {"topic_metadata": {"name": topic, "type": type_name, "serialization_format": "cdr",
                                "offered_qos_profiles": qos_yaml,
                                "type_description_hash": type_hash(type_name)},
             "message_count": self.message_counts[topic]}
            for topic, (type_name, qos_yaml) in self._topics.items()
        ]
        document = {
            "version": ROSBAG2_METADATA_VERSION, "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": total, "topics_with_message_count": topics,
            "compression_format": "", "compression_mode": "",
            "relative_file_paths": [self.path.name],
            "files": [{"path": self.path.name,
                       "starting_time": {"nanoseconds_since_epoch": start},
                       "duration": {"nanoseconds": duration}, "message_count": total}],
            "custom_data": {}, "ros_distro": ROS_DISTRO,
        }
        return yaml.safe_dump(document, sort_keys=False)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
