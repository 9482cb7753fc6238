"""``esc_ros replay``: re-run the recorded controller offline and compare every output.

Three kinds of recording, each replayed on what it holds:

* **exact, from the controller's record** (every live recording since the controller publishes
  ``~/sample``, ``~/event`` and ``~/config``, topics.SAMPLE): each sample the controller took,
  at the time it stepped it, and everything else that changed its state (start, restore from
  a state file with the restored state, hold, seek, reset, a resent answer, a live
  configuration change), taken in the controller's publication order. Exact on any clock and
  any link: wall-clock plants, jitter, a lossy relay, a kill and a restart from the state file.
* **exact, from the log times** (``esc_ros simulate`` files and older lockstep recordings):
  each ``/y`` at its log time, the ``/clock`` time the controller took it at; a managed
  controller's recorded transitions are replayed too.
* **approximate** (a wall-clock recording without the controller's record: an older version,
  or ``ros2 bag record`` of a controller that did not publish it): ``/y`` at the recorder's
  receive times, later than the controller's by the transport latency, and only the samples
  the recorder got (a recorder that matched the plant after the controller did misses the
  first ones), so the recomputation can only agree approximately. It says so and never
  fails: it reports how far it agrees against ``APPROXIMATE_TOLERANCE``.

A recording of ours must replay exactly to within 1e-9; a different result means the code,
the configuration or the recording changed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from esc_ros.core import EscConfig, SampleRejected, make_controller
from esc_ros.core.base import EscController
from esc_ros.core.clock import seconds
from esc_ros.core.runtime import HOLD, KEEPING_THETA_HAT, RESENT, RESET, RESTORED, SEEK, STARTED
from esc_ros.params import node_params
from esc_ros.recording import metadata
from esc_ros.recording.reader import Run, RunReadError
from esc_ros.recording.sequence import writer_starts
from esc_ros.topics import (
    AMPLITUDE,
    CONFIG,
    EVENT,
    PHASE,
    SAMPLE,
    STATE,
    THETA,
    THETA_HAT,
    TRANSITION_EVENT,
    parse_event,
)

SIGNALS = {"theta": THETA, "theta_hat": THETA_HAT, "amplitude": AMPLITUDE}
# approximate replay: the median |recorded - recomputed| theta_hat over the run, as a fraction
# of the range theta_hat covered (a median, since a phase change one sample apart makes a few
# samples differ by a whole dither amplitude; theta_hat itself only moves a little)
APPROXIMATE_TOLERANCE = 0.01
EXACT, EXACT_LOG_TIMES, APPROXIMATE = "exact", "exact (log times)", "approximate"
# an exact replay of our recordings agrees to within this (the CLI's default --tolerance)
EXACT_TOLERANCE = 1e-9


@dataclass
class Difference:
    signal: str
    largest: float
    # s, the sample time of the step (absolute: as the controller stepped it); None: no
    # sample's (the phase at start, or nothing compared)
    at_t: float | None
    compared: int
    # answers of a controller killed mid-answer before a restart, left out (_cut_short)
    cut_short: int = 0


@dataclass
class Replay:
    mode: str  # EXACT, EXACT_LOG_TIMES or APPROXIMATE
    basis: str  # what the recomputation was driven by, in words
    differences: dict[str, Difference] = field(default_factory=dict)
    # APPROXIMATE only: the median |difference| of theta_hat and its bound (both in theta units)
    approximate_median: float | None = None
    approximate_bound: float | None = None

    @property
    def largest(self) -> float:
        return max((d.largest for d in self.differences.values()), default=0.0)

    def matches(self, tolerance: float) -> bool:
        """Exact replays: within ``tolerance``. An approximate one has nothing exact to
        match, so it never fails (see ``approximately_within``)."""
        return self.mode == APPROXIMATE or self.largest <= tolerance

    @property
    def approximately_within(self) -> bool:
        """An approximate replay's median theta_hat difference is within its bound."""
        return self.approximate_median <= self.approximate_bound


