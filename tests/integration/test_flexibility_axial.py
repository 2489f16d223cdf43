"""Rods that stretch (issue 9 item 3): the flexibility effect's axial compliance against closed forms.

The rigid finite elements' joints get a prismatic coordinate along the rod with a spring E A / (c_a l)
(``axial_compliance_scale`` c_a; 0, the default, keeps the rods axially rigid and the model as it was):

* the free-free axial modes of the rod as built are those of n + 1 lumped masses on n springs, to
  round-off, and tend to the uniform bar's f = (1 / 2L) sqrt(E / rho) from below as n grows;
* the bending modes are unchanged by the axial coordinates (they decouple about the straight rod);
* a rod under a known axial force stretches by N L / (E A) (a single rod, and the robot's six rods
  in their static equilibrium, with the forces the model itself reports);
* the linearised path refuses stretching rods (its rods keep their chord to first order): such a run
  is integrated. The independent engine's beams: tests/integration/test_independent_engine_beams.py.
"""
import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from delta_twin.core.trajectory import QuinticTrajectory
from hypothesis import given, settings, strategies as st

from delta_twin.effects.flexibility import (AXIAL_RIGID_BELOW, _free_rod_model, _free_rod_modes, axial_joint_indices,
                                            free_free_axial_frequencies, free_free_frequencies, section_area,
                                            uniform_bar_axial_free_free)
from delta_twin.io.config import load_config
from delta_twin.plant.loop import Plant

ROOT = Path(__file__).resolve().parents[2]
S2 = ROOT / "config" / "scenarios" / "S2.yaml"
# the solid steel rod of the paper's size (paper T2, facts: E = 210 GPa, rho = 7850 kg/m^3)
L, D, E, RHO = 1.106, 0.020, 2.10e11, 7850.0
MASS = RHO * math.pi * D**2 / 4 * L          # 2.73 kg


def _lumped_bar(n):
    """n + 1 lumped masses (m / 2n, m / n, ..., m / 2n) on n springs n E A / L: f_j = (n / pi) sqrt(EA / (m L)) sin(j pi / 2n)."""
    j = np.arange(1, n + 1)
    return n / math.pi * math.sqrt(E * section_area(D) / (MASS * L)) * np.sin(j * math.pi / (2 * n))


def test_uniform_bar_reference_value():
    # (1 / 2L) sqrt(E / rho) = 5172 m/s / 2.212 m
    assert uniform_bar_axial_free_free(L, D, MASS, E)[0] == pytest.approx(math.sqrt(E / RHO) / (2 * L), rel=1e-12)
    assert uniform_bar_axial_free_free(L, D, MASS, E)[0] == pytest.approx(2338.2, abs=0.1)


@pytest.mark.parametrize("n", [1, 2, 4, 8])
def test_axial_modes_of_the_rod_as_built_are_the_lumped_bar(n):
    np.testing.assert_allclose(free_free_axial_frequencies(L, D, MASS, E, n), _lumped_bar(n), rtol=1e-9)


def test_axial_modes_converge_to_the_uniform_bar_from_below():
    bar = uniform_bar_axial_free_free(L, D, MASS, E, 2)
    err = [free_free_axial_frequencies(L, D, MASS, E, n)[:2] / bar - 1 for n in (2, 4, 8, 16)]
    print("\nfirst two axial modes / uniform bar - 1, n = 2, 4, 8, 16:", [np.round(e, 5).tolist() for e in err[1:]])
    assert np.all(np.array(err[1:]) < 0)                    # from below
    for coarse, fine in zip(err[1:], err[2:]):
        assert np.all(np.abs(fine) < np.abs(coarse) / 3.5)  # second order: ~1/4 per halving of l
    assert abs(err[1][0]) < 0.03 and abs(err[-1][0]) < 2e-3   # n = 4: -2.5 %; n = 16: -0.16 %


