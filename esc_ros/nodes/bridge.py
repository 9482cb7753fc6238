"""Bridge node: serves the running loop's topics to Foxglove over its WebSocket protocol.

For the pip install, where foxglove_bridge, rqt_plot and PlotJuggler are not at hand: open
Foxglove, connect to ``ws://127.0.0.1:8765`` and load the shipped layout (``esc_ros layout``).
Each topic is subscribed raw and its CDR bytes are forwarded unchanged on a channel whose
schema is the ``ros2msg`` text the recorder writes (recording/schemas.py), so nothing is
decoded or re-encoded and a live view reads exactly what a recording of it holds. ``/clock``
is also broadcast as the server's time (Foxglove's Time capability), so a lockstep run plays
in simulated seconds.

* Read-only: no client publishing, parameters or services are offered.
* A slow or stuck client never slows the loop: the server keeps a bounded backlog per
  client (``backlog`` messages) and drops the oldest when it is full. The SDK does not count
  what it drops; /diagnostics shows how many times a client's backlog overflowed
  (``backlog_overflows``), beside the clients and the messages forwarded.
* A client that subscribes to a latched topic (the phase, the event and config topics) gets
  its newest message at once, as a late ROS subscriber would. The SDK sends to all of a
  channel's subscribers, so those already subscribed see that message once more.
* ``address`` 127.0.0.1 by default; any other address is served only when given, with a
  warning that other machines can then connect.
"""

from __future__ import annotations

import logging
import re
import sys
import threading
from functools import partial

import foxglove
from diagnostic_msgs.msg import DiagnosticArray
from foxglove import Channel, Schema
from foxglove.websocket import Capability, ServerListener
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.node import Node

from esc_common.parameters import Parameter
from esc_ros.nodes.common import (
    NodeStartupError,
    declare_settings,
    diagnostics_message,
    log_final,
    run_node,
)
from esc_ros.nodes.raw_topics import DEFAULT_TOPICS, RawTopics
from esc_ros.recording.schemas import decode_clock, message_definition

PARAMETERS = (
    Parameter("address", "str", "127.0.0.1", "address to serve on (other than the loopback: "
              "reachable from other machines)"),
    Parameter("port", "int", 8765, "WebSocket port (0: any free port, logged)", minimum=0,
              maximum=65535),
    Parameter("topics", "strs", None, "topics to serve (a list, as the recorder's); default: "
              "the recorder's"),
    Parameter("backlog", "int", 1024, "messages kept per client that is behind; past it the "
              "oldest are dropped (the overflows counted on /diagnostics)", minimum=16),
)
LOOPBACK = ("127.0.0.1", "::1", "localhost")
DIAGNOSTIC_PERIOD_S = 1.0
DISCOVER_PERIOD_S = 0.5
# The SDK drops a slow client's oldest messages without a count; it says so only in its log,
# once each time that client's backlog overflows ("outbox for client ... full").
_OVERFLOW = re.compile(r"outbox for client .* full")


class _SdkLog(logging.Handler):
    """The SDK's log (Python logging, the process's root handler): counts the times a
    client's backlog overflowed, prints warnings and errors, drops the chatter."""

    def __init__(self) -> None:
        super().__init__(level=logging.INFO)
        self.overflows = 0
        self._lock = threading.Lock()

    def emit(self, record: logging.LogRecord) -> None:
        text = record.getMessage()
        if _OVERFLOW.search(text):
            with self._lock:
                self.overflows += 1
        elif record.levelno >= logging.WARNING:
            print(f"[{record.levelname}] [{record.name}]: {text}", file=sys.stderr, flush=True)


class _Subscriptions(ServerListener):
    """Who is subscribed to what; a subscription to a latched channel gets its newest
    message (``resend``)."""

    def __init__(self, resend) -> None:
        self.clients: dict[int, set[int]] = {}
        self._resend = resend

    def on_subscribe(self, client, channel) -> None:
        self.clients.setdefault(client.id, set()).add(channel.id)
        self._resend(channel.id)

    def on_unsubscribe(self, client, channel) -> None:
        channels = self.clients.get(client.id, set())
        channels.discard(channel.id)
        if not channels:
            self.clients.pop(client.id, None)


