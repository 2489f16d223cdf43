"""Compile the compiled analysis's kernels (plant/compiled.py) once, so that no run pays for it.

numba compiles them on first use (about a minute) and caches them beside the module; a process then loads
them in about half a second. ``make venv`` runs this after an install, ``make test`` for the source tree:

    python -m delta_twin.study.compile_kernels
"""
from __future__ import annotations

import time

import numpy as np

from delta_twin.core.trajectory import QuinticTrajectory
from delta_twin.io.config import load_config
from delta_twin.plant.loop import Plant


def warm_up() -> float:
    """A 1 ms run of the built-in robot with preloaded clearance on the compiled analysis; its wall time [s]
    (compiling the kernels, or loading them from numba's cache)."""
    cfg = load_config().with_effects({"clearance": {"preload_N": 1000.0}}).with_simulation(analysis="compiled")
    start = QuinticTrajectory.from_config(cfg)
    t0 = time.perf_counter()
    Plant.from_config(cfg).run(QuinticTrajectory(start.q0, np.zeros(3), 1e-3))
    return time.perf_counter() - t0


def main() -> int:
    print(f"delta_twin: the compiled analysis's kernels are ready ({warm_up():.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
