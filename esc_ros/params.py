"""ROS 2 params files (``node_name: ros__parameters: {...}``) and the shipped configurations.

The same files load with ``--ros-args --params-file FILE`` on the nodes and with ``--params``
on the offline commands. The shipped ones, one per paper run, are package data so a pip install
finds them too.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from esc_common.parameters import by_name, closest_name
from esc_ros.core import SCHEMES
from esc_ros.core.runtime import CONTROLLER_NODE_PARAMETERS

__all__ = ["closest_name", "command_line_overrides", "load_params_file", "node_params",
           "shipped_params_file"]

EXAMPLES = (1, 2)


def shipped_params_file(example: int, scheme: str) -> Path:
    if example not in EXAMPLES:
        raise ValueError(f"--example {example!r} is out of range: must be one of {EXAMPLES}")
    if scheme not in SCHEMES:
        raise ValueError(f"--scheme {scheme!r} is out of range: must be one of {SCHEMES}")
    return shipped_file(f"example{example}_{scheme}")


def shipped_file(name: str, folder: str = "") -> Path:
    """A file that comes with the package (``esc_ros/config/[folder/]<name>.yaml``)."""
    path = Path(str(resources.files("esc_ros") / "config" / folder / f"{name}.yaml"))
    if not path.is_file():
        raise ValueError(f"no shipped params file {name!r}")
    return path


def existing_or_shipped(path: Path, folder: str = "") -> Path | None:
    """``path`` if it is a file; else, when it is spelled as a shipped file's place in the
    checkout (``esc_ros/config/[folder/]NAME.yaml``, as the README writes them), the
    installed package's copy, so the README's commands work from any folder after a pip
    install; else None."""
    if path.is_file():
        return path
    if path.parent.as_posix().endswith("/".join(("esc_ros/config", folder)).rstrip("/")):
        try:
            return shipped_file(path.stem, folder)
        except ValueError:
            return None
    return None


def load_params_file(path: str | Path) -> dict[str, dict[str, Any]]:
    """{node name: parameters}; ``/**`` entries apply to every node, a node's own win."""
    path = Path(path)
    try:
        document = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as error:
        raise ValueError(f"params file {path}: cannot be read ({error})") from None
    if not isinstance(document, dict):
        raise ValueError(f"params file {path}: expected 'node_name: ros__parameters: ...'")
    shared: dict[str, Any] = {}
    nodes: dict[str, dict[str, Any]] = {}
    for key, section in document.items():
        if not isinstance(section, dict) or not isinstance(section.get("ros__parameters"), dict):
            raise ValueError(f"params file {path}: section {key!r} has no 'ros__parameters' map")
        name = str(key).rstrip("/").rsplit("/", 1)[-1]
        (shared if name == "**" else nodes.setdefault(name, {})).update(section["ros__parameters"])
    return {name: {**shared, **params} for name, params in nodes.items()}


def node_params(path: str | Path, node: str) -> dict[str, Any]:
    sections = load_params_file(path)
    if node not in sections:
        raise ValueError(f"params file {path}: no section for node '{node}'")
    params = sections[node]
    params.pop("use_sim_time", None)  # a ROS clock setting, not a controller/plant parameter
    if node == "controller":  # how the node runs (input_timeout, state_file, ...), not the law
        for name in by_name(CONTROLLER_NODE_PARAMETERS):
            params.pop(name, None)
    return params


def command_line_overrides(argv: list[str], node: str) -> dict[str, str]:
    """{parameter: where it was given} for the overrides a node gets from its ROS arguments.

    ``-p name:=value`` / ``--param`` (``node:name:=value`` only for that node) and the
    ``--params-file`` sections addressed to ``node`` by name (``node``, ``/ns/node``,
    ``/**/node``). Entries of ``/**`` sections apply to every node, so they are not reported:
    most of them are meant for the other nodes.
    """
    overrides: dict[str, str] = {}
    in_ros_args = False
    arguments = iter(argv)
    for argument in arguments:
        if argument == "--ros-args":
            in_ros_args = True
        elif argument == "--":
            in_ros_args = False
        elif in_ros_args and argument in ("-p", "--param"):
            assignment = next(arguments, "")
            name = assignment.split(":=", 1)[0]
            target, _, name = name.rpartition(":")
            if not target or target == node:
                overrides[name] = f"-p {assignment}"
        elif in_ros_args and argument == "--params-file":
            path = next(arguments, "")
            try:
                document = yaml.safe_load(Path(path).read_text())
            except (OSError, yaml.YAMLError):
                continue  # rcl has read it already, or refused it with its own message
            for key, section in (document or {}).items():
                if str(key).rstrip("/").rsplit("/", 1)[-1] != node or not isinstance(
                        section, dict):
                    continue
                for name in section.get("ros__parameters") or {}:
                    overrides[name] = f"--params-file {path}"
    return overrides
