"""The dynamic analysis compiled: the clearance models' equations of motion and their RK45, in numba.

Why: with clearance every ball is free in its socket, so the plant must integrate (no kinematic
analysis), and its explicit RK45 takes 30 000 to 130 000 evaluations of the equations of motion for
the paper's 0.2 s motion (the platform rocking on its steel contacts near 13 kHz holds the step at
35-50 us). In Python each evaluation costs some forty numpy and Pinocchio calls (~300 us); compiled
as one function it costs a few microseconds, and the integrator's own bookkeeping (scipy's RK45 is
Python too) is compiled with it.

What it computes is what ``Plant._evaluate`` computes without loop constraints (clearance: the
motors prescribed, every other body free but for the contact forces):

    M_uu a_u = f_u - h_u - M_um a_m,   T = M_mu a_u + M_mm a_m + h_m - f_m

with M and h from the same Pinocchio model, read once (``CompiledModel``): every Pinocchio joint of the
Delta model (revolute, prismatic, translation, universal, spherical ZYX) is a chain of one-axis joints
through one point, so the kernel runs the textbook recursive algorithms (Featherstone, "Rigid Body
Dynamics Algorithms", 2008: spatial vectors in frame `base` about its origin; the composite-rigid-body
mass matrix; the recursive Newton-Euler bias forces; the sparse LTDL factorisation of M_uu along the
tree, section 6.3) over one-axis joints. The effects' forces come in the few kinds a kernel knows
(``Effect.compiled_terms``: ball-in-socket contact, the rod pairs' preload springs, joint friction,
linear spring-dampers on coordinates); a plant with an effect that has none is integrated by the
reference path (``simulation.analysis: dynamic``), which stays the reference solution: this path is
tested against it (tests/unit/test_compiled.py: the same mass matrix, bias forces, accelerations and
torques to 1e-10 at random states; tests/integration/test_clearance.py: whole runs).

The integrator is scipy's RK45 (Dormand-Prince 5(4), the same tableau, read from ``scipy.integrate.RK45``,
the same error norm, step-size control, first step and dense output, the same stamps on step
boundaries), so that a run takes the same steps as ``analysis: dynamic`` up to rounding.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from numba import njit
from scipy.integrate import RK45

from delta_twin.core.errors import SimulationError

#: the kernel's RK45 coefficients: scipy's own (the public class's tableau), so both paths integrate alike
_A, _B, _C, _E, _P = (np.ascontiguousarray(RK45.A, dtype=float), np.ascontiguousarray(RK45.B, dtype=float),
                      np.ascontiguousarray(RK45.C, dtype=float), np.ascontiguousarray(RK45.E, dtype=float),
                      np.ascontiguousarray(RK45.P, dtype=float))
#: CHOSEN: a compiled chunk returns to Python after this many output stamps (3.2 ms of motion at 10 kHz), so
#: that a node publishes while the run goes on and the progress bar moves, at ~20 us of Python per chunk
ROWS_PER_CHUNK = 32
#: numba caches the compiled kernels beside this file (about a minute's compile, once per install; a process
#: then loads them in about a second)
_CACHE = True

REVOLUTE, PRISMATIC = 0, 1
HERTZ, ADAMS_IMPACT = 0, 1


# -- the model, read from Pinocchio -------------------------------------------------------------------
def _one_axis_joints(joint) -> list[tuple[int, np.ndarray]]:
    """A Pinocchio joint as one-axis joints through its origin, in its velocity order: (kind, axis)."""
    name = joint.shortname()
    ex, ey, ez = np.eye(3)
    if name in ("JointModelRX", "JointModelRY", "JointModelRZ"):
        return [(REVOLUTE, {"X": ex, "Y": ey, "Z": ez}[name[-1]])]
    if name in ("JointModelPX", "JointModelPY", "JointModelPZ"):
        return [(PRISMATIC, {"X": ex, "Y": ey, "Z": ez}[name[-1]])]
    if name == "JointModelTranslation":
        return [(PRISMATIC, ex), (PRISMATIC, ey), (PRISMATIC, ez)]
    if name == "JointModelSphericalZYX":
        return [(REVOLUTE, ez), (REVOLUTE, ey), (REVOLUTE, ex)]
    if name == "JointModelUniversal":
        concrete = joint.extract()
        return [(REVOLUTE, np.array(concrete.axis1, dtype=float)), (REVOLUTE, np.array(concrete.axis2, dtype=float))]
    raise SimulationError(f"the compiled dynamic analysis has no joint of kind {name}")


@dataclass
class CompiledModel:
    """The Delta model's tree as arrays over its velocity coordinates (one one-axis joint each)."""

    parent: np.ndarray          # (nv,) the coordinate's parent coordinate (-1: the base)
    kind: np.ndarray            # (nv,) REVOLUTE or PRISMATIC
    axis: np.ndarray            # (nv, 3) unit axis in the coordinate's frame
    R0: np.ndarray              # (nv, 3, 3) fixed placement in the parent's frame (rotation) ...
    p0: np.ndarray              # (nv, 3) ... and translation [m]
    placed: np.ndarray          # (nv,) whether there is one (False: an inner axis of a joint, at its parent's frame)
    mass: np.ndarray            # (nv,) the body carried by the coordinate [kg] (0: an inner axis of a joint)
    com: np.ndarray             # (nv, 3) its centre of mass in the coordinate's frame [m]
    inertia: np.ndarray         # (nv, 3, 3) its rotational inertia about the centre of mass [kg m^2]
    armature: np.ndarray        # (nv,) added to the mass matrix's diagonal (the motors' rotors) [kg m^2]
    motor_v: np.ndarray         # (3,) the prescribed coordinates
    u_v: np.ndarray             # (nu,) the free ones
    u_parent: np.ndarray        # (nu,) the nearest free ancestor, as an index into u_v (-1: none)
    point_body: np.ndarray      # (n_points,) coordinate whose body carries each point
    point_local: np.ndarray     # (n_points, 3) the point in that body's frame [m]
    gravity: np.ndarray         # (3,) [m/s^2]

    def as_tuple(self) -> tuple:
        """The fields in their declared order: the kernel's ``tree`` (``_evaluate`` unpacks it so; numba takes
        tuples of arrays, not dataclasses)."""
        return tuple(getattr(self, f.name) for f in fields(self))

    @classmethod
    def from_pinocchio(cls, model, points: list[tuple[int, np.ndarray]], motor_v, u_v) -> "CompiledModel":
        """From a Pinocchio model whose coordinates are all Euclidean (nq == nv), with the points the
        kernel must follow as (Pinocchio joint, position in its frame)."""
        nv = model.nv
        parent = np.full(nv, -1, dtype=np.int64)
        kind = np.zeros(nv, dtype=np.int64)
        axis = np.zeros((nv, 3))
        R0 = np.tile(np.eye(3), (nv, 1, 1))
        p0 = np.zeros((nv, 3))
        placed = np.zeros(nv, dtype=np.bool_)
        mass = np.zeros(nv)
        com = np.zeros((nv, 3))
        inertia = np.zeros((nv, 3, 3))
        last = {0: -1}              # Pinocchio joint -> its last coordinate (the one that carries its body)
        for j in range(1, model.njoints):
            joint = model.joints[j]
            if joint.idx_q != joint.idx_v:
                raise SimulationError("the compiled dynamic analysis needs Euclidean coordinates (nq == nv)")
            prev = last[model.parents[j]]
            for s, (k, ax) in enumerate(_one_axis_joints(joint)):
                iv = joint.idx_v + s
                parent[iv], kind[iv], axis[iv] = prev, k, ax
                if s == 0:
                    placement = model.jointPlacements[j]
                    R0[iv], p0[iv], placed[iv] = placement.rotation, placement.translation, True
                prev = iv
            last[j] = prev
            body = model.inertias[j]
            mass[prev], com[prev], inertia[prev] = body.mass, body.lever, body.inertia
        u_v = np.asarray(u_v, dtype=np.int64)
        where = {int(v): i for i, v in enumerate(u_v)}
        u_parent = np.full(len(u_v), -1, dtype=np.int64)
        for i, v in enumerate(u_v):
            p = parent[v]
            while p >= 0 and int(p) not in where:
                p = parent[p]
            u_parent[i] = where[int(p)] if p >= 0 else -1
        return cls(parent, kind, axis, R0, p0, placed, mass, com, inertia, np.array(model.armature, dtype=float),
                   np.asarray(motor_v, dtype=np.int64), u_v, u_parent,
                   np.array([last[j] for j, _ in points], dtype=np.int64),
                   np.array([p for _, p in points], dtype=float).reshape(-1, 3),
                   np.array(model.gravity.linear, dtype=float))


