"""Several parameters at once (core/axes.py): offline claims of the vector schemes.

References are the maps' own optima (given in the shipped params files and the tests), not
the code under test; the one-axis claim is checked against the reference bags, recorded before
axes existed, bit for bit.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from esc_ros.analysis.replay import controller_config, replay
from esc_ros.core import ConfigError, EscConfig, make_controller
from esc_ros.core.axes import check_frequencies, number_text, propose_frequencies
from esc_ros.core.checkpoint import load_checkpoint, save_checkpoint
from esc_ros.offline.loop import run, step_times
from esc_ros.params import node_params, shipped_file
from esc_ros.recording.reader import read_run
from plant_sim.config import PlantConfig

BAGS = Path(__file__).resolve().parents[1] / "bags"


def _closed_loop(controller_params: dict, plant_params: dict, every: int = 10):
    """(controller, plant config, theta rows every ``every`` steps) of one offline run."""
    plant = PlantConfig.from_params(plant_params)
    controller = make_controller(EscConfig.from_params(controller_params))
    rows = []
    run(controller, plant.build(), step_times(plant.dt, plant.duration),
        lambda s: rows.append(np.array(s.signals.theta)) if s.step % every == 0 else None)
    return controller, plant, np.array(rows)


def _shipped(name: str) -> tuple[dict, dict]:
    path = shipped_file(name)
    return node_params(path, "controller"), node_params(path, "plant")


# the shipped files, and each with the other proposed scheme (its own gamma: scheme-1's
# measure is |J'|, scheme-2's |xi| ~ a |J'| / 2)
RUNS = [("quadratic2_scheme2", {}), ("quadratic3_scheme1", {}),
        ("quadratic2_scheme2", {"scheme": "scheme1", "gamma": 10.0}),
        ("quadratic3_scheme1", {"scheme": "scheme2", "gamma": 200.0})]


@pytest.mark.parametrize(("name", "overrides"), RUNS,
                         ids=["2-D scheme2", "3-D scheme1", "2-D scheme1", "3-D scheme2"])
def test_the_multi_axis_runs_converge_and_stop_dithering(name, overrides):
    controller_params, plant_params = _shipped(name)
    controller, plant, thetas = _closed_loop({**controller_params, **overrides}, plant_params)
    star = plant.optimum(plant.duration)
    state = controller.state
    assert np.linalg.norm(state.theta_hat - star) < 0.01 * np.linalg.norm(star)
    assert np.all(state.amplitude < 1e-3)  # from a0 = 0.1
    last = thetas[-100:]  # the last 100 s
    assert np.all(last.max(axis=0) - last.min(axis=0) < 0.005)  # vs 2 a0 = 0.2 dithered


def test_classical_keeps_its_dither_on_every_axis():
    controller_params, plant_params = _shipped("quadratic2_scheme2")
    controller_params.update(scheme="classical")
    controller_params.pop("decay_rate"), controller_params.pop("gamma")
    controller, plant, thetas = _closed_loop(controller_params, plant_params)
    assert np.all(controller.state.amplitude == 0.1)
    last = thetas[-100:]
    assert np.all(last.max(axis=0) - last.min(axis=0) > 0.19)  # about 2 a0 on each axis
    star = plant.optimum(plant.duration)
    assert np.linalg.norm(controller.state.theta_hat - star) < 0.05 * np.linalg.norm(star)


def test_the_curved_valley_is_followed_to_its_optimum():
    """Rosenbrock-like: from a start in the valley, along it to the optimum at the centre."""
    centre = [0.5, -0.3]
    start = [c - 1.0 for c in centre]  # u = (0, 0): on the valley floor u2 = u1^2
    plant = {"model": "rosenbrock", "centre": centre, "peak": 1.0, "valley": 10.0,
             "lag_tau": 0.5, "noise_std": 0.0002, "x0": start, "dt": 0.25,
             "duration": 20000.0}
    controller = {"scheme": "scheme2", "omega": [1.0, 1.8], "a0": 0.05, "theta_hat0": start,
                  "k": 1.0, "omega_h": 0.1, "omega_l": 0.03, "decay_rate": 0.0003,
                  "gamma": 200.0}
    result, plant_config, _ = _closed_loop(controller, plant)
    assert np.linalg.norm(np.array(start) - centre) > 1.0
    assert np.linalg.norm(result.state.theta_hat - centre) < 0.01 * np.linalg.norm(centre)


def test_norm_coupling_keeps_an_axis_dithering_while_another_still_moves():
    """Axis 1 starts at its own optimum and axis 2 far from it: by its own measure axis 1
    would stop searching (per_axis); by the norm it keeps its dither until both are done."""
    plant = {"model": "quadratic", "centre": [0.0, 1.0], "peak": 1.0,
             "hessian": [-1.0, 0.0, 0.0, -1.0], "x0": [0.0], "dt": 0.1, "duration": 300.0}
    amplitudes = {}
    for coupling in ("norm", "per_axis"):
        controller = {"scheme": "scheme2", "omega": [1.0, 1.8], "a0": 0.1, "k": 0.2,
                      "omega_h": 0.2, "omega_l": 0.1, "decay_rate": 0.05, "gamma": 200.0,
                      "decay_coupling": coupling}
        result, _, _ = _closed_loop(controller, plant)
        amplitudes[coupling] = result.state.amplitude
    assert amplitudes["norm"][0] > 5 * amplitudes["per_axis"][0]
    assert amplitudes["norm"][0] == amplitudes["norm"][1]  # one measure for both


@pytest.mark.parametrize(("omegas", "omega_l", "message"), [
    # each exactly at its limit (tolerance 0.1 x 1.25 = 0.125, all binary fractions): refused
    ((1.25, 1.375), None, "parameter 'omega': omega[1] = 1.25, omega[2] = 1.375 are not "
     "distinct (they must differ by more than 0.125 rad/s)"),
    ((1.25, 2.625), None, "parameter 'omega': omega[2] = 2.625, omega[1] = 1.25: omega[2] is "
     "twice omega[1] (within 0.125 rad/s), so the second harmonic of axis 1 reads as a "
     "gradient of axis 2"),
    ((3.125, 1.25, 1.75), None, "parameter 'omega': omega[1] = 3.125, omega[2] = 1.25, "
     "omega[3] = 1.75: omega[1] = omega[2] + omega[3] (within 0.125 rad/s), so their product "
     "in y reads as a gradient of axis 1"),
    ((1.25, 1.75, 3.125), None, "parameter 'omega': omega[1] = 1.25, omega[2] = 1.75, "
     "omega[3] = 3.125: omega[1] = omega[3] - omega[2] (within 0.125 rad/s), so their "
     "product in y reads as a gradient of axis 1"),
    ((1.0, 1.5), 0.5, "parameter 'omega_l' = 0.5 must be below the smallest difference of "
     "the dither frequencies, 0.5 rad/s (omega[1] = 1, omega[2] = 1.5), or the low-pass lets "
     "one axis's dither into the other's gradient"),
    ((1.0, 1.7, 1.2), 0.2, "parameter 'omega_l' = 0.2 must be below the smallest difference "
     "of the dither frequencies, 0.2 rad/s (omega[1] = 1, omega[3] = 1.2), or the low-pass "
     "lets one axis's dither into the other's gradient"),
])
def test_a_refused_frequency_set_says_which_axes_and_why_at_the_limit_too(omegas, omega_l,
                                                                           message):
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        check_frequencies(omegas, omega_l)


@pytest.mark.parametrize(("omegas", "omega_l", "named"), [
    ((1.0, 1.05), 0.01, "omega[1] = 1, omega[2] = 1.05 are not distinct"),
    ((1.0, 2.0), 0.01, "omega[2] is twice omega[1]"),
    ((1.0, 1.5, 2.5), 0.01, "omega[1] = omega[3] - omega[2]"),  # a sum is a difference
    ((1.0, 1.7, 0.7), 0.01, "omega[1] = omega[2] - omega[3]"),
    ((1.0, 1.5), 0.6, "'omega_l' = 0.6 must be below the smallest difference"),
])
def test_colliding_dither_frequencies_are_refused_naming_them(omegas, omega_l, named):
    with pytest.raises(ValueError, match=re.escape(named)):
        check_frequencies(omegas, omega_l)
    with pytest.raises(ConfigError, match="omega"):
        EscConfig(scheme="scheme2", omega=omegas, k=1.0, omega_h=0.1, omega_l=omega_l,
                  decay_rate=0.01)


@pytest.mark.parametrize("n", range(2, 9))
def test_the_proposed_frequencies_pass_the_check(n):
    omegas = propose_frequencies(n, 0.5)
    spacing = min(b - a for a, b in zip(omegas, omegas[1:], strict=False))
    check_frequencies(omegas, 0.9 * spacing)
    for i, w in enumerate(omegas):  # no double, sum or difference on another (brute force)
        others = [x for j, x in enumerate(omegas) if j != i]
        combinations = [2 * x for x in others] + [a + b for a in others for b in others] + \
            [abs(a - b) for a in others for b in others if a != b]
        assert min(abs(w - c) for c in combinations) > 0.1 * min(omegas)


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_the_proposed_frequencies_span_base_to_1_8_base_evenly(n):
    """As the README says: n frequencies in [base, 1.8 base], evenly spaced (base alone for
    one axis)."""
    omegas = propose_frequencies(n, 0.5)
    expected = [0.5] if n == 1 else [0.5 + 0.4 * i / (n - 1) for i in range(n)]
    assert omegas == pytest.approx(expected, rel=1e-15)
    assert all(type(w) is float for w in omegas)


def test_the_low_pass_spacing_rule_binds_only_schemes_that_have_the_low_pass():
    """Tan et al. has no low-pass filter: its omega_l (unused, as a shared params file may
    carry it) cannot collide with the dither spacing; scheme-2's can."""
    params = dict(omega=[1.0, 1.2], k=0.1, decay_rate=0.01, omega_l=0.5)
    assert EscConfig.from_params({"scheme": "tan", **params}).axes == 2
    with pytest.raises(ConfigError, match="'omega_l' = 0.5 must be below the smallest"):
        EscConfig.from_params({"scheme": "scheme2", "omega_h": 0.1, **params})


