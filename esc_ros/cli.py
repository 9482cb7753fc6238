"""The ``esc_ros`` command: the nodes (``esc_ros plant|controller|recorder --ros-args ...``),
the lockstep ``demo`` and offline ``simulate``.

Every error a user can cause (a bad parameter, a missing file) ends in one line on stderr that
names the parameter or file, and exit status 2; never a traceback.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from esc_ros.core import ConfigError, EscConfig, make_controller
from esc_ros.params import node_params, shipped_params_file
from esc_ros.recording.samples import SampleRecorder, write_run_metadata
from esc_ros.recording.writer import BagWriter
from esc_ros.simulation import Sample, run, step_times
from plant_sim.config import PlantConfig


class Progress:
    """Prints sim time reached and steps/s to stderr about every ``interval`` seconds."""

    def __init__(self, duration: float, interval: float = 2.0, stream=sys.stderr) -> None:
        self._duration, self._interval, self._stream = duration, interval, stream
        self._start = self._last = time.monotonic()
        self._last_step = 0

    def __call__(self, step: int, t: float) -> None:
        now = time.monotonic()
        if now - self._last < self._interval:
            return
        rate = (step - self._last_step) / (now - self._last)
        share = f" ({100 * t / self._duration:.0f} %)" if self._duration else ""
        print(f"  t = {t:9.1f} s{share}, {rate:8.0f} steps/s", file=self._stream, flush=True)
        self._last, self._last_step = now, step


def load_run_config(args: argparse.Namespace) -> tuple[EscConfig, PlantConfig]:
    params_file = Path(args.params) if args.params else shipped_params_file(
        args.example, args.scheme
    )
    controller = node_params(params_file, "controller")
    plant = node_params(params_file, "plant")
    if args.params is None or args.scheme_given:
        controller["scheme"] = args.scheme
    if args.duration is not None:
        plant["duration"] = args.duration
    if args.dt is not None:
        plant["dt"] = args.dt
    return EscConfig.from_params(controller), PlantConfig.from_params(plant)


def simulate(args: argparse.Namespace) -> int:
    config, plant_config = load_run_config(args)
    if plant_config.duration <= 0:
        raise ConfigError("parameter 'duration' = 0: an offline run needs a duration > 0 s")
    controller, plant = make_controller(config), plant_config.build()
    progress = Progress(plant_config.duration)
    started = time.monotonic()
    with BagWriter(args.out) as writer:
        write_run_metadata(
            writer, "simulate", controller=config.to_params(), plant=plant_config.to_params()
        )
        record = SampleRecorder(writer, config.scheme)

        def on_sample(sample: Sample) -> None:
            record(sample)
            progress(sample.step, sample.t_ns / 1e9)

        last = run(controller, plant, step_times(plant_config.dt, plant_config.duration,
                                                 args.jitter, args.seed), on_sample)
    wall = time.monotonic() - started
    print_summary(last, plant_config, wall, args.out)
    return 0


def print_summary(last: Sample, plant_config: PlantConfig, wall: float, out) -> None:
    theta_star = plant_config.objective().global_maximizer()
    error = abs(last.signals.theta_hat - theta_star) / abs(theta_star)
    t = last.t_ns / 1e9
    print(
        f"t = {t:.1f} s: theta_hat = {last.signals.theta_hat:.6f} (theta* = {theta_star:.5f}, "
        f"error {100 * error:.4f} %), amplitude = {last.signals.amplitude:.3e}; "
        f"wall {wall:.1f} s ({t / wall:.0f}x real time) -> {out}"
    )


def _add_run_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--example", type=int, default=1, choices=(1, 2))
    parser.add_argument("--scheme", default=None,
                        choices=("scheme1", "scheme2", "tan", "classical"))
    parser.add_argument("--params", help="ROS 2 params file with plant and controller sections")
    parser.add_argument("--duration", type=float, help="simulated seconds (default: the file's)")
    parser.add_argument("--dt", type=float, help="plant step in seconds (default: the file's)")


def demo(args: argparse.Namespace) -> int:
    from esc_ros.demo import run_demo  # imports nothing of rclpy: the nodes are processes

    return run_demo(args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="esc_ros", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    sim = commands.add_parser("simulate", help="plant + controller in one process, to MCAP")
    _add_run_options(sim)
    sim.add_argument("--jitter", type=float, default=0.0,
                     help="sample interval jitter as a fraction of dt, in [0, 1)")
    sim.add_argument("--seed", type=int, default=0, help="seed of the jitter")
    sim.add_argument("--out", required=True, help="output .mcap file")
    sim.set_defaults(handler=simulate)
    live = commands.add_parser(
        "demo", help="plant, controller and recorder as processes in lockstep over DDS")
    _add_run_options(live)
    live.add_argument("--out", default="bags/demo.mcap", help="output .mcap file")
    live.set_defaults(handler=demo)
    for node in NODES:
        commands.add_parser(node, help=f"run the {node} node (ROS arguments after --ros-args)")
    return parser


NODES = ("plant", "controller", "recorder")


def run_node_command(node: str, ros_argv: list[str]) -> int:
    import importlib

    module = importlib.import_module(f"esc_ros.nodes.{node}")
    return module.main([f"esc_ros {node}", *ros_argv])


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] in NODES:
        return run_node_command(argv[0], argv[1:])
    args = build_parser().parse_args(argv)
    if hasattr(args, "scheme"):
        args.scheme_given = args.scheme is not None
        args.scheme = args.scheme or "scheme2"
    try:
        return args.handler(args)
    except (ValueError, FileNotFoundError) as error:
        print(f"esc_ros {args.command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"esc_ros {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
