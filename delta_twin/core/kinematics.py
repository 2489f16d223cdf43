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


def _cross3(a, b):
    """a x b for (N, 3) arrays (numpy's cross moves axes about: slower on many small vectors)."""
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], axis=1)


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
        p = self.forward_many(q_rad, strict=False)
        assembled = np.all(np.isfinite(p), axis=1)
        w = self._rod_vectors_many(q_rad, np.where(assembled[:, None], p, 0.0))
        dc = (-self.l1 * np.sin(q_rad))[..., None] * self.u - (self.l1 * np.cos(q_rad))[..., None] * Z
        norms = np.linalg.norm(w, axis=2)
        serial = np.einsum("nij,nij->ni", w, dc) / (norms * self.l1)
        parallel = np.abs(np.linalg.det(w / norms[..., None]))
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
    def _centres_many(self, q: np.ndarray) -> np.ndarray:
        """Sphere centres (N, 3 arms, 3) for motor angles q (N, 3) [rad]."""
        return (self.l0 + self.l1 * np.cos(q))[..., None] * self.u - (self.l1 * np.sin(q))[..., None] * Z

    def forward_many(self, q_rad: np.ndarray, strict: bool = True) -> np.ndarray:
        """P [m] (N, 3) for motor angles (N, 3) [rad]: ``forward`` for every row at once.

        ``strict=False``: rows without an assembly are NaN instead of an error."""
        q = np.atleast_2d(np.asarray(q_rad, dtype=float))
        c = self._centres_many(q)
        e1, e2 = c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]
        n = np.cross(e1, e2)
        norm_n = np.linalg.norm(n, axis=1)
        if not strict:
            norm_n = np.where(norm_n < 1e-12, np.nan, norm_n)
        elif np.any(norm_n < 1e-12):
            i = int(np.argmax(norm_n < 1e-12))
            raise KinematicsError(f"forward kinematics: degenerate crank configuration q = {np.degrees(q[i])} deg")
        b1 = 0.5 * np.einsum("ij,ij->i", e1, c[:, 1] + c[:, 0])
        b2 = 0.5 * np.einsum("ij,ij->i", e2, c[:, 2] + c[:, 0])
        # the minimum-norm solution of [e1; e2] x = b (what lstsq gives per sample): A^T (A A^T)^-1 b,
        # with the 2 x 2 Gram matrix inverted in closed form (its determinant is |e1 x e2|^2 > 0)
        g11, g12, g22 = (np.einsum("ij,ij->i", x, y) for x, y in ((e1, e1), (e1, e2), (e2, e2)))
        det = g11 * g22 - g12 * g12
        y1, y2 = (g22 * b1 - g12 * b2) / det, (g11 * b2 - g12 * b1) / det
        x0 = y1[:, None] * e1 + y2[:, None] * e2
        d = n / norm_n[:, None]
        w = x0 - c[:, 0]
        bq = np.einsum("ij,ij->i", w, d)
        disc = bq * bq - (np.einsum("ij,ij->i", w, w) - self.L**2)
        if not strict:
            disc = np.where(disc < 0, np.nan, disc)
        elif np.any(disc < 0):
            i = int(np.argmax(disc < 0))
            raise KinematicsError(
                f"forward kinematics: motor angles {np.round(np.degrees(q[i]), 3).tolist()} deg "
                "leave the rods unable to meet (no assembly)")
        root = np.sqrt(disc)
        low = np.where(d[:, 2] > 0, -bq - root, -bq + root)           # the solution below the base
        return x0 + low[:, None] * d + self.tool

    def _rod_vectors_many(self, q, p):
        """w_k = platform centre - sphere centre k (N, 3, 3): the rod direction of each arm times L."""
        return (p - self.tool)[:, None, :] - self._centres_many(q)

    def _rates_many(self, q_rad, p_m):
        """Rod vectors w (N, 3, 3), the inverse of the matrix of their rows (Cramer: cross products, one for
        both velocity and acceleration), the crank tips' derivatives in q and jq = w_k . dc_k/dq_k."""
        w = self._rod_vectors_many(q_rad, p_m)
        w0, w1, w2 = w[:, 0], w[:, 1], w[:, 2]
        cols = np.stack([_cross3(w1, w2), _cross3(w2, w0), _cross3(w0, w1)], axis=2)   # adjugate, by columns
        inv = cols / np.einsum("ij,ij->i", w0, cols[:, :, 0])[:, None, None]
        s, c = np.sin(q_rad)[..., None], np.cos(q_rad)[..., None]
        dc = -self.l1 * (s * self.u + c * Z)
        ddc = -self.l1 * (c * self.u - s * Z)
        return w, inv, dc, ddc, np.einsum("nij,nij->ni", w, dc)

    def velocity_many(self, q_rad, dq_rad_s, p_m, _rates=None) -> np.ndarray:
        """dP/dt [m/s] (N, 3), as ``velocity`` row by row."""
        _w, inv, _dc, _ddc, jq = self._rates_many(q_rad, p_m) if _rates is None else _rates
        return np.einsum("nij,nj->ni", inv, jq * dq_rad_s)

    def acceleration_many(self, q_rad, dq_rad_s, ddq_rad_s2, p_m, v_m_s, _rates=None) -> np.ndarray:
        """d2P/dt2 [m/s^2] (N, 3), as ``acceleration`` row by row."""
        w, inv, dc, ddc, jq = self._rates_many(q_rad, p_m) if _rates is None else _rates
        wdot = v_m_s[:, None, :] - dc * dq_rad_s[..., None]
        rhs = (jq * ddq_rad_s2 + np.einsum("nij,nij->ni", w, ddc) * dq_rad_s**2
               - np.einsum("nij,nij->ni", wdot, wdot))
        return np.einsum("nij,nj->ni", inv, rhs)

    def motion(self, q, dq, ddq):
        """P, dP/dt, d2P/dt2 for sampled motor motion (N, 3) arrays (vectorised over the samples)."""
        q, dq, ddq = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (q, dq, ddq))
        P = self.forward_many(q)
        rates = self._rates_many(q, P)
        V = self.velocity_many(q, dq, P, rates)
        return P, V, self.acceleration_many(q, dq, ddq, P, V, rates)
