"""Where the time of a recorded lockstep run goes: each node under py-spy, then the top
functions by own time and by total time, per process.

    python benchmarks/profile_lockstep.py [--duration S] [--top N] [--out FOLDER]

Runs the Example-1 scheme-2 session (recorder, controller, plant, as ``esc_ros demo``) with
every process under ``py-spy record --native``, so time spent in rclpy's and Fast DDS's C++
shows too. Prints figures, asserts nothing; the raw profiles (collapsed stacks) stay in
FOLDER for flame graphs.
"""

from __future__ import annotations

import argparse
import collections
import re
import shutil
import sys
import tempfile
from pathlib import Path

from esc_ros.launcher.processes import NodeProcess, local_ros_environment
from esc_ros.params import shipped_params_file

FRAME = re.compile(r"^(?P<function>.*?) \((?P<where>[^()]*)\)$")


def _frame_name(frame: str) -> str:
    """``function (path:line)`` -> ``function (file)``: lines merged, folders dropped."""
    match = FRAME.match(frame)
    if not match:
        return frame
    where = match["where"].rsplit(":", 1)[0]
    return f"{match['function']} ({Path(where).name})"


def summarize(profile: Path, top: int) -> list[str]:
    """The ``top`` functions by own and by total samples of one collapsed-stack profile."""
    own: collections.Counter[str] = collections.Counter()
    total: collections.Counter[str] = collections.Counter()
    samples = 0
    for line in profile.read_text().splitlines():
        stack, _, count_text = line.rpartition(" ")
        if not stack:
            continue
        count = int(count_text)
        samples += count
        frames = [_frame_name(frame) for frame in stack.split(";")]
        own[frames[-1]] += count
        for frame in set(frames):
            total[frame] += count
    lines = [f"  {samples} samples"]
    for title, counter in (("own", own), ("total", total)):
        lines.append(f"  by {title} time:")
        lines += [f"    {100 * n / samples:5.1f} %  {name}"
                  for name, n in counter.most_common(top)]
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=2000.0, help="simulated seconds")
    parser.add_argument("--top", type=int, default=15)
    parser.add_argument("--out", type=Path, help="folder for the profiles (default: a "
                        "temporary one)")
    args = parser.parse_args()
    spy = shutil.which("py-spy") or str(Path(sys.executable).with_name("py-spy"))
    if not Path(spy).exists():
        print("py-spy is not installed: pip install py-spy", file=sys.stderr)
        return 2
    folder = args.out or Path(tempfile.mkdtemp(prefix="esc_ros_profile_"))
    folder.mkdir(parents=True, exist_ok=True)
    env = local_ros_environment()
    params = shipped_params_file(1, "scheme2")

    def under_spy(node: str) -> list[str]:
        return [spy, "record", "--native", "--rate", "500", "--format", "raw", "--output",
                str(folder / f"{node}.txt"), "--"]

    recorder = NodeProcess("recorder", ["-p", f"output:={folder / 'run.mcap'}", "-p",
                                        "use_sim_time:=true", "-p", "overwrite:=true"],
                           env, folder / "recorder.log", wrapper=under_spy("recorder"))
    controller = NodeProcess("controller", ["--params-file", str(params), "-p",
                                            "use_sim_time:=true"],
                             env, folder / "controller.log", wrapper=under_spy("controller"))
    recorder.wait_for_output("matched /theta\n", "matched /controller/state\n", timeout=120.0)
    plant = NodeProcess("plant", ["--params-file", str(params), "-p",
                                  f"duration:={args.duration}", "-p", "wait_for_subscribers:=2"],
                        env, folder / "plant.log", wrapper=under_spy("plant"))
    plant.wait(3600)
    for process in (controller, recorder):
        process.stop(timeout=60.0)
    print(plant.output().strip().splitlines()[-1])
    for node in ("plant", "controller", "recorder"):
        print(f"{node}:")
        print("\n".join(summarize(folder / f"{node}.txt", args.top)))
    print(f"profiles in {folder}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
