"""Kinematic analysis of the rigid robot with ideal joints: no integration, every sample at once.

With rigid bodies and ideal joints the motors' prescribed motion fixes every body (the robot has
three degrees of freedom and the motors take all three), so the plant needs no integrator: at each
output stamp the closed-form kinematics give the platform's motion, the rods follow from their two
ball centres, and Newton-Euler for each body gives the joint forces and the driving torques (what
ADAMS calls a kinematic analysis). Everything is vectorised over the samples with numpy.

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
(an algebraic loop): solved by repeated substitution, as the dynamic analysis does.

Checked against the dynamic analysis (Pinocchio's CRBA/RNEA, loops closed by constraints,
integrated) on every rigid scenario: tests/integration/test_kinematic_analysis.py.
"""
from __future__ import annotations

import numpy as np

from delta_twin.core.bodies import cylinder_inertia
from delta_twin.core.errors import SimulationError
from delta_twin.core.kinematics import DeltaKinematics, arm_frames
from delta_twin.core.robot import RobotParams
from delta_twin.effects.base import Effect, RigidMotion

#: rods of an arm, in the order of ``DeltaModel.spherical`` (rod 2 on the +a_k side, rod 3 on the -a_k side)
ROD_SIDES = (+1.0, -1.0)


# Vectors are arrays with the component first, (3, N, m): m arms or rods side by side, each component a
# contiguous (N, m) block, so that every product below is one pass over contiguous memory (numpy's
# cross and einsum on (N, m, 3) arrays cost several times more).


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _apply(columns, x):
    """R x for R given by its three columns (each (3, N, m)) and x (3, N, m)."""
    return columns[0] * x[0] + columns[1] * x[1] + columns[2] * x[2]


def _solve_by_columns(columns, b):
    """x with sum_k x_k columns_k = b, for columns_k = columns[:, :, k] (3, N) and b (3, N) (Cramer's rule)."""
    c0, c1, c2 = columns[:, :, 0], columns[:, :, 1], columns[:, :, 2]
    r0, r1, r2 = _cross(c1, c2), _cross(c2, c0), _cross(c0, c1)
    det = _dot(c0, r0)
    return np.stack([_dot(r0, b), _dot(r1, b), _dot(r2, b)], axis=-1) / det[:, None]


def _to_samples(v):
    """(3, N, m) -> (N, m, 3): the layout of the effect interface and of PlantResult."""
    return np.ascontiguousarray(np.moveaxis(v, 0, -1))


def _from_samples(v):
    """(N, m, 3) -> (3, N, m)."""
    return np.ascontiguousarray(np.moveaxis(v, -1, 0))


