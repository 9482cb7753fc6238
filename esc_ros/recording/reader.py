"""Read a rosbag2-style MCAP run into per-topic time series.

Works on any ``ros2``-profile MCAP: ours (live or ``simulate``) and ``ros2 bag record -s mcap``
files. Float64 topics become arrays, Float64MultiArray topics (a value per axis) arrays of one
row per message with the layout's label kept; a controller's ``~/state`` (all its signals in
one message, topics.STATE) also gives each signal as the series its own topic would have,
so readers need not know which form the controller published; String topics lists of
(time, text) events, lifecycle TransitionEvent topics lists of (time, "start -> goal")
events; other topics are counted.
Our metadata record, when present, is parsed; nothing depends on it being there.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from esc_ros import topics
from esc_ros.recording.metadata import loads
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
from esc_ros.topics import STATE, split_state

METADATA_NAME = "esc_ros"
MAGIC = b"\x89MCAP0\r\n"


class RunReadError(ValueError):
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


def read_run(path: str | Path) -> Run:
    path = Path(path)
    if not path.is_file():
        raise RunReadError(f"{path}: no such file")
    if path.stat().st_size == 0:
        raise RunReadError(f"{path}: the file is empty")
    times: dict[str, list[int]] = {}
    published: dict[str, list[int]] = {}
    values: dict[str, list[float]] = {}
    counts: dict[str, int] = {}
    types: dict[str, str] = {}
    metadata: dict[str, dict] = {}
    events: dict[str, list[tuple[int, str]]] = {}
    clock_times: dict[str, set[int]] = {}
    decoders: dict[str, object] = {}
    labels: dict[str, str] = {}
    try:
        with open(path, "rb") as stream:
            reader = make_reader(stream)
            # file order (log-time order through the whole file costs half the read);
            # each topic is put in log-time order below, ties in file order as mcap has them
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                topic = channel.topic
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
                    metadata.update({k: loads(v) for k, v in record.metadata.items()})
    except Exception as error:  # the mcap reader raises many types on a damaged file
        raise RunReadError(f"{path}: {_diagnose(path, error)}") from None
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
             for topic, ticks in clock_times.items()}
    return Run(path, series, counts, types, metadata, events, times, publish_ns)
