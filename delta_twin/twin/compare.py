"""Compare a measurement with the twin: where the model fails (``delta-twin compare``).

The measured command is replayed through the same ``Plant`` the nodes run, and the model is
evaluated at each channel's own stamps (one plant run, outputs at the union of all stamps
inside the command's span; stamps outside it are not compared and the report says how many).

Residual = measured - model per channel (motor angles q_a..c, P's position, velocity and
acceleration r_P, v_P, a_P as vectors, driving torques TA..TC), its RMS, maximum, noise floor
and the windows where it stands out, labelled with the motion phase, all come from the one
residual engine, :mod:`delta_twin.twin.residuals` (its docstring has the rules), which the live
``monitor`` uses too. Motor angles compare against the plant's, which follows the command
exactly, as the model's sensors read them (an effect on the measurement, an encoder offset, adds
to them: :func:`as_measured`): that is the measured tracking error (or, with a command
reconstructed from the motor angles, what the smoothing removed). A command reconstructed from
the motor angles carries what the encoders add: the plant then runs the motion that reads as it
(``Effect.true_motion``: the angles less an encoder offset), so an offset shows at the tool point.

Here: the model at the measured stamps (:func:`evaluate_model`), the :class:`Comparison` and its
table, report, plot and files, and ``run_compare`` (``delta-twin compare``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from delta_twin.core.contract import AXES, CHANNELS, UNITS
from delta_twin.io.measurement import Measurement
from delta_twin.plant.loop import Plant
# the engine's names, importable from here as before (diagnose and the tests use them)
from delta_twin.twin.residuals import (MAX_WINDOWS, PEAK_FRACTION, REST_FRACTION, WINDOW_S, WINDOW_Z,  # noqa: F401
                                       ChannelResidual, Window, channel_noise_floor, channel_residual,
                                       find_windows, label_phase, quantisation_step)

_MODEL_ARRAY = {"q_a": ("q", 0), "q_b": ("q", 1), "q_c": ("q", 2), "r_P": ("p", None), "v_P": ("v", None),
                "a_P": ("a", None), "TA": ("tau", 0), "TB": ("tau", 1), "TC": ("tau", 2)}


# -- model at the measured stamps --------------------------------------------------------------
@dataclass
class ModelSamples:
    """The model's value of every measured channel at that channel's stamps (inside the command span)."""

    values: dict[str, np.ndarray]          # channel -> (N,) or (N, 3)
    index: dict[str, np.ndarray]           # channel -> indices of the measured samples compared
    info: dict = field(default_factory=dict)


def compared_stamps(measurement: Measurement) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Per channel the indices of its samples inside the command's span, and the union of their stamps."""
    c = measurement.command
    index = {}
    for name in measurement.present:
        t = measurement.channels[name].t
        index[name] = np.flatnonzero((t >= c.t[0]) & (t <= c.t[-1]))
    stamps = [measurement.channels[n].t[i] for n, i in index.items()]
    t_all = np.unique(np.concatenate(stamps)) if stamps else np.zeros(0)
    return index, t_all


def evaluate_model(cfg: Mapping, measurement: Measurement, progress: Callable | None = None) -> ModelSamples:
    """One plant run of cfg on the measured command; the outputs picked at each channel's stamps."""
    index, t_all = compared_stamps(measurement)
    plant = Plant.from_config(cfg)                 # starts where the measured command starts
    command = measurement.command
    if measurement.command_source != "joint_reference":
        # rebuilt from the measured angles: what the robot did is the command as its encoders would not read it
        for effect in plant.effects:
            if effect.acts_on_measurement:
                command = effect.true_motion(command)
    result = plant.run(command, t_out=t_all, progress=progress)
    values = {}
    for name, idx in index.items():
        rows = np.searchsorted(t_all, measurement.channels[name].t[idx])
        attr, col = _MODEL_ARRAY[name]
        arr = getattr(result, attr)[rows]
        values[name] = arr if col is None else arr[:, col]
    info = {"wall_time_s": result.info.get("wall_time_s"), "n_steps": result.info.get("n_steps"),
            "n_evaluations": result.info.get("n_evaluations"),
            "effects": result.info.get("effects", {}), "n_stamps": len(t_all),
            "joints_unloaded_fraction": unloaded_fraction(result.info.get("joint_forces_N"))}
    return as_measured(ModelSamples(values, index, info), plant.effects)


def unloaded_fraction(joint_forces_N) -> float | None:
    """The fraction of output samples at which some spherical joint carries no force at all: with clearance, a
    ball off its socket wall (in flight across its gap). None where the plant gives no per-joint forces. An ideal
    joint's constraint force is zero only by coincidence; a contact's is zero whenever the ball has left the wall."""
    if joint_forces_N is None or np.ndim(joint_forces_N) != 3 or len(joint_forces_N) == 0:
        return None
    return float(np.mean(np.any(np.linalg.norm(joint_forces_N, axis=2) == 0.0, axis=1)))


