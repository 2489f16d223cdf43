"""The compiled dynamic analysis (plant/compiled.py) against the reference path (Pinocchio, plant/loop.py).

One evaluation of the equations of motion, at states Hypothesis draws anywhere near the start pose (balls
in and out of contact, rods bent, the platform off its place), must give the reference path's state
derivative and outputs: the kernel recomputes Pinocchio's mass matrix and bias forces with its own
recursive algorithms over the same model, so they agree to rounding, not to a tolerance of the method.
Whole runs, integrated by each, are compared in tests/integration/test_compiled_runs.py.
"""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from delta_twin.core.trajectory import QuinticTrajectory, SampledCommand
from delta_twin.plant.compiled import CompiledModel, _command_polynomial, _evaluate, _ltdl_solve_in_place
from delta_twin.plant.loop import Plant
from delta_twin.study.scenarios import scenario_config

#: clearance alone, preloaded; with friction (its torque rides on the contact forces); with elastic rods and
#: friction (a deeper tree, springs on coordinates); ADAMS' contact law
SCENARIOS = ("S3_preload", "S5", "S7", "S3_adams")


def _plant(name, analysis):
    if name == "S3_adams":
        cfg = scenario_config("S3").with_effects({"clearance": {"contact_law": "adams_impact"}})
    else:
        cfg = scenario_config(name)
    return Plant.from_config(cfg.with_simulation(analysis=analysis))


@pytest.fixture(scope="module")
def pairs():
    """(compiled, reference) plants and the command, per scenario."""
    out = {}
    for name in SCENARIOS:
        compiled, reference = _plant(name, "compiled"), _plant(name, "dynamic")
        cfg = scenario_config("S3")
        out[name] = (compiled, reference, QuinticTrajectory.from_config(cfg))
    return out


def test_auto_takes_the_compiled_analysis_for_clearance_and_dynamic_forces_the_reference():
    assert Plant.from_config(scenario_config("S3_preload")).analysis == "compiled"
    assert Plant.from_config(scenario_config("S7")).analysis == "compiled"
    assert Plant.from_config(scenario_config("S3").with_simulation(analysis="dynamic")).analysis == "dynamic"
    # the kernel integrates with RK45 only: another method is the reference path's
    assert Plant.from_config(scenario_config("S3").with_simulation(method="DOP853")).analysis == "dynamic"


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), which=st.sampled_from(SCENARIOS), t=st.floats(-0.01, 0.21))
def test_one_evaluation_equals_the_reference_path(pairs, seed, which, t):
    compiled, reference, command = pairs[which]
    rng = np.random.default_rng(seed)
    y0 = reference.start_state(command, 0.0)
    nu = len(y0) // 2
    # positions within 0.1 mm of the start (balls across their gaps or pressed into the wall), rates to 0.05 m/s
    y = y0 + np.concatenate([rng.normal(0.0, 5e-5, nu), rng.normal(0.0, 5e-2, nu)])
    dy_ref, out_ref = reference.evaluate(t, y, command)
    dy, out = compiled.compiled.evaluate(t, y, command)
    assert np.abs(dy - dy_ref).max() <= 1e-9 * np.abs(dy_ref).max()
    # the torques and accelerations are sums of terms far larger than themselves where the drawn state presses
    # a ball deep into its wall (contact forces of tens of kN): rounding there is ~1e-9 of the largest
    # (a torque is the difference of the contact forces' moments on the crank: scaled by them)
    lever_m = reference.robot.crank_length_m
    scales = {"tau": max(np.abs(out_ref["tau"]).max(), np.abs(out_ref["joint_forces"]).max() * lever_m),
              "a": np.abs(out_ref["a"]).max(), "joint_forces": np.abs(out_ref["joint_forces"]).max()}
    for key, scale in scales.items():
        assert np.abs(out[key] - out_ref[key]).max() <= 1e-8 * max(scale, 1e-9), key
    for key in ("p", "v", "balls", "sockets", "q", "dq", "ddq") + (("rod_nodes",) if "rod_nodes" in out_ref else ()):
        assert np.abs(out[key] - out_ref[key]).max() <= 1e-12 * max(1.0, np.abs(out_ref[key]).max()), key
    assert out["energy"] == pytest.approx(out_ref["energy"], rel=1e-12, abs=1e-9)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 30))
def test_the_tree_factorisation_solves_like_a_dense_solver(seed, n):
    """LTDL along a random tree: H = L^T D L with H's sparsity that of the tree (Featherstone 6.3)."""
    rng = np.random.default_rng(seed)
    lam = np.array([-1] + [int(rng.integers(-1, i)) for i in range(1, n)], dtype=np.int64)
    # H = J^T J with J's column j nonzero on j's subtree only: the sparsity of a tree's mass matrix
    J = np.zeros((n, n))
    for i in range(n):
        j = i
        while j >= 0:
            J[i, j] = rng.normal()
            j = lam[j]
    H = J.T @ J + n * np.eye(n)
    b = rng.normal(size=n)
    x, ok = _ltdl_solve_in_place(H.copy(), b.copy(), lam)
    assert ok
    np.testing.assert_allclose(x, np.linalg.solve(H, b), rtol=1e-10, atol=1e-12)


def test_the_kernel_unpacks_the_model_in_its_fields_order():
    """The kernel takes the model as a tuple (CompiledModel.as_tuple, the dataclass's field order) and names its
    parts by unpacking it: a field added, removed or moved in one and not the other is caught here, not by a
    run that reads the wrong array."""
    import inspect
    import re
    from dataclasses import fields

    source = inspect.getsource(_evaluate.py_func)
    unpacked = re.search(r"\(([^()]*)\) = tree", source).group(1)
    assert [name.strip() for name in unpacked.split(",")] == [f.name for f in fields(CompiledModel)]


@settings(max_examples=30, deadline=None)
@given(t=st.floats(-0.05, 0.25))
def test_the_command_polynomials_are_the_commands(t):
    from delta_twin.plant.compiled import _command

    cfg = scenario_config("S3")
    quintic = QuinticTrajectory.from_config(cfg)
    sampled = SampledCommand(quintic.sample(200.0))
    for command in (quintic, sampled):
        ctrl, knots = _command_polynomial(command)
        got = _command(t, ctrl, knots)
        want = command.evaluate(t)
        for g, w in zip(got, want):
            np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(w).max()))
