"""The Foxglove relay (delta_twin.ros.foxglove_relay): ROS topics on the Foxglove SDK's WebSocket server.

A node in this process publishes JointStates; the relay (port 0: a free one, on 127.0.0.1) finds
the topic and advertises a channel of it; a minimal WebSocket client written here (the standard
library's sockets; the protocol of foxglove.sdk.v1) connects to 127.0.0.1, reads the server's
advertisement (topic, cdr, the ros2msg schema), subscribes and receives the messages: the CDR
bytes the ROS publisher sent, stamped with their header stamps. Loopback only: any other host is
refused before a socket is opened. ROS_DOMAIN_ID 81.
"""
from __future__ import annotations

import base64
import json
import os
import socket
import struct
import time

import pytest

from delta_twin.ros.env import confine_dds_to_loopback

confine_dds_to_loopback()

from rclpy.serialization import deserialize_message  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from delta_twin.core import contract  # noqa: E402
from delta_twin.ros.common import STREAM_QOS  # noqa: E402
from delta_twin.ros.foxglove_relay import FoxgloveRelay, loopback_host  # noqa: E402
from delta_twin.ros.msgconv import joint_state  # noqa: E402
from ros_harness import RosHarness  # noqa: E402

DOMAIN = 81


class Client:
    """The least WebSocket client that speaks to the Foxglove server (RFC 6455 frames, masked)."""

    def __init__(self, port: int, timeout: float = 10.0):
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=timeout)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                           f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                           "Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n").encode())
        head = b""
        while b"\r\n\r\n" not in head:
            head += self.sock.recv(1)
        assert head.startswith(b"HTTP/1.1 101"), head
        self.buf = b""

    def _read(self, n: int) -> bytes:
        while len(self.buf) < n:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError("server closed the connection")
            self.buf += chunk
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def frame(self) -> tuple[int, bytes]:
        b0, b1 = self._read(2)
        n = b1 & 0x7F
        if n == 126:
            n = struct.unpack(">H", self._read(2))[0]
        elif n == 127:
            n = struct.unpack(">Q", self._read(8))[0]
        return b0 & 0x0F, self._read(n)

    def send_json(self, doc: dict) -> None:
        data = json.dumps(doc).encode()
        mask = os.urandom(4)
        head = bytes([0x81]) + (bytes([0x80 | len(data)]) if len(data) < 126 else
                                bytes([0x80 | 126]) + struct.pack(">H", len(data)))
        self.sock.sendall(head + mask + bytes(c ^ mask[i % 4] for i, c in enumerate(data)))

    def close(self) -> None:
        self.sock.close()


def test_loopback_only():
    for host in ("127.0.0.1", "::1", "localhost", "127.0.0.2"):
        assert loopback_host(host) == host
    for host in ("0.0.0.0", "192.168.1.10", "example.org", "::"):
        with pytest.raises(ValueError, match="not a loopback address"):
            loopback_host(host)


def test_relay_forwards_ros_messages_to_a_websocket_client():
    h = RosHarness(DOMAIN)
    client = None
    try:
        relay = h.add(FoxgloveRelay(**h.kw(port=0, topics=[contract.JOINT_STATES], discovery_period_s=0.05)))
        from rclpy.node import Node
        talker = h.add(Node("talker", context=h.context))
        pub = talker.create_publisher(JointState, contract.relative(contract.JOINT_STATES), STREAM_QOS)
        h.wait_for(lambda: contract.JOINT_STATES in relay.channels, what="the relay's channel")
        h.wait_for(lambda: pub.get_subscription_count() >= 1, what="the relay's subscription")
        client = Client(relay.port)
        channels = {}
        deadline = time.monotonic() + 10
        while not channels and time.monotonic() < deadline:
            op, data = client.frame()
            if op == 1:
                doc = json.loads(data)
                if doc["op"] == "advertise":
                    channels.update({c["topic"]: c for c in doc["channels"]})
        ch = channels[contract.JOINT_STATES]
        assert (ch["encoding"], ch["schemaName"], ch["schemaEncoding"]) == ("cdr", "sensor_msgs/msg/JointState",
                                                                           "ros2msg")
        assert "float64[] position" in ch["schema"] and "MSG: std_msgs/Header" in ch["schema"]
        client.send_json({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": ch["id"]}]})
        time.sleep(0.3)                                     # the subscription reaches the server
        sent = []
        for k in range(5):
            msg = joint_state(1.0 + k * 1e-3, [0.1 * k, 0.2, 0.3], [0, 0, 0], [1.0, 2.0, 3.0])
            pub.publish(msg)
            sent.append((1_000_000_000 + k * 1_000_000, msg))
            time.sleep(0.02)
        got = []
        while len(got) < len(sent):
            op, data = client.frame()
            if op == 2 and data[0] == 0x01:                 # binary "message data"
                sub, log_time = struct.unpack_from("<IQ", data, 1)
                assert sub == 7
                got.append((log_time, data[13:]))
        # the messages sent (CDR: their alignment padding is whatever the writer left), stamped as the samples
        assert [(t, deserialize_message(b, JointState)) for t, b in got] == sent
        assert relay.counts[contract.JOINT_STATES] >= len(sent)
    finally:
        if client is not None:
            client.close()
        h.close()