# -- spatial algebra (frame base, about its origin: motion (w, v_O), force (n_O, f)) -------------------
@njit(cache=_CACHE, error_model="numpy")
def _dot(a, b):
    r = 0.0
    for i in range(len(a)):
        r += a[i] * b[i]
    return r


# the kernels below write into arrays they are given and keep to scalars inside: at a few microseconds an
# evaluation, an allocation of a small array (tens of nanoseconds) per operation would be most of the cost
@njit(cache=_CACHE, error_model="numpy")
def _forward(q, parent, kind, axis, R0, p0, placed, oR, op, S, Rpre, o, a):
    """Every coordinate's frame in base (oR (nv, 3, 3), op (nv, 3)) and its spatial axis S (nv, 6);
    Rpre, o, a: work arrays (3, 3), (3,), (3,)."""
    nv = len(q)
    for e in range(nv):
        p = parent[e]
        for i in range(3):
            if p >= 0 and not placed[e]:        # an inner axis of a joint: the parent's frame itself
                for j in range(3):
                    Rpre[i, j] = oR[p, i, j]
                o[i] = op[p, i]
            elif p < 0:
                for j in range(3):
                    Rpre[i, j] = R0[e, i, j]
                o[i] = p0[e, i]
            else:
                for j in range(3):
                    Rpre[i, j] = oR[p, i, 0] * R0[e, 0, j] + oR[p, i, 1] * R0[e, 1, j] + oR[p, i, 2] * R0[e, 2, j]
                o[i] = op[p, i] + oR[p, i, 0] * p0[e, 0] + oR[p, i, 1] * p0[e, 1] + oR[p, i, 2] * p0[e, 2]
        x, y, z = axis[e, 0], axis[e, 1], axis[e, 2]
        for i in range(3):
            a[i] = Rpre[i, 0] * x + Rpre[i, 1] * y + Rpre[i, 2] * z
        if kind[e] == REVOLUTE:
            c, s_ = np.cos(q[e]), np.sin(q[e])
            C = 1.0 - c
            # Rodrigues' rotation about the unit axis (x, y, z), then oR = Rpre Rj
            j00, j01, j02 = c + x * x * C, x * y * C - z * s_, x * z * C + y * s_
            j10, j11, j12 = y * x * C + z * s_, c + y * y * C, y * z * C - x * s_
            j20, j21, j22 = z * x * C - y * s_, z * y * C + x * s_, c + z * z * C
            for i in range(3):
                r0, r1, r2 = Rpre[i, 0], Rpre[i, 1], Rpre[i, 2]
                oR[e, i, 0] = r0 * j00 + r1 * j10 + r2 * j20
                oR[e, i, 1] = r0 * j01 + r1 * j11 + r2 * j21
                oR[e, i, 2] = r0 * j02 + r1 * j12 + r2 * j22
                op[e, i] = o[i]
                S[e, i] = a[i]
            S[e, 3] = o[1] * a[2] - o[2] * a[1]
            S[e, 4] = o[2] * a[0] - o[0] * a[2]
            S[e, 5] = o[0] * a[1] - o[1] * a[0]
        else:
            for i in range(3):
                for j in range(3):
                    oR[e, i, j] = Rpre[i, j]
                op[e, i] = o[i] + a[i] * q[e]
                S[e, i] = 0.0
                S[e, 3 + i] = a[i]


