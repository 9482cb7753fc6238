"""Node benchmark: lockstep steps/s against a raw rclpy ping-pong measured in the same run,
with and without the recorder, and against the lockstep floors (each message budget of a step
with no computation; see pingpong.py), which show how much of the gap a topic contract itself
costs; the wall time of the full 10 000 s Example-1 demo (``esc_ros demo``, verification
included) and the fixed cost of a session (start to file closed for a run of a few steps);
and the peak memory (VmHWM) of each process for a short and a long run, which must not grow
with length.

Each lockstep figure is measured twice: the plant and the controller as two processes, and as
one (``esc_ros pair``, the demo's default), each against its own floor.

Prints figures, asserts nothing. Goals: lockstep >= 0.8x ping-pong, >= 0.45x with the
recorder, the full demo in <= 35 s, the fixed cost <= 3 s.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from esc_ros.launcher.processes import (
    NodeProcess,
    end_lockstep_session,
    local_ros_environment,
    start_bridge,
    start_lockstep_session,
)
from esc_ros.nodes.plant import percentiles_ms
from esc_ros.params import shipped_params_file

HERE = Path(__file__).resolve().parent
PARAMS = shipped_params_file(1, "scheme2")
ROUNDS = 3


def peak_rss_mb(pid: int) -> float:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return float("nan")
    match = re.search(r"VmHWM:\s+(\d+) kB", status)  # none once the process is a zombie
    return int(match.group(1)) / 1024 if match else float("nan")


def round_trips(env: dict[str, str], contract: str | None = None, count: int = 10000,
                repeats: int = 3, recorder_out: Path | None = None,
                paired: bool = False) -> float:
    """Best of ``repeats`` runs of the raw ping-pong, or of the lockstep floor of a message
    ``contract`` (pingpong.py; ``paired``: both floor nodes in one process), optionally
    recorded by our recorder: a ceiling, so noise must not lower it."""
    floor = contract is not None
    server_role, client_role = ("floor_controller", "floor_plant") if floor else ("echo", "ping")
    if paired:
        server_role, client_role = None, "floor_pair"
    server = None if server_role is None else subprocess.Popen(
        [sys.executable, str(HERE / "pingpong.py"), server_role, *([contract] if floor else [])],
        env=env)
    recorder = None
    subscribers = "2" if recorder_out is not None else "1"
    rates = []
    try:  # a failure stops what was started
        if recorder_out is not None:
            recorder = NodeProcess("recorder", ["-p", f"output:={recorder_out}", "-p",
                                                "use_sim_time:=true"], env,
                                   recorder_out.with_suffix(".log"))
            if not paired:  # else theta is the client's, which waits for the recorder on y
                recorder.wait_for_output("matched /theta\n", timeout=60.0)
        for _ in range(repeats):
            out = subprocess.run([sys.executable, str(HERE / "pingpong.py"), client_role,
                                  str(count), subscribers, *([contract] if floor else [])],
                                 env=env, capture_output=True, text=True, timeout=300).stdout
            rates.append(float(out.split()[0]))
    finally:
        if server is not None:
            server.terminate()
            server.wait()
        if recorder is not None:
            recorder.stop()
    return max(rates)


def _steps_per_s(plant: NodeProcess) -> float:
    return float(re.search(r"(\d+) steps/s\n", plant.output()).group(1))


def lockstep_pair(env, logs: Path, duration: float, paired: bool = False) -> float:
    """Steps/s of the plant and the controller unrecorded: two processes, or one (paired)."""
    if paired:
        plant = NodeProcess("pair", ["--params-file", str(PARAMS), "-p",
                                     "controller:use_sim_time:=true", "-p",
                                     f"plant:duration:={duration}"], env, logs / "pair.log")
        plant.wait(600)
        return _steps_per_s(plant)
    controller = NodeProcess("controller", ["--params-file", str(PARAMS), "-p",
                                            "use_sim_time:=true"], env, logs / "c.log")
    plant = NodeProcess("plant", ["--params-file", str(PARAMS), "-p", f"duration:={duration}"],
                        env, logs / "p.log")
    plant.wait(600)
    controller.stop()
    return _steps_per_s(plant)


def recorded_session(env, logs: Path, duration: float,
                     paired: bool = False) -> tuple[float, float, dict[str, float]]:
    """(steps/s, wall s from start to file closed, peak MB per process)."""
    started = time.monotonic()
    processes = start_lockstep_session(PARAMS, logs / "run.mcap", env, logs, duration,
                                       paired=paired)
    plant = processes[2]
    peaks = {p.node: 0.0 for p in processes}
    while plant.running():
        for p in processes:
            peaks[p.node] = max(peaks[p.node], peak_rss_mb(p.pid))
        time.sleep(0.1)
    end_lockstep_session(processes)
    return _steps_per_s(plant), time.monotonic() - started, peaks


def demo_wall(env, logs: Path, *options: str) -> float:
    """Wall seconds of the whole ``esc_ros demo`` command (Example-1, 100 001 steps): start,
    run, stop, read the recording back and check it."""
    started = time.monotonic()
    subprocess.run([sys.executable, "-m", "esc_ros.cli", "demo", "--out",
                    str(logs / "demo.mcap"), "--overwrite", *options], env=env, check=True,
                   capture_output=True, timeout=1800)
    return time.monotonic() - started


REALTIME = re.compile(r"timer jitter p50 ([\d.]+) ms, p99 ([\d.]+) ms; y->theta latency "
                      r"p50 ([\d.]+) ms, p99 ([\d.]+) ms")
FAST_CONTROLLER = ["-p", "scheme:=scheme2", "-p", "omega:=2.0", "-p", "k:=1.0", "-p",
                   "omega_h:=0.5", "-p", "omega_l:=0.5", "-p", "decay_rate:=0.05", "-p",
                   "gamma:=2.0"]


def realtime(env, logs: Path, rate_hz: float, seconds: float = 10.0,
             wrappers=(None, None), plant_env=None) -> tuple[float, float, float, float]:
    """(jitter p50, p99, latency p50, p99) in ms of the realtime plant at ``rate_hz``."""
    controller = NodeProcess("controller", FAST_CONTROLLER, env, logs / f"rc{rate_hz}.log",
                             wrapper=wrappers[1])
    time.sleep(2.0)
    plant = NodeProcess("plant", ["-p", "model:=static_map", "-p",
                                  "polynomial:=[1.0, 4.0, -1.0]", "-p", "mode:=realtime", "-p",
                                  f"dt:={1.0 / rate_hz}", "-p", f"duration:={seconds}"],
                        plant_env or env, logs / f"rp{rate_hz}.log", wrapper=wrappers[0])
    plant.wait(seconds + 60)
    controller.stop()
    match = REALTIME.search(plant.output())
    return tuple(float(v) for v in match.groups()) if match else (float("nan"),) * 4


def stuck_client_latency(env, logs: Path, rate_hz: float = 100.0,
                         seconds: float = 14.0) -> tuple[float, float] | str:
    """The realtime y->theta latency p99 (ms) without the bridge, and with the bridge serving
    a Foxglove client (test/interop/watch_bridge.mjs) that stops reading for 10 s; or why
    it could not be measured."""
    interop = HERE.parent / "test" / "interop"
    node = shutil.which("node")
    if node is None or not (interop / "node_modules" / "@foxglove" / "ws-protocol").is_dir():
        return "skipped: node or test/interop's node_modules missing (make test installs them)"
    alone = realtime(env, logs, rate_hz, seconds)[3]
    bridge, url = start_bridge(env, logs / "bridge.log", "-p", "port:=0", "-p", "backlog:=64")
    client = subprocess.Popen([node, str(interop / "watch_bridge.mjs"), url, str(seconds + 4),
                               "--stall-at", "2", "--stall-for", "10"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        served = realtime(env, logs, rate_hz, seconds)[3]
    finally:
        client.kill()
        bridge.stop()
    return alone, served


def paced_floor(env, rate_hz: float, seconds: float = 10.0) -> tuple[float, float, float, float]:
    """The realtime figures of pingpong.py's paced ping against its echo: an rclpy timer and
    one message each way with no computation, the floor of the realtime plant's."""
    server = subprocess.Popen([sys.executable, str(HERE / "pingpong.py"), "echo"], env=env)
    try:
        out = subprocess.run([sys.executable, str(HERE / "pingpong.py"), "paced",
                              str(round(rate_hz * seconds)), str(1.0 / rate_hz)], env=env,
                             capture_output=True, text=True, timeout=seconds + 120).stdout
    finally:
        server.terminate()
        server.wait()
    match = REALTIME.search(out)
    return tuple(float(v) for v in match.groups()) if match else (float("nan"),) * 4


