"""The robot drawn from the plant's own bodies: flexible rods (S2) bent, in a run's bag.

The plant keeps its ball and socket centres and a flexible rod's element joints with each
output (``info['balls_m']``, ``'sockets_m'``, ``'rod_nodes_m'``); write_run_bag draws them: rod
ends on the ball centres the plant computed, P the plant's P, to 1e-9 m, and the rods drawn
through their element joints (more than two points each).
"""
from __future__ import annotations

import numpy as np
from rosbags.highlevel import AnyReader

from delta_twin.core.contract import ROBOT_MARKERS
from delta_twin.core.trajectory import QuinticTrajectory
from delta_twin.io.config import load_config
from delta_twin.io.records import marker_indices, write_run_bag
from delta_twin.plant.loop import Plant

TOL_M = 1e-9


def test_flexible_rods_drawn_from_the_plant(tmp_path):
    # the integrated plant gives its rods' element joints (the linearised path does not yet: its
    # rods are drawn straight, from the closed form)
    cfg = load_config(["config/scenarios/S2.yaml"]).with_simulation(analysis="dynamic")
    command = QuinticTrajectory.from_config(cfg).sample(1000.0)
    result = Plant.from_config(cfg).run(command)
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
