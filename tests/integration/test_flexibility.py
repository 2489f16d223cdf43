"""Elastic rods (paper Scenario 2): RFE discretisation against Euler-Bernoulli, the rigid limit,
S2's torque oscillation, the static start, parameter validation."""
import math
from pathlib import Path

import numpy as np
import pytest

from delta_twin.io.config import load_config, load_yaml
from delta_twin.effects.base import effect_class
from delta_twin.effects.flexibility import (euler_bernoulli_free_free, free_free_frequencies, rfe_element_lengths,
                                            second_moment_of_area)
from delta_twin.core.errors import ConfigError
from delta_twin.plant.loop import Plant, simulate

ROOT = Path(__file__).resolve().parents[2]
S2 = ROOT / "config" / "scenarios" / "S2.yaml"
DEFAULTS = load_yaml(ROOT / "config" / "effects.yaml")["effects"]["flexibility"]

# the solid steel rod of the paper's size (paper T2, facts: E = 210 GPa, rho = 7850 kg/m^3)
L, D, E, RHO = 1.106, 0.020, 2.10e11, 7850.0
MASS = RHO * math.pi * D**2 / 4 * L          # 2.73 kg


def _pair_errors(segments):
    """Relative errors of the first two free-free bending pairs (both members of each pair)."""
    f = free_free_frequencies(L, D, MASS, E, segments, n_modes=4)
    eb = euler_bernoulli_free_free(L, D, MASS, E, 2)
    return (f - np.repeat(eb, 2)) / np.repeat(eb, 2)


def test_euler_bernoulli_reference_values():
    assert MASS == pytest.approx(2.7276, rel=1e-4)
    np.testing.assert_allclose(euler_bernoulli_free_free(L, D, MASS, E, 3), [75.3, 207.5, 406.8], atol=0.05)


def test_rfe_layout_has_half_length_end_elements():
    lengths = rfe_element_lengths(L, 4)
    assert len(lengths) == 5
    assert sum(lengths) == pytest.approx(L)
    np.testing.assert_allclose(lengths, [L / 8, L / 4, L / 4, L / 4, L / 8])


def test_free_free_rod_matches_euler_bernoulli_with_the_default_segments():
    n = int(DEFAULTS["segments"])
    f = free_free_frequencies(L, D, MASS, E, n, n_modes=4)
    np.testing.assert_allclose(f[0::2], f[1::2], rtol=1e-9)      # two identical bending planes
    assert np.all(np.abs(_pair_errors(n)) < 0.02), (f, _pair_errors(n))
    np.testing.assert_allclose(f[0::2], [75.3, 207.5], rtol=0.02)
    # and it is the smallest such n (the config's claim)
    assert np.any(np.abs(_pair_errors(n - 1)) >= 0.02)


def test_free_free_rod_converges_as_segments_grow():
    errors = [np.abs(_pair_errors(n))[[0, 2]] for n in (2, 4, 8, 16)]
    for coarse, fine in zip(errors, errors[1:]):
        assert np.all(fine < coarse), errors
    assert np.all(errors[-1] < 2e-3)
    # the converged RFE rod sits just below Euler-Bernoulli (rotary inertia of the elements),
    # approached from below
    f16 = free_free_frequencies(L, D, MASS, E, 16, n_modes=4)
    assert np.all(free_free_frequencies(L, D, MASS, E, 4, n_modes=4) < f16)
    assert np.all(f16 < np.repeat(euler_bernoulli_free_free(L, D, MASS, E, 2), 2))


def test_frequencies_scale_with_stiffness_per_mass():
    f_steel = free_free_frequencies(L, D, MASS, E, 4)
    f_table2 = free_free_frequencies(L, D, 0.34, E, 4)      # paper Table 2's rod mass with the same EI
    np.testing.assert_allclose(f_table2 / f_steel, math.sqrt(MASS / 0.34), rtol=1e-9)


