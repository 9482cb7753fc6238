"""Recordings split into files of bounded size or duration (issue: recording for days): a
folder of NAME_0.mcap, NAME_1.mcap, ... and rosbag2's metadata.yaml, each file complete on
its own, sequence numbers going on across files, read by ours, rosbags and Foxglove's readers
as one run; verify on the folder says what it says on the unsplit recording of the same run.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import yaml
from conftest import finish_lockstep
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from test_interop import _agree, foxglove_reader  # noqa: F401 (the fixture, by name)

from esc_ros.analysis.verify import VerifyOptions, build_report
from esc_ros.cli import main as cli
from esc_ros.launcher.processes import NodeProcess, start_lockstep_session
from esc_ros.params import shipped_params_file
from esc_ros.recording.reader import RunReadError, read_run
from esc_ros.recording.writer import RecordingStopped, SplitBagWriter

STEPS = 3001  # Example-1's 300 s at dt = 0.1, both ends


def _split_copy(source, folder, **limits) -> SplitBagWriter:
    """Every message, channel and metadata record of ``source`` into a split recording."""
    with open(source, "rb") as stream:
        reader = make_reader(stream)
        writer = SplitBagWriter(folder, **limits)
        for record in reader.iter_metadata():
            if record.name != "rosbag2":
                writer.add_metadata(record.name, record.metadata)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            writer.add_topic(channel.topic, schema.name,
                             channel.metadata["offered_qos_profiles"])
            writer.write(channel.topic, message.log_time, message.data, message.publish_time)
        writer.close()
    return writer


def _sequences(path) -> dict[str, list[int]]:
    """Each topic's sequence numbers, in file order; the file must be complete on its own
    (summary, index, the run's metadata record)."""
    found: dict[str, list[int]] = {}
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        assert reader.get_summary() is not None
        assert "esc_ros" in {record.name for record in reader.iter_metadata()}
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            found.setdefault(channel.topic, []).append(message.sequence)
    return found


def _same_run(a, b) -> None:
    assert a.counts == b.counts and a.types == b.types and a.metadata == b.metadata
    assert a.events == b.events
    assert set(a.series) == set(b.series)
    for topic, series in a.series.items():
        np.testing.assert_array_equal(series.t_ns, b.series[topic].t_ns)
        np.testing.assert_array_equal(series.values, b.series[topic].values)
    for topic, ticks in a.times.items():
        np.testing.assert_array_equal(ticks, b.times[topic])


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "sim.mcap"
    assert cli(["simulate", "--example", "1", "--duration", "300", "--out", str(out)]) == 0
    return out


@pytest.mark.parametrize("limits", [{"max_duration": 70.0}, {"max_size": 40_000}],
                         ids=["by duration", "by size"])
def test_a_split_recording_reads_as_the_one_it_was_split_from(simulated, tmp_path, limits):
    folder = tmp_path / "run"
    writer = _split_copy(simulated, folder, chunk_size=8192, **limits)
    files = writer.files
    assert len(files) >= 4 and files[0].name == "run_0.mcap"
    index = yaml.safe_load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert index["relative_file_paths"] == [file.name for file in files]
    whole = read_run(simulated)
    assert index["message_count"] == sum(whole.counts.values())
    # each file complete on its own; across them each sequence number exactly once
    per_topic: dict[str, list[int]] = {}
    for file, entry in zip(files, index["files"], strict=True):
        sequences = _sequences(file)
        assert entry["message_count"] == sum(len(s) for s in sequences.values())
        for topic, numbers in sequences.items():
            per_topic.setdefault(topic, []).extend(numbers)
    assert all(numbers == list(range(whole.counts[topic]))
               for topic, numbers in per_topic.items())
    if "max_duration" in limits:  # every file spans at most the duration
        assert all(entry["duration"]["nanoseconds"] < 70e9 for entry in index["files"])
    split = read_run(folder)
    _same_run(split, whole)
    assert split.join_problems == [] and read_run(folder / "metadata.yaml").files == files
    with AnyReader([folder]) as bag:  # rosbags: the folder is one bag
        assert bag.message_count == sum(whole.counts.values())


def test_a_file_left_out_of_a_split_recording_is_a_gap_verify_fails_on(simulated, tmp_path):
    folder = tmp_path / "run"
    _split_copy(simulated, folder, max_duration=70.0)
    index_path = folder / "metadata.yaml"
    document = yaml.safe_load(index_path.read_text())
    info = document["rosbag2_bagfile_information"]
    info["relative_file_paths"].pop(1)
    index_path.write_text(yaml.safe_dump(document))
    run = read_run(folder)
    assert run.join_problems and all("run_2.mcap starts at sequence" in problem
                                     and "missing" in problem for problem in run.join_problems)
    assert not build_report(run, VerifyOptions(example=1))["ok"]
    result = subprocess.run([sys.executable, "-m", "esc_ros.cli", "verify", str(folder),
                             "--example", "1"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 1
    assert "FAIL joins: " in result.stdout and "the files' joins" in result.stderr


def test_a_folder_that_is_not_a_split_recording_is_refused_in_one_line(tmp_path):
    with pytest.raises(RunReadError, match="a folder without metadata.yaml"):
        read_run(tmp_path)


def test_a_lockstep_run_recorded_split_and_whole_verifies_the_same(tmp_path, ros_env,
                                                                   foxglove_reader):  # noqa: F811
    """Two recorders on one run: one split every 100 s of sim time, one whole."""
    whole, folder = tmp_path / "whole.mcap", tmp_path / "split"
    split = NodeProcess("recorder", ["-r", "__node:=split_recorder", "-p",
                                     f"output:={folder}.mcap", "-p", "use_sim_time:=true",
                                     "-p", "max_file_duration:=100.0"], ros_env,
                        tmp_path / "split.log")
    processes = start_lockstep_session(shipped_params_file(1, "scheme2"), whole, ros_env,
                                       tmp_path / "logs", 300.0,
                                       plant_args=("-p", "wait_for_subscribers:=3"))
    try:
        finish_lockstep(processes, 300.0)
        assert split.stop(30) == 0, split.output()
    finally:
        split.stop()
    files = sorted(folder.glob("split_*.mcap"))
    assert [file.name for file in files] == [f"split_{i}.mcap" for i in range(len(files))]
    assert len(files) >= 3
    counts = [_sequences(file) for file in files]
    assert sum(len(c["/y"]) for c in counts) == STEPS
    assert [n for c in counts for n in c["/y"]] == list(range(STEPS))
    options = VerifyOptions(example=1)
    reports = [build_report(read_run(path), options) for path in (folder, whole)]
    for report in reports:
        report.pop("file")
        report.pop("files")
    assert reports[0] == reports[1]
    for file in files:
        _agree(file, foxglove_reader, empty_channels=True)


def test_a_split_recording_cut_by_a_kill_salvages_as_a_folder(simulated, tmp_path):
    """The file in progress cut (a recorder killed): reading names it and the way back;
    ``esc_ros salvage FOLDER -o FIXED`` gives every file and an index of what they hold."""
    folder = tmp_path / "run"
    files = _split_copy(simulated, folder, max_duration=70.0).files
    data = files[-1].read_bytes()
    files[-1].write_bytes(data[: len(data) // 2])
    with pytest.raises(RunReadError, match=f"{files[-1].name}: the file is cut short"):
        read_run(folder)
    fixed = tmp_path / "fixed"
    result = subprocess.run([sys.executable, "-m", "esc_ros.cli", "salvage", str(folder), "-o",
                             str(fixed)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert f"{files[-1].name}: recovered " in result.stdout and "cut at byte" in result.stdout
    run = read_run(fixed)
    whole = read_run(simulated)
    assert run.join_problems == []
    assert 0 < run.counts["/y"] < whole.counts["/y"]
    np.testing.assert_array_equal(run["/y"].values, whole["/y"].values[:run.counts["/y"]])
    with AnyReader([fixed]) as bag:  # the index says what the files now hold
        assert bag.message_count == sum(run.counts.values()) == len(list(bag.messages()))


def test_no_room_for_the_next_file_stops_with_the_files_so_far_whole(tmp_path, monkeypatch):
    from collections import namedtuple

    from esc_ros.recording import writer as writer_module

    usage = namedtuple("usage", "total used free")
    free = [10**9]
    monkeypatch.setattr(writer_module.shutil, "disk_usage", lambda _path: usage(0, 0, free[0]))
    folder = tmp_path / "run"
    writer = SplitBagWriter(folder, max_duration=1.0, flush_interval=1e9, min_free_space=10**6)
    writer.add_topic("/y", "std_msgs/msg/Float64")
    sent = 0
    with pytest.raises(RecordingStopped) as stopped:
        for k in range(100):
            if k == 25:
                free[0] = 1000  # the disk fills while the third file is written
            writer.write("/y", k * 100_000_000, b"\x00\x01\x00\x00" + k.to_bytes(8, "little"))
            sent += 1
    assert stopped.value.clean and sent == 30  # the third file ended, the fourth had no room
    assert "below min_free_space = 1000000" in str(stopped.value)
    assert "run_2.mcap is complete with 10 messages up to t = 2.900 s" in str(stopped.value)
    run = read_run(folder)  # every file whole, the index written
    assert run.counts["/y"] == 30 and run.join_problems == []
    writer.close()  # nothing more to do, nothing raised
