"""numpy <-> ROS 2 message conversion for the nodes (frames, names and units of
shared/measurement-format.md: SI, frame ``base``, joints motor_a, motor_b, motor_c).

Times: a float time t [s] becomes builtin_interfaces Time/Duration through integer
nanoseconds (``round(t * 1e9)``), so stamps i / rate come out exact to the nanosecond.
Incoming messages that break the contract raise :class:`MessageError` naming the field
and, where there is one, the point or sample.
"""
from __future__ import annotations

import importlib
import importlib.util
import struct
from typing import Iterable, Sequence

import numpy as np
from builtin_interfaces.msg import Duration as DurationMsg
from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import PointStamped, Vector3Stamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from delta_twin.core.errors import DeltaTwinError
from delta_twin.core.contract import (CLOCK, EE_POSITION, EE_VELOCITY, FRAME, JOINT_REFERENCE, JOINT_STATES,
                                      MOTOR_NAMES, ROBOT_MARKERS, TOPIC_TYPES)
from delta_twin.core.trajectory import JointCommand

NS = 1_000_000_000
BASE_FRAME = FRAME
# types whose CDR starts with a std_msgs/Header or a builtin_interfaces/Time that holds the
# sample time (DiagnosticArray is left out: its stamp is when the report was made, often wall time)
STAMPED_TYPES = frozenset({TOPIC_TYPES[t] for t in (JOINT_STATES, EE_POSITION, EE_VELOCITY, JOINT_REFERENCE, CLOCK)}
                          | {"builtin_interfaces/msg/Time"})


class MessageError(DeltaTwinError, ValueError):
    """An incoming message that breaks the interchange contract; says which field."""


# -- time -------------------------------------------------------------------------------------
def to_ns(t_s: float) -> int:
    return int(round(float(t_s) * NS))


def time_msg(t_s: float) -> TimeMsg:
    sec, nanosec = divmod(to_ns(t_s), NS)
    return TimeMsg(sec=sec, nanosec=nanosec)


def time_msg_ns(t_ns: int) -> TimeMsg:
    sec, nanosec = divmod(int(t_ns), NS)
    return TimeMsg(sec=sec, nanosec=nanosec)


def duration_msg(t_s: float) -> DurationMsg:
    sec, nanosec = divmod(to_ns(t_s), NS)
    return DurationMsg(sec=sec, nanosec=nanosec)


def stamp_ns(stamp) -> int:
    """Integer nanoseconds of a Time or Duration message."""
    return int(stamp.sec) * NS + int(stamp.nanosec)


def stamp_s(stamp) -> float:
    return stamp_ns(stamp) / NS


# -- outgoing ---------------------------------------------------------------------------------
def clock(t_s: float) -> Clock:
    return Clock(clock=time_msg(t_s))


def _floats(values) -> list:
    return [] if values is None else np.asarray(values, dtype=float).ravel().tolist()


def joint_state(t_s: float, q=None, dq=None, tau=None, names: Sequence[str] = MOTOR_NAMES,
                frame_id: str = "") -> JointState:
    """JointState at t: position [rad], velocity [rad/s], effort [N m]; None leaves a field empty."""
    msg = JointState()
    msg.header.stamp = time_msg(t_s)
    msg.header.frame_id = frame_id
    msg.name = list(names)
    msg.position = _floats(q)
    msg.velocity = _floats(dq)
    msg.effort = _floats(tau)
    return msg


def point_stamped(t_s: float, p, frame_id: str = BASE_FRAME) -> PointStamped:
    msg = PointStamped()
    msg.header.stamp = time_msg(t_s)
    msg.header.frame_id = frame_id
    msg.point.x, msg.point.y, msg.point.z = (float(x) for x in p)
    return msg


def vector3_stamped(t_s: float, v, frame_id: str = BASE_FRAME) -> Vector3Stamped:
    msg = Vector3Stamped()
    msg.header.stamp = time_msg(t_s)
    msg.header.frame_id = frame_id
    msg.vector.x, msg.vector.y, msg.vector.z = (float(x) for x in v)
    return msg


def command_to_trajectory(command: JointCommand, names: Sequence[str] = MOTOR_NAMES,
                          header_t_s: float = 0.0) -> JointTrajectory:
    """JointTrajectory with one point per sample: positions, velocities, accelerations, time_from_start."""
    msg = JointTrajectory()
    msg.header.stamp = time_msg(header_t_s)
    msg.joint_names = list(names)
    points = []
    for t, q, dq, ddq in zip(command.t, command.q, command.dq, command.ddq):
        pt = JointTrajectoryPoint()
        pt.positions = q.tolist()
        pt.velocities = dq.tolist()
        pt.accelerations = ddq.tolist()
        pt.time_from_start = duration_msg(t)
        points.append(pt)
    msg.points = points
    return msg


