"""Probe tracking (``probe_tracking``, core/supervisor.py): a settled controller follows a
drifting optimum with its probes, and keeps a new search for big moves.

The references are numbers we set (a quadratic's optimum, the plant's drift, the paper's
theta* = 0.87577 moved by it) and the issue's acceptance (Example-1, sigma 0.05, seed 3, the
README's drift-row settings): never values from the code under test.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import yaml
from conftest import PAPER, shipped_config, simulate

from esc_ros.core import ConfigError, EscConfig, EscState, make_controller
from esc_ros.core.batch import BatchError, BatchEsc
from esc_ros.core.supervisor import Supervisor
from esc_ros.offline.loop import run, step_times
from esc_ros.params import node_params, shipped_params_file
from plant_sim.config import PlantConfig

THETA_STAR = PAPER[1]["theta_star"]
J_STAR = PAPER[1]["j_star"]
# Example-1's long runs step at DT (its phases are exact for any dt); the noise keeps its
# density: 0.05 a sample at 0.1 s
DT = 0.25
NOISY = {"noise_std": 0.05 * math.sqrt(0.1 / DT), "seed": 3}
TRACK = {"settle_amplitude": 0.02, "reseek_drop": 0.05, "probe_interval": 1000.0,
         "probe_amplitude": 0.05, "reseek_amplitude": 0.2, "probe_tracking": True}
AMPLITUDE = 0.05  # the probes' h and a in the quadratic tests
CURVATURE = -4.0  # J'' of J = 10 - 2 (theta - centre)^2


def _quadratic_tracker(**overrides) -> tuple[Supervisor, EscState]:
    """A supervisor with probe tracking at w = 1 rad/s and a state settled at t = 0 at
    theta_hat = 1.02 (the baseline then takes 3 dither periods)."""
    config = EscConfig(**{"scheme": "scheme2", "omega": 1.0, "k": 0.1, "decay_rate": 0.1,
                          "omega_h": 1.0, "omega_l": 0.3, "a0": 1.0, "settle_amplitude": 0.1,
                          "probe_interval": 100.0, "probe_amplitude": AMPLITUDE,
                          "probe_tracking": True, **overrides})
    supervisor = Supervisor(config)
    state = EscState(theta_hat=1.02, amplitude=0.0, eta=0.0, xi=0.0, theta=1.02)
    supervisor.settle(state, 0.0, 10.0)
    return supervisor, state


def _hold(supervisor, state, optimum, until: float, dt: float = 0.01, noise: float = 0.0,
          start: float = 0.0, seed: int = 0) -> list[tuple[float, float, str]]:
    """The settled loop on the static map J = 10 - 2 (theta - optimum(t))^2, no lag:
    [(t, theta_hat, phase)] per sample; stops at a new search (the returned offset None)."""
    rng = np.random.default_rng(seed)
    rows = []
    offset = 0.0
    for k in range(1, round((until - start) / dt) + 1):
        t = start + k * dt
        theta = state.theta_hat + offset
        y = 10.0 + 0.5 * CURVATURE * (theta - optimum(t)) ** 2 + noise * rng.normal()
        offset = supervisor.settled_step(state, t, dt, y)
        rows.append((t, state.theta_hat, state.phase))
        if offset is None:
            break
    return rows


def test_the_pair_measures_the_curvature_and_its_newton_step_lands_on_the_optimum():
    """The pair's gradients at theta_hat + h and - h: on a quadratic their difference is
    2 h J'' a and their mean a J'(theta_hat), so the step J'(theta_hat) / J'' is
    theta_hat - theta* = 0.02 by hand, and theta_hat lands on theta* = 1 (a sign or size
    slip would land it on 1.04, 0.98, ...)."""
    supervisor, state = _quadratic_tracker()
    rows = _hold(supervisor, state, lambda t: 1.0, until=120.0)
    step_at = next(t for t, _theta_hat, phase in rows if phase == "settled" and t > 20.0)
    assert state.tracking_steps == 1 and state.tracking_stage == "on"
    assert state.last_step == pytest.approx(0.02, rel=1e-3)
    after = [theta_hat for t, theta_hat, _phase in rows if t >= step_at]
    assert after[0] == pytest.approx(1.0, abs=2e-5)
    # the pair's weights, offset per unit (c1, c2), by hand: theta follows the dither one
    # sample late (the loop's own delay), so y's response is a J' (cos w dt, -sin w dt) and
    # the weights (cos w dt, -sin w dt) / (a J'')
    lag = 1.0 * 0.01
    expected = np.array([math.cos(lag), -math.sin(lag)]) / (AMPLITUDE * CURVATURE)
    np.testing.assert_allclose(state.tracking_weights, expected, rtol=1e-3)


def test_a_steady_drift_is_learnt_and_followed_without_a_lag():
    """theta* = 1 + v t with v = 2e-4 /s (0.03 a window of 4 probes): once the rate is
    significant theta_hat follows it; at the end the learnt rate is v within 5 % and
    theta_hat within 2 % of a probe amplitude of theta*(t)."""
    rate = 2e-4
    supervisor, state = _quadratic_tracker()
    rows = _hold(supervisor, state, lambda t: 1.0 + rate * t, until=2500.0, noise=0.01)
    assert rows[-1][0] == pytest.approx(2500.0)  # no new search
    assert state.tracking_stage == "drift"
    assert state.drift_rate == pytest.approx(rate, rel=0.05)
    t, theta_hat = rows[-1][0], rows[-1][1]
    assert abs(theta_hat - (1.0 + rate * t)) < 0.02 * AMPLITUDE


def test_a_still_optimum_gets_one_step_and_then_ever_rarer_probes():
    """Noise of 0.05 on y: the 0.02 offset is about 3.5 standard errors of one pair, so the
    estimate gathers over the pair and the next windows until it is significant; then one
    step to within its resolution of theta* = 1, and nothing more: theta_hat frozen, no
    drift rate, and the pause between quiet windows doubled up to probe_interval."""
    supervisor, state = _quadratic_tracker()
    rows = _hold(supervisor, state, lambda t: 1.0, until=3000.0, noise=0.05, seed=1)
    assert state.tracking_steps == 1 and state.drift_rate == 0.0
    stepped = next(k for k, (_t, theta_hat, _phase) in enumerate(rows) if theta_hat != 1.02)
    after = {theta_hat for _t, theta_hat, _phase in rows[stepped:]}
    assert len(after) == 1 and abs(after.pop() - 1.0) < 0.002
    assert state.probe_pause == supervisor.probe_interval


def test_an_optimum_beyond_a_probe_amplitude_starts_a_new_search():
    """theta* jumps by 3 probe amplitudes while tracking: the next block's fit sees it and
    the loop seeks again (the offset None), with the probe named as the trigger."""
    supervisor, state = _quadratic_tracker()
    rows = _hold(supervisor, state, lambda t: 1.0 if t < 150.0 else 1.0 + 3 * AMPLITUDE,
                 until=600.0)
    assert rows[-1][0] < 600.0 and state.last_trigger == "probe"


def _example1(duration: float, plant_change: dict, tracking: dict = TRACK, dt: float = DT):
    noisy = {**NOISY, "noise_std": NOISY["noise_std"] * math.sqrt(DT / dt)}
    return simulate(1, "scheme2", duration, dt, plant_overrides={**noisy, **plant_change},
                    controller_overrides=tracking)


def _new_searches(run) -> int:
    return int(np.sum(np.diff(run.seeking) > 0))


@pytest.fixture(scope="module")
def drift_run():
    return _example1(40000.0, {"drift_rate": 1e-5, "drift_start": 5000.0})


def test_a_slow_drift_is_tracked_within_the_issues_bounds(drift_run):
    """The issue's acceptance: mean error after 5 000 s <= 0.3 %, each of 10 000 ... 40 000 s
    <= 0.5 %, at most one new search, y lost to probing <= 0.05 % of J* on average."""
    run = drift_run
    target = THETA_STAR + np.clip(run.t - 5000.0, 0.0, None) * 1e-5
    error = np.abs(run.theta_hat - target) / target
    late = run.t > 5000.0
    assert error[late].mean() <= 0.003
    for t in (10000.0, 20000.0, 30000.0, 40000.0):
        assert error[np.searchsorted(run.t, t - 1e-6)] <= 0.005, t
    assert _new_searches(run) <= 1
    # the loss of y on the static map against sitting at theta*(t) (Example-1's map)
    objective = PlantConfig().objective()
    lost = J_STAR - objective(run.theta[late] - (target[late] - THETA_STAR))
    assert lost.mean() <= 0.0005 * J_STAR


def test_noise_alone_moves_nothing_after_the_pair():
    """A still plant with tracking on: theta_hat as it was once the pair has stepped (no
    step beyond it: a step needs STEP_SIGMAS of its window's resolution, which noise alone
    does not reach), so the noise-only error stays the settle row's 0.05 %."""
    run = _example1(40000.0, {}, dt=0.1)  # the settle row's run, at its dt
    settled = run.t > 6000.0  # settled at 4 408 s, the pair done about 880 s later
    assert np.ptp(run.theta_hat[settled]) == 0.0
    error = np.abs(run.theta_hat[settled] - THETA_STAR) / THETA_STAR
    assert error.max() < 0.001
    assert _new_searches(run) == 0


