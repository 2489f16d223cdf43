"""Friction in the 12 passive spherical joints (paper Scenario 1).

A ball joint resists its relative rotation with a torque of magnitude mu(|w|) |F| r_ball
opposing the relative angular velocity w (Rodrigues da Silva et al., Multibody Syst. Dyn. 56,
2022; the same law as ADAMS' spherical-joint FRICTION with BALL_RADIUS). |F| is the joint's
reaction force as the plant computes it at that instant (the loop force at a platform-side
ball, the crank's force at a crank-side ball, or the contact force when there is clearance).
mu(w) is Coulomb with a Stribeck transition, mu_k + (mu_s - mu_k) exp(-(w / w_s)^2), and the
direction is regularised with tanh(|w| / w_eps) so the torque is smooth through w = 0.
"""
from __future__ import annotations

import numpy as np

from delta_twin.effects.base import Effect, Parameter, RigidLoads, register


@register
class SphericalJointFriction(Effect):
    name = "friction"
    summary = "Coulomb-Stribeck friction torque mu |F| r_ball in the 12 spherical joints"
    order = 60                      # after clearance, which supplies the contact forces
    uses_joint_forces = True
    parameters = (
        Parameter("mu_static", "-", 0.0, 1.0, doc="static friction coefficient"),
        Parameter("mu_dynamic", "-", 0.0, 1.0, doc="dynamic (kinetic) friction coefficient"),
        Parameter("ball_radius_m", "m", 0.0, 0.1, lower_inclusive=False, doc="lever of the friction force"),
        Parameter("stribeck_velocity_rad_s", "rad/s", 0.0, lower_inclusive=False,
                  doc="relative angular speed of the static-to-dynamic transition"),
        Parameter("regularisation_velocity_rad_s", "rad/s", 0.0, lower_inclusive=False,
                  doc="angular speed below which the torque fades linearly to zero (tanh)"),
    )
    # for diagnose: the torque is mu |F| r, so only mu r is identifiable; mu stays the paper's
    # steel/lard-oil value and the lever r is fitted (zero r: no friction)
    fit_parameters = ("ball_radius_m",)
    fit_null = {"ball_radius_m": 0.0}
    # smallest lever worth reporting: 0.1 mm, a tenth of the nominal mu r (the paper's 1 mm ball at its mu):
    # about 0.05 N m on T_A's peak, a quarter of a drive's torque noise
    fit_significant = {"ball_radius_m": 1e-4}

    def _validate(self, where: str) -> None:
        from delta_twin.core.errors import ConfigError

        if self.params["mu_dynamic"] > self.params["mu_static"]:
            raise ConfigError(f"{where}: 'mu_dynamic' ({self.params['mu_dynamic']}) must not exceed "
                              f"'mu_static' ({self.params['mu_static']})")

    def coefficient(self, speed_rad_s):
        p = self.params
        return p["mu_dynamic"] + (p["mu_static"] - p["mu_dynamic"]) * np.exp(-(speed_rad_s / p["stribeck_velocity_rad_s"]) ** 2)

    def torque_per_newton(self, w: np.ndarray) -> np.ndarray:
        """Friction torque on the rod per newton of joint force [N m / N] (..., 3) at joints of relative
        angular velocity w [rad/s] (..., 3): -mu(|w|) r tanh(|w| / w_eps) w / |w| (zero at w = 0)."""
        p = self.params
        w = np.asarray(w, dtype=float)
        speed = np.sqrt(w[..., 0] * w[..., 0] + w[..., 1] * w[..., 1] + w[..., 2] * w[..., 2])
        lever = self.coefficient(speed) * p["ball_radius_m"] * np.tanh(speed / p["regularisation_velocity_rad_s"])
        per_speed = np.divide(-lever, speed, out=np.zeros_like(speed), where=speed > 0.0)
        return per_speed[..., None] * w

    @staticmethod
    def _magnitude(force: np.ndarray) -> np.ndarray:
        """|F| [N] (...) of the joint forces (..., 3) (component by component: fast on any layout)."""
        force = np.asarray(force, dtype=float)
        return np.sqrt(force[..., 0] * force[..., 0] + force[..., 1] * force[..., 1] + force[..., 2] * force[..., 2])

    def torque(self, w: np.ndarray, force: np.ndarray) -> np.ndarray:
        """Friction torque on the rod [N m] (..., 3) at joints of relative angular velocity w [rad/s] (..., 3)
        carrying the force ``force`` [N] (..., 3): the law, for one state or many samples at once. The
        torque is |F| times a factor of the motion alone (``torque_per_newton``): the kinematic analysis
        keeps that factor between the passes of its algebraic loop."""
        return self.torque_per_newton(w) * self._magnitude(force)[..., None]

    def joint_torques(self, state) -> np.ndarray:
        """(12, 3) friction torque on each rod at its joints [N m], frame `base`."""
        w = state.relative_jacobians()[:, 3:] @ state.v                 # (12, 3) relative angular velocity
        return self.torque(w, state.joint_forces)

    def rigid_loads(self, motion) -> RigidLoads:
        # the motion is the same in every pass of the kinematic analysis (only the joint forces change):
        # the torque per newton is computed in the first pass and kept in the motion's extras
        key = ("friction.torque_per_newton", id(self))
        per_newton = motion.extras.get(key)
        if per_newton is None:
            per_newton = motion.extras[key] = self.torque_per_newton(motion.joint_angular_velocity)
        return RigidLoads(joint_torques=per_newton * self._magnitude(motion.joint_forces)[..., None])

    def compiled_terms(self) -> dict:
        p = self.params
        return {"joint_friction": {"mu_static": p["mu_static"], "mu_dynamic": p["mu_dynamic"], "lever_m": p["ball_radius_m"],
                                   "stribeck_rad_s": p["stribeck_velocity_rad_s"],
                                   "regularisation_rad_s": p["regularisation_velocity_rad_s"]}}

    def generalized_force(self, state) -> np.ndarray:
        torques = self.joint_torques(state)
        return np.einsum("ijk,ij->k", state.relative_jacobians()[:, 3:], torques)
