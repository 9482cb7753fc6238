"""verify, replay, plot and salvage on the reference bags, on foreign and on broken files."""

from __future__ import annotations

import contextlib
import io
import json
import random
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import copy_recording
from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import Writer
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Rosbag2Writer
from rosbags.typesys import Stores, get_typestore

from esc_ros.analysis.replay import replay
from esc_ros.cli import main
from esc_ros.core import EscConfig, make_controller
from esc_ros.launcher.processes import NodeProcess, start_lockstep_session
from esc_ros.params import node_params, shipped_params_file
from esc_ros.recording.reader import read_run
from esc_ros.recording.schemas import FLOAT64, encode_float64
from esc_ros.recording.schemas import TRANSITION_EVENT as TRANSITION_EVENT_TYPE
from esc_ros.recording.writer import BagWriter
from esc_ros.topics import AMPLITUDE, THETA, THETA_HAT, TRANSITION_EVENT

BAGS = sorted((Path(__file__).resolve().parents[1] / "bags").glob("*.mcap"))


def _cli(*args: str) -> subprocess.CompletedProcess:
    """The esc_ros command, run in this process: what it calls is then seen by mutation
    testing, which maps each function to the tests that call it in-process (the entry point
    itself is run as a command by test_simulate_cli and the live tests)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(list(args))
        except SystemExit as exit_:  # argparse's usage errors
            code = exit_.code
    return subprocess.CompletedProcess(args, code, out.getvalue(), err.getvalue())


def test_there_are_reference_bags_within_the_size_budget():
    names = {bag.stem for bag in BAGS}
    assert {"example1_scheme1", "example1_scheme2", "example2_scheme1", "example2_scheme2",
            "example1_tan"} <= names
    assert sum(bag.stat().st_size for bag in BAGS) <= 20e6
    for bag in BAGS:
        assert bag.with_suffix(".verify.yaml").is_file(), f"{bag.name} has no verify spec"


@pytest.mark.parametrize("bag", BAGS, ids=lambda p: p.stem)
def test_every_bag_meets_the_papers_claims(bag):
    result = _cli("verify", str(bag), "--spec", str(bag.with_suffix(".verify.yaml")), "--json")
    assert result.returncode == 0, result.stdout + result.stderr
    report = json.loads(result.stdout)
    assert report["checks"] and all(check["ok"] for check in report["checks"])
    assert report["counts"]["/y"] == report["counts"]["/theta"]  # one theta per sample
    assert report["gaps"]["count"] == 0


@pytest.mark.parametrize("bag", BAGS, ids=lambda p: p.stem)
def test_every_bag_replays_to_1e_9(bag):
    result = _cli("replay", str(bag))
    assert result.returncode == 0, result.stdout + result.stderr
    assert "replay matches to 1e-09" in result.stdout


def _copy_with_one_y_changed(source: Path, target: Path, index: int) -> None:
    """``source`` rewritten with 0.01 added to the index-th /y sample."""
    seen = [0]

    def edit(topic: str, data: bytes) -> bytes:
        if topic == "/y":
            if seen[0] == index:
                value = np.frombuffer(data[4:12], "<f8")[0] + 0.01
                data = data[:4] + np.float64(value).tobytes()
            seen[0] += 1
        return data

    copy_recording(source, target, edit)


def test_a_settle_limit_is_checked_in_a_band_whose_label_holds_a_dot():
    """--band 0.035 % (the paper's tightest) names the metric settle_time.0.035%."""
    bag = str(BAGS[1])  # example1_scheme2: within 0.035 % from about 3 300 s
    passing = _cli("verify", bag, "--band", "0.035%", "--settle-by", "9000")
    assert passing.returncode == 0, passing.stderr
    assert "ok   settle_time.0.035% = " in passing.stdout
    failing = _cli("verify", bag, "--band", "0.035%", "--settle-by", "1000")
    assert failing.returncode == 1 and "FAILED: settle_time.0.035%" in failing.stderr


def test_replay_fails_on_a_copy_with_one_y_changed(tmp_path):
    altered = tmp_path / "altered.mcap"
    _copy_with_one_y_changed(BAGS[0], altered, index=500)
    result = _cli("replay", str(altered))
    assert result.returncode == 1
    assert "FAILED" in result.stderr


def _managed_run_deactivated_after_step(path: Path, k: int, event_tick: int) -> None:
    """A lockstep run of a managed scheme-2 controller, written as the live recorder stamps
    it: deactivated just after answering step k, so the hold and y of step k + 1 meet an
    inactive controller, which answers that y at activation. The first deactivation event
    carries the time of step ``event_tick`` (k or k + 1): the recorder gives each message the
    newest /clock published before it, and the plant's tick k + 1 may fall before or after
    the event. Publish times are one counter, the order the messages were published in."""
    config = EscConfig.from_params(node_params(shipped_params_file(1, "scheme2"), "controller"))
    controller = make_controller(config)
    typestore = get_typestore(Stores.ROS2_JAZZY)
    event_type = typestore.types["lifecycle_msgs/msg/TransitionEvent"]
    state_type = typestore.types["lifecycle_msgs/msg/State"]
    transition_type = typestore.types["lifecycle_msgs/msg/Transition"]
    published = iter(range(1, 10**6))
    with BagWriter(path) as writer:
        for topic in ("/y", THETA, THETA_HAT, AMPLITUDE):
            writer.add_topic(topic, FLOAT64)
        writer.add_topic(TRANSITION_EVENT, TRANSITION_EVENT_TYPE)

        def tick(step: int) -> int:
            return step * 1_000_000_000

        def outputs(t_ns: int) -> None:
            signals = controller.signals
            for topic, value in ((THETA_HAT, signals.theta_hat),
                                 (AMPLITUDE, signals.amplitude), (THETA, signals.theta)):
                writer.write(topic, t_ns, encode_float64(value), next(published))

        def event(t_ns: int, start: str, goal: str) -> None:
            message = event_type(0, transition_type(0, ""), state_type(0, start),
                                 state_type(0, goal))
            writer.write(TRANSITION_EVENT, t_ns,
                         bytes(typestore.serialize_cdr(message, event_type.__msgtype__)),
                         next(published))

        def sample(step: int) -> float:
            y = np.sin(0.1 * step)
            writer.write("/y", tick(step), encode_float64(y), next(published))
            return y

        for start, goal in (("inactive", "activating"), ("activating", "active")):
            event(0, start, goal)  # activated before the plant's first step
        for step in range(1, 40):
            y = sample(step)
            if step == k + 1:  # came while inactive: taken at activation
                event(tick(step), "inactive", "activating")
            controller.step(step * 1.0, y)
            outputs(tick(step))
            if step == k + 1:
                event(tick(step), "activating", "active")
            if step == k:
                event(tick(event_tick), "active", "deactivating")
                controller.hold()
                outputs(tick(k + 1))
                event(tick(k + 1), "deactivating", "inactive")


@pytest.mark.parametrize("event_tick", ["k", "k + 1"])
def test_replay_takes_a_deactivation_in_the_order_the_controller_met_it(tmp_path, event_tick):
    path = tmp_path / "managed.mcap"
    k = 20
    _managed_run_deactivated_after_step(path, k, k if event_tick == "k" else k + 1)
    run = read_run(path)
    config = EscConfig.from_params(node_params(shipped_params_file(1, "scheme2"), "controller"))
    differences = replay(run, config).differences
    assert max(d.largest for d in differences.values()) < 1e-9, differences
    assert differences["theta"].compared == len(run["/y"].values) + 1  # and the hold


def test_a_foreign_rosbag2_file_is_verified_without_our_metadata(tmp_path):
    """A file as `ros2 bag record -s mcap` writes it, made with the rosbags writer."""
    typestore = get_typestore(Stores.ROS2_JAZZY)
    float64 = typestore.types["std_msgs/msg/Float64"]
    source = read_run(BAGS[1])  # example1_scheme2: take its numbers, not its file
    bag_dir = tmp_path / "foreign_bag"
    with Rosbag2Writer(bag_dir, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        for topic in ("/controller/theta_hat", "/theta", "/y"):
            connection = writer.add_connection(topic, "std_msgs/msg/Float64",
                                               typestore=typestore)
            series = source[topic]
            for t_ns, value in zip(series.t_ns.tolist(), series.values.tolist(), strict=True):
                writer.write(connection, t_ns, typestore.serialize_cdr(float64(data=value),
                                                                        "std_msgs/msg/Float64"))
    mcap_file = next(bag_dir.glob("*.mcap"))
    assert read_run(mcap_file).metadata == {}
    result = _cli("verify", str(mcap_file), "--example", "1", "--max-error", "0.05%",
                  "--max-swing", "1e-3", "--require-global", "--json")
    assert result.returncode == 0, result.stdout + result.stderr
    report = json.loads(result.stdout)
    assert report["theta_star_from"] == "example 1"
    assert report["final"]["amplitude"] is None  # not recorded: reported, not guessed
    failing = _cli("verify", str(mcap_file), "--theta-star", "0.5", "--max-error", "1%")
    assert failing.returncode == 1 and "final.error" in failing.stderr


def _messages_before_cut(path: Path) -> list[tuple[str, int, bytes]]:
    """What the mcap library's streaming reader yields from a cut file (the reference)."""
    found = []
    with open(path, "rb") as stream:
        try:
            for _s, channel, message in NonSeekingReader(stream).iter_messages(
                    log_time_order=False):
                found.append((channel.topic, message.log_time, message.data))
        except Exception:  # the cut
            pass
    return found


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        assert reader.get_summary() is not None  # indexed and valid
        return [(c.topic, m.log_time, m.data)
                for _s, c, m in reader.iter_messages(log_time_order=False)]


def test_salvage_recovers_every_message_before_20_random_cuts(tmp_path, capsys):
    data = BAGS[1].read_bytes()
    everything = _messages(BAGS[1])
    rng = random.Random(20)
    offsets = sorted(rng.randrange(2000, min(len(data), 600_000)) for _ in range(20))
    for offset in offsets:
        cut = tmp_path / f"cut_{offset}.mcap"
        cut.write_bytes(data[:offset])
        assert main(["verify", str(cut), "--example", "1"]) == 2
        assert "the file is cut short" in capsys.readouterr().err
        fixed = tmp_path / f"fixed_{offset}.mcap"
        assert main(["salvage", str(cut), "-o", str(fixed)]) == 0
        expected = _messages_before_cut(cut)
        recovered = _messages(fixed)
        # all that mcap's own streaming reader gets, and, from a cut zstd chunk, the messages
        # of its blocks that were complete: exactly the original messages, in order
        assert len(recovered) >= len(expected) > 0, offset
        assert recovered == everything[:len(recovered)], offset
        assert read_run(fixed).metadata.get("controller", {}).get("scheme") == "scheme2"
    with AnyReader([fixed]) as reader:  # an independent reader accepts the result too
        assert sum(1 for _ in reader.messages()) == len(recovered)


def test_salvage_of_a_recorder_killed_mid_run(tmp_path, ros_env):
    out = tmp_path / "killed.mcap"
    processes = start_lockstep_session(BAGS[1].parent.parent / "esc_ros/config/"
                                       "example1_scheme2.yaml", out, ros_env, tmp_path,
                                       100000.0)
    recorder = processes[0]
    try:
        deadline = time.monotonic() + 60
        while (not out.exists() or out.stat().st_size < 300_000) and \
                time.monotonic() < deadline:
            time.sleep(0.2)
        recorder.kill()
    finally:
        for process in processes:
            process.stop()
    fixed = tmp_path / "fixed.mcap"
    result = _cli("salvage", str(out), "-o", str(fixed))
    assert result.returncode == 0, result.stderr
    assert "recovered" in result.stdout and "cut at byte" in result.stdout
    recovered = _messages(fixed)
    before_cut = _messages_before_cut(out)
    assert recovered[:len(before_cut)] == before_cut and len(recovered) > 5000
    report = _cli("verify", str(fixed), "--json")
    assert report.returncode == 0, report.stderr
    counts = json.loads(report.stdout)["counts"]
    assert abs(counts["/y"] - counts["/theta"]) <= 1


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"", "the file is empty"),
        (b"not an mcap file at all, just text\n" * 10, "not an MCAP file"),
    ],
)
def test_bad_files_give_one_line_and_exit_2(tmp_path, content, message):
    path = tmp_path / "bad.mcap"
    path.write_bytes(content)
    for command in (["verify", str(path), "--example", "1"], ["replay", str(path)],
                    ["plot", str(path), "-o", str(tmp_path / "x.png")]):
        result = _cli(*command)
        assert result.returncode == 2, command
        assert message in result.stderr and "Traceback" not in result.stderr
        assert len(result.stderr.strip().splitlines()) == 1


