"""The live view: a running loop's knowledge over Foxglove's WebSocket protocol
(``dashkb explore ... --live [PORT]``).

:class:`LiveServer` starts a Foxglove SDK WebSocket server (``foxglove-sdk``) bound to
``127.0.0.1`` unless another host is given explicitly, and advertises one channel per topic of
:data:`dashkb.abox.recording.TOPICS`, each with its ROS 2 message definition (schema encoding
``ros2msg``, message encoding ``cdr``): the same messages, byte for byte, as a recording holds.
Foxglove connects to ``ws://127.0.0.1:PORT`` ("Open connection", Foxglove WebSocket). Messages
are sent to the clients subscribed at that moment (a client that joins late gets the large
messages at their next period). Use it as the sink of a :class:`~dashkb.planning.recording.LoopTap`.
"""

from __future__ import annotations

import ipaddress

import foxglove
from foxglove import Channel, Context, Schema

from dashkb.abox.ros_messages import TOPICS, typestore
from dashkb.errors import InvalidInputError

__all__ = ["LiveServer", "DEFAULT_PORT", "LOOPBACK"]

#: Foxglove's default WebSocket port.
DEFAULT_PORT = 8765
#: The address the server binds to unless told otherwise.
LOOPBACK = "127.0.0.1"


class LiveServer:
    """A Foxglove WebSocket server publishing the recording's topics (see the module docstring).

    Args:
        port: the TCP port (0: any free one; :attr:`port` tells which).
        host: the address to bind to (default loopback; another one exposes the robot's
            knowledge to the network, so it must be given explicitly).
        name: the server's name shown in Foxglove.
    """

    def __init__(self, port: int = DEFAULT_PORT, *, host: str = LOOPBACK, name: str = "dashkb"):
        if not (isinstance(port, int) and 0 <= port <= 65535):
            raise InvalidInputError(f"port must be an integer in 0..65535, got {port!r}")
        try:
            ipaddress.ip_address(host)
        except ValueError:
            if host != "localhost":
                raise InvalidInputError(f"host must be an IP address (or localhost), got {host!r}") from None
        self.context = Context()
        ts = typestore()
        self.channels = {}
        for topic, msgtype in TOPICS.items():
            msgdef, _ = ts.generate_msgdef(msgtype, ros_version=2)
            self.channels[topic] = Channel(topic, schema=Schema(name=msgtype, encoding="ros2msg",
                                                                data=msgdef.encode("utf-8")),
                                           message_encoding="cdr", context=self.context)
        try:
            self.server = foxglove.start_server(name=name, host=host, port=port, context=self.context)
        except Exception as exc:  # the SDK's own error type: the port is taken, the host is not ours
            raise InvalidInputError(f"cannot start the live view on {host}:{port}: {exc}") from None
        self.host = host
        self.port = int(self.server.port)
        self.counts: dict[str, int] = {}
        self.closed = False

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def write(self, topic: str, msg, stamp_s: float) -> None:
        """Publish one message (log time ``stamp_s`` [s], the run's clock)."""
        ch = self.channels.get(topic)
        if ch is None:
            raise InvalidInputError(f"topic {topic!r} is not one of the live view's topics {sorted(TOPICS)}")
        data = bytes(typestore().serialize_cdr(msg, TOPICS[topic]))
        ch.log(data, log_time=int(round(float(stamp_s) * 1e9)))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.server.stop()
