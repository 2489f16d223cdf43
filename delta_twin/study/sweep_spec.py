"""A sweep's SPEC.yaml: the base model, the parameters varied, their distributions or design, n, seed, outputs.

::

    name: tolerances                       # optional, for the report's title
    model:
      scenario: S1                         # built in (reference, S1..S7) or a scenario YAML (relative to SPEC)
      overlays: [my_robot.yaml]            # config overlays stacked before the scenario (as --model)
      overlay:                             # optional: config keys stacked last, as an overlay file would hold them
        simulation: {output_rate_hz: 1000.0}
    reference: base                        # deviations e_X = X_run - X_ref against: base (the model above,
                                           # nothing varied) or a scenario (name or YAML) on the same overlays
    parameters:                            # any number in the config, by its path
      effects.friction.mu_dynamic: {distribution: uniform, low: 0.05, high: 0.12}
      robot.payload.mass_kg: {distribution: normal, mean: 5.0, std: 0.1}
      robot.rod.length_m: {distribution: list, values: [1.1055, 1.106, 1.1065]}
    design: latin_hypercube                # random (default) | latin_hypercube | sobol | grid
    n: 200                                 # runs (sobol: N (d + 2) of them in Saltelli's layout; grid: the product)
    seed: 2026
    outputs: [max_abs_deviation, torque_max.TA]   # names or groups (sweep.OUTPUT_GROUPS); default: DEFAULT_OUTPUTS

Distributions: ``uniform`` (low, high), ``normal`` (mean, std), ``list`` (values, drawn with equal
probability), ``grid`` (values, or low, high, points: every value once; needs design grid, where every
parameter is a grid or a list and the runs are their full factorial).

Each run's values are a function of (seed, index) only: with design ``random`` run i draws from
``numpy.random.default_rng(SeedSequence([seed, i]))``; the ``qmc`` designs (scipy.stats.qmc
LatinHypercube, Sobol scrambled) draw the whole design from ``seed`` and run i takes its row i,
mapped through each distribution's quantile function. So a run gives the same values wherever and
whenever it runs, and a resumed sweep the same table.

Every error names the SPEC file and the key.
"""
from __future__ import annotations

import hashlib
import json
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from delta_twin.core.errors import ConfigError
from delta_twin.io.config import ConfigOverlay, load_config, load_yaml, resolve_scenario
from delta_twin.study.sweep_outputs import expand_outputs

DISTRIBUTIONS = ("uniform", "normal", "list", "grid")
DESIGNS = ("random", "latin_hypercube", "sobol", "grid")
#: CHOSEN: Saltelli's estimators need a few base samples to mean anything; below 8 the design is refused
SOBOL_MIN_BASE = 8
_KEYS = {"name", "model", "reference", "parameters", "design", "n", "seed", "outputs"}
_DIST_KEYS = {"uniform": {"low", "high"}, "normal": {"mean", "std"}, "list": {"values"},
              "grid": {"values", "low", "high", "points"}}


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


@dataclass(frozen=True)
class Parameter:
    """One varied config value: its dotted path, distribution and the distribution's arguments."""

    path: str
    distribution: str
    args: Mapping[str, Any]

    @property
    def levels(self) -> list[float]:
        """list / grid: the values."""
        if "values" in self.args:
            return [float(v) for v in self.args["values"]]
        lo, hi, k = float(self.args["low"]), float(self.args["high"]), int(self.args["points"])
        return np.linspace(lo, hi, k).tolist()

    def from_unit(self, u: float) -> float:
        """The value at quantile u in [0, 1) (a qmc design's coordinate)."""
        if self.distribution == "uniform":
            return float(self.args["low"] + u * (self.args["high"] - self.args["low"]))
        if self.distribution == "normal":
            from scipy.stats import norm

            u = min(max(u, 1e-12), 1 - 1e-12)       # a scrambled point is never exactly 0, but be safe
            return float(norm.ppf(u, loc=self.args["mean"], scale=self.args["std"]))
        levels = self.levels
        return levels[min(int(u * len(levels)), len(levels) - 1)]

    def draw(self, rng: np.random.Generator) -> float:
        """One independent draw (design random)."""
        if self.distribution == "uniform":
            return float(rng.uniform(self.args["low"], self.args["high"]))
        if self.distribution == "normal":
            return float(rng.normal(self.args["mean"], self.args["std"]))
        levels = self.levels
        return levels[int(rng.integers(len(levels)))]

    @property
    def centre(self) -> float:
        if self.distribution == "uniform":
            return 0.5 * (self.args["low"] + self.args["high"])
        if self.distribution == "normal":
            return float(self.args["mean"])
        return self.levels[0]


