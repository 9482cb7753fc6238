"""docs/parameters.md's tables, generated from the parameter tables in the code.

One row per parameter of the controller (the core's and the node's), the plant and the tool
nodes: type, default, allowed values, live or read-only, which schemes use it. Prints the
markdown; ``--update docs/parameters.md`` rewrites it between the page's ``parameters``
markers. ``test/test_parameter_table.py`` fails when the page is not current.
"""

from __future__ import annotations

import sys

from readme import script_main

from esc_common.parameters import Parameter
from esc_ros.core.parameters import SCHEMES
from esc_ros.nodes.bridge import BridgeNode
from esc_ros.nodes.controller import ControllerNode
from esc_ros.nodes.plant import PlantNode
from esc_ros.nodes.player import PlayerNode
from esc_ros.nodes.recorder import RecorderNode
from esc_ros.nodes.relay import RelayNode
from esc_ros.nodes.tune import TuneNode

# (section, node): each node's own tables (PARAMETER_TABLES, which its --help lists too)
NODES = (("controller", ControllerNode), ("plant", PlantNode), ("recorder", RecorderNode),
         ("player", PlayerNode), ("relay", RelayNode), ("bridge", BridgeNode),
         ("tune", TuneNode))
SECTIONS = [(name + title, parameters, read_only) for name, node in NODES
            for title, parameters, read_only in node.PARAMETER_TABLES]


def _row(parameter: Parameter, read_only: bool | None) -> str:
    fixed = (not parameter.live) if read_only is None else read_only
    schemes = ", ".join(parameter.schemes) if parameter.schemes and \
        set(parameter.schemes) != set(SCHEMES) else "all"
    required = f"; required for {', '.join(parameter.required_for)}" \
        if parameter.required_for and parameter.default is None else ""
    return (f"| `{parameter.name}` | {parameter.kind_text} | {parameter.default_text} | "
            f"{parameter.allowed}{required} | {'read-only' if fixed else 'live'} | "
            f"{schemes} | {parameter.description} |")


def table() -> str:
    lines = []
    for title, parameters, read_only in SECTIONS:
        lines += [f"**{title}**", "",
                  "| parameter | type | default | allowed | change | schemes | what |",
                  "|---|---|---|---|---|---|---|",
                  *(_row(parameter, read_only) for parameter in parameters), ""]
    return "\n".join(lines).rstrip("\n")


def main() -> int:
    return script_main(__doc__, "parameters", table)


if __name__ == "__main__":
    sys.exit(main())
