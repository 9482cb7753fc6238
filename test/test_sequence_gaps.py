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


def test_a_late_match_and_a_restarted_writer_say_what_they_lost_and_where():
    """A writer first taken at number 6 published 5 before the reader matched; a restarted
    writer (numbers from 1 again) first taken at 4, after 10 messages, lost 3 there."""
    stream = [("/theta", n) for n in range(6, 11)] + [("/theta", n) for n in range(4, 9)] + \
        [("/y", n) for n in range(1, 11)]
    gaps = _count(stream)
    assert gaps.writers == {"/theta": [(0, 5), (5, 3)]}  # /y lost nothing: not listed
    assert "published before this recorder matched: /theta 5" in gaps.summary()


def test_interleaved_writers_give_no_starts_to_align_by():
    stream = [("/diagnostics", n) for n in range(3, 60) for _writer in ("a", "b")]
    assert _count(stream).writers == {}
