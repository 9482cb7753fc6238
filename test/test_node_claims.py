"""README claims about the controller node that no other test held it to (live, over DDS)."""

from __future__ import annotations

import json
import re
import signal
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from ros_probe import Participant, Probe
from std_msgs.msg import Float64
from test_faults import FAST

from esc_ros.core import EscConfig, make_controller
from esc_ros.core.checkpoint import save_checkpoint
from esc_ros.launcher.processes import NodeProcess
from esc_ros.nodes.common import DATA_QOS
from esc_ros.nodes.plant import percentiles_ms, percentiles_text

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


def test_the_lockstep_plant_warns_every_response_timeout_while_it_waits(tmp_path, ros_env):
    """README: the lockstep plant waits for a controller that went away, warning every
    response_timeout s (and never hangs silently)."""
    plant = NodeProcess("plant", ["-p", "response_timeout:=0.5", "-p", "start_delay:=0.2"],
                        ros_env, tmp_path / "plant.log")
    silent = Participant(ros_env, "silent_controller")
    ys = []
    silent.node.create_subscription(Float64, "/y", lambda m: ys.append(m.data), DATA_QOS)
    theta = silent.node.create_publisher(Float64, "/theta", DATA_QOS)  # there, never answering
    warning = re.compile(r"\[WARN\] \[(\d+\.\d+)\] \[plant\]: no theta for step 0 ")
    try:
        silent.wait_for(lambda: len(warning.findall(plant.output())) >= 4)
        stamps = [float(t) for t in warning.findall(plant.output())]
        assert len(stamps) >= 4 and len(ys) == 1, plant.output()
        assert all(0.45 < b - a < 1.5 for a, b in zip(stamps, stamps[1:], strict=False))
        theta.publish(Float64(data=0.0))  # answered: step 1 comes, the warnings stop
        assert silent.wait_for(lambda: len(ys) == 2, 10)
    finally:
        silent.close()
        plant.stop()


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


def test_replay_publish_at_a_rate_keeps_the_recorded_timing_scaled(tmp_path, ros_env):
    """README: ``esc_ros replay --publish --rate R`` plays y (and /clock) at the recorded
    times, R times as fast."""
    import subprocess
    import sys
    import time

    from rosgraph_msgs.msg import Clock

    from esc_ros.cli import main as cli
    from esc_ros.recording.reader import read_run

    recording = tmp_path / "short.mcap"
    assert cli(["simulate", "--duration", "4", "--out", str(recording)]) == 0
    recorded = read_run(recording)["/y"]
    ends = Participant(ros_env, "replay_listener")
    ys, clocks = [], []
    ends.node.create_subscription(Float64, "/y", lambda m: ys.append((time.monotonic(),
                                                                       m.data)), DATA_QOS)
    ends.node.create_subscription(
        Clock, "/clock", lambda m: clocks.append(m.clock.sec * 10**9 + m.clock.nanosec),
        DATA_QOS)
    ends.node.create_publisher(Float64, "/theta", DATA_QOS)  # a controller is there
    player = subprocess.Popen([sys.executable, "-m", "esc_ros.cli", "replay", str(recording),
                               "--publish", "--rate", "4"], env=ros_env,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert ends.wait_for(lambda: len(ys) == len(recorded.values), 60)
        output, _ = player.communicate(timeout=30)
    finally:
        player.kill()
        ends.close()
    assert player.returncode == 0, output
    assert [y for _, y in ys] == recorded.values.tolist()
    # the recorded times on /clock, in order (another topic, another reader: its last tick
    # may still be on its way when the last y has come, and we stop listening then)
    assert set(clocks) <= set(recorded.t_ns.tolist()) and clocks == sorted(clocks)
    assert len(clocks) >= len(ys) - 2
    span = ys[-1][0] - ys[0][0]
    assert 0.8 < span < 1.6, span  # 4 s recorded, played 4x as fast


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


UNACKED = "not acknowledged by every subscriber within 3.0 s"


def _plant_with_a_frozen_subscriber(tmp_path, ros_env) -> tuple[NodeProcess, NodeProcess]:
    """A realtime plant publishing y, and a controller subscribed to it, then stopped
    (SIGSTOP): a reliable reader that can acknowledge nothing any more."""
    controller = NodeProcess("controller", FAST, ros_env, tmp_path / "c.log")
    plant = NodeProcess("plant", ["-p", "model:=static_map", "-p", "mode:=realtime",
                                  "-p", "polynomial:=[1.0, 4.0, -1.0]", "-p", "dt:=0.01"],
                        ros_env, tmp_path / "p.log")
    controller.wait_for_output("one step per sample", timeout=60.0)
    watcher = Participant(ros_env, "watcher")
    thetas = []
    watcher.node.create_subscription(Float64, "/theta", lambda m: thetas.append(m.data),
                                     DATA_QOS)
    try:  # the controller answers: it is matched with the plant both ways
        assert watcher.wait_for(lambda: len(thetas) > 20, 60.0)
    finally:
        watcher.close()
    controller.process.send_signal(signal.SIGSTOP)
    return plant, controller


@pytest.mark.wallclock
@pytest.mark.parametrize("second_stop", [False, True], ids=["one Ctrl-C", "two Ctrl-C"])
def test_stopping_waits_for_acknowledgements_and_a_second_ctrl_c_skips_it(tmp_path, ros_env,
                                                                        second_stop):
    plant, controller = _plant_with_a_frozen_subscriber(tmp_path, ros_env)
    try:
        time.sleep(0.2)  # samples the frozen controller cannot acknowledge
        plant.process.send_signal(signal.SIGINT)
        started = time.monotonic()
        if second_stop:
            time.sleep(0.5)
            plant.process.send_signal(signal.SIGINT)
        status = plant.wait(30.0)
        waited = time.monotonic() - started
    finally:
        controller.process.send_signal(signal.SIGCONT)
        controller.stop()
        plant.stop()
    assert status == 0, plant.output()
    if second_stop:  # the wait was cut short, so nothing could be reported as unacknowledged
        assert UNACKED not in plant.output() and waited < 2.5, (waited, plant.output())
    else:  # the whole flush timeout, then the topics named
        assert waited >= 2.9, waited
        assert UNACKED in plant.output() and "/y" in plant.output().split(UNACKED)[1]


def test_the_realtime_statistics_take_the_kth_smallest_at_k_int_q_n():
    """One rule for the realtime plant's p50/p99 and the benchmarks' floors beside them: of
    100 durations 1..100 ms, p50 is the 51st smallest and p99 the largest."""
    durations = [k * 1e-3 for k in range(100, 0, -1)]  # unsorted on purpose
    assert percentiles_ms(durations) == pytest.approx((51.0, 100.0))
    assert percentiles_text(durations[:3]) == "p50 99.000 ms, p99 100.000 ms"
    assert percentiles_text([]) == "no samples"
