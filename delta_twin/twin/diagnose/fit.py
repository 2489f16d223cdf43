"""One candidate effect's (or a group's) parameters, identified with the plant in the loop, in few runs.

What is fitted is what the effect class declares (``delta_twin.effects.FitSpec``: its
``fit_*`` attributes). Parameters are fitted scaled by their start values (u = theta / scale).

* ``grid_start``: for a parameter the effect declares a grid of (``fit_grid``: one that sets a
  frequency), one run per value, the start moved to the best (the linearisation then starts in
  the right valley of a residual that has one every few per cent of a frequency); a line search
  between its neighbours where declared; for a chaotic effect scored at GRID_LOWPASS_HZ, then at
  its own cut-off on FINE_GRID around that, with the effect's size profiled along.
* ``linearise``: one run at the start values theta0 and the sensitivity J: the secant to the
  nominal run where the effect has a null value and one parameter (exact for effects linear in
  their parameter), else one forward-difference run per parameter (step ``rel_step``, 20 %); for
  a chaotic effect held off its grid's bound (balls held by a preload), differences for all.
  A step whose run fits worse than the start run is not taken (``verify``, ``start_beats``).
* ``linear_step``: the bounded linear least-squares step from there (bounds from the effect's
  ``Parameter`` ranges).
* ``verify``: one run at the fitted values: the true residual after and the criterion.
* ``refine``: ``scipy.optimize.least_squares`` on real plant runs, at most ``max_runs`` of them
  (one for an effect whose run evaluates its equations of motion more than EXPENSIVE_RUN_EVALUATIONS =
  10 000 times: clearance, stretching rods), with the
  Jacobian kept up to date by Broyden rank-one updates (no further difference runs).

Uncertainty: cov = s^2 (J^T J)^-1 with J the (Broyden-updated) weighted Jacobian at the solution
and s^2 = RSS_w / (N - k); for a chaotic effect, fitted on the low-passed residual (its samples
correlated over the kernel and the impacts' low-frequency part), the same with each block's samples
counted by their autocorrelation time (``parameter_std``'s blocks).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
from scipy.optimize import least_squares, lsq_linear, minimize_scalar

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
#: CHOSEN: a group fitted jointly with held balls (clearance with a preload: smooth, in a valley +-1 % wide) gets this
#: many runs: the other effect moves the balls' loads, and one step leaves the preload off its valley. Measured
#: 2026-12-22 on the engine's held balls (0.1 mm, 1.5 kN) with +0.5 kg: one run, 1458 N and TB 41.5 -> 9.4 N m RMS;
#: four, 1497 N and 7.7 N m (a held run ~0.4 s here). What is left (7.3-7.7 N m on each drive, against 1.1-1.4 N m
#: with the held balls alone) is not traced; a guess: the engine's extra mass is a cylinder of its own inertia under
#: the platform that rocks in its gaps, ours a mass at the payload's centre
JOINT_HELD_REFINE_RUNS = 4
#: [s] what EXPENSIVE_RUN_EVALUATIONS came to on this project's 2-core machine (the rule's earlier form, a wall
#: time; kept for scripts that read it)
EXPENSIVE_RUN_S = 5.0
#: [Hz] cut-off at which a chaotic effect's grid runs (and the refinement between a grid's neighbours) are
#: scored. CHOSEN (issue 9, measured on the engine's held balls, 0.1 mm / 1.5 kN): at LOWPASS_HZ the preload's
#: valley is a few per cent wide (1.3 / 1.5 / 1.7 kN: 41 000 / 144 / 50 000), the platform's rocking in its gaps
#: (60-110 Hz) out of phase a little off it; at 10 Hz what is left is the balls' quasi-static place on their walls,
#: a valley some +-15 % wide (200 / 47 / 622) that a factor-2 grid brackets and a line search finds
GRID_LOWPASS_HZ = 10.0
#: the factor within which a grid run's profiled size (the gap) may move from its start. CHOSEN: unbounded, a
#: stiff preload with a gap five times the start (8 kN, 0.5 mm) fitted the quasi-static offset as well as the
#: truth's neighbours on the grid (570 against 1088 at 2 kN) and won; a factor 2 leaves the grid comparing
#: preloads at gaps near the one it runs (2 kN: 1088, 4 kN: 2373, 8 kN: 11 640), and the refinement moves on
GRID_SIZE_TRUST = 2.0
#: then, for a chaotic effect, runs at these multiples of the coarse bottom, each at the size the coarse search
#: profiled there (interpolated), scored at the fit's own cut-off (LOWPASS_HZ), the best taken. CHOSEN: the coarse
#: search puts the preload within 3-13 % (engine's held balls: 1.60 kN for 1.5 kN; our 0.12 mm / 700 N case:
#: 610 N, its 10 Hz valley flat from 600 to 700 N); at 50 Hz the rocking's valley is about +-1 % wide at a fixed
#: gap, and the linearisation (0.5 % differences in gap and preload) converges from 3 % off (engine: from
#: 0.0975 mm and 1457 N to 0.1001 mm and 1504 N, torques 99 % down); steps of 5 % put one run within that.
#: Where gap and preload trade along the quasi-static ridge the coarse search can be far off: for our 0.08 mm /
#: 1400 N the grid's earlier span, 0.85-1.15, ended on the ridge (0.120 mm, 2214 N: the truth at 0.63 x that;
#: torques 17-32 % down, "unexplained"); from 0.6 it finds 0.0797 mm and 1388 N, the torques 97 % down, in 12 runs
#: more (measured 2026-12-21; a held run costs ~0.4 s here). Above the bottom, steps of
#: 10 % to 1.65. The landing in a +-1 % valley depends on the points sampled: 5 % steps in log (1.05^k) with a
#: line search after put our 0.12 mm / 700 N case at 703 N with 4.5 N m of torque residual left (0.38 N m here)
FINE_GRID = (0.6, 0.65, 0.7, 0.75, 0.8, 0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.15, 1.25, 1.35, 1.45, 1.55, 1.65)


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
    unrunnable: str = ""               # why its fitted values could not be run (then never selected)
    run_s: float = 0.0
    run_evaluations: int = 0           # of the equations of motion, in the costliest of its start/sensitivity runs
    runs: int = 0
    predicted: bool = False
    screened: bool = False             # ruled out before any run (screened_out): criterion that of the nominal model
    start_residual: np.ndarray | None = None   # weighted, of the run at theta0 (linearise)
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


def bounds(cls, names: Sequence[str], scale: np.ndarray,
           limits: Mapping[str, tuple[float, float]] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The scaled bounds of the fitted parameters, from the class's ``Parameter`` ranges, narrowed to ``limits``
    ({name: (low, high)}: the robot's, ``FitSpec.limits``) where given."""
    by_name = {p.name: p for p in cls.parameters}
    limits = limits or {}
    lo, hi = [], []
    for n, s in zip(names, scale):
        p = by_name[n]
        low = p.lower if np.isfinite(p.lower) else -np.inf
        if not p.lower_inclusive and np.isfinite(low):
            low = low + 1e-9 * s
        high = p.upper if np.isfinite(p.upper) else np.inf
        if n in limits:
            low, high = max(low, float(limits[n][0])), min(high, float(limits[n][1]))
        lo.append(low / s)
        hi.append(high / s)
    return np.array(lo), np.array(hi)


