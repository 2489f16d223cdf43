"""Effects that leave the robot rigid: friction, payload mass error, motor friction; divergence."""
import numpy as np
import pytest

from delta_twin.cli.main import main
from delta_twin.io.config import load_config
from delta_twin.core.errors import SimulationError
from delta_twin.plant.loop import simulate
from delta_twin.study.scenarios import scenario_config

DATA = __import__("pathlib").Path(__file__).parent / "data"


@pytest.fixture(scope="module")
def s1_run():
    return simulate(scenario_config("S1"))


def test_friction_leaves_motion_untouched_and_costs_work(s1_run, reference_run):
    np.testing.assert_allclose(s1_run.p, reference_run.p, atol=1e-12)
    e = s1_run.tau - reference_run.tau
    # the paper's order: 0.508, 0.207, 0.241 N m
    assert 0.05 < np.abs(e).max() < 5.0
    # friction dissipates: the motors do extra work, never less
    extra_power = np.einsum("ij,ij->i", e, s1_run.dq)
    assert np.all(extra_power > -1e-6)
    assert np.trapezoid(extra_power, s1_run.t) > 0


def test_friction_scales_with_the_ball_radius(overlay, s1_run, reference_run):
    cfg = load_config([scenario_config("S1").sources[-1], overlay({"effects": {"friction": {"ball_radius_m": 0.002}}})])
    double = simulate(cfg)
    e1 = s1_run.tau - reference_run.tau
    e2 = double.tau - reference_run.tau
    # proportional to r_ball, up to the feedback of friction on the joint forces: friction torques on
    # the platform are carried by differential forces in the rod pairs (lever: the 0.106 m spacing),
    # which change |F| by about 0.1 % per mm of ball radius
    np.testing.assert_allclose(e2, 2 * e1, rtol=1e-2, atol=1e-3)
    assert np.abs(e2 - 2 * e1).max() < 0.01 * np.abs(e1).max()


def test_zero_friction_is_the_ideal_model(overlay, reference_run):
    cfg = load_config([overlay({"effects": {"friction": {"mu_static": 0.0, "mu_dynamic": 0.0}}})])
    np.testing.assert_allclose(simulate(cfg).tau, reference_run.tau, atol=1e-9)


def test_payload_mass_error_work_equals_potential_energy(overlay, reference_run):
    dm = 1.0
    run = simulate(load_config([overlay({"effects": {"payload_mass": {"mass_error_kg": dm}}})]))
    e = run.tau - reference_run.tau
    work = np.trapezoid(np.einsum("ij,ij->i", e, run.dq), run.t)
    dz = run.p[-1, 2] - run.p[0, 2]   # rest to rest: the extra work is the extra mass's potential energy
    assert work == pytest.approx(dm * 9.81 * dz, rel=1e-3)


def test_motor_friction_adds_its_torque(overlay, reference_run):
    b, tc, v_eps = 0.8, 2.0, 0.05
    run = simulate(load_config([overlay({"effects": {
        "motor_viscous_friction": {"viscous_N_m_s": b},
        "motor_coulomb_friction": {"coulomb_N_m": tc, "regularisation_velocity_rad_s": v_eps}}})]))
    expected = b * run.dq + tc * np.tanh(run.dq / v_eps)
    np.testing.assert_allclose(run.tau - reference_run.tau, expected, atol=1e-6)


def test_divergence_is_a_clear_error(overlay):
    cfg = load_config([overlay({"plugins": [str(DATA / "exploding_effect.py")],
                                "effects": {"exploding_test_effect": {"t_explode_s": 0.05}}})])
    with pytest.raises(SimulationError, match=r"t = 0\.05\d* s.*diverged"):
        simulate(cfg)


def test_failed_run_leaves_no_bag(tmp_path, overlay, capsys):
    scenario = overlay({"scenario": {"name": "boom", "description": "diverges"},
                        "plugins": [str(DATA / "exploding_effect.py")],
                        "effects": {"exploding_test_effect": {"t_explode_s": 0.05}}})
    assert main(["run", str(scenario), "--out", str(tmp_path / "out"), "--quiet"]) == 1
    assert "diverged" in capsys.readouterr().err
    assert not (tmp_path / "out" / "bags" / "boom").exists()
    assert not (tmp_path / "out" / "summary.json").exists()
