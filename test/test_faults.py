"""Faults on a running loop, as separate processes over DDS (loopback, own domain): bad
samples, a killed plant or controller, a lossy or slow link, a limit below the optimum.

Each test adds a row to the fault summary table printed at the end of the run
(fault, expected, observed, messages lost).
"""

from __future__ import annotations

import json
import math
import re
import signal
import time

import numpy as np
import pytest
from conftest import PAPER
from ros_probe import Participant, Probe
from std_msgs.msg import Float64

from esc_ros.launcher.processes import NodeProcess, end_lockstep_session, start_lockstep_session
from esc_ros.nodes.common import DATA_QOS
from esc_ros.params import shipped_params_file
from esc_ros.recording.reader import read_run
from plant_sim import example_objective

SCHEME2 = shipped_params_file(1, "scheme2")
FAST = ["-p", "scheme:=scheme2", "-p", "omega:=2.0", "-p", "k:=1.0", "-p", "omega_h:=0.5",
        "-p", "omega_l:=0.5", "-p", "decay_rate:=0.05", "-p", "gamma:=2.0", "-p", "a0:=0.4",
        "-p", "theta_hat0:=0.0"]


def _wait(condition, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.1)
    return True


def _checkpointed_samples(state) -> int:
    """Samples taken by the controller state in a checkpoint file (0: none yet)."""
    try:
        return json.loads(state.read_text())["state"]["samples"]
    except (OSError, ValueError, KeyError):
        return 0


def _latest(probe: Probe, key: str) -> str | None:
    return probe.diagnostics[-1].get(key) if probe.diagnostics else None


def test_nan_inf_bursts_and_frozen_time_change_nothing(tmp_path, ros_env, probe, fault_row):
    controller = NodeProcess("controller", FAST, ros_env, tmp_path / "c.log")
    try:
        probe.wait_connected()
        j = example_objective(1)
        for _ in range(20):
            probe.publish_y(j(0.5))
            probe.spin(0.02)
        assert probe.wait_for(lambda: len(probe.thetas) == 20)
        probe.wait_for(lambda: _latest(probe, "samples_received") == "20", 5)
        theta_hat = float(_latest(probe, "theta_hat"))
        for value in [math.nan, math.inf, -math.inf] * 10:
            probe.publish_y(value)
        assert probe.wait_for(lambda: _latest(probe, "samples_rejected") == "30", 10)
        assert len(probe.thetas) == 20  # nothing was answered
        assert float(_latest(probe, "theta_hat")) == theta_hat  # no state change
        probe.publish_y(j(0.5))
        assert probe.wait_for(lambda: len(probe.thetas) == 21)
    finally:
        controller.stop()
    fault_row(("30 NaN/Inf samples", "rejected, counted, no state change",
               "30 rejected, theta_hat unchanged", "0"))

    # the same controller on a /clock that does not advance
    controller = NodeProcess("controller", [*FAST, "-p", "use_sim_time:=true"], ros_env,
                             tmp_path / "c2.log")
    try:
        probe.thetas.clear()
        probe.diagnostics.clear()
        probe.wait_connected()
        probe.publish_clock(5 * 10**9)
        probe.spin(0.3)
        for _ in range(10):
            probe.publish_y(j(0.5))
            probe.spin(0.02)
        assert probe.wait_for(lambda: _latest(probe, "samples_received") == "10", 10)
        assert len(probe.thetas) == 1  # the first sample only; the time never advanced
        assert _latest(probe, "samples_rejected") == "8"  # the 9th waits for the clock
        probe.publish_clock(6 * 10**9)
        assert probe.wait_for(lambda: len(probe.thetas) == 2)  # ...and is taken at t = 6 s
    finally:
        controller.stop()
    fault_row(("10 samples at one /clock time", "first taken, rest not integrated",
               "1 taken, 8 rejected, 1 taken when the clock moved", "0"))


def test_nothing_is_sent_before_the_first_sample(tmp_path, ros_env, probe):
    """A plant that is slow to come up must not get a theta nobody asked for."""
    controller = NodeProcess("controller", [*FAST, "-p", "input_timeout:=0.5"], ros_env,
                             tmp_path / "c.log")
    try:
        probe.wait_connected()
        probe.spin(2.0)  # four input timeouts
        assert probe.thetas == [] and probe.theta_hats == []
        waiting = [d for d in probe.diagnostics if d["message"] == "waiting for the first y"]
        assert waiting and waiting[-1]["level"] == 1  # WARN
        probe.publish_y(1.0)
        assert probe.wait_for(lambda: len(probe.thetas) == 1)
        probe.spin(1.5)  # now the timeout is armed: one hold
        assert len(probe.thetas) == 2 and probe.thetas[-1] == pytest.approx(0.0)  # theta_hat0
    finally:
        controller.stop()