def test_numbers_in_logs_and_summaries_have_six_significant_digits():
    assert number_text(0.875771234) == "0.875771"
    assert number_text(1.5e-7) == "1.5e-07" and number_text(np.float64(2.0)) == "2"
    assert number_text(np.array(3.25)) == "3.25"  # numpy's 0-d array: a number
    assert number_text([1.0, -2.5e-9]) == "[1, -2.5e-09]"
    assert number_text(np.array([0.1, 0.2]), ".3f") == "[0.100, 0.200]"


@pytest.mark.parametrize(("n", "base"), [(0, 0.5), (-1, 0.5), (2, 0.0), (2, -1.0),
                                         (1, math.inf), (1, math.nan)])
def test_proposing_frequencies_needs_an_axis_and_a_positive_base(n, base):
    with pytest.raises(ValueError, match=re.escape(
            f"need n >= 1 axes and a base frequency > 0 (got n = {n}, base = {base!r})")):
        propose_frequencies(n, base)


@pytest.mark.parametrize(("overrides", "message"), [
    ({"a0": [0.1, 0.1, 0.1]}, "'omega' has 2 value(s) but 'a0' has 3"),
    ({"axis_names": ["x"]}, "'axis_names' has 1 value(s)"),
    ({"axis_names": ["x", "x"]}, "the names must differ"),
    ({"theta_max": [1.0, -1.0], "theta_min": -0.5}, "'theta_max'"),
    ({"k_prime": 1.0, "delta": 0.1, "k": None}, "normalized gains need one dither frequency"),
])
def test_lists_that_do_not_fit_are_refused_naming_the_parameter(overrides, message):
    params = {"scheme": "scheme2", "omega": [1.0, 1.8], "k": 1.0, "omega_h": 0.2,
              "omega_l": 0.1, "decay_rate": 0.002, **overrides}
    with pytest.raises(ConfigError, match=re.escape(message)):
        EscConfig.from_params({k: v for k, v in params.items() if v is not None})


