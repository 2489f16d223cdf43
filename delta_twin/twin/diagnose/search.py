"""Which effects, in which order: the linearised ranking, the refinement of the best, the greedy selection.

1. *Linearised pass (ranking).* Each candidate is linearised (``fit.linearise``: one run, or
   one per parameter) and stepped to theta1; one run at theta1 gives the true residual after
   and the criterion. A candidate whose prediction is not significant (criterion not at least
   MIN_BIC_DROP below the nominal model's) or far behind the best (by more than VERIFY_MARGIN)
   keeps the linearised values (marked so in the report) and costs no further run. The smooth candidates
   are linearised first: a chaotic one's coarse grid is scored without what the sensitivities of those whose
   own step is significant fit (``fit.without_nuisance``), so that a payload beside a clearance does not pull it.
2. *Refinement.* The best candidate (and any within MIN_BIC_DROP of its criterion) is refined
   on real plant runs (``fit.refine``).
   *Second form* (``try_stated_forms``): where the best candidate leaves a part off that the model
   does not state (``FitSpec.try_stated``: the rods' stretching) and a channel above its noise, it is
   fitted once more with that part stated and fitted too, from the first fit; the better form is kept.
   Where that form ran on a fast analysis (``FitSpec.try_stated_simulation``), it is fitted again on the
   effect's own (``polish_stated_form``), from the parameters ``FitSpec.try_stated_keep`` names. Where the
   model states that part (the best candidate was fitted with it from the start) and a channel stays above its
   noise, it is fitted again by Gauss-Newton steps from its fit (``polish_model_stated_form``). A form with that
   part on takes the effect's ``FitSpec.stated_resolution`` where the model's is coarser (``make_candidate``).
3. *Greedy selection.* After the first effect, each remaining candidate is added in the
   linearisation (its sensitivities from step 1, the selected effects' parameters free too:
   no runs); the best prediction, if significant, is verified with a real run and refined
   jointly; it is kept by the stop rule (``verdict.significant``). Selection stops there, or
   after ``max_effects``.

An effect is selected only if it also matters physically: a candidate whose fitted values (alone,
or jointly when added) are all below the smallest sizes its class declares (``fit_significant``,
``FitSpec.negligible``) is not selected, however strong the statistics, and the notes say it was
found negligible; the selection goes on with the others.

A chaotic effect (impacts) is fitted on the residual low-passed at LOWPASS_HZ; the criterion
always uses the raw residual, so that candidates compare on the same data. Once a chaotic effect is
selected, what is left is partly its own irreproducible part: two runs of the selected model that differ
only in the realisation of their impacts (rtol changed by REALISATION_RTOL_STEPS) leave a low-passed residual
between them (``realisation_spread``) as large as what is left against the robot (measured on rattling
clearance: the tool point 1.2-6.5 x its low-passed floor either way). A further effect is selected only if it
lowers the low-passed residual power by more than that spread's (``lowpassed_power``, the largest of the
realisations): one fitted to the realisations' difference (a payload error of -0.5 +- 3 kg with clearance hidden
alone, in two recordings of four: power 16 and 25 removed against spreads of 33 and 38) is not; the notes say so.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable, Mapping, Sequence

import numpy as np

from delta_twin.core.errors import ConfigError, DeltaTwinError
from delta_twin.effects import FitSpec
from delta_twin.twin.compare import ModelSamples
from delta_twin.twin.diagnose.fit import (Candidate, bounds, effects_of, fitted_std, is_held, linear_step, linearise,
                                          lowpassed_columns, parameter_std, refine, screened_out, split_theta,
                                          start_parameters, values_text, verify)
from delta_twin.twin.diagnose.objective import Objective
from delta_twin.twin.diagnose.runner import Runner, merge_simulation
from delta_twin.twin.diagnose.verdict import MIN_BIC_DROP, at_noise_floor, excess_fraction, harmed_blocks, significant

#: a candidate predicted more than this behind the best is not verified with a run
VERIFY_MARGIN = 50.0
#: CHOSEN: the relative changes of rtol that give other realisations of a chaotic model's impacts (the same
#: model otherwise; a 1 % change parts the runs after the first impacts, test_compiled_runs); their largest
#: low-passed difference from the selected run, per channel, is the realisation spread (two runs: ~1 s with
#: clearance on the compiled analysis)
REALISATION_RTOL_STEPS = (0.01, 0.02)
#: CHOSEN: at most this many Gauss-Newton steps from the fit of held balls (``polish_held``: four runs each, ~2 s
#: here). Measured 2026-12-22 on the engine's held balls 0.15 mm / 800 N (with a viscous friction of 0.2 N m s beside):
#: the grid and its step ended at 0.1485 mm and 821 N, the torques 154 / 74 / 138 -> 29 / 31 / 21 N m RMS
HELD_POLISH_PASSES = 2
#: CHOSEN: at most this many Gauss-Newton steps (fresh sensitivities each) of a second form fitted again on its
#: full analysis (``polish_stated_form``), stopping when one lowers the criterion by less than MIN_BIC_DROP. On
#: the independent engine's beams 30 % softer (tests/integration/test_independent_engine_beams.py) the criterion
#: fell 7999 -> 5885 -> 3040 -> 3002 -> 3000 from a bag (stopped after 4) and 4343 -> 4054 -> 3517 -> 2154 ->
#: 1969 -> 1948 from a CSV (5): two steps left the CSV's r_P at 1.8 x its floor, the axial scale 24 % low
POLISH_MAX_PASSES = 5


def make_candidate(n: str, cls, cfg: Mapping, notes: list[str]) -> Candidate | None:
    """The candidate of effect n (class cls) at its start values, or None (with a note) if it cannot be fitted."""
    spec = FitSpec.of(cls)
    spec = replace(spec, limits=cls.fit_limits(cfg.robot))
    stated = start_parameters(cls, cfg, spec)
    params = spec.at_stated_resolution(stated)
    if params != stated:
        notes.append(f"{n}: fitted at {resolution_text(spec, stated)}")
    try:
        cls(params)
    except ConfigError as exc:
        notes.append(f"{n}: skipped, no start values for all parameters ({exc}); declare fit_start")
        return None
    fitted = tuple(p for p in spec.parameters if p in params
                   and not (p in spec.when_stated and float(params[p]) == 0.0))      # off unless the model states it
    if not fitted:
        notes.append(f"{n}: skipped, no numeric parameter to fit")
        return None
    return candidate_at(n, cls, spec, params, fitted)


def candidate_at(n: str, cls, spec: FitSpec, params: Mapping, fitted: tuple[str, ...]) -> Candidate:
    """The candidate of effect n (class cls) starting from params, with the parameters ``fitted`` free: each
    scaled by its start value (1 where that is zero), within the class's bounds."""
    theta0 = np.array([float(params[p]) for p in fitted])
    scale = np.array([abs(v) if v != 0 else 1.0 for v in theta0])
    return Candidate(n, spec, dict(params), fitted, scale, bounds(cls, fitted, scale, spec.limits), theta0 / scale)


