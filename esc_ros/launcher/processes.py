"""Start and stop our nodes as separate processes (there is no ``ros2 launch`` here).

Used by ``esc_ros demo``, the end-to-end tests and the benchmarks. Each node runs as
``python -m esc_ros.cli <node> --ros-args ...`` with the caller's environment, so a test's
loopback-only discovery range and domain id reach every process.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path


def local_ros_environment(domain_id: int | None = None) -> dict[str, str]:
    """The caller's environment with DDS kept on this machine and a domain of its own.

    A domain id already set is kept; otherwise one is derived from the process id, so two
    runs started side by side do not see each other.
    """
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    else:
        env.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 200))
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    env["PYTHONUNBUFFERED"] = "1"
    return env


class NodeProcess:
    """One node in its own process, its output going to ``log_path``.

    ``started`` lists every one made, so a test harness can stop what a failure left running.
    """

    started: list[NodeProcess] = []

    def __init__(self, node: str, ros_args: list[str], env: dict[str, str],
                 log_path: Path, wrapper: list[str] | None = None,
                 cwd: Path | None = None) -> None:
        """``wrapper`` prefixes the command (``ip netns exec NS`` for another host)."""
        self.node = node
        self.log_path = log_path
        self._log = open(log_path, "w")
        self.process = subprocess.Popen(
            [*(wrapper or []), sys.executable, "-m", "esc_ros.cli", node, "--ros-args",
             *ros_args],
            env=env, stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            cwd=cwd,
        )
        NodeProcess.started.append(self)

    @property
    def pid(self) -> int:
        return self.process.pid

    def running(self) -> bool:
        return self.process.poll() is None

    def wait(self, timeout: float | None = None) -> int | None:
        try:
            return self.process.wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT (a clean shutdown), then SIGKILL if it does not end in ``timeout``."""
        if self.running():
            self.process.send_signal(signal.SIGINT)
            if self.wait(timeout) is None:
                self.process.kill()
                self.process.wait()
        self._log.close()
        return self.process.returncode

    def kill(self) -> None:
        self.process.kill()
        self.process.wait()

    def output(self) -> str:
        return self.log_path.read_text()

    def wait_for_output(self, *needles: str, timeout: float = 30.0,
                        any_of: tuple[str, ...] = ()) -> None:
        """Wait until the log holds every needle, and one of ``any_of`` if given; raises
        TimeoutError (with the log) if not."""
        deadline = time.monotonic() + timeout

        def found(text: str) -> bool:
            return (all(needle in text for needle in needles)
                    and (not any_of or any(needle in text for needle in any_of)))

        while not found(self.output()):
            if not self.running():
                raise RuntimeError(f"{self.node} exited:\n{self.output()}")
            if time.monotonic() > deadline:
                raise TimeoutError(f"{self.node}: no {needles} after {timeout} s:\n"
                                   f"{self.output()}")
            time.sleep(0.1)


SESSION_START_DELAY_S = 0.2
# The session's recorder ends by itself only if no one stops it (end_lockstep_session does),
# so this is a safety net, not the end of a run. It must outlast a stall of the live nodes:
# a node killed with SIGKILL while it held its Fast DDS shared-memory port's lock blocks every
# send to that port until the lock times out, 3-4 s measured (the plant's publish stuck in
# SharedMemManager::Port::try_push); a 2 s timeout closed a recording mid-run there.
SESSION_IDLE_TIMEOUT_S = 10.0


