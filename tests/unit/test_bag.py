"""Bag I/O: our writer/reader round trip, checked again with the independent rosbags library."""
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_typestore

from delta_twin.io.bag import BagReader, BagWriter, ros_time
from delta_twin.core.errors import BagError, MeasurementError
from delta_twin.io.msgdefs import MSGDEFS, TYPE_HASHES
from delta_twin.io.records import TOPICS, read_run_bag, write_run_bag
from delta_twin.core.results import PlantResult
from delta_twin.core.trajectory import QuinticTrajectory

T0_NS = 1_700_000_000_123_456_789  # an absolute start, as a real recording would have
EXPECTED_TOPICS = {
    "/joint_states": "sensor_msgs/msg/JointState",
    "/delta/ee_position": "geometry_msgs/msg/PointStamped",
    "/delta/ee_velocity": "geometry_msgs/msg/Vector3Stamped",
    "/delta/ee_acceleration": "geometry_msgs/msg/Vector3Stamped",
    "/delta/joint_reference": "trajectory_msgs/msg/JointTrajectory",
    "/clock": "rosgraph_msgs/msg/Clock",
}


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


def test_round_trip(bag, run):
    result, command = run
    data = read_run_bag(bag)
    assert data["t0_ns"] == T0_NS
    js = data["joint_states"]
    np.testing.assert_allclose(js["t"], result.t, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(js["position"], result.q)
    np.testing.assert_array_equal(js["velocity"], result.dq)
    np.testing.assert_array_equal(js["effort"], result.tau)
    for key, expected in (("ee_position", result.p), ("ee_velocity", result.v),
                          ("ee_acceleration", result.a)):
        np.testing.assert_allclose(data[key]["t"], result.t, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(data[key]["xyz"], expected)
    ref = data["joint_reference"]
    np.testing.assert_allclose(ref.t, command.t, rtol=0, atol=1e-9)
    for name in ("q", "dq", "ddq"):
        np.testing.assert_array_equal(getattr(ref, name), getattr(command, name))


def test_columns_follow_names_and_missing_topics_are_absent(tmp_path):
    path = tmp_path / "measured"
    with BagWriter(path) as w:
        w.add_topic("/joint_states", "sensor_msgs/msg/JointState", "sensor")
        for i in range(3):
            t = 5_000_000_000 + i * 1_000_000
            w.write("/joint_states", t, {
                "header": {"stamp": ros_time(t)},
                "name": ["motor_c", "extra", "motor_a", "motor_b"],
                "position": [3.0 + i, 9.0, 1.0 + i, 2.0 + i],
                "effort": [30.0, 90.0, 10.0, 20.0],  # velocity left empty: not measured
            })
    data = read_run_bag(path)
    assert set(data) == {"t0_ns", "joint_states", "joint_reference"}
    assert data["joint_reference"] is None
    js = data["joint_states"]
    np.testing.assert_allclose(js["t"], [0.0, 1e-3, 2e-3], atol=1e-12)
    np.testing.assert_array_equal(js["position"][:, 0], [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(js["position"][1], [2.0, 3.0, 4.0])
    np.testing.assert_array_equal(js["effort"][0], [10.0, 20.0, 30.0])
    assert np.isnan(js["velocity"]).all()


def test_missing_motor_names_the_topic_and_sample(tmp_path):
    path = tmp_path / "bad"
    with BagWriter(path) as w:
        w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        w.write("/joint_states", 1, {"name": ["motor_a", "motor_b"], "position": [0.0, 0.0]})
    with pytest.raises(MeasurementError, match=r"/joint_states sample 0 .*motor_c"):
        read_run_bag(path)


def test_rosbags_reads_the_same(bag, run):
    result, command = run
    n = len(result.t)
    store = get_typestore(Stores.ROS2_JAZZY)
    with RosbagsReader(bag) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert {t: c.msgtype for t, c in conns.items()} == EXPECTED_TOPICS
        counts = {t: c.msgcount for t, c in conns.items()}
        assert counts == {**{t: n for t in EXPECTED_TOPICS}, "/delta/joint_reference": 1}
        for topic, c in conns.items():
            assert c.digest == TYPE_HASHES[c.msgtype] == store.hash_rihs01(c.msgtype)
            assert c.msgdef.data == MSGDEFS[c.msgtype]
        qos = conns["/delta/joint_reference"].ext.offered_qos_profiles[0]
        assert (qos.depth, qos.durability.name, qos.reliability.name) == (
            1, "TRANSIENT_LOCAL", "RELIABLE")
        assert reader.message_count == 5 * n + 1
        assert reader.start_time == T0_NS

        got: dict = {t: [] for t in EXPECTED_TOPICS}
        for conn, t_ns, raw in reader.messages():
            got[conn.topic].append((t_ns, store.deserialize_cdr(raw, conn.msgtype)))

    stamps = T0_NS + np.round(result.t * 1e9).astype(np.int64)
    js = got["/joint_states"]
    assert [t for t, _ in js] == stamps.tolist()
    assert all(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == t for t, m in js)
    assert all(list(m.name) == ["motor_a", "motor_b", "motor_c"] for _, m in js)
    np.testing.assert_array_equal([m.position for _, m in js], result.q)
    np.testing.assert_array_equal([m.velocity for _, m in js], result.dq)
    np.testing.assert_array_equal([m.effort for _, m in js], result.tau)
    pos = got["/delta/ee_position"]
    assert all(m.header.frame_id == "base" for _, m in pos)
    np.testing.assert_array_equal([(m.point.x, m.point.y, m.point.z) for _, m in pos], result.p)
    acc = got["/delta/ee_acceleration"]
    np.testing.assert_array_equal([(m.vector.x, m.vector.y, m.vector.z) for _, m in acc], result.a)
    clock = got["/clock"]
    assert [m.clock.sec * 10**9 + m.clock.nanosec for _, m in clock] == stamps.tolist()
    (t_ref, ref), = got["/delta/joint_reference"]
    assert t_ref == T0_NS and list(ref.joint_names) == ["motor_a", "motor_b", "motor_c"]
    np.testing.assert_array_equal([p.positions for p in ref.points], command.q)
    np.testing.assert_array_equal([p.accelerations for p in ref.points], command.ddq)
    tfs = [p.time_from_start.sec * 10**9 + p.time_from_start.nanosec for p in ref.points]
    assert tfs == np.round(command.t * 1e9).astype(np.int64).tolist()


def test_metadata_and_mcap_are_what_rosbag2_writes(bag, run):
    n = len(run[0].t)
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9
    assert info["storage_identifier"] == "mcap"
    assert info["ros_distro"] == "jazzy"
    assert (info["compression_format"], info["compression_mode"]) == ("", "")
    assert info["message_count"] == 5 * n + 1
    assert info["starting_time"]["nanoseconds_since_epoch"] == T0_NS
    assert info["duration"]["nanoseconds"] == round(run[0].t[-1] * 1e9)
    assert info["relative_file_paths"] == ["run_0.mcap"] == [f["path"] for f in info["files"]]
    assert info["files"][0]["message_count"] == info["message_count"]
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert {k: t["topic_metadata"]["type"] for k, t in topics.items()} == EXPECTED_TOPICS
    assert topics["/joint_states"]["message_count"] == n
    assert topics["/delta/joint_reference"]["message_count"] == 1
    for name, t in topics.items():
        meta = t["topic_metadata"]
        assert meta["serialization_format"] == "cdr"
        assert meta["type_description_hash"].startswith("RIHS01_")
        (profile,) = meta["offered_qos_profiles"]
        assert profile["history"] == "keep_last"
        assert profile["durability"] == ("transient_local" if name == "/delta/joint_reference"
                                         else "volatile")
        assert set(profile) >= {"depth", "reliability", "deadline", "lifespan", "liveliness",
                                "liveliness_lease_duration", "avoid_ros_namespace_conventions"}

    with open(bag / "run_0.mcap", "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
    for channel in summary.channels.values():
        schema = summary.schemas[channel.schema_id]
        assert channel.message_encoding == "cdr"
        assert schema.encoding == "ros2msg"
        assert schema.data.decode() == MSGDEFS[schema.name]
        qos = yaml.safe_load(channel.metadata["offered_qos_profiles"])
        assert qos == topics[channel.topic]["topic_metadata"]["offered_qos_profiles"]
    assert "MSG: std_msgs/Header" in MSGDEFS["sensor_msgs/msg/JointState"]


def test_reader_api(bag, run):
    n = len(run[0].t)
    reader = BagReader(bag)
    assert reader.topics()["/joint_states"] == ("sensor_msgs/msg/JointState", n)
    topic, t_ns, msg = next(reader.messages(["/delta/ee_position"]))
    assert (topic, t_ns, msg.header.stamp.sec) == ("/delta/ee_position", T0_NS, T0_NS // 10**9)
    raw = list(reader.raw_messages(["/clock"]))
    assert len(raw) == n and raw[0][:3] == ("/clock", "rosgraph_msgs/msg/Clock", T0_NS)
    assert isinstance(raw[0][3], bytes)


def test_raw_copy_gives_the_same_bag_content(bag, tmp_path):
    src = BagReader(bag)
    copy = tmp_path / "copy"
    with BagWriter(copy) as w:
        for topic, (msgtype, qos, _key) in TOPICS.items():
            w.add_topic(topic, msgtype, qos)
        for topic, _msgtype, t_ns, cdr in src.raw_messages():
            w.write_raw(topic, t_ns, cdr)
    assert list(BagReader(copy).raw_messages()) == list(src.raw_messages())


def test_failed_write_leaves_nothing(tmp_path):
    path = tmp_path / "failed"
    with pytest.raises(RuntimeError, match="simulated"):
        with BagWriter(path) as w:
            w.add_topic("/clock", "rosgraph_msgs/msg/Clock")
            w.write("/clock", 1, {"clock": ros_time(1)})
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
            w.add_topic("/clock", "rosgraph_msgs/msg/Clock")
            raise RuntimeError("simulated failure")
    assert _tree(bag) == before
    write_run_bag(bag, result, None, overwrite=True)
    assert read_run_bag(bag)["joint_reference"] is None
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
    (folder / "metadata.yaml").write_text("just: text\n")
    with pytest.raises(BagError, match="rosbag2_bagfile_information"):
        BagReader(folder)


@pytest.mark.parametrize("keep", [0.5, 0.99])
def test_truncated_mcap(bag, keep):
    mcap = bag / "run_0.mcap"
    data = mcap.read_bytes()
    mcap.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(BagError, match="run_0.mcap") as err:
        read_run_bag(bag)
    assert str(bag) in str(err.value)


def test_missing_mcap(bag):
    (bag / "run_0.mcap").unlink()
    with pytest.raises(BagError, match="missing run_0.mcap") as err:
        BagReader(bag)
    assert str(bag) in str(err.value)


def test_write_errors_name_the_topic(tmp_path):
    with BagWriter(tmp_path / "errors") as w:
        w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        with pytest.raises(BagError, match=r"/joint_states .*no field 'postion'"):
            w.write("/joint_states", 0, {"name": ["motor_a"], "postion": [1.0]})
        with pytest.raises(BagError, match=r"/joint_states .*header.*no field 'stamps'"):
            w.write("/joint_states", 0, {"header": {"stamps": ros_time(0)}})
        with pytest.raises(BagError, match="/nowhere was not added"):
            w.write("/nowhere", 0, {})
        with pytest.raises(BagError, match="no message definition for foo_msgs/msg/Bar"):
            w.add_topic("/bar", "foo_msgs/msg/Bar")
        with pytest.raises(BagError, match="unknown qos preset"):
            w.add_topic("/clock", "rosgraph_msgs/msg/Clock", "fast")
        w.add_topic("/clock", "rosgraph_msgs/msg/Clock")
        with pytest.raises(BagError, match="non-negative"):
            w.write("/clock", -1, {"clock": ros_time(0)})
    assert BagReader(tmp_path / "errors").topics()["/joint_states"][1] == 0
