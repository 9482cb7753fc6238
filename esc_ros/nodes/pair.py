"""``pair``: the plant and the controller as two nodes in one process.

Manual composition, as ros2/demos' ``manual_composition``: both nodes in one executor. A
lockstep step's messages (``/clock``, ``y``, the controller's signals, ``theta``) then go from
node to node inside the process, where Fast DDS hands them over without a transport, instead
of waking another process for each; that wake-up is what bounds the lockstep rate of separate
processes (benchmarks/REPORT.md has both). A recorder, or any other node, still gets every
message over DDS. It is for simulation: against a real plant the controller runs on its own.

    esc_ros pair --ros-args --params-file esc_ros/config/example1_scheme2.yaml \\
        -p controller:use_sim_time:=true

The parameters are the two nodes' own, from a params file's ``plant`` and ``controller``
sections or addressed to one node (``-p plant:duration:=100``). A ``-p`` without a node name
reaches both, and the node that does not declare it refuses to start, naming it.
"""

from __future__ import annotations

from esc_ros.nodes.common import run_nodes
from esc_ros.nodes.controller import ControllerNode
from esc_ros.nodes.plant import PlantNode


def main(args: list[str] | None = None) -> int:
    # the controller first: its y subscription exists when the plant looks for readers
    return run_nodes((ControllerNode, PlantNode), args)
