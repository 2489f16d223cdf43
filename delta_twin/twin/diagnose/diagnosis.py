"""``diagnose``: the steps put together (package docstring), and ``Diagnosis``, what it returns."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

import numpy as np

from delta_twin.core.contract import AXES, CHANNELS
from delta_twin.core.errors import ConfigError, DeltaTwinError
from delta_twin.effects import available_effects, build_effects
from delta_twin.io.measurement import Measurement
from delta_twin.twin.compare import ModelSamples, quantisation_step, residuals
from delta_twin.twin.diagnose.fit import Candidate, fitted_std
from delta_twin.twin.diagnose.objective import ANGLE_CHANNELS, Objective, block_key, fitted_channels
from delta_twin.twin.diagnose.runner import Runner
from delta_twin.twin.diagnose.search import Selection, linearised_pass, polish_held, rank, select, try_stated_forms
from delta_twin.twin.diagnose.verdict import (correlations, describe, deviation_levels, floor_scales, judged_blocks,
                                              verdict_of)


@dataclass
class Diagnosis:
    """The result of diagnose: the JSON document plus what the report and the overlay need (SI units)."""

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
    standing_out: dict = field(default_factory=dict)   # block -> ratios, explained, what its residual looks like
    noise_floor_final: dict = field(default_factory=dict)   # channel -> floor re-estimated from the final residual

    def as_json(self) -> dict:
        """diagnosis.json: the keys of issue 4 item 8, the plant runs in all and per candidate (``plant_runs``:
        issue 9 item 7), and ``standing_out`` (issue 9): per channel (and axis)
        whose residual stood out, RMS / noise floor before and after, whether the final model explains
        it, and what its residual looks like (shape, offset, drift, frequency, strongest window, text)."""
        return {
            "noise_floor": self.noise_floor,
            "residual_rms_before": self.residual_rms_before,
            "residual_rms_final": self.residual_rms_final,
            "ranking": [{"effect": c.name,
                         "parameters": {n: float(v) for n, v in zip(c.fitted, c.values)},
                         "uncertainty": {n: float(s) for n, s in zip(c.fitted, c.std)},
                         "criterion": c.criterion,
                         "residual_rms_after": c.rms_after,
                         "plant_runs": int(c.runs),          # what this candidate cost (0: linearised only)
                         "verified": not c.predicted} for c in self.ranking],
            "selected": list(self.selected),
            "verdict": self.verdict,
            "standing_out": self.standing_out,
            "plant_runs": int(self.runs),
            "noise_floor_final": self.noise_floor_final,
        }

    def details(self) -> dict:
        """diagnosis_details.json: the final model's parameters, the ladders, correlations, run counts."""
        return {
            "selected_parameters": self.selected_parameters,
            "selected_uncertainty": self.selected_uncertainty,
            "correlations": self.correlations,
            "ladder": [{"model": label, "residual_rms": rms} for label, rms in self.ladder],
            "ladder_lowpass": [{"model": label, "residual_rms": rms} for label, rms in self.ladder_lowpass],
            "noise_floor_lowpass": self.noise_lowpass,
            "deviation_levels": {k: {"measured": m, "model": s} for k, (m, s) in self.levels.items()},
            "ranking_notes": {c.name: {"runs": c.runs, "run_time_s": c.run_s, "run_evaluations": c.run_evaluations,
                                       "verified": not c.predicted,
                                       "note": c.note} for c in self.ranking},
            "plant_runs": self.runs, "wall_time_s": self.wall_time_s, "notes": self.notes,
            "criterion": "BIC = N ln(RSS_w/N) + k ln N over the noise-weighted residual",
        }


def final_floors(obj: Objective, floors: dict) -> dict:
    """Per fitted channel the noise floor from the block floors of a weighted residual (``Objective.block_floors``
    of the final model's), in the channel's unit; a vector channel's as sqrt(sum of its axes' squared), like the
    nominal floor."""
    ms: dict = {}
    for (name, k, sl) in obj.blocks:
        ms[name] = ms.get(name, 0.0) + (floors[block_key(name, k)] * float(obj.sigma[sl.start])) ** 2
    return {n: math.sqrt(v) for n, v in ms.items()}


def objective_noise(res0: Mapping) -> dict:
    """The Objective's noise floors from the nominal model's residuals (``compare.residuals``): per channel
    {axis: floor} for a vector channel, {"value": floor} else (SI)."""
    return {n: ({ax: c.axis_noise_floor[ax] for ax in AXES} if c.is_vector else {"value": c.noise_floor})
            for n, c in res0.items()}


