"""``plant`` node: the core plant (delta_twin.plant.loop.Plant) driven by a ROS command.

Subscribes ``/delta/joint_reference`` (trajectory_msgs/JointTrajectory, latched QoS; parameter
``reference_topic``). For each command received it runs the plant over the command in a
background thread and publishes each tick as soon as the plant has computed it (``Plant.stream``:
the kinematic analysis in chunks of 64 samples, the linearised flexible path in chunks of 20-40 ms of
motion, the integrator step by step), computed ahead while the ticks before are paced out: by the
node's plant process (``plant.ahead.PlantProcess``; parameter ``compute_in_process``, default true) or
a thread (``common.computed_ahead``), in sim time, the stamps being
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

- ``/delta/robot_markers`` (visualization_msgs/MarkerArray, frame ``base``): the twin's robot in 3D
  (delta_twin.core.drawing: cranks, rods through the plant's bodies, flexible rods bent and
  clearance offsets magnified ``deformation_scale`` x, platform, payload, P) every
  1 / ``markers_rate_hz`` of sim time (0: none); only where visualization_msgs is installed.

Every topic name is relative (``contract.relative``): without a namespace they are the absolute
names above; ``--ros-args -r __ns:=/cell1`` puts a twin's topics under /cell1 (a twin per robot).

Parameters: ``config_files`` (scenario/overlay YAMLs on the built-in robot), ``publish_rate_hz``
(ticks per wall-clock second; 0 = as fast as the subscribers acknowledge), ``real_time_factor``
(paces the ticks in sim time: stamp t goes out (t - t_first) / factor wall-clock seconds after
the command arrived; 0 = as fast as possible, publish_rate_hz then applies), ``topic_prefix``,
``publish_clock``, ``wait_for_subscribers`` (before publishing, wait until that many subscribers
on /joint_states matched, plus ``settle_s``; give up after ``wait_timeout_s``).

Following measured angles (no recorded command): ``angles_topic`` (default '': off; e.g.
``/measured/joint_states``) makes the twin take each measured motor-angle sample as its command as it
arrives (delta_twin.twin.follow: rates and accelerations from a local fit from 40 ms before to 10 ms
after each sample, so the twin runs 10 ms behind), solved at once by the kinematic analysis (a rigid model) and
published on the measured sample's own stamp (not drawn: markers there slowed the following, issue 11);
what arrived is solved together, at most every ``follow_batch_s`` (5 ms). A motion ends after
``follow_quiet_s`` without a sample (its last 10 ms are then solved), or where the stamps jump back (a replay starts over).

Learning live, from the next motion on (a run already going keeps its model):

- ``overlay_files`` (string array, settable at run time: ``ros2 param set /plant overlay_files
  "['fit.yaml']"`` or the parameter services): overlays applied after ``config_files``; a set that
  does not load is refused with the loader's message (the running model is kept);
- ``auto_apply`` (bool, settable): take the diagnosis published on /diagnostics (status
  ``delta_twin/diagnosis``, its ``overlay`` value) when its verdict is "explained": the overlay is
  written to a file of the node's own and appended to ``overlay_files``.

Pacing by the robot's clock: ``pace_clock_topic`` (e.g. ``/measured/clock``, a player's or a robot's
rosgraph_msgs/Clock) puts out the tick for stamp t once that clock has reached t (as soon as it is computed
after that), in place of ``real_time_factor``'s wall-clock schedule from the command's arrival: the twin then
keeps to the measurement's own time, whatever the command's delivery took (a 221-point JointTrajectory came
~30 ms after the first measured samples it was recorded beside) or however the two clocks drift. Where that
clock stays still for ``pace_clock_quiet_s`` (0.2 s: the recording ended, the robot stopped) the rest of the run
goes out as computed, with a warning.

Pacing: each tick's lag (its publication minus its due wall-clock time) is kept for the last
run (``tick_lags_s``, ``first_sample_lag_s``: from the command's arrival to the first tick) and
reported on /diagnostics (``max_tick_lag_s``, ``first_sample_lag_s``).

A malformed JointTrajectory (wrong joint names, missing positions, non-increasing times) or a
failed simulation is logged as an error naming the field or the cause, and counted on
``/diagnostics`` (status ``delta_twin/plant``); the node keeps running.
"""
from __future__ import annotations

