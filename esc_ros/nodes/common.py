"""What the nodes share: QoS, parameter declaration, clock checks, and the ``main()`` shape.

``main()`` follows ros2/demos: init, build the node, spin, and in ``finally`` destroy the node
and ``rclpy.try_shutdown()``. Ctrl-C and SIGTERM end the spin quietly; a bad parameter ends
the process with one line naming it and exit status 2, never a traceback.

Before a node is destroyed it waits (``FLUSH_TIMEOUT_S`` at most) until every reliable
subscriber has acknowledged what it published. Fast DDS repairs a lost sample only after the
writer's next heartbeat, so a writer that left at once could take a sample a subscriber (the
recorder) missed with it. rclpy's own signal handlers would shut the context down first and
make that wait impossible, so SIGINT and SIGTERM are handled here: they stop the spin, a
second one skips the wait.

That wait is short only if the writers' heartbeats are frequent (a reader acknowledges when a
heartbeat asks), so nodes run with the shipped Fast DDS profile ``config/fastdds.xml``
(heartbeat every 50 ms instead of 3 s) unless Fast DDS is configured otherwise:
``FASTRTPS_DEFAULT_PROFILES_FILE`` or ``FASTDDS_DEFAULT_PROFILES_FILE`` set, or a
``DEFAULT_FASTRTPS_PROFILES.xml`` in the working directory, which Fast DDS would load.
"""

from __future__ import annotations

import os
import re
import signal
import sys
import time
from collections.abc import Callable, Iterable, Mapping, MutableMapping
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.duration import Duration
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from esc_common.errors import EscRosError
from esc_common.parameters import ConfigError, Parameter
from esc_ros.params import closest_name, command_line_overrides
from esc_ros.topics import DATA_QOS_SETTINGS, axis_label

DATA_QOS = QoSProfile(  # topics.DATA_QOS_SETTINGS
    history=HistoryPolicy[DATA_QOS_SETTINGS["history"].upper()],
    depth=DATA_QOS_SETTINGS["depth"],
    reliability=ReliabilityPolicy[DATA_QOS_SETTINGS["reliability"].upper()],
    durability=DurabilityPolicy[DATA_QOS_SETTINGS["durability"].upper()],
)
# Late joiners (the recorder) still get the configuration a node published at start.
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
# State changes (the controller's phase): late joiners get the recent history of them.
EVENT_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
# The controller's record of the samples it took (~/sample, what replay steps by): kept for
# a reader that matches late, as a recorder does whose discovery of a new controller takes
# longer than the controller's first samples (a plant already running answers at once).
# Ten times the data topics' history: on a loaded CI machine a recorder matched a restarted
# controller's writers only after 1 316 lockstep steps, and the replay lost the 316 samples
# a history of 1 000 no longer held (the messages are two numbers: 10 000 are little).
RECORD_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10 * DATA_QOS_SETTINGS["depth"],
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
# The recorder's progress (the newest /clock it has taken): only the latest matters, and a
# lockstep plant held on it must get it, so reliable with a history of one.
PROGRESS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
# How far (in lockstep steps) the plant may run ahead of a recorder's progress: half the
# data topics' history, so no topic's history can overflow before the recorder takes it.
RECORDER_LEAD_STEPS = DATA_QOS_SETTINGS["depth"] // 2
FLUSH_TIMEOUT_S = 3.0
FLUSH_SLICE_S = 0.05
FLUSH_WAITING = "stopping: waiting up to"  # the log line a stop that waits begins with
COMMAND_LINE = list(sys.argv)  # the arguments the node was started with (set by run_node)
COMPOSED_WITH: tuple[str, ...] = ()  # the nodes sharing the process, when there are several


def _labelled_array_message(label: str, size: int) -> Float64MultiArray:
    """A Float64MultiArray of one dimension, sized and labelled; data filled in at each
    publish."""
    message = Float64MultiArray()
    message.layout.dim = [MultiArrayDimension(label=label, size=size, stride=size)]
    return message


def axis_array_message(names: tuple[str, ...], axes: int) -> Float64MultiArray:
    """A value per axis: layout.dim[0] labelled with the axis names (topics.axis_label)."""
    return _labelled_array_message(axis_label(names), axes)


