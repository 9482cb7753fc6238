"""``esc_ros tune`` over ROS topics, as a user runs it: the tune node against the plant (the
lockstep plant on /clock, the realtime plant at 100 Hz on the wall clock), then the
controller started with the file it wrote, on the same plant, which moves its optimum; and
every way the tune refuses (one line, exit 2; a map with nothing to seek: exit 3, no file).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from ros_probe import Participant
from std_msgs.msg import Float64
from tune_plants import CULTURE, FLAT, KNEE, PLANTS, loss_times

from esc_ros import topics
from esc_ros.launcher.processes import NodeProcess
from esc_ros.nodes.common import DATA_QOS
from esc_ros.params import node_params
from esc_ros.recording.reader import read_run


def _plant(name: str):
    return {plant.name: plant for plant in (KNEE, CULTURE, FLAT)}.get(name) or PLANTS[name]


def _plant_file(tmp_path: Path, name: str, label: str = "", **changes) -> Path:
    path = tmp_path / f"{name}{label}_plant.yaml"
    params = {**_plant(name).plant, "x0": [_plant(name).theta_start], **changes}
    path.write_text(yaml.safe_dump({"/**/plant": {"ros__parameters": params}}))
    return path


def _tune_args(name: str, output: Path, *extra: str) -> list[str]:
    plant = _plant(name)
    return ["-p", f"theta_min:={plant.theta_min}", "-p", f"theta_max:={plant.theta_max}",
            "-p", f"theta_start:={plant.theta_start}", "-p",
            f"max_duration:={plant.max_duration}", "-p", f"output:={output}", *extra]


def _session(tmp_path: Path, env: dict, name: str, plant_changes: dict,
             sim_time: bool) -> tuple[Path, Path]:
    """Plant, tune (recorded), then controller and recorder with the tuned file until the
    plant's duration is over. Returns (the controller run's recording, the tuned file)."""
    tuned, experiment, run = tmp_path / "tuned.yaml", tmp_path / "exp.mcap", tmp_path / "run.mcap"
    clock = ["-p", "use_sim_time:=true"] if sim_time else []
    plant_args = ["--params-file", str(_plant_file(tmp_path, name, **plant_changes))]
    # on the wall clock the tune has a plant of its own, which runs until it is stopped
    tune_plant_args = plant_args if sim_time else [
        "--params-file", str(_plant_file(tmp_path, name, "_tune", **{
            **plant_changes, "duration": 0.0, "shift": 0.0}))]
    plant = NodeProcess("plant", tune_plant_args, env, tmp_path / "plant.log")
    processes = [plant]
    try:
        tune = NodeProcess("tune", _tune_args(name, tuned, "-p", f"record:={experiment}",
                                              *clock), env, tmp_path / "tune.log")
        processes.append(tune)
        assert tune.wait(240) == 0, tune.output()
        assert "tuned: theta at" in tune.output()
        if not sim_time:
            # A wall-clock plant moves its optimum at a time from its own start: restarted, it
            # moves it a set time after the controller starts, however long the tune's
            # verification took on this machine.
            assert plant.stop() == 0, plant.output()
            plant = NodeProcess("plant", plant_args, env, tmp_path / "plant2.log")
            processes.append(plant)
        recorder = NodeProcess("recorder", ["-p", f"output:={run}", *clock], env,
                               tmp_path / "rec.log")
        controller = NodeProcess("controller", ["--params-file", str(tuned)], env,
                                 tmp_path / "controller.log")
        processes += [recorder, controller]
        assert plant.wait(300) == 0, plant.output()
        assert controller.stop() == 0, controller.output()
        assert recorder.stop(30) == 0, recorder.output()
    finally:
        for process in reversed(processes):
            process.stop()
    return run, tuned


def _check_run(run_path: Path, name: str, theta_star: float | None = None) -> None:
    """Settled within 1 % of theta* before the optimum moved (the theta_hat it held when the
    drop started a new search), within 1 % of the moved one at the end, theta held still
    while settled."""
    plant = _plant(name)
    theta_star = plant.theta_star if theta_star is None else theta_star
    run = read_run(run_path)
    theta_hat = run[topics.THETA_HAT]
    phases = run.events[topics.PHASE]
    reseek = next(t_ns for (t_ns, phase), (_, before) in zip(phases[1:], phases, strict=False)
                  if phase == "seeking" and before == "settled")
    held = theta_hat.values[np.searchsorted(theta_hat.t_ns, reseek) - 1]
    assert abs(held - theta_star) <= 0.01 * abs(theta_star), held
    moved = theta_star + plant.shift
    assert abs(theta_hat.values[-1] - moved) <= 0.01 * abs(moved), theta_hat.values[-1]
    assert phases[-1][1] == "settled"


def test_tune_then_control_a_lockstep_plant_on_sim_time(ros_env, tmp_path):
    """The valve on /clock: the controller takes over where the tune ended (the plant
    resends the step it waits on), holds the optimum, finds it again after it moved. The
    experiment's recording, its dither test with it, tunes offline (--from) to the params
    and tests the live tune wrote (that two such runs write the same bytes: test_install)."""
    run, tuned = _session(tmp_path, ros_env, "valve",
                          {"duration": 520.0, "shift_at": 260.0,
                           "shift": PLANTS["valve"].shift}, sim_time=True)
    _check_run(run, "valve")
    assert "use_sim_time: true" in tuned.read_text()
    report = _tuned_from_the_recording(tmp_path, ros_env, "valve", tuned)
    assert report["model"]["theta_best"] == pytest.approx(0.8, abs=0.008)
    assert [(test["kind"], test["agrees"]) for test in report["plant_tests"]] == [
        ("dither test", True), ("validation", True)]


def _tuned_from_the_recording(tmp_path: Path, env: dict, name: str, tuned: Path) -> dict:
    """``esc_ros tune --from`` the live tune's recording (its dither tests in it): the same
    tests judged and the params the live tune wrote; the offline report (``--json``)."""
    plant = _plant(name)
    (tmp_path / "offline").mkdir()
    output = tmp_path / "offline" / "tuned.yaml"
    result = subprocess.run(
        [sys.executable, "-m", "esc_ros.cli", "tune", "--from", str(tmp_path / "exp.mcap"),
         "--theta-min", str(plant.theta_min), "--theta-max", str(plant.theta_max), "-o",
         str(output), "--json"], capture_output=True, text=True, env=env, timeout=300)
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)  # --json: the report, as the file has it
    assert report["params"] == node_params(output, "controller")
    live = json.loads(tuned.with_suffix(".json").read_text())
    assert report["plant_tests"] == live["plant_tests"]
    assert report["params"] == {name: value for name, value in
                                node_params(tuned, "controller").items()
                                if name != "use_sim_time"}
    return report


def test_tune_then_control_a_knee_no_polynomial_fits_on_sim_time(ros_env, tmp_path):
    """The PV module's exponential knee (a table of its single-diode map behind 20 + 10 ms
    lags, 50 Hz on /clock): the tune takes the optimum from its steady levels, the
    controller settles within 1 % of the maximum power point and finds it again after it
    falls by 15 %."""
    from plant_sim.config import PlantConfig

    true_optimum = PlantConfig.from_params(KNEE.plant).optimum(0.0)
    assert abs(true_optimum - KNEE.theta_star) < 0.2  # the table's optimum: a knot
    run, tuned = _session(tmp_path, ros_env, "knee",
                          {"duration": 60.0, "shift_at": 30.0, "shift": KNEE.shift},
                          sim_time=True)
    _check_run(run, "knee", true_optimum)
    report = json.loads(tuned.with_suffix(".json").read_text())
    assert report["model"]["map_table"], "the knee's optimum should come from the local map"


def test_tune_then_control_a_slow_culture_on_sim_time(ros_env, tmp_path):
    """A culture's pH against its growth rate (a 30 s lag and an 8 s dead time, a sample a
    second on /clock; a steep side and no growth past pH 7.5): the tune's controller settles
    within 1 % of pH 7.0 and, after the optimum falls by 0.29 (15 % of the range) once it
    has settled, finds it again and settles there; ``tune --from`` the tune's recording
    gives the same file."""
    from plant_sim.config import PlantConfig

    run, tuned = _session(tmp_path, ros_env, "culture",
                          {"duration": 16000.0, "shift_at": 9500.0, "shift": CULTURE.shift},
                          sim_time=True)
    _check_run(run, "culture", PlantConfig.from_params(CULTURE.plant).optimum(0.0))
    _tuned_from_the_recording(tmp_path, ros_env, "culture", tuned)


def test_tune_then_control_a_flat_decline_for_its_output_on_sim_time(ros_env, tmp_path):
    """Substrate inhibition (a table of the Haldane map behind 50 + 5 ms lags, 100 Hz on
    /clock), flat near its top: the tune aims for the output, and the loss of y that theta
    gives away stays within 0.1 % of y* within 90 s of the controller's start, and again
    within 90 s after the optimum moved up by 15 %; ``tune --from`` the tune's recording
    gives the same file."""
    from plant_sim.config import PlantConfig

    config = PlantConfig.from_params(FLAT.plant)
    objective, moved_at = config.objective(), 260.0
    y_star = float(objective(config.optimum(0.0)))
    run, tuned = _session(tmp_path, ros_env, "flat",
                          {"duration": 400.0, "shift_at": moved_at, "shift": FLAT.shift},
                          sim_time=True)
    assert _tuned_from_the_recording(tmp_path, ros_env, "flat", tuned)["loop"]["aim"] == \
        "output"
    theta = read_run(run)[topics.THETA]
    before, after = loss_times(theta.t_ns / 1e9, theta.values.reshape(-1),
                               lambda x: float(objective(x)), y_star, FLAT.shift, moved_at)
    assert before <= 90.0 and after <= 90.0, (before, after)


@pytest.mark.wallclock
def test_tune_then_control_a_realtime_plant_at_100_hz(ros_env, tmp_path):
    """The tracker on the wall clock (its steep side above 30 V): tune, then the controller
    from the written file, the optimum moving 30 -> 25 V 12 s after it started."""
    run, tuned = _session(tmp_path, ros_env, "tracker",
                          {"duration": 34.0, "shift_at": 12.0,
                           "shift": PLANTS["tracker"].shift}, sim_time=False)
    _check_run(run, "tracker")
    assert "use_sim_time" not in tuned.read_text()


@pytest.mark.parametrize(("changes", "extra", "status", "message"), [
    ({}, ["-p", "theta_max:=0.2"], 2, "the range must have a width > 0"),
    ({}, ["-p", "theta_start:=5.0"], 2, "parameter 'theta_start' = 5 is out of range"),
    ({"polynomial": [5.0, 0.0]}, [], 3, "the map is flat over [0.2, "),
    ({"polynomial": [0.0, 100.0]}, [], 3, "the best point is on the limit theta_max = 1.2"),
])
def test_the_tune_refuses_in_one_line(ros_env, tmp_path, changes, extra, status, message):
    output = tmp_path / "tuned.yaml"
    plant = NodeProcess("plant", ["--params-file", str(_plant_file(
        tmp_path, "valve", noise_std=1.0, **changes))], env=ros_env,
        log_path=tmp_path / "plant.log")
    try:
        tune = NodeProcess("tune", [*_tune_args("valve", output, "-p", "use_sim_time:=true",
                                                "-p", "max_duration:=40.0"), *extra],
                           ros_env, tmp_path / "tune.log")
        assert tune.wait(180) == status, tune.output()
    finally:
        plant.stop()
    assert message in tune.output() and "Traceback" not in tune.output()
    if status == 3 and "flat" in message:
        assert "The better end is theta_" in tune.output()
    assert not output.exists()


def test_a_plant_that_does_not_answer_and_a_y_that_is_nan(ros_env, tmp_path):
    silent = NodeProcess("tune", _tune_args("valve", tmp_path / "a.yaml", "-p",
                                            "response_timeout:=2.0"), ros_env,
                         tmp_path / "silent.log")
    assert silent.wait(60) == 2
    assert "no y for" in silent.output() and "is the plant running" in silent.output()
    tune = NodeProcess("tune", _tune_args("valve", tmp_path / "b.yaml"), ros_env,
                       tmp_path / "nan.log")
    sender = Participant(ros_env, "nan_plant")
    publisher = sender.node.create_publisher(Float64, "y", DATA_QOS)
    try:
        sender.wait_for(lambda: publisher.get_subscription_count() > 0, 60.0)
        for _ in range(40):
            publisher.publish(Float64(data=math.nan))
            sender.spin(0.02)
        assert tune.wait(60) == 2, tune.output()
    finally:
        sender.close()
        tune.stop()
    assert "samples in a row are not finite" in tune.output()
    assert not (tmp_path / "b.yaml").exists()
