"""``esc_ros plot``: the paper's figure panels (Figs. 3-8) from one or more recorded runs.

Panels: the output y, the amplitude a, theta_hat, theta, then the gradient measure that drives
the amplitude's decay: for scheme-1 the error of its gradient magnitude estimate (where the
objective, hence the true |J'(theta_hat)|, is known; else the estimate itself), for the other
schemes |xi|; and the control input u when the plant recorded it. Only panels some run can
fill are drawn. theta* and the local extrema of J are drawn as dashed lines. A wall-clock
recording is drawn from its first y (t = 0), its start named in the title. When the run
has phase changes (settle, seek again, probes), the seeking periods of the first run are
shaded in every panel (and probe tracking's windows, in green), and a moving theta* is drawn
as it moves.

A run with several axes gets one panel row per axis (theta_i and theta_hat_i, theta*_i
dashed), then y and the amplitudes; with two axes also the path of (theta_1, theta_2) over the
contours of J, when the run's metadata names its map.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display on a robot or a CI machine
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from esc_ros.analysis.metrics import start_time_text  # noqa: E402
from esc_ros.analysis.verify import recorded_plant  # noqa: E402
from esc_ros.core.supervisor import SEEKING, TRACKING  # noqa: E402
from esc_ros.recording.reader import Run  # noqa: E402
from esc_ros.topics import PHASE  # noqa: E402
from plant_sim.config import PlantConfig  # noqa: E402

PANELS = [  # in drawing order; only those some run fills are drawn
    ("/y", "output y"),
    ("/controller/amplitude", "amplitude a"),
    ("/controller/theta_hat", "estimate theta_hat"),
    ("/theta", "reference theta"),
    ("gradient_error", "|J'(theta_hat)| - estimate (scheme-1)"),
    ("gradient_estimate", "|J'| estimate (scheme-1)"),
    ("xi_magnitude", "|xi| (scheme-2's gradient measure)"),
    ("/plant/u", "control input u"),
]
GRADIENT_ESTIMATE = "/controller/gradient_estimate"


def _objective(run: Run):
    plant = recorded_plant(run)
    return plant.objective() if plant is not None else None


def seeking_periods(run: Run) -> list[tuple[float, float]]:
    """(start, end) in s of every seeking period after the first settle; [] without one."""
    events = run.events.get(PHASE, [])
    if not any(phase != SEEKING for _, phase in events):
        return []
    return phase_periods(run, SEEKING)


def phase_periods(run: Run, name: str) -> list[tuple[float, float]]:
    """(start, end) in s of every period in phase ``name``."""
    events = run.events.get(PHASE, [])
    end_t = max(series.t[-1] for series in run.series.values()) if run.series else 0.0
    periods, start = [], None
    for t_ns, phase in events:
        if phase == name and start is None:
            start = t_ns / 1e9
        elif phase != name and start is not None:
            periods.append((start, t_ns / 1e9))
            start = None
    if start is not None:
        periods.append((start, end_t))
    return periods


def _label(run: Run) -> str:
    scheme = run.metadata.get("controller", {}).get("scheme")
    return f"{scheme} ({run.path.name})" if scheme else run.path.name


def _is_scheme1(run: Run) -> bool:
    scheme = run.metadata.get("controller", {}).get("scheme")
    if scheme is not None:
        return scheme == "scheme1"
    estimate = run.series.get(GRADIENT_ESTIMATE)  # NaN throughout for the other schemes
    return estimate is not None and bool(np.isfinite(estimate.values).any())


def _panel_series(run: Run, key: str, objective):
    """(t, values) of a panel for one run, or None when the run cannot fill it."""
    if key in ("gradient_error", "gradient_estimate"):
        if not _is_scheme1(run) or GRADIENT_ESTIMATE not in run.series or \
                (objective is None) == (key == "gradient_error"):
            return None
        estimate = run.series[GRADIENT_ESTIMATE]
        if key == "gradient_estimate":
            return estimate.t, estimate.values
        theta_hat = run.series["/controller/theta_hat"]
        n = min(len(estimate.values), len(theta_hat.values))
        true = np.abs([objective.derivative(x) for x in theta_hat.values[:n]])
        return estimate.t[:n], true - estimate.values[:n]
    if key == "xi_magnitude":
        xi = run.series.get("/controller/xi")
        return None if xi is None or _is_scheme1(run) else (xi.t, np.abs(xi.values))
    series = run.series.get(key)
    return None if series is None else (series.t, series.values)


def plot_runs(runs: list[Run], output: Path, max_points: int = 20000,
              theta_star=None) -> list[str]:
    """Write the figure; returns the panels that had data. ``theta_star`` (a number, or one
    per axis) is drawn where the runs' own plant metadata does not say it."""
    runs = [run.from_first_sample() for run in runs]
    vector = [run for run in runs if run["/controller/theta_hat"].values.ndim == 2]
    if vector:
        if len(runs) > 1:
            raise ValueError("a run with several axes is plotted on its own: give one file")
        return _plot_axes(vector[0], output, max_points, theta_star)
    objectives = [_objective(run) for run in runs]
    filled = [(key, title, [_panel_series(run, key, objective)
                            for run, objective in zip(runs, objectives, strict=True)])
              for key, title in PANELS]
    filled = [panel for panel in filled if any(series is not None for series in panel[2])]
    rows = (len(filled) + 1) // 2
    fig, axes = plt.subplots(rows, 2, figsize=(13, 3.4 * rows), sharex=True, squeeze=False)
    for ax, (key, title, per_run) in zip(axes.ravel(), filled, strict=False):
        _shade_phases(ax, runs[0])
        for run, objective, series in zip(runs, objectives, per_run, strict=True):
            if series is None:
                continue
            t, values = series
            step = max(1, len(t) // max_points)
            ax.plot(t[::step], values[::step], linewidth=0.8, label=_label(run))
            if key in ("/controller/theta_hat", "/theta") and objective is not None:
                _mark_extrema(ax, objective, recorded_plant(run), t)
            elif key in ("/controller/theta_hat", "/theta") and theta_star is not None:
                ax.axhline(float(theta_star), linestyle="--", color="green", linewidth=0.8,
                           label="theta*")
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
    for ax in axes.ravel()[len(filled):]:
        ax.set_visible(False)
    in_last_row = len(filled) - 2 * (rows - 1)
    for column in range(min(2, len(filled))):  # each column's lowest panel: the time axis
        ax = axes[rows - 1 if column < in_last_row else rows - 2, column]
        ax.xaxis.set_tick_params(labelbottom=True)
        ax.set_xlabel("t [s] from the first y" if runs and runs[0].origin_ns else "t [s]")
    axes[0, 0].legend(loc="best", fontsize=8)
    _title_start(fig, runs)
    fig.tight_layout()
    fig.savefig(output, dpi=110)
    plt.close(fig)
    return [key for key, _, _ in filled]


def _shade_phases(ax, run: Run) -> None:
    """The run's seeking (and tracking) periods behind a time panel."""
    for periods, name, colour in ((seeking_periods(run), SEEKING, "orange"),
                                  (phase_periods(run, TRACKING), TRACKING, "green")):
        for index, (start, end) in enumerate(periods):
            ax.axvspan(start, end, color=colour, alpha=0.12, linewidth=0,
                       label=name if index == 0 else None)


def _title_start(fig, runs: list[Run]) -> None:
    starts = [f"{run.path.name} started {start_time_text(run.origin_ns / 1e9)}"
              for run in runs if run.origin_ns]
    if starts:
        fig.suptitle("; ".join(starts), fontsize=9)


def _mark_extrema(ax, objective, plant: PlantConfig | None, t: np.ndarray) -> None:
    theta_star = objective.global_maximizer()
    if plant is not None and plant.change().active:
        moved = np.vectorize(plant.change().optimum_shift, otypes=[float])(t)
        ax.plot(t, theta_star + moved, "--", color="green", linewidth=0.8, label="theta*(t)")
        return
    for x, kind in objective.stationary_points():
        is_global = abs(x - theta_star) < 1e-9
        ax.axhline(x, linestyle="--", linewidth=0.8,
                   color="green" if is_global else "grey",
                   label=None if not is_global else "theta*")
        ax.annotate(("theta* " if is_global else f"local {kind[:3]} ") + f"{x:.5g}",
                    (0.99, x), xycoords=("axes fraction", "data"), ha="right", va="bottom",
                    fontsize=7, color="green" if is_global else "grey")


def _plot_axes(run: Run, output: Path, max_points: int, theta_star=None) -> list[str]:
    """Panels of a run with several axes (see the module docstring)."""
    theta_hat, theta = run["/controller/theta_hat"], run.series.get("/theta")
    axes_count = theta_hat.values.shape[1]
    names = theta_hat.label.split(",") if theta_hat.label and theta_hat.label != "axis" \
        else [f"theta_{i + 1}" for i in range(axes_count)]
    plant = recorded_plant(run)
    star = plant.optimum(float(theta_hat.t[-1])) if plant is not None else \
        None if theta_star is None else np.broadcast_to(np.asarray(theta_star, float),
                                                        (axes_count,))
    contour = axes_count == 2 and plant is not None
    rows = axes_count + 2  # an axis each, then y (linear: 95 % vs 99 % must show), amplitude
    fig = plt.figure(figsize=(13 if contour else 9, 2.4 * rows))
    grid = fig.add_gridspec(rows, 2 if contour else 1)
    step = max(1, len(theta_hat.t) // max_points)
    shown = []
    for i, name in enumerate(names):
        ax = fig.add_subplot(grid[i, 0])
        _shade_phases(ax, run)
        if theta is not None:
            ax.plot(theta.t[::step], theta.values[::step, i], linewidth=0.5, alpha=0.6,
                    label="theta")
        ax.plot(theta_hat.t[::step], theta_hat.values[::step, i], linewidth=0.9,
                label="theta_hat")
        if star is not None:
            ax.axhline(star[i], linestyle="--", color="green", linewidth=0.8, label="theta*")
        ax.set_title(f"axis {name}")
        ax.grid(True, alpha=0.3)
        if i == 0:
            ax.legend(loc="best", fontsize=8)
        shown.append(f"axis {name}")
    for row, (key, title, scale) in enumerate((("/y", "y", "linear"), (
            "/controller/amplitude", "amplitude (largest axis)", "symlog")), axes_count):
        ax = fig.add_subplot(grid[row, 0])
        _shade_phases(ax, run)
        if key in run.series:
            series = run.series[key]
            values = series.values if series.values.ndim == 1 else series.values.max(axis=1)
            ax.plot(series.t[::step], values[::step], linewidth=0.8)
            shown.append(key)
        ax.set_yscale(scale, **({"linthresh": 1e-3} if scale == "symlog" else {}))
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
    ax.set_xlabel("t [s] from the first y" if run.origin_ns else "t [s]")
    if contour:
        ax = fig.add_subplot(grid[:, 1])
        path = theta_hat.values[::step]
        span = np.ptp(np.vstack([path, star]), axis=0).max() * 0.6 + 1e-3
        centre = (path.min(axis=0) + path.max(axis=0)) / 2
        x = np.linspace(centre[0] - span, centre[0] + span, 120)
        y = np.linspace(centre[1] - span, centre[1] + span, 120)
        objective = plant.objective()
        values = np.array([[objective(np.array([a, b])) for a in x] for b in y])
        ax.contour(x, y, values, levels=25, linewidths=0.6, cmap="viridis")
        ax.plot(path[:, 0], path[:, 1], color="black", linewidth=0.9, label="theta_hat")
        ax.plot(*star, "*", color="green", markersize=12, label="theta*")
        ax.set_xlabel(names[0])
        ax.set_ylabel(names[1])
        ax.set_title("path over the contours of J")
        ax.legend(loc="best", fontsize=8)
        shown.append("path")
    _title_start(fig, [run])
    fig.tight_layout()
    fig.savefig(output, dpi=110)
    plt.close(fig)
    return shown
