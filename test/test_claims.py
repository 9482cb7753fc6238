"""README claims that used to survive a mutation of the code: each test here fails on it.

Each test names the mutation it was checked against (made by hand once, see the issue on
test strength). The references are the claim itself or an independent computation.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import PAPER, after_samples, close_the_loop

from esc_ros.analysis.verify import VerifyOptions, build_report
from esc_ros.core import EscConfig, make_controller
from esc_ros.core.checkpoint import load_checkpoint, save_checkpoint
from esc_ros.params import node_params, shipped_params_file
from esc_ros.recording.reader import Run, Series
from esc_ros.simulation import run, step_times
from plant_sim import ExamplePlant, example_objective

J = example_objective(1)


def _config(scheme="scheme2", **overrides) -> EscConfig:
    return EscConfig.from_params({**node_params(shipped_params_file(1, scheme), "controller"),
                                  **overrides})


def _trace(controller, duration: float, dt: float = 0.1, plant=None) -> dict[str, np.ndarray]:
    """Every step's theta, theta_hat, amplitude and clamping, on the Example-1 plant."""
    rows = []
    run(controller, plant or ExamplePlant(J), step_times(dt, duration),
        lambda s: rows.append((s.signals.theta, s.signals.theta_hat, s.signals.amplitude,
                               controller.status.clamped, controller.state.windup)))
    theta, theta_hat, amplitude, clamped, windup = np.array(rows).T
    return {"theta": theta, "theta_hat": theta_hat, "amplitude": amplitude,
            "clamped": clamped.astype(bool), "windup": windup}


@pytest.mark.parametrize("scheme", ["scheme1", "scheme2", "tan"])
def test_while_clamped_theta_hat_never_moves_into_the_limit_and_a_does_not_decay(scheme):
    """Mutations: anti-windup off (``_unwound`` passes the increment through); the amplitude
    decays while clamped."""
    trace = _trace(make_controller(_config(scheme, theta_max=0.5)), 6000.0)
    above = trace["windup"][:-1] > 0  # the step before was clamped from above
    assert above.sum() > 100  # the limit is really hit
    step = np.diff(trace["theta_hat"])
    assert np.all(step[above] <= 0.0)  # never further into the limit
    assert np.all(np.diff(trace["amplitude"])[above] == 0.0)  # no decay while clamped
    assert trace["theta"].max() <= 0.5


def test_theta_min_bounds_theta_and_theta_hat_from_below():
    """Mutation: theta_min ignored. theta* = 0.876 is below theta_min = 1.2."""
    trace = _trace(make_controller(_config(theta_min=1.2, theta_hat0=2.0)), 4000.0)
    assert trace["theta"].min() >= 1.2
    assert trace["theta_hat"].min() >= 1.2
    below = trace["windup"][:-1] < 0
    assert below.sum() > 100 and np.all(np.diff(trace["theta_hat"])[below] >= 0.0)


@pytest.mark.parametrize("t_first", [0.0, 1000.3])
def test_scheme1_hold_and_resume_keep_the_kalman_estimate_on_the_dither_phase(t_first):
    """Mutations: the estimate's rotation to the restarted dither removed, its sign flipped,
    or its phase taken from t_last + t_origin (the same as t_last - t_origin only when the
    first sample is at t = 0; a plant's clock rarely starts there).

    On a linear map y = 5 + 0.7 theta with a constant dither the eq. (5) model is exact:
    psi = (0.7 sin wt, 0.7 cos wt, J). After a hold of 7.3 s (not a whole number of periods)
    the dither restarts at phase 0; the estimate must stay at |J'| = 0.7 from the first
    sample on, which it does only if (psi1, psi2) is turned to the new phase."""
    controller = make_controller(EscConfig(scheme="scheme1", omega=1.0, k=1e-9, omega_h=0.5,
                                           omega_l=0.5, decay_rate=1e-9, a0=0.2))
    y = lambda theta: 5.0 + 0.7 * theta  # noqa: E731
    for k in range(3000):
        controller.step(t_first + 0.05 * k, y(controller.state.theta))
    assert controller.state.gradient_estimate == pytest.approx(0.7, abs=1e-6)
    controller.hold()
    resumed = t_first + 0.05 * 2999 + 7.3
    for k in range(1, 400):
        controller.step(resumed + 0.05 * k, y(controller.state.theta))
        assert controller.state.gradient_estimate == pytest.approx(0.7, abs=1e-6)


