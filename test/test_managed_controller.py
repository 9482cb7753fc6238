"""The managed (lifecycle) controller, as separate processes over DDS (loopback, own domain).

Transitions are requested with plain lifecycle_msgs service calls (what ``ros2 lifecycle set``
sends) from a probe, or with ``esc_ros lifecycle``; what each does to theta is the claim
(nodes/managed_controller.py, README "Managed controller").
"""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import PAPER
from lifecycle_msgs.srv import GetState
from ros_probe import Participant, Probe
from test_faults import FAST

from esc_ros.analysis.replay import controller_config, replay
from esc_ros.analysis.verify import VerifyOptions, build_report, format_report
from esc_ros.launcher.processes import (
    NodeProcess,
    end_lockstep_session,
    lifecycle,
    start_lockstep_session,
)
from esc_ros.params import shipped_params_file
from esc_ros.recording.reader import read_run

# the plain controller, same params, dt 1 s
REFERENCE_BAG = Path(__file__).resolve().parents[1] / "bags" / "example1_scheme2.mcap"


# logged once the node is built, just before it spins: a request sent earlier could wait
READY = "unconfigured; configure, then activate"


def _drive(probe: Probe, steps: int, objective) -> None:
    """A plant in the test: y = J(latest theta), one sample per 10 ms."""
    for _ in range(steps):
        probe.publish_y(objective(probe.thetas[-1] if probe.thetas else 0.0))
        probe.spin(0.01)


def test_unconfigured_takes_any_parameter_and_configure_checks_them(tmp_path, ros_env, probe):
    controller = NodeProcess("managed_controller", [*FAST, "-p", "k:=0.0"], ros_env,
                             tmp_path / "c.log")
    try:
        controller.wait_for_output(READY)
        assert probe.lifecycle_state() == "unconfigured"
        assert probe.node.count_subscribers("/y") == 0  # nothing but the lifecycle interface
        for _ in range(10):  # y flows, nothing answers
            probe.publish_y(1.0)
            probe.spin(0.02)
        assert probe.thetas == [] and probe.theta_hats == []
        assert not probe.change_state("configure")
        assert probe.lifecycle_state() == "unconfigured"
        assert "configure failed: parameter 'k'" in controller.output()
        # read-only on the plain controller, free while unconfigured
        assert probe.set_parameter("k", 1.0).successful
        assert probe.set_parameter("omega", 3.0).successful
        assert probe.change_state("configure")
        assert probe.lifecycle_state() == "inactive"
        refused = probe.set_parameter("omega", 2.0)
        assert not refused.successful and "omega" in refused.reason
        assert probe.set_parameter("gamma", 3.0).successful  # live ones stay live
        probe.wait_connected()
        for _ in range(10):
            probe.publish_y(1.0)
            probe.spin(0.02)
        assert probe.thetas == [] and probe.theta_hats == []  # inactive: nothing sent
        assert probe.wait_for(lambda: probe.diagnostics and probe.diagnostics[-1]["message"]
                              .startswith("inactive"), 10)
        assert probe.diagnostics[-1]["level"] == 1  # WARN
    finally:
        controller.stop()


