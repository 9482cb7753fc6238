"""Controller checkpoints (core/checkpoint.py): every state the next steps depend on comes
back, a restored run goes on as the original, and bad, foreign or unwritable files are
refused or leave the old one."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import PAPER, after_samples, close_the_loop, example1_run, shipped_config

from esc_ros.core import make_controller
from esc_ros.core.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from plant_sim import example_objective

J = example_objective(1)


@pytest.mark.parametrize("scheme", ["scheme1", "scheme2", "tan"])
def test_a_checkpoint_restores_every_state_the_next_steps_depend_on(tmp_path, scheme):
    """Mutation: restore drops eta, xi or the Kalman mean and covariance. The restored and
    the original controller, given the same samples, must send the same theta to the bit."""
    original = make_controller(shipped_config(scheme))
    close_the_loop(original, J, after_samples(10000))
    path = tmp_path / "state.json"
    save_checkpoint(path, original)
    restored = make_controller(shipped_config(scheme))
    load_checkpoint(path, restored)
    original.hold()  # a restore resumes like after a hold
    for k in range(10000, 12000):
        y = J(original.state.theta)
        assert restored.step(0.1 * k, y) == original.step(0.1 * k, y)


@pytest.mark.parametrize("scheme", ["scheme1", "scheme2"])
def test_checkpoint_restores_the_whole_state(tmp_path, scheme):
    path = tmp_path / "state.json"
    original = make_controller(shipped_config(scheme))
    example1_run(original, 2000.0)
    save_checkpoint(path, original)
    restored = make_controller(shipped_config(scheme))
    load_checkpoint(path, restored)
    assert restored.state.theta_hat == original.state.theta_hat
    assert restored.state.amplitude == original.state.amplitude
    if scheme == "scheme1":
        saved = json.loads(path.read_text())["state"]["kalman"]
        assert np.asarray(saved["covariance"]).shape == (3, 3)
    # the restored controller finishes the run like the uninterrupted one
    example1_run(original, 8000.0, start=2000.1)
    theta_hat = example1_run(restored, 8000.0, start=2000.1)["theta_hat"]
    assert theta_hat[-1] == pytest.approx(PAPER[1]["theta_star"], rel=0.0005)
    assert abs(theta_hat[-1] - original.state.theta_hat) < 1e-3


def test_bad_checkpoints_are_refused_with_the_reason(tmp_path):
    controller = make_controller(shipped_config())
    path = tmp_path / "state.json"
    path.write_text("{not json")
    with pytest.raises(CheckpointError, match="cannot be read"):
        load_checkpoint(path, controller)
    save_checkpoint(path, make_controller(shipped_config("scheme1")))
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
                                                      "versions 1, 2"),
])
def test_a_foreign_or_newer_file_is_refused_naming_what_it_is(tmp_path, document, message):
    path = tmp_path / "state.json"
    path.write_text(json.dumps(document))
    with pytest.raises(CheckpointError, match=f"^state_file {path}: {message}"):
        load_checkpoint(path, make_controller(shipped_config()))


def test_a_parameter_the_saving_version_did_not_have_counts_as_its_default(tmp_path):
    """An older checkpoint lacks newer read-only parameters (or the whole config): they were
    at their defaults there, so a controller at the defaults restores it, others refuse
    (scheme has no default: a file without a config is no controller's)."""
    controller = make_controller(shipped_config())
    path = tmp_path / "state.json"
    save_checkpoint(path, controller)
    document = json.loads(path.read_text())
    del document["config"]["decay_coupling"]  # read-only, default "norm"
    path.write_text(json.dumps(document))
    load_checkpoint(path, make_controller(shipped_config()))
    with pytest.raises(CheckpointError, match="made by a controller with decay_coupling = "
                                              "'norm', this one has decay_coupling = 'per_axis'"):
        load_checkpoint(path, make_controller(shipped_config(decay_coupling="per_axis")))
    del document["config"]
    path.write_text(json.dumps(document))
    with pytest.raises(CheckpointError, match="made by a controller with scheme = None, "
                                              "this one has scheme = 'scheme1'"):
        load_checkpoint(path, make_controller(shipped_config("scheme1")))


def test_a_checkpoint_is_written_beside_its_file_and_a_failed_write_leaves_the_old(
        tmp_path, monkeypatch):
    """The temporary file is a hidden one in the same folder (a rename across file systems
    is not atomic); a write that fails removes it and leaves the previous checkpoint."""
    controller = make_controller(shipped_config())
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
    scheme1 = make_controller(shipped_config("scheme1"))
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
    restored = make_controller(shipped_config("scheme1"))
    before = restored.get_state()
    with pytest.raises(CheckpointError, match=r"incompatible state \(Kalman filter state is "
                                              r"not finite\)"):
        load_checkpoint(path, restored)
    assert restored.get_state() == before


def test_a_version_1_checkpoint_taken_while_tracking_goes_on_as_its_controller_went_on(
        tmp_path):
    """A state_file written by esc_ros before the state's words were the status's (version
    1: level, track_steps, ...; test/data/checkpoint_v1_tracking.json says how it was made):
    restored by this controller, it sends what that controller sent after the checkpoint,
    tracking steps included."""
    from esc_ros.core import EscConfig
    from esc_ros.core.checkpoint import VERSION

    data = json.loads((Path(__file__).parent / "data" / "checkpoint_v1_tracking.json")
                      .read_text())
    assert data["checkpoint"]["version"] == 1 < VERSION
    path = tmp_path / "state.json"
    path.write_text(json.dumps(data["checkpoint"]))
    controller = make_controller(EscConfig.from_params(data["checkpoint"]["config"]))
    load_checkpoint(path, controller)
    assert controller.state.tracking_stage == data["checkpoint"]["state"]["track_stage"]
    assert controller.status.settled_level == data["checkpoint"]["state"]["level"]
    dt, cut, every = data["dt"], data["cut"], data["every"]
    noise = 0.05 * np.random.default_rng(3).standard_normal(data["end"])
    theta, sent = controller.state.theta, []
    for k in range(cut, data["end"]):
        y = J(theta - max(k * dt - 5000.0, 0.0) * 1e-5) + noise[k]
        theta = controller.step(k * dt, float(y))
        if (k - cut) % every == 0:
            sent.append(theta)
    assert sent == data["sent"]
    assert controller.status.tracking_steps == data["tracking_steps"] > \
        data["checkpoint"]["state"]["track_steps"]
