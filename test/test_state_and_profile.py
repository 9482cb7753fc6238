"""The controller's ~/state as files hold it (layout names -> signals), and the Fast DDS
profile the nodes run with unless told otherwise (no ROS process started)."""

from __future__ import annotations

import xml.etree.ElementTree as ElementTree
from pathlib import Path

import numpy as np
import pytest

from esc_ros.nodes.common import FASTDDS_PROFILE_VARIABLES, use_fastdds_profile
from esc_ros.recording.reader import RunReadError, read_run
from esc_ros.recording.schemas import FLOAT64_ARRAY, encode_float64_array
from esc_ros.recording.writer import BagWriter
from esc_ros.topics import split_state, state_entries


def _state_file(path: Path, label: str, rows: list[list[float]],
                topic: str = "/ns/controller/state") -> Path:
    with BagWriter(path) as writer:
        writer.add_topic(topic, FLOAT64_ARRAY)
        for k, row in enumerate(rows):
            writer.write(topic, k * 100_000_000, encode_float64_array(row, label))
    return path


def test_state_entries_follow_the_readme_layout():
    signals = ("theta_hat", "amplitude", "xi", "eta")
    assert ",".join(state_entries(signals, 1, ())) == "theta_hat,amplitude,xi,eta"
    assert ",".join(state_entries(signals, 2, ("x1", "x2"))) == (
        "theta_hat/x1,theta_hat/x2,amplitude/x1,amplitude/x2,xi/x1,xi/x2,eta")
    assert ",".join(state_entries(("theta_hat", "eta"), 2, ())) == "theta_hat/0,theta_hat/1,eta"


@pytest.mark.parametrize("label", ["theta_hat,theta_hat", "a/x,b/x,a/y", "eta,eta/1",
                                   "a/x,a", ",eta"])
def test_a_label_that_is_not_a_state_layout_is_refused(label):
    with pytest.raises(ValueError, match="not a state layout"):
        split_state(label)


def test_the_reader_gives_each_state_entry_as_its_signal_series(tmp_path):
    rows = [[0.1 * k, 0.2 * k, 1.0 - k, 5.0 + k] for k in range(4)]
    run = read_run(_state_file(tmp_path / "s.mcap", "theta_hat/x1,theta_hat/x2,xi/x1,eta",
                               rows))
    np.testing.assert_array_equal(run["/ns/controller/theta_hat"].values,
                                  [row[:2] for row in rows])
    assert run["/ns/controller/theta_hat"].label == "x1,x2"
    np.testing.assert_array_equal(run["/ns/controller/xi"].values, [[row[2]] for row in rows])
    np.testing.assert_array_equal(run["/ns/controller/eta"].values, [row[3] for row in rows])
    np.testing.assert_array_equal(run["/ns/controller/eta"].t_ns, run["/ns/controller/state"].t_ns)
    assert run.types == {"/ns/controller/state": FLOAT64_ARRAY}  # what was recorded, only


def test_a_state_whose_layout_names_another_width_is_a_read_error(tmp_path):
    path = _state_file(tmp_path / "bad.mcap", "theta_hat,eta", [[1.0, 2.0, 3.0]])
    with pytest.raises(RunReadError, match="3 values per message; its layout names 2"):
        read_run(path)


def test_a_foreign_array_called_state_is_kept_as_it_is(tmp_path):
    run = read_run(_state_file(tmp_path / "foreign.mcap", "a,a", [[1.0, 2.0]], "/robot/state"))
    assert set(run.series) == {"/robot/state"}


def test_nodes_use_the_shipped_profile_unless_fast_dds_is_configured(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    environ: dict[str, str] = {}
    use_fastdds_profile(environ)
    profile = Path(environ[FASTDDS_PROFILE_VARIABLES[0]])
    # the writers' heartbeat every 50 ms (README, nodes/common.py), read from the XML itself
    namespace = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    writer = ElementTree.parse(profile).getroot().find(".//f:data_writer", namespace)
    assert writer.get("is_default_profile") == "true"
    period = writer.find("f:times/f:heartbeatPeriod", namespace)
    assert (period.findtext("f:sec", namespaces=namespace),
            period.findtext("f:nanosec", namespaces=namespace)) == ("0", "50000000")
    for variable in FASTDDS_PROFILE_VARIABLES:  # a profile of the user's own wins
        environ = {variable: "/etc/mine.xml"}
        use_fastdds_profile(environ)
        assert environ == {variable: "/etc/mine.xml"}
    (tmp_path / "DEFAULT_FASTRTPS_PROFILES.xml").write_text("<dds/>")  # Fast DDS loads it
    environ = {}
    use_fastdds_profile(environ)
    assert environ == {}