def linear_step(r: np.ndarray, J: np.ndarray, u0: np.ndarray, bounds) -> np.ndarray:
    """argmin_u |r - J (u - u0)| within bounds (u0 clipped into them)."""
    lo, hi = bounds
    if not np.all(np.isfinite(J)) or not np.any(J):
        return np.clip(u0, lo, hi)
    res = lsq_linear(J, r + J @ u0, bounds=(lo, hi), method="bvls" if J.shape[1] < 10 else "trf")
    return res.x


def parameter_std(J: np.ndarray, residual: np.ndarray, scale: np.ndarray,
                  blocks: Sequence[slice] | None = None) -> np.ndarray:
    """1-sigma of the parameters; infinite where the data do not see one.

    blocks None (independent residual samples): s^2 (J^T J)^-1, s^2 = RSS / (N - k). blocks given (a
    low-passed residual, whose neighbouring samples are correlated): the sandwich
    A^-1 (sum over blocks of tau_b s_b^2 J_b^T J_b) A^-1, A = J^T J, with s_b^2 the block's mean square and
    tau_b its integrated autocorrelation time in samples (``autocorrelation_time``): a block of n correlated
    samples weighs as n / tau_b independent ones.
    """
    n, k = J.shape
    seen = np.linalg.norm(J, axis=0) > 0
    std = np.full(k, np.inf)
    if seen.any():
        Js = J[:, seen]
        try:
            inv = np.linalg.inv(Js.T @ Js)
            if blocks is None:
                cov = inv * (float(residual @ residual) / max(n - k, 1))
            else:
                inflation = n / max(n - k, 1)
                middle = sum(autocorrelation_time(residual[sl]) * float(np.mean(residual[sl] ** 2)) * inflation
                             * (Js[sl].T @ Js[sl]) for sl in blocks if sl.stop > sl.start)
                cov = inv @ middle @ inv
            std[seen] = np.sqrt(np.clip(np.diag(cov), 0, None))
        except np.linalg.LinAlgError:
            pass
    return std * scale