def linearised_pass(names: Sequence[str], library: Mapping, cfg: Mapping, runner: Runner, obj: Objective,
                    y0: np.ndarray, notes: list[str]) -> list[Candidate]:
    """Step 1 before verification: each candidate linearised and stepped, its criterion predicted (no run more)."""
    r_base = obj.data - y0
    made = {}
    for n in names:
        c = make_candidate(n, library[n], cfg, notes)
        if c is not None:
            made[n] = c
    # the smooth candidates first: their sensitivities are what a chaotic one's fit leaves out (without_nuisance)
    order = sorted(made, key=lambda n: made[n].spec.chaotic)
    cands: list[Candidate] = []
    bic0 = obj.bic(r_base, 0)
    for n in order:
        c = made[n]
        # the smooth candidates whose own linear step is significant: a chaotic fit leaves their part out
        smooth = [s for s in cands if not s.spec.chaotic and not s.screened and s.J is not None
                  and s.criterion < bic0 - MIN_BIC_DROP]
        nuisance = np.column_stack([s.J for s in smooth]) if (c.spec.chaotic and smooth) else None
        if nuisance is not None and c.spec.grid:
            notes.append(f"{c.name}: its grid scored without what the sensitivities of "
                         f"{', '.join(s.name for s in smooth)} fit (each significant alone)")
        if screened_out(c, obj, r_base):
            # it must show on channels that are within their noise: no run (its start run alone can cost
            # most of a whole-library diagnosis: clearance, ~45 000 evaluations of the equations of motion)
            c.offset, c.J = np.zeros_like(y0), np.zeros((len(y0), len(c.fitted)))
            c.theta = np.array([c.spec.null[p] / s if p in c.spec.null else t
                                for p, s, t in zip(c.fitted, c.scale, c.theta0)])
            c.residual, c.criterion, c.predicted, c.screened = r_base.copy(), obj.bic(r_base, len(c.fitted)), True, True
            how = " (low-passed)" if c.spec.chaotic else ""
            c.note = (f"ruled out before any run: {', '.join(c.spec.screen_channels)} within the noise on the nominal "
                      f"model{how}, where the effect shows first")
            notes.append(f"{c.name}: {c.note}")
            cands.append(c)
            continue
        try:
            linearise(c, runner, obj, y0, nuisance)
        except DeltaTwinError as exc:
            notes.append(f"{c.name}: skipped, its plant run failed: {exc}")
            continue
        target = obj.lowpass(r_base - c.offset) if c.spec.chaotic else r_base - c.offset
        Jf = lowpassed_columns(obj, c.J) if c.spec.chaotic else c.J
        c.theta = linear_step(target, Jf, c.theta0, c.bounds)
        predicted = r_base - c.offset - c.J @ (c.theta - c.theta0)
        c.residual, c.criterion, c.predicted = predicted, obj.bic(predicted, len(c.fitted)), True
        cands.append(c)
    if not cands:
        raise DeltaTwinError("diagnose: no candidate effect could be tried (" + "; ".join(notes) + ")")
    return sorted(cands, key=lambda c: names.index(c.name))


