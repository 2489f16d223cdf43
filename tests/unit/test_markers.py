"""The robot drawn in 3D (core.drawing) as it lands in a run's bag (io.records.write_run_bag).

The markers are decoded with rosbags (not our reader) and checked against the geometry: every
rod's ends on the ball centres drawn, the crank-side balls on the crank tips +- s/2 a_k, every
rod of length L, the platform's sockets on the platform-side balls, P where the closed-form
kinematics puts it, to 1e-9 m. The run is a made-up PlantResult (the kinematics of a quintic
motion, no plant run): the rigid robot, drawn in closed form from the motor angles.
"""
from __future__ import annotations

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from delta_twin.core.contract import FRAME, JOINT_STATES, ROBOT_MARKERS, TOPIC_TYPES
from delta_twin.core.drawing import (ARROW, CYLINDER, LINE_LIST, LINE_STRIP, SPHERE, SPHERE_LIST, RobotPose, bent,
                                     deviation_level, deviation_marker, robot_markers)
from delta_twin.core.kinematics import DeltaKinematics, arm_frames
from delta_twin.core.results import PlantResult
from delta_twin.core.trajectory import QuinticTrajectory
from delta_twin.io.config import load_config
from delta_twin.io.records import marker_indices, write_run_bag

TOL_M = 1e-9
RATE_HZ = 1000.0


@pytest.fixture(scope="module")
def kinematic_run():
    cfg = load_config([])
    command = QuinticTrajectory.from_config(cfg).sample(RATE_HZ)
    kin = DeltaKinematics(cfg.robot)
    p, v, a = kin.motion(command.q, command.dq, command.ddq)
    result = PlantResult(t=command.t, q=command.q, dq=command.dq, ddq=command.ddq,
                         tau=np.zeros_like(command.q), p=p, v=v, a=a)
    return cfg, command, result, kin


def _xyz(p) -> np.ndarray:
    return np.array([p.x, p.y, p.z])


def _decoded(bag):
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic in (ROBOT_MARKERS, JOINT_STATES)]
        assert {c.topic: c.msgtype for c in conns}[ROBOT_MARKERS] == TOPIC_TYPES[ROBOT_MARKERS]
        out = {ROBOT_MARKERS: [], JOINT_STATES: []}
        for conn, t_ns, raw in reader.messages(connections=conns):
            out[conn.topic].append((t_ns, reader.deserialize(raw, conn.msgtype)))
    return out


def test_markers_in_a_run_bag_draw_the_kinematics(tmp_path, kinematic_run):
    cfg, command, result, kin = kinematic_run
    robot = cfg.robot
    t0_ns = 1_700_000_000_123_456_789
    bag = write_run_bag(tmp_path / "run", result, command, robot=robot, t0_ns=t0_ns)
    got = _decoded(bag)
    joints = {t: m for t, m in got[JOINT_STATES]}
    arrays = got[ROBOT_MARKERS]
    # 50 Hz of sim time over 0.2 s, plus the last sample: 11 frames, each stamped as its sample
    assert len(arrays) == len(marker_indices(result.t)) == 11
    u, a = arm_frames()
    z = np.array([0.0, 0.0, 1.0])
    for t_ns, arr in arrays:
        q = np.asarray(joints[t_ns].position)             # the sample drawn: the joint state of that stamp
        by = {}
        for m in arr.markers:
            assert m.header.frame_id == FRAME and m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == t_ns
            assert m.pose.orientation.w == 1.0
            by[(m.ns, m.id)] = m
        balls = np.array([_xyz(p) for p in by[("twin/balls", 0)].points])
        assert by[("twin/balls", 0)].type == SPHERE_LIST and balls.shape == (12, 3)
        tips = np.array([_xyz(p) for p in by[("twin/cranks", 0)].points])[1::2]
        assert by[("twin/cranks", 0)].type == LINE_LIST
        for k in range(3):
            tip = robot.base_radius_m * u[k] + robot.crank_length_m * (np.cos(q[k]) * u[k] - np.sin(q[k]) * z)
            np.testing.assert_allclose(tips[k], tip, rtol=0, atol=TOL_M)
        for i in range(6):
            rod = by[("twin/rods", i)]
            assert rod.type == LINE_STRIP
            ends = np.array([_xyz(p) for p in rod.points])
            # the rod's ends on the ball centres, the crank-side one at the tip +- s/2 a_k
            np.testing.assert_allclose(ends[0], balls[2 * i], rtol=0, atol=TOL_M)
            np.testing.assert_allclose(ends[-1], balls[2 * i + 1], rtol=0, atol=TOL_M)
            k, side = divmod(i, 2)
            expected = tips[k] + (1.0 if side == 0 else -1.0) * robot.rod_spacing_m / 2 * a[k]
            np.testing.assert_allclose(ends[0], expected, rtol=0, atol=TOL_M)
            assert np.linalg.norm(ends[-1] - ends[0]) == pytest.approx(robot.rod_length_m, abs=TOL_M)
        # P where the closed-form kinematics puts it, the platform's sockets on its balls
        p = kin.forward(q)
        tool = by[("twin/tool", 0)]
        assert tool.type == SPHERE
        np.testing.assert_allclose(_xyz(tool.pose.position), p, rtol=0, atol=TOL_M)
        plat = np.array([_xyz(x) for x in by[("twin/platform", 0)].points])
        np.testing.assert_allclose(plat[:6], balls[1::2], rtol=0, atol=TOL_M)
        np.testing.assert_allclose(plat[6], plat[0], rtol=0, atol=0)           # closed
        payload = by[("twin/payload", 0)]
        assert payload.type == CYLINDER
        np.testing.assert_allclose(_xyz(payload.pose.position),
                                   p - kin.tool - [0, 0, robot.payload_height_m / 2], rtol=0, atol=TOL_M)
        assert ("twin/clearance", 0) not in by                                # every ball on its centre