def diagnostics_message(name: str, ok: bool, text: str, hardware_id: str,
                        values: Mapping[str, str], stamp) -> DiagnosticArray:
    """The /diagnostics message of one node: one status, OK or WARN, with its key values."""
    status = DiagnosticStatus(
        level=DiagnosticStatus.OK if ok else DiagnosticStatus.WARN, name=name, message=text,
        hardware_id=hardware_id, values=[KeyValue(key=k, value=v) for k, v in values.items()])
    message = DiagnosticArray(status=[status])
    message.header.stamp = stamp
    return message


def state_message(entries: tuple[str, ...]) -> Float64MultiArray:
    """The ``~/state`` message: layout.dim[0] names the entries (topics.state_entries)."""
    return _labelled_array_message(",".join(entries), len(entries))


def set_data(message, value) -> None:
    """Put a float (Float64) or an array of one entry per axis (Float64MultiArray)."""
    message.data = value.tolist() if isinstance(value, np.ndarray) else value


def clock_message(t_ns: int) -> Clock:
    """/clock at ``t_ns`` (builtin_interfaces/Time: seconds and nanoseconds)."""
    message = Clock()
    message.clock.sec, message.clock.nanosec = divmod(t_ns, 1_000_000_000)
    return message


def clock_ns(message: Clock) -> int:
    """The time of a /clock message in ns (``clock_message``'s inverse)."""
    return message.clock.sec * 1_000_000_000 + message.clock.nanosec


class NodeStartupError(EscRosError):
    """The node cannot start with the parameters it was given; the message says why."""


def descriptor(parameter: Parameter, read_only: bool | None = None) -> ParameterDescriptor:
    """The rclpy descriptor of a table entry: its description, allowed values and range, and
    read-only unless it may change while running. Dynamically typed, so an integer given for
    a float parameter is taken (the table's check converts it)."""
    result = ParameterDescriptor(
        description=parameter.description, additional_constraints=parameter.allowed,
        dynamic_typing=True, read_only=not parameter.live if read_only is None else read_only)
    if parameter.kind == "float" and parameter.finite and (
            parameter.minimum is not None or parameter.maximum is not None):
        # rclpy's ranges are closed: a bound that excludes its value (> 0) passes rclpy and
        # is refused by the table's check, with the same message as everywhere else
        result.floating_point_range = [FloatingPointRange(
            from_value=-sys.float_info.max if parameter.minimum is None else parameter.minimum,
            to_value=sys.float_info.max if parameter.maximum is None else parameter.maximum)]
    elif parameter.kind == "int" and parameter.minimum is not None:
        result.integer_range = [IntegerRange(from_value=int(parameter.minimum),
                                             to_value=2**63 - 1, step=1)]
    return result


def declare_table(node: Node, table: Iterable[Parameter],
                  read_only: bool | None = None) -> dict[str, Any]:
    """Declare every parameter of ``table`` and return the set ones (unset ones, default None,
    are left out so the config's missing-parameter errors apply). An out-of-range override
    that rclpy refuses at declaration is reported the table's way: one line, name, range."""
    values = {}
    for parameter in table:
        try:
            value = node.declare_parameter(parameter.name, parameter.default,
                                           descriptor(parameter, read_only)).value
        except (InvalidParameterValueException, InvalidParameterTypeException) as error:
            found = re.search(r"value \((.*?)\)", str(error))
            raise NodeStartupError(
                f"parameter '{parameter.name}' = {found.group(1) if found else '?'} is out of "
                f"range: must be {parameter.range_text}") from None
        if value is not None:
            values[parameter.name] = list(value) if isinstance(value, (list, tuple)) else value
    return values


def declare_settings(node: Node, table: Iterable[Parameter]) -> dict[str, Any]:
    """Read-only start-up settings of a tool node (recorder, player, relay): declared from the
    table, typos refused, every value checked; the result has every setting."""
    table = tuple(table)
    values = declare_table(node, table, read_only=True)
    refuse_undeclared_overrides(node)
    try:
        return {p.name: p.check(values[p.name]) if p.name in values else None for p in table}
    except ConfigError as error:
        raise NodeStartupError(str(error)) from None


