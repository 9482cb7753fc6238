"""The plant node (nodes/plant.py) over DDS: the lockstep plant's warning while it waits, how it
stops (waiting for acknowledgements, a second Ctrl-C cutting that short). Its realtime
statistics' rule is tested offline in test_plant_sim.py."""

from __future__ import annotations

import re
import signal
import time

import pytest
from ros_probe import Participant
from std_msgs.msg import Float64
from test_faults import FAST

from esc_ros.launcher.processes import NodeProcess
from esc_ros.nodes.common import DATA_QOS, FLUSH_WAITING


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
        if second_stop:  # once it says it waits: two signals before that are one to Python
            plant.wait_for_output(FLUSH_WAITING, timeout=10.0)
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


@pytest.mark.wallclock
def test_a_realtime_plant_runs_its_duration_of_wall_time_even_when_ticks_are_lost(tmp_path,
                                                                                ros_env):
    """Frozen (SIGSTOP) for 1.5 s of its 3 s: the timer's lost ticks make fewer samples, not a
    longer run, as the model's time (and shift_at) is wall time too."""
    plant = NodeProcess("plant", ["-p", "model:=static_map", "-p", "mode:=realtime", "-p",
                                  "polynomial:=[1.0, 4.0, -1.0]", "-p", "dt:=0.02", "-p",
                                  "duration:=3.0"], ros_env, tmp_path / "plant.log")
    try:
        plant.wait_for_output("realtime, dt = 0.02 s", timeout=60.0)
        time.sleep(0.5)
        plant.process.send_signal(signal.SIGSTOP)
        time.sleep(1.5)
        plant.process.send_signal(signal.SIGCONT)
        assert plant.wait(30) == 0, plant.output()
    finally:
        plant.stop()
    done = re.search(r"done: (\d+) steps to t = ([0-9.]+) s", plant.output())
    assert done, plant.output()
    assert float(done.group(2)) == 3.0
    assert int(done.group(1)) < 0.75 * 3.0 / 0.02, "the 75 ticks it was frozen for are lost"
