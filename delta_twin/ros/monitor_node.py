"""``monitor`` node: deviations of a measurement from the twin, live (core: delta_twin.twin.deviations).

Subscribes two streams of the same four topics, the twin's under ``twin_prefix`` (default '')
and the measurement's under ``measured_prefix`` (default '/measured'):
``/joint_states`` (effort = driving torques), ``/delta/ee_position``, ``/delta/ee_velocity``,
``/delta/ee_acceleration``. Samples are paired per channel on equal ``header.stamp`` (within
``stamp_tolerance_s``, default 1e-6 s); e_X = X_measured - X_model for X = |r_P| [m],
|v_P| [m/s], |a_P| [m/s^2] (magnitudes, as the paper), TA, TB, TC [N m].

``/delta/deviation`` (std_msgs/Float64MultiArray), one message per twin stamp once all six
channels are paired (or once it lies ``match_window_s`` of sim time behind the newest pair,
or when input stops; unpaired channels are then NaN). Layout::

    layout.dim[0].label  = "r_P,v_P,a_P,TA,TB,TC"   (the channel order)
    layout.dim[0].size   = 6,  layout.dim[0].stride = 6
    layout.data_offset   = 1
    data = [t, e_r_P, e_v_P, e_a_P, e_TA, e_TB, e_TC]

i.e. data[0] (the element the layout's data_offset skips) is the sample time [s] of the twin's
stamp, and the six deviations in SI follow in the labelled order.

``/diagnostics`` (diagnostic_msgs/DiagnosticArray) every 1 / ``diagnostics_rate_hz`` wall-clock
seconds: one status per channel (``delta_twin/monitor/<channel>``: OK, WARN or ERROR as its
max |e| reaches ``warn_thresholds`` / ``error_thresholds``, six values in SI in the channel
order; STALE while not compared) with max |e|, its time, RMS and the sample count as values; and
a summary ``delta_twin/monitor`` at the worst level whose message names the worst channel (the
largest max |e| relative to its warning threshold), the time of its largest deviation and its
window, and lists what could not be compared.

The window (delta_twin.twin.deviations.stand_out_window) is the span [t_start, t_end] of sim time
(the samples' stamps, in seconds) around the channel's largest |e| over which |e| stays at or
above the channel's warning threshold; for a channel that never reached its warning threshold
(OK), at or above half its max |e|. Dips below that level between two samples at most
``window_gap_s`` apart do not end it; it is taken over the last ``window_history`` pairs of the
channel. Values: per channel ``window_start_s``, ``window_end_s``, ``window_level``,
``window_basis`` ('warn' or 'half_max'); in the summary the same for the worst channel as
``worst_window_start_s``, ``worst_window_end_s``, ``worst_window_level``, ``worst_window_basis``
('nan' / '' while there is none), and the message says e.g. "... |e| >= warn threshold 2 N m
from t = 0.036000 to 0.162000 s".

In the live twin loop (a ``player`` playing a measurement under /measured, a ``plant`` driven
by the played reference) the twin's samples come only once the plant has simulated the whole
command, after the measured ones: ``match_window_s`` must then cover the bag's duration, so that
the measured samples wait for their twin (tests/test_live_twin.py).

Malformed input (joint names without motor_a/b/c, missing effort, arrays of the wrong length)
is logged as an error naming the topic and field (once per topic and kind, then counted in
the diagnostics); the node keeps running.
"""
from __future__ import annotations

import math

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped, Vector3Stamped
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from delta_twin.twin.deviations import (DEFAULT_TOLERANCE_S, LEVEL_NAMES, UNITS, WARN_THRESHOLD,
                          DeviationMonitor, assess, thresholds, values_from_sample)
from delta_twin.core import contract
from delta_twin.core.contract import PAPER_CHANNELS as CHANNELS
from delta_twin.ros.common import STREAM_QOS, SUBSCRIBE_QOS, declare, run_node
from delta_twin.ros.msgconv import MessageError, joint_state_fields, vector_of

DEVIATION_TOPIC = contract.DEVIATION
DIAGNOSTICS_TOPIC = contract.DIAGNOSTICS
LAYOUT_LABEL = ",".join(CHANNELS)
DEFAULT_WARN = [5e-4, 1e-2, 0.5, 2.0, 2.0, 2.0]
DEFAULT_ERROR = [2e-3, 5e-2, 2.0, 10.0, 10.0, 10.0]
# the four input topics and the channels each gives
INPUTS = {
    contract.JOINT_STATES: (JointState, ("TA", "TB", "TC")),
    contract.EE_POSITION: (PointStamped, ("r_P",)),
    contract.EE_VELOCITY: (Vector3Stamped, ("v_P",)),
    contract.EE_ACCELERATION: (Vector3Stamped, ("a_P",)),
}


