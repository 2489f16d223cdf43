"""The dynamic plant's fast paths against Pinocchio's own calls and against the scalar laws they vectorise.

``Plant._frame_jacobians`` picks the 24 ball and socket centres out of every frame's placement at once (not
frame by frame); the clearance's ``contact_forces`` is the vectorised ``contact_force``. Both run at every
evaluation of the equations of motion, so they must equal what they replace, in every configuration
(Hypothesis draws them)."""
import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from delta_twin.effects import effect_class
from delta_twin.effects.base import ModelSpec
from delta_twin.plant.loop import Plant
from delta_twin.study.scenarios import scenario_config


@pytest.fixture(scope="module")
def plants():
    """A plant with clearance (translations in the sockets, a free platform) and one with elastic rods and
    closed loops (more joints per rod): the two shapes of tree the dynamic analysis integrates."""
    return [Plant.from_config(scenario_config(name).with_simulation(analysis="dynamic"))
            for name in ("S3_preload", "S2")]


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), which=st.sampled_from([0, 1]))
def test_frame_positions_and_jacobians_are_pinocchio_s_for_the_same_frames(plants, seed, which):
    plant = plants[which]
    m, d = plant.dm.model, plant.dm.model.createData()
    rng = np.random.default_rng(seed)
    q = plant.dm.q_start + rng.uniform(-0.3, 0.3, m.nq)       # anywhere, loops open or closed
    pin.forwardKinematics(m, d, q)
    pin.computeJointJacobians(m, d)
    pin.updateFramePlacements(m, d)
    pos, J = plant._frame_jacobians(d)
    expected = np.array([pin.getFrameJacobian(m, d, f, pin.LOCAL_WORLD_ALIGNED) for f in plant._frames])
    assert np.abs(J - expected).max() <= 1e-12 * max(1.0, np.abs(expected).max())
    assert np.array_equal(pos, np.array([d.oMf[f].translation for f in plant._frames]))


@settings(max_examples=60, deadline=None)
@given(law=st.sampled_from(["hertz", "adams_impact"]),
       pen=st.lists(st.floats(-2e-4, 2e-4, allow_nan=False), min_size=12, max_size=12),
       rate=st.lists(st.floats(-5.0, 5.0, allow_nan=False), min_size=12, max_size=12))
def test_vectorised_contact_forces_equal_the_scalar_law(reference_cfg, law, pen, rate):
    cls = effect_class("clearance")
    effect = cls({**reference_cfg.effect_parameters("clearance"), "contact_law": law})
    effect.configure(ModelSpec(reference_cfg.robot))
    many = effect.contact_forces(np.array(pen), np.array(rate))
    one = np.array([effect.contact_force(p, r) for p, r in zip(pen, rate)])
    assert np.allclose(many, one, rtol=1e-12, atol=0.0)
    assert np.all(many >= 0.0) and np.all(many[np.array(pen) <= 0.0] == 0.0)
