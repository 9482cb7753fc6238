"""Section 4 results as this project measures them: one row per shipped paper configuration.

Runs each configuration offline (the same code as the nodes), prints a markdown table, and with
``--update README.md`` rewrites the table between the README's results markers.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

import numpy as np

from esc_ros.core import EscConfig, make_controller
from esc_ros.params import node_params, shipped_params_file
from esc_ros.simulation import run, step_times
from plant_sim.config import PlantConfig

BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"
PAPER_CLAIMS = {
    (1, "scheme1"): "within 0.035 %, settled from ~3000 s",
    (1, "scheme2"): "within 0.035 %, settled from ~2000 s",
    (1, "tan"): "global max from ~5000 s; theta_hat swings ~0.2",
    (1, "classical"): "(not run in the paper)",
    (2, "scheme1"): "global max from ~6000 s",
    (2, "scheme2"): "global max from ~6000 s",
    (2, "tan"): "global max from ~10000 s; theta swings ~1",
    (2, "classical"): "(not run in the paper)",
}


def settle_time(t: np.ndarray, values: np.ndarray, target: float, band: float) -> float | None:
    outside = np.nonzero(np.abs(values - target) > band * abs(target))[0]
    if len(outside) == 0:
        return float(t[0])
    return None if outside[-1] == len(t) - 1 else float(t[outside[-1] + 1])


def measure(example: int, scheme: str) -> dict:
    path = shipped_params_file(example, scheme)
    config = EscConfig.from_params(node_params(path, "controller"))
    plant_config = PlantConfig.from_params(node_params(path, "plant"))
    rows = []
    run(make_controller(config), plant_config.build(),
        step_times(plant_config.dt, plant_config.duration),
        lambda s: rows.append((s.t_ns / 1e9, s.signals.theta_hat, s.signals.theta,
                               s.signals.amplitude)))
    t, theta_hat, theta, amplitude = np.array(rows).T
    theta_star = plant_config.objective().global_maximizer()
    period = int(round(2 * np.pi / config.omega / plant_config.dt))
    mean = np.convolve(theta_hat, np.ones(period) / period, mode="valid")
    last = t >= t[-1] - 1000.0
    return {
        "run": f"Example-{example} {scheme}",
        "T": t[-1],
        "theta_hat": theta_hat[-1],
        "error": abs(theta_hat[-1] - theta_star) / abs(theta_star),
        "settle": settle_time(t, theta_hat, theta_star, 0.01),
        "settle_mean": settle_time(t[period - 1:], mean, theta_star, 0.01),
        "amplitude": amplitude[-1],
        "swing": np.ptp(theta[last]),
        "paper": PAPER_CLAIMS[(example, scheme)],
    }


def _time(value: float | None) -> str:
    return "never" if value is None else f"{value:.0f} s"


def table(rows: list[dict]) -> str:
    lines = [
        "| run | T | final theta_hat | error | within 1 % from | mean within 1 % from | "
        "a(T) | p-p theta, last 1000 s | paper says |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['run']} | {r['T']:.0f} s | {r['theta_hat']:.5f} | {100 * r['error']:.4f} % | "
            f"{_time(r['settle'])} | {_time(r['settle_mean'])} | {r['amplitude']:.2e} | "
            f"{r['swing']:.2e} | {r['paper']} |"
        )
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--update", type=Path, help="README whose results table to rewrite")
    args = parser.parse_args()
    rows = [measure(example, scheme) for example in (1, 2)
            for scheme in ("scheme1", "scheme2", "tan", "classical")]
    text = table(rows)
    print(text)
    if args.update:
        readme = args.update.read_text()
        if BEGIN not in readme or END not in readme:
            print(f"{args.update}: no {BEGIN} ... {END} markers", file=sys.stderr)
            return 2
        pattern = re.compile(re.escape(BEGIN) + ".*?" + re.escape(END), re.S)
        args.update.write_text(pattern.sub(f"{BEGIN}\n{text}\n{END}", readme))
    return 0


if __name__ == "__main__":
    sys.exit(main())
