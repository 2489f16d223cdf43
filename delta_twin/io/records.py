"""A plant run as the project's ROS topics in a rosbag2 bag (``write_run_bag``).

The topics and units are the measurement contract (shared/measurement-format.md), so a bag of a
simulated run and a bag recorded on the real robot read the same way: back as arrays through
``delta_twin.io.measurement.load_measurement`` (or ``delta_twin.io.bag.BagReader`` for the
messages themselves). Stamps are sim time: t0_ns + sample time; log time = stamp.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from delta_twin.core.contract import (AXES, CLOCK, EE_ACCELERATION, EE_POSITION, EE_VELOCITY, FRAME, JOINT_REFERENCE,
                                      JOINT_STATES, LATCHED_TOPICS, MOTOR_NAMES, ROBOT_MARKERS, RUN_TOPICS,
                                      TOPIC_TYPES)
from delta_twin.core.drawing import (DEFAULT_DEFORMATION_SCALE, DEFAULT_MARKER_RATE_HZ, RobotPose,  # noqa: F401
                                    marker_indices, robot_markers)
from delta_twin.core.kinematics import DeltaKinematics
from delta_twin.core.robot import RobotParams
from delta_twin.core.results import PlantResult
from delta_twin.core.trajectory import JointCommand
from delta_twin.io.bag import BagWriter, ros_time

#: topic -> (message type, bag QoS preset) of a run's topics, in bag order; the command is latched
TOPICS = {t: (TOPIC_TYPES[t], "latched" if t in LATCHED_TOPICS else "reliable") for t in RUN_TOPICS}
_NS = 1_000_000_000


def _ns(t_s) -> np.ndarray:
    return np.round(np.asarray(t_s, dtype=float) * _NS).astype(np.int64)


def _xyz(v) -> dict:
    return {axis: float(x) for axis, x in zip(AXES, v)}


def run_poses(robot: RobotParams, result: PlantResult, indices) -> list[RobotPose]:
    """The robot's pose at the given samples of a run: the plant's bodies where it kept them
    (``info['balls_m']``.. : bent rods, clearance offsets), else the rigid closed form from q, with P."""
    kin = DeltaKinematics(robot)
    info = result.info or {}
    drawn = info.get("bodies_drawn") or {}      # a plant that keeps its bodies at the drawn samples only
    at = {int(i): j for j, i in enumerate(np.asarray(drawn.get("index", []), dtype=int))}
    poses = []
    for i in indices:
        row = {"q": result.q[i], "p": result.p[i]}
        for key in ("balls", "sockets", "rod_nodes"):
            if f"{key}_m" in info:
                row[key] = info[f"{key}_m"][i]
            elif int(i) in at:
                row[key] = drawn[f"{key}_m"][at[int(i)]]
        poses.append(RobotPose.from_row(robot, row, kin))
    return poses


def write_run_bag(path: str | os.PathLike, result: PlantResult, command: JointCommand | None, *,
                  overwrite: bool = False, t0_ns: int = 0, robot: RobotParams | None = None,
                  marker_rate_hz: float = DEFAULT_MARKER_RATE_HZ,
                  deformation_scale: float = DEFAULT_DEFORMATION_SCALE) -> Path:
    """Record a plant run (and the command it followed) as a bag at path; returns path.

    The command goes out as one latched JointTrajectory stamped t0_ns whose time_from_start
    are the command's own times, so load_measurement, which aligns on that stamp, gives back
    the original times (to the nanosecond of the stamps). With ``robot`` (its geometry) the
    bag also holds the robot drawn in 3D on /delta/robot_markers (visualization_msgs/MarkerArray,
    frame `base`; core.drawing) at ``marker_rate_hz`` of sim time, stamped as the samples drawn.
    """
    n = len(result.t)
    for name in ("q", "dq", "tau", "p", "v", "a"):
        shape = np.shape(getattr(result, name))
        if shape != (n, 3):
            raise ValueError(f"PlantResult.{name} must have shape ({n}, 3), got {shape}")
    stamps = int(t0_ns) + _ns(result.t)
    names = list(MOTOR_NAMES)
    with BagWriter(path, overwrite=overwrite) as bag:
        for topic, (msgtype, qos) in TOPICS.items():
            if topic != JOINT_REFERENCE or command is not None:
                bag.add_topic(topic, msgtype, qos)
        drawn = {}
        if robot is not None:
            bag.add_topic(ROBOT_MARKERS, TOPIC_TYPES[ROBOT_MARKERS], "reliable")
            idx = marker_indices(result.t, marker_rate_hz)
            drawn = dict(zip(idx.tolist(), run_poses(robot, result, idx)))
        if command is not None:
            bag.write(JOINT_REFERENCE, int(t0_ns), {
                "header": {"stamp": ros_time(t0_ns), "frame_id": ""},
                "joint_names": names,
                "points": [
                    {"positions": q, "velocities": dq, "accelerations": ddq,
                     "time_from_start": ros_time(t)}
                    for q, dq, ddq, t in zip(command.q, command.dq, command.ddq, _ns(command.t))
                ],
            })
        for i, t in enumerate(stamps.tolist()):
            stamp = ros_time(t)
            bag.write(CLOCK, t, {"clock": stamp})
            bag.write(JOINT_STATES, t, {
                "header": {"stamp": stamp, "frame_id": ""}, "name": names,
                "position": result.q[i], "velocity": result.dq[i], "effort": result.tau[i],
            })
            header = {"stamp": stamp, "frame_id": FRAME}
            bag.write(EE_POSITION, t, {"header": header, "point": _xyz(result.p[i])})
            bag.write(EE_VELOCITY, t, {"header": header, "vector": _xyz(result.v[i])})
            bag.write(EE_ACCELERATION, t, {"header": header, "vector": _xyz(result.a[i])})
            if i in drawn:
                bag.write(ROBOT_MARKERS, t, {"markers": robot_markers(drawn[i], t,
                                                                      deformation_scale=deformation_scale)})
    return Path(path)
