"""Elastic rods (paper Scenario 2): rods 2 and 3 of every arm bend, steel E = 210 GPa.

Formulation: rigid finite elements (RFE)
----------------------------------------
Each rod becomes a chain of rigid elements joined by two-axis bending joints (``add_rod_chain``
in ``delta_twin.core.bodies``), in the classic RFE layout: ``segments`` = n spring-damper elements
and n + 1 rigid elements, the two end elements of half length,
``[l/2, l, ..., l, l/2]`` with ``l = L / n``. Each bending joint carries, about both bending
axes, a rotational spring ``k = E I / (c l)`` (I = pi d^4 / 64 of the solid circular section of
``robot.rod.diameter_m``; E = ``robot.material.youngs_modulus_Pa``; c = ``compliance_scale``, 1 by
default) and a damper ``d = beta k``.

Compliance scale (what diagnose fits with the damping)
------------------------------------------------------
``compliance_scale`` c [-] scales the rods' bending compliance: k = (E I / l) / c, so c = 1 is the
Euler-Bernoulli value of the stated E and d (CHOSEN default: the robot as specified), c = 1.43 a
rod 30 % softer (stiffness 1 / c = 0.7), c -> 0 rigid rods. Every bending frequency scales by
1 / sqrt(c) (exactly as if E were E / c: the damping's beta follows the rod's first mode). It is a
parameter of the effect, not the robot's E, because diagnose fits effect parameters only (the robot
is the model's, shared by every effect, and E also sets the clearance's contact stiffness); and
compliance rather than stiffness because the effect vanishes at c = 0 (rigid rods), where
``fit_significant`` (a size below which the fit is negligible) and the fit's bounds have their
meaning: a stiffness would vanish only at infinity. Fitted values read as a stiffness 1 / c.

Why RFE and not a modal (floating-frame, ADAMS-MNF-like) body:

* it stays inside Pinocchio's rigid multibody tree: the same CRBA / RNEA, the same loop
  closures at the platform-side balls, the same friction and clearance effects, with no
  second formulation (no modal mass invariants, no floating reference frame);
* the geometric coupling of the large rigid motion with the bending (centrifugal stiffening,
  the axial rod force acting on the bent rod, Coriolis terms of the vibrating mass) comes out
  of the multibody equations exactly, with no linearisation about a reference shape;
* its frequencies converge as n grows, from below once n >= 4 (tested against Euler-Bernoulli:
  4 segments give the first two pairs within 0.25 %); the price is 2 n extra coordinates per
  rod and RFE modes up to high frequency: the cost grows with n (the RFE's highest mode sets
  an explicit integrator's stable step once the tolerances are loose or E is large).

Damping (stiffness-proportional)
--------------------------------
``d = beta k`` on every bending joint, with ``beta = 2 zeta_1 / omega_1`` chosen so that the
first free-free bending mode of the rod as built (its mass, its discretisation) has the
damping ratio ``damping_ratio`` (default 1 %: ADAMS' default modal damping below 100 Hz, which
the paper's 78.7 Hz first rod mode received). Mode i then has ``zeta_i = zeta_1 omega_i / omega_1``:
the second pair about 2.75 zeta_1 (ADAMS would give 10 % there) and the highest RFE pair,
a discretisation artefact, the most (6.6 zeta_1 with 4 segments), so spurious high modes die
out. For the first mode the damping force is exactly that of a 1 % modal damper (D = beta K
has modal coefficient beta omega_1^2 = 2 zeta_1 omega_1), so a mode of the assembled robot made
of it, such as the rods' pinned-pinned bending at about 33 Hz, gets the same damping
(zeta_1 omega / omega_1, about 0.44 %) as in a modal body.

Torsion is rigid: the crank-side universal joint locks the rod's spin (an axisymmetric rod's
spin carries no dynamics), the bending joints are universal joints without a spin axis, and
the first torsion mode of a 20 mm steel rod (free-free f = (1 / 2L) sqrt(G / rho), about
1.4 kHz) lies far above the paper's 250 Hz cut-off. Shear deformation (a Timoshenko beam) is left out
too: it lowers the first bending mode by about 1/2 (beta_1 r_g)^2 (1 + E / (kappa G)) = 0.09 % (beta_1 L =
4.730, radius of gyration r_g = d / 4, kappa = 0.9 for a solid circle, E / G = 2 (1 + nu) = 2.6 for steel,
nu = 0.3), of the size of the RFE discretisation's own error there (-0.07 % with 4 segments); the
rotary inertia of the section is in the rigid elements' inertia.

Axial compliance (``axial_compliance_scale``)
---------------------------------------------
By default (``axial_compliance_scale`` c_a = 0, CHOSEN in config/effects.yaml: S2 and everything built
on it stay as they were, and the paper's RFE rods do not stretch either) the rods are axially rigid.
That is a limit, not a detail: a rod stretches by N L / (E A) under its axial force N (E A / L =
6.0e7 N/m; on S2 the rods carry -1.8 to +1.5 kN, up to 30 um each), which moves P by up to
56 / 59 / 119 um (x / y / z) where the bending moves it by 14 um, and shifts the rods' 33 Hz ringing
(torques 3-12 N m off). With c_a > 0 every RFE joint also stretches: a massless prismatic joint along
the element before it (``add_rod_chain(axial=True)``) with a spring ``k_a = E A / (c_a l)`` (A = pi d^2 / 4;
n in series: E A / (c_a L), so a rod under N stretches by N L c_a / (E A) exactly) and a damper
``beta k_a`` with the bending's beta: Kelvin-Voigt material damping, one retardation time for bending and
stretching, as the independent engine has it. The rod's axial modes are then those of n + 1 lumped
masses on n springs, f_j = (n / pi) sqrt(E A / (c_a m L)) sin(j pi / 2n), below the uniform bar's
j / (2 L) sqrt(E / (c_a rho)) (2279 against 2338 Hz with 4 segments, -2.5 %, converging as 1 / n^2); the
bending modes are unchanged (they decouple about the straight rod), and beta gives the first axial mode
a damping ratio of about 0.3. Checked in tests/integration/test_flexibility_axial.py (closed forms) and
against an independent engine whose rods are beams that stretch (tests/engines/exudyn_delta.py, ANCF
cables; tests/integration/test_independent_engine_beams.py): with c_a = 1 our torques come within
1.1-4.1 N m of its deviations of 44-65 N m (axially rigid: 12-24 N m) and P within 0.9-1.3 um (axially
rigid: 56-119 um). The stretching couples the six rods through the platform to first order, which the
linearised path (plant/flexible.py) does not model: a run with c_a > 0 is integrated (S2 at 10 kHz:
7.1 s with RK45, 4.9 s with BDF, against 3.5 s axially rigid integrated and 0.12 s on the linearised path);
the axial modes' damping makes RK45's step stability-bound, so stiffer stretching costs more (c_a = 0.1:
80 s with RK45 for S2's motion at 1 kHz outputs, 8.4 s with BDF at 10 kHz; BDF agrees with RK45 to
3.6e-4 N m on S2 at c_a = 1). diagnose fits c_a where the model states it (``fit_when_stated``).

Fewer axial springs than bending joints (``axial_segments`` n_a; 0, the default: one at every joint, as above):
n_a springs ``E A n_a / (c_a L)`` (in series: the same E A / (c_a L), the same static stretch) at the bending joints
nearest the classic layout's spring places (2 i - 1) L / (2 n_a) (``axial_joint_indices``). The springs' damped modes
bind an explicit step (stiffness-proportional damping: the fastest decays at beta omega_max^2, omega_max growing with
their number), and the stretch matters at the robot's frequencies only quasi-statically (its axial modes lie 2-12 kHz
up), so a finer bending discretisation need not bring more of them: 8 segments with 2 springs took 4.4 s for the
0.22 s motion of tests/engines/exudyn_delta.py, with a spring at every joint 58 s (4 segments, every joint: 6.2 s),
and follow the engine's 16-element beams as closely (a_P over 0-60 ms 0.047 against 0.060 m/s^2 RMS; 4 segments:
0.36; the engine's own deviation 0.75). The first axial mode of 2 springs on 8 segments (three lumped masses) is
19.5 % below the uniform bar's (1883 against 2338 Hz). Stretching rods need the finer bending (``fit_stated_resolution``,
below): their stretch brings modes near 250-330 Hz that couple with the third pinned-pinned bending pair, which 4
segments place 6 % low (282 against 301 Hz).

Rod mass (a consequence of the paper's inconsistent data)
---------------------------------------------------------
The effect keeps the robot's rod mass (``robot.rod.mass_kg``: the built-in robot uses the
2.677 kg of the paper's flexible body, Fig. 9; config/variants/table2_rods.yaml Table 2's
0.34 kg), so that S2 differs from the reference by elasticity only, and it always takes EI
from the stated solid 20 mm steel section, whose mass would be 2.73 kg. With 2.677 kg the rods'
free-free bending pairs are at 75.9 / 209.0 Hz (4 segments; the paper's body: 78.7 / 216.4 Hz,
Euler-Bernoulli for 2.73 kg: 75.3 / 207.5 Hz). With Table 2's 0.34 kg the same EI makes the rods
sqrt(2.73 / 0.34) ~ 2.8 times stiffer per unit mass: 213 / 586 Hz, and the pinned-pinned mode
that dominates S2 moves from about 33 Hz to 94 Hz. Neither pairing of mass and stiffness is
the paper's own (its data do not fit together); this one keeps E and d as printed.

Start: with ``start_in_static_equilibrium`` = 1 the rods start in their static sag under
gravity at the start pose (0.15 mm at mid-span with 2.677 kg rods), as the rigid reference starts in
equilibrium; with 0 they start straight, and the sag sets off a free vibration at t = 0 that
the motion did not cause. (With clearance there are no loop constraints to hold the rigid
coordinates and the start is left to the clearance effect: the rods then start straight.)
"""
from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import scipy.linalg