@njit(cache=_CACHE, error_model="numpy")
def _body_inertias(oR, op, mass, com, inertia, I6, c_w, RI):
    """Spatial inertia I6 (nv, 6, 6) of each coordinate's body in base about its origin (zero where none);
    centres of mass c_w; RI: a (3, 3) work array."""
    nv = len(mass)
    for e in range(nv):
        m = mass[e]
        if m == 0.0:        # (the mass matrix left a composite here)
            for i in range(6):
                for j in range(6):
                    I6[e, i, j] = 0.0
            continue
        for i in range(3):
            c_w[e, i] = op[e, i] + oR[e, i, 0] * com[e, 0] + oR[e, i, 1] * com[e, 1] + oR[e, i, 2] * com[e, 2]
            for j in range(3):
                RI[i, j] = oR[e, i, 0] * inertia[e, 0, j] + oR[e, i, 1] * inertia[e, 1, j] + oR[e, i, 2] * inertia[e, 2, j]
        cx, cy, cz = c_w[e, 0], c_w[e, 1], c_w[e, 2]
        # -m [c]x [c]x = m (|c|^2 1 - c c^T)
        cc = cx * cx + cy * cy + cz * cz
        for i in range(3):
            for j in range(3):
                Ic = RI[i, 0] * oR[e, j, 0] + RI[i, 1] * oR[e, j, 1] + RI[i, 2] * oR[e, j, 2]
                I6[e, i, j] = Ic + m * ((cc if i == j else 0.0) - c_w[e, i] * c_w[e, j])
        I6[e, 0, 3], I6[e, 0, 4], I6[e, 0, 5] = 0.0, -m * cz, m * cy
        I6[e, 1, 3], I6[e, 1, 4], I6[e, 1, 5] = m * cz, 0.0, -m * cx
        I6[e, 2, 3], I6[e, 2, 4], I6[e, 2, 5] = -m * cy, m * cx, 0.0
        for i in range(3):
            for j in range(3):
                I6[e, 3 + i, j] = I6[e, j, 3 + i]
                I6[e, 3 + i, 3 + j] = m if i == j else 0.0


@njit(cache=_CACHE, error_model="numpy")
def _velocities(v, S, parent, V):
    for e in range(len(v)):
        p = parent[e]
        for i in range(6):
            V[e, i] = S[e, i] * v[e] + (V[p, i] if p >= 0 else 0.0)


@njit(cache=_CACHE, error_model="numpy")
def _accelerations(v, a, S, V, parent, base, A):
    """Spatial accelerations A (nv, 6) for the coordinates' accelerations a, the base accelerating at ``base``:
    A_e = A_parent + (V_e x S_e) v_e + S_e a_e."""
    for e in range(len(v)):
        p = parent[e]
        wx, wy, wz, ux, uy, uz = V[e, 0], V[e, 1], V[e, 2], V[e, 3], V[e, 4], V[e, 5]
        sx, sy, sz, tx, ty, tz = S[e, 0], S[e, 1], S[e, 2], S[e, 3], S[e, 4], S[e, 5]
        c0 = wy * sz - wz * sy
        c1 = wz * sx - wx * sz
        c2 = wx * sy - wy * sx
        c3 = wy * tz - wz * ty + uy * sz - uz * sy
        c4 = wz * tx - wx * tz + uz * sx - ux * sz
        c5 = wx * ty - wy * tx + ux * sy - uy * sx
        ve, ae = v[e], a[e]
        A[e, 0] = (A[p, 0] if p >= 0 else base[0]) + c0 * ve + sx * ae
        A[e, 1] = (A[p, 1] if p >= 0 else base[1]) + c1 * ve + sy * ae
        A[e, 2] = (A[p, 2] if p >= 0 else base[2]) + c2 * ve + sz * ae
        A[e, 3] = (A[p, 3] if p >= 0 else base[3]) + c3 * ve + tx * ae
        A[e, 4] = (A[p, 4] if p >= 0 else base[4]) + c4 * ve + ty * ae
        A[e, 5] = (A[p, 5] if p >= 0 else base[5]) + c5 * ve + tz * ae


@njit(cache=_CACHE, error_model="numpy")
def _mass_matrix(S, Ic, parent, armature, M, F):
    """The joint-space mass matrix M (nv, nv) by composite rigid bodies, in base; Ic (nv, 6, 6) holds the
    bodies' inertias on entry and their composites on return; F: a (6,) work array. Writes the entries of
    the tree's ancestor pairs only: the others are zero from M's allocation and stay so (zeroing all of M at
    every evaluation was a tenth of its cost with 87 coordinates)."""
    nv = len(parent)
    for e in range(nv - 1, -1, -1):
        p = parent[e]
        if p >= 0:
            for i in range(6):
                for j in range(6):
                    Ic[p, i, j] += Ic[e, i, j]
    for e in range(nv):
        for i in range(6):
            r = 0.0
            for j in range(6):
                r += Ic[e, i, j] * S[e, j]
            F[i] = r
        M[e, e] = _dot(S[e], F) + armature[e]
        j = parent[e]
        while j >= 0:
            M[e, j] = M[j, e] = _dot(S[j], F)
            j = parent[j]