# -- incoming ---------------------------------------------------------------------------------
def joint_order(names: Sequence[str], expected: Sequence[str] = MOTOR_NAMES, where: str = "",
                exact: bool = True) -> list[int]:
    """Indices into ``names`` of each expected joint; MessageError if one is missing.

    ``exact`` also refuses extra or repeated names (a trajectory must command exactly the
    three motors); without it extra joints are ignored (a robot may publish more).
    """
    names = list(names)
    missing = [n for n in expected if n not in names]
    dupes = sorted({n for n in names if names.count(n) > 1})
    extra = [n for n in names if n not in expected]
    if missing or dupes or (exact and extra):
        parts = []
        if missing:
            parts.append(f"missing {', '.join(missing)}")
        if dupes:
            parts.append(f"repeated {', '.join(dupes)}")
        if exact and extra:
            parts.append(f"unexpected {', '.join(extra)}")
        raise MessageError(f"{where}names {names} must be {list(expected)}: {'; '.join(parts)}")
    return [names.index(n) for n in expected]


def trajectory_to_command(msg: JointTrajectory, expected: Sequence[str] = MOTOR_NAMES) -> JointCommand:
    """JointCommand from a JointTrajectory (joints reordered to motor_a, motor_b, motor_c).

    Every point needs positions and a time_from_start later than the point before. Velocities
    and accelerations are taken if every point has them and derived (numerical derivative)
    if no point has them; some points with and some without is an error.
    """
    order = joint_order(msg.joint_names, expected, "JointTrajectory.joint_names: ")
    n = len(msg.points)
    if n < 2:
        raise MessageError(f"JointTrajectory.points: {n} point(s), need at least two")
    points = msg.points
    # whole columns at once (a point at a time in Python took ~9 ms for the paper's 201 points: the
    # plant's first tick waits for it); the errors still name the first point that is wrong
    t = np.array([stamp_s(pt.time_from_start) for pt in points])
    late = np.flatnonzero(~(t[1:] > t[:-1]))
    if len(late):
        i = int(late[0]) + 1
        raise MessageError(f"JointTrajectory.points[{i}].time_from_start = {t[i]:.9f} s is not "
                           f"after points[{i - 1}] ({t[i - 1]:.9f} s): times must increase")
    width = len(msg.joint_names)
    arrays, present = {}, {"velocities": 0, "accelerations": 0}
    for field in ("positions", "velocities", "accelerations"):
        columns = [getattr(pt, field) for pt in points]
        lengths = np.array([len(c) for c in columns])
        given = lengths > 0
        if field == "positions" and not given.all():
            raise MessageError(f"JointTrajectory.points[{int(np.argmin(given))}].positions is missing (empty)")
        wrong = np.flatnonzero(given & (lengths != width))
        if len(wrong):
            i = int(wrong[0])
            raise MessageError(f"JointTrajectory.points[{i}].{field} has {lengths[i]} values "
                               f"for {width} joint names")
        arr = np.zeros((n, 3))
        if given.any():
            values = np.array([c for c, g in zip(columns, given) if g], dtype=float)[:, order]
            bad = np.flatnonzero(~np.all(np.isfinite(values), axis=1))
            if len(bad):
                raise MessageError(f"JointTrajectory.points[{int(np.flatnonzero(given)[bad[0]])}].{field} "
                                   "holds a non-finite value")
            arr[given] = values
        arrays[field] = arr
        if field in present:
            present[field] = int(given.sum())
    for field, count in present.items():
        if 0 < count < n:
            raise MessageError(f"JointTrajectory.points: {field} given on {count} of {n} points "
                               "(give them on every point or on none)")
    q = arrays["positions"]
    dq = arrays["velocities"] if present["velocities"] else np.gradient(q, t, axis=0)
    ddq = arrays["accelerations"] if present["accelerations"] else np.gradient(dq, t, axis=0)
    return JointCommand(t, q, dq, ddq)


