"""The configuration as a frozen, typed object (built once, at load, by ``delta_twin.io.config``).

A ``Config`` holds the robot (``RobotParams``), the trajectory, the simulation settings and the
effects. Every effect named in a config file is an ``EffectSettings``: its full parameter set
(``config/effects.yaml`` defaults, then every file's values in order) and whether it is switched
on (``enabled``, default true; ``enabled: false`` states an effect's parameters, a robot fact
such as the joint ball size, without adding the effect to the model). Nothing here reads a file.

Changing a config makes a new one: ``with_effects``, ``with_simulation``, ``with_trajectory``.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Mapping

from delta_twin.core.errors import ConfigError
from delta_twin.core.robot import RobotParams


class FrozenMapping(Mapping):
    """A read-only mapping that pickles (the study sends configs to worker processes)."""

    def __init__(self, data: Mapping | None = None):
        self._data = dict(data or {})

    def __getitem__(self, key):
        return self._data[key]

    def __iter__(self):
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)

    def __repr__(self) -> str:
        return f"FrozenMapping({self._data!r})"

    def __eq__(self, other) -> bool:
        return isinstance(other, Mapping) and dict(self.items()) == dict(other.items())

    __hash__ = None


def frozen_mapping(mapping: Mapping | None) -> Mapping:
    """A read-only copy (nested mappings and lists frozen too)."""
    def freeze(v):
        if isinstance(v, Mapping):
            return FrozenMapping({k: freeze(x) for k, x in v.items()})
        if isinstance(v, list):
            return tuple(freeze(x) for x in v)
        return v
    return freeze(dict(mapping or {}))


def thaw(value: Any) -> Any:
    """Plain dicts and lists again (for YAML and JSON output)."""
    if isinstance(value, Mapping):
        return {k: thaw(v) for k, v in value.items()}
    if isinstance(value, tuple):
        return [thaw(v) for v in value]
    return value


@dataclass(frozen=True)
class TrajectorySettings:
    """The quintic reference motion: start angles and displacements [deg] of motors A, B, C over T [s]."""

    duration_s: float
    start_deg: tuple[float, float, float]
    displacement_deg: tuple[float, float, float]

    @classmethod
    def from_mapping(cls, tr: Mapping, where: str = "trajectory") -> "TrajectorySettings":
        try:
            for key in ("start_deg", "displacement_deg"):
                if len(tr[key]) != 3:
                    raise ConfigError(f"{where}.{key} must list three angles (A, B, C), got {list(tr[key])!r}")
            return cls(float(tr["duration_s"]), tuple(float(x) for x in tr["start_deg"]),
                       tuple(float(x) for x in tr["displacement_deg"]))
        except KeyError as exc:
            raise ConfigError(f"{where}: missing key {exc}") from exc
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{where}: not a number: {exc}") from exc


@dataclass(frozen=True)
class SimulationSettings:
    """How the plant integrates and samples (config/robot.yaml ``simulation`` says why each value)."""

    output_rate_hz: float
    rtol: float
    atol: float
    max_step_s: float
    settle_s: float = 0.0
    method: str = "RK45"
    #: kinematic (rigid robot, ideal joints: solved at each stamp, no integration), linearised (elastic rods:
    #: the rigid motion plus the bending linearised about it), dynamic (integrated with ``method``, the
    #: reference solution) or auto (kinematic wherever it applies, else linearised, else dynamic)
    analysis: str = "auto"
    baumgarte_rad_s: float = 200.0
    #: evaluations of the equations of motion allowed per simulated second (a deterministic guard
    #: against an integrator that crawls; not a wall-clock limit, so results never depend on load)
    evaluation_budget_per_s: float = 5.0e6

    @classmethod
    def from_mapping(cls, sim: Mapping, where: str = "simulation") -> "SimulationSettings":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(sim) - known)
        if unknown:
            raise ConfigError(f"{where}: unknown key '{unknown[0]}' (known: {', '.join(sorted(known))})")
        try:
            return cls(**cls._typed(sim))
        except TypeError as exc:
            raise ConfigError(f"{where}: {exc}") from exc
        except ValueError as exc:
            raise ConfigError(f"{where}: not a number: {exc}") from exc

    @staticmethod
    def _typed(values: Mapping) -> dict:
        """The method a name, every other setting a float (YAML and fit settings may give ints)."""
        return {k: (str(v) if k in ("method", "analysis") else float(v)) for k, v in values.items()}

    def __post_init__(self) -> None:
        if self.analysis not in ("auto", "kinematic", "linearised", "compiled", "dynamic"):
            raise ConfigError(f"simulation.analysis: '{self.analysis}' is not one of auto, kinematic, linearised, "
                              "compiled, dynamic")

    def replace(self, **changes) -> "SimulationSettings":
        return dataclasses.replace(self, **self._typed(changes))


@dataclass(frozen=True)
class EffectSettings:
    """One effect named in config: its full parameter set and whether the plant switches it on."""

    name: str
    parameters: Mapping[str, Any]
    enabled: bool = True


@dataclass(frozen=True)
class Config:
    """The merged configuration, typed and frozen (see the module docstring)."""

    robot: RobotParams
    trajectory: TrajectorySettings
    simulation: SimulationSettings
    #: every effect named in config, in the order first named (enabled or not)
    effect_settings: tuple[EffectSettings, ...] = ()
    #: config/effects.yaml: the default parameters of every built-in effect
    effect_defaults: Mapping[str, Mapping[str, Any]] = field(default_factory=FrozenMapping)
    scenario_name: str = "reference"
    scenario_description: str = "ideal rigid model"
    #: user effect modules (dotted names or .py files)
    plugins: tuple[str, ...] = ()
    #: the files stacked, base first
    sources: tuple[str, ...] = ()
    #: the merged YAML as read (read-only), for what no typed field covers (``monitor``)
    raw: Mapping[str, Any] = field(default_factory=FrozenMapping)

    # -- effects ---------------------------------------------------------------------------------
    @property
    def effects(self) -> tuple[EffectSettings, ...]:
        """The effects switched on, in config order."""
        return tuple(e for e in self.effect_settings if e.enabled)

    def effect_parameters(self, name: str) -> dict:
        """The parameters config states for effect ``name`` (defaults, then every file's values), enabled or not."""
        for e in self.effect_settings:
            if e.name == name:
                return dict(e.parameters)
        return dict(self.effect_defaults.get(name) or {})

    def with_effects(self, effects: Mapping[str, Mapping], *, replace: bool = False) -> "Config":
        """A config with these effects switched on, each with these parameters over what config states.

        ``replace=True`` switches every other effect off (the ideal model plus exactly these).
        """
        out = []
        seen = set()
        for e in self.effect_settings:
            if e.name in effects:
                params = {**e.parameters, **dict(effects[e.name] or {})}
                out.append(EffectSettings(e.name, frozen_mapping(params), True))
                seen.add(e.name)
            else:
                out.append(EffectSettings(e.name, e.parameters, e.enabled and not replace))
        for name, overrides in effects.items():
            if name not in seen:
                params = {**(self.effect_defaults.get(name) or {}), **dict(overrides or {})}
                out.append(EffectSettings(name, frozen_mapping(params), True))
        return dataclasses.replace(self, effect_settings=tuple(out))

    def without_effects(self) -> "Config":
        """The ideal model: every effect switched off (their stated parameters kept)."""
        return dataclasses.replace(self, effect_settings=tuple(
            EffectSettings(e.name, e.parameters, False) for e in self.effect_settings))

    # -- the rest --------------------------------------------------------------------------------
    def with_simulation(self, **changes) -> "Config":
        return dataclasses.replace(self, simulation=self.simulation.replace(**changes))

    def with_trajectory(self, trajectory: TrajectorySettings) -> "Config":
        return dataclasses.replace(self, trajectory=trajectory)

    def with_scenario(self, name: str, description: str = "") -> "Config":
        return dataclasses.replace(self, scenario_name=name, scenario_description=description)

    @property
    def monitor(self) -> Mapping[str, Any]:
        return self.raw.get("monitor", FrozenMapping())