def test_deactivate_holds_theta_hat_and_activate_resumes_bumplessly(tmp_path, ros_env, probe):
    state_file = tmp_path / "state.json"
    def objective(theta: float) -> float:
        return 1.0 + 4.0 * theta - theta * theta  # maximum at 2

    arguments = [*FAST, "-p", f"state_file:={state_file}"]
    controller = NodeProcess("managed_controller", arguments, ros_env, tmp_path / "c.log")
    try:
        controller.wait_for_output(READY)
        assert probe.change_state("configure")
        probe.wait_connected()
        probe.publish_y(objective(0.0))
        probe.spin(0.3)
        assert probe.thetas == []
        assert probe.change_state("activate")
        # the sample that came while inactive is answered at once: theta_hat0 + a sin(0)
        assert probe.wait_for(lambda: len(probe.thetas) == 1)
        assert probe.thetas[0] == pytest.approx(0.0, abs=1e-12)
        _drive(probe, 200, objective)
        assert probe.wait_for(lambda: len(probe.thetas) == 201)
        moving = probe.theta_hats[-1]
        assert moving != pytest.approx(0.0, abs=1e-3)  # it integrated while active

        assert probe.change_state("deactivate")
        assert probe.wait_for(lambda: len(probe.thetas) == 202)
        held = probe.thetas[-1]
        assert held == pytest.approx(probe.theta_hats[-1], abs=1e-12)  # dither stopped
        theta_hats = len(probe.theta_hats)
        _drive(probe, 30, objective)
        probe.spin(0.3)
        assert len(probe.thetas) == 202 and len(probe.theta_hats) == theta_hats  # no step
        assert probe.change_state("activate")
        assert probe.wait_for(lambda: len(probe.thetas) == 203)
        assert probe.thetas[-1] == pytest.approx(held, abs=1e-12)  # bumpless
        assert probe.theta_hats[-1] == pytest.approx(held, abs=1e-12)  # nothing integrated
        _drive(probe, 50, objective)
        assert probe.wait_for(lambda: len(probe.thetas) == 253)

        assert probe.change_state("deactivate") and probe.change_state("cleanup")
        assert probe.lifecycle_state() == "unconfigured"
        assert f"saved {state_file}" in controller.output()
        assert probe.node.count_subscribers("/y") == 0  # cleanup released everything
        assert probe.change_state("configure") and probe.change_state("activate")
        assert f"restored {state_file}" in controller.output()
        _drive(probe, 20, objective)
        assert probe.wait_for(lambda: len(probe.thetas) == 274)
        last = probe.theta_hats[-1]
        assert probe.change_state("shutdown")  # from active: hold, checkpoint, exit
        assert controller.wait(20.0) == 0, controller.output()
    finally:
        controller.stop()
    again = NodeProcess("managed_controller", arguments, ros_env, tmp_path / "again.log")
    try:
        again.wait_for_output(READY)
        assert probe.change_state("configure")
        again.wait_for_output("restored")
        assert float(_log_value(again.output(), "restored", "theta_hat")) == \
            pytest.approx(last, rel=1e-5)
    finally:
        again.stop()


def _log_value(log: str, line_start: str, key: str) -> str:
    line = next(line for line in log.splitlines() if f"]: {line_start}" in line)
    return line.split(f"{key} = ", 1)[1].split(",", 1)[0]


def _simulated(plant: NodeProcess) -> float:
    """The plant's simulated time by its last progress line."""
    times = re.findall(r"progress: t = ([0-9.]+) s", plant.output())
    return float(times[-1]) if times else 0.0


def _recorded_session(tmp_path, ros_env, duration: float, between=None, plant_args=()):
    """A recorded lockstep Example-1 session with the managed controller; ``between(env)``
    runs while the plant is running. Returns (run, controller process)."""
    out = tmp_path / "managed.mcap"
    processes = start_lockstep_session(
        shipped_params_file(1, "scheme2"), out, ros_env, tmp_path, duration, managed=True,
        plant_args=("-p", "dt:=1.0", "-p", "progress_interval:=0.2", *plant_args))
    recorder, controller, plant = processes
    try:
        if between is not None:
            between(plant)
        assert plant.wait(180.0) == 0, plant.output()
        assert end_lockstep_session(processes) == (0, 0), recorder.output()
    finally:
        for process in processes:
            process.stop()
    return read_run(out), controller


def test_configure_and_activate_runs_exactly_as_the_plain_controller(tmp_path, ros_env):
    duration = 3000.0
    run, _controller = _recorded_session(tmp_path, ros_env, duration)
    reference = read_run(REFERENCE_BAG)["/controller/theta_hat"]
    managed = run["/controller/theta_hat"]
    assert managed.t[-1] == duration
    at_end = int(np.searchsorted(reference.t_ns, managed.t_ns[-1]))
    assert reference.t_ns[at_end] == managed.t_ns[-1]
    assert managed.values[-1] == pytest.approx(reference.values[at_end], abs=1e-9)
    np.testing.assert_allclose(managed.values, reference.values[:at_end + 1], atol=1e-9)
    states = [text for _t, text in run.events["/controller/transition_event"]]
    assert states == ["unconfigured -> configuring", "configuring -> inactive",
                      "inactive -> activating", "activating -> active"]