@njit(cache=_CACHE, error_model="numpy")
def _inverse_dynamics(S, V, A, I6, parent, f_ext, tau, F, IV):
    """tau (nv,): the generalized forces of the motion (V, A) less the external spatial forces f_ext (nv, 6):
    F_e = I_e A_e + V_e x* I_e V_e - f_ext_e, summed from the leaves, tau_e = S_e . F_e (F (nv, 6), IV (6,):
    work arrays)."""
    nv = len(parent)
    for e in range(nv):
        if I6[e, 3, 3] == 0.0:          # no body on this axis (an inner axis of a joint): its force passes on
            for i in range(6):
                F[e, i] = -f_ext[e, i]
            continue
        for i in range(6):
            r, s_ = 0.0, 0.0
            for j in range(6):
                r += I6[e, i, j] * A[e, j]
                s_ += I6[e, i, j] * V[e, j]
            F[e, i] = r - f_ext[e, i]
            IV[i] = s_
        wx, wy, wz, ux, uy, uz = V[e, 0], V[e, 1], V[e, 2], V[e, 3], V[e, 4], V[e, 5]
        nx, ny, nz, fx, fy, fz = IV[0], IV[1], IV[2], IV[3], IV[4], IV[5]
        F[e, 0] += wy * nz - wz * ny + uy * fz - uz * fy
        F[e, 1] += wz * nx - wx * nz + uz * fx - ux * fz
        F[e, 2] += wx * ny - wy * nx + ux * fy - uy * fx
        F[e, 3] += wy * fz - wz * fy
        F[e, 4] += wz * fx - wx * fz
        F[e, 5] += wx * fy - wy * fx
    for e in range(nv - 1, -1, -1):
        tau[e] = _dot(S[e], F[e])
        p = parent[e]
        if p >= 0:
            for i in range(6):
                F[p, i] += F[e, i]


@njit(cache=_CACHE, error_model="numpy")
def _add_force(f_ext, body, r, F, sign):
    """Add sign * (a force F (3,) at the point r (3,)) to body's spatial force about the origin (r x F, F)."""
    f_ext[body, 0] += sign * (r[1] * F[2] - r[2] * F[1])
    f_ext[body, 1] += sign * (r[2] * F[0] - r[0] * F[2])
    f_ext[body, 2] += sign * (r[0] * F[1] - r[1] * F[0])
    f_ext[body, 3] += sign * F[0]
    f_ext[body, 4] += sign * F[1]
    f_ext[body, 5] += sign * F[2]


@njit(cache=_CACHE, error_model="numpy")
def _ltdl_solve_in_place(H, b, lam):
    """(x, ok): x with H x = b for H (n, n) symmetric positive definite whose sparsity follows the tree lam
    (H_ij nonzero only where one is an ancestor of the other): H = L^T D L (Featherstone 6.3), H overwritten
    with its factors and b with the solution; ok False where a pivot is not positive."""
    n = len(b)
    for k in range(n - 1, -1, -1):
        i = lam[k]
        while i >= 0:
            a = H[k, i] / H[k, k]
            j = i
            while j >= 0:
                H[i, j] -= a * H[k, j]
                j = lam[j]
            H[k, i] = a
            i = lam[i]
    x = b
    for i in range(n - 1, -1, -1):
        j = lam[i]
        while j >= 0:
            x[j] -= H[i, j] * x[i]
            j = lam[j]
    for i in range(n):
        if not H[i, i] > 0.0:
            return x, False
        x[i] /= H[i, i]
    for i in range(n):
        j = lam[i]
        while j >= 0:
            x[i] -= H[i, j] * x[j]
            j = lam[j]
    return x, True


# -- the command: a piecewise quintic in Bernstein form, held outside its span --------------------------
@njit(cache=_CACHE, error_model="numpy")
def _command(t, ctrl, knots):
    """q, dq, ddq (3,) at t of the Bernstein quintic with control points ctrl (6, n_pieces, 3) on knots."""
    t0, t1 = knots[0], knots[-1]
    inside = t0 <= t <= t1
    tc = min(max(t, t0), t1)
    i = np.searchsorted(knots, tc, side="right") - 1
    i = min(max(i, 0), len(knots) - 2)
    h = knots[i + 1] - knots[i]
    s = (tc - knots[i]) / h
    r = 1.0 - s
    s2, r2 = s * s, r * r
    b50, b51, b52, b53, b54, b55 = r2 * r2 * r, 5 * s * r2 * r2, 10 * s2 * r2 * r, 10 * s2 * s * r2, 5 * s2 * s2 * r, s2 * s2 * s
    b40, b41, b42, b43, b44 = r2 * r2, 4 * s * r2 * r, 6 * s2 * r2, 4 * s2 * s * r, s2 * s2
    b30, b31, b32, b33 = r2 * r, 3 * s * r2, 3 * s2 * r, s2 * s
    q = np.empty(3)
    dq = np.zeros(3)
    ddq = np.zeros(3)
    for j in range(3):
        c0, c1, c2, c3, c4, c5 = ctrl[0, i, j], ctrl[1, i, j], ctrl[2, i, j], ctrl[3, i, j], ctrl[4, i, j], ctrl[5, i, j]
        q[j] = b50 * c0 + b51 * c1 + b52 * c2 + b53 * c3 + b54 * c4 + b55 * c5
        if inside:
            dq[j] = 5.0 / h * (b40 * (c1 - c0) + b41 * (c2 - c1) + b42 * (c3 - c2) + b43 * (c4 - c3) + b44 * (c5 - c4))
            ddq[j] = 20.0 / (h * h) * (b30 * (c2 - 2.0 * c1 + c0) + b31 * (c3 - 2.0 * c2 + c1)
                                       + b32 * (c4 - 2.0 * c3 + c2) + b33 * (c5 - 2.0 * c4 + c3))
    return q, dq, ddq


# -- one evaluation --------------------------------------------------------------------------------------
@njit(cache=_CACHE, error_model="numpy")
def _workspace(nv, nu, n_pts, n_joints):
    """The arrays one evaluation works in (nv coordinates, nu of them free, n_pts points, n_joints spherical
    joints), allocated once per run (an evaluation allocates nothing)."""
    return (np.zeros(nv), np.zeros(nv), np.zeros((nv, 3, 3)), np.zeros((nv, 3)), np.zeros((nv, 6)),
            np.zeros((nv, 6, 6)), np.zeros((nv, 3)), np.zeros((nv, 6)), np.zeros((n_pts, 3)), np.zeros((n_pts, 3)),
            np.zeros((nv, 6)), np.zeros((n_joints, 3)), np.zeros((nv, nv)), np.zeros((nv, 6)), np.zeros(nv),
            np.zeros((nu, nu)), np.zeros(nu), np.zeros(2 * nu), np.zeros(22), np.zeros(nv), np.zeros(nv),
            np.zeros((nv, 6)), np.zeros((nv, 6)), np.zeros((3, 3)), np.zeros(3), np.zeros(3), np.zeros(6))


