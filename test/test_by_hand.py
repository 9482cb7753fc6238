"""The README's by-hand recipe, run exactly as written, gives the right answer.

Once it silently gave a wrong one: without use_sim_time the controller integrated wall-clock
intervals against the lockstep plant (theta_hat 212 % off, the recording on wall time).
"""

from __future__ import annotations

import re
import shlex
import signal
from pathlib import Path

import pytest

from esc_ros.analysis.verify import VerifyOptions, build_report
from esc_ros.cli import main as cli
from esc_ros.launcher.processes import NodeProcess
from esc_ros.recording.reader import read_run

ROOT = Path(__file__).resolve().parents[1]


def _recipe() -> list[list[str]]:
    readme = (ROOT / "README.md").read_text()
    block = re.search(r"<!-- by-hand:begin -->\n```sh\n(.*?)```\n<!-- by-hand:end -->",
                      readme, re.S)
    assert block, "README has no by-hand recipe between its markers"
    return [shlex.split(line) for line in block.group(1).splitlines() if line.strip()]


@pytest.mark.wallclock
def test_the_readme_recipe_as_written_matches_simulate(tmp_path, ros_env):
    lines = _recipe()
    assert [line[:2] for line in lines] == [["esc_ros", "recorder"], ["esc_ros", "controller"],
                                            ["esc_ros", "plant"]]
    (tmp_path / "esc_ros").symlink_to(ROOT / "esc_ros")  # the paths are repository-relative
    processes = []
    try:
        for line in lines:
            node, arguments = line[1], line[3:]  # after "esc_ros NODE --ros-args"
            assert line[2] == "--ros-args"
            processes.append(NodeProcess(node, arguments, ros_env, tmp_path / f"{node}.log",
                                         cwd=tmp_path))
        recorder, controller, plant = processes
        assert plant.wait(300.0) == 0, plant.output()
        controller.process.send_signal(signal.SIGINT)  # the user's Ctrl-C, in order
        assert controller.wait(30.0) == 0
        recorder.process.send_signal(signal.SIGINT)
        assert recorder.wait(60.0) == 0, recorder.output()
    finally:
        for process in processes:
            process.stop()
    for process in processes:
        assert "runs on the wall clock" not in process.output()
        assert "Traceback" not in process.output()
    recorded = build_report(read_run(tmp_path / "run.mcap"), VerifyOptions())
    offline = tmp_path / "offline.mcap"
    params = lines[2][lines[2].index("--params-file") + 1]
    assert cli(["simulate", "--params", str(tmp_path / params), "--dt", "0.5", "--out",
                str(offline)]) == 0
    expected = build_report(read_run(offline), VerifyOptions())
    assert recorded["final"]["t"] == expected["final"]["t"] == 10000.0  # simulated time
    assert recorded["final"]["theta_hat"] == pytest.approx(expected["final"]["theta_hat"],
                                                           abs=1e-9)
    assert recorded["final"]["error"] < 0.001 and recorded["global_max_reached"]


@pytest.mark.wallclock
def test_a_node_on_the_wall_clock_next_to_a_lockstep_plant_warns(tmp_path, ros_env):
    from esc_ros.params import shipped_params_file

    params = str(shipped_params_file(1, "scheme2"))
    controller = NodeProcess("controller", ["--params-file", params, "-p",
                                            "use_sim_time:=false"], ros_env, tmp_path / "c.log")
    plant = NodeProcess("plant", ["--params-file", params, "-p", "duration:=20.0"], ros_env,
                        tmp_path / "p.log")
    try:
        controller.wait_for_output("runs on the wall clock", "use_sim_time:=true", timeout=60)
    finally:
        plant.stop()
        controller.stop()
    assert controller.output().count("runs on the wall clock") == 1  # once
