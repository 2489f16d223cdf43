"""``recorder`` node: live topics into a rosbag2 bag (MCAP, Jazzy layout; delta_twin.io.bag).

Subscribes each topic of ``topics`` as soon as a publisher of it appears (checked every
``discovery_period_s``), with raw (serialised) subscriptions: the CDR bytes go into the bag
unchanged. The subscription offers what the publishers offer: reliable unless one of them is
best effort, TRANSIENT_LOCAL if all of them are (so a latched command is recorded too); the
bag notes the matching QoS preset ('reliable', 'sensor' or 'latched').

The log time of a message (``stamp_source``): 'header' (default) uses the message's own
``header.stamp`` (or ``clock`` for rosgraph_msgs/Clock), the sample time of the measurement
contract; messages without a sample stamp (e.g. /delta/deviation, and /diagnostics, whose stamp
is the reporting node's clock) get the newest sample stamp seen so far.
'receive' uses the node's clock at reception (sim time with ``use_sim_time``).

Topics are taken in the node's namespace (``-r __ns:=/cell1`` records /cell1/joint_states...)
and written into the bag under the names asked for (the contract's, e.g. /joint_states), so a bag
of one cell reads as any other.

The bag is written to ``bag_path`` on shutdown (Ctrl-C, SIGTERM or node destruction); until
then it grows in a ``<bag_path>.partial-*`` folder, so a half-written bag never appears under
the name. An existing bag is kept unless ``overwrite`` is true. Message types of ROS 2 Jazzy
(the type store of ``rosbags``, which gives the bag its definitions) can be recorded; other
topics are reported and skipped.
"""
from __future__ import annotations

import rclpy.logging
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from delta_twin.core import contract
from delta_twin.io.bag import BagWriter, has_definition
from delta_twin.ros.common import declare, run_node
from delta_twin.ros.msgconv import MessageError, header_stamp_ns, message_class

DEFAULT_TOPICS = [
    contract.JOINT_STATES, contract.EE_POSITION, contract.EE_VELOCITY, contract.EE_ACCELERATION,
    contract.JOINT_REFERENCE, contract.DEVIATION, contract.DIAGNOSTICS, contract.ROBOT_MARKERS,
    contract.MEASURED_PREFIX + contract.ROBOT_MARKERS, contract.DIAGNOSIS,
]


class RecorderNode(Node):
    """Records the configured topics, raw, into one bag."""

    def __init__(self, node_name: str = "recorder", **kwargs):
        super().__init__(node_name, **kwargs)
        self.bag_path = declare(self, "bag_path", "delta_twin_bag", "bag directory to write")
        self.overwrite = declare(self, "overwrite", False, "replace an existing bag at bag_path")
        self.wanted = ["/" + contract.relative(t) for t in
                       declare(self, "topics", DEFAULT_TOPICS, "topics to record", array_of=str)]
        self.stamp_source = declare(self, "stamp_source", "header", "log time of each message: "
                                    "'header' (its header.stamp) or 'receive' (node clock)",
                                    constraints="one of: header, receive")
        period = declare(self, "discovery_period_s", 0.1, "how often to look for new publishers [s]",
                         minimum=0.01)
        if self.stamp_source not in ("header", "receive"):
            raise ValueError(f"stamp_source must be 'header' or 'receive', got '{self.stamp_source}'")
        if not self.wanted:
            raise ValueError("topics is empty: nothing to record")
        self.writer = BagWriter(self.bag_path, overwrite=self.overwrite).open()
        self.counts: dict[str, int] = {}
        self.types: dict[str, str] = {}
        self._skipped: set = set()
        self._latest_ns = 0
        self._closed = False
        self._timer = self.create_timer(period, self._discover)
        self.get_logger().info(f"recording {', '.join(self.wanted)} into {self.bag_path}")

    def _discover(self) -> None:
        missing = [t for t in self.wanted if t not in self.types]
        if not missing:
            return
        available = dict(self.get_topic_names_and_types())
        for topic in missing:
            live = self.resolve_topic_name(contract.relative(topic))
            if live not in available:
                continue
            known = [t for t in available[live] if has_definition(t)]
            if not known:
                if topic not in self._skipped:
                    self._skipped.add(topic)
                    self.get_logger().error(f"{live}: type {available[live]} is not a ROS 2 Jazzy "
                                            "message type, so the bag has no definition for it; not recorded")
                continue
            msgtype = known[0]
            try:
                cls = message_class(msgtype)
            except MessageError as exc:
                self.get_logger().error(f"{topic}: {exc}; not recorded")
                self._skipped.add(topic)
                continue
            infos = self.get_publishers_info_by_topic(live)
            if not infos:
                continue
            best_effort = any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos)
            latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
            qos = QoSProfile(history=HistoryPolicy.KEEP_ALL,
                             reliability=ReliabilityPolicy.BEST_EFFORT if best_effort
                             else ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                             else DurabilityPolicy.VOLATILE)
            preset = "latched" if latched else ("sensor" if best_effort else "reliable")
            self.writer.add_topic(topic, msgtype, preset)
            self.types[topic] = msgtype
            self.counts[topic] = 0
            self.create_subscription(cls, live, self._callback(topic, msgtype), qos, raw=True)
            self.get_logger().info(f"recording {live} as {topic} ({msgtype}, {preset})")

    def _callback(self, topic: str, msgtype: str):
        use_header = self.stamp_source == "header"

        def callback(data: bytes) -> None:
            if self._closed:
                return
            t = header_stamp_ns(data, msgtype) if use_header else self.get_clock().now().nanoseconds
            if t is None:
                t = self._latest_ns
            if t < 0:
                self.get_logger().error(f"{topic}: message stamped before 1970 ({t} ns); not recorded")
                return
            self._latest_ns = max(self._latest_ns, t)
            self.writer.write_raw(topic, t, data)
            self.counts[topic] += 1
        return callback

    def close(self) -> None:
        """Finish the bag (metadata.yaml, rename into place); idempotent."""
        if self._closed:
            return
        self._closed = True
        path = self.writer.close()
        total = sum(self.counts.values())
        # not the node's logger: after Ctrl-C its /rosout publisher is gone already
        log = rclpy.logging.get_logger(f"delta_twin.{self.get_name()}")
        log.info(f"wrote {total} messages to {path}: "
                               + ", ".join(f"{t} {n}" for t, n in self.counts.items()))
        unseen = [t for t in self.wanted if t not in self.types]
        if unseen:
            log.warning(f"never saw a publisher of {', '.join(unseen)}")

    def destroy_node(self):
        try:
            self.close()
        except Exception as exc:  # noqa: BLE001 - say so, but still destroy the node
            rclpy.logging.get_logger(f"delta_twin.{self.get_name()}").error(
                f"could not finish the bag {self.bag_path}: {exc}")
        return super().destroy_node()


def main(args=None) -> int:
    return run_node(RecorderNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