def overlay_of(values: Mapping[str, float]) -> dict:
    """{'robot.payload.mass_kg': 5.1} -> {'robot': {'payload': {'mass_kg': 5.1}}} (what an overlay file holds)."""
    out: dict = {}
    for path, value in values.items():
        node = out
        parts = path.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return out


@dataclass(frozen=True)
class SweepSpec:
    """A validated SPEC (module docstring); ``overlays`` hold the base model's files' contents, read once."""

    source: str
    name: str
    scenario: str
    overlays: tuple[ConfigOverlay, ...]
    reference_overlays: tuple[ConfigOverlay, ...]
    parameters: tuple[Parameter, ...]
    design: str
    n: int
    seed: int
    outputs: tuple[str, ...]
    document: Mapping = field(default_factory=dict)

    @property
    def names(self) -> list[str]:
        return [p.path for p in self.parameters]

    @property
    def digest(self) -> str:
        """What identifies the sweep's runs: the spec and the contents of the model's files (a resume must match)."""
        # contents only, not where the files lie: the same sweep started from another folder resumes
        doc = {"spec": self.document, "overlays": [o.data for o in self.overlays],
               "reference": [o.data for o in self.reference_overlays]}
        return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:16]

    @property
    def sobol_base(self) -> int:
        """Saltelli layout: N base samples, n = N (d + 2) runs (A, B, then A with column j from B)."""
        return self.n // (len(self.parameters) + 2)

    def values(self, index: int) -> dict[str, float]:
        """Run ``index``'s parameter values (module docstring: a function of seed and index only)."""
        if not 0 <= index < self.n:
            raise IndexError(index)
        if self.design == "random":
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, index]))
            return {p.path: p.draw(rng) for p in self.parameters}
        if self.design == "grid":
            levels = [p.levels for p in self.parameters]
            out, rest = {}, index
            for p, lv in zip(reversed(self.parameters), reversed(levels)):     # last parameter fastest
                out[p.path] = lv[rest % len(lv)]
                rest //= len(lv)
            return {p.path: out[p.path] for p in self.parameters}
        u = self._unit_design()[index]
        return {p.path: p.from_unit(float(x)) for p, x in zip(self.parameters, u)}

    def _unit_design(self) -> np.ndarray:
        cached = self.__dict__.get("_design_cache")
        if cached is not None:
            return cached
        from scipy.stats import qmc

        d = len(self.parameters)
        if self.design == "latin_hypercube":
            u = qmc.LatinHypercube(d=d, seed=np.random.default_rng(self.seed)).random(self.n)
        else:
            base = self.sobol_base
            with warnings.catch_warnings():      # a base size not a power of 2 loses some balance, not validity
                warnings.simplefilter("ignore", UserWarning)
                ab = qmc.Sobol(d=2 * d, scramble=True, seed=np.random.default_rng(self.seed)).random(base)
            a, b = ab[:, :d], ab[:, d:]
            blocks = [a, b]
            for j in range(d):
                abj = a.copy()
                abj[:, j] = b[:, j]
                blocks.append(abj)
            u = np.vstack(blocks)
        object.__setattr__(self, "_design_cache", u)
        return u


def _err(source, key, text) -> ConfigError:
    return ConfigError(f"{source}: {key}: {text}")


