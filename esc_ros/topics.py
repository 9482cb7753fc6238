"""Topic names as recorded (absolute, for the default namespace) and the signals behind them."""

from __future__ import annotations

from esc_ros.core.base import AXIS_SIGNALS
from esc_ros.core.runtime import DIVERGED, HOLD, RESENT, RESET, RESTORED, SEEK, STARTED

Y = "/y"
THETA = "/theta"
CLOCK = "/clock"
PLANT_U = "/plant/u"
DIAGNOSTICS = "/diagnostics"
# std_msgs/String: the supervisor's phase (core/supervisor.py), when it changes
PHASE = "/controller/phase"
# lifecycle_msgs/TransitionEvent of the managed controller (nodes/managed_controller.py)
TRANSITION_EVENT = "/controller/transition_event"
THETA_HAT = "/controller/theta_hat"
AMPLITUDE = "/controller/amplitude"
# What replay needs to recompute every step of a live controller exactly, whatever the clock
# and the link (nodes/controller.py, analysis/replay.py):
# std_msgs/Float64MultiArray "t,y": each sample the controller took, t as the core stepped it
# (the controller's clock at arrival, which no recorder can know: its own receive time is
# later by the transport latency) and y as it arrived (a relay may drop or delay it).
SAMPLE = "/controller/sample"
SAMPLE_ENTRIES = ("t", "y")
# std_msgs/String: what changed the state besides a sample (EVENT_KINDS), "kind" or
# "kind: detail".
EVENT = "/controller/event"
# std_msgs/String (latched): the configuration as JSON, at start and after each live change.
CONFIG = "/controller/config"
# The event kinds (EVENT_KINDS) and their details are the runtime's (core/runtime.py).
EVENT_KINDS = (STARTED, RESTORED, HOLD, SEEK, RESET, RESENT, DIVERGED)

def event_text(kind: str, detail: str = "") -> str:
    return f"{kind}: {detail}" if detail else kind


def parse_event(text: str) -> tuple[str, str]:
    """(kind, detail) of an ``EVENT`` message; ValueError for a kind not in EVENT_KINDS."""
    kind, _, detail = text.partition(": ")
    if kind not in EVENT_KINDS:
        raise ValueError(f"{EVENT}: unknown event {text[:40]!r}")
    return kind, detail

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


def axis_label(names: tuple[str, ...] | list[str]) -> str:
    """layout.dim[0].label of a value per axis: the axis names, comma-separated ("axis" when
    the axes have no names), so a reader can tell the entries apart."""
    return ",".join(names) if names else "axis"


# The controller's signals of one step as one std_msgs/Float64MultiArray (``~/state``, the
# default; ``signal_topics: true`` publishes one topic per signal instead). layout.dim[0] has
# one entry per value, its label naming them in order: each signal of ``signal_names``, a
# per-axis one once per axis ("theta_hat" with one axis, "theta_hat/x1" or "theta_hat/0" with
# several, by axis name or index), e.g. "theta_hat,amplitude,xi,eta" for scheme-2 on one axis.
STATE = "state"


def state_entries(signals: tuple[str, ...], axes: int,
                  axis_names: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """The entry names of a ``~/state`` message, in order (see STATE)."""
    suffixes = list(axis_names) or [str(i) for i in range(axes)]
    return tuple(entry for name in signals
                 for entry in ([name] if axes == 1 or name not in AXIS_SIGNALS
                               else [f"{name}/{suffix}" for suffix in suffixes]))


def split_state(label: str) -> dict[str, tuple[slice, str]]:
    """{signal: (slice of a ``~/state`` row, axis label)} from layout.dim[0].label; the axis
    label (as ``axis_label``) is "" for a signal of one unsuffixed entry. ValueError if the
    label does not name entries as ``state_entries`` does."""
    spans: dict[str, tuple[int, int, list[str]]] = {}
    for index, entry in enumerate(label.split(",") if label else []):
        name, slash, suffix = entry.partition("/")
        first, stop, suffixes = spans.get(name, (index, index, []))
        # a name once, or once per axis in a row, each with its axis
        if not name or stop != index or (stop > first and not (slash and suffixes)):
            raise ValueError(f"layout label {label!r} is not a state layout (entry {index}, "
                             f"{entry!r})")
        spans[name] = (first, index + 1, suffixes + [suffix] if slash else suffixes)
    return {name: (slice(first, stop), ",".join(suffixes) if suffixes else "")
            for name, (first, stop, suffixes) in spans.items()}
