"""What a controller does with a sample that arrives at clock time t (ROS-free).

The controller node takes one step per received ``y`` at its clock's time. Two cases need
care, and this class decides them so that they can be tested without a ROS graph:

* On sim time the lockstep plant publishes ``/clock`` = t_k and then y_k; y_k can arrive
  before the clock tick, at a time not past the previous sample. It waits (the newest one
  only: a waiting sample that a newer one replaces is rejected) and is taken once the clock
  moves.
* A controller restored from a checkpoint that holds step k may be sent step k again (the
  kill came before the plant got theta_k): a sample at exactly the restored time is answered
  with the restored theta, not integrated a second time.
"""

from __future__ import annotations

from enum import Enum


class Decision(Enum):
    TAKE = "take"  # step the controller with this sample now
    WAIT = "wait"  # wait for the clock to move past the last sample
    WAIT_REPLACING = "wait, replacing"  # as WAIT; the sample waiting before is dropped
    ANSWER_RESTORED = "answer restored"  # publish the restored theta again, no step


class SampleGate:
    def __init__(self, restored_ns: int | None = None) -> None:
        self.last_ns = restored_ns  # time of the last sample taken
        self._restored_ns = restored_ns
        self.waiting: float | None = None

    def offer(self, now_ns: int, y: float) -> Decision:
        if now_ns == self._restored_ns:
            self._restored_ns = None
            return Decision.ANSWER_RESTORED
        if self.last_ns is not None and now_ns <= self.last_ns:
            replacing = self.waiting is not None
            self.waiting = y
            return Decision.WAIT_REPLACING if replacing else Decision.WAIT
        self._restored_ns = None
        return Decision.TAKE

    def taken(self, t_ns: int) -> None:
        """The controller stepped with the sample at ``t_ns``."""
        self.last_ns = t_ns

    def release(self) -> float | None:
        """The waiting sample, once the clock has moved (None: nothing waits)."""
        y, self.waiting = self.waiting, None
        return y
