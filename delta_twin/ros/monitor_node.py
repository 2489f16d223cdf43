"""``monitor`` node: the residuals of a measurement against the twin, live (core: delta_twin.twin.monitor).

A thin node over :class:`delta_twin.twin.monitor.ResidualMonitor`, which computes every channel's
residual with the same engine as ``delta-twin compare`` (delta_twin.twin.residuals): the live
and the offline twin give the same numbers on the same data.

Subscribes two streams of the same four topics, the twin's under ``twin_prefix`` (default '')
and the measurement's under ``measured_prefix`` (default '/measured'): ``/joint_states``
(position = motor angles q_a, q_b, q_c [rad]; effort = driving torques TA, TB, TC [N m], required),
``/delta/ee_position``, ``/delta/ee_velocity``, ``/delta/ee_acceleration`` (r_P [m], v_P [m/s],
a_P [m/s^2], vectors in `base`). Samples are paired per channel on equal ``header.stamp`` (within
``stamp_tolerance_s``, default 1e-6 s); residual = measured - model. It also subscribes the
command, ``/delta/joint_reference`` (latched) under the measured prefix and under the twin's: the
measured one when it came, else the twin's, labels the windows with the motion phase and sets
t = 0 of the engine (its header stamp, as compare's); without a command windows have no phase.

``/delta/deviation`` (std_msgs/Float64MultiArray), one message per twin stamp once every channel
is paired (or once it lies ``match_window_s`` of sim time behind the newest pair, or when input
stops for ``quiet_flush_s``, a second by default, QUIET_FLUSH_S; unpaired channels are then NaN; a channel
that comes after its row was so published starts a row of its own). Layout::

    layout.dim[0].label  = "q_a,q_b,q_c,r_P.x,r_P.y,r_P.z,v_P.x,v_P.y,v_P.z,a_P.x,a_P.y,a_P.z,TA,TB,TC"
    layout.dim[0].size   = 15,  layout.dim[0].stride = 15
    layout.data_offset   = 1
    data = [t, e_q_a, e_q_b, e_q_c, e_r_P.x, ..., e_a_P.z, e_TA, e_TB, e_TC]

i.e. data[0] (the element the layout's data_offset skips) is the twin's stamp [s of sim time],
then the residuals in SI in the labelled order (``delta_twin.twin.monitor.COLUMNS``).

``/diagnostics`` (diagnostic_msgs/DiagnosticArray) every 1 / ``diagnostics_rate_hz`` wall-clock
seconds, over the last ``window_history`` pairs of each channel. The engine runs in a thread of
its own whenever new pairs came (over 10 min at 1 kHz it takes seconds); each message carries its
latest result, so it may lag the newest samples by one computation:

* one status per channel, ``delta_twin/monitor/<channel>``; its level from the ratio RMS / noise
  floor: OK below ``warn_thresholds`` (default 1.25, the ratio noise alone stays under, as
  diagnose's stop rule; with n samples at least 1 + 4 / sqrt(n)), ERROR from ``error_thresholds``
  (default 3), WARN between, STALE while not compared (fewer than 6 pairs); an RMS below 1e-9 of
  the measured values' RMS is OK (rounding between noise-free runs). Both parameters are
  ratios, one number for every channel or one per channel in the order q_a, q_b, q_c, r_P, v_P,
  a_P, TA, TB, TC (they were absolute max |e| thresholds before the engine). Values: ``rms``,
  ``max_abs``, ``t_max_s`` (when |e| is largest), ``noise_floor`` (in the channel's unit), ``ratio``
  (RMS / noise floor), ``samples``, ``unit``, ``warn_ratio``, ``error_ratio``; for r_P, v_P, a_P
  ``rms_x``.. and ``noise_floor_x``..; ``windows`` (their count) and per window k = 1.. (in time
  order) ``window_k_start_s``, ``window_k_end_s``, ``window_k_peak_t_s``, ``window_k_phase``;
* a summary ``delta_twin/monitor`` at the worst level, whose message names the worst channel (the
  highest level, then the largest ratio relative to its warning ratio), its RMS, ratio and
  maximum, and its worst window (the largest excess power over the noise) with the motion phase
  there, and lists what could not be compared. Values: ``worst_channel``, ``worst_ratio``,
  ``worst_window_start_s``, ``worst_window_end_s``, ``worst_window_phase`` ('nan' / '' while
  there is none), ``not_compared``, ``command_topic`` (where the command came from, '' if none),
  ``t0_ns`` (the engine's t = 0: the command's stamp), ``deviation_rows``, ``pending_rows``,
  ``model_messages``, ``measured_messages``, ``rejected_messages``.

Times in /diagnostics are sim time [s] (the samples' stamps), as /delta/deviation's; compare's
report gives the same windows from t0 (``t0_ns``). Windows and noise floor follow the engine's
rules (delta_twin.twin.residuals: local excess power over the noise in 20 ms windows).

In the live twin loop (a ``player`` playing a measurement under /measured, a ``plant`` driven
by the played reference) the twin's samples come only once the plant has simulated the whole
command, after the measured ones: ``match_window_s`` must then cover the bag's duration, so that
the measured samples wait for their twin (tests/ros/test_live_twin.py).

``/measured/delta/robot_markers`` (visualization_msgs/MarkerArray, frame ``base``, where
visualization_msgs is installed): the measured robot in 3D (core.drawing, from the measured motor
angles; the measured P as a sphere where measured) every 1 / ``markers_rate_hz`` of sim time, with
the deviation at P (measured - twin) as an arrow from the twin's P magnified ``deviation_scale`` x,
green / yellow / red by |e| over r_P's noise floor against the r_P warn / error ratios (grey
before there is a noise floor). Drawn when a deviation row goes out, from the samples of its stamp.

Diagnosis on the wire (``diagnose``, default true): when a motion ends (the deviation row at the
command's last stamp has gone out, once per command received), the monitor diagnoses what it saw
of it (delta_twin.twin.live: the measured samples of the command's span against the model of
``config_files`` plus the overlays the plant reports it runs (``diagnose_with_plant_overlays``: after
the plant took a fitted effect, the next motion is diagnosed against the twin that has it), the
candidates ``diagnosis_candidates`` or the whole library, at most
``diagnosis_max_effects``) in a process of its own, so pairing and publishing never wait on it,
and publishes the result: on /diagnostics a status ``delta_twin/diagnosis`` (level OK for
nominal, WARN for explained, ERROR for unexplained; values ``verdict``, ``selected``, per selected
effect and parameter ``<effect>.<parameter>`` and ``<effect>.<parameter>.std``, ``residual_rms_before.
<channel>``, ``residual_rms_after.<channel>``, ``correlations`` (what an unexplained residual
correlates with), ``overlay`` (the YAML a plant takes: its ``auto_apply``), ``diagnosis_id``,
``motion_t0_ns``, ``wall_time_s``), and the same JSON as diagnosis.json on ``/delta/diagnosis``
(std_msgs/String, latched).

Every topic name is relative (``contract.relative``): under ``-r __ns:=/cell1`` the monitor
compares /cell1's twin and measurement.

Malformed input (joint names without motor_a/b/c, missing effort, arrays of the wrong length, a
bad command) is logged as an error naming the topic and field (once per topic and kind, then
counted in the diagnostics); the node keeps running.
"""
from __future__ import annotations

