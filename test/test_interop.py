"""Every kind of file we write opens in three independent readers, with the same values.

Readers: rosbags, mcap_ros2 (Python) and Foxglove's TypeScript stack (@mcap/core,
@foxglove/rosmsg with ros2: true, @foxglove/rosmsg2-serialization; pinned in
test/interop/package-lock.json, installed by conftest's node_modules). Each decodes every
message of every channel; per topic the count must equal the file's summary statistics
and the digest of the decoded values (numbers as their IEEE bytes) must agree across readers.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import record_lockstep
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages
from rosbags.highlevel import AnyReader

from esc_ros.params import shipped_file, shipped_params_file
from esc_ros.recording.reader import read_run
from esc_ros.recording.salvage import salvage
from esc_ros.recording.schemas import message_definition

BAGS = sorted((Path(__file__).resolve().parents[1] / "bags").glob("*.mcap"))


@pytest.fixture(scope="module")
def foxglove_reader(node_modules) -> list[str]:
    return [node_modules.node, str(node_modules.folder / "read_mcap.mjs")]


def _canonical(value):
    """The same canonical form read_mcap.mjs makes of a decoded message."""
    if isinstance(value, bool) or isinstance(value, str):
        return value
    if isinstance(value, (int, float, np.integer, np.floating)):
        return "f" + struct.pack("<d", float(value)).hex()
    if isinstance(value, (bytes, bytearray, list, tuple)):
        return [_canonical(item) for item in value]
    if isinstance(value, np.ndarray):
        return [_canonical(item) for item in value.tolist()]
    if dataclasses.is_dataclass(value):
        # rosbags' classes also carry the type tag and the constants (upper case in ROS 2)
        fields = {f.name: getattr(value, f.name) for f in dataclasses.fields(value)
                  if f.name != "__msgtype__" and not f.name.isupper()}
    else:
        fields = {name: getattr(value, name) for name in value.__slots__}
    return {key: _canonical(fields[key]) for key in sorted(fields)}


class _Topics:
    def __init__(self) -> None:
        self.topics: dict[str, dict] = {}

    def add(self, topic: str, schema: str, message) -> None:
        entry = self.topics.setdefault(topic, {"schema": schema, "count": 0,
                                               "digest": hashlib.sha256()})
        text = json.dumps(_canonical(message), separators=(",", ":"), ensure_ascii=False)
        entry["digest"].update((text + "\n").encode())
        entry["count"] += 1

    def result(self, summary_counts: dict[str, int]) -> dict[str, dict]:
        return {topic: {"schema": entry["schema"], "count": entry["count"],
                        "summary_count": summary_counts.get(topic, 0),
                        "digest": entry["digest"].hexdigest()}
                for topic, entry in self.topics.items()}


def _summary_counts(path: Path) -> dict[str, int]:
    with open(path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    return {channel.topic: summary.statistics.channel_message_counts.get(channel_id, 0)
            for channel_id, channel in summary.channels.items()}


def _read_rosbags(path: Path) -> dict[str, dict]:
    topics = _Topics()
    counts = {}
    with AnyReader([path]) as reader:
        for connection in reader.connections:
            counts[connection.topic] = connection.msgcount
            topics.topics.setdefault(connection.topic, {"schema": connection.msgtype,
                                                        "count": 0, "digest": hashlib.sha256()})
        for connection, _timestamp, raw in reader.messages():
            topics.add(connection.topic, connection.msgtype,
                       reader.deserialize(raw, connection.msgtype))
    return topics.result(counts)


def _read_mcap_ros2(path: Path) -> dict[str, dict]:
    topics = _Topics()
    with open(path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    for channel in summary.channels.values():
        topics.topics.setdefault(channel.topic, {
            "schema": summary.schemas[channel.schema_id].name, "count": 0,
            "digest": hashlib.sha256()})
    for message in read_ros2_messages(str(path)):
        topics.add(message.channel.topic, message.schema.name, message.ros_msg)
    return topics.result(_summary_counts(path))


def _read_foxglove(command: list[str], path: Path) -> dict[str, dict]:
    result = subprocess.run([*command, str(path)], capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, f"Foxglove readers failed on {path.name}:\n{result.stderr}"
    topics = json.loads(result.stdout)
    for entry in topics.values():
        entry.pop("first")
    return topics


def _agree(path: Path, foxglove_reader: list[str], empty_channels: bool = False
           ) -> dict[str, dict]:
    """The three readers read ``path`` the same. ``empty_channels``: a channel may have no
    message (a split recording's later files declare every topic of the run)."""
    readers = {"rosbags": _read_rosbags(path), "mcap_ros2": _read_mcap_ros2(path),
               "foxglove": _read_foxglove(foxglove_reader, path)}
    reference = readers["foxglove"]
    assert reference, f"{path.name}: no channels"
    for topic, entry in reference.items():
        assert entry["count"] == entry["summary_count"], (path.name, topic, entry)
        assert entry["count"] > 0 or empty_channels, (path.name, topic, entry)
    for name, topics in readers.items():
        assert topics == reference, f"{path.name}: {name} differs from the Foxglove readers"
    return reference


@pytest.mark.parametrize("bag", BAGS, ids=[bag.stem for bag in BAGS])
def test_every_reference_bag_reads_the_same_in_three_readers(bag, foxglove_reader):
    _agree(bag, foxglove_reader)


def test_simulate_and_salvaged_files_read_the_same_in_three_readers(tmp_path, foxglove_reader):
    from esc_ros.cli import main as cli

    simulated = tmp_path / "simulate.mcap"
    assert cli(["simulate", "--scheme", "scheme1", "--duration", "300", "--out",
                str(simulated)]) == 0
    topics = _agree(simulated, foxglove_reader)
    assert topics["/controller/phase"]["schema"] == "std_msgs/msg/String"
    cut = tmp_path / "cut.mcap"
    data = simulated.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    salvaged = tmp_path / "salvaged.mcap"
    salvage(cut, salvaged)
    _agree(salvaged, foxglove_reader)


def test_a_live_recording_with_diagnostics_reads_the_same_in_three_readers(
        tmp_path, ros_env, foxglove_reader):
    out = tmp_path / "live.mcap"
    record_lockstep(shipped_params_file(1, "scheme2"), out, ros_env, tmp_path, 500.0)
    topics = _agree(out, foxglove_reader)
    assert topics["/diagnostics"]["schema"] == "diagnostic_msgs/msg/DiagnosticArray"


def test_schemas_name_dependencies_as_rosbag2_does():
    """rosbag2 writes each dependency under the name its field type is written with."""
    text = message_definition("diagnostic_msgs/msg/DiagnosticArray")
    names = [line[5:] for line in text.splitlines() if line.startswith("MSG: ")]
    assert names == ["diagnostic_msgs/DiagnosticStatus", "diagnostic_msgs/KeyValue",
                     "std_msgs/Header", "builtin_interfaces/Time"]  # depth first, sorted
    layout = message_definition("std_msgs/msg/Float64MultiArray")
    assert [line for line in layout.splitlines() if line.startswith("MSG: ")] == [
        "MSG: std_msgs/MultiArrayLayout", "MSG: std_msgs/MultiArrayDimension"]
    separator = "\n" + "=" * 80 + "\nMSG: "
    assert layout.count(separator) == 2


def test_metadata_is_standard_json_that_non_python_tools_parse(tmp_path):
    from esc_ros.cli import main as cli

    out = tmp_path / "run.mcap"
    assert cli(["simulate", "--duration", "10", "--out", str(out)]) == 0
    with open(out, "rb") as stream:
        records = {m.name: m.metadata for m in make_reader(stream).iter_metadata()}
    def refuse(constant):
        raise AssertionError(f"non-standard JSON constant {constant}")

    for text in records["esc_ros"].values():
        json.loads(text, parse_constant=refuse)
    controller = json.loads(records["esc_ros"]["controller"])
    assert controller["theta_min"] == "-inf" and controller["theta_max"] == "inf"
    from esc_ros.recording.reader import read_run

    assert read_run(out).metadata["controller"]["theta_min"] == float("-inf")
    import yaml

    bag = yaml.safe_load(records["rosbag2"]["serialized_metadata"])
    assert bag["version"] == 9 and bag["storage_identifier"] == "mcap"
    assert bag["message_count"] == sum(t["message_count"]
                                       for t in bag["topics_with_message_count"])
    y = next(t for t in bag["topics_with_message_count"] if t["topic_metadata"]["name"] == "/y")
    assert y["message_count"] == 101
    assert yaml.safe_load(y["topic_metadata"]["offered_qos_profiles"])[0]["reliability"] == \
        "reliable"


def test_a_run_with_several_axes_reads_the_same_in_three_readers_and_ours(tmp_path,
                                                                           foxglove_reader):
    from esc_ros.cli import main as cli

    out = tmp_path / "axes.mcap"
    assert cli(["simulate", "--params", str(shipped_file("quadratic2_scheme2")), "--duration",
                "100", "--out", str(out)]) == 0
    topics = _agree(out, foxglove_reader)
    assert topics["/theta"]["schema"] == "std_msgs/msg/Float64MultiArray"
    assert topics["/controller/state"]["schema"] == "std_msgs/msg/Float64MultiArray"
    with AnyReader([out]) as reader:
        messages = {"/theta": [], "/controller/state": []}
        for connection, _t, raw in reader.messages():
            if connection.topic in messages:
                messages[connection.topic].append(reader.deserialize(raw, connection.msgtype))
    run = read_run(out)
    thetas, states = messages["/theta"], messages["/controller/state"]
    np.testing.assert_array_equal(run["/theta"].values, [message.data for message in thetas])
    assert {(m.layout.dim[0].label, m.layout.dim[0].size) for m in thetas} == {("x1,x2", 2)}
    assert run["/theta"].label == "x1,x2"
    # the README's layout of ~/state for scheme-2 on axes x1, x2; eta (of the one y) once
    label = "theta_hat/x1,theta_hat/x2,amplitude/x1,amplitude/x2,xi/x1,xi/x2,eta"
    assert {(m.layout.dim[0].label, m.layout.dim[0].size) for m in states} == {(label, 7)}
    rows = np.array([message.data for message in states])
    for topic, columns in (("theta_hat", slice(0, 2)), ("amplitude", slice(2, 4)),
                           ("xi", slice(4, 6)), ("eta", 6)):
        np.testing.assert_array_equal(run[f"/controller/{topic}"].values, rows[:, columns])
    assert run["/controller/theta_hat"].label == "x1,x2" and run["/controller/eta"].label == ""
