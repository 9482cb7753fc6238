"""Several parameters over DDS: separate processes, loopback only, a domain of its own."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest
from conftest import record_lockstep
from ros_probe import Participant
from std_msgs.msg import Float64, Float64MultiArray

from esc_ros.analysis.replay import controller_config, replay
from esc_ros.launcher.processes import NodeProcess
from esc_ros.nodes.common import DATA_QOS
from esc_ros.params import shipped_file
from esc_ros.recording.reader import read_run


def test_two_axes_in_lockstep_are_recorded_replayed_and_verified(tmp_path, ros_env):
    out = tmp_path / "axes.mcap"
    record_lockstep(shipped_file("quadratic2_scheme2"), out, ros_env, tmp_path, 600.0)
    run = read_run(out)
    assert run.types["/theta"] == "std_msgs/msg/Float64MultiArray"
    assert run.types["/y"] == "std_msgs/msg/Float64"  # ESC has one output
    theta = run["/theta"]
    assert theta.values.shape == (6001, 2) and theta.label == "x1,x2"
    differences = replay(run, controller_config(run, None)).differences
    assert max(d.largest for d in differences.values()) < 1e-9, differences
    spec = tmp_path / "spec.yaml"
    spec.write_text("max_error: 1%\nrequire_global: true\n")
    verify = subprocess.run([sys.executable, "-m", "esc_ros.cli", "verify", str(out), "--spec",
                             str(spec)], capture_output=True, text=True, env=ros_env)
    assert verify.returncode == 0, verify.stdout + verify.stderr
    assert "per axis" in verify.stdout


class _PlantDriver(Participant):
    """Stands in for a controller: Float64MultiArray theta to the plant, y back."""

    def __init__(self, env: dict[str, str]) -> None:
        super().__init__(env, "plant_driver")
        self.ys: list[float] = []
        self.theta = self.node.create_publisher(Float64MultiArray, "/theta", DATA_QOS)
        self.node.create_subscription(Float64, "/y", lambda m: self.ys.append(m.data),
                                      DATA_QOS)

    def send(self, values) -> None:
        self.theta.publish(Float64MultiArray(data=[float(v) for v in values]))


def test_the_plant_refuses_a_theta_of_the_wrong_length_or_not_finite(tmp_path, ros_env):
    plant = NodeProcess("plant", ["-p", "model:=quadratic", "-p", "centre:=[0.5, -0.3]",
                                  "-p", "x0:=[0.0]", "-p", "dt:=0.1", "-p", "start_delay:=0.2"],
                        ros_env, tmp_path / "plant.log")
    driver = _PlantDriver(ros_env)
    try:
        assert driver.wait_for(lambda: len(driver.ys) == 1), plant.output()  # step 0
        y0 = driver.ys[0]
        assert y0 == pytest.approx(-0.5 * (0.5**2 + 0.3**2))  # J(0, 0) with H = -I
        for bad in ([0.1, 0.2, 0.3], [math.nan, 0.0], [0.0, math.inf], [0.4]):
            driver.send(bad)
        driver.wait_for(lambda: False, 1.0)
        assert len(driver.ys) == 1  # no step taken: the plant still waits for a usable theta
        driver.send([0.5, -0.3])
        assert driver.wait_for(lambda: len(driver.ys) == 2)
        # with theta held at (0.5, -0.3) for dt and no lag, y is J at the optimum: 0
        assert driver.ys[1] == pytest.approx(0.0, abs=1e-12)
    finally:
        driver.close()
        plant.stop()
    log = plant.output()
    assert "theta rejected: theta has 3 entries, this plant has 2 inputs" in log
    assert "(1 rejected so far)" in log
    assert "stopped at step 1 (t = 0.1 s), 0 resend(s), 4 theta(s) rejected" in log


def test_a_list_parameter_of_the_wrong_length_stops_the_controller_naming_it(tmp_path,
                                                                           ros_env):
    controller = NodeProcess(
        "controller", ["-p", "scheme:=scheme2", "-p", "omega:=[1.0, 1.8]", "-p",
                       "a0:=[0.1, 0.1, 0.1]", "-p", "k:=1.0", "-p", "omega_h:=0.2", "-p",
                       "omega_l:=0.1", "-p", "decay_rate:=0.01"], ros_env, tmp_path / "c.log")
    assert controller.wait(60.0) == 2, controller.output()
    errors = [line for line in controller.output().splitlines() if "error" in line]
    assert errors == ["[controller] error: parameter 'omega' has 2 value(s) but 'a0' has 3: "
                      "give one value (every axis) or one per axis"], controller.output()


@pytest.mark.wallclock
def test_named_axes_are_also_published_one_float64_each(tmp_path, ros_env):
    controller = NodeProcess("controller", ["--params-file",
                                            str(shipped_file("quadratic2_scheme2")), "-p",
                                            "use_sim_time:=false"], ros_env,
                             tmp_path / "c.log")
    driver = _PlantDriver(ros_env)
    arrays, axes = [], {"x1": [], "x2": []}
    driver.node.create_subscription(Float64MultiArray, "/theta", arrays.append, DATA_QOS)
    for name, values in axes.items():
        driver.node.create_subscription(Float64, f"/theta/{name}",
                                        lambda m, v=values: v.append(m.data), DATA_QOS)
    y = driver.node.create_publisher(Float64, "/y", DATA_QOS)
    try:
        assert driver.wait_for(lambda: y.get_subscription_count() > 0 and
                               driver.node.count_publishers("/theta/x2") > 0)
        driver.wait_for(lambda: False, 0.5)
        for k in range(20):
            y.publish(Float64(data=1.0 - 0.01 * k))
            assert driver.wait_for(lambda n=k + 1: len(axes["x2"]) >= n and len(arrays) >= n)
    finally:
        driver.close()
        controller.stop()
    assert [m.layout.dim[0].label for m in arrays] == ["x1,x2"] * 20
    for i, name in enumerate(("x1", "x2")):
        assert axes[name] == [m.data[i] for m in arrays]  # the same theta, one axis each


def _axes_params(tmp_path, axes: int, signal_topics: bool):
    """A coupled quadratic map of ``axes`` inputs (H negative definite, off-diagonals 0.3)
    behind a 0.3 s lag, with noise, stepped at 0.4 s (8 samples in the fastest dither's
    period); its optimum moves by 0.2 on every axis at 1350 s, once the controller has
    settled (about 1250-1310 s). Probes every 120 s while settled."""
    import numpy as np
    import yaml

    from esc_ros.core.axes import propose_frequencies

    hessian = -np.diag([2.0, 1.5, 1.0, 0.8][:axes]) + 0.3 * (1.0 - np.eye(axes))
    path = tmp_path / f"axes{axes}.yaml"
    path.write_text(yaml.safe_dump({
        "/**/plant": {"ros__parameters": {
            "model": "quadratic", "centre": [0.5, -0.3, 0.2, -0.1][:axes], "peak": 1.0,
            "hessian": hessian.ravel().tolist(), "lag_tau": 0.3, "noise_std": 0.0005,
            "x0": [0.0], "dt": 0.4, "shift_at": 1350.0, "shift": 0.2}},
        "/**/controller": {"ros__parameters": {
            "scheme": "scheme2", "axis_names": [f"x{i + 1}" for i in range(axes)],
            "omega": propose_frequencies(axes, 1.0), "a0": 0.1, "k": 1.0, "omega_h": 0.2,
            "omega_l": 0.1, "decay_rate": 0.002, "gamma": 200.0, "settle_amplitude": 0.01,
            "reseek_drop": 0.01, "probe_interval": 120.0, "probe_amplitude": 0.05,
            "signal_topics": signal_topics, "state_file": str(tmp_path / "state.json"),
            "checkpoint_interval": 0.2}}}))
    return path


def _trigger(participant: Participant, service: str):
    from std_srvs.srv import Trigger

    client = participant.node.create_client(Trigger, service)
    assert client.wait_for_service(timeout_sec=20.0), f"no service {service}"
    future = client.call_async(Trigger.Request())
    participant.executor.spin_until_future_complete(future, timeout_sec=20.0)
    participant.node.destroy_client(client)
    assert future.done() and future.result().success, service
    return future.result()


@pytest.mark.parametrize(("axes", "signal_topics"), [(2, True), (4, False)],
                         ids=["2-signal_topics", "4-state"])
def test_every_supervisor_path_with_several_axes_live_verifies_plots_and_replays(
        tmp_path, ros_env, axes, signal_topics):
    """Settle, a new search after a drop, probes, ~/seek, ~/reset and a restart from the
    state file, with 2 and 4 axes, through the live nodes in lockstep: the recording
    verifies, plots and replays exactly. The signals go out on their own topics with 2 axes
    and in ~/state with 4: each axis count and each way of publishing once."""
    from esc_ros.launcher.processes import end_lockstep_session, start_lockstep_session

    params = _axes_params(tmp_path, axes, signal_topics)
    out = tmp_path / "axes.mcap"
    processes = start_lockstep_session(params, out, ros_env, tmp_path, 3200.0,
                                       plant_args=("-p", "response_timeout:=1.0"))
    recorder, controller, plant = processes
    caller = Participant(ros_env, "axes_caller")
    try:
        controller.wait_for_output("phase: settled -> seeking (drop)", timeout=120.0)
        assert "seeking from theta_hat" in _trigger(caller, "/controller/seek").message
        _trigger(caller, "/controller/reset")
        assert controller.stop() == 0, controller.output()  # its last checkpoint at shutdown
        plant.wait_for_output("no theta for step", timeout=60.0)
        controller = NodeProcess("controller", ["--params-file", str(params), "-p",
                                                "use_sim_time:=true"], ros_env,
                                 tmp_path / "controller_restarted.log")
        processes.append(controller)
        assert plant.wait(240) == 0, plant.output()
        assert end_lockstep_session([recorder, controller, plant]) == (0, 0), \
            controller.output()
    finally:
        caller.close()
        for process in processes:
            process.stop()
    assert "restored" in controller.output() and "Traceback" not in controller.output()
    run = read_run(out)
    events = [text.split(":")[0] for _, text in run.events["/controller/event"]]
    assert {"seek", "reset", "restored"} <= set(events), events
    phases = {phase for _, phase in run.events["/controller/phase"]}
    assert {"seeking", "settled", "probing"} <= phases, phases
    differences = replay(run, controller_config(run, None)).differences
    assert max(d.largest for d in differences.values()) < 1e-9, differences
    from esc_ros.cli import main

    assert main(["verify", str(out)]) == 0
    assert main(["plot", str(out), "-o", str(tmp_path / "figure.png")]) == 0
