"""The twin following measured angles as they arrive (twin/follow.py), without ROS."""
import numpy as np
import pytest

from delta_twin.core.errors import SimulationError
from delta_twin.core.trajectory import QuinticTrajectory
from delta_twin.plant.loop import Plant
from delta_twin.study.scenarios import scenario_config
from delta_twin.twin.follow import WINDOW_AHEAD_S, WINDOW_BEHIND_S, AngleFollower


def _follow(cfg, t, q, **kw):
    f = AngleFollower(Plant.from_config(cfg), **kw)
    rows = []
    for ti, qi in zip(t, q):
        out = f.push(ti, qi)
        # a sample is handed back once a sample the window's reach ahead later has arrived, not before
        assert all(tj <= ti - WINDOW_AHEAD_S + 1e-9 for tj, _ in out)
        rows += out
    rows += f.finish()
    return rows


def test_following_exact_angles_gives_the_plant_run():
    """Noise-free angles of the quintic: the local fits are of the command's own degree, so they give its
    rates and accelerations exactly, hence the batch run's torques at every sample, the motion's start and
    stop (one-sided windows there) included."""
    cfg = scenario_config("S1").with_simulation(output_rate_hz=1000.0)
    command = QuinticTrajectory.from_config(cfg).sample(1000.0)
    batch = Plant.from_config(cfg).run(command)
    rows = _follow(cfg, command.t, command.q)
    assert [t for t, _ in rows] == list(command.t)                      # every stamp once, in order
    tau = np.array([r["tau"] for _, r in rows])
    assert np.abs(tau - batch.tau).max() < 1e-6                          # N m (measured 2e-9), of peaks near 1000 N m
    p = np.array([r["p"] for _, r in rows])
    assert np.abs(p - batch.p).max() < 1e-10                             # m: the fitted angles are the angles


def test_a_long_recording_keeps_a_bounded_buffer():
    cfg = scenario_config("reference").with_simulation(output_rate_hz=1000.0)
    f = AngleFollower(Plant.from_config(cfg))
    q0 = np.zeros(3)
    for i in range(3000):                                                 # 3 s at rest, 1 kHz
        f.push(i * 1e-3, q0)
    assert len(f.t) <= (WINDOW_BEHIND_S + WINDOW_AHEAD_S) / 1e-3 + 2


def test_stamps_out_of_order_and_integrated_models_are_refused():
    f = AngleFollower(Plant.from_config(scenario_config("reference")))
    f.push(0.0, np.zeros(3))
    with pytest.raises(SimulationError, match="out of order"):
        f.push(0.0, np.zeros(3))
    with pytest.raises(SimulationError, match="needs the kinematic analysis"):
        AngleFollower(Plant.from_config(scenario_config("S3")))


def test_the_stacked_local_fits_are_the_fits_one_by_one():
    """local_derivatives_many (one batched QR for every sample of a solve) against local_derivatives (one
    least-squares fit per sample) on jittered stamps with noisy angles, a window at a motion's start too
    short for the full degree (fitted alone) and batches of 1 to the whole record."""
    from delta_twin.twin.follow import local_derivatives, local_derivatives_many
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.6e-3, 1.4e-3, 300))                     # jittered 1 kHz stamps [s]
    q = np.stack([np.sin(5 * t), np.cos(3 * t), t ** 2], axis=1) + rng.normal(0, 1e-5, (300, 3))
    cases = [(t, q, np.arange(0, 300)), (t, q, np.arange(0, 3)), (t, q, np.array([150])),
             (t, q, np.arange(290, 300)), (t[:4], q[:4], np.arange(4))]      # the last: 4 samples, degree 3
    for t, q, indices in cases:
        stacked = local_derivatives_many(t, q, indices, WINDOW_BEHIND_S, WINDOW_AHEAD_S)
        single = [np.array([local_derivatives(t, q, int(i), WINDOW_BEHIND_S, WINDOW_AHEAD_S)[k] for i in indices])
                  for k in range(3)]
        for k, (a, b) in enumerate(zip(stacked, single)):
            assert a.shape == (len(indices), 3)
            assert np.allclose(a, b, rtol=1e-9, atol=1e-9 * max(1.0, np.abs(b).max())), k
    assert all(x.shape == (0, 3) for x in local_derivatives_many(t, q, [], WINDOW_BEHIND_S, WINDOW_AHEAD_S))
