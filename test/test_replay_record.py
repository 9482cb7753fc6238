"""Replay from the controller's record, offline: every kind of event the node publishes.

A wall-clock run written as the controller node publishes it (nodes/controller.py): jittered
sample times the recorder never sees (its log times come later, by a random latency), a live
gain change, a manual seek, a hold, a reset and a restart from a state file. The run itself is
stepped here on the core, as the node steps it; replay must reproduce every output from the
record alone, and must notice when a part of the record is missing.
"""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import pytest

from esc_ros.analysis.replay import EXACT, controller_config, replay
from esc_ros.analysis.verify import VerifyOptions, build_report, format_report
from esc_ros.core import EscConfig, make_controller
from esc_ros.core.runtime import DIVERGED, SETTINGS, ControllerRuntime, check_settings
from esc_ros.params import node_params
from esc_ros.recording import metadata
from esc_ros.recording.reader import Series, read_run
from esc_ros.recording.schemas import (
    FLOAT64,
    FLOAT64_ARRAY,
    STRING,
    encode_float64_array,
    encode_string,
)
from esc_ros.recording.schemas import encode_float64 as f64
from esc_ros.recording.writer import BagWriter
from esc_ros.topics import (
    AMPLITUDE,
    CONFIG,
    EVENT,
    PHASE,
    SAMPLE,
    THETA,
    THETA_HAT,
    Y,
    event_text,
)

PARAMS = Path(__file__).parent / "data" / "realtime_reseek.yaml"
EPOCH = 1_797_500_000.0  # a wall-clock start, s


class _NodeStandIn:
    """Writes what the controller node publishes, in its order, with publish times from one
    clock and log times later by a random latency (a recorder's receive times)."""

    def __init__(self, writer: BagWriter, config: EscConfig, seed: int = 1) -> None:
        self.writer, self.random = writer, random.Random(seed)
        self.now_ns = self.last_log_ns = round(EPOCH * 1e9)
        for topic, kind in ((Y, FLOAT64), (THETA, FLOAT64), (THETA_HAT, FLOAT64),
                            (AMPLITUDE, FLOAT64), (SAMPLE, FLOAT64_ARRAY), (EVENT, STRING),
                            (CONFIG, STRING), (PHASE, STRING)):
            writer.add_topic(topic, kind)
        self.start(make_controller(config), "started")

    def start(self, controller, event: str) -> None:
        """As the node's start: its phase, its configuration, then the start event."""
        self.controller, self.phase = controller, ""
        self._phase()
        self.config(controller.config)
        self.event(event)

    def _write(self, topic: str, data: bytes) -> None:
        self.now_ns += 1000
        # received later by a random latency, each topic in the order it was sent
        latency = self.random.randrange(100_000, 900_000)
        self.last_log_ns = max(self.now_ns + latency, self.last_log_ns + 1)
        self.writer.write(topic, self.last_log_ns, data, publish_time_ns=self.now_ns)

    def config(self, config: EscConfig) -> None:
        self._write(CONFIG, encode_string(metadata.dumps(config.to_params())))

    def event(self, text: str) -> None:
        self._write(EVENT, encode_string(text))

    def _phase(self) -> None:
        if self.controller.phase != self.phase:
            self.phase = self.controller.phase
            self._write(PHASE, encode_string(self.phase))

    def outputs(self) -> None:
        signals = self.controller.signals
        self._write(THETA_HAT, f64(signals.theta_hat))
        self._write(AMPLITUDE, f64(signals.amplitude))
        self._phase()
        self._write(THETA, f64(signals.theta))

    def sample(self, t: float, y: float, killed: str = "") -> None:
        """One answer; ``killed`` after its "sample" or before it (its outputs sent, its
        sample not): a SIGKILL between two of its publications."""
        self.now_ns = max(self.now_ns, round(t * 1e9))  # the node's clock at arrival
        self._write(Y, f64(y))
        self.controller.step(t, y)
        if killed != "before the sample":
            self._write(SAMPLE, encode_float64_array([t, y], "t,y"))
        if killed != "after the sample":
            self.outputs()