def sleep_floor(rate_hz: float, seconds: float = 10.0) -> tuple[float, float]:
    """(p50, p99) ms of |interval - period| of a bare Python loop sleeping to deadlines: what
    the machine's scheduler gives any timer, with no ROS at all."""
    period = 1.0 / rate_hz
    deadline = last = time.monotonic()
    misses = []
    for _ in range(round(rate_hz * seconds)):
        deadline += period
        time.sleep(max(0.0, deadline - time.monotonic()))
        now = time.monotonic()
        misses.append(abs(now - last - period))
        last = now
    return percentiles_ms(misses)


def _realtime_rows(label: str, figures) -> list[tuple[str, str, str, str]]:
    rows = []
    for rate, (j50, j99, l50, l99) in figures:
        goal_j = "p99 <= 1 ms" if rate == 100 and "one host" in label else ""
        rows.append((f"realtime {rate} Hz, {label}: timer jitter", f"p50 {j50:.3f} ms, "
                     f"p99 {j99:.3f} ms", "", goal_j))
        rows.append((f"realtime {rate} Hz, {label}: y->theta latency", f"p50 {l50:.3f} ms, "
                     f"p99 {l99:.3f} ms", "", goal_j))
    return rows


def collect() -> list[tuple[str, str, str, str]]:
    env = local_ros_environment()
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        logs = Path(folder)
        # The machine's speed drifts within minutes: every figure of a ratio is measured in
        # each of ROUNDS rounds, one after the other, and the best of each kept (a ceiling).
        contracts = (("topics", "one topic per signal, plant/u (8 messages a step)"),
                     ("state_u", "controller/state, plant/u (5)"),
                     ("state", "controller/state (4; the default)"))
        best: dict[str, float] = {}
        for round_number in range(ROUNDS):
            figures = {"baseline": round_trips(env, repeats=1)}
            for contract, _ in contracts:
                figures[contract] = round_trips(env, contract, repeats=1)
            figures["pair"] = lockstep_pair(env, logs, 2000.0)
            figures["recorded floor"] = round_trips(
                env, "state", repeats=1, recorder_out=logs / f"floor{round_number}.mcap")
            figures["recorded"], _, short_peaks = recorded_session(
                env, logs / f"short{round_number}", 1000.0)
            figures["one-process floor"] = round_trips(env, "state", repeats=1, paired=True)
            figures["one process"] = lockstep_pair(env, logs, 2000.0, paired=True)
            figures["recorded one-process floor"] = round_trips(
                env, "state", repeats=1, paired=True,
                recorder_out=logs / f"pairfloor{round_number}.mcap")
            figures["recorded one process"], _, short_peaks_paired = recorded_session(
                env, logs / f"pairshort{round_number}", 1000.0, paired=True)
            best = {key: max(value, best.get(key, 0.0)) for key, value in figures.items()}
        baseline = best["baseline"]
        rows.append(("raw rclpy ping-pong, 2 processes (baseline)",
                     f"{baseline:.0f} round trips/s", "1.00x", ""))
        for contract, what in contracts:
            rows.append((f"lockstep floor: {what}", f"{best[contract]:.0f} steps/s",
                         f"{best[contract] / baseline:.2f}x", ""))
        floor, pair = best["state"], best["pair"]
        rows.append(("lockstep plant + controller", f"{pair:.0f} steps/s",
                     f"{pair / baseline:.2f}x ({pair / floor:.2f}x floor)", ">= 0.8x"))
        recorded_floor, short_rate = best["recorded floor"], best["recorded"]
        rows.append(("lockstep floor (default) + our recorder", f"{recorded_floor:.0f} steps/s",
                     f"{recorded_floor / baseline:.2f}x", ""))
        rows.append(("lockstep + recorder", f"{short_rate:.0f} steps/s",
                     f"{short_rate / baseline:.2f}x ({short_rate / recorded_floor:.2f}x "
                     "floor + recorder)", ">= 0.45x"))
        one_floor, one = best["one-process floor"], best["one process"]
        rows.append(("lockstep floor (default), both nodes in one process",
                     f"{one_floor:.0f} steps/s", f"{one_floor / baseline:.2f}x", ""))
        rows.append(("lockstep esc_ros pair (plant + controller, one process)",
                     f"{one:.0f} steps/s", f"{one / baseline:.2f}x ({one / one_floor:.2f}x "
                     "its floor)", ">= 0.8x"))
        one_recorded_floor = best["recorded one-process floor"]
        one_recorded = best["recorded one process"]
        rows.append(("lockstep floor (default), one process, + our recorder",
                     f"{one_recorded_floor:.0f} steps/s",
                     f"{one_recorded_floor / baseline:.2f}x", ""))
        rows.append(("lockstep esc_ros pair + recorder", f"{one_recorded:.0f} steps/s",
                     f"{one_recorded / baseline:.2f}x ({one_recorded / one_recorded_floor:.2f}x "
                     "its floor + recorder)", ">= 0.45x"))
        fixed = {}
        for paired, what in ((False, "two processes"), (True, "esc_ros pair, the demo's")):
            fixed[paired] = sorted(recorded_session(env, logs / f"fixed{paired}{i}", 1.0,
                                                    paired=paired)[1] for i in range(5))
            low, median, high = fixed[paired][0], fixed[paired][2], fixed[paired][-1]
            rows.append((f"fixed cost: recorded session of 11 steps, {what}, start to file "
                         "closed", f"median {median:.2f} s (min {low:.2f}, max {high:.2f})",
                         "", "<= 3 s" if paired else ""))
        _rate, _wall, peaks = recorded_session(env, logs / "full", 10000.0)
        _rate, _wall, peaks_paired = recorded_session(env, logs / "pairfull", 10000.0,
                                                      paired=True)
        steps = 100_001
        for options, what, rate, fixed_s in (
                ((), "esc_ros demo: the pair + recorder", one_recorded_floor, fixed[True][2]),
                (("--processes",), "esc_ros demo --processes", recorded_floor, fixed[False][2])):
            wall = demo_wall(env, logs, *options)
            rows.append((f"full Example-1 demo ({what}), 100 001 steps, recorded and checked",
                         f"{wall:.1f} s wall ({steps / wall:.0f} steps/s overall)",
                         f"{steps / wall / baseline:.2f}x; at the floor + recorder: "
                         f"{steps / rate + fixed_s:.1f} s", "<= 35 s" if not options else ""))
        for node in ("plant", "controller", "recorder"):
            rows.append((f"peak RSS {node}, 1 000 s vs 10 000 s run",
                         f"{short_peaks[node]:.1f} MB vs {peaks[node]:.1f} MB", "", "flat"))
        for node in ("pair", "recorder"):
            rows.append((f"peak RSS {node} (esc_ros pair session), 1 000 s vs 10 000 s run",
                         f"{short_peaks_paired[node]:.1f} MB vs {peaks_paired[node]:.1f} MB",
                         "", "flat"))
        rows += _realtime_rows("one host", [(rate, realtime(env, logs, rate))
                                            for rate in (100, 1000)])
        stuck = stuck_client_latency(env, logs)
        label = "realtime 100 Hz y->theta latency p99, bridge + a client stuck 10 s"
        if isinstance(stuck, str):
            rows.append((label, stuck, "", ""))
        else:
            rows.append((label, f"{stuck[1]:.3f} ms vs {stuck[0]:.3f} ms without the bridge",
                         f"{stuck[1] - stuck[0]:+.3f} ms", "within 1 ms"))
        for rate in (100, 1000):
            j50, j99, l50, l99 = paced_floor(env, rate)
            rows.append((f"realtime floor {rate} Hz: rclpy timer + ping-pong, no computation",
                         f"jitter p50 {j50:.3f} / p99 {j99:.3f} ms, round trip p50 {l50:.3f} / "
                         f"p99 {l99:.3f} ms", "", ""))
            s50, s99 = sleep_floor(rate)
            rows.append((f"realtime floor {rate} Hz: Python time.sleep to deadlines, no ROS",
                         f"jitter p50 {s50:.3f} / p99 {s99:.3f} ms", "", ""))
        rows += _veth_rows(logs)
    return rows


def _veth_rows(logs: Path) -> list[tuple[str, str, str, str]]:
    from esc_ros.launcher.twohosts import (
        CONTROLLER_ADDRESS,
        PLANT_ADDRESS,
        NamespaceUnavailable,
        host_environment,
        in_namespace,
        veth_hosts,
    )

    try:
        with veth_hosts(f"bench{os.getpid() % 1000}") as (plant_ns, controller_ns):
            controller_env = host_environment(PLANT_ADDRESS)
            plant_env = host_environment(CONTROLLER_ADDRESS,
                                         int(controller_env["ROS_DOMAIN_ID"]))
            wrappers = (in_namespace(plant_ns), in_namespace(controller_ns))
            figures = [(rate, realtime(controller_env, logs, rate, wrappers=wrappers,
                                       plant_env=plant_env)) for rate in (100, 1000)]
    except NamespaceUnavailable as error:
        return [("realtime across a veth pair", f"skipped: {error}", "", "")]
    return _realtime_rows("across a veth pair", figures)


def main() -> None:
    for row in collect():
        print(" | ".join(row))
