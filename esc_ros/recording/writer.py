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

A disk that fills (or fails) must not turn into a traceback and a file nobody knows is cut.
Every write goes through ``_guard``: ENOSPC, EDQUOT or EIO stop the writer and raise
``RecordingStopped`` with one line saying where, how much is in the file and how to get it
back (the file holds every chunk flushed before the failure; ``esc_ros salvage`` reads them).
``min_free_space`` stops earlier, cleanly: checked at every flush, below it the file is
finished (summary and index) while there is still room for them.
"""

from __future__ import annotations

import errno
import importlib.util
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import yaml
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from esc_common.errors import EscRosError
from esc_ros.files import write_atomically
from esc_ros.recording.schemas import message_definition, type_hash
from esc_ros.topics import DATA_QOS_SETTINGS

PROFILE = "ros2"
ROSBAG2_METADATA_VERSION = 9  # Jazzy
ROS_DISTRO = "jazzy"
DEFAULT_CHUNK_SIZE = 64 * 1024
DEFAULT_FLUSH_INTERVAL = 0.5
DISK_ERRORS = {errno.ENOSPC, errno.EDQUOT, errno.EIO}
DEFAULT_MIN_FREE_SPACE = 64 * 1024 * 1024  # what the recorder and simulate leave free
DISK_STOP_STATUS = 3  # a recording stopped for the disk: not a bad parameter (2)
STOPPED = "recording stopped:"  # how its one line starts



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


@dataclass(frozen=True)
class FileSummary:
    """One file of a recording: its name, (first, last) log time, counts and topics."""

    name: str
    span_ns: tuple[int, int] | None
    counts: dict[str, int]
    topics: dict[str, tuple[str, str]]  # topic -> (type, offered QoS YAML)


def bag_metadata(files: list[FileSummary]) -> dict:
    """rosbag2_storage's BagMetadata (the fields in its order) of the files of one
    recording: what each file's ``rosbag2`` record holds for itself, and a split
    recording's metadata.yaml for all of them."""
    spans = [f.span_ns for f in files if f.span_ns is not None]
    start = min(first for first, _ in spans) if spans else 0
    duration = max(last for _, last in spans) - start if spans else 0
    counts: dict[str, int] = {}
    topics: dict[str, tuple[str, str]] = {}
    for f in files:
        topics.update(f.topics)
        for topic, count in f.counts.items():
            counts[topic] = counts.get(topic, 0) + count
    return {
        "version": ROSBAG2_METADATA_VERSION, "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(counts.values()),
        "topics_with_message_count": [
            {"topic_metadata": {"name": topic, "type": type_name, "serialization_format": "cdr",
                                "offered_qos_profiles": qos_yaml,
                                "type_description_hash": type_hash(type_name)},
             "message_count": counts.get(topic, 0)}
            for topic, (type_name, qos_yaml) in topics.items()],
        "compression_format": "", "compression_mode": "",
        "relative_file_paths": [f.name for f in files],
        "files": [{"path": f.name,
                   "starting_time": {"nanoseconds_since_epoch": f.span_ns[0] if f.span_ns
                                     else 0},
                   "duration": {"nanoseconds": f.span_ns[1] - f.span_ns[0] if f.span_ns
                                else 0},
                   "message_count": sum(f.counts.values())} for f in files],
        "custom_data": {}, "ros_distro": ROS_DISTRO,
    }


class RecordingStopped(EscRosError, OSError):
    """The recording ended early: the disk is full or failing, or below ``min_free_space``.

    ``clean``: the file was finished (readable as it is); else it is cut after its last
    flushed chunk and ``esc_ros salvage`` recovers what it holds. ``str()`` is the one line
    to show an operator."""

    def __init__(self, path: Path, reason: str, clean: bool, messages: int,
                 last_ns: int | None) -> None:
        self.path, self.reason, self.clean, self.messages = path, reason, clean, messages
        size = path.stat().st_size if path.exists() else 0
        upto = "" if last_ns is None else f" up to t = {last_ns / 1e9:.3f} s"
        if clean:
            kept = (f"{path} is complete with {messages} messages{upto} ({size} bytes); "
                    "free some space and record to a new file to continue")
        else:
            kept = (f"{path} is cut after {messages} messages{upto} ({size} bytes on disk): "
                    f"recover them with {salvage_advice(path, size)}")
        super().__init__(errno.ENOSPC, f"{STOPPED} {reason}; {kept}")

    def __str__(self) -> str:
        return self.strerror