from delta_twin.core.bodies import add_rod_chain

from delta_twin.effects.base import Effect, Parameter, register

#: CHOSEN: an axial compliance scale below this keeps the rods axially rigid (no axial coordinates): rods 100
#: times stiffer axially than the stated steel ones move P by < 1.2 um on S2 (of 119 um at c_a = 1), while an
#: integrated run's cost grows about as 1 / c_a (the axial modes' damping bounds RK45's step: S2 with c_a = 0.1
#: took 80 s, with c_a = 1 7 s), so a fit that tries c_a -> 0 runs the axially rigid model instead of a very stiff one
AXIAL_RIGID_BELOW = 0.01
#: beta_n L of the free-free Euler-Bernoulli beam (roots of cos x cosh x = 1); further roots (2 n + 1) pi / 2
_FREE_FREE_BETA_L = (4.730040745, 7.853204624, 10.995607838, 14.137165491, 17.278759657)


def rfe_element_lengths(length_m: float, segments: int) -> list[float]:
    """Classic RFE layout: n springs, n + 1 rigid elements ``[l/2, l, ..., l, l/2]``, l = L / n."""
    n = int(segments)
    if n < 1:
        raise ValueError(f"segments must be at least 1, got {segments}")
    l = length_m / n
    return [l / 2] + [l] * (n - 1) + [l / 2]