def _record(path: Path, leave_out: str = "", killed: str = "") -> None:
    """A 30 s run at a jittered 50 Hz on J = 1 + 4 theta - theta^2 with every event; the
    ``leave_out`` one ("seek", or "config": the live gain change) is not written, as if the
    recording had lost it; ``killed``: how the answer just before the restart was cut short
    (_NodeStandIn.sample)."""
    base = node_params(PARAMS, "controller")
    config = EscConfig.from_params(base)
    with BagWriter(path) as writer:
        node = _NodeStandIn(writer, config)
        jitter = random.Random(2)
        t, saved = EPOCH, {}
        for k in range(1500):
            t += 0.02 * (1 + 0.3 * (jitter.random() - 0.5))
            node.sample(t, 1.0 + 4.0 * node.controller.state.theta -
                        node.controller.state.theta ** 2, killed if k == 1100 else "")
            if k == 300:  # a live gain change
                config = EscConfig.from_params({**base, "k": 3.0})
                node.controller.reconfigure(config)
                if leave_out != "config":
                    node.config(config)
            elif k == 500:
                node.controller.seek()
                if leave_out != "seek":
                    node.event("seek")
            elif k == 700:  # disabled: held at theta_hat
                node.controller.hold()
                node.event("hold: disabled")
                node.outputs()
            elif k == 900:
                node.controller.reset(keep_theta_hat=True)
                node.event("reset: keeping theta_hat")
            elif k == 1100:  # killed, restarted from a state file saved 40 samples before
                restored = make_controller(config)
                restored.set_state(saved)
                restored.hold()  # as load_checkpoint resumes
                node.start(restored, "restored: " + metadata.dumps(restored.get_state()))
                node.event("resent")
                node.outputs()
            if k == 1060:
                saved = node.controller.get_state()


def test_every_event_of_a_wall_clock_run_replays_exactly(tmp_path):
    path = tmp_path / "record.mcap"
    _record(path)
    run = read_run(path)
    result = replay(run, controller_config(run, None))
    assert result.mode == EXACT
    assert result.largest == 0.0, result.differences  # the same arithmetic, step for step
    assert result.differences["theta"].compared == run.counts[THETA] == 1500 + 2


@pytest.mark.parametrize("killed", ["after the sample", "before the sample"])
def test_an_answer_cut_short_by_a_kill_before_a_restart_is_left_out_and_the_rest_exact(
        tmp_path, killed):
    """SIGKILL can fall between two publications of one answer; the restarted controller's
    record is still exact, and the one incomplete answer is named, not a difference."""
    path = tmp_path / "record.mcap"
    _record(path, killed=killed)
    run = read_run(path)
    result = replay(run, controller_config(run, None))
    assert result.mode == EXACT
    assert result.largest == 0.0, result.differences
    for signal in ("theta", "theta_hat", "amplitude"):
        assert result.differences[signal].cut_short == 1, result.differences
    assert result.differences["theta"].compared == 1500 + 2 - 1
    assert run.counts[THETA] == 1500 + 2 - (killed == "after the sample")


def test_a_difference_of_one_answer_away_from_a_restart_is_still_a_difference(tmp_path):
    """Only a controller's last answer before a restart may be incomplete."""
    path = tmp_path / "record.mcap"
    _record(path)
    run = read_run(path)
    keep = np.arange(len(run.series[THETA].values)) != 400
    run.series[THETA] = Series(run.series[THETA].t_ns[keep], run.series[THETA].values[keep],
                               "")
    run.published[THETA] = run.published[THETA][keep]
    result = replay(run, controller_config(run, None))
    assert result.differences["theta"].cut_short == 0
    assert result.differences["theta count"].largest == 1.0
    assert result.differences["theta"].largest > 1e-3


def test_the_log_times_alone_do_not_replay_a_wall_clock_run(tmp_path):
    """What replay did before the record: /y at the recorder's receive times."""
    path = tmp_path / "record.mcap"
    _record(path)
    run = read_run(path)
    del run.series[SAMPLE]
    assert replay(run, controller_config(run, None)).largest > 1e-6


@pytest.mark.parametrize("missing", ["seek", "config"])
def test_a_record_that_lost_a_part_does_not_replay(tmp_path, missing):
    path = tmp_path / "record.mcap"
    _record(path, leave_out=missing)
    run = read_run(path)
    assert replay(run, controller_config(run, None)).largest > 1e-3


def test_an_approximate_replay_skips_a_sample_as_the_node_would(tmp_path):
    """Two y received 50 ns apart are one float second at epoch times: the node rejects the
    second (its time does not advance), and so does the replay from log times."""
    path = tmp_path / "record.mcap"
    _record(path)
    run = read_run(path)
    del run.series[SAMPLE]  # an older recording: no controller record
    y = run.series[Y]
    y.t_ns[11] = y.t_ns[10] + 50
    result = replay(run, controller_config(run, None))
    assert result.mode == "approximate" and result.matches(1e-9)
    assert result.differences["theta"].compared == len(y.values) - 1  # that one skipped


def _joined_late(run, topics: dict[str, int]) -> None:
    """The run as a recorder that matched each of ``topics``' writers after its first n
    messages has it: those left out, and the recorder's metadata saying how many."""
    from dataclasses import replace

    for topic, n in topics.items():
        run.series[topic] = replace(run.series[topic], t_ns=run.series[topic].t_ns[n:],
                                    values=run.series[topic].values[n:])
        run.published[topic] = run.published[topic][n:]
    run.metadata["recorder"] = {"missing": {}, "uncounted": [],
                                "writers": {topic: [[0, n]] for topic, n in topics.items()}}