def salvage_advice(path: Path, size: int) -> str:
    """The salvage command for a cut file, with an output where there is room for its copy:
    beside it when its own disk has room (a stop below min_free_space), else in the first of
    the home and temporary folders on another filesystem that has; else it says the output
    must go to a disk with that much room."""
    name = f"{path.stem}.salvaged{path.suffix}"
    need = size + 1024 * 1024  # the copy and its index

    def room(folder: Path) -> bool:
        try:
            return shutil.disk_usage(folder).free >= need
        except OSError:
            return False

    folder = path.parent
    if room(folder):
        return f"`esc_ros salvage {path} -o {folder / name}`"
    own_disk = folder.stat().st_dev if folder.exists() else None
    for other in (Path.home(), Path(tempfile.gettempdir())):
        if other.exists() and other.stat().st_dev != own_disk and room(other):
            return (f"`esc_ros salvage {path} -o {other / name}` (not beside it: that disk "
                    "is full)")
    return (f"`esc_ros salvage {path} -o DIR/{name}`, DIR on a disk with at least {need} "
            "bytes free (not this one: it is full)")


def _short_of_space(folder: Path, min_free_space: int) -> str | None:
    """What is wrong when ``folder``'s filesystem has less than ``min_free_space`` (0: no
    check) left; None when it has room."""
    free = shutil.disk_usage(folder).free
    if min_free_space and free < min_free_space:
        return f"{free} bytes free in {folder}, below min_free_space = {min_free_space}"
    return None


class BagWriter:
    """Write CDR messages on named topics; use as a context manager or call ``close``.

    ``min_free_space`` (bytes, 0: no check): below it on the file's filesystem the writer
    finishes the file and raises ``RecordingStopped`` (clean)."""

    def __init__(
        self,
        path: str | os.PathLike,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        flush_interval: float = DEFAULT_FLUSH_INTERVAL,
        compression: str = "zstd",
        overwrite: bool = False,
        min_free_space: int = 0,
    ) -> None:
        self.path = Path(path)
        self._min_free_space = min_free_space
        if self.path.parent and not self.path.parent.is_dir():
            raise FileNotFoundError(f"output folder {self.path.parent} does not exist")
        short = _short_of_space(self.path.parent, min_free_space)
        if short:
            raise OSError(f"{short}: free some space, or record elsewhere")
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
        self._flushed = (0, None)  # (messages, last log time) in the file at the last flush
        self._stopped: RecordingStopped | None = None
        self._guard(lambda: self._writer.start(profile=PROFILE, library="esc_ros"))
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

    def add_topic(self, topic: str, type_name: str, qos_yaml: str = RELIABLE_QOS_YAML,
                  first_sequence: int = 0) -> None:
        """``first_sequence``: the topic's first MCAP sequence number (a split recording's
        later files go on from the one before)."""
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
        self._sequence[topic] = first_sequence
        self._topics[topic] = (type_name, qos_yaml)
        self.message_counts[topic] = 0

    def write(self, topic: str, log_time_ns: int, data: bytes, publish_time_ns: int | None = None):
        if self._stopped is not None:
            raise self._stopped
        if self._closed:
            raise ValueError(f"{self.path} is closed")
        self._guard(lambda: self._writer.add_message(
            channel_id=self._channels[topic], log_time=log_time_ns, data=data,
            publish_time=log_time_ns if publish_time_ns is None else publish_time_ns,
            sequence=self._sequence[topic],
        ))
        self._sequence[topic] += 1
        self.message_counts[topic] += 1
        if self._first_ns is None or log_time_ns < self._first_ns:
            self._first_ns = log_time_ns
        if log_time_ns > self._last_ns:
            self._last_ns = log_time_ns
        if time.monotonic() - self._last_flush >= self._flush_interval:
            self.flush()

    def flush(self) -> None:
        """End the chunk in progress and push everything to the file; then, with
        ``min_free_space``, finish the file if the filesystem has less than that left."""
        self._guard(lambda: (self._writer.flush(), self._stream.flush()))
        self._last_flush = time.monotonic()
        self._flushed = self._written()
        short = _short_of_space(self.path.parent, self._min_free_space)
        if short:
            self.close()
            self._stopped = RecordingStopped(self.path, short, True, *self.flushed)
            raise self._stopped

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        self._guard(lambda: self._writer.add_metadata(
            name, {str(k): str(v) for k, v in data.items()}))
        self.flush()

    @property
    def flushed(self) -> tuple[int, int | None]:
        """(messages, last log time) in the file as of its last flush (all, once closed)."""
        return self._flushed

    def _written(self) -> tuple[int, int | None]:
        return sum(self.message_counts.values()), None if self._first_ns is None else \
            self._last_ns

    @property
    def size(self) -> int:
        """Bytes written so far (the file's size once flushed)."""
        return self._stream.tell()

    @property
    def span_ns(self) -> tuple[int, int] | None:
        """(first, last) log time written, None before the first message."""
        return None if self._first_ns is None else (self._first_ns, self._last_ns)

    def summary(self) -> FileSummary:
        return FileSummary(self.path.name, self.span_ns, dict(self.message_counts),
                           dict(self._topics))

    @property
    def stopped(self) -> RecordingStopped | None:
        """Why the recording ended early (None: it did not)."""
        return self._stopped

    def close(self) -> None:
        """Write the summary and index; safe to call twice. After the disk failed there is
        nothing more to write: the file stays as the failure left it."""
        if self._closed:
            return
        self._closed = True
        try:
            self._guard(lambda: (
                self._writer.add_metadata("rosbag2",
                                          {"serialized_metadata": self._bag_metadata()}),
                self._writer.finish(), self._stream.flush()))
            self._flushed = self._written()
        finally:
            try:
                self._stream.close()
            except OSError:  # the buffer's last bytes had no room either: already reported
                pass

    def _guard(self, write: Callable[[], object]) -> None:
        """Run a write; a full or failing disk stops the writer with ``RecordingStopped``."""
        if self._stopped is not None:
            raise self._stopped
        try:
            write()
        except OSError as error:
            if error.errno not in DISK_ERRORS:
                raise
            self._closed = True
            try:
                self._stream.close()
            except OSError:
                pass
            self._stopped = RecordingStopped(self.path, f"{os.strerror(error.errno).lower()} "
                                             "while writing", False, *self._flushed)
            raise self._stopped from None

    def _bag_metadata(self) -> str:
        return yaml.safe_dump(bag_metadata([self.summary()]), sort_keys=False)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


