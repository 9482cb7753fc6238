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


# The controller's signals of one value per axis (the rest, eta, filters the one output y);
# with several axes these and theta are std_msgs/Float64MultiArray.
AXIS_SIGNALS = ("theta", "theta_hat", "amplitude", "xi", "gradient_estimate")


def controller_topic(signal: str, node: str = "/controller") -> str:
    return f"{node}/{signal}"


def controller_signal_topics(signals: tuple[str, ...]) -> dict[str, str]:
    """{recorded topic: EscSignals field} for a scheme's signals (core ``signal_names``)."""
    return {controller_topic(name): name for name in signals}


def axis_label(names: tuple[str, ...] | list[str]) -> str:
    """layout.dim[0].label of a value per axis: the axis names, comma-separated ("axis" when
    the axes have no names), so a reader can tell the entries apart."""
    return ",".join(names) if names else "axis"
