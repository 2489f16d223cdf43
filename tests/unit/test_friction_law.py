"""The spherical-joint friction law (effects/friction.py) and how the kinematic analysis calls it: the
torque is |F| times a factor of the motion alone, computed once per solve (RigidMotion.extras)."""
import numpy as np
import pytest

from delta_twin.effects.base import RigidMotion, build_effects


@pytest.fixture(scope="module")
def friction(reference_cfg):
    return build_effects(reference_cfg.with_effects({"friction": {"ball_radius_m": 0.004}}))[0]


def _law(friction, w, force):
    """mu(|w|) |F| r tanh(|w| / w_eps) against w, written out sample by sample (the module docstring's law)."""
    p = friction.params
    out = np.zeros_like(w)
    for idx in np.ndindex(w.shape[:-1]):
        speed = np.linalg.norm(w[idx])
        if speed == 0.0:
            continue
        mu = p["mu_dynamic"] + (p["mu_static"] - p["mu_dynamic"]) * np.exp(-(speed / p["stribeck_velocity_rad_s"]) ** 2)
        smooth_sign = np.tanh(speed / p["regularisation_velocity_rad_s"])
        out[idx] = -mu * np.linalg.norm(force[idx]) * p["ball_radius_m"] * smooth_sign * w[idx] / speed
    return out


def test_torque_is_the_law_for_one_state_and_for_many_samples(friction):
    rng = np.random.default_rng(5)
    w, force = rng.normal(0.0, 0.2, (7, 12, 3)), rng.normal(0.0, 500.0, (7, 12, 3))
    w[3, 4] = 0.0                                              # at rest: no torque (and no division by zero)
    expected = _law(friction, w, force)
    np.testing.assert_allclose(friction.torque(w, force), expected, rtol=1e-13, atol=1e-16)
    np.testing.assert_allclose(friction.torque(w[2], force[2]), expected[2], rtol=1e-13, atol=1e-16)
    assert np.all(friction.torque(w, force)[3, 4] == 0.0)
    # on a view of component-first memory (as the kinematic analysis lays out its arrays): the same
    w_view = np.ascontiguousarray(w.transpose(2, 1, 0)).transpose(2, 1, 0)
    f_view = np.ascontiguousarray(force.transpose(2, 1, 0)).transpose(2, 1, 0)
    np.testing.assert_allclose(friction.torque(w_view, f_view), expected, rtol=1e-13, atol=1e-16)


def test_rigid_loads_compute_the_motion_factor_once_per_solve(friction, monkeypatch):
    rng = np.random.default_rng(6)
    n = 5
    w = rng.normal(0.0, 0.2, (n, 12, 3))
    calls = []
    original = type(friction).torque_per_newton
    monkeypatch.setattr(type(friction), "torque_per_newton", lambda self, v: calls.append(1) or original(self, v))
    extras = {}
    zeros = np.zeros((n, 3))
    for _ in range(3):                                         # the passes of one solve: the same motion and extras
        force = rng.normal(0.0, 500.0, (n, 12, 3))
        loads = friction.rigid_loads(RigidMotion(np.arange(n) * 1e-3, zeros, zeros, zeros, w, force, extras))
        np.testing.assert_allclose(loads.joint_torques, _law(friction, w, force), rtol=1e-13, atol=1e-16)
    assert len(calls) == 1
    friction.rigid_loads(RigidMotion(np.arange(n) * 1e-3, zeros, zeros, zeros, w, force, {}))   # a new solve
    assert len(calls) == 2
