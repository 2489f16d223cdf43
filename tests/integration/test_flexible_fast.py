"""The linearised flexible-rod plant (delta_twin/plant/flexible.py) against the full model (Plant).

Issue 8's tolerances against today's plant (the reference solution): torque maxima within 0.5 %,
r_P within 1 um, v_P and a_P maxima within 0.5 %; plus the step/node refinement of the fast path,
its linearisation against finite differences of the full model's residual, and the assumption's
checks (warning or fallback where it fails).
"""
import warnings

import numpy as np
import pinocchio as pin
import pytest

from delta_twin.core.errors import SimulationError
from delta_twin.core.trajectory import QuinticTrajectory
from delta_twin.plant import flexible
from delta_twin.plant.flexible import FlexiblePlant, flexible_path_applies
from delta_twin.plant.loop import Plant
from delta_twin.study.scenarios import scenario_config

#: issue 8's accuracy targets
TORQUE_MAX_REL = 0.005
RP_M = 1e-6
MOTION_MAX_REL = 0.005


def _maxima_rel(fast, ref, channel):
    x, y = np.abs(fast.channel(channel)).max(), np.abs(ref.channel(channel)).max()
    return abs(x - y) / y


@pytest.fixture(scope="module")
def runs():
    """(fast, reference) results of S2 and S4 on the paper's motion at their configured 10 kHz output."""
    out = {}
    for name in ("S2", "S4"):
        cfg = scenario_config(name)
        command = QuinticTrajectory.from_config(cfg)
        with warnings.catch_warnings():
            warnings.simplefilter("error")          # the assumption holds on the paper's motion: no warning
            fast = FlexiblePlant.from_config(cfg, fallback=False).run(command)
        out[name] = (fast, Plant.from_config(cfg.with_simulation(analysis="dynamic")).run(command))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name", ["S2", "S4"])
def test_fast_path_matches_the_full_model(runs, name):
    fast, ref = runs[name]
    np.testing.assert_array_equal(fast.t, ref.t)
    for channel in ("TA", "TB", "TC"):
        assert _maxima_rel(fast, ref, channel) < TORQUE_MAX_REL, channel
    assert np.max(np.linalg.norm(fast.p - ref.p, axis=1)) < RP_M
    for channel in ("v_P", "a_P"):
        assert _maxima_rel(fast, ref, channel) < MOTION_MAX_REL, channel
    # the elastic correction is what brings r_P within 1 um: the rigid robot's P is off by > 10 um
    rigid = Plant.from_config(scenario_config("reference")).run(QuinticTrajectory.from_config(scenario_config("S2")))
    assert np.max(np.linalg.norm(rigid.p - ref.p, axis=1)) > 10 * RP_M
    # joint forces (friction's input in S4) within 1 % of their peak
    jf, jr = fast.info["joint_forces_N"], ref.info["joint_forces_N"]
    assert np.max(np.abs(jf - jr)) < 0.01 * np.max(np.abs(jr))
    assert set(fast.info) >= {"energy_J", "joint_forces_N", "effects", "n_steps", "n_evaluations", "assumption",
                              "wall_time_s", "max_closure_error_m"}
    assert "linearised" in fast.info["assumption"]
    assert fast.info["effects"].keys() == ref.info["effects"].keys()


def test_refinement_converges():
    """Halving the node spacing and quartering the step, twice: the changes shrink, and the first is well
    within the tolerances (it is the fast path's own discretisation error)."""
    cfg = scenario_config("S2").with_simulation(output_rate_hz=2000.0)
    command = QuinticTrajectory.from_config(cfg)
    runs = []
    for level in range(3):
        runs.append(FlexiblePlant.from_config(cfg.with_simulation(max_step_s=cfg.simulation.max_step_s / 4**level),
                                              fallback=False, node_spacing_s=flexible.NODE_SPACING_S / 2**level
                                              ).run(command))
    assert runs[2].info["flexible"]["step_s"] < runs[1].info["flexible"]["step_s"] < runs[0].info["flexible"]["step_s"]
    dp = [np.max(np.linalg.norm(a.p - b.p, axis=1)) for a, b in zip(runs, runs[1:])]
    dtau = [np.max(np.abs(a.tau - b.tau)) for a, b in zip(runs, runs[1:])]
    assert dp[0] < 0.5 * RP_M
    assert dp[1] < 0.5 * dp[0] and dtau[1] < 0.5 * dtau[0]
    peak = np.abs(runs[2].tau).max()
    assert dtau[0] < 0.25 * TORQUE_MAX_REL * peak
    elastic = np.abs(runs[2].tau - _rigid_tau(cfg, command)).max()
    assert elastic > 10 * dtau[0]                       # the change is not all there is


def _rigid_tau(cfg, command):
    return Plant.from_config(scenario_config("reference").with_simulation(output_rate_hz=cfg.simulation.output_rate_hz)
                             ).run(command).tau


