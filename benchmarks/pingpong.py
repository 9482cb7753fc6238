"""Two rclpy round trips between two processes: the ceilings for any lockstep loop on rclpy.

``pingpong.py echo`` answers every /ping with a /pong; ``pingpong.py ping N`` sends N pings,
one at a time, and prints round trips per second.

``pingpong.py floor_controller`` and ``pingpong.py floor_plant N [S]`` run the lockstep message
pattern of our nodes with no computation: the plant publishes ``/clock``, ``y`` and
``plant/u``; the controller, on sim time, reads its clock on each ``y``, publishes its four
signals and then ``theta``, and the plant's next step starts on ``theta``. That is the
fastest any implementation of the nodes' topics can step here, so it separates what the
topic contract costs from what our code costs. The floor plant starts once ``y`` has ``S``
subscribers (default 1), so a recorder can be connected first.

All use the events executor and the same QoS as the esc_ros nodes, so the comparison is like
for like.
"""

from __future__ import annotations

import sys
import time

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64

from esc_ros.nodes.common import DATA_QOS, clock_message

FLOOR_SIGNALS = ("theta_hat", "amplitude", "xi", "eta")


def _serve(node: Node, executor: EventsExecutor) -> None:
    try:
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass


def _answerer(node: Node, topic_in: str, topic_out: str, signal_topics=()) -> None:
    """Answer every message on ``topic_in`` on ``topic_out``, first publishing the signals."""
    publisher = node.create_publisher(Float64, topic_out, DATA_QOS)
    signals = [node.create_publisher(Float64, f"controller/{name}", DATA_QOS)
               for name in signal_topics]
    clock = node.get_clock()

    def answer(message: Float64) -> None:
        message.data = clock.now().nanoseconds * 1e-9
        for signal in signals:
            signal.publish(message)
        publisher.publish(message)

    node.create_subscription(Float64, topic_in, answer, DATA_QOS)


def _drive(node: Node, executor: EventsExecutor, count: int, topic_out: str, topic_in: str,
           with_clock: bool, subscribers: int = 1) -> float:
    """Send ``count`` messages one at a time, each on the answer to the last; returns per s."""
    publisher = node.create_publisher(Float64, topic_out, DATA_QOS)
    extras = []
    if with_clock:
        clock_pub = node.create_publisher(Clock, "/clock", DATA_QOS)
        extras = [node.create_publisher(Float64, "plant/u", DATA_QOS)]
    state = {"left": count, "step": 0}
    message = Float64(data=1.0)

    def send() -> None:
        state["step"] += 1
        if with_clock:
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


def main() -> None:
    role = sys.argv[1]
    rclpy.init()
    floor = role.startswith("floor")
    overrides = [Parameter("use_sim_time", value=True)] if role == "floor_controller" else []
    node = Node(f"pingpong_{role}", parameter_overrides=overrides)
    executor = EventsExecutor()
    executor.add_node(node)
    if role in ("echo", "floor_controller"):
        if floor:
            _answerer(node, "y", "theta", FLOOR_SIGNALS)
        else:
            _answerer(node, "ping", "pong")
        _serve(node, executor)
        return
    count = int(sys.argv[2])
    if floor:
        subscribers = int(sys.argv[3]) if len(sys.argv) > 3 else 1
        rate = _drive(node, executor, count, "y", "theta", with_clock=True,
                      subscribers=subscribers)
        print(f"{rate:.0f} steps/s")
    else:
        rate = _drive(node, executor, count, "ping", "pong", with_clock=False)
        print(f"{rate:.0f} round trips/s")
    rclpy.try_shutdown()


if __name__ == "__main__":
    main()
