"""Whole clearance runs: the compiled analysis (plant/compiled.py) against the reference path it replaces.

Issue 8's accuracy terms: for a smooth model (the balls held on their walls by the preload) torque maxima
within 0.5 %, r_P within 1 um, v_P and a_P maxima within 0.5 %; for the impacting runs (chaotic: the impacts
move with rounding, so the two paths part after the first ones) the r_P offset within 5 % and the torque
RMS within 10 %. Both integrate with scipy's RK45 and the same tolerances; outputs at 2 kHz here.
"""
import numpy as np
import pytest

from delta_twin.core.trajectory import QuinticTrajectory
from delta_twin.plant.loop import Plant, simulate
from delta_twin.study.scenarios import scenario_config


def _peak(x):
    return np.abs(x).max(axis=0)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["S3_preload", "S5_preload", "S6_preload", "S7_preload"])
def test_preloaded_clearance_compiled_equals_the_reference_path(at_2k, name):
    """Every preloaded scenario: clearance alone, with friction (S5), with flexible rods (S6), all three (S7).
    Measured (2 kHz): torque maxima within 1.6e-6, P within 1.5e-11 m, a_P maxima within 2.6e-5 (S5), and
    to 1e-10 / 1e-9 with the rods; the reference runs take 12-30 s each."""
    cfg = at_2k(name)
    fast = simulate(cfg)
    slow = simulate(cfg.with_simulation(analysis="dynamic"))
    assert fast.info["analysis"] == "compiled" and slow.info["analysis"] == "dynamic"
    # the same steps up to rounding: the same integrator on the same equations
    assert abs(fast.info["n_steps"] - slow.info["n_steps"]) <= 0.01 * slow.info["n_steps"]
    assert np.all(np.abs(_peak(fast.tau) / _peak(slow.tau) - 1.0) < 1e-4)          # 0.5 % asked
    assert np.abs(fast.p - slow.p).max() < 1e-9                                     # 1 um asked
    for ch in ("v", "a"):
        assert np.all(np.abs(_peak(getattr(fast, ch)) / _peak(getattr(slow, ch)) - 1.0) < 1e-3), ch
    assert np.abs(fast.info["joint_forces_N"] - slow.info["joint_forces_N"]).max() < 1.0      # N, of ~1 kN
    np.testing.assert_allclose(fast.info["energy_J"], slow.info["energy_J"], rtol=0, atol=1e-6)


def _impact_statistics(cfg, realisations, reference):
    """Mean r_P offset [m] and mean torque-deviation RMS [N m] (3,) from ``reference`` over ``realisations`` runs
    of ``cfg``, each at its rtol changed by 1 % more (one realisation of the impacts each), and the RMS's spread
    (standard deviation of one realisation); the runs last."""
    rtol = cfg.simulation.rtol
    runs = [simulate(cfg.with_simulation(rtol=rtol * (1 + 0.01 * k))) for k in range(realisations)]
    analyses = {r.info["analysis"] for r in runs}
    assert len(analyses) == 1, analyses
    off = [np.linalg.norm(r.p - reference.p, axis=1).mean() for r in runs]
    rms = np.array([np.sqrt(((r.tau - reference.tau) ** 2).mean(axis=0)) for r in runs])
    return float(np.mean(off)), rms.mean(axis=0), rms.std(axis=0), runs


#: realisations of the impacts a statistic is averaged over: one realisation's torque-deviation RMS spreads by
#: 3-5 % (sd; S3, S5 at 10 kHz, 8 realisations), so one run against one run can differ by 10 % by chance. That
#: happened: both the runs of one CPU (AMD EPYC, 2026-12-21) gave S3's compiled run 11 % below the reference
#: path's, where another CPU's rounding gave 3 %: numba and BLAS round differently per CPU, so each machine sees
#: its own realisations. Means over these many keep a 10 % bound at more than 3 standard deviations
FAST_REALISATIONS = 8
REFERENCE_REALISATIONS = 3


@pytest.mark.slow
def test_rattling_clearance_compiled_keeps_the_reference_statistics():
    """S3 as the study runs it (compiled, its scenario's rtol 1e-5, its 10 kHz output) against the reference
    solution (the reference path at robot.yaml's 1e-7), each averaged over realisations of the impacts. At the
    scenario's own output rate: the impacts last about 0.1 ms, so a 2 kHz sampling of their spikes adds a
    spread of its own to the torque RMS. Measured (8 compiled, 10 kHz): the means 1.2-1.7 % apart."""
    cfg = scenario_config("S3")
    reference = simulate(scenario_config("reference"))
    off_fast, rms_fast, _, (fast, *_) = _impact_statistics(cfg, FAST_REALISATIONS, reference)
    off_slow, rms_slow, _, (slow, *_) = _impact_statistics(
        cfg.with_simulation(analysis="dynamic", rtol=1e-7, atol=1e-9), REFERENCE_REALISATIONS, reference)
    assert fast.info["analysis"] == "compiled" and fast.info["rtol"] == 1e-5 and slow.info["analysis"] == "dynamic"
    assert fast.info["n_evaluations"] < 0.5 * slow.info["n_evaluations"]
    # before the first impacts the two are the same solution (to the looser tolerance)
    early = fast.t < 0.005
    assert np.abs(fast.p[early] - slow.p[early]).max() < 1e-7
    print(f"S3: r_P offset {1e6 * off_fast:.2f} / {1e6 * off_slow:.2f} um, torque RMS {rms_fast.round(1)} / "
          f"{rms_slow.round(1)} N m (compiled / reference path)")
    assert off_fast == pytest.approx(off_slow, rel=0.05)
    np.testing.assert_allclose(rms_fast, rms_slow, rtol=0.10)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["S5", "S6", "S7"])