def rank(cands: list[Candidate], runner: Runner, obj: Objective, bic0: float, refine_runs: int,
         rms_of: Callable[[np.ndarray], dict]) -> list[Candidate]:
    """Steps 1 and 2: verify the competitive predictions, refine the best; the candidates by criterion."""
    best_pred = min(c.criterion for c in cands)
    for c in cands:
        worth = c.criterion < bic0 - MIN_BIC_DROP and c.criterion < best_pred + VERIFY_MARGIN
        # a fit below the effect's smallest size worth reporting is never selected: no plant run for it
        # (a clearance fitted to 1e-13 m on a robot without any makes a contact too stiff to integrate)
        if c.screened:
            pass
        elif worth and negligible(c, c.theta):
            c.note = "fitted below its smallest size worth reporting: not verified, not selectable"
        elif worth:
            verify_or_mark(c, runner, obj)
        else:
            c.note = "criterion and residual after from the linearisation (prediction not competitive)"
        c.rms_after = rms_of(c.residual)
    cands.sort(key=lambda c: c.criterion)
    best = cands[0].criterion
    for c in cands:
        if (c.criterion <= best + MIN_BIC_DROP and not negligible(c, c.theta) and not c.screened
                and not c.unrunnable):
            if c.predicted and not verify_or_mark(c, runner, obj):
                continue
            refine([c], runner, obj, refine_runs)
            c.rms_after = rms_of(c.residual)
    for c in cands:
        if c.std is None:
            c.std = parameter_std(c.J, c.residual, c.scale)
    cands.sort(key=lambda c: c.criterion)
    return cands


