"""The robot in 3D over ROS (issue 11, item 5): /delta/robot_markers and /measured/delta/robot_markers live,
and recorded by the ``recorder``.

A synthetic measurement (a payload 0.5 kg heavier than the model's, 1 kHz, its noise) is played
under /measured; the ``plant`` (the nominal model) draws the twin, the ``monitor`` the measured
robot with the deviation at P; a ``recorder`` records both marker topics. Checked, to 1e-9 m: the
twin's rods end on its ball centres and its P is the twin's /delta/ee_position of that stamp; the
measured robot's cranks are at the measured motor angles and its measured P is the measured
/measured/delta/ee_position; the deviation arrow starts at the twin's P and ends at the twin's P
plus ``deviation_scale`` x (measured - twin); the recorded bag (decoded with rosbags) holds the
markers as published. Needs visualization_msgs (PyPI: ros-visualization-msgs): skipped without.
ROS_DOMAIN_ID 67.
"""
from __future__ import annotations

import importlib.util

import numpy as np
import pytest

if importlib.util.find_spec("visualization_msgs") is None:
    pytest.skip("visualization_msgs is not installed (PyPI: ros-visualization-msgs)", allow_module_level=True)

from delta_twin.ros.env import confine_dds_to_loopback  # noqa: E402

confine_dds_to_loopback()

from geometry_msgs.msg import PointStamped  # noqa: E402
from rosbags.highlevel import AnyReader  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from delta_twin.core import contract  # noqa: E402
from delta_twin.core.contract import CLOCK, JOINT_REFERENCE, MEASURED_PREFIX  # noqa: E402
from delta_twin.core.kinematics import arm_frames  # noqa: E402
from delta_twin.io.config import load_config  # noqa: E402
from delta_twin.ros.monitor_node import MonitorNode  # noqa: E402
from delta_twin.ros.msgconv import stamp_ns  # noqa: E402
from delta_twin.ros.plant_node import PlantNode  # noqa: E402
from delta_twin.ros.player_node import PlayerNode  # noqa: E402
from delta_twin.ros.recorder_node import RecorderNode  # noqa: E402
from delta_twin.testing.synthetic import config_with, make_measurement, write_bag  # noqa: E402
from ros_harness import MessageCollector  # noqa: E402

TOL_M = 1e-9
SCALE = 250.0
TWIN = contract.ROBOT_MARKERS
MEASURED = MEASURED_PREFIX + contract.ROBOT_MARKERS


def _xyz(p) -> np.ndarray:
    return np.array([p.x, p.y, p.z])


def _by(arr) -> dict:
    return {(m.ns, m.id): m for m in arr.markers}