def test_limits_and_anti_windup_act_per_axis():
    """theta_max on axis 1 only: axis 1 clamps, theta_hat_1 does not wind past the limit and
    a_1 does not decay while clamped; axis 2 converges as if alone."""
    controller_params, plant_params = _shipped("quadratic2_scheme2")
    controller_params["theta_max"] = [0.3, math.inf]
    plant_params["hessian"] = [-2.0, 0.0, 0.0, -1.0]  # separable
    plant = PlantConfig.from_params(plant_params)
    controller = make_controller(EscConfig.from_params(controller_params))
    rows = []
    run(controller, plant.build(), step_times(plant.dt, plant.duration),
        lambda s: rows.append((*controller.state.theta, *controller.state.theta_hat,
                               *controller.state.amplitude, *controller.state.windup)))
    theta1, _theta2, theta_hat1, theta_hat2, a1, a2, windup1, windup2 = np.array(rows).T
    assert theta1.max() <= 0.3 and theta_hat1.max() <= 0.3
    clamped = np.flatnonzero(windup1[:-1] != 0)
    assert clamped.size > 1000 and not np.any(windup2)
    np.testing.assert_array_equal(a1[clamped + 1], a1[clamped])  # no decay while clamped
    assert np.all(np.diff(a2) <= 0) and a2[-1] < a1[-1]  # axis 2 decays on its own
    assert theta_hat2[-1] == pytest.approx(-0.3, abs=0.003)