def _parameter(source: str, path: Any, entry: Any) -> Parameter:
    key = f"parameters.{path}"
    if not isinstance(path, str) or path.count(".") < 1 or any(not part for part in path.split(".")):
        raise _err(source, key, "a parameter is named by its config path, e.g. robot.payload.mass_kg or "
                   "effects.friction.mu_dynamic")
    if not isinstance(entry, Mapping):
        raise _err(source, key, f"expected a mapping with 'distribution' and its arguments, got {entry!r}")
    dist = entry.get("distribution")
    if dist not in DISTRIBUTIONS:
        raise _err(source, f"{key}.distribution", f"{dist!r} is not one of {', '.join(DISTRIBUTIONS)}")
    args = {k: v for k, v in entry.items() if k != "distribution"}
    unknown = sorted(set(args) - _DIST_KEYS[dist])
    if unknown:
        raise _err(source, f"{key}.{unknown[0]}", f"not an argument of {dist} "
                   f"(it takes {', '.join(sorted(_DIST_KEYS[dist]))})")
    for k, v in args.items():
        if k == "values":
            if not isinstance(v, list) or not v or not all(_number(x) for x in v):
                raise _err(source, f"{key}.values", f"must list numbers, got {v!r}")
        elif not _number(v):
            raise _err(source, f"{key}.{k}", f"must be a finite number, got {v!r}")
    if dist == "uniform":
        for k in ("low", "high"):
            if k not in args:
                raise _err(source, f"{key}.{k}", "missing (uniform takes low and high)")
        if not args["low"] < args["high"]:
            raise _err(source, key, f"low {args['low']} must be below high {args['high']}")
    elif dist == "normal":
        for k in ("mean", "std"):
            if k not in args:
                raise _err(source, f"{key}.{k}", "missing (normal takes mean and std)")
        if args["std"] <= 0:
            raise _err(source, f"{key}.std", f"{args['std']} must be positive")
    elif dist == "list":
        if "values" not in args:
            raise _err(source, f"{key}.values", "missing (list takes values)")
    else:
        if "values" in args:
            if set(args) != {"values"}:
                raise _err(source, key, "grid takes either values or low, high, points, not both")
        else:
            for k in ("low", "high", "points"):
                if k not in args:
                    raise _err(source, f"{key}.{k}", "missing (grid takes values, or low, high and points)")
            if args["points"] != int(args["points"]) or args["points"] < 2:
                raise _err(source, f"{key}.points", f"{args['points']} must be a whole number >= 2")
            if not args["low"] < args["high"]:
                raise _err(source, key, f"low {args['low']} must be below high {args['high']}")
    return Parameter(path, dist, args)


def _read_overlays(source: str, key: str, files: Any, folder: Path) -> list[ConfigOverlay]:
    if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
        raise _err(source, key, f"must list YAML files, got {files!r}")
    out = []
    for f in files:
        path = Path(f) if Path(f).is_absolute() else folder / f
        if not path.is_file():
            raise _err(source, key, f"{f}: no such file (relative paths are read from {folder})")
        out.append(ConfigOverlay(str(path), load_yaml(path)))
    return out


def _scenario_overlay(source: str, key: str, scenario: Any, folder: Path) -> ConfigOverlay:
    if not isinstance(scenario, str) or not scenario:
        raise _err(source, key, f"a built-in scenario name (reference, S1..S7) or a YAML file, got {scenario!r}")
    local = folder / scenario
    try:
        path = resolve_scenario(local if scenario.endswith((".yaml", ".yml")) and not Path(scenario).is_absolute()
                                else scenario)
    except ConfigError as exc:
        raise _err(source, key, str(exc)) from None
    return ConfigOverlay(str(path), load_yaml(path))