def verify_or_mark(c: Candidate, runner: Runner, obj: Objective) -> bool:
    """``verify``; where the model refuses its fitted values or its run fails (a payload error fitted to -100 kg
    leaves no payload), the candidate keeps its prediction, is marked ``unrunnable`` (never selected) and its
    criterion is infinite. Returns whether it ran."""
    try:
        verify(c, runner, obj)
        return True
    except DeltaTwinError as exc:
        c.unrunnable = str(exc)
        c.note = f"its fitted values ({values_text(c, c.theta)}) could not be run: {exc}; not selectable"
        c.criterion = math.inf
        return False


def polish_held(c: Candidate, library: Mapping, runner: Runner, obj: Objective, y0: np.ndarray,
                rms_of: Callable[[np.ndarray], dict]) -> Candidate:
    """Held balls (a chaotic candidate fitted off its grid's bound: smooth, in a valley +-1 % wide in the preload):
    Gauss-Newton steps from the fit with fresh differences (``linearise`` at the fitted values, no grid), at most
    HELD_POLISH_PASSES, each kept while it lowers the criterion by MIN_BIC_DROP; the better candidate returned."""
    for _ in range(HELD_POLISH_PASSES):
        if c.predicted or not is_held(c, c.theta) or at_noise_floor(obj, c.residual):
            return c
        c2 = candidate_at(c.name, library[c.name], c.spec, c.parameters(), c.fitted)
        try:
            gauss_newton_step(c2, runner, obj, y0, grid=False)
        except DeltaTwinError:
            return c
        c2.runs += c.runs
        if not c2.criterion < c.criterion - MIN_BIC_DROP:
            c.runs = c2.runs
            return c
        c2.std = fitted_std(obj, c2.J, c2.residual, c2.scale, True)
        c2.rms_after = rms_of(c2.residual)
        c2.note = (c.note + "; " if c.note else "") + (f"a Gauss-Newton step from the fit (held balls): criterion "
                                                       f"{c.criterion:.1f} -> {c2.criterion:.1f}")
        c = c2
    return c


def gauss_newton_step(c: Candidate, runner: Runner, obj: Objective, y0: np.ndarray, grid: bool = True) -> None:
    """From c's start: its sensitivities (``linearise``; ``grid`` false: its grid not run), the bounded linear step
    (on the low-passed residual for a chaotic effect, as it is fitted), one run there (``verify``)."""
    linearise(c, runner, obj, y0, grid=grid)
    target, J = obj.data - y0 - c.offset, c.J
    if c.spec.chaotic:
        target, J = obj.lowpass(target), lowpassed_columns(obj, J)
    c.theta = linear_step(target, J, c.theta0, c.bounds)
    verify(c, runner, obj)


