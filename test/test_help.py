"""``--help`` on every node lists its parameters and starts nothing; an argument a command
would ignore is refused, naming what it is for."""

from __future__ import annotations

import importlib

import pytest

from esc_ros.cli import NODES, main
from esc_ros.core.parameters import CONTROLLER_PARAMETERS
from esc_ros.core.runtime import CONTROLLER_NODE_PARAMETERS
from plant_sim.config import PLANT_PARAMETERS


def _tables(node: str) -> list:
    """The tables a node declares, from the tables themselves (not from the node's help)."""
    if node in ("controller", "managed_controller"):
        return [*CONTROLLER_PARAMETERS, *CONTROLLER_NODE_PARAMETERS]
    if node == "plant":
        return list(PLANT_PARAMETERS)
    if node == "pair":
        return [*CONTROLLER_PARAMETERS, *CONTROLLER_NODE_PARAMETERS, *PLANT_PARAMETERS]
    return list(importlib.import_module(f"esc_ros.nodes.{node}").PARAMETERS)


@pytest.mark.parametrize("flag", ["--help", "-h"])
@pytest.mark.parametrize("node", NODES)
def test_a_node_s_help_lists_every_parameter_with_type_default_and_range(node, flag, capsys):
    assert main([node, flag]) == 0
    text = capsys.readouterr().out
    assert text.startswith(f"usage: esc_ros {node} [--ros-args")
    lines = text.splitlines()
    for parameter in _tables(node):
        line = next((line for line in lines
                     if line.split()[:1] in ([parameter.name], [f"controller:{parameter.name}"],
                                             [f"plant:{parameter.name}"])), None)
        assert line is not None, f"{node}: no line for {parameter.name}"
        assert f"default {parameter.default_text}, {parameter.allowed}" in line, line


def test_a_node_refuses_an_argument_outside_its_ros_arguments(capsys):
    assert main(["plant", "--duration", "5", "--ros-args", "-p", "dt:=0.1"]) == 2
    error = capsys.readouterr().err
    assert error.startswith("[plant] error: unknown argument(s) --duration 5: a node takes its "
                            "parameters after --ros-args")


IGNORED = [
    (["sweep", "spec.yaml", "--out", "x.mcap"], "--out names --run's recording"),
    (["sweep", "spec.yaml", "--run", "0", "-o", "x.csv"], "--output names the sweep's CSV"),
    (["sweep", "spec.yaml", "--run", "0", "--workers", "2"], "--workers spreads a sweep"),
    (["sweep", "spec.yaml", "--run", "0", "--resume"], "--resume goes on with a sweep's CSV"),
    (["replay", "run.mcap", "--rate", "2"], "--rate is --publish's playback speed"),
    (["replay", "run.mcap", "--publish", "--lockstep", "--rate", "2"], "--rate is --publish's"),
    (["replay", "run.mcap", "--publish", "--tolerance", "1e-6"], "--tolerance is the replay's"),
    (["simulate", "--seed", "3", "--out", "x.mcap"], "--seed seeds --jitter's draws"),
    (["demo", "--bridge-port", "9000"], "--bridge-port is --bridge's port"),
]


@pytest.mark.parametrize(("argv", "message"), IGNORED, ids=[" ".join(a) for a, _ in IGNORED])
def test_an_option_the_command_would_ignore_is_refused_in_one_line(argv, message, capsys,
                                                                   tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # nothing is read or written: the refusal comes first
    assert main(argv) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and error[0].startswith(f"esc_ros {argv[0]}: error: {message}"), \
        error
    assert error[0].endswith("here it would be ignored")
    assert not list(tmp_path.iterdir())

