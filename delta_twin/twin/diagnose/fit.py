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
  (one for an effect whose run takes more than EXPENSIVE_RUN_S = 5 s: clearance), with the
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

#: [s] a candidate whose run takes longer is refined with at most EXPENSIVE_REFINE_RUNS runs
EXPENSIVE_RUN_S = 5.0
EXPENSIVE_REFINE_RUNS = 1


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
    runs: int = 0
    predicted: bool = False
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


def grid_start(c: Candidate, runner: Runner, obj: Objective) -> None:
    """Move theta0 to the best value of each declared grid (one run per value, the others at their start)."""
    sim = dict(c.spec.simulation)
    for name, values in c.spec.grid.items():
        if name not in c.fitted or not values:
            continue
        j = c.fitted.index(name)
        best, best_rss = None, math.inf
        for v in values:
            u = c.theta0.copy()
            u[j] = float(v) / c.scale[j]
            if not c.bounds[0][j] <= u[j] <= c.bounds[1][j]:
                continue
            runs0 = runner.runs
            model, dt = runner.run({c.name: {**c.parameters(u), **c.spec.grid_fixed}}, sim,
                                   f"{c.name}: {name} = {v:.4g} (grid)")
            c.runs += runner.runs - runs0
            r = obj.data - obj.vector(model)
            rss = float(r @ r)
            if rss < best_rss:
                best, best_rss = u[j], rss
        if best is not None:
            c.theta0 = c.theta0.copy()
            c.theta0[j] = best


def linearise(c: Candidate, runner: Runner, obj: Objective, y0: np.ndarray) -> None:
    """Run at theta0 and the sensitivities: the secant to the nominal run if possible, else forward differences.

    A declared grid (``grid_start``) first moves theta0 to its best value."""
    sim = dict(c.spec.simulation)
    grid_runs = 0
    if c.spec.grid:
        grid_start(c, runner, obj)
        grid_runs = c.runs
    runs0 = runner.runs
    model, dt = runner.run({c.name: c.parameters(c.theta0)}, sim, f"{c.name}: start values")
    y_start = obj.vector(model)
    c.offset = y_start - y0
    c.run_s = dt
    c.runs = grid_runs + runner.runs - runs0   # plant runs actually made (an effect on the measurement makes none)
    if len(c.fitted) == 1 and c.fitted[0] in c.spec.null:
        u_null = c.spec.null[c.fitted[0]] / c.scale[0]
        c.J = (c.offset / (c.theta0[0] - u_null))[:, None]
        return
    cols = []
    for j, name in enumerate(c.fitted):
        u = c.theta0.copy()
        h = c.spec.rel_step * (abs(u[j]) if u[j] != 0 else 1.0)
        if u[j] + h > c.bounds[1][j]:
            h = -h
        u[j] += h
        runs0 = runner.runs
        m, dt = runner.run({c.name: c.parameters(u)}, sim, f"{c.name}: sensitivity to {name}")
        c.run_s = max(c.run_s, dt)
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
    if max(c.run_s for c in group) > EXPENSIVE_RUN_S:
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