def try_stated_forms(cands: list[Candidate], library: Mapping, runner: Runner, obj: Objective, y0: np.ndarray,
                     refine_runs: int, rms_of: Callable[[np.ndarray], dict], notes: list[str]) -> list[Candidate]:
    """The best candidate again with the parts of it the model leaves off (``FitSpec.try_stated``) stated and
    fitted too, where it leaves a channel above its noise without them; the better form is kept. Where the model
    states them already, the candidate is fitted again from its fit instead (``polish_model_stated_form``)."""
    c = cands[0]
    extra = {p: v for p, v in c.spec.try_stated.items() if p in c.spec.when_stated and p not in c.fitted}
    if not extra:
        return polish_model_stated_form(cands, library, runner, obj, y0, refine_runs, rms_of, notes)
    if c.predicted or at_noise_floor(obj, c.residual):
        return cands
    # from the first form's fit: its grid has found the valley, not run again; on the effect's fast analysis
    # where it declares one for the stated form (flexibility: the stretch condensed on the linearised path)
    sim = {**c.spec.simulation, **c.spec.try_stated_simulation}
    first = {**c.parameters(), **extra}
    c2 = candidate_at(c.name, library[c.name], replace(c.spec, grid={}, simulation=sim),
                      c.spec.at_stated_resolution(first), c.fitted + tuple(extra))
    stated = ", ".join(f"{p} = {v:g}" for p, v in extra.items())
    if c2.params != first:
        stated += f", at {resolution_text(c.spec, first)}"
    try:
        gauss_newton_step(c2, runner, obj, y0)
        refine([c2], runner, obj, refine_runs)
    except DeltaTwinError as exc:
        notes.append(f"{c.name}: tried with {stated}: its plant run failed ({exc}); kept without")
        return cands
    c2.runs += c.runs
    c2.rms_after = rms_of(c2.residual)
    if c2.criterion < c.criterion - MIN_BIC_DROP:
        c2.note = (f"fitted without {', '.join(extra)} first (criterion {c.criterion:.1f}), then with it "
                   f"(from {stated}: {c2.criterion:.1f}), kept")
        c2 = polish_stated_form(c, c2, library, runner, obj, y0, refine_runs, rms_of)
        notes.append(f"{c.name}: {c2.note}")
        cands = [c2] + cands[1:]
    else:
        c.runs = c2.runs
        notes.append(f"{c.name}: tried with {stated} (criterion {c2.criterion:.1f} against {c.criterion:.1f}); "
                     "kept without")
    return sorted(cands, key=lambda x: x.criterion)


def resolution_text(spec: FitSpec, params: Mapping) -> str:
    """What ``FitSpec.at_stated_resolution`` changes, in words: 'segments 8 (the model's 4), ...'."""
    return ", ".join(f"{p} {v:g} (the model's {float(params.get(p, 0.0)):g})" for p, v in spec.stated_resolution.items()) + \
        " (the resolution its stated part needs)"


def restart_values(c: Candidate, c2: Candidate) -> dict:
    """Where ``polish_stated_form`` starts: the second form's fitted values of the parameters its effect's
    ``try_stated_keep`` names, the other fitted ones at the first form's start values."""
    keep = c.spec.try_stated_keep
    return {**c2.parameters(), **{n: c.params[n] for n in c2.fitted if n not in keep and n in c.params}}


def polish_stated_form(c: Candidate, c2: Candidate, library: Mapping, runner: Runner, obj: Objective, y0: np.ndarray,
                       refine_runs: int, rms_of: Callable[[np.ndarray], dict]) -> Candidate:
    """The second form, fitted on a fast analysis (``try_stated_simulation``), fitted again on the effect's own
    where it declares ``try_stated_keep`` and leaves a channel above its noise (and, where it declares
    ``try_stated_polish_from``, puts one of those parameters at or above its value): from the fast fit's values of
    those parameters and the other fitted ones' start values (the fast form bends these to make up for what it
    leaves out: the rods' damping, for the stretch's coupling into their ringing), Gauss-Newton steps
    (sensitivities at each) while they lower the criterion by MIN_BIC_DROP (at most POLISH_MAX_PASSES), then
    ``refine``. Kept if its criterion is lower, with a note."""
    keep = c.spec.try_stated_keep
    if not keep or not c.spec.try_stated_simulation or at_noise_floor(obj, c2.residual):
        return c2
    fast = c2.parameters()
    if c.spec.try_stated_polish_from and not any(float(fast[n]) >= v for n, v in c.spec.try_stated_polish_from.items()
                                                  if n in fast):
        return c2
    try:
        c3, runs = gauss_newton_passes(c, library, runner, obj, y0, restart_values(c, c2), c2.fitted, refine_runs)
    except DeltaTwinError as exc:
        c2.note += f"; on its full analysis its plant run failed ({exc}): the fast form kept"
        return c2
    c3.runs = runs + c2.runs
    c3.rms_after = rms_of(c3.residual)
    if c3.criterion < c2.criterion:
        c3.note = f"{c2.note}; fitted again on its full analysis (criterion {c3.criterion:.1f}), kept"
        return c3
    c2.note += f"; fitted again on its full analysis (criterion {c3.criterion:.1f}), the fast form kept"
    c2.runs += runs
    return c2