def controller_config(run: Run, params_file: Path | None) -> EscConfig:
    """The configuration the controller started with: ``params_file``, else the first one it
    published (``~/config``), else the run's metadata."""
    if params_file is not None:
        return EscConfig.from_params(node_params(params_file, "controller"))
    if run.events.get(CONFIG):
        return EscConfig.from_params(metadata.loads(run.events[CONFIG][0][1]))
    params = run.metadata.get("controller")
    if not isinstance(params, dict):
        raise RunReadError(f"{run.path}: no controller configuration in the file's metadata; "
                           "give --params FILE")
    return EscConfig.from_params(params)


def replay(run: Run, config: EscConfig, y_topic: str = "/y",
           follow_config: bool = True) -> Replay:
    """Recompute the controller's outputs and compare them message by message.
    ``follow_config``: apply the configuration changes the controller published (off when the
    caller gives a configuration of its own)."""
    if SAMPLE in run.series:
        record = f"the controller's record ({SAMPLE}, {EVENT}, {CONFIG})"
        recomputed = _Recomputed.from_record(run, config, follow_config)
        missed = sum(lost for _, lost in
                     writer_starts(run.metadata.get("recorder")).get(SAMPLE, ()))
        if not missed:
            return _compare(run, recomputed, EXACT, record)
        return _approximately(run, recomputed,
                              f"{record}, which lacks {missed} samples: the recorder joined "
                              f"after the controller's first {missed} samples (of a writer), "
                              "so the state they led to is unknown")
    recomputed = _Recomputed.from_log_times(run, config, y_topic)
    if not run.wall_clock:
        return _compare(run, recomputed, EXACT_LOG_TIMES,
                        f"{y_topic} at its log times (the /clock times the controller took it)")
    return _approximately(run, recomputed,
                          f"{y_topic} at the recorder's receive times: this recording has no "
                          f"{SAMPLE} (an older controller, or another recorder's default "
                          "topics), so the controller's own sample times are unknown")


def _approximately(run: Run, recomputed: _Recomputed, basis: str) -> Replay:
    """An approximate replay: compared, and how far it agrees (never a failure)."""
    result = _compare(run, recomputed, APPROXIMATE, basis)
    _check_approximately(run, recomputed, result)
    return result


