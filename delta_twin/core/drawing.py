"""The robot drawn in 3D: its geometry at one instant and the markers that draw it (no ROS).

``RobotPose`` holds every point a picture of the robot needs, in frame `base` [m]: the motor
pivots and crank tips, the 12 ball centres (both ends of the six rods), the rods as polylines
(two points for a rigid rod, the element joints of a flexible one), the platform's sockets, its
centre, the payload and the tool point P. It comes either from motor angles alone (the rigid
robot, closed form: :meth:`RobotPose.rigid`, the same kinematics as core.kinematics) or from a
plant output row that carries the bodies' positions (``balls``, ``sockets``, ``rod_nodes``:
flexible rods bent, balls off their socket centres with clearance; :meth:`RobotPose.from_row`).

``robot_markers`` turns a pose into the markers of a visualization_msgs/MarkerArray as plain
nested dicts in the message's own field names (``header``, ``ns``, ``id``, ``type``, ``pose``,
``scale``, ``color``, ``points``...), so one description feeds both sinks: the bag writer
(io.bag.BagWriter takes such dicts) and the nodes (ros.msgconv.marker_array fills the message).
``deviation_marker`` draws the deviation of P (measured - model) as an arrow from the model's P,
magnified, coloured by its size relative to the noise floor.

Rod order everywhere: arm A rod 2, arm A rod 3, arm B rod 2, ... (the plant's spherical joints
sorted by arm and rod); rod 2 sits at +s/2 along the motor axis a_k, rod 3 at -s/2.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from delta_twin.core.contract import FRAME
from delta_twin.core.kinematics import DeltaKinematics, arm_frames
from delta_twin.core.robot import RobotParams

#: visualization_msgs/Marker type constants (the message's own values)
ARROW, CUBE, SPHERE, CYLINDER, LINE_STRIP, LINE_LIST, CUBE_LIST, SPHERE_LIST = range(8)
ADD = 0
#: CHOSEN: deformations (rod bending, ball offsets in their sockets) drawn 100 x: a 0.1 mm
#: clearance (the paper's S3) becomes 10 mm, visible beside 0.2-0.5 m links
DEFAULT_DEFORMATION_SCALE = 100.0
#: CHOSEN: the deviation arrow at P drawn 100 x (a 0.1 mm deviation is a 10 mm arrow)
DEFAULT_DEVIATION_SCALE = 100.0
#: CHOSEN: a MarkerArray every 20 ms of sim time (50 Hz: above a display's useful rate for a
#: 0.2 s motion, 11 frames of it; a 1 kHz stream would be 20x the data for nothing seen)
DEFAULT_MARKER_RATE_HZ = 50.0

# colours (r, g, b, a): the twin blue, the measurement orange
TWIN_COLOR = (0.20, 0.45, 0.85, 1.0)
MEASURED_COLOR = (0.95, 0.55, 0.10, 1.0)
_GREY = (0.6, 0.6, 0.6, 1.0)
_LEVEL_COLORS = ((0.10, 0.75, 0.20, 1.0), (0.95, 0.80, 0.10, 1.0), (0.90, 0.10, 0.10, 1.0))
# line widths and sizes [m] (CHOSEN: drawn sizes, about the parts' diameters of config/robot.yaml)
_CRANK_WIDTH, _ROD_WIDTH, _PLATFORM_WIDTH = 0.012, 0.006, 0.008
_BALL_DIAMETER, _TOOL_DIAMETER = 0.016, 0.012


@dataclass
class RobotPose:
    """Every point the picture needs, in `base` [m] (module docstring for the order of rods)."""

    pivots: np.ndarray            # (3, 3) motor axes' points R u_k
    crank_tips: np.ndarray        # (3, 3)
    balls: np.ndarray             # (12, 3): per rod its crank-side, then its platform-side ball
    sockets: np.ndarray           # (12, 3): the socket centres the balls sit in (equal without clearance)
    rod_nodes: list               # 6 arrays (n, 3): crank-side ball ... platform-side ball
    platform_centre: np.ndarray   # (3,)
    p: np.ndarray                 # (3,) tool point P
    payload_centre: np.ndarray    # (3,) centre of the payload cylinder
    payload_radius_m: float
    payload_height_m: float

    @property
    def crank_balls(self) -> np.ndarray:
        return self.balls[0::2]

    @property
    def platform_balls(self) -> np.ndarray:
        return self.balls[1::2]

    @property
    def platform_sockets(self) -> np.ndarray:
        return self.sockets[1::2]

    @classmethod
    def rigid(cls, robot: RobotParams, q_rad, p_m=None, kin: DeltaKinematics | None = None) -> "RobotPose":
        """The rigid robot at motor angles q [rad] (closed form; P from forward kinematics unless given)."""
        kin = kin or DeltaKinematics(robot)
        q = np.asarray(q_rad, dtype=float)
        u, a = arm_frames()
        z = np.array([0.0, 0.0, 1.0])
        R, l1, r, s = robot.base_radius_m, robot.crank_length_m, robot.platform_radius_m, robot.rod_spacing_m
        pivots = R * u
        tips = pivots + l1 * (np.cos(q)[:, None] * u - np.sin(q)[:, None] * z)
        p = kin.forward(q) if p_m is None else np.asarray(p_m, dtype=float)
        centre = p - kin.tool
        balls = np.empty((12, 3))
        for k in range(3):
            for j, side in enumerate((+1.0, -1.0)):
                offset = side * s / 2 * a[k]
                balls[2 * (2 * k + j)] = tips[k] + offset
                balls[2 * (2 * k + j) + 1] = centre + r * u[k] + offset
        nodes = [balls[2 * i:2 * i + 2].copy() for i in range(6)]
        return cls._with_payload(robot, pivots, tips, balls, balls.copy(), nodes, centre, p)

    @classmethod
    def from_row(cls, robot: RobotParams, row: Mapping, kin: DeltaKinematics | None = None) -> "RobotPose":
        """From a plant output row: ``q`` and ``p`` always; ``balls``, ``sockets`` (12, 3) and
        ``rod_nodes`` (6 x (n, 3)) where the plant gives them (else the rigid closed form)."""
        pose = cls.rigid(robot, row["q"], row.get("p"), kin)
        if row.get("balls") is not None:
            pose.balls = np.asarray(row["balls"], dtype=float).reshape(12, 3)
        if row.get("sockets") is not None:
            pose.sockets = np.asarray(row["sockets"], dtype=float).reshape(12, 3)
            # the platform's centre: the mean of its sockets (at centre + r u_k +- s/2 a_k; sum u_k = 0)
            pose.platform_centre = pose.platform_sockets.mean(axis=0)
            pose.payload_centre = pose.platform_centre + np.array([0.0, 0.0, -robot.payload_height_m / 2])
        if row.get("rod_nodes") is not None:
            pose.rod_nodes = [np.asarray(n, dtype=float).reshape(-1, 3) for n in row["rod_nodes"]]
        else:
            pose.rod_nodes = [pose.balls[2 * i:2 * i + 2].copy() for i in range(6)]
        return pose

    @classmethod
    def _with_payload(cls, robot, pivots, tips, balls, sockets, nodes, centre, p) -> "RobotPose":
        return cls(pivots, tips, balls, sockets, nodes, centre, p,
                   centre + np.array([0.0, 0.0, -robot.payload_height_m / 2]),
                   robot.payload_radius_m, robot.payload_height_m)


def marker_indices(t_s, rate_hz: float = DEFAULT_MARKER_RATE_HZ) -> np.ndarray:
    """The samples drawn at ``rate_hz`` of sim time: the first, each first one at or after
    every 1 / rate_hz since, and the last."""
    t_s = np.asarray(t_s, dtype=float)
    if len(t_s) == 0:
        return np.zeros(0, dtype=int)
    slot = np.floor((t_s - t_s[0]) * rate_hz + 1e-9).astype(np.int64)
    first = np.flatnonzero(np.diff(slot, prepend=slot[0] - 1) > 0)
    return np.union1d(first, [len(t_s) - 1])


# -- markers as plain dicts ---------------------------------------------------------------------
def _point(x) -> dict:
    return {"x": float(x[0]), "y": float(x[1]), "z": float(x[2])}


def _color(c) -> dict:
    return {"r": float(c[0]), "g": float(c[1]), "b": float(c[2]), "a": float(c[3])}


def _marker(ns: str, mid: int, mtype: int, stamp: dict, frame: str, color, scale, points=(), position=None) -> dict:
    return {
        "header": {"stamp": stamp, "frame_id": frame},
        "ns": ns, "id": int(mid), "type": int(mtype), "action": ADD,
        "pose": {"position": _point(np.zeros(3) if position is None else position),
                 "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
        "scale": {"x": float(scale[0]), "y": float(scale[1]), "z": float(scale[2])},
        "color": _color(color),
        "points": [_point(p) for p in points],
        "frame_locked": False,
    }


def stamp_dict(t_ns: int) -> dict:
    """builtin_interfaces/Time fields of t_ns [ns]."""
    sec, nanosec = divmod(int(t_ns), 1_000_000_000)
    return {"sec": sec, "nanosec": nanosec}


def bent(nodes: np.ndarray, scale: float) -> np.ndarray:
    """A polyline with its deviation from the chord between its ends magnified ``scale`` x (ends kept)."""
    nodes = np.asarray(nodes, dtype=float)
    if len(nodes) <= 2 or scale == 1.0:
        return nodes
    a, b = nodes[0], nodes[-1]
    d = b - a
    w = ((nodes - a) @ d) / (d @ d)
    chord = a + w[:, None] * d
    return chord + scale * (nodes - chord)


def robot_markers(pose: RobotPose, t_ns: int, ns: str = "twin", color=TWIN_COLOR, frame: str = FRAME,
                  deformation_scale: float = DEFAULT_DEFORMATION_SCALE) -> list[dict]:
    """The markers drawing ``pose`` at stamp t_ns [ns]: namespaces ``<ns>/base``, ``/cranks``,
    ``/rods`` (one LINE_STRIP per rod, id 0..5, through its nodes: ends on the ball centres,
    bending magnified ``deformation_scale`` x), ``/balls`` (SPHERE_LIST of the 12 centres),
    ``/platform`` (closed LINE_STRIP through the platform-side sockets), ``/payload``
    (CYLINDER), ``/tool`` (SPHERE at P) and ``/clearance`` (LINE_LIST socket centre -> socket
    centre + scale x ball offset, only where a ball is off its centre)."""
    stamp = stamp_dict(t_ns)
    out = [
        _marker(f"{ns}/base", 0, LINE_STRIP, stamp, frame, _GREY, (_PLATFORM_WIDTH, 0, 0),
                [*pose.pivots, pose.pivots[0]]),
        _marker(f"{ns}/cranks", 0, LINE_LIST, stamp, frame, color, (_CRANK_WIDTH, 0, 0),
                [x for k in range(3) for x in (pose.pivots[k], pose.crank_tips[k])]),
    ]
    for i, nodes in enumerate(pose.rod_nodes):
        out.append(_marker(f"{ns}/rods", i, LINE_STRIP, stamp, frame, color, (_ROD_WIDTH, 0, 0),
                           bent(nodes, deformation_scale)))
    out.append(_marker(f"{ns}/balls", 0, SPHERE_LIST, stamp, frame, color, (_BALL_DIAMETER,) * 3, pose.balls))
    plat = pose.platform_sockets
    out.append(_marker(f"{ns}/platform", 0, LINE_STRIP, stamp, frame, color, (_PLATFORM_WIDTH, 0, 0),
                       [*plat, plat[0]]))
    d, h = 2 * pose.payload_radius_m, pose.payload_height_m
    out.append(_marker(f"{ns}/payload", 0, CYLINDER, stamp, frame, (*color[:3], 0.5), (d, d, max(h, 1e-4)),
                       position=pose.payload_centre))
    out.append(_marker(f"{ns}/tool", 0, SPHERE, stamp, frame, color, (_TOOL_DIAMETER,) * 3, position=pose.p))
    offsets = pose.balls - pose.sockets
    if np.any(np.linalg.norm(offsets, axis=1) > 0):
        pts = [x for s, o in zip(pose.sockets, offsets) for x in (s, s + deformation_scale * o)]
        out.append(_marker(f"{ns}/clearance", 0, LINE_LIST, stamp, frame, (0.8, 0.1, 0.8, 1.0),
                           (_ROD_WIDTH / 2, 0, 0), pts))
    return out


def deviation_level(deviation_m, noise_floor_m: float | None, warn: float = 1.25, error: float = 3.0) -> int | None:
    """0 (OK), 1 (WARN), 2 (ERROR) from |deviation| / noise floor against the monitor's ratios; None
    without a noise floor."""
    if noise_floor_m is None or not math.isfinite(noise_floor_m) or noise_floor_m <= 0:
        return None
    ratio = float(np.linalg.norm(deviation_m)) / noise_floor_m
    return 0 if ratio < warn else (1 if ratio < error else 2)


def deviation_marker(p_model, p_measured, t_ns: int, noise_floor_m: float | None = None, *,
                     scale: float = DEFAULT_DEVIATION_SCALE, warn: float = 1.25, error: float = 3.0,
                     ns: str = "deviation", frame: str = FRAME) -> dict:
    """An ARROW from the model's P to P + scale x (measured - model), coloured by
    |measured - model| / ``noise_floor_m`` (green below ``warn``, yellow below ``error``, red
    from there; grey without a noise floor). The noise floor of |e| is sqrt of the sum of the
    per-axis noise floors squared (what pure noise gives |e| as RMS)."""
    p_model = np.asarray(p_model, dtype=float)
    e = np.asarray(p_measured, dtype=float) - p_model
    lvl = deviation_level(e, noise_floor_m, warn, error)
    color = _GREY if lvl is None else _LEVEL_COLORS[lvl]
    return _marker(ns, 0, ARROW, stamp_dict(t_ns), frame, color, (0.004, 0.008, 0.01),
                   [p_model, p_model + scale * e])
