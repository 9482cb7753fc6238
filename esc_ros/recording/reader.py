"""Read a rosbag2-style MCAP run into per-topic time series.

Works on any ``ros2``-profile MCAP: ours (live or ``simulate``) and ``ros2 bag record -s mcap``
files. Float64 topics become arrays, Float64MultiArray topics (a value per axis) arrays of one
row per message with the layout's label kept; a controller's ``~/state`` (all its signals in
one message, topics.STATE) also gives each signal as the series its own topic would have,
so readers need not know which form the controller published; String topics lists of
(time, text) events, lifecycle TransitionEvent topics lists of (time, "start -> goal")
events; other topics are counted.
Our metadata record, when present, is parsed; nothing depends on it being there.

A split recording (a folder of NAME_0.mcap, NAME_1.mcap, ... with rosbag2's metadata.yaml,
as the recorder's max_file_size / max_file_duration write it) reads as one run: its folder or
its metadata.yaml in place of the file. Where its files join, each topic's MCAP sequence
numbers must go on by one; anything else is listed in ``Run.join_problems``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from esc_common.errors import EscRosError
from esc_ros import topics
from esc_ros.recording.metadata import METADATA_NAME, loads
from esc_ros.recording.schemas import (
    CLOCK,
    FLOAT64,
    FLOAT64_ARRAY,
    STRING,
    TRANSITION_EVENT,
    decode_float64,
    decode_float64_array,
    decode_string,
)
from esc_ros.recording.writer import SPLIT_METADATA
from esc_ros.topics import STATE, split_state

MAGIC = b"\x89MCAP0\r\n"


class RunReadError(EscRosError, ValueError):
    """The file cannot be read as a run (not MCAP, truncated, wrong types, ...)."""


@dataclass
class Series:
    t_ns: np.ndarray
    values: np.ndarray  # (N,) for Float64, (N, axes) for Float64MultiArray
    label: str = ""  # layout.dim[0].label of a Float64MultiArray (the axis names)

    @property
    def t(self) -> np.ndarray:
        return self.t_ns / 1e9


@dataclass
class Run:
    path: Path
    series: dict[str, Series]
    counts: dict[str, int]
    types: dict[str, str]
    metadata: dict[str, dict] = field(default_factory=dict)
    events: dict[str, list[tuple[int, str]]] = field(default_factory=dict)
    # distinct log times of each rosgraph_msgs/Clock topic (a tick sent again counts once)
    times: dict[str, np.ndarray] = field(default_factory=dict)
    # publish times of each series' and event topic's messages, in the order they are kept
    # there: the writers' source timestamps in a live recording of ours or rosbag2's, which
    # order messages of one node across its topics where log times tie
    published: dict[str, np.ndarray] = field(default_factory=dict)
    # ns subtracted from every log time (from_first_sample); 0: the times are as recorded
    origin_ns: int = 0
    files: list[Path] = field(default_factory=list)  # the MCAP files read, in order
    # where a split recording's files do not join (a gap or a repeat of sequence numbers)
    join_problems: list[str] = field(default_factory=list)

    @property
    def wall_clock(self) -> bool:
        """Recorded on the wall clock (no /clock ticks): times are epoch times."""
        return not len(self.times.get(topics.CLOCK, ()))

    def from_first_sample(self, y_topic: str = topics.Y) -> Run:
        """A wall-clock run with its times counted from the first y (t = 0 there), and the
        controller's phase at start dated from the first sample it took; a sim-time run as
        it is (its times are already the plant's)."""
        origin = self.first_sample_ns(y_topic)
        if origin is None or self.origin_ns:
            return self
        first_taken = self._first_taken_ns()
        series = {topic: replace(s, t_ns=s.t_ns - origin) for topic, s in self.series.items()}
        events = {topic: [((max(t_ns, first_taken) if topic == topics.PHASE else t_ns) - origin,
                           text) for t_ns, text in entries]
                  for topic, entries in self.events.items()}
        return replace(self, series=series, events=events, origin_ns=origin)

    def first_sample_ns(self, y_topic: str = topics.Y) -> int | None:
        """The epoch time of a wall-clock run's first y: the first recorded, or the first the
        controller took if that came before (the recorder may have matched the plant later
        than the controller did). None for a sim-time run or one without samples."""
        if not self.wall_clock:
            return None
        y, taken = self.series.get(y_topic), self.series.get(topics.SAMPLE)
        firsts = [int(y.t_ns[0])] if y is not None and len(y.t_ns) else []
        if taken is not None and len(taken.t_ns):
            firsts.append(round(float(taken.values[0, 0]) * 1e9))
        return min(firsts) if firsts else None

    def _first_taken_ns(self) -> int:
        """Log time of the controller's first output (its answer to the first sample)."""
        for topic in (topics.SAMPLE, topics.THETA_HAT, topics.THETA):
            if topic in self.series and len(self.series[topic].t_ns):
                return int(self.series[topic].t_ns[0])
        return 0

    def __getitem__(self, topic: str) -> Series:
        try:
            return self.series[topic]
        except KeyError:
            raise RunReadError(
                f"{self.path}: topic {topic} is missing "
                f"(recorded: {', '.join(sorted(self.types)) or 'nothing'})"
            ) from None


def _diagnose(path: Path, error: Exception) -> str:
    with open(path, "rb") as stream:
        head = stream.read(8)
        stream.seek(-8, 2)
        tail = stream.read(8)
    if head != MAGIC:
        return "not an MCAP file (no MCAP magic at the start)"
    if tail != MAGIC:
        return ("the file is cut short (no MCAP footer: was its writer killed?); "
                "recover it with 'esc_ros salvage FILE -o FIXED.mcap'")
    return f"cannot be read as MCAP ({type(error).__name__}: {error})"


def _add_state_signals(path: Path, topic: str, series: dict[str, Series],
                       publish_ns: dict[str, np.ndarray]) -> None:
    """``<node>/state`` -> ``<node>/<signal>`` for each signal its layout names (a recorded
    topic of that name wins)."""
    state = series[topic]
    try:
        spans = split_state(state.label)
    except ValueError:
        return  # someone else's Float64MultiArray called state: kept as it is
    width = sum(span.stop - span.start for span, _axes in spans.values())
    if width != state.values.shape[1]:
        raise RunReadError(f"{path}: {topic} has {state.values.shape[1]} values per message; "
                           f"its layout names {width}")
    node = topic[: -len(STATE) - 1]
    for name, (span, axes) in spans.items():
        values = state.values[:, span]
        if f"{node}/{name}" not in series:
            series[f"{node}/{name}"] = Series(state.t_ns, values if axes else values[:, 0], axes)
            publish_ns[f"{node}/{name}"] = publish_ns[topic]


def recording_files(path: str | Path) -> list[Path]:
    """The MCAP files of a recording, in order: the file itself, or the files a split
    recording's metadata.yaml lists (given its folder or the metadata.yaml)."""
    path = Path(path)
    index = path / SPLIT_METADATA if path.is_dir() else path
    if index.name != SPLIT_METADATA:
        return [path]
    if not index.is_file():
        raise RunReadError(f"{path}: a folder without {SPLIT_METADATA} (a split recording has "
                           "one)")
    try:
        names = yaml.safe_load(index.read_text())["rosbag2_bagfile_information"][
            "relative_file_paths"]
    except (yaml.YAMLError, KeyError, TypeError) as error:
        raise RunReadError(f"{index}: not rosbag2 metadata ({error})") from None
    return [index.parent / name for name in names]


def _joins(sequences: dict[str, list[tuple[str, int, int] | None]]) -> list[str]:
    """Where a topic's sequence numbers do not go on by one from one file to the next."""
    problems = []
    for topic, spans in sequences.items():
        if None in spans:
            continue
        for (name, _, last), (next_name, first, _) in zip(spans, spans[1:], strict=False):
            if first != last + 1:
                what = f"{first - last - 1} missing" if first > last + 1 else "a repeat"
                problems.append(f"{topic}: {next_name} starts at sequence {first} after {last} "
                                f"in {name} ({what})")
    return problems


class _Collected:
    """What the files of one recording hold, gathered file by file."""

    def __init__(self) -> None:
        self.times: dict[str, list[int]] = {}
        self.published: dict[str, list[int]] = {}
        self.values: dict[str, list] = {}
        self.counts: dict[str, int] = {}
        self.types: dict[str, str] = {}
        self.metadata: dict[str, dict] = {}
        self.events: dict[str, list[tuple[int, str]]] = {}
        self.clock_times: dict[str, set[int]] = {}
        self.labels: dict[str, str] = {}
        # per topic and file (name, first, last sequence); None: not numbered as a counter
        self.sequences: dict[str, list[tuple[str, int, int] | None]] = {}
        self._decoders: dict[str, object] = {}

    def add_file(self, path: Path) -> None:
        # locals: the loop below runs once per message
        times, published, values, counts, types = (self.times, self.published, self.values,
                                                   self.counts, self.types)
        events, clock_times, labels, decoders = (self.events, self.clock_times, self.labels,
                                                 self._decoders)
        spans: dict[str, list[int]] = {}
        try:
            with open(path, "rb") as stream:
                reader = make_reader(stream)
                # file order (log-time order through the whole file costs half the read);
                # each topic is put in log-time order below, ties in file order as mcap has
                # them
                for schema, channel, message in reader.iter_messages(log_time_order=False):
                    topic = channel.topic
                    span = spans.setdefault(topic, [message.sequence, message.sequence, 0])
                    span[1] = message.sequence
                    span[2] += 1
                    types[topic] = schema.name if schema else ""
                    counts[topic] = counts.get(topic, 0) + 1
                    if types[topic] in (FLOAT64, FLOAT64_ARRAY, STRING, TRANSITION_EVENT):
                        published.setdefault(topic, []).append(message.publish_time)
                    if types[topic] == FLOAT64:
                        times.setdefault(topic, []).append(message.log_time)
                        values.setdefault(topic, []).append(decode_float64(message.data))
                    elif types[topic] == FLOAT64_ARRAY:
                        row, dims = decode_float64_array(message.data)
                        times.setdefault(topic, []).append(message.log_time)
                        values.setdefault(topic, []).append(row)
                        labels.setdefault(topic, dims[0] if dims else "")
                    elif types[topic] == CLOCK:
                        clock_times.setdefault(topic, set()).add(message.log_time)
                    elif types[topic] == STRING:
                        events.setdefault(topic, []).append(
                            (message.log_time, decode_string(message.data)))
                    elif types[topic] == TRANSITION_EVENT:
                        if topic not in decoders:
                            decoders[topic] = DecoderFactory().decoder_for("cdr", schema)
                        event = decoders[topic](message.data)
                        events.setdefault(topic, []).append(
                            (message.log_time,
                             f"{event.start_state.label} -> {event.goal_state.label}"))
                for record in reader.iter_metadata():
                    if record.name == METADATA_NAME:
                        self.metadata.update({k: loads(v) for k, v in record.metadata.items()})
        except Exception as error:  # the mcap reader raises many types on a damaged file
            raise RunReadError(f"{path}: {_diagnose(path, error)}") from None
        for topic, (first, last, count) in spans.items():
            # numbered as a counter (ours): the joins can be checked; else (a writer that
            # numbers otherwise, rosbag2's zeros) they cannot, and are not
            numbered = last - first + 1 == count
            self.sequences.setdefault(topic, []).append((path.name, first, last) if numbered
                                                        else None)


def read_run(path: str | Path) -> Run:
    path = Path(path)
    files = recording_files(path)
    collected = _Collected()
    for file in files:
        if not file.is_file():
            raise RunReadError(f"{file}: no such file")
        if file.stat().st_size == 0:
            raise RunReadError(f"{file}: the file is empty")
        collected.add_file(file)
    times, values, labels, published, types, events = (
        collected.times, collected.values, collected.labels, collected.published,
        collected.types, collected.events)
    series, publish_ns = {}, {}
    for topic in times:
        if topic in labels and len({len(row) for row in values[topic]}) > 1:
            raise RunReadError(f"{path}: {topic} has messages with different numbers of axes")
        t_ns = np.asarray(times[topic], dtype=np.int64)
        order = np.argsort(t_ns, kind="stable")
        series[topic] = Series(t_ns[order], np.asarray(values[topic], dtype=float)[order],
                               labels.get(topic, ""))
        publish_ns[topic] = np.asarray(published[topic], dtype=np.int64)[order]
    for topic, topic_events in events.items():
        order = sorted(range(len(topic_events)), key=lambda i: topic_events[i][0])  # stable
        events[topic] = [topic_events[i] for i in order]
        publish_ns[topic] = np.asarray(published[topic], dtype=np.int64)[order]
    for topic in [t for t in series if types[t] == FLOAT64_ARRAY and t.endswith(f"/{STATE}")]:
        _add_state_signals(path, topic, series, publish_ns)
    times = {topic: np.array(sorted(ticks), dtype=np.int64)
             for topic, ticks in collected.clock_times.items()}
    return Run(path, series, collected.counts, types, collected.metadata, events, times,
               publish_ns, files=files, join_problems=_joins(collected.sequences))