class _Recomputed:
    """What the controller published, recomputed: each signal per publication, the sample
    time of each publication, and the phase changes (phase, sample time or None at start)."""

    def __init__(self, config: EscConfig) -> None:
        self.controller: EscController = make_controller(config)
        self.signals: dict[str, list] = {name: [] for name in SIGNALS}
        self.times: list[float] = []
        self.phases: list[tuple[str, float | None]] = []
        # the publication count at each start of a controller process (STARTED, RESTORED)
        self.starts: list[int] = []
        self.start_phases: list[int] = []  # the index in ``phases`` of each start's phase
        self._phase = ""
        self._t: float | None = None

    def started(self, controller: EscController) -> None:
        """A node publishes its phase at start (nodes/controller.py ``_start``)."""
        self.controller = controller
        self.starts.append(len(self.times))
        self._phase = controller.phase
        self.start_phases.append(len(self.phases))
        self.phases.append((self._phase, self._t))

    def publish(self, t: float | None = None) -> None:
        """A step's outputs, or a hold's (t None: at the last sample's time)."""
        if t is not None:
            self._t = t
        signals = self.controller.signals
        for name in SIGNALS:
            self.signals[name].append(getattr(signals, name))
        self.times.append(self._t if self._t is not None else math.nan)
        if signals.phase != self._phase:
            self._phase = signals.phase
            self.phases.append((self._phase, self._t))

    @classmethod
    def from_record(cls, run: Run, config: EscConfig, follow_config: bool) -> _Recomputed:
        result = cls(config)
        for _, kind, payload in _controller_record(run):
            if kind == SAMPLE:
                t, y = payload
                result.controller.step(t, y)
                result.publish(t)
            elif kind == CONFIG:
                if follow_config:
                    config = EscConfig.from_params(metadata.loads(payload))
                    _reconfigure(result.controller, config)
            else:
                result._event(*parse_event(payload), config)
        return result

    def _event(self, kind: str, detail: str, config: EscConfig) -> None:
        if kind in (STARTED, RESTORED):
            controller = make_controller(config)
            if kind == RESTORED:
                controller.set_state(metadata.loads(detail))
            self.started(controller)
        elif kind == HOLD:
            self.controller.hold()
            self.publish()
        elif kind == SEEK:
            self.controller.seek()
        elif kind == RESET:
            self.controller.reset(detail == KEEPING_THETA_HAT)
        elif kind == RESENT:
            self.publish()
        # DIVERGED: the step that diverged was not answered, so its sample is not in the
        # record, and nothing is taken until a RESET (of the initial state): nothing to do

    @classmethod
    def from_log_times(cls, run: Run, config: EscConfig, y_topic: str) -> _Recomputed:
        """The older form: /y at its log times, a managed controller's transitions from its
        transition events. Leaving active holds theta at theta_hat, samples while inactive are
        not taken, and the newest of them is taken at activation."""
        result = cls(config)
        result.started(result.controller)
        controller = result.controller
        active = TRANSITION_EVENT not in run.events  # a managed one starts inactive
        waiting = None
        for t_ns, kind, y in _inputs(run, y_topic):
            if kind == ACTIVATE:
                active = True
                if waiting is not None:  # answered at activation (managed_controller.py)
                    t_ns, y, kind = *waiting, INPUT_SAMPLE
                    waiting = None
            elif kind in (DEACTIVATE, DEACTIVATE_FIRST):
                if active and controller.status.samples:
                    controller.hold()
                    result.publish(seconds(t_ns))
                active = False
            if kind != INPUT_SAMPLE:
                continue
            if not active:
                waiting = (t_ns, y)
                continue
            try:
                controller.step(seconds(t_ns), y)
            except SampleRejected:
                # as the node does: two samples received closer than a float second can
                # tell apart at epoch times (about 240 ns) make the second not advance
                continue
            result.publish(seconds(t_ns))
        return result


def _reconfigure(controller: EscController, config: EscConfig) -> None:
    """A live change; a configuration a running controller refuses comes from a new start
    (its STARTED or RESTORED event follows and builds the controller from it)."""
    try:
        controller.reconfigure(config)
    except ValueError:
        pass


def _controller_record(run: Run) -> list[tuple[int, str, object]]:
    """(publish time, kind, payload) of the controller's samples, events and configurations
    in the order it published them (its writers' source timestamps: one clock, one node)."""
    entries = []
    samples = run.series[SAMPLE]
    for published_ns, (t, y) in zip(run.published[SAMPLE].tolist(), samples.values.tolist(),
                                    strict=True):
        entries.append((published_ns, SAMPLE, (t, y)))
    for topic in (CONFIG, EVENT):
        for (_, text), published_ns in zip(run.events.get(topic, ()),
                                           run.published.get(topic, ()), strict=True):
            entries.append((published_ns, topic, text))
    entries.sort(key=lambda entry: entry[0])  # stable: equal times keep the topic order
    return entries


def _recorded_part(run: Run, topic: str, recomputed: list) -> list:
    """The recomputed publications of ``topic`` that the recording has: all but those each
    of its writers published before the recorder matched it (the live recorder's sequence
    numbers tell: writer_starts), a signal of ``~/state`` by the state's."""
    starts = writer_starts(run.metadata.get("recorder"))
    writers = starts.get(topic) or starts.get(topic.rsplit("/", 1)[0] + f"/{STATE}") or ()
    lost: set[int] = set()
    for taken, count in writers:  # a writer's lost ones come just before its first taken
        first = taken + len(lost)
        lost.update(range(first, first + count))
    return [value for index, value in enumerate(recomputed) if index not in lost]


