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


def writer_starts(recorder: object) -> dict[str, list[tuple[int, int]]]:
    """The live recorder's ``writers`` (SequenceGaps.writers) from its metadata section;
    {} when it has none (another recorder, or nothing lost)."""
    known = recorder.get("writers") if isinstance(recorder, Mapping) else None
    if not isinstance(known, Mapping):
        return {}
    return {topic: [(int(taken), int(lost)) for taken, lost in starts]
            for topic, starts in known.items()}


def lost_before_first(starts: Mapping[str, list[tuple[int, int]]]) -> dict[str, int]:
    """Per topic, what its first writer published before the recorder's first message."""
    return {topic: writers[0][1] for topic, writers in starts.items() if writers[0][1]}


class SequenceGaps:
    """Per topic, how many publication sequence numbers were skipped.

    DDS numbers each writer's samples 1, 2, 3, ... and a reliable reader gets them in order,
    so a skip is a sample the middleware gave up on. The numbers do not say which writer
    sent a sample: once a topic's numbers go back (a second writer, or one that restarted)
    its count is no longer meaningful, and the topic is reported as not counted.

    Where each writer's numbers start tells what a late match lost: a writer taken first at
    n published n - 1 messages before this reader matched it (discovery, a recorder started
    after it, or a restarted node's new writer). ``writers`` keeps, per topic, (messages
    taken before that writer's first, the messages it published before it) for each start:
    the first writer, then each time the numbers go back. Writers that interleave (more
    than ``MAX_STARTS`` starts) cannot be told apart, and the topic has none.
    """

    MAX_STARTS = 32

    def __init__(self) -> None:
        self._last: dict[str, int] = {}
        self._taken: dict[str, int] = {}
        self._starts: dict[str, list[tuple[int, int]]] = {}
        self.missing: dict[str, int] = {}
        self.uncounted: set[str] = set()

    @property
    def writers(self) -> dict[str, list[tuple[int, int]]]:
        """Per topic whose writers lost messages to a late match, each writer's start:
        (messages taken before it, messages it published before its first taken)."""
        return {topic: starts for topic, starts in sorted(self._starts.items())
                if len(starts) <= self.MAX_STARTS and any(lost for _, lost in starts)}

    def add(self, topic: str, sequence: int | None) -> None:
        if sequence is None:
            return
        last = self._last.get(topic)
        taken = self._taken.get(topic, 0)
        self._taken[topic] = taken + 1
        if last is None or sequence <= last:
            self._starts.setdefault(topic, []).append((taken, sequence - 1))
        self._last[topic] = sequence
        if topic in self.uncounted:
            return
        if last is not None:
            if sequence <= last:
                self.uncounted.add(topic)
                self.missing.pop(topic, None)
                return
            if sequence > last + 1:
                self.missing[topic] = self.missing.get(topic, 0) + sequence - last - 1

    def summary(self) -> str:
        text = f"missing by sequence number: {describe_missing(self.missing, self.uncounted)}"
        if late := lost_before_first(self.writers):
            text += f", published before this recorder matched: {describe_missing(late, ())}"
        return text
