"""The extension point for physical effects: one effect, one module, one subclass of ``Effect``.

An effect sees the plant only through this module: ``ModelSpec`` (what it may change before the
build), the built model handed to ``bind`` (its public index maps), ``StartContext`` (once, at the
start) and ``PlantState`` (at every evaluation). No effect imports the plant.

A plant evaluation (``delta_twin.plant.Plant``) calls, in this fixed order:

1. ``Effect(params)`` - once, with the parameters from config (``effects.<name>`` merged over
   ``config/effects.yaml``); ``Parameter`` declarations validate them (unit, range) and the
   error names the key.
2. ``configure(spec)`` - once, before the Pinocchio model is built: change the model's
   structure (split rods into elastic elements, free the balls in their sockets, change a mass).
3. ``bind(model)`` - once, after the build: look up the joint and frame indices you need.
   ``initial_state(y0, start)`` - once, before integrating: adjust the start state (e.g. balls
   resting on their socket walls, rods in their static sag) from a ``StartContext`` (the start
   pose, and the ideal robot's joint forces there); default: unchanged.
4. ``generalized_force(state)`` - at every right-hand-side evaluation: the generalized force
   (length ``nv``, motors included) the effect adds to the equations of motion, from the
   state's positions, velocities, Jacobians and joint reaction forces. A force on a motor
   coordinate is something the motor must overcome: it shows in the driving torque.
5. ``report()`` - once, after the run: parameters and whatever the effect counted.

The rigid robot with ideal joints needs no integration (the motors' prescribed motion fixes every
body): the plant's kinematic analysis (``plant.kinematic``) solves all samples at once. An effect
takes part in it by implementing ``rigid_loads(motion)``: its loads for every sample of a
``RigidMotion`` (joint rates and joint forces, vectorised), as ``RigidLoads`` (torques on the
rods at the 12 joints, torques on the motors), or None when it only changes the model in
``configure`` (a payload mass) or acts on the measurement. An effect without ``rigid_loads``
(or one that changes the model's structure: elastic rods, clearance) makes the plant integrate.

An effect on the *measurement* rather than on the dynamics (an encoder's offset) sets
``acts_on_measurement = True``, keeps ``generalized_force`` zero and implements
``measured(channel, values)``: what a sensor reports of a channel (``contract.CHANNELS``) given
its true values. The plant's motion is unchanged; the twin applies it where the model's outputs
are sampled for comparison (``twin.compare.evaluate_model``) and the synthetic recordings where
they are recorded (``testing.synthetic.make_measurement``).

A new effect (say, motor viscous friction) is therefore a new module with one subclass that
declares ``name`` and ``parameters`` and implements ``generalized_force``, plus an entry in a
config overlay (``effects: {motor_viscous_friction: {...}}``). A module in this package is
found by itself (every module here but this one is imported, and its ``@register`` runs); code
outside it needs a ``plugins:`` entry naming the module or file, or an entry point in the
``delta_twin.effects`` group. See docs/effects.md.
"""
from __future__ import annotations

import abc
import importlib
import importlib.util
import math
import pkgutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, ClassVar, Mapping

import numpy as np

from delta_twin.core.errors import ConfigError
from delta_twin.core.robot import RobotParams

# The built model (delta_twin.plant.model.DeltaModel) is handed to bind(); effects never build one
# and this module does not import it, not even for type hints: the plant sits above the effects.


# -- what an effect sees ------------------------------------------------------------------------
@dataclass
class ModelSpec:
    """What the effects may change before the model is built (``Effect.configure``)."""

    robot: RobotParams
    #: lengths [m] of the rigid elements of each rod, crank end first (one element: rigid rod)
    rod_element_lengths_m: list[float] | None = None
    #: the rods' element joints also stretch (a prismatic coordinate along the rod at each of them)
    rod_axial: bool = False
    #: which element joints stretch (indices from the crank end), where rod_axial; None: every one
    rod_axial_joints: tuple[int, ...] | None = None
    #: balls free in their sockets (clearance): no loop constraints, translation dofs at the crank
    clearance: bool = False
    #: extra point masses [kg] on the platform (e.g. a payload mass error)
    payload_mass_delta_kg: float = 0.0