def _compare(run: Run, recomputed: _Recomputed, mode: str, basis: str) -> Replay:
    result = Replay(mode, basis)
    differences = result.differences
    if PHASE in run.events:
        differences["phase changes"] = _phase_difference(
            _recorded_phases(run, mode), recomputed.phases, mode,
            recomputed.start_phases if mode == EXACT else [])
    for name, topic in SIGNALS.items():
        if topic not in run.series:
            continue
        recorded = run.series[topic].values
        mine = _recorded_part(run, topic, recomputed.signals[name])
        times = _recorded_part(run, topic, recomputed.times)
        cut = 0
        if mode == EXACT and len(mine) == len(recomputed.times):
            recorded, mine, times, cut = _cut_short(run, topic, recorded, mine, times,
                                                    recomputed.starts)
        n = min(len(recorded), len(mine))
        if len(recorded) != len(mine):
            differences[f"{name} count"] = Difference(
                f"{name} count", float(abs(len(recorded) - len(mine))), None, n)
        error = np.abs(recorded[:n] - np.asarray(mine[:n]))
        if error.ndim == 2:  # several axes: the worst axis of each sample
            error = error.max(axis=1)
        worst = int(np.nanargmax(error)) if n else 0
        differences[name] = Difference(name, float(error[worst]) if n else 0.0,
                                       times[worst] if n else None, n, cut)
    return result


def _cut_short(run: Run, topic: str, recorded: np.ndarray, mine: list, times: list,
               starts: list[int]) -> tuple[np.ndarray, list, list, int]:
    """A controller killed between the publications of one answer (SIGKILL: nothing can make
    messages on several topics atomic) leaves that answer in part: a theta whose sample was
    never sent, or a sample whose theta was not. Each controller process's publications are
    told apart by its start event's publication time; where one that a restart followed has
    one message more or fewer than its recomputation and agrees with it up to there, that
    last message is left out of the comparison (counted in the result). Any other
    difference stays a difference."""
    start_ns = [published for (_, text), published in
                zip(run.events.get(EVENT, ()), run.published.get(EVENT, ()), strict=True)
                if parse_event(text)[0] in (STARTED, RESTORED)]
    if len(start_ns) < 2 or len(start_ns) != len(starts) or starts[0] != 0:
        return recorded, mine, times, 0
    recorded_ends = np.searchsorted(run.published[topic], start_ns[1:]).tolist()
    kept_recorded, kept_mine, cut = [], [], 0
    segments = zip([0, *recorded_ends], [*recorded_ends, len(recorded)],
                   [0, *starts[1:]], [*starts[1:], len(mine)], strict=True)
    for index, (r0, r1, m0, m1) in enumerate(segments):
        both = min(r1 - r0, m1 - m0)
        if (index < len(recorded_ends) and max(r1 - r0, m1 - m0) == both + 1
                and _agree(recorded[r0:r0 + both], mine[m0:m0 + both])):
            r1, m1 = r0 + both, m0 + both
            cut += 1
        kept_recorded.extend(range(r0, r1))
        kept_mine.extend(range(m0, m1))
    return (recorded[kept_recorded], [mine[i] for i in kept_mine],
            [times[i] for i in kept_mine], cut)


def _agree(recorded: np.ndarray, mine: list) -> bool:
    """Equal to within what an exact replay must reach (EXACT_TOLERANCE)."""
    return not len(mine) or bool(np.nanmax(np.abs(recorded - np.asarray(mine)))
                                 <= EXACT_TOLERANCE)


