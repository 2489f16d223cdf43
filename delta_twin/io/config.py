"""Configuration: the robot and its scenarios from YAML, stacked base first, overlays after.

The built-in robot (``config/robot.yaml``) and effect defaults (``config/effects.yaml``) are
always the base; each further file is an overlay whose keys must exist in the base (so a typo
is an error, not a silently ignored value). ``effects`` entries are validated by the effect
classes themselves (``delta_twin.effects``). ``load_config`` turns the merged YAML into a frozen,
typed ``delta_twin.core.settings.Config`` once; nothing downstream reads the YAML again.

An ``effects:`` entry switches the effect on, with its parameters over config/effects.yaml;
``enabled: false`` in it states the parameters without switching the effect on (a robot fact,
say the joint ball radius, for ``diagnose`` to use when it tries that effect).
"""
from __future__ import annotations

import copy
import math
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping

import yaml

from delta_twin.core.errors import ConfigError
from delta_twin.core.robot import RobotParams
from delta_twin.core.settings import (Config, EffectSettings, SimulationSettings, TrajectorySettings, frozen_mapping,
                                      thaw)
from delta_twin.effects.base import effect_class, load_plugin

_REPO_CONFIG = Path(__file__).resolve().parents[2] / "config"


class _Loader(yaml.SafeLoader):
    """YAML 1.1 reads 1e5 or 2.1e11 (no sign in the exponent) as strings; engineers write them as numbers."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                |[-+]?\.(?:inf|Inf|INF)
                |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."))


@dataclass(frozen=True)
class ConfigOverlay:
    """An overlay held in memory (what a YAML overlay file would hold); ``source`` names it in errors.

    ``load_config`` stacks it like a file, with the same checks (a sweep's sampled values, an
    overlay read on one machine and loaded on another).
    """

    source: str
    data: Mapping


def config_dir() -> Path:
    """The folder holding robot.yaml, effects.yaml and scenarios/.

    In order: the source tree (running from a checkout), the installed share folder of this
    interpreter's prefix (``pip install .`` puts it in <prefix>/share/delta_twin/config), the
    ament index (a colcon install on AMENT_PREFIX_PATH).
    """
    candidates = [_REPO_CONFIG, Path(sys.prefix) / "share" / "delta_twin" / "config"]
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory("delta_twin")) / "config")
    except Exception:  # noqa: BLE001 - no ament index (or not on it): the other places still count
        pass
    for folder in candidates:
        if (folder / "robot.yaml").is_file():
            return folder
    raise ConfigError("cannot find delta_twin's config folder (looked in "
                      + ", ".join(str(c) for c in candidates) + ")")


def load_yaml(path: str | Path) -> dict:
    """Read one YAML mapping; errors name the file."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such config file")
    try:
        data = yaml.load(path.read_text(), Loader=_Loader)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from exc
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top, got {type(data).__name__}")
    return data


_BUILT_IN: dict[Path, tuple[tuple[int, int], dict]] = {}


def _built_in_yaml(path: Path) -> dict:
    """load_yaml of a built-in file, parsed once per process while unchanged (its mtime and size).

    YAML parsing is nearly all of load_config's time (about 8 ms); a sweep loads a config per run.
    Each caller gets its own copy.
    """
    st = path.stat()
    key = (st.st_mtime_ns, st.st_size)
    hit = _BUILT_IN.get(path)
    if hit is None or hit[0] != key:
        hit = (key, load_yaml(path))
        _BUILT_IN[path] = hit
    return copy.deepcopy(hit[1])


def _merge(base: dict, overlay: Mapping, source: str, path: str = "", open_keys: bool = False) -> dict:
    out = copy.deepcopy(base)
    for key, value in overlay.items():
        where = f"{path}.{key}" if path else str(key)
        if key not in out and not open_keys:
            known = ", ".join(sorted(map(str, out))) or "none"
            raise ConfigError(f"{source}: unknown key '{where}' (known here: {known})")
        if value is None:
            raise ConfigError(f"{source}: key '{where}' has no value")
        # `effects` and `scenario` hold user-defined names: their keys are checked elsewhere.
        child_open = open_keys or where in ("effects", "scenario", "monitor")
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = _merge(out[key], value, source, where, child_open)
        else:
            if key in out:
                _check_type(out[key], value, source, where)
            out[key] = copy.deepcopy(value)
    return out


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _kind(x: Any) -> str:
    if isinstance(x, bool):
        return "true or false"
    if _is_number(x):
        return "a number"
    if isinstance(x, str):
        return "a name (text)"
    if isinstance(x, Mapping):
        return "a mapping"
    if isinstance(x, list):
        return "a list"
    return type(x).__name__


def _check_type(base: Any, value: Any, source: str, where: str) -> None:
    """An overlay's value has the type of the built-in value it replaces (YAML spelling aside).

    A quoted number, a boolean for a mass or a number for a name are errors naming the file and
    the key, so that every range check sees a real number.
    """
    if _is_number(base):
        ok = _is_number(value)
    elif isinstance(base, bool):
        ok = isinstance(value, bool)
    elif isinstance(base, str):
        ok = isinstance(value, str)
    elif isinstance(base, Mapping):
        ok = isinstance(value, Mapping)
    elif isinstance(base, list):
        ok = isinstance(value, list)
        if ok and base and all(_is_number(b) for b in base):
            if len(value) != len(base):
                raise ConfigError(f"{source}: key '{where}' must list {len(base)} numbers, got {len(value)}: {value!r}")
            bad = [v for v in value if not _is_number(v)]
            if bad:
                raise ConfigError(f"{source}: key '{where}' must list numbers, got {bad[0]!r}")
        elif ok and base and all(isinstance(b, str) for b in base):
            bad = [v for v in value if not isinstance(v, str)]
            if bad:
                raise ConfigError(f"{source}: key '{where}' must list names, got {bad[0]!r}")
    else:
        ok = True
    if not ok:
        raise ConfigError(f"{source}: key '{where}' = {value!r} must be {_kind(base)}, not {_kind(value)}")


