"""The nodes in one process: own rclpy Context per test, one SingleThreadedExecutor, own domain.

DDS is confined to loopback before anything calls rclpy.init (delta_twin.ros.env). Each test
uses its own ROS_DOMAIN_ID (41-49 here) so tests never see each other's traffic.
"""
from __future__ import annotations

import time

import numpy as np
import pytest

from delta_twin.core import contract  # noqa: E402
from delta_twin.ros.env import confine_dds_to_loopback

confine_dds_to_loopback()

import rclpy  # noqa: E402  (after the DDS environment is set)
from builtin_interfaces.msg import Time  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PointStamped, Vector3Stamped  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

from delta_twin.io.config import load_config  # noqa: E402
from delta_twin.core.kinematics import DeltaKinematics  # noqa: E402
from delta_twin.ros.common import LATCHED_QOS  # noqa: E402
from delta_twin.ros.monitor_node import LAYOUT_LABEL, MonitorNode  # noqa: E402
from delta_twin.core.contract import CHANNELS, DEVIATION, DIAGNOSTICS, JOINT_REFERENCE  # noqa: E402
from delta_twin.twin.monitor import COLUMNS  # noqa: E402
from delta_twin.ros.msgconv import command_to_trajectory, duration_msg, stamp_ns  # noqa: E402
from delta_twin.ros.plant_node import PlantNode  # noqa: E402
from delta_twin.ros.trajectory_node import TrajectoryNode  # noqa: E402
from delta_twin.plant.loop import simulate  # noqa: E402
from delta_twin.core.trajectory import QuinticTrajectory  # noqa: E402
from ros_harness import MessageCollector  # noqa: E402


RATE_HZ = 1000.0
TIMEOUT_S = 30.0
OK, WARN, ERROR, STALE = b"\x00", b"\x01", b"\x02", b"\x03"

TOPIC_TYPES = {
    contract.CLOCK: Clock,
    contract.JOINT_STATES: JointState,
    contract.EE_POSITION: PointStamped,
    contract.EE_VELOCITY: Vector3Stamped,
    contract.EE_ACCELERATION: Vector3Stamped,
    contract.JOINT_REFERENCE_STREAM: JointState,
    contract.MEASURED_PREFIX + contract.JOINT_STATES: JointState,
    contract.MEASURED_PREFIX + contract.EE_POSITION: PointStamped,
    contract.DEVIATION: Float64MultiArray,
    contract.DIAGNOSTICS: DiagnosticArray,
    contract.JOINT_REFERENCE: JointTrajectory,
    "/replay/joint_states": JointState,
    "/replay/delta/ee_acceleration": Vector3Stamped,
    "/replay/delta/deviation": Float64MultiArray,
    "/replay/delta/joint_reference": JointTrajectory,
}


class Collector(MessageCollector):
    """Keeps every message of the given topics (KEEP_ALL, reliable; the reference latched)."""

    def __init__(self, topics, reference=False, latched=(), **kwargs):
        latched = list(latched) + ([contract.JOINT_REFERENCE] if reference else [])
        super().__init__("collector", {t: TOPIC_TYPES[t] for t in topics}, {t: TOPIC_TYPES[t] for t in latched},
                         **kwargs)


@pytest.fixture(scope="module")
def reference():
    """The command and the core's result, computed directly (no ROS)."""
    cfg = load_config()
    command = QuinticTrajectory.from_config(cfg).sample(RATE_HZ)
    return cfg, command, simulate(cfg, command)


def _summary(diag: DiagnosticArray):
    return next(s for s in diag.status if s.name == "delta_twin/monitor")


def _counted(diag, n: int) -> bool:
    """A /diagnostics message whose every channel was judged over n samples."""
    return diag is not None and all({kv.key: kv.value for kv in s.values}.get("samples") == str(n)
                                    for s in diag.status if s.name != "delta_twin/monitor")


