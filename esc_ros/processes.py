"""Start and stop our nodes as separate processes (there is no ``ros2 launch`` here).

Used by ``esc_ros demo``, the end-to-end tests and the benchmarks. Each node runs as
``python -m esc_ros.cli <node> --ros-args ...`` with the caller's environment, so a test's
loopback-only discovery range and domain id reach every process.
"""

from __future__ import annotations

import os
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
    """One node in its own process, its output going to ``log_path``."""

    def __init__(self, node: str, ros_args: list[str], env: dict[str, str],
                 log_path: Path) -> None:
        self.node = node
        self.log_path = log_path
        self._log = open(log_path, "w")
        self.process = subprocess.Popen(
            [sys.executable, "-m", "esc_ros.cli", node, "--ros-args", *ros_args],
            env=env, stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
        )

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
        self._log.flush()
        return self.log_path.read_text()


def wait_all(processes: list[NodeProcess], timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    for process in processes:
        if process.wait(max(0.0, deadline - time.monotonic())) is None:
            return False
    return True
