"""Record controller/plant samples (from an offline run) with the live recorder's topics."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from esc_ros import __version__, topics
from esc_ros.recording.metadata import dumps
from esc_ros.recording.reader import METADATA_NAME
from esc_ros.recording.schemas import (
    CLOCK,
    FLOAT64,
    STRING,
    encode_clock,
    encode_float64,
    encode_string,
)
from esc_ros.recording.writer import BagWriter
from esc_ros.simulation import Sample


def write_run_metadata(writer: BagWriter, source: str, **sections: Mapping[str, Any]) -> None:
    """The configuration of the run as one metadata record, each section as JSON."""
    record = {"source": source, "esc_ros_version": __version__, **sections}
    writer.add_metadata(METADATA_NAME, {key: dumps(value) for key, value in record.items()})


class SampleRecorder:
    def __init__(self, writer: BagWriter, signals: tuple[str, ...]) -> None:
        self._writer = writer
        self._signal_topics = list(topics.controller_signal_topics(signals).items())
        writer.add_topic(topics.CLOCK, CLOCK)
        for topic in (topics.Y, topics.THETA, topics.PLANT_U, *dict(self._signal_topics)):
            writer.add_topic(topic, FLOAT64)
        writer.add_topic(topics.PHASE, STRING)
        self._phase = ""

    def __call__(self, sample: Sample) -> None:
        write, t_ns, signals = self._writer.write, sample.t_ns, sample.signals
        write(topics.CLOCK, t_ns, encode_clock(t_ns))
        write(topics.Y, t_ns, encode_float64(sample.plant.y))
        write(topics.PLANT_U, t_ns, encode_float64(sample.plant.u))
        write(topics.THETA, t_ns, encode_float64(signals.theta))
        for topic, field in self._signal_topics:
            write(topic, t_ns, encode_float64(getattr(signals, field)))
        if signals.phase != self._phase:  # as the controller node: when it changes
            self._phase = signals.phase
            write(topics.PHASE, t_ns, encode_string(signals.phase))