def test_a_step_shift_is_a_new_search_as_without_tracking():
    run = _example1(40000.0, {"shift_at": 20000.0, "shift": 0.3})
    assert _new_searches(run) == 1
    moved = THETA_STAR + 0.3
    assert abs(run.theta_hat[-1] - moved) / moved < 0.01


def test_a_fast_drift_is_left_to_new_searches():
    """1e-4/s moves theta* by more than a probe amplitude within a window: tracking cannot
    follow it, so probes start new searches (README), which bring theta_hat back."""
    run = _example1(40000.0, {"drift_rate": 1e-4, "drift_start": 5000.0})
    assert _new_searches(run) >= 5
    target = THETA_STAR + 35000.0 * 1e-4
    assert abs(run.theta_hat[-1] - target) / target < 0.02


@pytest.mark.parametrize(("overrides", "message"), [
    ({"probe_interval": 0.0, "probe_amplitude": 0.0},
     "parameter 'probe_tracking' = True is out of range: must be false unless probe_interval"),
    ({"settle_amplitude": 0.0, "reseek_drop": 0.0},
     "must be false unless probe_interval > 0 and settle_amplitude > 0"),
    ({"probe_interval_min": 2000.0}, "parameter 'probe_interval_min' = 2000.0 is out of "
                                     "range: must be <= probe_interval = 1000.0"),
])
def test_tracking_parameters_are_validated(overrides, message):
    params = {**node_params(shipped_params_file(1, "scheme2"), "controller"), **TRACK,
              **overrides}
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        EscConfig.from_params(params)


