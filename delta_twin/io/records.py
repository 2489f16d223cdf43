"""A plant run as the project's ROS topics in a rosbag2 bag, and such a bag back as arrays.

The topics and units are the measurement contract (shared/measurement-format.md), so a bag of a
simulated run and a bag recorded on the real robot read the same way. Stamps are sim time:
t0_ns + sample time; log time = stamp.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from delta_twin.io.bag import BagReader, BagWriter, ros_time, stamp_ns
from delta_twin.core.errors import MeasurementError
from delta_twin.core.contract import (CLOCK, EE_ACCELERATION, EE_POSITION, EE_VELOCITY, FRAME, JOINT_REFERENCE,
                                      JOINT_STATES, MOTOR_NAMES, TOPIC_TYPES)
from delta_twin.core.results import PlantResult
from delta_twin.core.trajectory import JointCommand

# topic -> (type, qos preset, key in read_run_bag's result)
TOPICS = {
    JOINT_STATES: (TOPIC_TYPES[JOINT_STATES], "reliable", "joint_states"),
    EE_POSITION: (TOPIC_TYPES[EE_POSITION], "reliable", "ee_position"),
    EE_VELOCITY: (TOPIC_TYPES[EE_VELOCITY], "reliable", "ee_velocity"),
    EE_ACCELERATION: (TOPIC_TYPES[EE_ACCELERATION], "reliable", "ee_acceleration"),
    JOINT_REFERENCE: (TOPIC_TYPES[JOINT_REFERENCE], "latched", "joint_reference"),
    CLOCK: (TOPIC_TYPES[CLOCK], "reliable", None),
}
_NS = 1_000_000_000


def _ns(t_s) -> np.ndarray:
    return np.round(np.asarray(t_s, dtype=float) * _NS).astype(np.int64)


def _xyz(v) -> dict:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def write_run_bag(path: str | os.PathLike, result: PlantResult, command: JointCommand | None, *,
                  overwrite: bool = False, t0_ns: int = 0) -> Path:
    """Record a plant run (and the command it followed) as a bag at path; returns path.

    The command goes out as one latched JointTrajectory stamped t0_ns whose time_from_start
    are the command's own times, so read_run_bag, which aligns on that stamp, gives back the
    original times exactly.
    """
    n = len(result.t)
    for name in ("q", "dq", "tau", "p", "v", "a"):
        shape = np.shape(getattr(result, name))
        if shape != (n, 3):
            raise ValueError(f"PlantResult.{name} must have shape ({n}, 3), got {shape}")
    stamps = int(t0_ns) + _ns(result.t)
    names = list(MOTOR_NAMES)
    with BagWriter(path, overwrite=overwrite) as bag:
        for topic, (msgtype, qos, _key) in TOPICS.items():
            if topic != JOINT_REFERENCE or command is not None:
                bag.add_topic(topic, msgtype, qos)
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
    return Path(path)


def read_run_bag(path: str | os.PathLike) -> dict:
    """The contract topics of a bag as numpy arrays, times in s from the alignment stamp.

    Returns {'t0_ns': alignment stamp (the command's header stamp, else the first joint state,
    else the first message), 'joint_states': {'t', 'position', 'velocity', 'effort'} (N, 3)
    with columns motor_a, motor_b, motor_c whatever the order in the messages (NaN where a
    message leaves velocity or effort empty), 'ee_position': {'t', 'xyz'}, 'ee_velocity',
    'ee_acceleration' alike, 'joint_reference': JointCommand or None}. Topics not in the bag
    are absent. Breaches of the contract raise MeasurementError naming topic and sample.
    """
    reader = BagReader(path)
    present = reader.topics()
    for topic, (msgtype, _qos, _key) in TOPICS.items():
        if topic in present and present[topic][0] != msgtype:
            raise MeasurementError(f"{path}: topic {topic} has type {present[topic][0]}, "
                                   f"expected {msgtype}")
    wanted = [t for t in TOPICS if t in present and TOPICS[t][2] is not None]
    msgs: dict[str, list] = {t: [] for t in wanted}
    for topic, _log_ns, msg in reader.messages(wanted):
        msgs[topic].append(msg)

    t0 = _alignment(msgs, reader.starting_time_ns)
    out: dict = {"t0_ns": t0, "joint_reference": None}
    if msgs.get(JOINT_STATES):
        out["joint_states"] = _joint_states(path, msgs[JOINT_STATES], t0)
    for topic, field in ((EE_POSITION, "point"), (EE_VELOCITY, "vector"),
                         (EE_ACCELERATION, "vector")):
        if msgs.get(topic):
            out[TOPICS[topic][2]] = _vectors(path, topic, msgs[topic], field, t0)
    if msgs.get(JOINT_REFERENCE):
        out["joint_reference"] = _command(path, msgs[JOINT_REFERENCE], t0)
    return out


def _alignment(msgs: dict, fallback: int) -> int:
    for topic in (JOINT_REFERENCE, JOINT_STATES):
        if msgs.get(topic):
            return min(stamp_ns(m.header.stamp) for m in msgs[topic])
    stamps = [stamp_ns(m.header.stamp) for ms in msgs.values() for m in ms]
    return min(stamps) if stamps else fallback


def _where(path, topic, i, t_ns, t0) -> str:
    return f"{path}: {topic} sample {i} (t = {(t_ns - t0) / _NS:.6f} s)"


def _sorted(t_ns: np.ndarray, t0: int, **columns) -> dict:
    order = np.argsort(t_ns, kind="stable")
    out = {"t": (t_ns[order] - t0) / _NS}
    out.update({k: v[order] for k, v in columns.items()})
    return out


def _columns(names: list, path, topic, i, t_ns, t0) -> list:
    """Index of motor_a, motor_b, motor_c in a message's joint names."""
    missing = [m for m in MOTOR_NAMES if m not in names]
    if missing:
        raise MeasurementError(f"{_where(path, topic, i, t_ns, t0)}: joint names {names} lack "
                               f"{', '.join(missing)}")
    return [names.index(m) for m in MOTOR_NAMES]


