"""The controller node over DDS (nodes/controller.py): its services, diagnostics, checkpoints
at shutdown and on a timer, parameters refused at start and live, and bad state files. The
policy behind them is tested offline in test_runtime.py; these check the wiring."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from ros_probe import Probe
from test_faults import FAST

from esc_ros.core import EscConfig, make_controller
from esc_ros.core.checkpoint import save_checkpoint
from esc_ros.launcher.processes import NodeProcess

J = lambda theta: 1.0 + 4.0 * theta - theta * theta  # noqa: E731  (maximum at 2)
DIAGNOSTIC_KEYS = {"scheme", "theta_hat", "theta", "amplitude", "samples_received",
                   "samples_rejected", "stale_seconds", "clamped", "clamped_samples",
                   "converged", "enabled", "active", "phase", "reseeks"}


def _drive(probe: Probe, samples: int) -> None:
    """Lockstep from the probe: /clock 50 ms on, then y, then wait for the answer."""
    for _ in range(samples):
        count = len(probe.thetas)
        probe.clock_ns = getattr(probe, "clock_ns", 0) + 50_000_000
        probe.publish_clock(probe.clock_ns)
        probe.publish_y(J(probe.thetas[-1] if probe.thetas else 0.0))
        assert probe.wait_for(lambda n=count: len(probe.thetas) > n, 10.0)


def _lockstep_controller(tmp_path, ros_env, state, interval: float):
    """A controller on sim time with a state file, and the probe that plays its plant; its
    input timeout is long, so slow service calls between samples never make it hold."""
    controller = NodeProcess("controller", [*FAST, "-p", f"state_file:={state}",
                                            "-p", f"checkpoint_interval:={interval}",
                                            "-p", "use_sim_time:=true",
                                            "-p", "input_timeout:=120.0"],
                             ros_env, tmp_path / "c.log")
    return controller, Probe(ros_env)


def test_reset_read_only_goal_diagnostics_and_the_checkpoint_at_shutdown(tmp_path, ros_env):
    state = tmp_path / "state.json"
    controller, probe = _lockstep_controller(tmp_path, ros_env, state, 1000.0)
    try:
        probe.wait_connected()
        _drive(probe, 200)
        assert probe.theta_hats[-1] > 0.05  # it has moved off theta_hat0 = 0
        # ~/reset without reset_keeps_theta_hat: back to theta_hat0, the dither from phase 0
        assert probe.reset().success
        _drive(probe, 1)
        assert probe.wait_for(lambda: len(probe.theta_hats) == len(probe.thetas), 10.0)
        assert probe.theta_hats[-1] == 0.0 and probe.thetas[-1] == 0.0
        # read-only: goal may not change while running; the refusal says so
        result = probe.set_parameter("goal", "minimize")
        assert not result.successful and "read-only" in result.reason
        assert probe.get_parameter("goal") == "maximize"
        # diagnostics come once a second: wait for one sent after the last sample
        assert probe.wait_for(lambda: probe.diagnostics and
                              DIAGNOSTIC_KEYS <= set(probe.diagnostics[-1]) and
                              int(probe.diagnostics[-1]["samples_received"]) == 201, 10.0), \
            probe.diagnostics[-1:]
        entry = probe.diagnostics[-1]
        assert entry["level"] == 0 and entry["phase"] == "seeking"
        # ~/state's layout, as the README gives it for scheme-2, latched for late joiners
        assert probe.state_layouts == ["theta_hat,amplitude,xi,eta"]
        _drive(probe, 50)
        # theta_hat travels in ~/state, not with theta: wait until the last step's has come
        assert probe.wait_for(lambda: len(probe.theta_hats) == len(probe.thetas), 10.0)
        last = probe.theta_hats[-1]
    finally:
        probe.close()
        assert controller.stop() == 0
    # the interval is far too long for a periodic checkpoint: this one is the shutdown's
    saved = json.loads(state.read_text())
    assert saved["state"]["theta_hat"] == pytest.approx(last, abs=1e-12)
    assert "saved" in controller.output()


def test_a_checkpoint_of_another_controller_stops_the_node_naming_why(tmp_path, ros_env):
    state = tmp_path / "state.json"
    other = make_controller(EscConfig(scheme="scheme2", omega=5.0, k=1.0, omega_h=0.5,
                                      omega_l=0.5, decay_rate=0.05, gamma=2.0))
    other.step(0.0, 1.0)
    save_checkpoint(state, other)
    controller = NodeProcess("controller", [*FAST, "-p", f"state_file:={state}"], ros_env,
                             tmp_path / "c.log")
    assert controller.wait(60) == 2
    assert "made by a controller with omega = 5.0, this one has omega = 2.0" in \
        controller.output()
    assert "Traceback" not in controller.output()


def test_a_checkpoint_that_cannot_be_written_is_logged_and_the_controller_runs_on(tmp_path,
                                                                                 ros_env):
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("a file where the state file's folder should be")
    state = blocker / "state.json"
    controller, probe = _lockstep_controller(tmp_path, ros_env, state, 0.2)
    try:
        probe.wait_connected()
        _drive(probe, 20)
        controller.wait_for_output(f"checkpoint to {state} failed")
        _drive(probe, 20)  # still answering every sample
    finally:
        probe.close()
        assert controller.stop() == 0
    log = controller.output()
    assert "trying again in 0.2 s" in log and "Traceback" not in log


@pytest.mark.wallclock
def test_diagnostics_come_about_once_a_second_with_the_level_of_the_state(tmp_path, ros_env):
    """README: /diagnostics about once a second, OK while it runs, WARN while it waits for
    the first y or is disabled."""
    import time

    controller = NodeProcess("controller", [*FAST, "-p", "input_timeout:=60.0"], ros_env,
                             tmp_path / "c.log")
    probe = Probe(ros_env)
    arrivals = []
    probe.node.create_subscription(DiagnosticArray, "/diagnostics",
                                   lambda _m: arrivals.append(time.monotonic()), 10)
    try:
        assert probe.wait_for(lambda: len(arrivals) >= 4, 30)
        spacing = np.diff(arrivals)
        assert np.all((spacing > 0.7) & (spacing < 1.5)), spacing
        assert (probe.diagnostics[-1]["level"], probe.diagnostics[-1]["message"]) == \
            (1, "waiting for the first y")  # WARN
        for _ in range(20):
            probe.publish_y(J(probe.thetas[-1] if probe.thetas else 0.0))
            probe.spin(0.02)
        assert probe.wait_for(lambda: probe.diagnostics[-1]["level"] == 0, 10)  # OK
        assert probe.diagnostics[-1]["message"] in ("seeking", "converged")
        assert probe.enable(False).success
        assert probe.wait_for(lambda: probe.diagnostics[-1]["message"].startswith("disabled"))
        assert probe.diagnostics[-1]["level"] == 1
    finally:
        probe.close()
        controller.stop()


def test_enable_and_reset_services(tmp_path, ros_env, probe, fault_row):
    controller = NodeProcess("controller", [*FAST, "-p", "reset_keeps_theta_hat:=true"],
                             ros_env, tmp_path / "c.log")
    try:
        probe.wait_connected()
        j = lambda th: 1.0 + 4.0 * th - th * th  # noqa: E731  (max at 2)
        theta = 0.0
        for _ in range(300):
            probe.publish_y(j(theta))
            probe.spin(0.01)
            theta = probe.thetas[-1] if probe.thetas else theta
        response = probe.enable(False)
        assert response.success and "disabled" in response.message
        probe.spin(0.3)
        held = probe.thetas[-1]
        assert held == pytest.approx(probe.theta_hats[-1])  # dither stopped at theta_hat
        count = len(probe.thetas)
        for _ in range(20):
            probe.publish_y(j(theta))
            probe.spin(0.01)
        assert len(probe.thetas) == count  # disabled: samples do nothing
        assert probe.enable(True).success
        probe.publish_y(j(held))
        assert probe.wait_for(lambda: len(probe.thetas) == count + 1)
        assert probe.thetas[-1] == pytest.approx(held, abs=1e-12)  # bumpless
        assert probe.reset().success
        probe.publish_y(j(held))
        assert probe.wait_for(lambda: len(probe.thetas) == count + 2)
        assert probe.thetas[-1] == pytest.approx(held, abs=1e-12)  # reset kept theta_hat
    finally:
        controller.stop()
    fault_row(("~/enable false, then true", "hold at theta_hat, bumpless resume",
               "held, 20 samples ignored, resumed at the held theta", "0"))


BAD_AT_START = [
    ("omega", "-1.0", "must be > 0"),
    ("omega", "0.0", "must be > 0"),
    ("a0", "-0.5", "must be > 0"),
    ("gamma", "-1.0", "must be >= 0"),
    ("k", "'fast'", "wrong type"),
    ("scheme", "bogus", "one of scheme1, scheme2, tan, classical"),
    ("slew_rate", "0.0", "must be > 0"),
    ("input_timeout", "0.0", "input_timeout"),
]


def test_bad_parameters_at_start_stop_the_node_with_one_line(tmp_path, ros_env, fault_row):
    processes = []
    for index, (name, value, _allowed) in enumerate(BAD_AT_START):
        pairs = [arg for arg in FAST[1::2] if not arg.startswith(f"{name}:=")]
        args = [part for pair in pairs for part in ("-p", pair)]
        processes.append(NodeProcess("controller", [*args, "-p", f"{name}:={value}"], ros_env,
                                     tmp_path / f"c{index}.log"))
    for process, (name, _value, allowed) in zip(processes, BAD_AT_START, strict=True):
        assert process.wait(60) == 2, process.output()
        output = process.output()
        assert f"'{name}'" in output and allowed in output, output
        assert "Traceback" not in output and len(output.strip().splitlines()) == 1
    fault_row(("bad parameters at start", "exit 2, one line naming it",
               f"{len(BAD_AT_START)} of {len(BAD_AT_START)} refused", "-"))


BAD_LIVE = [
    ("k", -1.0, "Min: 0.0"),  # rclpy's descriptor range
    ("k", 0.0, "'k' = 0.0 is out of range: must be > 0"),
    ("omega_h", math.nan, "Parameter omega_h out of range"),
    ("gamma", "strong", "'gamma' = 'strong' has the wrong type"),
    ("theta_max", math.nan, "'theta_max' = nan is out of range"),
    ("slew_rate", 0.0, "'slew_rate' = 0.0"),
    ("input_timeout", -1.0, "Min: 0.0"),
    ("scheme", "scheme1", "read-only"),
    ("omega", 0.5, "read-only"),
]


def test_bad_live_changes_are_refused_and_the_node_keeps_its_values(tmp_path, ros_env, probe,
                                                                    fault_row):
    controller = NodeProcess("controller", FAST, ros_env, tmp_path / "c.log")
    try:
        probe.wait_connected()
        for name, value, reason in BAD_LIVE:
            result = probe.set_parameter(name, value)
            assert not result.successful, (name, value)
            assert reason in result.reason, (name, value, result.reason)
        assert probe.get_parameter("k") == 1.0
        assert probe.get_parameter("scheme") == "scheme2"
        accepted = probe.set_parameter("k", 2.0)
        assert accepted.successful and probe.get_parameter("k") == 2.0
        probe.publish_y(3.0)
        assert probe.wait_for(lambda: len(probe.thetas) == 1)  # still running
    finally:
        controller.stop()
    assert "Traceback" not in controller.output()
    fault_row(("bad live parameter changes", "refused with the range, old values kept",
               f"{len(BAD_LIVE)} of {len(BAD_LIVE)} refused; k still 1.0", "-"))


def test_corrupt_state_file_stops_the_node_unless_told_to_start_fresh(tmp_path, ros_env,
                                                                      fault_row):
    state = tmp_path / "state.json"
    state.write_text('{"format": "esc_ros-checkpoint", "version": 1, "config": {')
    refused = NodeProcess("controller", [*FAST, "-p", f"state_file:={state}"], ros_env,
                          tmp_path / "refused.log")
    assert refused.wait(60) == 2
    output = refused.output()
    assert f"state_file {state}: cannot be read" in output and "start_fresh_on_bad_state" in \
        output and "Traceback" not in output
    fresh = NodeProcess("controller", [*FAST, "-p", f"state_file:={state}", "-p",
                                       "start_fresh_on_bad_state:=true"], ros_env,
                        tmp_path / "fresh.log")
    try:
        deadline = time.monotonic() + 30
        while "starting from the initial state" not in fresh.output() and \
                time.monotonic() < deadline:
            time.sleep(0.2)
        assert fresh.running() and "starting from the initial state" in fresh.output()
    finally:
        fresh.stop()
    fault_row(("corrupt state_file at start", "refused; fresh start only if told",
               "exit 2 naming the file; runs with start_fresh_on_bad_state", "-"))
