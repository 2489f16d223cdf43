"""The kinematic analysis (plant/kinematic.py: rigid robot, ideal joints, no integration) against the
dynamic analysis (Pinocchio, loops closed by constraints, integrated: the reference solution) on
every model it solves, with issue 8's tolerances: torque maxima within 0.5 %, r_P within 1 um, v_P
and a_P maxima within 0.5 %; and, stricter, the effects' own torque deviations."""
import dataclasses

import numpy as np
import pytest

from delta_twin.core.errors import ConfigError, SimulationError
from delta_twin.core.trajectory import QuinticTrajectory
from delta_twin.plant.loop import Plant, simulate
from delta_twin.study.scenarios import scenario_config

#: the rigid-joint models: each effect that takes part in the kinematic analysis, alone and together
RIGID_MODELS = {
    "reference": {},
    "S1": {"friction": {}},
    "payload": {"payload_mass": {"mass_error_kg": 0.8}},
    "motor_viscous": {"motor_viscous_friction": {"viscous_N_m_s": 2.0}},
    "motor_coulomb": {"motor_coulomb_friction": {"coulomb_N_m": 3.0}},
    "all": {"friction": {"ball_radius_m": 0.004}, "payload_mass": {"mass_error_kg": -0.5},
            "motor_viscous_friction": {"viscous_N_m_s": 1.0}, "encoder_offset": {"offset_a_rad": 0.002}},
}


def _pair(effects: dict, rate_hz: float = 2000.0, robot_changes: dict | None = None):
    cfg = scenario_config("reference").with_effects(effects).with_simulation(output_rate_hz=rate_hz)
    if robot_changes:
        cfg = dataclasses.replace(cfg, robot=dataclasses.replace(cfg.robot, **robot_changes))
    kinematic = simulate(cfg.with_simulation(analysis="kinematic"))
    dynamic = simulate(cfg.with_simulation(analysis="dynamic"))
    return kinematic, dynamic


@pytest.fixture(scope="module")
def ideal_pair():
    return _pair({})


@pytest.mark.parametrize("name", sorted(RIGID_MODELS))
def test_kinematic_analysis_matches_the_integrated_plant(name, ideal_pair):
    kinematic, dynamic = _pair(RIGID_MODELS[name])
    assert kinematic.info["analysis"] == "kinematic" and dynamic.info["analysis"] == "dynamic"
    np.testing.assert_array_equal(kinematic.t, dynamic.t)
    peaks_k, peaks_d = np.abs(kinematic.tau).max(axis=0), np.abs(dynamic.tau).max(axis=0)
    np.testing.assert_allclose(peaks_k, peaks_d, rtol=5e-3)
    assert np.abs(kinematic.p - dynamic.p).max() < 1e-6
    for ch in ("v_P", "a_P"):
        assert kinematic.channel(ch).max() == pytest.approx(dynamic.channel(ch).max(), rel=5e-3)
    # stricter than the issue asks: sample by sample, and the effect's own deviation from the ideal robot
    assert np.abs(kinematic.tau - dynamic.tau).max() < 1e-5 * np.abs(dynamic.tau).max()
    dev_k = kinematic.tau - ideal_pair[0].tau
    dev_d = dynamic.tau - ideal_pair[1].tau
    if np.abs(dev_d).max() > 0:
        assert np.abs(dev_k - dev_d).max() < 1e-2 * np.abs(dev_d).max()
    # the joint forces (what friction scales with) agree too
    forces_k, forces_d = kinematic.info["joint_forces_N"], dynamic.info["joint_forces_N"]
    assert np.abs(forces_k - forces_d).max() < 1e-5 * np.abs(forces_d).max()


def test_rotor_inertia_is_carried_by_both_analyses():
    """A rotor inertia of 0.01 kg m^2 adds I q'' (about 1.8 N m at the 176 rad/s^2 peak) in both."""
    kinematic, dynamic = _pair({}, 1000.0, {"rotor_inertia_kg_m2": 0.01})
    base_k, _ = _pair({}, 1000.0)
    added = kinematic.tau - base_k.tau
    np.testing.assert_allclose(added, 0.01 * kinematic.ddq, atol=1e-9)
    assert np.abs(kinematic.tau - dynamic.tau).max() < 1e-3


def test_auto_picks_the_kinematic_analysis_where_it_applies():
    for scenario, expected in (("reference", "kinematic"), ("S1", "kinematic"), ("S2", "linearised"),
                               ("S3", "compiled"), ("S4", "linearised"), ("S6", "compiled")):
        assert Plant.from_config(scenario_config(scenario)).analysis == expected, scenario


def test_forcing_the_kinematic_analysis_on_a_model_it_cannot_solve_says_why():
    with pytest.raises(SimulationError, match="S3: simulation.analysis 'kinematic' cannot solve this plant: clearance"):
        Plant.from_config(scenario_config("S3").with_simulation(analysis="kinematic"))
    with pytest.raises(SimulationError, match="elastic rods"):
        Plant.from_config(scenario_config("S2").with_simulation(analysis="kinematic"))


def test_an_unknown_analysis_is_a_config_error(overlay):
    from delta_twin.io.config import load_config

    with pytest.raises(ConfigError, match="simulation.analysis: .static. is not one of auto, kinematic, linearised, compiled, dynamic"):
        load_config([overlay({"simulation": {"analysis": "static"}})])


def test_an_effect_without_rigid_loads_makes_the_plant_integrate():
    """A user's effect that only implements generalized_force still works: the plant integrates it."""
    from delta_twin.effects.base import Effect

    class Push(Effect):
        name = "test_push"

        def generalized_force(self, state):
            return np.zeros(len(state.v))

    cfg = scenario_config("reference").with_simulation(output_rate_hz=500.0)
    plant = Plant(cfg.robot, [Push()], cfg.simulation, "push")
    assert plant.analysis == "dynamic" and "test_push" in plant.kinematic_obstacle()


def test_kinematic_stream_equals_the_batch_run(reference_cfg, reference_run):
    """The streamed kinematic analysis gives the first sample before solving the rest, and the same run."""
    plant = Plant.from_config(reference_cfg)
    stream = plant.stream(QuinticTrajectory.from_config(reference_cfg))
    t0, first = next(stream)
    assert t0 == 0.0 and plant.n_evaluations < len(reference_run.t)     # one chunk solved, not the run
    streamed = plant.result([(t0, first)] + list(stream))
    np.testing.assert_array_equal(streamed.t, reference_run.t)
    np.testing.assert_allclose(streamed.tau, reference_run.tau, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(streamed.info["joint_forces_N"], reference_run.info["joint_forces_N"], atol=1e-9)


def test_a_sampled_command_is_solved_like_the_quintic(reference_cfg, reference_run):
    """A JointCommand (piecewise quintic through its samples) gives the same outputs at its own stamps."""
    command = QuinticTrajectory.from_config(reference_cfg).sample(reference_cfg.simulation.output_rate_hz)
    run = simulate(reference_cfg, command)
    np.testing.assert_allclose(run.tau, reference_run.tau, rtol=0, atol=1e-6 * np.abs(reference_run.tau).max())
