"""The Delta robot as a Pinocchio model: an open tree whose loops are closed at the platform.

Tree (in joint order, so the motors are the first three velocity coordinates):

* three motor revolutes R_A, R_B, R_C (axis a_k, positive turns the crank tip down), each with
  its crank (element 1);
* for every arm k and rod j in (2, 3): the crank-side ball S_jk1 as a universal joint at the
  crank tip (two rotations about axes perpendicular to the rod; the spin of an axisymmetric rod
  about its own axis carries no dynamics and is locked), then the rod (element 2 or 3) as one
  rigid element or, with flexibility, a chain of rigid elements joined by bending joints.
  With clearance a 3-dof translation (the ball's offset in its socket) comes before it;
* the platform (element 4) with its payload (element 5) on a free 6-dof joint (translation,
  then Z-Y-X rotations: every coordinate Euclidean, so dq/dt = v and the plant's state is a
  plain vector for scipy's integrators).

The platform-side balls S_jk2 close the loops: as 3-D point constraints (ideal joints, solved
with the equations of motion) or, with clearance, as contact forces (no constraint at all, so
nothing forbids the gap). This follows Pinocchio's closed-chain example (open tree, loops closed
at points) with the motors' motion prescribed, as in the paper.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from delta_twin.core.errors import KinematicsError, SimulationError
from delta_twin.core.bodies import Rod, add_rod_chain, cylinder_inertia
from delta_twin.core.kinematics import ARM_NAMES, DeltaKinematics, arm_frames
from delta_twin.effects.base import ModelSpec

ROD_NAMES = (2, 3)


@dataclass
class SphericalJoint:
    """One of the 12 passive spherical joints S_jk1 (crank side) / S_jk2 (platform side)."""

    name: str                  # e.g. "S_2A1": rod 2, arm A, end 1 (crank side)
    arm: int                   # 0, 1, 2 for A, B, C
    rod: int                   # 2 or 3
    end: int                   # 1 crank side, 2 platform side
    ball_frame: int            # frame on the rod at the ball centre
    socket_frame: int          # frame on the crank / platform at the socket centre
    tree_joint: int | None = None        # the universal joint id (crank side), None at the platform
    translation_v: slice | None = None   # with clearance, crank side: v-indices of the ball offset


def _frame_from_x(x: np.ndarray, y_hint: np.ndarray) -> np.ndarray:
    x = x / np.linalg.norm(x)
    y = y_hint - (y_hint @ x) * x
    y /= np.linalg.norm(y)
    return np.column_stack([x, y, np.cross(x, y)])


class DeltaModel:
    """Built model plus the index maps the plant and the effects need."""

    def __init__(self, spec: ModelSpec, q_motor_start_rad=(0.0, 0.0, 0.0)):
        """Build the model of ``spec``, assembled at the motor angles ``q_motor_start_rad`` [rad]."""
        self.spec = spec
        robot = spec.robot
        self.robot = robot
        self.kin = DeltaKinematics(robot)
        lengths = spec.rod_element_lengths_m or [robot.rod_length_m]
        if abs(sum(lengths) - robot.rod_length_m) > 1e-9:
            raise SimulationError(f"rod element lengths sum to {sum(lengths)} m, not the rod length {robot.rod_length_m} m")
        m = pin.Model()
        m.name = "delta"
        m.gravity = pin.Motion(np.array([0, 0, -robot.gravity_m_s2]), np.zeros(3))
        u, a = arm_frames()
        R, r, l1, L, s = (robot.base_radius_m, robot.platform_radius_m, robot.crank_length_m,
                          robot.rod_length_m, robot.rod_spacing_m)
        p0 = self.kin.forward(np.zeros(3)) - self.kin.tool      # platform centre at q = 0
        # -- arms, depth first (Pinocchio's CRBA needs every subtree on contiguous velocity indices):
        #    motor and crank, then its two rods
        self.motor_joints = []
        self.rods: list[Rod] = []
        self.spherical: list[SphericalJoint] = []
        rod_ends = []     # (ball frame at platform end, socket position on platform)
        radius = robot.rod_diameter_m / 2
        for k in range(3):
            rot = pin.utils.rotate("z", float(np.arctan2(u[k, 1], u[k, 0])))
            jid = m.addJoint(0, pin.JointModelRY(), pin.SE3(rot, R * u[k]), f"R_{ARM_NAMES[k]}")
            crank = cylinder_inertia(robot.crank_mass_kg, l1, robot.crank_diameter_m / 2, l1 / 2)
            m.appendBodyToJoint(jid, crank, pin.SE3.Identity())
            if robot.rotor_inertia_kg_m2 > 0:
                # the armature is what CRBA adds to the mass matrix (rotorInertia alone is not read by it)
                m.armature[m.joints[jid].idx_v] = robot.rotor_inertia_kg_m2
            self.motor_joints.append(jid)
            motor = jid
            oM_motor = pin.SE3(pin.utils.rotate("z", float(np.arctan2(u[k, 1], u[k, 0]))), R * u[k])
            for j, side in zip(ROD_NAMES, (+1.0, -1.0)):
                ball_world = R * u[k] + l1 * u[k] + side * s / 2 * a[k]
                socket_world = p0 + r * u[k] + side * s / 2 * a[k]
                d_world = socket_world - ball_world
                if abs(np.linalg.norm(d_world) - L) > 1e-9:
                    raise KinematicsError("rod does not fit the start pose (inconsistent geometry)")
                rot_world = _frame_from_x(d_world, a[k])
                placement = oM_motor.actInv(pin.SE3(rot_world, ball_world))
                tag = f"{j}{ARM_NAMES[k]}"
                socket_fid = m.addFrame(pin.Frame(f"socket_{tag}1", motor, placement, pin.FrameType.OP_FRAME))
                parent = motor
                translation_v = None
                if spec.clearance:
                    parent = m.addJoint(parent, pin.JointModelTranslation(), placement, f"gap_{tag}1")
                    translation_v = slice(m.joints[parent].idx_v, m.joints[parent].idx_v + 3)
                    placement = pin.SE3.Identity()
                rod = add_rod_chain(m, parent, placement, lengths, robot.rod_mass_kg, radius, tag,
                                    axial=spec.rod_axial and len(lengths) > 1,
                                    axial_joints=spec.rod_axial_joints)
                rod.arm, rod.rod = k, j
                ball1 = m.addFrame(pin.Frame(f"ball_{tag}1", rod.joint_ids[0], pin.SE3.Identity(), pin.FrameType.OP_FRAME))
                self.spherical.append(SphericalJoint(f"S_{tag}1", k, j, 1, ball1, socket_fid, rod.joint_ids[0],
                                                     translation_v))
                ball2 = m.addFrame(pin.Frame(f"ball_{tag}2", rod.joint_ids[-1],
                                             pin.SE3(np.eye(3), np.array([lengths[-1], 0, 0])), pin.FrameType.OP_FRAME))
                rod_ends.append((k, j, tag, ball2, socket_world - p0))
                self.rods.append(rod)
        # -- platform with payload on a free joint of Euclidean coordinates
        jt = m.addJoint(0, pin.JointModelTranslation(), pin.SE3(np.eye(3), p0), "platform_xyz")
        jr = m.addJoint(jt, pin.JointModelSphericalZYX(), pin.SE3.Identity(), "platform_zyx")
        self.platform_joint = jr
        plat = pin.Inertia(robot.platform_mass_kg, np.zeros(3),
                           np.diag([0.25, 0.25, 0.5]) * robot.platform_mass_kg * r**2)
        pr, ph = robot.payload_radius_m, robot.payload_height_m
        mp = robot.payload_mass_kg + spec.payload_mass_delta_kg
        payload = pin.Inertia(mp, np.array([0, 0, -ph / 2]),
                              np.diag([mp * (3 * pr**2 + ph**2) / 12] * 2 + [0.5 * mp * pr**2]))
        m.appendBodyToJoint(jr, plat + payload, pin.SE3.Identity())
        self.platform_frame = m.addFrame(pin.Frame("platform", jr, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
        self.tool_frame = m.addFrame(pin.Frame("P", jr, pin.SE3(np.eye(3), self.kin.tool), pin.FrameType.OP_FRAME))
        for k, j, tag, ball2, offset in rod_ends:
            socket = m.addFrame(pin.Frame(f"socket_{tag}2", jr, pin.SE3(np.eye(3), offset), pin.FrameType.OP_FRAME))
            self.spherical.append(SphericalJoint(f"S_{tag}2", k, j, 2, ball2, socket))
        self.spherical.sort(key=lambda sj: (sj.arm, sj.rod, sj.end))
        self.model = m
        self.data = m.createData()
        self.nq, self.nv = m.nq, m.nv
        assert m.nq == m.nv, "all coordinates must be Euclidean"
        self.motor_v = np.array([m.joints[j].idx_v for j in self.motor_joints])
        self.u_v = np.setdiff1d(np.arange(self.nv), self.motor_v)
        #: loops closed by constraints: the platform-side balls, unless there is clearance
        self.closures = [] if spec.clearance else [sj for sj in self.spherical if sj.end == 2]
        self.q_start = self.assemble(np.asarray(q_motor_start_rad, dtype=float))

    @property
    def total_mass_kg(self) -> float:
        return float(sum(inertia.mass for inertia in self.model.inertias))

    def closure_residual(self, q: np.ndarray) -> np.ndarray:
        """Ball-to-socket position error [m] of every closed loop (ideal: all platform-side balls)."""
        pin.framesForwardKinematics(self.model, self.data, q)
        joints = [sj for sj in self.spherical if sj.end == 2]
        return np.concatenate([self.data.oMf[sj.ball_frame].translation - self.data.oMf[sj.socket_frame].translation
                               for sj in joints])

    def consistent_velocity(self, q: np.ndarray, dq_motor: np.ndarray) -> np.ndarray:
        """Rates of the free coordinates [v_u] that keep every closed loop closed for motor rates dq_motor."""
        dq_motor = np.asarray(dq_motor, dtype=float)
        v_u = np.zeros(len(self.u_v))
        if not self.closures or not np.any(dq_motor):
            return v_u
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        J = np.vstack([(pin.getFrameJacobian(self.model, self.data, c.ball_frame, pin.LOCAL_WORLD_ALIGNED)
                        - pin.getFrameJacobian(self.model, self.data, c.socket_frame, pin.LOCAL_WORLD_ALIGNED))[:3]
                       for c in self.closures])
        return np.linalg.lstsq(J[:, self.u_v], -J[:, self.motor_v] @ dq_motor, rcond=None)[0]

    def assemble(self, q_motor: np.ndarray, tol: float = 1e-12, q_init: np.ndarray | None = None,
                 offsets: np.ndarray | None = None) -> np.ndarray:
        """Configuration with the given motor angles and the platform-side balls at ``offsets``
        [m] (6, 3) from their socket centres (default: centred), by Gauss-Newton over the rods'
        and the platform's coordinates; crank-side ball offsets are kept as in ``q_init``."""
        q = np.zeros(self.nq) if q_init is None else np.array(q_init, dtype=float)
        q[self.motor_v] = q_motor
        if np.allclose(q_motor, 0.0) and offsets is None and q_init is None:
            return q
        if q_init is None:
            p = self.kin.forward(q_motor) - self.kin.tool
            q[self.model.joints[self.platform_joint - 1].idx_q:][:3] = p - (self.kin.forward(np.zeros(3)) - self.kin.tool)
        target = np.zeros(18) if offsets is None else np.asarray(offsets, dtype=float).ravel()
        free = np.array([i for i in self.u_v if not any(sj.translation_v is not None and
                                                          sj.translation_v.start <= i < sj.translation_v.stop
                                                          for sj in self.spherical)])
        joints = [sj for sj in self.spherical if sj.end == 2]
        for _ in range(50):
            res = self.closure_residual(q) - target
            if np.max(np.abs(res)) < tol:
                return q
            pin.computeJointJacobians(self.model, self.data, q)
            J = np.vstack([(pin.getFrameJacobian(self.model, self.data, sj.ball_frame, pin.LOCAL_WORLD_ALIGNED)
                            - pin.getFrameJacobian(self.model, self.data, sj.socket_frame, pin.LOCAL_WORLD_ALIGNED))[:3]
                           for sj in joints])
            q[free] -= np.linalg.lstsq(J[:, free], res, rcond=None)[0]
        raise KinematicsError(f"cannot assemble the robot at motor angles {np.degrees(q_motor).round(3).tolist()} deg")