def test_a_bag_without_robot_has_no_markers(tmp_path, kinematic_run):
    _cfg, command, result, _kin = kinematic_run
    with AnyReader([write_run_bag(tmp_path / "plain", result, command)]) as reader:
        assert ROBOT_MARKERS not in {c.topic for c in reader.connections}


def test_plant_bodies_override_the_closed_form(kinematic_run):
    """A row with the plant's bodies (a ball off its socket, a bent rod) is drawn as the plant says:
    rod ends on those balls, the offset drawn magnified from the socket, the bend magnified."""
    cfg, _command, result, _kin = kinematic_run
    rigid = RobotPose.rigid(cfg.robot, result.q[50])
    balls = rigid.balls.copy()
    balls[3] += [1e-4, 0.0, 0.0]                          # rod A3's platform-side ball, 0.1 mm off
    nodes = [np.array(rigid.balls[2 * i:2 * i + 2]) for i in range(6)]
    chord = balls[3] - balls[2]
    normal = np.cross(chord, [0.0, 0.0, 1.0])
    mid = 0.5 * (balls[2] + balls[3]) + 2e-5 * normal / np.linalg.norm(normal)     # bent 20 um sideways
    nodes[1] = np.array([balls[2], mid, balls[3]])
    pose = RobotPose.from_row(cfg.robot, {"q": result.q[50], "p": result.p[50], "balls": balls,
                                          "sockets": rigid.sockets, "rod_nodes": nodes})
    by = {(m["ns"], m["id"]): m for m in robot_markers(pose, 0, deformation_scale=100.0)}
    pts = np.array([[p["x"], p["y"], p["z"]] for p in by[("twin/rods", 1)]["points"]])
    np.testing.assert_allclose(pts[0], balls[2], rtol=0, atol=TOL_M)
    np.testing.assert_allclose(pts[-1], balls[3], rtol=0, atol=TOL_M)
    chord_mid = 0.5 * (balls[2] + balls[3])
    np.testing.assert_allclose(pts[1] - chord_mid, 100 * (mid - chord_mid), rtol=0, atol=TOL_M)
    gap = np.array([[p["x"], p["y"], p["z"]] for p in by[("twin/clearance", 0)]["points"]]).reshape(12, 2, 3)
    np.testing.assert_allclose(gap[3, 1] - gap[3, 0], [1e-2, 0.0, 0.0], rtol=0, atol=TOL_M)
    assert np.all(gap[[0, 1, 2, 4], 1] == gap[[0, 1, 2, 4], 0])
    np.testing.assert_array_equal(bent(nodes[0], 100.0), nodes[0])        # a straight rod stays as it is


def test_deviation_arrow_magnified_and_coloured():
    p = np.array([0.0, 0.0, -0.5])
    e = np.array([3e-5, 0.0, 4e-5])                        # |e| = 50 um
    m = deviation_marker(p, p + e, 7, noise_floor_m=1e-5, scale=200.0)
    assert m["type"] == ARROW
    a, b = ([q["x"], q["y"], q["z"]] for q in m["points"])
    np.testing.assert_allclose(np.subtract(b, a), 200.0 * e, rtol=0, atol=1e-12)
    assert m["color"]["r"] > 0.8 and m["color"]["g"] < 0.2              # 5 x the noise floor: red
    assert deviation_level(e, 1e-5) == 2 and deviation_level(e, 3e-5) == 1 and deviation_level(e, 1e-4) == 0
    assert deviation_level(e, None) is None
    grey = deviation_marker(p, p + e, 7)
    assert grey["color"]["r"] == grey["color"]["g"] == grey["color"]["b"]


def test_robot_view_renders_a_bag(tmp_path, kinematic_run):
    """study.robot_view: the bag's markers drawn with matplotlib (the README's picture)."""
    from delta_twin.study.robot_view import marker_frames, render_robot_view

    cfg, command, result, _kin = kinematic_run
    bag = write_run_bag(tmp_path / "run", result, command, robot=cfg.robot)
    frames = marker_frames(bag)
    assert list(frames) == [ROBOT_MARKERS] and len(frames[ROBOT_MARKERS]) == 11
    png = render_robot_view(bag, tmp_path / "view.png", frames=3)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    with pytest.raises(ValueError, match="no /delta/robot_markers"):
        marker_frames(write_run_bag(tmp_path / "plain", result, command))
