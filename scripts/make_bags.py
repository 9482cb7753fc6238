"""Record the reference runs in bags/: live lockstep runs over DDS of the shipped configs.

Each bag is the shipped Section 4 configuration run as three processes (recorder, controller,
lockstep plant) at a control step of 1 s instead of 0.1 s, which keeps all bags under 20 MB
while the verify numbers stay within the paper's claims (the exact discretization makes the
result nearly independent of dt). Writes bags/README.md with how each one was made.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from esc_ros.launcher.processes import (
    end_lockstep_session,
    local_ros_environment,
    start_lockstep_session,
)
from esc_ros.params import node_params, shipped_params_file
from plant_sim.config import PlantConfig

BAGS = Path(__file__).resolve().parents[1] / "bags"
RUNS = [(1, "scheme1"), (1, "scheme2"), (1, "tan"), (2, "scheme1"), (2, "scheme2"), (2, "tan")]
DT = 1.0


def record(example: int, scheme: str, env: dict[str, str], logs: Path) -> Path:
    params = shipped_params_file(example, scheme)
    duration = PlantConfig.from_params(node_params(params, "plant")).duration
    out = BAGS / f"example{example}_{scheme}.mcap"
    processes = start_lockstep_session(
        params, out, env, logs / out.stem, duration, plant_args=("-p", f"dt:={DT}"),
        recorder_args=("-p", "chunk_size:=1048576", "-p", "overwrite:=true"))
    recorder, controller, plant = processes
    try:
        if plant.wait(1800) != 0:
            raise RuntimeError(plant.output())
        end_lockstep_session(processes)
    finally:
        for process in processes:
            process.stop()
    return out


def main() -> int:
    env = local_ros_environment()
    lines = ["# Reference recordings", "",
             "Live lockstep runs over DDS (recorder, controller, plant as separate processes),",
             "made by `python scripts/make_bags.py`; `test/test_recordings.py` verifies and",
             "replays every one against its `.verify.yaml`, and `scripts/results_table.py`",
             "builds the README's results table from them.", "",
             "Checked with three independent readers by `test/test_interop.py` (every channel",
             "decodes, counts equal the summary statistics, values agree across readers):",
             "rosbags, mcap_ros2, and Foxglove's TypeScript stack (`@mcap/core`,",
             "`@foxglove/rosmsg` with `ros2: true`, `@foxglove/rosmsg2-serialization`; versions",
             "pinned in `test/interop/package-lock.json`). Compared with what Jazzy's",
             "rosbag2_storage_mcap writes for the same types: the `ros2msg` schema text (each",
             "dependency under the name its field type is written with, depth first, sorted),",
             "channel metadata `offered_qos_profiles` (the same YAML keys in the same order, from",
             "the publishers' offered QoS) and `topic_type_hash` (RIHS01), and the `rosbag2`",
             "metadata record with `serialized_metadata` (bag metadata version 9). Our run",
             "configuration is a second metadata record, `esc_ros`, in standard JSON (non-finite",
             "numbers as the strings \"inf\", \"-inf\", \"nan\").", ""]
    with tempfile.TemporaryDirectory() as folder:
        for example, scheme in RUNS:
            out = record(example, scheme, env, Path(folder))
            size = out.stat().st_size / 1e6
            print(f"{out.name}: {size:.1f} MB", flush=True)
            lines.append(
                f"* `{out.name}` ({size:.1f} MB): `esc_ros/config/example{example}_{scheme}.yaml`"
                f" with plant `dt:={DT}`, recorder `chunk_size:=1048576`, zstd chunks.")
    (BAGS / "README.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