def test_missing_topic_and_nan_values_are_named(tmp_path):
    missing = _cli("verify", str(BAGS[1]), "--theta-hat-topic", "/other/theta_hat")
    assert missing.returncode == 2 and "topic /other/theta_hat is missing" in missing.stderr
    nan_file = tmp_path / "nan.mcap"
    with open(nan_file, "wb") as stream:
        writer = Writer(stream)
        writer.start("ros2", "test")
        schema = writer.register_schema(name="std_msgs/msg/Float64", encoding="ros2msg",
                                        data=b"float64 data\n")
        channel = writer.register_channel(topic="/controller/theta_hat",
                                          message_encoding="cdr", metadata={}, schema_id=schema)
        for k, value in enumerate([0.1, 0.2, float("nan"), 0.4]):
            writer.add_message(channel_id=channel, log_time=k * 10**8, publish_time=k * 10**8,
                               data=b"\x00\x01\x00\x00" + np.float64(value).tobytes())
        writer.finish()
    result = _cli("verify", str(nan_file), "--example", "1")
    assert result.returncode == 2
    assert "/controller/theta_hat has 1 non-finite value(s), first at t = 0.200 s" in \
        result.stderr


def test_plot_draws_every_panel_of_a_scheme1_run_and_compares_runs(tmp_path):
    from esc_ros.analysis.plot import PANELS, plot_runs

    scheme1 = next(b for b in BAGS if b.stem == "example1_scheme1")
    scheme2 = next(b for b in BAGS if b.stem == "example1_scheme2")
    figure = tmp_path / "compare.png"
    shown = plot_runs([read_run(scheme1), read_run(scheme2)], figure)
    # the gradient error needs scheme-1 and J (known here, so not the bare estimate), |xi|
    # is scheme-2's measure; the plant's u is recorded only when the plant publishes it
    # (publish_input, test_simulate_cli), which the reference runs do not
    assert shown == [key for key, _ in PANELS
                     if key not in ("/plant/u", "gradient_estimate")]
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and figure.stat().st_size > 50_000


