"""A disk that fills while recording (issue: recording for days): one line, exit 3, nothing
recorded before the failure lost, and the nodes being recorded go on.

The writer's failure is injected at the file object (a disk with N bytes of room: a write
past it writes what fits, then fails with ENOSPC, as write(2) does); the nodes and commands
write to a real small filesystem, a tmpfs the test mounts (a machine that refuses the mount
fails the test with the reason: it is never skipped).
"""

from __future__ import annotations

import errno
import io
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

from esc_ros.launcher.processes import NodeProcess, start_lockstep_session
from esc_ros.params import shipped_params_file
from esc_ros.recording import writer as writer_module
from esc_ros.recording.reader import read_run
from esc_ros.recording.salvage import salvage
from esc_ros.recording.writer import BagWriter, RecordingStopped

STOPPED = "recording stopped: "
FULL = "no space left on device while writing"


class _DiskWithRoom(io.FileIO):
    """A file on a disk with ``room`` bytes left."""

    def __init__(self, path, mode: str, room: int) -> None:
        super().__init__(path, mode)
        self.room = room

    def write(self, data) -> int:
        if self.room <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        written = super().write(bytes(data[:self.room]))
        self.room -= written
        return written


def _messages(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    """(sequence, data) per topic, in file order, read with the mcap library."""
    found: dict[str, list[tuple[int, bytes]]] = {}
    with open(path, "rb") as stream:
        for _schema, channel, message in make_reader(stream).iter_messages(log_time_order=False):
            found.setdefault(channel.topic, []).append((message.sequence, message.data))
    return found


def _every_sequence_from_zero(messages: dict[str, list[tuple[int, bytes]]]) -> None:
    for topic, entries in messages.items():
        assert [sequence for sequence, _ in entries] == list(range(len(entries))), topic


def _the_one_error(log: str) -> str:
    """A node's log holds exactly one ERROR line, and no traceback: that line."""
    errors = [line for line in log.splitlines() if "ERROR" in line]
    assert len(errors) == 1 and "Traceback" not in log, log
    return errors[0]


def _run_until_the_disk_stops_the_recorder(tmp_path, env, out, recorder_args) -> str:
    """A lockstep session whose recorder the disk stops: the plant still runs to its end and
    the controller to its stop (exit 0), the recorder exits 3; its one ERROR line."""
    processes = start_lockstep_session(shipped_params_file(1, "scheme2"), out, env,
                                       tmp_path / "logs", 3000.0, recorder_args=recorder_args)
    recorder, controller, plant = processes
    try:
        assert plant.wait(300) == 0, plant.output()
        assert recorder.wait(30) == 3, recorder.output()
        assert controller.stop() == 0, controller.output()
    finally:
        for process in processes:
            process.stop()
    return _the_one_error(recorder.output())


@pytest.fixture
def small_disk(tmp_path):
    """A tmpfs of the size asked for, mounted for the test; returns a mounter."""
    mounted = []

    def mount(size_kib: int) -> Path:
        folder = tmp_path / f"disk{len(mounted)}"
        folder.mkdir()
        result = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kib}k", "tmpfs",
                                 str(folder)], capture_output=True, text=True)
        if result.returncode != 0:
            pytest.fail(f"cannot mount a {size_kib} KiB tmpfs here (the test needs one): "
                        f"{result.stderr.strip() or result.returncode}")
        mounted.append(folder)
        return folder

    yield mount
    for folder in mounted:
        subprocess.run(["umount", "-l", str(folder)], capture_output=True)


