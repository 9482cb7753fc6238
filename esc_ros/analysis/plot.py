"""``esc_ros plot``: the paper's figure panels (Figs. 3-8) from one or more recorded runs.

Panels: the output y, the amplitude a, theta_hat, theta, the error of scheme-1's gradient
magnitude estimate (where the objective, hence the true |J'(theta_hat)|, is known) and the
control input u. theta* and the local extrema of J are drawn as dashed lines.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display on a robot or a CI machine
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from esc_ros.recording.reader import Run  # noqa: E402
from plant_sim.config import PlantConfig  # noqa: E402

PANELS = [
    ("/y", "output y"),
    ("/controller/amplitude", "amplitude a"),
    ("/controller/theta_hat", "estimate theta_hat"),
    ("/theta", "reference theta"),
    ("gradient_error", "|J'(theta_hat)| - estimate"),
    ("/plant/u", "control input u"),
]


def _objective(run: Run):
    plant = run.metadata.get("plant")
    if isinstance(plant, dict):
        try:
            return PlantConfig.from_params(plant).objective()
        except (TypeError, ValueError):
            return None
    return None


def _label(run: Run) -> str:
    scheme = run.metadata.get("controller", {}).get("scheme")
    return f"{scheme} ({run.path.name})" if scheme else run.path.name


def _gradient_error(run: Run, objective):
    if objective is None or "/controller/gradient_estimate" not in run.series:
        return None
    estimate = run.series["/controller/gradient_estimate"]
    theta_hat = run.series["/controller/theta_hat"]
    n = min(len(estimate.values), len(theta_hat.values))
    true = np.abs([objective.derivative(x) for x in theta_hat.values[:n]])
    return estimate.t[:n], true - estimate.values[:n]


def plot_runs(runs: list[Run], output: Path, max_points: int = 20000) -> list[str]:
    """Write the figure; returns the panels that had data."""
    shown = []
    fig, axes = plt.subplots(3, 2, figsize=(13, 10), sharex=True)
    for ax, (key, title) in zip(axes.ravel(), PANELS, strict=True):
        has_data = False
        for run in runs:
            objective = _objective(run)
            if key == "gradient_error":
                series = _gradient_error(run, objective)
            elif key in run.series:
                series = (run.series[key].t, run.series[key].values)
            else:
                series = None
            if series is None:
                continue
            t, values = series
            step = max(1, len(t) // max_points)
            ax.plot(t[::step], values[::step], linewidth=0.8, label=_label(run))
            has_data = True
            if key in ("/controller/theta_hat", "/theta") and objective is not None:
                _mark_extrema(ax, objective)
        ax.set_title(title if has_data else f"{title}: not recorded")
        ax.grid(True, alpha=0.3)
        if has_data:
            shown.append(key)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    axes[0, 0].legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(output, dpi=110)
    plt.close(fig)
    return shown


def _mark_extrema(ax, objective) -> None:
    theta_star = objective.global_maximizer()
    for x, kind in objective.stationary_points():
        is_global = abs(x - theta_star) < 1e-9
        ax.axhline(x, linestyle="--", linewidth=0.8,
                   color="green" if is_global else "grey",
                   label=None if not is_global else "theta*")
        ax.annotate(("theta* " if is_global else f"local {kind[:3]} ") + f"{x:.5g}",
                    (0.99, x), xycoords=("axes fraction", "data"), ha="right", va="bottom",
                    fontsize=7, color="green" if is_global else "grey")
