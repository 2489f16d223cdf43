"""Bad configuration gets a clear error naming the file and the key."""
import pytest

from delta_twin.io.config import load_config
from delta_twin.effects import build_effects
from delta_twin.core.errors import ConfigError
from delta_twin.study.scenarios import scenario_config


def test_builtin_config_loads_with_sources():
    cfg = load_config()
    robot = cfg.robot
    assert robot.l0_m == 0.125 and robot.rod_length_m == 1.106
    assert robot.base_radius_m == pytest.approx(0.125 + robot.platform_radius_m)


def test_unknown_key_names_file_and_key(overlay):
    path = overlay({"robot": {"crank": {"lenght_m": 0.5}}})
    with pytest.raises(ConfigError, match=r"unknown key 'robot\.crank\.lenght_m'") as err:
        load_config([path])
    assert str(path) in str(err.value)


def test_missing_value(overlay):
    with pytest.raises(ConfigError, match=r"'robot\.rod\.mass_kg' has no value"):
        load_config([overlay({"robot": {"rod": {"mass_kg": None}}})])


def test_negative_length(overlay):
    with pytest.raises(ConfigError, match=r"'robot\.rod\.length_m' = -1.1 must be positive"):
        load_config([overlay({"robot": {"rod": {"length_m": -1.1}}})])


def test_unreachable_target(overlay):
    from delta_twin.core.errors import KinematicsError
    from delta_twin.plant.loop import Plant

    cfg = load_config([overlay({"robot": {"rod": {"length_m": 0.3}}})])
    with pytest.raises(KinematicsError):
        Plant.from_config(cfg)


@pytest.mark.parametrize("effects, match", [
    ({"clearance": {"clearance_m": -1e-4}}, r"effects\.clearance: 'clearance_m' = -0.0001"),
    ({"friction": {"mu_static": 1.5}}, r"effects\.friction: 'mu_static' = 1.5"),
    ({"friction": {"mu_dynamic": 0.2}}, r"'mu_dynamic' \(0.2\) must not exceed 'mu_static'"),
    ({"clearance": {"restitution": 0.0}}, r"'restitution' = 0.0"),
    ({"friction": {"ball_radius_m": 0.0}}, r"'ball_radius_m' = 0.0"),
    ({"friction": {"radius": 0.01}}, r"unknown parameter 'radius'"),
    ({"magic": {}}, r"unknown effect 'magic'"),
])
def test_effect_parameters_out_of_range(overlay, effects, match):
    """Checked once, at load, and the error names the file that stated the effect."""
    path = overlay({"effects": effects})
    with pytest.raises(ConfigError, match=match) as caught:
        load_config([path])
    assert str(caught.value).startswith(f"{path}: ")
    # an effect stated but not switched on is checked all the same
    with pytest.raises(ConfigError, match=match):
        load_config([overlay({"effects": {n: {**p, "enabled": False} for n, p in effects.items()}})])


def test_effect_parameters_stated_without_switching_the_effect_on(overlay):
    """`enabled: false` states a robot fact (the ball radius) that diagnose uses; the model stays ideal."""
    cfg = load_config([overlay({"effects": {"friction": {"enabled": False, "ball_radius_m": 0.004}}})])
    assert [e.name for e in cfg.effects] == [] and build_effects(cfg) == []
    assert cfg.effect_parameters("friction")["ball_radius_m"] == 0.004
    assert cfg.effect_parameters("friction")["mu_static"] == 0.11          # the default, from effects.yaml
    on = load_config([overlay({"effects": {"friction": {"enabled": False, "ball_radius_m": 0.004}}}),
                      overlay({"effects": {"friction": {"enabled": True}}})])
    assert [(e.name, e.params["ball_radius_m"]) for e in build_effects(on)] == [("friction", 0.004)]
    assert [e.name for e in on.effects] == ["friction"] and on.effect_parameters("friction")["ball_radius_m"] == 0.004
    with pytest.raises(ConfigError, match=r"effects\.friction\.enabled = 'no' must be true or false"):
        load_config([overlay({"effects": {"friction": {"enabled": "no"}}})])


def test_config_is_frozen(reference_cfg):
    import dataclasses

    with pytest.raises(dataclasses.FrozenInstanceError):
        reference_cfg.simulation.rtol = 1.0
    with pytest.raises(TypeError):
        reference_cfg.raw["robot"]["rod"]["mass_kg"] = 1.0
    import pickle

    assert pickle.loads(pickle.dumps(reference_cfg)) == reference_cfg      # the study sends it to workers
    tighter = reference_cfg.with_simulation(rtol=1e-9)
    assert tighter.simulation.rtol == 1e-9 and reference_cfg.simulation.rtol == 1e-7


def test_scenario_that_combines_nothing(overlay):
    path = overlay({"scenario": {"name": "S9", "description": "nothing"}, "effects": {}})
    with pytest.raises(ConfigError, match="combines no effect"):
        scenario_config(path)


def test_unknown_scenario_lists_the_builtin_ones():
    with pytest.raises(ConfigError, match="unknown scenario 'S99'.*S1"):
        scenario_config("S99")


@pytest.mark.parametrize("data, match", [
    ({"robot": {"rod": {"mass_kg": False}}}, r"'robot\.rod\.mass_kg' = False must be a number, not true or false"),
    ({"robot": {"rod": {"mass_kg": True}}}, r"'robot\.rod\.mass_kg' = True must be a number"),
    ({"robot": {"rod": {"length_m": "-1.106"}}}, r"'robot\.rod\.length_m' = '-1\.106' must be a number, not a name"),
    ({"robot": {"rod": {"mass_kg": "five"}}}, r"'robot\.rod\.mass_kg' = 'five' must be a number"),
    ({"simulation": {"method": 45}}, r"'simulation\.method' = 45 must be a name \(text\), not a number"),
    ({"trajectory": {"start_deg": [0.0, 0.0]}}, r"'trajectory\.start_deg' must list 3 numbers, got 2"),
    ({"trajectory": {"displacement_deg": [70, "41", -36]}}, r"'trajectory\.displacement_deg' must list numbers, got '41'"),
    ({"robot": {"rod": 1.0}}, r"'robot\.rod' = 1\.0 must be a mapping, not a number"),
    ({"plugins": [3]}, r"'plugins' must list module names or \.py files, got 3"),
    ({"effects": {"friction": {"mu_static": "0.1"}}}, r"effects\.friction: 'mu_static' must be a number"),
])
def test_every_value_is_typed(overlay, data, match):
    """A value of the wrong type is an error naming the file and the key, whatever the YAML spelling."""
    path = overlay(data)
    with pytest.raises(ConfigError, match=match) as caught:
        load_config([path])
    assert str(path) in str(caught.value)