def axial_joint_indices(segments: int, axial_segments: int) -> list[int]:
    """Which of a rod's ``segments`` element joints stretch where it has ``axial_segments`` axial spring elements
    (0: every joint): those nearest the springs of the classic RFE layout of that many axial elements,
    (2 i - 1) L / (2 n_a) from the crank end (joint e sits at (e + 1/2) L / n), a tie toward the rod's middle
    (then toward the crank). With n_a = n that is every joint."""
    n, na = int(segments), int(axial_segments) or int(segments)
    if not 1 <= na <= n:
        raise ValueError(f"axial_segments must be 0 (every joint) or 1 to segments = {n}, got {axial_segments}")
    middle = (n - 1) / 2
    out = []
    for i in range(1, na + 1):
        x = (2 * i - 1) * n / (2 * na) - 0.5          # the spring's place in joint indices
        out.append(min((math.floor(x), math.ceil(x)), key=lambda k: (abs(k - x), abs(k - middle), k)))
    return out


def second_moment_of_area(diameter_m: float) -> float:
    """I = pi d^4 / 64 [m^4] of a solid circular section."""
    return math.pi * diameter_m**4 / 64.0


def section_area(diameter_m: float) -> float:
    """A = pi d^2 / 4 [m^2] of a solid circular section."""
    return math.pi * diameter_m**2 / 4.0


def uniform_bar_axial_free_free(length_m: float, diameter_m: float, mass_kg: float, youngs_modulus_Pa: float,
                                n_modes: int = 1) -> np.ndarray:
    """Free-free axial frequencies [Hz] of a uniform bar: f_j = j / (2 L) sqrt(E A L / m) (= j / (2 L) sqrt(E / rho))."""
    j = np.arange(1, n_modes + 1)
    return j / (2 * length_m) * math.sqrt(youngs_modulus_Pa * section_area(diameter_m) * length_m / mass_kg)


