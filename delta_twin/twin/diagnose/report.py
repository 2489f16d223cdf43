"""What a diagnosis writes: the --apply overlay, the ladder plot, report.md, the JSON files, the console summary."""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import yaml

from delta_twin.core.contract import CHANNELS
from delta_twin.core.errors import ConfigError
from delta_twin.effects import builtin_effects
from delta_twin.io.config import config_dir
from delta_twin.io.files import write_json, write_text
from delta_twin.io.measurement import Measurement
from delta_twin.twin.compare import Comparison, plot_residuals
from delta_twin.twin.compare import residuals as channel_residuals
from delta_twin.twin.diagnose.diagnosis import Diagnosis
from delta_twin.twin.diagnose.objective import LOWPASS_HZ
from delta_twin.twin.diagnose.verdict import MIN_BIC_DROP, MIN_EXCESS_FRACTION


def overlay_document(d: Diagnosis, measured: str) -> str:
    """The YAML overlay with the selected effects and their fitted parameters."""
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
    path = Path(path)
    guarded = [config_dir() / "robot.yaml", config_dir() / "effects.yaml", *map(Path, protected)]
    if any(path.resolve() == Path(g).resolve() for g in guarded if Path(g).exists()):
        raise ConfigError(f"{path}: --apply would overwrite a config file this diagnosis read; give a new file")
    if not d.selected:
        raise ConfigError(f"{path}: not written: no effect was selected (verdict {d.verdict})")
    return write_text(path, overlay_document(d, measured))


def plot_ladder(d: Diagnosis, path) -> Path:
    """Residual RMS / noise floor per channel: the ideal model, then each selected effect added in turn."""
    from delta_twin.io.figures import plt, save_figure     # matplotlib only when a figure is drawn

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
    """report.md: verdict, ranking table, ladder table(s), the figures, the method."""
    def f(x):
        return "-" if x is None or not np.isfinite(x) else f"{x:.3g}"

    chans = [c for c in CHANNELS if c in d.noise_floor]
    lines = [f"# Diagnosis: {measurement.source.name}", "", f"Measurement: {measurement.describe()}.", "",
             "Model: " + " + ".join(sources or ["built-in robot"]) + ".", "",
             f"**Verdict: {d.verdict}.** Selected: {', '.join(d.selected) or 'none'}.", ""]
    if d.verdict == "unexplained":
        lines += ["Standing out, not explained:", ""] + [f"- {b['text']}" for b in d.standing_out.values()
                                                         if not b["explained"]] + [""]
        lines += [f"The remaining residual correlates with: {d.correlations.get('summary')}.", ""]
    elif d.verdict == "nominal":
        lines += ["Nothing selected: every judged channel is within its noise floor (the nominal model suffices).", ""]
    lines += ["## Ranking (each effect alone on the nominal model)", "",
              "| rank | effect | fitted parameters (1 sigma) | BIC | plant runs | "
              + " | ".join(f"{c} after" for c in chans) + " |",
              "|" + "---|" * (5 + len(chans))]
    for i, c in enumerate(d.ranking):
        par = ", ".join(f"{n} = {v:.4g} +- {s:.2g}" for n, v, s in zip(c.fitted, c.values, c.std))
        star = " (linearised)" if c.predicted else ""
        lines.append(f"| {i + 1} | {c.name}{star} | {par} | {c.criterion:.1f} | {c.runs} | "
                     + " | ".join(f(c.rms_after.get(ch)) for ch in chans) + " |")
    lines += ["", "## Ladder (residual RMS per channel)", "",
              "| model | " + " | ".join(chans) + " |", "|" + "---|" * (1 + len(chans)),
              "| noise floor | " + " | ".join(f(d.noise_floor[c]) for c in chans) + " |"]
    for label, rms in d.ladder:
        lines.append(f"| {label} | " + " | ".join(f(rms.get(c)) for c in chans) + " |")
    if d.selected and d.noise_floor_final:
        # from the final model's residual: below the nominal floor where that held the effect's own vibration
        lines.append("| noise floor, final residual | " + " | ".join(f(d.noise_floor_final.get(c)) for c in chans) + " |")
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
              "the verdict judges a channel by the floor of the final model's residual where that is below half of it "
              "(the nominal floor then held the effect's own vibration); parameters by a "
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
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"ladder": plot_ladder(d, out / "ladder.png")}
    if d.final_model is not None:
        comp = Comparison(measurement, channel_residuals(measurement, d.final_model), list(cfg.sources))
        paths["residuals"] = plot_residuals(comp, out / "residuals_final.png",
                                            title="measured - (model + " + (", ".join(d.selected) or "nothing") + ")")
    paths["details"] = write_json(out / "diagnosis_details.json", d.details())
    paths["report"] = write_text(out / "report.md", report_markdown(d, measurement, list(cfg.sources)))
    paths["json"] = write_json(out / "diagnosis.json", d.as_json())
    return paths


def format_summary(d: Diagnosis) -> str:
    """The console summary: the ranking, what was selected, the verdict, the cost."""
    lines = [f"{'rank':<5}{'effect':<26}{'BIC':>12}{'runs':>6}  parameters"]
    for i, c in enumerate(d.ranking):
        par = ", ".join(f"{n} = {v:.4g} +- {s:.2g}" for n, v, s in zip(c.fitted, c.values, c.std))
        lines.append(f"{i + 1:<5}{c.name:<26}{c.criterion:>12.1f}{c.runs:>6}  {par}")
    lines.append(f"selected: {', '.join(d.selected) or 'none'}; verdict: {d.verdict}"
                 + (f" (remaining residual: {d.correlations.get('summary')})" if d.verdict == "unexplained" else ""))
    if d.verdict == "unexplained":
        lines += [f"  standing out: {b['text']}" for b in d.standing_out.values() if not b["explained"]]
    lines.append(f"{d.runs} plant runs, {d.wall_time_s:.1f} s")
    return "\n".join(lines)
