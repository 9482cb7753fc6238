"""Soak (``make soak``, not in ``make test`` or ``make bench``): a day of the Example-1 plant at
100 Hz in lockstep, the controller and the plant in one process (``esc_ros pair``) and the
recorder splitting its recording into files of one hour of simulated time.

8.64 M steps. Prints the peak resident memory of each process after the first simulated hour
and at the end (flat: nothing grows with the run's length), the files and bytes written, the
messages lost (steps against the /y messages the files hold, plus the recorder's count of
publication sequence numbers missing), how often the plant held a step for a recorder that
had fallen behind, and the wall time. ``--hours H`` runs a shorter soak.
Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # DDS stays on this machine

from esc_ros.launcher.processes import (  # noqa: E402
    NodeProcess,
    end_lockstep_session,
    local_ros_environment,
    start_lockstep_session,
)
from esc_ros.params import shipped_params_file  # noqa: E402
from esc_ros.recording.metadata import METADATA_NAME  # noqa: E402

DT = 0.01  # 100 Hz
HOUR = 3600.0


def _memory_kib(process: NodeProcess) -> tuple[int, int]:
    """(resident, peak resident) KiB of a running process, from /proc."""
    fields = {}
    for line in Path(f"/proc/{process.pid}/status").read_text().splitlines():
        name, _, value = line.partition(":")
        fields[name] = value.split()[0] if value.split() else "0"
    return int(fields.get("VmRSS", 0)), int(fields.get("VmHWM", 0))


def _simulated(plant: NodeProcess) -> float:
    """The plant's latest progress line's simulated time (s)."""
    lines = [line for line in plant.output().splitlines() if "progress: t = " in line]
    return float(lines[-1].split("progress: t = ")[1].split()[0]) if lines else 0.0


def _lost(folder: Path, steps: int) -> tuple[int, int, int]:
    """(files, bytes, messages lost): steps without their /y in the files, plus what the
    recorder counted missing by publication sequence number."""
    index = yaml.safe_load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    files = [folder / name for name in index["relative_file_paths"]]
    y = next(t["message_count"] for t in index["topics_with_message_count"]
             if t["topic_metadata"]["name"] == "/y")
    from mcap.reader import make_reader

    with open(files[-1], "rb") as stream:
        records = [r for r in make_reader(stream).iter_metadata() if r.name == METADATA_NAME]
    recorder = json.loads(records[-1].metadata.get("recorder", "{}")) if records else {}
    missing = sum(recorder.get("missing", {}).values())
    return len(files), sum(file.stat().st_size for file in files), steps - y + missing


def soak(hours: float) -> list[tuple[str, str]]:
    duration = hours * HOUR
    steps = round(duration / DT) + 1
    env = local_ros_environment()
    work = Path(tempfile.mkdtemp(prefix="esc_ros_soak_"))
    folder = work / "soak"
    started = time.monotonic()
    processes = start_lockstep_session(
        shipped_params_file(1, "scheme2"), work / "soak.mcap", env, work / "logs", duration,
        plant_args=("-p", f"dt:={DT}", "-p", "progress_interval:=2.0"),
        recorder_args=("-p", f"max_file_duration:={HOUR}"), paired=True)
    recorder, pair, _ = processes
    memory = {}
    try:
        mark = min(HOUR, duration / 2)
        while pair.wait(5.0) is None:
            if "first" not in memory and _simulated(pair) >= mark:
                memory["first"] = {"pair": _memory_kib(pair), "recorder": _memory_kib(recorder)}
                print(f"  at {mark:.0f} s simulated: {memory['first']}", flush=True)
            memory["last"] = {"pair": _memory_kib(pair), "recorder": _memory_kib(recorder)}
        end_lockstep_session(processes)
    finally:
        for process in processes:
            process.stop()
    wall = time.monotonic() - started
    files, size, lost = _lost(folder, steps)
    rows = [("steps", f"{steps} ({hours:g} h at 100 Hz), {wall:.0f} s wall, "
                      f"{steps / wall:.0f} steps/s")]
    for name in ("pair", "recorder"):
        first, last = memory.get("first", {}).get(name), memory["last"][name]
        rows.append((f"{name} peak RSS", f"{first[1] if first else '-'} KiB at {mark:.0f} s, "
                                         f"{last[1]} KiB at the end"))
    done = [line for line in pair.output().splitlines() if "] [plant]: done: " in line]
    waited = done[-1].split(" step(s) waited for the recorder")[0].rsplit(", ", 1)[-1] \
        if done and "waited for the recorder" in done[-1] else "0"
    rows += [("files", f"{files} files, {size / 2**20:.1f} MiB in {folder}"),
             ("messages lost", str(lost)),
             ("steps the plant held for the recorder", waited)]
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, default=24.0, help="simulated hours (24)")
    args = parser.parse_args()
    for name, figure in soak(args.hours):
        print(f"{name}: {figure}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
