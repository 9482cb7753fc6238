"""What a tune writes: the controller's params file, a report (Markdown and JSON), a figure.

Nothing here depends on the wall clock or the machine, so the same samples give the same
bytes (the figure's too, for one matplotlib version).
"""

from __future__ import annotations

import math
from pathlib import Path

from esc_ros.files import write_atomically
from esc_ros.recording.metadata import dumps
from esc_ros.tuning.check import CheckRound, ValidationRound
from esc_ros.tuning.pipeline import TuneResult
from esc_ros.tuning.predict import VARIANTS

TIMES = (("t_5", "5 %"), ("t_1", "1 %"), ("t_0.1", "0.1 %"), ("t_1_theta", "1 %, theta"),
         ("t_loss_y", "loss of y 0.1 %"))


def _yaml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_yaml_value(v) for v in value) + "]"
    return str(value)


def _rules(result: TuneResult) -> list[tuple[str, object, str]]:
    """(name, value, rule) of every parameter, the rule saying when verification changed
    the rules' value."""
    designed = result.design.params()
    lines = []
    for rule in result.design.rules:
        value = result.params[rule.name]
        text = rule.rule
        original = designed[rule.name]
        if isinstance(value, float) and value != original and original:
            text += (f"; verification chose x{value / original:.3g} of the rule's "
                     f"{original:.4g}" if value else f"; verification chose 0 over the "
                     f"rule's {original:.4g}")
        lines.append((rule.name, value, text))
    return lines


def params_text(result: TuneResult, use_sim_time: bool) -> str:
    model = result.model
    lines = [f"# esc_ros tune: {result.design.scheme} for a plant identified from "
             f"{model.samples} samples over {result.samples.experiment().t[-1]:.4g} s.",
             f"# Model: lag tau = {model.tau:.4g} s, tau2 = {model.tau2:.4g} s, dead time "
             f"{model.dead_time:.4g} s, a map "
             f"of degree {model.degree}, noise std {model.noise_std:.3g};",
             f"# theta* = {model.theta_best:.6g}, y* = {model.y_best:.6g}. Each value's rule "
             "follows it; the report (.md) has the predictions.",
             "/**/controller:", "  ros__parameters:"]
    if use_sim_time:
        lines.append("    use_sim_time: true  # the tune ran on /clock: so does the controller")
    for name, value, rule in _rules(result):
        lines.append(f"    {name}: {_yaml_value(value)}  # {rule}")
    return "\n".join(lines) + "\n"


def prediction_record(result: TuneResult) -> dict:
    prediction = result.prediction
    record = {"runs": sum(len(rows) for rows in prediction.rows.values()),
              "seeds": len(next(iter(prediction.rows.values()))),
              "duration": prediction.duration, "moved_at": prediction.move_at,
              "diverged_or_parked": prediction.failures,
              "steady_loss_y": prediction.steady_loss(), "variants": {}}
    for name in ("all", *prediction.rows):
        record["variants"][name] = {
            label: dict(zip(("median", "p95"), prediction.percentiles(name, metric),
                            strict=True)) for metric, label in TIMES}
    return record


def report_record(result: TuneResult) -> dict:
    s, measured = result.samples.settings, result.samples.experiment()
    return {"experiment": {"theta_min": s.theta_min, "theta_max": s.theta_max,
                           "theta_start": s.theta_start, "goal": s.goal,
                           "max_duration": s.max_duration, "y_floor": s.y_floor,
                           "samples": len(measured.t),
                           "duration": float(measured.t[-1]),
                           "notes": list(result.samples.notes)},
            "model": result.model.as_dict(),
            "params": result.params,
            "refused": result.refused,
            "rules": {name: rule for name, _, rule in _rules(result)},
            "loop": {"rate": result.design.rate, "loop_gain": result.design.loop_gain,
                     "aim": result.design.aim},
            "prediction": prediction_record(result),
            "verification": result.progress_lines,
            "plant_tests": [round_.as_dict() for round_ in result.checks],
            "plant_test_note": result.check_note,
            "notes": result.design.notes}


def _seconds(value: float) -> str:
    return "never" if not math.isfinite(value) else f"{value:.4g} s"