import math
import multiprocessing
import threading
import time

import numpy as np

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped, Vector3Stamped
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String
from trajectory_msgs.msg import JointTrajectory

from delta_twin.core import contract
from delta_twin.core.contract import CHANNELS, CHANNEL_TOPICS, UNITS
from delta_twin.ros.common import LATCHED_QOS, STREAM_QOS, SUBSCRIBE_QOS, Worker, declare, run_node
from delta_twin.core.drawing import (DEFAULT_DEVIATION_SCALE, DEFAULT_MARKER_RATE_HZ, MEASURED_COLOR, RobotPose,
                                     deviation_marker, robot_markers)
from delta_twin.core.drawing import SPHERE, stamp_dict
from delta_twin.core.kinematics import DeltaKinematics
from delta_twin.io.config import load_config
from delta_twin.io.files import json_text
from delta_twin.ros.msgconv import (MessageError, joint_state_fields, marker_array, stamp_ns, trajectory_to_command,
                                    vector_of, visualization_msgs_available)
from delta_twin.twin.live import diagnose_motion, motion_measurement
from delta_twin.twin.monitor import (COLUMNS, DEFAULT_ERROR_RATIO, DEFAULT_TOLERANCE_S, DEFAULT_WARN_RATIO,
                                     LEVEL_NAMES, NS, STALE, ResidualMonitor, assess, ratio_thresholds,
                                     values_from_sample)