def as_measured(model: ModelSamples, effects: Sequence) -> ModelSamples:
    """The model's samples as its sensors report them: each effect's ``measured`` applied per channel.

    Effects on the dynamics leave them unchanged (the identity); an effect on the measurement (an
    encoder offset) changes what the model's sensors read, not its motion. Returns a new ModelSamples.
    """
    values = dict(model.values)
    for effect in effects:
        if effect.acts_on_measurement:
            values = {name: np.asarray(effect.measured(name, v)) for name, v in values.items()}
    return ModelSamples(values, model.index, model.info)


# -- residuals ---------------------------------------------------------------------------------
def residuals(measurement: Measurement, model: ModelSamples, *, windows: bool = True,
              noise_floor: Mapping[str, float] | None = None) -> dict[str, ChannelResidual]:
    """ChannelResidual per compared channel (the engine's); noise_floor given: use it instead of estimating."""
    out = {}
    for name, idx in model.index.items():
        ch = measurement.channels[name]
        out[name] = channel_residual(
            name, ch.t[idx], ch.values[idx], model.values[name], measurement.command, windows=windows,
            noise_floor=None if noise_floor is None or name not in noise_floor else noise_floor[name],
            not_compared=len(ch.t) - len(idx))
    return out


# -- the whole comparison ----------------------------------------------------------------------------
@dataclass
class Comparison:
    """A measurement against one model config: per-channel residuals and what was not compared."""

    measurement: Measurement
    channels: dict[str, ChannelResidual]
    config_sources: list[str]
    model_info: dict = field(default_factory=dict)

    @property
    def not_compared(self) -> list[str]:
        return self.measurement.missing

    def rms(self) -> dict[str, float]:
        return {n: c.rms for n, c in self.channels.items()}

    def as_dict(self) -> dict:
        m = self.measurement
        return {"measurement": str(m.source), "form": m.form, "command_source": m.command_source,
                "t0_abs_s": m.t0_abs_s, "config_sources": self.config_sources,
                "channels": {n: c.as_dict() for n, c in self.channels.items()},
                "not_compared": self.not_compared, "notes": m.notes,
                "model": {k: v for k, v in self.model_info.items() if k != "effects"},
                "effects": self.model_info.get("effects", {})}


def compare(measurement: Measurement, cfg: Mapping, progress: Callable | None = None) -> Comparison:
    """Replay the measured command through the plant of cfg and compute every channel's residual."""
    model = evaluate_model(cfg, measurement, progress=progress)
    return Comparison(measurement, residuals(measurement, model), list(cfg.sources), model.info)


# -- output ----------------------------------------------------------------------------------------
def _fmt(x: float) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:.3g}"


def table_rows(comparison: Comparison) -> list[list[str]]:
    rows = []
    for name in CHANNELS:
        c = comparison.channels.get(name)
        if c is None:
            rows.append([name, UNITS[name], "not measured", "", "", "", ""])
            continue
        ratio = c.rms / c.noise_floor if c.noise_floor > 0 else math.inf
        win = "; ".join(f"{w.t_start:.3f}-{w.t_end:.3f} s {w.phase}" for w in c.windows) or "none"
        rows.append([name, c.unit, _fmt(c.rms), _fmt(c.max), _fmt(c.noise_floor), _fmt(ratio), win])
        for ax, st in c.axis_stats().items():
            rows.append([f"  {name}.{ax}", c.unit, _fmt(st["rms"]), _fmt(st["max"]), _fmt(st["noise_floor"]),
                         _fmt(st["rms"] / st["noise_floor"]) if st["noise_floor"] else "inf", ""])
    return rows


HEADER = ["channel", "unit", "RMS", "max", "noise floor", "RMS/noise", "windows (phase)"]


def format_table(comparison: Comparison) -> str:
    """The terminal table: one row per channel (and per axis of a vector)."""
    rows = [HEADER] + table_rows(comparison)
    widths = [max(len(r[i]) for r in rows) for i in range(len(HEADER) - 1)]
    lines = []
    for k, r in enumerate(rows):
        lines.append("  ".join(cell.ljust(w) for cell, w in zip(r[:-1], widths)) + "  " + r[-1])
        if k == 0:
            lines.append("-" * (sum(widths) + 2 * len(widths) + len(HEADER[-1])))
    return "\n".join(lines)


