"""A Foxglove layout of the paper's panels, for a live run (``esc_ros bridge``) or a recording.

Built from the controller's configuration, so each plot's message paths name the entries the
nodes publish: theta (``/theta.data``, or ``.data[i]`` per axis with several), and from the
controller's ``~/state`` theta_hat, the amplitude and xi at their indices in its layout
(topics.state_entries); y; the phase as a state transition panel; and /diagnostics. One plot
line per axis of a vector theta. Foxglove has no constant plot line, so theta* is not drawn;
the recording's metadata and ``esc_ros verify`` give it.
"""

from __future__ import annotations

from esc_ros.core import EscConfig, make_controller
from esc_ros.topics import DIAGNOSTICS, PHASE, STATE, THETA, Y, controller_topic, state_entries

STATE_TOPIC = controller_topic(STATE)


def _line(path: str, label: str) -> dict:
    return {"value": path, "enabled": True, "timestampMethod": "receiveTime", "label": label}


def _plot(title: str, lines: list[dict]) -> dict:
    return {"title": title, "paths": lines, "showLegend": True, "legendDisplay": "floating",
            "showXAxisLabels": True, "showYAxisLabels": True, "xAxisVal": "timestamp",
            "isSynced": True}


def foxglove_layout(config: EscConfig) -> dict:
    """The layout (Foxglove's layout JSON) for a controller of ``config``."""
    signals = make_controller(config).signal_names
    entries = state_entries(signals, config.axes, config.axis_names)
    suffixes = list(config.axis_names) or [str(i) for i in range(config.axes)]
    axes = [("", "")] if config.axes == 1 else [(f"/{s}", f"[{i}]")
                                                for i, s in enumerate(suffixes)]

    def state(signal: str, axis: str) -> str:
        return f"{STATE_TOPIC}.data[{entries.index(signal + axis)}]"

    theta = [line for axis, index in axes for line in (
        _line(f"{THETA}.data{index}", f"theta{axis}"),
        _line(state("theta_hat", axis), f"theta_hat{axis}"))]
    amplitude = [line for axis, _ in axes for line in (
        _line(state("amplitude", axis), f"amplitude{axis}"),
        _line(state("xi", axis), f"xi{axis}"))]
    panels = {
        "Plot!theta": _plot("theta and theta_hat", theta),
        "Plot!y": _plot("output y", [_line(f"{Y}.data", "y")]),
        "Plot!amplitude": _plot("amplitude a and xi", amplitude),
        "StateTransitions!phase": {"paths": [{"value": f"{PHASE}.data",
                                              "timestampMethod": "receiveTime"}],
                                   "isSynced": True},
        "DiagnosticSummary!diagnostics": {"topicToRender": DIAGNOSTICS, "minLevel": 0,
                                          "pinnedIds": [], "hardwareIdFilter": "",
                                          "sortByLevel": True},
    }
    column = {"first": "Plot!theta", "second": {
        "first": "Plot!y", "second": "Plot!amplitude", "direction": "column"},
        "direction": "column", "splitPercentage": 40}
    side = {"first": "StateTransitions!phase", "second": "DiagnosticSummary!diagnostics",
            "direction": "column", "splitPercentage": 30}
    return {"configById": panels, "globalVariables": {}, "userNodes": {},
            "playbackConfig": {"speed": 1.0},
            "layout": {"first": column, "second": side, "direction": "row",
                       "splitPercentage": 70}}