def euler_bernoulli_free_free(length_m: float, diameter_m: float, mass_kg: float, youngs_modulus_Pa: float,
                              n_modes: int = 3) -> np.ndarray:
    """First ``n_modes`` free-free Euler-Bernoulli bending frequencies [Hz] (one per pair of planes).

    f_n = (beta_n L)^2 / (2 pi L^2) sqrt(E I / mu), mu = mass / L, beta_n L = 4.7300, 7.8532, 10.9956, ...
    """
    roots = list(_FREE_FREE_BETA_L) + [(2 * i + 1) * math.pi / 2 for i in range(len(_FREE_FREE_BETA_L) + 1, n_modes + 1)]
    bl = np.array(roots[:n_modes])
    ei = youngs_modulus_Pa * second_moment_of_area(diameter_m)
    mu = mass_kg / length_m
    return bl**2 / (2 * math.pi * length_m**2) * math.sqrt(ei / mu)


def _free_rod_model(length_m: float, diameter_m: float, mass_kg: float, segments: int, axial: bool = False,
                    axial_segments: int = 0):
    """A free rod as the robot builds it: free 6-dof root, then ``add_rod_chain``.

    Returns (model, rod, keep): ``keep`` are the velocity indices of the rod's coordinates
    without the crank-side universal joint, whose two rotations duplicate those of the free
    root joint (there is no body between them) and are therefore locked.
    """

    m = pin.Model()
    m.gravity = pin.Motion.Zero()
    jt = m.addJoint(0, pin.JointModelTranslation(), pin.SE3.Identity(), "root_xyz")
    jr = m.addJoint(jt, pin.JointModelSphericalZYX(), pin.SE3.Identity(), "root_zyx")
    rod = add_rod_chain(m, jr, pin.SE3.Identity(), rfe_element_lengths(length_m, segments), mass_kg,
                        diameter_m / 2, "free", axial=axial, axial_joints=axial_joint_indices(segments, axial_segments))
    iv = m.joints[rod.joint_ids[0]].idx_v
    keep = np.setdiff1d(np.arange(m.nv), [iv, iv + 1])
    return m, rod, keep


def _free_rod_matrices(length_m, diameter_m, mass_kg, youngs_modulus_Pa, segments, axial_youngs_modulus_Pa=None,
                       axial_segments=0):
    """(M, K, rod, keep) of the free rod as built, linearised about the straight rod at rest (no gravity):
    M from Pinocchio's CRBA, K = E I / l on the bending coordinates (and E_a A n_a / L on the n_a prismatic ones
    with axial_youngs_modulus_Pa), both on the ``keep`` coordinates of ``_free_rod_model``."""
    axial = axial_youngs_modulus_Pa is not None
    m, rod, keep = _free_rod_model(length_m, diameter_m, mass_kg, segments, axial, axial_segments)
    data = m.createData()
    M = pin.crba(m, data, pin.neutral(m))
    M = np.triu(M) + np.triu(M, 1).T            # crba fills the upper triangle only
    k = youngs_modulus_Pa * second_moment_of_area(diameter_m) * segments / length_m
    K = np.zeros((m.nv, m.nv))
    for sl in rod.bending_v:
        K[sl, sl] = k * np.eye(2)
    if axial:
        K[rod.axial_v, rod.axial_v] = axial_youngs_modulus_Pa * section_area(diameter_m) * len(rod.axial_v) / length_m
    return M[np.ix_(keep, keep)], K[np.ix_(keep, keep)], rod, keep


def free_free_frequencies(length_m: float, diameter_m: float, mass_kg: float, youngs_modulus_Pa: float,
                          segments: int, n_modes: int = 6) -> np.ndarray:
    """Bending frequencies [Hz] of a free-free rod discretised exactly as in the robot.

    Linearised about the straight rod at rest (no gravity): M from Pinocchio's CRBA, K = E I / l
    on the bending coordinates; the generalized eigenproblem K x = w^2 M x gives 6 rigid-body
    modes (dropped) and the bending modes, which come in pairs (two bending planes). Returns the
    lowest ``n_modes`` of them, sorted (so n_modes = 4 gives the first two pairs; there are
    2 ``segments`` in all). Damping does not enter: these are the undamped frequencies.
    """
    M, K, _rod, _keep = _free_rod_matrices(length_m, diameter_m, mass_kg, youngs_modulus_Pa, segments)
    # eigenvalues only (as before axial compliance came: the same damping to the bit; _free_rod_modes has the vectors)
    w2 = scipy.linalg.eigh(K, M, eigvals_only=True)
    w2 = np.sort(w2)[6:]                        # the 6 rigid-body modes (x, y, z and three rotations)
    f = np.sqrt(np.clip(w2, 0.0, None)) / (2 * math.pi)
    return f[:n_modes]


