"""Tune node: runs the identification experiment on the plant, then writes a params file.

It talks to the plant as the controller does (subscribes ``y``, publishes ``theta``, answers
every y), so it works with the realtime plant on the wall clock and with the lockstep plant
on /clock (``use_sim_time:=true``). The experiment (tuning/experiment.py) decides each theta;
when it is over the node identifies the model, designs and verifies the controller
(tuning/pipeline.py, on a thread) while the plant holds the best theta seen (on the wall
clock it is answered with it; a lockstep plant's clock waits), sends the design's dither
test and then runs the designed controller for its validation (tuning/check.py; designed
again with a slower dither and tested again while the plant does not follow it, within
check_duration), then publishes the tuned theta_hat0, writes
OUTPUT (the controller's section), OUTPUT.md, .json and .png, and exits 0; the controller
started next begins where the plant is. When the map has no optimum to seek (flat, or best
on a limit) it says so in one line and exits 3 with no params file; when it will not
promise the design (the map not measured within max_duration, the design's own
verification never within 1 %, or a plant that did not follow any dither that could be
tested: pipeline.refusal, pipeline.advance) it says why and what to change in one line,
writes the report only and exits 4, theta left where the experiment ended (its best
level); bad parameters, a plant that does not answer and a y that is not a number end in
one line and exit 2.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from pathlib import Path

from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64

from esc_common.parameters import Parameter
from esc_ros import topics
from esc_ros.core.parameters import SCHEMES
from esc_ros.nodes.common import (
    DATA_QOS,
    NodeStartupError,
    clock_ns,
    declare_settings,
    log_final,
    run_node,
)
from esc_ros.recording.metadata import write_run_metadata
from esc_ros.recording.schemas import FLOAT64, encode_float64
from esc_ros.recording.writer import BagWriter, RecordingStopped
from esc_ros.tuning import report
from esc_ros.tuning.check import DitherTest, Validation
from esc_ros.tuning.experiment import Experiment, ExperimentError, ExperimentSettings
from esc_ros.tuning.identify import IdentifyError, NoOptimum
from esc_ros.tuning.pipeline import METADATA_KEY, Samples, advance, tune

# The tune node (esc_ros tune): the experiment's bounds and what it writes. Read-only.
PARAMETERS: tuple[Parameter, ...] = (
    Parameter("theta_min", "float", None, "lowest theta the experiment may send (required)",
              live=False),
    Parameter("theta_max", "float", None, "highest theta the experiment may send (required)",
              live=False),
    Parameter("theta_start", "float", None, "where the plant is now (default: the middle of "
              "the range)", live=False),
    Parameter("goal", "str", "maximize", "maximize or minimize y", choices=("maximize",
                                                                          "minimize"),
              live=False),
    Parameter("max_duration", default=60.0, description="s of plant time for the whole "
              "experiment", live=False, kind="float", minimum=0.0, exclusive_minimum=True),
    Parameter("check_duration", "float", None, "s of plant time the dither tests after the "
              "design may take (default: max_duration; 0: none)", live=False, minimum=0.0),
    Parameter("y_floor", "float", None, "if y goes past it (below when maximizing, above "
              "when minimizing), theta goes straight back to the best seen and nothing "
              "beyond is tried (default: none)", live=False),
    Parameter("scheme", "str", "scheme2", "the scheme to design for", choices=SCHEMES,
              live=False),
    Parameter("output", "str", None, "params file to write (required); OUTPUT.md, .json and "
              ".png go beside it", live=False),
    Parameter("overwrite", "bool", False, "replace existing output files", live=False),
    Parameter("record", "str", "", "MCAP file of the experiment ('': none)", live=False),
    Parameter("response_timeout", default=10.0, description="wall s without a y before the "
              "tune gives up", live=False, kind="float", minimum=0.0, exclusive_minimum=True),
)

NO_OPTIMUM_STATUS = 3
NOT_TUNED_STATUS = 4  # a design the tune will not promise: the report only
PROGRESS_INTERVAL_S = 2.0


def _settings(values: dict) -> ExperimentSettings:
    for name in ("theta_min", "theta_max", "output"):
        if values[name] in (None, ""):
            raise NodeStartupError(f"parameter '{name}' is required (-p {name}:=...)")
    try:
        return ExperimentSettings(values["theta_min"], values["theta_max"],
                                  values["theta_start"], values["goal"],
                                  values["max_duration"], values["y_floor"],
                                  values["check_duration"])
    except ExperimentError as error:
        raise NodeStartupError(str(error)) from None


class TuneNode(Node):
    NAME = "tune"
    PARAMETER_TABLES = (("", PARAMETERS, True),)  # start-up settings (declare_settings)
    SEE_ALSO = ("offline, from a recording: esc_ros tune --from RECORDING --theta-min A "
                "--theta-max B -o FILE (esc_ros tune --from RECORDING --help lists its options)")

    def __init__(self) -> None:
        super().__init__(self.NAME)
        values = declare_settings(self, PARAMETERS)
        self.settings = _settings(values)
        self.scheme, self.output = values["scheme"], Path(values["output"])
        self.overwrite, self.timeout = values["overwrite"], values["response_timeout"]
        self.use_sim_time = bool(self.get_parameter("use_sim_time").value)
        if self.output.exists() and not self.overwrite:
            raise NodeStartupError(f"parameter 'output': {self.output} exists (set "
                                   "overwrite:=true to replace it)")
        self.experiment = Experiment(self.settings)
        self.done, self.exit_status = False, 0
        self._theta_pub = self.create_publisher(Float64, "theta", DATA_QOS)
        self.create_subscription(Float64, "y", self._on_y, DATA_QOS)
        if self.use_sim_time:  # a y that came before its /clock tick waits for it
            self.create_subscription(Clock, "/clock", self._on_clock, 10)
        self._held: float | None = None
        self._last_ns: int | None = None
        self._theta = self.settings.theta_start  # the last theta sent
        self._measured: Samples | None = None  # the experiment's, once it is over
        self._origin = 0.0  # plant time of the experiment's first sample (Samples.t's 0)
        self._after: list[tuple[float, float, float]] = []  # (t, theta, y) after it
        self._checks: list[float] = []  # when each dither test began
        self._result = None  # the design whose dither test runs
        self._test: DitherTest | Validation | None = None
        self._answerer = None  # the running test's (t, y) -> theta
        self._waiting: tuple[int, float] | None = None  # lockstep: the y the plant waits on
        self._worker: threading.Thread | None = None
        self._done_work = None
        self._failure: tuple[int, str] | None = None
        self._last_y = time.monotonic()
        self._last_progress = 0.0
        self._writer = self._open_record(values["record"])
        self.create_timer(0.2, self._watch, clock=RosClock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f"tuning on [{self.settings.theta_min:g}, {self.settings.theta_max:g}] from "
            f"theta = {self.settings.theta_start:g}, {self.settings.goal}, at most "
            f"{self.settings.max_duration:g} s of plant time; waiting for y")

    def _open_record(self, path: str):
        if not path:
            return None
        writer = BagWriter(path, overwrite=self.overwrite)
        for topic in (topics.Y, topics.THETA):
            writer.add_topic(topic, FLOAT64)
        return writer

    # samples ----------------------------------------------------------------------------
    def _on_y(self, message: Float64) -> None:
        self._last_y = time.monotonic()
        now_ns = self.get_clock().now().nanoseconds
        if self._last_ns is not None and now_ns <= self._last_ns:
            self._held = message.data  # its /clock tick has not come yet
            return
        self._take(now_ns, message.data)

    def _on_clock(self, message: Clock) -> None:
        now_ns = clock_ns(message)
        if self._held is not None and (self._last_ns is None or now_ns > self._last_ns):
            y, self._held = self._held, None
            self._take(now_ns, y)

    def _take(self, t_ns: int, y: float) -> None:
        self._last_ns = t_ns
        if self.done:  # until the node is gone: the final theta
            self._answer(t_ns, y, self._theta)
            return
        if self._worker is not None:
            if self.use_sim_time:  # a lockstep plant's clock waits for the answer
                self._waiting = (t_ns, y)
                return
            theta = self._theta  # held while the worker runs
        elif self._test is not None:
            t = t_ns / 1e9 - self._origin
            if math.isnan(self._test.begin):
                self._test = self._test.started(t, self._theta)
                self._answerer = self._test.answerer()
                self._checks.append(t)
                known = dataclasses.replace(self._measured, checks=tuple(self._checks))
                self._record(lambda writer: write_run_metadata(
                    writer, "tune", **{METADATA_KEY: known.estimates()}))
            theta = self._answerer(t, y)
        else:
            try:
                theta = self.experiment.step(t_ns / 1e9, y)
            except ExperimentError as error:
                self._fail(2, str(error))
                return
        self._answer(t_ns, y, theta)
        if self._measured is not None:
            self._after.append((t_ns / 1e9 - self._origin, theta, y))
        if self.experiment.done and self._measured is None:
            self._measured = Samples.from_experiment(self.experiment)
            self._origin = self.experiment.t[0]
            # here: the writer is this thread's alone
            self._record(lambda writer: write_run_metadata(
                writer, "tune", **{METADATA_KEY: self._measured.estimates()}))
            self._start(lambda: tune(self._measured, self.scheme, self.get_logger().info))
        elif self._test is not None and self._after[-1][0] >= self._test.end:
            self._test, result = None, self._result
            samples = self._measured.joined(self._after, tuple(self._checks))
            self._start(lambda: advance(result, samples, self.get_logger().info))

    def _answer(self, t_ns: int, y: float, theta: float) -> None:
        self._theta = theta
        self._theta_pub.publish(Float64(data=theta))
        self._record(lambda writer: (writer.write(topics.Y, t_ns, encode_float64(y)),
                                     writer.write(topics.THETA, t_ns, encode_float64(theta))))

    # the work after the experiment and after each dither test --------------------------
    def _start(self, work) -> None:
        """``work`` (identify, design, verify; or judge a dither test) on a thread: the
        plant holds theta meanwhile; ``_collect`` takes its result on this node's thread."""
        def run() -> None:
            try:
                self._done_work = work()
            except Exception as error:  # noqa: BLE001 - collected and mapped in _collect
                self._done_work = error

        self._done_work = None
        self._worker = threading.Thread(target=run, daemon=True)
        self._worker.start()

    def _collect(self) -> None:
        if self._worker is None or self._worker.is_alive():
            return
        self._worker, outcome = None, self._done_work
        self._last_y = time.monotonic()  # the plant waited on the work, not the other way
        if isinstance(outcome, NoOptimum):
            self._fail(NO_OPTIMUM_STATUS, f"no params file written: {outcome}")
        elif isinstance(outcome, (IdentifyError, ValueError, OSError)):
            self._fail(2, str(outcome))
        elif isinstance(outcome, Exception):
            raise outcome
        elif outcome.next_test is not None:
            self._result, self._test = outcome, outcome.next_test
            self.get_logger().info(f"on the plant: {self._test.plan_text()}")
            if self._waiting is not None:
                waiting, self._waiting = self._waiting, None
                self._take(*waiting)
        else:
            self._finish(outcome)

    def _finish(self, result) -> None:
        try:
            paths = report.write(result, self.output, self.overwrite, self.use_sim_time)
        except OSError as error:
            self._fail(2, str(error))
            return
        if result.refused:
            final = self.experiment.theta[-1]  # where the experiment left it: its best level
            self._fail(NOT_TUNED_STATUS, f"not tuned, no params file written: "
                       f"{result.refused}; the report: {paths[0]}")
        else:
            final = float(result.params["theta_hat0"])
            log_final(self, f"tuned: theta at {final:.6g}; wrote "
                      f"{', '.join(str(p) for p in paths)}")
            self.done = True
        self._theta = final
        self._theta_pub.publish(Float64(data=final))

    def _fail(self, status: int, text: str) -> None:
        self._failure = (status, text)
        self.exit_status = status
        self.done = True

    def _watch(self) -> None:
        self._collect()
        now = time.monotonic()
        if self._worker is None and not self.done and now - self._last_y > self.timeout:
            waited = "since the last y" if self.experiment.t else "for the first y"
            self._fail(2, f"topic {self.resolve_topic_name('y')}: no y for "
                       f"{now - self._last_y:.1f} s {waited} (response_timeout "
                       f"{self.timeout:g} s): is the plant running, on this "
                       "ROS_DOMAIN_ID?")
        elif now - self._last_progress >= PROGRESS_INTERVAL_S and self.experiment.t:
            self._last_progress = now
            e = self.experiment
            state = ("dither test" if self._test is not None else
                     "identifying and verifying" if e.done else e.activity)
            self.get_logger().info(f"tune: {state}, {e.elapsed:.4g} s of plant time, "
                                   f"{e.time_left:.4g} s left")

    def _record(self, write) -> None:
        """A write to the experiment's recording; a full disk ends the recording with its
        one line, not the tune (the samples are in memory)."""
        if self._writer is None:
            return
        try:
            write(self._writer)
        except RecordingStopped as stopped:
            self.get_logger().error(f"{stopped}; the tune goes on")
            self._writer = None

    def close(self) -> None:
        self._record(BagWriter.close)
        if self._failure is not None:
            log_final(self, self._failure[1], error=True)



def main(args: list[str] | None = None) -> int:
    return run_node(TuneNode, args)
