"""``esc_ros replay``: re-run the recorded controller offline on the recorded y samples.

The controller configuration comes from the run's metadata record (or a params file), the
samples from the ``/y`` topic: each y at its log time, which is the time the controller took
it at in a lockstep run. A managed controller's recorded transitions are replayed too: leaving
active holds theta at theta_hat, samples while inactive are not taken, and the newest of them
is taken at activation. A recording of ours must replay to within 1e-9; a different result
means the code, the configuration or the recording changed.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from esc_ros.core import EscConfig, make_controller
from esc_ros.params import node_params
from esc_ros.recording.reader import Run, RunReadError
from esc_ros.simulation import seconds
from esc_ros.topics import AMPLITUDE, PHASE, THETA, THETA_HAT, TRANSITION_EVENT

SIGNALS = {"theta": THETA, "theta_hat": THETA_HAT, "amplitude": AMPLITUDE}


@dataclass
class Difference:
    signal: str
    largest: float
    at_t: float
    compared: int


def controller_config(run: Run, params_file: Path | None) -> EscConfig:
    if params_file is not None:
        return EscConfig.from_params(node_params(params_file, "controller"))
    params = run.metadata.get("controller")
    if not isinstance(params, dict):
        raise RunReadError(f"{run.path}: no controller configuration in the file's metadata; "
                           "give --params FILE")
    return EscConfig.from_params(params)


def replay(run: Run, config: EscConfig, y_topic: str = "/y") -> dict[str, Difference]:
    """Largest |recorded - recomputed| per signal, message by message."""
    controller = make_controller(config)
    recomputed: dict[str, list[float]] = {name: [] for name in SIGNALS}
    times: list[float] = []
    phase_changes, phase = [], controller.phase

    def publish(t_ns: int) -> None:  # what the node publishes after a step or a hold
        signals = controller.signals
        for name in SIGNALS:
            recomputed[name].append(getattr(signals, name))
        times.append(seconds(t_ns))

    active = TRANSITION_EVENT not in run.events  # a managed one starts inactive
    waiting = None
    for t_ns, kind, y in _inputs(run, y_topic):
        if kind == ACTIVATE:
            active = True
            if waiting is not None:  # answered at activation (managed_controller.py)
                t_ns, y, kind = *waiting, SAMPLE
                waiting = None
        elif kind in (DEACTIVATE, DEACTIVATE_FIRST):
            if active and controller.status.samples:
                controller.hold()
                publish(t_ns)
            active = False
        if kind != SAMPLE:
            continue
        if not active:
            waiting = (t_ns, y)
            continue
        controller.step(seconds(t_ns), y)
        publish(t_ns)
        if controller.phase != phase:
            phase = controller.phase
            phase_changes.append((t_ns, phase))
    differences = {}
    if PHASE in run.events:
        differences["phase changes"] = _phase_difference(run.events[PHASE][1:], phase_changes)
    for name, topic in SIGNALS.items():
        if topic not in run.series:
            continue
        recorded = run.series[topic].values
        n = min(len(recorded), len(recomputed[name]))
        if len(recorded) != len(recomputed[name]):
            differences[f"{name} count"] = Difference(
                f"{name} count", float(abs(len(recorded) - len(recomputed[name]))), 0.0, n)
        error = np.abs(recorded[:n] - np.asarray(recomputed[name][:n]))
        if error.ndim == 2:  # several axes: the worst axis of each sample
            error = error.max(axis=1)
        worst = int(np.nanargmax(error)) if n else 0
        differences[name] = Difference(name, float(error[worst]) if n else 0.0,
                                       times[worst] if n else 0.0, n)
    return differences


DEACTIVATE_FIRST, SAMPLE, ACTIVATE, DEACTIVATE = -1, 0, 1, 2  # the order at equal times


def _inputs(run: Run, y_topic: str) -> list[tuple[int, int, float]]:
    """(t_ns, kind, y): the recorded samples and a managed controller's activations and
    deactivations (leaving active holds theta), in the order it met them: at equal times the
    sample first, except for a deactivation the controller published before answering that
    sample. A transition is placed by its first event (inactive -> activating): the node acts
    in the callback, so the event that ends the transition may already carry the next step's
    time."""
    samples = run[y_topic]
    inputs = [(t_ns, SAMPLE, y) for t_ns, y in zip(samples.t_ns.tolist(),
                                                   samples.values.tolist(), strict=True)]
    sample_times = set(samples.t_ns.tolist())
    for (t_ns, text), published_ns in zip(run.events.get(TRANSITION_EVENT, ()),
                                          run.published.get(TRANSITION_EVENT, ()), strict=True):
        start, goal = text.split(" -> ", 1)
        if goal == "activating":
            inputs.append((t_ns, ACTIVATE, 0.0))
        elif start == "active":
            # The recorder stamps each message with the step it was published in, so a
            # sample of the same time may have come just before or just after the
            # deactivation; the controller's publication order tells which: taken first, it
            # was answered by a theta of that time published before the event.
            before = t_ns in sample_times and not _answered_before(run, t_ns, published_ns)
            inputs.append((t_ns, DEACTIVATE_FIRST if before else DEACTIVATE, 0.0))
    inputs.sort(key=lambda entry: entry[:2])
    return inputs


def _answered_before(run: Run, t_ns: int, published_ns: int) -> bool:
    if THETA not in run.series:
        return False
    at_t = run.series[THETA].t_ns == t_ns
    return bool(np.any(run.published[THETA][at_t] < published_ns))


def _phase_difference(recorded: list[tuple[int, str]],
                      recomputed: list[tuple[int, str]]) -> Difference:
    """Largest difference in seconds between the recorded and recomputed change times (the
    first recorded message is the phase at start); inf when the sequences of phases differ."""
    if [p for _, p in recorded] != [p for _, p in recomputed]:
        return Difference("phase changes", float("inf"), 0.0, len(recorded))
    gaps = [(abs(a - b) / 1e9, a / 1e9) for (a, _), (b, _) in zip(recorded, recomputed,
                                                                 strict=True)]
    largest, at_t = max(gaps, default=(0.0, 0.0))
    return Difference("phase changes", largest, at_t, len(recorded))
