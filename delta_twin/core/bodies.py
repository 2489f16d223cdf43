"""Rigid bodies as Pinocchio builds them: solid cylinders and rods as chains of rigid elements.

Shared by the robot model (delta_twin.plant.model) and the effects that need a body on its own
(the flexibility effect's free-free rod, whose modes set its damping).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import pinocchio as pin


@dataclass
class Rod:
    arm: int
    rod: int
    joint_ids: list[int] = field(default_factory=list)       # universal at the crank, then bending joints
    bending_v: list[slice] = field(default_factory=list)     # v-index pairs of the bending joints
    axial_v: list[int] = field(default_factory=list)         # v-index of each axial (prismatic) joint, if any
    element_lengths_m: list[float] = field(default_factory=list)


def cylinder_inertia(mass: float, length: float, radius: float, com_x: float) -> pin.Inertia:
    """Solid cylinder along local x, centre of mass at (com_x, 0, 0)."""
    ixx = 0.5 * mass * radius**2
    iyy = mass * (3 * radius**2 + length**2) / 12.0
    return pin.Inertia(mass, np.array([com_x, 0.0, 0.0]), np.diag([ixx, iyy, iyy]))


def add_rod_chain(m: pin.Model, parent: int, placement: pin.SE3, lengths: list[float], mass_kg: float,
                  radius_m: float, tag: str, axial: bool = False, axial_joints: Sequence[int] | None = None) -> Rod:
    """A rod along local x of ``placement``: a universal joint at its first end, then one rigid
    element per length, consecutive elements joined by two-axis bending joints (local y, z).

    With ``axial``, each element joint also stretches: a prismatic joint along the element's axis
    (local x, massless: the next element hangs on the bending joint that follows it at the same
    point), so that the joint is a spring element in bending and in stretching; ``axial_joints`` (element
    joint indices from the crank end, 0 to len(lengths) - 2) limits that to those joints (None: every one).
    ``joint_ids`` keeps the universal joints only (the rod's nodes, as drawn); ``axial_v`` lists the
    prismatic coordinates.

    One length gives a rigid rod. The mass is spread in proportion to the element lengths.
    Returns the Rod with its joint ids and the velocity slices of the bending joints.
    """
    total = sum(lengths)
    rod = Rod(-1, -1, element_lengths_m=list(lengths))
    jid = m.addJoint(parent, pin.JointModelUniversal(np.array([0, 1.0, 0]), np.array([0, 0, 1.0])), placement,
                     f"S_{tag}1")
    rod.joint_ids.append(jid)
    for e, le in enumerate(lengths):
        m.appendBodyToJoint(jid, cylinder_inertia(mass_kg * le / total, le, radius_m, le / 2), pin.SE3.Identity())
        if e + 1 < len(lengths):
            at = pin.SE3(np.eye(3), np.array([le, 0, 0]))
            if axial and (axial_joints is None or e in axial_joints):
                jax = m.addJoint(jid, pin.JointModelPX(), at, f"stretch_{tag}_{e}")
                rod.axial_v.append(m.joints[jax].idx_v)
                jid, at = jax, pin.SE3.Identity()
            jid = m.addJoint(jid, pin.JointModelUniversal(np.array([0, 1.0, 0]), np.array([0, 0, 1.0])),
                             at, f"bend_{tag}_{e}")
            rod.joint_ids.append(jid)
            iv = m.joints[jid].idx_v
            rod.bending_v.append(slice(iv, iv + 2))
    return rod