@dataclass
class PlantState:
    """What an effect sees at one evaluation of the equations of motion (vectors in frame `base`, SI)."""

    t: float
    q: np.ndarray                      # full configuration (motors first)
    v: np.ndarray                      # full velocity
    model: Any                         # the built DeltaModel (as handed to bind)
    J_ball: np.ndarray                 # (12, 6, nv) Jacobians of the balls (on the rods), linear then angular
    J_socket: np.ndarray               # (12, 6, nv) Jacobians of the sockets (on the cranks / the platform)
    p_ball: np.ndarray                 # (12, 3) ball centres [m]
    p_socket: np.ndarray               # (12, 3) socket centres [m]
    joint_forces: np.ndarray           # (12, 3) force on the ball (rod) at each joint [N]
    extras: dict = field(default_factory=dict)

    def relative_angular_velocity(self, i: int) -> np.ndarray:
        """omega_rod - omega_socket_body at joint i [rad/s]."""
        return (self.J_ball[i][3:] - self.J_socket[i][3:]) @ self.v

    def relative_velocity(self, i: int) -> np.ndarray:
        """Velocity of the ball centre relative to the socket centre [m/s]."""
        return (self.J_ball[i][:3] - self.J_socket[i][:3]) @ self.v

    def relative_jacobians(self) -> np.ndarray:
        """(12, 6, nv) Jacobians of the ball relative to its socket (linear, then angular)."""
        if "J_rel" not in self.extras:
            self.extras["J_rel"] = self.J_ball - self.J_socket
        return self.extras["J_rel"]


@dataclass
class RigidMotion:
    """What an effect sees in the kinematic analysis: every sample at once (frame `base`, SI).

    ``joint_angular_velocity`` (N, 12, 3): omega_rod - omega_socket_body at each joint [rad/s];
    ``joint_forces`` (N, 12, 3): the force on the ball (rod) at each joint [N]; both in the order of
    ``model.spherical`` (arm, rod, crank side then platform side).

    Joint forces that depend on the effects' own loads (friction) are found by repeated substitution:
    ``rigid_loads`` is called once per pass with the same motion and the latest ``joint_forces``, and
    ``extras`` is the same dict in every pass of one solve: an effect may keep there what depends on
    the motion alone (under a key of its own), so that a pass recomputes only what the forces change.
    """

    t: np.ndarray                      # (N,) [s]
    q: np.ndarray                      # (N, 3) motor angles [rad]
    dq: np.ndarray                     # (N, 3) [rad/s]
    ddq: np.ndarray                    # (N, 3) [rad/s^2]
    joint_angular_velocity: np.ndarray
    joint_forces: np.ndarray
    extras: dict = field(default_factory=dict)


@dataclass
class RigidLoads:
    """An effect's loads in the kinematic analysis (``Effect.rigid_loads``); None: none of that kind."""

    #: (N, 12, 3) torque on the rod at each joint [N m] (its reaction acts on the crank or the platform)
    joint_torques: np.ndarray | None = None
    #: (N, 3) torque on each motor coordinate [N m], as ``generalized_force`` gives it on the motors
    #: (a resistance is negative: the driving torque rises by it)
    motor_torques: np.ndarray | None = None


class StartContext:
    """What an effect sees once, before the integration starts (``Effect.initial_state``).

    ``q_start``: the full start configuration (motors first) [rad, m], assembled at the command's
    first motor angles. ``ideal_joint_forces_N`` (12, 3): the force on each ball of the ideal robot
    (no effect switched on) held at rest in that pose, in the order of ``model.spherical``;
    ``ideal_ball_positions_m`` (12, 3): the ball centres of that ideal robot. Both are computed on
    first use only (they cost an extra model build).
    """

    def __init__(self, q_start: np.ndarray, ideal_statics: Callable[[], tuple[np.ndarray, np.ndarray]]):
        self.q_start = np.asarray(q_start, dtype=float)
        self._ideal_statics = ideal_statics
        self._ideal: tuple[np.ndarray, np.ndarray] | None = None

    def _ideal_pair(self) -> tuple[np.ndarray, np.ndarray]:
        if self._ideal is None:
            forces, positions = self._ideal_statics()
            self._ideal = (np.array(forces, dtype=float), np.array(positions, dtype=float))
        return self._ideal

    @property
    def ideal_joint_forces_N(self) -> np.ndarray:
        return self._ideal_pair()[0].copy()

    @property
    def ideal_ball_positions_m(self) -> np.ndarray:
        return self._ideal_pair()[1].copy()