@pytest.mark.wallclock
def test_plant_killed_for_seconds_then_restarted(tmp_path, ros_env, probe, fault_row):
    plant_args = ["-p", "model:=static_map", "-p", "polynomial:=[1.0, 4.0, -1.0]",
                  "-p", "lag_tau:=0.05", "-p", "dt:=0.02", "-p", "mode:=realtime"]
    controller = NodeProcess("controller", [*FAST, "-p", "input_timeout:=1.0"], ros_env,
                             tmp_path / "c.log")
    plant = NodeProcess("plant", plant_args, ros_env, tmp_path / "p1.log")
    def stale_for(seconds: float) -> list[dict]:
        stale = [d for d in probe.diagnostics if d["message"].startswith("stale input")]
        return stale if stale and float(stale[-1]["stale_seconds"]) > seconds else []

    try:
        assert probe.wait_for(lambda: len(probe.thetas) >= 300 and probe.diagnostics, 60)
        before = float(_latest(probe, "theta_hat"))
        plant.kill()
        killed = len(probe.thetas)
        assert probe.wait_for(lambda: stale_for(6.0), 60)  # the plant stays down 6+ s
        stale = stale_for(6.0)
        assert stale[-1]["level"] == 1  # WARN
        frozen = float(stale[-1]["theta_hat"])
        assert len(probe.thetas) - killed <= 3  # answers in flight at the kill, then the hold
        assert probe.thetas[-1] == pytest.approx(frozen)  # held at theta_hat, dither stopped
        held_count = len(probe.thetas)
        plant = NodeProcess("plant", plant_args, ros_env, tmp_path / "p2.log")
        assert probe.wait_for(lambda: len(probe.thetas) > held_count, 30)
        resumed = probe.thetas[held_count:]
        assert resumed and abs(resumed[0] - frozen) < 0.05  # no jump when samples return
        probe.wait_for(lambda: len(probe.thetas) > held_count + 500 and
                       abs(float(_latest(probe, "theta_hat")) - 2.0) < 0.05, 60)
        final = float(_latest(probe, "theta_hat"))
        assert abs(final - 2.0) < 0.05, final
        assert _latest(probe, "message") in ("seeking", "converged")
    finally:
        plant.stop()
        controller.stop()
    fault_row(("plant killed 7 s, restarted", "hold + WARN stale, resume, converge",
               f"held at {frozen:.3f} (was {before:.3f}), theta_hat -> {final:.3f}",
               "none recorded (plant down)"))


def test_controller_sigkill_restart_continues_from_its_checkpoint(tmp_path, ros_env, fault_row):
    state = tmp_path / "controller_state.json"
    out = tmp_path / "run.mcap"
    controller_args = ("-p", f"state_file:={state}", "-p", "checkpoint_interval:=0.5")
    dt = 0.5  # coarser than the params file's 0.1 s: the same run in fewer steps
    processes = start_lockstep_session(SCHEME2, out, ros_env, tmp_path, 4500.0,
                                       plant_args=("-p", f"dt:={dt}", "-p",
                                                   "response_timeout:=1.0"),
                                       controller_args=controller_args)
    recorder, controller, plant = processes
    try:
        assert _wait(lambda: _checkpointed_samples(state) > 1000, 60)  # well under way
        assert plant.running()
        controller.process.send_signal(signal.SIGKILL)
        controller.wait(10)
        plant.wait_for_output("no theta for step")  # the plant waits, with a clear log
        restarted = NodeProcess("controller", ["--params-file", str(SCHEME2), "-p",
                                               "use_sim_time:=true", *controller_args],
                                ros_env, tmp_path / "controller_restarted.log")
        processes.append(restarted)
        assert plant.wait(180) == 0, plant.output()
        assert restarted.stop() == 0
        assert recorder.stop(30) == 0
    finally:
        for process in processes:
            process.stop()
    assert "a controller appeared; resending step" in plant.output()
    assert "restored" in restarted.output()
    run = read_run(out)
    theta_hat = run["/controller/theta_hat"]
    # No new transient from theta_hat(0) = -1: after the restart theta_hat stays near where
    # the checkpoint left it, never back towards the start.
    after = theta_hat.values[theta_hat.t > 2000.0]
    assert after.min() > 0.5, after.min()
    final = theta_hat.values[-1]
    theta_star = PAPER[1]["theta_star"]
    assert abs(final - theta_star) / theta_star < 0.002, final
    steps = int(4500.0 / dt) + 1
    lost = steps - len(np.unique(run["/y"].t_ns))
    fault_row(("controller SIGKILL, restarted with state_file",
               "continue from checkpoint, converge",
               f"resumed from the checkpoint, theta_hat(T) = {final:.5f} "
               f"(theta* {theta_star})", str(lost)))


