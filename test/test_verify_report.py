"""``esc_ros verify``'s report of a run designed so that every number in it is known by hand.

theta* = 0.8 (given), one sample a second for 1 000 s, dither w = 0.1 rad/s (the period mean
averages 2 pi / 0.1 = 62.83 s of the zero-order-held samples):

    theta_hat = 0.4 before 400 s, 0.8 to 700 s, 0.82 (2.5 % off) to 750 s, 0.8 to 950 s, then
    0.803 (0.375 % off) to the end;
    phases: seeking, settled at 500 s, a probe 650-660 s, new searches at 700 s and 950 s;
    y = 2 theta_hat, with no samples from 300 to 329 s (one 31 s gap) and one sample at
    500.5 s recorded before the one at 500 s (time goes back once);
    a managed controller whose first activation failed; the recorder saw 2 /y samples skipped.

So, against 5 %, 1 %, 0.1 %, 0.035 % of 0.8: theta_hat stays within from 400, 750, never,
never; the period mean from 457 s (0.4 + 0.4 (t - 400) / 62.83 >= 0.76) and 788 s (the
0.82 stretch's excess 0.02 overlap / 62.83 <= 0.008 once the overlap is <= 25.13 s, that is
t >= 787.7 s), and never for the two narrow bands (at the end the mean is
0.8 + 0.003 * 49 / 62.83, 0.29 % off). The search from 700 s is back within 1 % after 50 s;
the one from 950 s never within 0.1 %.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from esc_ros.analysis.verify import (
    Check,
    VerifyError,
    VerifyOptions,
    build_report,
    format_report,
    lookup,
)
from esc_ros.recording.reader import Run, Series

STAR, OMEGA = 0.8, 0.1
PERIOD = 2 * math.pi / OMEGA
FINAL_MEAN = 0.8 + 0.003 * 49 / PERIOD  # the last period: 13.83 s of 0.8, 49 s of 0.803


def _theta_hat(t: np.ndarray) -> np.ndarray:
    return np.select([t < 400, t < 700, t < 750, t < 950], [0.4, 0.8, 0.82, 0.8], 0.803)


def _designed_run() -> Run:
    t = np.arange(0.0, 1000.0)
    y_t = np.concatenate([t[t < 300], t[(t >= 330) & (t < 500)], [500.5], t[t >= 500]])
    theta = _theta_hat(t) + 0.01 * (-1.0) ** t  # a swing of 0.02 around theta_hat
    series = {
        "/controller/theta_hat": Series((t * 1e9).astype(np.int64), _theta_hat(t)),
        "/theta": Series((t * 1e9).astype(np.int64), theta),
        "/controller/amplitude": Series((t * 1e9).astype(np.int64),
                                        np.where(t < 800, 0.5, 0.002)),
        "/y": Series((y_t * 1e9).astype(np.int64), 2 * _theta_hat(np.floor(y_t))),
    }
    events = {
        "/controller/phase": [(0, "seeking"), (500, "settled"), (650, "probing"),
                              (660, "settled"), (700, "seeking"), (900, "settled"),
                              (950, "seeking")],
        "/controller/transition_event": [
            (0, "unconfigured -> configuring"), (0, "configuring -> inactive"),
            (1, "inactive -> activating"), (1, "activating -> inactive"),
            (2, "inactive -> activating"), (2, "activating -> active")],
    }
    events = {topic: [(int(s * 1e9), text) for s, text in entries]
              for topic, entries in events.items()}
    metadata = {"recorder": {"missing": {"/y": 2, "/theta": 0}, "uncounted": ["/diagnostics"]}}
    return Run(path=Path("designed.mcap"), series=series,
               counts={topic: len(s.values) for topic, s in series.items()},
               types=dict.fromkeys(series, "std_msgs/msg/Float64"), metadata=metadata,
               events=events)


CHECKS = [Check("final.error", max=0.01), Check("settle_time.1%", max=700.0),
          Check("settle_time.0.1%", max=1000.0), Check("final.amplitude", min=0.001, max=0.01),
          Check("global_max_reached", equals=True), Check("phases.reseeks", min=3)]


@pytest.fixture
def report() -> dict:
    return build_report(_designed_run(), VerifyOptions(theta_star=STAR, omega=OMEGA,
                                                       window=200.0, checks=CHECKS))


def test_the_report_holds_the_numbers_the_design_gives(report):
    assert report["axes"] == 1 and report["theta_star"] == STAR
    assert report["theta_star_from"] == "--theta-star"
    final = report["final"]
    assert final["t"] == 999.0 and final["theta_hat"] == 0.803 and final["amplitude"] == 0.002
    assert final["error"] == pytest.approx(0.00375, rel=1e-9)
    assert final["theta_hat_mean"] == pytest.approx(FINAL_MEAN, rel=1e-9)
    assert final["mean_error"] == pytest.approx((FINAL_MEAN - STAR) / STAR, rel=1e-6)
    assert set(final) == {"t", "theta_hat", "theta_hat_mean", "error", "mean_error",
                          "amplitude"}
    assert report["settle_time"] == {"5%": 400.0, "1%": 750.0, "0.1%": None, "0.035%": None}
    assert report["settle_time_mean"] == {"5%": 457.0, "1%": 788.0, "0.1%": None,
                                          "0.035%": None}
    assert report["peak_to_peak"] == pytest.approx(
        {"window": 200.0, "whole_run": False, "theta": 0.023, "theta_hat": 0.003, "y": 0.006},
        rel=1e-9)
    assert report["global_max_reached"] is True
    assert report["phases"] == {
        "changes": [{"t": t, "phase": phase} for t, phase in
                    ((0.0, "seeking"), (500.0, "settled"), (650.0, "probing"),
                     (660.0, "settled"), (700.0, "seeking"), (900.0, "settled"),
                     (950.0, "seeking"))],
        "reseeks": 2,
        "searches": [
            {"t": 700.0, "recovery": {"5%": 0.0, "1%": 50.0, "0.1%": 50.0, "0.035%": 50.0}},
            {"t": 950.0, "recovery": {"5%": 0.0, "1%": 0.0, "0.1%": None, "0.035%": None}}]}
    assert report["lifecycle"][3] == {"from": "activating", "to": "inactive", "t": 1.0}
    assert len(report["lifecycle"]) == 6
    assert report["counts"] == {"/controller/amplitude": 1000, "/controller/theta_hat": 1000,
                                "/theta": 1000, "/y": 971}
    assert report["missing"] == {"total": 2, "missing": {"/y": 2, "/theta": 0},
                                 "uncounted": ["/diagnostics"]}
    assert report["gaps"] == {"count": 1, "largest": 31.0,
                              "first": [{"t": 299.0, "length": 31.0}],
                              "time_goes_backwards": 1}
    assert [(c["metric"], c["value"], c["ok"]) for c in report["checks"]] == [
        ("final.error", pytest.approx(0.00375), True), ("settle_time.1%", 750.0, False),
        ("settle_time.0.1%", None, False), ("final.amplitude", 0.002, True),
        ("global_max_reached", True, True), ("phases.reseeks", 2, False)]
    assert report["ok"] is False


def test_a_run_shorter_than_the_window_is_measured_whole_and_said_so():
    whole = build_report(_designed_run(), VerifyOptions(theta_star=STAR, window=5000.0))
    # theta from 0.4 - 0.01 to 0.82 + 0.01; y = 2 theta_hat
    assert whole["peak_to_peak"] == pytest.approx(
        {"window": 999.0, "whole_run": True, "theta": 0.44, "theta_hat": 0.42, "y": 0.84},
        rel=1e-9)
    assert "  peak-to-peak over the whole run (999 s): theta 4.400e-01, theta_hat 4.200e-01, " \
        "y 8.400e-01" in format_report(whole).splitlines()


def test_the_text_report_says_it_line_by_line(report):
    assert format_report(report).splitlines() == [
        "designed.mcap",
        "  theta* = 0.8 (from --theta-star)",
        f"  final (t = 999.0 s): theta_hat = 0.803000, error 0.3750 %, period mean "
        f"{FINAL_MEAN:.6f}, amplitude 2.000e-03",
        "  stays within: 5% from 400 s (mean 457 s), 1% from 750 s (mean 788 s), 0.1% from "
        "never (mean never), 0.035% from never (mean never)",
        "  peak-to-peak over the last 200 s: theta 2.300e-02, theta_hat 3.000e-03, "
        "y 6.000e-03",
        "  global maximum reached: yes",
        "  phases: seeking at 0.0 s, settled at 500.0 s, probing at 650.0 s, settled at "
        "660.0 s, seeking at 700.0 s, settled at 900.0 s, seeking at 950.0 s",
        "  new searches: 2",
        "    from 700.0 s: back within 5% after 0 s, 1% after 50 s, 0.1% after 50 s, 0.035% "
        "after 50 s",
        "    from 950.0 s: back within 5% after 0 s, 1% after 0 s, 0.1% after never, 0.035% "
        "after never",
        "  lifecycle: inactive at 0.0 s (configuring), inactive at 1.0 s (activating: "
        "failed), active at 2.0 s (activating)",
        "  messages: /controller/amplitude 1000, /controller/theta_hat 1000, /theta 1000, "
        "/y 971",
        "  missing by publication sequence number: /theta 0, /y 2 (not counted, more than "
        "one writer: /diagnostics)",
        "  time axis: 1 gap(s), largest 31.000 s, goes backwards 1 time(s)",
        "  ok   final.error = 0.00375 (limit <= 0.01)",
        "  FAIL settle_time.1% = 750 (limit <= 700)",
        "  FAIL settle_time.0.1% = None (limit <= 1000)",
        "  ok   final.amplitude = 0.002 (limit >= 0.001 and <= 0.01)",
        "  ok   global_max_reached = True (limit == True)",
        "  FAIL phases.reseeks = 2 (limit >= 3)",
    ]


def test_a_plain_run_says_what_it_does_not_know():
    """No phases, no lifecycle, no recorder metadata, no amplitude, a regular time axis."""
    t = np.arange(0.0, 100.0)
    run = Run(path=Path("plain.mcap"),
              series={"/controller/theta_hat": Series((t * 1e9).astype(np.int64),
                                                      np.full_like(t, 0.8))},
              counts={"/controller/theta_hat": 100},
              types={"/controller/theta_hat": "std_msgs/msg/Float64"})
    report = build_report(run, VerifyOptions(theta_star=STAR))
    assert report["phases"] is None and report["lifecycle"] is None
    assert report["missing"] is None and report["final"]["amplitude"] is None
    assert report["final"]["theta_hat_mean"] is None  # no omega: no period to average over
    assert report["ok"] is True and report["checks"] == []
    lines = format_report(report).splitlines()
    assert lines[2] == "  final (t = 99.0 s): theta_hat = 0.800000, error 0.0000 %"
    assert "  missing by publication sequence number: not known (not recorded by the live " \
           "recorder)" in lines
    assert lines[-1] == "  time axis: 0 gap(s)"
    assert not any(line.startswith(("  phases", "  lifecycle")) for line in lines)


@pytest.mark.parametrize(("path", "value"), [
    ("settle_time.0.035%", None), ("settle_time_mean.1%", 788.0), ("final.t", 999.0),
    ("phases.reseeks", 2), ("gaps.largest", 31.0)])
def test_a_metric_is_found_by_its_path_even_when_a_key_holds_a_dot(report, path, value):
    assert lookup(report, path) == value


@pytest.mark.parametrize("path", ["settle_time.2%", "final.t.x", "nothing", "settle_time.0"])
def test_an_unknown_metric_is_named(report, path):
    with pytest.raises(VerifyError, match=f"unknown metric '{path}'"):
        lookup(report, path)