@dataclass(frozen=True)
class Parameter:
    """One effect parameter: its name in config, SI unit, admissible range, meaning and source."""

    name: str
    unit: str
    lower: float = -math.inf
    upper: float = math.inf
    lower_inclusive: bool = True
    doc: str = ""
    #: for a named option instead of a number: the admissible names
    choices: tuple[str, ...] | None = None

    def check(self, value, where: str):
        if self.choices is not None:
            if value not in self.choices:
                raise ConfigError(f"{where}: '{self.name}' = {value!r} is not one of {', '.join(self.choices)}")
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: '{self.name}' must be a number [{self.unit}], got {value!r}")
        value = float(value)
        low_ok = value >= self.lower if self.lower_inclusive else value > self.lower
        if not (math.isfinite(value) and low_ok and value <= self.upper):
            lo = "[" if self.lower_inclusive else "("
            raise ConfigError(f"{where}: '{self.name}' = {value} [{self.unit}] is outside its physical range "
                              f"{lo}{self.lower}, {self.upper}]")
        return value


@dataclass(frozen=True)
class FitSpec:
    """How ``diagnose`` identifies an effect: read from the effect class, built-in or a user's (``FitSpec.of``).

    An effect class declares, all optional (values in the parameters' units):
    ``fit_parameters`` (names to identify; default every numeric parameter), ``fit_start``
    ({name: start value}; also the value of a parameter config/effects.yaml does not give),
    ``fit_null`` ({name: value at which the effect vanishes}: the nominal run then doubles as the
    sensitivity run), ``fit_simulation`` (overrides of ``simulation`` for its identification runs,
    e.g. looser tolerances), ``fit_chaotic`` (True when its runs do not reproduce in time, e.g.
    impacts: it is fitted on the low-passed residual) and ``fit_significant`` ({name: smallest |value|
    worth reporting}: a fit below it on every parameter named is physically negligible and is not
    selected, however strong the statistics; default none: statistical significance only) and
    ``fit_grid`` ({name: values}: for a parameter that sets a frequency, whose residual has a minimum
    every few per cent of it (a vibration's phase), so that a linearisation from one start ends in the
    nearest of them: diagnose runs each value, the others at their start, and starts from the best;
    ``fit_rel_step`` then sets the sensitivity runs' step below the grid's spacing; a float, or
    {name: step} per parameter), ``fit_grid_refine`` ({name: k}: at most k line-search runs between the
    best grid value's neighbours, in log scale, for a valley narrower than a grid affordable in runs),
    ``fit_grid_channels`` (the grid runs only when one of these channels' low-passed residual on
    the nominal model stands out of its noise: an effect that must show there is absent otherwise,
    and a whole-library diagnosis does not pay for its grid), ``fit_screen_channels`` (the same test for
    the whole candidate: where none of these channels stands out of its noise on the nominal model, low-passed
    for a chaotic effect, the candidate is ruled out before any run; where none is measured, it is tried),
    ``fit_grid_fixed``
    ({name: value} those parameters keep in the grid's runs, e.g. a part of the effect that moves the
    grid's minima little and would make each run slow) and ``fit_when_stated`` (names fitted only where
    their start value is nonzero: a part of the effect that is off unless the model states it), with
    ``fit_try_stated`` ({name: value}: where the model does not state such a part and the effect, fitted
    without it, comes first but leaves a channel above its noise, diagnose tries the effect again with
    the part stated at that value and fitted too, from the first form's fit, and keeps the better form;
    ``fit_try_stated_simulation``: ``simulation`` overrides for that second form's runs, e.g. a fast analysis,
    and ``fit_try_stated_keep``: the parameters that fast fit gets right, from which that form is fitted again
    on the effect's own analysis where it leaves a channel above its noise, the others from their start;
    ``fit_try_stated_polish_from`` ({name: value}: only where the fast fit puts one of these at or above it,
    e.g. where the stretch is large enough for the fast analysis' error to matter)), ``fit_stated_resolution``
    ({name: value}: parameters of the model's resolution, not fitted, that every form with a ``fit_when_stated`` part
    on takes, the model's or tried, where the model's value of the first name is below its value here: the part
    may need a finer model than the rest, e.g. stretching rods more elements) and ``fit_unexplained_hint``
    (a note, formatted with the fitted parameters, that diagnose adds where the effect is selected and the verdict
    is "unexplained": what the effect's own model may leave, e.g. its discretisation, and what to change).
    """

    parameters: tuple[str, ...]
    start: Mapping[str, float] = field(default_factory=dict)
    null: Mapping[str, float] = field(default_factory=dict)
    simulation: Mapping[str, float] = field(default_factory=dict)
    chaotic: bool = False
    #: forward-difference step of the sensitivity runs, relative to the start value
    rel_step: float = 0.2
    significant: Mapping[str, float] = field(default_factory=dict)
    grid: Mapping[str, tuple] = field(default_factory=dict)
    grid_fixed: Mapping[str, float] = field(default_factory=dict)
    when_stated: tuple[str, ...] = ()
    #: per-parameter forward-difference steps, relative (overrides rel_step for the names it gives)
    rel_steps: Mapping[str, float] = field(default_factory=dict)
    grid_refine: Mapping[str, int] = field(default_factory=dict)
    grid_channels: tuple[str, ...] = ()
    screen_channels: tuple[str, ...] = ()
    try_stated: Mapping[str, float] = field(default_factory=dict)
    try_stated_simulation: Mapping[str, object] = field(default_factory=dict)
    try_stated_keep: tuple[str, ...] = ()
    try_stated_polish_from: Mapping[str, float] = field(default_factory=dict)
    unexplained_hint: str = ""
    stated_resolution: Mapping[str, float] = field(default_factory=dict)
    #: {name: (low, high)} on the diagnosed robot, from the effect's ``fit_limits`` (``diagnose`` sets it)
    limits: Mapping[str, tuple[float, float]] = field(default_factory=dict)

    def step_of(self, name: str) -> float:
        """The relative forward-difference step of parameter name."""
        return float(self.rel_steps.get(name, self.rel_step))

    def at_stated_resolution(self, params: Mapping[str, float]) -> dict:
        """params, with ``stated_resolution`` where a ``when_stated`` part is on in them and the first name's value is
        below the resolution's (see the class docstring); else params unchanged."""
        res = self.stated_resolution
        if not res or not any(float(params.get(p, 0.0)) != 0.0 for p in self.when_stated):
            return dict(params)
        first = next(iter(res))
        if float(params.get(first, 0.0)) >= res[first]:
            return dict(params)
        return {**params, **res}

    def negligible(self, values: Mapping[str, float]) -> bool:
        """Whether fitted values are below the smallest size worth reporting on every parameter that declares one."""
        named = [n for n in self.significant if n in values]
        return bool(named) and all(abs(float(values[n])) < self.significant[n] for n in named)

    @classmethod
    def of(cls, effect: type[Effect]) -> FitSpec:
        """The fit settings an effect class declares (its ``fit_*`` attributes, defaults where absent)."""
        names = getattr(effect, "fit_parameters", None)
        if names is None:
            names = tuple(p.name for p in effect.parameters if p.choices is None)
        step = getattr(effect, "fit_rel_step", 0.2)
        steps = {n: float(v) for n, v in step.items()} if hasattr(step, "items") else {}
        return cls(tuple(names), dict(getattr(effect, "fit_start", None) or {}),
                   dict(getattr(effect, "fit_null", None) or {}), dict(getattr(effect, "fit_simulation", None) or {}),
                   bool(getattr(effect, "fit_chaotic", False)), 0.2 if steps else float(step),
                   significant={n: float(v) for n, v in (getattr(effect, "fit_significant", None) or {}).items()},
                   grid={n: tuple(float(x) for x in v) for n, v in (getattr(effect, "fit_grid", None) or {}).items()},
                   rel_steps=steps,
                   grid_refine={n: int(k) for n, k in (getattr(effect, "fit_grid_refine", None) or {}).items()},
                   grid_channels=tuple(getattr(effect, "fit_grid_channels", None) or ()),
                   screen_channels=tuple(getattr(effect, "fit_screen_channels", None) or ()),
                   grid_fixed={n: float(v) for n, v in (getattr(effect, "fit_grid_fixed", None) or {}).items()},
                   when_stated=tuple(getattr(effect, "fit_when_stated", None) or ()),
                   try_stated={n: float(v) for n, v in (getattr(effect, "fit_try_stated", None) or {}).items()},
                   try_stated_simulation=dict(getattr(effect, "fit_try_stated_simulation", None) or {}),
                   try_stated_keep=tuple(getattr(effect, "fit_try_stated_keep", None) or ()),
                   try_stated_polish_from={n: float(v) for n, v in
                                           (getattr(effect, "fit_try_stated_polish_from", None) or {}).items()},
                   unexplained_hint=str(getattr(effect, "fit_unexplained_hint", None) or ""),
                   stated_resolution={n: float(v) for n, v in
                                      (getattr(effect, "fit_stated_resolution", None) or {}).items()})


