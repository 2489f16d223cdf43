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
