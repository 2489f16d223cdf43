"""Radial clearance in the 12 spherical joints (paper Scenario 3): a ball free in its socket.

Each ball may move anywhere inside a sphere of radius c (the radial clearance) around its
socket centre: free flight inside the gap, a contact force once the penetration
delta = |x_ball - x_socket| - c is positive. The model therefore has no loop constraint at all
(``ModelSpec.clearance``: the crank-side balls get a 3-dof translation in their sockets, the
platform-side balls are joined to the platform only by this force), so nothing forbids the gap.

Contact law ``hertz`` (default): Hertz for a ball of radius R1 inside a socket of radius R2 = R1 + c,
K = 4/3 E* sqrt(R*), 1/R* = 1/R1 - 1/R2, 1/E* = 2 (1 - nu^2) / E (steel on steel), exponent
1.5, with Hunt-Crossley dissipation F = K delta^1.5 (1 + 3/2 (1 - e) d(delta)/dt / v_ref)
(never pulling). v_ref stands for the impact velocity of the classic law, which would need a
memory of each impact; a fixed reference velocity keeps the force a function of the state
(stateless), so that error-controlled integration stays valid.

Contact law ``adams_impact``: ADAMS' IMPACT function, F = k delta^e + STEP(delta, 0, 0, d, c_max)
d(delta)/dt, with ADAMS' default contact parameters (k = 1e5 N/mm^e, e = 2.2, c_max = 10 N s/mm,
d = 0.1 mm). The paper used ADAMS and states no contact parameters; this law, much softer and
heavily damped, is how we test whether its small S3 deviations come from ADAMS' defaults.

Preload: real Delta robots press the two rods of each parallelogram together with springs at
both ends, which keeps every ball on its socket wall. ``preload_N`` is the force of each such
spring, applied between the two balls it joins (a constant-force spring along the line
between them). Zero means no springs (the paper's S3 as stated).
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin

from delta_twin.core.errors import ConfigError
from delta_twin.effects.base import Effect, Parameter, register


@register
class SphericalJointClearance(Effect):
    name = "clearance"
    summary = "radial clearance in the 12 spherical joints, Hertz contact with Hunt-Crossley damping"
    order = 10                      # first: friction uses the contact forces it computes
    parameters = (
        Parameter("clearance_m", "m", 0.0, 0.01, lower_inclusive=False, doc="radial clearance c"),
        Parameter("contact_law", "-", choices=("hertz", "adams_impact"), doc="contact force law"),
        Parameter("contact_ball_radius_m", "m", 0.0, 0.1, lower_inclusive=False, doc="ball radius R1 of the Hertz contact"),
        Parameter("restitution", "-", 0.0, 1.0, lower_inclusive=False, doc="coefficient of restitution e"),
        Parameter("reference_impact_velocity_m_s", "m/s", 0.0, lower_inclusive=False,
                  doc="v_ref of the Hunt-Crossley damping term"),
        Parameter("preload_N", "N", 0.0, doc="force of each spring pressing a rod pair together (0: none)"),
        Parameter("impact_stiffness_N_m_e", "N/m^e", 0.0, lower_inclusive=False, doc="adams_impact: k"),
        Parameter("impact_exponent", "-", 1.0, 5.0, doc="adams_impact: e"),
        Parameter("impact_damping_N_s_m", "N s/m", 0.0, doc="adams_impact: c_max"),
        Parameter("impact_penetration_m", "m", 0.0, lower_inclusive=False,
                  doc="adams_impact: penetration d at which the damping reaches c_max"),
    )
    # for diagnose: the gap and the preload are fitted, the contact law and material stay; impact timing
    # does not reproduce (chaotic), and RK45 rtol 1e-4 changes its deviations by < 1e-3 of their size.
    # Whether the balls rattle or are held on their walls is the preload's to say (issue 9): fitted without
    # one, a candidate rattles where the robot's joints are held closed and explains nothing (measured on
    # S3_preload's clearance: 2.7 um fitted, verdict "unexplained"); at the true preload it is exact
    # (0.1001 mm, every residual below its floor), 20-40 % off it the platform's rocking in the gaps
    # (62-68 Hz on S3_preload) is out of phase and the fit fails again. So the preload starts from a grid,
    # 0 (rattling) and 250 N to 8 kN a factor 2 apart, each run scored low-passed at 10 Hz (the balls' quasi-static
    # place on their walls: a valley some +-15 % wide) with the gap that fits it best profiled out (within a factor
    # 2 of its start), then a line search between the best one's neighbours (Brent, 5 runs), then 7 runs at 0.85 to
    # 1.15 times its bottom, each at the gap it profiled there, scored at the fit's 50 Hz (the rocking: a valley
    # about +-1 % wide in the preload at a fixed gap); the linearisation from the best of those takes differences
    # of 0.5 % in both, where the balls are held (fit.grid_start, fit.linearise; the constants there say what was
    # measured). Where the grid chooses 0 the gap's sensitivity is the secant to the nominal run (a
    # zero gap leaves no effect whatever the preload). The grid runs only when the low-passed tool point stands
    # out of its noise on the nominal model (a clearance shows there first, as an offset of the order of the gap),
    # so that a whole-library diagnosis of another effect does not pay for it. Measured (2026-12-21): our
    # 0.12 mm / 700 N found as 0.1200 mm / 700.1 N (TA's residual 159 -> 0.38 N m RMS; before, 0.116 mm /
    # 755 N, TB's 74 -> 51 N m); the independent engine's 0.1 mm / 1.5 kN as 0.1003 mm / 1509 N (59 -> 1.4 N m;
    # 0.37 mm / 8 kN and nothing selected before, the grid scored at 50 Hz and a golden-section search: a stiff
    # preload with a large gap fitted the offset nearly as well).
    fit_parameters = ("clearance_m", "preload_N")
    fit_grid = {"preload_N": (0.0, 250.0, 500.0, 1000.0, 2000.0, 4000.0, 8000.0)}
    fit_grid_refine = {"preload_N": 5}
    fit_grid_channels = ("r_P",)
    # the whole candidate too (no run at all) where the low-passed tool point is within its noise: balls on their
    # walls offset P by the order of the gap, and the smallest gap worth reporting (fit_significant, 10 um) puts
    # the low-passed r_P at 3.4-4.7 times the limit it is judged against (measured on our plant, the synthetic
    # noise, seed 77: rattling 3.6 / 3.7 / 4.3 on x / y / z, with a 1 kN preload 3.5 / 4.7 / 3.4). A start run
    # costs ~45 000 evaluations: most of a whole-library diagnosis of another effect (friction: 31 s -> 13 s)
    fit_screen_channels = ("r_P",)
    fit_rel_step = {"preload_N": 0.005, "clearance_m": 0.005}
    fit_null = {"clearance_m": 0.0}
    fit_simulation = {"rtol": 1e-4, "atol": 1e-7}
    fit_chaotic = True
    # smallest clearance worth reporting: 10 um, a tenth of the paper's 0.1 mm (S3), the order of a ball
    # joint's own manufacturing tolerance
    fit_significant = {"clearance_m": 1e-5}

    def configure(self, spec) -> None:
        spec.clearance = True
        robot = spec.robot
        r1 = self.params["contact_ball_radius_m"]
        r2 = r1 + self.params["clearance_m"]
        r_eff = 1.0 / (1.0 / r1 - 1.0 / r2)
        e_eff = robot.youngs_modulus_Pa / (2.0 * (1.0 - robot.poisson_ratio**2))
        self.stiffness = 4.0 / 3.0 * e_eff * np.sqrt(r_eff)          # [N/m^1.5]
        if not self.stiffness > 0:
            raise ConfigError("effects.clearance: the contact stiffness is not positive (check the material)")
        self.stats["hertz_stiffness_N_m1_5"] = float(self.stiffness)
        # Hunt-Crossley: the damping term per m/s of penetration rate, 3/2 (1 - e) / v_ref [s/m]
        self._damping_per_m_s = 1.5 * (1.0 - self.params["restitution"]) / self.params["reference_impact_velocity_m_s"]

    def bind(self, model) -> None:
        super().bind(model)
        # preload springs: (index of the rod-2 ball, index of the rod-3 ball) per arm and end
        by_key = {(sj.arm, sj.rod, sj.end): i for i, sj in enumerate(model.spherical)}
        self.pairs = [(by_key[(k, 2, end)], by_key[(k, 3, end)]) for k in range(3) for end in (1, 2)]
        self._pair_index = (np.array([a for a, _ in self.pairs]), np.array([b for _, b in self.pairs]))

    def contact_force(self, penetration_m, rate_m_s):
        """Normal force [N] for a penetration [m] growing at rate [m/s]; never pulling, zero inside the gap."""
        if not penetration_m > 0.0:
            return 0.0
        p = self.params
        if p["contact_law"] == "adams_impact":
            x = min(penetration_m / p["impact_penetration_m"], 1.0)
            step = x * x * (3.0 - 2.0 * x)          # ADAMS STEP: cubic from 0 at 0 to 1 at d
            force = p["impact_stiffness_N_m_e"] * penetration_m ** p["impact_exponent"] + \
                step * p["impact_damping_N_s_m"] * rate_m_s
        else:
            force = self.stiffness * penetration_m**1.5 * (1.0 + self._damping_per_m_s * rate_m_s)
        return max(force, 0.0)

    def static_penetration(self, force_N: float) -> float:
        """Penetration [m] that carries ``force_N`` at rest."""
        p = self.params
        if p["contact_law"] == "adams_impact":
            return (force_N / p["impact_stiffness_N_m_e"]) ** (1.0 / p["impact_exponent"])
        return (force_N / self.stiffness) ** (2.0 / 3.0)

    def contact_forces(self, penetration_m: np.ndarray, rate_m_s: np.ndarray) -> np.ndarray:
        """Vectorised ``contact_force`` over the joints (zero where there is no contact: a penetration clipped
        at zero gives a zero force in both laws)."""
        p = self.params
        pen = np.maximum(penetration_m, 0.0)
        if p["contact_law"] == "adams_impact":
            x = np.minimum(pen / p["impact_penetration_m"], 1.0)
            force = p["impact_stiffness_N_m_e"] * pen ** p["impact_exponent"] + \
                x * x * (3.0 - 2.0 * x) * p["impact_damping_N_s_m"] * rate_m_s
        else:
            force = self.stiffness * (pen * np.sqrt(pen)) * (1.0 + self._damping_per_m_s * rate_m_s)
        return np.maximum(force, 0.0)

    def compiled_terms(self) -> dict:
        p = self.params
        return {"contact": {"law": p["contact_law"], "clearance_m": p["clearance_m"], "stiffness": self.stiffness,
                            "damping_per_m_s": self._damping_per_m_s, "impact_stiffness": p["impact_stiffness_N_m_e"],
                            "impact_exponent": p["impact_exponent"], "impact_damping": p["impact_damping_N_s_m"],
                            "impact_penetration_m": p["impact_penetration_m"]},
                "preload": {"force_N": p["preload_N"], "pairs": np.array(self.pairs, dtype=int)}}

    def generalized_force(self, state) -> np.ndarray:
        # every joint at once, with the sums over joints as one matrix product each: this runs at every
        # evaluation of the equations of motion (tens of thousands per run), so numpy calls are what it costs
        c = self.params["clearance_m"]
        J_rel = state.relative_jacobians()[:, :3]                     # (12, 3, nv)
        nv = J_rel.shape[-1]
        d = state.p_ball - state.p_socket
        dist = np.sqrt(np.einsum("ij,ij->i", d, d))
        n = d / np.maximum(dist, 1e-300)[:, None]
        rate = np.einsum("ij,ij->i", n, J_rel @ state.v)
        on_ball = -self.contact_forces(dist - c, rate)[:, None] * n
        state.joint_forces = on_ball
        f = on_ball.reshape(-1) @ J_rel.reshape(-1, nv)
        preload = self.params["preload_N"]
        if preload > 0.0:           # each spring pulls its rod-2 ball towards its rod-3 ball, and back
            i2, i3 = self._pair_index
            u = state.p_ball[i3] - state.p_ball[i2]
            u *= (preload / np.sqrt(np.einsum("ij,ij->i", u, u)))[:, None]
            f += u.reshape(-1) @ (state.J_ball[i2, :3] - state.J_ball[i3, :3]).reshape(-1, nv)
        return f

    def initial_state(self, y0: np.ndarray, start) -> np.ndarray:
        """Start with every ball resting on its socket wall where the ideal joint force pushes it.

        The ideal model's joint forces at the start pose (plus the preload springs' pull) give
        each contact force's direction and size, hence each ball's offset (c + Hertz
        deflection) from its socket centre; the rods and platform are then assembled to fit.
        Centred balls would instead drop across the gap at t = 0.
        """
        on_ball = start.ideal_joint_forces_N
        preload = self.params["preload_N"]
        if preload > 0.0:
            pos = start.ideal_ball_positions_m
            for i2, i3 in self.pairs:
                u = (pos[i3] - pos[i2]) / np.linalg.norm(pos[i3] - pos[i2])
                on_ball[i2] -= preload * u      # the socket holds the ball against the spring's pull
                on_ball[i3] += preload * u
        c = self.params["clearance_m"]
        model = self.model
        offsets = np.zeros((len(model.spherical), 3))
        for i, force in enumerate(on_ball):
            size = np.linalg.norm(force)
            if size > 0:
                offsets[i] = -(c + self.static_penetration(size)) * force / size
        q = start.q_start.copy()
        pin.framesForwardKinematics(model.model, model.data, q)
        for i, sj in enumerate(model.spherical):
            if sj.translation_v is not None:
                rot = model.data.oMf[sj.socket_frame].rotation
                q[sj.translation_v] = rot.T @ offsets[i]
        far = [i for i, sj in enumerate(model.spherical) if sj.end == 2]
        q = model.assemble(q[model.motor_v], q_init=q, offsets=offsets[far])
        self.stats["start_ball_offsets_m"] = float(np.max(np.linalg.norm(offsets, axis=1)))
        y = y0.copy()
        y[: len(model.u_v)] = q[model.u_v]
        return y

