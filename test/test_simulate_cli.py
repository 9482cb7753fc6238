"""``esc_ros simulate``: the file it writes is genuine rosbag2 MCAP, and bad input is refused."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import simulate
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from esc_ros import topics
from esc_ros.cli import main
from esc_ros.params import shipped_file
from esc_ros.recording.reader import read_run
from esc_ros.recording.schemas import encode_float64

DURATION = 300.0
STEPS = int(DURATION / 0.1) + 1


@pytest.fixture(scope="module")
def scheme1_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sim") / "run.mcap"
    assert main(["simulate", "--example", "1", "--scheme", "scheme1", "--duration",
                 str(DURATION), "--out", str(out)]) == 0
    return out


def _read_with_rosbags(path: Path) -> dict[str, tuple[str, list[int], list[float]]]:
    result = {}
    with AnyReader([path]) as reader:
        for connection, timestamp, raw in reader.messages():
            message = reader.deserialize(raw, connection.msgtype)
            entry = result.setdefault(connection.topic, (connection.msgtype, [], []))
            entry[1].append(timestamp)
            entry[2].append(getattr(message, "data", None))
    return result


SIGNALS = ("theta_hat", "amplitude", "xi", "eta", "gradient_estimate")  # scheme-1's


def test_rosbags_reads_the_same_values_types_and_counts(scheme1_run):
    recorded = _read_with_rosbags(scheme1_run)
    # the nodes' default form: the signals in one ~/state, no plant u
    state = "/controller/state"
    assert set(recorded) == {topics.CLOCK, topics.Y, topics.THETA, state, topics.PHASE}
    # the phase is sent when it changes: without settling, once, at the first sample
    assert recorded.pop(topics.PHASE) == ("std_msgs/msg/String", [0], ["seeking"])
    for topic, (msgtype, stamps, _) in recorded.items():
        expected_type = {topics.CLOCK: "rosgraph_msgs/msg/Clock",
                         state: "std_msgs/msg/Float64MultiArray"}.get(topic,
                                                                     "std_msgs/msg/Float64")
        assert msgtype == expected_type
        assert len(stamps) == STEPS
        assert stamps == [round(k * 0.1 * 1e9) for k in range(STEPS)]  # the run's own time
    reference = simulate(1, "scheme1", duration=DURATION)
    np.testing.assert_array_equal(recorded[topics.THETA][2], reference.theta)
    rows = np.array(recorded[state][2])
    assert rows.shape == (STEPS, len(SIGNALS))
    np.testing.assert_array_equal(rows[:, SIGNALS.index("theta_hat")], reference.theta_hat)
    np.testing.assert_array_equal(recorded[topics.Y][2], reference.y)


def test_signal_topics_and_plant_input_on_request_read_back_the_same(scheme1_run, tmp_path):
    params = tmp_path / "u.yaml"
    params.write_text(shipped_file("example1_scheme1").read_text().replace(
        "ros__parameters:\n", "ros__parameters:\n    publish_input: true\n", 1))  # plant
    out = tmp_path / "topics.mcap"
    assert main(["simulate", "--params", str(params), "--scheme", "scheme1", "--duration",
                 str(DURATION), "--out", str(out), "--signal-topics"]) == 0
    recorded = _read_with_rosbags(out)
    assert set(recorded) == {topics.CLOCK, topics.Y, topics.THETA, topics.PHASE,
                             topics.PLANT_U, *(f"/controller/{s}" for s in SIGNALS)}
    assert all(recorded[f"/controller/{s}"][0] == "std_msgs/msg/Float64" for s in SIGNALS)
    # u = -x1 - 4 x2 + theta each step: 0 at the start (x0 = 0, no theta yet), then moving
    u = recorded[topics.PLANT_U][2]
    assert len(u) == STEPS and u[0] == 0.0 and len(set(u)) > STEPS // 2
    state_form, topic_form = read_run(scheme1_run), read_run(out)
    from esc_ros.analysis.plot import plot_runs

    assert "/plant/u" in plot_runs([topic_form], tmp_path / "u.png")
    for signal in SIGNALS:
        ours, theirs = state_form[f"/controller/{signal}"], topic_form[f"/controller/{signal}"]
        np.testing.assert_array_equal(ours.values, theirs.values)
        np.testing.assert_array_equal(ours.t_ns, theirs.t_ns)


def test_file_is_rosbag2_profile_with_verbatim_schemas_and_config(scheme1_run):
    from esc_ros.recording.schemas import ament_prefixes

    float64_msg = (ament_prefixes()[0] / "share/std_msgs/msg/Float64.msg").read_text()
    with open(scheme1_run, "rb") as stream:
        reader = make_reader(stream)
        header = reader.get_header()
        summary = reader.get_summary()
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert header.profile == "ros2"
    schemas = {s.name: s for s in summary.schemas.values()}
    assert schemas["std_msgs/msg/Float64"].encoding == "ros2msg"
    assert schemas["std_msgs/msg/Float64"].data.decode() == float64_msg
    # as rosbag2 names it: the field type as written in Clock.msg
    assert "\nMSG: builtin_interfaces/Time\n" in schemas["rosgraph_msgs/msg/Clock"].data.decode()
    for channel in summary.channels.values():
        assert channel.message_encoding == "cdr"
        assert channel.metadata["topic_type_hash"].startswith("RIHS01_")
        assert "reliability: reliable" in channel.metadata["offered_qos_profiles"]
    controller = json.loads(metadata["esc_ros"]["controller"])
    assert controller["scheme"] == "scheme1" and controller["theta_hat0"] == -1.0
    assert controller["k"] == pytest.approx(0.1 * 0.02 * 15)


def test_cdr_encoding_matches_rclpy():
    serialization = pytest.importorskip("rclpy.serialization")
    from std_msgs.msg import Float64

    for value in (0.0, -1.5, 1e300, float("nan")):
        assert serialization.serialize_message(Float64(data=value)) == encode_float64(value)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--example", "3"], "--example"),
        (["--dt", "-0.1"], "'dt'"),
        (["--duration", "0"], "'duration'"),
        (["--params", "/nonexistent/params.yaml"], "/nonexistent/params.yaml"),
    ],
)
def test_bad_input_gives_one_line_and_exit_2(tmp_path, args, message):
    result = subprocess.run(
        [sys.executable, "-m", "esc_ros.cli", "simulate", *args, "--out",
         str(tmp_path / "x.mcap")], capture_output=True, text=True,
    )
    assert result.returncode == 2
    assert message in result.stderr
    assert "Traceback" not in result.stderr


def test_missing_gain_is_named(tmp_path, capsys):
    params = tmp_path / "missing.yaml"
    params.write_text("plant:\n  ros__parameters:\n    duration: 10.0\n"
                      "controller:\n  ros__parameters:\n    scheme: scheme2\n    omega: 0.1\n")
    assert main(["simulate", "--params", str(params), "--out", str(tmp_path / "x.mcap")]) == 2
    error = capsys.readouterr().err
    assert "parameter 'k' is missing for scheme scheme2: give k > 0, or k_prime > 0" in error
    assert not (tmp_path / "x.mcap").exists()  # nothing half-written


def test_bad_controller_value_in_params_file_names_it(tmp_path):
    params = tmp_path / "bad.yaml"
    params.write_text("plant:\n  ros__parameters:\n    dt: 0.1\n    duration: 10.0\n"
                      "controller:\n  ros__parameters:\n    scheme: scheme2\n    omega: -0.1\n")
    result = subprocess.run(
        [sys.executable, "-m", "esc_ros.cli", "simulate", "--params", str(params), "--out",
         str(tmp_path / "x.mcap")], capture_output=True, text=True,
    )
    assert result.returncode == 2
    assert "parameter 'omega' = -0.1 is out of range: must be > 0" in result.stderr
    assert "Traceback" not in result.stderr


def test_an_existing_recording_is_not_overwritten_unless_asked(tmp_path, capsys, ros_env):
    from esc_ros.cli import main as cli
    from esc_ros.launcher.processes import NodeProcess

    out = tmp_path / "run.mcap"
    out.write_bytes(b"precious")
    assert cli(["simulate", "--duration", "5", "--out", str(out)]) == 2
    assert f"{out} exists; not overwriting a recording" in capsys.readouterr().err
    assert out.read_bytes() == b"precious"
    recorder = NodeProcess("recorder", ["-p", f"output:={out}"], ros_env, tmp_path / "r.log")
    assert recorder.wait(60.0) == 2 and "not overwriting a recording" in recorder.output()
    assert out.read_bytes() == b"precious"
    assert cli(["simulate", "--duration", "5", "--out", str(out), "--overwrite"]) == 0
    assert out.read_bytes().startswith(b"\x89MCAP0\r\n")