def test_a_disk_that_fills_stops_the_writer_with_one_line_and_loses_nothing_flushed(
        tmp_path, monkeypatch):
    room = 30_000
    monkeypatch.setattr(writer_module, "open", lambda path, mode: io.BufferedWriter(
        _DiskWithRoom(path, mode.replace("b", ""), room)), raising=False)
    path = tmp_path / "run.mcap"
    writer = BagWriter(path, chunk_size=2048, flush_interval=0.0, compression="none")
    writer.add_topic("/y", "std_msgs/msg/Float64")
    sent = []
    with pytest.raises(RecordingStopped) as stopped:
        for k in range(100_000):
            data = b"\x00\x01\x00\x00" + k.to_bytes(8, "little")
            writer.write("/y", k * 100_000_000, data)
            sent.append((k, data))
    line = str(stopped.value)
    kept = stopped.value.messages
    assert 0 < kept <= len(sent) and "\n" not in line
    assert line.startswith(f"{STOPPED}{FULL}; {path} is cut after {kept} messages up to t = "
                           f"{(kept - 1) / 10:.3f} s")
    assert f"recover them with `esc_ros salvage {path} -o " in line
    # stopped for good: the next write says the same, closing adds nothing and raises nothing
    with pytest.raises(RecordingStopped, match="cut after"):
        writer.write("/y", 0, sent[0][1])
    writer.close()
    assert path.stat().st_size == room
    fixed = tmp_path / "fixed.mcap"
    result = salvage(path, fixed)
    recovered = _messages(fixed)["/y"]
    assert result.messages >= kept
    assert recovered == sent[:len(recovered)]  # the same bytes, in order, none missing


def test_an_error_that_is_not_the_disk_is_not_called_a_full_disk(tmp_path, monkeypatch):
    class Refusing(io.FileIO):
        def write(self, data) -> int:
            raise OSError(errno.EBADF, os.strerror(errno.EBADF))

    monkeypatch.setattr(writer_module, "open", lambda path, mode: io.BufferedWriter(
        Refusing(path, mode.replace("b", ""))), raising=False)
    with pytest.raises(OSError) as raised:
        writer = BagWriter(tmp_path / "run.mcap", flush_interval=0.0)
        writer.add_topic("/y", "std_msgs/msg/Float64")
        writer.write("/y", 0, b"\x00\x01\x00\x00" + bytes(8))
    assert not isinstance(raised.value, RecordingStopped)


