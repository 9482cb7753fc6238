"""The ``esc_ros`` command: the nodes (``esc_ros NODE --ros-args ...`` for each of ``NODES``),
the lockstep ``demo``, offline ``simulate``, ``verify``, ``replay``, ``plot``, ``salvage``,
``sweep``, ``layout`` and ``tune --from``.

Every error a user can cause (a bad parameter, a missing file) ends in one line on stderr that
names the parameter or file, and exit status 2; a recording the disk stopped, exit 3; never a
traceback.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from esc_common.errors import EscRosError
from esc_ros.analysis.replay import EXACT_TOLERANCE
from esc_ros.core import ConfigError, EscConfig, make_controller
from esc_ros.core.axes import number_text, relative_error
from esc_ros.offline.loop import Sample, run, step_times
from esc_ros.offline.records import SampleRecorder
from esc_ros.params import node_params, shipped_params_file
from esc_ros.recording.metadata import write_run_metadata
from esc_ros.recording.writer import (
    DEFAULT_MIN_FREE_SPACE,
    DISK_STOP_STATUS,
    SPLIT_METADATA,
    BagWriter,
    RecordingStopped,
)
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
    record_simulation(config, plant_config, args.out, args.overwrite, args.jitter, args.seed,
                      args.signal_topics, args.min_free_space, args.plant)
    return 0


def record_simulation(config: EscConfig, plant_config: PlantConfig, out, overwrite: bool,
                      jitter: float = 0.0, seed: int = 0, signal_topics: bool = False,
                      min_free_space: int = DEFAULT_MIN_FREE_SPACE,
                      user_plant: str | None = None) -> None:
    """One offline run recorded to ``out`` as the live nodes record it; prints a summary.
    ``user_plant``: MODULE:NAME of the user's own plant (plant_sim/user.py) instead of the
    params file's model, which then gives only dt and duration."""
    if plant_config.duration <= 0:
        raise ConfigError("parameter 'duration' = 0: an offline run needs a duration > 0 s")
    controller = make_controller(config)
    if user_plant is not None:
        from plant_sim.user import load_user_plant

        plant = load_user_plant(user_plant, controller.state.theta)
        # no plant section: nothing may read the params file's model as this run's plant
        plant_record = {"user_plant": user_plant, "dt": plant_config.dt,
                        "duration": plant_config.duration}
        sections = {"controller": config.to_params(), "user_plant": plant_record}
    else:
        plant = plant_config.build()
        sections = {"controller": config.to_params(), "plant": plant_config.to_params()}
    progress = Progress(plant_config.duration)
    started = time.monotonic()
    with BagWriter(out, overwrite=overwrite, min_free_space=min_free_space) as writer:
        write_run_metadata(writer, "simulate", **sections)
        record = SampleRecorder(writer, controller.signal_names, config.axes, config.axis_names,
                                signal_topics=signal_topics,
                                publish_input=plant_config.publish_input)

        def on_sample(sample: Sample) -> None:
            record(sample)
            progress(sample.step, sample.t_ns / 1e9)

        last = run(controller, plant, step_times(plant_config.dt, plant_config.duration,
                                                 jitter, seed), on_sample)
    wall = time.monotonic() - started
    print_summary(last, None if user_plant else plant_config, wall, out)


def print_summary(last: Sample, plant_config: PlantConfig | None, wall: float, out) -> None:
    """The run's end; against theta* where the plant is ours (a user's plant: not known)."""
    t = last.t_ns / 1e9
    if plant_config is not None:
        theta_star = plant_config.optimum(t)
        error = relative_error(last.signals.theta_hat, theta_star)
        against = f" (theta* = {number_text(theta_star, '.5f')}, error {100 * error:.4f} %)"
    else:
        against = ""
    print(
        f"t = {t:.1f} s: theta_hat = {number_text(last.signals.theta_hat, '.6f')}{against}, "
        f"amplitude = {number_text(last.signals.amplitude, '.3e')}; "
        f"wall {wall:.1f} s ({t / wall:.0f}x real time) -> {out}"
    )


def _add_run_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--example", type=int, default=1, choices=(1, 2))
    parser.add_argument("--scheme", default=None,
                        choices=("scheme1", "scheme2", "tan", "classical"))
    parser.add_argument("--params", help="ROS 2 params file with plant and controller sections")
    parser.add_argument("--duration", type=float, help="simulated seconds (default: the file's)")
    parser.add_argument("--dt", type=float, help="plant step in seconds (default: the file's)")


