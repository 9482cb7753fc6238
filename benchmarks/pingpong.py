"""Raw rclpy ping-pong between two processes: the ceiling for any lockstep loop on rclpy.

``pingpong.py echo`` answers every /ping with a /pong; ``pingpong.py ping N`` sends N pings,
one at a time, and prints round trips per second. Both use the events executor and the same
QoS as the esc_ros nodes, so the comparison is like for like.
"""

from __future__ import annotations

import sys
import time

import rclpy
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from std_msgs.msg import Float64

from esc_ros.nodes.common import DATA_QOS


def main() -> None:
    role = sys.argv[1]
    rclpy.init()
    node = Node(f"pingpong_{role}")
    executor = EventsExecutor()
    executor.add_node(node)
    if role == "echo":
        publisher = node.create_publisher(Float64, "pong", DATA_QOS)
        node.create_subscription(Float64, "ping", publisher.publish, DATA_QOS)
        try:
            while rclpy.ok():
                executor.spin_once(timeout_sec=0.1)
        except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
            pass
        return
    count = int(sys.argv[2])
    publisher = node.create_publisher(Float64, "ping", DATA_QOS)
    state = {"left": count, "started": 0.0}

    def on_pong(message: Float64) -> None:
        state["left"] -= 1
        if state["left"] > 0:
            publisher.publish(message)

    subscription = node.create_subscription(Float64, "pong", on_pong, DATA_QOS)
    while subscription.get_publisher_count() == 0 or publisher.get_subscription_count() == 0:
        executor.spin_once(timeout_sec=0.05)
    time.sleep(0.5)
    state["started"] = time.perf_counter()
    publisher.publish(Float64(data=1.0))
    while state["left"] > 0:
        executor.spin_once(timeout_sec=1.0)
    elapsed = time.perf_counter() - state["started"]
    print(f"{count / elapsed:.0f} round trips/s")
    rclpy.try_shutdown()


if __name__ == "__main__":
    main()