def _free_rod_modes(length_m, diameter_m, mass_kg, youngs_modulus_Pa, segments, axial_youngs_modulus_Pa=None,
                    axial_segments=0):
    """Elastic frequencies [Hz] of the free rod as built (6 rigid-body modes dropped) and, per mode, the share of
    its strain energy in the axial springs (0: bending; with axial_youngs_modulus_Pa the rod stretches,
    with springs E_a A / l on its prismatic coordinates)."""
    M, K, rod, keep = _free_rod_matrices(length_m, diameter_m, mass_kg, youngs_modulus_Pa, segments,
                                         axial_youngs_modulus_Pa, axial_segments)
    w2, X = scipy.linalg.eigh(K, M)
    order = np.argsort(w2)[6:]                  # the 6 rigid-body modes (x, y, z and three rotations)
    f = np.sqrt(np.clip(w2[order], 0.0, None)) / (2 * math.pi)
    ax = np.isin(keep, rod.axial_v)
    share = np.array([(x[ax] @ K[np.ix_(ax, ax)] @ x[ax]) / (x @ K @ x) for x in X[:, order].T])
    return f, share


def free_free_axial_frequencies(length_m: float, diameter_m: float, mass_kg: float, youngs_modulus_Pa: float,
                                segments: int, axial_segments: int = 0) -> np.ndarray:
    """Axial (stretching) frequencies [Hz] of a free-free rod discretised exactly as in the robot, stretching with
    E A n_a / L per axial spring element (E: the effective modulus, E / c_a). With a spring at every joint
    (axial_segments 0 or n): the n modes of n + 1 lumped masses (m / 2n, m / n, ..., m / 2n) on n springs,
    f_j = (n / pi) sqrt(E A / (m L)) sin(j pi / 2n), which tends to the uniform bar's j / (2 L) sqrt(E A L / m) as n
    grows (from below); with fewer, the n_a modes of the masses between them (``axial_joint_indices``). Bending
    enters with the stated E (it decouples from the stretching about the straight rod at rest)."""
    f, share = _free_rod_modes(length_m, diameter_m, mass_kg, youngs_modulus_Pa, segments, youngs_modulus_Pa,
                               axial_segments)
    return np.sort(f[share > 0.5])


