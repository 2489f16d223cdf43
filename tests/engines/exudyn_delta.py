"""An independent engine for the tests: the Delta robot in Exudyn (a multibody code with a C++ core).

Not a runtime dependency of delta_twin: the diagnosis tests use it to make recordings the twin
was not built from (issue 9). It shares the robot's numbers (``RobotParams`` from
config/robot.yaml) and the measurement writers (``delta_twin.testing.synthetic.write_bag`` /
``write_csv``, the form of shared/measurement-format.md) with the project, nothing of its
dynamics: no Pinocchio, no delta_twin.plant, no delta_twin.core.kinematics, no effect module.

Model (Exudyn's redundant absolute coordinates, index-3 DAE, generalized-alpha):

* ten rigid bodies, each with its node at its centre of mass (Euler parameters): three cranks
  (solid cylinders 0.5 m x 62 mm, 1.58 kg), six rods (solid cylinders 1.106 m x 20 mm, 2.677 kg),
  the platform (2 kg, a disc of radius r: inertia diag(1/4, 1/4, 1/2) m r^2) carrying the payload
  (a 5 kg cylinder hanging under it, centre 40 mm below P) as one body;
* each crank on the ground by an ``ObjectJointGeneric`` locking all six relative motions with an
  offset user function that turns it about the motor axis by the commanded angle q_k(t) (a
  quintic rest-to-rest profile, written out here, not core/trajectory's): the motion is
  prescribed exactly and the motor torque is that joint's reaction torque about the motor axis;
* twelve ``ObjectJointSpherical`` ball joints (crank side and platform side: a rod spins freely
  about its own axis, where our plant locks that spin with a universal joint; ``LOCK_ROD_SPIN``).

Hidden effects, each in another form than delta_twin.effects' (``Effects``):

* joint friction in the 12 balls: torque -mu(w) |F| r w / sqrt(w^2 + eps^2) on the rod (its
  opposite on the crank or platform), mu(w) = mu_k + (mu_s - mu_k) / (1 + (w / w_s)^2) (a
  Lorentzian Stribeck curve and an algebraic regularisation, where ours has a Gaussian and tanh);
  |F| is the joint's reaction force (Exudyn's Lagrange multiplier) at that Newton iterate;
* payload mass error: an extra mass m_e as a second cylinder (radius 30 mm, 20 mm high) screwed
  under the payload (its centre 90 mm below P, where our effect puts m_e at the payload's centre);
* motor viscous friction: a load torque -b dq_k on each crank (the motor supplies it);
* encoder offset: a constant added to motor k's recorded angle (measurement only); encoder gain: its recorded
  angle (and rate) (1 + g_k) times the true one (measurement only);
* clearance in the 12 balls (rigid rods): each spherical joint replaced by a force between the ball (on the
  rod) and its socket (on the crank or the platform), zero inside the radial gap c and a Hertz force
  K delta^1.5 beyond it (K of a 10 mm steel ball in a socket 10 mm + c, E and nu of the robot's material)
  plus a *linear* viscous damping CONTACT_DAMPING_N_S_M ramped in over the first CONTACT_RAMP_M of
  penetration (where ours multiplies the Hertz force by a Hunt-Crossley factor), in an
  ``ObjectConnectorCartesianSpringDamper`` with a force user function; the balls start on their walls,
  reached dynamically (CLEARANCE_SETTLE_S with the cranks held, the contact damped harder and the balls dragged); a preload as a *linear* coil spring between the two balls of each
  rod pair at each end (Exudyn's ``ObjectConnectorSpringDamper``: the preload at the assembled length,
  PRELOAD_SPRING_N_M per metre more as it stretches; ours is a constant force);
* torque gain (an effect in no library of ours, for the "unexplained" case): drive k reports
  gain_k x its true torque (a torque constant off its data sheet; measurement only);
* elastic rods (``rod_elements`` > 0): each of the six rods a chain of Exudyn's 3D ANCF cable
  elements (``ObjectANCFCable``: nonlinear Euler-Bernoulli beams in absolute nodal coordinates,
  position and slope at each node; bending *and* stretching, EI and EA of the solid section of
  ``robot.rod.diameter_m`` with E = ``robot.material.youngs_modulus_Pa`` x ``rod_stiffness_scale``,
  the rod mass spread along it, no torsion: a cable's ends are balls), joined to the crank and the
  platform by the same spherical joints at its end nodes. Damping of its own form: Kelvin-Voigt
  material damping, stress = E (strain + eta d(strain)/dt) in bending and stretching alike (Exudyn's
  d_K = eta EI, d_eps = eta EA), where our effect has discrete dampers on its bending joints only.
  The rods start in their static sag under gravity, as ours do (reached by holding the cranks still
  for SETTLE_S with heavy damping before t = 0: Exudyn's static solver does not converge here).
  CHOSEN: 4 elements per rod (``rod_elements``; what the tests use): on S2 the torques move by at
  most 1.0 N m with 8 elements and 0.55 N m with half the step, against deviations from the rigid
  run of up to 65 N m (2 elements: 11 N m); the 0.22 s motion takes about 4.5 s (8 elements 7 s).

Sensors: the same noise model as the project's synthetic recordings (19-bit encoder
quantisation, 2e-3 rad/s rate noise, 0.2 N m torque noise, 10 um tracker noise, 5e-4 m/s, 0.05
m/s^2), drawn from ``numpy.random.default_rng(seed)``, joints at 1 kHz, tracker at 250 Hz, stamps
from an absolute start.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import exudyn as exu
from exudyn.itemInterface import (LoadMassProportional, LoadTorqueVector, MarkerBodyMass, MarkerBodyPosition,
                                  MarkerBodyRigid, MarkerNodePosition, NodePointSlope1, ObjectANCFCable, ObjectGround,
                                  ObjectConnectorCartesianSpringDamper, ObjectConnectorSpringDamper,
                                  ObjectJointGeneric, ObjectJointSpherical, SensorBody, SensorObject, VObjectANCFCable)
from exudyn.rigidBodyUtilities import RigidBodyInertia

from delta_twin.core.robot import RobotParams

#: Exudyn's solver step [s]. CHOSEN: 0.1 ms, ten per joint sample; halving it changes the torques
#: by far less than their 0.2 N m noise (tests/integration/test_independent_engine.py checks the agreement)
STEP_S = 1e-4
#: CHOSEN: generalized-alpha's spectral radius at infinity. The index-3 multipliers (the motor torques)
#: ring for a few steps after the command's jerk jumps (start and end of the motion); 0.2 damps that
#: within one step: 0.009 N m from our plant at the 1 kHz joint stamps, where 0.9 leaves 16 N m
SPECTRAL_RADIUS = 0.2
#: CHOSEN: False, spherical joints at both ends of a rod (its spin about its own axis free, 1.3e-4 kg m^2),
#: where our plant has a universal joint at the crank. True locks the spin at the crank (a generic joint).
LOCK_ROD_SPIN = False
#: CHOSEN: the command's rest time after the motion [s], as the project's synthetic recordings hold it
REST_AFTER_S = 0.02


@dataclass(frozen=True)
class Effects:
    """The hidden effects (zero: absent). Units SI; see the module docstring for their form."""

    friction_r_m: float = 0.0              # ball radius r [m] (the lever of mu |F|)
    mu_static: float = 0.11
    mu_dynamic: float = 0.084
    stribeck_rad_s: float = 0.05
    regularisation_rad_s: float = 0.02
    payload_error_kg: float = 0.0
    viscous_N_m_s: float = 0.0
    encoder_offset_rad: tuple = (0.0, 0.0, 0.0)
    encoder_gain: tuple = (0.0, 0.0, 0.0)  # measured / true angle - 1 per encoder (its rate read alike)
    torque_gain: tuple = (1.0, 1.0, 1.0)   # measured / true driving torque per drive (in no library of ours)
    torque_delay_s: float = 0.0            # the drives report their torque this late [s] (in no library of ours)
    rod_elements: int = 0                  # ANCF cable elements per rod (0: rigid rods)
    rod_stiffness_scale: float = 1.0       # E of the elastic rods / the robot's E (bending and stretching)
    rod_axial_scale: float = 1.0           # EA / (E A) of the elastic rods: > 1 stiffens the stretching alone (a probe)
    #: Kelvin-Voigt retardation time eta [s]; None: the rod's first free-free Euler-Bernoulli mode gets a 1 %
    #: damping ratio (zeta = eta omega / 2: the amount config/effects.yaml gives ours, in another form)
    rod_retardation_s: float | None = None
    clearance_m: float = 0.0               # radial clearance c of the 12 balls [m] (rigid rods; 0: ideal joints)
    preload_N: float = 0.0                 # force of each spring pressing a rod pair together at each end [N]

    @property
    def mu_r_m(self) -> float:
        """mu_k r [m]: the friction lever at speed (what diagnose's fit identifies)."""
        return self.mu_dynamic * self.friction_r_m


#: beta_1 L of the free-free Euler-Bernoulli beam (first root of cos x cosh x = 1)
FREE_FREE_BETA1_L = 4.730040745
#: CHOSEN: the damping ratio of the rod's first free-free bending mode the default retardation time gives
#: (1 %, the value config/effects.yaml's flexibility.damping_ratio gives ours)
ROD_DAMPING_RATIO = 0.01
#: CHOSEN: settling into the static sag before t = 0: 50 ms with a retardation time of 7 ms (the rods' ~33 Hz robot
#: mode then at a damping ratio of about 0.7: its amplitude falls by e^-7 in that time)
SETTLE_S = 0.05
SETTLE_RETARDATION_S = 7e-3


#: CHOSEN: the contact's ball radius [m], a ball as wide as the 20 mm rod (the radius config/effects.yaml gives ours)
CONTACT_BALL_RADIUS_M = 0.010
#: CHOSEN: the contact's linear damping [N s/m] and the penetration over which it ramps in [m]: at the 3.5 um a
#: 1 kN load presses a ball in, ours (Hunt-Crossley, e = 0.9, v_ref = 0.1 m/s) damps 1.5 s/m x 1 kN = 1500 N s/m;
#: the same order here, in another form (a linear damper that a cubic step fades in, never pulling)
CONTACT_DAMPING_N_S_M = 1500.0
CONTACT_RAMP_M = 1e-6
#: CHOSEN: the preload springs' stiffness [N/m]: a soft coil spring (its force moves by about 1 N over the balls'
#: 0.1 mm in their gaps), where ours is a constant force
PRELOAD_SPRING_N_M = 1.0e4
#: CHOSEN: the solver step with clearance [s]: the balls' contact (~2 kHz under 1 kN) and their impacts need ten
#: times finer steps than the rigid joints' STEP_S. Measured 2026-12-21 on S3_preload's 0.1 mm and 1 kN: half
#: the step moves the torques at the 1 kHz stamps by <= 0.72 N m (0.13-0.15 N m RMS, under the 0.2 N m noise) of
#: deviations up to 313 N m, and P by <= 0.06 um
CLEARANCE_STEP_S = 1e-5
#: CHOSEN: the balls settle on their walls for CLEARANCE_SETTLE_S with the contact damping raised this many times
#: (the platform's rocking in its gaps, ~60 Hz, then near critically damped)
CLEARANCE_SETTLE_S = 0.03
CLEARANCE_SETTLE_DAMPING = 30.0
#: CHOSEN: and a drag on every ball's velocity relative to its socket [N s/m] while they settle: a ball slides
#: along its wall with no damping of the contact's (normal) form; without the drag the platform still swung in
#: its gaps at the start (30 N m on each drive with S3_preload's 1 kN springs), with 500 N s/m 1-9 N m; with
#: 3000 N s/m the torques at rest stay within 0.01 N m of the ideal robot's for 20 ms after settling
SETTLE_DRAG_N_S_M = 3000.0


def hertz_stiffness(robot: RobotParams, clearance_m: float) -> float:
    """K [N/m^1.5] of a ball of radius R1 in a socket of R1 + c (steel on steel, the robot's E and nu)."""
    r1 = CONTACT_BALL_RADIUS_M
    r_eff = 1.0 / (1.0 / r1 - 1.0 / (r1 + clearance_m))
    e_eff = robot.youngs_modulus_Pa / (2.0 * (1.0 - robot.poisson_ratio**2))
    return 4.0 / 3.0 * e_eff * math.sqrt(r_eff)


def rod_section(robot: RobotParams, effects: Effects) -> dict:
    """The elastic rods' section data [SI]: EI, EA, mass per length, the first free-free bending frequency
    (Euler-Bernoulli, [Hz]) and the Kelvin-Voigt retardation time eta [s]."""
    d, L = robot.rod_diameter_m, robot.rod_length_m
    E = robot.youngs_modulus_Pa * effects.rod_stiffness_scale
    EI, EA = E * math.pi * d**4 / 64, E * math.pi * d**2 / 4 * effects.rod_axial_scale
    mu = robot.rod_mass_kg / L
    f1 = FREE_FREE_BETA1_L**2 / (2 * math.pi * L**2) * math.sqrt(EI / mu)
    eta = (2 * ROD_DAMPING_RATIO / (2 * math.pi * f1) if effects.rod_retardation_s is None
           else float(effects.rod_retardation_s))
    return {"EI_N_m2": EI, "EA_N": EA, "mass_per_length_kg_m": mu, "free_free_f1_Hz": f1, "retardation_s": eta,
            "damping_ratio_f1": eta * math.pi * f1, "axial_stiffness_N_m": EA / L}


@dataclass(frozen=True)
class Motion:
    """A quintic rest-to-rest profile per motor: q0 + d (10 s^3 - 15 s^4 + 6 s^5), s = (t - t_start) / T."""

    start_rad: tuple = (0.0, 0.0, 0.0)
    displacement_rad: tuple = tuple(np.radians([70.0, 41.0, -36.0]))
    duration_s: float = 0.2
    t_start_s: float = 0.0
    t_end_s: float = 0.22

    def at(self, t):
        t = np.asarray(t, dtype=float)
        s = np.clip((t - self.t_start_s) / self.duration_s, 0.0, 1.0)[..., None]
        inside = ((t >= self.t_start_s) & (t <= self.t_start_s + self.duration_s))[..., None]
        d = np.asarray(self.displacement_rad)
        T = self.duration_s
        q = np.asarray(self.start_rad) + d * s**3 * (10 - 15 * s + 6 * s**2)
        dq = d * 30 * s**2 * (1 - s) ** 2 / T * inside
        ddq = d * 60 * s * (1 - s) * (1 - 2 * s) / T**2 * inside
        return q, dq, ddq


@dataclass
class EngineRun:
    """Exudyn's outputs at its solver steps: t (N,), q, dq, tau (N, 3), p, v, a (N, 3) of P."""

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    info: dict = field(default_factory=dict)

    def index_at(self, t):
        """The index of the solver step nearest each time t [s] (within half a step)."""
        return np.clip(np.searchsorted(self.t, t - 0.5 * self.info["step_s"]), 0, len(self.t) - 1)


def _cyl(mass, length, radius):
    """Inertia at the centre of mass of a solid cylinder along local x."""
    return np.diag([0.5 * mass * radius**2] + [mass * (3 * radius**2 + length**2) / 12.0] * 2)


def _frame_x(x, hint):
    x = x / np.linalg.norm(x)
    y = hint - (hint @ x) * x
    y /= np.linalg.norm(y)
    return np.column_stack([x, y, np.cross(x, y)])


class DeltaGeometry:
    """The robot's points at given motor angles, solved here by Newton on the six rod lengths."""

    def __init__(self, robot: RobotParams):
        self.robot = robot
        psi = np.radians([0.0, 120.0, 240.0])
        self.u = np.column_stack([np.cos(psi), np.sin(psi), np.zeros(3)])       # towards each motor
        self.a = np.cross([0.0, 0.0, 1.0], self.u)                                # motor axes (q > 0: tip down)

    def crank_axis(self, k, q):
        """Unit vector from motor k's axis to its crank tip at angle q [rad]."""
        return math.cos(q) * self.u[k] - math.sin(q) * np.array([0.0, 0.0, 1.0])

    def tips(self, q):
        R, l1 = self.robot.base_radius_m, self.robot.crank_length_m
        return np.array([R * self.u[k] + l1 * self.crank_axis(k, q[k]) for k in range(3)])

    def platform_centre(self, q, guess=None):
        r, L = self.robot.platform_radius_m, self.robot.rod_length_m
        tips = self.tips(q)
        p = np.array([0.0, 0.0, -1.0]) if guess is None else np.array(guess, dtype=float)
        for _ in range(50):
            d = p[None, :] + r * self.u - tips                   # (3, 3) rod vectors (both rods of an arm alike)
            f = np.sum(d * d, axis=1) - L**2
            if np.max(np.abs(f)) < 1e-15:
                return p
            p -= np.linalg.solve(2 * d, f)
        raise RuntimeError(f"Exudyn engine: cannot assemble the robot at q = {q}")


def build_and_run(robot: RobotParams, motion: Motion = Motion(), effects: Effects = Effects(), *,
                  step_s: float | None = None, solver: dict | None = None) -> EngineRun:
    """Build the Exudyn model of the robot, drive it along the motion, return its outputs at every step
    (step_s: the solver's step [s]; None: STEP_S, or CLEARANCE_STEP_S with clearance)."""
    if step_s is None:
        step_s = CLEARANCE_STEP_S if effects.clearance_m else STEP_S
    g = robot.gravity_m_s2
    grav = [0.0, 0.0, -g]
    if effects.rod_elements and effects.friction_r_m:
        raise ValueError("Exudyn engine: joint friction acts on rigid rods only (a cable carries no torque)")
    if effects.clearance_m and (effects.rod_elements or effects.friction_r_m):
        raise ValueError("Exudyn engine: clearance with rigid rods and no joint friction only")
    if effects.preload_N and not effects.clearance_m:
        raise ValueError("Exudyn engine: a preload presses balls on their walls: give a clearance too")
    section = rod_section(robot, effects) if effects.rod_elements else {}
    geo = DeltaGeometry(robot)
    R, r, l1, L, s = (robot.base_radius_m, robot.platform_radius_m, robot.crank_length_m, robot.rod_length_m,
                      robot.rod_spacing_m)
    q0 = np.asarray(motion.start_rad, dtype=float)
    p0 = geo.platform_centre(q0)
    tips = geo.tips(q0)

    SC = exu.SystemContainer()
    mbs = SC.AddSystem()
    ground = mbs.AddObject(ObjectGround())

    cranks, crank_joints, rods, cables = [], [], [], []
    balls, ball_generic = [], []            # balls: (rod body, crank or platform body, joint); generic joint?
    motion_offsets = []
    holding = {"on": False}             # True while the rods or balls settle: the cranks held at the start pose
    contact = {"K": hertz_stiffness(robot, effects.clearance_m) if effects.clearance_m else 0.0,
               "damping": CONTACT_DAMPING_N_S_M, "settle_drag": 0.0, "impacts": 0,
               "in_contact": np.zeros(12, dtype=bool)}
    clearance_connectors = []
    for k in range(3):
        x = geo.crank_axis(k, q0[k])
        Rc = np.column_stack([x, np.cross(geo.a[k], x), geo.a[k]])               # crank frame: x along, z = axis
        com = R * geo.u[k] + 0.5 * l1 * x
        inertia = RigidBodyInertia(robot.crank_mass_kg, _cyl(robot.crank_mass_kg, l1, robot.crank_diameter_m / 2),
                                   inertiaTensorAtCOM=True)
        b = mbs.CreateRigidBody(inertia=inertia, referencePosition=list(com), referenceRotationMatrix=Rc,
                                gravity=grav, show=False)
        cranks.append(b)
        # marker 0 at the motor axis on the ground, in the crank's start frame (z: the motor axis)
        m_ground = mbs.AddMarker(MarkerBodyRigid(bodyNumber=ground,
                                                 localHT=exu.HT(rotation=Rc, translation=R * geo.u[k])))
        m_crank = mbs.AddMarker(MarkerBodyRigid(bodyNumber=b, localPosition=[-0.5 * l1, 0.0, 0.0]))

        def offset(mbs_, t, item, params, k=k):
            if holding["on"]:
                return [0.0] * 6
            qk, _, _ = motion.at(t)
            return [0.0, 0.0, 0.0, 0.0, 0.0, float(qk[k] - q0[k])]

        def offset_t(mbs_, t, item, params, k=k):
            if holding["on"]:
                return [0.0] * 6
            _, dqk, _ = motion.at(t)
            return [0.0, 0.0, 0.0, 0.0, 0.0, float(dqk[k])]

        motion_offsets.append((offset, offset_t))
        # marker 1 on the crank in its own frame: the joint turns it about z by q_k(t) - q_k(0)
        j = mbs.AddObject(ObjectJointGeneric(markerNumbers=[m_ground, m_crank], constrainedAxes=[1] * 6,
                                             offsetUserFunction=offset, offsetUserFunction_t=offset_t))
        crank_joints.append(j)

    # platform + payload (+ the extra mass) as one rigid body, node at its centre of mass
    mp, mpl = robot.platform_mass_kg, robot.payload_mass_kg
    pr, ph = robot.payload_radius_m, robot.payload_height_m
    parts = [(mp, np.zeros(3), np.diag([0.25, 0.25, 0.5]) * mp * r**2),
             (mpl, np.array([0, 0, -ph / 2]), np.diag([mpl * (3 * pr**2 + ph**2) / 12] * 2 + [0.5 * mpl * pr**2]))]
    me = effects.payload_error_kg
    if me:
        er, eh = 0.03, 0.02
        parts.append((me, np.array([0, 0, -ph - eh / 2]),
                      np.diag([me * (3 * er**2 + eh**2) / 12] * 2 + [0.5 * me * er**2])))
    mtot = sum(m for m, _, _ in parts)
    c = sum(m * x for m, x, _ in parts) / mtot
    J = sum(I + m * ((x - c) @ (x - c) * np.eye(3) - np.outer(x - c, x - c)) for m, x, I in parts)
    tool = np.array([0.0, 0.0, -robot.tool_point_offset_m])
    plat = mbs.CreateRigidBody(inertia=RigidBodyInertia(mtot, J, inertiaTensorAtCOM=True),
                               referencePosition=list(p0 + c), referenceRotationMatrix=np.eye(3), gravity=grav,
                               show=False)
    P_local = tool - c                                        # P (platform centre + tool offset) from the node

    for k in range(3):
        ends = []                           # per rod of arm k: its (crank-end, platform-end) ball markers
        for side in (+1.0, -1.0):
            ball = tips[k] + side * s / 2 * geo.a[k]
            socket = p0 + r * geo.u[k] + side * s / 2 * geo.a[k]
            d = socket - ball
            assert abs(np.linalg.norm(d) - L) < 1e-9
            Rr = _frame_x(d, geo.a[k])
            x_crank = geo.crank_axis(k, q0[k])
            Rc = np.column_stack([x_crank, np.cross(geo.a[k], x_crank), geo.a[k]])
            local_crank = Rc.T @ (ball - (R * geo.u[k] + 0.5 * l1 * x_crank))
            if effects.rod_elements:
                ends = _elastic_rod(mbs, ball, socket, effects.rod_elements, section, grav, cables)
                m2 = mbs.AddMarker(MarkerBodyPosition(bodyNumber=cranks[k], localPosition=list(local_crank)))
                mbs.AddObject(ObjectJointSpherical(markerNumbers=[ends[0], m2]))
                m4 = mbs.AddMarker(MarkerBodyPosition(bodyNumber=plat, localPosition=list(socket - (p0 + c))))
                mbs.AddObject(ObjectJointSpherical(markerNumbers=[ends[1], m4]))
                continue
            inertia = RigidBodyInertia(robot.rod_mass_kg, _cyl(robot.rod_mass_kg, L, robot.rod_diameter_m / 2),
                                       inertiaTensorAtCOM=True)
            rb = mbs.CreateRigidBody(inertia=inertia, referencePosition=list(0.5 * (ball + socket)),
                                     referenceRotationMatrix=Rr, gravity=grav, show=False)
            rods.append(rb)
            if LOCK_ROD_SPIN:
                # a universal joint at the crank: the ball's three translations and the rod's spin relative
                # to the crank locked (rotation about the rod's axis x), the two bending rotations free
                m1 = mbs.AddMarker(MarkerBodyRigid(bodyNumber=cranks[k],
                                                   localHT=exu.HT(rotation=Rc.T @ Rr, translation=local_crank)))
                m2 = mbs.AddMarker(MarkerBodyRigid(bodyNumber=rb, localPosition=[-L / 2, 0.0, 0.0]))
                joint = mbs.AddObject(ObjectJointGeneric(markerNumbers=[m2, m1], constrainedAxes=[1, 1, 1, 1, 0, 0]))
            elif effects.clearance_m:
                m1 = mbs.AddMarker(MarkerBodyPosition(bodyNumber=cranks[k], localPosition=list(local_crank)))
                m2 = mbs.AddMarker(MarkerBodyPosition(bodyNumber=rb, localPosition=[-L / 2, 0.0, 0.0]))
                joint = _clearance_joint(mbs, m2, m1, effects.clearance_m, contact, clearance_connectors)
            else:
                m1 = mbs.AddMarker(MarkerBodyPosition(bodyNumber=cranks[k], localPosition=list(local_crank)))
                m2 = mbs.AddMarker(MarkerBodyPosition(bodyNumber=rb, localPosition=[-L / 2, 0.0, 0.0]))
                joint = mbs.AddObject(ObjectJointSpherical(markerNumbers=[m2, m1]))
            balls.append((rb, cranks[k], joint))
            ball_generic.append(LOCK_ROD_SPIN)
            m3 = mbs.AddMarker(MarkerBodyPosition(bodyNumber=rb, localPosition=[L / 2, 0.0, 0.0]))
            m4 = mbs.AddMarker(MarkerBodyPosition(bodyNumber=plat, localPosition=list(socket - (p0 + c))))
            if effects.clearance_m:
                balls.append((rb, plat, _clearance_joint(mbs, m3, m4, effects.clearance_m, contact,
                                                         clearance_connectors)))
            else:
                balls.append((rb, plat, mbs.AddObject(ObjectJointSpherical(markerNumbers=[m3, m4]))))
            ball_generic.append(False)
            ends.append((m2, m3))
        if effects.preload_N:
            # the springs of arm k: between the rod pair's two balls, at the crank end and at the platform end
            for end in (0, 1):
                a, b = ends[-2][end], ends[-1][end]
                mbs.AddObject(ObjectConnectorSpringDamper(markerNumbers=[a, b], referenceLength=s,
                                                          stiffness=PRELOAD_SPRING_N_M, damping=0.0,
                                                          force=effects.preload_N))

    # -- friction in the balls: one load per body, the torques of that body's joints (Exudyn takes the
    #    loads' Jacobian numerically, computeLoadsJacobian = 2: a rod's spin has a tiny inertia, and the
    #    regularised friction at a standstill is stiff; without it Newton fails where the joints stop)
    cur = exu.ConfigurationType.Current
    AV = exu.OutputVariableType.AngularVelocity
    force_output = {joint: exu.OutputVariableType.ForceLocal if generic else exu.OutputVariableType.Force
                    for (_, _, joint), generic in zip(balls, ball_generic)}
    ef = effects
    zero = [0.0, 0.0, 0.0]

    def ball_torque(mbs_, rb, other, joint):
        """Friction torque on the rod at one ball [N m], frame `base` (its opposite acts on `other`)."""
        w = (np.asarray(mbs_.GetObjectOutputBody(rb, AV, zero, cur))
             - np.asarray(mbs_.GetObjectOutputBody(other, AV, zero, cur)))
        speed = math.sqrt(float(w @ w))
        force = float(np.linalg.norm(mbs_.GetObjectOutput(joint, force_output[joint], cur)))   # |F|: any frame
        mu = ef.mu_dynamic + (ef.mu_static - ef.mu_dynamic) / (1.0 + (speed / ef.stribeck_rad_s) ** 2)
        return -mu * force * ef.friction_r_m / math.sqrt(speed**2 + ef.regularisation_rad_s**2) * w

    if effects.friction_r_m:
        for body in rods + cranks + [plat]:
            mine = [(rb, other, joint, 1.0 if body == rb else -1.0)
                    for rb, other, joint in balls if body in (rb, other)]
            marker = mbs.AddMarker(MarkerBodyRigid(bodyNumber=body, localPosition=[0.0, 0.0, 0.0]))

            def load(mbs_, t, vec, mine=mine):
                total = np.zeros(3)
                for rb, other, joint, sign in mine:
                    total += sign * ball_torque(mbs_, rb, other, joint)
                return list(total)

            mbs.AddLoad(LoadTorqueVector(markerNumber=marker, loadVectorUserFunction=load, bodyFixed=False))
    if effects.viscous_N_m_s:
        for k, body in enumerate(cranks):
            marker = mbs.AddMarker(MarkerBodyRigid(bodyNumber=body, localPosition=[0.0, 0.0, 0.0]))

            def viscous(mbs_, t, vec, body=body, k=k):
                w = np.asarray(mbs_.GetObjectOutputBody(body, exu.OutputVariableType.AngularVelocity, [0.0, 0.0, 0.0],
                                                        exu.ConfigurationType.Current))
                return list(-effects.viscous_N_m_s * (w @ geo.a[k]) * geo.a[k])

            mbs.AddLoad(LoadTorqueVector(markerNumber=marker, loadVectorUserFunction=viscous, bodyFixed=False))

    # -- sensors, stored in memory at every step
    sens = {"rot": [], "omega": [], "torque": []}
    for k in range(3):
        for name, ovt in (("rot", exu.OutputVariableType.RotationMatrix),
                          ("omega", exu.OutputVariableType.AngularVelocity)):
            sens[name].append(mbs.AddSensor(SensorBody(bodyNumber=cranks[k], outputVariableType=ovt,
                                                       storeInternal=True, writeToFile=False)))
        sens["torque"].append(mbs.AddSensor(SensorObject(objectNumber=crank_joints[k],
                                                         outputVariableType=exu.OutputVariableType.TorqueLocal,
                                                         storeInternal=True, writeToFile=False)))
    for name, ovt in (("p", exu.OutputVariableType.Position), ("v", exu.OutputVariableType.Velocity),
                      ("a", exu.OutputVariableType.Acceleration)):
        sens[name] = mbs.AddSensor(SensorBody(bodyNumber=plat, localPosition=list(P_local), outputVariableType=ovt,
                                              storeInternal=True, writeToFile=False))
    mbs.Assemble()
    if effects.rod_elements:
        holding["on"] = True
        _settle(mbs, cables, section, step_s, SPECTRAL_RADIUS)
        holding["on"] = False
    if effects.clearance_m:
        holding["on"] = True
        contact["damping"], contact["settle_drag"] = CONTACT_DAMPING_N_S_M * CLEARANCE_SETTLE_DAMPING, SETTLE_DRAG_N_S_M
        _solve_still(mbs, CLEARANCE_SETTLE_S, step_s, SPECTRAL_RADIUS, "settling the balls on their walls")
        contact["damping"], contact["settle_drag"] = CONTACT_DAMPING_N_S_M, 0.0
        contact["impacts"] = 0
        holding["on"] = False

    settings = exu.SimulationSettings()
    n_steps = int(round((motion.t_end_s - 0.0) / step_s))
    settings.timeIntegration.numberOfSteps = n_steps
    settings.timeIntegration.startTime = 0.0
    settings.timeIntegration.endTime = n_steps * step_s
    settings.timeIntegration.verboseMode = 0
    # CHOSEN: Exudyn's default relative tolerance 1e-8: at 1e-10 Newton stalls near 5e-8 where the
    # friction's joints stop (ball radius 2.5 mm) and the step is halved to nothing; 1e-8 changes the
    # torques by 0.0016 N m (r = 2 mm, against 1e-10) and runs up to r = 5 mm
    settings.timeIntegration.newton.relativeTolerance = 1e-8
    settings.timeIntegration.generalizedAlpha.spectralRadius = SPECTRAL_RADIUS
    settings.timeIntegration.generalizedAlpha.computeInitialAccelerations = True
    settings.timeIntegration.computeLoadsJacobian = 2 if effects.friction_r_m else 0
    for key, value in (solver or {}).items():
        obj = settings
        *path, last = key.split(".")
        for p in path:
            obj = getattr(obj, p)
        setattr(obj, last, value)
    settings.solution.file.write = False
    settings.solution.sensors.writePeriod = step_s
    ok = mbs.SolveDynamic(settings, solverType=exu.DynamicSolverType.GeneralizedAlpha)
    if not ok:
        raise RuntimeError("Exudyn: the dynamic solver did not converge")

    def data(sensor):
        return np.asarray(mbs.GetSensorStoredData(sensor))

    t = data(sens["p"])[:, 0]
    q = np.zeros((len(t), 3))
    dq = np.zeros((len(t), 3))
    tau = np.zeros((len(t), 3))
    for k in range(3):
        rot = data(sens["rot"][k])[:, 1:].reshape(-1, 3, 3)
        x = rot[:, :, 0]                                     # crank axis in `base`
        q[:, k] = np.arctan2(-x[:, 2], x @ geo.u[k])
        dq[:, k] = data(sens["omega"][k])[:, 1:] @ geo.a[k]
        # the drive's torque: the generic joint's reaction torque about its local z (the motor axis a_k, the
        # joint frame of marker 0, fixed to the ground), positive along +q: holding still at q = 0 gives
        # negative torques, as shared/measurement-format.md says (the test checks it against our plant)
        tau[:, k] = data(sens["torque"][k])[:, 3]
    return EngineRun(t, q, dq, tau, data(sens["p"])[:, 1:], data(sens["v"])[:, 1:], data(sens["a"])[:, 1:],
                     {"n_steps": n_steps, "step_s": step_s, "engine": f"exudyn {exu.__version__}",
                      "rod_section": section, "rod_elements": effects.rod_elements,
                      "hertz_stiffness_N_m1_5": contact["K"], "contacts_made": contact["impacts"]})


def _elastic_rod(mbs, a, b, n, section, grav, cables):
    """A rod from a to b as n ANCF cable elements (gravity on their mass); the markers of its two end nodes."""
    d = (b - a) / np.linalg.norm(b - a)
    nodes = [mbs.AddNode(NodePointSlope1(referenceCoordinates=list(a + (b - a) * i / n) + list(d)))
             for i in range(n + 1)]
    le = float(np.linalg.norm(b - a)) / n
    eta = section["retardation_s"]
    for i in range(n):
        cable = mbs.AddObject(ObjectANCFCable(nodeNumbers=[nodes[i], nodes[i + 1]], length=le,
                                              massPerLength=section["mass_per_length_kg_m"],
                                              bendingStiffness=section["EI_N_m2"],
                                              axialStiffness=section["EA_N"],
                                              bendingDamping=eta * section["EI_N_m2"],
                                              axialDamping=eta * section["EA_N"],
                                              visualization=VObjectANCFCable(show=False)))
        cables.append(cable)
        mbs.AddLoad(LoadMassProportional(markerNumber=mbs.AddMarker(MarkerBodyMass(bodyNumber=cable)),
                                         loadVector=list(grav)))
    return (mbs.AddMarker(MarkerNodePosition(nodeNumber=nodes[0])),
            mbs.AddMarker(MarkerNodePosition(nodeNumber=nodes[-1])))


def _clearance_joint(mbs, m_ball, m_socket, clearance_m, contact, connectors):
    """A ball free in its socket: a Cartesian connector whose force is the contact law of the module docstring."""
    K, ramp = contact["K"], CONTACT_RAMP_M
    index = len(connectors)

    def force(mbs_, t, item, displacement, velocity, stiffness, damping, offset):
        d = np.asarray(displacement)                    # socket centre - ball centre [m]
        dist = math.sqrt(float(d @ d))
        delta = dist - clearance_m
        touching = delta > 0.0
        if touching != contact["in_contact"][index]:
            contact["in_contact"][index] = touching
            contact["impacts"] += int(touching)
        v = np.asarray(velocity)
        drag = contact["settle_drag"] * v               # while settling only: damps sliding along the wall too
        if not touching:
            return list(drag)
        n = d / dist
        rate = float(v @ n)                             # penetration rate [m/s]
        x = min(delta / ramp, 1.0)
        f = K * delta**1.5 + x * x * (3.0 - 2.0 * x) * contact["damping"] * rate
        return list(max(f, 0.0) * n + drag)             # pulls the ball towards the socket centre, never away

    j = mbs.AddObject(ObjectConnectorCartesianSpringDamper(markerNumbers=[m_ball, m_socket], stiffness=[0.0] * 3,
                                                           damping=[0.0] * 3, springForceUserFunction=force))
    connectors.append(j)
    return j


def _solve_still(mbs, duration_s, step_s, spectral_radius, what):
    """Integrate duration_s with the cranks held, then make the state reached the initial one, at rest."""
    st = exu.SimulationSettings()
    n = int(round(duration_s / step_s))
    st.timeIntegration.numberOfSteps = n
    st.timeIntegration.startTime = 0.0
    st.timeIntegration.endTime = n * step_s
    st.timeIntegration.verboseMode = 0
    st.timeIntegration.generalizedAlpha.spectralRadius = spectral_radius
    st.timeIntegration.generalizedAlpha.computeInitialAccelerations = True
    st.solution.file.write = False
    if not mbs.SolveDynamic(st, solverType=exu.DynamicSolverType.GeneralizedAlpha):
        raise RuntimeError(f"Exudyn: {what} did not converge")
    cur, ini = exu.ConfigurationType.Current, exu.ConfigurationType.Initial
    mbs.systemData.SetODE2Coordinates(mbs.systemData.GetODE2Coordinates(cur), ini)
    mbs.systemData.SetODE2Coordinates_t(np.zeros(mbs.systemData.ODE2Size()), ini)


def _settle(mbs, cables, section, step_s, spectral_radius):
    """The rods' static sag at the start pose, reached dynamically: SETTLE_S of holding the cranks still with the cables'
    material damping raised to SETTLE_RETARDATION_S (the rods' robot mode then critically damped), then the
    damping put back and the dynamics started from the settled state at rest (Exudyn's static solver does not
    converge on this model: its first Newton step leaves the assembly)."""
    for cable in cables:
        mbs.SetObjectParameter(cable, "bendingDamping", SETTLE_RETARDATION_S * section["EI_N_m2"])
        mbs.SetObjectParameter(cable, "axialDamping", SETTLE_RETARDATION_S * section["EA_N"])
    _solve_still(mbs, SETTLE_S, step_s, spectral_radius, "settling the elastic rods in their sag")
    eta = section["retardation_s"]
    for cable in cables:
        mbs.SetObjectParameter(cable, "bendingDamping", eta * section["EI_N_m2"])
        mbs.SetObjectParameter(cable, "axialDamping", eta * section["EA_N"])



# -- recordings ---------------------------------------------------------------------------------
#: sensor noise (standard deviations; the encoder quantises): the values of delta_twin.testing.synthetic.Noise,
#: so that the twin's noise floors mean the same on both engines' recordings
ENCODER_BITS = 19
RATE_NOISE_RAD_S = 2e-3
TORQUE_NOISE_N_M = 0.2
TRACKER_NOISE_M = 10e-6
VELOCITY_NOISE_M_S = 5e-4
ACCELERATION_NOISE_M_S2 = 0.05


def _stamps(rate_hz, t_end, jitter, rng, grid_s):
    """Samples at rate_hz over [0, t_end], each moved by up to +-jitter periods, then put on the solver's grid."""
    n = int(math.floor(t_end * rate_hz + 1e-9)) + 1
    t = np.arange(n) / rate_hz
    if jitter:
        t = t + rng.uniform(-jitter, jitter, n) / rate_hz
    t = np.unique(np.clip(np.round(t / grid_s) * grid_s, 0.0, t_end))
    return t


def record(run: EngineRun, motion: Motion, effects: Effects = Effects(), *, seed: int = 0, t0_abs_s: float = 1.75e9,
           joint_rate_hz: float = 1000.0, tracker_rate_hz: float = 250.0, jitter: float = 0.0,
           command_rate_hz: float = 1000.0):
    """What a robot's sensors record of an engine run: a ``delta_twin.testing.synthetic.SyntheticMeasurement``
    (its writers give the bag and the CSV), noise drawn from ``default_rng(seed)``, encoder offsets and gains added."""
    from delta_twin.core.trajectory import JointCommand
    from delta_twin.testing.synthetic import Noise, SyntheticMeasurement

    rng = np.random.default_rng(seed)
    step = float(run.info["step_s"])
    t_end = float(run.t[-1])
    t_j = _stamps(joint_rate_hz, t_end, jitter, rng, step)
    t_e = _stamps(tracker_rate_hz, t_end, jitter, rng, step)
    ij = np.clip(np.searchsorted(run.t, t_j - 0.5 * step), 0, len(run.t) - 1)
    ie = np.clip(np.searchsorted(run.t, t_e - 0.5 * step), 0, len(run.t) - 1)
    quantum = 2 * math.pi / 2**ENCODER_BITS
    scale = 1.0 + np.asarray(effects.encoder_gain)
    q = np.round((run.q[ij] * scale + np.asarray(effects.encoder_offset_rad)) / quantum) * quantum
    dq = run.dq[ij] * scale + rng.normal(0.0, RATE_NOISE_RAD_S, (len(ij), 3))
    tau_true = run.tau[ij]
    if effects.torque_delay_s:              # what the drive reports at t is its torque at t - delay
        tau_true = np.column_stack([np.interp(t_j - effects.torque_delay_s, run.t, run.tau[:, k]) for k in range(3)])
    tau = tau_true * np.asarray(effects.torque_gain) + rng.normal(0.0, TORQUE_NOISE_N_M, (len(ij), 3))
    ee = {"r_P": (t_e, run.p[ie] + rng.normal(0.0, TRACKER_NOISE_M, (len(ie), 3))),
          "v_P": (t_e, run.v[ie] + rng.normal(0.0, VELOCITY_NOISE_M_S, (len(ie), 3))),
          "a_P": (t_e, run.a[ie] + rng.normal(0.0, ACCELERATION_NOISE_M_S2, (len(ie), 3)))}
    n_cmd = int(round(t_end * command_rate_hz)) + 1
    t_c = np.linspace(0.0, t_end, n_cmd)
    command = JointCommand(t_c, *motion.at(t_c))
    noise = Noise(encoder_rev_bits=ENCODER_BITS, rate_rad_s=RATE_NOISE_RAD_S, torque_N_m=TORQUE_NOISE_N_M,
                  tracker_m=TRACKER_NOISE_M, velocity_m_s=VELOCITY_NOISE_M_S, acceleration_m_s2=ACCELERATION_NOISE_M_S2)
    truth = {"q": run.q[ij], "dq": run.dq[ij], "tau": run.tau[ij], "r_P": run.p[ie], "v_P": run.v[ie], "a_P": run.a[ie]}
    return SyntheticMeasurement(command, t_j, q, dq, tau, ee, t0_abs_s, noise, truth,
                                {"engine": run.info["engine"], "seed": seed, "jitter": jitter,
                                 "effects": effects.__dict__.copy()})


def make_recording(folder, name: str, robot: RobotParams, effects: Effects = Effects(), motion: Motion = Motion(),
                   *, seed: int = 0, forms=("bag", "csv"), **kwargs) -> dict:
    """Run the engine and write the recording as folder/name (bag) and folder/name.csv; returns their paths."""
    from delta_twin.testing.synthetic import write_bag, write_csv

    run = build_and_run(robot, motion, effects)
    m = record(run, motion, effects, seed=seed, **kwargs)
    out = {}
    if "bag" in forms:
        out["bag"] = write_bag(Path(folder) / name, m, overwrite=True)
    if "csv" in forms:
        out["csv"] = write_csv(Path(folder) / f"{name}.csv", m)
    return out
