"""docs/noisy-plants.md's table and the shift-scenario figure.

Example-1 (Section 4's plant and gains) with seeded measurement noise of standard deviation
0.05 (0.5 % of J* = 10.41), 40 000 s at dt = 0.1 s, offline; each scenario once with the
paper's law and once with settle / seek again. The errors are against theta*(t), the paper's
0.87577 moved by the plant's own shift or drift. Prints the markdown table; ``--update
docs/noisy-plants.md`` rewrites it between the page's ``noisy`` markers and redraws
``docs/reseek_shift.png`` from ``esc_ros/config/example1_scheme2_reseek.yaml``.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from readme import script_main

from esc_ros.core import EscConfig, make_controller
from esc_ros.offline.loop import run, step_times
from esc_ros.params import node_params, shipped_params_file
from plant_sim.config import PlantConfig

ROOT = Path(__file__).resolve().parents[1]
NOISE = {"noise_std": 0.05, "seed": 3}
SETTLE = {"settle_amplitude": 0.02, "reseek_drop": 0.05}
PROBE = {"probe_interval": 1000.0, "probe_amplitude": 0.05}
DRIFT_ROW = {**SETTLE, **PROBE, "reseek_amplitude": 0.2}
TRACK = {**DRIFT_ROW, "probe_tracking": True}
SCENARIOS = [
    ("noise only", {}, [("scheme2", "paper's law", {}), ("scheme2", "settle", SETTLE),
                        ("scheme1", "paper's law", {}), ("scheme1", "settle", SETTLE),
                        ("scheme2", "drift row's settings + probe_tracking", TRACK)]),
    ("optimum +0.3 at 20 000 s", {"shift_at": 20000.0, "shift": 0.3},
     [("scheme2", "paper's law", {}), ("scheme2", "settle + reseek_drop", SETTLE),
      ("scheme2", "drift row's settings + probe_tracking", TRACK)]),
    ("optimum +0.3 and y +0.5 at 20 000 s",
     {"shift_at": 20000.0, "shift": 0.3, "shift_offset": 0.5},
     [("scheme2", "settle + reseek_drop", SETTLE),
      ("scheme2", "settle + reseek_drop + probes", {**SETTLE, **PROBE})]),
    ("optimum drifts 1e-5/s from 5 000 s", {"drift_rate": 1e-5, "drift_start": 5000.0},
     [("scheme2", "paper's law", {}),
      ("scheme2", "settle + reseek_drop + probes, reseek_amplitude 0.2", DRIFT_ROW),
      ("scheme2", "the same + probe_tracking", TRACK)]),
    ("optimum drifts 1e-4/s from 5 000 s", {"drift_rate": 1e-4, "drift_start": 5000.0},
     [("scheme2", "settle + reseek_drop + probes, reseek_amplitude 0.2", DRIFT_ROW),
      ("scheme2", "the same + probe_tracking", TRACK)]),
]


def scenario_row(scenario: str, change: dict, scheme: str, law: str, extra: dict) -> str:
    path = shipped_params_file(1, scheme)
    config = EscConfig.from_params({**node_params(path, "controller"), **extra})
    plant_config = PlantConfig.from_params({**node_params(path, "plant"), **NOISE, **change})
    rows = []
    run(make_controller(config), plant_config.build(), step_times(0.1, 40000.0),
        lambda s: rows.append((s.t_ns / 1e9, s.signals.theta_hat, s.signals.phase,
                               s.signals.theta)))
    t = np.array([r[0] for r in rows])
    theta_hat = np.array([r[1] for r in rows])
    seeking = np.array([r[2] == "seeking" for r in rows])
    # theta*(t) = the map's maximizer (found once: it takes the roots of J') moved by the
    # plant's change
    objective = plant_config.objective()
    star, change = objective.global_maximizer(), plant_config.change()
    moved = np.array([change.optimum_shift(x) for x in t])
    target = star + moved
    error = np.abs(theta_hat - target) / np.abs(target)
    # what the loop gives up against sitting at theta*(t), on the static map: the search,
    # the probes and the error of theta_hat together (the plant's lag and the map's rise of
    # y, the same for any theta, left out)
    later = t > 5000.0
    theta = np.array([r[3] for r in rows])[later]
    loss = objective(star) - objective(theta - moved[later])
    starts = t[1:][np.diff(seeking.astype(int)) > 0]

    def at(time: float) -> str:
        return f"{100 * error[np.searchsorted(t, time)]:.2f} %"

    searches = f"{len(starts)}" + (f" (first at {starts[0]:.0f} s)" if len(starts) else "")
    settled = t[~seeking]
    return (f"| {scenario} | {scheme}, {law} | {at(10000.0)} | {at(19999.0)} | {at(30000.0)} | "
            f"{at(40000.0)} | {100 * error[later].mean():.2f} % | "
            f"{100 * loss.mean() / objective(star):.3f} % | "
            f"{f'{settled[0]:.0f} s' if len(settled) else 'never'} | {searches} |")


def table() -> str:
    lines = ["| plant | controller | error at 10 000 s | 19 999 s | 30 000 s | 40 000 s | "
             "mean error after 5 000 s | y lost after 5 000 s (of J*) | first settled | "
             "new searches |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for scenario, change, controllers in SCENARIOS:
        for scheme, law, extra in controllers:
            lines.append(scenario_row(scenario, change, scheme, law, extra))
    return "\n".join(lines)


def figure(output: Path) -> None:
    """``esc_ros simulate`` of the shipped shift scenario, then ``esc_ros plot``."""
    params = shipped_params_file(1, "scheme2").with_name("example1_scheme2_reseek.yaml")
    with tempfile.TemporaryDirectory() as folder:
        recording = Path(folder) / "reseek.mcap"
        for command in (["simulate", "--params", str(params), "--out", str(recording)],
                        ["plot", str(recording), "-o", str(output)]):
            subprocess.run([sys.executable, "-m", "esc_ros.cli", *command], check=True)


def main() -> int:
    return script_main(__doc__, "noisy", table,
                       after_update=lambda: figure(ROOT / "docs" / "reseek_shift.png"))


if __name__ == "__main__":
    sys.exit(main())