def markdown_table(comparison: Comparison) -> str:
    rows = table_rows(comparison)
    out = ["| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
    out += ["| " + " | ".join(cell.strip() for cell in r) + " |" for r in rows]
    return "\n".join(out)


def report_markdown(comparison: Comparison, plot_name: str | None = "residuals.png", title: str = "Comparison") -> str:
    m = comparison.measurement
    lines = [f"# {title}: {m.source.name}", "",
             f"Measurement: {m.describe()}.", "",
             "Model: " + " + ".join(comparison.config_sources or ["built-in robot"]) + ".", "",
             "Residual = measured - model; r_P, v_P, a_P: norm of the vector residual (per axis below it). "
             "Noise floor: robust (MAD-clipped) RMS of the residual's 4th divided differences. "
             "Windows: where the local "
             "excess power over the noise exceeds its noise spread and a quarter of its peak; phase from the command.",
             "", markdown_table(comparison), ""]
    if comparison.not_compared:
        lines += [f"Not compared (not measured): {', '.join(comparison.not_compared)}.", ""]
    skipped = {n: c.not_compared for n, c in comparison.channels.items() if c.not_compared}
    if skipped:
        lines += ["Samples outside the command's span (not compared): "
                  + ", ".join(f"{n} {k}" for n, k in skipped.items()) + ".", ""]
    if m.notes:
        lines += ["Notes:", ""] + [f"- {n}" for n in m.notes] + [""]
    if plot_name:
        lines += [f"![residuals]({plot_name})", ""]
    return "\n".join(lines)


def plot_residuals(comparison: Comparison, path, title: str | None = None) -> Path:
    """3 x 3 residual plots (motor angles, P, torques) with the windows shaded and labelled."""
    from delta_twin.io.figures import plt, save_figure

    fig, axes = plt.subplots(3, 3, figsize=(14, 9), sharex=True)
    for ax, name in zip(axes.ravel(), CHANNELS):
        c = comparison.channels.get(name)
        ax.set_title(f"{name} residual")
        ax.grid(alpha=0.3)
        if c is None:
            ax.text(0.5, 0.5, "not measured", transform=ax.transAxes, ha="center", va="center", color="0.5")
            continue
        if c.is_vector:
            for k, axn in enumerate(AXES):
                ax.plot(c.t, c.residual[:, k], lw=0.6, alpha=0.7, label=axn)
            ax.plot(c.t, c.series, color="k", lw=0.9, label="|e|")
            ax.legend(fontsize=7, ncol=4)
        else:
            ax.plot(c.t, c.series, color="C3", lw=0.8)
        ax.axhline(c.noise_floor, color="0.4", ls=":", lw=0.8)
        if not c.is_vector:
            ax.axhline(-c.noise_floor, color="0.4", ls=":", lw=0.8)
        for i, w in enumerate(c.windows):
            ax.axvspan(w.t_start, w.t_end, color="C1", alpha=0.2)
            ax.text(0.5 * (w.t_start + w.t_end), 0.97 - 0.08 * (i % 2), w.phase.replace("acceleration", "acc."),
                    transform=ax.get_xaxis_transform(), fontsize=6, ha="center", va="top",
                    bbox={"facecolor": "white", "alpha": 0.7, "edgecolor": "none", "pad": 1})
        ax.set_ylabel(c.unit)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(title or f"{comparison.measurement.source.name}: measured - model (dotted: noise floor, "
                 "shaded: windows)")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
    return Path(path)


def write_outputs(comparison: Comparison, out: Path) -> dict[str, Path]:
    """DIR/report.md, DIR/comparison.json, DIR/residuals.png (each written atomically)."""
    from delta_twin.io.files import write_json, write_text

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"plot": plot_residuals(comparison, out / "residuals.png"),
             "json": write_json(out / "comparison.json", comparison.as_dict())}
    paths["report"] = write_text(out / "report.md", report_markdown(comparison))
    return paths


def run_compare(measured, models: Sequence = (), out=None, *, command_source: str = "auto",
                progress: bool = False, print_fn: Callable = print) -> Comparison:
    """What ``delta-twin compare`` does: load, stack the configs, replay, report."""
    from contextlib import nullcontext

    from delta_twin.effects import build_effects
    from delta_twin.io.config import load_config
    from delta_twin.io.files import replaced_folder
    from delta_twin.io.measurement import load_measurement

    cfg = load_config(list(models))
    build_effects(cfg)                  # bad effect parameters fail before the run
    # one folder, one comparison: DIR is checked now and replaced as a whole once complete
    folder = replaced_folder(out, f"delta-twin compare {measured}") if out is not None else nullcontext()
    with folder as work:
        measurement = load_measurement(measured, command_source=command_source, cfg=cfg)
        callback, close = _progress(progress, "compare")
        try:
            comparison = compare(measurement, cfg, progress=callback)
        finally:
            close()
        print_fn(format_table(comparison))
        if comparison.not_compared:
            print_fn(f"not compared (not measured): {', '.join(comparison.not_compared)}")
        if work is not None:
            paths = write_outputs(comparison, work)
    if out is not None:
        final = {k: Path(out) / Path(p).name for k, p in paths.items()}
        print_fn(f"wrote {final['report']}, {final['json']}, {final['plot']}")
    return comparison


def _progress(enabled: bool, desc: str):
    if not enabled:
        return None, lambda: None
    from delta_twin.io.progress import sim_time_bar

    return sim_time_bar(desc)