def test_markers_live_and_recorded(harness_factory, tmp_path):
    m = make_measurement(config_with(effects={"payload_mass": {"mass_error_kg": 0.5}}), joint_rate_hz=1000.0,
                         tracker_rate_hz=1000.0, seed=5)
    bag = write_bag(tmp_path / "measured_bag", m)
    n = len(m.t_joints)
    h = harness_factory(67)
    col = h.add(MessageCollector("markers_collector", {
        TWIN: MarkerArray, MEASURED: MarkerArray, contract.EE_POSITION: PointStamped,
        MEASURED_PREFIX + contract.EE_POSITION: PointStamped, MEASURED_PREFIX + contract.JOINT_STATES: JointState,
        contract.DEVIATION: Float64MultiArray},
        **h.kw()))
    recorded = tmp_path / "recorded"
    recorder = h.add(RecorderNode(**h.kw(bag_path=str(recorded), topics=[TWIN, MEASURED],
                                         discovery_period_s=0.05)))
    h.add(MonitorNode(**h.kw(match_window_s=5.0, diagnose=False, deviation_scale=SCALE)))
    plant = h.add(PlantNode(**h.kw(reference_topic=MEASURED_PREFIX + JOINT_REFERENCE, wait_for_subscribers=1,
                                   settle_s=0.5)))
    h.wait_for(lambda: recorder.types.keys() >= {TWIN, MEASURED}, what="the recorder finding both marker topics")
    player = h.add(PlayerNode(**h.kw(bag_path=str(bag), topic_prefix=MEASURED_PREFIX, rate=1.0,
                                     clock_topic=MEASURED_PREFIX + CLOCK, wait_for_subscribers=2, settle_s=0.5)))
    h.wait_for(lambda: player.done and plant.runs_published == 1 and col.count(contract.DEVIATION) >= n,
               what="the loop", on_fail=lambda: f" (plant {plant.last_error!r})")
    h.wait_for(lambda: col.count(TWIN) == plant.markers_published >= 11 and col.count(MEASURED) >= 11,
               what="the markers")
    robot = load_config([]).robot
    twin_p = {stamp_ns(x.header.stamp): _xyz(x.point) for x in col.msgs[contract.EE_POSITION]}
    meas_p = {stamp_ns(x.header.stamp): _xyz(x.point) for x in col.msgs[MEASURED_PREFIX + contract.EE_POSITION]}
    meas_q = {stamp_ns(x.header.stamp): np.asarray(x.position) for x in col.msgs[MEASURED_PREFIX + contract.JOINT_STATES]}
    # the twin: rods on the balls, P the twin's P
    for arr in col.msgs[TWIN]:
        by = _by(arr)
        t = stamp_ns(arr.markers[0].header.stamp)
        balls = np.array([_xyz(p) for p in by[("twin/balls", 0)].points])
        for i in range(6):
            pts = by[("twin/rods", i)].points
            np.testing.assert_allclose(_xyz(pts[0]), balls[2 * i], rtol=0, atol=TOL_M)
            np.testing.assert_allclose(_xyz(pts[-1]), balls[2 * i + 1], rtol=0, atol=TOL_M)
        np.testing.assert_allclose(_xyz(by[("twin/tool", 0)].pose.position), twin_p[t], rtol=0, atol=TOL_M)
        assert all(mk.header.frame_id == contract.FRAME for mk in arr.markers)
    # the measurement: cranks at the measured angles, its P, the deviation arrow magnified
    u, _a = arm_frames()
    z = np.array([0.0, 0.0, 1.0])
    arrows = 0
    for arr in col.msgs[MEASURED]:
        by = _by(arr)
        t = stamp_ns(arr.markers[0].header.stamp)
        q = meas_q[t]
        tips = np.array([_xyz(p) for p in by[("measured/cranks", 0)].points])[1::2]
        for k in range(3):
            tip = robot.base_radius_m * u[k] + robot.crank_length_m * (np.cos(q[k]) * u[k] - np.sin(q[k]) * z)
            np.testing.assert_allclose(tips[k], tip, rtol=0, atol=TOL_M)
        np.testing.assert_allclose(_xyz(by[("measured/tool_measured", 0)].pose.position), meas_p[t], rtol=0, atol=TOL_M)
        arrow = by.get(("measured/deviation", 0))
        if arrow is not None:
            arrows += 1
            a, b = (_xyz(p) for p in arrow.points)
            np.testing.assert_allclose(a, twin_p[t], rtol=0, atol=TOL_M)
            np.testing.assert_allclose(b - a, SCALE * (meas_p[t] - twin_p[t]), rtol=0, atol=TOL_M)
    assert arrows == col.count(MEASURED)
    # recorded: the same markers, decoded with rosbags
    h.remove(recorder)
    with AnyReader([recorded]) as reader:
        conns = [c for c in reader.connections if c.topic in (TWIN, MEASURED)]
        got = {TWIN: [], MEASURED: []}
        for c, t_ns, raw in reader.messages(connections=conns):
            got[c.topic].append((t_ns, reader.deserialize(raw, c.msgtype)))
    assert len(got[TWIN]) == col.count(TWIN) and len(got[MEASURED]) == col.count(MEASURED)
    for t_ns, arr in got[TWIN]:
        rod = next(mk for mk in arr.markers if mk.ns == "twin/rods" and mk.id == 0)
        ball = next(mk for mk in arr.markers if mk.ns == "twin/balls").points[0]
        assert (rod.points[0].x, rod.points[0].y, rod.points[0].z) == (ball.x, ball.y, ball.z)
        assert t_ns == rod.header.stamp.sec * 10**9 + rod.header.stamp.nanosec
