"""The controller node's sample decisions, offline (core/sample_gate.py)."""

from __future__ import annotations

from esc_ros.core.sample_gate import Decision, SampleGate


def test_a_sample_before_its_clock_tick_waits_and_the_newest_wins():
    gate = SampleGate()
    assert gate.offer(100, 1.0) is Decision.TAKE
    gate.taken(100)
    # y of step k+1 arrived while the clock still says t_k: it waits
    assert gate.offer(100, 2.0) is Decision.WAIT
    assert gate.offer(100, 3.0) is Decision.WAIT_REPLACING  # the older one is dropped
    assert gate.release() == 3.0 and gate.release() is None
    assert gate.offer(200, 3.0) is Decision.TAKE


def test_the_step_a_checkpoint_took_is_answered_once_not_integrated_again():
    gate = SampleGate(restored_ns=500)
    assert gate.offer(500, 1.0) is Decision.ANSWER_RESTORED
    assert gate.offer(500, 1.0) is Decision.WAIT  # a second resend is an ordinary early sample
    assert gate.offer(600, 1.0) is Decision.TAKE


def test_time_that_does_not_advance_past_a_restored_run_waits():
    gate = SampleGate(restored_ns=500)
    assert gate.offer(400, 1.0) is Decision.WAIT  # before the restored time: not taken
    assert gate.release() == 1.0  # the clock moved on
    assert gate.offer(700, 1.0) is Decision.TAKE
    gate.taken(700)
    assert gate.offer(500, 2.0) is Decision.WAIT  # the restored answer is gone once moved on