def deviation_message(row) -> Float64MultiArray:
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=LAYOUT_LABEL, size=len(CHANNELS), stride=len(CHANNELS))]
    msg.layout.data_offset = 1
    msg.data = [float(row.t)] + [float(v) for v in row.values]
    return msg


class MonitorNode(Node):
    """Pairs twin and measured samples, publishes deviations and their diagnostics."""

    def __init__(self, node_name: str = "monitor", **kwargs):
        super().__init__(node_name, **kwargs)
        twin = declare(self, "twin_prefix", "", "prefix of the twin's topics")
        measured = declare(self, "measured_prefix", "/measured", "prefix of the measurement's topics")
        tol = declare(self, "stamp_tolerance_s", DEFAULT_TOLERANCE_S, "stamps closer than this are "
                      "the same sample [s]", minimum=1e-9)
        window = declare(self, "match_window_s", 0.5, "a deviation row still missing channels is "
                         "published (with NaN) once this much sim time behind the newest pair [s]",
                         minimum=0.0)
        warn = declare(self, "warn_thresholds", DEFAULT_WARN, "max |e| for WARN per channel, SI "
                       f"({LAYOUT_LABEL}: m, m/s, m/s^2, N m, N m, N m)", array_of=float)
        error = declare(self, "error_thresholds", DEFAULT_ERROR, "max |e| for ERROR per channel, SI "
                        f"({LAYOUT_LABEL})", array_of=float)
        rate = declare(self, "diagnostics_rate_hz", 1.0, "diagnostics per wall-clock second [Hz]",
                       minimum=1e-3, maximum=1000.0)
        self.hardware_id = declare(self, "hardware_id", "delta_twin", "hardware_id of the diagnostics")
        self.window_gap_s = declare(self, "window_gap_s", 0.01, "a channel's window bridges dips "
                                    "below its level between samples this close [s]", minimum=0.0)
        history = declare(self, "window_history", 600_000, "pairs kept per channel for its window "
                          "(600000 = 10 min at 1 kHz)", minimum=1)
        self.warn = thresholds(warn, "warn_thresholds")
        self.error = thresholds(error, "error_thresholds")
        low = [c for c in CHANNELS if self.error[c] < self.warn[c]]
        if low:
            raise ValueError(f"error_thresholds below warn_thresholds for {', '.join(low)}")

        self.core = DeviationMonitor(tolerance_s=tol, window_s=window, history=history)
        self.dev_pub = self.create_publisher(Float64MultiArray, DEVIATION_TOPIC, STREAM_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        self.topics = {"model": {}, "measured": {}}
        for side, prefix in (("model", twin), ("measured", measured)):
            for topic, (msgtype, _channels) in INPUTS.items():
                name = prefix + topic
                self.topics[side][topic] = name
                self.create_subscription(msgtype, name, self._callback(side, topic, name), SUBSCRIBE_QOS)
        self.received = {"model": 0, "measured": 0}
        self.rejected: dict[str, int] = {}
        self._reported: set = set()
        self.deviations_published = 0
        self.diagnostics_published = 0
        self._input_since_tick = False
        self._steady = RosClock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0 / rate, self._on_timer, clock=self._steady)
        self.get_logger().info(f"comparing {measured or '/'}* (measurement) with {twin or '/'}* (twin)")

    # -- input ------------------------------------------------------------------------------
    def _callback(self, side: str, topic: str, name: str):
        if topic == contract.JOINT_STATES:
            def parse(msg):
                t, fields = joint_state_fields(msg, where=f"{name}: JointState")
                return t, values_from_sample(tau=fields["effort"])
        else:
            def parse(msg):
                t, vec = vector_of(msg)
                key = {contract.EE_POSITION: "p", contract.EE_VELOCITY: "v",
                       contract.EE_ACCELERATION: "a"}[topic]
                return t, values_from_sample(**{key: vec})

        def callback(msg):
            try:
                t, values = parse(msg)
            except MessageError as exc:
                self._reject(name, str(exc))
                return
            self.received[side] += 1
            self._input_since_tick = True
            for row in self.core.add(side, t, values):
                self._publish_row(row)
        return callback

    def _reject(self, topic: str, text: str) -> None:
        self.rejected[topic] = self.rejected.get(topic, 0) + 1
        kind = (topic, text.split(" at t =")[0])
        if kind not in self._reported:
            self._reported.add(kind)
            self.get_logger().error(f"ignored malformed message: {text}")

    def _publish_row(self, row) -> None:
        self.dev_pub.publish(deviation_message(row))
        self.deviations_published += 1

    # -- periodic ---------------------------------------------------------------------------
    def _on_timer(self) -> None:
        for row in self.core.flush(everything=not self._input_since_tick):
            self._publish_row(row)
        self._input_since_tick = False
        self.diag_pub.publish(self.diagnostics())
        self.diagnostics_published += 1

    def diagnostics(self) -> DiagnosticArray:
        stats = self.core.stats()
        levels, worst, overall = assess(stats, self.warn, self.error)
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        not_compared = []
        windows = {name: self.core.window(name, self.warn[name], self.window_gap_s)
                   for name in CHANNELS if stats[name].n}
        for name in CHANNELS:
            s = stats[name]
            w = windows.get(name)
            unit = UNITS[name]
            st = DiagnosticStatus(name=f"delta_twin/monitor/{name}", hardware_id=self.hardware_id)
            st.level = bytes([levels[name]])
            if s.n == 0:
                topic = next(t for t, (_m, chans) in INPUTS.items() if name in chans)
                not_compared.append(name)
                st.message = (f"not compared: no samples on equal stamps on {self.topics['model'][topic]} "
                              f"and {self.topics['measured'][topic]}")
            else:
                st.message = (f"{LEVEL_NAMES[levels[name]]}: max |e| = {s.max_abs:.4g} {unit} at "
                              f"t = {s.t_max_s:.6f} s, rms {s.rms:.4g} {unit} over {s.n} samples"
                              + _window_text(w))
            st.values = [KeyValue(key=k, value=v) for k, v in (
                ("max_abs", _num(s.max_abs)), ("t_max_s", _num(s.t_max_s)), ("rms", _num(s.rms)),
                ("mean", _num(s.mean)), ("samples", str(s.n)), ("unit", unit),
                ("warn_threshold", _num(self.warn[name])), ("error_threshold", _num(self.error[name])),
                *_window_values(w))]
            arr.status.append(st)
        summary = DiagnosticStatus(name="delta_twin/monitor", hardware_id=self.hardware_id)
        summary.level = bytes([overall])
        if worst is None:
            summary.message = "no samples compared yet"
        else:
            s = stats[worst]
            summary.message = (f"{LEVEL_NAMES[overall]}: worst channel {worst}, max |e| = {s.max_abs:.4g} "
                               f"{UNITS[worst]} at t = {s.t_max_s:.6f} s "
                               f"({s.max_abs / self.warn[worst]:.3g} x warn threshold)"
                               + _window_text(windows.get(worst)))
            if not_compared:
                summary.message += f"; not compared: {', '.join(not_compared)}"
        summary.values = [
            KeyValue(key="worst_channel", value=worst or ""),
            *(KeyValue(key=k, value=v) for k, v in
              _window_values(windows.get(worst) if worst else None, "worst_")),
            KeyValue(key="not_compared", value=",".join(not_compared)),
            KeyValue(key="deviation_rows", value=str(self.deviations_published)),
            KeyValue(key="pending_rows", value=str(self.core.pending())),
            KeyValue(key="model_messages", value=str(self.received["model"])),
            KeyValue(key="measured_messages", value=str(self.received["measured"])),
            KeyValue(key="rejected_messages", value=str(sum(self.rejected.values()))),
        ]
        arr.status.insert(0, summary)
        return arr


def _num(x: float) -> str:
    return "nan" if not math.isfinite(x) else repr(float(x))


def _window_values(w, prefix: str = "") -> list:
    """(key, value) pairs of a window (delta_twin.twin.deviations.Window; None: 'nan' and '')."""
    nan = math.nan
    return [(prefix + k, v) for k, v in (
        ("window_start_s", _num(w.t_start_s if w else nan)),
        ("window_end_s", _num(w.t_end_s if w else nan)),
        ("window_level", _num(w.level if w else nan)),
        ("window_basis", w.basis if w else ""))]


def _window_text(w) -> str:
    if w is None:
        return ""
    what = "warn threshold" if w.basis == WARN_THRESHOLD else "half its max"
    return (f"; |e| >= {what} {w.level:.4g} {UNITS[w.channel]} from t = {w.t_start_s:.6f} "
            f"to {w.t_end_s:.6f} s")


def main(args=None) -> int:
    return run_node(MonitorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
