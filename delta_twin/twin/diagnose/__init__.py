"""Which effect is the model missing? (``delta-twin diagnose``)

Every candidate effect of the library (``effects.available_effects()``: the built-in ones, entry
points and the user's ``plugins``), except those the model already has, is tried on the
residual of the measurement against the nominal model: its parameters are identified with the
plant in the loop, it gets an uncertainty, a residual after and a criterion; the best are added
greedily while they explain a significant part of what is left.

What is fitted is what the effect class declares, built-in and user's alike: its ``fit_*``
attributes (``fit_parameters`` (names), ``fit_start`` ({name: start value}, also the values of
parameters config/effects.yaml does not give), ``fit_null`` ({name: value at which the effect
vanishes}), ``fit_simulation`` (overrides of ``simulation`` for its runs), ``fit_chaotic`` (bool);
``delta_twin.effects.FitSpec`` reads them); without them every numeric parameter is fitted from
its config default. The built-in effects say on their classes what they fit and why.

The fit, with few plant runs
----------------------------
Residuals are weighted by the noise floor of their channel (per axis for P), so that torques
in N m and positions in m count by their signal-to-noise ratio; motor angles are not fitted
(the plant's motors follow the command exactly, no effect changes them).

1. *Linearised pass (ranking).* For each candidate one run at its start values theta0 and the
   sensitivity J: the secant to the nominal run where the effect has a null value and one
   parameter (exact for effects linear in their parameter: one run in all), else one forward
   difference run per parameter (step 20 %). The linear least-squares step (bounds from the
   effect's ``Parameter`` ranges) gives theta1; one run at theta1 gives the true residual after
   and the criterion. A candidate whose prediction is not significant (criterion not at least
   MIN_BIC_DROP below the nominal model's) or far behind the best (by more than VERIFY_MARGIN)
   keeps the linearised values (marked so in the report) and costs no further run.
2. *Refinement.* The best candidate (and any within 10 of its criterion) is refined with
   ``scipy.optimize.least_squares`` on real plant runs, at most ``refine_runs`` of them (one for
   an effect whose run takes more than EXPENSIVE_RUN_S = 5 s: clearance), with the Jacobian
   from step 1 kept up to date by Broyden rank-one updates (no further difference runs).
3. *Greedy selection.* After the first effect, each remaining candidate is added in the
   linearisation (its sensitivities from step 1, the selected effects' parameters free too:
   no runs); the best prediction, if significant, is verified with a real run and refined
   jointly. An effect is
   kept if it lowers the criterion by more than ``MIN_BIC_DROP`` (10, "very strong" evidence)
   and removes at least ``MIN_EXCESS_FRACTION`` (10 %) of the residual power above the noise.
   Selection stops there, after ``max_effects``, or once every fitted channel is within
   ``NOISE_STOP`` (1.25) times its noise floor (or 1 + 4 / sqrt(n) for a channel of n samples,
   which noise alone reaches with an estimated floor).

Identification runs of clearance and flexibility use looser integration tolerances (their
``fit_simulation``; RK45 rtol 1e-4/1e-5 changes their deviations by < 1e-3 of
their size) and all runs output only at the measured stamps.

Criterion: BIC = N ln(RSS_w / N) + k ln N with RSS_w the noise-weighted residual sum of squares
over the N fitted samples and k the number of fitted parameters (the weights fix the ratio of
the channel variances; one common scale is unknown, which the logarithm profiles out).

Uncertainty: cov = s^2 (J^T J)^-1 with J the (Broyden-updated) weighted Jacobian at the solution
and s^2 = RSS_w / (N - k). For a chaotic effect (clearance: impact timing is not reproducible)
the fit and the falls use the residual low-passed at ``LOWPASS_HZ`` (levels, envelope, the
position offset); the criterion always uses the raw residual, so that candidates compare on
the same data.

Verdict: "explained" when effects were selected and on every fitted channel whose residual
stood out (RMS > 1.5 x noise floor, or 1 + 4 / sqrt(n) for few samples) the residual RMS fell
by at least 80 % or to within that limit. With a chaotic effect selected (impacts), the
residual low-passed at LOWPASS_HZ is judged so (the position offset, slow levels), and on
channels where impacts dominate, the level of the deviation from the nominal model is: the
model's RMS deviation within a factor LEVEL_FACTOR (1.5) of the measured one (less its noise).
Otherwise "unexplained", with what the remaining residual correlates with: joint position,
velocity, acceleration, velocity sign, one arm, a dominant frequency.
"""
from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np
from scipy.optimize import least_squares, lsq_linear

from delta_twin.core.contract import AXES, CHANNELS, PAPER_CHANNELS, VECTOR_CHANNELS
from delta_twin.twin.compare import ModelSamples, evaluate_model, residuals
from delta_twin.effects import FitSpec, available_effects, build_effects
from delta_twin.core.errors import ConfigError, DeltaTwinError
from delta_twin.io.measurement import Measurement

MIN_BIC_DROP = 10.0
MIN_EXCESS_FRACTION = 0.10
NOISE_STOP = 1.25
EXPLAINED_RATIO = 1.5
EXPLAINED_FALL = 0.8
LOWPASS_HZ = 50.0
LEVEL_FACTOR = 1.5
VERIFY_MARGIN = 50.0
EXPENSIVE_RUN_S = 5.0
EXPENSIVE_REFINE_RUNS = 1
FIT_CHANNELS = PAPER_CHANNELS


