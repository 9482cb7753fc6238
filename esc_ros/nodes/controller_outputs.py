"""Every topic the controller node publishes, and the order a step's messages go out in.

theta on ``theta`` (and one Float64 per axis on ``theta/<axis>``), the step's signals as one
``~/state`` message (std_msgs/Float64MultiArray, its entries named by its layout:
topics.state_entries; the names also latched on ``~/state_layout``) or with ``signal_topics``
one topic per signal (``~/theta_hat``, ...), the sample taken (``~/sample``), the phase
(``~/phase``), the events and configurations replay needs (``~/event``, ``~/config``), and
/diagnostics.
"""

from __future__ import annotations

from array import array
from collections.abc import Callable
from operator import attrgetter

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from std_msgs.msg import Float64, Float64MultiArray, String

from esc_ros.core.base import EscController, EscSignals
from esc_ros.core.config import EscConfig
from esc_ros.core.runtime import Diagnostics
from esc_ros.nodes.common import (
    EVENT_QOS,
    LATCHED_QOS,
    RECORD_QOS,
    axis_array_message,
    diagnostics_message,
    set_data,
    state_message,
)
from esc_ros.recording import metadata
from esc_ros.topics import AXIS_SIGNALS, SAMPLE_ENTRIES, STATE, event_text, state_entries

# (message type, topic, QoS) -> publisher; a data publisher (DATA_QOS) when QoS is None
Publisher = Callable[[type, str, object], object]


class ControllerOutputs:
    def __init__(self, controller: EscController, publisher: Publisher, signal_topics: bool,
                 signals_first: bool) -> None:
        self._controller = controller
        self._signals_first = signals_first
        self._axes = controller.axes
        config = controller.config
        self._make = publisher
        self._theta_pub, self._theta_message = self._output("theta", config, per_axis=True)
        names = controller.signal_names
        self._signal_pubs, self._state_pub = [], None
        if signal_topics:
            self._signal_pubs = [
                (name, *self._output(f"~/{name}", config, per_axis=name in AXIS_SIGNALS))
                for name in names]
        else:
            entries = state_entries(names, controller.axes, config.axis_names)
            self._state_pub = publisher(Float64MultiArray, f"~/{STATE}", None)
            self._state_message = state_message(entries)
            self._state_fields = attrgetter(*names)
            publisher(String, f"~/{STATE}_layout", LATCHED_QOS).publish(
                String(data=",".join(entries)))
        # one Float64 per axis too, for plants whose drivers take one setpoint each
        self._axis_pubs = [(i, *self._output(f"theta/{name}", config, per_axis=False))
                           for i, name in enumerate(config.axis_names)]
        self._phase_pub = publisher(String, "~/phase", EVENT_QOS)
        self._config_pub = publisher(String, "~/config", LATCHED_QOS)
        self._sample_pub = publisher(Float64MultiArray, "~/sample", RECORD_QOS)
        self._sample_message = state_message(SAMPLE_ENTRIES)
        self._event_pub = publisher(String, "~/event", EVENT_QOS)
        self._diagnostics_pub = publisher(DiagnosticArray, "/diagnostics", 10)

    def _output(self, topic: str, config: EscConfig, per_axis: bool):
        """(publisher, reused message) of an output: std_msgs/Float64, or for a per-axis
        value of several axes std_msgs/Float64MultiArray with its one dimension labelled
        (the ros2_controllers convention for command vectors)."""
        if per_axis and config.axes > 1:
            return (self._make(Float64MultiArray, topic, None),
                    axis_array_message(config.axis_names, config.axes))
        return self._make(Float64, topic, None), Float64()

    def answer(self, theta, sample: tuple[float, float] | None, phase: str | None,
               signals: EscSignals) -> None:
        """One step's messages. On sim time the signals go first, so all of step k is
        published before the plant's next /clock tick (a recorder stamps by that order); on
        the wall clock theta goes first, for the shortest y -> theta latency. The sample
        taken, if any, always comes before the state and the phase it led to (replay dates a
        phase by it)."""
        set_data(self._theta_message, theta)
        if not self._signals_first:
            self._publish_theta(theta)
        if sample is not None:
            self._sample_message.data = array("d", sample)
            self._sample_pub.publish(self._sample_message)
        if self._state_pub is not None:
            values = self._state_fields(signals)
            self._state_message.data = array(
                "d", values if self._axes == 1 else np.hstack(values).tobytes())
            self._state_pub.publish(self._state_message)
        for field, publisher, message in self._signal_pubs:
            set_data(message, getattr(signals, field))
            publisher.publish(message)
        if phase is not None:
            self.phase(phase)
        if self._signals_first:
            self._publish_theta(theta)

    def _publish_theta(self, theta) -> None:
        self._theta_pub.publish(self._theta_message)
        for axis, publisher, message in self._axis_pubs:
            message.data = float(theta[axis])
            publisher.publish(message)

    def phase(self, phase: str) -> None:
        self._phase_pub.publish(String(data=phase))

    def event(self, kind: str, detail: str = "") -> None:
        self._event_pub.publish(String(data=event_text(kind, detail)))

    def config(self, config: EscConfig) -> None:
        self._config_pub.publish(String(data=metadata.dumps(config.to_params())))

    def diagnostics(self, d: Diagnostics, name: str, stamp) -> None:
        self._diagnostics_pub.publish(diagnostics_message(
            name, d.ok, d.message, self._controller.config.scheme, d.values, stamp))