@njit(cache=_CACHE, error_model="numpy")
def _evaluate(t, y, tree, forces, ctrl, knots, full, ws):
    """dy/dt at (t, y); with ``full`` also the outputs (torques, tool point, energy, joint forces, points).
    Returns (dy, out, joint forces, points): arrays of the workspace ws (``_workspace``), valid until the next
    evaluation."""
    (parent, kind, axis, R0, p0, placed, mass, com, inertia, armature, motor_v, u_v, u_parent,
     point_body, point_local, gravity) = tree
    (q, v, oR, op, S, I6, c_w, V, pts, vel, f_ext, on_ball, M, A, tau0, M_uu, rhs, dy, out, a0, a_full, A_true,
     F6, W33, W3a, W3b, W6) = ws
    (n_joints, law, clearance, stiffness, damping, k_imp, e_imp, c_imp, d_imp,
     preload, pair_a, pair_b, mu_s, mu_k, lever, v_s, v_eps, spring_v, spring_k, spring_d) = forces
    nv = len(parent)
    nu = len(u_v)
    qm, dqm, ddqm = _command(t, ctrl, knots)
    for i in range(3):
        q[motor_v[i]] = qm[i]
        v[motor_v[i]] = dqm[i]
    for i in range(nu):
        q[u_v[i]] = y[i]
        v[u_v[i]] = y[nu + i]
    _forward(q, parent, kind, axis, R0, p0, placed, oR, op, S, W33, W3a, W3b)
    _body_inertias(oR, op, mass, com, inertia, I6, c_w, W33)
    _velocities(v, S, parent, V)
    # the points the forces act at (balls, sockets, the tool point) and their velocities
    n_pts = len(point_body)
    for i in range(n_pts):
        b = point_body[i]
        for k in range(3):
            pts[i, k] = op[b, k] + oR[b, k, 0] * point_local[i, 0] + oR[b, k, 1] * point_local[i, 1] + \
                oR[b, k, 2] * point_local[i, 2]
        rx, ry, rz = pts[i, 0], pts[i, 1], pts[i, 2]
        vel[i, 0] = V[b, 3] + V[b, 1] * rz - V[b, 2] * ry
        vel[i, 1] = V[b, 4] + V[b, 2] * rx - V[b, 0] * rz
        vel[i, 2] = V[b, 5] + V[b, 0] * ry - V[b, 1] * rx
    # the effects' forces as spatial forces on the bodies (about the origin of base), and on coordinates
    f_ext[:, :] = 0.0
    F = W3a
    for i in range(n_joints):
        bi, si = i, n_joints + i              # the points: every joint's ball, then every joint's socket
        dx, dy_, dz = pts[bi, 0] - pts[si, 0], pts[bi, 1] - pts[si, 1], pts[bi, 2] - pts[si, 2]
        dist = np.sqrt(dx * dx + dy_ * dy_ + dz * dz)
        inv = 1.0 / max(dist, 1e-300)
        nx, ny, nz = dx * inv, dy_ * inv, dz * inv
        rate = nx * (vel[bi, 0] - vel[si, 0]) + ny * (vel[bi, 1] - vel[si, 1]) + nz * (vel[bi, 2] - vel[si, 2])
        pen = max(dist - clearance, 0.0)
        if law == ADAMS_IMPACT:
            x = min(pen / d_imp, 1.0)
            fn = k_imp * pen**e_imp + x * x * (3.0 - 2.0 * x) * c_imp * rate
        else:
            fn = stiffness * (pen * np.sqrt(pen)) * (1.0 + damping * rate)
        fn = max(fn, 0.0)
        F[0], F[1], F[2] = -fn * nx, -fn * ny, -fn * nz
        on_ball[i, 0], on_ball[i, 1], on_ball[i, 2] = F[0], F[1], F[2]
        # on the ball at its centre, its reaction on the socket's body at the socket centre (as the
        # reference path's J_ball - J_socket applies it)
        _add_force(f_ext, point_body[bi], pts[bi], F, 1.0)
        _add_force(f_ext, point_body[si], pts[si], F, -1.0)
    if preload > 0.0:
        for k in range(len(pair_a)):
            ia, ib = pair_a[k], pair_b[k]                   # (balls: the first n_joints points)
            for j in range(3):
                F[j] = pts[ib, j] - pts[ia, j]
            scale = preload / np.sqrt(F[0] * F[0] + F[1] * F[1] + F[2] * F[2])
            for j in range(3):
                F[j] *= scale
            _add_force(f_ext, point_body[ia], pts[ia], F, 1.0)
            _add_force(f_ext, point_body[ib], pts[ib], F, -1.0)
    if lever > 0.0:
        for i in range(n_joints):
            b, s_ = point_body[i], point_body[n_joints + i]
            wx, wy, wz = V[b, 0] - V[s_, 0], V[b, 1] - V[s_, 1], V[b, 2] - V[s_, 2]
            speed = np.sqrt(wx * wx + wy * wy + wz * wz)
            if speed > 0.0:
                mu = mu_k + (mu_s - mu_k) * np.exp(-(speed / v_s) ** 2)
                size = np.sqrt(on_ball[i, 0] ** 2 + on_ball[i, 1] ** 2 + on_ball[i, 2] ** 2)
                g = -mu * lever * np.tanh(speed / v_eps) / speed * size
                f_ext[b, 0] += g * wx
                f_ext[b, 1] += g * wy
                f_ext[b, 2] += g * wz
                f_ext[s_, 0] -= g * wx
                f_ext[s_, 1] -= g * wy
                f_ext[s_, 2] -= g * wz
    # M a + h - f = tau with the motors' accelerations given: h and the external forces at a_u = 0
    base = W6
    for i in range(3):
        base[i] = 0.0
        base[3 + i] = -gravity[i]
    for i in range(3):
        a0[motor_v[i]] = ddqm[i]          # (a0 is zero on every free coordinate)
    _accelerations(v, a0, S, V, parent, base, A)
    _inverse_dynamics(S, V, A, I6, parent, f_ext, tau0, F6, W3b)
    _mass_matrix(S, I6, parent, armature, M, W6)         # I6 becomes the composite inertias here
    for e in range(nv):
        tau0[e] += armature[e] * a0[e]                  # = M_:m a_m + h - f, less the coordinates' springs
    for k in range(len(spring_v)):
        iv = spring_v[k]
        tau0[iv] += spring_k[k] * q[iv] + spring_d[k] * v[iv]
    for i in range(nu):         # M_uu on the free tree's ancestor pairs, the only entries its LTDL reads
        rhs[i] = -tau0[u_v[i]]
        M_uu[i, i] = M[u_v[i], u_v[i]]
        j = u_parent[i]
        while j >= 0:
            M_uu[i, j] = M[u_v[i], u_v[j]]
            j = u_parent[j]
    a_u, ok = _ltdl_solve_in_place(M_uu, rhs, u_parent)
    dy[:nu] = y[nu:]
    dy[nu:] = a_u
    # out: tau, p, v, a, energy, then the command's q, dq, ddq (written with full only)
    if not ok:
        dy[:] = np.nan
        return dy, out, on_ball, pts
    if full:
        for i in range(3):
            r = tau0[motor_v[i]]
            for j in range(nu):
                r += M[motor_v[i], u_v[j]] * a_u[j]
            out[i] = r
        a_full[:] = a0
        for i in range(nu):
            a_full[u_v[i]] = a_u[i]
        W6[:] = 0.0
        _accelerations(v, a_full, S, V, parent, W6, A_true)
        tool = n_pts - 1
        b = point_body[tool]
        rx, ry, rz = pts[tool, 0], pts[tool, 1], pts[tool, 2]
        wx, wy, wz = V[b, 0], V[b, 1], V[b, 2]
        vx, vy, vz = vel[tool, 0], vel[tool, 1], vel[tool, 2]
        ax, ay, az = A_true[b, 0], A_true[b, 1], A_true[b, 2]
        # classical acceleration of the tool point: a_O + alpha x r + w x v_P
        out[9] = A_true[b, 3] + ay * rz - az * ry + wy * vz - wz * vy
        out[10] = A_true[b, 4] + az * rx - ax * rz + wz * vx - wx * vz
        out[11] = A_true[b, 5] + ax * ry - ay * rx + wx * vy - wy * vx
        potential = 0.0
        for e in range(nv):
            potential -= mass[e] * _dot(gravity, c_w[e])
        out[3:6] = pts[tool]
        out[6:9] = vel[tool]
        kinetic = 0.0
        for i in range(nv):
            kinetic += v[i] * _dot(M[i], v)
        out[12] = 0.5 * kinetic + potential
        out[13:16] = qm
        out[16:19] = dqm
        out[19:22] = ddqm
    return dy, out, on_ball, pts