def test_deactivated_mid_run_it_holds_then_resumes_and_converges(tmp_path, ros_env):
    def deactivate_for_a_while(plant: NodeProcess) -> None:
        deadline = time.monotonic() + 60.0
        while _simulated(plant) < 1000.0 and time.monotonic() < deadline:
            time.sleep(0.05)
        lifecycle("/controller", ["deactivate"], ros_env)
        plant.wait_for_output("no theta", timeout=60.0)  # the plant waits on the held theta
        lifecycle("/controller", ["activate"], ros_env)

    run, _controller = _recorded_session(tmp_path, ros_env, 8000.0, deactivate_for_a_while,
                                         ("-p", "response_timeout:=1.0"))
    events = run.events["/controller/transition_event"]
    off = next(t for t, text in events if text == "active -> deactivating")
    on = next(t for t, text in events if text == "inactive -> activating")
    theta_hat = run["/controller/theta_hat"]
    span = (theta_hat.t_ns >= off) & (theta_hat.t_ns <= on)
    before = theta_hat.values[theta_hat.t_ns < off][-1]
    assert np.all(theta_hat.values[span] == before)  # not one integration step while inactive
    report = build_report(run, VerifyOptions())
    star = PAPER[1]["theta_star"]
    assert report["final"]["theta_hat"] == pytest.approx(star, rel=0.01)
    text = format_report(report)
    assert "lifecycle: inactive at" in text and "(deactivating)" in text, text
    verify = subprocess.run([sys.executable, "-m", "esc_ros.cli", "verify", str(run.path)],
                            capture_output=True, text=True, env=ros_env)
    assert verify.returncode == 0 and "active at" in verify.stdout, verify.stdout
    # the hold and the answer at activation are replayed from the recorded transitions
    differences = replay(run, controller_config(run, None)).differences
    assert max(d.largest for d in differences.values()) < 1e-9, differences
    # one theta per y: one y came while inactive and was never taken, one theta is the hold
    assert differences["theta"].compared == len(run["/y"].values)


@pytest.mark.parametrize(("arguments", "message"), [
    (["/controller", "jump"], "jump: not a transition (one of configure, activate"),
    (["/nobody", "--timeout", "1"], "/nobody/get_state does not answer"),
])
def test_the_lifecycle_command_names_what_is_wrong(ros_env, arguments, message):
    result = subprocess.run([sys.executable, "-m", "esc_ros.cli", "lifecycle", *arguments],
                            capture_output=True, text=True, env=ros_env, timeout=60)
    assert result.returncode == 2 and message in result.stderr, result.stderr


def test_the_lifecycle_command_names_a_change_state_service_that_is_not_there(ros_env):
    """A node with a get_state service but no change_state (not a lifecycle node, or one
    whose services are remapped): the command says which service does not answer. The
    timeout leaves the command's discovery of get_state time on a loaded machine."""
    half = Participant(ros_env, "half_managed")
    half.node.create_service(GetState, "/half_managed/get_state",
                             lambda _request, response: response)
    command = subprocess.Popen(
        [sys.executable, "-m", "esc_ros.cli", "lifecycle", "/half_managed", "activate",
         "--timeout", "6"], env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True)
    try:
        half.wait_for(lambda: command.poll() is not None, 60.0)
        _out, err = command.communicate(timeout=10)
    finally:
        command.kill()
        half.close()
    assert command.returncode == 2, err
    assert "/half_managed/change_state does not answer" in err, err


def test_an_exception_in_a_transition_is_logged_and_goes_to_error_processing(
        monkeypatch, capfd, ros_env):
    """rclpy turns an exception in a transition callback into ERROR without a word; the node
    says what it was, releases what it had, and is unconfigured again (not finalized)."""
    import rclpy

    from esc_ros.nodes.managed_controller import ManagedControllerNode

    monkeypatch.setenv("ROS_DOMAIN_ID", ros_env["ROS_DOMAIN_ID"])
    context = rclpy.Context()
    rclpy.init(context=context, args=[])
    monkeypatch.setattr(rclpy.lifecycle.LifecycleNode, "__init__", _in_context(context))
    node = ManagedControllerNode()
    try:
        def broken(*_args):
            raise RuntimeError("the disk is on fire")

        monkeypatch.setattr(node, "_read_parameters", broken)
        node.trigger_configure()
        assert node._state_machine.current_state[1] == "unconfigured"
        assert node.runtime is None
        log = capfd.readouterr().err
        assert "configure failed: RuntimeError: the disk is on fire" in log
        assert "error processing (from unconfigured)" in log  # the state it started from
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def _in_context(context):
    """LifecycleNode.__init__ in a test's own rclpy context (the node takes the default)."""
    import rclpy.lifecycle

    original = rclpy.lifecycle.LifecycleNode.__init__

    def init(self, node_name, **kwargs):
        original(self, node_name, context=context, **kwargs)

    return init
