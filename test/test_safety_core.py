"""Limits, anti-windup, hold/resume, live reconfiguration and checkpoints of the core."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import PAPER, after_samples, close_the_loop

from esc_ros.core import EscConfig, SampleRejected, make_controller
from esc_ros.core.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from esc_ros.params import node_params, shipped_params_file
from esc_ros.simulation import run, step_times
from plant_sim import ExamplePlant, example_objective


def _config(scheme="scheme2", **overrides) -> EscConfig:
    params = node_params(shipped_params_file(1, scheme), "controller")
    return EscConfig.from_params({**params, **overrides})


def _run(controller, duration, start=0.0, plant=None):
    plant = plant or ExamplePlant(example_objective(1))
    rows = []
    run(controller, plant, (start * 1e9 + t for t in step_times(0.1, duration)),
        lambda s: rows.append((s.t_ns / 1e9, s.signals.theta, s.signals.theta_hat,
                               s.signals.amplitude)))
    return np.array(rows).T


def test_theta_never_exceeds_theta_max_and_theta_hat_does_not_wind_up():
    theta_max = 0.5  # below theta* = 0.87577: the optimum is out of reach
    controller = make_controller(_config(theta_max=theta_max))
    t, theta, theta_hat, amplitude = _run(controller, 6000.0)
    assert theta.max() <= theta_max
    # Without anti-windup theta_hat would integrate towards theta* and beyond the limit.
    assert theta_hat.max() < theta_max + 0.05
    unlimited = _run(make_controller(_config()), 6000.0)
    assert unlimited[2][-1] == pytest.approx(PAPER[1]["theta_star"], rel=0.01)


def test_slew_rate_bounds_every_step():
    controller = make_controller(_config(slew_rate=0.01))
    t, theta, *_ = _run(controller, 500.0)
    assert np.max(np.abs(np.diff(theta)) / np.diff(t)) <= 0.01 + 1e-12
    steps = np.diff(theta)
    assert steps.min() < 0.0 < steps.max()  # it follows the dither down and up, only slower
    # a limit no step reaches (theta moves at most ~1/s here) changes nothing
    unlimited = _run(make_controller(_config()), 500.0)[1]
    assert np.max(np.abs(np.diff(unlimited)) / 0.1) < 5.0
    np.testing.assert_array_equal(_run(make_controller(_config(slew_rate=5.0)), 500.0)[1],
                                  unlimited)


def test_hold_stops_the_dither_and_resume_is_bumpless():
    controller = make_controller(_config())
    j = example_objective(1)
    close_the_loop(controller, j, after_samples(3000))
    frozen = controller.get_state()
    held = controller.hold()
    assert held == frozen["theta_hat"]
    theta = controller.step(300.0 + 20.0, j(held))  # after 20 s without samples
    assert theta == pytest.approx(frozen["theta_hat"], abs=1e-12)  # dither restarts at 0
    assert controller.state.amplitude == frozen["amplitude"]  # nothing decayed in the gap
    following = controller.step(320.1, j(theta))
    assert abs(following - theta) < 0.02  # leaves theta_hat smoothly


def test_live_gain_change_does_not_move_theta():
    controller = make_controller(_config())
    j = example_objective(1)
    close_the_loop(controller, j, after_samples(1000))
    before = controller.state.theta
    controller.reconfigure(_config(k_prime=30.0, lambda_prime=2.0))
    assert controller.state.theta == before
    assert controller.config.k == pytest.approx(0.1 * 0.02 * 30.0)
    with pytest.raises(ValueError, match="'omega' cannot change"):
        controller.reconfigure(_config(omega=0.2))


@pytest.mark.parametrize("scheme", ["scheme1", "scheme2"])
def test_checkpoint_restores_the_whole_state(tmp_path, scheme):
    path = tmp_path / "state.json"
    original = make_controller(_config(scheme))
    _run(original, 2000.0)
    save_checkpoint(path, original)
    restored = make_controller(_config(scheme))
    load_checkpoint(path, restored)
    assert restored.state.theta_hat == original.state.theta_hat
    assert restored.state.amplitude == original.state.amplitude
    if scheme == "scheme1":
        saved = json.loads(path.read_text())["state"]["kalman"]
        assert np.asarray(saved["covariance"]).shape == (3, 3)
    # the restored controller finishes the run like the uninterrupted one
    _run(original, 8000.0, start=2000.1)
    _, _, theta_hat, _ = _run(restored, 8000.0, start=2000.1)
    assert theta_hat[-1] == pytest.approx(PAPER[1]["theta_star"], rel=0.0005)
    assert abs(theta_hat[-1] - original.state.theta_hat) < 1e-3


def test_bad_checkpoints_are_refused_with_the_reason(tmp_path):
    controller = make_controller(_config())
    path = tmp_path / "state.json"
    path.write_text("{not json")
    with pytest.raises(CheckpointError, match="cannot be read"):
        load_checkpoint(path, controller)
    save_checkpoint(path, make_controller(_config("scheme1")))
    with pytest.raises(CheckpointError, match="scheme = 'scheme1', this one has scheme = "
                                              "'scheme2'"):
        load_checkpoint(path, controller)
    document = json.loads(path.read_text())
    document["config"]["scheme"] = "scheme2"
    document["state"]["theta_hat"] = math.nan
    path.write_text(json.dumps(document))
    before = controller.get_state()
    with pytest.raises(CheckpointError, match=r"incompatible state \(theta_hat is not finite\)"):
        load_checkpoint(path, controller)
    assert controller.get_state() == before


@pytest.mark.parametrize(("document", "message"), [
    ([1, 2], "not an esc_ros checkpoint"),
    ({"format": "rosbag2", "version": 1}, "not an esc_ros checkpoint"),
    ({"format": "esc_ros-checkpoint", "version": 99}, "version 99, this controller reads "
                                                      "version 1"),
])
def test_a_foreign_or_newer_file_is_refused_naming_what_it_is(tmp_path, document, message):
    path = tmp_path / "state.json"
    path.write_text(json.dumps(document))
    with pytest.raises(CheckpointError, match=f"^state_file {path}: {message}"):
        load_checkpoint(path, make_controller(_config()))


def test_a_parameter_the_saving_version_did_not_have_counts_as_its_default(tmp_path):
    """An older checkpoint lacks newer read-only parameters (or the whole config): they were
    at their defaults there, so a controller at the defaults restores it, others refuse
    (scheme has no default: a file without a config is no controller's)."""
    controller = make_controller(_config())
    path = tmp_path / "state.json"
    save_checkpoint(path, controller)
    document = json.loads(path.read_text())
    del document["config"]["decay_coupling"]  # read-only, default "norm"
    path.write_text(json.dumps(document))
    load_checkpoint(path, make_controller(_config()))
    with pytest.raises(CheckpointError, match="made by a controller with decay_coupling = "
                                              "'norm', this one has decay_coupling = 'per_axis'"):
        load_checkpoint(path, make_controller(_config(decay_coupling="per_axis")))
    del document["config"]
    path.write_text(json.dumps(document))
    with pytest.raises(CheckpointError, match="made by a controller with scheme = None, "
                                              "this one has scheme = 'scheme1'"):
        load_checkpoint(path, make_controller(_config("scheme1")))


def test_a_checkpoint_is_written_beside_its_file_and_a_failed_write_leaves_the_old(
        tmp_path, monkeypatch):
    """The temporary file is a hidden one in the same folder (a rename across file systems
    is not atomic); a write that fails removes it and leaves the previous checkpoint."""
    controller = make_controller(_config())
    path = tmp_path / "state.json"
    save_checkpoint(path, controller)
    previous = path.read_text()
    renames = []
    monkeypatch.setattr("os.replace", lambda source, target: renames.append(
        (Path(source), Path(target))) or (_ for _ in ()).throw(OSError("disk full")))
    controller.step(0.0, 1.0)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(path, controller)
    (source, target), = renames
    assert target == path and source.parent == tmp_path
    assert source.name.startswith(".state.json.")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.json"]
    assert path.read_text() == previous


@pytest.mark.parametrize("part", ["mean", "covariance"])
def test_a_checkpoint_with_a_kalman_state_that_is_not_finite_is_refused(tmp_path, part):
    """Either half of the Kalman state alone not finite is enough to refuse the file."""
    scheme1 = make_controller(_config("scheme1"))
    j = example_objective(1)
    close_the_loop(scheme1, j, after_samples(100))
    path = tmp_path / "state.json"
    save_checkpoint(path, scheme1)
    document = json.loads(path.read_text())
    kalman = document["state"]["kalman"]
    if part == "mean":
        kalman["mean"][0] = math.inf
    else:
        kalman["covariance"][1][1] = math.nan
    path.write_text(json.dumps(document))
    restored = make_controller(_config("scheme1"))
    before = restored.get_state()
    with pytest.raises(CheckpointError, match=r"incompatible state \(Kalman filter state is "
                                              r"not finite\)"):
        load_checkpoint(path, restored)
    assert restored.get_state() == before


@pytest.mark.parametrize("scheme", ["scheme1", "scheme2", "tan"])
@pytest.mark.parametrize("keep_theta_hat", [False, True])
def test_reset_starts_the_search_again_as_a_new_controller_would(scheme, keep_theta_hat):
    """``~/reset``: every state a fresh controller has (scheme-1's Kalman estimate too), with
    time going on from where it was, and theta_hat kept only when asked for."""
    j = example_objective(1)
    controller = make_controller(_config(scheme))
    close_the_loop(controller, j, after_samples(3000))
    t_last, theta_hat = controller.state.t_last, controller.state.theta_hat
    if keep_theta_hat:
        controller.reset(keep_theta_hat=True)
    else:
        controller.reset()  # ~/reset's default: theta_hat goes back too
    fresh = make_controller(_config(scheme, **({"theta_hat0": theta_hat}
                                               if keep_theta_hat else {})))
    assert controller.get_state() == {**fresh.get_state(), "t_last": t_last}
    with pytest.raises(SampleRejected):  # time still only goes forward
        controller.step(t_last, 10.0)
    for k in range(1, 200):  # the same sample intervals (to rounding: other clock values)
        y = j(fresh.state.theta)
        assert controller.step(t_last + 0.1 * k, y) == pytest.approx(fresh.step(0.1 * k, y),
                                                                     abs=1e-12)


def test_a_new_scheme1_search_restarts_its_estimate_at_the_settled_level():
    """psi = (0, 0, J) with P = p0 I, as eq. (5)'s filter starts, J at the settled level; with
    no level (a new search while seeking) J starts at 0."""
    j = example_objective(1)
    controller = make_controller(_config("scheme1", settle_amplitude=0.02, kalman_p0=2.0))
    assert controller.estimator.get_state() == {"mean": [0.0, 0.0, 0.0],
                                                "covariance": (2.0 * np.eye(3)).tolist()}
    close_the_loop(controller, j, lambda c: c.phase == "settled")
    level = controller.state.level
    controller.seek()
    assert controller.state.eta == level  # the high-pass restarts there too, as in scheme-2
    restarted = controller.estimator.get_state()
    assert restarted["mean"] == [0.0, 0.0, level]
    assert restarted["covariance"] == (2.0 * np.eye(3)).tolist()
    assert controller.state.gradient_estimate == 0.0
    close_the_loop(controller, j, after_samples(controller.state.samples + 1))
    controller.seek()  # now seeking: no settled level
    assert controller.estimator.get_state()["mean"] == [0.0, 0.0, 0.0]


@pytest.mark.parametrize("dt", [0.1, 1.0])
def test_new_kalman_noise_densities_apply_from_the_next_sample_with_the_estimate_kept(dt):
    """Whatever the sample interval was (1 s included, as in the reference bags), the next
    one is discretized with the new densities."""
    j = example_objective(1)
    live = make_controller(_config("scheme1"))
    close_the_loop(live, j, after_samples(500), dt)
    estimate = live.estimator.get_state()
    changed = _config("scheme1", kalman_q=[0.1, 0.1, 0.001], kalman_r=0.05)
    reference = make_controller(changed)  # the new densities from the start, same state
    reference.set_state(live.get_state())
    live.reconfigure(changed)
    assert live.estimator.get_state() == estimate
    for k in range(500, 600):
        y = j(live.state.theta)
        assert live.step(dt * k, y) == reference.step(dt * k, y)
        assert live.state.gradient_estimate == reference.state.gradient_estimate


def test_a_hold_sends_theta_hat_within_the_limits_and_so_nothing_is_clamped():
    """Held, theta = theta_hat (within the limits): no dither pushes into a limit, so the
    anti-windup memory of the last clamped sample is cleared with it."""
    controller = make_controller(_config(theta_max=0.5))
    j = example_objective(1)
    close_the_loop(controller, j, lambda c: c.state.windup == 1)  # clamped at theta_max
    assert controller.hold() == min(controller.state.theta_hat, 0.5)
    assert controller.get_state()["windup"] == 0


@pytest.mark.parametrize("xi", [1.0, -1.0], ids=["into the limit", "away from it"])
def test_anti_windup_stops_only_the_increments_into_a_clamped_limit(xi):
    """The last theta was clamped at theta_max (windup +1): an increment of theta_hat towards
    the limit is dropped, one away from it (xi < 0: the gradient says go down) is not, and
    the amplitude does not decay while clamped."""
    controller = make_controller(_config(theta_max=0.5))
    close_the_loop(controller, example_objective(1), after_samples(10))
    s = controller.state
    s.windup, s.xi = 1, xi
    theta_hat, amplitude = s.theta_hat, s.amplitude
    controller.step(s.t_last + 0.1, 10.0)
    if xi > 0:
        assert s.theta_hat == theta_hat
    else:
        assert s.theta_hat < theta_hat
    assert s.amplitude == amplitude


def _two_axes(**limits) -> EscConfig:
    return EscConfig(scheme="scheme2", omega=(0.5, 0.7), k=0.1, omega_h=0.05, omega_l=0.05,
                     decay_rate=0.01, a0=0.2, **limits)


def test_anti_windup_of_several_axes_acts_on_the_clamped_axis_alone():
    """Axis 1 clamped from above, axis 2 free, both integrating upwards: axis 1's theta_hat
    and amplitude are held, axis 2's move on (its amplitude decays)."""
    controller = make_controller(_two_axes(theta_max=(0.1, math.inf)))
    for k in range(10):
        controller.step(0.1 * k, 1.0)
    s = controller.state
    s.windup, s.xi = np.array([1, 0]), np.array([1.0, 1.0])
    theta_hat, amplitude = s.theta_hat.copy(), s.amplitude.copy()
    controller.step(s.t_last + 0.1, 1.0)
    assert s.theta_hat[0] == theta_hat[0] and s.theta_hat[1] > theta_hat[1]
    assert s.amplitude[0] == amplitude[0] and s.amplitude[1] < amplitude[1]


def test_limits_are_validated():
    from esc_ros.core import ConfigError

    with pytest.raises(ConfigError, match="'theta_max' = 0.0 is out of range: must be > "
                                          "theta_min = 1.0"):
        _config(theta_min=1.0, theta_max=0.0)
    with pytest.raises(ConfigError, match="'slew_rate' = 0.0"):
        _config(slew_rate=0.0)
    with pytest.raises(ConfigError, match="'theta_min' = nan"):
        _config(theta_min=math.nan)


def test_a_rejected_sample_says_what_was_wrong_with_it():
    controller = make_controller(_config())
    with pytest.raises(SampleRejected, match=r"^sample \(t=0\.0, y=nan\) is not finite$"):
        controller.step(0.0, math.nan)
    controller.step(1.0, 10.0)
    with pytest.raises(SampleRejected, match=r"^sample time t=1\.0 does not advance past the "
                                             r"previous 1\.0$"):
        controller.step(1.0, 10.0)


def test_a_fresh_controller_is_unclamped_with_a_value_per_axis():
    """Before any sample: nothing clamped (diagnostics say so), and with two axes every
    per-axis signal, the gradient estimate included, is an array of two."""
    one = make_controller(_config(theta_max=0.5))
    assert one.state.windup == 0 and not one.clamped
    two = make_controller(_two_axes(theta_max=(1.0, 1.0)))
    assert two.state.windup.tolist() == [0, 0] and not two.clamped
    assert np.isnan(two.signals.gradient_estimate).tolist() == [True, True]


def test_a_scheme_class_refuses_another_schemes_config():
    from esc_ros.core.scheme2 import Scheme2

    with pytest.raises(ValueError, match="^Scheme2 needs scheme 'scheme2'$"):
        Scheme2(_config("scheme1"))