def test_replay_publish_lockstep_reruns_a_live_controller(tmp_path, ros_env):
    bag = next(b for b in BAGS if b.stem == "example1_scheme2")
    short = tmp_path / "short.mcap"
    shutil.copy(bag, short)
    config = bag.parent.parent / "esc_ros/config/example1_scheme2.yaml"
    out = tmp_path / "rerun.mcap"
    recorder = NodeProcess("recorder", ["-p", f"output:={out}", "-p", "use_sim_time:=true",
                                        "-p", "idle_timeout:=3.0", "-p",
                                        "topics:=['/clock', 'y', 'theta']"],
                           ros_env, tmp_path / "recorder.log")
    controller = NodeProcess("controller", ["--params-file", str(config), "-p",
                                            "use_sim_time:=true"], ros_env,
                             tmp_path / "controller.log")
    player = subprocess.Popen(
        [sys.executable, "-m", "esc_ros.cli", "replay", str(short), "--publish", "--lockstep"],
        env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        output, _ = player.communicate(timeout=240)
        assert player.returncode == 0, output
        assert recorder.wait(60) == 0, recorder.output()
    finally:
        player.kill()
        controller.stop()
        recorder.stop()
    original, rerun = read_run(bag), read_run(out)
    assert len(rerun["/theta"].values) == len(original["/theta"].values)
    np.testing.assert_allclose(rerun["/theta"].values, original["/theta"].values, atol=1e-9,
                               rtol=0)