import os
import tempfile
import threading
import time
from pathlib import Path

import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped, Vector3Stamped
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from delta_twin.io.config import load_config
from delta_twin.core.errors import DeltaTwinError
from delta_twin.plant.ahead import PlantProcess, flag_drawn
from delta_twin.plant.loop import Plant
from delta_twin.twin.follow import FOLLOW_BATCH_S, AngleFollower
from delta_twin.core import contract
from delta_twin.core.drawing import DEFAULT_DEFORMATION_SCALE, DEFAULT_MARKER_RATE_HZ, RobotPose, robot_markers
from delta_twin.core.kinematics import DeltaKinematics
from delta_twin.ros.common import (CLOCK_QOS, LATCHED_QOS, STREAM_QOS, TickPublisher, Worker, computed_ahead, declare,
                                  run_node, short_thread_switches, wait_for_readers)
from delta_twin.ros.msgconv import (BASE_FRAME, MessageError, joint_state, joint_state_fields, marker_array,
                                    point_stamped, stamp_ns,
                                    time_msg_ns, to_ns, trajectory_to_command, vector3_stamped,
                                    visualization_msgs_available)

REFERENCE_TOPIC = contract.relative(contract.JOINT_REFERENCE)
#: CHOSEN: how long the node waits at its start for its plant process (imports: ~0.5-1.5 s here) [s]; a
#: command before then is computed in a thread (slower beside the publishing thread)
PROCESS_START_S = 20.0
#: CHOSEN: with ``pace_clock_topic``, how long that clock may stay still before the ticks go out without it [s]
#: (wall clock): ten times a 50 Hz clock's period, well beyond a player's or a robot's jitter
PACE_CLOCK_QUIET_S = 0.2
#: the pace clock's last values kept (clock, arrival): a few seconds at 1 kHz, more than a run is behind
PACE_CLOCK_KEPT = 4096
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
        self.overlay_files = declare(self, "overlay_files", [], "overlays applied after config_files, "
                                     "settable at run time (from the next motion on)", array_of=str,
                                     read_only=False)
        self.auto_apply = declare(self, "auto_apply", False, "apply the diagnosis on /diagnostics "
                                  "(delta_twin/diagnosis) when its verdict is 'explained'", read_only=False)
        self.publish_rate_hz = declare(self, "publish_rate_hz", 0.0, "ticks per wall-clock second "
                                       "[Hz]; 0 = as fast as the subscribers acknowledge", minimum=0.0)
        self.real_time_factor = declare(self, "real_time_factor", 0.0, "sim time per wall-clock time of "
                                        "the published ticks (1 = real time); 0 = as fast as possible",
                                        minimum=0.0)
        if self.real_time_factor > 0:       # ticks paced while other threads compute and receive (following
            short_thread_switches()         # measured angles, without pacing, was slower with it: 33 vs 25 ms)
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
        self.markers_rate_hz = declare(self, "markers_rate_hz", DEFAULT_MARKER_RATE_HZ, "robot markers per "
                                       "second of sim time [Hz]; 0 = none", minimum=0.0)
        self.deformation_scale = declare(self, "deformation_scale", DEFAULT_DEFORMATION_SCALE, "rod bending "
                                         "and clearance offsets drawn this many times their size", minimum=0.0)
        angles = declare(self, "angles_topic", "", "follow the measured motor angles on this JointState topic "
                         "as they arrive (no recorded command); '' = off")
        self.follow_quiet_s = declare(self, "follow_quiet_s", 0.2, "a followed motion ends after this long "
                                      "without a sample [s] (wall clock)", minimum=1e-3)
        self.follow_batch_s = declare(self, "follow_batch_s", FOLLOW_BATCH_S, "solve the followed samples at "
                                      "most this often [s] (wall clock): what arrived meanwhile at once",
                                      minimum=0.0)
        pace_clock = declare(self, "pace_clock_topic", "", "pace the ticks by this rosgraph_msgs/Clock (the "
                             "robot's or the player's, e.g. /measured/clock): stamp t goes out once that clock "
                             "has reached t; '' = by real_time_factor from the command's arrival")
        self.pace_clock_quiet_s = declare(self, "pace_clock_quiet_s", PACE_CLOCK_QUIET_S, "with pace_clock_topic: "
                                          "publish without it once it has not advanced for this long [s] "
                                          "(wall clock; the recording or the robot stopped)", minimum=1e-3)

        self.prefix = prefix
        self._cfg_lock = threading.Lock()
        self.cfg = load_config(self.config_files + self.overlay_files)
        self.applied: list[str] = []        # the diagnoses auto_apply took (their diagnosis_id), in order
        self._applied_docs: list = []       # the overlays it wrote (parsed)
        self._overlay_dir = None

        def out(topic: str) -> str:
            return contract.relative(prefix + topic)
        self.clock_pub = (self.create_publisher(Clock, out(TOPICS["clock"]), CLOCK_QOS)
                          if self.publish_clock else None)
        self.joint_pub = self.create_publisher(JointState, out(TOPICS["joint_states"]), STREAM_QOS)
        self.pos_pub = self.create_publisher(PointStamped, out(TOPICS["ee_position"]), STREAM_QOS)
        self.vel_pub = self.create_publisher(Vector3Stamped, out(TOPICS["ee_velocity"]), STREAM_QOS)
        self.acc_pub = self.create_publisher(Vector3Stamped, out(TOPICS["ee_acceleration"]), STREAM_QOS)
        self.marker_pub = None
        if self.markers_rate_hz > 0:
            if visualization_msgs_available():
                from visualization_msgs.msg import MarkerArray
                self.marker_pub = self.create_publisher(MarkerArray, out(contract.ROBOT_MARKERS), STREAM_QOS)
            else:
                self.get_logger().warning("visualization_msgs is not installed (PyPI: ros-visualization-msgs): "
                                          "no robot markers published")
        self.received = 0
        self.rejected = 0
        self.last_error = ""
        self.runs_published = 0
        self.ticks_published = 0
        self.markers_published = 0
        self.last_result = None
        self.failed = 0
        self.tick_lags_s: list[float] = []
        self.first_sample_lag_s = float("nan")
        self._worker = Worker("plant-run", self._run, self.get_logger())
        self.compute_in_process = declare(self, "compute_in_process", True, "compute each linearised or "
                                          "integrated run in a process of its own (plant.ahead: no contention "
                                          "with the publishing thread); false: a thread")
        self._process = None                # started for the first model that is not kinematic
        self._starting = True               # at the start: wait for the process (a command comes later)
        self._spare = None                  # (cfg, Plant): the next motion's plant, built ahead
        self._build_spare()
        self._starting = False
        self.create_subscription(JointTrajectory, reference, self._on_reference, LATCHED_QOS)
        self._follower = None               # twin.follow.AngleFollower of the motion being followed
        self._never = threading.Event()     # the followed ticks' publisher is never stopped mid-motion
        self._follow_lock = threading.Lock()
        self._follow_queue: list = []       # (stamp [ns], motor angles) received, not yet taken
        self._follow_last_wall = time.monotonic()
        self._follow_wake, self._follow_stop = threading.Event(), threading.Event()
        self._angles = contract.relative(angles) if angles else ""
        self._follow_thread = None
        self.pace_clock_topic = pace_clock
        self._pace_clock = threading.Condition()
        self._pace_clock_seen: list[tuple[int, float]] = []     # (clock [ns], wall arrival), increasing clock
        self._pace_clock_last_wall = float("-inf")
        if pace_clock:
            self.create_subscription(Clock, contract.relative(pace_clock), self._on_pace_clock, CLOCK_QOS)
        if angles:
            self.create_subscription(JointState, self._angles, self._on_angles, STREAM_QOS)
            self._follow_thread = threading.Thread(target=self._follow_loop, name="plant-follow", daemon=True)
            self._follow_thread.start()
        # what the node took, dropped and why, for an operator (and for a node that keeps running)
        self.diag_pub = self.create_publisher(DiagnosticArray, contract.relative(contract.DIAGNOSTICS), 10)
        self.create_subscription(DiagnosticArray, contract.relative(contract.DIAGNOSTICS), self._on_diagnostics, 10)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        rate = declare(self, "diagnostics_rate_hz", 1.0, "plant status on /diagnostics per wall-clock "
                       "second [Hz]", minimum=1e-3, maximum=1000.0)
        self.create_timer(1.0 / rate, self._publish_diagnostics,
                          clock=RosClock(clock_type=ClockType.STEADY_TIME))
        self._overlays_changed = False
        self.create_timer(0.05, self._publish_diagnostics_if_changed, clock=RosClock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f"scenario '{self.cfg.scenario_name}' ({' + '.join(self.cfg.sources)}); "
            f"waiting for a command on {self.resolve_topic_name(reference)}")

    # -- learning live -------------------------------------------------------------------------
    def _on_set_parameters(self, params) -> SetParametersResult:
        """overlay_files: the new set must load (else refused, the model kept); auto_apply: taken."""
        for p in params:
            if p.name == "overlay_files":
                files = [] if p.value is None else list(p.value)
                try:
                    cfg = load_config(self.config_files + files)
                except DeltaTwinError as exc:
                    return SetParametersResult(successful=False, reason=f"overlay_files refused: {exc}")
                with self._cfg_lock:
                    self.cfg, self.overlay_files = cfg, files
                self.get_logger().info(f"overlay_files {files}: the next motion runs "
                                       f"{' + '.join(Path(x).name for x in cfg.sources)}")
                self._overlays_changed = True       # said on /diagnostics at once (the monitor diagnoses with them)
                self._build_spare()                 # the next motion's plant, of the new model

            elif p.name == "auto_apply":
                self.auto_apply = bool(p.value)
        return SetParametersResult(successful=True)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        if not self.auto_apply:
            return
        for st in msg.status:
            if st.name != contract.DIAGNOSIS_STATUS:
                continue
            values = {kv.key: kv.value for kv in st.values}
            if values.get("verdict") != "explained" or not values.get("overlay"):
                continue
            key = values.get("diagnosis_id", "")
            if key in self.applied:
                continue
            self._apply_overlay(values["overlay"], key)

    def _apply_overlay(self, text: str, key: str) -> None:
        """Write the diagnosis' overlay to a file of the node's own and append it to overlay_files."""
        try:
            doc = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            self._error(f"auto_apply: the diagnosis' overlay is not YAML: {exc}")
            return
        if doc in self._applied_docs:       # the same effects and values again: the model has them
            self.applied.append(key)
            return
        self._applied_docs.append(doc)
        if self._overlay_dir is None:
            self._overlay_dir = tempfile.mkdtemp(prefix="delta_twin_overlays_")
        path = os.path.join(self._overlay_dir, f"diagnosis_{len(self._applied_docs)}.yaml")
        Path(path).write_text(text)
        self.applied.append(key)
        result = self.set_parameters([Parameter("overlay_files", Parameter.Type.STRING_ARRAY,
                                                self.overlay_files + [path])])[0]
        if result.successful:
            self.get_logger().info(f"auto_apply: took the diagnosis' overlay {path}")
        else:
            self._error(f"auto_apply: {result.reason}")

    def diagnostics(self) -> DiagnosticArray:
        """Status ``delta_twin/plant``: OK, WARN once a command was dropped, ERROR after a failed run."""
        st = DiagnosticStatus(name=contract.PLANT_STATUS, hardware_id="delta_twin")
        level = 2 if self.failed else (1 if self.rejected else 0)
        st.level = bytes([level])
        st.message = (f"{self.received} commands run, {self.rejected} dropped, {self.failed} failed"
                      + (f"; last: {self.last_error}" if self.last_error else ""))
        st.values = [KeyValue(key=k, value=str(v)) for k, v in (
            ("commands_received", self.received), ("commands_dropped", self.rejected),
            ("runs_failed", self.failed), ("runs_published", self.runs_published),
            ("ticks_published", self.ticks_published), ("last_error", self.last_error),
            ("scenario", self.cfg.scenario_name), ("overlay_files", ",".join(self.overlay_files)),
            ("real_time_factor", repr(self.real_time_factor)),
            ("first_sample_lag_s", repr(self.first_sample_lag_s)),
            ("max_tick_lag_s", repr(max(self.tick_lags_s)) if self.tick_lags_s else "nan"),
            ("markers_published", self.markers_published))]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        return arr

    def _publish_diagnostics(self) -> None:
        self._overlays_changed = False
        self.diag_pub.publish(self.diagnostics())

    def _publish_diagnostics_if_changed(self) -> None:
        if self._overlays_changed:
            self._publish_diagnostics()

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
        if not self._worker.submit((command, stamp_ns(msg.header.stamp), time.monotonic())):
            self.get_logger().warning("a newer command replaced one still waiting")

    # -- pacing by a clock ---------------------------------------------------------------------------
    def _on_pace_clock(self, msg: Clock) -> None:
        ns, now = stamp_ns(msg.clock), time.monotonic()
        with self._pace_clock:
            seen = self._pace_clock_seen
            if seen and ns < seen[-1][0]:         # the clock jumped back: a replay starts over
                seen.clear()
            if not seen or ns > seen[-1][0]:
                seen.append((ns, now))
                del seen[:-PACE_CLOCK_KEPT]
            self._pace_clock_last_wall = now
            self._pace_clock.notify_all()

    def _clock_reached(self, stamp_int: int, since: float, stop) -> float | None:
        """Wait until the pace clock has reached stamp_int [ns]: the wall time (time.monotonic) it did; None where it
        has been still for ``pace_clock_quiet_s`` (counted from ``since`` at the latest: the run's start) or the run
        was stopped."""
        with self._pace_clock:
            while not stop.is_set():
                seen = self._pace_clock_seen
                if seen and seen[-1][0] >= stamp_int:
                    i = len(seen) - 1
                    while i > 0 and seen[i - 1][0] >= stamp_int:
                        i -= 1
                    return seen[i][1]
                quiet = time.monotonic() - max(self._pace_clock_last_wall, since)
                if quiet > self.pace_clock_quiet_s:
                    return None
                self._pace_clock.wait(min(0.05, max(self.pace_clock_quiet_s - quiet, 1e-3)))
        return None

    # -- following measured angles -----------------------------------------------------------------
    def _on_angles(self, msg: JointState) -> None:
        """Queue the sample: the follow thread solves whatever has queued at once (it keeps up at any rate)."""
        try:
            _t, fields = joint_state_fields(msg, required=("position",), where="angles_topic JointState")
        except MessageError as exc:
            self.rejected += 1
            self._error(f"rejected measured angles: {exc}")
            return
        with self._follow_lock:
            self._follow_queue.append((stamp_ns(msg.header.stamp), fields["position"]))
            self._follow_last_wall = time.monotonic()
        self._follow_wake.set()

    def _follow_loop(self) -> None:
        last = float("-inf")
        while not self._follow_stop.is_set():
            self._follow_wake.wait(0.05)
            # a solve costs ~1 ms of the process however few samples it takes: solving each as it came
            # would keep this thread (and the GIL) busy all the time on a slow machine
            wait = last + self.follow_batch_s - time.monotonic()
            if wait > 0 and self._follow_stop.wait(wait):
                return
            last = time.monotonic()
            self._follow_wake.clear()
            with self._follow_lock:
                queued, self._follow_queue = self._follow_queue, []
                quiet = time.monotonic() - self._follow_last_wall > self.follow_quiet_s
            try:
                self._follow(queued, quiet)
            except Exception as exc:  # noqa: BLE001 - a failed motion is reported, the node lives on
                self._failed(exc)
                self._follower = None

    def _follow(self, queued, quiet: bool) -> None:
        f = self._follower
        for ns, q in queued:
            if f is not None and ns <= f.last_ns:           # the stamps jump back: a replay starts over
                self._finish_follow()
                f = None
            if f is None:
                with self._cfg_lock:
                    cfg = self.cfg
                f = AngleFollower(Plant.from_config(cfg))
                f.first_ns, f.samples = ns, []
                self._follower = f
                self.received += 1
                self.get_logger().info(f"following the measured angles on {self.resolve_topic_name(self._angles)}")
            f.last_ns = ns
            f.add((ns - f.first_ns) * 1e-9, q)
        if f is not None:
            self._publish_followed(f, f.ready())
            if quiet and not queued:
                self._finish_follow()

    def _finish_follow(self) -> None:
        f, self._follower = self._follower, None
        self._publish_followed(f, f.finish())
        if f.samples:
            self.last_result = f.plant.result(f.samples)
            self.runs_published += 1
        self.get_logger().info(f"followed {len(f.samples)} measured samples")

    def _publish_followed(self, f, rows) -> None:
        ticks = TickPublisher(0.0, self._never, self.context.ok)
        for t, row in rows:
            self._publish_row(ticks, t, f.first_ns + to_ns(t), row)
            f.samples.append((t, row))
        if rows:
            f.plant.last_stream_info = {"n_steps": 0, "n_evaluations": f.plant.n_evaluations}

    def _publish_row(self, ticks, t: float, stamp_int: int, row: dict) -> None:
        """One tick: /clock, /joint_states, /delta/ee_* stamped stamp_int [ns]."""
        stamp = time_msg_ns(stamp_int)
        msgs = (joint_state(t, row["q"], row["dq"], row["tau"]),
                point_stamped(t, row["p"], self.frame_id), vector3_stamped(t, row["v"], self.frame_id),
                vector3_stamped(t, row["a"], self.frame_id))
        if self.clock_pub is not None:
            ticks.publish(self.clock_pub, Clock(clock=stamp))
        for pub, msg in zip((self.joint_pub, self.pos_pub, self.vel_pub, self.acc_pub), msgs):
            msg.header.stamp = stamp
            ticks.publish(pub, msg)
        self.ticks_published += 1

    def _run(self, job, stop) -> None:
        command, start_ns, received = job
        with self._cfg_lock:
            cfg = self.cfg                  # the model of this motion (a new overlay: from the next)
        period = 1.0 / self.markers_rate_hz if self.marker_pub is not None else None
        spare, self._spare = self._spare, None
        try:
            plant = spare[1] if spare is not None and spare[0] is cfg else Plant.from_config(cfg)
        except Exception as exc:  # noqa: BLE001 - a failed run is reported, the node lives on
            self._failed(exc)
            return
        # the kinematic analysis computes a 64-sample chunk in ~3 ms: a thread beside the publishing one
        # keeps up; the linearised and the integrated plant compute in the node's plant process
        proc = self._process if (self._process is not None and self._process.ready
                                 and plant.analysis != "kinematic") else None
        self.last_compute = "process" if proc is not None else "thread"
        try:
            if proc is not None:
                def result(_samples, wall_s):
                    res = proc.last_result
                    if res is not None:
                        res.info["wall_time_s"] = wall_s
                    return res
                self._run_with(proc.stream(cfg, command, stop, period), result, cfg, command, start_ns, received,
                               stop)
            else:
                rows = flag_drawn(plant, plant.stream(command), period)
                if self.real_time_factor > 0:   # paced: computed ahead by a thread (unpaced, as it comes, as before)
                    rows = computed_ahead(rows, stop)
                self._run_with(rows, plant.result, cfg, command, start_ns, received, stop)
        finally:
            self._build_spare()

    def _build_spare(self) -> None:
        """The next motion's plant, built before its command comes (10-15 ms less to the first tick): here,
        and in the plant process where the model computes there."""
        with self._cfg_lock:
            cfg = self.cfg
        try:
            self._spare = (cfg, Plant.from_config(cfg))
        except Exception:  # noqa: BLE001 - the run that needs it builds it again and reports the error
            self._spare = None
            return
        if self._spare[1].analysis == "kinematic" or not self.compute_in_process:
            return                          # the kinematic analysis keeps up in a thread
        if self._process is None:
            self._process = PlantProcess()
            if self._starting and not self._process.wait_ready(PROCESS_START_S):
                self.get_logger().warning(f"the plant's process did not start within {PROCESS_START_S:g} s: "
                                          "runs are computed in a thread until it has")
        self._process.prepare(cfg)

    def _run_with(self, rows, result, cfg, command, start_ns: int, received: float, stop) -> None:
        """Publish the rows of a run (computed ahead, in a process or a thread) paced at real_time_factor."""
        log = self.get_logger()
        # the readers first: each tick then goes out as soon as the plant has computed it
        if stop.is_set() or not wait_for_readers(
                self.joint_pub, self.wait_for_subscribers, self.wait_timeout_s, self.settle_s, stop,
                log, self.joint_pub.topic_name, others=(self.pos_pub, self.vel_pub, self.acc_pub), node=self):
            return
        log.info(f"simulating and publishing {len(command.t)} samples over {command.duration_s:.3f} s")
        wall0 = time.perf_counter()
        rtf = self.real_time_factor
        ticks = TickPublisher(0.0 if (rtf > 0 or self.pace_clock_topic) else self.publish_rate_hz, stop,
                              self.context.ok)
        samples = []
        lags = []
        self.tick_lags_s = lags
        self.first_sample_lag_s = float("nan")
        kin = DeltaKinematics(cfg.robot)
        t_first = None
        by_clock = bool(self.pace_clock_topic)
        clock_quiet = False
        try:
            for t, row in rows:
                if t_first is None:
                    t_first = t
                stamp_int = start_ns + to_ns(t)
                if by_clock:                # the robot's clock: out once it has reached the stamp
                    due = self._clock_reached(stamp_int, received, stop)
                    if stop.is_set():
                        return
                    if due is None and not clock_quiet:
                        clock_quiet = True
                        log.warning(f"{self.pace_clock_topic} still for "
                                    f"{self.pace_clock_quiet_s:g} s before stamp {stamp_int} ns: the rest of the run "
                                    "goes out as computed")
                else:
                    due = received + (t - t_first) / rtf if rtf > 0 else None
                    if due is not None:
                        delay = due - time.monotonic()
                        if delay > 0 and stop.wait(delay):
                            return
                if not ticks.tick():
                    return
                self._publish_row(ticks, t, stamp_int, row)
                now = time.monotonic()
                if not samples:
                    self.first_sample_lag_s = now - received
                if not (by_clock and due is None):
                    lags.append(now - (received if due is None else due))
                samples.append((t, row))
                if row.get("draw") and self.marker_pub is not None:
                    self._publish_pose(ticks, RobotPose.from_row(cfg.robot, row, kin), stamp_int)
        except Exception as exc:  # noqa: BLE001 - a failed run is reported, the node lives on
            self._failed(exc, f" after {len(samples)} ticks")
            return
        if stop.is_set():
            return
        self.last_result = result(samples, time.perf_counter() - wall0)
        self.runs_published += 1
        how = f"paced by {self.pace_clock_topic}" if by_clock else f"real time x{rtf:g}"
        pace = (f"; {how}: first sample {1e3 * self.first_sample_lag_s:.1f} ms after the command, "
                f"largest tick lag {1e3 * max(lags):.1f} ms") if (rtf > 0 or by_clock) and lags else ""
        log.info(f"simulated ({self.last_compute}) and published {len(samples)} ticks of '{cfg.scenario_name}' on "
                 f"{self.joint_pub.topic_name} and {self.pos_pub.topic_name.rsplit('/', 1)[0]}/ee_* in "
                 f"{time.perf_counter() - wall0:.2f} s{pace}")

    def _publish_pose(self, ticks, pose, stamp_int: int) -> None:
        ticks.publish(self.marker_pub, marker_array(robot_markers(
            pose, stamp_int, frame=self.frame_id, deformation_scale=self.deformation_scale)))
        self.markers_published += 1

    def _failed(self, exc: Exception, where: str = "") -> None:
        what = "" if isinstance(exc, DeltaTwinError) else f"{type(exc).__name__}: "
        self.failed += 1
        self._error(f"plant failed{where}: {what}{exc}")

    def destroy_node(self):
        self._worker.stop()
        if self._process is not None:
            self._process.close()
        if self._follow_thread is not None:
            self._follow_stop.set()
            self._follow_wake.set()
            self._follow_thread.join(timeout=5.0)
        if self._overlay_dir is not None:          # the overlays auto_apply wrote: the node's own files
            for f in Path(self._overlay_dir).glob("diagnosis_*.yaml"):
                f.unlink(missing_ok=True)
            try:
                os.rmdir(self._overlay_dir)
            except OSError:
                pass
        return super().destroy_node()


def main(args=None) -> int:
    return run_node(PlantNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
