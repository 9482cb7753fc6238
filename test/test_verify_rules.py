"""``esc_ros verify``'s rules on small synthetic runs: settle times, the global maximum,
gaps, thresholds, fractions, theta* of several axes and of a moving optimum."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from conftest import PAPER

from esc_ros.analysis.verify import (
    Check,
    VerifyError,
    VerifyOptions,
    build_report,
    format_report,
    lookup,
    parse_fraction,
)
from esc_ros.recording.reader import Run, Series
from plant_sim import example_objective

STAR = 0.8  # theta* of the small synthetic runs


def test_verify_measures_settle_time_global_maximum_and_gaps_from_the_data():
    """Mutations: settle time always t[0]; "global maximum reached" always true; no gaps."""
    star = PAPER[1]["theta_star"]
    t = np.arange(0.0, 1000.0, 1.0)
    theta_hat = np.where(t < 400.0, 0.5, star)  # enters the 1 % band at 400 s
    report = build_report(_synthetic_run(t, theta_hat), VerifyOptions(example=1))
    assert report["settle_time"]["1%"] == 400.0
    assert report["global_max_reached"] is True
    local = build_report(_synthetic_run(t, np.full_like(t, PAPER[1]["local_max"])),
                         VerifyOptions(example=1))
    assert local["global_max_reached"] is False and local["settle_time"]["1%"] is None
    gap_t = np.concatenate([np.arange(0.0, 100.0), np.arange(130.0, 200.0)])
    gaps = build_report(_synthetic_run(t, theta_hat, gap_t), VerifyOptions(example=1))["gaps"]
    assert gaps["count"] == 1 and gaps["largest"] == pytest.approx(31.0)
    assert gaps["first"][0]["t"] == pytest.approx(99.0)


def test_verify_fails_a_threshold_that_does_not_hold():
    from esc_ros.analysis.verify import Check

    t = np.arange(0.0, 100.0)
    run_ = _synthetic_run(t, np.full_like(t, 0.5))
    report = build_report(run_, VerifyOptions(example=1, checks=[
        Check("final.error", max=0.01), Check("global_max_reached", equals=True)]))
    assert report["ok"] is False
    assert [check["ok"] for check in report["checks"]] == [False, True]
    assert math.isclose(report["final"]["error"], abs(0.5 - PAPER[1]["theta_star"]) /
                        PAPER[1]["theta_star"], rel_tol=1e-5)


def _synthetic_run(t: np.ndarray, theta_hat: np.ndarray, y_t: np.ndarray | None = None) -> Run:
    series = {"/controller/theta_hat": Series((t * 1e9).astype(np.int64), theta_hat)}
    if y_t is not None:
        series["/y"] = Series((y_t * 1e9).astype(np.int64), np.zeros(len(y_t)))
    return Run(path=__import__("pathlib").Path("synthetic.mcap"), series=series,
               counts={topic: len(s.values) for topic, s in series.items()},
               types={topic: "std_msgs/msg/Float64" for topic in series})


def _theta_hat_run(t, values, label: str = "", **fields) -> Run:
    """A file holding only /controller/theta_hat (``values`` at times ``t`` in s; a label
    for a value per axis), with any other Run fields (metadata, events) given."""
    values = np.asarray(values, dtype=float)
    series = Series((np.asarray(t) * 1e9).astype(np.int64), values, label)
    kind = "std_msgs/msg/Float64MultiArray" if values.ndim == 2 else "std_msgs/msg/Float64"
    return Run(path=Path("designed.mcap"), series={"/controller/theta_hat": series},
               counts={}, types={"/controller/theta_hat": kind}, **fields)


def _run_ending_at(values: list[float]) -> Run:
    return _theta_hat_run(np.arange(float(len(values))), values)


@pytest.mark.parametrize(("end", "reached"), [(21.0, True), (22.0, False), (19.0, True)])
def test_without_a_known_map_the_global_maximum_is_within_5_percent(end, reached):
    report = build_report(_run_ending_at([0.0] * 9 + [end]), VerifyOptions(theta_star=20.0))
    assert report["global_max_reached"] is reached


@pytest.mark.parametrize(("example", "star", "end", "reached"), [
    (1, 0.87577, 0.8757, True), (1, 0.87577, -0.47577, False),
    (2, -3.59205, -3.592, True), (2, -3.59205, 2.76658, False)])
def test_the_papers_rounded_theta_star_names_its_maximum(example, star, end, reached):
    """--example N --theta-star as Section 4 prints it (five digits): the run reached the
    global maximum when it ends nearest the maximum that theta* is nearest to."""
    report = build_report(_run_ending_at([0.0] * 9 + [end]),
                          VerifyOptions(example=example, theta_star=star))
    assert report["global_max_reached"] is reached


@pytest.mark.parametrize(("text", "value"), [("1%", 0.01), ("0.035%", 0.00035), ("0.5", 0.5),
                                             (0.02, 0.02), ("0", 0.0), ("0%", 0.0)])
def test_a_fraction_is_a_percentage_or_a_plain_number(text, value):
    assert parse_fraction(text, "band") == pytest.approx(value, rel=1e-12)


@pytest.mark.parametrize(("text", "message"), [
    ("abc", "band = 'abc': expected a number or a percentage"),
    ("1 %x", "band = '1 %x': expected a number or a percentage"),
    ("-1%", "band = '-1%': must be finite and >= 0"),
    ("inf", "band = 'inf': must be finite and >= 0"), (math.nan, "band = nan: must be finite")])
def test_a_bad_fraction_is_named_with_what_it_must_be(text, message):
    with pytest.raises(VerifyError, match=f"^{re.escape(message)}"):
        parse_fraction(text, "band")


def test_a_limit_holds_at_its_bound():
    report = {"a": 1.0}
    assert Check("a", max=1.0).evaluate(report)["ok"]
    assert Check("a", min=1.0).evaluate(report)["ok"]
    assert not Check("a", max=0.999).evaluate(report)["ok"]
    assert not Check("a", min=1.001).evaluate(report)["ok"]


def test_a_missing_topic_is_named_with_what_the_file_has():
    with pytest.raises(VerifyError, match=r"^topic /controller/theta_hat is missing \(recorded: "
                                          r"/a, /b\)$"):
        build_report(Run(path=Path("x.mcap"), series={}, counts={},
                         types={"/b": "x", "/a": "y"}), VerifyOptions(theta_star=1.0))
    with pytest.raises(VerifyError, match=r"\(recorded: nothing\)$"):
        build_report(Run(path=Path("x.mcap"), series={}, counts={}, types={}),
                     VerifyOptions(theta_star=1.0))


def test_the_time_axis_report_counts_gaps_and_steps_back_but_not_repeats():
    """Six gaps (the first five listed), one repeated time (not a step back), one back."""
    t = [0.0, 1.0, 2.0, 2.0, 3.0]
    for _gap in range(6):
        t += [t[-1] + 5.0, t[-1] + 6.0, t[-1] + 7.0]
    t += [t[-1] - 0.5, t[-1] + 1.0]
    gaps = build_report(_theta_hat_run(t, np.full(len(t), 0.8)),
                        VerifyOptions(theta_star=STAR))["gaps"]
    assert gaps["count"] == 6 and gaps["largest"] == 5.0
    assert [gap["t"] for gap in gaps["first"]] == [3.0, 10.0, 17.0, 24.0, 31.0]
    assert gaps["time_goes_backwards"] == 1
    regular = build_report(_run_ending_at([0.8] * 10), VerifyOptions(theta_star=STAR))["gaps"]
    assert regular == {"count": 0, "largest": 0.0, "first": [], "time_goes_backwards": 0}


def test_each_new_search_is_measured_up_to_the_next_and_a_repeated_phase_is_none():
    """Three new searches (each only until the next one starts), a 'seeking' sent twice in a
    row (a restarted node's latched phase) that is no new search, and one that starts after
    the last sample: nothing to measure it by."""
    t = np.arange(0.0, 400.0)
    theta_hat = np.select([t < 110, t < 150, t < 210, t < 230, t < 310, t < 340],
                          [0.8, 0.9, 0.8, 0.9, 0.8, 0.9], 0.8)
    run = _theta_hat_run(t, theta_hat, events={"/controller/phase": [
        (int(s * 1e9), p) for s, p in (
            (0, "seeking"), (0, "seeking"), (50, "settled"), (100, "seeking"),
            (180, "settled"), (200, "seeking"), (280, "settled"), (300, "seeking"),
            (380, "settled"), (500, "seeking"))]})
    phases = build_report(run, VerifyOptions(theta_star=STAR, bands=(0.01,)))["phases"]
    assert phases["reseeks"] == 4
    assert [(s["t"], s["recovery"]["1%"]) for s in phases["searches"]] == [
        (100.0, 50.0), (200.0, 30.0), (300.0, 40.0), (500.0, None)]


def _two_axis_run_with_a_moved_optimum() -> Run:
    """theta* = centre (0.5, -0.25) of the metadata's quadratic map, moved by (0.25, 0.5) at
    100 s; theta_hat follows it 20 s late, then sits 1 % off on each axis (and in norm)."""
    t = np.arange(0.0, 200.0)
    theta_hat = np.empty((t.size, 2))
    theta_hat[t < 120], theta_hat[(t >= 120) & (t < 150)] = [0.5, -0.25], [0.75, 0.25]
    theta_hat[t >= 150], theta_hat[-1] = [0.7575, 0.25], [0.7575, 0.2525]
    amplitude = np.full((t.size, 2), 0.001)
    amplitude[-1] = [0.003, 0.004]
    stamps = (t * 1e9).astype(np.int64)
    plant = {"model": "quadratic", "centre": [0.5, -0.25], "peak": 1.0,
             "hessian": [-2.0, 0.0, 0.0, -1.0], "shift_at": 100.0, "shift": [0.25, 0.5]}
    return Run(path=Path("moved.mcap"),
               series={"/controller/theta_hat": Series(stamps, theta_hat, "x1,x2"),
                       "/controller/amplitude": Series(stamps, amplitude, "x1,x2")},
               counts={}, types={}, metadata={"plant": plant,
                                              "controller": {"omega": [0.5, 1.0]}})


def test_a_two_axis_run_is_measured_against_the_moved_optimum_of_its_metadata():
    report = build_report(_two_axis_run_with_a_moved_optimum(),
                          VerifyOptions(bands=(0.05, 0.005)))
    assert report["axes"] == 2 and report["theta_star"] == [0.75, 0.25]
    assert report["theta_star_from"] == ("the run's metadata (moved by the plant's changes; "
                                         "this is theta* at the end)")
    final = report["final"]
    assert final["theta_hat"] == [0.7575, 0.2525] and final["amplitude"] == 0.004
    assert final["error"] == pytest.approx(0.01, rel=1e-9)
    assert final["axis_errors"] == pytest.approx([0.01, 0.01], rel=1e-9)
    # the mean over the slowest dither's period (2 pi / 0.5 s): the last sample is not held
    assert final["theta_hat_mean"] == pytest.approx([0.7575, 0.25], rel=1e-12)
    assert report["settle_time"] == {"5%": 120.0, "0.5%": None}
    assert report["global_max_reached"] is True
    assert format_report(report).splitlines()[2] == (
        "  final (t = 199.0 s): theta_hat = [0.757500, 0.252500], error 1.0000 % (per axis "
        "1.0000 %, 1.0000 %), period mean [0.757500, 0.250000], amplitude 4.000e-03")


def test_theta_star_must_be_known_and_have_an_entry_per_axis():
    run = _two_axis_run_with_a_moved_optimum()
    with pytest.raises(VerifyError, match=r"^theta\* 1 has not the 2 entries of "
                                          r"/controller/theta_hat$"):
        build_report(run, VerifyOptions(theta_star=1.0))
    run.metadata = {}
    with pytest.raises(VerifyError, match=r"^no theta\*: give --theta-star or --example \(the "
                                          r"file has no esc_ros metadata naming its plant\)$"):
        build_report(run, VerifyOptions())


def test_of_two_keys_that_could_both_be_meant_the_longer_is():
    assert lookup({"a": {"b": 1}, "a.b": 2}, "a.b") == 2
    assert lookup({"a": {"b": 1}, "a.b": 2}, "a") == {"b": 1}


def test_the_report_says_no_a_shutdown_and_missing_counts_without_uncounted_topics():
    run = _run_ending_at([0.0] * 10)
    run.events = {"/controller/transition_event": [
        (0, "unconfigured -> configuring"), (0, "configuring -> inactive"),
        (1_000_000_000, "inactive -> shuttingdown"), (1_000_000_000, "shuttingdown -> finalized")]}
    run.metadata = {"recorder": {"missing": {"/y": 0}}}
    lines = format_report(build_report(run, VerifyOptions(theta_star=STAR)))
    assert "  global maximum reached: NO" in lines.splitlines()
    assert ("  lifecycle: inactive at 0.0 s (configuring), finalized at 1.0 s (shuttingdown)"
            in lines.splitlines())
    assert "  missing by publication sequence number: /y 0" in lines.splitlines()


def test_a_drifting_optimum_is_theta_star_at_the_end_and_each_sample_meets_its_own():
    """Example-1's map drifting 0.001/s from 100 s (the metadata's plant): theta_hat is 0 up to
    200 s, then exactly on the moving theta*. theta* at the end (399 s) is 0.299 past the
    paper's; the settle time is 200 s, where a fixed theta* (the end's) would give 341 s."""
    t = np.arange(0.0, 400.0)
    star0 = example_objective(1).global_maximizer()
    assert star0 == pytest.approx(PAPER[1]["theta_star"], abs=1e-5)
    theta_hat = np.where(t < 200.0, 0.0, star0 + 0.001 * (t - 100.0))
    run = _theta_hat_run(t, theta_hat, metadata={"plant": {
        "model": "static_map", "example": 1, "drift_rate": 0.001, "drift_start": 100.0}})
    report = build_report(run, VerifyOptions(bands=(0.05, 0.001)))
    assert report["theta_star"] - star0 == pytest.approx(0.299, rel=1e-9)
    assert report["final"]["error"] == pytest.approx(0.0, abs=1e-12)
    assert report["settle_time"] == {"5%": 200.0, "0.1%": 200.0}
    assert report["global_max_reached"] is True
    # --json: a moved theta* is a numpy number, and every value must still be plain JSON
    assert json.loads(json.dumps(report))["global_max_reached"] is True


def _example1_run_with_a_shift(shift: float, end: float) -> Run:
    """Example-1's map moved by ``shift`` from the start (the metadata's plant); theta_hat
    ends at ``end``."""
    t = np.arange(0.0, 10.0)
    return _theta_hat_run(t, np.where(t < 9.0, 0.0, end), metadata={"plant": {
        "model": "static_map", "example": 1, "shift_at": 0.0, "shift": shift}})


def test_the_global_maximum_is_judged_among_the_moved_maxima():
    """Moved by 0.7, Example-1's maxima are at 0.87577 + 0.7 (global) and -0.47577 + 0.7 =
    0.224 (local): a run ending at 0.25 sits on the local one (0.25 is no nearer any maximum
    moved the other way, and the moved theta* is the global one either way)."""
    star0 = example_objective(1).global_maximizer()
    at_local = build_report(_example1_run_with_a_shift(0.7, 0.25), VerifyOptions())
    assert at_local["theta_star"] == pytest.approx(star0 + 0.7, rel=1e-12)
    assert at_local["global_max_reached"] is False
    at_global = build_report(_example1_run_with_a_shift(0.7, star0 + 0.7), VerifyOptions())
    assert at_global["global_max_reached"] is True


def test_a_given_theta_star_is_taken_as_it_is_whatever_the_plant_did():
    """--theta-star is the operator's statement of the optimum: the metadata's move does not
    shift it (nor the targets of the settle times)."""
    report = build_report(_example1_run_with_a_shift(0.7, 1.0), VerifyOptions(theta_star=1.0))
    assert report["theta_star"] == 1.0 and report["theta_star_from"] == "--theta-star"
    assert report["final"]["error"] == 0.0


def _two_axis_run_at(theta_star, values, last) -> dict:
    """theta_hat at ``values`` for 100 s (a sample a second) and ``last`` at the end, against
    ``theta_star``, with a dither period of 10 s: the period mean holds no part of the last
    sample (it is not held for any time), so it is ``values``."""
    t = np.arange(0.0, 101.0)
    theta_hat = np.tile(np.asarray(values, dtype=float), (t.size, 1))
    theta_hat[-1] = last
    return build_report(_theta_hat_run(t, theta_hat, "x1,x2"),
                        VerifyOptions(theta_star=theta_star, omega=2 * math.pi / 10.0))


def test_a_zero_entry_of_theta_star_has_an_absolute_error_and_the_mean_decides_the_maximum():
    report = _two_axis_run_at([0.0, 1.0], [0.0, 1.0], [0.03, 1.2])
    final = report["final"]
    assert final["axis_errors"] == pytest.approx([0.03, 0.2], rel=1e-12)
    assert final["error"] == pytest.approx(math.hypot(0.03, 0.2), rel=1e-12)
    assert final["theta_hat_mean"] == [0.0, 1.0] and final["mean_error"] == 0.0
    # 20 % off at the last sample, on theta* over the dither's period: the maximum is reached
    assert report["global_max_reached"] is True
    # and the other way round: a last sample on theta* does not make up for a mean 10 % off
    assert _two_axis_run_at([0.0, 1.0], [0.1, 1.0], [0.0, 1.0])["global_max_reached"] is False


def test_a_two_axis_run_exactly_5_percent_off_has_reached_the_maximum():
    """The bound holds at equality, as for one axis: |(0.05, 0)| / |(0, 1)| is 0.05 exactly
    (no dither frequency known: the last sample is the settled value)."""
    t = np.arange(0.0, 10.0)
    report = build_report(_theta_hat_run(t, np.tile([0.05, 1.0], (t.size, 1)), "x1,x2"),
                          VerifyOptions(theta_star=[0.0, 1.0]))
    assert report["final"]["error"] == 0.05 and report["global_max_reached"] is True


def test_a_two_axis_run_far_from_theta_star_did_not_reach_the_maximum():
    report = _two_axis_run_at([0.0, 1.0], [0.5, 0.5], [0.5, 0.5])
    assert report["final"]["error"] == pytest.approx(math.sqrt(0.5), rel=1e-12)
    assert report["global_max_reached"] is False
    assert "  global maximum reached: NO" in format_report(report).splitlines()
