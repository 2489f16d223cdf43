"""``plant`` node: the core plant (delta_twin.plant.loop.Plant) driven by a ROS command.

Subscribes ``/delta/joint_reference`` (trajectory_msgs/JointTrajectory, latched QoS; parameter
``reference_topic``). For each command received it runs the plant over the command in a
background thread and publishes each tick as soon as the integrator has passed it
(``Plant.stream``), in sim time, the stamps being
the command's start (its ``header.stamp``) plus its own sample times (``time_from_start``), in
integer nanoseconds: from 0 for the ``trajectory`` node's command (stamp zero); a command replayed
from a recording (stamped with the recording's start) gives stamps in the recording's time base,
so the twin's samples pair with the measured ones on equal stamps. Topics, each
under ``topic_prefix`` (default '', e.g. '/measured' for a second plant acting as the
measurement):

- ``/clock`` (rosgraph_msgs/Clock), before each tick's data, unless ``publish_clock`` is false;
- ``/joint_states`` (sensor_msgs/JointState): names motor_a, motor_b, motor_c; position [rad],
  velocity [rad/s], effort = driving torque [N m];
- ``/delta/ee_position`` (geometry_msgs/PointStamped, frame ``base``) [m];
- ``/delta/ee_velocity``, ``/delta/ee_acceleration`` (geometry_msgs/Vector3Stamped) [m/s], [m/s^2].

Parameters: ``config_files`` (scenario/overlay YAMLs on the built-in robot), ``publish_rate_hz``
(ticks per wall-clock second; 0 = as fast as the subscribers acknowledge), ``topic_prefix``,
``publish_clock``, ``wait_for_subscribers`` (before publishing, wait until that many subscribers
on /joint_states matched, plus ``settle_s``; give up after ``wait_timeout_s``).

A malformed JointTrajectory (wrong joint names, missing positions, non-increasing times) or a
failed simulation is logged as an error naming the field or the cause, and counted on
``/diagnostics`` (status ``delta_twin/plant``); the node keeps running.
"""
from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped, Vector3Stamped
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from delta_twin.io.config import load_config
from delta_twin.core.errors import DeltaTwinError
from delta_twin.plant.loop import Plant
from delta_twin.core import contract
from delta_twin.ros.common import (CLOCK_QOS, LATCHED_QOS, STREAM_QOS, TickPublisher, Worker, declare, run_node,
               wait_for_readers)
from delta_twin.ros.msgconv import (BASE_FRAME, MessageError, joint_state, point_stamped, stamp_ns,
                      time_msg_ns, to_ns, trajectory_to_command, vector3_stamped)

REFERENCE_TOPIC = contract.JOINT_REFERENCE
TOPICS = {
    "clock": contract.CLOCK,
    "joint_states": contract.JOINT_STATES,
    "ee_position": contract.EE_POSITION,
    "ee_velocity": contract.EE_VELOCITY,
    "ee_acceleration": contract.EE_ACCELERATION,
}