def test_a_restarted_controller_answers_again_the_step_its_checkpoint_took(tmp_path, ros_env,
                                                                           probe, fault_row):
    """Killed after checkpointing step k but before the plant got theta_k: the plant sends
    step k again (same /clock time) and must get an answer, or lockstep would stall."""
    state = tmp_path / "state.json"
    args = [*FAST, "-p", "use_sim_time:=true", "-p", f"state_file:={state}", "-p",
            "checkpoint_interval:=0.2"]
    j = example_objective(1)
    controller = NodeProcess("controller", args, ros_env, tmp_path / "c1.log")
    try:
        probe.wait_connected()
        for k in range(1, 31):
            probe.publish_clock(k * 100_000_000)
            probe.spin(0.01)
            probe.publish_y(j(0.5))
            assert probe.wait_for(lambda k=k: len(probe.thetas) == k)
        answer = probe.thetas[-1]
        assert _wait(lambda: _checkpointed_samples(state) == 30, 30)  # step 30 is saved
        controller.process.send_signal(signal.SIGKILL)
        controller.wait(10)
        # The killed controller's y reader still counts until its lease ends (or drops out
        # meanwhile): wait, as the plant does, for a reader beyond the fewest seen since.
        readers = {"fewest": probe.y.get_subscription_count()}

        def new_reader() -> bool:
            count = probe.y.get_subscription_count()
            readers["fewest"] = min(readers["fewest"], count)
            return count > readers["fewest"]

        controller = NodeProcess("controller", args, ros_env, tmp_path / "c2.log")
        assert probe.wait_for(new_reader, 60.0), controller.output()
        probe.spin(0.2)
        # step 30 again, then 31, each as the lockstep plant sends it: /clock, y, and /clock
        # again every 50 ms (its subscribers take /clock best effort) until theta comes
        for k, count in ((30, 31), (31, 32), (32, 33)):
            probe.publish_clock(k * 100_000_000)
            probe.spin(0.05)
            probe.publish_y(j(0.5))
            for _ in range(100):
                if probe.wait_for(lambda count=count: len(probe.thetas) == count, 0.05):
                    break
                probe.publish_clock(k * 100_000_000)
            assert len(probe.thetas) == count, controller.output()
        # answered with the restored theta (= theta_hat: the dither restarts at phase 0 after
        # a restore, as after any hold), not integrated a second time
        restored = float(re.search(r"theta_hat = ([-\d.e+]+)", controller.output()).group(1))
        assert probe.thetas[30] == pytest.approx(restored, rel=1e-5)
        assert abs(probe.thetas[30] - answer) < 0.4  # within one dither amplitude (a0) of it
        assert probe.thetas[32] != probe.thetas[30]  # and the run goes on, dither restarted
    finally:
        controller.stop()
    assert "restored" in controller.output()
    fault_row(("controller SIGKILL after checkpointing step k, before theta_k",
               "the resent step k is answered, run goes on",
               "answered with the restored theta, steps k+1, k+2 follow", "0"))


def test_theta_max_below_the_optimum_clamps_without_windup(tmp_path, ros_env, fault_row):
    out = tmp_path / "clamped.mcap"
    processes = start_lockstep_session(SCHEME2, out, ros_env, tmp_path, 1500.0,
                                       plant_args=("-p", "dt:=0.25"),  # coarse: fewer steps
                                       controller_args=("-p", "theta_max:=0.5"))
    recorder, controller, plant = processes
    try:
        assert plant.wait(120) == 0
        assert end_lockstep_session(processes) == (0, 0)
    finally:
        for process in processes:
            process.stop()
    run = read_run(out)
    theta, theta_hat = run["/theta"].values, run["/controller/theta_hat"].values
    assert theta.max() <= 0.5 and theta_hat.max() <= 0.5
    fault_row(("theta_max = 0.5 < theta* = 0.876", "theta <= 0.5, no windup",
               f"max theta {theta.max():.4f}, max theta_hat {theta_hat.max():.4f}",
               "0"))


