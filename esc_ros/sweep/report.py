"""A sweep's summary per point (median and 95th percentile over the seeds) and its figure.

The figure: for two swept parameters a heat map of the median time to 1 % (a cell that never
got there marked "never"), otherwise box plots of the time to 1 % over the seeds, one box
per point (runs that never got there counted above the box).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from esc_ros.files import write_atomically
from esc_ros.sweep.outcome import METRICS, TIMES
from esc_ros.sweep.runner import read_rows
from esc_ros.sweep.spec import Spec

SUMMARIZED = ("error_final", *TIMES, "swing_theta", "swing_y", "loss_y", "first_settled",
              "reseeks")
FIGURE_METRIC = "t_1"


def _numbers(rows: list[dict], metric: str) -> np.ndarray:
    """A metric over rows. An empty cell is NaN, except for a time to a band: a time that
    never came is later than any (inf), so the median and 95th percentile of "never" show as
    inf, not as a good value."""
    numbers = np.array([float(r[metric]) if r[metric] != "" else math.nan for r in rows])
    return np.where(np.isnan(numbers), math.inf, numbers) if metric in TIMES else numbers


def points(spec: Spec, output: Path) -> list[tuple[dict, list[dict]]]:
    """(swept values, rows) per point, in the spec's order."""
    grouped: dict[tuple, tuple[dict, list[dict]]] = {}
    for row in read_rows(output).values():
        values = {name: row[name] for name in spec.swept}
        grouped.setdefault(tuple(values.values()), (values, []))[1].append(row)
    return list(grouped.values())


def write_summary(spec: Spec, output: Path, grouped: list[tuple[dict, list[dict]]]) -> Path:
    """``grouped``: ``points(spec, output)``."""
    path = output.with_name(output.stem + ".summary.csv")
    header = [*spec.swept, "runs", "diverged", "parked", "settled",
              *(f"{m}_{s}" for m in SUMMARIZED for s in ("median", "p95"))]

    def write(stream) -> None:
        writer = csv.writer(stream)
        writer.writerow(header)
        for values, rows in grouped:
            cells = [*values.values(), len(rows),
                     sum(r["diverged"] == "true" for r in rows),
                     sum(r["parked"] == "true" for r in rows),
                     sum(r["first_settled"] != "" for r in rows)]
            for metric in SUMMARIZED:
                numbers = _numbers(rows, metric)
                cells += [repr(float(np.median(numbers))),
                          repr(float(np.percentile(numbers, 95, method="inverted_cdf")))]
            writer.writerow(cells)

    write_atomically(path, write)
    return path


def draw(spec: Spec, output: Path, grouped: list[tuple[dict, list[dict]]]) -> Path:
    """``grouped``: ``points(spec, output)``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = output.with_suffix(".png")
    two = len(spec.grid) == 2 and not spec.random_ranges
    fig, ax = plt.subplots(figsize=(8, 6) if two else (max(6, 0.5 * len(grouped) + 3), 5))
    if two:
        (x_name, xs), (y_name, ys) = spec.grid.items()
        median = np.full((len(ys), len(xs)), math.nan)
        for values, rows in grouped:
            times = _numbers(rows, FIGURE_METRIC)
            i = [str(v) for v in ys].index(values[y_name])
            j = [str(v) for v in xs].index(values[x_name])
            median[i, j] = np.median(times)
        shown = np.where(np.isfinite(median), median, np.nan)
        ax.set_facecolor("0.85")  # cells that never got there show the background
        image = ax.imshow(shown, origin="lower", aspect="auto", cmap="viridis_r")
        for i in range(len(ys)):
            for j in range(len(xs)):
                reached = np.isfinite(median[i, j])
                ax.text(j, i, f"{median[i, j]:.0f}" if reached else "never", ha="center",
                        va="center", fontsize=8, color="white" if reached else "black")
        ax.set_xticks(range(len(xs)), [str(v) for v in xs])
        ax.set_yticks(range(len(ys)), [str(v) for v in ys])
        ax.set_xlabel(x_name)
        ax.set_ylabel(y_name)
        fig.colorbar(image, label=f"median time to 1 % over {spec.seeds} seeds [s]")
    else:
        data, labels, never = [], [], []
        for values, rows in grouped:
            times = _numbers(rows, FIGURE_METRIC)
            data.append(times[np.isfinite(times)])
            never.append(int(np.isinf(times).sum()))
            labels.append("\n".join(f"{n.split('.', 1)[1]}={float(v):.3g}"
                                    for n, v in values.items()) or "all")
        ax.boxplot(data, tick_labels=labels)
        for index, count in enumerate(never, start=1):
            if count:
                ax.annotate(f"{count} never", (index, 1.0), xycoords=("data", "axes fraction"),
                            ha="center", va="top", fontsize=7, color="red")
        ax.set_ylabel(f"time to 1 % [s] over {spec.seeds} seeds")
    ax.set_title(f"{spec.path.name}: {len(grouped)} points x {spec.seeds} seeds, "
                 f"{spec.duration:g} s at dt = {spec.dt:g} s", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


__all__ = ["METRICS", "draw", "points", "write_summary"]
