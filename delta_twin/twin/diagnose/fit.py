"""One candidate effect's (or a group's) parameters, identified with the plant in the loop, in few runs.

What is fitted is what the effect class declares (``delta_twin.effects.FitSpec``: its
``fit_*`` attributes). Parameters are fitted scaled by their start values (u = theta / scale).

* ``grid_start``: for a parameter the effect declares a grid of (``fit_grid``: one that sets a
  frequency), one run per value, the start moved to the best (the linearisation then starts in
  the right valley of a residual that has one every few per cent of a frequency).
* ``linearise``: one run at the start values theta0 and the sensitivity J: the secant to the
  nominal run where the effect has a null value and one parameter (exact for effects linear in
  their parameter), else one forward-difference run per parameter (step ``rel_step``, 20 %).
* ``linear_step``: the bounded linear least-squares step from there (bounds from the effect's
  ``Parameter`` ranges).
* ``verify``: one run at the fitted values: the true residual after and the criterion.
* ``refine``: ``scipy.optimize.least_squares`` on real plant runs, at most ``max_runs`` of them
  (one for an effect whose run evaluates its equations of motion more than EXPENSIVE_RUN_EVALUATIONS =
  10 000 times: clearance, stretching rods), with the
  Jacobian kept up to date by Broyden rank-one updates (no further difference runs).

Uncertainty: cov = s^2 (J^T J)^-1 with J the (Broyden-updated) weighted Jacobian at the solution
and s^2 = RSS_w / (N - k).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from scipy.optimize import least_squares, lsq_linear

from delta_twin.core.errors import DeltaTwinError
from delta_twin.effects import FitSpec
from delta_twin.twin.diagnose.objective import Objective
from delta_twin.twin.diagnose.runner import Runner, merge_simulation
from delta_twin.twin.residuals import NOISE_STOP, noise_limit

#: a candidate whose run evaluates its equations of motion more often is refined with at most
#: EXPENSIVE_REFINE_RUNS runs. CHOSEN: a count, not a wall time, so that a diagnosis does not depend on the
#: machine or its load; measured on the 0.22 s record at 1 kHz: rigid joints (kinematic) ~200, the linearised
#: rods 21, rods integrated ~3 700 (axially rigid) and ~18 000 (stretching), clearance 32 000-64 000
EXPENSIVE_RUN_EVALUATIONS = 10_000
EXPENSIVE_REFINE_RUNS = 1
#: [s] what EXPENSIVE_RUN_EVALUATIONS came to on this project's 2-core machine (the rule's earlier form, a wall
#: time; kept for scripts that read it)
EXPENSIVE_RUN_S = 5.0


def evaluations(model) -> int:
    """How often a run evaluated its equations of motion (its ModelSamples' info; 0 where not reported)."""
    return int((getattr(model, "info", None) or {}).get("n_evaluations") or 0)


@dataclass
class Candidate:
    """One effect's fit: what diagnose learned about it."""

    name: str
    spec: FitSpec
    params: dict                       # full parameter set (start values + fitted)
    fitted: tuple[str, ...]
    scale: np.ndarray                  # parameter scales (fit in theta / scale)
    bounds: tuple[np.ndarray, np.ndarray]
    theta0: np.ndarray                 # start values / scale
    offset: np.ndarray | None = None   # model vector at theta0 minus the nominal one
    J: np.ndarray | None = None        # d(model vector)/d(theta / scale)
    theta: np.ndarray | None = None    # fitted values / scale
    std: np.ndarray | None = None      # 1-sigma, in the parameters' units
    residual: np.ndarray | None = None  # weighted, after (alone on the nominal model)
    criterion: float = math.inf
    rms_after: dict = field(default_factory=dict)
    run_s: float = 0.0
    run_evaluations: int = 0           # of the equations of motion, in the costliest of its start/sensitivity runs
    runs: int = 0
    predicted: bool = False
    screened: bool = False             # ruled out before any run (screened_out): criterion that of the nominal model
    note: str = ""

    def parameters(self, u=None) -> dict:
        """The full parameter set at scaled fitted values u (default: the fit)."""
        u = self.theta if u is None else u
        p = dict(self.params)
        p.update({n: float(v) for n, v in zip(self.fitted, np.asarray(u) * self.scale)})
        return p

    @property
    def values(self) -> np.ndarray:
        """The fitted parameters in their units."""
        return self.theta * self.scale


def start_parameters(cls, cfg, spec: FitSpec) -> dict:
    """What config states for the effect (its defaults, or a user's ``enabled: false`` entry), then the class's fit_start."""
    params = cfg.effect_parameters(cls.name)
    params.update(spec.start)
    return params


def bounds(cls, names: Sequence[str], scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The scaled bounds of the fitted parameters, from the class's ``Parameter`` ranges."""
    by_name = {p.name: p for p in cls.parameters}
    lo, hi = [], []
    for n, s in zip(names, scale):
        p = by_name[n]
        low = p.lower if np.isfinite(p.lower) else -np.inf
        if not p.lower_inclusive and np.isfinite(low):
            low = low + 1e-9 * s
        lo.append(low / s)
        hi.append((p.upper if np.isfinite(p.upper) else np.inf) / s)
    return np.array(lo), np.array(hi)


def linear_step(r: np.ndarray, J: np.ndarray, u0: np.ndarray, bounds) -> np.ndarray:
    """argmin_u |r - J (u - u0)| within bounds (u0 clipped into them)."""
    lo, hi = bounds
    if not np.all(np.isfinite(J)) or not np.any(J):
        return np.clip(u0, lo, hi)
    res = lsq_linear(J, r + J @ u0, bounds=(lo, hi), method="bvls" if J.shape[1] < 10 else "trf")
    return res.x


def parameter_std(J: np.ndarray, residual: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """1-sigma of the parameters: s^2 (J^T J)^-1, s^2 = RSS / (N - k); infinite where the data do not see one."""
    n, k = J.shape
    s2 = float(residual @ residual) / max(n - k, 1)
    seen = np.linalg.norm(J, axis=0) > 0
    std = np.full(k, np.inf)
    if seen.any():
        Js = J[:, seen]
        try:
            cov = np.linalg.inv(Js.T @ Js) * s2
            std[seen] = np.sqrt(np.clip(np.diag(cov), 0, None))
        except np.linalg.LinAlgError:
            pass
    return std * scale


def lowpassed_columns(obj: Objective, J: np.ndarray) -> np.ndarray:
    """J with each column low-passed (the sensitivities of the low-passed residual)."""
    return np.column_stack([obj.lowpass(J[:, j]) for j in range(J.shape[1])])


def split_theta(u: np.ndarray, group: Sequence[Candidate]) -> list[np.ndarray]:
    """A group's stacked scaled parameters, split per candidate."""
    out, k = [], 0
    for c in group:
        out.append(u[k:k + len(c.fitted)])
        k += len(c.fitted)
    return out


def effects_of(group: Sequence[Candidate], thetas: Sequence[np.ndarray]) -> dict:
    """{effect: full parameter set} of a group at its scaled values."""
    return {c.name: c.parameters(th) for c, th in zip(group, thetas)}


def stands_out(channels: Sequence[str], obj: Objective, r_base: np.ndarray, lowpassed: bool = True) -> bool | None:
    """Whether one of ``channels`` stands out of its noise (NOISE_STOP, ``noise_limit``) in the nominal model's
    residual r_base, low-passed or as it is; None where none of them is measured."""
    sizes = obj.block_sizes()
    if lowpassed:
        ratios, floor = obj.lowpass_ratio(r_base), obj.lowpass_noise()
    else:
        ratios = obj.block_ratio(r_base)
        floor = dict.fromkeys(ratios, 1.0)
    judged = [key for key in ratios if key.split(".")[0] in channels]
    if not judged:
        return None
    return any(ratios[key] > noise_limit(NOISE_STOP, sizes[key]) * floor[key] for key in judged)


def _grid_worthwhile(c: Candidate, obj: Objective, r_base: np.ndarray | None) -> bool:
    """Whether the grid is worth its runs: no ``grid_channels`` declared, or one of them stands out of its
    noise in the nominal model's low-passed residual r_base."""
    if not c.spec.grid_channels or r_base is None:
        return True
    return bool(stands_out(c.spec.grid_channels, obj, r_base))


def screened_out(c: Candidate, obj: Objective, r_base: np.ndarray) -> bool:
    """Whether the candidate is ruled out before any run (``FitSpec.screen_channels``): it declares channels it
    must show on, some of them are measured, and none stands out of its noise on the nominal model (low-passed
    for a chaotic effect)."""
    if not c.spec.screen_channels:
        return False
    return stands_out(c.spec.screen_channels, obj, r_base, lowpassed=c.spec.chaotic) is False


def grid_start(c: Candidate, runner: Runner, obj: Objective, y0: np.ndarray | None = None) -> None:
    """Move theta0 to the best value of each declared grid (one run per value, the others at their start),
    then, where declared, refine it by golden-section runs between its neighbours (in log scale).

    With another fitted parameter that has a null value (the effect's size, such as the clearance's gap)
    and the nominal model vector y0, each grid run is scored after the best scaling of its deviation from
    the nominal model (the size profiled out, as if the deviation were linear in it), and that size's start
    moves with the best: at a wrong size the raw residual favours the grid value that deviates least
    (the stiffest preload), not the right one."""
    r_base = None if y0 is None else obj.data - y0
    if not _grid_worthwhile(c, obj, r_base):
        return
    sim = dict(c.spec.simulation)
    sizes = [i for i, n in enumerate(c.fitted) if n in c.spec.null and n not in c.spec.grid]
    k_size = sizes[0] if sizes and r_base is not None else None
    for name, values in c.spec.grid.items():
        if name not in c.fitted or not values:
            continue
        j = c.fitted.index(name)
        tried: dict[float, float] = {}
        gains: dict[float, float] = {}

        def rss_at(v: float) -> float:
            u = c.theta0.copy()
            u[j] = float(v) / c.scale[j]
            runs0 = runner.runs
            model, _dt = runner.run({c.name: {**c.parameters(u), **c.spec.grid_fixed}}, sim,
                                    f"{c.name}: {name} = {v:.4g} (grid)")
            c.runs += runner.runs - runs0
            r = obj.data - obj.vector(model)
            if c.spec.chaotic:          # what its fit sees: the low-passed residual
                r = obj.lowpass(r)
            gain = 1.0
            if k_size is not None:
                base = obj.lowpass(r_base) if c.spec.chaotic else r_base
                dev = base - r                           # the run's deviation from the nominal model
                dd = float(dev @ dev)
                if dd > 0:
                    gain = max(float(base @ dev) / dd, 0.0)
                    r = base - gain * dev
            tried[float(v)], gains[float(v)] = float(r @ r), gain
            return tried[float(v)]

        inside = [float(v) for v in values
                  if c.bounds[0][j] <= float(v) / c.scale[j] <= c.bounds[1][j]]
        for v in inside:
            rss_at(v)
        if not tried:
            continue
        best = min(tried, key=tried.get)
        k = c.spec.grid_refine.get(name, 0)
        i = inside.index(best)
        if k and best > 0 and 0 < i < len(inside) - 1:
            lo = inside[i - 1] if inside[i - 1] > 0 else best / 2
            best = _golden(rss_at, lo, inside[i + 1], best, tried[best], k)
            best = min(tried, key=tried.get)
        c.theta0 = c.theta0.copy()
        c.theta0[j] = best / c.scale[j]
        if k_size is not None:                          # the size at the best's scaling, within its bounds
            null = c.spec.null[c.fitted[k_size]] / c.scale[k_size]
            size = null + gains[best] * (c.theta0[k_size] - null)
            lo_b, hi_b = c.bounds[0][k_size], c.bounds[1][k_size]
            c.theta0[k_size] = float(np.clip(size, lo_b, hi_b)) if size > lo_b else c.theta0[k_size]


def _golden(f, a: float, b: float, x: float, fx: float, k: int) -> float:
    """k golden-section evaluations of f in log scale on [a, b] around the best point x known so far."""
    la, lb, lx = math.log(a), math.log(b), math.log(x)
    g = (math.sqrt(5.0) - 1.0) / 2.0
    for _ in range(k):
        # probe the larger side of the bracket, at the golden ratio from x
        ly = lx + (1 - g) * (lb - lx) if lb - lx > lx - la else lx - (1 - g) * (lx - la)
        fy = f(math.exp(ly))
        if fy < fx:
            (la, lb) = (lx, lb) if ly > lx else (la, lx)
            lx, fx = ly, fy
        else:
            (la, lb) = (la, ly) if ly > lx else (ly, lb)
    return math.exp(lx)


def linearise(c: Candidate, runner: Runner, obj: Objective, y0: np.ndarray) -> None:
    """Run at theta0 and the sensitivities: the secant to the nominal run if possible, else forward differences.

    A declared grid (``grid_start``) first moves theta0 to its best value."""
    sim = dict(c.spec.simulation)
    grid_runs = 0
    if c.spec.grid:
        grid_start(c, runner, obj, y0)
        grid_runs = c.runs
    runs0 = runner.runs
    model, dt = runner.run({c.name: c.parameters(c.theta0)}, sim, f"{c.name}: start values")
    y_start = obj.vector(model)
    c.offset = y_start - y0
    c.run_s = dt
    c.run_evaluations = evaluations(model)
    c.runs = grid_runs + runner.runs - runs0   # plant runs actually made (an effect on the measurement makes none)
    cols = []
    for j, name in enumerate(c.fitted):
        u = c.theta0.copy()
        if name in c.spec.grid and u[j] == 0 and c.bounds[0][j] >= 0:
            # the grid chose the bound 0 (clearance: no preload, the balls rattle): the parameter stays
            # there; a step off it would change the regime, not the value
            c.bounds = (c.bounds[0].copy(), c.bounds[1].copy())
            c.bounds[1][j] = c.bounds[0][j] + 1e-12
            cols.append(np.zeros_like(y_start))
            continue
        if name in c.spec.null and u[j] != c.spec.null[name] / c.scale[j]:
            # the effect vanishes at its null value whatever the others are: the nominal run is the secant's end
            cols.append(c.offset / (u[j] - c.spec.null[name] / c.scale[j]))
            continue
        h = c.spec.step_of(name) * (abs(u[j]) if u[j] != 0 else 1.0)
        if u[j] + h > c.bounds[1][j]:
            h = -h
        u[j] += h
        runs0 = runner.runs
        m, dt = runner.run({c.name: c.parameters(u)}, sim, f"{c.name}: sensitivity to {name}")
        c.run_s = max(c.run_s, dt)
        c.run_evaluations = max(c.run_evaluations, evaluations(m))
        c.runs += runner.runs - runs0
        cols.append((obj.vector(m) - y_start) / h)
    c.J = np.column_stack(cols)


def verify(c: Candidate, runner: Runner, obj: Objective) -> None:
    """One run at the candidate's fitted values: its true residual and criterion."""
    runs0 = runner.runs
    model, _ = runner.run({c.name: c.parameters(c.theta)}, dict(c.spec.simulation), f"{c.name}: fitted")
    c.runs += runner.runs - runs0
    c.residual = obj.data - obj.vector(model)
    c.criterion = obj.bic(c.residual, len(c.fitted))
    c.predicted = False
    c.note = ""


def refine(group: list[Candidate], runner: Runner, obj: Objective, max_runs: int,
           thetas: list[np.ndarray] | None = None, J: np.ndarray | None = None):
    """least_squares on real plant runs of the nominal model + group; Broyden-updated Jacobian.

    Updates a single candidate in place; returns (thetas, residual, criterion, model).
    """
    thetas = [c.theta for c in group] if thetas is None else thetas
    sizes = [len(c.fitted) for c in group]
    u0 = np.concatenate(thetas)
    lo = np.concatenate([c.bounds[0] for c in group])
    hi = np.concatenate([c.bounds[1] for c in group])
    u0 = np.clip(u0, lo, hi)
    sim = merge_simulation([c.spec for c in group])
    chaotic = any(c.spec.chaotic for c in group)
    if max(c.run_evaluations for c in group) > EXPENSIVE_RUN_EVALUATIONS:
        max_runs = min(max_runs, EXPENSIVE_REFINE_RUNS)
    J = np.column_stack([c.J for c in group]) if J is None else J
    Jw = lowpassed_columns(obj, J) if chaotic else J
    models: dict = {}
    runs0 = runner.runs

    def raw(u):
        key = tuple(np.round(u, 12))
        if key not in models:
            model, _ = runner.run(effects_of(group, split_theta(u, group)), sim,
                                  " + ".join(c.name for c in group) + ": refining")
            models[key] = (obj.data - obj.vector(model), model, np.array(u, dtype=float))
        return models[key][:2]

    def fun(u):
        r = raw(u)[0]
        return obj.lowpass(r) if chaotic else r

    state = {"u": None, "f": None, "J": Jw.copy()}

    def jac(u):
        f = fun(u)
        if state["u"] is not None:
            s = u - state["u"]
            if s @ s > 0:
                dmodel = state["f"] - f                 # residual = data - model
                state["J"] = state["J"] + np.outer(dmodel - state["J"] @ s, s) / (s @ s)
        state["u"], state["f"] = u.copy(), f
        return -state["J"]

    try:
        least_squares(fun, u0, jac=jac, bounds=(lo, hi), method="trf", max_nfev=max_runs + 1,
                      ftol=1e-3, xtol=1e-3, gtol=1e-8)
    except DeltaTwinError:
        if not models:
            raise
    # the best real run seen (least_squares may end on a rejected trial)
    u = models[min(models, key=lambda k: float(np.sum(fun(np.array(k)) ** 2)))][2]
    r, model = raw(u)
    bic = obj.bic(r, int(sum(sizes)))
    Jfinal = state["J"] if not chaotic else J
    if len(group) == 1:
        c = group[0]
        c.theta, c.residual, c.criterion = u, r, bic
        c.J = Jfinal if not chaotic else c.J
        c.std = parameter_std(c.J if not chaotic else Jw, fun(u), c.scale)
        c.runs += runner.runs - runs0
        c.predicted = False
    return split_theta(u, group), r, bic, model
