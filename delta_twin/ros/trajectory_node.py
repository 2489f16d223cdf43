"""``trajectory`` node: the quintic reference command (delta_twin.core.trajectory) on ROS.

Publishes once, latched (reliable, TRANSIENT_LOCAL, depth 1), so a plant started later still
gets it:

- ``/delta/joint_reference`` (trajectory_msgs/JointTrajectory): joint_names motor_a, motor_b,
  motor_c; one point per sample with positions [rad], velocities [rad/s], accelerations
  [rad/s^2] and time_from_start [s] (0 at the first sample).

With ``stream`` it also publishes the per-tick reference on ``/delta/joint_reference_stream``
(sensor_msgs/JointState, stamp = the sample time, position and velocity; effort empty).

Parameters: ``config_files`` (string array of YAML overlays on the built-in robot, default
none), ``sample_rate_hz`` (1000), ``stream`` (false), ``publish_rate_hz`` (stream ticks per
wall-clock second, 0 = as fast as subscribers take them), ``wait_for_subscribers`` and
``settle_s`` (stream start-up handshake, as the plant's), ``topic_prefix`` ('').
"""
from __future__ import annotations

from rclpy.node import Node
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from delta_twin.io.config import load_config
from delta_twin.core.trajectory import QuinticTrajectory
from delta_twin.core import contract
from delta_twin.ros.common import LATCHED_QOS, STREAM_QOS, TickPublisher, Worker, declare, run_node, wait_for_readers
from delta_twin.ros.msgconv import command_to_trajectory, joint_state

REFERENCE_TOPIC = contract.JOINT_REFERENCE
STREAM_TOPIC = contract.JOINT_REFERENCE_STREAM


class TrajectoryNode(Node):
    """Samples the configured quintic command and publishes it (latched), optionally streamed."""

    def __init__(self, node_name: str = "trajectory", **kwargs):
        super().__init__(node_name, **kwargs)
        self.config_files = declare(self, "config_files", [], "YAML overlays on the built-in robot "
                                    "(its `trajectory` section sets the motion)", array_of=str)
        self.sample_rate_hz = declare(self, "sample_rate_hz", 1000.0, "command samples per second [Hz]",
                                      minimum=1.0, maximum=1e6)
        self.stream = declare(self, "stream", False, "also stream the reference tick by tick as JointState")
        self.publish_rate_hz = declare(self, "publish_rate_hz", 0.0, "stream ticks per wall-clock "
                                       "second [Hz]; 0 = as fast as the subscribers acknowledge",
                                       minimum=0.0)
        self.wait_for_subscribers = declare(self, "wait_for_subscribers", 0, "before streaming, wait "
                                            "for this many subscribers on the stream topic", minimum=0)
        self.settle_s = declare(self, "settle_s", 0.5, "extra wait after they matched [s]", minimum=0.0)
        self.wait_timeout_s = declare(self, "wait_timeout_s", 30.0, "give up waiting for subscribers "
                                      "after this long and stream anyway [s]", minimum=0.0)
        prefix = declare(self, "topic_prefix", "", "prefix for both topics, e.g. /measured")

        cfg = load_config(self.config_files)
        self.command = QuinticTrajectory.from_config(cfg).sample(self.sample_rate_hz)
        self.ref_pub = self.create_publisher(JointTrajectory, contract.relative(prefix + REFERENCE_TOPIC),
                                              LATCHED_QOS)
        self.ref_pub.publish(command_to_trajectory(self.command))
        self.get_logger().info(
            f"published {len(self.command.t)} points over {self.command.duration_s:.3f} s on "
            f"{self.ref_pub.topic_name} (latched)")
        self.stream_pub = None
        self.streamed = 0
        self._worker = None
        if self.stream:
            self.stream_pub = self.create_publisher(JointState, contract.relative(prefix + STREAM_TOPIC), STREAM_QOS)
            self._worker = Worker("trajectory-stream", self._stream, self.get_logger())
            self._worker.submit(self.command)

    def _stream(self, command, stop) -> None:
        pub = self.stream_pub
        if not wait_for_readers(pub, self.wait_for_subscribers, self.wait_timeout_s, self.settle_s,
                                stop, self.get_logger(), pub.topic_name):
            return
        ticks = TickPublisher(self.publish_rate_hz, stop, self.context.ok)
        for t, q, dq in zip(command.t, command.q, command.dq):
            if not ticks.tick():
                return
            ticks.publish(pub, joint_state(t, q, dq))
            self.streamed += 1
        self.get_logger().info(f"streamed {self.streamed} samples on {pub.topic_name}")

    def destroy_node(self):
        if self._worker is not None:
            self._worker.stop()
        return super().destroy_node()


def main(args=None) -> int:
    return run_node(TrajectoryNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