def verify(args: argparse.Namespace) -> int:
    import json

    import yaml

    from esc_ros.analysis.verify import (
        BANDS,
        Check,
        Topics,
        VerifyOptions,
        build_report,
        format_report,
        parse_fraction,
        parse_theta_star,
        parse_theta_star_at,
    )
    from esc_ros.recording.reader import read_run

    spec = {}
    if args.spec:
        try:
            spec = yaml.safe_load(Path(args.spec).read_text()) or {}
        except (OSError, yaml.YAMLError) as error:
            raise ValueError(f"--spec {args.spec}: cannot be read ({error})") from None
        if not isinstance(spec, dict):
            raise ValueError(f"--spec {args.spec}: expected a mapping of thresholds")

    def option(name, convert=lambda v: v):
        value = getattr(args, name)
        value = spec.get(name) if value is None else value
        return None if value is None else convert(value)

    band = option("band", lambda v: parse_fraction(v, "band")) or 0.01
    checks = [Check(**check) for check in spec.get("checks", [])]
    if (limit := option("max_error", lambda v: parse_fraction(v, "max_error"))) is not None:
        checks.append(Check("final.error", max=limit))
    if (limit := option("settle_by", float)) is not None:
        checks.append(Check(f"settle_time.{100 * band:g}%", max=limit))
    if (limit := option("max_amplitude", float)) is not None:
        checks.append(Check("final.amplitude", max=limit))
    if (limit := option("max_swing", float)) is not None:
        checks.append(Check("peak_to_peak.theta", max=limit))
    if option("require_global"):
        checks.append(Check("global_max_reached", equals=True))
    topics = Topics(**{**vars(Topics()), **spec.get("topics", {}), **{
        name: getattr(args, f"{name}_topic") for name in vars(Topics())
        if getattr(args, f"{name}_topic")}})
    options = VerifyOptions(
        theta_star=option("theta_star", parse_theta_star), example=option("example", int),
        y_star=option("y_star", float),
        theta_star_at=option("theta_star_at", parse_theta_star_at) or (),
        omega=option("omega", float), window=option("window", float) or 1000.0,
        bands=tuple(sorted(set(BANDS) | {band}, reverse=True)), topics=topics, checks=checks,
    )
    report = build_report(read_run(args.run), options)
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    if not report["ok"]:
        failed = ", ".join([c["metric"] for c in report["checks"] if not c["ok"]]
                           + (["the files' joins"] if report["files"]["joins"] else []))
        print(f"esc_ros verify: FAILED: {failed}", file=sys.stderr)
        return 1
    return 0


def replay(args: argparse.Namespace) -> int:
    from esc_ros.analysis.metrics import start_time_text
    from esc_ros.analysis.replay import APPROXIMATE, controller_config, replay
    from esc_ros.recording.reader import read_run
    from esc_ros.topics import SAMPLE

    if args.publish:
        mode = "lockstep" if args.lockstep else "rate"
        return run_node_command("player", [
            "--ros-args", "-p", f"input:={args.run}", "-p", f"mode:={mode}",
            "-p", f"rate:={args.rate}", "-p", f"topic:={args.y_topic}", *args.ros_args])
    run = read_run(args.run)
    result = replay(run, controller_config(run, args.params), args.y_topic,
                    follow_config=args.params is None)
    origin = (run.first_sample_ns(args.y_topic) or 0) / 1e9
    print(f"replayed from {result.basis}")
    if origin:
        print(f"wall-clock run: times from the first y, at {start_time_text(origin)}")
    for d in result.differences.values():
        where = "at start" if d.at_t is None else f"at t = {d.at_t - origin:.3f} s"
        print(f"{d.signal:12s} largest |recorded - recomputed| = {d.largest:.3e} {where} "
              f"({d.compared} samples)")
        if d.cut_short:
            print(f"{'':12s} {d.cut_short} answer(s) of a controller killed mid-answer before "
                  "its restart are in the recording in part only, and not compared")
    if result.mode == APPROXIMATE:
        agreement = (f"median |recorded - recomputed| theta_hat {result.approximate_median:.3e}"
                     f" {'within' if result.approximately_within else 'beyond'} the "
                     f"approximate tolerance {result.approximate_bound:.3e} (1 % of the range "
                     "theta_hat covered)")
        if not result.approximately_within:
            agreement += ("; expected when the recorder missed samples the controller took "
                          "(it matched the plant later) or the other way round")
        needs = ("An exact replay needs the controller's whole record; this recording lacks "
                 "its start: start the recorder before the controller (it keeps its last "
                 "1000 samples for a recorder that matches late)") if SAMPLE in run.series \
            else ("An exact replay needs the controller's record (controller/sample, event, "
                  "config), which this recording does not have")
        print(f"replay is approximate, not checked to {args.tolerance:g}: {agreement}. {needs}")
        return 0
    if not result.matches(args.tolerance):
        print(f"esc_ros replay: FAILED: difference {result.largest:.3e} > {args.tolerance:g}",
              file=sys.stderr)
        return 1
    print(f"replay matches to {args.tolerance:g}")
    return 0


