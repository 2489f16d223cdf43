"""The ideal plant on the paper's reference motion: kinematics, torques, energy, convergence."""
import numpy as np
import pinocchio as pin
import pytest

from delta_twin.io.config import load_config
from delta_twin.core.kinematics import DeltaKinematics
from delta_twin.effects.base import ModelSpec
from delta_twin.plant.model import DeltaModel
from delta_twin.core.trajectory import QuinticTrajectory
from delta_twin.plant.loop import Plant, energy_balance_rel_error, simulate
from delta_twin.study.summary import reference_summary


def test_mass_matrix_is_consistent_with_rnea(reference_cfg):
    """Guards the joint ordering: Pinocchio's CRBA needs subtrees on contiguous velocity indices."""
    dm = DeltaModel(ModelSpec(reference_cfg.robot))
    m, d = dm.model, dm.model.createData()
    rng = np.random.default_rng(3)
    q = rng.normal(size=m.nq) * 0.3
    M = pin.crba(m, d, q).copy()
    M = np.triu(M) + np.triu(M, 1).T
    g = pin.rnea(m, d, q, np.zeros(m.nv), np.zeros(m.nv)).copy()
    M_rnea = np.column_stack([pin.rnea(m, d, q, np.zeros(m.nv), e) - g for e in np.eye(m.nv)])
    np.testing.assert_allclose(M, M_rnea, atol=1e-10)
    assert dm.total_mass_kg == pytest.approx(3 * 1.58 + 6 * 2.677 + 2.0 + 5.0)


def test_end_effector_motion_matches_closed_form(reference_dynamic_run, reference_cfg):
    """The integrated plant (Pinocchio's tree, loops closed by constraints) against the closed form (on
    which the kinematic analysis is built: checking that one here would check the closed form against itself)."""
    run = reference_dynamic_run
    kin = DeltaKinematics(reference_cfg.robot)
    P, V, A = kin.motion(run.q, run.dq, run.ddq)
    np.testing.assert_allclose(run.p, P, atol=1e-8)
    np.testing.assert_allclose(run.v, V, atol=1e-5)
    np.testing.assert_allclose(run.a, A, atol=1e-2)


def test_reference_figures_beside_the_paper(reference_run, reference_cfg):
    s = reference_summary(reference_run)
    # l0 read as R - r, P at the platform centre (paper-facts): 8.33 m/s at 0.099 s, 128.5 m/s^2
    assert s["v_P_max"] == pytest.approx(8.33, abs=0.01)
    assert s["t_v_P_max"] == pytest.approx(0.099, abs=0.001)
    assert s["a_P_max"] == pytest.approx(128.5, abs=0.2)
    assert s["t_a_P_peaks"][0] == pytest.approx(0.047, abs=0.001)
    assert s["t_a_P_peaks"][1] == pytest.approx(0.157, abs=0.001)
    assert s["r_P_initial"] == pytest.approx(0.912, abs=0.001)
    assert s["r_P_final"] == pytest.approx(1.109, abs=0.001)
    tau = s["torque_max"]
    # T_A the largest (paper); an independent rigid inverse-dynamics check with the 2.677 kg rods of the
    # paper's Fig. 9 gives about 980, 430, 810 N m (the paper: "of the order of 10^3 N m (< 750 N m)")
    assert tau["TA"] > tau["TC"] > tau["TB"]
    assert tau["TA"] == pytest.approx(980, rel=0.03)
    assert tau["TB"] == pytest.approx(430, rel=0.03)
    assert tau["TC"] == pytest.approx(810, rel=0.03)


def test_table2_rod_mass_variant(overlay):
    """With Table 2's 0.34 kg rods the same check gives about 560, 240, 490 N m, under the paper's 750."""
    from delta_twin.io.config import config_dir

    run = simulate(load_config([config_dir() / "variants" / "table2_rods.yaml",
                                overlay({"simulation": {"output_rate_hz": 1000.0}})]))
    peaks = np.abs(run.tau).max(axis=0)
    np.testing.assert_allclose(peaks, [560, 240, 490], rtol=0.03)
    assert peaks.max() < 750


def test_static_holding_torque(reference_run, reference_cfg):
    """At rest at q = 0 gravity pulls every crank down (positive q): the motors hold with negative torque."""
    assert np.all(reference_run.tau[0] < 0)
    robot = reference_cfg.robot
    # vertical balance at rest: three equal torques, each holding its crank and a third of the rest
    # through the rod's force at the tip (rod force along the rod: its vertical part carries the load)
    assert reference_run.tau[0] == pytest.approx(np.full(3, reference_run.tau[0][0]), abs=1e-6)
    assert abs(reference_run.tau[0][0]) > robot.gravity_m_s2 * robot.crank_mass_kg * robot.crank_length_m / 2


