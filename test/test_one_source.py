"""Two graphs on one domain (issue: recording for days, item 4): a second lockstep plant
started beside a running session stops itself with one line, the running one goes on to its
end (no deadlock); a foreign publisher of /clock and y that stays (a player rewound to 0, say)
stops the running plant with the same line instead of stalling it, and the controller and the
recorder warn once of each thing wrong."""

from __future__ import annotations

import time

from conftest import finish_lockstep
from ros_probe import Participant
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64

from esc_ros.launcher.processes import NodeProcess, start_lockstep_session
from esc_ros.nodes.common import DATA_QOS, clock_message
from esc_ros.params import shipped_params_file

ANOTHER = "stopping: another node publishes /clock (publishers: "


def _session(tmp_path, env, duration: float):
    return start_lockstep_session(shipped_params_file(1, "scheme2"), tmp_path / "run.mcap",
                                  env, tmp_path / "logs", duration,
                                  plant_args=("-p", "progress_interval:=1.0"))


def _errors(process: NodeProcess) -> list[str]:
    return [line for line in process.output().splitlines() if "ERROR" in line]


def test_a_second_lockstep_plant_stops_itself_and_the_first_runs_to_its_end(tmp_path,
                                                                            ros_env):
    processes = _session(tmp_path, ros_env, 1500.0)
    plant = processes[2]
    plant.wait_for_output("progress: ", timeout=60.0)
    second = NodeProcess("plant", ["--params-file", str(shipped_params_file(1, "scheme2")),
                                   "-p", "wait_for_subscribers:=1"], ros_env,
                         tmp_path / "second.log")
    assert second.wait(60) == 1, second.output()
    finish_lockstep(processes, 300.0)  # the first one was not stalled: it ends, exit 0
    errors = _errors(second)
    assert len(errors) == 1 and ANOTHER in errors[0] and " and /y (publishers: " in errors[0]
    assert "ROS_DOMAIN_ID" in errors[0]
    assert "done: 15001 steps" in plant.output() and not _errors(plant)


def test_a_foreign_clock_that_stays_stops_the_running_plant_with_one_line(tmp_path, ros_env):
    processes = _session(tmp_path, ros_env, 1e6)
    recorder, controller, plant = processes
    foreign = None
    try:
        plant.wait_for_output("progress: ", timeout=60.0)
        foreign = Participant(ros_env, "player")
        clock = foreign.node.create_publisher(Clock, "/clock", DATA_QOS)
        y = foreign.node.create_publisher(Float64, "/y", DATA_QOS)
        deadline = time.monotonic() + 30.0
        while plant.running() and time.monotonic() < deadline:
            clock.publish(clock_message(0))  # a player rewound to 0, say
            y.publish(Float64(data=0.0))
            foreign.spin(0.01)
        assert plant.wait(5) == 1, plant.output()
    finally:
        if foreign is not None:
            foreign.close()
        for process in processes:
            process.stop()
    errors = _errors(plant)
    assert len(errors) == 1 and ANOTHER in errors[0] and "/player" in errors[0], plant.output()
    assert "and /y (publishers: " in errors[0]
    # the controller and the recorder said it too, once each: two sources of each topic, the
    # clock going back
    for node in (controller, recorder):
        lines = node.output().splitlines()
        for text in ("/clock has 2 publishers (", "/y has 2 publishers (",
                     "/clock went back from "):
            assert sum(text in line for line in lines) == 1, (text, node.output())