def test_linearisation_matches_finite_differences_of_the_full_residual():
    """K T b at a node equals the derivative of RNEA(q) - sum J_ball(q)^T lambda (world-fixed loop forces)."""
    cfg = scenario_config("S2")
    plant = FlexiblePlant.from_config(cfg)
    command = QuinticTrajectory.from_config(cfg)
    qm, dqm, ddqm = command.evaluate(np.array([0.06]))
    kin = flexible._Kinematics(plant.dm.kin)
    p = kin.motion(qm, dqm, ddqm)[0][0]
    q = plant._rigid_q(qm[0], p - kin.tool)
    row = plant._node(q, dqm[0], ddqm[0])
    m = plant.model
    data = m.createData()
    w = plant._weights(dqm, ddqm)[0]
    lam = (w @ row["lam_parts"]).reshape(-1, 3)
    T = row["T"]

    def residual(qq):
        tau = pin.rnea(m, data, qq, row["v_r"], row["a_r"]).copy()
        pin.computeJointJacobians(m, data, qq)
        pin.updateFramePlacements(m, data)
        for i, c in enumerate(plant.dm.closures):
            tau -= pin.getFrameJacobian(m, data, c.ball_frame, pin.LOCAL_WORLD_ALIGNED)[:3].T @ lam[i]
        return tau

    b = np.random.default_rng(0).normal(size=T.shape[1]) * 1e-3
    eps = 1e-6
    fd = (residual(q + eps * T @ b) - residual(q - eps * T @ b)) / (2 * eps)
    # the node's K on the rods' columns, applied to T b (same construction as _solve's rod_apply)
    nc = len(plant.rod_coords[0])
    ours = np.zeros(m.nv)
    for i, coords in enumerate(plant.rod_coords):
        cols = slice(i * plant.nb_rod, (i + 1) * plant.nb_rod)
        ours += row["KqR"][:, i * nc:(i + 1) * nc] @ (T[coords][:, cols] @ b[cols])
    assert np.max(np.abs(ours - fd)) < 1e-4 * np.max(np.abs(fd))


def test_ball_jacobian_derivatives_equal_central_differences():
    """The balls' Jacobian derivatives along their rods' coordinates (the geometric stiffness of the loop forces)
    in closed form (flexible._point_jacobian_derivatives) against central differences of Pinocchio's Jacobian,
    at a bent, moving pose: the closed form's rule for universal joints (their two axes in series) holds."""
    cfg = scenario_config("S2")
    plant = FlexiblePlant.from_config(cfg)
    m, data = plant.model, plant.model.createData()
    q = plant.dm.q_start + np.random.default_rng(3).normal(size=m.nq) * 0.05
    pin.computeJointJacobians(m, data, q)
    pin.updateFramePlacements(m, data)
    balls = [b for b, _s in plant._closure_frames]
    J = np.array([pin.getFrameJacobian(m, data, b, pin.LOCAL_WORLD_ALIGNED) for b in balls])
    ours = flexible._point_jacobian_derivatives(J[:, :3], J[:, 3:], plant._rod_chain, plant._rod_coords_arr)
    eps = 1e-6
    for i, coords in enumerate(plant.rod_coords):
        for c_, c in enumerate(coords):
            def jac(qq):
                pin.computeJointJacobians(m, data, qq)
                return pin.getFrameJacobian(m, data, balls[i], pin.LOCAL_WORLD_ALIGNED)[:3].copy()
            dq = np.zeros(m.nq)
            dq[c] = eps
            fd = (jac(q + dq) - jac(q - dq)) / (2 * eps)
            assert np.max(np.abs(ours[i, :, :, c_] - fd)) < 1e-7 * max(1.0, np.max(np.abs(fd))), (i, c)


def test_pinocchio_rnea_derivatives_disagree_for_universal_joints():
    """Why the fast path takes finite differences: pin 4.1's RNEA derivatives differ from them on a chain
    of universal joints (the rods' joints). If this starts to fail, Pinocchio's derivatives can be used."""
    m = pin.Model()
    j = m.addJoint(0, pin.JointModelRX(), pin.SE3.Identity(), "a")
    m.appendBodyToJoint(j, pin.Inertia.FromCylinder(1.0, 0.01, 0.3), pin.SE3.Identity())
    for k in range(2):
        j = m.addJoint(j, pin.JointModelUniversal(np.array([0, 1.0, 0]), np.array([0, 0, 1.0])),
                       pin.SE3(np.eye(3), np.array([0.3, 0.1, 0.05])), f"u{k}")
        m.appendBodyToJoint(j, pin.Inertia.FromCylinder(1.0, 0.01, 0.3), pin.SE3(np.eye(3), np.array([0.15, 0, 0])))
    d = m.createData()
    rng = np.random.default_rng(1)
    q, v, a = rng.normal(size=m.nq) * 0.3, rng.normal(size=m.nv), rng.normal(size=m.nv)
    _, dtau_dv, _ = [x.copy() for x in pin.computeRNEADerivatives(m, d, q, v, a)]
    fd = np.array([(pin.rnea(m, d, q, v + 1e-6 * e, a) - pin.rnea(m, d, q, v - 1e-6 * e, a)) / 2e-6
                   for e in np.eye(m.nv)]).T
    assert np.max(np.abs(dtau_dv - fd)) > 1e-3 * np.max(np.abs(fd))