class Effect(abc.ABC):
    """Base class of every physical effect the plant can switch on (see the module docstring)."""

    #: key under ``effects:`` in config, and the name used by diagnose
    name: ClassVar[str]
    #: declared parameters; config must give each (defaults live in config/effects.yaml)
    parameters: ClassVar[tuple[Parameter, ...]] = ()
    #: evaluation order in a step: effects producing joint forces (clearance) before consumers (friction)
    order: ClassVar[int] = 50
    #: one line for reports and for diagnose's ranking
    summary: ClassVar[str] = ""
    #: reads ``state.joint_forces``: the plant then computes every joint's reaction force first
    uses_joint_forces: ClassVar[bool] = False
    #: acts on what the sensors report (``measured``), not on the dynamics: generalized_force stays zero
    acts_on_measurement: ClassVar[bool] = False

    def __init__(self, params: Mapping | None = None, *, where: str | None = None):
        where = where or f"effects.{self.name}"
        params = dict(params or {})
        known = {p.name for p in self.parameters}
        unknown = sorted(set(params) - known)
        if unknown:
            raise ConfigError(f"{where}: unknown parameter '{unknown[0]}' (known: {', '.join(sorted(known)) or 'none'})")
        missing = [p.name for p in self.parameters if p.name not in params]
        if missing:
            raise ConfigError(f"{where}: missing parameter '{missing[0]}'")
        self.params = {p.name: p.check(params[p.name], where) for p in self.parameters}
        self.stats: dict = {}
        self._validate(where)

    def _validate(self, where: str) -> None:
        """Cross-parameter checks (e.g. mu_dynamic <= mu_static); raise ConfigError naming the key."""

    def configure(self, spec: ModelSpec) -> None:
        """Change the model structure before it is built. Most effects only add forces and change nothing here."""

    def bind(self, model: Any) -> None:
        """Cache indices into the built model (called once, after the build)."""
        self.model = model

    def initial_state(self, y0: np.ndarray, start: StartContext) -> np.ndarray:
        """Start state [q_u, v_u] of the free coordinates; most effects start where the ideal model does."""
        return y0

    @abc.abstractmethod
    def generalized_force(self, state: PlantState) -> np.ndarray:
        """Generalized force [N, N m] of length model.nv that this effect adds at ``state``."""

    def compiled_terms(self) -> dict | None:
        """The effect's force in the kinds the compiled dynamic analysis knows (plant/compiled.py), or None:
        then a plant with this effect is integrated by the reference path (correct, some 50 times slower).
        Kinds: ``contact`` (a ball in its socket: law and constants), ``preload`` (springs between ball pairs),
        ``joint_friction`` (the spherical joints' Coulomb-Stribeck torque), ``coordinate_springs``
        ((v indices, stiffness, damping): linear spring-dampers on coordinates). {}: no force at all."""
        return {} if self.acts_on_measurement else None

    def rigid_loads(self, motion: RigidMotion) -> RigidLoads | None:
        """The effect's loads on the rigid robot at every sample of ``motion`` (kinematic analysis), or None
        when it has none (it only changes the model in ``configure``, or acts on the measurement).
        Not implemented: the effect needs the dynamic analysis (the plant integrates)."""
        raise NotImplementedError

    @classmethod
    def fit_limits(cls, robot: RobotParams) -> dict[str, tuple[float, float]]:
        """{name: (low, high)}: where a fitted parameter's physical range on ``robot`` is narrower than its
        ``Parameter``'s (a payload error cannot leave the robot without a payload); diagnose fits within both.
        Default: none."""
        return {}

    @classmethod
    def in_kinematic_analysis(cls) -> bool:
        """Whether the effect takes part in the kinematic analysis (it implements ``rigid_loads``)."""
        return cls.rigid_loads is not Effect.rigid_loads

    def measured(self, channel: str, values: np.ndarray) -> np.ndarray:
        """What the sensor of ``channel`` (a name of ``contract.CHANNELS``) reports for the true ``values``
        ((N,) or (N, 3), the channel's unit). Default: the truth (an effect on the dynamics only)."""
        return values

    def true_motion(self, command):
        """The motion that the sensors read as ``command`` (a ``JointCommand`` rebuilt from the measured motor
        angles, when no command was recorded): ``measured`` undone on the motor angles. Default: the command
        itself (an effect that leaves the motor angles as they are)."""
        return command

    def report(self) -> dict:
        return {"parameters": dict(self.params), **self.stats}