def test_scheme1_estimator_tracks_at_the_same_speed_at_any_sampling_rate():
    """Mutation: measurement noise r instead of r/dt (the filter gain would change with dt).

    The continuous-discrete filter converges to one Kalman-Bucy filter as dt -> 0, so how
    fast the estimate follows a change of J' is a property of the plant and Q, r, not of dt:
    the time to move halfway after the slope steps from 0.7 to 0.3 agrees to within the
    coarsest step (0.2 s of about 8 s)."""
    def halfway_time(dt: float) -> float:
        controller = make_controller(EscConfig(scheme="scheme1", omega=1.0, k=1e-9,
                                               omega_h=0.5, omega_l=0.5, decay_rate=1e-9,
                                               a0=0.2))
        for k in range(int(400 / dt)):
            t = dt * k
            controller.step(t, 5.0 + (0.7 if t < 200.0 else 0.3) * controller.state.theta)
            if t >= 200.0 and controller.state.gradient_estimate < 0.5:
                return t - 200.0
        raise AssertionError("the estimate never followed the change")

    times = [halfway_time(dt) for dt in (0.2, 0.1, 0.02)]
    assert max(times) - min(times) <= 0.2 + 1e-9, times


@pytest.mark.parametrize("scheme", ["scheme1", "scheme2", "tan"])
def test_a_checkpoint_restores_every_state_the_next_steps_depend_on(tmp_path, scheme):
    """Mutation: restore drops eta, xi or the Kalman mean and covariance. The restored and
    the original controller, given the same samples, must send the same theta to the bit."""
    original = make_controller(_config(scheme))
    close_the_loop(original, J, after_samples(10000))
    path = tmp_path / "state.json"
    save_checkpoint(path, original)
    restored = make_controller(_config(scheme))
    load_checkpoint(path, restored)
    original.hold()  # a restore resumes like after a hold
    for k in range(10000, 12000):
        y = J(original.state.theta)
        assert restored.step(0.1 * k, y) == original.step(0.1 * k, y)


def test_the_kalman_estimate_follows_the_true_gradient_once_the_dither_is_small():
    """|J'(theta_hat)| from the polynomial, against the estimate, where a is small enough
    for the eq. (5) model (the dither's J'' a^2 terms are outside it)."""
    controller = make_controller(_config("scheme1"))
    samples = {}
    for k in range(40001):
        t = 0.1 * k
        controller.step(t, J(controller.state.theta))
        if k in (30000, 40000):
            samples[k] = (controller.state.amplitude, controller.state.theta_hat,
                          controller.state.gradient_estimate)
    for amplitude, theta_hat, estimate in samples.values():
        true = abs(J.derivative(theta_hat))
        assert amplitude < 0.15
        assert abs(estimate - true) < 0.5 * true + 2e-3, (theta_hat, estimate, true)


def _synthetic_run(t: np.ndarray, theta_hat: np.ndarray, y_t: np.ndarray | None = None) -> Run:
    series = {"/controller/theta_hat": Series((t * 1e9).astype(np.int64), theta_hat)}
    if y_t is not None:
        series["/y"] = Series((y_t * 1e9).astype(np.int64), np.zeros(len(y_t)))
    return Run(path=__import__("pathlib").Path("synthetic.mcap"), series=series,
               counts={topic: len(s.values) for topic, s in series.items()},
               types={topic: "std_msgs/msg/Float64" for topic in series})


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
