"""Node benchmark: lockstep steps/s against a raw rclpy ping-pong measured in the same run,
with and without the recorder; wall time of the full 10 000 s Example-1 demo; and the peak
memory (VmHWM) of each process for a short and a long run, which must not grow with length.

Prints figures, asserts nothing. Goals: lockstep >= 0.8x ping-pong, >= 0.7x with the
recorder, full Example-1 with recording under 60 s.
"""

from __future__ import annotations

import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from esc_ros.params import shipped_params_file
from esc_ros.processes import NodeProcess, local_ros_environment, start_lockstep_session

HERE = Path(__file__).resolve().parent
PARAMS = shipped_params_file(1, "scheme2")


def peak_rss_mb(pid: int) -> float:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return float("nan")
    return int(re.search(r"VmHWM:\s+(\d+) kB", status).group(1)) / 1024


def pingpong(env: dict[str, str], count: int = 20000) -> float:
    echo = subprocess.Popen([sys.executable, str(HERE / "pingpong.py"), "echo"], env=env)
    try:
        out = subprocess.run([sys.executable, str(HERE / "pingpong.py"), "ping", str(count)],
                             env=env, capture_output=True, text=True, timeout=300).stdout
    finally:
        echo.terminate()
        echo.wait()
    return float(out.split()[0])


def _steps_per_s(plant: NodeProcess) -> float:
    return float(re.search(r"(\d+) steps/s\n", plant.output()).group(1))


def lockstep_pair(env, logs: Path, duration: float) -> float:
    controller = NodeProcess("controller", ["--params-file", str(PARAMS), "-p",
                                            "use_sim_time:=true"], env, logs / "c.log")
    plant = NodeProcess("plant", ["--params-file", str(PARAMS), "-p", f"duration:={duration}"],
                        env, logs / "p.log")
    plant.wait(600)
    controller.stop()
    return _steps_per_s(plant)


def recorded_session(env, logs: Path, duration: float) -> tuple[float, float, dict[str, float]]:
    """(steps/s, wall s from start to file closed, peak MB per process)."""
    started = time.monotonic()
    processes = start_lockstep_session(PARAMS, logs / "run.mcap", env, logs, duration)
    recorder, controller, plant = processes
    peaks = {p.node: 0.0 for p in processes}
    while plant.running():
        for p in processes:
            peaks[p.node] = max(peaks[p.node], peak_rss_mb(p.pid))
        time.sleep(0.5)
    controller.stop()
    recorder.wait(60)
    wall = time.monotonic() - started
    for p in processes:
        p.stop()
    return _steps_per_s(plant), wall, peaks


def main() -> None:
    env = local_ros_environment()
    with tempfile.TemporaryDirectory() as folder:
        logs = Path(folder)
        baseline = pingpong(env)
        print(f"raw rclpy ping-pong, 2 processes (events executor): {baseline:8.0f} round trips/s")
        pair = lockstep_pair(env, logs, 2000.0)
        print(f"lockstep plant + controller:                       {pair:8.0f} steps/s "
              f"({pair / baseline:.2f}x ping-pong)")
        short_rate, short_wall, short_peaks = recorded_session(env, logs / "short", 1000.0)
        print(f"lockstep + recorder (1 000 s):                     {short_rate:8.0f} steps/s "
              f"({short_rate / baseline:.2f}x ping-pong)")
        rate, wall, peaks = recorded_session(env, logs / "full", 10000.0)
        print(f"full Example-1 demo, 10 000 s recorded:            {wall:8.1f} s wall "
              f"({rate:.0f} steps/s, {rate / baseline:.2f}x ping-pong)")
        print("peak memory (VmHWM, MB)     1 000 s run   10 000 s run")
        for node in ("plant", "controller", "recorder"):
            print(f"  {node:24s} {short_peaks[node]:11.1f} {peaks[node]:14.1f}")


if __name__ == "__main__":
    main()
