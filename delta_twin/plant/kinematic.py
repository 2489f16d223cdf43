"""Kinematic analysis of the rigid robot with ideal joints: no integration, every sample at once.

With rigid bodies and ideal joints the motors' prescribed motion fixes every body (the robot has
three degrees of freedom and the motors take all three), so the plant needs no integrator: at each
output stamp the closed-form kinematics give the platform's motion, the rods follow from their two
ball centres, and Newton-Euler for each body gives the joint forces and the driving torques (what
ADAMS calls a kinematic analysis). Everything is vectorised over the samples with numpy (a vector
is its three components, each an array with the samples last: see below).

The bodies and joints are those of ``plant.model.DeltaModel`` (which the dynamic analysis,
``plant.loop``, integrates with Pinocchio): per arm k a crank on the motor axis a_k, two rods with a
universal joint at the crank tip (rotations about an axis fixed in the crank, then one fixed in the
rod, both perpendicular to the rod; the rod's spin follows from them) and a spherical joint at the
platform; the platform with its payload only translates (the parallelograms hold it parallel).

Per rod (mass m, centre of mass mid-length, ball b at the crank, socket s at the platform, unit
direction e = (s - b) / L, inertia symmetric about e), with F1, F2 the forces of crank and
platform on the rod, mu n the universal joint's constraint moment (n perpendicular to both of its
axes) and tau_1, tau_2 the effects' torques on the rod at its two joints (friction):

    F1 + F2 = m (a_c - g)
    L e x F2 + mu n = H - tau_1 - tau_2,    H = I alpha + omega x I omega + (L/2) e x m (a_c - g)

(moments about b). The component along e gives mu; the rest gives F2 across the rod, leaving its
axial force f_kj: six unknowns, found from the platform's six equations (its forces and, with no
rotation, its moments about its centre of mass). Then F1, and each crank's moment about its motor
axis gives the driving torque. Joint friction depends on the joint forces and they on friction
(an algebraic loop): solved by repeated substitution from the frictionless solve, as the dynamic
analysis does; the frictionless solve and what depends on the motion alone are computed once.

Checked against the dynamic analysis (Pinocchio's CRBA/RNEA, loops closed by constraints,
integrated) on every rigid scenario: tests/integration/test_kinematic_analysis.py.
"""
from __future__ import annotations

import numpy as np

from delta_twin.core.bodies import cylinder_inertia
from delta_twin.core.errors import SimulationError
from delta_twin.core.kinematics import DeltaKinematics, add3, arm_frames, cross3, dot3, sub3
from delta_twin.core.robot import RobotParams
from delta_twin.effects.base import Effect, RigidMotion

#: rods of an arm, in the order of ``DeltaModel.spherical`` (rod 2 on the +a_k side, rod 3 on the -a_k side)
ROD_SIDES = (+1.0, -1.0)


# A vector is a tuple of its three components, each an array with the samples last: (3, N) per arm
# (arm k in row k) or (3, 2, N) per rod (arm, rod); a constant component is (3, 1) or (3, 2, 1), or a
# plain number (0.0 for the motor axes' z). Every product is then one numpy call whose inner loop runs
# over the N contiguous samples, a per-arm array broadcasts onto the rods (x[:, None]) without a copy,
# and nothing is stacked or moved between layouts until the outputs. (numpy on (N, m, 3) arrays, or a
# (3,) constant against (N, 3), loops over 3 elements at a time: several times slower. The plant's
# run is a few hundred such calls on 2001 samples.)


# the component-wise vector algebra of core.kinematics (the same layout)
_dot, _cross, _add, _sub = dot3, cross3, add3, sub3


def _scale(s, a):
    return (s * a[0], s * a[1], s * a[2])


def _rods(a):
    """A per-arm vector (3, N) as the per-rod vector of both rods of each arm (3, 1, N): a view, no copy."""
    return tuple(x[:, None] if isinstance(x, np.ndarray) else x for x in a)


def _apply(m, x):
    """M x for a matrix given by its entries m[i][j] (arrays or numbers) and a vector x."""
    return tuple(m[i][0] * x[0] + m[i][1] * x[1] + m[i][2] * x[2] for i in range(3))


