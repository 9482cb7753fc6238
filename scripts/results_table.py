"""The README's Section 4 results table, built from the reference recordings in bags/.

Each row is ``esc_ros verify`` of one bag (a live lockstep run). Prints the markdown table;
with ``--update README.md`` rewrites the table between the README's results markers.
"""

from __future__ import annotations

import sys
from pathlib import Path

from readme import script_main

from esc_ros.analysis.verify import VerifyOptions, build_report
from esc_ros.recording.reader import read_run

BAGS = Path(__file__).resolve().parents[1] / "bags"
PAPER_CLAIMS = {
    "example1_scheme1": "within 0.035 %, settled from ~3000 s",
    "example1_scheme2": "within 0.035 %, settled from ~2000 s",
    "example1_tan": "global max from ~5000 s; theta_hat swings ~0.2",
    "example2_scheme1": "global max from ~6000 s",
    "example2_scheme2": "global max from ~6000 s",
    "example2_tan": "global max from ~10000 s; theta swings ~1",
}


def _time(value: float | None) -> str:
    return "never" if value is None else f"{value:.0f} s"


def row(path: Path) -> str:
    report = build_report(read_run(path), VerifyOptions())
    final, swing = report["final"], report["peak_to_peak"]
    return (
        f"| `{path.name}` | {final['t']:.0f} s | {final['theta_hat']:.5f} | "
        f"{100 * final['error']:.4f} % | {_time(report['settle_time']['1%'])} | "
        f"{_time(report['settle_time_mean']['1%'])} | {final['amplitude']:.2e} | "
        f"{swing['theta']:.2e} | {swing['theta_hat']:.2e} | "
        f"{'yes' if report['global_max_reached'] else 'no'} | {PAPER_CLAIMS.get(path.stem, '')} |"
    )


def table(bags: list[Path]) -> str:
    return "\n".join([
        "| bag | T | final theta_hat | error | within 1 % from | period mean within 1 % from "
        "| a(T) | p-p theta, last 1000 s | p-p theta_hat | global max | paper says |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
        *(row(path) for path in bags),
    ])


def main() -> int:
    return script_main(__doc__, "results", lambda: table(sorted(BAGS.glob("*.mcap"))))


if __name__ == "__main__":
    sys.exit(main())
