"""``esc_ros verify`` on what users watch: the loss of y against y*, the time the period mean
of y stays within 1 % and 0.1 % of y*, and the worst y (issue: several knobs, item 4). The
references are computed here from the recorded y and the plant's own equation."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from esc_ros.recording.reader import read_run

OMEGA = 2 * math.pi  # one dither period: 1 s, 50 samples of 0.02 s


def _params(tmp_path: Path) -> Path:
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump({
        "/**/plant": {"ros__parameters": {
            "model": "static_map", "polynomial": [1.0, 4.0, -1.0], "lag_tau": 0.05,
            "dt": 0.02, "duration": 30.0, "noise_std": 0.002, "seed": 3, "shift_at": 15.0,
            "shift": 0.5, "shift_offset": -0.2}},
        "/**/controller": {"ros__parameters": {
            "scheme": "scheme2", "omega": OMEGA, "k": 2.0, "omega_h": 1.0, "omega_l": 1.0,
            "decay_rate": 0.6, "gamma": 8.0, "a0": 0.4, "theta_hat0": 0.8,
            "settle_amplitude": 0.03, "reseek_drop": 0.1}}}))
    return path


def _verify(recording: Path, *extra: str) -> dict:
    result = subprocess.run([sys.executable, "-m", "esc_ros.cli", "verify", str(recording),
                             "--json", *extra], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)["output"]


def test_the_loss_of_y_and_its_bands_against_j_at_theta_star(tmp_path):
    from esc_ros.cli import main as cli

    recording = tmp_path / "run.mcap"
    assert cli(["simulate", "--params", str(_params(tmp_path)), "--out",
                str(recording)]) == 0
    output = _verify(recording)
    # J = 1 + 4 u - u^2: J* = 5 at u = 2, plus the offset of -0.2 from 15 s on
    assert output["y_star"] == pytest.approx(4.8)
    assert output["from"] == "the run's plant: J(theta*)"
    y = read_run(recording)["/y"]
    t, values = (y.t_ns - y.t_ns[0]) / 1e9, y.values
    period = int(round(1.0 / 0.02))
    # the mean over the last period (zero-order hold of each sample until the next)
    last_mean = values[-period - 1:-1].mean()
    assert output["loss_final"] == pytest.approx(4.8 - last_mean, abs=1e-9)
    assert output["loss_final_share"] == pytest.approx(output["loss_final"] / 4.8)
    # within 1 %: from the reported time on every period mean is within 1 % of y*(t) (and
    # the one just before is not)
    means = np.array([values[k - period:k].mean() for k in range(period, len(values))])
    times = t[period:]
    stars = np.where(times >= 15.0, 4.8, 5.0)
    inside = np.abs(means - stars) <= 0.01 * np.abs(stars)
    entered = output["within"]["1%"]
    assert entered is not None and inside[times >= entered - 1e-9].all()
    assert not inside[np.searchsorted(times, entered - 1e-9) - 1]
    worst = int(np.argmin(values))
    assert output["worst"]["y"] == pytest.approx(values[worst])


def test_a_y_star_given_on_the_command_line_is_the_one_used(tmp_path):
    from esc_ros.cli import main as cli

    recording = tmp_path / "run.mcap"
    assert cli(["simulate", "--params", str(_params(tmp_path)), "--out",
                str(recording)]) == 0
    output = _verify(recording, "--y-star", "6.0")
    assert output["y_star"] == 6.0 and output["from"] == "--y-star"
    assert output["loss_final"] > 0.7  # the plant gives at most 5: never within 1 % of 6
    assert output["within"]["1%"] is None