def test_pipeline_matches_core_and_twin_vs_itself_is_ok(harness_factory, reference):
    cfg, command, result = reference
    n = len(command.t)
    h = harness_factory(41)
    topics = [contract.CLOCK, contract.JOINT_STATES, contract.EE_POSITION, contract.EE_VELOCITY,
              contract.EE_ACCELERATION, contract.MEASURED_PREFIX + contract.JOINT_STATES, contract.DEVIATION, contract.DIAGNOSTICS]
    col = h.add(Collector(topics, reference=True, **h.kw()))
    monitor = h.add(MonitorNode(**h.kw(diagnostics_rate_hz=20.0, diagnose=False)))
    # the measurement is the twin itself: a second plant on /measured, same config
    twin = h.add(PlantNode(**h.kw(wait_for_subscribers=2, settle_s=0.3)))
    meas = h.add(PlantNode("plant_measured", **h.kw(topic_prefix="/measured", publish_clock=False,
                                  wait_for_subscribers=2, settle_s=0.3)))
    h.add(TrajectoryNode(**h.kw(sample_rate_hz=RATE_HZ)))

    h.wait_for(lambda: twin.runs_published == 1 and meas.runs_published == 1, what="both plants")
    h.wait_for(lambda: col.count(contract.JOINT_STATES) >= n and col.count(contract.EE_ACCELERATION) >= n
               and col.count(contract.MEASURED_PREFIX + contract.JOINT_STATES) >= n, what="all ticks")
    h.wait_for(lambda: monitor.deviations_published >= n and col.count(contract.DEVIATION) >= n,
               what="deviation rows")
    diag_seen = col.count(contract.DIAGNOSTICS)
    h.wait_for(lambda: col.count(contract.DIAGNOSTICS) > diag_seen + 1, what="fresh diagnostics")
    # the monitor's engine runs in its own thread: wait for its result over every sample
    h.wait_for(lambda: _counted(col.last(DIAGNOSTICS), n), what="diagnostics over every sample")
    time.sleep(0.2)  # anything extra would arrive now

    # no message lost at start-up, none duplicated
    for topic in topics[:6]:
        assert col.count(topic) == n, topic
    expected_ns = [int(round(i * 1e9 / RATE_HZ)) for i in range(n)]
    assert [stamp_ns(m.clock) for m in col.msgs[contract.CLOCK]] == expected_ns
    for topic in topics[1:6]:
        assert [stamp_ns(m.header.stamp) for m in col.msgs[topic]] == expected_ns, topic

    # the latched command: all points, as sampled
    ref = col.msgs[contract.JOINT_REFERENCE]
    assert len(ref) == 1 and list(ref[0].joint_names) == list(contract.MOTOR_NAMES)
    assert np.array_equal([p.positions for p in ref[0].points], command.q)
    assert np.array_equal([p.accelerations for p in ref[0].points], command.ddq)

    # values: what the core computes directly
    js = col.msgs[contract.JOINT_STATES]
    assert all(list(m.name) == list(contract.MOTOR_NAMES) for m in js)
    np.testing.assert_allclose([m.position for m in js], result.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose([m.velocity for m in js], result.dq, rtol=0, atol=1e-12)
    np.testing.assert_allclose([m.effort for m in js], result.tau, rtol=1e-12, atol=1e-9)
    p = np.array([[m.point.x, m.point.y, m.point.z] for m in col.msgs[contract.EE_POSITION]])
    v = np.array([[m.vector.x, m.vector.y, m.vector.z] for m in col.msgs[contract.EE_VELOCITY]])
    a = np.array([[m.vector.x, m.vector.y, m.vector.z] for m in col.msgs[contract.EE_ACCELERATION]])
    assert all(m.header.frame_id == contract.FRAME for m in col.msgs[contract.EE_POSITION])
    np.testing.assert_allclose(p, result.p, rtol=0, atol=1e-12)
    np.testing.assert_allclose(v, result.v, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a, result.a, rtol=0, atol=1e-9)
    # and the closed-form kinematics agree with the plant's end effector
    kin = DeltaKinematics(cfg.robot)
    P, V, A = kin.motion(command.q, command.dq, command.ddq)
    np.testing.assert_allclose(p, P, atol=1e-6)
    np.testing.assert_allclose(v, V, atol=1e-5)
    np.testing.assert_allclose(a, A, atol=1e-3)

    # residuals of the twin against itself: one row per stamp, every channel component, all zero
    rows = col.msgs[DEVIATION]
    assert len(rows) == n
    assert rows[0].layout.dim[0].label == LAYOUT_LABEL == ",".join(COLUMNS)
    assert COLUMNS == ("q_a", "q_b", "q_c", "r_P.x", "r_P.y", "r_P.z", "v_P.x", "v_P.y", "v_P.z",
                       "a_P.x", "a_P.y", "a_P.z", "TA", "TB", "TC")
    assert rows[0].layout.data_offset == 1 and rows[0].layout.dim[0].size == len(COLUMNS) == 15
    data = np.array([r.data for r in rows])
    assert data.shape == (n, 1 + len(COLUMNS))
    assert sorted(np.round(data[:, 0] * 1e9).astype(int).tolist()) == expected_ns
    assert np.all(data[:, 1:] == 0.0)

    # diagnostics: every channel compared on every sample, all OK; the command (the twin's) known
    last = col.msgs[DIAGNOSTICS][-1]
    summary = _summary(last)
    assert summary.level == OK, summary.message
    summary_values = {kv.key: kv.value for kv in summary.values}
    assert summary_values["command_topic"] == JOINT_REFERENCE and summary_values["t0_ns"] == "0"
    per_channel = {s.name.rsplit("/", 1)[1]: s for s in last.status if s.name != "delta_twin/monitor"}
    assert set(per_channel) == set(CHANNELS)
    for name, st in per_channel.items():
        values = {kv.key: kv.value for kv in st.values}
        assert st.level == OK, (name, st.message)
        assert values["samples"] == str(n) and float(values["max_abs"]) == 0.0
        assert float(values["rms"]) == 0.0 and float(values["ratio"]) == 0.0 and values["windows"] == "0"


def test_plant_survives_malformed_commands(harness_factory):
    h = harness_factory(42)
    plant = h.add(PlantNode(**h.kw()))
    col = h.add(Collector([contract.JOINT_STATES], **h.kw()))
    pub_node = h.add(rclpy.create_node("bad_commander", context=h.context))
    pub = pub_node.create_publisher(JointTrajectory, contract.JOINT_REFERENCE, LATCHED_QOS)
    h.wait_for(lambda: pub.get_subscription_count() >= 1, what="plant subscribed")

    good = command_to_trajectory(QuinticTrajectory.from_config(load_config()).sample(RATE_HZ))
    wrong_names = command_to_trajectory(QuinticTrajectory.from_config(load_config()).sample(RATE_HZ))
    wrong_names.joint_names = ["motor_a", "motor_b", "elbow"]
    no_positions = JointTrajectory(joint_names=list(contract.MOTOR_NAMES), points=[
        JointTrajectoryPoint(time_from_start=duration_msg(0.0)),
        JointTrajectoryPoint(positions=[0.1, 0.1, 0.1], time_from_start=duration_msg(0.1))])
    backwards = JointTrajectory(joint_names=list(contract.MOTOR_NAMES), points=[
        JointTrajectoryPoint(positions=[0.0, 0.0, 0.0], time_from_start=duration_msg(0.1)),
        JointTrajectoryPoint(positions=[0.1, 0.1, 0.1], time_from_start=duration_msg(0.1))])
    for i, (bad, field) in enumerate([(wrong_names, "joint_names"), (no_positions, "positions"),
                                      (backwards, "time_from_start")], start=1):
        pub.publish(bad)
        h.wait_for(lambda: plant.rejected == i, what=f"rejection {i}")
        assert field in plant.last_error, plant.last_error
    assert plant.received == 0
    # and says what it dropped, in /diagnostics
    status = plant.diagnostics().status[0]
    values = {kv.key: kv.value for kv in status.values}
    assert status.name == "delta_twin/plant" and status.level == b"\x01"
    assert values["commands_dropped"] == "3" and "time_from_start" in values["last_error"]
    # still alive: a good command is simulated and published
    pub.publish(good)
    h.wait_for(lambda: plant.runs_published == 1, what="run after the bad commands")
    h.wait_for(lambda: col.count(contract.JOINT_STATES) == len(good.points), what="joint states")


def test_plant_paced_by_a_clock_follows_it_and_goes_on_when_it_stops(harness_factory):
    """``pace_clock_topic``: no tick before the clock has reached its stamp; ticks up to where the clock stopped,
    then, once it has been still for ``pace_clock_quiet_s``, the rest as computed (with a warning)."""
    h = harness_factory(43)
    # a quiet time far above what 100 ticks take to go out on a slow machine (0.3 s was not, in a CI run)
    plant = h.add(PlantNode(**h.kw(pace_clock_topic="/robot/clock", pace_clock_quiet_s=2.0)))
    col = h.add(Collector([contract.JOINT_STATES], **h.kw()))
    pub_node = h.add(rclpy.create_node("clocked_commander", context=h.context))
    pub = pub_node.create_publisher(JointTrajectory, contract.JOINT_REFERENCE, LATCHED_QOS)
    clock = pub_node.create_publisher(Clock, "/robot/clock", 10)
    h.wait_for(lambda: pub.get_subscription_count() >= 1 and clock.get_subscription_count() >= 1,
               what="plant subscribed")
    command = command_to_trajectory(QuinticTrajectory.from_config(load_config()).sample(RATE_HZ))
    n = len(command.points)
    half_ns = int(0.1e9)                        # the command's stamps are 0 .. 0.2 s (stamp zero)
    clock.publish(Clock(clock=Time(sec=0, nanosec=half_ns)))
    h.wait_for(lambda: plant._pace_clock_seen, what="the clock heard")
    sent = time.monotonic()
    pub.publish(command)
    h.wait_for(lambda: col.count(contract.JOINT_STATES) >= n // 2, what="ticks up to the clock")
    time.sleep(0.2)                             # within the quiet time: nothing beyond the clock goes out
    stamps = [stamp_ns(m.header.stamp) for m in list(col.msgs[contract.JOINT_STATES])]
    assert max(stamps) <= half_ns and len(stamps) == n // 2 + 1, (len(stamps), max(stamps))
    h.wait_for(lambda: col.count(contract.JOINT_STATES) == n, what="the rest, once the clock was still")
    assert time.monotonic() - sent >= 2.0
    h.wait_for(lambda: plant.runs_published == 1, what="the run counted (after its last tick)")


def test_trajectory_stream(harness_factory):
    cfg = load_config()
    command = QuinticTrajectory.from_config(cfg).sample(500.0)
    h = harness_factory(43)
    col = h.add(Collector([contract.JOINT_REFERENCE_STREAM], reference=True, **h.kw()))
    traj = h.add(TrajectoryNode(**h.kw(sample_rate_hz=500.0, stream=True, wait_for_subscribers=1,
                                       settle_s=0.3, publish_rate_hz=5000.0)))
    n = len(command.t)
    h.wait_for(lambda: traj.streamed == n and col.count(contract.JOINT_REFERENCE_STREAM) == n,
               what="streamed reference")
    h.wait_for(lambda: col.count(contract.JOINT_REFERENCE) == 1, what="latched reference")
    msgs = col.msgs[contract.JOINT_REFERENCE_STREAM]
    assert [stamp_ns(m.header.stamp) for m in msgs] == [i * 2_000_000 for i in range(n)]
    np.testing.assert_array_equal([m.position for m in msgs], command.q)
    np.testing.assert_array_equal([m.velocity for m in msgs], command.dq)
    assert len(col.msgs[contract.JOINT_REFERENCE][0].points) == n


def test_monitor_flags_a_different_robot_and_survives_malformed_input(harness_factory, tmp_path):
    heavy = tmp_path / "heavy.yaml"
    heavy.write_text("robot:\n  payload:\n    mass_kg: 6.0\n")
    h = harness_factory(44)
    col = h.add(Collector([DEVIATION, DIAGNOSTICS], **h.kw()))
    monitor = h.add(MonitorNode(**h.kw(diagnostics_rate_hz=20.0, diagnose=False)))
    # malformed measurement first: wrong joint names, then no effort
    bad_node = h.add(rclpy.create_node("bad_measurement", context=h.context))
    bad = bad_node.create_publisher(JointState, contract.MEASURED_PREFIX + contract.JOINT_STATES, 10)
    h.wait_for(lambda: bad.get_subscription_count() >= 1, what="monitor subscribed")
    bad.publish(JointState(name=["a", "b", "c"], position=[0.0] * 3, effort=[0.0] * 3))
    bad.publish(JointState(name=list(contract.MOTOR_NAMES), position=[0.0] * 3))
    h.wait_for(lambda: sum(monitor.rejected.values()) == 2, what="two rejections")
    bad_node.destroy_publisher(bad)

    h.add(PlantNode(**h.kw(wait_for_subscribers=1, settle_s=0.3)))
    h.add(PlantNode("plant_heavy", **h.kw(topic_prefix="/measured", publish_clock=False,
                                          config_files=[str(heavy)], wait_for_subscribers=1,
                                          settle_s=0.3)))
    h.add(TrajectoryNode(**h.kw(sample_rate_hz=RATE_HZ)))
    n = int(round(0.2 * RATE_HZ)) + 1
    h.wait_for(lambda: col.count(DEVIATION) >= n, what="deviation rows")
    seen = col.count(DIAGNOSTICS)
    h.wait_for(lambda: col.count(DIAGNOSTICS) > seen + 1, what="fresh diagnostics")
    h.wait_for(lambda: _counted(col.last(DIAGNOSTICS), n), what="diagnostics over every sample")
    rows = np.array([m.data for m in col.msgs[DEVIATION]])
    assert len(rows) == n

    def cols(*names):
        return [1 + COLUMNS.index(c) for c in names]
    # the motion is prescribed: motor angles and P the same (to integration noise); the heavier
    # payload needs other torques
    position = cols("q_a", "q_b", "q_c", "r_P.x", "r_P.y", "r_P.z", "v_P.x", "v_P.y", "v_P.z")
    assert np.max(np.abs(rows[:, position])) < 1e-9
    assert np.max(np.abs(rows[:, cols("a_P.x", "a_P.y", "a_P.z")])) < 1e-6
    assert np.max(np.abs(rows[:, cols("TA", "TB", "TC")])) > 10.0
    summary = _summary(col.msgs[DIAGNOSTICS][-1])
    assert summary.level == ERROR
    values = {kv.key: kv.value for kv in summary.values}
    worst = values["worst_channel"]
    assert worst in ("TA", "TB", "TC") and f"worst channel {worst}" in summary.message
    t_max = rows[np.argmax(np.abs(rows[:, cols(worst)[0]])), 0]
    assert f"t = {t_max:.6f} s" in summary.message
    assert values["worst_window_phase"] and f"({values['worst_window_phase']})" in summary.message
    assert values["rejected_messages"] == "2"
    # the channels the payload leaves alone differ by rounding only: OK, whatever their floor
    last = col.msgs[DIAGNOSTICS][-1]
    per_channel = {s.name.rsplit("/", 1)[1]: s for s in last.status if s.name != "delta_twin/monitor"}
    for name in CHANNELS:
        assert per_channel[name].level == (ERROR if name in ("TA", "TB", "TC") else OK), per_channel[name].message


def test_recorder_writes_a_bag_and_player_replays_it(harness_factory, tmp_path):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    from delta_twin.io.bag import BagReader
    from delta_twin.ros.player_node import PlayerNode
    from delta_twin.ros.recorder_node import RecorderNode

    n = int(round(0.2 * RATE_HZ)) + 1
    expected_ns = [int(round(i * 1e9 / RATE_HZ)) for i in range(n)]
    bag = tmp_path / "run_bag"
    h = harness_factory(45)
    recorder = h.add(RecorderNode(**h.kw(bag_path=str(bag))))
    monitor = h.add(MonitorNode(**h.kw(diagnostics_rate_hz=20.0, diagnose=False)))
    twin = h.add(PlantNode(**h.kw(wait_for_subscribers=2, settle_s=0.5)))
    meas = h.add(PlantNode("plant_measured", **h.kw(topic_prefix="/measured", publish_clock=False,
                                                    wait_for_subscribers=1, settle_s=0.5)))
    h.add(TrajectoryNode(**h.kw(sample_rate_hz=RATE_HZ)))
    h.wait_for(lambda: twin.runs_published == 1 and meas.runs_published == 1, what="both plants")
    h.wait_for(lambda: all(recorder.counts.get(t, 0) >= n for t in (
        contract.JOINT_STATES, contract.EE_POSITION, contract.EE_VELOCITY, contract.EE_ACCELERATION,
        contract.DEVIATION)) and recorder.counts.get(contract.JOINT_REFERENCE) == 1
        and recorder.counts.get(contract.DIAGNOSTICS, 0) >= 1, what="recorded messages")
    assert monitor.deviations_published == n
    h.remove(recorder)  # finishes the bag
    assert bag.is_dir() and not list(tmp_path.glob("run_bag.partial-*"))

    # our reader and an independent one (rosbags) agree on the content
    topics = BagReader(bag).topics()
    for topic in (contract.JOINT_STATES, contract.EE_POSITION, contract.EE_VELOCITY, contract.EE_ACCELERATION,
                  contract.DEVIATION):
        assert topics[topic][1] == n, topic
    assert topics[contract.JOINT_REFERENCE] == ("trajectory_msgs/msg/JointTrajectory", 1)
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == contract.JOINT_STATES]
        log_ns, stamps, efforts = [], [], []
        for conn, t_ns, raw in reader.messages(connections=conns):
            msg = store.deserialize_cdr(raw, conn.msgtype)
            log_ns.append(t_ns)
            stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
            efforts.append(list(msg.effort))
        assert log_ns == stamps == expected_ns
        assert reader.message_count == sum(c for _t, c in topics.values())
    np.testing.assert_allclose(efforts, twin.last_result.tau, rtol=1e-12, atol=1e-9)

    # play it back under /replay, at twice the recorded speed
    for node in list(h.nodes):
        h.remove(node)
    col = h.add(Collector([contract.CLOCK, "/replay/joint_states", "/replay/delta/ee_acceleration",
                           "/replay/delta/deviation"], latched=["/replay/delta/joint_reference"],
                          **h.kw()))
    t_start = time.monotonic()
    player = h.add(PlayerNode(**h.kw(bag_path=str(bag), topic_prefix="/replay", rate=2.0,
                                     wait_for_subscribers=1, settle_s=0.3)))
    h.wait_for(lambda: player.done, what="player done")
    assert time.monotonic() - t_start >= 0.1 + 0.3  # 0.2 s of bag at 2x, after the settle delay
    h.wait_for(lambda: col.count("/replay/delta/deviation") == n
               and col.count("/replay/delta/joint_reference") == 1, what="replayed messages")
    time.sleep(0.1)
    for topic in (contract.JOINT_STATES, contract.EE_ACCELERATION, contract.DEVIATION):
        assert player.played[topic] == n and col.count("/replay" + topic) == n, topic
    replayed = col.msgs["/replay/joint_states"]
    assert [stamp_ns(m.header.stamp) for m in replayed] == expected_ns
    np.testing.assert_allclose([m.effort for m in replayed], efforts, rtol=0, atol=0)
    clock_ns = [stamp_ns(m.clock) for m in col.msgs[contract.CLOCK]]
    assert clock_ns == expected_ns  # one per distinct log time, in order
    assert len(col.msgs["/replay/delta/joint_reference"][0].points) == n


def test_nodes_yaml_sets_every_parameter_of_every_node(harness_factory, tmp_path):
    """config/nodes.yaml works as --params-file and lists exactly the parameters each node declares."""
    import yaml

    from delta_twin.io.bag import BagWriter
    from delta_twin.io.config import config_dir
    from delta_twin.ros.player_node import PlayerNode
    from delta_twin.ros.recorder_node import RecorderNode

    path = config_dir() / "nodes.yaml"
    sections = yaml.safe_load(path.read_text())
    bag = tmp_path / "tiny_bag"
    with BagWriter(bag) as w:
        w.add_topic(contract.JOINT_STATES, "sensor_msgs/msg/JointState")
        w.write(contract.JOINT_STATES, 0, {"name": list(contract.MOTOR_NAMES),
                                     "position": [0.0, 0.0, 0.0]})
    from delta_twin.ros.foxglove_relay import FoxgloveRelay

    extra = {"recorder": ["-p", f"bag_path:={tmp_path / 'rec_bag'}"], "player": ["-p", f"bag_path:={bag}"],
             "foxglove": ["-p", "port:=0"]}
    classes = {"trajectory": TrajectoryNode, "plant": PlantNode, "plant_measured": PlantNode,
               "monitor": MonitorNode, "recorder": RecorderNode, "player": PlayerNode, "foxglove": FoxgloveRelay}
    assert set(sections) == set(classes)
    h = harness_factory(46)
    builtin = {"use_sim_time", "start_type_description_service"}
    for name, cls in classes.items():
        node = cls(name, context=h.context,
                   cli_args=["--ros-args", "--params-file", str(path)] + extra.get(name, []))
        try:
            declared = set(node.list_parameters([], 0).names) - builtin
            in_file = set(sections[name]["ros__parameters"])
            assert declared == in_file, (name, declared ^ in_file)
            for key, value in sections[name]["ros__parameters"].items():
                if key not in ("bag_path", "port"):
                    # an empty list cannot be typed by rcl: the array is then declared but unset
                    got = node.get_parameter_or(key, None).value
                    assert got == value or (value == [] and got is None), (name, key, got)
        finally:
            node.destroy_node()