def gauss_newton_passes(c: Candidate, library: Mapping, runner: Runner, obj: Objective, y0: np.ndarray, values: Mapping,
                        fitted: tuple[str, ...], refine_runs: int) -> tuple[Candidate, int]:
    """Gauss-Newton steps of c's effect from values (fresh sensitivities at each) while they lower the criterion by
    MIN_BIC_DROP, at most POLISH_MAX_PASSES, then ``refine``: (the fitted candidate, the runs it took)."""
    spec = replace(c.spec, grid={})
    runs, best = 0, None
    for _ in range(POLISH_MAX_PASSES):
        c3 = candidate_at(c.name, library[c.name], spec, values, fitted)
        gauss_newton_step(c3, runner, obj, y0)
        runs += c3.runs
        if best is not None and c3.criterion > best.criterion - MIN_BIC_DROP:
            c3 = best if best.criterion < c3.criterion else c3
            break
        best, values = c3, c3.parameters()
    before = c3.runs
    refine([c3], runner, obj, refine_runs)
    return c3, runs + c3.runs - before


def polish_model_stated_form(cands: list[Candidate], library: Mapping, runner: Runner, obj: Objective, y0: np.ndarray,
                             refine_runs: int, rms_of: Callable[[np.ndarray], dict], notes: list[str]) -> list[Candidate]:
    """Where the model states the best candidate's ``try_stated`` part (it was fitted with it from the start, on the
    effect's own analysis: one linear step and a ``refine`` whose Broyden updates keep the first sensitivities) and
    a channel stays above its noise: fitted again by ``gauss_newton_passes`` from its fit, kept if better. Measured
    2026-12-24 on the engine's beams 30 % softer, the model stating stretching rods (bag): the first fit left the
    axial stiffness at 0.739 (truth 0.7), the damping ratio at 0.0089 and a_P.x at 2.5 x its floor."""
    c = cands[0]
    stated = [p for p in c.spec.try_stated if p in c.spec.when_stated and p in c.fitted]
    if not stated or not c.spec.try_stated_keep or c.predicted or at_noise_floor(obj, c.residual):
        return cands
    try:
        c3, runs = gauss_newton_passes(c, library, runner, obj, y0, c.parameters(), c.fitted, refine_runs)
    except DeltaTwinError as exc:
        notes.append(f"{c.name}: fitted again from its fit: its plant run failed ({exc}); the first fit kept")
        return cands
    c3.runs = runs + c.runs
    if c3.criterion < c.criterion - MIN_BIC_DROP:
        c3.rms_after = rms_of(c3.residual)
        c3.note = (f"{c.note + '; ' if c.note else ''}fitted again by Gauss-Newton steps from its fit (criterion "
                   f"{c.criterion:.1f} -> {c3.criterion:.1f}), kept")
        notes.append(f"{c.name}: {c3.note}")
        return sorted([c3] + cands[1:], key=lambda x: x.criterion)
    c.runs = c3.runs
    notes.append(f"{c.name}: fitted again by Gauss-Newton steps from its fit (criterion {c3.criterion:.1f} against "
                 f"{c.criterion:.1f}); the first fit kept")
    return cands


