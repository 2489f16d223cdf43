"""Closed-form kinematics of the Delta robot (frames and signs of shared/measurement-format.md).

Arm k (A, B, C at 0, 120, 240 deg about Z): unit vector u_k from O towards the motor axis,
motor axis direction a_k = Z x u_k. The crank tip is at R u_k + l1 (cos q_k u_k - sin q_k Z)
(positive q_k turns the tip down). Each parallelogram keeps the platform parallel to the base,
so it acts like one rod of length L from the crank tip to the point P + r u_k. Only l0 = R - r
enters, as in the paper.
"""
from __future__ import annotations

import numpy as np

from delta_twin.core.robot import RobotParams
from delta_twin.core.errors import KinematicsError

ARM_NAMES = ("A", "B", "C")
ARM_ANGLES_RAD = np.radians([0.0, 120.0, 240.0])
Z = np.array([0.0, 0.0, 1.0])


#: CHOSEN: closest approach to a serial singularity a path may make (cosine between rod and crank
#: tip path, about 3 degrees; the paper's motion stays above 0.65)
SERIAL_MARGIN = 0.05
#: CHOSEN: closest approach to the parallel singularity (|det| of the unit rod directions; 0.68 at
#: the paper's start pose, above 0.50 along its motion)
PARALLEL_MARGIN = 0.02


def arm_frames() -> tuple[np.ndarray, np.ndarray]:
    """u_k (radial) and a_k (motor axis) as (3, 3) arrays, one row per arm."""
    c, s = np.cos(ARM_ANGLES_RAD), np.sin(ARM_ANGLES_RAD)
    u = np.stack([c, s, np.zeros(3)], axis=1)
    a = np.stack([-s, c, np.zeros(3)], axis=1)
    return u, a