def test_assumption_checks_warn_and_fall_back(monkeypatch):
    cfg = scenario_config("S2").with_simulation(output_rate_hz=1000.0)
    command = QuinticTrajectory(np.radians(cfg.trajectory.start_deg), np.radians(cfg.trajectory.displacement_deg), 0.02)
    monkeypatch.setattr(flexible, "MAX_BENDING_RAD", 1e-6)      # any bending now breaks the assumption
    with pytest.warns(RuntimeWarning, match="assumption fails.*results kept"):
        kept = FlexiblePlant.from_config(cfg, fallback=False).run(command)
    assert kept.info["flexible"]["problems"]
    with pytest.warns(RuntimeWarning, match="falling back to the full model"):
        full = Plant.from_config(cfg).run(command)              # analysis auto: linearised, then the fallback
    assert full.info["method"] == cfg.simulation.method           # Plant's result
    assert full.info["assumption"].startswith("full model (fallback)")


def test_where_the_path_applies():
    assert flexible_path_applies(scenario_config("S2")) == (True, "")
    assert flexible_path_applies(scenario_config("S4"))[0]
    ok, why = flexible_path_applies(scenario_config("reference"))
    assert not ok and "no flexibility" in why
    ok, why = flexible_path_applies(scenario_config("S6"))
    assert not ok and "clearance" in why
    with pytest.raises(SimulationError, match="does not apply"):
        FlexiblePlant.from_config(scenario_config("S1"))


def test_chord_shortening_form_matches_the_chain():
    """dL = -1/2 b^T Q b of one rod against the rod chain's own geometry in Pinocchio."""
    plant = FlexiblePlant.from_config(scenario_config("S2"))
    m, dm = plant.model, plant.dm
    d = m.createData()
    rod, closure = plant.rods[0], dm.closures[0]

    def chord(q):
        pin.framesForwardKinematics(m, d, q)
        return np.linalg.norm(d.oMf[closure.ball_frame].translation - d.oMi[rod.joint_ids[0]].translation)

    q0 = np.zeros(m.nq)
    b = np.random.default_rng(3).normal(size=plant.nb_rod) * 2e-3
    q = q0.copy()
    q[plant.bv[:plant.nb_rod]] = b
    exact = chord(q) - chord(q0)
    assert exact < 0
    assert -0.5 * b @ plant.Q @ b == pytest.approx(exact, rel=1e-3)


@pytest.mark.parametrize("name", ["S2", "S4"])
def test_stream_in_chunks_matches_the_whole_run_and_starts_early(name):
    """``stream`` steps the same system as ``run`` in chunks (each from the state the one before ended in):
    it agrees with the whole run far inside issue 8's tolerances (torques within 1 % of the rods' own
    torque deviation, r_P within 0.05 um, joint forces within 1e-3 of their peak), and its first sample
    comes before the nodes past the first chunk are built (the plant node publishes it then)."""
    cfg = scenario_config(name).with_simulation(output_rate_hz=1000.0)
    command = QuinticTrajectory.from_config(cfg)
    whole = FlexiblePlant.from_config(cfg, fallback=False).run(command)
    rigid = Plant.from_config(cfg.without_effects()).run(command)
    built = []
    rows = []
    stream = FlexiblePlant.from_config(cfg, fallback=False).stream(command, progress=lambda t, _end: built.append(t))
    for t, row in stream:
        if not rows:
            first_built = max(built)
        rows.append((t, row))
    np.testing.assert_array_equal([t for t, _ in rows], whole.t)
    tau = np.array([r["tau"] for _, r in rows])
    elastic = np.max(np.abs(whole.tau - rigid.tau))          # the effects' torque deviation [N m]
    assert elastic > 1.0
    assert np.max(np.abs(tau - whole.tau)) <= 0.01 * elastic
    assert np.max(np.abs(np.array([r["p"] for _, r in rows]) - whole.p)) <= 5e-8
    jf = np.array([r["joint_forces"] for _, r in rows])
    assert np.max(np.abs(jf - whole.info["joint_forces_N"])) <= 1e-3 * np.max(np.abs(whole.info["joint_forces_N"]))
    energy = whole.info["energy_J"]                             # within 1e-3 of its change over the motion
    assert np.max(np.abs(np.array([r["energy"] for _, r in rows]) - energy)) <= 1e-3 * np.ptp(energy)
    # the first sample after the nodes of the first chunk and its margin only (0.04 s of the 0.2 s motion)
    span = whole.t[-1] - whole.t[0]
    node = flexible.NODE_SPACING_S
    assert first_built <= whole.t[0] + (flexible.STREAM_FIRST_CHUNKS[0] + flexible.STREAM_MARGIN_NODES) * node + 1e-9
    assert first_built < whole.t[0] + 0.5 * span
    assert max(built) >= whole.t[-1] - 1e-9                  # ... and every node by the end
