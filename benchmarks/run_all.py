"""Every benchmark of the project in one run (``make bench``), written to benchmarks/REPORT.md.

Each figure comes with its ratio to the baseline measured in the same run (a scalar-Python
loop for the core, a raw rclpy ping-pong for the nodes) and the goal it is held against.
Prints figures; asserts nothing.
"""

from __future__ import annotations

import datetime
import os
import platform
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # DDS stays on this machine

import bench_batch  # noqa: E402
import bench_core  # noqa: E402
import bench_nodes  # noqa: E402
import bench_tune  # noqa: E402


def main() -> int:
    sections = [("Core (ROS-free)", bench_core.collect),
                ("Batch and sweeps (ROS-free)", bench_batch.collect),
                ("Nodes over DDS", bench_nodes.collect),
                ("Tuning: esc_ros tune against cernml-extremum-seeking", bench_tune.collect)]
    lines = ["# Benchmark report", "",
             f"`make bench` on {platform.node()} ({os.cpu_count()} cores, Python "
             f"{platform.python_version()}), {datetime.datetime.now():%Y-%m-%d %H:%M}.", ""]
    for title, collect in sections:
        print(f"== {title}", flush=True)
        lines += [f"## {title}", "", "| what | figure | vs baseline | goal |", "|---|---|---|---|"]
        for row in collect():
            print("  " + " | ".join(row), flush=True)
            lines.append("| " + " | ".join(row) + " |")
        lines.append("")
    (HERE / "REPORT.md").write_text("\n".join(lines))
    print(f"wrote {HERE / 'REPORT.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
