import numpy as np
import pytest

from delta_twin.core.errors import KinematicsError
from delta_twin.core.kinematics import DeltaKinematics


@pytest.fixture(scope="module")
def kin(reference_cfg):
    return DeltaKinematics(reference_cfg.robot)


def test_start_pose_is_below_the_base_on_the_axis(kin):
    # horizontal cranks: every sphere centre at l0 + l1 from the axis in the base plane, so
    # P = (0, 0, -sqrt(L^2 - (l0 + l1)^2)): 0.9125 m for the paper's l0, l1, L
    p = kin.forward(np.zeros(3))
    np.testing.assert_allclose(p, [0, 0, -np.sqrt(kin.L**2 - (kin.l0 + kin.l1) ** 2)], atol=1e-12)
    assert np.linalg.norm(p) == pytest.approx(0.9125, abs=1e-4)


@pytest.mark.parametrize("q_deg", [[0, 0, 0], [70, 41, -36], [20, -10, 35], [-15, 30, 5]])
def test_inverse_undoes_forward(kin, q_deg):
    q = np.radians(q_deg)
    np.testing.assert_allclose(kin.inverse(kin.forward(q)), q, atol=1e-10)


def test_velocity_and_acceleration_against_finite_differences(kin):
    q = np.radians([20, 10, -5])
    dq = np.radians([300, -100, 200])
    ddq = np.radians([5000, 2000, -3000])
    h = 1e-6
    p = lambda s: kin.forward(q + dq * s + 0.5 * ddq * s * s)
    v_fd = (p(h) - p(-h)) / (2 * h)
    a_fd = (p(h) - 2 * p(0) + p(-h)) / h**2
    np.testing.assert_allclose(kin.velocity(q, dq), v_fd, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(kin.acceleration(q, dq, ddq), a_fd, rtol=1e-3, atol=1e-3)


def test_unreachable_pose_is_a_clear_error(kin):
    with pytest.raises(KinematicsError, match="out of reach of arm"):
        kin.inverse([0.0, 0.0, -3.0])
    with pytest.raises(KinematicsError, match="out of reach"):
        kin.inverse([2.0, 0.0, -0.5])


def test_vectorised_motion_matches_the_one_sample_formulas(kin):
    """forward_many and motion (the plant's kinematic analysis, component by component) against forward
    (lstsq), velocity and acceleration (linalg.solve) one sample at a time."""
    rng = np.random.default_rng(8)
    q = rng.uniform(-0.4, 1.0, (40, 3))
    dq, ddq = rng.normal(0.0, 5.0, (40, 3)), rng.normal(0.0, 200.0, (40, 3))
    P, V, A = kin.motion(q, dq, ddq)
    np.testing.assert_allclose(kin.forward_many(q), P, rtol=0, atol=1e-15)
    for i in range(len(q)):
        np.testing.assert_allclose(P[i], kin.forward(q[i]), rtol=0, atol=1e-12)
        np.testing.assert_allclose(V[i], kin.velocity(q[i], dq[i]), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(A[i], kin.acceleration(q[i], dq[i], ddq[i]), rtol=1e-10, atol=1e-9)


def test_vectorised_forward_marks_or_refuses_a_sample_without_assembly(kin):
    q = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 3.0], [0.2, 0.1, 0.0]])
    p = kin.forward_many(q, strict=False)
    assert np.all(np.isfinite(p[[0, 2]])) and np.all(np.isnan(p[1]))
    with pytest.raises(KinematicsError, match=r"angles \[0\.0, 0\.0, 171\.887\] deg leave the rods unable to meet"):
        kin.forward_many(q)