def joint_state_fields(msg: JointState, expected: Sequence[str] = MOTOR_NAMES,
                       required: Iterable[str] = ("effort",), where: str = "JointState"
                       ) -> tuple[float, dict]:
    """(t [s], {'position'|'velocity'|'effort': (3,) array or None}) from a JointState.

    Joints are picked by name (extra joints ignored); an empty field is None unless it is
    ``required``; a field whose length differs from the names is an error.
    """
    order = joint_order(msg.name, expected, f"{where}.", exact=False)
    out = {}
    width = len(msg.name)
    for field in ("position", "velocity", "effort"):
        values = getattr(msg, field)
        if len(values) == 0:
            if field in required:
                raise MessageError(f"{where}.{field} is missing (empty) at "
                                   f"t = {stamp_s(msg.header.stamp):.6f} s")
            out[field] = None
            continue
        if len(values) != width:
            raise MessageError(f"{where}.{field} has {len(values)} values for {width} names")
        out[field] = np.asarray(values, dtype=float)[order]
    return stamp_s(msg.header.stamp), out


def vector_of(msg) -> tuple[float, np.ndarray]:
    """(t [s], (3,) array) of a PointStamped or Vector3Stamped."""
    v = msg.point if hasattr(msg, "point") else msg.vector
    return stamp_s(msg.header.stamp), np.array([v.x, v.y, v.z], dtype=float)


# -- raw (serialised) messages ------------------------------------------------------------------
def message_class(msgtype: str):
    """The Python class of 'pkg/msg/Type' (or 'pkg/Type'); MessageError if not installed."""
    parts = msgtype.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(parts):
        raise MessageError(f"'{msgtype}' is not a message type name like pkg/msg/Type")
    try:
        module = importlib.import_module(f"{parts[0]}.{parts[1]}")
        return getattr(module, parts[2])
    except (ImportError, AttributeError) as exc:
        raise MessageError(f"message type {msgtype} is not installed: {exc}") from None


def header_stamp_ns(cdr: bytes, msgtype: str) -> int | None:
    """The sample stamp of a serialised message of STAMPED_TYPES (its first Header or Time), or of a
    MarkerArray (its first marker's header), else None.

    CDR: 4 bytes of encapsulation (byte 1 odd = little endian), then int32 sec, uint32 nanosec.
    """
    little = bool(cdr[1] & 1) if len(cdr) > 1 else True
    offset = 4
    if msgtype == TOPIC_TYPES[ROBOT_MARKERS]:       # a sequence of Markers: the first one's header
        if len(cdr) < 16 or struct.unpack_from("<I" if little else ">I", cdr, 4)[0] == 0:
            return None
        offset = 8
    elif msgtype not in STAMPED_TYPES or len(cdr) < 12:
        return None
    sec, nanosec = struct.unpack_from("<iI" if little else ">iI", cdr, offset)
    return sec * NS + nanosec


# -- markers (visualization_msgs, optional: package ros-visualization-msgs) ---------------------
def visualization_msgs_available() -> bool:
    """Whether visualization_msgs is installed (PyPI: ros-visualization-msgs); without it the nodes
    draw nothing live (bags written by the project still hold the markers: rosbags encodes them)."""
    return importlib.util.find_spec("visualization_msgs") is not None


def marker_array(markers: Sequence[dict]):
    """visualization_msgs/MarkerArray from core.drawing's marker dicts (the message's field names)."""
    from geometry_msgs.msg import Point
    from std_msgs.msg import ColorRGBA
    from visualization_msgs.msg import Marker, MarkerArray

    out = MarkerArray()
    for d in markers:
        m = Marker()
        m.header.stamp = TimeMsg(sec=int(d["header"]["stamp"]["sec"]), nanosec=int(d["header"]["stamp"]["nanosec"]))
        m.header.frame_id = d["header"]["frame_id"]
        m.ns, m.id, m.type, m.action = d["ns"], int(d["id"]), int(d["type"]), int(d["action"])
        pos, ori = d["pose"]["position"], d["pose"]["orientation"]
        m.pose.position.x, m.pose.position.y, m.pose.position.z = pos["x"], pos["y"], pos["z"]
        m.pose.orientation.x, m.pose.orientation.y = ori["x"], ori["y"]
        m.pose.orientation.z, m.pose.orientation.w = ori["z"], ori["w"]
        m.scale.x, m.scale.y, m.scale.z = d["scale"]["x"], d["scale"]["y"], d["scale"]["z"]
        m.color = ColorRGBA(**d["color"])
        m.points = [Point(**p) for p in d["points"]]
        m.frame_locked = bool(d.get("frame_locked", False))
        out.markers.append(m)
    return out