def _column_solver(columns):
    """The inverse of the matrix with columns c_k = columns[:][k] (column k: row k of each component's
    (3, N) array) by rows (Cramer's rule): x = sum_i rows[i] b_i solves sum_k x_k c_k = b, x (3, N)."""
    c0, c1, c2 = (tuple(x[k] for x in columns) for k in range(3))
    r0, r1, r2 = _cross(c1, c2), _cross(c2, c0), _cross(c0, c1)
    inv_det = 1.0 / _dot(c0, r0)
    return tuple(np.stack([r0[i], r1[i], r2[i]]) * inv_det for i in range(3))


def _solve(rows, b):
    """x (3, N) from a _column_solver and b (three (N,) arrays)."""
    return rows[0] * b[0] + rows[1] * b[1] + rows[2] * b[2]


def _total(x):
    """The sum over the arms (and rods) of each sample: (3, N) or (3, 2, N) -> (N,)."""
    return x.reshape(-1, x.shape[-1]).sum(axis=0)


def _frames_from_x(x: np.ndarray, y_hint: np.ndarray) -> np.ndarray:
    """Rotations (n, 3, 3) whose first column is x (n, 3) and whose second lies in the plane of x and
    y_hint (n, 3) (as DeltaModel builds them)."""
    x = x / np.linalg.norm(x, axis=1)[:, None]
    y = y_hint - np.sum(y_hint * x, axis=1)[:, None] * x
    y /= np.linalg.norm(y, axis=1)[:, None]
    return np.stack([x, y, np.cross(x, y)], axis=2)