def test_a_vector_checkpoint_round_trip_is_exact(tmp_path):
    controller_params, plant_params = _shipped("quadratic3_scheme1")
    plant_params["duration"] = 300.0
    first, plant, _ = _closed_loop(controller_params, plant_params)
    save_checkpoint(tmp_path / "state.json", first)
    second = make_controller(EscConfig.from_params(controller_params))
    load_checkpoint(tmp_path / "state.json", second)
    for name in ("theta_hat", "amplitude", "xi", "gradient_estimate"):
        np.testing.assert_array_equal(getattr(second.state, name), getattr(first.state, name))
    np.testing.assert_array_equal(second.estimator.get_state()["covariance"],
                                  first.estimator.get_state()["covariance"])
    # both go on identically from the same sample (a restore resumes like after a hold)
    first.hold()
    t = first.state.t_last + 0.1
    np.testing.assert_array_equal(first.step(t, 0.9), second.step(t, 0.9))


@pytest.mark.parametrize("name", ["quadratic2_scheme2", "quadratic3_scheme1"])
def test_a_restored_vector_checkpoint_saves_back_as_the_held_original(tmp_path, name):
    """Restoring is saving undone, then a hold (the restored controller resumes bumplessly):
    its own checkpoint is, byte for byte, that of the original after a hold (per-axis values
    as lists, the other fields as the numbers they were). Saved with one axis clamped, so
    the anti-windup state is not zero; both take the next sample alike."""
    controller_params, plant_params = _shipped(name)
    plant_params["duration"] = 300.0
    axes = len(controller_params["omega"])
    controller_params["theta_max"] = [0.1, *[1e9] * (axes - 1)]  # axis 0's optimum is above
    first, _plant, _ = _closed_loop(controller_params, plant_params)
    t = first.state.t_last
    while not first.state.windup[0]:  # the dither's half period above the limit
        t += 0.1
        first.step(t, 0.9)
    assert first.state.windup.tolist() == [1, *[0] * (axes - 1)]
    save_checkpoint(tmp_path / "saved.json", first)
    second = make_controller(EscConfig.from_params(controller_params))
    load_checkpoint(tmp_path / "saved.json", second)
    first.hold()
    save_checkpoint(tmp_path / "held.json", first)
    save_checkpoint(tmp_path / "restored.json", second)
    assert (tmp_path / "restored.json").read_text() == (tmp_path / "held.json").read_text()
    t += 0.1
    np.testing.assert_array_equal(second.step(t, 0.9), first.step(t, 0.9))


@pytest.mark.parametrize("bag", ["example1_scheme1", "example1_scheme2", "example1_tan"])
def test_one_axis_is_bit_identical_to_the_recordings_made_before_axes(bag):
    run_ = read_run(BAGS / f"{bag}.mcap")
    differences = replay(run_, controller_config(run_, None)).differences
    assert all(d.largest == 0.0 for d in differences.values()), differences


