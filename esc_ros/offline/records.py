"""The offline loop's samples recorded with the live recorder's topics and types."""

from __future__ import annotations

import numpy as np

from esc_ros import topics
from esc_ros.offline.loop import Sample
from esc_ros.recording.schemas import (
    CLOCK,
    FLOAT64,
    FLOAT64_ARRAY,
    STRING,
    encode_clock,
    encode_float64,
    encode_float64_array,
    encode_string,
)
from esc_ros.recording.writer import BagWriter


class SampleRecorder:
    """The topics and types the live nodes publish, in their default form unless told: the
    controller's signals as one ``~/state`` message per step (``signal_topics``: one topic
    each), the plant's u only with ``publish_input``; with several axes theta, u and the
    per-axis signals as Float64MultiArray labelled with the axis names."""

    def __init__(self, writer: BagWriter, signals: tuple[str, ...], axes: int = 1,
                 axis_names: tuple[str, ...] = (), signal_topics: bool = False,
                 publish_input: bool = False) -> None:
        self._writer = writer
        label = topics.axis_label(axis_names)

        def encoder(per_axis: bool):
            if per_axis and axes > 1:
                return FLOAT64_ARRAY, lambda value: encode_float64_array(value, label)
            return FLOAT64, encode_float64

        self._fields = signals
        self._state = None if signal_topics else topics.controller_topic(topics.STATE)
        self._signal_topics = [(topic, field, encoder(field in topics.AXIS_SIGNALS))
                               for topic, field in
                               topics.controller_signal_topics(signals).items()
                               ] if signal_topics else []
        if self._state is not None:
            self._state_label = ",".join(topics.state_entries(signals, axes, axis_names))
            writer.add_topic(self._state, FLOAT64_ARRAY)
        writer.add_topic(topics.CLOCK, CLOCK)
        writer.add_topic(topics.Y, FLOAT64)
        (array_type, self._encode_axes) = encoder(True)
        self._u = publish_input
        for topic in (topics.THETA, topics.PLANT_U) if publish_input else (topics.THETA,):
            writer.add_topic(topic, array_type)
        for topic, _, (message_type, _) in self._signal_topics:
            writer.add_topic(topic, message_type)
        writer.add_topic(topics.PHASE, STRING)
        self._phase = ""

    def __call__(self, sample: Sample) -> None:
        write, t_ns, signals = self._writer.write, sample.t_ns, sample.signals
        write(topics.CLOCK, t_ns, encode_clock(t_ns))
        write(topics.Y, t_ns, encode_float64(sample.plant.y))
        if self._u:
            write(topics.PLANT_U, t_ns, self._encode_axes(sample.plant.u))
        write(topics.THETA, t_ns, self._encode_axes(signals.theta))
        if self._state is not None:
            values = np.hstack([getattr(signals, field) for field in self._fields])
            write(self._state, t_ns, encode_float64_array(values, self._state_label))
        for topic, field, (_, encode) in self._signal_topics:
            write(topic, t_ns, encode(getattr(signals, field)))
        if signals.phase != self._phase:  # as the controller node: when it changes
            self._phase = signals.phase
            write(topics.PHASE, t_ns, encode_string(signals.phase))
