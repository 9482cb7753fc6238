"""Real-plant (wall-clock) recordings: replayed exactly, verified and plotted from t = 0.

The realtime plant at 50 Hz stands in for a user's plant: the controller steps on its own
clock at each y's arrival, which no recorder can know, so only the controller's record
(``~/sample``, ``~/event``, ``~/config``) makes the replay exact. Each run settles, sees the
optimum move (2.0 -> 2.8 at 11 s) and seeks again.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import copy_recording
from ros_probe import Participant
from std_msgs.msg import Float64

from esc_ros.analysis.plot import plot_runs
from esc_ros.analysis.replay import APPROXIMATE, EXACT, controller_config, replay
from esc_ros.analysis.verify import VerifyOptions, build_report, parse_theta_star_at
from esc_ros.core.runtime import RESTORED
from esc_ros.launcher.processes import NodeProcess
from esc_ros.nodes.common import DATA_QOS
from esc_ros.recording.reader import read_run
from esc_ros.topics import CONFIG, EVENT, SAMPLE

PARAMS = Path(__file__).parent / "data" / "realtime_reseek.yaml"
OPTIMA = "0:2.0,11:2.8"
DURATION = 22.0  # realtime_reseek.yaml's plant


def _record_realtime(tmp_path: Path, env: dict, relay: bool = False,
                     controller_args: tuple[str, ...] = (), during=None,
                     recorder_after: float | None = None) -> Path:
    """Recorder, controller (and a lossy relay), then the plant until its 22 s are over;
    ``during(controller, logs)`` may act on the run while it goes on and return the
    controller process that runs at the end. ``recorder_after``: the recorder starts that
    many seconds after the plant instead of first."""
    out = tmp_path / "realtime.mcap"
    processes = []

    def start_recorder() -> NodeProcess:
        processes.append(NodeProcess("recorder", ["-p", f"output:={out}"], env,
                                     tmp_path / "rec.log"))
        return processes[-1]

    recorder = start_recorder() if recorder_after is None else None
    if relay:
        processes.append(NodeProcess("relay", ["-p", "loss:=0.05", "-p", "delay:=0.02", "-p",
                                               "seed:=5"], env, tmp_path / "relay.log"))
    controller = NodeProcess("controller", ["--params-file", str(PARAMS), *controller_args],
                             env, tmp_path / "controller.log")
    processes.append(controller)
    links = ["-r", "y:=upstream/y", "-r", "theta:=upstream/theta"] if relay else []
    try:
        if recorder is not None:
            recorder.wait_for_output(f"matched {SAMPLE}\n", "matched /controller/event\n",
                                     timeout=60.0)
        plant = NodeProcess("plant", ["--params-file", str(PARAMS), *links], env,
                            tmp_path / "plant.log")
        processes.append(plant)
        if recorder is None:
            time.sleep(recorder_after)  # the controller answers the plant from its first y
            recorder = start_recorder()
        if during is not None:
            controller = during(controller, tmp_path)
            processes.append(controller)
        assert plant.wait(120) == 0, plant.output()
        assert controller.stop() == 0, controller.output()
        assert recorder.stop(30) == 0, recorder.output()
    finally:
        for process in reversed(processes):
            process.stop()
    return out


def _replays_exactly(out: Path, env: dict) -> None:
    run = read_run(out)
    result = replay(run, controller_config(run, None))
    assert result.mode == EXACT
    assert result.largest < 1e-9, result.differences
    # every theta the controller sent was recorded and recomputed, and the phase changes too
    # (but for an answer a kill cut short: replay._cut_short)
    theta = result.differences["theta"]
    restarts = sum(text.startswith(RESTORED) for _, text in run.events.get(EVENT, ()))
    assert theta.cut_short <= restarts, result.differences
    assert theta.compared >= run.counts["/theta"] - theta.cut_short
    # (a restarted controller publishes its phase again at start)
    phases = [p for _, p in run.events["/controller/phase"]]
    changes = [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]]
    assert changes[:3] == ["seeking", "settled", "seeking"]
    assert result.differences["phase changes"].compared == len(phases)
    command = subprocess.run([sys.executable, "-m", "esc_ros.cli", "replay", str(out)],
                             capture_output=True, text=True, env=env)
    assert command.returncode == 0, command.stdout + command.stderr
    assert "replay matches to 1e-09" in command.stdout
    assert "at t = -" not in command.stdout  # times from the first y, never before it
    assert "wall-clock run: times from the first y, at 20" in command.stdout


@pytest.mark.wallclock
def test_a_realtime_run_with_a_new_search_replays_verifies_and_plots_from_zero(tmp_path,
                                                                             ros_env):
    out = _record_realtime(tmp_path, ros_env)
    _replays_exactly(out, ros_env)
    run = read_run(out)
    report = build_report(run, VerifyOptions(theta_star_at=parse_theta_star_at(OPTIMA)))
    assert report["start"] == pytest.approx(run["/y"].t_ns[0] / 1e9)
    # times from the first y: the run's 22 s, not epoch seconds
    assert DURATION - 1.0 < report["final"]["t"] < DURATION + 1.0
    changes = report["phases"]["changes"]
    # the phase at start is dated from the controller's first answer, which comes after the
    # first y by the time the controller took to match the plant (0.1 s or more when loaded)
    first_answer = run[SAMPLE].t_ns[0] / 1e9 - report["start"]
    assert changes[0] == {"t": pytest.approx(first_answer, abs=1e-6), "phase": "seeking"}
    assert 0.0 <= changes[0]["t"] < 1.0
    assert report["phases"]["reseeks"] == 1
    # after the move, found in the recorded y: the plant's clock started before the recorder's
    # first y, by a number of ticks that a loaded machine's timer skips, so 11 s of plant
    # time is no fixed time of the recording
    moved_at = _moved_at(run, report["start"])
    assert moved_at <= report["phases"]["searches"][0]["t"] < moved_at + 2.0
    assert report["theta_star"] == 2.8
    verify = subprocess.run([sys.executable, "-m", "esc_ros.cli", "verify", str(out),
                             "--theta-star-at", OPTIMA], capture_output=True, text=True,
                            env=ros_env)
    assert "new searches: 1" in verify.stdout, verify.stdout + verify.stderr
    # verify prints the phases the report has
    assert f"phases: seeking at {changes[0]['t']:.1f} s, settled at" in verify.stdout
    figure = tmp_path / "realtime.png"
    shown = plot_runs([run], figure)
    # scheme-2 on a plant that does not publish u: every panel drawn has data, none empty
    assert shown == ["/y", "/controller/amplitude", "/controller/theta_hat", "/theta",
                     "xi_magnitude"]
    _older_recordings_replay_approximately_and_say_so(out, tmp_path, ros_env)


def _moved_at(run, start: float) -> float:
    """The time of the first y that the optimum's move (2.0 -> 2.8) made drop: near the
    optimum J falls from 5 to 4.36 at once, while the dither changes y by at most 0.04 a
    sample (a 0.4 amplitude at 6 rad/s, 0.02 s apart) and the noise by about 0.01."""
    y = run["/y"].values
    drops = np.flatnonzero(np.diff(y) < -0.3)
    assert drops.size >= 1, "the move is not in the recorded y"
    return run["/y"].t_ns[drops[0] + 1] / 1e9 - start


def _older_recordings_replay_approximately_and_say_so(out: Path, tmp_path: Path, env) -> None:
    """The same recording as an older controller (or ``ros2 bag record`` of a few topics)
    leaves it: no controller record. The recorder's receive times stand in for the
    controller's sample times, so the recomputation differs: never a false FAILED."""
    older = tmp_path / "older.mcap"
    copy_recording(out, older, lambda topic, data: None if topic in (SAMPLE, EVENT, CONFIG)
                   else data)
    result = replay(read_run(older), controller_config(read_run(older), None))
    assert result.mode == APPROXIMATE
    assert result.largest > 1e-9  # really not exact: the log times are not the sample times
    assert result.matches(1e-9)  # nothing exact to match: never a false FAILED
    command = subprocess.run([sys.executable, "-m", "esc_ros.cli", "replay", str(older)],
                             capture_output=True, text=True, env=env)
    assert command.returncode == 0, command.stdout + command.stderr
    assert "replay is approximate, not checked to 1e-09" in command.stdout
    assert "the approximate tolerance" in command.stdout and "does not have" in command.stdout