from delta_twin.twin.residuals import worst_window

#: CHOSEN: a second without input means the input stopped (rows still incomplete are then published); the default
#: of ``quiet_flush_s``: a publisher stalled longer mid-burst on a loaded machine splits its rows (CI, 2026-12-24)
QUIET_FLUSH_S = 1.0
DEVIATION_TOPIC = contract.relative(contract.DEVIATION)
DIAGNOSTICS_TOPIC = contract.relative(contract.DIAGNOSTICS)
DIAGNOSIS_TOPIC = contract.relative(contract.DIAGNOSIS)
#: a diagnosis' level on /diagnostics by verdict
VERDICT_LEVELS = {"nominal": 0, "explained": 1, "unexplained": 2}
LAYOUT_LABEL = ",".join(COLUMNS)
DEFAULT_WARN = [DEFAULT_WARN_RATIO] * len(CHANNELS)
DEFAULT_ERROR = [DEFAULT_ERROR_RATIO] * len(CHANNELS)
# the four input topics and the message type of each
INPUTS = {
    contract.JOINT_STATES: JointState,
    contract.EE_POSITION: PointStamped,
    contract.EE_VELOCITY: Vector3Stamped,
    contract.EE_ACCELERATION: Vector3Stamped,
}
_VECTOR_KEY = {contract.EE_POSITION: "p", contract.EE_VELOCITY: "v", contract.EE_ACCELERATION: "a"}


def deviation_message(row) -> Float64MultiArray:
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=LAYOUT_LABEL, size=len(COLUMNS), stride=len(COLUMNS))]
    msg.layout.data_offset = 1
    msg.data = [float(row.t)] + [float(v) for v in row.values]
    return msg