# -- registry -----------------------------------------------------------------------------------
EFFECTS: dict[str, type[Effect]] = {}


def register(cls: type[Effect]) -> type[Effect]:
    """Class decorator: make an Effect subclass available under its ``name``."""
    if not (isinstance(cls, type) and issubclass(cls, Effect)):
        raise TypeError(f"{cls!r} is not an Effect subclass")
    EFFECTS[cls.name] = cls
    return cls


def load_plugin(spec: str) -> None:
    """Import a user's effect module (dotted name or .py file); its @register calls add it."""
    path = Path(spec)
    try:
        if path.suffix == ".py":
            if not path.is_file():
                raise ConfigError(f"plugins: no such file {path}")
            mod_spec = importlib.util.spec_from_file_location(f"delta_twin_plugin_{path.stem}", path)
            module = importlib.util.module_from_spec(mod_spec)
            mod_spec.loader.exec_module(module)
        else:
            importlib.import_module(spec)
    except ConfigError:
        raise
    except Exception as exc:  # a user's module failing to import is a config problem of theirs
        raise ConfigError(f"plugins: cannot load effect module '{spec}': {exc}") from exc


#: modules of this package that hold the interface and the registry, not effects
_INTERFACE_MODULES = frozenset({"base"})


def _builtin_modules() -> tuple[str, ...]:
    """Every effect module of this package, found on disk at each lookup (a directory listing: cheap), so
    that adding one needs no list to edit, nor a reinstall."""
    package = importlib.import_module(__package__)
    return tuple(sorted(m.name for m in pkgutil.iter_modules(package.__path__)
                        if m.name not in _INTERFACE_MODULES and not m.name.startswith("_")))


