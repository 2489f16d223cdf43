"""Coulomb friction on the motor side: torque -T_c sign(dq/dt) on each motor, smoothed by tanh.

The regularisation speed keeps the torque a smooth function of the state (error-controlled
integration) and is far below the motors' 5-11 rad/s.
"""
from __future__ import annotations

import numpy as np

from delta_twin.effects.base import Effect, Parameter, RigidLoads, register


@register
class MotorCoulombFriction(Effect):
    name = "motor_coulomb_friction"
    summary = "Coulomb friction T_c sign(dq/dt) at each motor"
    parameters = (
        Parameter("coulomb_N_m", "N m", 0.0, doc="friction torque T_c, the same on the three motors"),
        Parameter("regularisation_velocity_rad_s", "rad/s", 0.0, lower_inclusive=False,
                  doc="speed below which the torque fades to zero (tanh)"),
    )
    # for diagnose: the effect is its parameter (config default 0, the null: hence a start value); the
    # regularisation speed stays fixed
    fit_parameters = ("coulomb_N_m",)
    fit_start = {"coulomb_N_m": 0.2}
    fit_null = {"coulomb_N_m": 0.0}
    # smallest friction torque worth reporting: 0.1 N m on every driving torque (half a drive's 0.2 N m torque
    # noise, 1e-4 of the ~1 kN m torque peak of the reference motion), as for motor viscous friction
    fit_significant = {"coulomb_N_m": 0.1}

    def motor_torque(self, dq_rad_s: np.ndarray) -> np.ndarray:
        """Torque on the motors [N m] at motor rates dq [rad/s] (one state or many samples)."""
        p = self.params
        return -p["coulomb_N_m"] * np.tanh(dq_rad_s / p["regularisation_velocity_rad_s"])

    def generalized_force(self, state) -> np.ndarray:
        f = np.zeros(len(state.v))
        mv = state.model.motor_v
        f[mv] = self.motor_torque(state.v[mv])
        return f

    def rigid_loads(self, motion) -> RigidLoads:
        return RigidLoads(motor_torques=self.motor_torque(motion.dq))