class MonitorNode(Node):
    """Pairs twin and measured samples, publishes their residuals and the engine's diagnostics."""

    def __init__(self, node_name: str = "monitor", **kwargs):
        super().__init__(node_name, **kwargs)
        twin = declare(self, "twin_prefix", "", "prefix of the twin's topics")
        measured = declare(self, "measured_prefix", "/measured", "prefix of the measurement's topics")
        tol = declare(self, "stamp_tolerance_s", DEFAULT_TOLERANCE_S, "stamps closer than this are "
                      "the same sample [s]", minimum=1e-9)
        window = declare(self, "match_window_s", 0.5, "a deviation row still missing channels is "
                         "published (with NaN) once this much sim time behind the newest pair [s]",
                         minimum=0.0)
        self.quiet_flush_s = declare(self, "quiet_flush_s", QUIET_FLUSH_S, "rows still missing channels are "
                                     "published (with NaN) after this long without input [s of wall clock]",
                                     minimum=0.0)
        order = ", ".join(CHANNELS)
        warn = declare(self, "warn_thresholds", DEFAULT_WARN, "RMS / noise floor from which a channel is "
                       f"WARN: one for all or one per channel ({order})", array_of=float)
        error = declare(self, "error_thresholds", DEFAULT_ERROR, "RMS / noise floor from which a channel "
                        f"is ERROR: one for all or one per channel ({order})", array_of=float)
        rate = declare(self, "diagnostics_rate_hz", 1.0, "diagnostics per wall-clock second [Hz]",
                       minimum=1e-3, maximum=1000.0)
        self.hardware_id = declare(self, "hardware_id", "delta_twin", "hardware_id of the diagnostics")
        history = declare(self, "window_history", 600_000, "pairs kept per channel for its residual, "
                          "noise floor and windows (600000 = 10 min at 1 kHz)", minimum=1)
        self.markers_rate_hz = declare(self, "markers_rate_hz", DEFAULT_MARKER_RATE_HZ, "measured robot "
                                       "markers per second of sim time [Hz]; 0 = none", minimum=0.0)
        self.deviation_scale = declare(self, "deviation_scale", DEFAULT_DEVIATION_SCALE, "the deviation "
                                       "arrow at P drawn this many times its size", minimum=0.0)
        self.diagnose = declare(self, "diagnose", True, "diagnose each motion when it ends")
        self.config_files = declare(self, "config_files", [], "the twin's model (overlays on the "
                                    "built-in robot) the diagnosis starts from", array_of=str)
        self.with_plant_overlays = declare(self, "diagnose_with_plant_overlays", True, "diagnose against "
                                           "config_files plus the overlays the plant reports it runs (its "
                                           "/diagnostics status delta_twin/plant, value overlay_files)")
        self.candidates = declare(self, "diagnosis_candidates", [], "effects the diagnosis tries "
                                  "([] = the whole library)", array_of=str)
        self.max_effects = declare(self, "diagnosis_max_effects", 3, "effects a diagnosis may select",
                                   minimum=1)
        self.warn = ratio_thresholds(warn, "warn_thresholds")
        self.error = ratio_thresholds(error, "error_thresholds")
        low = [c for c in CHANNELS if self.error[c] < self.warn[c]]
        if low:
            raise ValueError(f"error_thresholds below warn_thresholds for {', '.join(low)}")

        self.core = ResidualMonitor(tolerance_s=tol, window_s=window, history=history)
        self.tolerance_ns = self.core.tolerance_ns
        self.dev_pub = self.create_publisher(Float64MultiArray, DEVIATION_TOPIC, STREAM_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        self.diagnosis_pub = self.create_publisher(String, DIAGNOSIS_TOPIC, LATCHED_QOS)
        self.plant_overlays: list[str] = []     # what the plant last said it runs on top of its config
        if self.with_plant_overlays:
            self.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_plant_status, 10)
        self.topics = {"model": {}, "measured": {}}
        for side, prefix in (("model", twin), ("measured", measured)):
            for topic, msgtype in INPUTS.items():
                name = contract.relative(prefix + topic)
                self.topics[side][topic] = self.resolve_topic_name(name)
                self.create_subscription(msgtype, name, self._callback(side, topic, self.topics[side][topic]),
                                         SUBSCRIBE_QOS)
        # the command: the measured one first (the robot's), else the twin's
        self.command_topics = list(dict.fromkeys([
            self.resolve_topic_name(contract.relative(measured + contract.JOINT_REFERENCE)),
            self.resolve_topic_name(contract.relative(twin + contract.JOINT_REFERENCE))]))
        self.command_topic = ""
        for name in self.command_topics:
            self.create_subscription(JointTrajectory, name, self._command_callback(name), LATCHED_QOS)
        # the measured robot in 3D, with the deviation at P
        self.marker_pub = None
        if self.markers_rate_hz > 0:
            if visualization_msgs_available():
                from visualization_msgs.msg import MarkerArray
                self.marker_pub = self.create_publisher(
                    MarkerArray, contract.relative(measured + contract.ROBOT_MARKERS), STREAM_QOS)
            else:
                self.get_logger().warning("visualization_msgs is not installed (PyPI: ros-visualization-msgs): "
                                          "no robot markers published")
        self.robot = load_config(self.config_files).robot
        self._kin = DeltaKinematics(self.robot)
        self._seen = {"model": {}, "measured": {}}      # key -> {"q": .., "p": ..} of recent stamps
        self._next_marker_ns = None
        self.markers_published = 0
        # the diagnosis of each motion, in a process of its own
        self.motions = 0                    # commands received
        self._judged_motion = 0             # the last motion whose diagnosis was started
        self.diagnoses_published = 0
        self.last_diagnosis: dict | None = None
        self._diag_lock = threading.Lock()
        self._pool = None
        self.received = {"model": 0, "measured": 0}
        self.rejected: dict[str, int] = {}
        self._reported: set = set()
        self.deviations_published = 0
        self.diagnostics_published = 0
        self._last_input_s = time.monotonic()
        # a callback in flight when the node is destroyed (removed from a running executor) must
        # not publish on destroyed publishers: callbacks hold this lock, destroy_node waits for it
        self._callback_lock = threading.Lock()
        self._closing = False
        # the engine runs in a thread of its own: over a long history it takes seconds, while the
        # samples keep coming; the diagnostics give its latest result
        self._engine = Worker("monitor-engine", lambda _job, _stop: self.core.residuals(), self.get_logger())
        self._steady = RosClock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0 / rate, self._on_timer, clock=self._steady)
        self.get_logger().info(f"comparing {measured or '/'}* (measurement) with {twin or '/'}* (twin); "
                               f"command from {' or '.join(self.command_topics)}")

    # -- input ------------------------------------------------------------------------------
    def _callback(self, side: str, topic: str, name: str):
        if topic == contract.JOINT_STATES:
            def parse(msg):
                _t, fields = joint_state_fields(msg, where=f"{name}: JointState")
                return values_from_sample(q=fields["position"], tau=fields["effort"])
        else:
            key = _VECTOR_KEY[topic]

            def parse(msg):
                return values_from_sample(**{key: vector_of(msg)[1]})

        def callback(msg):
            try:
                values = parse(msg)
            except MessageError as exc:
                self._reject(name, str(exc))
                return
            with self._callback_lock:
                if self._closing:
                    return
                self.received[side] += 1
                self._last_input_s = time.monotonic()
                t_ns = stamp_ns(msg.header.stamp)
                if self.marker_pub is not None:
                    self._remember(side, t_ns, values)
                for row in self.core.add(side, t_ns, values):
                    self._publish_row(row)
        return callback

    def _command_callback(self, name: str):
        def callback(msg):
            try:
                command = trajectory_to_command(msg)
            except (MessageError, ValueError) as exc:
                self._reject(name, str(exc))
                return
            rank = self.command_topics.index(name)
            if self.command_topic and self.command_topics.index(self.command_topic) < rank:
                return                          # a measured command beats the twin's
            self.command_topic = name
            self.core.set_command(command, stamp_ns(msg.header.stamp))
            self.motions += 1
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
        if self.marker_pub is not None:
            self._draw(row.t_ns)
        self._motion_end(row.t_ns)

    # -- the measured robot in 3D ------------------------------------------------------------
    def _remember(self, side: str, t_ns: int, values: dict) -> None:
        """Keep the motor angles and P of recent stamps (what the markers of a row's stamp need)."""
        seen = self._seen[side].setdefault(t_ns // self.tolerance_ns, {})
        for key, name in (("q", ("q_a", "q_b", "q_c")), ("p", ("r_P",))):
            if all(n in values and values[n] is not None for n in name):
                x = np.concatenate([np.ravel(values[n]) for n in name]).astype(float)
                if np.all(np.isfinite(x)):
                    seen[key] = x

    def _draw(self, t_ns: int) -> None:
        """The measured robot at stamp t_ns, once per 1 / markers_rate_hz of sim time."""
        key = t_ns // self.tolerance_ns
        if self._next_marker_ns is not None and t_ns < self._next_marker_ns:
            self._forget(key)
            return
        measured = self._seen["measured"].get(key) or self._seen["measured"].get(key - 1) or {}
        model = self._seen["model"].get(key) or self._seen["model"].get(key - 1) or {}
        if "q" not in measured:
            return
        period_ns = int(round(1e9 / self.markers_rate_hz))
        self._next_marker_ns = (t_ns if self._next_marker_ns is None else self._next_marker_ns) + period_ns
        while self._next_marker_ns <= t_ns:
            self._next_marker_ns += period_ns
        try:
            pose = RobotPose.rigid(self.robot, measured["q"], kin=self._kin)
        except Exception:  # noqa: BLE001 - motor angles with no assembly: nothing to draw
            return
        markers = robot_markers(pose, t_ns, ns="measured", color=MEASURED_COLOR, deformation_scale=1.0)
        if "p" in measured:
            tool = dict(next(mk for mk in markers if mk["ns"] == "measured/tool"))
            tool.update(ns="measured/tool_measured", type=SPHERE, header={"stamp": stamp_dict(t_ns),
                                                                          "frame_id": contract.FRAME})
            tool["pose"] = {"position": {"x": float(measured["p"][0]), "y": float(measured["p"][1]),
                                         "z": float(measured["p"][2])},
                            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
            markers.append(tool)
            if "p" in model:
                res, _fresh = self.core.latest()
                c = res.get("r_P")
                floor = (math.sqrt(sum(v * v for v in c.axis_noise_floor.values())) if c is not None else None)
                markers.append(deviation_marker(model["p"], measured["p"], t_ns, floor, scale=self.deviation_scale,
                                                warn=self.warn["r_P"], error=self.error["r_P"],
                                                ns="measured/deviation"))
        self.marker_pub.publish(marker_array(markers))
        self.markers_published += 1
        self._forget(key)

    def _forget(self, key: int) -> None:
        for side in self._seen.values():
            for k in [k for k in side if k <= key - 2]:
                del side[k]

    # -- the diagnosis of a motion -------------------------------------------------------------
    def _on_plant_status(self, msg: DiagnosticArray) -> None:
        """The overlays the plant runs (learning live: a fitted effect it took), for the next diagnosis."""
        for st in msg.status:
            if st.name == contract.PLANT_STATUS:
                value = next((kv.value for kv in st.values if kv.key == "overlay_files"), "")
                self.plant_overlays = [f for f in value.split(",") if f]

    def diagnosis_config_files(self) -> list[str]:
        """The model a motion is diagnosed against: config_files, then the plant's overlays (if followed)."""
        extra = self.plant_overlays if self.with_plant_overlays else []
        return list(self.config_files) + [f for f in extra if f not in self.config_files]

    def _motion_end(self, t_ns: int) -> None:
        """Start the diagnosis once the row at the command's last stamp went out (once per command)."""
        command, t0 = self.core.command, self.core.command_t0_ns
        if (not self.diagnose or command is None or self.motions == self._judged_motion
                or t_ns < t0 + int(round(float(command.t[-1]) * 1e9)) - self.tolerance_ns):
            return
        self._judged_motion = self.motions
        source = "joint_reference" if self.command_topic == self.command_topics[0] else "motor_angles"
        try:
            measurement = motion_measurement(self.core.measured_samples(), command, t0,
                                             command_source=source, source=f"live {self.command_topic}")
        except Exception as exc:  # noqa: BLE001 - nothing to diagnose: said, the node lives on
            self.get_logger().error(f"diagnosis of the motion at t0 = {t0} ns not started: {exc}")
            return
        if self._pool is None:
            # spawn, not fork: this process runs DDS threads
            self._pool = multiprocessing.get_context("spawn").Pool(1)
        ident = f"{t0}-{self.motions}"
        self.get_logger().info(f"motion ended (command at t0 = {t0} ns): diagnosing it in the background")
        self._pool.apply_async(
            diagnose_motion, (measurement, self.diagnosis_config_files(), list(self.candidates) or None,
                              int(self.max_effects)),
            callback=lambda result: self._diagnosed(result, ident, t0),
            error_callback=lambda exc: self.get_logger().error(
                f"diagnosis {ident} failed: {type(exc).__name__}: {exc}"))

    def _diagnosed(self, result: dict, ident: str, t0: int) -> None:
        with self._callback_lock:
            if self._closing:
                return
            self.last_diagnosis = result
            self.diagnosis_pub.publish(String(data=json_text(result["json"])))
            arr = DiagnosticArray(status=[self.diagnosis_status(result, ident, t0)])
            arr.header.stamp = self.get_clock().now().to_msg()
            self.diag_pub.publish(arr)
            self.diagnoses_published += 1
            self.get_logger().info(f"diagnosis {ident}: {result['summary']}")

    def diagnosis_status(self, result: dict, ident: str, t0: int) -> DiagnosticStatus:
        """Status ``delta_twin/diagnosis`` of a diagnose_motion result (module docstring)."""
        doc = result["json"]
        st = DiagnosticStatus(name=contract.DIAGNOSIS_STATUS, hardware_id=self.hardware_id)
        st.level = bytes([VERDICT_LEVELS.get(result["verdict"], 2)])
        selected = doc["selected"]
        st.message = (f"{result['verdict']}: " + (", ".join(
            f"{e} (" + ", ".join(f"{p} = {v:.4g} +- {result['selected_uncertainty'].get(e, {}).get(p, math.nan):.2g}"
                                 for p, v in result["selected_parameters"][e].items()
                                 if p in result["selected_uncertainty"].get(e, {})) + ")"
            for e in selected) or "no effect selected"))
        if result["verdict"] == "unexplained" and result.get("correlations"):
            st.message += f"; the residual correlates with: {result['correlations']}"
        values = [("verdict", result["verdict"]), ("selected", ",".join(selected))]
        for e in selected:
            for p, v in result["selected_parameters"][e].items():
                values.append((f"{e}.{p}", repr(v) if isinstance(v, float) else str(v)))
            for p, sd in result["selected_uncertainty"].get(e, {}).items():
                values.append((f"{e}.{p}.std", _num(sd)))
        for key in ("residual_rms_before", "residual_rms_final"):
            for ch, v in doc[key].items():
                values.append((f"{key.replace('_final', '_after')}.{ch}", _num(v) if v is not None else "nan"))
        values += [("correlations", str(result.get("correlations", ""))), ("overlay", result["overlay"]),
                   ("diagnosis_id", ident), ("motion_t0_ns", str(t0)),
                   ("wall_time_s", _num(result["wall_time_s"]))]
        st.values = [KeyValue(key=k, value=v) for k, v in values]
        return st

    # -- periodic ---------------------------------------------------------------------------
    def _on_timer(self) -> None:
        with self._callback_lock:
            if self._closing:
                return
            # input stopped: publish the rows still missing channels (NaN there). "Stopped" is a
            # second of silence, not one timer period: a loaded machine delivers a burst with pauses,
            # and a row flushed early would come again, complete, when its last channel arrives
            quiet = time.monotonic() - self._last_input_s >= self.quiet_flush_s
            for row in self.core.flush(everything=quiet):
                self._publish_row(row)
            res, fresh = self.core.latest()
            if not fresh and self._engine.idle():
                self._engine.submit(None)
            self.diag_pub.publish(self.diagnostics(res))
            self.diagnostics_published += 1

    def diagnostics(self, res: dict | None = None) -> DiagnosticArray:
        """The DiagnosticArray of the engine's latest residuals res (default: computed now if not fresh)."""
        res = self.core.residuals() if res is None else res
        levels, worst, overall = assess(res, self.warn, self.error)
        origin = self.core.result_origin_ns
        t0 = 0.0 if origin is None else origin / NS

        def sim(t: float) -> float:
            return t0 + t                          # engine time (from the command) -> sim time
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        not_compared = []
        for name in CHANNELS:
            c = res.get(name)
            unit = UNITS[name]
            st = DiagnosticStatus(name=f"delta_twin/monitor/{name}", hardware_id=self.hardware_id)
            st.level = bytes([levels[name]])
            values = [("samples", str(0 if c is None else len(c.t))), ("unit", unit),
                      ("warn_ratio", _num(self.warn[name])), ("error_ratio", _num(self.error[name]))]
            if c is None:
                topic = CHANNEL_TOPICS[name]
                not_compared.append(name)
                st.message = (f"not compared: no samples on equal stamps on {self.topics['model'][topic]} "
                              f"and {self.topics['measured'][topic]}")
            else:
                few = ", too few for a noise floor" if levels[name] == STALE else ""
                st.message = (f"{LEVEL_NAMES[levels[name]]}: RMS {c.rms:.4g} {unit} = {c.ratio:.3g} x noise "
                              f"floor {c.noise_floor:.4g} {unit}, max |e| = {c.max:.4g} {unit} at "
                              f"t = {sim(c.t_max):.6f} s over {len(c.t)} samples{few}; windows: "
                              + ("; ".join(_window_text(w, sim) for w in c.windows) or "none"))
                values += [("rms", _num(c.rms)), ("max_abs", _num(c.max)), ("t_max_s", _num(sim(c.t_max))),
                           ("noise_floor", _num(c.noise_floor)), ("ratio", _num(c.ratio))]
                for ax, s in c.axis_stats().items():
                    values += [(f"rms_{ax}", _num(s["rms"])), (f"noise_floor_{ax}", _num(s["noise_floor"]))]
                values.append(("windows", str(len(c.windows))))
                for k, w in enumerate(c.windows, start=1):
                    values += [(f"window_{k}_start_s", _num(sim(w.t_start))), (f"window_{k}_end_s", _num(sim(w.t_end))),
                               (f"window_{k}_peak_t_s", _num(sim(w.t_peak))), (f"window_{k}_phase", w.phase)]
            st.values = [KeyValue(key=k, value=v) for k, v in values]
            arr.status.append(st)
        summary = DiagnosticStatus(name="delta_twin/monitor", hardware_id=self.hardware_id)
        summary.level = bytes([overall])
        w = worst_window(res[worst].windows) if worst else None
        if worst is None:
            summary.message = "no channel compared on enough samples yet"
        else:
            c = res[worst]
            u = UNITS[worst]
            summary.message = (f"{LEVEL_NAMES[overall]}: worst channel {worst}, RMS {c.rms:.4g} {u} = "
                               f"{c.ratio:.3g} x noise floor {c.noise_floor:.4g} {u}, max |e| = {c.max:.4g} {u} "
                               f"at t = {sim(c.t_max):.6f} s; "
                               + (f"worst window {_window_text(w, sim)}" if w else "no window stands out"))
        if not_compared:
            summary.message += f"; not compared: {', '.join(not_compared)}"
        nan = math.nan
        summary.values = [KeyValue(key=k, value=v) for k, v in (
            ("worst_channel", worst or ""),
            ("worst_ratio", _num(res[worst].ratio if worst else nan)),
            ("worst_window_start_s", _num(sim(w.t_start) if w else nan)),
            ("worst_window_end_s", _num(sim(w.t_end) if w else nan)),
            ("worst_window_phase", w.phase if w else ""),
            ("not_compared", ",".join(not_compared)),
            ("command_topic", self.command_topic),
            ("t0_ns", "" if origin is None else str(origin)),
            ("deviation_rows", str(self.deviations_published)),
            ("pending_rows", str(self.core.pending())),
            ("model_messages", str(self.received["model"])),
            ("measured_messages", str(self.received["measured"])),
            ("rejected_messages", str(sum(self.rejected.values()))),
        )]
        arr.status.insert(0, summary)
        return arr

    def destroy_node(self):
        with self._callback_lock:
            self._closing = True
        self._engine.stop()
        if self._pool is not None:         # a diagnosis still running is not waited for
            self._pool.terminate()
            self._pool.join()
        return super().destroy_node()


def _num(x: float) -> str:
    """A number as a diagnostics value: repr (exact), 'nan', 'inf'."""
    return "nan" if math.isnan(x) else repr(float(x))


def _window_text(w, sim) -> str:
    """'0.036000 to 0.165000 s (acceleration peak (joint A))', in sim time."""
    phase = f" ({w.phase})" if w.phase else ""
    return f"{sim(w.t_start):.6f} to {sim(w.t_end):.6f} s{phase}"


def main(args=None) -> int:
    return run_node(MonitorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
