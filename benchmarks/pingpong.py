"""Two rclpy round trips between two processes: the ceilings for any lockstep loop on rclpy.

``pingpong.py echo`` answers every /ping with a /pong; ``pingpong.py ping N`` sends N pings,
one at a time, and prints round trips per second.

``pingpong.py floor_controller CONTRACT`` and ``pingpong.py floor_plant N S CONTRACT`` run
the lockstep message pattern of our nodes with no computation: the plant publishes ``/clock``
and ``y``; the controller, on sim time, reads its clock on each ``y``, publishes its signals
and then ``theta``, and the plant's next step starts on ``theta``. CONTRACT is the message
budget of a step: ``state`` (the default nodes: the signals as one ``controller/state``
array), ``state_u`` (that, and the plant's ``plant/u``: ``publish_input:=true``) or
``topics`` (one Float64 per signal and ``plant/u``: ``signal_topics:=true``,
``publish_input:=true``). That is the fastest any implementation of those topics can step
here, so it separates what the contract costs from what our code costs. The floor plant
starts once ``y`` has ``S`` subscribers, so a recorder can be connected first.
``pingpong.py floor_pair N S CONTRACT`` runs both floor nodes in one process and executor, as
``esc_ros pair`` runs the plant and the controller.

``pingpong.py paced N PERIOD`` is the floor of the realtime plant: a wall-clock timer every
PERIOD s sends a ping to ``echo`` and times the pong, N times; it prints the timer jitter and
the round trip as the realtime plant prints its own.

All use the events executor and the same QoS as the esc_ros nodes, so the comparison is like
for like.
"""

from __future__ import annotations

import sys
import time
from array import array

import rclpy
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64, Float64MultiArray

from esc_ros.nodes.common import DATA_QOS, clock_message, state_message, use_fastdds_profile
from esc_ros.nodes.plant import percentiles_text
from esc_ros.topics import state_entries

FLOOR_SIGNALS = ("theta_hat", "amplitude", "xi", "eta")  # scheme-2's
FLOOR_VALUES = (0.5, 0.1, 0.01, 1.0)


def _serve(node: Node, executor: EventsExecutor) -> None:
    try:
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass


def _answerer(node: Node, topic_in: str, topic_out: str, contract: str | None = None) -> None:
    """Answer every message on ``topic_in`` on ``topic_out``, first publishing the signals
    of ``contract`` (none without one)."""
    publisher = node.create_publisher(Float64, topic_out, DATA_QOS)
    signals = []
    if contract == "topics":
        signals = [(node.create_publisher(Float64, f"controller/{name}", DATA_QOS), None)
                   for name in FLOOR_SIGNALS]
    elif contract is not None:
        state = state_message(state_entries(FLOOR_SIGNALS, 1, ()))
        signals = [(node.create_publisher(Float64MultiArray, "controller/state", DATA_QOS),
                    state)]
    clock = node.get_clock()

    def answer(message: Float64) -> None:
        message.data = clock.now().nanoseconds * 1e-9
        for signal, state in signals:
            if state is None:
                signal.publish(message)
            else:
                state.data = array("d", FLOOR_VALUES)  # the controller's per-step copy
                signal.publish(state)
        publisher.publish(message)

    node.create_subscription(Float64, topic_in, answer, DATA_QOS)


def _drive(node: Node, executor: EventsExecutor, count: int, topic_out: str, topic_in: str,
           contract: str | None, subscribers: int = 1) -> float:
    """Send ``count`` messages one at a time, each on the answer to the last; returns per s."""
    publisher = node.create_publisher(Float64, topic_out, DATA_QOS)
    clock_pub = node.create_publisher(Clock, "/clock", DATA_QOS) if contract else None
    extras = ([node.create_publisher(Float64, "plant/u", DATA_QOS)]
              if contract in ("state_u", "topics") else [])
    state = {"left": count, "step": 0}
    message = Float64(data=1.0)

    def send() -> None:
        state["step"] += 1
        if clock_pub is not None:
            clock_pub.publish(clock_message(state["step"] * 100_000_000))
        publisher.publish(message)
        for extra in extras:
            extra.publish(message)

    def on_answer(_message: Float64) -> None:
        state["left"] -= 1
        if state["left"] > 0:
            send()

    subscription = node.create_subscription(Float64, topic_in, on_answer, DATA_QOS)
    while subscription.get_publisher_count() == 0 or \
            publisher.get_subscription_count() < subscribers:
        executor.spin_once(timeout_sec=0.05)
    time.sleep(0.5)
    started = time.perf_counter()
    send()
    while state["left"] > 0:
        executor.spin_once(timeout_sec=1.0)
    return count / (time.perf_counter() - started)


def _paced(node: Node, executor: EventsExecutor, count: int, period: float) -> str:
    """The realtime plant's pattern with nothing else: a timer, a ping, the pong timed."""
    publisher = node.create_publisher(Float64, "ping", DATA_QOS)
    intervals, round_trips, state = [], [], {"last": None, "sent": None}
    message = Float64(data=1.0)

    def tick() -> None:
        now = time.monotonic()
        if state["last"] is not None:
            intervals.append(abs(now - state["last"] - period))
        state["last"] = now
        publisher.publish(message)
        state["sent"] = time.monotonic()

    def on_pong(_message: Float64) -> None:
        if state["sent"] is not None:
            round_trips.append(time.monotonic() - state["sent"])
            state["sent"] = None

    subscription = node.create_subscription(Float64, "pong", on_pong, DATA_QOS)
    while subscription.get_publisher_count() == 0 or publisher.get_subscription_count() == 0:
        executor.spin_once(timeout_sec=0.05)
    time.sleep(0.5)
    wall = RosClock(clock_type=ClockType.STEADY_TIME)
    node.create_timer(period, tick, clock=wall)
    while len(intervals) < count:
        executor.spin_once(timeout_sec=1.0)
    return (f"timer jitter {percentiles_text(intervals)}; y->theta latency "
            f"{percentiles_text(round_trips)}")


def main() -> None:
    role = sys.argv[1]
    use_fastdds_profile()  # as the nodes: like for like
    rclpy.init()
    floor = role.startswith("floor")
    overrides = [Parameter("use_sim_time", value=True)] if role == "floor_controller" else []
    node = Node(f"pingpong_{role}", parameter_overrides=overrides)
    executor = EventsExecutor()
    executor.add_node(node)
    if role == "floor_pair":  # node drives; the controller shares its process and executor
        controller = Node("pingpong_floor_controller",
                          parameter_overrides=[Parameter("use_sim_time", value=True)])
        executor.add_node(controller)
        _answerer(controller, "y", "theta", sys.argv[4])
    if role in ("echo", "floor_controller"):
        if floor:
            _answerer(node, "y", "theta", sys.argv[2])
        else:
            _answerer(node, "ping", "pong")
        _serve(node, executor)
        return
    count = int(sys.argv[2])
    if role == "paced":
        print(_paced(node, executor, count, float(sys.argv[3])))
    elif floor:
        rate = _drive(node, executor, count, "y", "theta", sys.argv[4], int(sys.argv[3]))
        print(f"{rate:.0f} steps/s")
    else:
        rate = _drive(node, executor, count, "ping", "pong", None)
        print(f"{rate:.0f} round trips/s")
    rclpy.try_shutdown()


if __name__ == "__main__":
    main()
