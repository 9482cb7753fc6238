"""The nodes as separate processes over real DDS (loopback only, a domain per test)."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import finish_lockstep, simulate
from mcap.reader import NonSeekingReader
from ros_probe import Participant
from rosbags.highlevel import AnyReader
from std_msgs.msg import Float64MultiArray

from esc_ros.analysis.replay import controller_config, replay
from esc_ros.launcher.processes import NodeProcess, start_lockstep_session
from esc_ros.nodes.common import DATA_QOS
from esc_ros.params import shipped_params_file
from esc_ros.recording.reader import read_run

SCHEME2 = shipped_params_file(1, "scheme2")


def _lockstep(tmp_path, env, duration, params=SCHEME2, namespace="", out_name="run.mcap",
              extra_plant=(), extra_controller=(), paired=False):
    out = tmp_path / out_name
    return out, start_lockstep_session(params, out, env, tmp_path, duration, namespace,
                                       tuple(extra_plant),
                                       controller_args=tuple(extra_controller), paired=paired)


def _stop(processes):
    for process in processes:
        process.stop()


def _finish(processes, timeout=120.0):
    for process in finish_lockstep(processes, timeout):
        assert "Traceback" not in process.output(), process.output()


def _rosbags_float64(path: Path) -> dict[str, tuple[list[int], list[float]]]:
    """Float64 topics as rosbags reads them, and the entries of a controller's ~/state as
    ``<node>/<name>`` by the names in its layout (read here, not by esc_ros' reader)."""
    series: dict[str, tuple[list[int], list[float]]] = {}

    def add(topic: str, timestamp: int, value: float) -> None:
        entry = series.setdefault(topic, ([], []))
        entry[0].append(timestamp)
        entry[1].append(value)

    with AnyReader([path]) as reader:
        for connection, timestamp, raw in reader.messages():
            if connection.msgtype == "std_msgs/msg/Float64":
                add(connection.topic, timestamp, reader.deserialize(raw, connection.msgtype).data)
            elif connection.topic.endswith("/state"):
                message = reader.deserialize(raw, connection.msgtype)
                node = connection.topic.rsplit("/", 1)[0]
                for name, value in zip(message.layout.dim[0].label.split(","), message.data,
                                       strict=True):
                    add(f"{node}/{name}", timestamp, float(value))
    return series


def test_lockstep_run_is_recorded_once_per_step_and_equals_offline(tmp_path, ros_env):
    duration = 300.0
    out, processes = _lockstep(tmp_path, ros_env, duration)
    _finish(processes)
    steps = int(duration / 0.1) + 1
    recorded = _rosbags_float64(out)
    expected_times = [round(k * 0.1 * 1e9) for k in range(steps)]
    for topic in ("/y", "/theta", "/controller/theta_hat"):
        times, _ = recorded[topic]
        assert times == expected_times, f"{topic}: {len(times)} messages"
    # the recorder found no publication sequence number skipped, and says so in the file
    assert read_run(out).metadata["recorder"] == {"missing": {}, "uncounted": [],
                                                 "writers": {}}
    offline = simulate(1, "scheme2", duration=duration)
    theta_hat = recorded["/controller/theta_hat"][1]
    assert abs(theta_hat[-1] - offline.theta_hat[-1]) < 1e-9
    np.testing.assert_allclose(recorded["/theta"][1], offline.theta, rtol=0, atol=1e-9)
    # the default message budget: the signals in one ~/state, no plant u
    assert set(read_run(out).types) >= {"/controller/state"}
    assert not {"/plant/u", "/controller/theta_hat"} & set(read_run(out).types)


LATCHED = ("/controller/phase", "/controller/config", "/controller/event")


@pytest.mark.wallclock
def test_the_pair_in_one_process_records_the_same_messages_as_two_processes(tmp_path,
                                                                            ros_env):
    """``esc_ros pair`` (the demo's default) is a deployment choice, not another run: every
    recorded message, its log time and its order are those of separate processes."""
    recordings, latched = {}, {}
    for paired in (False, True):
        out, processes = _lockstep(tmp_path, ros_env, 200.0, out_name=f"{paired}.mcap",
                                   paired=paired)
        if paired:
            assert processes[1] is processes[2] and processes[1].node == "pair"
        _finish(processes)
        assert read_run(out).metadata["recorder"] == {"missing": {}, "uncounted": [],
                                                 "writers": {}}
        with open(out, "rb") as stream:
            messages = [(channel.topic, message.log_time, message.data)
                        for _schema, channel, message in NonSeekingReader(stream).iter_messages()
                        if channel.topic not in ("/diagnostics", "/rosout")]  # wall-clock timed
        # what the controller latches at its start reaches the recorder when discovery
        # matches each topic, in an order of discovery's: compared topic by topic
        latched[paired] = {topic: [m for m in messages if m[0] == topic] for topic in LATCHED}
        recordings[paired] = [m for m in messages if m[0] not in LATCHED]
    assert len(recordings[True]) == 5 * 2001  # /clock, y, sample, state, theta each step
    assert recordings[True] == recordings[False]
    assert latched[True] == latched[False]
    assert latched[True]["/controller/event"][0][2].endswith(b"started\x00")


@pytest.mark.parametrize(("options", "shape"), [((), "controller and plant in one process"),
                                              (("--processes",), "as two processes")])
def test_the_demo_runs_records_and_checks_the_example(tmp_path, ros_env, options, shape):
    """``make demo``'s command, shortened: its summary is read from the recording, and its
    final theta_hat is the offline core's on the same plant."""
    result = subprocess.run(
        [sys.executable, "-m", "esc_ros.cli", "demo", "--duration", "200", "--out",
         str(tmp_path / "demo.mcap"), *options], env=ros_env, capture_output=True, text=True,
        timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    assert shape in result.stdout
    assert "recorded /y 2001, /theta 2001, /clock ticks 2001 (expected 2001 each)" in \
        result.stdout
    offline = simulate(1, "scheme2", duration=200.0)
    assert f"final theta_hat = {offline.theta_hat[-1]:.6f}, theta* = 0.87577" in result.stdout
    assert (tmp_path / "demo.mcap").stat().st_size > 0


def test_the_pair_refuses_a_parameter_not_addressed_to_one_node(tmp_path, ros_env):
    pair = NodeProcess("pair", ["--params-file", str(SCHEME2), "-p", "duration:=10.0"],
                       ros_env, tmp_path / "pair.log")
    assert pair.wait(30) == 2
    assert ("[controller] error: parameter 'duration' (-p duration:=10.0) is not a parameter "
            "of the controller node; this process runs the controller and plant nodes and "
            "every one gets a -p without a node name: give -p controller:duration:=10.0 or "
            "-p plant:duration:=10.0") in pair.output()
    assert "Traceback" not in pair.output()


@pytest.mark.wallclock
def test_signal_topics_and_plant_input_when_asked_record_the_same_run(tmp_path, ros_env):
    duration = 100.0
    out, processes = _lockstep(tmp_path, ros_env, duration,
                               extra_plant=["-p", "publish_input:=true"],
                               extra_controller=["-p", "signal_topics:=true"])
    _finish(processes)
    steps = int(duration / 0.1) + 1
    recorded = _rosbags_float64(out)
    signals = ("theta_hat", "amplitude", "xi", "eta")
    for topic in ("/plant/u", *(f"/controller/{name}" for name in signals)):
        assert len(recorded[topic][0]) == steps, topic  # each its own Float64 topic
    assert "/controller/state" not in read_run(out).types
    offline = simulate(1, "scheme2", duration=duration)
    np.testing.assert_allclose(recorded["/controller/theta_hat"][1], offline.theta_hat,
                               rtol=0, atol=1e-9)
    np.testing.assert_allclose(recorded["/controller/amplitude"][1], offline.amplitude,
                               rtol=0, atol=1e-9)
    # replay reads this form as it reads ~/state: every signal recomputed to 1e-9
    run = read_run(out)
    differences = replay(run, controller_config(run, None)).differences
    assert {"theta", "theta_hat", "amplitude"} <= set(differences)
    assert all(d.largest <= 1e-9 for d in differences.values()), differences


FOREIGN_PLANT = textwrap.dedent('''
    """A user's own plant: static map with a lag, its own 50 Hz wall-clock rate, no /clock."""
    import math, sys, rclpy
    from rclpy.node import Node
    from std_msgs.msg import Float64

    class Foreign(Node):
        def __init__(self):
            super().__init__("my_machine")
            self.theta, self.z = 0.0, 0.0
            self.pub = self.create_publisher(Float64, "y", 10)
            self.create_subscription(Float64, "theta", self.on_theta, 10)
            self.create_timer(0.02, self.tick)

        def on_theta(self, msg):
            self.theta = msg.data

        def tick(self):
            self.z += (self.theta - self.z) * (1 - math.exp(-0.02 / 0.05))
            self.pub.publish(Float64(data=1.0 + 4.0 * self.z - self.z ** 2))  # max at z = 2

    rclpy.init()
    node = Foreign()
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
''')


@pytest.mark.wallclock
def test_controller_converges_on_a_foreign_realtime_plant(tmp_path, ros_env):
    import subprocess
    import sys

    script = tmp_path / "foreign_plant.py"
    script.write_text(FOREIGN_PLANT)
    plant = subprocess.Popen([sys.executable, str(script)], env=ros_env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    out = tmp_path / "foreign.mcap"
    recorder = NodeProcess("recorder", ["-p", f"output:={out}", "-p",
                                        "topics:=['y', 'theta', 'controller/state']"],
                           ros_env, tmp_path / "recorder.log")
    controller = NodeProcess("controller", [
        "-p", "scheme:=scheme2", "-p", "omega:=2.0", "-p", "k:=1.0", "-p", "omega_h:=0.5",
        "-p", "omega_l:=0.5", "-p", "decay_rate:=0.05", "-p", "gamma:=2.0", "-p", "a0:=0.4",
        "-p", "theta_hat0:=0.0"], ros_env, tmp_path / "controller.log")
    watcher = Participant(ros_env, "watcher")
    seen = {"theta_hat": [], "amplitude": []}

    def on_state(message: Float64MultiArray) -> None:
        names = message.layout.dim[0].label.split(",")
        for name, values in seen.items():
            values.append(message.data[names.index(name)])

    watcher.node.create_subscription(Float64MultiArray, "/controller/state", on_state, DATA_QOS)
    try:  # until converged and the dither has at least halved, as the recording must show
        watcher.wait_for(lambda: len(seen["amplitude"]) > 200 and
                         abs(seen["theta_hat"][-1] - 2.0) < 0.03 and
                         seen["amplitude"][-1] < 0.45 * seen["amplitude"][0], 90)
    finally:
        watcher.close()
        controller.stop()
        recorder.stop()
        plant.send_signal(signal.SIGINT)
        plant.wait(10)
    recorded = _rosbags_float64(out)
    times, theta_hat = recorded["/controller/theta_hat"]
    t = (np.array(times) - times[0]) / 1e9
    assert t[-1] > 5.0  # the recording spans the run up to convergence
    intervals = np.diff(t)
    assert np.median(intervals) == pytest.approx(0.02, rel=0.2)  # the plant's own rate
    assert abs(theta_hat[-1] - 2.0) < 0.05, theta_hat[-1]
    amplitude = recorded["/controller/amplitude"][1]
    assert amplitude[-1] < 0.5 * amplitude[0]


def test_two_namespaced_pairs_do_not_interfere(tmp_path, ros_env):
    duration = 200.0
    tan = shipped_params_file(1, "tan")
    # a controller whose plant ended first must not hold (and publish) while the other runs
    patient = ("-p", "input_timeout:=120.0")
    out_a, pair_a = _lockstep(tmp_path, ros_env, duration, SCHEME2, "a", "a.mcap",
                              extra_controller=patient)
    try:
        out_b, pair_b = _lockstep(tmp_path, ros_env, duration, tan, "b", "b.mcap",
                                  extra_controller=patient)
    except BaseException:
        _stop(pair_a)
        raise
    try:  # both plants first: each controller's /diagnostics reach both recorders
        for _recorder, _controller, plant in (pair_a, pair_b):
            assert plant.wait(120.0) == 0, plant.output()
        for pair in (pair_a, pair_b):
            assert pair[1].stop() == 0, pair[1].output()
        for pair in (pair_a, pair_b):
            assert pair[0].wait(30.0) == 0, pair[0].output()
    finally:
        _stop(pair_a)
        _stop(pair_b)
    steps = int(duration / 0.1) + 1
    for out, scheme, ns in ((out_a, "scheme2", "a"), (out_b, "tan", "b")):
        recorded = _rosbags_float64(out)
        times, theta_hat = recorded[f"/{ns}/controller/theta_hat"]
        assert len(times) == steps and len(recorded[f"/{ns}/y"][0]) == steps
        offline = simulate(1, scheme, duration=duration)
        assert abs(theta_hat[-1] - offline.theta_hat[-1]) < 1e-9


def test_recorder_killed_loses_at_most_about_a_second(tmp_path, ros_env):
    out, processes = _lockstep(tmp_path, ros_env, 100000.0,
                               extra_plant=["-p", "progress_interval:=0.5"])
    recorder, controller, plant = processes
    try:
        deadline = time.monotonic() + 60
        while "progress" not in plant.output() and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(4.0)
        recorder.kill()
        killed_at = time.monotonic()
        time.sleep(0.3)
        plant.stop()
        stopped_at = time.monotonic()
    finally:
        _stop(processes)
    steps_sent = max(int(m) for m in re.findall(r"stopped at step (\d+)", plant.output()))
    rates = [float(r) for r in re.findall(r"(\d+) steps/s", plant.output())]
    rate = rates[-1]
    recovered = 0
    last_y_time = None
    with open(out, "rb") as stream:
        try:
            for _schema, channel, message in NonSeekingReader(stream).iter_messages(
                    log_time_order=False):
                recovered += 1
                if channel.topic == "/y":
                    last_y_time = message.log_time
        except Exception:  # the cut: the writer never finished its last record
            pass
    assert last_y_time is not None and recovered > 1000
    steps_recovered = round(last_y_time / 1e8) + 1
    steps_after_kill = rate * (stopped_at - killed_at)
    lost_seconds = (steps_sent - steps_after_kill - steps_recovered) / rate
    print(f"sent {steps_sent} steps, recovered {steps_recovered} ({recovered} messages), "
          f"{rate:.0f} steps/s: lost about {lost_seconds:.2f} s before the kill")
    assert lost_seconds < 1.5


def test_sigterm_closes_the_file_with_its_index(tmp_path, ros_env):
    out, processes = _lockstep(tmp_path, ros_env, 100000.0)
    recorder, controller, plant = processes
    try:
        deadline = time.monotonic() + 60
        while out.stat().st_size < 200_000 and time.monotonic() < deadline:
            time.sleep(0.2)
        recorder.process.send_signal(signal.SIGTERM)
        assert recorder.wait(15) == 0
    finally:
        _stop(processes)
    from mcap.reader import make_reader

    with open(out, "rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None and summary.statistics.message_count > 1000
    assert "Traceback" not in recorder.output()
    assert "Traceback" not in controller.output() and "Traceback" not in plant.output()


def test_bad_parameter_at_start_is_one_line_without_traceback(tmp_path, ros_env):
    controller = NodeProcess("controller", ["-p", "scheme:=scheme2", "-p", "omega:=-1.0"],
                             ros_env, tmp_path / "c.log")
    assert controller.wait(30) == 2
    output = controller.output()
    assert "parameter 'omega' = -1.0 is out of range: must be > 0" in output
    assert "Traceback" not in output
    plant = NodeProcess("plant", ["-p", "dt:=0.0"], ros_env, tmp_path / "p.log")
    assert plant.wait(30) == 2
    assert "'dt'" in plant.output() and "Traceback" not in plant.output()


@pytest.mark.parametrize("node", ["controller", "pair"])
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_interrupt_exits_cleanly(tmp_path, ros_env, signum, node):
    """The pair is stopped mid-run: both nodes close (the plant says where it stopped)."""
    progress = ["-p", "plant:progress_interval:=0.5"] if node == "pair" else []
    controller = NodeProcess(node, ["--params-file", str(SCHEME2), *progress], ros_env,
                             tmp_path / "c.log")
    controller.wait_for_output("one step per sample")  # up and spinning
    if node == "pair":
        controller.wait_for_output("progress: t = ")  # stepping
    assert controller.running()
    controller.process.send_signal(signum)
    assert controller.wait(10) == 0
    assert "Traceback" not in controller.output()
    if node == "pair":
        assert re.search(r"\[plant\]: stopped at step \d+", controller.output())