def _pick(values, cols, n_names, what, where, required=False) -> np.ndarray:
    values = list(values)
    if not values and not required:
        return np.full(3, np.nan)
    if len(values) != n_names:
        raise MeasurementError(f"{where}: {len(values)} {what} values for {n_names} joint names")
    return np.asarray(values, dtype=float)[cols]


def _joint_states(path, msgs, t0) -> dict:
    n = len(msgs)
    t_ns = np.empty(n, dtype=np.int64)
    pos, vel, eff = (np.empty((n, 3)) for _ in range(3))
    for i, m in enumerate(msgs):
        t_ns[i] = stamp_ns(m.header.stamp)
        where = _where(path, JOINT_STATES, i, t_ns[i], t0)
        names = list(m.name)
        cols = _columns(names, path, JOINT_STATES, i, t_ns[i], t0)
        pos[i] = _pick(m.position, cols, len(names), "position", where, required=True)
        vel[i] = _pick(m.velocity, cols, len(names), "velocity", where)
        eff[i] = _pick(m.effort, cols, len(names), "effort", where)
    return _sorted(t_ns, t0, position=pos, velocity=vel, effort=eff)


def _vectors(path, topic, msgs, field, t0) -> dict:
    n = len(msgs)
    t_ns = np.empty(n, dtype=np.int64)
    xyz = np.empty((n, 3))
    for i, m in enumerate(msgs):
        t_ns[i] = stamp_ns(m.header.stamp)
        if m.header.frame_id not in (FRAME, ""):
            raise MeasurementError(f"{_where(path, topic, i, t_ns[i], t0)}: frame_id "
                                   f"'{m.header.frame_id}', expected '{FRAME}'")
        v = getattr(m, field)
        xyz[i] = (v.x, v.y, v.z)
    return _sorted(t_ns, t0, xyz=xyz)


def _command(path, msgs, t0) -> JointCommand:
    """All points of all JointTrajectory messages, in time order, as one JointCommand.

    Velocities or accelerations a trajectory leaves out are differentiated from the positions.
    """
    t_ns, q, dq, ddq = [], [], [], []
    for i, m in enumerate(msgs):
        start = stamp_ns(m.header.stamp)
        names = list(m.joint_names)
        cols = _columns(names, path, JOINT_REFERENCE, i, start, t0)
        for k, p in enumerate(m.points):
            where = f"{_where(path, JOINT_REFERENCE, i, start, t0)} point {k}"
            t_ns.append(start + stamp_ns(p.time_from_start))
            q.append(_pick(p.positions, cols, len(names), "position", where, required=True))
            dq.append(_pick(p.velocities, cols, len(names), "velocity", where))
            ddq.append(_pick(p.accelerations, cols, len(names), "acceleration", where))
    cmd = _sorted(np.asarray(t_ns, dtype=np.int64), t0, q=np.array(q), dq=np.array(dq),
                  ddq=np.array(ddq))
    t = cmd["t"]
    if len(t) < 2 or np.any(np.diff(t) <= 0):
        raise MeasurementError(f"{path}: {JOINT_REFERENCE} needs at least two points at strictly "
                               f"increasing times, got {len(t)} point(s)")
    if np.isnan(cmd["dq"]).any():
        cmd["dq"] = np.gradient(cmd["q"], t, axis=0)
    if np.isnan(cmd["ddq"]).any():
        cmd["ddq"] = np.gradient(cmd["dq"], t, axis=0)
    return JointCommand(cmd["t"], cmd["q"], cmd["dq"], cmd["ddq"])
