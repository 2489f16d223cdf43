"""Bag I/O: our writer/reader round trip, checked again with rosbags' AnyReader and mcap's reader.

Also: bags written by the writer before it went through rosbags (tests/unit/data/) still read,
and give the same arrays as today's writer's bag of the same data.
"""
import struct
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability, QosReliability
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_typestore

from delta_twin.core.contract import (AXES, CLOCK, EE_ACCELERATION, EE_POSITION, EE_VELOCITY, FRAME, JOINT_REFERENCE,
                                      JOINT_STATES, JOINTS, LATCHED_TOPICS, MOTOR_NAMES, RUN_TOPICS, TOPIC_TYPES)
from delta_twin.core.errors import BagError, MeasurementError
from delta_twin.core.results import PlantResult
from delta_twin.core.trajectory import QuinticTrajectory
from delta_twin.io.bag import METADATA_FILE, BagReader, BagWriter, qos_profile, ros_time, stamp_ns
from delta_twin.io.measurement import MeasurementWarning, load_measurement
from delta_twin.io.records import TOPICS, write_run_bag
from delta_twin.testing.synthetic import SyntheticMeasurement, write_bag

DATA = Path(__file__).parent / "data"
T0_NS = 1_700_000_000_123_456_789  # an absolute start, as a real recording would have
EXPECTED_TOPICS = {t: TOPIC_TYPES[t] for t in RUN_TOPICS}
STREAMS = [t for t in RUN_TOPICS if t not in LATCHED_TOPICS]
VECTORS = {"r_P": (EE_POSITION, "p"), "v_P": (EE_VELOCITY, "v"), "a_P": (EE_ACCELERATION, "a")}
pytestmark = pytest.mark.filterwarnings("ignore::delta_twin.io.measurement.MeasurementWarning")


@pytest.fixture
def run():
    """A synthetic run: the quintic command at 200 Hz and random plant outputs."""
    command = QuinticTrajectory(np.radians([10, 20, 30]), np.radians([5, -5, 10]), 0.5).sample(200)
    n = len(command.t)
    rng = np.random.default_rng(1)
    result = PlantResult(command.t, command.q + 1e-3, command.dq, command.ddq,
                         *(rng.normal(size=(n, 3)) for _ in range(4)))
    return result, command


@pytest.fixture
def bag(tmp_path, run):
    result, command = run
    return write_run_bag(tmp_path / "run", result, command, t0_ns=T0_NS)


def _tree(path: Path) -> dict:
    return {p.relative_to(path): p.read_bytes() for p in path.rglob("*") if p.is_file()}


def _load(path):
    """load_measurement of a bag whose tool-point values are random (no kinematics check)."""
    return load_measurement(path, check_kinematics=False)


# -- the bags written before the writer went through rosbags (tests/unit/data/README.md) ---------
LEGACY_T0_NS = T0_NS
LEGACY_MEASUREMENT_T0_S = 1_700_000_123.25


def legacy_run():
    """The run in tests/unit/data/legacy_run_bag: 0.2 s at 50 Hz, closed-form outputs."""
    command = QuinticTrajectory(np.radians([10, 20, 30]), np.radians([5, -5, 10]), 0.2).sample(50)
    n = len(command.t)
    ramp = np.linspace(0.0, 1.0, n)[:, None]
    result = PlantResult(command.t, command.q + 1e-3, command.dq, command.ddq,
                         ramp * [1.5, -2.0, 0.25], [0.01, -0.02, -0.4] + ramp * [0.001, 0.002, -0.003],
                         ramp * [0.1, 0.2, -0.3], (1.0 - ramp) * [-4.0, 8.0, 16.0])
    return result, command


def legacy_measurement():
    """The measurement in tests/unit/data/legacy_measurement_bag: joints at 100 Hz with fixed
    jitter and no velocity (empty arrays), the position of P at 25 Hz, the command at 50 Hz."""
    command = QuinticTrajectory(np.radians([10, 20, 30]), np.radians([5, -5, 10]), 0.2).sample(50)
    t_j = np.arange(21) * 0.01 + np.tile([0.0, 0.002, -0.001, 0.003], 6)[:21] * (np.arange(21) > 0)
    ramp = t_j[:, None] / 0.2
    q = np.radians([10, 20, 30]) + ramp * np.radians([5, -5, 10])
    tau = [0.5, -1.0, 2.0] + ramp * [1.0, 2.0, -3.0]
    t_e = np.arange(6) * 0.04 + 0.001
    p = [0.01, -0.02, -0.4] + (t_e[:, None] / 0.2) * [0.001, 0.002, -0.003]
    return SyntheticMeasurement(command, t_j, q, None, tau, {"r_P": (t_e, p)}, LEGACY_MEASUREMENT_T0_S)