class DeltaKinematics:
    """Inverse and forward position, velocity and acceleration kinematics of point P."""

    def __init__(self, robot: RobotParams):
        self.robot = robot
        self.u, self.a = arm_frames()
        self.l0 = robot.l0_m
        self.l1 = robot.crank_length_m
        self.L = robot.rod_length_m
        # P may sit below the platform centre (tool point); the platform only translates.
        self.tool = np.array([0.0, 0.0, -robot.tool_point_offset_m])

    # sphere centres: the crank tips shifted by -r u_k, so that |centre_k - platform centre| = L
    def _centres(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        return (self.l0 + self.l1 * np.cos(q))[:, None] * self.u - (self.l1 * np.sin(q))[:, None] * Z

    def _dcentres(self, q) -> np.ndarray:
        return (-self.l1 * np.sin(q))[:, None] * self.u - (self.l1 * np.cos(q))[:, None] * Z

    def _ddcentres(self, q) -> np.ndarray:
        return (-self.l1 * np.cos(q))[:, None] * self.u + (self.l1 * np.sin(q))[:, None] * Z

    def forward(self, q_rad) -> np.ndarray:
        """P [m] in `base` for motor angles q [rad] (the solution below the base)."""
        c = self._centres(q_rad)
        # trilateration: subtract sphere 0 from 1 and 2 -> two planes, a line, then the sphere
        e1 = c[1] - c[0]
        e2 = c[2] - c[0]
        n = np.cross(e1, e2)
        if np.linalg.norm(n) < 1e-12:
            raise KinematicsError(f"forward kinematics: degenerate crank configuration q = {np.degrees(q_rad)} deg")
        A = np.array([e1, e2])
        b = 0.5 * np.array([e1 @ (c[1] + c[0]), e2 @ (c[2] + c[0])])
        # particular solution of A x = b on the line closest to c[0]
        x0 = np.linalg.lstsq(A, b, rcond=None)[0]
        d = n / np.linalg.norm(n)
        w = x0 - c[0]
        bq = w @ d
        cq = w @ w - self.L**2
        disc = bq * bq - cq
        if disc < 0:
            raise KinematicsError(
                f"forward kinematics: motor angles {np.round(np.degrees(q_rad), 3).tolist()} deg "
                "leave the rods unable to meet (no assembly)")
        roots = (-bq + np.sqrt(disc), -bq - np.sqrt(disc))
        points = [x0 + t * d for t in roots]
        centre = min(points, key=lambda p: p[2])
        return centre + self.tool

    def inverse(self, p_m) -> np.ndarray:
        """Motor angles q [rad] placing P at p [m]; KinematicsError if unreachable."""
        p = np.asarray(p_m, dtype=float) - self.tool
        q = np.empty(3)
        for k in range(3):
            ex = p @ self.u[k] - self.l0
            ey = p @ self.a[k]
            z = p[2]
            rho2 = self.L**2 - ey**2
            A = -2 * self.l1 * ex
            B = 2 * self.l1 * z
            C = rho2 - ex**2 - z**2 - self.l1**2
            amp = np.hypot(A, B)
            if rho2 <= 0 or amp == 0 or abs(C) > amp:
                raise KinematicsError(
                    f"inverse kinematics: P = {np.round(p_m, 4).tolist()} m is out of reach of arm {ARM_NAMES[k]}")
            base = np.arctan2(B, A)
            delta = np.arccos(C / amp)
            candidates = [base + delta, base - delta]
            # the working branch has the crank tip outside the rod's foot (elbow out): largest cos q
            q[k] = max((np.arctan2(np.sin(c), np.cos(c)) for c in candidates), key=np.cos)
        return q

    def _jacobians(self, p, q):
        c = self._centres(q)
        w = (p - self.tool) - c
        jp = w
        jq = np.einsum("ij,ij->i", w, self._dcentres(q))
        return w, jp, jq

    def velocity(self, q_rad, dq_rad_s, p_m=None) -> np.ndarray:
        """dP/dt [m/s] from q, dq/dt (P computed if not given)."""
        p = self.forward(q_rad) if p_m is None else np.asarray(p_m)
        _, jp, jq = self._jacobians(p, q_rad)
        return np.linalg.solve(jp, jq * dq_rad_s)

    def acceleration(self, q_rad, dq_rad_s, ddq_rad_s2, p_m=None, v_m_s=None) -> np.ndarray:
        """d2P/dt2 [m/s^2] from q, dq/dt, d2q/dt2."""
        p = self.forward(q_rad) if p_m is None else np.asarray(p_m)
        v = self.velocity(q_rad, dq_rad_s, p) if v_m_s is None else np.asarray(v_m_s)
        w, jp, jq = self._jacobians(p, q_rad)
        dc = self._dcentres(q_rad)
        ddc = self._ddcentres(q_rad)
        wdot = v[None, :] - dc * np.asarray(dq_rad_s)[:, None]
        rhs = jq * ddq_rad_s2 + np.einsum("ij,ij->i", w, ddc) * np.asarray(dq_rad_s) ** 2 - np.einsum("ij,ij->i", wdot, wdot)
        return np.linalg.solve(jp, rhs)

    def singularity_measures(self, q_rad, p_m=None) -> tuple[np.ndarray, float]:
        """How far the pose is from the two singularities of a Delta robot (both 0 at the singularity).

        Serial (per arm k, signed): (w_k . dc_k/dq_k) / (|w_k| l1), the cosine of the angle between
        rod k and the crank tip's path: 0 when crank and rods line up (the arm is fully stretched or
        folded: the edge of the workspace). Parallel: |det| of the three unit rod directions w_k /
        |w_k|: 0 when the rods are coplanar (the platform is not held).
        """
        p = self.forward(q_rad) if p_m is None else np.asarray(p_m)
        w, _jp, jq = self._jacobians(p, q_rad)
        norms = np.linalg.norm(w, axis=1)
        return jq / (norms * self.l1), float(abs(np.linalg.det(w / norms[:, None])))

    def check_path(self, t_s, q_rad, what: str = "the command") -> None:
        """KinematicsError naming the time and the arm where a motor path leaves the workspace.

        Checked at every sample: an assembly exists (forward kinematics), no arm crosses or comes
        within SERIAL_MARGIN of its serial singularity (crank and rods in line), and the rods stay
        PARALLEL_MARGIN away from coplanar. A path through either singularity cannot be followed by
        the plant (its loop equations become singular: the integrator would crawl there).
        """
        t_s = np.asarray(t_s, dtype=float)
        q_rad = np.atleast_2d(np.asarray(q_rad, dtype=float))
        qT = np.ascontiguousarray(q_rad.T)
        cq, sq = np.cos(qT), np.sin(qT)
        c = self._centres_by_arm(cq, sq)
        pc = self._forward_by_arm(c, strict=False)
        assembled = np.isfinite(pc[0]) & np.isfinite(pc[1]) & np.isfinite(pc[2])
        w = tuple(np.where(assembled, pc[i], 0.0) - c[i] for i in range(3))      # rod vectors (3 arms, N)
        dc = (-self.l1 * sq * self.u[:, 0, None], -self.l1 * sq * self.u[:, 1, None], -self.l1 * cq)
        norms = np.sqrt(dot3(w, w))
        serial = (dot3(w, dc) / (norms * self.l1)).T                            # (N, 3 arms)
        unit = tuple(x / norms for x in w)
        w0, w1, w2 = (tuple(x[k] for x in unit) for k in range(3))
        parallel = np.abs(dot3(w0, cross3(w1, w2)))                           # |det| of the unit rod directions
        crossed = np.zeros_like(serial, dtype=bool)
        crossed[1:] = np.sign(serial[1:]) != np.sign(serial[:-1])
        bad_arm = crossed | (np.abs(serial) < SERIAL_MARGIN)
        bad = ~assembled | np.any(bad_arm, axis=1) | (parallel < PARALLEL_MARGIN)
        if not np.any(bad):
            return
        i = int(np.argmax(bad))            # the first sample that fails, checked as a user reads them
        t, deg = t_s[i], np.round(np.degrees(q_rad[i]), 3).tolist()
        if not assembled[i]:
            raise KinematicsError(f"{what} leaves the reachable workspace at t = {t:.4f} s: no assembly at "
                                  f"motor angles {deg} deg (the rods cannot reach the platform)")
        if np.any(bad_arm[i]):
            arms = ", ".join(ARM_NAMES[k] for k in np.flatnonzero(bad_arm[i]))
            raise KinematicsError(f"{what} leaves the reachable workspace at t = {t:.4f} s: arm {arms} reaches "
                                  f"its serial singularity (crank and rods in line) at motor angles {deg} deg")
        raise KinematicsError(f"{what} leaves the reachable workspace at t = {t:.4f} s: the rods of the "
                              f"three arms become coplanar (parallel singularity) at motor angles {deg} deg")

    # -- many samples at once: (N, 3) motor motion, vectorised over N (the plant's kinematic analysis) --
    # Worked component by component, each component an array with the samples last ((3 arms, N) or (N,)):
    # every numpy call then runs over the samples (on (N, 3) arrays it would loop over 3 at a time).
    def _centres_by_arm(self, cq, sq):
        """Sphere centres by component, each (3 arms, N), from cos q and sin q (3, N)."""
        rho = self.l0 + self.l1 * cq
        return rho * self.u[:, 0, None], rho * self.u[:, 1, None], -self.l1 * sq

    def _forward_by_arm(self, c, strict: bool, q=None):
        """The platform centre (three (N,) arrays) from the sphere centres c (``_centres_by_arm``): the
        trilateration of ``forward`` for every sample. ``strict=False``: NaN where there is no assembly."""
        c0, c1, c2 = (tuple(x[k] for x in c) for k in range(3))
        e1, e2 = sub3(c1, c0), sub3(c2, c0)
        n = cross3(e1, e2)
        norm_n = np.sqrt(dot3(n, n))
        if not strict:
            norm_n = np.where(norm_n < 1e-12, np.nan, norm_n)
        elif np.any(norm_n < 1e-12):
            i = int(np.argmax(norm_n < 1e-12))
            raise KinematicsError(f"forward kinematics: degenerate crank configuration q = {np.degrees(q[i])} deg")
        b1 = 0.5 * dot3(e1, add3(c1, c0))
        b2 = 0.5 * dot3(e2, add3(c2, c0))
        # the minimum-norm solution of [e1; e2] x = b (what lstsq gives per sample): A^T (A A^T)^-1 b,
        # with the 2 x 2 Gram matrix inverted in closed form (its determinant is |e1 x e2|^2 > 0)
        g11, g12, g22 = dot3(e1, e1), dot3(e1, e2), dot3(e2, e2)
        det = g11 * g22 - g12 * g12
        y1, y2 = (g22 * b1 - g12 * b2) / det, (g11 * b2 - g12 * b1) / det
        x0 = tuple(y1 * e1[i] + y2 * e2[i] for i in range(3))
        d = tuple(x / norm_n for x in n)
        w = sub3(x0, c0)
        bq = dot3(w, d)
        disc = bq * bq - (dot3(w, w) - self.L**2)
        if not strict:
            disc = np.where(disc < 0, np.nan, disc)
        elif np.any(disc < 0):
            i = int(np.argmax(disc < 0))
            raise KinematicsError(
                f"forward kinematics: motor angles {np.round(np.degrees(q[i]), 3).tolist()} deg "
                "leave the rods unable to meet (no assembly)")
        root = np.sqrt(disc)
        low = np.where(d[2] > 0, -bq - root, -bq + root)              # the solution below the base
        return tuple(x0[i] + low * d[i] for i in range(3))

    def forward_many(self, q_rad: np.ndarray, strict: bool = True) -> np.ndarray:
        """P [m] (N, 3) for motor angles (N, 3) [rad]: ``forward`` for every row at once.

        ``strict=False``: rows without an assembly are NaN instead of an error."""
        q = np.atleast_2d(np.asarray(q_rad, dtype=float))
        qT = np.ascontiguousarray(q.T)
        pc = self._forward_by_arm(self._centres_by_arm(np.cos(qT), np.sin(qT)), strict, q)
        return np.stack([pc[i] + self.tool[i] for i in range(3)], axis=1)

    def motion_by_arm(self, qT, dqT, ddqT, cq=None, sq=None):
        """The platform centre's position, velocity and acceleration, each three (N,) arrays, for motor
        motion by arm (3, N) (cos q and sin q if at hand): the vectorised core of ``motion``."""
        cq = np.cos(qT) if cq is None else cq
        sq = np.sin(qT) if sq is None else sq
        c = self._centres_by_arm(cq, sq)
        pc = self._forward_by_arm(c, True, qT.T)
        # rod vectors w_k = pc - centre_k (rows of the velocity equations W dP = jq dq), the crank tips'
        # derivatives in q, and W^-1 by columns (Cramer: its adjugate over its determinant)
        w = tuple(pc[i] - c[i] for i in range(3))
        dc = (-self.l1 * sq * self.u[:, 0, None], -self.l1 * sq * self.u[:, 1, None], -self.l1 * cq)
        ddc = (-self.l1 * cq * self.u[:, 0, None], -self.l1 * cq * self.u[:, 1, None], self.l1 * sq)
        w0, w1, w2 = (tuple(x[k] for x in w) for k in range(3))
        cols = (cross3(w1, w2), cross3(w2, w0), cross3(w0, w1))
        inv_det = 1.0 / dot3(w0, cols[0])
        inv = tuple(np.stack([cols[0][i], cols[1][i], cols[2][i]]) * inv_det for i in range(3))
        jq = dot3(w, dc)
        rhs = jq * dqT
        V = tuple((inv[i] * rhs).sum(axis=0) for i in range(3))
        wdot = tuple(V[i] - dc[i] * dqT for i in range(3))
        rhs = jq * ddqT + dot3(w, ddc) * (dqT * dqT) - dot3(wdot, wdot)
        A = tuple((inv[i] * rhs).sum(axis=0) for i in range(3))
        return pc, V, A

    def motion(self, q, dq, ddq):
        """P, dP/dt, d2P/dt2 for sampled motor motion (N, 3) arrays (vectorised over the samples)."""
        qT, dqT, ddqT = (np.ascontiguousarray(np.atleast_2d(np.asarray(x, dtype=float)).T) for x in (q, dq, ddq))
        pc, V, A = self.motion_by_arm(qT, dqT, ddqT)
        return (np.stack([pc[i] + self.tool[i] for i in range(3)], axis=1), np.stack(V, axis=1),
                np.stack(A, axis=1))


def dot3(a, b):
    """a . b for vectors given by their components (arrays over the samples)."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross3(a, b):
    """a x b for vectors given by their components (arrays over the samples)."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def add3(a, b):
    """a + b, by components."""
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def sub3(a, b):
    """a - b, by components."""
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])
