"""Section 4 of the paper, reproduced offline: each test asserts a claim the paper makes."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import PAPER, paper_run, simulate
from scipy.optimize import brentq

from plant_sim import PolynomialObjective, example_objective

OMEGA = 0.1
DITHER_PERIOD = 2 * np.pi / OMEGA


def moving_mean(values: np.ndarray, dt: float = 0.1) -> np.ndarray:
    n = int(round(DITHER_PERIOD / dt))
    return np.convolve(values, np.ones(n) / n, mode="valid")


@pytest.mark.parametrize(
    # The paper: theta_hat settled "from 3000 and 2000 seconds". Its 2000 s for scheme-2 is
    # the figure read at a looser band than 1 % (our 1 % time, 2580 s, is checked against
    # the paper's ODEs in test_independent_ode.py); 15 % is how well a figure can be read.
    ("scheme", "paper_settle", "band"), [("scheme1", 3000.0, 0.01), ("scheme2", 2000.0, 0.05)]
)
def test_example1_proposed_schemes_reach_global_maximum(scheme, paper_settle, band):
    run = paper_run(1, scheme)
    theta_star = PAPER[1]["theta_star"]
    assert run.theta_hat[0] < PAPER[1]["local_max"] < theta_star
    # passed the local maximum and the local minimum for good
    assert np.all(run.theta_hat[run.t > paper_settle * 1.2] > PAPER[1]["local_min"])
    assert abs(run.theta_hat[-1] - theta_star) / theta_star < 0.0005
    settle = run.settle_time(theta_star, band)
    assert abs(settle - paper_settle) < 0.15 * paper_settle, settle
    assert run.amplitude[-1] < 1e-3
    assert np.ptp(run.theta[run.last(1000.0)]) < 1e-3


def test_example1_tan_reaches_global_maximum_but_keeps_oscillating():
    run = paper_run(1, "tan")
    theta_star, j_star = PAPER[1]["theta_star"], PAPER[1]["j_star"]
    delta = 0.02
    window = run.last(2000.0)
    mean = moving_mean(run.theta_hat)[-1]
    assert mean > PAPER[1]["local_min"] and abs(mean - theta_star) / theta_star < 0.1
    # the Remark: theta_hat oscillates with amplitude about delta J(theta*) = 0.208
    half_swing = np.ptp(run.theta_hat[window]) / 2
    assert half_swing == pytest.approx(delta * j_star, rel=0.1)


def test_example1_classical_with_unit_amplitude_stays_biased():
    run = paper_run(1, "classical")
    theta_star = PAPER[1]["theta_star"]
    settled = moving_mean(run.theta_hat)[-1]
    assert abs(settled - theta_star) / theta_star > 0.3
    # Independent check: with a = 1 the averaged loop settles where the demodulated map
    # mean_tau[J(theta + sin tau) sin tau] vanishes (Krstic-Wang averaging), not at theta*.
    j = example_objective(1)
    tau = np.linspace(0.0, 2 * np.pi, 2048, endpoint=False)
    averaged_root = brentq(lambda th: np.mean(j(th + np.sin(tau)) * np.sin(tau)), 0.0, 0.87)
    assert settled == pytest.approx(averaged_root, abs=0.01)
    assert np.ptp(run.theta[run.last(1000.0)]) > 1.9  # the dither never fades


@pytest.mark.parametrize("scheme", ["scheme1", "scheme2"])
def test_example2_proposed_schemes_pass_the_local_maximum(scheme):
    run = paper_run(2, scheme)
    assert run.theta_hat[0] > PAPER[2]["local_max"]
    late = run.t > 8000.0
    assert np.all(run.theta_hat[late] < PAPER[2]["local_min"])
    # the paper: near the global maximum from about 6000 s
    star = PAPER[2]["theta_star"]
    assert np.all(np.abs(run.theta_hat[run.t >= 6000.0] - star) < 0.05 * abs(star))
    assert run.amplitude[-1] < 0.6 * run.amplitude[0]  # and the dither has decayed


def test_example2_scheme2_within_0p2_percent_by_15000s():
    run = paper_run(2, "scheme2")
    assert run.t[-1] == pytest.approx(15000.0)
    theta_star = PAPER[2]["theta_star"]
    assert abs(run.theta_hat[-1] - theta_star) / abs(theta_star) < 0.002


def test_scheme2_result_does_not_depend_on_the_sampling_rate():
    coarse = paper_run(1, "scheme2", dt=0.1)
    fine = paper_run(1, "scheme2", dt=0.05)
    assert fine.t[-1] == pytest.approx(coarse.t[-1])
    assert abs(fine.theta_hat[-1] - coarse.theta_hat[-1]) < 1e-4


def test_scheme2_converges_with_irregular_sample_intervals():
    run = simulate(1, "scheme2", jitter=0.3)
    intervals = np.diff(run.t)
    assert intervals.min() < 0.075 and intervals.max() > 0.125  # the jitter is really there
    theta_star = PAPER[1]["theta_star"]
    assert abs(run.theta_hat[-1] - theta_star) / theta_star < 0.0005
    assert run.amplitude[-1] < 1e-3


def test_minimizing_minus_j_finds_the_same_optimum():
    negated = PolynomialObjective(tuple(-c for c in example_objective(1).coefficients))
    run = simulate(1, "scheme2", controller_overrides={"goal": "minimize"}, objective=negated,
                   duration=6000.0)
    assert abs(run.theta_hat[-1] - PAPER[1]["theta_star"]) / PAPER[1]["theta_star"] < 0.0005
    assert np.all(run.y[run.last(500.0)] < -10.4)  # -J near its minimum -J(theta*)
