import numpy as np
import pytest

from delta_twin.core.trajectory import JointCommand, QuinticTrajectory


def test_reference_peaks_match_closed_form_and_paper(reference_cfg):
    tr = QuinticTrajectory.from_config(reference_cfg)
    cmd = tr.sample(20000)
    vel = np.degrees(np.abs(cmd.dq).max(axis=0))
    acc = np.degrees(np.abs(cmd.ddq).max(axis=0))
    # joint A: the paper's 656 deg/s and 10103 deg/s^2 are exactly the quintic's 1.875 dq/T and 5.7735 dq/T^2
    assert vel[0] == pytest.approx(656.25, abs=1e-6)
    assert acc[0] == pytest.approx(10103.6, abs=0.1)
    peaks = tr.peaks()
    np.testing.assert_allclose(vel, np.degrees(peaks["velocity"]), rtol=1e-9)
    np.testing.assert_allclose(acc, np.degrees(peaks["acceleration"]), rtol=1e-6)
    i_acc = np.argmax(np.abs(cmd.ddq[:, 0]))
    assert cmd.t[i_acc] == pytest.approx(0.2113 * 0.2, abs=1e-4)


def test_rest_to_rest_and_displacements(reference_cfg):
    tr = QuinticTrajectory.from_config(reference_cfg)
    q0, dq0, ddq0 = tr.evaluate(0.0)
    q1, dq1, ddq1 = tr.evaluate(0.2)
    np.testing.assert_allclose(np.degrees(q1 - q0), [70, 41, -36], atol=1e-12)
    for v in (dq0, ddq0, dq1, ddq1):
        np.testing.assert_allclose(v, 0.0, atol=1e-9)
    # held outside [0, T]
    q_after, dq_after, _ = tr.evaluate(0.3)
    np.testing.assert_allclose(q_after, q1)
    np.testing.assert_allclose(dq_after, 0.0)


def test_derivatives_are_consistent():
    tr = QuinticTrajectory(np.zeros(3), np.radians([70, 41, -36]), 0.2)
    t = np.linspace(0.01, 0.19, 7)
    h = 1e-6
    q_p, dq_p, _ = tr.evaluate(t + h)
    q_m, dq_m, _ = tr.evaluate(t - h)
    _, dq, ddq = tr.evaluate(t)
    np.testing.assert_allclose((q_p - q_m) / (2 * h), dq, rtol=1e-6)
    np.testing.assert_allclose((dq_p - dq_m) / (2 * h), ddq, rtol=1e-5, atol=1e-6)


def test_joint_command_rejects_bad_shapes():
    t = np.linspace(0, 1, 5)
    with pytest.raises(ValueError, match="q must have shape"):
        JointCommand(t, np.zeros((5, 2)), np.zeros((5, 3)), np.zeros((5, 3)))
    with pytest.raises(ValueError, match="strictly increasing"):
        JointCommand(t[::-1], np.zeros((5, 3)), np.zeros((5, 3)), np.zeros((5, 3)))
