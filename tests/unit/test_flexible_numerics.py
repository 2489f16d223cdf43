"""The linearised flexible path's numerical building blocks against the libraries they stand in for.

``_NodeSpline`` is scipy's not-a-knot CubicSpline written as a cached linear map of the values (a spline is
linear in them): equal to scipy's, value and first two derivatives, on evenly spaced nodes of any count,
offset and spacing, and on uneven nodes (scipy itself there)."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import CubicSpline

from delta_twin.plant.flexible import _NodeSpline


@settings(max_examples=40, deadline=None)
@given(n=st.integers(4, 30), start=st.floats(-5.0, 5.0), spacing=st.floats(1e-3, 0.1),
       uneven=st.booleans(), seed=st.integers(0, 2**16))
def test_node_spline_equals_scipys_cubic_spline(n, start, spacing, uneven, seed):
    rng = np.random.default_rng(seed)
    nodes = start + spacing * np.arange(n)
    if uneven:
        nodes = nodes + spacing * rng.uniform(-0.3, 0.3, n) * (np.arange(n) > 0)
        nodes.sort()
    y = rng.normal(size=(n, 3, 2)) * 10.0 ** rng.integers(-3, 4)
    t = np.sort(rng.uniform(nodes[0], nodes[-1], 25))
    t = np.concatenate([t, nodes])
    t.sort()
    ours, theirs = _NodeSpline(nodes, y), CubicSpline(nodes, y, axis=0)
    for nu in (0, 1, 2):
        scale = np.max(np.abs(theirs(t, nu))) + 1e-300
        assert np.max(np.abs(ours(t, nu) - theirs(t, nu))) <= 1e-9 * scale, nu


def test_node_spline_reuses_its_basis_and_tells_spacings_apart():
    y = np.arange(8.0) ** 3
    a = _NodeSpline(np.linspace(0.0, 0.07, 8), y)
    b = _NodeSpline(np.linspace(1.0, 1.14, 8), y)           # another spacing: another basis
    assert np.allclose(a(np.array([0.035]), 1), CubicSpline(np.linspace(0.0, 0.07, 8), y)(0.035, 1))
    assert np.allclose(b(np.array([1.07]), 1), CubicSpline(np.linspace(1.0, 1.14, 8), y)(1.07, 1))