@pytest.mark.wallclock
def test_a_realtime_run_through_a_lossy_slow_link_replays_exactly(tmp_path, ros_env):
    out = _record_realtime(tmp_path, ros_env, relay=True)
    run = read_run(out)
    # samples were lost on the way: the controller took fewer than the plant sent
    assert len(run[SAMPLE].values) < 0.98 * DURATION / 0.02
    _replays_exactly(out, ros_env)


@pytest.mark.wallclock
def test_a_controller_killed_and_restarted_from_its_state_file_replays_exactly(tmp_path,
                                                                             ros_env):
    state = tmp_path / "state.json"
    args = ("-p", f"state_file:={state}", "-p", "checkpoint_interval:=0.5")

    def kill_and_restart(controller: NodeProcess, logs: Path) -> NodeProcess:
        controller.wait_for_output("phase: seeking -> settled", timeout=60.0)
        controller.process.send_signal(signal.SIGKILL)
        controller.wait(10)
        return NodeProcess("controller", ["--params-file", str(PARAMS), *args],
                           dict(ros_env), logs / "controller_restarted.log")

    out = _record_realtime(tmp_path, ros_env, controller_args=args, during=kill_and_restart)
    run = read_run(out)
    events = [text.split(":")[0] for _, text in run.events["/controller/event"]]
    assert events[:2] == ["started", "restored"], events
    _replays_exactly(out, ros_env)