@pytest.mark.wallclock
def test_realtime_loop_through_a_lossy_slow_link_converges(tmp_path, ros_env, probe, fault_row):
    out = tmp_path / "lossy.mcap"
    recorder = NodeProcess("recorder", [
        "-p", f"output:={out}", "-p",
        "topics:=['upstream/y', 'y', 'theta', 'upstream/theta', 'controller/state']"],
        ros_env, tmp_path / "recorder.log")
    relay = NodeProcess("relay", ["-p", "loss:=0.05", "-p", "delay:=0.02", "-p", "seed:=5"],
                        ros_env, tmp_path / "relay.log")
    controller = NodeProcess("controller", [*FAST, "-p", "input_timeout:=1.0"], ros_env,
                             tmp_path / "controller.log")
    plant = NodeProcess("plant", ["-p", "model:=static_map", "-p", "polynomial:=[1.0, 4.0, -1.0]",
                                  "-p", "lag_tau:=0.05", "-p", "dt:=0.02", "-p",
                                  "mode:=realtime", "-r", "y:=upstream/y", "-r",
                                  "theta:=upstream/theta"], ros_env, tmp_path / "plant.log")
    processes = [recorder, relay, controller, plant]
    try:
        # enough samples for the loss statistics, and converged
        assert probe.wait_for(lambda: len(probe.theta_hats) >= 800 and
                              abs(probe.theta_hats[-1] - 2.0) < 0.05, 90)
    finally:
        for process in reversed(processes):
            process.stop()
    run = read_run(out)
    counts = run.counts
    y_lost = 1 - counts["/y"] / counts["/upstream/y"]
    theta_lost = 1 - counts["/upstream/theta"] / counts["/theta"]
    assert 0.02 < y_lost < 0.09 and 0.02 < theta_lost < 0.09, counts
    final = run["/controller/theta_hat"].values[-1]
    assert abs(final - 2.0) < 0.1, final
    assert "relay counts" in relay.output()
    fault_row((
        "5 % loss + 20 ms delay each way, realtime 50 Hz", "converges; counts show the loss",
        f"theta_hat -> {final:.3f} (optimum 2)",
        f"y {counts['/upstream/y'] - counts['/y']} of {counts['/upstream/y']}, theta "
        f"{counts['/theta'] - counts['/upstream/theta']} of {counts['/theta']}"))


def test_the_relay_delays_both_ways_in_order(tmp_path, ros_env):
    """README: the relay delays messages both ways (and, at loss 0, drops none)."""
    import time

    relay = NodeProcess("relay", ["-p", "delay:=0.3"], ros_env, tmp_path / "relay.log")
    ends = Participant(ros_env, "link_ends")
    arrivals = {"/y": [], "/upstream/theta": []}
    for topic, received in arrivals.items():
        ends.node.create_subscription(
            Float64, topic, lambda m, r=received: r.append((time.monotonic(), m.data)),
            DATA_QOS)
    senders = {"/upstream/y": "/y", "/theta": "/upstream/theta"}
    publishers = {source: ends.node.create_publisher(Float64, source, DATA_QOS)
                  for source in senders}
    sent = {source: [] for source in senders}
    try:
        assert ends.wait_for(lambda: all(p.get_subscription_count() for p in
                                         publishers.values()) and
                             all(ends.node.count_publishers(t) for t in arrivals))
        ends.spin(0.3)
        for k in range(10):
            for source, publisher in publishers.items():
                sent[source].append(time.monotonic())
                publisher.publish(Float64(data=float(k)))
            ends.spin(0.05)
        assert ends.wait_for(lambda: all(len(r) == 10 for r in arrivals.values()), 10)
    finally:
        ends.close()
        relay.stop()
    for source, target in senders.items():
        times, values = zip(*arrivals[target], strict=True)
        assert list(values) == [float(k) for k in range(10)]  # in order, none lost
        delays = [arrived - left for arrived, left in zip(times, sent[source], strict=True)]
        assert all(0.29 < d < 0.6 for d in delays), (target, delays)
    assert ("relay counts: upstream/y forwarded 10 dropped 0, theta forwarded 10 dropped 0"
            in relay.output())
