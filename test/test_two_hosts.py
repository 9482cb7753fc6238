"""Plant on one host, controller and recorder on another: two namespaces and a veth pair.

The namespaces and the pair are made by the test itself and removed even when it fails;
discovery is limited to the two peers (LOCALHOST range + ROS_STATIC_PEERS).
"""

from __future__ import annotations

import subprocess
import sys
import uuid

import pytest
from conftest import PAPER, simulate

from esc_ros.launcher.twohosts import NamespaceUnavailable, run_two_hosts, veth_hosts
from esc_ros.recording.reader import read_run


def _namespaces_or_skip(prefix: str) -> None:
    try:
        with veth_hosts(prefix):
            pass
    except NamespaceUnavailable as error:
        pytest.skip(f"network namespaces unavailable here: {error}")


def _namespaces() -> str:
    return subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout


def test_example1_scheme2_across_two_hosts_converges_and_is_recorded(tmp_path):
    prefix = f"t{uuid.uuid4().hex[:6]}"
    _namespaces_or_skip(prefix)
    out = tmp_path / "two_hosts.mcap"
    duration = 3000.0
    assert run_two_hosts(duration, out, prefix, tmp_path) == 0  # one y/theta/clock per step
    assert prefix not in _namespaces()  # cleaned up
    run = read_run(out)
    theta_hat = run["/controller/theta_hat"].values[-1]
    assert abs(theta_hat - PAPER[1]["theta_star"]) / PAPER[1]["theta_star"] < 0.01
    assert abs(theta_hat - simulate(1, "scheme2", duration=duration).theta_hat[-1]) < 1e-9


def test_namespaces_are_removed_when_the_run_fails(tmp_path):
    prefix = f"f{uuid.uuid4().hex[:6]}"
    _namespaces_or_skip(prefix)
    with pytest.raises(RuntimeError, match="boom"):
        with veth_hosts(prefix) as (plant_ns, controller_ns):
            assert plant_ns in _namespaces() and controller_ns in _namespaces()
            raise RuntimeError("boom")
    assert prefix not in _namespaces()


def test_a_set_up_that_fails_part_way_is_an_error_not_a_skip(tmp_path, monkeypatch):
    """Only a machine that cannot make namespaces at all skips; a failing later step (here:
    a veth name that is too long) raises, and what was made is removed."""
    prefix = f"e{uuid.uuid4().hex[:6]}"
    _namespaces_or_skip(prefix)
    from esc_ros.launcher import twohosts

    real_ip = twohosts._ip

    def failing_link(*args, **kwargs):
        if args[:2] == ("link", "add"):
            args = ("link", "add", "x" * 40, *args[3:])  # the kernel refuses names > 15
        real_ip(*args, **kwargs)

    monkeypatch.setattr(twohosts, "_ip", failing_link)
    with pytest.raises(twohosts.NamespaceSetupError, match="ip link add"):
        with veth_hosts(prefix):
            pass
    assert prefix not in _namespaces()


def test_the_two_hosts_command_runs_records_and_cleans_up(tmp_path):
    """``esc_ros two-hosts`` as a user types it: exit 0, the recording holds one message per
    step, and no namespace of its prefix is left."""
    prefix = f"c{uuid.uuid4().hex[:6]}"
    _namespaces_or_skip(prefix)
    out = tmp_path / "cmd.mcap"
    result = subprocess.run([sys.executable, "-m", "esc_ros.cli", "two-hosts", "--duration",
                             "200", "--out", str(out), "--prefix", prefix],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "2001 steps" in result.stdout and "(expected 2001 each)" in result.stdout
    assert read_run(out).counts["/y"] == 2001
    assert prefix not in _namespaces()