def test_effect_builds_the_rfe_rods_and_returns_bending_torques(overlay):
    plant = Plant.from_config(load_config([S2]))
    eff = next(e for e in plant.effects if e.name == "flexibility")
    n = int(DEFAULTS["segments"])
    robot = plant.robot
    assert eff.k == pytest.approx(robot.youngs_modulus_Pa * second_moment_of_area(robot.rod_diameter_m) * n
                                  / robot.rod_length_m)
    assert len(eff.bending_v) == 6 * n * 2
    for rod in plant.dm.rods:
        np.testing.assert_allclose(rod.element_lengths_m, rfe_element_lengths(robot.rod_length_m, n))
    # first free-free mode of the rod as built has the configured damping ratio: zeta = beta omega / 2
    f1 = free_free_frequencies(robot.rod_length_m, robot.rod_diameter_m, robot.rod_mass_kg, robot.youngs_modulus_Pa, n)[0]
    assert eff.beta * 2 * math.pi * f1 / 2 == pytest.approx(DEFAULTS["damping_ratio"])
    nv = plant.dm.nv
    rng = np.random.default_rng(1)

    class _State:
        q = rng.normal(size=nv)
        v = rng.normal(size=nv)

    f = eff.generalized_force(_State)
    b = eff.bending_v
    np.testing.assert_allclose(f[b], -eff.k * _State.q[b] - eff.d * _State.v[b])
    others = np.setdiff1d(np.arange(nv), b)
    assert np.all(f[others] == 0.0)


def test_compliance_scale_is_a_softer_youngs_modulus(overlay):
    """compliance_scale c = 1.25 (stiffness 0.8) is the robot with E x 0.8: the same springs and dampers, every
    bending frequency x sqrt(0.8), and the same runs on both paths (linearised and integrated)."""
    soft = load_config([S2, overlay({"effects": {"flexibility": {"compliance_scale": 1.25}}})])
    e08 = load_config([S2, overlay({"robot": {"material": {"youngs_modulus_Pa": 0.8 * E}}})])
    nominal = Plant.from_config(load_config([S2])).effects
    effs = [next(e for e in Plant.from_config(c).effects if e.name == "flexibility") for c in (soft, e08)]
    flex0 = next(e for e in nominal if e.name == "flexibility")
    assert effs[0].k == pytest.approx(effs[1].k, rel=1e-12) and effs[0].k == pytest.approx(0.8 * flex0.k, rel=1e-12)
    assert effs[0].d == pytest.approx(effs[1].d, rel=1e-12)
    np.testing.assert_allclose(effs[0].stats["free_free_frequencies_Hz"],
                               math.sqrt(0.8) * np.array(flex0.stats["free_free_frequencies_Hz"]), rtol=1e-9)
    runs = [simulate(c) for c in (soft, e08)]
    assert runs[0].info["analysis"] == "linearised"
    np.testing.assert_allclose(runs[0].tau, runs[1].tau, rtol=0, atol=1e-9 * np.abs(runs[1].tau).max())
    steel = simulate(load_config([S2]))
    assert np.abs(runs[0].tau - steel.tau).max() > 1.0            # N m: the scale changes the run
    t = np.linspace(0.0, 0.03, 31)                                 # the integrated plant: 30 ms of it
    from delta_twin.core.trajectory import QuinticTrajectory

    dyn = [Plant.from_config(c.with_simulation(analysis="dynamic")) for c in (soft, e08)]
    out = [p.run(QuinticTrajectory.from_config(soft), t_out=t) for p in dyn]
    np.testing.assert_allclose(out[0].tau, out[1].tau, rtol=0, atol=1e-9 * np.abs(out[1].tau).max())


def _start(cfg):
    from delta_twin.core.trajectory import QuinticTrajectory

    plant = Plant.from_config(cfg)
    command = QuinticTrajectory.from_config(cfg)
    y0 = plant.start_state(command, 0.0)
    dy, out = plant.evaluate(0.0, y0, command)
    return plant, dy, out


def test_static_start_is_in_equilibrium(overlay, reference_run):
    plant, dy, out = _start(load_config([S2]))
    nu = len(plant.dm.u_v)
    assert np.max(np.abs(dy[nu:])) < 1e-6                  # no acceleration at rest (t = 0: ddq = 0)
    np.testing.assert_allclose(out["tau"], reference_run.tau[0], atol=1e-3 * np.abs(reference_run.tau[0]).max())
    # straight rods instead are out of equilibrium: their sag under gravity starts a vibration
    _, dy0, _ = _start(load_config([S2, overlay({"effects": {"flexibility": {"start_in_static_equilibrium": 0}}})]))
    assert np.max(np.abs(dy0[nu:])) > 1.0


@pytest.fixture(scope="module")
def s2_run():
    """The RFE model itself, integrated (the linearised path is checked against it: test_flexible_fast.py)."""
    return simulate(load_config([S2]).with_simulation(analysis="dynamic"))