def test_bending_modes_are_unchanged_by_the_axial_coordinates():
    f, share = _free_rod_modes(L, D, MASS, E, 4, axial_youngs_modulus_Pa=E)
    bending = f[share < 0.5]
    assert np.all((share < 1e-12) | (share > 1 - 1e-12))        # every mode purely bending or purely axial
    assert np.sum(share > 0.5) == 4                              # n axial modes
    np.testing.assert_allclose(bending, free_free_frequencies(L, D, MASS, E, 4, n_modes=8), rtol=1e-9)


def test_axial_modes_with_two_springs_on_eight_segments_are_three_lumped_masses():
    """8 bending segments, 2 axial springs (``axial_segments``) at joints 2 and 5 ((e + 1/2) L / 8 = 2.5 and 5.5
    eighths of L): three lumped masses 2.5 / 8, 3 / 8, 2.5 / 8 of m on two springs 2 E A / L. Closed forms of the
    symmetric chain m1, m2, m1: the middle mass still, w^2 = k / m1; the ends against the middle, w^2 = k (1 / m1 + 2 / m2)."""
    assert axial_joint_indices(8, 2) == [2, 5]
    k, m1, m2 = 2 * E * section_area(D) / L, 2.5 / 8 * MASS, 3 / 8 * MASS
    closed = np.sqrt([k / m1, k * (1 / m1 + 2 / m2)]) / (2 * math.pi)
    np.testing.assert_allclose(free_free_axial_frequencies(L, D, MASS, E, 8, 2), closed, rtol=1e-9)
    # two springs put the lowest axial mode 19.5 % below the uniform bar's (1883 against 2338 Hz): the price of the
    # cheap layout, kept because it stays over five times above the modes the stretching brings to the robot
    # (250-330 Hz, tests/integration/test_independent_engine_beams.py), where the stretch acts quasi-statically
    bar = uniform_bar_axial_free_free(L, D, MASS, E)[0]
    assert closed[0] / bar == pytest.approx(0.805, abs=0.005) and closed[0] > 5 * 334.0


@given(n=st.integers(1, 40), data=st.data())
@settings(max_examples=200, deadline=None)
def test_axial_springs_sit_at_the_joints_nearest_the_classic_layout(n, data):
    """Property: n_a distinct joints in order, each within half a joint spacing of its spring's place in the classic
    layout of n_a axial elements; every joint for n_a = n (or 0); mirror-symmetric about the rod's middle unless
    the middle spring falls between two joints (n even, n_a odd)."""
    na = data.draw(st.integers(1, n))
    joints = axial_joint_indices(n, na)
    assert joints == sorted(set(joints)) and len(joints) == na and 0 <= joints[0] and joints[-1] <= n - 1
    for i, e in enumerate(joints, start=1):
        assert abs((e + 0.5) / n - (2 * i - 1) / (2 * na)) <= 0.5 / n + 1e-12
    if not (n % 2 == 0 and na % 2 == 1):
        assert sorted(n - 1 - e for e in joints) == joints
    assert axial_joint_indices(n, n) == axial_joint_indices(n, 0) == list(range(n))


def test_more_axial_springs_than_segments_is_refused():
    with pytest.raises(ValueError, match="axial_segments"):
        axial_joint_indices(4, 5)
    from delta_twin.core.errors import ConfigError
    from delta_twin.effects.flexibility import RodFlexibility

    stated = dict(segments=4, compliance_scale=1.0, axial_compliance_scale=1.0, damping_ratio=0.01,
                  start_in_static_equilibrium=1)
    with pytest.raises(ConfigError, match="'axial_segments' = 6.0 must be a whole number.* to segments = 4"):
        RodFlexibility({**stated, "axial_segments": 6}, where="model.yaml: effects.flexibility")
    with pytest.raises(ConfigError, match="axial_segments"):
        RodFlexibility({**stated, "axial_segments": 1.5}, where="model.yaml: effects.flexibility")