def diagnose(measurement: Measurement, cfg: Mapping, *, candidates: Sequence[str] | None = None,
             max_effects: int = 3, refine_runs: int = 4, progress: Callable[[str], None] | None = None,
             run_cache: dict | None = None) -> Diagnosis:
    """Try every candidate effect on the residual of measurement against the model of cfg (package docstring).

    candidates: effect names to try (default: the whole library); refine_runs: plant runs
    least_squares may spend per refinement; run_cache: a dict kept between calls, so that
    diagnoses of measurements with the same command and stamps share their plant runs.
    """
    wall0 = time.perf_counter()
    build_effects(cfg)                                  # loads the plugins, validates the model's effects
    library = available_effects()
    active = {e.name for e in cfg.effects}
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
    runner = Runner(cfg, measurement, progress, run_cache)

    base, _ = runner.run({}, None, "nominal model")
    res0 = residuals(measurement, base, windows=False)
    noise = objective_noise(res0)
    for n in ANGLE_CHANNELS:
        if n in res0:       # an encoder's counts: at rest the 4th differences see none of its uniform error
            noise[n]["value"] = max(noise[n]["value"], quantisation_step(res0[n].measured) / math.sqrt(12.0))
    if measurement.command_source != "joint_reference":
        notes.append("motor angles not judged: the command was rebuilt from them (their residual is the "
                     "reconstruction's), so an encoder offset cannot be seen")
    noise_floor = {n: c.noise_floor for n, c in res0.items()}
    rms_before = {n: c.rms for n, c in res0.items()}
    obj = Objective(measurement, base, noise)
    if obj.N == 0:
        raise DeltaTwinError(f"{measurement.source}: nothing to diagnose: neither torques nor end-effector "
                             f"channels were measured, nor motor angles against a recorded command "
                             f"(present: {', '.join(measurement.present)})")
    y0 = obj.vector(base)
    r_base = obj.data - y0
    fixed_rms = {n: rms_before[n] for n in rms_before if n not in fitted_channels(measurement)}

    def rms_of(residual):
        """Per channel the residual RMS [channel unit]; channels not fitted keep their nominal value."""
        return {n: (obj.channel_rms(residual).get(n, fixed_rms.get(n))) for n in CHANNELS if n in rms_before}

    cands = linearised_pass(names, library, cfg, runner, obj, y0, notes)
    bic0 = obj.bic(r_base, 0)
    cands = rank(cands, runner, obj, bic0, refine_runs, rms_of)
    cands = sorted([polish_held(cands[0], library, runner, obj, y0, rms_of)] + cands[1:], key=lambda c: c.criterion)
    cands = try_stated_forms(cands, library, runner, obj, y0, refine_runs, rms_of, notes)
    sel = select(cands, runner, obj, base, y0, max_effects, refine_runs, rms_of, notes)

    def judged(sel):
        chaotic = any(c.spec.chaotic for c in sel.selected)
        ladder_lp = [(label, obj.lowpass_ratio(r)) for (label, _), r in zip(sel.ladder, sel.ladder_residuals)]
        levels = deviation_levels(obj, y0, obj.data - sel.residual)
        # an impact effect whose final run has no impacts (every ball on its wall throughout: held by a preload)
        held = chaotic and sel.model.info.get("joints_unloaded_fraction") == 0.0
        floors = obj.block_floors(sel.residual)
        scales = floor_scales(floors)
        standing = judged_blocks(obj, r_base, sel.residual, sel.selected, chaotic, lp_noise, levels, held, scales)
        return chaotic, ladder_lp, levels, held, floors, scales, verdict_of(standing, sel.selected), standing

    lp_noise = obj.lowpass_noise()
    chaotic, ladder_lp, levels, held, floors, scales, verdict, standing = judged(sel)
    if sel.selected and verdict == "unexplained" and standing and not any(b["explained"] for b in standing.values()):
        # a selection that explains none of the channels that stood out is fitted to the shadow of another cause (a
        # torque delay of 1 ms took a viscous friction of 0.38 N m s, every torque still 7-20 x its floor)
        names = ", ".join(c.name for c in sel.selected)
        notes.append(f"{names}: not selected: with {'it' if len(sel.selected) == 1 else 'them'} no channel that "
                     f"stood out is explained ({', '.join(standing)} stay above their floors): the cause is likelier "
                     "an effect of another kind, in no library")
        sel = Selection([], [], r_base, base, sel.ladder[:1], sel.ladder_residuals[:1])
        chaotic, ladder_lp, levels, held, floors, scales, verdict, standing = judged(sel)
    if held:
        notes.append("the selected model's balls never leave their socket walls (held): its deviation is smooth "
                     "and is judged as it is, not by the level of impacts")
    floor_final = final_floors(obj, floors)
    lowered = {k: g for k, g in scales.items() if g < 1.0}
    if sel.selected and lowered:
        notes.append("noise floors from the final model's residual, where the nominal model's held the effect's own "
                     "high-frequency content: " + ", ".join(f"{k} {g:.2g} x the nominal floor" for k, g in lowered.items()))
    for key, b in standing.items():
        b.update(describe(obj, sel.residual, key, measurement.command))
    if verdict == "unexplained":
        notes.append("unexplained: " + "; ".join(b["text"] for b in standing.values() if not b["explained"]))
        notes += [f"{c.name}: {c.spec.unexplained_hint.format(**c.parameters())}" for c in sel.selected
                  if c.spec.unexplained_hint]
    sel_parameters, sel_unc = {}, {}
    if sel.selected:
        J = np.column_stack([c.J for c in sel.selected])
        scale = np.concatenate([c.scale for c in sel.selected])
        std = fitted_std(obj, J, sel.residual, scale, chaotic)
        k = 0
        for c, th in zip(sel.selected, sel.thetas):
            sel_parameters[c.name] = c.parameters(th)
            sel_unc[c.name] = {n: float(s) for n, s in zip(c.fitted, std[k:k + len(c.fitted)])}
            k += len(c.fitted)
    return Diagnosis(noise_floor, rms_before, rms_of(sel.residual), cands, [c.name for c in sel.selected],
                     sel_parameters, sel_unc, verdict, correlations(measurement, obj, sel.residual), sel.ladder,
                     ladder_lp, lp_noise, levels, runner.runs, time.perf_counter() - wall0, notes,
                     list(cfg.plugins), sel.model, standing, floor_final)
