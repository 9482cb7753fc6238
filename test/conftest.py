"""Shared test set-up: DDS stays on this machine, each test session gets its own domain."""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from functools import cache

import numpy as np
import pytest

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
# Under pytest-xdist each worker takes the domains of its own residue, so workers never share.
_WORKER = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw"))
_WORKERS = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
_domain = [int(os.environ.get("ROS_DOMAIN_ID", 100 + os.getpid() % 100))]


def _next_domain() -> int:
    _domain[0] += 1
    return 1 + (_domain[0] * _WORKERS + _WORKER) % 200


os.environ["ROS_DOMAIN_ID"] = str(_next_domain())
os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)

from esc_ros.core import EscConfig, make_controller  # noqa: E402
from esc_ros.offline.loop import run, step_times  # noqa: E402
from esc_ros.params import node_params, shipped_params_file  # noqa: E402
from plant_sim.config import PlantConfig  # noqa: E402

# Values stated in the paper (Section 4), never taken from our own code.
PAPER = {
    1: {"theta_star": 0.87577, "local_max": -0.47577, "local_min": 0.0, "j_star": 10.409132266},
    2: {"theta_star": -3.59205, "local_max": 2.76658, "local_min": 0.07547, "j_star": 144.6974},
}


@dataclass
class Trajectory:
    t: np.ndarray
    theta_hat: np.ndarray
    theta: np.ndarray
    amplitude: np.ndarray
    y: np.ndarray
    seeking: np.ndarray  # 1.0 while the controller's phase is seeking, else 0.0

    def last(self, seconds: float) -> np.ndarray:
        return self.t >= self.t[-1] - seconds

    def settle_time(self, target: float, band: float) -> float:
        """Time after which theta_hat stays within ``band`` (relative) of ``target``."""
        outside = np.nonzero(np.abs(self.theta_hat - target) > band * abs(target))[0]
        if len(outside) == 0:
            return float(self.t[0])
        if outside[-1] == len(self.t) - 1:
            return float("inf")
        return float(self.t[outside[-1] + 1])


def simulate(
    example: int, scheme: str, duration: float | None = None, dt: float = 0.1,
    jitter: float = 0.0, controller_overrides: dict | None = None, objective=None,
    plant_overrides: dict | None = None,
) -> Trajectory:
    path = shipped_params_file(example, scheme)
    controller_params = {**node_params(path, "controller"), **(controller_overrides or {})}
    plant_params = {**node_params(path, "plant"), **(plant_overrides or {})}
    if objective is not None:
        plant_params["polynomial"] = list(objective.coefficients)
    plant_config = PlantConfig.from_params(plant_params)
    controller = make_controller(EscConfig.from_params(controller_params))
    plant = plant_config.build()
    rows = []
    run(controller, plant, step_times(dt, duration or plant_config.duration, jitter, seed=7),
        lambda s: rows.append((s.t_ns / 1e9, s.signals.theta_hat, s.signals.theta,
                               s.signals.amplitude, s.plant.y, s.signals.phase == "seeking")))
    return Trajectory(*np.array(rows).T)


def copy_recording(source, target, edit) -> None:
    """Rewrite the MCAP file ``source`` to ``target`` with the mcap library, every message's
    data through ``edit(topic, data)``: the new bytes, or None to leave the message out."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(source, "rb") as stream_in, open(target, "wb") as stream_out:
        reader = make_reader(stream_in)
        writer = Writer(stream_out)
        writer.start(reader.get_header().profile, "test")
        summary = reader.get_summary()
        schema_ids = {sid: writer.register_schema(name=s.name, encoding=s.encoding, data=s.data)
                      for sid, s in summary.schemas.items()}
        channel_ids = {cid: writer.register_channel(
            topic=c.topic, message_encoding=c.message_encoding, metadata=c.metadata,
            schema_id=schema_ids[c.schema_id]) for cid, c in summary.channels.items()}
        for record in reader.iter_metadata():
            writer.add_metadata(record.name, record.metadata)
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            data = edit(channel.topic, message.data)
            if data is not None:
                writer.add_message(channel_id=channel_ids[channel.id],
                                   log_time=message.log_time, data=data,
                                   publish_time=message.publish_time,
                                   sequence=message.sequence)
        writer.finish()


def close_the_loop(controller, objective, until, dt: float = 0.1, most: int = 500_000):
    """Step ``controller`` on y = objective(theta) (no plant dynamics), the k-th sample at
    dt k with k its sample count, until ``until(controller)``; returns the controller. A
    condition not met within ``most`` samples fails the test rather than hanging it."""
    for _ in range(most):
        if until(controller):
            return controller
        controller.step(dt * controller.state.samples, objective(controller.state.theta))
    raise AssertionError(f"the condition was not met within {most} samples")


def shipped_config(scheme: str = "scheme2", example: int = 1, **overrides):
    """The controller configuration of a shipped params file, with ``overrides``."""
    from esc_ros.core import EscConfig
    from esc_ros.params import node_params, shipped_params_file

    return EscConfig.from_params({**node_params(shipped_params_file(example, scheme),
                                                "controller"), **overrides})


def example1_run(controller, duration: float, start: float = 0.0, dt: float = 0.1,
                 plant=None) -> dict[str, np.ndarray]:
    """Every step's t, theta, theta_hat, amplitude, clamping and windup on the Example-1
    plant (or ``plant``), from plant time ``start``."""
    from esc_ros.offline.loop import run, step_times
    from plant_sim import ExamplePlant, example_objective

    rows = []
    run(controller, plant or ExamplePlant(example_objective(1)),
        (round(start * 1e9) + t for t in step_times(dt, duration)),
        lambda s: rows.append((s.t_ns / 1e9, s.signals.theta, s.signals.theta_hat,
                               s.signals.amplitude, controller.status.clamped,
                               controller.state.windup)))
    names = ("t", "theta", "theta_hat", "amplitude", "clamped", "windup")
    trace = dict(zip(names, np.array(rows, dtype=float).T, strict=True))
    trace["clamped"] = trace["clamped"].astype(bool)
    return trace


def after_samples(n: int):
    """``until`` for close_the_loop: n samples taken."""
    return lambda controller: controller.state.samples >= n


def paper_run(example: int, scheme: str, dt: float = 0.1) -> Trajectory:
    """The paper's run, once per test session (and per mutant under mutation testing)."""
    return _paper_run(example, scheme, dt, os.environ.get("MUTANT_UNDER_TEST", ""))


