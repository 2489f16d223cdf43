"""Viscous friction on the motor side (bearings, gearbox oil): torque -b dq/dt on each motor.

The motor must supply it, so the driving torque rises by b dq/dt; the motion is unchanged
(the motion is prescribed).
"""
from __future__ import annotations

import numpy as np

from delta_twin.effects.base import Effect, Parameter, RigidLoads, register


@register
class MotorViscousFriction(Effect):
    name = "motor_viscous_friction"
    summary = "viscous friction b dq/dt at each motor"
    parameters = (Parameter("viscous_N_m_s", "N m s/rad", 0.0, doc="coefficient b, the same on the three motors"),)
    # for diagnose: the effect is its parameter; its config default (0) is the null, hence a start value
    fit_parameters = ("viscous_N_m_s",)
    fit_start = {"viscous_N_m_s": 0.05}
    fit_null = {"viscous_N_m_s": 0.0}
    # smallest coefficient worth reporting: one that changes a driving torque by 0.1 N m at the motors' peak
    # 11.5 rad/s (half a drive's 0.2 N m torque noise, 1e-4 of the ~1 kN m torque peak of the reference motion)
    fit_significant = {"viscous_N_m_s": 0.01}

    def motor_torque(self, dq_rad_s: np.ndarray) -> np.ndarray:
        """Torque on the motors [N m] at motor rates dq [rad/s] (one state or many samples)."""
        return -self.params["viscous_N_m_s"] * dq_rad_s

    def generalized_force(self, state) -> np.ndarray:
        f = np.zeros(len(state.v))
        mv = state.model.motor_v
        f[mv] = self.motor_torque(state.v[mv])
        return f

    def rigid_loads(self, motion) -> RigidLoads:
        return RigidLoads(motor_torques=self.motor_torque(motion.dq))