def _assert_same_measurement(a, b, atol=1e-12):
    assert (a.form, a.command_source, a.present, a.missing) == (b.form, b.command_source, b.present, b.missing)
    assert set(a.channels) == set(b.channels)
    assert a.t0_abs_s == b.t0_abs_s
    for name, ch in a.channels.items():
        other = b.channels[name]
        assert (ch.unit, ch.origin) == (other.unit, other.origin), name
        np.testing.assert_allclose(ch.t, other.t, rtol=0, atol=atol, err_msg=name)
        np.testing.assert_allclose(ch.values, other.values, rtol=0, atol=atol, err_msg=name)
    for key in ("t", "q", "dq", "ddq"):
        np.testing.assert_allclose(getattr(a.command, key), getattr(b.command, key), rtol=0, atol=atol,
                                   err_msg=key)


def test_legacy_run_bag_reads_as_the_new_writers_bag(tmp_path):
    legacy = DATA / "legacy_run_bag"
    result, command = legacy_run()
    new = write_run_bag(tmp_path / "new", result, command, t0_ns=LEGACY_T0_NS)
    old_reader, new_reader = BagReader(legacy), BagReader(new)
    n = len(result.t)
    assert old_reader.topics() == new_reader.topics() == {
        **{t: (EXPECTED_TOPICS[t], n) for t in STREAMS}, JOINT_REFERENCE: (EXPECTED_TOPICS[JOINT_REFERENCE], 1)}
    assert old_reader.latched_topics() == new_reader.latched_topics() == set(LATCHED_TOPICS)
    assert (old_reader.message_count, old_reader.starting_time_ns, old_reader.duration_ns) == (
        new_reader.message_count, new_reader.starting_time_ns, new_reader.duration_ns) == (
        5 * n + 1, LEGACY_T0_NS, 200_000_000)
    old, fresh = _load(legacy), _load(new)
    _assert_same_measurement(old, fresh)
    # and both are the data itself
    for k, j in enumerate(JOINTS):
        np.testing.assert_allclose(old.channels[f"q_{j}"].values, result.q[:, k], rtol=0, atol=1e-12)
        np.testing.assert_allclose(old.channels[f"T{j.upper()}"].values, result.tau[:, k], rtol=0, atol=1e-12)
    np.testing.assert_allclose(old.channels["a_P"].values, result.a, rtol=0, atol=1e-12)
    np.testing.assert_allclose(old.command.ddq, command.ddq, rtol=0, atol=1e-12)


def test_legacy_messages_reencode_to_the_same_bytes(tmp_path):
    """The old writer's CDR and ours agree byte for byte (decoded, written again, compared)."""
    legacy = BagReader(DATA / "legacy_run_bag")
    copy = tmp_path / "copy"
    with BagWriter(copy) as w:
        for topic, (msgtype, qos) in TOPICS.items():
            w.add_topic(topic, msgtype, qos)
        for topic, t_ns, msg in legacy.messages():
            w.write(topic, t_ns, msg)
    assert list(BagReader(copy).raw_messages()) == list(legacy.raw_messages())


