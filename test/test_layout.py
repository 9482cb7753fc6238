"""The Foxglove layout (analysis/layout.py, the shipped esc_ros/config/foxglove/esc_ros.json)
names topics and fields the nodes really publish: checked against a reference bag (a live
lockstep recording of the nodes) and a two-axis run, so renaming a topic, reordering the
controller's state or changing theta's type for several axes fails here."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from conftest import shipped_config

from esc_ros.analysis.layout import foxglove_layout
from esc_ros.cli import main as cli
from esc_ros.core import EscConfig
from esc_ros.params import node_params
from esc_ros.recording.reader import read_run

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "esc_ros/config/foxglove/esc_ros.json"
PATH = re.compile(r"^(/[\w/]+)\.data(?:\[(\d+)\])?$")
ARRAY = "std_msgs/msg/Float64MultiArray"


def _lines(layout: dict) -> list[tuple[str, str]]:
    """(message path, label) of every plotted or watched path."""
    return [(path["value"], path.get("label", "")) for panel in layout["configById"].values()
            for path in panel.get("paths", [])]


def _check_against(layout: dict, run) -> None:
    state_label = run.series["/controller/state"].label.split(",")
    for path, label in _lines(layout):
        topic, index = PATH.match(path).groups()
        assert topic in run.types, f"{path}: {topic} is not published ({sorted(run.types)})"
        if index is None:
            assert run.types[topic] != ARRAY, f"{path}: {topic} is an array, give the entry"
            continue
        assert run.types[topic] == ARRAY, f"{path}: {topic} has no entries"
        if topic == "/controller/state":
            assert state_label[int(index)] == label, (path, label, state_label)
        else:
            assert int(index) < run.series[topic].values.shape[1], path
    topics = {panel.get("topicToRender") for panel in layout["configById"].values()}
    assert all(topic in run.types for topic in topics - {None}), topics


def test_the_shipped_layout_is_the_one_the_code_builds():
    assert json.loads(SHIPPED.read_text()) == foxglove_layout(shipped_config())


@pytest.mark.parametrize("bag", ["example1_scheme2", "example1_scheme1", "example2_tan"])
def test_every_path_of_the_shipped_layout_is_in_a_recording_of_the_nodes(bag):
    _check_against(json.loads(SHIPPED.read_text()), read_run(ROOT / "bags" / f"{bag}.mcap"))


def test_a_two_axis_layout_has_a_line_per_axis_at_its_entries(tmp_path):
    params = ROOT / "esc_ros/config/quadratic2_scheme2.yaml"
    out = tmp_path / "two.mcap"
    assert cli(["simulate", "--params", str(params), "--duration", "5", "--out", str(out)]) == 0
    layout = foxglove_layout(EscConfig.from_params(node_params(params, "controller")))
    theta_lines = [label for path, label in _lines(layout) if path.startswith("/theta")]
    assert len(theta_lines) == 2
    _check_against({"configById": {k: v for k, v in layout["configById"].items()
                                   if k.startswith("Plot")}}, read_run(out))


def test_esc_ros_layout_writes_the_file_a_user_imports(tmp_path, capsys):
    out = tmp_path / "mine.json"
    assert cli(["layout", "-o", str(out)]) == 0
    assert json.loads(out.read_text()) == json.loads(SHIPPED.read_text())
    assert "Import from file" in capsys.readouterr().out