def sweep(args: argparse.Namespace) -> int:
    from concurrent.futures import ProcessPoolExecutor

    from esc_ros.sweep.report import draw, points, write_summary
    from esc_ros.sweep.runner import InlineExecutor, run_sweep
    from esc_ros.sweep.spec import MAX_RUNS, load_spec

    for name in ("workers", "chunk"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise ValueError(f"--{name} {value} is out of range: must be >= 1")
    spec, runs = load_spec(args.spec, None if args.yes else MAX_RUNS)
    if args.run is not None:
        return _sweep_row(spec, runs, args)
    # beside the spec, or here for a shipped one (not inside the installed package)
    given = Path(args.spec)
    output = Path(args.output) if args.output else (
        given if given.is_file() else Path(given.name)).with_suffix(".csv")
    client = None
    if args.dask:
        try:
            from distributed import Client
        except ImportError:
            raise ValueError("--dask needs Dask's distributed: pip install "
                             "'esc_ros[dask]' (or distributed)") from None
        client = Client(args.dask)
        executor = client.get_executor()
        workers = max(1, len(client.scheduler_info().get("workers", {})))
    elif args.workers > 1:
        executor, workers = ProcessPoolExecutor(max_workers=args.workers), args.workers
    else:
        executor, workers = InlineExecutor(), 1
    started = time.monotonic()
    try:
        rows = run_sweep(spec, runs, output, executor, args.resume, args.overwrite, args.chunk,
                         workers)
    finally:
        executor.shutdown()
        if client is not None:
            client.close()
    wall = time.monotonic() - started
    grouped = points(spec, output)  # the rows as written, read once for both
    summary, figure = write_summary(spec, output, grouped), draw(spec, output, grouped)
    print(f"esc_ros sweep: {len(rows)} runs x {round(spec.duration / spec.dt) + 1} steps in "
          f"{wall:.1f} s -> {output}, {summary}, {figure}")
    return 0


def _sweep_row(spec, runs, args: argparse.Namespace) -> int:
    """``--run ROW``: that row as an ordinary recorded run, with its params file beside."""
    import yaml

    if not 0 <= args.run < len(runs):
        raise ValueError(f"--run {args.run} is out of range: the spec has runs 0 .. "
                         f"{len(runs) - 1}")
    out = Path(args.out or f"sweep_run_{args.run}.mcap")
    controller, plant = spec.params(runs[args.run])
    params = out.with_suffix(".params.yaml")
    params.write_text(yaml.safe_dump({"/**/controller": {"ros__parameters": controller},
                                      "/**/plant": {"ros__parameters": plant}},
                                     sort_keys=False))
    record_simulation(EscConfig.from_params(controller), PlantConfig.from_params(plant), out,
                      args.overwrite)
    print(f"run {args.run}: {params} (esc_ros simulate --params {params} gives this run)")
    return 0


def plot(args: argparse.Namespace) -> int:
    from esc_ros.analysis.plot import plot_runs
    from esc_ros.analysis.verify import parse_theta_star
    from esc_ros.recording.reader import read_run
    from plant_sim import example_objective

    theta_star = parse_theta_star(args.theta_star) if args.theta_star is not None else \
        example_objective(args.example).global_maximizer() if args.example else None
    shown = plot_runs([read_run(path) for path in args.runs], Path(args.output),
                      theta_star=theta_star)
    print(f"wrote {args.output} ({len(shown)} panels with data)")
    return 0


def layout(args: argparse.Namespace) -> int:
    import json

    from esc_ros.analysis.layout import foxglove_layout

    config = EscConfig.from_params(node_params(args.params or shipped_params_file(
        1, "scheme2"), "controller"))
    text = json.dumps(foxglove_layout(config), indent=2) + "\n"
    if args.output is None:
        sys.stdout.write(text)
        return 0
    Path(args.output).write_text(text)
    print(f"wrote {args.output}: open it in Foxglove (Layouts, Import from file), then connect "
          "to the bridge (ws://127.0.0.1:8765) or open a recording")
    return 0


def salvage(args: argparse.Namespace) -> int:
    from esc_ros.recording.salvage import salvage as salvage_file
    from esc_ros.recording.salvage import salvage_recording

    broken, output = Path(args.broken), Path(args.output)
    if broken.is_dir() or broken.name == SPLIT_METADATA:
        for path, result in salvage_recording(broken, output):
            print(f"{path.name}: {result.describe()}")
        print(f"-> {output} (a split recording: its files and metadata.yaml)")
        return 0
    print(salvage_file(broken, output).describe() + f" -> {output}")
    return 0


def frequencies(args: argparse.Namespace) -> int:
    """Distinct dither frequencies for several axes, as a params file's omega, and the
    largest low-pass corner they allow."""
    from esc_ros.core.axes import check_frequencies, propose_frequencies

    if args.axes < 1:
        raise ValueError(f"N = {args.axes}: the number of axes must be >= 1")
    if not (args.base > 0.0 and math.isfinite(args.base)):
        raise ValueError(f"--base = {args.base:g}: must be a finite frequency > 0 (rad/s)")
    omegas = propose_frequencies(args.axes, args.base)
    check_frequencies(omegas)
    print(f"omega: [{', '.join(f'{w:.6g}' for w in omegas)}]  # rad/s, one per axis")
    if args.axes > 1:
        spacing = min(b - a for a, b in zip(omegas, omegas[1:], strict=False))
        print(f"# omega_l below {spacing:.6g} rad/s (their smallest spacing), or the low-pass "
              "lets one axis's dither into another's gradient; no frequency is twice, or the "
              "sum or difference of, others")
    return 0


def tune_from(args: argparse.Namespace) -> int:
    """``esc_ros tune --from RECORDING``: identification, design and verification offline."""
    from esc_ros.tuning import report
    from esc_ros.tuning.identify import NoOptimum
    from esc_ros.tuning.pipeline import Samples, tune

    output = Path(args.output)
    if output.exists() and not args.overwrite:
        raise FileExistsError(f"{output} exists (--overwrite replaces it)")
    samples = Samples.from_recording(args.source, args.theta_min, args.theta_max, args.goal,
                                     args.y_topic, args.theta_topic)
    try:
        result = tune(samples, args.scheme, lambda line: print(line, file=sys.stderr))
    except NoOptimum as error:
        print(f"esc_ros tune: no params file written: {error}", file=sys.stderr)
        return 3
    paths = report.write(result, output, args.overwrite, args.use_sim_time)
    if result.refused:
        print(f"esc_ros tune: not tuned, no params file written: {result.refused}; the "
              f"report: {paths[0]}", file=sys.stderr)
        return 4
    if args.json:
        print(paths[2].read_text(), end="")
    else:
        print(f"tuned: theta_hat0 = {result.params['theta_hat0']:.6g}; wrote "
              f"{', '.join(str(path) for path in paths)}")
    return 0


def demo(args: argparse.Namespace) -> int:
    from esc_ros.launcher.demo import run_demo  # no rclpy here: the nodes are processes

    return run_demo(args)


def _min_free_space(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"--min-free-space = {value}: must be >= 0 bytes")
    return value


def _add_min_free_space(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--min-free-space", type=_min_free_space, default=DEFAULT_MIN_FREE_SPACE,
                        metavar="BYTES", help="bytes to leave free on the output's filesystem: "
                        "below it the file is finished and the run stops, exit 3 (0: no check; "
                        f"default {DEFAULT_MIN_FREE_SPACE})")


# Options that act only together with another (or only without it): given where they would
# be ignored, they are refused, naming what they are for. (option, used, what it is for)
ONLY_WITH = {
    "simulate": (("seed", lambda a: a.jitter > 0, "seeds --jitter's draws: give --jitter"),),
    "demo": (("bridge_port", lambda a: a.bridge, "is --bridge's port: give --bridge"),
             ("bridge_wait", lambda a: a.bridge, "is --bridge's wait: give --bridge")),
    "replay": (
        ("rate", lambda a: a.publish and not a.lockstep,
         "is --publish's playback speed (not with --lockstep, which waits for each theta)"),
        ("lockstep", lambda a: a.publish, "is a --publish mode: give --publish"),
        ("ros_args", lambda a: a.publish, "are the --publish player's: give --publish"),
        ("params", lambda a: not a.publish, "configures the replay, which --publish does not "
         "run"),
        ("tolerance", lambda a: not a.publish, "is the replay's check, which --publish does "
         "not run"),
    ),
    "sweep": (
        ("out", lambda a: a.run is not None, "names --run's recording; the sweep's CSV is "
         "named by -o/--output"),
        ("output", lambda a: a.run is None, "names the sweep's CSV; --run ROW records one row "
         "to --out"),
        ("workers", lambda a: a.run is None, "spreads a sweep; --run records one row"),
        ("dask", lambda a: a.run is None, "spreads a sweep; --run records one row"),
        ("chunk", lambda a: a.run is None, "sizes a sweep's batches; --run records one row"),
        ("resume", lambda a: a.run is None, "goes on with a sweep's CSV; --run records one "
         "row"),
    ),
}


def _refuse_unused(parser: argparse.ArgumentParser, command: str) -> None:
    """Remember the defaults of ``command``'s ONLY_WITH options, to tell a given one."""
    parser.set_defaults(only_with_defaults={name: parser.get_default(name)
                                            for name, _used, _why in ONLY_WITH[command]})


def refuse_unused_options(args: argparse.Namespace) -> None:
    """ValueError for an option given where it would be ignored (ONLY_WITH)."""
    defaults = getattr(args, "only_with_defaults", {})
    for name, used, why in ONLY_WITH.get(args.command, ()):
        if getattr(args, name) != defaults[name] and not used(args):
            flag = "--" + name.replace("_", "-")
            raise ValueError(f"{flag} {why}; here it would be ignored")


def build_parser() -> argparse.ArgumentParser:
    from esc_ros.analysis.verify import Topics

    parser = argparse.ArgumentParser(
        prog="esc_ros", description="Extremum seeking control for ROS 2: the nodes (esc_ros "
        "NODE --ros-args ...; esc_ros NODE --help lists its parameters) and the offline "
        "commands.")
    commands = parser.add_subparsers(dest="command", required=True)
    sim = commands.add_parser("simulate", help="plant + controller in one process, to MCAP")
    _add_run_options(sim)
    sim.add_argument("--jitter", type=float, default=0.0,
                     help="sample interval jitter as a fraction of dt, in [0, 1)")
    sim.add_argument("--seed", type=int, default=0, help="seed of the jitter")
    sim.add_argument("--plant", help="your own plant instead of the params file's model: "
                     "MODULE:NAME, a function f(theta, t) -> y or a class with step(theta, dt) "
                     "-> y (the params file then gives dt and duration)")
    sim.add_argument("--out", required=True, help="output .mcap file")
    sim.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    _add_min_free_space(sim)
    sim.add_argument("--signal-topics", action="store_true",
                     help="one topic per controller signal, as a controller with "
                          "signal_topics:=true publishes (default: one ~/state per step)")
    sim.set_defaults(handler=simulate)
    _refuse_unused(sim, "simulate")
    live = commands.add_parser(
        "demo", help="plant, controller and recorder in lockstep over DDS, recorded, checked")
    _add_run_options(live)
    live.add_argument("--out", default="out/demo.mcap", help="output .mcap file")
    live.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    _add_min_free_space(live)
    live.add_argument("--managed", action="store_true",
                      help="run the managed (lifecycle) controller, configured and activated "
                      "by service calls (a process of its own)")
    live.add_argument("--processes", action="store_true",
                      help="the controller and the plant as two processes (default: one "
                      "process with both nodes, esc_ros pair, about twice as fast)")
    live.add_argument("--bridge", action="store_true", help="also serve the run to Foxglove "
                      "(esc_ros bridge on /clock) and print the address to open")
    live.add_argument("--bridge-port", type=int, default=8765, help="--bridge's port "
                      "(default 8765; 0: any free port)")
    live.add_argument("--bridge-wait", type=float, default=10.0, help="s to wait after "
                      "starting the bridge, to connect before the run starts (default 10)")
    live.set_defaults(handler=demo)
    _refuse_unused(live, "demo")
    check = commands.add_parser("verify", help="what a recorded run achieved; thresholds")
    check.add_argument("run", help="the .mcap file, or a split recording's folder")
    star = check.add_mutually_exclusive_group()
    star.add_argument("--theta-star", help="the optimum theta* (several axes: one number per "
                      "axis, separated by spaces or commas)")
    star.add_argument("--example", type=int, choices=(1, 2), help="theta* of Section 4's")
    star.add_argument("--theta-star-at", help="a piecewise-known optimum: T1:X1,T2:X2 (theta* "
                      "X1 from T1 s, X2 from T2 s; a vector X as numbers separated by spaces)")
    check.add_argument("--y-star", type=float, help="the best y the plant gives, for the loss "
                       "of y (default: J(theta*) of the run's plant, where known)")
    check.add_argument("--omega", type=float, help="dither frequency (default: metadata)")
    check.add_argument("--window", type=float, help="seconds for peak-to-peak (1000)")
    check.add_argument("--band", help="band of --settle-by, e.g. 1%% (default 1%%)")
    check.add_argument("--max-error", help="final relative error of theta_hat, e.g. 0.05%%")
    check.add_argument("--settle-by", type=float, help="theta_hat within --band from this t")
    check.add_argument("--max-amplitude", type=float, help="final amplitude at most")
    check.add_argument("--max-swing", type=float, help="peak-to-peak theta over --window")
    check.add_argument("--require-global", action="store_true", default=None,
                       help="fail unless the global maximum was reached")
    check.add_argument("--spec", help="YAML file with the same thresholds (and 'checks')")
    for name in vars(Topics()):
        check.add_argument(f"--{name.replace('_', '-')}-topic", help=f"topic of {name}")
    check.add_argument("--json", action="store_true", help="one JSON object on stdout")
    check.set_defaults(handler=verify)
    again = commands.add_parser("replay", help="re-run the recorded controller on recorded y")
    again.add_argument("run", help="the .mcap file, or a split recording's folder")
    again.add_argument("--params", type=Path, help="params file instead of the configurations "
                       "the controller published (its live changes are then not followed)")
    again.add_argument("--tolerance", type=float, default=EXACT_TOLERANCE)
    again.add_argument("--y-topic", default="/y")
    again.add_argument("--publish", action="store_true", help="play y onto the ROS graph")
    again.add_argument("--rate", type=float, default=1.0, help="playback speed (--publish)")
    again.add_argument("--lockstep", action="store_true", help="wait for theta per sample")
    again.add_argument("--ros-args", nargs=argparse.REMAINDER, default=[],
                       help="ROS arguments for the player node (remaps, domain)")
    again.set_defaults(handler=replay)
    _refuse_unused(again, "replay")
    sweeping = commands.add_parser("sweep", help="many offline runs at once: a grid, random "
                                   "draws and seeds, to CSV with a summary and a figure")
    sweeping.add_argument("spec", help="the sweep spec (YAML; see esc_ros/sweep/spec.py)")
    sweeping.add_argument("-o", "--output", help="the rows' CSV (default: SPEC.csv beside "
                          "the spec; here for a shipped spec)")
    sweeping.add_argument("--workers", type=int, default=1, help="local processes (1)")
    sweeping.add_argument("--dask", metavar="ADDRESS", help="a Dask scheduler to run on")
    sweeping.add_argument("--chunk", type=int, help="runs per batch (default: spread over "
                          "the workers, at most 2048)")
    sweeping.add_argument("--resume", action="store_true", help="go on with an interrupted "
                          "sweep's CSV: run only the missing rows")
    sweeping.add_argument("--overwrite", action="store_true", help="start an existing CSV "
                          "(or --run's --out) again")
    sweeping.add_argument("--yes", action="store_true", help="more runs than the safety "
                          "limit (100 000) are meant")
    sweeping.add_argument("--run", type=int, metavar="ROW", help="record that row as a "
                          "normal run (simulate) instead of sweeping")
    sweeping.add_argument("--out", help="--run's recording (default sweep_run_ROW.mcap)")
    sweeping.set_defaults(handler=sweep)
    _refuse_unused(sweeping, "sweep")
    figure = commands.add_parser("plot", help="the paper's figure panels from runs")
    figure.add_argument("runs", nargs="+", help=".mcap files (or split recordings' folders), "
                        "drawn over each other")
    figure.add_argument("-o", "--output", required=True, help="output image (.png)")
    known = figure.add_mutually_exclusive_group()
    known.add_argument("--theta-star", help="theta* to draw where the runs' plant metadata "
                       "does not give it (several axes: one per axis, spaces or commas)")
    known.add_argument("--example", type=int, choices=(1, 2), help="theta* of Section 4's")
    figure.set_defaults(handler=plot)
    view = commands.add_parser("layout", help="a Foxglove layout of the paper's panels, for "
                               "the bridge or a recording")
    view.add_argument("-o", "--output", help="the layout file to write (default: stdout)")
    view.add_argument("--params", help="the controller's params file (its axes and scheme "
                      "pick the message paths; default: one axis, as the shipped ones)")
    view.set_defaults(handler=layout)
    spread = commands.add_parser("frequencies", help="distinct dither frequencies for N axes")
    spread.add_argument("axes", type=int, metavar="N", help="how many axes")
    spread.add_argument("--base", type=float, required=True, help="the lowest frequency in "
                        "rad/s: the one the slowest axis's lag allows (the set spans base to "
                        "1.8 base)")
    spread.set_defaults(handler=frequencies)
    fix = commands.add_parser("salvage", help="recover a killed writer's file")
    fix.add_argument("broken", help="the cut .mcap file, or a split recording's folder")
    fix.add_argument("-o", "--output", required=True, help="the recovered, indexed file (a "
                     "folder for a split recording)")
    fix.set_defaults(handler=salvage)
    for node in NODES[:-1]:  # tune: its parser above (the node, or --from)
        what = "the plant and controller nodes in one process" if node == "pair" else \
            f"the {node} node"
        commands.add_parser(node, help=f"run {what} (ROS arguments after --ros-args)")
    offline = commands.add_parser("tune", help="the tune node (ROS arguments after --ros-args), "
                                  "or with --from: tune offline from a recording")
    offline.add_argument("--from", dest="source", required=True, help="an .mcap recording "
                         "with theta and y (of esc_ros tune's record, or any)")
    offline.add_argument("--theta-min", type=float, required=True)
    offline.add_argument("--theta-max", type=float, required=True)
    offline.add_argument("--goal", choices=("maximize", "minimize"), default="maximize")
    offline.add_argument("--scheme", choices=("scheme1", "scheme2", "tan", "classical"),
                         default="scheme2")
    offline.add_argument("-o", "--output", required=True, help="the params file to write")
    offline.add_argument("--overwrite", action="store_true")
    offline.add_argument("--use-sim-time", action="store_true", help="the controller will run "
                         "on /clock (a lockstep plant): the params file says so")
    offline.add_argument("--json", action="store_true", help="print the report (OUTPUT.json) "
                         "on stdout instead of the one-line summary")
    offline.add_argument("--y-topic", default="/y")
    offline.add_argument("--theta-topic", default="/theta")
    offline.set_defaults(handler=tune_from)
    commands.add_parser("two-hosts", help="plant and controller in two network namespaces")
    commands.add_parser("lifecycle", help="get or change a managed node's state (as ros2 "
                        "lifecycle get/set)")
    return parser


NODES = ("plant", "controller", "managed_controller", "recorder", "player", "relay", "pair",
         "bridge", "tune")


def run_node_command(node: str, ros_argv: list[str]) -> int:
    import importlib

    module = importlib.import_module(f"esc_ros.nodes.{node}")
    return module.main([f"esc_ros {node}", *ros_argv])


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    offline_tune = argv[:1] == ["tune"] and any(a == "--from" or a.startswith("--from=")
                                                 for a in argv)
    if argv and argv[0] in NODES and not offline_tune:
        return run_node_command(argv[0], argv[1:])
    if argv and argv[0] == "lifecycle":
        from esc_ros.launcher.lifecycle import main as lifecycle

        return lifecycle(argv[1:])
    if argv and argv[0] == "two-hosts":
        from esc_ros.launcher.twohosts import main as two_hosts

        return two_hosts(argv[1:])
    args = build_parser().parse_args(argv)
    if hasattr(args, "scheme"):
        args.scheme_given = args.scheme is not None
        args.scheme = args.scheme or "scheme2"
    try:
        refuse_unused_options(args)
        return args.handler(args)
    except RecordingStopped as stopped:
        print(f"esc_ros {args.command}: error: {stopped}", file=sys.stderr)
        return DISK_STOP_STATUS
    except (EscRosError, ValueError, OSError) as error:
        print(f"esc_ros {args.command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"esc_ros {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