# -- the weighted residual vector ----------------------------------------------------------------
class Objective:
    """Measured channels as one noise-weighted vector; a model run becomes the same vector."""

    def __init__(self, measurement: Measurement, base: ModelSamples, noise: Mapping[str, dict]):
        self.measurement = measurement
        self.index = base.index
        self.blocks: list[tuple[str, int | None, slice]] = []      # (channel, axis or None, slice)
        data, weights, times = [], [], []
        start = 0
        for name in FIT_CHANNELS:
            if name not in base.index:
                continue
            ch = measurement.channels[name]
            t = ch.t[base.index[name]]
            vals = ch.values[base.index[name]]
            cols = range(3) if name in VECTOR_CHANNELS else [None]
            for k in cols:
                sigma = noise[name][AXES[k]] if k is not None else noise[name]["value"]
                y = vals[:, k] if k is not None else vals
                scale = float(np.sqrt(np.mean(y**2))) or 1.0
                sigma = max(sigma, 1e-9 * scale, 1e-300)
                n = len(t)
                self.blocks.append((name, k, slice(start, start + n)))
                data.append(y / sigma)
                weights.append(np.full(n, sigma))
                times.append(t)
                start += n
        self.data = np.concatenate(data) if data else np.zeros(0)
        self.sigma = np.concatenate(weights) if weights else np.zeros(0)
        self.times = times
        self._lowpass = None
        self.N = len(self.data)

    def vector(self, model: ModelSamples) -> np.ndarray:
        out = np.empty(self.N)
        for (name, k, sl) in self.blocks:
            v = model.values[name]
            out[sl] = (v[:, k] if k is not None else v) / self.sigma[sl]
        return out

    def lowpass(self, x: np.ndarray) -> np.ndarray:
        """Gaussian smoothing at LOWPASS_HZ of each block (irregular stamps allowed)."""
        if self._lowpass is None:
            from scipy.sparse import csr_matrix

            mats = []
            s = 1.0 / (2 * math.pi * LOWPASS_HZ)
            for t in self.times:
                lo = np.searchsorted(t, t - 4 * s)
                hi = np.searchsorted(t, t + 4 * s, side="right")
                rows, cols, vals = [], [], []
                for i in range(len(t)):
                    j = np.arange(lo[i], hi[i])
                    w = np.exp(-0.5 * ((t[j] - t[i]) / s) ** 2)
                    rows.append(np.full(len(j), i))
                    cols.append(j)
                    vals.append(w / w.sum())
                mats.append(csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                                       shape=(len(t), len(t))))
            self._lowpass = mats
        out = np.empty_like(x)
        for (_n, _k, sl), mat in zip(self.blocks, self._lowpass):
            out[sl] = mat @ x[sl]
        return out

    def channel_rms(self, residual: np.ndarray) -> dict[str, float]:
        """Per channel the RMS of the unweighted residual (vectors: of the norm)."""
        ms: dict[str, float] = {}
        for (name, _k, sl) in self.blocks:
            r = residual[sl] * self.sigma[sl]
            ms[name] = ms.get(name, 0.0) + float(np.mean(r**2))
        return {n: math.sqrt(v) for n, v in ms.items()}

    def block_ratio(self, residual: np.ndarray) -> dict[str, float]:
        """Per channel and axis RMS / noise floor of a weighted residual."""
        out = {}
        for (name, k, sl) in self.blocks:
            out[name if k is None else f"{name}.{AXES[k]}"] = float(np.sqrt(np.mean(residual[sl] ** 2)))
        return out

    def block_sizes(self) -> dict[str, int]:
        return {(name if k is None else f"{name}.{AXES[k]}"): sl.stop - sl.start for (name, k, sl) in self.blocks}

    def bic(self, residual: np.ndarray, k: int) -> float:
        rss = float(residual @ residual)
        return self.N * math.log(max(rss, 1e-300) / self.N) + k * math.log(self.N)


# -- candidates and runs ----------------------------------------------------------------------------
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


@dataclass
class Diagnosis:
    """The result of diagnose: the JSON document plus what the report and the overlay need."""

    noise_floor: dict
    residual_rms_before: dict
    residual_rms_final: dict
    ranking: list[Candidate]
    selected: list[str]
    selected_parameters: dict           # effect -> full parameter dict as fitted in the final model
    selected_uncertainty: dict
    verdict: str
    correlations: dict
    ladder: list[tuple[str, dict]]      # (label, {channel: rms}) ideal, + each effect in turn
    ladder_lowpass: list[tuple[str, dict]]
    noise_lowpass: dict
    levels: dict
    runs: int
    wall_time_s: float
    notes: list[str]
    plugins: list
    final_model: ModelSamples | None = None

    def as_json(self) -> dict:
        """diagnosis.json: exactly the keys of issue 4 item 8."""
        return {
            "noise_floor": self.noise_floor,
            "residual_rms_before": self.residual_rms_before,
            "residual_rms_final": self.residual_rms_final,
            "ranking": [{"effect": c.name,
                         "parameters": {n: float(v) for n, v in zip(c.fitted, c.values)},
                         "uncertainty": {n: float(s) for n, s in zip(c.fitted, c.std)},
                         "criterion": c.criterion,
                         "residual_rms_after": c.rms_after} for c in self.ranking],
            "selected": list(self.selected),
            "verdict": self.verdict,
        }

    def details(self) -> dict:
        return {
            "selected_parameters": self.selected_parameters,
            "selected_uncertainty": self.selected_uncertainty,
            "correlations": self.correlations,
            "ladder": [{"model": label, "residual_rms": rms} for label, rms in self.ladder],
            "ladder_lowpass": [{"model": label, "residual_rms": rms} for label, rms in self.ladder_lowpass],
            "noise_floor_lowpass": self.noise_lowpass,
            "deviation_levels": {k: {"measured": m, "model": s} for k, (m, s) in self.levels.items()},
            "ranking_notes": {c.name: {"runs": c.runs, "run_time_s": c.run_s, "verified": not c.predicted,
                                       "note": c.note} for c in self.ranking},
            "plant_runs": self.runs, "wall_time_s": self.wall_time_s, "notes": self.notes,
            "criterion": "BIC = N ln(RSS_w/N) + k ln N over the noise-weighted residual",
        }


