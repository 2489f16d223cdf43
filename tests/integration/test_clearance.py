"""Clearance in the 12 spherical joints: contact law, start offset, impacts, preload, S7 convergence.

These runs integrate stiff steel contact (steps of a few microseconds), by the compiled analysis
(plant/compiled.py): 1-4 s each (tens of seconds on the reference path). Outputs are sampled at 2 kHz here
to save the output evaluations.
"""
import numpy as np
import pytest

from delta_twin.effects.clearance import SphericalJointClearance
from delta_twin.effects.base import ModelSpec
from delta_twin.plant.loop import simulate
from delta_twin.study.reproduce import deviation_series
from delta_twin.twin.compare import unloaded_fraction


def test_hertz_stiffness_of_a_10mm_steel_ball_with_0p1mm_clearance(reference_cfg):
    effect = SphericalJointClearance({**reference_cfg.effect_parameters("clearance")})
    effect.configure(ModelSpec(reference_cfg.robot))
    # modelling notes: R* about 1.01 m, K about 1.5e11 N/m^1.5
    assert effect.stiffness == pytest.approx(1.55e11, rel=0.02)
    # 1 kN compresses the contact by about 3.5 um, far less than the gap
    assert effect.static_penetration(1000.0) == pytest.approx(3.5e-6, rel=0.1)
    assert effect.contact_force(-1e-6, 1.0) == 0.0          # free flight inside the gap
    assert effect.contact_force(1e-6, -1e3) == 0.0          # never pulls


@pytest.mark.slow
def test_no_preload_balls_cross_their_gaps(at_2k, reference_2k):
    run = simulate(at_2k("S3"))
    e = deviation_series(run, reference_2k)
    # at rest each ball sits on its socket wall: two gaps in series per rod, the start offset of P
    # is about 2 c (paper: 0.2 mm; an independent engine: 0.243 mm)
    start = np.linalg.norm(run.p[0] - reference_2k.p[0])
    assert 1.5e-4 < start < 3.0e-4
    assert np.all(np.isfinite(run.tau))
    # impacts: torque spikes far above the smooth level, position error of the order of the gap
    assert np.abs(e["TA"]).max() > 100.0
    assert 5e-5 < np.abs(e["r_P"]).max() < 1e-3
    assert unloaded_fraction(run.info["joint_forces_N"]) > 0.01      # balls in flight (diagnose's verdict reads it)


@pytest.mark.slow
def test_preload_keeps_the_balls_on_their_walls(at_2k, reference_2k):
    run = simulate(at_2k("S3_preload"))
    e = deviation_series(run, reference_2k)
    start = np.linalg.norm(run.p[0] - reference_2k.p[0])
    assert start < 5e-5                       # the springs hold the balls against the inner walls
    assert np.abs(e["r_P"]).max() < 1e-3
    # no ball leaves its wall: every joint carries a contact force over the whole run
    forces = np.linalg.norm(run.info["joint_forces_N"], axis=2)
    assert forces.min() > 0.0
    assert unloaded_fraction(run.info["joint_forces_N"]) == 0.0


@pytest.mark.slow
def test_preloaded_clearance_at_its_scenario_tolerance_equals_the_tight_run(at_2k):
    """S3_preload's rtol 1e-4 (its scenario file: smooth, stability-limited) against robot.yaml's 1e-7, the
    reference solution: issue 8's tolerances for a smooth model (torque maxima 0.5 %, P 1 um, v_P and a_P
    maxima 0.5 %) hold with a margin of orders of magnitude, in fewer evaluations."""
    loose = simulate(at_2k("S3_preload"))
    tight = simulate(at_2k("S3_preload", rtol=1.0e-7, atol=1.0e-9))
    assert loose.info["rtol"] == 1.0e-4 and tight.info["rtol"] == 1.0e-7
    assert loose.info["n_evaluations"] < 0.5 * tight.info["n_evaluations"]
    peak = lambda x: np.abs(x).max(axis=0)      # noqa: E731
    assert np.all(np.abs(peak(loose.tau) / peak(tight.tau) - 1.0) < 1e-4)          # 0.5 % asked
    assert np.abs(loose.p - tight.p).max() < 1e-8                                  # 1 um asked
    for ch in ("v", "a"):
        assert np.all(np.abs(peak(getattr(loose, ch)) / peak(getattr(tight, ch)) - 1.0) < 1e-3)
    assert np.abs(loose.tau - tight.tau).max() < 0.05                              # N m, of peaks near 1000


@pytest.mark.slow
@pytest.mark.parametrize("name", ["S7_preload"])
def test_s7_maxima_converge_when_the_tolerance_is_tightened_tenfold(at_2k, reference_2k, name):
    coarse = simulate(at_2k(name, rtol=1e-5, atol=1e-8))
    fine = simulate(at_2k(name, rtol=1e-6, atol=1e-9))
    ec, ef = deviation_series(coarse, reference_2k), deviation_series(fine, reference_2k)
    for ch in ec:
        mc, mf = np.abs(ec[ch]).max(), np.abs(ef[ch]).max()
        assert mc == pytest.approx(mf, rel=0.02), ch