def _recorded_phases(run: Run, mode: str) -> list[tuple[str, float | None]]:
    """(phase, time) of each recorded phase message. From the controller's record the time
    is that of the sample it took last before publishing it (None: none yet), which is what
    the recomputation gives; else the message's log time."""
    events = run.events[PHASE]
    if mode != EXACT:
        return [(phase, t_ns / 1e9) for t_ns, phase in events]
    sample_published = run.published[SAMPLE]
    sample_t = run.series[SAMPLE].values[:, 0]
    phases = []
    for (_, phase), published_ns in zip(events, run.published[PHASE].tolist(), strict=True):
        before = int(np.searchsorted(sample_published, published_ns, side="right"))
        phases.append((phase, float(sample_t[before - 1]) if before else None))
    return phases


def _phase_difference(recorded: list[tuple[str, float | None]],
                      recomputed: list[tuple[str, float | None]], mode: str,
                      start_phases: list[int] = ()) -> Difference:
    """Largest difference in seconds between the recorded and recomputed change times; inf
    when the sequences of phases differ. The log-time forms record the phase at start once
    (with no time to compare). A controller killed mid-answer (``_cut_short``) may have
    published the sample of its last answer but not the phase change it led to: where the
    recorded sequence is the recomputed one without such a change (at the same sample as a
    restart's first phase, ``start_phases``), that change is left out (counted)."""
    if mode != EXACT:
        recorded, recomputed = recorded[1:], recomputed[1:]
    cut, kinds = 0, [p for p, _ in recorded]
    if kinds != [p for p, _ in recomputed]:
        for start in start_phases:
            if start and recomputed[start - 1][1] == recomputed[start][1] and \
                    kinds == [p for i, (p, _) in enumerate(recomputed) if i != start - 1]:
                recomputed, cut = recomputed[:start - 1] + recomputed[start:], 1
                break
        else:
            return Difference("phase changes", math.inf, None, len(recorded))
    def gap(a: float | None, b: float | None) -> float:
        """Seconds between two change times; a change at start (None) matches only another."""
        if a is None or b is None:
            return 0.0 if a is b else math.inf
        return abs(a - b)

    gaps = [(gap(a, b), a) for (_, a), (_, b) in zip(recorded, recomputed, strict=True)]
    largest, at_t = max(gaps, key=lambda entry: entry[0], default=(0.0, None))
    return Difference("phase changes", largest, at_t, len(recorded), cut)


def _check_approximately(run: Run, recomputed: _Recomputed, result: Replay) -> None:
    recorded = run.series[THETA_HAT].values if THETA_HAT in run.series else np.array([])
    mine = np.asarray(_recorded_part(run, THETA_HAT, recomputed.signals["theta_hat"]))
    n = min(len(recorded), len(mine))
    if n == 0:
        raise RunReadError(f"{run.path}: nothing to compare ({THETA_HAT} not recorded)")
    error = np.abs(recorded[:n] - mine[:n])
    spread = np.ptp(recorded[:n], axis=0)
    if error.ndim == 2:  # each axis by its own range
        error = (error / np.where(spread > 0, spread, 1.0)).max(axis=1)
        spread = 1.0
    result.approximate_median = float(np.median(error))
    result.approximate_bound = APPROXIMATE_TOLERANCE * float(np.max(spread))


DEACTIVATE_FIRST, INPUT_SAMPLE, ACTIVATE, DEACTIVATE = -1, 0, 1, 2  # the order at equal times


def _inputs(run: Run, y_topic: str) -> list[tuple[int, int, float]]:
    """(t_ns, kind, y): the recorded samples and a managed controller's activations and
    deactivations (leaving active holds theta), in the order it met them: at equal times the
    sample first, except for a deactivation the controller published before answering that
    sample. A transition is placed by its first event (inactive -> activating): the node acts
    in the callback, so the event that ends the transition may already carry the next step's
    time."""
    samples = run[y_topic]
    inputs = [(t_ns, INPUT_SAMPLE, y) for t_ns, y in zip(samples.t_ns.tolist(),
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