class ClockCheck:
    """Warns once, loudly, when a node's clock setting does not fit the graph.

    A controller or recorder on the wall clock next to a lockstep plant (it publishes
    ``/clock``) integrates or stamps wall time while the plant steps simulated time: the run
    comes out wrong without any error. The reverse, ``use_sim_time`` with nothing publishing
    ``/clock``, stops time. Two plants on one domain (``/clock`` or y from more than one
    publisher, or ``/clock`` going back) interleave their steps until the loop stalls.
    Checked every second on the wall clock (a timer, or ``poll()`` from a node's own loop),
    each case said once.
    """

    def __init__(self, node: Node, grace_s: float = 5.0, timer: bool = True,
                 sole_publisher: tuple[str, ...] = ("y",)) -> None:
        self._node = node
        self._topic = node.resolve_topic_name("/clock")
        self._sole = [self._topic, *(node.resolve_topic_name(t) for t in sole_publisher)]
        self._sim_time = bool(node.get_parameter("use_sim_time").value)
        self._started = time.monotonic()
        self._grace_s = grace_s
        self._warned: set[str] = set()
        self._next = 0.0
        if timer:
            node.create_timer(1.0, self.poll, clock=RosClock(clock_type=ClockType.STEADY_TIME))

    def poll(self) -> None:
        now = time.monotonic()
        if now < self._next:
            return
        self._next = now + 1.0
        counts = {topic: self._node.count_publishers(topic) for topic in self._sole}
        publishers = counts[self._topic]
        if not self._sim_time and publishers and "wall" not in self._warned:
            self._warn_once("wall", f"{self._topic} is published ({publishers} publisher(s)) "
                            "but this node runs on the wall clock: against a lockstep plant its "
                            "times are wrong. Set use_sim_time:=true (-p use_sim_time:=true, or "
                            "use_sim_time: true in its params file section)")
        elif self._sim_time and not publishers and "sim" not in self._warned and \
                now - self._started > self._grace_s:
            self._warn_once("sim", f"use_sim_time is true but nothing publishes {self._topic}: "
                            "time does not move. Start the lockstep plant, or set "
                            "use_sim_time:=false for a plant on the wall clock")
        for topic, names in shared_topics(self._node, [t for t in self._sole if
                                                     t not in self._warned and counts[t] > 1]):
            self._warn_once(topic, f"{topic} has {len(names)} publishers ({', '.join(names)}): "
                            f"{ONE_SOURCE_ADVICE}")

    def went_back(self, from_ns: int, to_ns: int) -> None:
        """The clock moved back: said once (samples wait until it passes ``from_ns``)."""
        self._warn_once("back", f"{self._topic} went back from {from_ns / 1e9:.3f} s to "
                        f"{to_ns / 1e9:.3f} s: {ONE_SOURCE_ADVICE}")

    def _warn_once(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self._node.get_logger().warning(text)


ONE_SOURCE_ADVICE = ("two plants on one domain? Give each session its own ROS_DOMAIN_ID "
                     "(or namespace)")


def shared_topics(node: Node, topics: list[str]) -> list[tuple[str, list[str]]]:
    """(topic, the fully qualified names of its publishers) for each of ``topics`` that has
    more than one publisher (counted: two plants have the same node name)."""
    shared = []
    for topic in topics:
        if node.count_publishers(topic) > 1:
            shared.append((topic, [f"{info.node_namespace.rstrip('/')}/{info.node_name}"
                                   for info in node.get_publishers_info_by_topic(topic)]))
    return shared


class StopRequest:
    """Set by SIGINT or SIGTERM; a second signal while stopping raises KeyboardInterrupt."""

    def __init__(self) -> None:
        self.requested = False
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, self._on_signal)

    def _on_signal(self, _signum, _frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __call__(self) -> bool:
        return self.requested


FASTDDS_PROFILE_VARIABLES = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


def use_fastdds_profile(environ: MutableMapping[str, str] = os.environ) -> None:
    """Point Fast DDS at the shipped profile unless it is configured already; called before
    rclpy.init, where Fast DDS reads it."""
    if any(name in environ for name in FASTDDS_PROFILE_VARIABLES) or \
            Path("DEFAULT_FASTRTPS_PROFILES.xml").exists():
        return
    environ[FASTDDS_PROFILE_VARIABLES[0]] = str(resources.files("esc_ros") / "config" /
                                                 "fastdds.xml")


def run_node(make_node: Callable[[], Node], args: list[str] | None = None) -> int:
    """Init rclpy, spin until a stop signal or until the node sets ``done``; returns the status.

    A node may define ``close()`` (called before it is destroyed, also after Ctrl-C or
    SIGTERM), ``exit_status``, and ``spin(stop_requested)`` to run its own loop instead of
    the executor. The events executor is used: it costs a fraction of the single-threaded one
    per callback, which is what bounds a lockstep loop.
    """
    return run_nodes((make_node,), args)


def run_nodes(make_nodes: tuple[Callable[[], Node], ...], args: list[str] | None = None) -> int:
    """``run_node`` for several nodes in one process and one executor (manual composition,
    as ros2/demos' ``manual_composition``), built in the given order; it ends when any of them
    sets ``done``, and the status is the first non-zero ``exit_status``. Every node gets the
    process's ROS arguments: ``-p node:name:=value`` addresses one of them."""
    names = [_node_name(make_node) for make_node in make_nodes]
    argv = list(sys.argv if args is None else args)
    own = _own_arguments(argv)
    if {"-h", "--help"} & set(own):
        print(node_help(argv[0], make_nodes))
        return 0
    if own:
        print(f"[{names[0]}] error: unknown argument(s) {' '.join(own)}: a node takes its "
              "parameters after --ros-args (-p NAME:=VALUE, --params-file FILE); --help "
              "lists them", file=sys.stderr)
        return 2
    use_fastdds_profile()
    try:
        rclpy.init(args=argv,
                   signal_handler_options=SignalHandlerOptions.NO)
    except Exception as error:  # noqa: BLE001 (rcl's own error type is not public API)
        # a ROS argument rcl cannot take, a params file it cannot parse: say it in one line
        print(f"[{names[0]}] error: {' '.join(str(error).split())}", file=sys.stderr)
        return 2
    stop_requested = StopRequest()
    nodes: list[Node] = []
    status = 0
    global COMMAND_LINE, COMPOSED_WITH
    COMMAND_LINE = argv
    COMPOSED_WITH = tuple(names) if len(names) > 1 else ()
    try:
        for make_node in make_nodes:
            nodes.append(make_node())
        own_spin = getattr(nodes[0], "spin", None) if len(nodes) == 1 else None
        if own_spin is not None:
            own_spin(stop_requested)
        else:
            executor = EventsExecutor()
            for node in nodes:
                executor.add_node(node)
            while not stop_requested() and rclpy.ok(context=nodes[0].context) \
                    and not any(getattr(node, "done", False) for node in nodes):
                executor.spin_once(timeout_sec=0.1)
    except NodeStartupError as error:
        # the node being built, or the last one (an error of a node's own spin)
        print(f"[{names[min(len(nodes), len(names) - 1)]}] error: {error}", file=sys.stderr)
        status = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for node in reversed(nodes):
            try:
                close = getattr(node, "close", None)
                if close is not None:
                    close()
                flush_publishers(node, FLUSH_TIMEOUT_S)
            except KeyboardInterrupt:
                pass
            node.destroy_node()
        rclpy.try_shutdown()
    # the nodes' own status, after close(), which may fail one too (a recorder whose disk is
    # full at its last write)
    return status or next((s for s in (getattr(node, "exit_status", 0) for node in nodes) if s),
                          0)


def _own_arguments(argv: list[str]) -> list[str]:
    """The arguments outside ``--ros-args ... [--]``: none of them is a node's. ROS arguments
    that rcl cannot parse give none here; rclpy.init then says what is wrong with them."""
    try:
        return list(remove_ros_args(argv)[1:])
    except Exception:  # noqa: BLE001 (rcl's own error type is not public API)
        return []


def node_help(program: str, make_nodes: tuple[Callable[[], Node], ...]) -> str:
    """``--help`` of a node executable: what it is, how to give parameters, and every
    parameter of its table(s), one line each (name, type, default, allowed, live or not)."""
    names = [_node_name(make_node) for make_node in make_nodes]
    doc = (sys.modules[make_nodes[0].__module__].__doc__ or "").strip().split("\n\n")[0]
    lines = [f"usage: {Path(program).name} [--ros-args [-p NAME:=VALUE ...] "
             "[--params-file FILE] [-r FROM:=TO ...]]", "", " ".join(doc.split()), ""]
    if see_also := getattr(make_nodes[0], "SEE_ALSO", ""):
        lines += [see_also, ""]
    for name, make_node in zip(names, make_nodes, strict=True):
        prefix = f"{name}:" if len(names) > 1 else ""
        for title, table, read_only in getattr(make_node, "PARAMETER_TABLES", ()):
            lines.append(f"parameters of the {name} node{title}:")
            table = tuple(table)
            width = max(len(prefix + p.name) for p in table)
            for p in table:
                fixed = (not p.live) if read_only is None else read_only
                lines.append(f"  {prefix + p.name:<{width}}  {p.kind_text}, default "
                             f"{p.default_text}, {p.allowed}, "
                             f"{'read-only' if fixed else 'live'}: {p.description}")
            lines.append("")
    return "\n".join(lines).rstrip()


def refuse_undeclared_overrides(node: Node) -> None:
    """A parameter given for this node that it does not declare is a typo or a wrong node:
    rclpy would ignore it silently (``-p gamm:=8`` leaving gamma at its default). Called by
    each node once it has declared its parameters, before it checks their values, so a typo
    in a required one is named as a typo."""
    known = list(node.list_parameters([], 0).names)
    for name, source in command_line_overrides(COMMAND_LINE, node.get_name()).items():
        if not node.has_parameter(name):
            raise NodeStartupError(
                f"parameter '{name}' ({source}) is not a parameter of the {node.get_name()} "
                f"node{closest_name(name, known)}{_composed_hint(name, source)}")


def _composed_hint(name: str, source: str) -> str:
    """With several nodes in the process, an unaddressed ``-p`` reaches all of them."""
    if not COMPOSED_WITH or not source.startswith(f"-p {name}:="):
        return ""
    others = " or ".join(f"-p {other}:{source[3:]}" for other in COMPOSED_WITH)
    return (f"; this process runs the {' and '.join(COMPOSED_WITH)} nodes and every one gets "
            f"a -p without a node name: give {others}")


def flush_publishers(node: Node, timeout: float) -> None:
    """Wait until every reliable subscriber has acknowledged every sample, ``timeout`` in all,
    in slices of FLUSH_SLICE_S: a signal handler runs only between them (a wait is one native
    call), and a second stop signal must end the wait at once."""
    if not node.context.ok():
        return
    deadline = time.monotonic() + timeout
    waiting = list(node.publishers)
    said = False
    while waiting:
        left = deadline - time.monotonic()
        if left <= 0.0:
            break
        wait = Duration(seconds=min(FLUSH_SLICE_S, left))
        waiting = [publisher for publisher in waiting if not publisher.wait_for_all_acked(wait)]
        if waiting and not said:  # an operator waiting on a stop knows why, and the way out
            said = True
            log_final(node, f"{FLUSH_WAITING} {timeout} s for every subscriber to acknowledge "
                      "the last samples (stop again to skip)")
    unacked = [publisher.topic_name for publisher in waiting]
    if unacked:
        node.get_logger().warning(
            f"not acknowledged by every subscriber within {timeout} s (a subscriber may have "
            f"missed samples): {', '.join(unacked)}")


def _node_name(make_node: Callable) -> str:
    return getattr(make_node, "NAME", getattr(make_node, "__name__", "node"))


def log_final(node: Node, text: str, error: bool = False) -> None:
    """Log at shutdown: after Ctrl-C the context is gone and /rosout cannot take it."""
    if node.context.ok():
        (node.get_logger().error if error else node.get_logger().info)(text)
    else:
        print(f"[{'ERROR' if error else 'INFO'}] [{node.get_name()}]: {text}",
              file=sys.stderr, flush=True)