KILLED_BETWEEN = Path(__file__).parent / "data" / "killed_between_sample_and_phase.mcap"


def test_a_phase_change_a_sigkill_cut_from_the_recording_is_left_out_and_counted():
    """A recording of the run above (CI, 2026-12-24) in which the SIGKILL came after the
    last answer's sample was published and before its phase change, ``settled``: the replay
    is exact, that change counted as cut short. A missing change anywhere else is still a
    difference."""
    from esc_ros.analysis.replay import _phase_difference

    run = read_run(KILLED_BETWEEN)
    result = replay(run, controller_config(run, None))
    assert result.mode == EXACT and result.largest < 1e-9, result.differences
    assert result.differences["phase changes"].cut_short == 1
    recomputed = [("seeking", None), ("settled", 80.8), ("seeking", 80.8), ("settled", 84.1),
                  ("seeking", 84.9)]
    cut = [recomputed[0], *recomputed[2:]]
    assert _phase_difference(cut, recomputed, EXACT, [0, 2]).cut_short == 1
    lost_later = recomputed[:3] + recomputed[4:]
    assert _phase_difference(lost_later, recomputed, EXACT, [0, 2]).largest == float("inf")


@pytest.mark.wallclock
def test_a_recorder_started_after_the_controller_s_first_samples_says_so_and_replays(
        tmp_path, ros_env):
    """The README's recipe the other way round: plant and controller first, the recorder 3 s
    later. The controller's record (~/sample, kept for a late reader) still arrives whole, so
    the replay is exact; what the recorder did miss (y, theta, the state) is named by
    verify, from the writers' sequence numbers, and compared from where it starts."""
    out = _record_realtime(tmp_path, ros_env, recorder_after=3.0)
    run = read_run(out)
    late = {topic: starts[0][1] for topic, starts in run.metadata["recorder"]["writers"].items()
            if starts[0][0] == 0}
    assert late.get("/y", 0) > 50 and late.get("/theta", 0) > 50, late  # 3 s at 50 Hz
    assert SAMPLE not in late  # the record's history reached the late recorder
    _replays_exactly(out, ros_env)
    verify = subprocess.run([sys.executable, "-m", "esc_ros.cli", "verify", str(out)],
                            capture_output=True, text=True, env=ros_env)
    assert "published before the recorder matched" in verify.stdout, verify.stdout
    assert f"/theta {late['/theta']}" in verify.stdout


def test_replay_publish_at_a_rate_keeps_the_recorded_timing_scaled(tmp_path, ros_env):
    """README: ``esc_ros replay --publish --rate R`` plays y (and /clock) at the recorded
    times, R times as fast."""
    import subprocess
    import sys
    import time

    from rosgraph_msgs.msg import Clock

    from esc_ros.cli import main as cli
    from esc_ros.recording.reader import read_run

    recording = tmp_path / "short.mcap"
    assert cli(["simulate", "--duration", "4", "--out", str(recording)]) == 0
    recorded = read_run(recording)["/y"]
    ends = Participant(ros_env, "replay_listener")
    ys, clocks = [], []
    ends.node.create_subscription(Float64, "/y", lambda m: ys.append((time.monotonic(),
                                                                       m.data)), DATA_QOS)
    ends.node.create_subscription(
        Clock, "/clock", lambda m: clocks.append(m.clock.sec * 10**9 + m.clock.nanosec),
        DATA_QOS)
    ends.node.create_publisher(Float64, "/theta", DATA_QOS)  # a controller is there
    player = subprocess.Popen([sys.executable, "-m", "esc_ros.cli", "replay", str(recording),
                               "--publish", "--rate", "4"], env=ros_env,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert ends.wait_for(lambda: len(ys) == len(recorded.values), 60)
        output, _ = player.communicate(timeout=30)
    finally:
        player.kill()
        ends.close()
    assert player.returncode == 0, output
    assert [y for _, y in ys] == recorded.values.tolist()
    # the recorded times on /clock, in order (another topic, another reader: its last tick
    # may still be on its way when the last y has come, and we stop listening then)
    assert set(clocks) <= set(recorded.t_ns.tolist()) and clocks == sorted(clocks)
    assert len(clocks) >= len(ys) - 2
    span = ys[-1][0] - ys[0][0]
    assert 0.8 < span < 1.6, span  # 4 s recorded, played 4x as fast
