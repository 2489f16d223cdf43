"""``player`` node: plays a rosbag2 bag (MCAP; delta_twin.io.bag) back on its topics, with /clock.

Messages are published raw (the bag's CDR bytes, not re-encoded), in log-time order, each on
``topic_prefix`` + its recorded topic (e.g. prefix '/measured' turns a recorded robot into
the monitor's measurement). Topics recorded as latched (their recorded publishers all offered
TRANSIENT_LOCAL, as the bag's QoS profiles say, e.g. the command on /delta/joint_reference) are
replayed latched, the others reliable and volatile.

With ``publish_clock`` (default) the player publishes rosgraph_msgs/Clock on ``clock_topic``
(default ``/clock``, not prefixed) with each new log time before that time's messages, so nodes
with ``use_sim_time`` follow the bag; a recorded /clock topic is then not replayed.

The live twin loop (player + plant + monitor, tests/test_live_twin.py): the player plays the
measurement with ``topic_prefix`` '/measured', the plant takes its command from the replayed
reference (``reference_topic`` '/measured/delta/joint_reference') and publishes the twin's
streams and /clock in the recording's time base, the monitor compares the two. The plant is
then the one source of /clock: give the player ``clock_topic`` '/measured/clock' (the
measurement's own clock, beside the twin's) or ``publish_clock`` false.

Topic names are relative (``contract.relative``): under ``-r __ns:=/cell1`` the bag plays into /cell1.

Pacing: ``rate`` is the speed relative to the bag's time (1 = as recorded, 2 = twice as fast);
0 plays as fast as the subscribers acknowledge. Before playing, the player can wait for
``wait_for_subscribers`` subscribers on ``wait_topic`` (prefix applied) plus ``settle_s``
(shared/ros2-without-apt.md, "Start-up race"). With ``exit_when_done`` the executable ends once
the bag has been played; otherwise it stays up (latched topics stay available).
"""
from __future__ import annotations

from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from delta_twin.core import contract
from delta_twin.io.bag import BagReader
from delta_twin.ros.common import (CLOCK_QOS, LATCHED_QOS, STREAM_QOS, TickPublisher, Worker, declare, run_node,
               wait_for_readers)
from delta_twin.ros.msgconv import MessageError, message_class, time_msg_ns

CLOCK_TOPIC = contract.CLOCK


class PlayerNode(Node):
    """Replays one bag, raw, on its topics (optionally prefixed), with /clock from the log times."""

    def __init__(self, node_name: str = "player", **kwargs):
        super().__init__(node_name, **kwargs)
        self.bag_path = declare(self, "bag_path", "", "bag directory to play (required)")
        self.rate = declare(self, "rate", 1.0, "speed relative to the recording; 0 = as fast as "
                            "the subscribers acknowledge", minimum=0.0)
        prefix = declare(self, "topic_prefix", "", "prefix for every replayed topic, e.g. /measured")
        selected = declare(self, "topics", [], "topics to play (default: all in the bag)", array_of=str)
        self.publish_clock = declare(self, "publish_clock", True, "publish /clock from the log times")
        clock_topic = declare(self, "clock_topic", CLOCK_TOPIC, "where the clock goes (not prefixed), "
                              "e.g. /measured/clock beside a plant that publishes /clock")
        self.wait_for_subscribers = declare(self, "wait_for_subscribers", 0, "before playing, wait "
                                            "for this many subscribers on wait_topic", minimum=0)
        wait_topic = declare(self, "wait_topic", contract.JOINT_STATES, "topic (before the prefix) whose "
                             "subscribers wait_for_subscribers counts")
        self.settle_s = declare(self, "settle_s", 0.5, "extra wait after they matched [s]", minimum=0.0)
        self.wait_timeout_s = declare(self, "wait_timeout_s", 30.0, "give up waiting for subscribers "
                                      "after this long and play anyway [s]", minimum=0.0)
        self.exit_when_done = declare(self, "exit_when_done", False, "end the executable after playing")
        if not self.bag_path:
            raise ValueError("bag_path is required (the bag directory to play)")

        self.reader = BagReader(self.bag_path)
        in_bag = self.reader.topics()
        unknown = [t for t in selected if t not in in_bag]
        if unknown:
            raise ValueError(f"{self.bag_path}: no topic {', '.join(unknown)} in the bag "
                             f"(it has {', '.join(in_bag)})")
        names = selected or list(in_bag)
        if self.publish_clock and CLOCK_TOPIC in names:
            names.remove(CLOCK_TOPIC)
        latched = self.reader.latched_topics()
        self.pubs = {}
        for topic in names:
            msgtype = in_bag[topic][0]
            try:
                cls = message_class(msgtype)
            except MessageError as exc:
                self.get_logger().error(f"{topic}: {exc}; not played")
                continue
            qos = LATCHED_QOS if topic in latched else STREAM_QOS
            self.pubs[topic] = self.create_publisher(cls, contract.relative(prefix + topic), qos)
        self.clock_pub = (self.create_publisher(Clock, contract.relative(clock_topic), CLOCK_QOS)
                          if self.publish_clock else None)
        self.wait_pub = self.pubs.get(wait_topic)
        if self.wait_for_subscribers and self.wait_pub is None:
            raise ValueError(f"wait_topic {wait_topic} is not among the played topics "
                             f"({', '.join(self.pubs)})")
        self.played: dict[str, int] = {t: 0 for t in self.pubs}
        self.done = False
        self.finished = False
        self.exit_code = 0
        self._worker = Worker("player", self._play, self.get_logger())
        self._worker.submit(list(self.pubs))
        self.get_logger().info(f"playing {self.reader.message_count} messages of {self.bag_path} "
                               f"on {', '.join(p.topic_name for p in self.pubs.values())}")

    def _play(self, topics, stop) -> None:
        try:
            self._play_all(topics, stop)
        except Exception:
            self.exit_code = 1
            raise
        finally:
            if self.exit_when_done:
                self.finished = True

    def _play_all(self, topics, stop) -> None:
        log = self.get_logger()
        if self.wait_pub is not None and not wait_for_readers(
                self.wait_pub, self.wait_for_subscribers, self.wait_timeout_s, self.settle_s, stop,
                log, self.wait_pub.topic_name, others=list(self.pubs.values()), node=self):
            return
        ticks = TickPublisher(0.0, stop, self.context.ok)
        t0 = None
        last_clock = None
        for topic, _msgtype, t_ns, data in self.reader.raw_messages(topics):
            if t0 is None:
                t0 = t_ns
            due = (t_ns - t0) / 1e9 / self.rate if self.rate > 0 else None
            if not ticks.tick(due):
                return
            if self.clock_pub is not None and t_ns != last_clock:
                ticks.publish(self.clock_pub, Clock(clock=time_msg_ns(t_ns)))
                last_clock = t_ns
            ticks.publish(self.pubs[topic], data)
            self.played[topic] += 1
        self.done = True
        log.info(f"played {sum(self.played.values())} messages: "
                 + ", ".join(f"{t} {n}" for t, n in self.played.items()))

    def destroy_node(self):
        self._worker.stop()
        return super().destroy_node()


def main(args=None) -> int:
    return run_node(PlayerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