def markdown(result: TuneResult, figure: str) -> str:
    model, prediction, s = result.model, result.prediction, result.samples.settings
    measured = result.samples.experiment()
    record = prediction_record(result)
    whiteness = "white" if model.noise_white else "not white"
    lines = [f"# Tuned {result.design.scheme} controller", "",
             *([f"**Not tuned: no params file was written.** {result.refused}.", ""]
               if result.refused else []),
             f"Experiment: theta in [{s.theta_min:g}, {s.theta_max:g}], {s.goal}, "
             f"{len(measured.t)} samples over {measured.t[-1]:.4g} s "
             f"(max_duration {s.max_duration:g} s).", "",
             "## Model", "",
             "z1' = (theta(t - D) - z1) / tau, z2' = (z1 - z2) / tau2 (when there is a second "
             "lag), y = J(z) + noise, J a polynomial:", "",
             "| | |", "|---|---|",
             f"| lag tau | {model.tau:.4g} s{_lag_source(result.samples)} |",
             f"| second lag tau2 | {model.tau2:.4g} s |" if model.tau2 else
             "| second lag | none |",
             f"| dead time D | {model.dead_time:.4g} s |",
             f"| map | degree {model.degree}, R^2 {model.fit_r2:.5f} |",
             f"| noise std | {model.noise_std:.4g} ({whiteness}, lag-1 correlation "
             f"{model.noise_correlation:.3f}) |",
             f"| sample period | {model.sample_period:.4g} s |",
             f"| optimum | theta* = {model.theta_best:.6g}, y* = {model.y_best:.6g}, "
             f"abs(J'') = {model.curvature:.4g} |",
             f"| from | {_optimum_source(model)} |",
             f"| range | [{model.theta_min:g}, {model.theta_max:g}] |", "",
             *_levels_table(result.samples),
             "## Parameters", "",
             "xi, the filtered demodulated signal that gamma multiplies, is about "
             "(a / 2) c_loop J'(theta_hat) in units of y: c_loop = "
             f"{result.design.loop_gain:.3f} here, and the loop converges at "
             f"r = {result.design.rate:.4g} 1/s near theta*.", "",
             "| parameter | value | rule |", "|---|---|---|"]
    lines += [f"| {name} | {_yaml_value(value)} | {rule} |" for name, value, rule in
              _rules(result)]
    lines += ["", "## Predicted (the model, its uncertainty, "
              f"{record['seeds']} noise seeds each)", "",
              "Time for theta_hat to come within 5 / 1 / 0.1 % of theta* and stay there, for "
              "theta, what the plant gets, to come within 1 %, and for the loss of y that "
              "theta gives away to come within 0.1 % of y* (after a move of the optimum: from "
              f"the move), median / 95th percentile. The score is {_score_text(result)}:", "",
              "| runs | " + " | ".join(label for _, label in TIMES) + " |",
              "|---|" + "---|" * len(TIMES)]
    for name in ("all", *(v.name for v in VARIANTS if v.name in prediction.rows)):
        cells = [f"{_seconds(t['median'])} / {_seconds(t['p95'])}"
                 for t in record["variants"][name].values()]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", f"Steady loss of y once settled: {record['steady_loss_y']:.4g} "
              f"({100 * record['steady_loss_y'] / max(abs(model.y_best), 1e-300):.3g} % of "
              f"abs(y*)); diverged or parked on a limit: {prediction.failures} of "
              f"{record['runs']} runs.", ""]
    notes = list(result.samples.notes) + result.design.notes
    if notes:
        lines += ["## Notes", ""] + [f"- {note}" for note in notes] + [""]
    lines += _checks_table(result)
    lines += ["## Verification", ""] + [f"- {line}" for line in result.progress_lines]
    lines += ["", f"![the map, the fit and the predicted convergence]({figure})", ""]
    return "\n".join(lines)


def _score_text(result: TuneResult) -> str:
    if result.design.aim == "theta":
        return "theta within 1 %"
    return "the loss of y (the map is flat near its top: the design aims for the output)"