def load_spec(path: str | Path) -> SweepSpec:
    """Read and check SPEC.yaml (module docstring); the base model is loaded once here, so its errors come now."""
    path = Path(path)
    source = str(path)
    doc = load_yaml(path)
    unknown = sorted(set(doc) - _KEYS)
    if unknown:
        raise _err(source, unknown[0], f"unknown key (known: {', '.join(sorted(_KEYS))})")
    folder = path.resolve().parent
    model = doc.get("model")
    if not isinstance(model, Mapping) or "scenario" not in model:
        raise _err(source, "model", "must be a mapping with at least 'scenario' (and optionally overlays, overlay)")
    bad = sorted(set(model) - {"scenario", "overlays", "overlay"})
    if bad:
        raise _err(source, f"model.{bad[0]}", "unknown key (known: scenario, overlays, overlay)")
    files = _read_overlays(source, "model.overlays", model.get("overlays", []), folder)
    scenario = _scenario_overlay(source, "model.scenario", model["scenario"], folder)
    inline = model.get("overlay")
    if inline is not None and not isinstance(inline, Mapping):
        raise _err(source, "model.overlay", f"must be a mapping of config keys, got {inline!r}")
    tail = [ConfigOverlay(f"{source}: model.overlay", dict(inline))] if inline else []
    overlays = (*files, scenario, *tail)
    load_config(overlays)                              # the base model: every error naming its file and key
    ref = doc.get("reference", "base")
    if ref == "base":
        reference_overlays = overlays
    else:
        reference_overlays = (*files, _scenario_overlay(source, "reference", ref, folder), *tail)
        load_config(reference_overlays)

    params = doc.get("parameters")
    if not isinstance(params, Mapping) or not params:
        raise _err(source, "parameters", "must map at least one config path to its distribution")
    parameters = tuple(_parameter(source, k, v) for k, v in params.items())
    for p in parameters:                                # the path exists and holds a number: the loader says so
        if p.path.split(".")[0] not in ("robot", "effects", "simulation", "trajectory"):
            raise _err(source, f"parameters.{p.path}", "the config path must start with robot, effects, simulation "
                       "or trajectory")
        try:
            probe = load_config((*overlays, ConfigOverlay(f"{source}: parameters.{p.path}", overlay_of(
                {p.path: p.centre}))))
        except ConfigError as exc:
            raise ConfigError(str(exc)) from None
        if p.path.startswith("effects."):
            name, _, leaf = p.path[len("effects."):].partition(".")
            if "." in leaf or leaf not in probe.effect_parameters(name):
                raise _err(source, f"parameters.{p.path}", f"effect {name} has no parameter '{leaf}' (it has "
                           f"{', '.join(sorted(probe.effect_parameters(name)))})")

    design = doc.get("design", "random")
    if design not in DESIGNS:
        raise _err(source, "design", f"{design!r} is not one of {', '.join(DESIGNS)}")
    grids = [p.path for p in parameters if p.distribution == "grid"]
    if grids and design != "grid":
        raise _err(source, f"parameters.{grids[0]}.distribution", "grid needs design: grid")
    if design == "grid":
        odd = [p.path for p in parameters if p.distribution not in ("grid", "list")]
        if odd:
            raise _err(source, f"parameters.{odd[0]}.distribution", "design grid takes grid or list parameters only")
        full = int(np.prod([len(p.levels) for p in parameters]))
    n = doc.get("n", full if design == "grid" else None)
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise _err(source, "n", f"the number of runs, a whole number >= 1, got {n!r}")
    if design == "grid" and n != full:
        raise _err(source, "n", f"a grid of these parameters has {full} runs, not {n} (leave n out)")
    if design == "sobol" and n // (len(parameters) + 2) < SOBOL_MIN_BASE:
        raise _err(source, "n", f"a sobol design of {len(parameters)} parameters needs at least "
                   f"{SOBOL_MIN_BASE} x ({len(parameters)} + 2) = {SOBOL_MIN_BASE * (len(parameters) + 2)} runs")
    if design == "sobol" and n % (len(parameters) + 2):
        raise _err(source, "n", f"a sobol design runs N ({len(parameters)} + 2) times (Saltelli's layout): "
                   f"give a multiple of {len(parameters) + 2}, e.g. {(n // (len(parameters) + 2)) * (len(parameters) + 2)}")
    seed = doc.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise _err(source, "seed", f"a whole number >= 0, got {seed!r}")
    outputs = doc.get("outputs")
    try:
        names = expand_outputs(outputs)
    except ValueError as exc:
        raise _err(source, "outputs", str(exc)) from None
    name = str(doc.get("name", path.stem))
    return SweepSpec(source, name, str(model["scenario"]), tuple(overlays), tuple(reference_overlays), parameters,
                     design, n, seed, tuple(names), document=dict(doc))