class PlantNode(Node):
    """Runs the plant over each received command and streams the result in sim time."""

    def __init__(self, node_name: str = "plant", **kwargs):
        super().__init__(node_name, **kwargs)
        self.config_files = declare(self, "config_files", [], "scenario/overlay YAMLs on top of the "
                                    "built-in robot, applied in order", array_of=str)
        self.publish_rate_hz = declare(self, "publish_rate_hz", 0.0, "ticks per wall-clock second "
                                       "[Hz]; 0 = as fast as the subscribers acknowledge", minimum=0.0)
        prefix = declare(self, "topic_prefix", "", "prefix for every output topic, e.g. /measured")
        self.publish_clock = declare(self, "publish_clock", True, "publish the sim time on <prefix>/clock")
        self.wait_for_subscribers = declare(self, "wait_for_subscribers", 0, "before publishing a run, "
                                            "wait for this many subscribers on <prefix>/joint_states",
                                            minimum=0)
        self.settle_s = declare(self, "settle_s", 0.5, "extra wait after they matched [s]", minimum=0.0)
        self.wait_timeout_s = declare(self, "wait_timeout_s", 30.0, "give up waiting for subscribers "
                                      "after this long and publish anyway [s]", minimum=0.0)
        self.frame_id = declare(self, "frame_id", BASE_FRAME, "frame of the end-effector messages")
        reference = declare(self, "reference_topic", REFERENCE_TOPIC, "where the command comes from")

        self.prefix = prefix
        self.cfg = load_config(self.config_files)
        self.clock_pub = (self.create_publisher(Clock, prefix + TOPICS["clock"], CLOCK_QOS)
                          if self.publish_clock else None)
        self.joint_pub = self.create_publisher(JointState, prefix + TOPICS["joint_states"], STREAM_QOS)
        self.pos_pub = self.create_publisher(PointStamped, prefix + TOPICS["ee_position"], STREAM_QOS)
        self.vel_pub = self.create_publisher(Vector3Stamped, prefix + TOPICS["ee_velocity"], STREAM_QOS)
        self.acc_pub = self.create_publisher(Vector3Stamped, prefix + TOPICS["ee_acceleration"], STREAM_QOS)
        self.received = 0
        self.rejected = 0
        self.last_error = ""
        self.runs_published = 0
        self.ticks_published = 0
        self.last_result = None
        self.failed = 0
        self._worker = Worker("plant-run", self._run, self.get_logger())
        self.create_subscription(JointTrajectory, reference, self._on_reference, LATCHED_QOS)
        # what the node took, dropped and why, for an operator (and for a node that keeps running)
        self.diag_pub = self.create_publisher(DiagnosticArray, contract.DIAGNOSTICS, 10)
        rate = declare(self, "diagnostics_rate_hz", 1.0, "plant status on /diagnostics per wall-clock "
                       "second [Hz]", minimum=1e-3, maximum=1000.0)
        self.create_timer(1.0 / rate, self._publish_diagnostics,
                          clock=RosClock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f"scenario '{self.cfg.scenario_name}' ({' + '.join(self.cfg.sources)}); "
            f"waiting for a command on {reference}")

    def diagnostics(self) -> DiagnosticArray:
        """Status ``delta_twin/plant``: OK, WARN once a command was dropped, ERROR after a failed run."""
        st = DiagnosticStatus(name="delta_twin/plant", hardware_id="delta_twin")
        level = 2 if self.failed else (1 if self.rejected else 0)
        st.level = bytes([level])
        st.message = (f"{self.received} commands run, {self.rejected} dropped, {self.failed} failed"
                      + (f"; last: {self.last_error}" if self.last_error else ""))
        st.values = [KeyValue(key=k, value=str(v)) for k, v in (
            ("commands_received", self.received), ("commands_dropped", self.rejected),
            ("runs_failed", self.failed), ("runs_published", self.runs_published),
            ("ticks_published", self.ticks_published), ("last_error", self.last_error),
            ("scenario", self.cfg.scenario_name))]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        return arr

    def _publish_diagnostics(self) -> None:
        self.diag_pub.publish(self.diagnostics())

    def _error(self, text: str) -> None:
        self.last_error = text
        self.get_logger().error(text)

    def _on_reference(self, msg: JointTrajectory) -> None:
        try:
            command = trajectory_to_command(msg)
        except (MessageError, ValueError) as exc:
            self.rejected += 1
            self._error(f"rejected command: {exc}")
            return
        self.received += 1
        if not self._worker.submit((command, stamp_ns(msg.header.stamp))):
            self.get_logger().warning("a newer command replaced one still waiting")

    def _run(self, job, stop) -> None:
        command, start_ns = job
        log = self.get_logger()
        try:
            plant = Plant.from_config(self.cfg)
        except Exception as exc:  # noqa: BLE001 - a failed run is reported, the node lives on
            self._failed(exc)
            return
        # the readers first: each tick then goes out as soon as the plant has computed it
        if stop.is_set() or not wait_for_readers(
                self.joint_pub, self.wait_for_subscribers, self.wait_timeout_s, self.settle_s, stop,
                log, self.joint_pub.topic_name):
            return
        log.info(f"simulating and publishing {len(command.t)} samples over {command.duration_s:.3f} s")
        wall0 = time.perf_counter()
        ticks = TickPublisher(self.publish_rate_hz, stop, self.context.ok)
        frame = self.frame_id
        samples = []
        try:
            for t, row in plant.stream(command):
                if not ticks.tick():
                    return
                stamp = time_msg_ns(start_ns + to_ns(t))
                msgs = (joint_state(t, row["q"], row["dq"], row["tau"]),
                        point_stamped(t, row["p"], frame), vector3_stamped(t, row["v"], frame),
                        vector3_stamped(t, row["a"], frame))
                if self.clock_pub is not None:
                    ticks.publish(self.clock_pub, Clock(clock=stamp))
                for pub, msg in zip((self.joint_pub, self.pos_pub, self.vel_pub, self.acc_pub), msgs):
                    msg.header.stamp = stamp
                    ticks.publish(pub, msg)
                self.ticks_published += 1
                samples.append((t, row))
        except Exception as exc:  # noqa: BLE001 - a failed run is reported, the node lives on
            self._failed(exc, f" after {len(samples)} ticks")
            return
        self.last_result = plant.result(samples, time.perf_counter() - wall0)
        self.runs_published += 1
        log.info(f"simulated and published {len(samples)} ticks of '{plant.name}' on "
                 f"{self.joint_pub.topic_name} and {self.prefix}/delta/ee_* in "
                 f"{time.perf_counter() - wall0:.2f} s")

    def _failed(self, exc: Exception, where: str = "") -> None:
        what = "" if isinstance(exc, DeltaTwinError) else f"{type(exc).__name__}: "
        self.failed += 1
        self._error(f"plant failed{where}: {what}{exc}")

    def destroy_node(self):
        self._worker.stop()
        return super().destroy_node()


def main(args=None) -> int:
    return run_node(PlantNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
