"""Fixtures of the integration tests: the independent engine's runs (test_independent_engine*.py), and the
clearance runs at 2 kHz output (test_clearance.py, test_compiled_runs.py)."""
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


@pytest.fixture(scope="module")
def reference_2k(tmp_path_factory):
    """The ideal robot with its outputs at 2 kHz (what the clearance runs at 2 kHz deviate from)."""
    import yaml

    from delta_twin.io.config import load_config
    from delta_twin.plant.loop import simulate

    path = tmp_path_factory.mktemp("ref") / "o.yaml"
    path.write_text(yaml.safe_dump({"simulation": {"output_rate_hz": 2000.0}}))
    return simulate(load_config([path]))


@pytest.fixture
def at_2k(overlay):
    """A scenario's config with its outputs at 2 kHz (fewer output evaluations), and these simulation settings."""
    from delta_twin.io.config import load_config
    from delta_twin.study.scenarios import scenario_config

    def make(name, **sim):
        base = scenario_config(name)
        return load_config([*base.sources[1:], overlay({"simulation": {"output_rate_hz": 2000.0, **sim}})])
    return make