def test_s2_torque_deviation_oscillates_at_the_rod_bending_frequency(s2_run, reference_run):
    e = s2_run.tau - reference_run.tau
    e_a = s2_run.channel("a_P") - reference_run.channel("a_P")
    e_r = s2_run.channel("r_P") - reference_run.channel("r_P")
    assert np.all(np.isfinite(e))
    peak_ref = np.abs(reference_run.tau).max(axis=0)
    peak = np.abs(e).max(axis=0)
    dt = s2_run.t[1] - s2_run.t[0]
    dominant, crossings = [], []
    for k in range(3):
        x = (e[:, k] - e[:, k].mean()) * np.hanning(len(e))
        spectrum = np.abs(np.fft.rfft(x, n=8 * len(x)))
        dominant.append(float(np.fft.rfftfreq(8 * len(x), dt)[spectrum.argmax()]))
        crossings.append(int(np.sum(np.diff(np.sign(e[:, k])) != 0)))
    robot = Plant.from_config(load_config([S2])).robot
    # first bending mode of a rod pinned at both balls (the loops hold both ends)
    ei = robot.youngs_modulus_Pa * second_moment_of_area(robot.rod_diameter_m)
    f_pinned = math.pi / (2 * robot.rod_length_m**2) * math.sqrt(ei * robot.rod_length_m / robot.rod_mass_kg)
    print(f"\nS2 (rod mass {robot.rod_mass_kg} kg): max|e_T| = {np.round(peak, 3).tolist()} N m "
          f"({np.round(100 * peak / peak_ref, 2).tolist()} % of the peaks), max|e_aP| = {np.abs(e_a).max():.4f} m/s^2, "
          f"max|e_rP| = {np.abs(e_r).max():.3e} m, dominant frequency {np.round(dominant, 1).tolist()} Hz "
          f"(pinned-pinned rod {f_pinned:.1f} Hz), zero crossings {crossings}, "
          f"wall {s2_run.info['wall_time_s']:.1f} s, {s2_run.info['n_steps']} steps")
    # oscillation: many sign changes over the 0.2 s motion, at the rods' pinned-pinned bending frequency
    assert min(crossings) >= 8
    for f in dominant:
        assert 0.75 * f_pinned < f < 1.25 * f_pinned
    # plausible size: visible, but a small fraction of the driving torques (paper: 26.4, 10.8, 25.3 N m of ~10^3)
    assert np.all(peak > 1e-3 * peak_ref) and np.all(peak < 0.1 * peak_ref)
    assert 0 < np.abs(e_a).max() < 20.0
    assert np.abs(e_r).max() < 1e-4
    assert s2_run.info["max_closure_error_m"] < 1e-9


def test_very_stiff_rods_reproduce_the_rigid_reference(overlay, s2_run, reference_run):
    # 100 x steel: the explicit integrator's step is bounded by the highest RFE mode (cost ~ sqrt(E)),
    # so 1e6 x steel would take about 100 times longer for no more evidence
    cfg = load_config([S2, overlay({"robot": {"material": {"youngs_modulus_Pa": 100 * E}}})])
    stiff = simulate(cfg.with_simulation(analysis="dynamic"))
    e_stiff = np.abs(stiff.tau - reference_run.tau).max(axis=0)
    e_steel = np.abs(s2_run.tau - reference_run.tau).max(axis=0)
    peak_ref = np.abs(reference_run.tau).max(axis=0)
    print(f"\nE = 100 x steel: max|e_T| = {np.round(e_stiff, 4).tolist()} N m "
          f"({np.round(100 * e_stiff / peak_ref, 4).tolist()} %), steel {np.round(e_steel, 3).tolist()} N m")
    assert np.all(e_stiff < 0.005 * peak_ref)
    assert np.all(e_stiff < e_steel / 3)      # the deviation vanishes as the rods stiffen
    np.testing.assert_allclose(stiff.p, reference_run.p, atol=1e-7)


@pytest.mark.parametrize("key,value", [("segments", -2), ("segments", 0), ("segments", 2.5),
                                       ("damping_ratio", 0.0), ("damping_ratio", -0.01),
                                       ("compliance_scale", 0.0), ("compliance_scale", -1.0),
                                       ("axial_compliance_scale", -1.0),
                                       ("start_in_static_equilibrium", 0.5)])
def test_invalid_parameters_name_the_key(key, value):
    cls = effect_class("flexibility")
    with pytest.raises(ConfigError, match=f"'{key}'"):
        cls({**DEFAULTS, key: value})


def test_invalid_parameter_in_a_scenario_names_the_key(overlay):
    path = overlay({"effects": {"flexibility": {"damping_ratio": -0.5}}})
    with pytest.raises(ConfigError, match=f"{path}: effects.flexibility: 'damping_ratio'"):
        load_config([S2, path])
