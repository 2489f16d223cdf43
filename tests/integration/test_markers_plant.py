"""The robot drawn from the plant's own bodies: flexible rods (S2) bent, in a run's bag.

The integrated plant keeps its ball and socket centres and a flexible rod's element joints with each
output (``info['balls_m']``, ``'sockets_m'``, ``'rod_nodes_m'``), the linearised path at the samples a
bag draws (``info['bodies_drawn']``, from q_rigid + T b); write_run_bag draws them: rod ends on the ball
centres the plant computed, P the plant's P, to 1e-9 m, and the rods drawn through their element joints
(more than two points each), bent as the full model bends them.
"""
from __future__ import annotations

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from delta_twin.core.contract import ROBOT_MARKERS
from delta_twin.core.trajectory import QuinticTrajectory
from delta_twin.io.config import load_config
from delta_twin.io.records import marker_indices, write_run_bag
from delta_twin.plant.loop import Plant

TOL_M = 1e-9


@pytest.fixture(scope="module")
def dynamic_s2():
    cfg = load_config(["config/scenarios/S2.yaml"]).with_simulation(analysis="dynamic")
    command = QuinticTrajectory.from_config(cfg).sample(1000.0)
    return cfg, command, Plant.from_config(cfg).run(command)


def _bag_markers(bag):
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == ROBOT_MARKERS]
        return [reader.deserialize(raw, c.msgtype) for c, _t, raw in reader.messages(connections=conns)]


def _deflection(nodes):
    """Each rod joint's offset [m] from its rod's chord (..., n, 3)."""
    a, b = nodes[..., :1, :], nodes[..., -1:, :]
    u = (b - a) / np.linalg.norm(b - a, axis=-1, keepdims=True)
    r = nodes - a
    return r - np.sum(r * u, axis=-1, keepdims=True) * u


def test_linearised_rods_drawn_bent_as_the_full_model_bends_them(tmp_path, dynamic_s2):
    cfg, command, full = dynamic_s2
    fast = Plant.from_config(cfg.with_simulation(analysis="auto")).run(command)
    assert fast.info["method"] == "linearised-flexible"
    drawn = fast.info["bodies_drawn"]
    np.testing.assert_array_equal(drawn["index"], marker_indices(fast.t))
    bent_full = _deflection(full.info["rod_nodes_m"][drawn["index"]])
    bent_fast = _deflection(drawn["rod_nodes_m"])
    assert np.max(np.abs(bent_full)) > 1e-3                    # the rods bend by about 1.6 mm
    assert np.max(np.abs(bent_fast - bent_full)) <= 0.05 * np.max(np.abs(bent_full))
    arrays = _bag_markers(write_run_bag(tmp_path / "s2_fast", fast, command, robot=cfg.robot))
    assert len(arrays) == len(drawn["index"])
    for j, (i, arr) in enumerate(zip(drawn["index"], arrays)):
        by = {(m.ns, m.id): np.array([[p.x, p.y, p.z] for p in m.points]) for m in arr.markers}
        tool = next(m for m in arr.markers if m.ns == "twin/tool").pose.position
        np.testing.assert_allclose([tool.x, tool.y, tool.z], fast.p[i], rtol=0, atol=TOL_M)
        balls = by[("twin/balls", 0)]
        np.testing.assert_allclose(balls, drawn["balls_m"][j], rtol=0, atol=TOL_M)
        for r in range(6):
            rod = by[("twin/rods", r)]
            assert len(rod) == drawn["rod_nodes_m"].shape[2] > 2
            np.testing.assert_allclose(rod[0], balls[2 * r], rtol=0, atol=TOL_M)
            np.testing.assert_allclose(rod[-1], balls[2 * r + 1], rtol=0, atol=TOL_M)


def test_flexible_rods_drawn_from_the_plant(tmp_path, dynamic_s2):
    cfg, command, result = dynamic_s2
    assert result.info["rod_nodes_m"].shape[:2] == (len(result.t), 6)
    bag = write_run_bag(tmp_path / "s2", result, command, robot=cfg.robot)
    drawn = marker_indices(result.t)
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == ROBOT_MARKERS]
        arrays = [reader.deserialize(raw, c.msgtype) for c, _t, raw in reader.messages(connections=conns)]
    assert len(arrays) == len(drawn)
    for i, arr in zip(drawn, arrays):
        by = {(m.ns, m.id): np.array([[p.x, p.y, p.z] for p in m.points]) for m in arr.markers}
        tool = next(m for m in arr.markers if m.ns == "twin/tool").pose.position
        np.testing.assert_allclose([tool.x, tool.y, tool.z], result.p[i], rtol=0, atol=TOL_M)
        balls = by[("twin/balls", 0)]
        np.testing.assert_allclose(balls, result.info["balls_m"][i], rtol=0, atol=TOL_M)
        for r in range(6):
            rod = by[("twin/rods", r)]
            assert len(rod) == result.info["rod_nodes_m"].shape[2] > 2
            np.testing.assert_allclose(rod[0], balls[2 * r], rtol=0, atol=TOL_M)
            np.testing.assert_allclose(rod[-1], balls[2 * r + 1], rtol=0, atol=TOL_M)


def test_streamed_rows_drawn_bent_as_the_run_draws_them(dynamic_s2):
    """The plant node draws each streamed row through Plant.drawn_bodies: the run's bent rods, to 0.5 % of
    the rods' largest deflection (the stream's chunks agree with the whole run to ~0.1 % of the bending)."""
    cfg, command, _full = dynamic_s2
    cfg = cfg.with_simulation(analysis="auto")
    fast = Plant.from_config(cfg).run(command)
    drawn = fast.info["bodies_drawn"]
    plant = Plant.from_config(cfg)
    rows = list(plant.stream(command))
    tol = 5e-3 * np.max(np.abs(_deflection(drawn["rod_nodes_m"])))
    for j, i in enumerate(drawn["index"]):
        bodies = plant.drawn_bodies(rows[i][1])
        np.testing.assert_allclose(bodies["rod_nodes"], drawn["rod_nodes_m"][j], rtol=0, atol=tol)
        np.testing.assert_allclose(bodies["balls"], drawn["balls_m"][j], rtol=0, atol=1e-9)
