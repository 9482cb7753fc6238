"""``esc_ros verify``: what a recorded run achieved, and whether it meets given thresholds.

Works on any rosbag2-style MCAP with our topics (names configurable). theta* comes from
``--theta-star``, ``--example``, or the run's metadata record when the file has one; the
dither frequency for the one-period moving mean from ``--omega`` or the metadata. When the
metadata's plant moves its optimum (``shift_at``/``shift``, ``drift_rate``), every error is
measured against theta*(t) at the time of the sample; ``--theta-star-at T1:X1,T2:X2`` gives a
piecewise-known optimum instead (X1 from T1 on, X2 from T2 on: a cloud, a load change). On a
wall-clock recording every time is counted from the first y, and the report gives the
absolute start once. The controller's phase changes
(``/controller/phase``) are listed, with the time each new search took to bring theta_hat back
into each band.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from esc_common.errors import EscRosError
from esc_ros import topics
from esc_ros.analysis.metrics import (
    moving_mean,
    peak_to_peak,
    settle_time,
    start_time_text,
    time_gaps,
)
from esc_ros.core.axes import number_text, relative_error
from esc_ros.core.runtime import DIVERGED
from esc_ros.core.supervisor import SEEKING, TRACKING
from esc_ros.recording.reader import Run, RunReadError
from esc_ros.recording.sequence import describe_missing, lost_before_first, writer_starts
from plant_sim import PolynomialObjective, example_objective
from plant_sim.config import PlantConfig

BANDS = (0.05, 0.01, 0.001, 0.00035)
PEAK_TO_PEAK_SERIES = ("theta", "theta_hat", "y")  # peak-to-peak over the last --window s


class VerifyError(EscRosError, ValueError):
    """The run cannot be verified (missing topic, no theta*, non-finite values, ...)."""


@dataclass(frozen=True)
class Topics:
    theta_hat: str = topics.THETA_HAT
    theta: str = topics.THETA
    y: str = topics.Y
    amplitude: str = topics.AMPLITUDE
    phase: str = topics.PHASE
    transitions: str = topics.TRANSITION_EVENT
    event: str = topics.EVENT


@dataclass
class Check:
    metric: str
    max: float | None = None
    min: float | None = None
    equals: Any = None

    def evaluate(self, report: dict) -> dict:
        value = lookup(report, self.metric)
        if self.equals is not None:
            ok = value == self.equals
            limit = f"== {self.equals}"
        else:
            ok = value is not None and not (isinstance(value, float) and math.isnan(value))
            ok = ok and (self.max is None or value <= self.max) and (
                self.min is None or value >= self.min)
            limit = " and ".join(
                part for part in (f">= {self.min:g}" if self.min is not None else "",
                                  f"<= {self.max:g}" if self.max is not None else "") if part)
        return {"metric": self.metric, "value": value, "limit": limit, "ok": bool(ok)}


@dataclass
class VerifyOptions:
    theta_star: float | tuple[float, ...] | None = None
    # piecewise theta*: (from t, theta*) in increasing t (parse_theta_star_at)
    theta_star_at: tuple[tuple[float, float | tuple[float, ...]], ...] = ()
    example: int | None = None
    # the best y the plant can give (default: J(theta*) of the run's plant, where known)
    y_star: float | None = None
    omega: float | None = None
    window: float = 1000.0
    bands: tuple[float, ...] = BANDS
    topics: Topics = field(default_factory=Topics)
    checks: list[Check] = field(default_factory=list)


Y_BANDS = (0.01, 0.001)  # verify's output bands: the loss of y within 1 % and 0.1 % of y*


def band_label(band: float) -> str:
    return f"{100 * band:g}%"


def parse_fraction(text: str | float, name: str) -> float:
    """'1%' -> 0.01; a plain number is taken as it is."""
    try:
        value = float(text[:-1]) / 100 if isinstance(text, str) and text.endswith("%") \
            else float(text)
    except ValueError:
        raise VerifyError(f"{name} = {text!r}: expected a number or a percentage") from None
    if not math.isfinite(value) or value < 0:
        raise VerifyError(f"{name} = {text!r}: must be finite and >= 0")
    return value


def parse_theta_star(value: Any) -> float | tuple[float, ...]:
    """``--theta-star``: a number, or one per axis separated by spaces or commas (a number or
    a list in a spec file)."""
    items = value if isinstance(value, list) else \
        value.replace(",", " ").split() if isinstance(value, str) else [value]
    try:
        numbers = tuple(float(item) for item in items)
    except (TypeError, ValueError):
        numbers = ()
    if not numbers or not all(math.isfinite(number) for number in numbers):
        raise VerifyError(f"theta_star = {value!r}: expected a number, or one per axis "
                          "separated by spaces or commas (\"1.3 -2.1\", \"1.3,-2.1\")")
    return numbers[0] if len(numbers) == 1 else numbers


def parse_theta_star_at(value: str | list) -> tuple[tuple[float, Any], ...]:
    """``"T1:X1,T2:X2"`` (a vector X as numbers separated by spaces) or a list of [T, X]
    pairs (a spec file) -> ((T1, X1), (T2, X2)); times must increase."""
    name = "theta_star_at"
    if isinstance(value, str):
        pairs = [entry.split(":", 1) for entry in value.split(",") if entry.strip()]
        if any(len(pair) != 2 for pair in pairs):
            raise VerifyError(f"{name} = {value!r}: expected T1:X1,T2:X2 (times in s, from "
                              "the first sample on a wall-clock run)")
        pairs = [(t, x.split()) for t, x in pairs]
    elif isinstance(value, list) and all(isinstance(p, list) and len(p) == 2 for p in value):
        pairs = value
    else:
        raise VerifyError(f"{name} = {value!r}: expected T1:X1,T2:X2 or a list of [T, X]")
    try:
        pieces = tuple(
            (float(t), float(x[0]) if isinstance(x, list) and len(x) == 1 else
             tuple(float(v) for v in x) if isinstance(x, list) else float(x))
            for t, x in pairs)
    except (TypeError, ValueError):
        raise VerifyError(f"{name} = {value!r}: every T and X must be a number") from None
    times = [t for t, _ in pieces]
    if not pieces or any(not math.isfinite(t) for t in times) or \
            any(b <= a for a, b in zip(times, times[1:], strict=False)):
        raise VerifyError(f"{name} = {value!r}: give at least one T:X, times finite and "
                          "increasing")
    return pieces


def _piecewise_star(pieces, axes: int):
    """t (s, array) -> theta*(t) of the pieces (the first piece's also before its time)."""
    starts = np.array([t for t, _ in pieces])
    values = np.array([np.broadcast_to(np.asarray(x, dtype=float), (axes,)) if axes > 1
                       else float(x) for _, x in pieces])

    def star(times):
        index = np.clip(np.searchsorted(starts, times, side="right") - 1, 0, None)
        return values[index]

    return star


def lookup(report: dict, path: str) -> Any:
    """The value at a dotted path; a key may hold dots itself (``settle_time.0.1%``)."""
    node: Any = report
    rest = path
    while rest:
        keys = sorted(node, key=len, reverse=True) if isinstance(node, dict) else []
        key = next((key for key in keys if rest == key or rest.startswith(f"{key}.")), None)
        if key is None:
            raise VerifyError(f"unknown metric {path!r}")
        node, rest = node[key], rest[len(key) + 1:]
    return node


def recorded_plant(run: Run) -> PlantConfig | None:
    """The plant a run's metadata records (simulate, demo, our plant node); None without one
    or when it is not one we can build."""
    plant = run.metadata.get("plant")
    if isinstance(plant, dict):
        try:
            return PlantConfig.from_params(plant)
        except (TypeError, ValueError):
            pass
    return None


def _objective(run: Run, options: VerifyOptions) -> tuple[PolynomialObjective | None, str]:
    if options.example is not None:
        return example_objective(options.example), f"example {options.example}"
    plant = recorded_plant(run)
    if plant is not None:
        return plant.objective(), "the run's metadata"
    return None, ""


def _optimum_shift(run: Run, options: VerifyOptions):
    """t (s, array) -> how far theta* has moved, from the metadata's plant changes."""
    plant = recorded_plant(run) if options.theta_star is None and options.example is None else None
    if plant is None or not plant.change().active:
        return None
    change = plant.change()
    if plant.inputs > 1:  # before a shift the plant's shift is the number 0: one per axis
        return lambda times: np.array([np.broadcast_to(change.optimum_shift(t), plant.inputs)
                                       for t in np.atleast_1d(times)]
                                      ).reshape(*np.shape(times), plant.inputs)
    return np.vectorize(change.optimum_shift, otypes=[float])


def _series(run: Run, topic: str, required: bool):
    if topic not in run.series:
        if required:
            recorded = ", ".join(sorted(run.types)) or "nothing"
            raise VerifyError(f"topic {topic} is missing (recorded: {recorded})")
        return None
    series = run.series[topic]
    bad = np.nonzero(~np.isfinite(series.values))[0]
    if len(bad):
        raise VerifyError(
            f"topic {topic} has {len(bad)} non-finite value(s), first at t = "
            f"{series.t[bad[0]]:.3f} s"
        )
    return series


def build_report(run: Run, options: VerifyOptions) -> dict:
    names = options.topics
    run = run.from_first_sample(names.y)
    theta_hat = _series(run, names.theta_hat, required=True)
    theta, y, amplitude = (_series(run, name, False)
                           for name in (names.theta, names.y, names.amplitude))
    objective, objective_source = _objective(run, options)
    if options.theta_star is not None:
        theta_star, star_source = options.theta_star, "--theta-star"
    elif options.theta_star_at:
        theta_star, star_source = options.theta_star_at[0][1], "--theta-star-at"
        objective = None  # the given optima stand for the plant's, whatever the metadata says
    elif objective is not None:
        theta_star, star_source = objective.global_maximizer(), objective_source
    else:
        raise VerifyError("no theta*: give --theta-star or --example (the file has no "
                          "esc_ros metadata naming its plant)")
    omega = options.omega or run.metadata.get("controller", {}).get("omega")
    slowest = min(omega) if isinstance(omega, list) else omega  # its period averages all
    t, values = theta_hat.t, theta_hat.values
    axes = values.shape[1] if values.ndim == 2 else 1
    theta_star = np.asarray(theta_star, dtype=float) if axes > 1 else theta_star
    if axes > 1 and np.shape(theta_star) != (axes,):
        raise VerifyError(f"theta* {number_text(theta_star)} has not the {axes} entries of "
                          f"{names.theta_hat}")
    mean_t, mean = moving_mean(t, values, 2 * math.pi / slowest) if slowest else ([], [])
    final_mean = _plain(mean[-1]) if len(mean) else None
    initial_star = theta_star
    if options.theta_star_at:
        piecewise = _piecewise_star(options.theta_star_at, axes)
        shift = lambda times: piecewise(times) - initial_star  # noqa: E731 (as the plant's)
    else:
        shift = _optimum_shift(run, options)
    if shift is not None:
        theta_star = initial_star + shift(t[-1])

    def target(times):
        return initial_star + shift(times) if shift is not None else theta_star

    settled = final_mean if final_mean is not None else _plain(values[-1])
    span = float(t[-1] - t[0])
    report = {
        "file": str(run.path),
        # epoch seconds of t = 0 on a wall-clock run (Run.from_first_sample), else None
        "start": run.origin_ns / 1e9 if run.origin_ns else None,
        "axes": axes,
        "theta_star": _plain(theta_star),
        "theta_star_from": star_source + (
            " (this is theta* at the end)" if options.theta_star_at else
            " (moved by the plant's changes; this is theta* at the end)" if shift is not None
            else ""),
        "final": {
            "t": float(t[-1]),
            "theta_hat": _plain(values[-1]),
            "theta_hat_mean": final_mean,
            "error": relative_error(values[-1], theta_star),
            "mean_error": relative_error(final_mean, theta_star)
            if final_mean is not None else None,
            # the largest of the axes' amplitudes: what a limit on it bounds
            "amplitude": float(np.max(amplitude.values[-1])) if amplitude is not None
            else None,
            **({"axis_errors": [abs(v - s) / abs(s) if s else abs(v - s) for v, s in
                                zip(values[-1], theta_star, strict=True)]} if axes > 1 else {}),
        },
        "settle_time": {band_label(b): settle_time(t, values, target(t), b)
                        for b in options.bands},
        "settle_time_mean": {
            band_label(b): settle_time(mean_t, mean, target(mean_t), b) if len(mean) else None
            for b in options.bands
        },
        # the seconds it covers: a run shorter than --window is measured whole
        "peak_to_peak": {"window": min(options.window, span),
                         "whole_run": options.window >= span, **{
            name: peak_to_peak(series.t, series.values, options.window)
            if series is not None else None
            for name, series in zip(PEAK_TO_PEAK_SERIES, (theta, theta_hat, y), strict=True)
        }},
        "global_max_reached": _reached_global(settled, theta_star, objective,
                                              theta_star - initial_star)
        if axes == 1 else relative_error(settled, theta_star) <= 0.05,
        "phases": _phases(run.events.get(names.phase), t, values, target, options.bands),
        "lifecycle": _lifecycle(run.events.get(names.transitions)),
        "diverged": _diverged(run.events.get(names.event, ())),
        "counts": dict(sorted(run.counts.items())),
        "missing": _missing(run),
        "gaps": _gaps(y or theta_hat),
        # a split recording's files, and where they do not join (a gap or a repeat)
        "files": {"names": [file.name for file in run.files], "joins": run.join_problems},
    }
    report["output"] = _output(run, options, y, objective, initial_star, slowest)
    report["checks"] = [check.evaluate(report) for check in options.checks]
    report["ok"] = (all(check["ok"] for check in report["checks"]) and not run.join_problems
                    and not report["diverged"])
    return report


def _output(run: Run, options: VerifyOptions, y, objective, theta_star, omega) -> dict | None:
    """What a user who watches y sees: against y* (``--y-star``, else J(theta*) of the run's
    plant, with its offset from when it moved), the loss of y, goal-signed, as the mean over
    the last dither period (the dither's own loss included: what the plant gives away), the
    time from which that mean stays within each Y_BANDS share of abs(y*), and the worst y
    over the final ``window``. None without y or without a y*."""
    if y is None:
        return None
    if options.y_star is not None:
        source, star_at = "--y-star", lambda times: np.full(np.shape(times), options.y_star)
    elif objective is not None and not options.theta_star_at and options.theta_star is None:
        best = float(objective(theta_star))
        plant = recorded_plant(run) if options.example is None else None
        change = plant.change() if plant is not None else None
        source = "the run's plant: J(theta*)" if options.example is None else \
            f"example {options.example}: J(theta*)"
        offset = change.shift_offset if change is not None else 0.0
        start = change.shift_at if change is not None else math.inf
        star_at = lambda times: best + np.where(np.asarray(times) >= start,  # noqa: E731
                                                offset, 0.0)
    else:
        return None
    sign = -1.0 if run.metadata.get("controller", {}).get("goal") == "minimize" else 1.0
    t, values = y.t, y.values
    mean_t, mean = moving_mean(t, values, 2 * math.pi / omega) if omega else (t, values)
    if not len(mean):
        mean_t, mean = t, values
    y_star = float(star_at(t[-1]))
    final_loss = sign * (y_star - float(mean[-1]))
    window = t >= t[-1] - options.window
    worst = int(np.argmin(sign * values[window]))
    return {
        "y_star": y_star, "from": source, "averaged_over": 2 * math.pi / omega if omega else 0.0,
        "loss_final": final_loss,
        "loss_final_share": final_loss / abs(y_star) if y_star else None,
        "within": {band_label(b): settle_time(mean_t, mean, star_at(mean_t), b)
                   for b in Y_BANDS},
        "worst": {"y": float(values[window][worst]), "t": float(t[window][worst])},
    }


def _plain(value):
    """A report value: a float, or a list of one per axis."""
    return value.tolist() if isinstance(value, np.ndarray) and value.ndim else float(value)


def _reached_global(settled: float, theta_star: float, objective, moved: float) -> bool:
    """Nearest to the same maximum of J as theta* is (when J is known: a theta* given to a
    few digits, as the paper gives it, still names its maximum), else within 5 % of it."""
    if objective is None:
        return abs(settled - theta_star) <= 0.05 * abs(theta_star)
    maxima = [x + moved for x, kind in objective.stationary_points() if kind == "maximum"]

    def nearest(x: float) -> float:
        return min(maxima, key=lambda maximum: abs(maximum - x))

    return bool(nearest(settled) == nearest(theta_star))  # numpy's bool is no JSON


def _phases(events, t: np.ndarray, values: np.ndarray, target, bands) -> dict | None:
    """Phase changes, and for each new search (seeking after settled or probing) the seconds
    until theta_hat stays within each band, up to the next new search (None: it never did)."""
    if not events:
        return None
    changes = [{"t": t_ns / 1e9, "phase": phase} for t_ns, phase in events]
    starts = [c["t"] for previous, c in zip(changes, changes[1:], strict=False)
              if c["phase"] == SEEKING and previous["phase"] != SEEKING]
    searches = []
    for index, start in enumerate(starts):
        end = starts[index + 1] if index + 1 < len(starts) else math.inf
        inside = (t >= start) & (t < end)
        recovery = {}
        for band in bands:
            entered = settle_time(t[inside], values[inside], target(t[inside]), band) \
                if inside.any() else None
            recovery[band_label(band)] = None if entered is None else entered - start
        searches.append({"t": start, "recovery": recovery})
    phases = {"changes": changes, "reseeks": len(starts), "searches": searches}
    tracking = _tracking_steps(changes, t, values)
    if tracking is not None:
        phases["tracking"] = tracking
    return phases


def _tracking_steps(changes: list[dict], t: np.ndarray, values: np.ndarray) -> dict | None:
    """Probe tracking's windows (tracking -> settled) and the steps of theta_hat they took:
    the jump of theta_hat at a window's end beyond the drift it follows (its change over the
    sample before). None without tracking."""
    ends = [c["t"] for previous, c in zip(changes, changes[1:], strict=False)
            if previous["phase"] == TRACKING and c["phase"] != TRACKING]
    if not ends or values.ndim != 1:
        return None
    steps = []
    for end in ends:
        k = int(np.searchsorted(t, end))
        if 2 <= k < len(t):
            jump = (values[k] - values[k - 1]) - (values[k - 1] - values[k - 2])
            if abs(jump) > TRACKING_STEP_FLOOR:
                steps.append({"t": float(t[k]), "step": float(jump)})
    return {"windows": len(ends), "steps": steps}


TRACKING_STEP_FLOOR = 1e-12  # theta units: below it a window's end moved nothing

PRIMARY_STATES = ("unconfigured", "inactive", "active", "finalized")
# a transition step that ends in the state it started from failed (rcl lifecycle design)
FAILED_IF_BACK_TO = {"unconfigured": ("configuring",), "inactive": ("activating", "cleaningup"),
                     "active": ("deactivating",)}


def _lifecycle(events) -> list[dict] | None:
    """A managed controller's transitions, each ``{"t", "from", "to"}`` (None: unmanaged)."""
    if not events:
        return None
    return [dict(zip(("from", "to"), text.split(" -> ", 1), strict=True), t=t_ns / 1e9)
            for t_ns, text in events]


def _missing(run: Run) -> dict | None:
    """What the live recorder saw skipped in publication sequence numbers (None: not told)."""
    recorder = run.metadata.get("recorder")
    if not isinstance(recorder, dict) or not isinstance(recorder.get("missing"), dict):
        return None
    return {"total": sum(recorder["missing"].values()), **recorder}


def _gaps(series) -> dict:
    gaps = time_gaps(series.t)
    backwards = int(np.count_nonzero(np.diff(series.t_ns) < 0))
    return {
        "count": len(gaps),
        "largest": max((length for _, length in gaps), default=0.0),
        "first": [{"t": start, "length": length} for start, length in gaps[:5]],
        "time_goes_backwards": backwards,
    }


def _window_text(peaks: dict) -> str:
    window = peaks["window"]
    return f"the whole run ({window:g} s)" if peaks["whole_run"] else f"the last {window:g} s"


def format_report(report: dict) -> str:
    final = report["final"]
    lines = [
        f"{report['file']}",
        *([f"  wall-clock run: times from the first y, at {start_time_text(report['start'])}"]
          if report["start"] else []),
        f"  theta* = {number_text(report['theta_star'])} (from {report['theta_star_from']})",
        f"  final (t = {final['t']:.1f} s): theta_hat = {number_text(final['theta_hat'], '.6f')}"
        f", error {100 * final['error']:.4f} %"
        + (" (per axis " + ", ".join(f"{100 * e:.4f} %" for e in final["axis_errors"]) + ")"
           if "axis_errors" in final else "")
        + (f", period mean {number_text(final['theta_hat_mean'], '.6f')}"
           if final["theta_hat_mean"] is not None else "")
        + (f", amplitude {final['amplitude']:.3e}" if final["amplitude"] is not None else ""),
        "  stays within: " + ", ".join(
            f"{band} from {_time(value)} (mean {_time(report['settle_time_mean'][band])})"
            for band, value in report["settle_time"].items()),
        f"  peak-to-peak over {_window_text(report['peak_to_peak'])}: " + ", ".join(
            f"{name} {value:.3e}" for name, value in report["peak_to_peak"].items()
            if name in PEAK_TO_PEAK_SERIES and value is not None),
        f"  global maximum reached: {'yes' if report['global_max_reached'] else 'NO'}",
        *_output_lines(report["output"]),
        *_phase_lines(report["phases"]),
        *_lifecycle_lines(report["lifecycle"]),
        *(f"  DIVERGED at {d['t']:.1f} s: {d['detail']}, not sent; nothing sent until a reset"
          for d in report["diverged"]),
        "  messages: " + ", ".join(f"{topic} {n}" for topic, n in report["counts"].items()),
        "  missing by publication sequence number: " + _missing_text(report["missing"]),
        f"  time axis: {report['gaps']['count']} gap(s)"
        + (f", largest {report['gaps']['largest']:.3f} s" if report["gaps"]["count"] else "")
        + (f", goes backwards {report['gaps']['time_goes_backwards']} time(s)"
           if report["gaps"]["time_goes_backwards"] else ""),
    ]
    files = report["files"]
    if len(files["names"]) > 1:
        lines.append(f"  files: {len(files['names'])} ({files['names'][0]} ... "
                     f"{files['names'][-1]}), " + (
                         "joined without a gap or a repeat" if not files["joins"] else
                         "FAIL joins: " + "; ".join(files["joins"])))
    for check in report["checks"]:
        lines.append(f"  {'ok  ' if check['ok'] else 'FAIL'} {check['metric']} = "
                     f"{_value(check['value'])} (limit {check['limit']})")
    return "\n".join(lines)


def _output_lines(output: dict | None) -> list[str]:
    if output is None:
        return []
    share = output["loss_final_share"]
    averaged = (f"mean over a dither period, {output['averaged_over']:.3g} s" if
                output["averaged_over"] else "y as measured")
    return [f"  y* = {output['y_star']:.6g} (from {output['from']}): loss of y at the end "
            f"{output['loss_final']:.3e}" + (f" ({100 * share:.4f} % of abs(y*))"
                                             if share is not None else "") + f" ({averaged})",
            "  y stays within: " + ", ".join(f"{band} of y* from {_time(value)}"
                                             for band, value in output["within"].items())
            + f"; worst y {output['worst']['y']:.6g} at {output['worst']['t']:.1f} s"]


def _phase_lines(phases: dict | None) -> list[str]:
    if phases is None:
        return []
    lines = ["  phases: " + ", ".join(f"{c['phase']} at {c['t']:.1f} s"
                                    for c in phases["changes"]),
             f"  new searches: {phases['reseeks']}"]
    for search in phases["searches"]:
        lines.append(f"    from {search['t']:.1f} s: back within " + ", ".join(
            f"{band} after {_time(value)}" for band, value in search["recovery"].items()))
    tracking = phases.get("tracking")
    if tracking:
        steps = tracking["steps"]
        largest = max((abs(s["step"]) for s in steps), default=0.0)
        lines.append(f"  tracking: {tracking['windows']} windows, {len(steps)} moved theta_hat"
                     + (f" (largest step {largest:.3g}, the last at {steps[-1]['t']:.1f} s)"
                        if steps else ""))
    return lines


def _diverged(events) -> list[dict]:
    """The controller's DIVERGED events (core/runtime.py): a theta it would not send."""
    found = []
    for t_ns, text in events:
        kind, detail = topics.parse_event(text)
        if kind == DIVERGED:
            found.append({"t": t_ns / 1e9, "detail": detail})
    return found


def _lifecycle_lines(transitions: list[dict] | None) -> list[str]:
    """The primary states a managed controller reached, each with the step that led there
    (configuring, activating, ...); a step that went back to where it started failed."""
    if transitions is None:
        return []
    reached = []
    for change in transitions:
        if change["to"] in PRIMARY_STATES:
            failed = change["from"] in FAILED_IF_BACK_TO.get(change["to"], ())
            reached.append(f"{change['to']} at {change['t']:.1f} s ({change['from']}"
                           f"{': failed' if failed else ''})")
    return ["  lifecycle: " + ", ".join(reached)]


def _missing_text(missing: dict | None) -> str:
    if missing is None:
        return "not known (not recorded by the live recorder)"
    text = describe_missing(missing["missing"], missing.get("uncounted", ()))
    late = lost_before_first(writer_starts(missing))
    if late:
        text += ("; published before the recorder matched, so not in this recording (the "
                 f"run's start is missing): {describe_missing(late, ())}")
        if topics.SAMPLE in late:
            text += (f" (without the controller's first {late[topics.SAMPLE]} samples replay is "
                     "approximate)")
    return text


def _time(value: float | None) -> str:
    return "never" if value is None else f"{value:.0f} s"


def _value(value: Any) -> str:
    return f"{value:.6g}" if isinstance(value, float) else str(value)


__all__ = ["Check", "RunReadError", "Topics", "VerifyError", "VerifyOptions", "build_report",
           "format_report", "parse_fraction", "parse_theta_star_at"]
