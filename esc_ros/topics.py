"""Topic names as recorded (absolute, for the default namespace) and the signals behind them."""

from __future__ import annotations

Y = "/y"
THETA = "/theta"
CLOCK = "/clock"
PLANT_U = "/plant/u"
DIAGNOSTICS = "/diagnostics"
PHASE = "/controller/phase"  # std_msgs/String: seeking, settled or probing, when it changes
# lifecycle_msgs/TransitionEvent of the managed controller (nodes/managed_controller.py)
TRANSITION_EVENT = "/controller/transition_event"
THETA_HAT = "/controller/theta_hat"
AMPLITUDE = "/controller/amplitude"

# The QoS of every data topic (nodes/common.DATA_QOS is built from it, and the writer puts it
# in an offline file's channel metadata): deep reliable history, so a recorder that falls
# behind by a burst still gets every sample.
DATA_QOS_SETTINGS = {"history": "keep_last", "depth": 1000, "reliability": "reliable",
                     "durability": "volatile"}


def controller_topic(signal: str, node: str = "/controller") -> str:
    return f"{node}/{signal}"


def controller_signal_topics(signals: tuple[str, ...]) -> dict[str, str]:
    """{recorded topic: EscSignals field} for a scheme's signals (core ``signal_names``)."""
    return {controller_topic(name): name for name in signals}