def autocorrelation_time(x: np.ndarray) -> float:
    """Integrated autocorrelation time [samples] of a series, 1 + 2 sum_k rho_k (about zero: an offset counts as
    correlation), the sum cut by Geyer's initial positive sequence (pairs rho_2m + rho_2m+1 summed while
    positive); 1 for white noise, about the correlation length for a low-passed series."""
    x = np.asarray(x, dtype=float)
    n = len(x)
    c0 = float(x @ x)
    if n < 4 or c0 == 0:
        return 1.0
    f = np.fft.rfft(x, 2 * n)
    rho = np.fft.irfft(f * np.conj(f))[:n] / c0
    tau = -1.0                      # 1 + 2 sum_{k>=1} rho_k = -1 + 2 sum_{k>=0} rho_k
    for m in range(n // 2):
        pair = rho[2 * m] + rho[2 * m + 1]
        if pair <= 0:
            break
        tau += 2.0 * pair
    return float(min(max(tau, 1.0), n))


def fitted_std(obj: Objective, J: np.ndarray, residual: np.ndarray, scale: np.ndarray, chaotic: bool) -> np.ndarray:
    """``parameter_std`` of a fit as it was made: J and the residual as they are, or, for a chaotic effect, both
    low-passed, each block's samples counted by their autocorrelation time."""
    if not chaotic:
        return parameter_std(J, residual, scale)
    return parameter_std(lowpassed_columns(obj, J), obj.lowpass(residual), scale, [sl for (_n, _k, sl) in obj.blocks])


def lowpassed_columns(obj: Objective, J: np.ndarray) -> np.ndarray:
    """J with each column low-passed (the sensitivities of the low-passed residual)."""
    return np.column_stack([obj.lowpass(J[:, j]) for j in range(J.shape[1])])


def nuisance_basis(N: np.ndarray | None) -> np.ndarray | None:
    """An orthonormal basis of the columns of N (None, or no columns: None), for ``without_nuisance``."""
    if N is None or N.shape[1] == 0:
        return None
    Q, R = np.linalg.qr(N)
    keep = np.abs(np.diag(R)) > 1e-10 * max(float(np.max(np.abs(np.diag(R)))), 1e-300)
    return Q[:, keep]


def without_nuisance(Q: np.ndarray | None, x: np.ndarray) -> np.ndarray:
    """x (over the residual's samples) less its least-squares fit by the columns of the basis Q (``nuisance_basis``;
    None: as it is). A chaotic effect's coarse grid is scored so (``grid_start``) with Q from the smooth candidates'
    sensitivities: what a payload in the robot adds to the residual then does not pull the gap and the preload along
    (held balls 0.1 mm / 1.5 kN with +0.5 kg: 0.067 mm / 808 N, nothing selected, until 2026-12-22)."""
    return x if Q is None else x - Q @ (Q.T @ x)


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


def grid_start(c: Candidate, runner: Runner, obj: Objective, y0: np.ndarray | None = None,
               nuisance: np.ndarray | None = None) -> None:
    """Move theta0 to the best value of each declared grid (one run per value, the others at their start),
    then, where declared, refine it by a line search between its neighbours (``_line_search``, in log scale).
    A chaotic effect's runs are scored low-passed at GRID_LOWPASS_HZ.

    With another fitted parameter that has a null value (the effect's size, such as the clearance's gap)
    and the nominal model vector y0, each grid run is scored after the best scaling of its deviation from
    the nominal model (the size profiled out, as if the deviation were linear in it, within a factor
    GRID_SIZE_TRUST of its start), and that size's start moves with the best: at a wrong size the raw
    residual favours the grid value that deviates least (the stiffest preload), not the right one.

    nuisance: columns (the sensitivities of the smooth candidates significant alone) whose least-squares fit is taken
    off each residual scored at GRID_LOWPASS_HZ (``without_nuisance``), so that an effect of another kind in the robot
    does not move the coarse grid's best. Not at the fine grid's cut-off: there the preload's valley is +-1 % wide, and
    projected (our 0.12 mm / 700 N with the payload's column: 0.119 mm / 684 N, 95 N m left on TA) it was missed."""
    r_base = None if y0 is None else obj.data - y0
    if not _grid_worthwhile(c, obj, r_base):
        return
    # the nuisance columns low-passed as the coarse grid's residuals are, as one basis (None: nothing taken off)
    basis = (None if nuisance is None or not c.spec.chaotic else nuisance_basis(
        np.column_stack([obj.lowpass(nuisance[:, i], GRID_LOWPASS_HZ) for i in range(nuisance.shape[1])])))
    sim = dict(c.spec.simulation)
    sizes = [i for i, n in enumerate(c.fitted) if n in c.spec.null and n not in c.spec.grid]
    k_size = sizes[0] if sizes and r_base is not None else None
    for name, values in c.spec.grid.items():
        if name not in c.fitted or not values:
            continue
        j = c.fitted.index(name)
        tried: dict[float, dict[float, float]] = {}     # {cut-off: {value: score}}
        gains: dict[float, dict[float, float]] = {}

        def rss_at(v: float, hz: float | None = GRID_LOWPASS_HZ, profile: bool = True) -> float:
            u = c.theta0.copy()
            u[j] = float(v) / c.scale[j]
            runs0 = runner.runs
            model, _dt = runner.run({c.name: {**c.parameters(u), **c.spec.grid_fixed}}, sim,
                                    f"{c.name}: {name} = {v:.4g} (grid)")
            c.runs += runner.runs - runs0
            r = obj.data - obj.vector(model)
            base = r_base
            if c.spec.chaotic:          # the low-passed residual, at the cut-off asked for
                r = obj.lowpass(r, hz)
                base = None if r_base is None else obj.lowpass(r_base, hz)
                if hz == GRID_LOWPASS_HZ:
                    r = without_nuisance(basis, r)
                    base = None if base is None else without_nuisance(basis, base)
            gain = 1.0
            if k_size is not None and profile:
                dev = base - r                           # the run's deviation from the nominal model
                dd = float(dev @ dev)
                if dd > 0:
                    gain = min(max(float(base @ dev) / dd, 1.0 / GRID_SIZE_TRUST), GRID_SIZE_TRUST)
                    r = base - gain * dev
            tried.setdefault(hz, {})[float(v)] = float(r @ r)
            gains.setdefault(hz, {})[float(v)] = gain
            return tried[hz][float(v)]

        inside = [float(v) for v in values
                  if c.bounds[0][j] <= float(v) / c.scale[j] <= c.bounds[1][j]]
        for v in inside:
            rss_at(v)
        if not tried:
            continue
        coarse = tried[GRID_LOWPASS_HZ]
        best = min(coarse, key=coarse.get)
        k = c.spec.grid_refine.get(name, 0)
        i = inside.index(best)
        refined = bool(k and best > 0 and 0 < i < len(inside) - 1)
        if refined:
            lo = inside[i - 1] if inside[i - 1] > 0 else best / 2
            _line_search(rss_at, lo, inside[i + 1], best, coarse[best], k)
            best = min(coarse, key=coarse.get)
        c.theta0 = c.theta0.copy()
        c.theta0[j] = best / c.scale[j]
        if k_size is None:
            continue
        null = c.spec.null[c.fitted[k_size]] / c.scale[k_size]
        size0 = c.theta0[k_size]
        ps = sorted(v for v in coarse if v > 0)

        def size_at(v: float) -> float:
            """The size profiled at value v, within its bounds (between the coarse runs: interpolated in log)."""
            gain = gains[GRID_LOWPASS_HZ][v] if v in coarse else math.exp(float(np.interp(
                math.log(v), np.log(ps), np.log([gains[GRID_LOWPASS_HZ][p] for p in ps]))))
            size = null + gain * (size0 - null)
            lo_b, hi_b = c.bounds[0][k_size], c.bounds[1][k_size]
            return float(np.clip(size, lo_b, hi_b)) if size > lo_b else size0

        c.theta0[k_size] = size_at(best)
        if refined and c.spec.chaotic and FINE_GRID:
            # the narrower valley at the fit's own cut-off, around the coarse bottom, along the coarse search's
            # profiled size (gap and preload together: the quasi-static place of the balls sets the one for the
            # other), each run scored as run
            def fine(v: float) -> float:
                c.theta0[k_size] = size_at(v)
                return rss_at(v, None, profile=False)
            best = min((best * f for f in FINE_GRID), key=fine)
            c.theta0[j], c.theta0[k_size] = best / c.scale[j], size_at(best)


def _line_search(f, a: float, b: float, x: float, fx: float, k: int) -> float:
    """At most k further runs of f on [a, b] around the best point x known so far, in log scale: Brent's method
    (``scipy.optimize.minimize_scalar``: parabolic steps where the valley is smooth, golden-section ones where
    not), to 1 % of x. Returns the best point seen, x where none beat it. f(a), f(b) and f(x) are known to the
    caller (its runs are cached); where f(x) is not below both ends, there is no bracket and nothing is run."""
    seen: dict[float, float] = {}
    la, lb, lx = math.log(a), math.log(b), math.log(x)
    known = {la: a, lx: x, lb: b}         # the bracket's own values, exactly (exp(log(v)) is not always v)

    def g(lv: float) -> float:
        v = known.get(lv, math.exp(lv))
        seen[v] = f(v)
        return seen[v]

    try:
        minimize_scalar(g, bracket=(la, lx, lb), method="brent",
                        options={"maxiter": k, "xtol": 0.01 / max(abs(lx), 1e-9)})
    except ValueError:          # f(x) not below both ends: no valley to search
        pass
    best = min(seen, key=seen.get) if seen else x
    return best if seen and seen[best] < fx else x


def linearise(c: Candidate, runner: Runner, obj: Objective, y0: np.ndarray, nuisance: np.ndarray | None = None,
              grid: bool = True) -> None:
    """Run at theta0 and the sensitivities: the secant to the nominal run if possible, else forward differences.

    A declared grid (``grid_start``) first moves theta0 to its best value (``grid`` false: not run, theta0 kept)."""
    sim = dict(c.spec.simulation)
    grid_runs = 0
    if c.spec.grid and grid:
        grid_start(c, runner, obj, y0, nuisance)
        grid_runs = c.runs
    runs0 = runner.runs
    model, dt = runner.run({c.name: c.parameters(c.theta0)}, sim, f"{c.name}: start values")
    y_start = obj.vector(model)
    c.offset = y_start - y0
    c.start_residual = obj.data - y_start
    c.run_s = dt
    c.run_evaluations = evaluations(model)
    c.runs = grid_runs + runner.runs - runs0   # plant runs actually made (an effect on the measurement makes none)
    cols = []
    # a chaotic effect whose grid chose a regime off its bound (clearance: balls held by a preload, not rattling)
    # is smooth there, in a valley narrower than a secant from the nominal run: every sensitivity is a difference
    held = is_held(c, c.theta0)
    for j, name in enumerate(c.fitted):
        u = c.theta0.copy()
        if name in c.spec.grid and u[j] == 0 and c.bounds[0][j] >= 0:
            # the grid chose the bound 0 (clearance: no preload, the balls rattle): the parameter stays
            # there; a step off it would change the regime, not the value
            c.bounds = (c.bounds[0].copy(), c.bounds[1].copy())
            c.bounds[1][j] = c.bounds[0][j] + 1e-12
            cols.append(np.zeros_like(y_start))
            continue
        if name in c.spec.null and u[j] != c.spec.null[name] / c.scale[j] and not held:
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


def is_held(c: Candidate, u: np.ndarray) -> bool:
    """Whether a chaotic candidate at scaled values u sits off its grid's bound (clearance: balls held on their walls
    by a preload, not rattling): smooth and repeatable there."""
    # off the bound by more than the 1e-12 a grid's bottom at 0 is pinned to (linearise): rattling is not held
    return c.spec.chaotic and any(n in c.spec.grid and u[k] * c.scale[k] > 0 and u[k] - c.bounds[0][k] > 1e-9
                                  for k, n in enumerate(c.fitted))


def start_beats(c: Candidate, obj: Objective, residual: np.ndarray) -> bool:
    """Whether a chaotic effect's run at its start values (linearise) fits better, low-passed as it is fitted,
    than ``residual``. Only there: its start is a searched grid's bottom (the clearance's preload, in a valley
    narrower than a linear step reaches); the smooth effects' steps are kept as before, a worse one refined."""
    if not c.spec.chaotic or c.start_residual is None or np.array_equal(c.theta, c.theta0):
        return False
    rs, rv = obj.lowpass(c.start_residual), obj.lowpass(residual)
    return float(rs @ rs) < float(rv @ rv)


def verify(c: Candidate, runner: Runner, obj: Objective) -> None:
    """One run at the candidate's fitted values: its true residual and criterion."""
    runs0 = runner.runs
    model, _ = runner.run({c.name: c.parameters(c.theta)}, dict(c.spec.simulation), f"{c.name}: fitted")
    c.runs += runner.runs - runs0
    c.residual = obj.data - obj.vector(model)
    c.criterion = obj.bic(c.residual, len(c.fitted))
    c.predicted = False
    c.note = ""
    if start_beats(c, obj, c.residual):
        # a linear step that made the fit worse than its start (a valley narrower than the step: the clearance's
        # preload) is not taken; the start's run is at hand
        c.note = (f"the linear step ({values_text(c, c.theta)}) fitted worse than the start values "
                  f"({values_text(c, c.theta0)}): the start values kept")
        c.theta, c.residual = c.theta0.copy(), c.start_residual.copy()
        c.criterion = obj.bic(c.residual, len(c.fitted))


def values_text(c: Candidate, u: np.ndarray) -> str:
    """The fitted parameters at scaled values u, as text."""
    return ", ".join(f"{n} = {v * sc:.4g}" for n, v, sc in zip(c.fitted, u, c.scale))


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
        joint_held = len(group) > 1 and any(is_held(c, t) for c, t in zip(group, thetas))
        max_runs = min(max_runs, JOINT_HELD_REFINE_RUNS if joint_held else EXPENSIVE_REFINE_RUNS)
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
        c.std = fitted_std(obj, J if chaotic else c.J, r, c.scale, chaotic)
        c.runs += runner.runs - runs0
        c.predicted = False
    return split_theta(u, group), r, bic, model