# -- scipy's RK45, compiled ------------------------------------------------------------------------------
@njit(cache=_CACHE, error_model="numpy")
def _rms(x):
    return np.sqrt(_dot(x, x) / len(x))


@njit(cache=_CACHE, error_model="numpy")
def _start(t0, t_bound, y0, rtol, atol, max_step, tree, forces, ctrl, knots, ws):
    """f0 and the first step (scipy's select_initial_step, error estimator order 4)."""
    f0 = _evaluate(t0, y0, tree, forces, ctrl, knots, False, ws)[0].copy()
    interval = abs(t_bound - t0)
    scale = atol + np.abs(y0) * rtol
    d0, d1 = _rms(y0 / scale), _rms(f0 / scale)
    h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
    h0 = min(h0, interval)
    f1 = _evaluate(t0 + h0, y0 + h0 * f0, tree, forces, ctrl, knots, False, ws)[0]
    d2 = _rms((f1 - f0) / scale) / h0
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / max(d1, d2)) ** (1.0 / 5.0)
    return f0, min(100 * h0, h1, interval, max_step)


@njit(cache=_CACHE, error_model="numpy")
def _advance(sv, y, f, K, y_old, t_bound, rtol, atol, max_step, budget, after, t_out, i0, max_rows,
             tree, forces, ctrl, knots, ws, Y, OUT, JF, PTS):
    """Steps from the solver state (sv = [t, h_abs, t_old, n_steps, n_evaluations, status, t_fail]) until
    ``max_rows`` stamps from t_out[i0] on are written (Y: state, OUT: outputs, JF: joint forces, PTS:
    points) or the run ends; returns the next stamp's index. status: 0 running, 1 finished,
    2 step too small, 3 over the evaluation budget, 4 non-finite or singular."""
    n = len(t_out)
    i = i0
    ny = len(y)
    y_stage = np.empty(ny)
    y_new = np.empty(ny)
    err = np.empty(ny)
    Q = np.empty((ny, 4))
    yi = np.empty(ny)
    while sv[5] == 0.0 and i - i0 < max_rows:
        t = sv[0]
        min_step = 10.0 * abs(np.nextafter(t, np.inf) - t)
        h_abs = min(max(sv[1], min_step), max_step)
        rejected = False
        while True:
            if h_abs < min_step:
                sv[5], sv[6] = 2.0, t
                return i
            t_new = min(t + h_abs, t_bound)
            h = t_new - t
            h_abs = abs(h)
            K[0] = f
            for s in range(1, 6):
                for m in range(ny):
                    acc = 0.0
                    for k in range(s):
                        acc += _A[s, k] * K[k, m]
                    y_stage[m] = y[m] + h * acc
                K[s] = _evaluate(t + _C[s] * h, y_stage, tree, forces, ctrl, knots, False, ws)[0]
            for m in range(ny):
                acc = 0.0
                for k in range(6):
                    acc += (h * _B[k]) * K[k, m]
                y_new[m] = y[m] + acc
            K[6] = _evaluate(t + h, y_new, tree, forces, ctrl, knots, False, ws)[0]
            f_new = K[6]
            sv[4] += 6.0
            if not np.isfinite(f_new.sum()):
                sv[5], sv[6] = 4.0, t
                return i
            if sv[4] > budget:
                sv[5], sv[6] = 3.0, t
                return i
            for m in range(ny):
                acc = 0.0
                for k in range(7):
                    acc += _E[k] * K[k, m]
                err[m] = acc * h / (atol + max(abs(y[m]), abs(y_new[m])) * rtol)
            norm = _rms(err)
            if norm < 1.0:
                factor = 10.0 if norm == 0.0 else min(10.0, 0.9 * norm ** (-0.2))
                if rejected:
                    factor = min(1.0, factor)
                h_abs *= factor
                break
            h_abs *= max(0.2, 0.9 * norm ** (-0.2))
            rejected = True
        y_old[:] = y
        sv[2] = t
        sv[0] = t_new
        sv[1] = h_abs
        sv[3] += 1.0
        y[:] = y_new
        f[:] = f_new
        last = t_new >= t_bound
        if last:
            sv[5] = 1.0
        dense = False
        while i < n and (t_out[i] < t_new or last or (t_out[i] == t_new and not after)):
            if not dense:       # the step's dense output (scipy's RkDenseOutput), where a stamp falls in the step
                for m in range(ny):
                    for j in range(4):
                        acc = 0.0
                        for k in range(7):
                            acc += K[k, m] * _P[k, j]
                        Q[m, j] = acc
                dense = True
            x = (t_out[i] - t) / h
            x2 = x * x
            for m in range(ny):
                yi[m] = y_old[m] + h * (Q[m, 0] * x + Q[m, 1] * x2 + Q[m, 2] * x2 * x + Q[m, 3] * x2 * x2)
            Y[i] = yi
            _dy, out, jf, pts = _evaluate(t_out[i], yi, tree, forces, ctrl, knots, True, ws)
            OUT[i] = out
            JF[i] = jf
            PTS[i] = pts
            i += 1
    return i