def test_tracking_is_refused_for_several_axes_and_by_the_batch_core():
    base = {"scheme": "scheme2", "k": 0.1, "decay_rate": 0.1, "omega_h": 1.0,
            "omega_l": 0.1, "settle_amplitude": 0.1, "probe_interval": 100.0,
            "probe_amplitude": 0.05, "probe_tracking": True}
    with pytest.raises(ConfigError, match="false with 2 axes"):
        EscConfig(**base, omega=(1.0, 1.4))
    with pytest.raises(BatchError, match="parameter 'probe_tracking' = true: the batch core"):
        BatchEsc([EscConfig(**base, omega=1.0)])


def test_a_checkpoint_taken_while_tracking_resumes_the_same_run():
    """Saved (as JSON) in the middle of a drift, restored into a new controller: the rest
    of the run equals the uninterrupted one exactly."""
    path = shipped_params_file(1, "scheme2")
    config = EscConfig.from_params({**node_params(path, "controller"), **TRACK})
    plant_config = PlantConfig.from_params({**node_params(path, "plant"), **NOISY,
                                            "drift_rate": 1e-5, "drift_start": 5000.0})
    whole, plant = make_controller(config), plant_config.build()
    times = list(step_times(DT, 12000.0))
    cut = round(10000.0 / DT)  # t = 10 000 s: tracking
    run(whole, plant, iter(times[:cut]))
    assert whole.state.tracking_stage in ("on", "drift")
    restored = make_controller(config)
    restored.set_state(json.loads(json.dumps(whole.get_state())))
    rest = []  # both fed the same y, the plant driven by the uninterrupted one
    for t_ns in times[cut:]:
        output = plant.step(whole.state.theta, DT)
        theta = whole.step(t_ns / 1e9, output.y)
        rest.append((theta, restored.step(t_ns / 1e9, output.y)))
    assert all(a == b for a, b in rest)
    assert whole.state.tracking_steps == restored.state.tracking_steps > 0


def test_simulate_replay_and_verify_take_a_tracking_run(tmp_path):
    """Recorded offline: replay recomputes every step (tracking included) and verify lists
    the tracking windows and the steps they took."""
    params = tmp_path / "tracking.yaml"
    path = shipped_params_file(1, "scheme2")
    params.write_text(yaml.safe_dump({
        "controller": {"ros__parameters": {**node_params(path, "controller"), **TRACK}},
        "plant": {"ros__parameters": {**node_params(path, "plant"), **NOISY, "dt": 0.5,
                                      "duration": 16000.0, "drift_rate": 1e-5,
                                      "drift_start": 5000.0}}}))
    out = tmp_path / "tracking.mcap"

    def cli(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "esc_ros.cli", *args], text=True,
                              capture_output=True, timeout=600)

    assert cli("simulate", "--params", str(params), "--out", str(out)).returncode == 0
    replay = cli("replay", str(out))
    assert replay.returncode == 0, replay.stdout + replay.stderr
    verify = cli("verify", str(out))
    line = next(line for line in verify.stdout.splitlines() if "tracking:" in line)
    windows, moved = int(line.split()[1]), int(line.split(", ")[1].split()[0])
    assert windows >= 2 and moved >= 1
    assert "tracking at" in verify.stdout  # the phase changes name the new phase
    assert math.isfinite(float(line.split("largest step ")[1].split()[0].rstrip(",")))


def test_a_new_probe_amplitude_while_tracking_learns_everything_again():
    """What the pair measured scales with the probe amplitude: a live change of it (or of
    probe_periods) ends the tracking probe and starts learning again; other changes keep it."""
    from dataclasses import replace

    config = shipped_config(**TRACK)
    controller = make_controller(config)
    s = controller.state
    s.phase, s.tracking_stage, s.drift_rate, s.t_last = "tracking", "drift", 1e-5, 9000.0
    controller.reconfigure(replace(config, reseek_drop=0.06))
    assert (s.phase, s.tracking_stage, s.drift_rate) == ("tracking", "drift", 1e-5)
    controller.reconfigure(replace(config, probe_amplitude=0.08))
    s = controller.state
    assert (s.phase, s.tracking_stage, s.drift_rate) == ("settled", "", 0.0)
    assert s.next_probe_at == 9000.0