def test_a_moved_optimum_of_two_axes_is_found_again_after_settling():
    """Settle and seek again on the whole vector: settled, the drop after the map moves
    by (0.2, 0.1) starts one new search, which settles at the new optimum."""
    controller_params, plant_params = _shipped("quadratic2_scheme2")
    controller_params.update(settle_amplitude=0.002, reseek_drop=0.005)
    plant_params.update(shift_at=3000.0, shift=[0.2, 0.1], duration=6000.0, dt=0.2)
    plant = PlantConfig.from_params(plant_params)
    controller = make_controller(EscConfig.from_params(controller_params))
    changes = []
    run(controller, plant.build(), step_times(plant.dt, plant.duration),
        lambda s: changes.append((s.t_ns / 1e9, s.signals.phase))
        if not changes or changes[-1][1] != s.signals.phase else None)
    assert [phase for _, phase in changes] == ["seeking", "settled", "seeking", "settled"]
    assert 3000.0 < changes[2][0] < 3010.0  # the drop is seen within seconds
    moved = np.array([0.7, -0.2])  # centre (0.5, -0.3) + shift, by hand
    np.testing.assert_allclose(plant.optimum(6000.0), moved)
    assert np.linalg.norm(controller.state.theta_hat - moved) < 0.01 * np.linalg.norm(moved)
    assert np.all(controller.state.amplitude == 0.0)  # held: no dither while settled


def test_a_two_axis_recording_is_plotted_per_axis_and_as_a_path(tmp_path):
    from esc_ros.analysis.plot import plot_runs
    from esc_ros.cli import main as cli

    out = tmp_path / "axes.mcap"
    assert cli(["simulate", "--params", str(shipped_file("quadratic2_scheme2")),
                "--duration", "200", "--out", str(out)]) == 0
    shown = plot_runs([read_run(out)], tmp_path / "axes.png")
    assert shown == ["axis x1", "axis x2", "/y", "/controller/amplitude", "path"]
    assert (tmp_path / "axes.png").stat().st_size > 10_000


@pytest.mark.parametrize("text", ["0.5 -0.3", "0.5,-0.3", "0.5, -0.3"])
def test_verify_takes_a_vector_theta_star_and_judges_the_run_as_the_plant_s_own(tmp_path,
                                                                                 text, capsys):
    """--theta-star with one number per axis (spaces or commas) gives the same report as
    the optimum the recording's plant metadata names (0.5, -0.3 for quadratic2)."""
    import json

    from esc_ros.cli import main as cli

    out = tmp_path / "axes.mcap"
    assert cli(["simulate", "--params", str(shipped_file("quadratic2_scheme2")),
                "--duration", "200", "--out", str(out)]) == 0
    capsys.readouterr()
    assert cli(["verify", str(out), "--json"]) == 0
    own = json.loads(capsys.readouterr().out)
    assert cli(["verify", str(out), "--json", "--theta-star", text]) == 0
    given = json.loads(capsys.readouterr().out)
    assert given["theta_star"] == [0.5, -0.3]
    assert given["final"]["error"] == own["final"]["error"]
    assert cli(["verify", str(out), "--theta-star", "0.5 -0.3 0.1"]) == 2  # 3 for 2 axes


def test_plot_draws_a_given_theta_star_on_each_axis_of_a_run_without_plant_metadata(
        tmp_path, monkeypatch):
    """A user's own plant records no metadata of ours: --theta-star gives the optimum the
    axis panels mark (here as the recorded plant's, 0.5 and -0.3)."""
    from matplotlib.axes import Axes

    from esc_ros.analysis.plot import plot_runs
    from esc_ros.cli import main as cli

    out = tmp_path / "axes.mcap"
    assert cli(["simulate", "--params", str(shipped_file("quadratic2_scheme2")),
                "--duration", "50", "--out", str(out)]) == 0
    run = read_run(out)
    run.metadata.pop("plant")
    drawn = []
    original = Axes.axhline
    monkeypatch.setattr(Axes, "axhline", lambda ax, y=0, *a, **k: (
        drawn.append((y, k.get("label"))), original(ax, y, *a, **k))[1])
    plot_runs([run], tmp_path / "none.png")
    assert not [y for y, label in drawn if label == "theta*"]
    plot_runs([run], tmp_path / "given.png", theta_star=(0.5, -0.3))
    assert [y for y, label in drawn if label == "theta*"] == [0.5, -0.3]