def _optimum_source(model) -> str:
    """Where theta*, y* and abs(J'') come from, and how well that fits."""
    local = model.local_map
    if local is None:
        return ("the polynomial (no steady level each side of the best one: the local map "
                "needs one)")
    points = ", ".join(f"{theta:.5g}" for theta in local.thetas)
    fit = ("an exact fit (3 levels: nothing to say of its residuals)"
           if local.chi2_per_dof is None else
           f"chi^2 per degree of freedom {local.chi2_per_dof:.3g}: residuals "
           f"{'like' if local.residuals_like_noise else 'beyond'} the levels' noise")
    quadratic = (f"a local quadratic over the steady levels at theta = {points} ({fit}; "
                 f"theta* +- {local.theta_std:.3g}, abs(J'') +- {local.curvature_std:.3g}, "
                 "1 std)")
    if not model.map_table:
        return (f"the polynomial, which meets the steady levels near the best within "
                f"{model.top_miss:.2g} of their relief; beside it {quadratic} puts theta* at "
                f"{local.theta_best:.6g}")
    text = (f"{quadratic}: the polynomial misses those levels by {model.top_miss:.2g} of "
            "their relief, so the map the design and its verification use is the steady "
            "levels joined by monotone cubics, with that quadratic between the best level's "
            "neighbours")
    if local.clamped:
        text += "; its vertex lay beyond a neighbour of the best level: held at that level"
    if local.flat:
        text += ("; **the top is flat**: the best level's neighbours are within the noise "
                 "of it, so the map does not say where between them theta* is, only that "
                 "y is within the noise there")
    return text


def _checks_table(result: TuneResult) -> list[str]:
    """Each dither test on the plant: what was measured against what the model says."""
    lines = ["## Tested on the plant", ""]
    if result.check_note:
        lines += [f"{result.check_note[0].upper()}{result.check_note[1:]}.", ""]
    if not result.checks:
        return lines if result.check_note else []
    lines += ["Off the optimum, theta = centre + a (sin(w s) + sin(w s / 3)): y's response at "
              "each frequency, measured and the model's (gain per unit of theta, phase lag "
              "against the map's gradient), and the loop's gain there against the design's "
              "(what the demodulation sees; the design's dither is judged relative to the "
              "slower one).", "",
              "| centre | a | omega | gain | model's gain | phase lag | model's | loop gain "
              "| verdict |", "|---|---|---|---|---|---|---|---|---|"]
    for round_ in (r for r in result.checks if isinstance(r, CheckRound)):
        for response, which in ((round_.fast, "design's"), (round_.slow, "slower")):
            record = response.as_dict()
            gain = (f"{round_.relative_gain:.3g}x relative" if which == "design's" and
                    round_.slow.seen and response.seen else f"{record['loop_gain_ratio']:.3g}x")
            verdict = ("below the noise" if not response.seen else
                       ("agrees" if (round_.fast_agrees if which == "design's" else
                                     round_.slow_agrees) else "does not agree"))
            lines.append(f"| {round_.test.centre:.6g} | {round_.test.amplitude:.4g} | "
                         f"{response.omega:.4g} ({which}) | {record['gain']:.4g} | "
                         f"{record['model_gain']:.4g} | {record['phase_lag_deg']:.0f} deg | "
                         f"{record['model_phase_lag_deg']:.0f} deg | {gain} | {verdict} |")
    validations = [r for r in result.checks if isinstance(r, ValidationRound)]
    if validations:
        lines += ["", "Validation: the designed controller on the plant from the test's centre, "
                  "theta_hat's move (the mean of its last dither period against its start) and "
                  "y there, measured and on the model without noise:", "",
                  "| from theta_hat | for | move | model's move | ratio | y | model's y | "
                  "verdict |", "|---|---|---|---|---|---|---|---|"]
        lines += [f"| {r.validation.start:.6g} | {r.validation.duration:.4g} s | "
                  f"{r.measured_move:.4g} | {r.predicted_move:.4g} | {r.ratio:.3g}x | "
                  f"{r.measured_y:.6g} | {r.predicted_y:.6g} | "
                  f"{'agrees' if r.agrees else 'does not agree'} |" for r in validations]
    return [*lines, ""]


def _lag_source(samples) -> str:
    if not samples.slow_tau:
        return ""
    return (" (two time scales: the slowest drift of the steady levels at and next to the "
            "best one; a lag fitted to every sample would take the fast response for it)")


def _levels_table(samples) -> list[str]:
    """The staircase: each level, its y (the mean of its settled part, or where its slow
    drift ends), how long it dwelt there, whether y had stopped moving (only a steady level
    is a point of the map) and the time constant of its drift (two time scales)."""
    if not samples.levels:
        return []
    drifts = samples.step_slow_tau > 0.0
    lines = ["## Levels held", "",
             "| theta | y | samples | held | steady |" + (" drift tau |" if drifts else ""),
             "|---|---|---|---|---|" + ("---|" if drifts else "")]
    for level in samples.levels:
        theta, y, steady = level[0], level[1], len(level) < 3 or bool(level[2])
        count = f"{int(level[3])}" if len(level) > 3 else "-"
        held = f"{level[4]:.4g} s" if len(level) > 4 else "-"
        drift = f" {level[5]:.4g} s |" if len(level) > 5 and level[5] else " - |"
        lines.append(f"| {theta:.6g} | {y:.6g} | {count} | {held} | "
                     f"{'yes' if steady else 'no: still moving'} |" + (drift if drifts else ""))
    return [*lines, ""]


