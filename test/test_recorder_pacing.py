"""A lockstep run waits for a recorder that falls behind (issue: recording for days; the
soak's lost burst): the plant holds a step while the recorder is more than
RECORDER_LEAD_STEPS steps behind, so a recorder that stalls loses nothing, and one that goes
away does not stop the run.

The stall is made real: the recorder process is stopped (SIGSTOP) for seconds, longer than
the topics' DDS history lasts at the pair's step rate (1 000 messages a topic, under half a
second here). With the pacing the plant says it waited, which it does only once it is 500
steps ahead of the recorder: the stall would have overrun half the history.
"""

from __future__ import annotations

import os
import signal
import time

import pytest

from esc_ros.launcher.processes import (
    NodeProcess,
    end_lockstep_session,
    lockstep_counts,
    start_lockstep_session,
)
from esc_ros.nodes.common import RECORDER_LEAD_STEPS
from esc_ros.params import shipped_params_file
from esc_ros.recording.reader import read_run

DT = 0.01
DURATION = 100.0
STEPS = round(DURATION / DT) + 1
STALL_S = 5.0  # a stopped reader can slow the writers to 200 steps/s: still 500 ahead in 2.5 s
WAITS = "waits for the recorder 'recorder'"


def _stalled_run(tmp_path, env, plant_args=(), pacing=True):
    """A paired lockstep run whose recorder is stopped once the run is under way: with
    ``pacing`` until the plant says it waits for it (on a loaded machine the stopped reader
    slows the writers so much that getting RECORDER_LEAD_STEPS ahead can take longer than
    STALL_S), else for STALL_S; returns (the recording, the plant's log)."""
    out = tmp_path / "run.mcap"
    processes = start_lockstep_session(
        shipped_params_file(1, "scheme2"), out, env, tmp_path / "logs", DURATION,
        plant_args=("-p", f"dt:={DT}", "-p", "response_timeout:=1.0",
                    "-p", "progress_interval:=0.2", *plant_args), paired=True)
    recorder, pair, _ = processes
    try:
        pair.wait_for_output("progress: t = ", timeout=120.0)
        os.kill(recorder.pid, signal.SIGSTOP)
        if pacing:
            pair.wait_for_output(WAITS, timeout=120.0)
        else:
            time.sleep(STALL_S)
        os.kill(recorder.pid, signal.SIGCONT)
        assert pair.wait(180) == 0, pair.output()
        assert end_lockstep_session(processes) == (0, 0), recorder.output()
    finally:
        if recorder.running():
            os.kill(recorder.pid, signal.SIGCONT)  # a failure while it was stopped
        for process in processes:
            process.stop()
    return read_run(out), pair.output()


def test_a_stalled_recorder_holds_the_plant_and_loses_nothing(tmp_path, ros_env):
    run, log = _stalled_run(tmp_path, ros_env)
    assert lockstep_counts(run) == {"/y": STEPS, "/theta": STEPS, "/clock ticks": STEPS}
    assert run.metadata["recorder"]["missing"] == {}
    waits = [line for line in log.splitlines() if WAITS in line]
    assert waits, log  # said while it waited (response_timeout 1 s)
    assert f"more than {RECORDER_LEAD_STEPS} steps behind" in waits[0]
    assert "step(s) waited for the recorder" in log


def test_recorder_off_never_waits_for_one(tmp_path, ros_env):
    """recorder:='' turns the pacing off: the same stall, and the plant never holds a step.
    (What the stall then costs depends on Fast DDS: here it has dropped whole bursts, the
    soak's 13 295 messages among them, and on CI it slowed its writers instead.)"""
    run, log = _stalled_run(tmp_path, ros_env, ("-p", "recorder:=''"), pacing=False)
    assert "waits for the recorder" not in log and "waited for the recorder" not in log
    assert run.counts["/y"] <= STEPS


def test_a_recorder_that_stops_lets_the_run_go_on(tmp_path, ros_env):
    """The recorder ended (here by SIGINT, as a full disk ends it) while the plant is
    ahead: its progress publisher is gone, so nothing is waited for and the plant runs to
    its end."""
    processes = start_lockstep_session(
        shipped_params_file(1, "scheme2"), tmp_path / "run.mcap", ros_env, tmp_path / "logs",
        DURATION, plant_args=("-p", f"dt:={DT}", "-p", "progress_interval:=0.2"), paired=True)
    recorder, pair, _ = processes
    try:
        pair.wait_for_output("progress: t = ", timeout=120.0)
        assert recorder.stop() == 0, recorder.output()
        assert pair.wait(120) == 0, pair.output()
    finally:
        for process in processes:
            process.stop()
    assert f"done: {STEPS} steps" in pair.output()


@pytest.mark.parametrize("name", ["no spaces", "9starts_with_a_digit"])
def test_a_recorder_name_that_is_not_a_node_name_is_refused(tmp_path, ros_env, name):
    plant = NodeProcess("plant", ["-p", f"recorder:={name}"], ros_env, tmp_path / "p.log")
    assert plant.wait(60) == 2, plant.output()
    assert f"parameter 'recorder' = {name!r}: not a node name" in plant.output()
    assert "Traceback" not in plant.output()