def _frame_from_x(x: np.ndarray, y_hint: np.ndarray) -> np.ndarray:
    """A rotation whose first column is x and whose second lies in the plane of x and y_hint (as DeltaModel builds)."""
    x = x / np.linalg.norm(x)
    y = y_hint - (y_hint @ x) * x
    y /= np.linalg.norm(y)
    return np.column_stack([x, y, np.cross(x, y)])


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
        self.g = np.array([0.0, 0.0, -robot.gravity_m_s2])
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
        self.pivot = R * self.u                                                  # motor axes through R u_k
        self.ball_offset = (self.side * s / 2)[:, None] * self.a[self.arm]       # ball from the crank tip (6, 3)
        # the universal joint's first frame G0 (fixed in the crank, as DeltaModel places it: built in the
        # pose q = 0 with its x along the rod), expressed in the crank frame at q = 0; alike for both rods
        p0 = self.kin.forward(np.zeros(3)) - self.kin.tool
        G0 = np.empty((6, 3, 3))
        for i in range(6):
            k = self.arm[i]
            ball = (R + l1) * self.u[k] + self.side[i] * s / 2 * self.a[k]
            F0 = _frame_from_x(p0 + self.socket_offset[i] - ball, self.a[k])
            G0[i] = _rot_z(np.arctan2(self.u[k, 1], self.u[k, 0])).T @ F0
        if not np.allclose(G0[0::2], G0[1::2], atol=1e-12):
            raise SimulationError("kinematic analysis: the rods of an arm are not parallel (inconsistent geometry)")
        self.G0_in_crank = G0[0::2]                                              # (3 arms, 3, 3)
        self.crank_frame0 = np.stack([_rot_z(np.arctan2(self.u[k, 1], self.u[k, 0])) for k in range(3)])
        # the same constants, component first (3, 1, m) for the vectorised solve
        col = lambda v: np.ascontiguousarray(np.asarray(v, dtype=float).T[:, None, :])   # noqa: E731
        self._u, self._a, self._pivot = col(self.u), col(self.a), col(self.pivot)
        self._ball_offset, self._lever = col(self.ball_offset), col(self.socket_offset - self.platform_com)
        self._pair_centre = col(r * self.u - self.platform_com)
        self._g = self.g[:, None, None]
        # Rz(phi_k) by columns (3, 3 columns) per arm, and G0's entries per arm: G = Rz(phi) Ry(q) G0
        self._rz = [col(self.crank_frame0[:, :, j]) for j in range(3)]
        self._g0 = self.G0_in_crank                                              # (3 arms, 3, 3)
        self._passes = 3 if any(e.uses_joint_forces for e in self.effects) else 1

    # -- the motion of every body ------------------------------------------------------------------
    def _universal_frames(self, cq, sq):
        """The columns of G = Rz(phi_k) Ry(q_k) G0_k (each (3, N, 3 arms)): the universal joint's first frame."""
        rz0, rz1, rz2 = self._rz
        crank = (rz0 * cq - rz2 * sq, rz1 * np.ones_like(cq), rz0 * sq + rz2 * cq)     # Rz Ry by columns
        g0 = self._g0
        return [crank[0] * g0[:, 0, j] + crank[1] * g0[:, 1, j] + crank[2] * g0[:, 2, j] for j in range(3)]

    def motion(self, t, q, dq, ddq) -> dict:
        """Positions, velocities and accelerations of every body at the samples (N, 3) of the motors.

        The two rods of an arm stay parallel (a parallelogram) and their universal joints are built
        alike, so they share direction, angular velocity and acceleration: those are per arm. Vectors
        come component first, (3, N, 3 arms).
        """
        kin, l1, L = self.kin, self.robot.crank_length_m, self.L
        P, V, A = kin.motion(q, dq, ddq)
        pc, Vc, Ac = (P - kin.tool).T[:, :, None], V.T[:, :, None], A.T[:, :, None]
        cq, sq = np.cos(q), np.sin(q)
        ux, uy = self._u[0], self._u[1]
        radial = np.array([cq * ux, cq * uy, -sq])                  # crank direction
        down = np.array([-sq * ux, -sq * uy, -cq])                  # its derivative in q
        tip = self._pivot + l1 * radial
        dtip = l1 * down * dq
        ddtip = l1 * (down * ddq - radial * dq**2)
        # rod direction of each arm: from the sphere centre (tip - r u) to the platform centre
        e = (pc - tip + self.robot.platform_radius_m * self._u) / L
        de = (Vc - dtip) / L
        dde = (Ac - ddtip) / L
        # the universal joint: angles theta1 (about G's y), theta2 (about the rotated z) from e in G
        w_crank = dq * self._a
        al_crank = ddq * self._a
        G = self._universal_frames(cq, sq)
        w_x_e = _cross(w_crank, e)
        rel = de - w_x_e
        rel2 = dde - _cross(al_crank, e) - 2 * _cross(w_crank, de) + _cross(w_crank, w_x_e)
        x, y, z = (_dot(g, e) for g in G)
        dx, dy, dz = (_dot(g, rel) for g in G)
        ddx, ddy, ddz = (_dot(g, rel2) for g in G)
        c2sq = x * x + z * z                                        # cos^2 theta2
        if np.any(c2sq < 1e-12):
            raise SimulationError("kinematic analysis: a rod's universal joint reaches its singularity")
        c2 = np.sqrt(c2sq)
        # theta2 = asin(y) and theta1 = atan2(-z, x): their first and second time derivatives
        dth2 = dy / c2
        ddth2 = (ddy + y * dth2**2) / c2
        dth1 = (z * dx - x * dz) / c2sq
        ddth1 = ((z * ddx - x * ddz) - 2 * dth1 * (x * dx + z * dz)) / c2sq
        s1, c1 = -z / c2, x / c2                                    # sin, cos theta1
        # in G: second axis z1 = (s1, 0, c1), constraint-moment axis n = y x z1 = (c1, 0, -s1)
        w_rel = _apply(G, np.array([dth2 * s1, dth1, dth2 * c1]))
        al_rel = _apply(G, np.array([ddth2 * s1 + dth1 * dth2 * c1, ddth1, ddth2 * c1 - dth1 * dth2 * s1]))
        return {"t": t, "q": q, "dq": dq, "ddq": ddq, "p": P, "v": V, "a": A, "pc": pc, "tip": tip,
                "e": e, "a_com": 0.5 * (ddtip + Ac), "v_com": 0.5 * (dtip + Vc),
                "w_rel": w_rel, "w_rod": w_crank + w_rel,
                "al_rod": al_crank + al_rel + _cross(w_crank, w_rel), "n_u": G[0] * c1 - G[2] * s1}

    def _rod_inertia_times(self, e, w):
        """I w for the rods' inertia about their centre of mass (symmetric about e)."""
        return self.rod_transverse * w + (self.rod_axial - self.rod_transverse) * _dot(e, w) * e

    # -- the forces -------------------------------------------------------------------------------
    @staticmethod
    def _joint_order(crank_side, platform_side):
        """(N, 12, 3) in DeltaModel.spherical order (arm, rod, end) from (3, N, 6) per rod at each end."""
        n = crank_side.shape[1]
        return np.ascontiguousarray(np.stack([crank_side, platform_side], axis=-1).transpose(1, 2, 3, 0)).reshape(n, 12, 3)

    def solve(self, t, q, dq, ddq) -> dict:
        """Every output of the plant at the samples t (N,) of motor motion q, dq, ddq (N, 3)."""
        mo = self.motion(t, q, dq, ddq)
        n = len(t)
        L, k = self.L, self.arm
        e_arm, w, al = mo["e"], mo["w_rod"], mo["al_rod"]
        inertial_arm = self.rod_mass * (mo["a_com"] - self._g)                   # m (a_c - g) per rod of arm k
        H = (self._rod_inertia_times(e_arm, al) + _cross(w, self._rod_inertia_times(e_arm, w))
             + _cross(0.5 * L * e_arm, inertial_arm))[:, :, k]                   # (3, N, 6)
        e, n_u, inertial = e_arm[:, :, k], mo["n_u"][:, :, k], inertial_arm[:, :, k]
        n_dot_e = _dot(n_u, e)
        # the platform's six equations for the rods' axial forces f. The rods of arm k share e_k, so they
        # enter as the sum S_k = f_k2 + f_k3 (forces: sum_k S_k e_k) and the difference D_k = f_k2 - f_k3
        # (moments, through the rods' offsets +-s/2 a_k): two 3 x 3 systems
        pair_axis = 0.5 * self.robot.rod_spacing_m * _cross(self._a, e_arm)      # D_k's moment per unit, (3, N, 3)
        pair_moment = _cross(self._pair_centre, e_arm)                           # S_k's moment per unit
        platform_force = self.platform_mass * (self._g[:, :, 0] - mo["a"].T)     # the sum of F2 over the rods
        joint_w = self._joint_order(mo["w_rel"][:, :, k], w[:, :, k])
        forces = np.zeros((n, 12, 3))
        tau1 = tau2 = np.zeros((3, n, 6))
        motor_effects = np.zeros((n, 3))
        for _ in range(self._passes):
            if self.effects:
                tau1, tau2, motor_effects = self._loads(RigidMotion(t, q, dq, ddq, joint_w, forces))
            Gv = H - tau1 - tau2
            mu = _dot(Gv, e) / n_dot_e
            F2_perp = _cross(Gv - mu * n_u, e) / L
            S = _solve_by_columns(e_arm, platform_force - F2_perp.sum(axis=-1))
            moment = -(tau2 + _cross(self._lever, F2_perp)).sum(axis=-1) - (pair_moment * S).sum(axis=-1)
            D = _solve_by_columns(pair_axis, moment)
            f = np.empty((n, 6))
            f[:, 0::2], f[:, 1::2] = 0.5 * (S + D), 0.5 * (S - D)                   # rods 2 (+a_k side) and 3
            F2 = F2_perp + f * e
            F1 = inertial - F2
            forces = self._joint_order(F1, F2)
        # each crank about its motor axis: I q'' = T + moments of the rods' reactions and of gravity + effects
        moment = _cross(mo["tip"][:, :, k] + self._ball_offset - self._pivot[:, :, k], F1) + mu * n_u + tau1
        moment_arm = moment[:, :, 0::2] + moment[:, :, 1::2]
        gravity = _cross(0.5 * (mo["tip"] - self._pivot), self.crank_mass * self._g)
        tau = self.crank_axis_inertia * ddq + _dot(moment_arm - gravity, self._a) - motor_effects
        ball = mo["tip"][:, :, k] + self._ball_offset                            # crank side; ideal joints:
        centres = self._joint_order(ball, ball + L * e)                          # each ball on its socket centre
        return {"tau": tau, "p": mo["p"], "v": mo["v"], "a": mo["a"], "q": q, "dq": dq, "ddq": ddq,
                "energy": self._energy(mo, dq), "joint_forces": forces, "balls": centres, "sockets": centres}

    def _loads(self, motion: RigidMotion):
        """The effects' torques on the rods at the crank and platform ends (3, N, 6) and on the motors (N, 3)."""
        n = len(motion.t)
        joint, motor = np.zeros((n, 12, 3)), np.zeros((n, 3))
        for effect in self.effects:
            loads = effect.rigid_loads(motion)
            if loads is None:
                continue
            if loads.joint_torques is not None:
                joint += loads.joint_torques
            if loads.motor_torques is not None:
                motor += loads.motor_torques
        joint = _from_samples(joint.reshape(n, 6, 2, 3))                          # (3, N, 6, 2)
        return joint[..., 0], joint[..., 1], motor

    def _energy(self, mo, dq) -> np.ndarray:
        """Kinetic plus potential energy [J] of every body (potential zero at z = 0 of `base`)."""
        vc, w, e = mo["v_com"], mo["w_rod"], mo["e"]              # per arm: both rods move alike
        rods = (self.rod_mass * _dot(vc, vc) + _dot(w, self._rod_inertia_times(e, w))).sum(axis=-1)
        rods_pe = -2 * self.rod_mass * (mo["tip"][2] + 0.5 * self.L * e[2]).sum(axis=-1) * self.g[2]
        cranks = 0.5 * self.crank_axis_inertia * (dq**2).sum(axis=1)
        cranks_pe = -self.crank_mass * (0.5 * mo["tip"][2]).sum(axis=-1) * self.g[2]
        platform = 0.5 * self.platform_mass * np.einsum("ij,ij->i", mo["v"], mo["v"])
        platform_pe = -self.platform_mass * (mo["pc"][2, :, 0] + self.platform_com[2]) * self.g[2]
        return rods + rods_pe + cranks + cranks_pe + platform + platform_pe
