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
def test_preloaded_clearance_compiled_equals_the_reference_path(at_2k):
    cfg = at_2k("S3_preload")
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


@pytest.mark.slow
def test_rattling_clearance_compiled_keeps_the_reference_statistics():
    """S3 as the study runs it (compiled, its scenario's rtol 1e-5, its 10 kHz output) against the reference
    solution (the reference path at robot.yaml's 1e-7). At the scenario's own output rate: the impacts last
    about 0.1 ms, so a 2 kHz sampling of their spikes adds a sampling spread of its own to the torque RMS
    (measured: 7-10 % between these two runs at 2 kHz, 2.6-3.3 % at 10 kHz)."""
    cfg = scenario_config("S3")
    reference = simulate(scenario_config("reference"))
    fast = simulate(cfg)
    slow = simulate(cfg.with_simulation(analysis="dynamic", rtol=1e-7, atol=1e-9))
    assert fast.info["analysis"] == "compiled" and fast.info["rtol"] == 1e-5
    assert fast.info["n_evaluations"] < 0.5 * slow.info["n_evaluations"]
    offset = lambda run: np.linalg.norm(run.p - reference.p, axis=1).mean()      # noqa: E731
    assert offset(fast) == pytest.approx(offset(slow), rel=0.05)
    rms = lambda run: np.sqrt(((run.tau - reference.tau) ** 2).mean(axis=0))      # noqa: E731
    np.testing.assert_allclose(rms(fast), rms(slow), rtol=0.10)
    # before the first impacts the two are the same solution (to the looser tolerance)
    early = fast.t < 0.005
    assert np.abs(fast.p[early] - slow.p[early]).max() < 1e-7


@pytest.mark.slow
def test_the_impacts_statistics_at_the_scenario_tolerance_are_those_at_the_tight_one(at_2k, reference_2k):
    """Each run is one realisation of the impacts (a 1 % change of rtol gives another): the mean r_P offset and
    torque-deviation RMS of a few realisations at S3's rtol 1e-5 lie within the spread of those at 1e-7."""
    def stats(rtol, atol):
        runs = [simulate(at_2k("S3", rtol=rtol * (1 + 0.01 * k), atol=atol)) for k in range(3)]
        off = [np.linalg.norm(r.p - reference_2k.p, axis=1).mean() for r in runs]
        rms = [np.sqrt(((r.tau - reference_2k.tau) ** 2).mean(axis=0)) for r in runs]
        return np.mean(off), np.std(off), np.mean(rms, axis=0), np.std(rms, axis=0)

    off_l, _, rms_l, sd_l = stats(1e-5, 1e-7)
    off_t, _, rms_t, sd_t = stats(1e-7, 1e-9)
    assert off_l == pytest.approx(off_t, rel=0.02)
    # within three standard deviations of the tight runs' spread (and 10 % at most, issue 8's bound)
    assert np.all(np.abs(rms_l - rms_t) <= np.minimum(3 * np.maximum(sd_t, sd_l) + 0.01 * rms_t, 0.10 * rms_t))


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