def _check_values(node: Any, source: str, path: str = "") -> None:
    """No missing values; every length, mass, duration, rate or modulus strictly positive."""
    if isinstance(node, Mapping):
        for key, value in node.items():
            _check_values(value, source, f"{path}.{key}" if path else str(key))
        return
    if node is None:
        raise ConfigError(f"{source}: key '{path}' has no value")
    if isinstance(node, bool) or not isinstance(node, (int, float)):
        return
    if not math.isfinite(node):
        raise ConfigError(f"{source}: key '{path}' = {node} is not finite")
    leaf = path.rsplit(".", 1)[-1]
    positive = ("length_m", "mass_kg", "diameter_m", "spacing_m", "radius_m", "height_m", "l0_m",
                "duration_s", "rate_hz", "modulus_Pa", "density_kg_m3", "rtol", "atol", "max_step_s",
                "gravity_m_s2", "budget_per_s")
    non_negative = ("inertia_kg_m2", "settle_s")      # tool_point_offset_m may be negative (P above the platform)
    if any(leaf.endswith(s) for s in positive) and node <= 0:
        raise ConfigError(f"{source}: key '{path}' = {node} must be positive")
    if any(leaf.endswith(s) for s in non_negative) and node < 0:
        raise ConfigError(f"{source}: key '{path}' = {node} must not be negative")


def resolve_scenario(name_or_path: str | Path) -> Path:
    """A built-in scenario name (reference, S1..S7) or a path to a YAML scenario file."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        if not p.is_file():
            raise ConfigError(f"{p}: no such scenario file")
        return p
    builtin = config_dir() / "scenarios" / f"{name_or_path}.yaml"
    if builtin.is_file():
        return builtin
    names = ", ".join(sorted(f.stem for f in (config_dir() / "scenarios").glob("*.yaml")))
    raise ConfigError(f"unknown scenario '{name_or_path}' (built in: {names}; or give a .yaml file)")


def load_config(overlays: Iterable[str | Path | ConfigOverlay] = ()) -> Config:
    """Built-in robot and effect defaults, then each overlay in order: the typed, frozen Config.

    Every value is checked here, once (unknown keys, missing values, ranges, every stated effect's
    parameters), and errors name the file and the key.
    """
    base_dir = config_dir()
    merged = _built_in_yaml(base_dir / "robot.yaml")
    merged.setdefault("scenario", {"name": "reference", "description": "ideal rigid model"})
    merged.setdefault("effects", {})
    merged.setdefault("monitor", {})
    defaults = _built_in_yaml(base_dir / "effects.yaml").get("effects", {})
    sources = [str(base_dir / "robot.yaml")]
    stated: dict[str, str] = {}             # effect name -> the last file that set its parameters
    for overlay in overlays:
        if isinstance(overlay, ConfigOverlay):
            path, data = overlay.source, thaw(overlay.data)       # a fresh copy: nothing below changes the caller's
            if not isinstance(data, dict):
                raise ConfigError(f"{path}: expected a mapping at the top, got {type(data).__name__}")
        else:
            path = Path(overlay)
            data = load_yaml(path)
        if not isinstance(data.get("effects", {}), Mapping):
            raise ConfigError(f"{path}: 'effects' must be a mapping of effect name to parameters")
        for name, value in (data.get("effects") or {}).items():
            stated[name] = str(path)
            if value is True:               # `friction: true` is `friction: {}`
                data["effects"][name] = {}
            elif not isinstance(value, Mapping):
                raise ConfigError(f"{path}: effects.{name}: expected a mapping of parameters (or {{}}), got {value!r}")
        merged = _merge(merged, data, str(path))
        sources.append(str(path))
    where = " + ".join(sources)
    _check_values({k: v for k, v in merged.items() if k not in ("effects", "scenario")}, where)
    robot = RobotParams.from_config(merged)
    trajectory = TrajectorySettings.from_mapping(merged["trajectory"])
    simulation = SimulationSettings.from_mapping(merged["simulation"])
    bad = [p for p in (merged.get("plugins") or []) if not isinstance(p, str)]
    if bad:
        raise ConfigError(f"{where}: key 'plugins' must list module names or .py files, got {bad[0]!r}")
    plugins = tuple(merged.get("plugins") or [])
    for plugin in plugins:
        load_plugin(plugin)
    settings = []
    for name, values in merged["effects"].items():
        values = dict(values)
        enabled = values.pop("enabled", True)
        if not isinstance(enabled, bool):
            raise ConfigError(f"{stated.get(name, where)}: effects.{name}.enabled = {enabled!r} must be true or false")
        params = {**(defaults.get(name) or {}), **values}
        try:
            cls = effect_class(name)
        except ConfigError as exc:
            raise ConfigError(f"{stated.get(name, where)}: {exc}") from exc
        cls(params, where=f"{stated.get(name, where)}: effects.{name}")     # validates every parameter now
        settings.append(EffectSettings(name, frozen_mapping(params), enabled))
    scenario = merged.get("scenario") or {}
    return Config(robot=robot, trajectory=trajectory, simulation=simulation, effect_settings=tuple(settings),
                  effect_defaults=frozen_mapping(defaults), scenario_name=str(scenario.get("name", "reference")),
                  scenario_description=str(scenario.get("description", "")), plugins=plugins,
                  sources=tuple(sources), raw=frozen_mapping(merged))