class BridgeNode(Node):
    NAME = "bridge"
    PARAMETER_TABLES = (("", PARAMETERS, True),)  # start-up settings (declare_settings)

    def __init__(self) -> None:
        super().__init__(self.NAME)
        values = declare_settings(self, PARAMETERS)
        address, port = values["address"], int(values["port"])
        self._sdk_context = foxglove.Context()
        self._channels: dict[str, Channel] = {}
        self._latest: dict[int, tuple[Channel, bytes, int]] = {}  # latched: channel id -> last
        self._forwarded = 0
        self._clock_topic = self.resolve_topic_name("/clock")
        # before the server starts: the SDK's log level is fixed then, and its INFO line is
        # the only word of an overflow; a root handler of ours keeps its basicConfig away
        self._overflows = _SdkLog()
        logging.getLogger().addHandler(self._overflows)
        logging.getLogger().setLevel(logging.INFO)
        foxglove.set_log_level(logging.INFO)
        self._listener = _Subscriptions(self._resend)
        # a bad entry stops the start before anything is served; no callback runs before
        # the node spins, and the channels are open by then
        self._topics = RawTopics(self, values["topics"] or DEFAULT_TOPICS,
                                 callback=lambda topic: partial(self._forward, topic))
        try:
            self._server = foxglove.start_server(
                name="esc_ros", host=address, port=port, capabilities=[Capability.Time],
                server_listener=self._listener, message_backlog_size=int(values["backlog"]),
                context=self._sdk_context)
        except Exception as error:  # noqa: BLE001 (the SDK raises its own error types)
            raise NodeStartupError(f"parameter 'address' / 'port' = {address}:{port}: cannot "
                                   f"serve there ({error})") from None
        for topic in self._topics.types:
            self._open(topic)
        self._diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        wall = RosClock(clock_type=ClockType.STEADY_TIME)  # not sim time: it races
        self.create_timer(DIAGNOSTIC_PERIOD_S, self._publish_diagnostics, clock=wall)
        self.create_timer(DISCOVER_PERIOD_S, self._discover, clock=wall)
        url = self.url
        if address not in LOOPBACK:
            self.get_logger().warning(f"serving on {url}: other machines can connect (read "
                                      "only); give address:=127.0.0.1 to keep it local")
        self.get_logger().info(f"serving {len(self._channels)} topics on {url} (open it in "
                               "Foxglove: Open connection, Foxglove WebSocket)")

    @property
    def url(self) -> str:
        return f"ws://{self.get_parameter('address').value}:{self._server.port}"

    def _open(self, topic: str) -> None:
        type_name = self._topics.types[topic]
        schema = Schema(name=type_name, encoding="ros2msg",
                        data=message_definition(type_name).encode())
        self._channels[topic] = Channel(topic, schema=schema, message_encoding="cdr",
                                        context=self._sdk_context)

    def _discover(self) -> None:
        if self._topics.guessing:
            for topic in self._topics.discover():
                self._channels.pop(topic).close()
                self._open(topic)

    def _forward(self, topic: str, data: bytes) -> None:
        channel = self._channels[topic]
        now_ns = self.get_clock().now().nanoseconds
        if topic == self._clock_topic:
            now_ns = decode_clock(data)
            self._server.broadcast_time(now_ns)
        channel.log(data, log_time=now_ns)
        self._forwarded += 1
        if topic in self._topics.latched:
            self._latest[channel.id()] = (channel, data, now_ns)

    def _resend(self, channel_id: int) -> None:
        latest = self._latest.get(channel_id)
        if latest is not None:
            channel, data, log_ns = latest
            channel.log(data, log_time=log_ns)

    def _publish_diagnostics(self) -> None:
        overflows = self._overflows.overflows
        clients = len(self._listener.clients)
        text = f"{clients} client(s)"
        if overflows:
            text += (f"; a client fell behind {overflows} time(s): its oldest messages were "
                     "dropped")
        values = {"url": self.url, "clients": str(clients), "forwarded": str(self._forwarded),
                  "backlog_overflows": str(overflows), "topics": str(len(self._channels))}
        self._diagnostics.publish(diagnostics_message(
            f"{self.get_fully_qualified_name()}: bridge", not overflows, text, "foxglove",
            values, self.get_clock().now().to_msg()))

    def close(self) -> None:
        self._server.stop()
        log_final(self, f"stopped serving; {self._forwarded} message(s) forwarded, a client "
                        f"fell behind {self._overflows.overflows} time(s)")


def main(args: list[str] | None = None) -> int:
    return run_node(BridgeNode, args)
