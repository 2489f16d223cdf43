"""A payload mass error: the real payload is heavier (or lighter) than the nominal 5 kg.

The first thing an engineer suspects when torques are off in proportion to acceleration and
gravity: the plant carries ``mass_error_kg`` more on the platform (negative: less), at the
payload's centre of mass. It changes the model, not the forces, so ``generalized_force`` is zero.
"""
from __future__ import annotations

import numpy as np

from delta_twin.core.errors import ConfigError
from delta_twin.effects.base import Effect, Parameter, register


@register
class PayloadMassError(Effect):
    name = "payload_mass"
    summary = "payload mass differs from nominal by mass_error_kg"
    parameters = (Parameter("mass_error_kg", "kg", -100.0, 100.0, doc="real minus nominal payload mass"),)
    # for diagnose: the effect is its parameter; its config default (0) is the null, hence a start value
    fit_parameters = ("mass_error_kg",)
    fit_start = {"mass_error_kg": 0.5}
    fit_null = {"mass_error_kg": 0.0}
    # smallest error worth reporting: 20 g, 0.4 % of the nominal 5 kg payload (below the ~1 % a payload's
    # mass is usually known to, yet 1.4 N m on T_A's torque peak, 68 N m/kg on the reference motion)
    fit_significant = {"mass_error_kg": 0.02}

    @classmethod
    def fit_limits(cls, robot) -> dict:
        """A fit may not leave the robot without a payload: the error above minus the nominal payload (by a
        milligram, CHOSEN: far below fit_significant's 20 g)."""
        return {"mass_error_kg": (-robot.payload_mass_kg + 1e-6, 100.0)}

    def configure(self, spec) -> None:
        if spec.robot.payload_mass_kg + self.params["mass_error_kg"] <= 0:
            raise ConfigError(f"effects.payload_mass: 'mass_error_kg' = {self.params['mass_error_kg']} leaves "
                              f"no payload (nominal {spec.robot.payload_mass_kg} kg)")
        spec.payload_mass_delta_kg += self.params["mass_error_kg"]

    def rigid_loads(self, motion) -> None:
        """None: changes the model only (configure): no loads of its own."""
        return None

    def compiled_terms(self) -> dict:
        return {}               # a change of the model's inertia only (configure)

    def generalized_force(self, state) -> np.ndarray:
        return np.zeros(len(state.v))
