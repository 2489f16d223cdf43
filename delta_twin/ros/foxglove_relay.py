"""``foxglove`` node: the live topics for Foxglove, through the Foxglove SDK's WebSocket server (no ROS install needed).

Where ROS is installed, foxglove_bridge does this; here (ROS 2 from PyPI wheels) this relay
subscribes each topic of ``topics`` (in the node's namespace) as soon as a publisher appears,
raw, and forwards the CDR bytes unchanged on a Foxglove channel of the same name, with the
message type's ros2msg definition as its schema (from rosbags' Jazzy type store, as the bags
carry): Foxglove decodes them as it decodes a bag. The log time is the message's sample stamp
(header.stamp, or the clock of rosgraph_msgs/Clock) where it has one, else the wall clock.

The server listens on ``host``:``port`` (default 127.0.0.1:8765) and on loopback only: a host
that is not a loopback address is refused (the twin's data stay on this machine; reach it from
elsewhere through an SSH tunnel). Open Foxglove, "Open connection", Foxglove WebSocket,
``ws://127.0.0.1:8765``, and load config/foxglove_layout.json.

Parameters: ``host``, ``port`` (0: any free port, logged), ``topics``, ``discovery_period_s``.
"""
from __future__ import annotations

import ipaddress
import time

import foxglove
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from delta_twin.core import contract
from delta_twin.io.bag import has_definition, message_definition
from delta_twin.ros.common import declare, run_node
from delta_twin.ros.msgconv import MessageError, header_stamp_ns, message_class

DEFAULT_TOPICS = [
    contract.JOINT_STATES, contract.EE_POSITION, contract.EE_VELOCITY, contract.EE_ACCELERATION,
    contract.JOINT_REFERENCE, contract.DEVIATION, contract.DIAGNOSTICS, contract.ROBOT_MARKERS,
    contract.DIAGNOSIS,
    *(contract.MEASURED_PREFIX + t for t in (contract.JOINT_STATES, contract.EE_POSITION, contract.ROBOT_MARKERS)),
]
DEFAULT_PORT = 8765


def loopback_host(host: str) -> str:
    """host if it is a loopback address (or 'localhost'); ValueError otherwise."""
    if host == "localhost":
        return host
    try:
        if ipaddress.ip_address(host).is_loopback:
            return host
    except ValueError:
        pass
    raise ValueError(f"host '{host}' is not a loopback address: the relay serves this machine only "
                     "(127.0.0.1, ::1 or localhost; tunnel to it from elsewhere)")


class FoxgloveRelay(Node):
    """ROS topics -> Foxglove WebSocket channels (raw CDR, ros2msg schemas)."""

    def __init__(self, node_name: str = "foxglove", **kwargs):
        super().__init__(node_name, **kwargs)
        host = loopback_host(declare(self, "host", "127.0.0.1", "address to listen on (loopback only)"))
        port = declare(self, "port", DEFAULT_PORT, "TCP port; 0 = any free one", minimum=0, maximum=65535)
        self.wanted = ["/" + contract.relative(t) for t in
                       declare(self, "topics", DEFAULT_TOPICS, "topics to forward", array_of=str)]
        period = declare(self, "discovery_period_s", 0.2, "how often to look for new publishers [s]",
                         minimum=0.01)
        self.server = foxglove.start_server(name="delta_twin", host=host, port=port)
        self.port = self.server.port
        self.channels: dict[str, foxglove.Channel] = {}
        self.counts: dict[str, int] = {}
        self._skipped: set = set()
        self._closed = False
        self.create_timer(period, self._discover)
        self.get_logger().info(f"Foxglove WebSocket server on ws://{host}:{self.port}, forwarding "
                               f"{', '.join(self.wanted)}")

    def _discover(self) -> None:
        missing = [t for t in self.wanted if t not in self.channels and t not in self._skipped]
        if not missing:
            return
        available = dict(self.get_topic_names_and_types())
        for topic in missing:
            live = self.resolve_topic_name(contract.relative(topic))
            types = [t for t in available.get(live, []) if has_definition(t)]
            if not types or not self.get_publishers_info_by_topic(live):
                continue
            msgtype = types[0]
            try:
                cls = message_class(msgtype)
            except MessageError as exc:
                self.get_logger().error(f"{live}: {exc}; not forwarded")
                self._skipped.add(topic)
                continue
            infos = self.get_publishers_info_by_topic(live)
            latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
            best_effort = any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos)
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                             reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
            schema = foxglove.Schema(name=msgtype, encoding="ros2msg",
                                     data=message_definition(msgtype).encode())
            self.channels[topic] = foxglove.Channel(live, schema=schema, message_encoding="cdr")
            self.counts[topic] = 0
            self.create_subscription(cls, live, self._forward(topic, msgtype), qos, raw=True)
            self.get_logger().info(f"forwarding {live} ({msgtype})")

    def _forward(self, topic: str, msgtype: str):
        channel = self.channels[topic]

        def callback(data: bytes) -> None:
            if self._closed:
                return
            stamp = header_stamp_ns(data, msgtype)
            channel.log(bytes(data), log_time=stamp if stamp is not None else time.time_ns())
            self.counts[topic] += 1
        return callback

    def destroy_node(self):
        self._closed = True
        for channel in self.channels.values():
            channel.close()
        self.server.stop()
        return super().destroy_node()


def main(args=None) -> int:
    return run_node(FoxgloveRelay, args)


if __name__ == "__main__":
    raise SystemExit(main())