def next_effect(cands, selected, sel_params, current_res, runner, obj, refine_runs):
    """The best next effect: the first from the ranking; then by joint linear prediction, verified and refined.

    Returns (group, thetas, residual, criterion, model) or None when no candidate is left; model
    is None when even the linear prediction is not significant (then no run is made).
    """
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
            u = linear_step(obj.lowpass(target), lowpassed_columns(obj, J), u0, (lo, hi))
        else:
            u = linear_step(target, J, u0, (lo, hi))
        pred = target - J @ (u - u0)
        preds.append((obj.bic(pred, len(u)), c, u, J))
    preds.sort(key=lambda p: p[0])
    bic_pred, c, u, J = preds[0]
    group = selected + [c]
    current_bic = obj.bic(current_res, len(u) - len(c.fitted))
    if bic_pred > current_bic - MIN_BIC_DROP:
        pred = current_res - c.offset - J @ (u - np.concatenate([u_sel, c.theta0]))
        return group, split_theta(u, group), pred, bic_pred, None   # not significant even linearised: no run
    thetas, r, bic, model = refine(group, runner, obj, refine_runs, thetas=split_theta(u, group), J=J)
    return group, thetas, r, bic, model


def negligible(c: Candidate, theta: np.ndarray) -> bool:
    """Whether a candidate's values at scaled theta are all below the smallest sizes its class declares."""
    return c.spec.negligible(dict(zip(c.fitted, np.asarray(theta) * c.scale)))


def _sizes(c: Candidate, theta: np.ndarray) -> str:
    """'name = value (smallest worth reporting: size)' for each parameter with a declared size."""
    values = dict(zip(c.fitted, np.asarray(theta) * c.scale))
    return ", ".join(f"{n} = {values[n]:.3g}, smallest worth reporting {s:.3g}"
                     for n, s in c.spec.significant.items() if n in values)


def realisation_spread(sel: "Selection", runner: Runner, obj: Objective) -> float | None:
    """The low-passed residual power (sum over blocks of (RMS / floor)^2) that runs of the selected (chaotic) model
    at other realisations of its impacts (REALISATION_RTOL_STEPS) leave against the selected run, the largest of
    them; None if one fails."""
    group = sel.selected
    sim = merge_simulation([c.spec for c in group])
    rtol = float(sim.get("rtol", runner.cfg.simulation.rtol))
    y = obj.vector(sel.model)
    names = " + ".join(c.name for c in group)
    powers = []
    for step in REALISATION_RTOL_STEPS:
        try:
            model, _ = runner.run(effects_of(group, sel.thetas), {**sim, "rtol": rtol * (1.0 + step)},
                                  f"{names}: another realisation of its impacts")
        except DeltaTwinError:
            return None
        powers.append(lowpassed_power(obj, y - obj.vector(model)))
    return max(powers)


def lowpassed_power(obj: Objective, residual: np.ndarray) -> float:
    """Sum over the blocks of (low-passed RMS / floor)^2 of a weighted residual."""
    return float(sum(v * v for v in obj.lowpass_ratio(residual).values()))


@dataclass
class Selection:
    """What the greedy selection kept: the effects, their scaled parameters, the model they make."""

    selected: list[Candidate]
    thetas: list[np.ndarray]
    residual: np.ndarray                         # weighted, of the final model
    model: ModelSamples
    ladder: list[tuple[str, dict]]               # (label, {channel: rms}): ideal model, + each effect
    ladder_residuals: list[np.ndarray]