def draw(result: TuneResult, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    model, samples = result.model, result.samples
    figure, (map_axes, fit_axes, band_axes) = plt.subplots(3, 1, figsize=(8, 10))
    grid = np.linspace(model.theta_min, model.theta_max, 400)
    if samples.levels:
        levels = np.array([level[:3] if len(level) > 2 else (*level, 1.0)
                           for level in samples.levels])
        steady = levels[:, 2] > 0.0
        map_axes.plot(levels[steady, 0], levels[steady, 1], "o",
                      label="steady levels (mean y)")
        if not steady.all():
            map_axes.plot(levels[~steady, 0], levels[~steady, 1], "o", fillstyle="none",
                          label="levels still moving at their end")
    if local := model.local_map:
        span = np.linspace(min(local.thetas), max(local.thetas), 100)
        c0, c1, c2 = local.coefficients
        map_axes.plot(span, c0 + c1 * (span - local.centre) + c2 * (span - local.centre) ** 2,
                      linewidth=2.5, label="local quadratic (the optimum's)")
    if model.map_table:
        map_axes.plot(grid, model.fitted_map(grid), ":", label=f"polynomial (degree "
                      f"{model.degree}), not used: it misses the top")
    map_axes.plot(grid, model.map(grid), label="model map" + (
        " (steady levels, local quadratic at the top)" if model.map_table else
        f" (degree {model.degree})"))
    map_axes.axvline(model.theta_best, color="grey", linestyle=":", label="theta*")
    map_axes.set(xlabel="theta", ylabel="y", title="Static map")
    map_axes.legend()
    fit_axes.plot(samples.t, samples.y, ",", alpha=0.5, label="y measured")
    fit_axes.plot(samples.t, result.model_y(), label=f"model: tau {model.tau:.3g} s, "
                  f"tau2 {model.tau2:.3g} s, D {model.dead_time:.3g} s")
    fit_axes.set(xlabel="t (s)", ylabel="y", title="Experiment and the fitted lag")
    fit_axes.legend()
    band = result.band
    band_axes.fill_between(band["t"], band["low"], band["high"], alpha=0.3,
                           label="theta_hat 5-95 %")
    band_axes.plot(band["t"], band["median"], label="median")
    width = 0.01 * abs(model.theta_best)
    band_axes.axhspan(model.theta_best - width, model.theta_best + width, color="grey",
                      alpha=0.2, label="1 % of theta*")
    band_axes.set(xlabel="t (s)", ylabel="theta_hat", title="Predicted convergence (started "
                  "10 % of the range below)")
    band_axes.legend()
    figure.tight_layout()
    figure.savefig(path, dpi=90, metadata={"Software": None})
    plt.close(figure)


def write(result: TuneResult, output: Path, overwrite: bool, use_sim_time: bool) -> list[Path]:
    """The params file at ``output`` and beside it OUTPUT.md, .json and .png; a refused
    design (``result.refused``) writes the report only: no file a controller would take."""
    paths = [output, output.with_suffix(".md"), output.with_suffix(".json"),
             output.with_suffix(".png")]
    if result.refused:
        texts = (markdown(result, paths[3].name), dumps(report_record(result)) + "\n")
        paths = paths[1:]
        if not overwrite:
            for path in paths:
                if path.exists():
                    raise FileExistsError(f"{path} exists (set overwrite to replace it)")
        for path, text in zip(paths, texts, strict=False):
            write_atomically(path, lambda stream, text=text: stream.write(text))
        draw(result, paths[2])
        return paths
    if not overwrite:
        for path in paths:
            if path.exists():
                raise FileExistsError(f"{path} exists (set overwrite to replace it)")
    texts = (params_text(result, use_sim_time), markdown(result, paths[3].name),
             dumps(report_record(result)) + "\n")
    for path, text in zip(paths, texts, strict=False):
        write_atomically(path, lambda stream, text=text: stream.write(text))
    draw(result, paths[3])
    return paths
