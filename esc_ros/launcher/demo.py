"""``esc_ros demo``: the paper's example over DDS in lockstep, recorded and checked.

Starts the recorder and then the controller (both on ``/clock``) and the lockstep plant, runs
the example to its end, stops the processes cleanly and prints a summary from the recording.
The controller and the plant share one process (``esc_ros pair``) unless ``--processes`` (or
``--managed``) asks for one each, as a deployment against a real plant has them: the pair
steps about twice as fast with the recorder listening (benchmarks/REPORT.md), and the
recording is the same message for message.
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
import time
from importlib import resources
from pathlib import Path

from esc_ros.core.axes import number_text, relative_error
from esc_ros.launcher.processes import (
    NodeProcess,
    end_lockstep_session,
    local_ros_environment,
    lockstep_counts,
    start_bridge,
    start_lockstep_session,
)
from esc_ros.params import node_params, shipped_params_file
from esc_ros.recording.reader import read_run
from esc_ros.recording.writer import DISK_STOP_STATUS, STOPPED
from esc_ros.topics import TRANSITION_EVENT
from plant_sim.config import PlantConfig

PROGRESS = re.compile(r"progress: (.*)$")


def _follow(plant: NodeProcess, printed: int) -> int:
    """Echo the plant's new progress lines; returns how many lines were seen."""
    lines = plant.output().splitlines()
    for line in lines[printed:]:
        match = PROGRESS.search(line)
        if match:
            print(f"  {match.group(1)}", flush=True)
    return len(lines)


def run_demo(args: argparse.Namespace) -> int:
    params_file = Path(args.params) if args.params else shipped_params_file(
        args.example, args.scheme)
    plant_params = node_params(params_file, "plant")
    if args.duration is not None:
        plant_params["duration"] = args.duration
    plant_config = PlantConfig.from_params(plant_params)  # refuses bad values before starting
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.exists() and not args.overwrite:
        raise FileExistsError(f"{out} exists; not overwriting a recording (remove it, or "
                              "give --overwrite)")
    env = local_ros_environment()
    logs = Path(tempfile.mkdtemp(prefix="esc_ros_demo_"))
    what = params_file.name if args.params else f"Example-{args.example} {args.scheme}"
    paired = not (args.processes or args.managed)
    shape = ("managed controller and plant" if args.managed else "controller and plant") + \
        (" in one process" if paired else " as two processes")
    print(f"demo: {what}, {shape}, {plant_config.duration:.0f} s simulated, lockstep over DDS "
          f"(domain {env['ROS_DOMAIN_ID']}, localhost only) -> {out}")
    bridge = _start_bridge(args, env, logs) if args.bridge else None
    started = time.monotonic()
    try:
        processes = start_lockstep_session(params_file, out, env, logs, plant_config.duration,
                                           plant_args=("-p", "progress_interval:=5.0"),
                                           recorder_args=("-p", "overwrite:=true", "-p",
                                                          f"min_free_space:={args.min_free_space}"),
                                           managed=args.managed, paired=paired)
    except (TimeoutError, RuntimeError) as error:
        print(f"esc_ros demo: error: the nodes did not connect: {error}", file=sys.stderr)
        if bridge is not None:
            bridge.stop()
        return 1
    recorder, controller, plant = processes
    try:
        seen = 0
        while plant.wait(0.5) is None:
            seen = _follow(plant, seen)
            if recorder.process.poll() == DISK_STOP_STATUS:
                return _recording_stopped(recorder)
            for other in {recorder, controller} - {plant}:
                if not other.running():
                    raise RuntimeError(f"{other.node} exited early:\n{other.output()}")
        _follow(plant, seen)
        if plant.process.returncode != 0:
            raise RuntimeError(f"plant failed:\n{plant.output()}")
        if end_lockstep_session(processes)[1] == DISK_STOP_STATUS:
            return _recording_stopped(recorder)
        wall = time.monotonic() - started  # start to file closed
    except RuntimeError as error:
        print(f"esc_ros demo: error: {error}", file=sys.stderr)
        return 1
    finally:
        for process in [*processes, *([bridge] if bridge else [])]:
            process.stop()
    return summarize(out, plant_config, wall, logs)


def _start_bridge(args: argparse.Namespace, env: dict[str, str], logs: Path) -> NodeProcess:
    """The Foxglove bridge on the run's /clock, its address printed, then a pause for the
    user to connect (a lockstep run is over in seconds)."""
    bridge, url = start_bridge(env, logs / "bridge.log", "-p", "use_sim_time:=true",
                               "-p", f"port:={args.bridge_port}")
    layout = resources.files("esc_ros") / "config" / "foxglove" / "esc_ros.json"
    print(f"demo: live view: open {url} in Foxglove (Open connection, Foxglove WebSocket) "
          f"with the layout {layout}; the run starts in {args.bridge_wait:g} s", flush=True)
    time.sleep(args.bridge_wait)
    return bridge


def _recording_stopped(recorder: NodeProcess) -> int:
    """The recorder's own line (where, what the file holds, how to go on), exit 3."""
    line = next((line[line.find(STOPPED):] for line in recorder.output().splitlines()
                 if STOPPED in line), f"the recorder stopped for the disk (its log: "
                f"{recorder.log_path})")
    print(f"esc_ros demo: error: {line}", file=sys.stderr)
    return DISK_STOP_STATUS


def summarize(out: Path, plant_config: PlantConfig, wall: float, logs: Path) -> int:
    run = read_run(out)
    steps = round(plant_config.duration / plant_config.dt) + 1
    theta_hat = run["/controller/theta_hat"].values[-1]
    amplitude = run["/controller/amplitude"].values[-1]
    theta_star = plant_config.optimum(run["/controller/theta_hat"].t[-1])
    error = relative_error(theta_hat, theta_star)
    counts = lockstep_counts(run)
    print(f"final theta_hat = {number_text(theta_hat, '.6f')}, theta* = "
          f"{number_text(theta_star, '.5f')}, error {100 * error:.4f} %, amplitude = "
          f"{number_text(amplitude, '.3e')}")
    print(f"wall time {wall:.1f} s for {plant_config.duration:.0f} s simulated "
          f"({plant_config.duration / wall:.0f}x real time, {steps / wall:.0f} steps/s)")
    print(f"recorded {', '.join(f'{t} {n}' for t, n in counts.items())} "
          f"(expected {steps} each) in {out}; node logs in {logs}")
    transitions = run.events.get(TRANSITION_EVENT)
    if transitions:
        print("lifecycle transitions: " + ", ".join(text for _t, text in transitions))
    if any(n != steps for n in counts.values()):
        print("esc_ros demo: error: the recording does not hold one message per step",
              file=sys.stderr)
        return 1
    return 0