def test_legacy_measurement_bag_reads_as_the_new_writers_bag(tmp_path):
    legacy = DATA / "legacy_measurement_bag"
    m = legacy_measurement()
    old, fresh = _load(legacy), _load(write_bag(tmp_path / "new", m))
    _assert_same_measurement(old, fresh)
    assert old.command_source == "joint_reference" and old.missing == ["v_P", "a_P"]
    assert "dq_a" not in old.channels                               # empty velocity arrays: not measured
    assert old.t0_abs_s == pytest.approx(LEGACY_MEASUREMENT_T0_S, abs=1e-6)
    np.testing.assert_allclose(old.channels["q_b"].t, m.t_joints, rtol=0, atol=1e-9)
    np.testing.assert_allclose(old.channels["TC"].values, m.tau[:, 2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(old.channels["r_P"].values, m.ee["r_P"][1], rtol=0, atol=1e-12)


# -- our writer, our reader -----------------------------------------------------------------------
def test_round_trip(bag, run):
    result, command = run
    reader = BagReader(bag)
    (_topic, _t, ref_msg), = reader.messages([JOINT_REFERENCE])
    assert stamp_ns(ref_msg.header.stamp) == T0_NS                      # the alignment stamp, exact
    m = _load(bag)
    assert m.command_source == "joint_reference" and m.missing == []
    assert m.t0_abs_s == T0_NS / 1e9
    for k, j in enumerate(JOINTS):
        for name, expected in ((f"q_{j}", result.q), (f"dq_{j}", result.dq), (f"T{j.upper()}", result.tau)):
            ch = m.channels[name]
            np.testing.assert_allclose(ch.t, result.t, rtol=0, atol=1e-9)
            np.testing.assert_array_equal(ch.values, expected[:, k])
    for name, (_topic, key) in VECTORS.items():
        np.testing.assert_allclose(m.channels[name].t, result.t, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(m.channels[name].values, getattr(result, key))
    ref = m.command
    np.testing.assert_allclose(ref.t, command.t, rtol=0, atol=1e-9)
    for name in ("q", "dq", "ddq"):
        np.testing.assert_array_equal(getattr(ref, name), getattr(command, name))


def test_columns_follow_names_and_missing_topics_are_absent(tmp_path):
    path = tmp_path / "measured"
    n = 8
    with BagWriter(path) as w:
        w.add_topic(JOINT_STATES, TOPIC_TYPES[JOINT_STATES], "sensor")
        for i in range(n):
            t = 5_000_000_000 + i * 1_000_000
            w.write(JOINT_STATES, t, {
                "header": {"stamp": ros_time(t)},
                "name": [MOTOR_NAMES[2], "extra", MOTOR_NAMES[0], MOTOR_NAMES[1]],
                "position": [0.3 + 0.01 * i, 9.0, 0.1 + 0.01 * i, 0.2 + 0.01 * i],
                "effort": [30.0, 90.0, 10.0, 20.0],  # velocity left empty: not measured
            })
    assert BagReader(path).topics() == {JOINT_STATES: (TOPIC_TYPES[JOINT_STATES], n)}
    with pytest.warns(MeasurementWarning, match="not compared: r_P, v_P, a_P"):
        m = load_measurement(path)
    assert m.command_source == "motor_angles"                           # no reference in the bag
    assert set(m.channels) == {"q_a", "q_b", "q_c", "TA", "TB", "TC"}   # no velocity, no tool point
    assert m.missing == ["r_P", "v_P", "a_P"]
    np.testing.assert_allclose(m.channels["q_a"].t, np.arange(n) * 1e-3, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(m.channels["q_a"].values, [0.1 + 0.01 * i for i in range(n)])
    np.testing.assert_array_equal([m.channels[f"q_{j}"].values[1] for j in JOINTS],
                                  [0.1 + 0.01, 0.2 + 0.01, 0.3 + 0.01])
    np.testing.assert_array_equal([m.channels[f"T{j.upper()}"].values[0] for j in JOINTS], [10.0, 20.0, 30.0])


def test_missing_motor_names_the_topic_and_sample(tmp_path):
    path = tmp_path / "bad"
    with BagWriter(path) as w:
        w.add_topic(JOINT_STATES, TOPIC_TYPES[JOINT_STATES])
        w.write(JOINT_STATES, 1, {"name": list(MOTOR_NAMES[:2]), "position": [0.0, 0.0]})
    with pytest.raises(MeasurementError, match=rf"{JOINT_STATES} sample 0 .*{MOTOR_NAMES[2]}"):
        load_measurement(path)


# -- independent readers: rosbags, mcap -----------------------------------------------------------
def test_rosbags_reads_the_same(bag, run):
    """AnyReader decodes with the definitions stored in the bag and checks them against the hashes."""
    result, command = run
    n = len(result.t)
    store = get_typestore(Stores.ROS2_JAZZY)
    with RosbagsReader(DATA / "legacy_run_bag") as legacy:
        legacy_hashes = {c.msgtype: c.digest for c in legacy.connections}
    with AnyReader([bag]) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert {t: c.msgtype for t, c in conns.items()} == EXPECTED_TOPICS
        counts = {t: c.msgcount for t, c in conns.items()}
        assert counts == {**{t: n for t in EXPECTED_TOPICS}, JOINT_REFERENCE: 1}
        for topic, c in conns.items():
            # Jazzy's RIHS01 hash, the same the old writer stored (from the ROS .json files)
            assert c.digest == store.hash_rihs01(c.msgtype) == legacy_hashes[c.msgtype]
            assert c.msgdef.data == store.generate_msgdef(c.msgtype, ros_version=2)[0]
        qos = conns[JOINT_REFERENCE].ext.offered_qos_profiles[0]
        assert (qos.depth, qos.durability, qos.reliability) == (
            1, QosDurability.TRANSIENT_LOCAL, QosReliability.RELIABLE)
        assert reader.message_count == 5 * n + 1
        assert reader.start_time == T0_NS

        got: dict = {t: [] for t in EXPECTED_TOPICS}
        for conn, t_ns, raw in reader.messages():
            got[conn.topic].append((t_ns, reader.deserialize(raw, conn.msgtype)))

    stamps = T0_NS + np.round(result.t * 1e9).astype(np.int64)
    js = got[JOINT_STATES]
    assert [t for t, _ in js] == stamps.tolist()
    assert all(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == t for t, m in js)
    assert all(list(m.name) == list(MOTOR_NAMES) for _, m in js)
    np.testing.assert_array_equal([m.position for _, m in js], result.q)
    np.testing.assert_array_equal([m.velocity for _, m in js], result.dq)
    np.testing.assert_array_equal([m.effort for _, m in js], result.tau)
    pos = got[EE_POSITION]
    assert all(m.header.frame_id == FRAME for _, m in pos)
    np.testing.assert_array_equal([[getattr(m.point, a) for a in AXES] for _, m in pos], result.p)
    vel = got[EE_VELOCITY]
    np.testing.assert_array_equal([[getattr(m.vector, a) for a in AXES] for _, m in vel], result.v)
    acc = got[EE_ACCELERATION]
    np.testing.assert_array_equal([[getattr(m.vector, a) for a in AXES] for _, m in acc], result.a)
    clock = got[CLOCK]
    assert [m.clock.sec * 10**9 + m.clock.nanosec for _, m in clock] == stamps.tolist()
    (t_ref, ref), = got[JOINT_REFERENCE]
    assert t_ref == T0_NS and list(ref.joint_names) == list(MOTOR_NAMES)
    np.testing.assert_array_equal([p.positions for p in ref.points], command.q)
    np.testing.assert_array_equal([p.velocities for p in ref.points], command.dq)
    np.testing.assert_array_equal([p.accelerations for p in ref.points], command.ddq)
    tfs = [p.time_from_start.sec * 10**9 + p.time_from_start.nanosec for p in ref.points]
    assert tfs == np.round(command.t * 1e9).astype(np.int64).tolist()


def test_mcap_reader_decodes_the_same(bag, run):
    """mcap's own reader finds the records; the CDR of /clock and the tool point decoded by hand."""
    result, _command = run
    stamps = (T0_NS + np.round(result.t * 1e9).astype(np.int64)).tolist()
    clock, points = [], []
    with open(bag / "run_0.mcap", "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        for schema, channel, message in reader.iter_messages(topics=[CLOCK, EE_POSITION], log_time_order=True):
            data = message.data
            assert data[:4] == b"\x00\x01\x00\x00"                     # CDR, little endian
            sec, nanosec = struct.unpack_from("<iI", data, 4)
            assert message.log_time == message.publish_time == sec * 10**9 + nanosec
            if channel.topic == CLOCK:
                assert schema.name == TOPIC_TYPES[CLOCK] and len(data) == 12
                clock.append(sec * 10**9 + nanosec)
                continue
            (size,) = struct.unpack_from("<I", data, 12)                # frame_id: length with its NUL
            assert data[16:16 + size] == FRAME.encode() + b"\x00"
            start = 4 + ((12 + size + 7) & ~7)                         # float64 aligned to 8 after the header
            points.append(struct.unpack_from("<3d", data, start))
            assert len(data) == start + 24
    assert clock == stamps
    np.testing.assert_array_equal(points, result.p)


def test_metadata_and_mcap_are_what_rosbag2_writes(bag, run):
    n = len(run[0].t)
    info = yaml.safe_load((bag / METADATA_FILE).read_text())["rosbag2_bagfile_information"]
    legacy = yaml.safe_load((DATA / "legacy_run_bag" / METADATA_FILE).read_text())["rosbag2_bagfile_information"]
    assert set(info) == set(legacy)                                     # the same keys as rosbag2 / the old writer
    assert info["version"] == 9
    assert info["storage_identifier"] == "mcap"
    assert info["ros_distro"] == "rosbags"                              # rosbags names itself (old: jazzy)
    assert info["custom_data"] == {"writer": "delta_twin"}              # a mapping, as rosbag2 reads it
    assert (info["compression_format"], info["compression_mode"]) == ("", "")
    assert info["message_count"] == 5 * n + 1
    assert info["starting_time"]["nanoseconds_since_epoch"] == T0_NS
    assert info["duration"]["nanoseconds"] == round(run[0].t[-1] * 1e9)
    assert info["relative_file_paths"] == ["run_0.mcap"] == [f["path"] for f in info["files"]]
    assert set(info["files"][0]) == set(legacy["files"][0])
    assert info["files"][0]["message_count"] == info["message_count"]
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    legacy_topics = {t["topic_metadata"]["name"]: t for t in legacy["topics_with_message_count"]}
    assert {k: t["topic_metadata"]["type"] for k, t in topics.items()} == EXPECTED_TOPICS
    assert topics[JOINT_STATES]["message_count"] == n
    assert topics[JOINT_REFERENCE]["message_count"] == 1
    for name, t in topics.items():
        meta = t["topic_metadata"]
        assert set(meta) == set(legacy_topics[name]["topic_metadata"])
        assert meta["serialization_format"] == "cdr"
        assert meta["type_description_hash"].startswith("RIHS01_")
        assert meta["type_description_hash"] == legacy_topics[name]["topic_metadata"]["type_description_hash"]
        (profile,) = meta["offered_qos_profiles"]
        # the very profiles the old writer wrote (history, depth, durability, infinite durations ...)
        assert profile == legacy_topics[name]["topic_metadata"]["offered_qos_profiles"][0]
        assert profile["history"] == "keep_last"
        assert profile["durability"] == ("transient_local" if name in LATCHED_TOPICS else "volatile")
        assert set(profile) >= {"depth", "reliability", "deadline", "lifespan", "liveliness",
                                "liveliness_lease_duration", "avoid_ros_namespace_conventions"}

    store = get_typestore(Stores.ROS2_JAZZY)
    with open(bag / "run_0.mcap", "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
    assert {summary.schemas[c.schema_id].name for c in summary.channels.values()} == set(EXPECTED_TOPICS.values())
    assert summary.statistics.message_count == 5 * n + 1
    for channel in summary.channels.values():
        schema = summary.schemas[channel.schema_id]
        assert channel.message_encoding == "cdr"
        assert schema.encoding == "ros2msg"
        assert schema.data.decode() == store.generate_msgdef(schema.name, ros_version=2)[0]
        qos = yaml.safe_load(channel.metadata["offered_qos_profiles"])
        assert qos == topics[channel.topic]["topic_metadata"]["offered_qos_profiles"]
    joint_state = store.generate_msgdef(TOPIC_TYPES[JOINT_STATES], ros_version=2)[0]
    assert "MSG: std_msgs/Header" in joint_state and "MSG: builtin_interfaces/Time" in joint_state


def test_reader_api(bag, run):
    n = len(run[0].t)
    reader = BagReader(bag)
    assert reader.topics()[JOINT_STATES] == (TOPIC_TYPES[JOINT_STATES], n)
    topic, t_ns, msg = next(reader.messages([EE_POSITION]))
    assert (topic, t_ns, msg.header.stamp.sec) == (EE_POSITION, T0_NS, T0_NS // 10**9)
    raw = list(reader.raw_messages([CLOCK]))
    assert len(raw) == n and raw[0][:3] == (CLOCK, TOPIC_TYPES[CLOCK], T0_NS)
    assert isinstance(raw[0][3], bytes)
    assert reader.latched_topics() == set(LATCHED_TOPICS)
    assert reader.offered_qos(JOINT_REFERENCE) == [qos_profile("latched")]
    assert reader.offered_qos(JOINT_STATES) == [qos_profile("reliable")]


def test_raw_copy_gives_the_same_bag_content(bag, tmp_path):
    src = BagReader(bag)
    copy = tmp_path / "copy"
    with BagWriter(copy) as w:
        for topic, (msgtype, qos) in TOPICS.items():
            w.add_topic(topic, msgtype, qos)
        for topic, _msgtype, t_ns, cdr in src.raw_messages():
            w.write_raw(topic, t_ns, cdr)
    assert list(BagReader(copy).raw_messages()) == list(src.raw_messages())


# -- failures ---------------------------------------------------------------------------------------
def test_failed_write_leaves_nothing(tmp_path):
    path = tmp_path / "failed"
    with pytest.raises(RuntimeError, match="simulated"):
        with BagWriter(path) as w:
            w.add_topic(CLOCK, TOPIC_TYPES[CLOCK])
            w.write(CLOCK, 1, {"clock": ros_time(1)})
            assert list(tmp_path.iterdir())[0].name.startswith("failed.partial-")   # built beside the name
            raise RuntimeError("simulated failure")
    assert not path.exists()
    assert list(tmp_path.iterdir()) == []


def test_existing_bag_is_not_overwritten(bag, run):
    result, command = run
    before = _tree(bag)
    with pytest.raises(BagError, match="exists already, not overwriting"):
        write_run_bag(bag, result, None)
    assert _tree(bag) == before
    with pytest.raises(RuntimeError):  # a failing overwrite keeps the old bag too
        with BagWriter(bag, overwrite=True) as w:
            w.add_topic(CLOCK, TOPIC_TYPES[CLOCK])
            raise RuntimeError("simulated failure")
    assert _tree(bag) == before
    write_run_bag(bag, result, None, overwrite=True)
    assert JOINT_REFERENCE not in BagReader(bag).topics()
    assert _load(bag).command_source == "motor_angles"                  # no command in the new bag
    assert sorted(p.name for p in bag.parent.iterdir()) == ["run"]


def test_overwrite_refuses_what_is_not_a_bag(tmp_path, run):
    folder = tmp_path / "notes"
    folder.mkdir()
    (folder / "keep.txt").write_text("precious")
    with pytest.raises(BagError, match="not a rosbag2 bag"):
        write_run_bag(folder, run[0], None, overwrite=True)
    assert (folder / "keep.txt").read_text() == "precious"


def test_not_a_bag(tmp_path):
    folder = tmp_path / "plain"
    folder.mkdir()
    with pytest.raises(BagError, match="no metadata.yaml") as err:
        BagReader(folder)
    assert str(folder) in str(err.value)
    with pytest.raises(BagError, match="does not exist"):
        BagReader(tmp_path / "nowhere")
    (tmp_path / "file.mcap").write_bytes(b"")
    with pytest.raises(BagError, match="not a directory"):
        BagReader(tmp_path / "file.mcap")
    (folder / METADATA_FILE).write_text("just: text\n")
    with pytest.raises(BagError, match="rosbag2_bagfile_information"):
        BagReader(folder)


@pytest.mark.parametrize("keep", [0.5, 0.99])
def test_truncated_mcap(bag, keep):
    mcap = bag / "run_0.mcap"
    data = mcap.read_bytes()
    mcap.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(BagError, match="run_0.mcap") as err:
        list(BagReader(bag).messages())
    assert str(bag) in str(err.value)
    with pytest.raises(MeasurementError, match="run_0.mcap"):
        load_measurement(bag)


def test_missing_mcap(bag):
    (bag / "run_0.mcap").unlink()
    with pytest.raises(BagError, match="missing run_0.mcap") as err:
        BagReader(bag)
    assert str(bag) in str(err.value)


def test_write_errors_name_the_topic(tmp_path):
    with BagWriter(tmp_path / "errors") as w:
        w.add_topic(JOINT_STATES, TOPIC_TYPES[JOINT_STATES])
        with pytest.raises(BagError, match=rf"{JOINT_STATES} .*no field 'postion'"):
            w.write(JOINT_STATES, 0, {"name": [MOTOR_NAMES[0]], "postion": [1.0]})
        with pytest.raises(BagError, match=rf"{JOINT_STATES} .*header.*no field 'stamps'"):
            w.write(JOINT_STATES, 0, {"header": {"stamps": ros_time(0)}})
        with pytest.raises(BagError, match=rf"{JOINT_STATES} .*position: not a sequence of float64"):
            w.write(JOINT_STATES, 0, {"position": ["one"]})
        with pytest.raises(BagError, match=rf"{JOINT_STATES} .*header.frame_id: needs a string"):
            w.write(JOINT_STATES, 0, {"header": {"frame_id": 3}})
        with pytest.raises(BagError, match="/nowhere was not added"):
            w.write("/nowhere", 0, {})
        with pytest.raises(BagError, match="no message definition for foo_msgs/msg/Bar"):
            w.add_topic("/bar", "foo_msgs/msg/Bar")
        with pytest.raises(BagError, match="unknown qos preset"):
            w.add_topic(CLOCK, TOPIC_TYPES[CLOCK], "fast")
        w.add_topic(CLOCK, TOPIC_TYPES[CLOCK])
        with pytest.raises(BagError, match="non-negative"):
            w.write(CLOCK, -1, {"clock": ros_time(0)})
        with pytest.raises(BagError, match=r"clock.sec: not a valid int32: .* is outside"):
            w.write(CLOCK, 0, {"clock": {"sec": 2**31}})
    assert BagReader(tmp_path / "errors").topics()[JOINT_STATES][1] == 0


def test_a_type_jazzy_lacks_decodes_from_the_bags_definition(tmp_path):
    """A bag from elsewhere (here written by rosbags itself) with a custom type still decodes."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import get_types_from_msg

    msgtype, msgdef = "acme_msgs/msg/Sample", "std_msgs/Header header\nfloat64[] values\nstring label\n"
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(msgdef, msgtype))
    Sample, Header, Time = (store.types[t] for t in (msgtype, "std_msgs/msg/Header", "builtin_interfaces/msg/Time"))
    path = tmp_path / "acme"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/acme", msgtype, typestore=store)
        for i in range(3):
            msg = Sample(Header(Time(sec=i, nanosec=5), FRAME), np.array([0.5 * i, -1.0]), f"s{i}")
            w.write(conn, i * 10**9 + 5, store.serialize_cdr(msg, msgtype))
    reader = BagReader(path)
    assert reader.topics() == {"/acme": (msgtype, 3)}
    got = list(reader.messages())
    assert [t for _topic, t, _m in got] == [i * 10**9 + 5 for i in range(3)]
    assert [m.label for *_rest, m in got] == ["s0", "s1", "s2"]
    np.testing.assert_array_equal([m.values for *_rest, m in got], [[0.0, -1.0], [0.5, -1.0], [1.0, -1.0]])
    assert all(m.header.frame_id == FRAME and stamp_ns(m.header.stamp) == t for _topic, t, m in got)


def test_leftovers_of_a_killed_writer_are_cleaned_at_the_next_bag(tmp_path):
    """A writer killed outright leaves <name>.partial-<pid>-*; the next writer of that bag removes it
    (and puts back an old bag a killed commit had moved away), but never a live writer's."""
    import os

    from delta_twin.core.contract import CLOCK, TOPIC_TYPES
    from delta_twin.io.bag import BagWriter

    dead = 2 ** 22 + 7                         # above Linux's largest pid (pid_max <= 2^22): no process has it
    (tmp_path / f"run.partial-{dead}-deadbeef").mkdir()
    (tmp_path / f"run.partial-{os.getppid()}-cafecafe").mkdir()           # alive: not ours to remove
    old = tmp_path / "run.old-12345678"
    old.mkdir()
    (old / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    with BagWriter(tmp_path / "run", overwrite=True) as bag:
        bag.add_topic(CLOCK, TOPIC_TYPES[CLOCK])
        bag.write(CLOCK, 1, {"clock": {"sec": 0, "nanosec": 1}})
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["run", f"run.partial-{os.getppid()}-cafecafe"]