@cache
def _paper_run(example: int, scheme: str, dt: float, _mutant: str) -> Trajectory:
    """Keyed by the mutant too: mutmut forks each mutant's pytest session from the process
    that ran the unmutated tests, and the test modules it had imported keep their reference
    to that process's cache (clearing it at session start does not reach them), so a run
    cached without the mutant would hide it."""
    return simulate(example, scheme, dt=dt)


FAULT = "fault"  # the user property a fault-suite row travels in (from an xdist worker too)


@pytest.fixture
def fault_row(request):
    """Adds a row (fault, expected, observed, messages lost) to the fault summary table."""
    return lambda row: request.node.user_properties.append((FAULT, tuple(row)))


@pytest.hookimpl(tryfirst=True)  # before xdist's, which reads the xdist_group markers
def pytest_collection_modifyitems(items):
    """Tests with ROS processes (the ros_env fixture) are marked ``ros``: ``-m "not ros"``
    runs the offline ones (what ``make mutate`` runs each mutant against). Under pytest-xdist
    the ``wallclock`` ones (a session on the wall clock, whose timing is what they check) are
    one group, run one after the other on one worker: two of them sharing two cores would
    make each other's timing the flake."""
    for item in items:
        if "ros_env" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.ros)
        if item.get_closest_marker("wallclock"):
            item.add_marker(pytest.mark.xdist_group("wallclock"))


def pytest_terminal_summary(terminalreporter):
    """The fault suite's summary table (issue: faults, bad input and safety limits)."""
    rows = [value for report in terminalreporter.stats.get("passed", [])
            for name, value in report.user_properties if name == FAULT and report.when == "call"]
    if not rows:
        return
    terminalreporter.section("fault summary")
    rows = [("fault", "expected", "observed", "messages lost"), *rows]
    widths = [max(len(row[i]) for row in rows) for i in range(4)]
    for row in rows:
        cells = (cell.ljust(width) for cell, width in zip(row, widths, strict=True))
        terminalreporter.write_line(" | ".join(cells))


@pytest.fixture(autouse=True)
def no_process_outlives_its_test():
    """A failing test must not leave nodes running into the next one (or into CI's end)."""
    from esc_ros.launcher.processes import NodeProcess

    yield
    while NodeProcess.started:
        process = NodeProcess.started.pop()
        if process.running():
            process.kill()


def record_lockstep(params_file, out, env, logs, duration: float,
                    timeout: float = 180.0) -> list:
    """A recorded lockstep session to its end: the plant finishes, the controller is stopped,
    then the recorder, which closes the file. Returns [recorder, controller, plant]."""
    from esc_ros.launcher.processes import start_lockstep_session

    return finish_lockstep(start_lockstep_session(params_file, out, env, logs, duration),
                           timeout)


def finish_lockstep(processes: list, timeout: float = 180.0) -> list:
    """A started lockstep session ([recorder, controller, plant]) to its end, each exiting 0;
    every process is stopped whatever happens. Returns them."""
    from esc_ros.launcher.processes import end_lockstep_session

    recorder, controller, plant = processes
    try:
        assert plant.wait(timeout) == 0, plant.output()
        assert end_lockstep_session(processes) == (0, 0), (controller.output(),
                                                           recorder.output())
    finally:
        for process in processes:
            process.stop()
    return processes


@dataclass(frozen=True)
class NodeModules:
    node: str  # the node executable
    folder: object  # test/interop: its scripts and node_modules


@pytest.fixture(scope="session")
def node_modules() -> NodeModules:
    """Foxglove's TypeScript packages (test/interop, pinned by its package-lock.json),
    installed with ``npm ci`` when one of them is missing; skipped without node and npm."""
    import fcntl
    import json
    import shutil
    import subprocess
    from pathlib import Path

    folder = Path(__file__).resolve().parent / "interop"
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None or npm is None:
        pytest.skip("node and npm are not installed: the Foxglove TypeScript packages need them")
    wanted = json.loads((folder / "package.json").read_text())["dependencies"]
    # one install for all xdist workers: npm ci empties node_modules first, so a second
    # worker's install beside it fails; the lock makes the others wait, then find it done
    with open(folder / ".install.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not all((folder / "node_modules" / name).is_dir() for name in wanted):
            subprocess.run([npm, "ci", "--no-audit", "--no-fund"], cwd=folder, check=True,
                           capture_output=True, timeout=600)
    return NodeModules(node, folder)


@pytest.fixture
def probe(ros_env):
    """A DDS participant in the test (test/ros_probe.py): publishes y, hears theta and the
    controller's topics; closed after the test."""
    from ros_probe import Probe

    probe = Probe(ros_env)
    yield probe
    probe.close()


@pytest.fixture
def ros_env(tmp_path):
    """Environment for child processes: loopback-only DDS and a domain of this test's own."""
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(_next_domain())
    env["PYTHONUNBUFFERED"] = "1"
    env["ROS_LOG_DIR"] = str(tmp_path / "ros_log")
    return env

