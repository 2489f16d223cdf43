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