def test_rattling_combined_scenarios_compiled_keep_the_reference_statistics(name):
    """S5 (with friction), S6 (with flexible rods), S7 (all three) as the study runs them (their scenario's rtol
    1e-5, 10 kHz): the compiled analysis against the reference path at the same settings, the mean r_P offset
    within 5 % and the mean torque-deviation RMS within 10 %. Measured: S5's realisations spread by 3-5 %
    (friction makes its impacts the most irregular), S6's and S7's by 0.1-0.4 % (the rods' ringing dominates the
    deviation), one run of each path within 0.5 % there. The reference runs take ~25 s each."""
    reference = simulate(scenario_config("reference"))
    cfg = scenario_config(name)
    few = name != "S5"
    off_fast, rms_fast, _, (fast, *_) = _impact_statistics(cfg, 1 if few else FAST_REALISATIONS, reference)
    off_slow, rms_slow, _, (slow, *_) = _impact_statistics(cfg.with_simulation(analysis="dynamic"),
                                                          1 if few else REFERENCE_REALISATIONS, reference)
    assert fast.info["analysis"] == "compiled" and slow.info["analysis"] == "dynamic"
    print(f"{name}: r_P offset {1e6 * off_fast:.2f} / {1e6 * off_slow:.2f} um, torque RMS {rms_fast.round(1)} / "
          f"{rms_slow.round(1)} N m (compiled / reference path)")
    assert off_fast == pytest.approx(off_slow, rel=0.05)
    np.testing.assert_allclose(rms_fast, rms_slow, rtol=0.10)


@pytest.mark.slow
def test_the_impacts_statistics_at_the_scenario_tolerance_are_those_at_the_tight_one():
    """Each run is one realisation of the impacts (a 1 % change of rtol gives another): the mean r_P offset and
    torque-deviation RMS over realisations at S3's rtol 1e-5 are those at 1e-7 (both compiled, 10 kHz).
    Measured: offsets 0.1 % apart, RMS 1.2-1.7 % (issue 8's bound for the impacting runs: 10 %)."""
    reference = simulate(scenario_config("reference"))
    cfg = scenario_config("S3")
    off_l, rms_l, sd_l, _ = _impact_statistics(cfg, FAST_REALISATIONS, reference)
    off_t, rms_t, sd_t, _ = _impact_statistics(cfg.with_simulation(rtol=1e-7, atol=1e-9), FAST_REALISATIONS, reference)
    print(f"S3 at rtol 1e-5 / 1e-7: r_P offset {1e6 * off_l:.2f} / {1e6 * off_t:.2f} um, torque RMS {rms_l.round(1)} "
          f"/ {rms_t.round(1)} N m (sd of one realisation {sd_l.round(1)} / {sd_t.round(1)})")
    assert off_l == pytest.approx(off_t, rel=0.02)
    np.testing.assert_allclose(rms_l, rms_t, rtol=0.10)


def test_the_compiled_run_streams_its_rows_before_the_end(at_2k):
    """The plant publishes as it computes: the first batch of rows comes after a few milliseconds of motion,
    and the streamed rows are the batch run's."""
    cfg = at_2k("S3_preload", rtol=1e-3, atol=1e-6)
    plant = Plant.from_config(cfg)
    command = QuinticTrajectory.from_config(cfg)
    batches = plant.stream_batches(command)
    first = next(batches)
    assert 0 < len(first) <= 32 and first[-1][0] < 0.02
    rows = first + [row for batch in batches for row in batch]
    batch_run = Plant.from_config(cfg).run(command)
    np.testing.assert_array_equal(np.array([r["tau"] for _, r in rows]), batch_run.tau)
    assert len(rows) == len(batch_run.t)


def test_a_command_the_kernel_cannot_evaluate_runs_on_the_reference_path(at_2k):
    """A motor command of another kind (here: held still) is stepped by the reference path, not refused."""
    from delta_twin.plant.loop import _Hold

    cfg = at_2k("S3_preload", rtol=1e-3, atol=1e-6)
    plant = Plant.from_config(cfg)
    q0 = QuinticTrajectory.from_config(cfg).evaluate(0.0)[0]
    hold = _Hold(q0)
    hold.t0, hold.t1 = 0.0, 0.002
    run = plant.run(hold)
    assert plant.analysis == "compiled" and run.info["analysis"] == "dynamic" and run.info["n_evaluations"] > 0
    assert np.all(np.isfinite(run.tau))


def test_a_crawling_compiled_run_is_stopped_with_where_and_why(at_2k):
    """The evaluation budget holds in the kernel as in the reference path (a stiff contact at a loose tolerance
    would otherwise take hours): the run stops with the evaluations done, where, and the setting to change."""
    from delta_twin.core.errors import SimulationError

    cfg = at_2k("S3", evaluation_budget_per_s=20000.0)
    with pytest.raises(SimulationError, match=r"S3: the integrator is crawling: \d+ evaluations by t = 0\.\d+ s.*"
                                              r"simulation.evaluation_budget_per_s"):
        simulate(cfg)
