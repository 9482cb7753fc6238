"""``esc_ros simulate --plant MODULE:NAME``: a plant written by the user, defined here (not in
the package), run offline through the same loop and recording, then verified and replayed
(issue: several knobs, item 3)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

PLANTS = '''
import math


def peak(theta, t):
    """A static map with its optimum at 1.7."""
    return 3.0 - 2.0 * (theta - 1.7) ** 2


class Lagged:
    """The same map behind a first-order lag of 0.2 s."""

    def __init__(self):
        self.z = 0.5

    def step(self, theta, dt):
        self.z = theta + (self.z - theta) * math.exp(-dt / 0.2)
        return peak(self.z, 0.0)


def two(theta, t):
    return [1.0, 2.0]


def not_a_number(theta, t):
    return float("nan") if t > 1.0 else 1.0
'''


def _setup(tmp_path: Path) -> Path:
    (tmp_path / "my_plants.py").write_text(PLANTS)
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump({
        "/**/plant": {"ros__parameters": {"dt": 0.02, "duration": 40.0}},
        "/**/controller": {"ros__parameters": {
            "scheme": "scheme2", "omega": 6.0, "k": 2.0, "omega_h": 1.0, "omega_l": 1.0,
            "decay_rate": 0.15, "gamma": 4.0, "a0": 0.3, "theta_hat0": 0.5}}}))
    return params


def _esc_ros(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "esc_ros.cli", *args], capture_output=True,
                          text=True, cwd=tmp_path, timeout=300)


@pytest.mark.parametrize("name", ["peak", "Lagged"])
def test_a_user_plant_runs_records_verifies_and_replays(tmp_path, name):
    params = _setup(tmp_path)
    run = _esc_ros(tmp_path, "simulate", "--params", str(params), "--plant",
                   f"my_plants:{name}", "--out", "run.mcap")
    assert run.returncode == 0, run.stderr
    assert "theta*" not in run.stdout  # the user's optimum is theirs to state
    verify = _esc_ros(tmp_path, "verify", "run.mcap", "--theta-star", "1.7", "--y-star",
                      "3.0", "--json")
    assert verify.returncode == 0, verify.stderr
    report = json.loads(verify.stdout)
    assert report["final"]["error"] < 0.01, report["final"]
    assert report["output"]["loss_final"] < 0.01 * 3.0
    # a replay needs only the controller's part of the record
    replay = _esc_ros(tmp_path, "replay", "run.mcap")
    assert replay.returncode == 0 and "replay matches to 1e-09" in replay.stdout, \
        replay.stdout + replay.stderr
    # and nothing reads the params file's (absent) model as this run's plant
    plain = _esc_ros(tmp_path, "verify", "run.mcap")
    assert plain.returncode == 2 and "give --theta-star" in plain.stderr


@pytest.mark.parametrize("spec, words", [
    ("no_such_module:peak", "cannot import module 'no_such_module'"),
    ("my_plants:absent", "has no 'absent'"),
    ("my_plants", "expected MODULE:NAME"),
    ("my_plants:two", "y must be one finite number"),
    ("my_plants:not_a_number", "f(theta, t) returned nan at t = 1"),
])
def test_a_user_plant_that_cannot_run_is_refused_in_one_line(tmp_path, spec, words):
    params = _setup(tmp_path)
    run = _esc_ros(tmp_path, "simulate", "--params", str(params), "--plant", spec, "--out",
                   "run.mcap")
    assert run.returncode == 2, run.stdout + run.stderr
    assert words in run.stderr and "--plant" in run.stderr and "Traceback" not in run.stderr