@register
class RodFlexibility(Effect):
    name = "flexibility"
    summary = ("elastic rods 2 and 3: rigid finite elements with bending springs E I / (c l) (and, if asked, "
               "axial springs E A / (c_a l)) and stiffness-proportional damping")
    order = 40                      # a pure state force: before the consumers of joint forces (friction)
    parameters = (
        Parameter("segments", "-", 1.0, 1000.0,
                  doc="number n of spring-damper (bending) elements per rod; n + 1 rigid elements, ends half length"),
        Parameter("compliance_scale", "-", 0.0, 100.0, lower_inclusive=False,
                  doc="bending compliance relative to Euler-Bernoulli's from E and d: k = (E I / l) / c "
                      "(1: the stated steel rods; 0: rigid; the bending stiffness scales by 1 / c)"),
        Parameter("axial_compliance_scale", "-", 0.0, 100.0,
                  doc="axial (stretching) compliance relative to the solid section's: k_a = (E A / l) / c_a "
                      "(1: the stated steel rods stretch; 0, or below 0.01: axially rigid, no axial coordinates)"),
        Parameter("axial_segments", "-", 0.0, 1000.0,
                  doc="number n_a of axial (stretching) spring elements per rod, each E A n_a / (c_a L), at the bending "
                      "joints nearest the classic layout's (2 i - 1) L / (2 n_a); 0: one at every bending joint"),
        Parameter("damping_ratio", "-", 0.0, 1.0, lower_inclusive=False,
                  doc="damping ratio of the rod's first free-free bending mode (stiffness-proportional damping)"),
        Parameter("start_in_static_equilibrium", "-", 0.0, 1.0,
                  doc="1: start with the rods in their static sag under gravity; 0: start straight"),
    )
    # for diagnose: the rods' bending compliance and their damping; RK45 rtol 1e-5 changes the deviations
    # by < 1e-3 of their size (the method stays the config's: BDF would be faster for stretching rods, 3.7 s
    # against RK45's 6.0 s on S2 at 1 kHz, but would change every integrated group run, rigid rods' too)
    fit_parameters = ("compliance_scale", "damping_ratio", "axial_compliance_scale")
    # CHOSEN: stretching rods are fitted with 8 bending segments and 2 axial springs where the model's are coarser
    # (measured 2026-12-24 against the independent engine's 16-element beams, 30 % softer, with their true
    # stiffnesses, a_P's deviation over 0-60 ms): the stretching brings modes near 250-330 Hz that couple with the
    # rods' third bending pair, which 4 segments place 6 % low (282 against 301 Hz; 8: 300.5), and so sit ~4 % low
    # (245 / 276 / 317 Hz against the beams' 255 / 301 / 334; 8 segments: 253 / 295 / 329); a_P's residual was
    # 0.36 m/s^2 RMS with 4 segments (the engine's deviation 0.75), 0.060 with 8 (a spring at every joint), 0.047
    # with 8 and axial_segments 2, and the fit took the stretch 11 % stiff. The axial springs' damped modes (2-12
    # kHz) bind RK45's step: 8 segments with a spring at every joint took 58 s for the 0.22 s motion, with 2 springs
    # 4.4 s (4 segments, a spring at every joint: 6.2 s)
    fit_stated_resolution = {"segments": 8, "axial_segments": 2}
    # what the rods' discretisation may still leave
    fit_unexplained_hint = ("the rods are {segments:g} rigid elements each (flexibility.segments), whose modes above "
                            "the second bending pair sit low (4 segments: the third pinned-pinned pair by ~6 %, the "
                            "stretching's near 250-330 Hz by ~4 %; 8 segments: within ~1 %); what is left at the "
                            "rods' frequencies may be that: a model with more segments follows them closer (each "
                            "run costs more; few axial springs, flexibility.axial_segments, keep stretching rods cheap)")
    # the axial compliance is fitted where the model states stretching rods (axial_compliance_scale > 0 in its
    # effects.flexibility, e.g. with enabled: false): off by default, it makes every run an integrated one
    fit_when_stated = ("axial_compliance_scale",)
    # CHOSEN: where it does not, and the axially rigid fit comes first but leaves a channel above its noise
    # (an independent engine's beams stretch: r_P keeps their quasi-static stretch), the rods are tried again
    # stretching as stated (1: the solid steel section's E A / l), c_a fitted with the rest, from the first fit
    fit_try_stated = {"axial_compliance_scale": 1.0}
    # CHOSEN: that second form runs on the linearised path with the stretch condensed (plant/flexible.py,
    # AXIAL_ASSUMPTION: ~0.1 s a run against 10-25 s integrated here; on the engine's beams 30 % softer the
    # integrated form took 239 s and left as much: torques 74-85 % down against 82-87 %, r_P 66 % against 73 %)
    fit_try_stated_simulation = {"analysis": "linearised"}
    # CHOSEN: that condensed stretch leaves out the stretch's coupling into the rods' ringing (and their axial
    # modes), so the fit bends the damping to make up for it (0.0047 against the beams' 0.011) and lands the
    # axial scale 35 % low; where it leaves a channel above its noise, the form is fitted again on the full
    # (integrated) model from its compliances and the start damping: on the engine's beams 30 % softer, two
    # Gauss-Newton steps there gave stiffness 0.701, axial 0.73 (truth 0.7 for both), every channel explained
    # (search.polish_stated_form; ~160 s here, against ~7 s for the condensed form alone)
    fit_try_stated_keep = ("compliance_scale", "axial_compliance_scale")
    # CHOSEN: only where the condensed fit finds the rods stretching at least 0.3 times as much as stated: the
    # condensed form's error grows with the stretch (at c_a = 1 the torques 12-27 N m off), while rods that stretch
    # ten times less (the probe of test_independent_engine_beams.py) are left nearly as well by it, and their
    # integrated runs cost several times more (axial modes sqrt(10) higher: a refit there ran past 20 minutes).
    # It was 0.5 until 2026-12-21: beams 1.4 times stiffer than stated (bending and stretching, truth c_a 0.71) had
    # their condensed fit at 0.44 and stayed "unexplained" (axial stiffness 2.28 for 1.4, torques 70-84 % down);
    # refitted from 0.3: stiffness 1.401, axial 1.445, torques 94-96 % down, "explained" (75 runs)
    fit_try_stated_polish_from = {"axial_compliance_scale": 0.3}
    # CHOSEN: the grid (below) runs with axially rigid rods, on the linearised path: the rods' stretching as
    # stated shifts their ringing by < 1 % (S2, the torque deviations' spectral peaks: 34.05 / 30.0 / 33.5 Hz
    # axially rigid, 33.89 / 30.0 / 33.19 Hz with c_a = 1), well inside the +-7 % valley the grid has to find,
    # and would make each of its 38 runs an integrated one (~5 s instead of ~0.1 s)
    fit_grid_fixed = {"axial_compliance_scale": 0.0}
    fit_simulation = {"rtol": 1e-5, "atol": 1e-8}
    # CHOSEN: rods 20 times stiffer than the stated steel rods (c < 0.05) are physically negligible: their
    # quasi-static bending is 5 % of the steel rods' and their first robot mode above 150 Hz (34 Hz x sqrt(20)).
    # The damping ratio declares none: a small damping ratio is no small flexibility.
    # CHOSEN likewise: rods that stretch 20 times less than the stated steel rods (c_a < 0.05: P moved by < 6 um on S2)
    fit_significant = {"compliance_scale": 0.05, "axial_compliance_scale": 0.05}
    # CHOSEN: the compliance sets the frequency of the rods' ringing, whose phase over the 0.2 s motion makes
    # the residual's valleys about +-7 % of c wide (S2, 30 % softer rods); a start from c = 1 ends in the
    # nearest one. So diagnose starts from the best of a grid 5 % apart (the true c within 2.5 % of one),
    # rods 2.5 times stiffer to 2.5 times softer than stated (38 runs of the linearised plant, ~0.1 s each),
    # and takes its sensitivities with a 2 % step (a 20 % one would leap to the next valley)
    fit_grid = {"compliance_scale": tuple(float(x) for x in np.geomspace(0.4, 2.5, 38))}
    fit_rel_step = 0.02

    def _validate(self, where: str) -> None:
        from delta_twin.core.errors import ConfigError

        n = self.params["segments"]
        if n != int(n):
            raise ConfigError(f"{where}: 'segments' = {n} must be a whole number of spring elements")
        self.params["segments"] = int(n)
        na = self.params["axial_segments"]
        if na != int(na) or na > n:
            raise ConfigError(f"{where}: 'axial_segments' = {na} must be a whole number of axial spring elements, "
                              f"0 (one at every bending joint) to segments = {int(n)}")
        self.params["axial_segments"] = int(na)
        s = self.params["start_in_static_equilibrium"]
        if s not in (0.0, 1.0):
            raise ConfigError(f"{where}: 'start_in_static_equilibrium' = {s} must be 0 or 1")

    # -- structure -------------------------------------------------------------------------
    def configure(self, spec) -> None:
        robot = spec.robot
        n = self.params["segments"]
        L, dia = robot.rod_length_m, robot.rod_diameter_m
        spec.rod_element_lengths_m = rfe_element_lengths(L, n)
        c = self.params["compliance_scale"]
        self.EI = robot.youngs_modulus_Pa / c * second_moment_of_area(dia)      # effective: E / c
        self.k = self.EI * n / L
        f = free_free_frequencies(L, dia, robot.rod_mass_kg, robot.youngs_modulus_Pa / c, n, n_modes=2 * n)
        omega1 = 2 * math.pi * f[0]
        self.beta = float(2 * self.params["damping_ratio"] / omega1)
        self.d = self.beta * self.k
        # stretching: E A / (c_a l) per spring element (n in series: E A / (c_a L)), damped with the same beta
        # (Kelvin-Voigt material damping: one retardation time for bending and stretching alike)
        ca = float(self.params.get("axial_compliance_scale", 0.0))
        if ca < AXIAL_RIGID_BELOW:
            ca = 0.0
        spec.rod_axial = ca > 0
        spec.rod_axial_joints = tuple(axial_joint_indices(n, self.params["axial_segments"]))   # 0: every joint
        na = len(spec.rod_axial_joints)
        self.EA = robot.youngs_modulus_Pa / ca * section_area(dia) if ca > 0 else math.inf
        self.k_axial = self.EA * na / L
        self.d_axial = self.beta * self.k_axial
        self.stats.update({
            "compliance_scale": float(c),
            "bending_stiffness_N_m_rad": self.k,
            "bending_damping_N_m_s_rad": self.d,
            "stiffness_proportional_beta_s": self.beta,
            "element_lengths_m": [float(x) for x in spec.rod_element_lengths_m],
            "free_free_frequencies_Hz": [float(x) for x in f[0:4:2]],
            "damping_ratio_highest_rfe_mode": float(self.params["damping_ratio"] * f[-1] / f[0]),
        })
        if spec.rod_axial:
            fa = free_free_axial_frequencies(L, dia, robot.rod_mass_kg, robot.youngs_modulus_Pa / ca, n, na)
            self.stats.update({
                "axial_compliance_scale": ca,
                "axial_segments": na,
                "axial_joints": list(spec.rod_axial_joints),
                "axial_stiffness_N_m": self.k_axial,
                "axial_damping_N_s_m": self.d_axial,
                "rod_axial_stiffness_N_m": self.EA / L,
                "free_free_axial_frequency_Hz": float(fa[0]),
                "damping_ratio_first_axial_mode": float(self.beta * math.pi * fa[0]),
            })

    def bind(self, model) -> None:
        super().bind(model)
        idx = [np.arange(sl.start, sl.stop) for rod in model.rods for sl in rod.bending_v]
        self.bending_v = np.concatenate(idx) if idx else np.zeros(0, dtype=int)
        self.stats["bending_coordinates"] = int(len(self.bending_v))
        self.axial_v = np.array([i for rod in model.rods for i in rod.axial_v], dtype=int)
        if len(self.axial_v):
            self.stats["axial_coordinates"] = int(len(self.axial_v))

    # -- forces ----------------------------------------------------------------------------
    def compiled_terms(self) -> dict:
        return {"coordinate_springs": (np.concatenate([self.bending_v, self.axial_v]).astype(int),
                                       np.concatenate([np.full(len(self.bending_v), self.k),
                                                       np.full(len(self.axial_v), self.k_axial)]),
                                       np.concatenate([np.full(len(self.bending_v), self.d),
                                                       np.full(len(self.axial_v), self.d_axial)]))}

    def generalized_force(self, state) -> np.ndarray:
        f = np.zeros(len(state.v))
        b = self.bending_v
        f[b] = -self.k * state.q[b] - self.d * state.v[b]
        a = self.axial_v
        if len(a):
            f[a] = -self.k_axial * state.q[a] - self.d_axial * state.v[a]
        return f

    # -- start ------------------------------------------------------------------------------
    def initial_state(self, y0: np.ndarray, start) -> np.ndarray:
        """The plant's start state with the rods in static equilibrium under gravity (if asked)."""
        dm = self.model
        if not self.params["start_in_static_equilibrium"] or not len(self.bending_v) or not dm.closures:
            return y0               # (without loop closures - clearance - the rigid coordinates are free: no statics here)
        m = dm.model
        data = m.createData()
        uv, mv = dm.u_v, dm.motor_v
        nu = len(uv)
        q = np.zeros(m.nq)
        q[mv] = start.q_start[mv]
        q[uv] = y0[:nu]
        kb = np.zeros(m.nv)
        kb[self.bending_v] = self.k
        kb[self.axial_v] = self.k_axial         # and the rods' static stretch under their axial forces
        lwa = pin.LOCAL_WORLD_ALIGNED
        # Newton on  f_el(q) - g(q) + Jc^T lam = 0 (u rows), closure(q) = 0, with the material
        # stiffness as tangent (the geometric stiffness of the micrometre sag is left out, so the
        # convergence is linear, and fast): [kb, -Jc^T; Jc, 0] [dq; lam] = [f_el - g; -err]
        for _ in range(50):
            g = pin.computeGeneralizedGravity(m, data, q)
            pin.computeJointJacobians(m, data, q)
            pin.updateFramePlacements(m, data)
            Jc = np.vstack([(pin.getFrameJacobian(m, data, c.ball_frame, lwa)
                             - pin.getFrameJacobian(m, data, c.socket_frame, lwa))[:3] for c in dm.closures]
                           + [np.zeros((0, m.nv))])
            err = np.concatenate([data.oMf[c.ball_frame].translation - data.oMf[c.socket_frame].translation
                                  for c in dm.closures] + [np.zeros(0)])
            nc = len(err)
            A = np.block([[np.diag(kb[uv]), -Jc[:, uv].T], [Jc[:, uv], np.zeros((nc, nc))]])
            dq = np.linalg.solve(A, np.concatenate([-kb[uv] * q[uv] - g[uv], -err]))[:nu]
            q[uv] += dq
            if np.max(np.abs(dq)) < 1e-14:
                break
        y = y0.copy()
        y[:nu] = q[uv]
        self.stats["static_sag_max_joint_angle_rad"] = float(np.max(np.abs(q[self.bending_v])))
        if len(self.axial_v):
            self.stats["static_stretch_max_element_m"] = float(np.max(np.abs(q[self.axial_v])))
        return y