def _load_builtins() -> None:
    """Import the built-in effect modules; their ``@register`` adds them, exactly as a user's module does."""
    for mod in _builtin_modules():
        importlib.import_module(f"{__package__}.{mod}")


def builtin_effects() -> dict[str, type[Effect]]:
    """The effects that ship with delta_twin: those registered from a module of this package."""
    _load_builtins()
    return {n: cls for n, cls in EFFECTS.items() if cls.__module__.startswith(f"{__package__}.")}


def _load_entry_points() -> None:
    from importlib.metadata import entry_points

    for ep in entry_points(group="delta_twin.effects"):
        if ep.name not in EFFECTS:
            cls = ep.load()
            register(cls)


def effect_class(name: str) -> type[Effect]:
    _load_builtins()
    if name not in EFFECTS:
        _load_entry_points()
    if name not in EFFECTS:
        raise ConfigError(f"effects: unknown effect '{name}' (known: {', '.join(sorted(EFFECTS))})")
    return EFFECTS[name]


def available_effects() -> dict[str, type[Effect]]:
    """Every effect known: built in, from entry points, and registered by loaded plugins."""
    _load_builtins()
    _load_entry_points()
    return dict(EFFECTS)


def build_effects(cfg) -> list[Effect]:
    """The effects a ``Config`` switches on, each with its full parameter set, in evaluation order."""
    for plugin in cfg.plugins:
        load_plugin(plugin)
    effects = [effect_class(e.name)(dict(e.parameters)) for e in cfg.effects]
    return sorted(effects, key=lambda e: e.order)