@pytest.mark.parametrize("n, na", [(4, 0), (8, 2), (8, 1), (5, 3)])
def test_a_rod_under_a_known_axial_force_stretches_by_NL_over_EA(n, na):
    """A free rod held at its first element, N at its far end along the rod and across it: the static solve
    K q = J^T F on the rod's coordinates gives the tip displacement N L / (E A) along the rod (the springs
    in series, however many: E A n_a / L each) and none across it from the axial springs."""
    N = 1000.0                                                      # N
    m, rod, keep = _free_rod_model(L, D, MASS, n, axial=True, axial_segments=na)
    assert len(rod.axial_v) == (na or n)
    d = m.createData()
    q = pin.neutral(m)
    tip = m.addFrame(pin.Frame("tip", rod.joint_ids[-1], pin.SE3(np.eye(3), np.array([L / (2 * n), 0, 0])),
                               pin.FrameType.OP_FRAME))
    d = m.createData()
    pin.computeJointJacobians(m, d, q)
    pin.updateFramePlacements(m, d)
    J = pin.getFrameJacobian(m, d, tip, pin.LOCAL_WORLD_ALIGNED)[:3]
    assert d.oMf[tip].translation == pytest.approx([L, 0, 0])
    free = np.array([i for sl in rod.bending_v for i in range(sl.start, sl.stop)] + rod.axial_v)
    K = np.zeros(m.nv)
    K[[i for sl in rod.bending_v for i in range(sl.start, sl.stop)]] = E * math.pi * D**4 / 64 * n / L
    K[rod.axial_v] = E * section_area(D) * len(rod.axial_v) / L
    dq = np.zeros(m.nv)
    dq[free] = (J[:, free].T @ np.array([N, 0, 0])) / K[free]
    pin.framesForwardKinematics(m, d, q + dq)
    stretch = d.oMf[tip].translation - np.array([L, 0, 0])
    assert stretch[0] == pytest.approx(N * L / (E * section_area(D)), rel=1e-9)     # 16.8 um
    assert abs(stretch[1]) < 1e-15 and abs(stretch[2]) < 1e-15
    np.testing.assert_allclose(dq[rod.axial_v], N * L / len(rod.axial_v) / (E * section_area(D)), rtol=1e-12)


def _axial_plant(overlay, c_a=1.0, analysis="dynamic", **extra):
    """S2 with the rods' axial compliance c_a; by default the full model (the dynamic analysis)."""
    return Plant.from_config(load_config([S2, overlay({"effects": {"flexibility": {"axial_compliance_scale": c_a, **extra}},
                                                       "simulation": {"analysis": analysis}})]))


@pytest.mark.parametrize("resolution", [{}, {"segments": 8, "axial_segments": 2}])
def test_the_robots_rods_in_static_equilibrium_stretch_by_their_force(overlay, resolution):
    """At rest at the start pose (static start): each rod's stretch is N L c_a / (E A), N its tension from the
    joint forces the model reports (the mean of its two ends': the rod's own weight varies it along the rod);
    with a spring at every joint of 4 segments, and with 2 springs on 8 segments."""
    c_a = 2.0
    plant = _axial_plant(overlay, c_a, **resolution)
    eff = next(e for e in plant.effects if e.name == "flexibility")
    command = QuinticTrajectory.from_config(load_config([S2]))
    y0 = plant.start_state(command, 0.0)
    dy, out = plant.evaluate(0.0, y0, command)
    nu = len(plant.dm.u_v)
    assert np.max(np.abs(dy[nu:])) < 1e-6                            # at rest: in equilibrium, axially too
    q = np.zeros(plant.dm.nv)
    q[plant.dm.u_v] = y0[:nu]
    robot = plant.robot
    ea = robot.youngs_modulus_Pa * section_area(robot.rod_diameter_m)
    stretch, expected = [], []
    for i, rod in enumerate(plant.dm.rods):
        b1, b2 = out["balls"][2 * i], out["balls"][2 * i + 1]
        u = (b2 - b1) / np.linalg.norm(b2 - b1)
        f = out["joint_forces"]
        tension = 0.5 * (f[2 * i + 1] @ u - f[2 * i] @ u)
        stretch.append(q[rod.axial_v].sum())
        expected.append(tension * robot.rod_length_m * c_a / ea)
        # the chord: the rod's length plus its stretch, less its sag's second-order shortening (0.06 um)
        assert np.linalg.norm(b2 - b1) == pytest.approx(robot.rod_length_m + stretch[-1], abs=1e-7)
    print(f"\nstatic stretch at rest [um]: {np.round(1e6 * np.array(stretch), 6).tolist()}, "
          f"N L c_a / (E A): {np.round(1e6 * np.array(expected), 6).tolist()}")
    assert np.max(np.abs(stretch)) > 1e-7                             # visible: 0.1 um and more
    np.testing.assert_allclose(stretch, expected, rtol=2e-4)      # 4e-5: the sag tilts the elements
    assert eff.stats["axial_coordinates"] == 6 * resolution.get("axial_segments", 4)
    assert eff.stats["static_stretch_max_element_m"] == pytest.approx(max(np.abs(q[eff.axial_v])))