def select(cands: list[Candidate], runner: Runner, obj: Objective, base: ModelSamples, y0: np.ndarray,
           max_effects: int, refine_runs: int, rms_of: Callable[[np.ndarray], dict], notes: list[str]) -> Selection:
    """Step 3: add effects greedily while the stop rule keeps them (at most max_effects)."""
    r_base = obj.data - y0
    sel = Selection([], [], r_base, base, [("ideal model", rms_of(r_base))], [r_base])
    current_bic = obj.bic(r_base, 0)
    spread = None           # once a chaotic effect is selected: its realisation spread (realisation_spread)
    deferred = []           # not selected for harm (harmed_blocks): back in the pool once another effect is
    pool = []
    for c in cands:                 # statistically strong but physically nothing: named, never selected
        if c.screened:
            continue
        if c.unrunnable:
            notes.append(f"{c.name}: not selected, {c.note}")
            continue
        if c.criterion < current_bic - MIN_BIC_DROP and negligible(c, c.theta):
            c.note = (c.note + "; " if c.note else "") + "negligible: " + _sizes(c, c.theta)
            notes.append(f"{c.name}: not selected, found negligible ({_sizes(c, c.theta)})")
        else:
            pool.append(c)
    while len(sel.selected) < max_effects:
        trial = next_effect(pool, sel.selected, sel.thetas, sel.residual, runner, obj, refine_runs)
        if trial is None:
            notes.append(f"stopped after {len(sel.selected)} effect(s): no further candidate")
            break
        group, thetas, res_new, bic_new, model_new = trial
        fraction = excess_fraction(obj, sel.residual, res_new)
        keep = significant(current_bic, bic_new, fraction)          # the stop rule
        if keep and negligible(group[-1], thetas[-1]):
            notes.append(f"{group[-1].name}: not selected, found negligible with "
                         f"{', '.join(c.name for c in group[:-1])} ({_sizes(group[-1], thetas[-1])})")
            pool.remove(group[-1])
            continue
        # an effect fitted to another cause makes up for it on channels it should leave as they were
        harmed = {} if any(c.spec.chaotic for c in group) else harmed_blocks(obj, r_base, res_new)
        if keep and harmed:
            worse = ", ".join(f"{k} from {b:.2g} to {a:.2g} x its noise floor" for k, (b, a) in harmed.items())
            group[-1].note = (group[-1].note + "; " if group[-1].note else "") + f"not selected: its fit takes {worse}"
            others = "".join(f" and {c.name}" for c in group[:-1])
            notes.append(f"{group[-1].name}: not selected: with it{others} the fit takes {worse}, channels within "
                         "their noise on the nominal model (an effect the robot has leaves those as they were)"
                         + ("; tried again, jointly, if another effect is selected" if group[-1] not in deferred else ""))
            pool.remove(group[-1])
            if group[-1] not in deferred:
                deferred.append(group[-1])
            continue
        if keep and spread is not None:
            fall = lowpassed_power(obj, sel.residual) - lowpassed_power(obj, res_new)
            if fall <= spread:
                chaotic = ", ".join(c.name for c in sel.selected if c.spec.chaotic)
                group[-1].note = ((group[-1].note + "; " if group[-1].note else "")
                                  + "not selected: within the realisation spread")
                notes.append(f"{group[-1].name}: not selected: with {chaotic} selected it lowers the low-passed "
                             f"residual power by {fall:.1f} (sum over channels of (RMS / floor)^2), not more than "
                             f"another realisation of the impacts leaves ({spread:.1f})")
                pool.remove(group[-1])
                continue
        if keep:
            # a candidate that harmed a channel fitted alone (or with fewer effects) may have been making up for
            # this one: fitted jointly with it, it may leave those channels as they were
            pool += [c for c in deferred if c not in pool and c not in group]
            if group[-1] in deferred:
                notes.append(f"{group[-1].name}: selected, fitted jointly with "
                             f"{', '.join(c.name for c in group[:-1])}, with which it harms no channel")
            sel.selected, sel.thetas = group, thetas
            sel.residual, current_bic, sel.model = res_new, bic_new, model_new
            sel.ladder.append((f"+ {group[-1].name}", rms_of(res_new)))
            sel.ladder_residuals.append(res_new)
            if spread is None and any(c.spec.chaotic for c in group) and len(sel.selected) < max_effects:
                spread = realisation_spread(sel, runner, obj)
        else:
            where = ("at the noise floor (every fitted channel within its limit)" if at_noise_floor(obj, sel.residual)
                     else "residual left above the noise floor")
            notes.append(f"stopped after {len(sel.selected)} effect(s), {where}: the best next candidate, "
                         f"{group[-1].name}, changes the criterion by {bic_new - current_bic:+.1f} and removes "
                         f"{100 * max(fraction, 0.0):.0f} % of the residual power above the noise (not significant)")
            break
    return sel
