"""Messages a recording misses, told by gaps in the writers' publication sequence numbers."""

from __future__ import annotations

from collections.abc import Iterable, Mapping


def describe_missing(missing: Mapping[str, int], uncounted: Iterable[str]) -> str:
    """'/y 46, /theta 2 (not counted, more than one writer: /diagnostics)', or 'none'."""
    text = ", ".join(f"{topic} {count}" for topic, count in sorted(missing.items())) or "none"
    uncounted = sorted(uncounted)
    if uncounted:
        text += f" (not counted, more than one writer: {', '.join(uncounted)})"
    return text


class SequenceGaps:
    """Per topic, how many publication sequence numbers were skipped.

    DDS numbers each writer's samples 1, 2, 3, ... and a reliable reader gets them in order,
    so a skip is a sample the middleware gave up on. The numbers do not say which writer
    sent a sample: once a topic's numbers go back (a second writer, or one that restarted)
    its count is no longer meaningful, and the topic is reported as not counted.
    """

    def __init__(self) -> None:
        self._last: dict[str, int] = {}
        self.missing: dict[str, int] = {}
        self.uncounted: set[str] = set()

    def add(self, topic: str, sequence: int | None) -> None:
        if sequence is None or topic in self.uncounted:
            return
        last = self._last.get(topic)
        if last is not None:
            if sequence <= last:
                self.uncounted.add(topic)
                self.missing.pop(topic, None)
                return
            if sequence > last + 1:
                self.missing[topic] = self.missing.get(topic, 0) + sequence - last - 1
        self._last[topic] = sequence

    def summary(self) -> str:
        return f"missing by sequence number: {describe_missing(self.missing, self.uncounted)}"