SPLIT_METADATA = "metadata.yaml"


def write_split_index(folder: Path, files: list[FileSummary]) -> None:
    """A split recording's metadata.yaml (rosbag2's, under its top-level key), atomically."""
    document = {"rosbag2_bagfile_information": bag_metadata(files)}
    write_atomically(folder / SPLIT_METADATA,
                     lambda stream: yaml.safe_dump(document, stream, sort_keys=False))


def file_summary(path: Path) -> FileSummary:
    """What a complete MCAP file holds, from its summary section."""
    with open(path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    if summary is None or summary.statistics is None:
        raise ValueError(f"{path}: no summary (cut? esc_ros salvage recovers it)")
    statistics = summary.statistics
    counts = {channel.topic: statistics.channel_message_counts.get(channel_id, 0)
              for channel_id, channel in summary.channels.items()}
    topics = {channel.topic: (summary.schemas[channel.schema_id].name,
                              channel.metadata.get("offered_qos_profiles", RELIABLE_QOS_YAML))
              for channel in summary.channels.values()}
    span = (statistics.message_start_time, statistics.message_end_time) \
        if statistics.message_count else None
    return FileSummary(path.name, span, counts, topics)


def split_folder(output: str | os.PathLike) -> Path:
    """The folder a split recording named ``output`` goes to (``run.mcap`` -> ``run``)."""
    output = Path(output)
    return output.with_suffix("") if output.suffix == ".mcap" else output


class SplitBagWriter:
    """A recording in files of bounded size or duration, as ``ros2 bag record
    --max-bag-size / --max-bag-duration`` splits it: FOLDER/NAME_0.mcap, NAME_1.mcap, ... and
    FOLDER/metadata.yaml (rosbag2's format, so rosbag2 and rosbags open the folder as one bag).

    A file ends once ``max_size`` bytes of it are written (it may pass that by the chunk in
    progress) or a message would take it past ``max_duration`` s of log time. Each file is
    complete on its own: its schemas, channels, the latest metadata records and its summary;
    sequence numbers go on across files, so a join has no gap and no repeat. metadata.yaml is
    rewritten atomically at every split and at the end. The interface is BagWriter's."""

    def __init__(self, folder: str | os.PathLike, max_size: int = 0, max_duration: float = 0.0,
                 overwrite: bool = False, **options) -> None:
        self.path = Path(folder)
        if self.path.exists() and any(self.path.iterdir()):
            if not overwrite:
                raise FileExistsError(f"{self.path} exists and is not empty; not overwriting a "
                                      "recording (remove it, or allow it: overwrite:=true)")
            for old in (*self.path.glob(f"{self.path.name}_*.mcap"),
                        self.path / SPLIT_METADATA):
                old.unlink(missing_ok=True)
        if not self.path.parent.is_dir():
            raise FileNotFoundError(f"output folder {self.path.parent} does not exist")
        self.path.mkdir(exist_ok=True)
        self._max_size, self._max_ns = max_size, round(max_duration * 1e9)
        self._options = options
        self._topics: dict[str, tuple[str, str]] = {}
        self._metadata: dict[str, dict[str, str]] = {}
        self._finished: list[FileSummary] = []
        self.message_counts: dict[str, int] = {}
        self._closed = False
        self._stopped: RecordingStopped | None = None
        self._current = self._open(0)

    def _open(self, index: int) -> BagWriter:
        return BagWriter(self._file(index), **self._options)

    def _file(self, index: int) -> Path:
        return self.path / f"{self.path.name}_{index}.mcap"

    @property
    def files(self) -> list[Path]:
        """The files written so far, in order (the current one too, until closed)."""
        current = [] if self._closed else [self._current.path]
        return [self.path / f.name for f in self._finished] + current

    @property
    def stopped(self) -> RecordingStopped | None:
        return self._stopped or self._current.stopped

    def add_topic(self, topic: str, type_name: str, qos_yaml: str = RELIABLE_QOS_YAML) -> None:
        if topic in self._topics:
            return
        self._topics[topic] = (type_name, qos_yaml)
        self.message_counts[topic] = 0
        self._current.add_topic(topic, type_name, qos_yaml)

    def write(self, topic: str, log_time_ns: int, data: bytes,
              publish_time_ns: int | None = None) -> None:
        if self._stopped is not None:
            raise self._stopped
        span = self._current.span_ns
        if span is not None and ((self._max_size and self._current.size >= self._max_size) or
                                 (self._max_ns and log_time_ns - span[0] >= self._max_ns)):
            self._split()
        self._current.write(topic, log_time_ns, data, publish_time_ns)
        self.message_counts[topic] += 1

    def _split(self) -> None:
        self._current.close()
        self._finished.append(self._current.summary())
        following = self._file(len(self._finished))
        short = _short_of_space(self.path, self._options.get("min_free_space", 0))
        try:
            if short:
                raise OSError(short)
            self._current = self._open(len(self._finished))
        except OSError as error:  # no room for the next file: the files so far are whole
            self._closed = True
            self._write_index()
            reason = error.strerror.lower() if error.strerror else str(error)
            self._stopped = RecordingStopped(self._current.path,
                                             f"no room for {following.name}: {reason}",
                                             True, *self._current.flushed)
            raise self._stopped from None
        for topic, (type_name, qos_yaml) in self._topics.items():
            self._current.add_topic(topic, type_name, qos_yaml,
                                    first_sequence=self.message_counts[topic])
        for name, data in self._metadata.items():
            self._current.add_metadata(name, data)
        self._write_index()

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        self._metadata[name] = {str(k): str(v) for k, v in data.items()}
        self._current.add_metadata(name, data)

    def flush(self) -> None:
        self._current.flush()

    def close(self) -> None:
        """Finish the current file and write metadata.yaml; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self._current.close()
        finally:
            self._finished.append(self._current.summary())
            self._write_index()

    def _write_index(self) -> None:
        """metadata.yaml: the finished files and the one being written."""
        files = self._finished if self._closed else [*self._finished, self._current.summary()]
        try:
            write_split_index(self.path, files)
        except OSError as error:
            if error.errno not in DISK_ERRORS:
                raise
            if self.stopped is None:  # the files are whole; only the index has no room
                raise RecordingStopped(self._current.path, f"{os.strerror(error.errno).lower()}"
                                       f" while writing {SPLIT_METADATA}", False,
                                       *self._current.flushed) from None

    def __enter__(self) -> SplitBagWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