def start_lockstep_session(
    params_file: Path, out: Path, env: dict[str, str], logs: Path, duration: float,
    namespace: str = "", plant_args: tuple[str, ...] = (), recorder_args: tuple[str, ...] = (),
    controller_args: tuple[str, ...] = (), plant_host: tuple[dict, list[str]] | None = None,
    controller_wrapper: list[str] | None = None, managed: bool = False, paired: bool = False,
) -> list[NodeProcess]:
    """Recorder, controller and lockstep plant; returns them as [recorder, controller, plant].

    ``paired`` runs the controller and the plant as one process (``esc_ros pair``), returned
    in both places: it ends when the plant has, and stopping it stops both.

    ``managed`` starts the managed controller and configures and activates it (plain service
    calls, ``esc_ros lifecycle``) once the recorder is listening, so its transitions are
    recorded too.

    The plant starts only once the recorder has matched the controller's publishers, so no
    step is published before everything that records it is connected. With a namespace the
    pair and its ``/clock`` live under it, so several sessions can share a domain. On two
    hosts, ``plant_host`` is the plant's (environment, command wrapper) and
    ``controller_wrapper`` runs the recorder and controller on the other host.
    """
    plant_env, plant_wrapper = plant_host or (env, None)
    prefix = f"/{namespace.strip('/')}" if namespace else ""
    scope = ["-r", f"__ns:={prefix}", "-r", f"/clock:={prefix}/clock"] if prefix else []
    tag = namespace.strip("/").replace("/", "_") or "root"
    logs.mkdir(parents=True, exist_ok=True)
    recorder = NodeProcess(
        "recorder", [*scope, "-p", f"output:={out}", "-p", "use_sim_time:=true",
                     "-p", f"idle_timeout:={SESSION_IDLE_TIMEOUT_S}", *recorder_args], env,
        logs / f"recorder_{tag}.log", wrapper=controller_wrapper)
    plant_settings = ("-p", f"duration:={duration}", "-p", "wait_for_subscribers:=2", "-p",
                      f"start_delay:={SESSION_START_DELAY_S}", *plant_args)
    if paired:
        if managed or plant_host is not None:
            raise ValueError("a paired session has one process: no managed controller and "
                             "no plant on another host")
        # The plant waits for the recorder's y reader, then the start delay, as below: the
        # recorder learns the pair's publishers in the same discovery exchange.
        pair = NodeProcess(
            "pair", [*scope, "--params-file", str(params_file),
                     *addressed("controller", ("-p", "use_sim_time:=true", *controller_args)),
                     *addressed("plant", plant_settings)], env, logs / f"pair_{tag}.log")
        return [recorder, pair, pair]
    controller = NodeProcess(
        "managed_controller" if managed else "controller",
        [*scope, "--params-file", str(params_file), "-p", "use_sim_time:=true",
         *controller_args], env, logs / f"controller_{tag}.log", wrapper=controller_wrapper)
    try:
        if managed:
            recorder.wait_for_output("recording ", timeout=60.0)
            controller.wait_for_output("unconfigured; configure", timeout=60.0)
            lifecycle(f"{prefix}/controller", ["configure", "activate"], env,
                      wrapper=controller_wrapper)
        # theta, and the signals in either form (the controller's signal_topics)
        recorder.wait_for_output(
            f"matched {prefix}/theta\n", timeout=60.0,
            any_of=(f"matched {prefix}/controller/state\n",
                    f"matched {prefix}/controller/theta_hat\n"))
    except (TimeoutError, RuntimeError):
        controller.stop()
        recorder.stop()
        raise
    # The recorder has matched the controller already, so the plant's own matches (its
    # y readers, its theta writer) are all that is left to wait for: a short start delay.
    plant = NodeProcess("plant", [*scope, "--params-file", str(params_file), *plant_settings],
                        plant_env, logs / f"plant_{tag}.log", wrapper=plant_wrapper)
    return [recorder, controller, plant]


def lockstep_counts(run) -> dict[str, int]:
    """What a recorded lockstep session must hold once per step: y, theta and the /clock
    ticks. A tick the plant sent again while it waited for a late theta has the same time:
    not a step, and not a loss, so /clock counts distinct times (``Run.times``)."""
    counts = {topic: run.counts.get(topic, 0) for topic in ("/y", "/theta")}
    counts["/clock ticks"] = len(run.times.get("/clock", ()))
    return counts


def addressed(node: str, ros_args: tuple[str, ...]) -> list[str]:
    """``ros_args`` with each ``-p name:=value`` given to ``node`` only (``-p node:name:=``),
    as a process of several nodes needs them."""
    result, arguments = [], iter(ros_args)
    for argument in arguments:
        result.append(argument)
        if argument in ("-p", "--param"):
            assignment = next(arguments)
            name = assignment.split(":=", 1)[0]
            result.append(assignment if ":" in name else f"{node}:{assignment}")
    return result


def end_lockstep_session(processes: list[NodeProcess], timeout: float = 60.0) -> tuple[int, int]:
    """Once the plant has ended: stop the controller, then the recorder; returns their exit
    statuses. Each node, stopping, waits until its subscribers have acknowledged everything
    it published (nodes/common.py), so once the plant and the controller are gone the
    recorder holds every message, and it writes them all before it closes the file: no idle
    timeout to wait out."""
    recorder, controller, _plant = processes  # a pair is the controller and the plant
    return controller.stop(timeout), recorder.stop(timeout)


def lifecycle(node: str, transitions: list[str], env: dict[str, str],
              wrapper: list[str] | None = None, timeout: float = 60.0) -> str:
    """Request ``transitions`` of a managed node (``esc_ros lifecycle``); returns its output.
    RuntimeError, with that output, if one fails."""
    result = subprocess.run(
        [*(wrapper or []), sys.executable, "-m", "esc_ros.cli", "lifecycle", node,
         *transitions], env=env, capture_output=True, text=True, timeout=timeout,
        stdin=subprocess.DEVNULL)
    if result.returncode != 0:
        raise RuntimeError(f"esc_ros lifecycle {node} {' '.join(transitions)} exited "
                           f"{result.returncode}:\n{result.stdout}{result.stderr}")
    return result.stdout


BRIDGE_SERVING = re.compile(r"serving \d+ topics on (ws://\S+)")


def start_bridge(env: dict[str, str], log: Path, *args: str,
                 timeout: float = 30.0) -> tuple[NodeProcess, str]:
    """The Foxglove bridge (nodes/bridge.py) as a process, and the address it serves on once
    it does (RuntimeError with its output if it stops first or takes longer)."""
    bridge = NodeProcess("bridge", list(args), env, log)
    deadline = time.monotonic() + timeout
    while not (found := BRIDGE_SERVING.search(bridge.output())):
        if not bridge.running() or time.monotonic() > deadline:
            bridge.stop()
            raise RuntimeError(f"the bridge did not start:\n{bridge.output()}")
        time.sleep(0.1)
    return bridge, found.group(1)