def test_a_recorder_that_missed_the_outputs_first_messages_still_replays_exactly(tmp_path):
    """The record (~/sample, kept for a late reader) is whole; /theta and the signals lost
    their first messages to the recorder's late match: compared from where they start."""
    path = tmp_path / "record.mcap"
    _record(path)
    run = read_run(path)
    _joined_late(run, {THETA: 5, THETA_HAT: 5, AMPLITUDE: 4})
    result = replay(run, controller_config(run, None))
    assert result.mode == EXACT and result.largest < 1e-9, result.differences
    assert result.differences["theta"].compared == len(run.series[THETA].values)
    report = format_report(build_report(run, VerifyOptions(theta_star=2.0)))
    assert "published before the recorder matched, so not in this recording (the run's " \
           "start is missing): /controller/amplitude 4, /controller/theta_hat 5, /theta 5" \
           in report


def test_a_record_without_its_first_samples_replays_approximately_and_says_why(tmp_path):
    """Joined later than the record's history: the state the first samples led to is
    unknown, so the replay cannot be exact; it says so and does not fail."""
    path = tmp_path / "record.mcap"
    _record(path)
    run = read_run(path)
    _joined_late(run, {SAMPLE: 40, THETA: 40, THETA_HAT: 40, AMPLITUDE: 40})
    result = replay(run, controller_config(run, None))
    assert result.mode == "approximate" and result.matches(1e-9)
    assert "the recorder joined after the controller's first 40 samples" in result.basis
    report = format_report(build_report(run, VerifyOptions(theta_star=2.0)))
    assert "without the controller's first 40 samples replay is approximate" in report


class _RuntimeOutlet:
    """The runtime's decisions written as the node publishes them (nodes/controller.py)."""

    def __init__(self, node: _NodeStandIn, theta: float) -> None:
        self.node, self.sent = node, theta  # the plant's theta: the last one sent

    def answer(self, theta, sample, phase, signals) -> None:
        self.sent = theta
        if sample is not None:
            self.node._write(SAMPLE, encode_float64_array(list(sample), "t,y"))
        self.node.outputs()

    def event(self, kind: str, detail: str = "") -> None:
        self.node.event(event_text(kind, detail))

    def info(self, text: str) -> None:
        pass

    def warning(self, text: str) -> None:
        pass

    def wait_for_clock(self, wait: bool) -> None:
        pass

    def clock_went_back(self, from_ns: int, to_ns: int) -> None:
        pass


def test_a_run_that_diverged_and_was_reset_replays_exactly(tmp_path):
    """The runtime itself (core/runtime.py) decides: 300 samples, a sensor's overflow value
    whose theta is not sent, 100 samples that are not taken, ~/reset (keep theta_hat asked,
    not done: it diverged), 300 samples more. Replay needs no more than the record."""
    path = tmp_path / "diverged.mcap"
    base = node_params(PARAMS, "controller")
    config = EscConfig.from_params(base)
    settings = check_settings({name: p.default for name, p in SETTINGS.items()}
                              | {"reset_keeps_theta_hat": True})
    with BagWriter(path) as writer:
        node = _NodeStandIn(writer, config)
        outlet = _RuntimeOutlet(node, config.theta_hat0)
        runtime = ControllerRuntime(node.controller, base, settings, outlet, 0.0)
        t = EPOCH
        for k in range(701):
            t += 0.02
            theta = outlet.sent
            y = 1e308 if k == 300 else 1.0 + 4.0 * theta - theta ** 2
            node.now_ns = max(node.now_ns, round(t * 1e9))
            node._write(Y, f64(y))
            runtime.receive(round(t * 1e9), y, k * 0.02)
            if k == 400:
                runtime.reset()
    run = read_run(path)
    events = [text for _, text in run.events[EVENT]]
    assert events[1].startswith(f"{DIVERGED}: theta = ") and events[2:] == ["reset"]
    assert run.counts[THETA] == 300 + 300
    result = replay(run, controller_config(run, None))
    assert result.mode == EXACT and result.largest == 0.0, result.differences
    assert result.differences["theta"].compared == 600
    # verify says so, and says the run is not ok whatever else it meets
    report = build_report(run, VerifyOptions(theta_star=2.0))
    (diverged,) = report["diverged"]
    assert diverged["detail"] == events[1].removeprefix(f"{DIVERGED}: ")
    # the times from the first y (k = 0): sample 300 is 6 s in
    assert diverged["t"] == pytest.approx(300 * 0.02, abs=0.01) and not report["ok"]
    assert f"  DIVERGED at {diverged['t']:.1f} s: theta = " in format_report(report)
