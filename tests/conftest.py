"""Shared fixtures. DDS stays on loopback in every test process (set before any rclpy.init)."""
import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("FASTDDS_DEFAULT_PROFILES_FILE", str(ROOT / "config" / "fastdds_localhost.xml"))
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def reference_cfg():
    from delta_twin.io.config import load_config

    return load_config([ROOT / "config" / "scenarios" / "reference.yaml"])


@pytest.fixture(scope="session")
def reference_run(reference_cfg):
    from delta_twin.plant.loop import simulate

    return simulate(reference_cfg)


@pytest.fixture(scope="session")
def reference_dynamic_run(reference_cfg):
    """The reference solution: the ideal robot integrated (simulation.analysis: dynamic)."""
    from delta_twin.plant.loop import simulate

    return simulate(reference_cfg.with_simulation(analysis="dynamic"))


@pytest.fixture
def overlay(tmp_path):
    """Write a dict as a YAML overlay file and return its path."""
    import yaml

    counter = {"n": 0}

    def make(data: dict) -> Path:
        counter["n"] += 1
        path = tmp_path / f"overlay_{counter['n']}.yaml"
        path.write_text(yaml.safe_dump(data))
        return path

    return make


# the node tests' harness (rclpy Context, executor thread) and its fixture `harness_factory`
pytest_plugins = ["ros_harness"]


#: [s] the test files that take longest, measured (make test on 2 workers, 2026-12-21; the clearance files since
#: the compiled analysis, on 2 workers beside each other): they go first, so that `make test`'s workers (pytest-xdist,
#: one file per worker, the next file to whichever is nearly done) start the long files while the short ones fill in
LONG_FILES_S = {
    "test_independent_engine_beams.py": 2520,
    "test_independent_engine.py": 400,
    "test_independent_engine_clearance.py": 260,
    "test_diagnose.py": 180,
    "test_compiled_runs.py": 250,
}


def pytest_collection_modifyitems(config, items):
    """The longest files first (LONG_FILES_S), each file's tests in their own order, the rest as collected."""
    items.sort(key=lambda item: -LONG_FILES_S.get(item.path.name, 0))