def test_energy_balance_of_the_ideal_model(reference_run, reference_dynamic_run):
    """Integral of sum T_k dq_k/dt equals the change of kinetic plus potential energy (within 1e-6), in
    both analyses: the kinematic one (exact at every stamp) and the integrated one."""
    assert reference_run.info["analysis"] == "kinematic"
    assert energy_balance_rel_error(reference_run) < 1e-6
    assert energy_balance_rel_error(reference_dynamic_run) < 1e-6
    assert reference_dynamic_run.info["max_closure_error_m"] < 1e-7


def test_step_refinement_converges(reference_cfg, overlay):
    """The dynamic analysis (the reference solution) converges as its tolerances tighten."""
    fixed = {"output_rate_hz": 1000.0, "analysis": "dynamic"}
    tight = load_config([overlay({"simulation": {"rtol": 1e-9, "atol": 1e-11, **fixed}})])
    loose = load_config([overlay({"simulation": {"rtol": 1e-6, "atol": 1e-8, **fixed}})])
    a, b = simulate(tight), simulate(loose)
    rel = np.abs(a.tau - b.tau).max() / np.abs(a.tau).max()
    assert rel < 1e-4


def test_run_starts_where_a_sampled_command_starts(reference_cfg):
    """A command that starts away from the config's start pose, and moving: the plant assembles there."""
    from delta_twin.core.kinematics import DeltaKinematics
    from delta_twin.core.trajectory import JointCommand, QuinticTrajectory

    tr = QuinticTrajectory.from_config(reference_cfg)
    full = tr.sample(2000)
    part = slice(100, None)                  # from t = 0.05 s: the robot is already at speed
    cmd = JointCommand(full.t[part], full.q[part], full.dq[part], full.ddq[part])
    run = simulate(reference_cfg, cmd)
    kin = DeltaKinematics(reference_cfg.robot)
    P, V, _ = kin.motion(run.q, run.dq, run.ddq)
    np.testing.assert_allclose(run.p, P, atol=1e-8)
    np.testing.assert_allclose(run.v, V, atol=1e-5)


def test_a_path_out_of_the_workspace_is_refused_before_simulating(overlay):
    """170 degrees on motor A takes arm B through its serial singularity at t = 0.1225 s (the plant would crawl)."""
    from delta_twin.core.errors import KinematicsError

    cfg = load_config([overlay({"trajectory": {"displacement_deg": [170.0, 41.0, -36.0]}})])
    plant = Plant.from_config(cfg)
    with pytest.raises(KinematicsError, match=r"leaves the reachable workspace at t = 0\.12\d\d s: arm B"):
        plant.run(QuinticTrajectory.from_config(cfg))
    assert plant.n_evaluations == 0                      # refused before any integration


def test_a_crawling_integrator_is_stopped_with_where_and_why(overlay):
    """The evaluation budget (deterministic, not wall clock) names the scenario and the sim time reached."""
    from delta_twin.core.errors import SimulationError

    cfg = load_config([overlay({"simulation": {"evaluation_budget_per_s": 1000.0, "analysis": "dynamic"}})])
    with pytest.raises(SimulationError, match=r"reference: the integrator is crawling: \d+ evaluations by t = 0\.\d+ s"):
        simulate(cfg)


def test_the_plant_streams_its_outputs_as_it_integrates(reference_cfg, reference_dynamic_run):
    """Plant.stream gives each output once the integrator has passed it; run() is the same stream, collected."""
    reference_run = reference_dynamic_run
    plant = Plant.from_config(reference_cfg.with_simulation(analysis="dynamic"))
    stream = plant.stream(QuinticTrajectory.from_config(reference_cfg))
    t0, first = next(stream)
    assert t0 == 0.0 and plant.n_evaluations < 20          # after the first step, not after the whole run
    samples = [(t0, first)] + list(stream)
    streamed = plant.result(samples)
    np.testing.assert_array_equal(streamed.t, reference_run.t)
    np.testing.assert_allclose(streamed.tau, reference_run.tau, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(streamed.p, reference_run.p, rtol=0, atol=1e-15)
    assert plant.last_stream_info["n_steps"] == reference_run.info["n_steps"]