def test_axial_compliance_off_by_default_and_on_as_coordinates_or_condensed(overlay):
    """c_a = 0 (config/effects.yaml's default): no axial coordinate, the linearised path as before; c_a > 0: the
    dynamic analysis has the prismatic coordinates, the first axial mode and its damping in the effect's report,
    and ``auto`` runs it; the linearised path runs it where asked, the axial modes condensed (plant/flexible.py),
    saying so."""
    default = Plant.from_config(load_config([S2]))
    assert default.analysis == "linearised"
    flex = next(e for e in default.effects if e.name == "flexibility")
    assert flex.params["axial_compliance_scale"] == 0.0 and len(flex.axial_v) == 0
    rigid_axially = Plant.from_config(load_config([S2, overlay({"simulation": {"analysis": "dynamic"}})]))
    assert not any(name.startswith("stretch_") for name in rigid_axially.dm.model.names)
    stretching = _axial_plant(overlay)
    assert stretching.analysis == "dynamic"
    assert stretching.dm.nv == rigid_axially.dm.nv + 24
    eff = next(e for e in stretching.effects if e.name == "flexibility")
    robot = stretching.robot
    f_a = free_free_axial_frequencies(robot.rod_length_m, robot.rod_diameter_m, robot.rod_mass_kg,
                                      robot.youngs_modulus_Pa, 4)[0]
    assert eff.stats["free_free_axial_frequency_Hz"] == pytest.approx(f_a)
    # Kelvin-Voigt: one retardation time beta for bending and stretching: zeta_axial = beta omega_a / 2
    assert eff.d_axial / eff.k_axial == pytest.approx(eff.d / eff.k)
    assert eff.stats["damping_ratio_first_axial_mode"] == pytest.approx(eff.beta * math.pi * f_a)
    assert eff.k_axial == pytest.approx(robot.youngs_modulus_Pa * section_area(robot.rod_diameter_m) * 4
                                        / robot.rod_length_m)
    # below AXIAL_RIGID_BELOW (0.01) the rods stay axially rigid: the linearised path, no axial coordinate
    nearly_rigid = _axial_plant(overlay, 0.5 * AXIAL_RIGID_BELOW, analysis="auto")
    assert nearly_rigid.analysis == "linearised"
    assert len(next(e for e in nearly_rigid.effects if e.name == "flexibility").axial_v) == 0
    assert _axial_plant(overlay, 1.0, analysis="auto").analysis == "dynamic"     # the full model unless asked
    condensed = _axial_plant(overlay, 1.0, analysis="linearised")
    assert condensed.analysis == "linearised"
    res = condensed.run(QuinticTrajectory.from_config(load_config([S2])), t_out=np.linspace(0.0, 0.2, 201))
    assert "stretching quasi-static" in res.info["assumption"]
    assert res.info["flexible"]["problems"] == []
    assert 20e-6 < res.info["flexible"]["max_stretch_m"] < 200e-6     # the rods' N L / (E A) under ~1 kN
