"""The topics a recorder or a bridge takes raw (CDR bytes, never decoded): each entry of a
``topics`` list is ``name`` (one of our topics, whose type is known, or another, taken as
Float64 until its publisher says otherwise) or ``name:pkg/msg/Type``."""

from __future__ import annotations

import importlib
from collections.abc import Callable

from rclpy.node import Node

from esc_ros.nodes.common import DATA_QOS, EVENT_QOS, RECORD_QOS, NodeStartupError
from esc_ros.recording.schemas import (
    CLOCK,
    DIAGNOSTIC_ARRAY,
    FLOAT64,
    FLOAT64_ARRAY,
    STRING,
    TRANSITION_EVENT,
)

DEFAULT_TOPICS = [  # both forms of the controller's signals (its signal_topics setting)
    "/clock", "y", "theta", "plant/u", "controller/state", "controller/theta_hat",
    "controller/amplitude", "controller/xi", "controller/eta", "controller/gradient_estimate",
    "controller/phase", "controller/transition_event", "/diagnostics",
    # what replay needs on any clock (topics.SAMPLE, EVENT, CONFIG)
    "controller/sample", "controller/event", "controller/config",
]
KNOWN_TYPES = {"/clock": CLOCK, "/diagnostics": DIAGNOSTIC_ARRAY, "controller/phase": STRING,
               "controller/state": FLOAT64_ARRAY, "controller/sample": FLOAT64_ARRAY,
               "controller/event": STRING, "controller/config": STRING,
               "controller/transition_event": TRANSITION_EVENT}
# published latched (with a history): subscribed the same way, so a recorder or a bridge that
# starts after the controller still gets its phase, its start event and its configuration
EVENT_TOPICS = {"controller/phase", "controller/event", "controller/config"}
# the controller's record of its samples, kept for a late reader (common.RECORD_QOS)
RECORD_TOPICS = {"controller/sample"}


def ignore(_message) -> None:
    """A polled subscription's callback, which no executor runs."""


def message_class(type_name: str):
    package, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), name)


class RawTopics:
    """Raw subscriptions of a ``topics`` list on ``node``; ``callback(topic)`` gives each
    topic's message callback (none: the subscriptions are polled)."""

    def __init__(self, node: Node, entries: list[str],
                 callback: Callable[[str], Callable] | None = None) -> None:
        self._node = node
        self._callback = callback
        self.types: dict[str, str] = {}  # topic (resolved): type name
        self.latched: set[str] = set()  # topics subscribed with a history (EVENT_TOPICS)
        self.subscriptions: list[tuple[str, object]] = []
        self._guessed: dict[str, str] = {}  # topic: entry name, subscribed as Float64 by guess
        for entry in entries:
            self._subscribe(entry)

    @property
    def guessing(self) -> bool:
        """Some topic is still taken as Float64 by guess (``discover`` may learn its type)."""
        return bool(self._guessed)

    def _subscribe(self, entry: str) -> None:
        """Subscribe with the given type, else with the one our topics have (a fixed type, or
        Float64 for the rest), so nothing is missed while the graph forms; ``discover``
        replaces a guessed Float64 by what the publisher offers (theta is Float64MultiArray
        with several axes; a user's plant may publish y as it likes)."""
        name, _, type_name = entry.partition(":")
        topic = self._node.resolve_topic_name(name)
        if not type_name:
            type_name = KNOWN_TYPES.get(name, FLOAT64)
            if name not in KNOWN_TYPES:
                self._guessed[topic] = name
        try:
            kind = message_class(type_name)
        except (ValueError, ImportError, AttributeError):
            raise NodeStartupError(
                f"parameter 'topics': entry {entry!r} has unknown type {type_name!r} "
                "(expected pkg/msg/Type of an installed package)"
            ) from None
        self.types[topic] = type_name
        if name in EVENT_TOPICS:
            self.latched.add(topic)
        callback = self._callback(topic) if self._callback else ignore
        qos = EVENT_QOS if name in EVENT_TOPICS else RECORD_QOS if name in RECORD_TOPICS \
            else DATA_QOS
        self.subscriptions.append(
            (topic, self._node.create_subscription(kind, topic, callback, qos, raw=True)))

    def discover(self) -> list[str]:
        """A topic subscribed as Float64 by guess whose publisher offers another type is
        subscribed again with that type (before any of its messages could match); returns
        the topics whose type changed."""
        changed = []
        for topic, name in list(self._guessed.items()):
            # the graph's count first (of any type, unlike the subscription's matched count):
            # the info query costs more, and most guesses never get a publisher (the form of
            # the controller's signals it does not use)
            if self._node.count_publishers(topic) == 0:
                continue
            publishers = self._node.get_publishers_info_by_topic(topic)
            if not publishers:
                continue
            del self._guessed[topic]
            type_name = publishers[0].topic_type
            if type_name == FLOAT64:
                continue
            try:
                message_class(type_name)
            except (ValueError, ImportError, AttributeError):
                self._node.get_logger().warning(f"{topic}: type {type_name} is not installed "
                                                "here; not taken")
                continue
            index = next(i for i, (t, _) in enumerate(self.subscriptions) if t == topic)
            self._node.destroy_subscription(self.subscriptions.pop(index)[1])
            self._subscribe(f"{name}:{type_name}")
            changed.append(topic)
        return changed
