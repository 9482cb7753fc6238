"""Plant and controller on two hosts: two network namespaces joined by a veth pair.

``esc_ros two-hosts`` (root, iproute2) makes the namespaces ``<prefix>_plant`` and
``<prefix>_ctrl`` with the addresses 10.213.7.1 and 10.213.7.2 on the pair, runs the lockstep
plant in the first and the controller and recorder in the second, and removes everything
again, also when the run fails. Discovery is limited to the two peers: LOCALHOST discovery
range (no multicast) with ROS_STATIC_PEERS naming the other host. No packet leaves the pair.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

from esc_common.errors import EscRosError
from esc_ros.launcher.processes import (
    end_lockstep_session,
    local_ros_environment,
    lockstep_counts,
    start_lockstep_session,
)
from esc_ros.params import shipped_params_file

PLANT_ADDRESS, CONTROLLER_ADDRESS = "10.213.7.1", "10.213.7.2"


class NamespaceUnavailable(EscRosError, RuntimeError):
    """Network namespaces cannot be made here (not root, no iproute2, no permission)."""


class NamespaceSetupError(EscRosError, RuntimeError):
    """Namespaces can be made here, but setting up the two hosts failed part-way: a bug or a
    broken machine, not a reason to skip."""


def _ip(*args: str, error: type[RuntimeError] = NamespaceSetupError) -> None:
    result = subprocess.run(["ip", *args], capture_output=True, text=True)
    if result.returncode != 0:
        raise error(f"ip {' '.join(args)}: {result.stderr.strip()}")


@contextmanager
def veth_hosts(prefix: str):
    """Yields (plant namespace, controller namespace); always removes them afterwards."""
    if shutil.which("ip") is None:
        raise NamespaceUnavailable("iproute2 ('ip') is not installed")
    if os.geteuid() != 0:
        raise NamespaceUnavailable("making network namespaces needs root")
    plant, controller = f"{prefix}_plant", f"{prefix}_ctrl"
    veth_plant, veth_controller = f"{prefix[:8]}p", f"{prefix[:8]}c"
    try:
        # only the very first namespace tells whether this machine allows them at all
        _ip("netns", "add", plant, error=NamespaceUnavailable)
        _ip("netns", "add", controller)
        _ip("link", "add", veth_plant, "type", "veth", "peer", "name", veth_controller)
        for namespace, device, address in ((plant, veth_plant, PLANT_ADDRESS),
                                           (controller, veth_controller, CONTROLLER_ADDRESS)):
            _ip("link", "set", device, "netns", namespace)
            _ip("-n", namespace, "addr", "add", f"{address}/24", "dev", device)
            _ip("-n", namespace, "link", "set", device, "up")
            _ip("-n", namespace, "link", "set", "lo", "up")
        yield plant, controller
    finally:
        for namespace in (plant, controller):
            subprocess.run(["ip", "netns", "delete", namespace], capture_output=True)


def host_environment(peer: str, domain_id: int | None = None) -> dict[str, str]:
    env = local_ros_environment(domain_id)
    env["ROS_STATIC_PEERS"] = peer
    return env


def in_namespace(namespace: str) -> list[str]:
    return ["ip", "netns", "exec", namespace]


def run_two_hosts(duration: float, out: Path, prefix: str, logs: Path) -> int:
    params = shipped_params_file(1, "scheme2")
    steps = round(duration / 0.1) + 1
    with veth_hosts(prefix) as (plant_ns, controller_ns):
        controller_env = host_environment(PLANT_ADDRESS)
        plant_env = host_environment(CONTROLLER_ADDRESS, int(controller_env["ROS_DOMAIN_ID"]))
        processes = start_lockstep_session(
            params, out, controller_env, logs, duration,
            plant_args=("-p", "progress_interval:=5.0"),
            plant_host=(plant_env, in_namespace(plant_ns)),
            controller_wrapper=in_namespace(controller_ns))
        recorder, controller, plant = processes
        try:
            started = time.monotonic()
            if plant.wait(1800) != 0:
                raise RuntimeError(f"plant failed:\n{plant.output()}")
            wall = time.monotonic() - started
            end_lockstep_session(processes)
        finally:
            for process in processes:
                process.stop()
    from esc_ros.recording.reader import read_run

    run = read_run(out)
    theta_hat = run["/controller/theta_hat"].values[-1]
    counts = lockstep_counts(run)
    print(f"two hosts over veth: {steps} steps in {wall:.1f} s ({steps / wall:.0f} steps/s); "
          f"theta_hat(T) = {theta_hat:.6f}; recorded {counts} (expected {steps} each)")
    return 0 if all(n == steps for n in counts.values()) else 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="esc_ros two-hosts", description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=4000.0)
    parser.add_argument("--out", default="out/two_hosts.mcap")
    parser.add_argument("--prefix", default=f"esc{os.getpid() % 10000}")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        return run_two_hosts(args.duration, out.resolve(), args.prefix,
                             Path(tempfile.mkdtemp(prefix="esc_ros_two_hosts_")))
    except NamespaceUnavailable as error:
        print(f"esc_ros two-hosts: cannot make network namespaces here: {error}",
              file=sys.stderr)
        return 2
