"""The recorder's loss count: skipped publication sequence numbers, per topic."""

from __future__ import annotations

from esc_ros.recording.sequence import SequenceGaps


def _count(stream):
    gaps = SequenceGaps()
    for topic, sequence in stream:
        gaps.add(topic, sequence)
    return gaps


def test_skipped_numbers_are_counted_per_topic():
    received = [n for n in range(1, 101) if not 40 <= n < 47 and n != 90]  # 8 lost
    stream = [("/y", n) for n in received] + [("/theta", n) for n in range(1, 101)]
    gaps = _count(stream)
    assert gaps.missing == {"/y": 8}
    assert gaps.uncounted == set()
    assert "/y 8" in gaps.summary()


def test_a_second_writer_makes_the_topic_uncounted_instead_of_inventing_losses():
    # two writers interleaved: each one's numbers are complete, the mix is not monotonic
    stream = [("/diagnostics", n) for n in range(1, 20) for _writer in ("a", "b")]
    gaps = _count(stream)
    assert gaps.missing == {}
    assert gaps.uncounted == {"/diagnostics"}
    assert "not counted" in gaps.summary()


def test_an_rmw_without_sequence_numbers_reports_nothing_missing():
    gaps = _count([("/y", None)] * 5)
    assert gaps.missing == {} and gaps.uncounted == set()
