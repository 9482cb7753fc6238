"""The rooms as the imports show them (read from the source with ast, so a lazy import inside
a function counts too): the top-level packages import one way only, the ROS-free core needs
nothing of the nodes, the recording layer or the offline loop, and the recording and
analysis layers never import the offline room."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("esc_ros", "plant_sim", "esc_common")


def _module(path: Path) -> str:
    return ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")


def _imports() -> dict[str, set[str]]:
    """Every module of the packages and the modules of ours it imports, anywhere in it."""
    graph = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            found = set()
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Import):
                    found.update(alias.name for alias in node.names)
                elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                    found.add(node.module)
            graph[_module(path)] = {name for name in found
                                    if name.split(".")[0] in PACKAGES}
    return graph


GRAPH = _imports()


def _room(module: str, depth: int) -> str:
    return ".".join(module.split(".")[:depth])


def _edges(depth: int) -> set[tuple[str, str]]:
    return {(_room(source, depth), _room(target, depth)) for source, targets in GRAPH.items()
            for target in targets if _room(source, depth) != _room(target, depth)}


def test_the_top_level_packages_import_one_way():
    """esc_common imports neither, plant_sim only esc_common: no package imports a package
    that imports it back."""
    assert _edges(1) <= {("esc_ros", "plant_sim"), ("esc_ros", "esc_common"),
                         ("plant_sim", "esc_common")}


def _importers_of(prefix: str) -> set[str]:
    return {source for source, targets in GRAPH.items()
            if any(target == prefix or target.startswith(prefix + ".") for target in targets)}


@pytest.mark.parametrize("room", ["esc_ros.recording", "esc_ros.analysis", "esc_ros.nodes",
                                  "esc_ros.core"])
def test_the_offline_room_is_imported_by_none_of_the_live_and_recorded_layers(room):
    assert {m for m in _importers_of("esc_ros.offline") if m.startswith(room)} == set()


def test_the_core_imports_nothing_of_ours_outside_the_core():
    """Only esc_common and the ROS-free file helper (esc_ros.files: atomic writes)."""
    outside = {(source, target) for source, targets in GRAPH.items()
               if source.startswith("esc_ros.core") for target in targets
               if not target.startswith(("esc_ros.core", "esc_common", "esc_ros.files"))}
    assert outside == set()


def test_no_two_rooms_of_esc_ros_import_each_other():
    """A room (core, nodes, recording, offline, ...) that imports another which imports it
    back is one room in two folders."""
    edges = {(a, b) for a, b in _edges(2) if a.startswith("esc_ros.")
             and b.startswith("esc_ros.")}
    assert {(a, b) for a, b in edges if (b, a) in edges} == set()


def _method(path: str, name: str) -> ast.FunctionDef:
    (found,) = [node for node in ast.walk(ast.parse((ROOT / path).read_text()))
                if isinstance(node, ast.FunctionDef) and node.name == name]
    return found


def _uses(function: ast.FunctionDef, attribute: str) -> list[ast.Attribute]:
    """The places in ``function`` that read ``self.<attribute>``."""
    return [node for node in ast.walk(function) if isinstance(node, ast.Attribute)
            and node.attr == attribute and isinstance(node.value, ast.Name)
            and node.value.id == "self"]


def test_a_sample_goes_into_the_core_once_and_its_answer_comes_back_whole():
    """One trip per sample: the node's y callback hands the sample to the runtime once, and
    what it publishes for it comes in the runtime's answer, not from asking the core again."""
    assert len(_uses(_method("esc_ros/nodes/controller.py", "_on_y"), "runtime")) == 1
    assert _uses(_method("esc_ros/nodes/controller.py", "answer"), "runtime") == []
    assert _uses(_method("esc_ros/nodes/controller_outputs.py", "answer"), "_controller") == []