class _Runner:
    """Plant runs of the nominal model plus some effects, cached, counted and timed."""

    def __init__(self, cfg: Mapping, measurement: Measurement, progress: Callable | None, cache: dict | None = None):
        import hashlib

        from delta_twin.twin.compare import compared_stamps

        self.cfg = cfg
        self.measurement = measurement
        self.cache: dict = {} if cache is None else cache
        c = measurement.command
        _, t_all = compared_stamps(measurement)
        h = hashlib.sha1()
        for arr in (c.t, c.q, c.dq, c.ddq, t_all):
            h.update(np.ascontiguousarray(arr).tobytes())
        h.update(repr(sorted((k, v) for k, v in cfg.items() if k != "sources")).encode())
        self.fingerprint = h.hexdigest()
        self.runs = 0
        self.wall = 0.0
        self.progress = progress

    def config(self, effects: Mapping[str, Mapping], simulation: Mapping) -> dict:
        cfg = copy.deepcopy(dict(self.cfg))
        cfg["effects"] = {**(cfg.get("effects") or {}), **copy.deepcopy(dict(effects))}
        if simulation:
            cfg["simulation"] = {**cfg["simulation"], **dict(simulation)}
        return cfg

    def run(self, effects: Mapping[str, Mapping], simulation: Mapping | None = None, label: str = "") -> tuple:
        key = (self.fingerprint, repr(sorted((n, sorted(p.items())) for n, p in effects.items()))
               + repr(sorted((simulation or {}).items())))
        if key in self.cache:
            return self.cache[key]
        if self.progress is not None:
            self.progress(label or ", ".join(effects) or "nominal model")
        t0 = time.perf_counter()
        model = evaluate_model(self.config(effects, simulation or {}), self.measurement)
        dt = time.perf_counter() - t0
        self.runs += 1
        self.wall += dt
        self.cache[key] = (model, dt)
        return model, dt


def _merge_simulation(specs: Sequence[FitSpec]) -> dict:
    """The loosest tolerances any of the effects asks for (the slowest effect sets the pace)."""
    out: dict = {}
    for s in specs:
        for k, v in s.simulation.items():
            out[k] = max(out.get(k, v), v) if isinstance(v, (int, float)) else v
    return out


def _start_parameters(cls, cfg: Mapping, spec: FitSpec) -> dict:
    params = dict((cfg.get("effect_defaults") or {}).get(cls.name) or {})
    params.update(spec.start)
    return params