# -- the glue: a Plant's model and effects as the kernel's arrays ---------------------------------------
def _command_polynomial(command):
    """(control points (6, n, 3), knots) of a command as a Bernstein quintic, or None for another kind."""
    from delta_twin.core.trajectory import QuinticTrajectory, SampledCommand

    if isinstance(command, QuinticTrajectory):
        # q0 + dq (10 s^3 - 15 s^4 + 6 s^5) has the Bernstein control points q0 + dq (0, 0, 0, 1, 1, 1)
        shape = np.array([0.0, 0.0, 0.0, 1.0, 1.0, 1.0])
        ctrl = command.q0[None, None, :] + shape[:, None, None] * command.dq[None, None, :]
        return np.ascontiguousarray(ctrl), np.array([0.0, command.duration_s])
    if isinstance(command, SampledCommand):
        ctrl, knots = command.bernstein
        return np.ascontiguousarray(ctrl, dtype=float), np.ascontiguousarray(knots, dtype=float)
    return None


class CompiledDynamics:
    """The kernel's view of a Plant (its DeltaModel, built, and its effects, bound)."""

    def __init__(self, plant):
        dm = plant.dm
        m = dm.model
        self.n_joints = len(dm.spherical)
        # the points, in the order the kernel reads them: every joint's ball, every joint's socket (so joint i's
        # are points i and n_joints + i), the rods' joints where the rods bend, the tool point last
        points = [(m.frames[sj.ball_frame].parentJoint, m.frames[sj.ball_frame].placement.translation)
                  for sj in dm.spherical]
        points += [(m.frames[sj.socket_frame].parentJoint, m.frames[sj.socket_frame].placement.translation)
                   for sj in dm.spherical]
        self.flexible = any(len(rod.joint_ids) > 1 for rod in dm.rods)
        self.nodes_per_rod = len(dm.rods[0].joint_ids) if dm.rods else 0
        if self.flexible:
            points += [(j, np.zeros(3)) for rod in dm.rods for j in rod.joint_ids]
        points.append((m.frames[dm.tool_frame].parentJoint, m.frames[dm.tool_frame].placement.translation))
        self.n_points = len(points)
        self.model = CompiledModel.from_pinocchio(m, points, dm.motor_v, dm.u_v)
        cm = self.model
        self.tree = cm.as_tuple()
        terms: dict = {}
        for effect in plant.effects:
            for key, value in (effect.compiled_terms() or {}).items():
                if key == "coordinate_springs":         # several effects may spring coordinates
                    terms.setdefault(key, []).append(value)
                elif key in terms:
                    raise SimulationError(f"{plant.name}: two effects give the compiled term '{key}'")
                else:
                    terms[key] = value
        contact = terms.get("contact")
        if contact is None:
            raise SimulationError(f"{plant.name}: the compiled kernel needs the clearance's contact term")
        law = ADAMS_IMPACT if contact["law"] == "adams_impact" else HERTZ
        preload = terms.get("preload", {"force_N": 0.0, "pairs": np.zeros((0, 2), dtype=np.int64)})
        pairs = np.asarray(preload["pairs"], dtype=np.int64).reshape(-1, 2)
        friction = terms.get("joint_friction", {"mu_static": 0.0, "mu_dynamic": 0.0, "lever_m": 0.0,
                                                 "stribeck_rad_s": 1.0, "regularisation_rad_s": 1.0})
        springs = terms.get("coordinate_springs", [])
        spring_v = np.concatenate([np.asarray(s[0], dtype=np.int64) for s in springs]) if springs else np.zeros(0, np.int64)
        spring_k = np.concatenate([np.broadcast_to(np.asarray(s[1], float), np.shape(s[0])) for s in springs]) \
            if springs else np.zeros(0)
        spring_d = np.concatenate([np.broadcast_to(np.asarray(s[2], float), np.shape(s[0])) for s in springs]) \
            if springs else np.zeros(0)
        n = self.n_joints
        self.forces = (n, law,
                       float(contact["clearance_m"]), float(contact.get("stiffness", 0.0)),
                       float(contact.get("damping_per_m_s", 0.0)), float(contact.get("impact_stiffness", 0.0)),
                       float(contact.get("impact_exponent", 1.0)), float(contact.get("impact_damping", 0.0)),
                       float(contact.get("impact_penetration_m", 1.0)), float(preload["force_N"]),
                       np.ascontiguousarray(pairs[:, 0]), np.ascontiguousarray(pairs[:, 1]),
                       float(friction["mu_static"]), float(friction["mu_dynamic"]), float(friction["lever_m"]),
                       float(friction["stribeck_rad_s"]), float(friction["regularisation_rad_s"]),
                       np.ascontiguousarray(spring_v), np.ascontiguousarray(spring_k), np.ascontiguousarray(spring_d))
        self.nu = len(cm.u_v)

    def _workspace(self) -> tuple:
        cm = self.model
        return _workspace(len(cm.parent), len(cm.u_v), len(cm.point_body), self.n_joints)

    def evaluate(self, t: float, y: np.ndarray, command) -> tuple[np.ndarray, dict]:
        """One evaluation (dy/dt, outputs) at (t, y), as ``Plant.evaluate`` gives it (for tests)."""
        ctrl, knots = self._polynomial(command)
        ws = self._workspace()
        dy, out, jf, pts = _evaluate(float(t), np.ascontiguousarray(y, dtype=float), self.tree, self.forces,
                                     ctrl, knots, True, ws)
        return dy.copy(), self._row(out, jf, pts)

    def follows(self, command) -> bool:
        """Whether the kernel can evaluate ``command`` (a quintic or a sampled command); else the reference steps."""
        return _command_polynomial(command) is not None

    def _polynomial(self, command):
        poly = _command_polynomial(command)
        if poly is None:
            raise SimulationError(f"the compiled kernel follows a quintic or a sampled command, not a {type(command).__name__}")
        return poly

    def _row(self, out, jf, pts) -> dict:
        n = self.n_joints
        row = {"tau": out[0:3].copy(), "p": out[3:6].copy(), "v": out[6:9].copy(), "a": out[9:12].copy(),
               "energy": float(out[12]), "joint_forces": jf.copy(), "closure_error": 0.0,
               "balls": pts[:n].copy(), "sockets": pts[n:2 * n].copy(),
               "q": out[13:16].copy(), "dq": out[16:19].copy(), "ddq": out[19:22].copy()}
        if self.flexible:
            nodes = pts[2 * n:2 * n + 6 * self.nodes_per_rod].reshape(6, self.nodes_per_rod, 3)
            # each rod's joints, then its platform-side ball (dm.spherical: arm, rod, end 1 then 2)
            row["rod_nodes"] = np.concatenate([nodes, pts[1:n:2][:, None, :]], axis=1)
        return row

    def stream_batches(self, plant, command, y0: np.ndarray, t0: float, t_end: float, t_out: np.ndarray,
                       progress=None):
        """The rows of ``Plant.stream_batches``, ROWS_PER_CHUNK stamps a batch, from the start state y0 at t0."""
        ctrl, knots = self._polynomial(command)
        sim = plant.simulation
        rtol, atol, max_step = float(plant.rtol), float(plant.atol), float(plant.max_step)
        budget = float(sim.evaluation_budget_per_s * (t_end - t0))
        y = np.ascontiguousarray(y0, dtype=float).copy()
        ws = self._workspace()
        f, h_abs = _start(float(t0), float(t_end), y, rtol, atol, max_step, self.tree, self.forces, ctrl, knots, ws)
        f = f.copy()
        sv = np.array([t0, h_abs, t0, 1.0, 2.0, 0.0, 0.0])
        K = np.zeros((7, len(y)))
        y_old = y.copy()
        n = len(t_out)
        Y = np.zeros((n, len(y)))
        OUT = np.zeros((n, 22))
        JF = np.zeros((n, self.n_joints, 3))
        PTS = np.zeros((n, self.n_points, 3))
        t_out = np.ascontiguousarray(t_out, dtype=float)
        i = 0
        while True:
            j = _advance(sv, y, f, K, y_old, float(t_end), rtol, atol, max_step, budget, False, t_out, i,
                         ROWS_PER_CHUNK, self.tree, self.forces, ctrl, knots, ws, Y, OUT, JF, PTS)
            status = int(sv[5])
            if status >= 2:
                raise SimulationError(self._failure(plant, status, sv[6], t_end, sv[4]))
            if j > i:
                yield [(float(t_out[k]), self._row(OUT[k], JF[k], PTS[k])) for k in range(i, j)]
                i = j
            if progress is not None:
                progress(float(sv[0]), t_end)
            if status == 1 and i >= n:
                break
        self.last_stream_info = {"n_steps": int(sv[3]), "n_evaluations": int(sv[4]) + n}

    def _failure(self, plant, status: int, t: float, t_end: float, n_evaluations: float) -> str:
        if status == 2:
            return f"{plant.name}: integration stopped at t = {t:.6f} s: Required step size is less than spacing between numbers."
        if status == 3:
            return (f"{plant.name}: the integrator is crawling: {int(n_evaluations)} evaluations by t = {t:.6f} s of {t_end:.6f} s "
                    f"(budget {plant.simulation.evaluation_budget_per_s:.3g} per simulated second, "
                    "simulation.evaluation_budget_per_s); likely causes: an effect diverging (check its parameters), "
                    "a contact too stiff for the tolerances, or a pose near a singularity")
        return (f"{plant.name}: the equations of motion gave a non-finite value (or a singular mass matrix) near "
                f"t = {t:.6f} s; the run diverged")