def test_simulate_into_a_full_disk_says_so_in_one_line_and_exits_3(tmp_path, small_disk):
    disk = small_disk(64)
    out = disk / "sim.mcap"
    result = subprocess.run([sys.executable, "-m", "esc_ros.cli", "simulate", "--example", "1",
                             "--out", str(out), "--min-free-space", "0"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 3, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    assert lines[0].startswith(f"esc_ros simulate: error: {STOPPED}{FULL}; {out} is cut")
    # the suggested salvage writes where there is room: not on the full disk
    suggested = re.search(r"`esc_ros salvage (\S+) -o (\S+)`", lines[0])
    assert suggested and suggested.group(1) == str(out), lines[0]
    fixed = Path(suggested.group(2))
    assert fixed.parent.stat().st_dev != disk.stat().st_dev, lines[0]
    try:
        assert subprocess.run([sys.executable, "-m", "esc_ros.cli", "salvage", str(out), "-o",
                               str(fixed)], capture_output=True, timeout=120).returncode == 0
        _every_sequence_from_zero(_messages(fixed))
    finally:
        fixed.unlink(missing_ok=True)


def test_simulate_refuses_to_start_below_min_free_space(tmp_path, small_disk):
    disk = small_disk(64)
    result = subprocess.run([sys.executable, "-m", "esc_ros.cli", "simulate", "--example", "1",
                             "--out", str(disk / "sim.mcap")],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert "below min_free_space = 67108864" in result.stderr
    assert not (disk / "sim.mcap").exists()


def test_a_recorder_below_min_free_space_finishes_its_file_and_the_loop_goes_on(
        tmp_path, ros_env, small_disk):
    """The recorder stops cleanly (exit 3, one ERROR line, a complete file); the lockstep
    plant still gets every theta to its end, so the controller answered every y."""
    disk = small_disk(1024)
    out = disk / "run.mcap"
    free = os.statvfs(disk).f_bavail * os.statvfs(disk).f_frsize
    limit = free - 150 * 1024  # stops after about 150 KiB
    error = _run_until_the_disk_stops_the_recorder(
        tmp_path, ros_env, out, ("-p", f"min_free_space:={limit}", "-p", "flush_interval:=0.05"))
    assert f"{STOPPED}" in error and f"below min_free_space = {limit}" in error
    assert f"{out} is complete with " in error
    stated = int(error.split(" is complete with ")[1].split()[0])
    run = read_run(out)  # finished: readable as it is, no salvage
    assert sum(run.counts.values()) >= stated > 0
    _every_sequence_from_zero(_messages(out))


def test_demo_into_a_full_disk_says_so_in_one_line_and_the_file_salvages(tmp_path, ros_env,
                                                                        small_disk):
    disk = small_disk(128)
    out = disk / "demo.mcap"
    result = subprocess.run([sys.executable, "-m", "esc_ros.cli", "demo", "--example", "1",
                             "--out", str(out), "--min-free-space", "0", "--duration", "2000"],
                            capture_output=True, text=True, timeout=300, env=ros_env)
    assert result.returncode == 3, result.stdout + result.stderr
    assert "Traceback" not in result.stderr
    errors = result.stderr.strip().splitlines()
    assert len(errors) == 1, result.stderr
    assert errors[0].startswith(f"esc_ros demo: error: {STOPPED}{FULL}; {out} is cut after")
    assert f"esc_ros salvage {out} -o " in errors[0]
    stated = int(errors[0].split(" is cut after ")[1].split()[0])
    fixed = tmp_path / "fixed.mcap"
    assert salvage(out, fixed).messages >= stated
    _every_sequence_from_zero(_messages(fixed))


def test_the_recorder_refuses_a_negative_min_free_space(tmp_path, ros_env):
    recorder = NodeProcess("recorder", ["-p", f"output:={tmp_path / 'r.mcap'}",
                                        "-p", "min_free_space:=-1"], ros_env,
                           tmp_path / "r.log")
    assert recorder.wait(60) == 2
    assert "min_free_space" in recorder.output() and ">= 0" in recorder.output()


def test_a_full_disk_ends_the_tunes_recording_not_the_tune(tmp_path, ros_env, small_disk):
    """The tune's record:= file on a disk that fills during the experiment: one ERROR line
    (the file salvageable, the tune going on), and the tune still ends with its file."""
    from test_tune_live import _plant_file, _tune_args

    experiment = small_disk(8) / "exp.mcap"
    tuned = tmp_path / "tuned.yaml"
    plant = NodeProcess("plant", ["--params-file", str(_plant_file(tmp_path, "valve"))],
                        ros_env, tmp_path / "plant.log")
    tune = NodeProcess("tune", _tune_args("valve", tuned, "-p", f"record:={experiment}",
                                          "-p", "use_sim_time:=true"),
                       ros_env, tmp_path / "tune.log")
    try:
        assert tune.wait(240) == 0, tune.output()
    finally:
        tune.stop()
        plant.stop()
    log = tune.output()
    error = _the_one_error(log)
    assert f"{STOPPED}{FULL}" in error and error.endswith("; the tune goes on")
    assert f"esc_ros salvage {experiment} -o " in error
    assert "tuned: theta at" in log and tuned.exists()
    stated = int(error.split(" is cut after ")[1].split()[0])
    fixed = tmp_path / "fixed.mcap"
    assert salvage(experiment, fixed).messages >= stated
    _every_sequence_from_zero(_messages(fixed))


def test_a_split_recorder_with_no_room_for_its_next_file_ends_with_its_files_whole(
        tmp_path, ros_env, small_disk):
    """Split by duration on a filling disk, checked only where a file ends (the flush
    interval is longer than the run): at the split with too little room the recorder stops
    with one ERROR line and exit 3, every file so far is whole and in metadata.yaml, and the
    loop runs to its end."""
    disk = small_disk(1024)
    folder = disk / "run"
    free = os.statvfs(disk).f_bavail * os.statvfs(disk).f_frsize
    limit = free - 400 * 1024  # room for a few files of 50 s (about 90 KiB each)
    error = _run_until_the_disk_stops_the_recorder(
        tmp_path, ros_env, folder, ("-p", f"min_free_space:={limit}",
                                    "-p", "flush_interval:=1000.0",
                                    "-p", "max_file_duration:=50.0"))
    assert f"below min_free_space = {limit}" in error
    run = read_run(folder)  # the files so far, read through the index as one run
    assert run.join_problems == [] and len(run.files) >= 2
    stated = int(error.split(" is complete with ")[1].split()[0])
    last = read_run(run.files[-1])
    assert sum(last.counts.values()) == stated
    assert f"{run.files[-1]} is complete with " in error
    assert f"no room for run_{len(run.files)}.mcap: " in error
    for path in run.files:
        _every_sequence_from_zero({topic: [(s - entries[0][0], d) for s, d in entries]
                                   for topic, entries in _messages(path).items()})