def _bounds(cls, names: Sequence[str], scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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


# -- linear algebra helpers -----------------------------------------------------------------------------
def _linear_step(r: np.ndarray, J: np.ndarray, u0: np.ndarray, bounds) -> np.ndarray:
    """argmin_u |r - J (u - u0)| within bounds (u0 clipped into them)."""
    lo, hi = bounds
    if not np.all(np.isfinite(J)) or not np.any(J):
        return np.clip(u0, lo, hi)
    res = lsq_linear(J, r + J @ u0, bounds=(lo, hi), method="bvls" if J.shape[1] < 10 else "trf")
    return res.x


def _std(J: np.ndarray, residual: np.ndarray, scale: np.ndarray) -> np.ndarray:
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


# -- the diagnosis ------------------------------------------------------------------------------------
def diagnose(measurement: Measurement, cfg: Mapping, *, candidates: Sequence[str] | None = None,
             max_effects: int = 3, refine_runs: int = 4, progress: Callable[[str], None] | None = None,
             run_cache: dict | None = None) -> Diagnosis:
    """Try every candidate effect on the residual of measurement against the model of cfg (module docstring).

    candidates: effect names to try (default: the whole library); refine_runs: plant runs
    least_squares may spend per refinement; run_cache: a dict kept between calls, so that
    diagnoses of measurements with the same command and stamps share their plant runs.
    """
    wall0 = time.perf_counter()
    build_effects(cfg)                                  # loads the plugins, validates the model's effects
    library = available_effects()
    active = set((cfg.get("effects") or {}).keys())
    notes: list[str] = []
    names = sorted(library) if candidates is None else list(candidates)
    unknown = [n for n in names if n not in library]
    if unknown:
        raise ConfigError(f"diagnose: unknown candidate effect(s) {', '.join(unknown)} "
                          f"(known: {', '.join(sorted(library))})")
    for n in names:
        if n in active:
            notes.append(f"{n}: already in the model, not a candidate")
    names = [n for n in names if n not in active]
    runner = _Runner(cfg, measurement, progress, run_cache)

    base, _ = runner.run({}, None, "nominal model")
    res0 = residuals(measurement, base, windows=False)
    noise = {n: ({ax: c.axis_noise_floor[ax] for ax in AXES} if c.is_vector else {"value": c.noise_floor})
             for n, c in res0.items()}
    noise_floor = {n: c.noise_floor for n, c in res0.items()}
    rms_before = {n: c.rms for n, c in res0.items()}
    obj = Objective(measurement, base, noise)
    if obj.N == 0:
        raise DeltaTwinError(f"{measurement.source}: nothing to diagnose: neither torques nor end-effector "
                             f"channels were measured (present: {', '.join(measurement.present)})")
    y0 = obj.vector(base)
    r_base = obj.data - y0
    fixed_rms = {n: rms_before[n] for n in rms_before if n not in FIT_CHANNELS}

    def rms_dict(residual):
        return {n: (obj.channel_rms(residual).get(n, fixed_rms.get(n))) for n in CHANNELS if n in rms_before}

    # 1. linearised pass
    cands: list[Candidate] = []
    for n in names:
        cls = library[n]
        spec = FitSpec.of(cls)
        params = _start_parameters(cls, cfg, spec)
        try:
            cls(params)
        except ConfigError as exc:
            notes.append(f"{n}: skipped, no start values for all parameters ({exc}); declare fit_start")
            continue
        fitted = tuple(p for p in spec.parameters if p in params)
        if not fitted:
            notes.append(f"{n}: skipped, no numeric parameter to fit")
            continue
        theta0 = np.array([float(params[p]) for p in fitted])
        scale = np.array([abs(v) if v != 0 else 1.0 for v in theta0])
        c = Candidate(n, spec, params, fitted, scale, _bounds(cls, fitted, scale), theta0 / scale)
        try:
            _linearise(c, runner, obj, y0)
        except DeltaTwinError as exc:
            notes.append(f"{n}: skipped, its plant run failed: {exc}")
            continue
        target = obj.lowpass(r_base - c.offset) if spec.chaotic else r_base - c.offset
        Jf = np.column_stack([obj.lowpass(c.J[:, j]) for j in range(c.J.shape[1])]) if spec.chaotic else c.J
        c.theta = _linear_step(target, Jf, c.theta0, c.bounds)
        predicted = r_base - c.offset - c.J @ (c.theta - c.theta0)
        c.residual, c.criterion, c.predicted = predicted, obj.bic(predicted, len(fitted)), True
        cands.append(c)
    if not cands:
        raise DeltaTwinError("diagnose: no candidate effect could be tried (" + "; ".join(notes) + ")")
    bic0 = obj.bic(r_base, 0)
    best_pred = min(c.criterion for c in cands)
    for c in cands:
        worth = c.criterion < bic0 - MIN_BIC_DROP and c.criterion < best_pred + VERIFY_MARGIN
        if worth:
            _verify(c, runner, obj)
        else:
            c.note = "criterion and residual after from the linearisation (prediction not competitive)"
        c.rms_after = rms_dict(c.residual)

    # 2. refine the best
    cands.sort(key=lambda c: c.criterion)
    best = cands[0].criterion
    for c in cands:
        if c.criterion <= best + MIN_BIC_DROP:
            if c.predicted:
                _verify(c, runner, obj)
            _refine([c], runner, obj, refine_runs)
            c.rms_after = rms_dict(c.residual)
    for c in cands:
        if c.std is None:
            c.std = _std(c.J, c.residual, c.scale)
    cands.sort(key=lambda c: c.criterion)

    # 3. greedy selection
    selected: list[Candidate] = []
    current_res, current_bic = r_base, bic0
    ladder = [("ideal model", rms_dict(r_base))]
    ladder_res = [r_base]
    sel_params: list[np.ndarray] = []
    final_model = base
    while len(selected) < max_effects:
        trial = _next_effect(cands, selected, sel_params, current_res, runner, obj, y0, refine_runs)
        if trial is None:
            notes.append(f"stopped after {len(selected)} effect(s): no further candidate")
            break
        group, thetas, res_new, bic_new, model_new = trial
        rss = float(current_res @ current_res)
        excess = rss - obj.N
        gained = rss - float(res_new @ res_new)
        fraction = gained / excess if excess > gained else 1.0
        if bic_new < current_bic - MIN_BIC_DROP and fraction >= MIN_EXCESS_FRACTION:
            selected = group
            sel_params = thetas
            current_res, current_bic, final_model = res_new, bic_new, model_new
            ladder.append((f"+ {group[-1].name}", rms_dict(res_new)))
            ladder_res.append(res_new)
        else:
            where = ("at the noise floor (every fitted channel within its limit)" if _at_noise_floor(obj, current_res)
                     else "residual left above the noise floor")
            notes.append(f"stopped after {len(selected)} effect(s), {where}: the best next candidate, "
                         f"{group[-1].name}, changes the criterion by {bic_new - current_bic:+.1f} and removes "
                         f"{100 * max(fraction, 0.0):.0f} % of the residual power above the noise (not significant)")
            break

    # results
    chaotic = any(c.spec.chaotic for c in selected)
    lp_noise = _lowpass_noise(obj)
    ladder_lp = [(label, _lowpass_rms(obj, r)) for (label, _), r in zip(ladder, ladder_res)]
    levels = _levels(obj, y0, obj.data - current_res)
    verdict = _verdict(obj, r_base, current_res, selected, chaotic, lp_noise, levels)
    sel_parameters, sel_unc = {}, {}
    if selected:
        J = np.column_stack([c.J for c in selected])
        scale = np.concatenate([c.scale for c in selected])
        std = _std(J, current_res, scale)
        k = 0
        for c, th in zip(selected, sel_params):
            sel_parameters[c.name] = c.parameters(th)
            sel_unc[c.name] = {n: float(s) for n, s in zip(c.fitted, std[k:k + len(c.fitted)])}
            k += len(c.fitted)
    correlations = _correlations(measurement, obj, current_res)
    return Diagnosis(noise_floor, rms_before, rms_dict(current_res), cands, [c.name for c in selected],
                     sel_parameters, sel_unc, verdict, correlations, ladder, ladder_lp, lp_noise, levels, runner.runs,
                     time.perf_counter() - wall0, notes, list(cfg.get("plugins") or []), final_model)


def _effects_of(group: Sequence[Candidate], thetas: Sequence[np.ndarray]) -> dict:
    return {c.name: c.parameters(th) for c, th in zip(group, thetas)}


def _linearise(c: Candidate, runner: _Runner, obj: Objective, y0: np.ndarray) -> None:
    """Run at theta0 and the sensitivities: the secant to the nominal run if possible, else forward differences."""
    sim = dict(c.spec.simulation)
    model, dt = runner.run({c.name: c.parameters(c.theta0)}, sim, f"{c.name}: start values")
    y_start = obj.vector(model)
    c.offset = y_start - y0
    c.run_s = dt
    c.runs = 1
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
        m, dt = runner.run({c.name: c.parameters(u)}, sim, f"{c.name}: sensitivity to {name}")
        c.run_s = max(c.run_s, dt)
        c.runs += 1
        cols.append((obj.vector(m) - y_start) / h)
    c.J = np.column_stack(cols)


def _verify(c: Candidate, runner: _Runner, obj: Objective) -> None:
    model, _ = runner.run({c.name: c.parameters(c.theta)}, dict(c.spec.simulation), f"{c.name}: fitted")
    c.runs += 1
    c.residual = obj.data - obj.vector(model)
    c.criterion = obj.bic(c.residual, len(c.fitted))
    c.predicted = False
    c.note = ""


def _refine(group: list[Candidate], runner: _Runner, obj: Objective, max_runs: int,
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
    sim = _merge_simulation([c.spec for c in group])
    chaotic = any(c.spec.chaotic for c in group)
    if max(c.run_s for c in group) > EXPENSIVE_RUN_S:
        max_runs = min(max_runs, EXPENSIVE_REFINE_RUNS)
    J = np.column_stack([c.J for c in group]) if J is None else J
    Jw = np.column_stack([obj.lowpass(J[:, j]) for j in range(J.shape[1])]) if chaotic else J
    models: dict = {}

    def split(u):
        out, k = [], 0
        for n in sizes:
            out.append(u[k:k + n])
            k += n
        return out

    def raw(u):
        key = tuple(np.round(u, 12))
        if key not in models:
            model, _ = runner.run(_effects_of(group, split(u)), sim, " + ".join(c.name for c in group) + ": refining")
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
        c.std = _std(c.J if not chaotic else Jw, fun(u), c.scale)
        c.runs += len(models)
        c.predicted = False
    return split(u), r, bic, model


def _next_effect(cands, selected, sel_params, current_res, runner, obj, y0, refine_runs):
    """The best next effect: the first from the ranking; then by joint linear prediction, verified and refined."""
    remaining = [c for c in cands if c not in selected]
    if not remaining:
        return None
    if not selected:
        c = remaining[0]
        model, _ = runner.run({c.name: c.parameters()}, dict(c.spec.simulation), f"{c.name}: fitted")
        return [c], [c.theta], c.residual, c.criterion, model
    J_sel = np.column_stack([c.J for c in selected])
    u_sel = np.concatenate(sel_params)
    lo_sel = np.concatenate([c.bounds[0] for c in selected])
    hi_sel = np.concatenate([c.bounds[1] for c in selected])
    preds = []
    for c in remaining:
        J = np.column_stack([J_sel, c.J])
        u0 = np.concatenate([u_sel, c.theta0])
        lo = np.concatenate([lo_sel, c.bounds[0]])
        hi = np.concatenate([hi_sel, c.bounds[1]])
        target = current_res - c.offset
        chaotic = c.spec.chaotic or any(s.spec.chaotic for s in selected)
        if chaotic:
            Jf = np.column_stack([obj.lowpass(J[:, j]) for j in range(J.shape[1])])
            u = _linear_step(obj.lowpass(target), Jf, u0, (lo, hi))
        else:
            u = _linear_step(target, J, u0, (lo, hi))
        pred = target - J @ (u - u0)
        preds.append((obj.bic(pred, len(u)), c, u, J))
    preds.sort(key=lambda p: p[0])
    bic_pred, c, u, J = preds[0]
    group = selected + [c]
    current_bic = obj.bic(current_res, len(u) - len(c.fitted))
    if bic_pred > current_bic - MIN_BIC_DROP:
        pred = current_res - c.offset - J @ (u - np.concatenate([u_sel, c.theta0]))
        thetas, k = [], 0
        for g in group:
            thetas.append(u[k:k + len(g.fitted)])
            k += len(g.fitted)
        return group, thetas, pred, bic_pred, None          # not significant even in the linearisation: no run
    thetas = []
    k = 0
    for g in group:
        thetas.append(u[k:k + len(g.fitted)])
        k += len(g.fitted)
    thetas, r, bic, model = _refine(group, runner, obj, refine_runs, thetas=thetas, J=J)
    return group, thetas, r, bic, model


def _noise_limit(ratio: float, n: int) -> float:
    """A block ratio limit no smaller than what noise alone reaches with an estimated floor (~3/sqrt(n))."""
    return max(ratio, 1.0 + 4.0 / math.sqrt(max(n, 1)))


def _at_noise_floor(obj: Objective, residual: np.ndarray) -> bool:
    sizes = obj.block_sizes()
    return all(v <= _noise_limit(NOISE_STOP, sizes[k]) for k, v in obj.block_ratio(residual).items())


def _lowpass_noise(obj: Objective) -> dict:
    """RMS of unit white noise after the low-pass, per channel and axis (what the low-passed floor is)."""
    obj.lowpass(np.zeros(obj.N))
    out = {}
    for (name, k, _sl), mat in zip(obj.blocks, obj._lowpass):
        out[name if k is None else f"{name}.{AXES[k]}"] = float(np.sqrt(mat.multiply(mat).sum() / mat.shape[0]))
    return out


def _lowpass_rms(obj: Objective, residual: np.ndarray) -> dict:
    return obj.block_ratio(obj.lowpass(residual))


def _verdict(obj, r_before, r_after, selected, chaotic, lp_noise, levels) -> str:
    """explained / unexplained (module docstring); levels: {block: (measured, model)} for chaotic effects."""
    sizes = obj.block_sizes()
    if not selected:
        return "explained" if _at_noise_floor(obj, r_before) else "unexplained"
    raw_b, raw_a = obj.block_ratio(r_before), obj.block_ratio(r_after)
    lp_b = obj.block_ratio(obj.lowpass(r_before)) if chaotic else raw_b
    lp_a = obj.block_ratio(obj.lowpass(r_after)) if chaotic else raw_a
    for key in raw_b:
        limit = _noise_limit(EXPLAINED_RATIO, sizes[key])
        floor = lp_noise[key] if chaotic else 1.0
        if lp_b[key] > limit * floor:                       # a (low-frequency) residual stood out
            if lp_a[key] <= (1 - EXPLAINED_FALL) * lp_b[key] or lp_a[key] <= limit * floor:
                continue
            if not chaotic:
                return "unexplained"
        if chaotic and raw_b[key] > limit:                  # impacts: is their level reproduced?
            measured, model = levels[key]
            if not (measured / LEVEL_FACTOR <= model <= measured * LEVEL_FACTOR):
                return "unexplained"
        elif lp_b[key] > limit * floor:
            return "unexplained"
    return "explained"


def _levels(obj: Objective, y0: np.ndarray, y_final: np.ndarray) -> dict:
    """Per block the RMS level of the deviation from the nominal model: measured (less the noise) and modelled."""
    dm = obj.data - y0
    ds = y_final - y0
    out = {}
    for (name, k, sl) in obj.blocks:
        key = name if k is None else f"{name}.{AXES[k]}"
        out[key] = (math.sqrt(max(float(np.mean(dm[sl] ** 2)) - 1.0, 0.0)), float(np.sqrt(np.mean(ds[sl] ** 2))))
    return out


def _correlations(measurement: Measurement, obj: Objective, residual: np.ndarray) -> dict:
    """What the remaining residual goes with: per torque channel |corr| with the joint's motion; arm; frequency."""
    cmd = measurement.command
    out: dict = {"channels": {}}
    power = {}
    for (name, k, sl), t in zip(obj.blocks, obj.times):
        r = residual[sl]
        power[name] = power.get(name, 0.0) + float(np.mean(r**2)) - 1.0
        if k is not None:
            continue
        j = "ABC".index(name[1])
        q = np.interp(t, cmd.t, cmd.q[:, j])
        dq = np.interp(t, cmd.t, cmd.dq[:, j])
        feats = {"position": q - q[0], "velocity": dq, "acceleration": np.interp(t, cmd.t, cmd.ddq[:, j]),
                 "velocity sign": np.tanh(dq / (0.05 * np.max(np.abs(cmd.dq[:, j])) + 1e-12))}
        out["channels"][name] = {f: _corr(r, v) for f, v in feats.items()}
        out["channels"][name]["frequency_Hz"] = _dominant_frequency(t, r)
    torque = {n: p for n, p in power.items() if n in ("TA", "TB", "TC")}
    total = sum(max(p, 0.0) for p in torque.values())
    out["arm"] = None
    if total > 0:
        arm, p = max(torque.items(), key=lambda kv: kv[1])
        if p / total > 0.7:
            out["arm"] = arm[1]
    summary = []
    feats_all = [(abs(v), f, n) for n, d in out["channels"].items() for f, v in d.items()
                 if f != "frequency_Hz" and v is not None]
    if feats_all:
        best = max(feats_all)
        if best[0] > 0.5:
            summary.append(f"{best[1]} (|r| = {best[0]:.2f} on {best[2]})")
    if out["arm"]:
        share = 100 * torque["T" + out["arm"]] / total
        summary.append(f"one arm ({out['arm']}: {share:.0f} % of the excess torque power)")
    freqs = [d["frequency_Hz"] for d in out["channels"].values() if d.get("frequency_Hz")]
    if freqs:
        summary.append(f"a frequency ({freqs[0]:.0f} Hz)")
    out["summary"] = "; ".join(summary) if summary else "nothing simple (no strong correlation, arm or frequency)"
    return out


def _corr(a: np.ndarray, b: np.ndarray) -> float | None:
    a = a - a.mean()
    b = b - b.mean()
    d = math.sqrt(float(a @ a) * float(b @ b))
    return float(a @ b / d) if d > 0 else None


def _dominant_frequency(t: np.ndarray, r: np.ndarray) -> float | None:
    """A spectral peak above 20 Hz holding > 30 % of the power above 20 Hz (Lomb-Scargle, any stamps)."""
    from scipy.signal import lombscargle

    if len(t) < 32:
        return None
    dt = float(np.median(np.diff(t)))
    freqs = np.linspace(20.0, 0.5 / dt, 400)
    x = r - r.mean()
    p = lombscargle(t, x, 2 * math.pi * freqs)
    total = float(p.sum())
    if total <= 0:
        return None
    i = int(np.argmax(p))
    band = p[max(i - 4, 0):i + 5].sum()
    return float(freqs[i]) if band / total > 0.3 and float(np.mean(x**2)) > 2.0 else None


# -- outputs ------------------------------------------------------------------------------------------
def overlay_document(d: Diagnosis, measured: str) -> str:
    """The YAML overlay with the selected effects and their fitted parameters."""
    import yaml

    from delta_twin.effects import builtin_effects

    effects = {}
    for name in d.selected:
        effects[name] = {k: (float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v)
                         for k, v in d.selected_parameters[name].items()}
    doc: dict = {}
    builtin = builtin_effects()
    if any(n not in builtin for n in d.selected) and d.plugins:     # a user's effect: the overlay loads it too
        doc["plugins"] = list(d.plugins)
    doc["effects"] = effects
    head = [f"# written by delta-twin diagnose from {measured}: the effects it selected, with their fitted",
            "# parameters (1-sigma uncertainty in the comments). Stack it after your model: --model ... --model THIS",
            f"# verdict: {d.verdict}"]
    for name in d.selected:
        for p, s in d.selected_uncertainty.get(name, {}).items():
            head.append(f"#   {name}.{p} = {d.selected_parameters[name][p]:.6g} +- {s:.2g}")
    return "\n".join(head) + "\n" + yaml.safe_dump(doc, sort_keys=False)


def write_overlay(path, d: Diagnosis, measured: str, protected: Sequence = ()) -> Path:
    """Write the overlay atomically; refuses to write over the built-in config or a --model file."""
    from delta_twin.io.config import config_dir
    from delta_twin.io.files import write_text

    path = Path(path)
    guarded = [config_dir() / "robot.yaml", config_dir() / "effects.yaml", *map(Path, protected)]
    if any(path.resolve() == Path(g).resolve() for g in guarded if Path(g).exists()):
        raise ConfigError(f"{path}: --apply would overwrite a config file this diagnosis read; give a new file")
    if not d.selected:
        raise ConfigError(f"{path}: not written: no effect was selected (verdict {d.verdict})")
    return write_text(path, overlay_document(d, measured))


def plot_ladder(d: Diagnosis, path) -> Path:
    """Residual RMS / noise floor per channel: the ideal model, then each selected effect added in turn."""
    from delta_twin.io.figures import plt, save_figure

    chans = [c for c in CHANNELS if c in d.noise_floor]
    fig, ax = plt.subplots(figsize=(max(6, 1.1 * len(chans) + 2), 4.2))
    width = 0.8 / max(len(d.ladder), 1)
    x = np.arange(len(chans))
    for i, (label, rms) in enumerate(d.ladder):
        vals = [rms[c] / d.noise_floor[c] if d.noise_floor[c] > 0 else np.nan for c in chans]
        ax.bar(x + (i - (len(d.ladder) - 1) / 2) * width, vals, width, label=label)
    ax.axhline(1.0, color="k", ls="--", lw=0.8, label="noise floor")
    ax.set_yscale("log")
    ax.set_xticks(x, chans)
    ax.set_ylabel("residual RMS / noise floor")
    ax.set_title(f"ladder: ideal model, then each effect added (verdict: {d.verdict})")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
    return Path(path)


def report_markdown(d: Diagnosis, measurement: Measurement, sources: Sequence[str], ladder_name="ladder.png",
                    residual_name="residuals_final.png") -> str:
    def f(x):
        return "-" if x is None or not np.isfinite(x) else f"{x:.3g}"

    chans = [c for c in CHANNELS if c in d.noise_floor]
    lines = [f"# Diagnosis: {measurement.source.name}", "", f"Measurement: {measurement.describe()}.", "",
             "Model: " + " + ".join(sources or ["built-in robot"]) + ".", "",
             f"**Verdict: {d.verdict}.** Selected: {', '.join(d.selected) or 'none'}.", ""]
    if d.verdict == "unexplained":
        lines += [f"The remaining residual correlates with: {d.correlations.get('summary')}.", ""]
    lines += ["## Ranking (each effect alone on the nominal model)", "",
              "| rank | effect | fitted parameters (1 sigma) | BIC | " + " | ".join(f"{c} after" for c in chans) + " |",
              "|" + "---|" * (4 + len(chans))]
    for i, c in enumerate(d.ranking):
        par = ", ".join(f"{n} = {v:.4g} +- {s:.2g}" for n, v, s in zip(c.fitted, c.values, c.std))
        star = " (linearised)" if c.predicted else ""
        lines.append(f"| {i + 1} | {c.name}{star} | {par} | {c.criterion:.1f} | "
                     + " | ".join(f(c.rms_after.get(ch)) for ch in chans) + " |")
    lines += ["", "## Ladder (residual RMS per channel)", "",
              "| model | " + " | ".join(chans) + " |", "|" + "---|" * (1 + len(chans)),
              "| noise floor | " + " | ".join(f(d.noise_floor[c]) for c in chans) + " |"]
    for label, rms in d.ladder:
        lines.append(f"| {label} | " + " | ".join(f(rms.get(c)) for c in chans) + " |")
    if any(c.spec.chaotic for c in d.ranking if c.name in d.selected):
        lines += ["", "An impact effect (chaotic timing) is selected: what is compared is the residual low-passed "
                  f"at {LOWPASS_HZ:.0f} Hz (levels, envelope, the position offset), RMS / its noise level:", "",
                  "| model | " + " | ".join(d.ladder_lowpass[0][1]) + " |",
                  "|" + "---|" * (1 + len(d.ladder_lowpass[0][1]))]
        for label, rms in d.ladder_lowpass:
            lines.append(f"| {label} | " + " | ".join(f(v / d.noise_lowpass[k]) for k, v in rms.items()) + " |")
    lines += ["", f"![ladder]({ladder_name})", "", f"![residuals after]({residual_name})", "",
              "## Method", "",
              "Residuals weighted by their channel's noise floor (MAD-clipped RMS of 4th divided differences); "
              "parameters by a "
              "linearised least-squares pass (secant to the nominal run, or forward differences), verified with the "
              "plant, the best refined with scipy least_squares (Broyden-updated Jacobian); criterion "
              "BIC = N ln(RSS_w/N) + k ln N; greedy selection while the BIC falls by more than "
              f"{MIN_BIC_DROP:g} and at least {100 * MIN_EXCESS_FRACTION:.0f} % of the excess residual power goes.",
              "", f"Plant runs: {d.runs}; wall time {d.wall_time_s:.1f} s.", ""]
    if d.notes:
        lines += ["Notes:", ""] + [f"- {n}" for n in d.notes] + [""]
    return "\n".join(lines)


def write_outputs(d: Diagnosis, measurement: Measurement, cfg: Mapping, out) -> dict:
    """DIR/diagnosis.json, DIR/diagnosis_details.json, DIR/report.md, DIR/ladder.png, DIR/residuals_final.png."""
    from delta_twin.twin.compare import Comparison, plot_residuals
    from delta_twin.twin.compare import residuals as channel_residuals
    from delta_twin.io.files import write_json, write_text

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"ladder": plot_ladder(d, out / "ladder.png")}
    if d.final_model is not None:
        comp = Comparison(measurement, channel_residuals(measurement, d.final_model), list(cfg.get("sources", [])))
        paths["residuals"] = plot_residuals(comp, out / "residuals_final.png",
                                            title="measured - (model + " + (", ".join(d.selected) or "nothing") + ")")
    paths["details"] = write_json(out / "diagnosis_details.json", d.details())
    paths["report"] = write_text(out / "report.md", report_markdown(d, measurement, cfg.get("sources", [])))
    paths["json"] = write_json(out / "diagnosis.json", d.as_json())
    return paths


def format_summary(d: Diagnosis) -> str:
    lines = [f"{'rank':<5}{'effect':<26}{'BIC':>12}  parameters"]
    for i, c in enumerate(d.ranking):
        par = ", ".join(f"{n} = {v:.4g} +- {s:.2g}" for n, v, s in zip(c.fitted, c.values, c.std))
        lines.append(f"{i + 1:<5}{c.name:<26}{c.criterion:>12.1f}  {par}")
    lines.append(f"selected: {', '.join(d.selected) or 'none'}; verdict: {d.verdict}"
                 + (f" (remaining residual: {d.correlations.get('summary')})" if d.verdict == "unexplained" else ""))
    lines.append(f"{d.runs} plant runs, {d.wall_time_s:.1f} s")
    return "\n".join(lines)


def run_diagnose(measured, models: Sequence = (), out=None, *, apply=None, candidates=None, max_effects: int = 3,
                 command_source: str = "auto", progress: Callable | None = None,
                 print_fn: Callable = print) -> Diagnosis:
    """What ``delta-twin diagnose`` does: load, diagnose, write DIR/... and the --apply overlay."""
    from delta_twin.io.config import load_config
    from delta_twin.io.measurement import load_measurement

    cfg = load_config(list(models))
    build_effects(cfg)
    measurement = load_measurement(measured, command_source=command_source, cfg=cfg)
    d = diagnose(measurement, cfg, candidates=candidates, max_effects=max_effects, progress=progress)
    print_fn(format_summary(d))
    if out is not None:
        paths = write_outputs(d, measurement, cfg, out)
        print_fn(f"wrote {paths['json']}, {paths['report']}, {paths['ladder']}")
    if apply is not None:
        if d.selected:
            write_overlay(apply, d, str(measured), protected=models)
            print_fn(f"wrote overlay {apply} ({', '.join(d.selected)})")
        else:
            print_fn(f"no overlay written to {apply}: no effect was selected")
    return d


def benchmark_diagnosis(measured, out) -> str:
    """What the benchmark times: diagnose one measurement over the whole library; returns the verdict."""
    return run_diagnose(measured, (), out, print_fn=lambda *_: None).verdict