def _rot_z(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class KinematicAnalysis:
    """The rigid, ideal-joint robot under prescribed motor motion, solved sample by sample (vectorised)."""

    def __init__(self, robot: RobotParams, effects: list[Effect] = (), payload_mass_delta_kg: float = 0.0):
        self.robot = robot
        self.effects = list(effects)
        self.kin = DeltaKinematics(robot)
        self.u, self.a = arm_frames()
        R, r, l1, L, s = (robot.base_radius_m, robot.platform_radius_m, robot.crank_length_m,
                          robot.rod_length_m, robot.rod_spacing_m)
        self.L = L
        # crank about its motor axis: cylinder along the crank, centre of mass mid-crank, plus the rotor
        crank = cylinder_inertia(robot.crank_mass_kg, l1, robot.crank_diameter_m / 2, l1 / 2)
        self.crank_mass = robot.crank_mass_kg
        self.crank_axis_inertia = (crank.inertia[1, 1] + crank.mass * (l1 / 2) ** 2 + robot.rotor_inertia_kg_m2)
        rod = cylinder_inertia(robot.rod_mass_kg, L, robot.rod_diameter_m / 2, L / 2)
        self.rod_mass = robot.rod_mass_kg
        self.rod_axial, self.rod_transverse = float(rod.inertia[0, 0]), float(rod.inertia[1, 1])
        # platform and payload: one body that translates; its centre of mass below the platform centre
        ph = robot.payload_height_m
        payload = robot.payload_mass_kg + payload_mass_delta_kg
        self.platform_mass = robot.platform_mass_kg + payload
        self.platform_com = np.array([0.0, 0.0, -payload * ph / 2 / self.platform_mass])
        # per arm and rod (6 = 3 arms x 2 rods, arm-major): offsets of the ball on the crank (crank frame:
        # x along the crank, y along the motor axis) and of the socket on the platform (base axes)
        self.side = np.tile(ROD_SIDES, 3)                                        # (6,)
        self.arm = np.repeat(np.arange(3), 2)                                    # (6,)
        self.socket_offset = r * self.u[self.arm] + (self.side * s / 2)[:, None] * self.a[self.arm]
        self.ball_offset = (self.side * s / 2)[:, None] * self.a[self.arm]       # ball from the crank tip (6, 3)
        # the universal joint's first frame G0 (fixed in the crank, as DeltaModel places it: built in the
        # pose q = 0 with its x along the rod), expressed in the crank frame at q = 0; alike for both rods
        p0 = self.kin.forward(np.zeros(3)) - self.kin.tool
        self.crank_frame0 = np.stack([_rot_z(np.arctan2(self.u[k, 1], self.u[k, 0])) for k in range(3)])
        ball = (R + l1) * self.u[self.arm] + self.ball_offset
        G0 = self.crank_frame0[self.arm].transpose(0, 2, 1) @ _frames_from_x(p0 + self.socket_offset - ball,
                                                                              self.a[self.arm])
        if not np.allclose(G0[0::2], G0[1::2], atol=1e-12):
            raise SimulationError("kinematic analysis: the rods of an arm are not parallel (inconsistent geometry)")
        self.G0_in_crank = G0[0::2]                                              # (3 arms, 3, 3)
        # the same constants by component: per arm (3, 1), per rod (3, 2, 1)
        arm_const = lambda v: tuple(np.asarray(v, dtype=float)[:, i, None].copy() for i in range(3))  # noqa: E731
        rod_const = lambda v: tuple(np.asarray(v, dtype=float).reshape(3, 2, 3)[..., i, None].copy()  # noqa: E731
                                    for i in range(3))
        self._u = arm_const(self.u)[:2] + (0.0,)
        self._a = arm_const(self.a)[:2] + (0.0,)
        self._lever = rod_const(self.socket_offset - self.platform_com)          # socket from the centre of mass
        self._ball_offset = rod_const(self.ball_offset)[:2] + (0.0,)
        self._pair_centre = arm_const(r * self.u - self.platform_com)
        # the universal joint's first axis (G's y) in the crank frame, per arm: G = C(q) G0 with C = (radial, a, -down)
        self._g0 = [self.G0_in_crank[:, i, 1, None].copy() for i in range(3)]
        # how often the effects' loads are evaluated: twice where they depend on the joint forces (then the
        # forces they see are laid out for them: for_effects in _joint_order), else once or never
        self._passes = (2 if any(e.uses_joint_forces for e in self.effects) else 1) if self.effects else 0

    # -- the motion of every body ------------------------------------------------------------------
    def motion(self, t, q, dq, ddq) -> dict:
        """Positions, velocities and accelerations of every body at the samples (N, 3) of the motors.

        The two rods of an arm stay parallel (a parallelogram) and their universal joints are built
        alike, so they share direction, angular velocity and acceleration: those are per arm. Vectors
        come as components, each (3 arms, N).
        """
        kin, l1, L = self.kin, self.robot.crank_length_m, self.L
        q, dq, ddq = (np.asarray(x, dtype=float).reshape(-1, 3) for x in (q, dq, ddq))
        qT, dqT, ddqT = (np.ascontiguousarray(x.T) for x in (q, dq, ddq))
        cq, sq = np.cos(qT), np.sin(qT)
        pc, Vc, Ac = kin.motion_by_arm(qT, dqT, ddqT, cq, sq)                   # platform centre, each (N,)
        P, V, A = (np.stack([pc[i] + kin.tool[i] for i in range(3)], axis=1), np.stack(Vc, axis=1),
                   np.stack(Ac, axis=1))
        ux, uy = self._u[0], self._u[1]
        radial = (cq * ux, cq * uy, -sq)                            # crank direction
        down = (-sq * ux, -sq * uy, -cq)                            # its derivative in q (= a x radial)
        R = self.robot.base_radius_m
        tip = (R * ux + l1 * radial[0], R * uy + l1 * radial[1], l1 * radial[2])
        dq2 = dqT * dqT
        dtip = _scale(l1 * dqT, down)
        ddtip = tuple(l1 * (down[i] * ddqT - radial[i] * dq2) for i in range(3))
        # rod direction of each arm: from the sphere centre (tip - r u) to the platform centre
        r_p = self.robot.platform_radius_m
        e = ((pc[0] - tip[0] + r_p * ux) / L, (pc[1] - tip[1] + r_p * uy) / L, (pc[2] - tip[2]) / L)
        de = tuple((Vc[i] - dtip[i]) / L for i in range(3))
        dde = tuple((Ac[i] - ddtip[i]) / L for i in range(3))
        w_crank = (dqT * self._a[0], dqT * self._a[1], 0.0)
        al_crank = (ddqT * self._a[0], ddqT * self._a[1], 0.0)
        w_rel, al_rel, n_u = self._universal_joint(radial, down, e, de, dde, w_crank, al_crank)
        return {"t": t, "q": q, "dq": dq, "ddq": ddq, "qT": qT, "dqT": dqT, "ddqT": ddqT, "p": P, "v": V, "a": A,
                "pc": pc, "vc": Vc, "ac": Ac, "tip": tip, "down": down, "e": e,
                "a_com": tuple(0.5 * (ddtip[i] + Ac[i]) for i in range(3)),
                "v_com": tuple(0.5 * (dtip[i] + Vc[i]) for i in range(3)),
                "w_rel": w_rel, "w_rod": _add(w_crank, w_rel),
                "al_rod": _add(_add(al_crank, al_rel), _cross(w_crank, w_rel)), "n_u": n_u}

    def _universal_joint(self, radial, down, e, de, dde, w_crank, al_crank):
        """The rod's angular velocity and acceleration relative to the crank and the universal joint's
        constraint-moment axis n, per arm, from the rod direction e and its rates and the crank's motion.

        The joint's first axis g is fixed in the crank (G's y), the second fixed in the rod across e.
        The rod turns relative to the crank by w_rel with w_rel x e = rel (e's rate seen from the crank)
        and no component along n = (e - (g.e) g) / |g x e| (perpendicular to both axes), hence
        w_rel = e x rel + kappa e; al_rel is its rate seen from the crank (where e, rel and g change at
        rel, rel2 and 0)."""
        g0, a = self._g0, self._a
        g = (radial[0] * g0[0] + a[0] * g0[1] - down[0] * g0[2], radial[1] * g0[0] + a[1] * g0[1] - down[1] * g0[2],
             radial[2] * g0[0] - down[2] * g0[2])
        w_x_e = _cross(w_crank, e)
        rel = _sub(de, w_x_e)
        rel2 = _sub(_sub(dde, _cross(al_crank, e)), _sub(_scale(2.0, _cross(w_crank, de)), _cross(w_crank, w_x_e)))
        del w_x_e
        y, dy = _dot(g, e), _dot(g, rel)                              # sin theta2 and its rate
        c2sq = 1.0 - y * y                                            # cos^2 theta2 = |g x e|^2
        if np.any(c2sq < 1e-12):
            raise SimulationError("kinematic analysis: a rod's universal joint reaches its singularity")
        b = _cross(g, e)
        rate_b, rate2_b = _dot(rel, b), _dot(rel2, b)
        del b
        kappa = y * rate_b / c2sq
        dkappa = (dy * rate_b + y * rate2_b + 2.0 * kappa * y * dy) / c2sq
        w_rel = tuple(x + kappa * e[i] for i, x in enumerate(_cross(e, rel)))
        al_rel = tuple(x + dkappa * e[i] + kappa * rel[i] for i, x in enumerate(_cross(e, rel2)))
        inv_c2 = 1.0 / np.sqrt(c2sq)
        return w_rel, al_rel, tuple((e[i] - y * g[i]) * inv_c2 for i in range(3))

    def _rod_inertia_times(self, e, w):
        """I w for the rods' inertia about their centre of mass (symmetric about e)."""
        ew = (self.rod_axial - self.rod_transverse) * _dot(e, w)
        return tuple(self.rod_transverse * w[i] + ew * e[i] for i in range(3))

    # -- the forces -------------------------------------------------------------------------------
    @staticmethod
    def _joint_order(crank_side, platform_side, n, for_effects=False):
        """(N, 12, 3) in DeltaModel.spherical order (arm, rod, end) from per-rod (or per-arm (3, 1, N))
        vectors at each end: C-contiguous (an output), or ``for_effects`` a view of memory laid out
        (component, arm, rod, end, sample), each component one contiguous block (what the effects
        compute on, component by component)."""
        if for_effects:
            out = np.empty((3, 3, 2, 2, n))
            for end, v in enumerate((crank_side, platform_side)):
                for i in range(3):
                    out[i, :, :, end] = v[i]
            return out.reshape(3, 12, n).transpose(2, 1, 0)
        out = np.empty((n, 3, 2, 2, 3))
        for end, v in enumerate((crank_side, platform_side)):
            for i in range(3):
                out[:, :, :, end, i] = np.moveaxis(v[i], -1, 0)
        return out.reshape(n, 12, 3)

    def solve(self, t, q, dq, ddq) -> dict:
        """Every output of the plant at the samples t (N,) of motor motion q, dq, ddq (N, 3)."""
        mo = self.motion(t, q, dq, ddq)
        q, dq, ddq, ddqT = mo["q"], mo["dq"], mo["ddq"], mo["ddqT"]
        n = len(q)
        L, g, m_rod = self.L, self.robot.gravity_m_s2, self.rod_mass
        e, w, al, n_u = mo["e"], mo["w_rod"], mo["al_rod"], mo["n_u"]
        # per arm (both rods of an arm move alike): m (a_c - g) and the moment H of the rod's inertia about b
        a_com = mo["a_com"]
        inertial = (m_rod * a_com[0], m_rod * a_com[1], m_rod * (a_com[2] + g))
        H = _add(_add(self._rod_inertia_times(e, al), _cross(w, self._rod_inertia_times(e, w))),
                 _cross(_scale(0.5 * L, e), inertial))
        # the platform-side force across the rod from Gv = H - tau_1 - tau_2 (the moment balance about b,
        # the universal joint's moment mu n_u taken out along e): F2_perp = M Gv, mu = (Gv . e) / (n_u . e)
        n_dot_e = _dot(n_u, e)
        el = _scale(1.0 / L, e)
        c = _scale(1.0 / n_dot_e, _cross(n_u, el))
        M = ((-c[0] * e[0], el[2] - c[0] * e[1], -el[1] - c[0] * e[2]),
             (-el[2] - c[1] * e[0], -c[1] * e[1], el[0] - c[1] * e[2]),
             (el[1] - c[2] * e[0], -el[0] - c[2] * e[1], -c[2] * e[2]))
        F2p_H = _apply(M, H)
        # the platform's six equations for the rods' axial forces f. The rods of arm k share e_k, so they
        # enter as the sum S_k = f_k2 + f_k3 (forces: sum_k S_k e_k) and the difference D_k = f_k2 - f_k3
        # (moments, through the rods' offsets +-s/2 a_k): two 3 x 3 systems, the same in every pass
        force_rows = _column_solver(e)
        moment_rows = _column_solver(_scale(0.5 * self.robot.rod_spacing_m, _cross(self._a, e)))
        pair_moment = _cross(self._pair_centre, e)                              # S_k's moment per unit
        a_p = mo["ac"]
        platform_force = (-self.platform_mass * a_p[0], -self.platform_mass * a_p[1],
                          -self.platform_mass * (a_p[2] + g))

        def rod_forces(F2p, S, moment, for_effects):
            """F1 and F2 per rod (3, 2, N) and the joint forces (N, 12, 3) from F2_perp, S and the moment."""
            D = _solve(moment_rows, moment)
            f = np.stack([0.5 * (S + D), 0.5 * (S - D)], axis=1)               # (3, 2, N): rods 2 (+a_k) and 3
            F2 = tuple(F2p[i] + f * e[i][:, None] for i in range(3))
            F1 = tuple(inertial[i][:, None] - F2[i] for i in range(3))
            return F1, F2, self._joint_order(F1, F2, n, for_effects)

        # first without the effects' joint torques (both rods of an arm carry the same F2_perp) ...
        S0 = _solve(force_rows, tuple(platform_force[i] - 2.0 * F2p_H[i].sum(axis=0) for i in range(3)))
        moment0 = tuple(-2.0 * x.sum(axis=0) - _total(y * S0)
                        for x, y in zip(_cross(self._pair_centre, F2p_H), pair_moment))
        F1, F2, forces = rod_forces(_rods(F2p_H), S0, moment0, for_effects=self._passes > 1)
        # ... then the effects' loads at those joint forces, and the forces again with their joint torques:
        # friction depends on the joint forces and they on friction (an algebraic loop), solved by repeated
        # substitution from the frictionless solve (two substitutions), as the dynamic analysis does
        joint_w, extras = None, {}          # what the effects keep between passes (the motion is the same)
        tau1 = tau2 = None
        motor_effects = 0.0
        for k in range(self._passes):
            if joint_w is None:
                joint_w = self._joint_order(_rods(mo["w_rel"]), _rods(w), n, for_effects=True)
            if self._passes > 1:             # the last pass's are spent (only its joint forces go on): freed
                F1 = F2 = tau1 = tau2 = None
            tau1, tau2, motor_effects = self._loads(RigidMotion(t, q, dq, ddq, joint_w, forces, extras))
            if tau1 is None:                 # no joint torques: the frictionless forces hold (another pass repeats it)
                if F1 is None:
                    F1, F2, forces = rod_forces(_rods(F2p_H), S0, moment0, for_effects=False)
                break
            forces = None
            F2p = _sub(_rods(F2p_H), _apply([_rods(row) for row in M], _add(tau1, tau2)))
            S = _solve(force_rows, tuple(platform_force[i] - _total(F2p[i]) for i in range(3)))
            lever_F2p = _cross(self._lever, F2p)
            moment = tuple(-_total(tau2[i] + lever_F2p[i]) - _total(pair_moment[i] * S) for i in range(3))
            del lever_F2p
            F1, F2, forces = rod_forces(F2p, S, moment, for_effects=k + 1 < self._passes)
            del F2p
        del joint_w, extras, M, force_rows, F2p_H     # spent: the outputs need memory of their own
        # each crank about its motor axis: I q'' = T + moments of the rods' reactions and of gravity + effects.
        # About a_k, the reaction F1 at the ball b = tip + side s/2 a_k has the moment l1 F1 . (a_k x radial) =
        # l1 F1 . down for either rod; the universal joint's moment mu n_u and the effects' tau_1 add theirs
        down = mo["down"]
        F1_arm = tuple(x[:, 0] + x[:, 1] for x in F1)
        if tau1 is None:
            mu_arm = 2.0 * _dot(H, e) / n_dot_e
            tau1_a = 0.0
        else:
            mu_arm = (2.0 * _dot(H, e) - _dot(_add(tau1, tau2), _rods(e)).sum(axis=1)) / n_dot_e
            tau1_a = _dot(tau1, _rods(self._a)).sum(axis=1)
        gravity = -0.5 * self.crank_mass * g * down[2]          # (r_c x m_c g) . a_k = m_c g . (a_k x r_c)
        tau = (self.crank_axis_inertia * ddqT + self.robot.crank_length_m * (_dot(F1_arm, down) - gravity)
               + mu_arm * _dot(n_u, self._a) + tau1_a)
        tau = np.ascontiguousarray(tau.T) - motor_effects
        del F1, F2, tau1, tau2, H
        tip = mo["tip"]
        ball = tuple(tip[i][:, None] + self._ball_offset[i] for i in range(3))    # crank side; ideal joints:
        socket = tuple(ball[i] + L * e[i][:, None] for i in range(3))
        centres = self._joint_order(ball, socket, n)
        return {"tau": tau, "p": mo["p"], "v": mo["v"], "a": mo["a"], "q": q, "dq": dq, "ddq": ddq,
                "energy": self._energy(mo), "joint_forces": np.ascontiguousarray(forces),
                "balls": centres, "sockets": centres}

    def _loads(self, motion: RigidMotion):
        """The effects' torques on the rods at the crank and platform ends (per rod, (3, 2, N) each; None:
        none) and on the motors ((N, 3), or 0.0)."""
        n = len(motion.t)
        joint, motor = None, 0.0
        for effect in self.effects:
            loads = effect.rigid_loads(motion)
            if loads is None:
                continue
            if loads.joint_torques is not None:
                joint = loads.joint_torques if joint is None else joint + loads.joint_torques
            if loads.motor_torques is not None:
                motor = motor + loads.motor_torques
        if joint is None:
            return None, None, motor
        joint = np.asarray(joint, dtype=float).reshape(n, 12, 3).transpose(2, 1, 0).reshape(3, 3, 2, 2, n)
        return (tuple(joint[i, :, :, 0] for i in range(3)), tuple(joint[i, :, :, 1] for i in range(3)), motor)

    def _energy(self, mo) -> np.ndarray:
        """Kinetic plus potential energy [J] of every body (potential zero at z = 0 of `base`)."""
        vc, w, e, tip = mo["v_com"], mo["w_rod"], mo["e"], mo["tip"]              # per arm: both rods move alike
        g, dq = self.robot.gravity_m_s2, mo["dqT"]
        rods = (self.rod_mass * _dot(vc, vc) + _dot(w, self._rod_inertia_times(e, w))).sum(axis=0)
        rods_pe = 2 * self.rod_mass * g * (tip[2] + 0.5 * self.L * e[2]).sum(axis=0)
        cranks = 0.5 * self.crank_axis_inertia * (dq * dq).sum(axis=0)
        cranks_pe = self.crank_mass * g * (0.5 * tip[2]).sum(axis=0)
        v = mo["vc"]
        platform = 0.5 * self.platform_mass * _dot(v, v)
        platform_pe = self.platform_mass * g * (mo["pc"][2] + self.platform_com[2])
        return rods + rods_pe + cranks + cranks_pe + platform + platform_pe
