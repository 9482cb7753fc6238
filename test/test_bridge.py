"""The Foxglove bridge (nodes/bridge.py) seen by a client no one here wrote: Foxglove's own
TypeScript WebSocket client (test/interop/watch_bridge.mjs: @foxglove/ws-protocol over ws,
decoding with @foxglove/rosmsg2-serialization from the advertised schemas). Every process is
on the loopback and a domain of the test's own; the bridge picks a free port."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time

import numpy as np
import pytest

from esc_ros.launcher.processes import NodeProcess, start_bridge
from esc_ros.params import shipped_params_file
from esc_ros.recording.reader import read_run

PARAMS = str(shipped_params_file(1, "scheme2"))
WALL_CLOCK = ["-p", "use_sim_time:=false"]


def _bridge(tmp_path, env, *args: str) -> tuple[NodeProcess, str]:
    return start_bridge(env, tmp_path / "bridge.log", "-p", "port:=0", *args)


def _client(node_modules, url: str, seconds: float, *args: str) -> subprocess.Popen:
    return subprocess.Popen([node_modules.node, str(node_modules.folder / "watch_bridge.mjs"),
                             url, str(seconds), *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _seen(client: subprocess.Popen) -> dict:
    out, err = client.communicate(timeout=120)
    assert client.returncode == 0, err
    return json.loads(out)


def _same_over_the_overlap(received: list, recorded: list) -> None:
    """Over the window both the client and the recorder saw, ``received`` is ``recorded``:
    the same messages, values and order, none lost or added. Either may have matched the
    publisher first (then its stretch starts inside the other's); the client stops first."""
    assert len(received) > 100, len(received)
    for first, other in ((received, recorded), (recorded, received)):
        for start in (i for i, value in enumerate(other) if value == first[0]):
            overlap = min(len(first), len(other) - start)
            if other[start:start + overlap] == first[:overlap]:
                assert overlap >= len(received) - 100, (overlap, len(received))  # <= 1 s
                return
    raise AssertionError(f"the {len(received)} received are not the {len(recorded)} recorded")


@pytest.mark.wallclock
def test_a_client_sees_exactly_what_a_recording_of_the_same_realtime_run_holds(
        tmp_path, ros_env, node_modules):
    """theta, y and the controller's state: the same values in the same order as the
    recorder wrote, and a client that joins late gets the latched phase at once."""
    run = tmp_path / "run.mcap"
    recorder = NodeProcess("recorder", ["-p", f"output:={run}", *WALL_CLOCK], ros_env,
                           tmp_path / "recorder.log")
    controller = NodeProcess("controller", ["--params-file", PARAMS, *WALL_CLOCK], ros_env,
                             tmp_path / "controller.log")
    bridge, url = _bridge(tmp_path, ros_env)
    processes = [recorder, controller, bridge]
    try:
        watch = _client(node_modules, url, 6, "--topics", "/y,/theta,/controller/state")
        late = _client(node_modules, url, 2, "--late", "5", "--topics", "/controller/phase")
        time.sleep(1.0)
        plant = NodeProcess("plant", ["--params-file", PARAMS, "-p", "mode:=realtime", "-p",
                                      "dt:=0.01", "-p", "duration:=8.0"], ros_env,
                            tmp_path / "plant.log")
        processes.append(plant)
        seen, seen_late = _seen(watch), _seen(late)
        assert plant.wait(60) == 0, plant.output()
        assert controller.stop() == 0 and recorder.stop(30) == 0, recorder.output()
    finally:
        for process in processes:
            process.stop()
    assert "a client fell behind 0 time(s)" in bridge.output(), "clients that read keep up"
    assert seen["channels"]["/controller/state"] == "std_msgs/msg/Float64MultiArray"
    recording = read_run(run)
    for topic in ("/y", "/theta"):
        _same_over_the_overlap([m["data"] for _, m in seen["messages"][topic]],
                       recording[topic].values.tolist())
    _same_over_the_overlap([m["data"] for _, m in seen["messages"]["/controller/state"]],
                   recording.series["/controller/state"].values.tolist())
    assert [m["data"] for _, m in seen_late["messages"]["/controller/phase"]] == ["seeking"]


@pytest.mark.wallclock
def test_a_lockstep_run_plays_in_simulated_seconds(tmp_path, ros_env, node_modules):
    """The server's time is /clock's: every time a client gets is a step's t = k dt, in
    order, up to the plant's last step."""
    controller = NodeProcess("controller", ["--params-file", PARAMS], ros_env,
                             tmp_path / "controller.log")
    bridge, url = _bridge(tmp_path, ros_env, "-p", "use_sim_time:=true")
    processes = [controller, bridge]
    try:
        watch = _client(node_modules, url, 8, "--topics", "/clock,/y")
        time.sleep(1.0)  # the client subscribed
        plant = NodeProcess("plant", ["--params-file", PARAMS, "-p", "duration:=100.0", "-p",
                                      "wait_for_subscribers:=2"], ros_env,
                            tmp_path / "plant.log")
        processes.append(plant)
        assert plant.wait(60) == 0, plant.output()
        seen = _seen(watch)
    finally:
        for process in processes:
            process.stop()
    times = np.array(seen["times"], dtype=np.int64)
    assert times.size > 500 and np.all(np.diff(times) >= 0)
    assert np.all(times % 100_000_000 == 0), "each a step's time, t = k dt"
    assert times[-1] == 100_000_000_000
    clocks = [m["clock"]["sec"] * 10**9 + m["clock"]["nanosec"]
              for _, m in seen["messages"]["/clock"]]
    assert set(times.tolist()) <= set(clocks) and clocks[-1] == times[-1]


PROGRESS = re.compile(r"progress: t = ([0-9.]+) s")


@pytest.mark.wallclock
def test_a_client_that_stops_reading_loses_messages_not_the_loop(
        tmp_path, ros_env, node_modules):
    """A client that stops reading while a lockstep run floods it (six messages a step, as
    fast as the loop goes, until more than the socket buffers hold): its backlog overflows
    and the bridge's /diagnostics says so, and the loop keeps stepping all the while."""
    from diagnostic_msgs.msg import DiagnosticArray
    from ros_probe import Participant

    controller = NodeProcess("controller", ["--params-file", PARAMS], ros_env,
                             tmp_path / "controller.log")
    bridge, url = _bridge(tmp_path, ros_env, "-p", "use_sim_time:=true", "-p", "backlog:=16")
    listener = Participant(ros_env, "diagnostics_listener")
    overflows = []
    listener.node.create_subscription(
        DiagnosticArray, "/diagnostics", lambda message: overflows.extend(
            int(value.value) for status in message.status if status.name.endswith(": bridge")
            for value in status.values if value.key == "backlog_overflows"), 10)
    stuck = _client(node_modules, url, 300, "--stall-at", "1.5", "--stall-for", "300")
    processes = [controller, bridge]

    def plant_time() -> float:
        found = PROGRESS.findall(plant.output())
        return float(found[-1]) if found else 0.0

    try:
        time.sleep(1.0)  # the client subscribed, and stops reading before the first step
        plant = NodeProcess("plant", ["--params-file", PARAMS, "-p", "duration:=0.0", "-p",
                                      "wait_for_subscribers:=2", "-p",
                                      "progress_interval:=0.5"], ros_env,
                            tmp_path / "plant.log")
        processes.append(plant)
        # however fast this machine is: until the socket buffers are full
        assert listener.wait_for(lambda: overflows and overflows[-1] >= 1, 180), \
            (overflows[-3:], plant.output()[-300:], bridge.output())
        at_overflow = plant_time()
        listener.spin(3.0)
        assert plant_time() > at_overflow + 10.0, plant.output()[-300:]  # >= 100 steps more
        assert plant.stop() == 0, plant.output()
    finally:
        stuck.kill()
        listener.close()
        for process in processes:
            process.stop()
    assert "a client fell behind 0 time(s)" not in bridge.output(), bridge.output()


@pytest.mark.wallclock
def test_the_demo_serves_its_run_and_says_where_to_connect(tmp_path, ros_env):
    out = tmp_path / "demo.mcap"
    demo = subprocess.run([sys.executable, "-m", "esc_ros.cli", "demo", "--bridge",
                           "--bridge-port", "0", "--bridge-wait", "0", "--duration", "100",
                           "--out", str(out)], env=ros_env, capture_output=True, text=True,
                          timeout=180)
    assert demo.returncode == 0, demo.stdout + demo.stderr
    assert re.search(r"live view: open ws://127\.0\.0\.1:\d+ in Foxglove .* with the layout "
                     r"\S+esc_ros\.json", demo.stdout), demo.stdout
    assert "(expected 1001 each)" in demo.stdout and out.is_file()


@pytest.mark.parametrize(("args", "message"), [
    (["-p", "port:=70000"], "parameter 'port' = 70000 is out of range: must be an integer >= 0"),
    (["-p", "topics:=['y:nope/msg/X']"], "parameter 'topics': entry 'y:nope/msg/X' has unknown "
                                         "type"),
    (["-p", "port:={taken}"], "parameter 'address' / 'port' = 127.0.0.1:{taken}: cannot serve "
                              "there"),
], ids=["port out of range", "unknown type", "port taken"])
def test_a_bridge_that_cannot_serve_says_why_in_one_line(tmp_path, ros_env, args, message):
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        args = [arg.replace("{taken}", str(port)) for arg in args]
        bridge = NodeProcess("bridge", args, ros_env, tmp_path / "bridge.log")
        assert bridge.wait(30) == 2, bridge.output()
    output = bridge.output()
    assert message.replace("{taken}", str(port)) in output and "Traceback" not in output

