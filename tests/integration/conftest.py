"""Fixtures of the tests on the independent engine (test_independent_engine*.py)."""
import pytest


@pytest.fixture(scope="module")
def cfg():
    """The robot and settings as config/ states them (no overlay)."""
    from delta_twin.io.config import load_config

    return load_config([])


@pytest.fixture(scope="module")
def engine(cfg):
    """Exudyn runs (tests/engines/exudyn_delta.py), made once per effects and motion in a test module."""
    from engines.exudyn_delta import Motion, build_and_run    # tests/ is on the path of the modules that ask

    runs = {}

    def get(effects, motion=None):
        motion = Motion() if motion is None else motion
        key = (effects, motion)
        if key not in runs:
            runs[key] = build_and_run(cfg.robot, motion, effects)
        return runs[key]
    return get
