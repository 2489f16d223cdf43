"""Compare a measurement with the twin: where the model fails (``delta-twin compare``).

The measured command is replayed through the same ``Plant`` the nodes run, and the model is
evaluated at each channel's own stamps (one plant run, outputs at the union of all stamps
inside the command's span; stamps outside it are not compared and the report says how many).

Residual = measured - model, per channel:

* ``q_a, q_b, q_c``: motor angle against the command (the plant's motors follow the command
  exactly, so this is the measured tracking error, or with a command reconstructed from the
  motor angles, what the smoothing removed);
* ``r_P, v_P, a_P``: the vector residual of P's position, velocity, acceleration; the series
  is its norm |p_meas - p_model| and the x, y, z components are reported as well;
* ``TA, TB, TC``: driving torques.

Per channel: RMS, maximum of |residual|, a noise-floor estimate and the windows where the
residual stands out, each labelled with the motion phase.

Noise floor: the robust standard deviation of the unit-norm 4th divided differences of the
residual (``measurement.noise_std``: MAD first, then the RMS of the differences within 4 MAD
sigmas): the differences cancel anything locally cubic - the model error of a smooth motion -
and pass white noise and quantisation unchanged, on regular or irregular stamps; the clipping
drops spikes (impacts). Its scatter is about 1 / sqrt(N) relative (14 % at 56 samples). For a
vector channel the floor is sqrt(sum of the per-axis floors squared), the RMS the norm of pure
noise has, so RMS / noise floor ~ 1 means "nothing left but noise" on every channel.
Narrow-band model error near the Nyquist frequency (rod vibrations sampled at less than ~4x
their frequency) also passes the differences and inflates the floor: sample fast enough.

Windows: the local mean square ms(t) of the residual over a sliding window W (20 ms, at least 5
samples) minus the noise variance is the local excess power; a window is a run of samples where
the excess exceeds five times its spread for pure noise (5 sigma^2 sqrt(2 / n): noise alone
makes a window about once in 10^4), a quarter of its largest value (the excess RMS is at least
half its peak) and sigma^2 (the excess RMS is at least the noise floor). Runs closer than W
merge; the five strongest are kept. This finds both smooth offsets and oscillation bursts.

On a quantised channel (motor angles: an encoder's counts, detected as values on a grid)
residuals within half a step count as zero for the windows: the offset a count leaves at rest
is the sensor's, not the model's.

Phases come from the command at the window (speed scale V = max |dq|, A = max |ddq|):
``at rest`` (all |dq| < 2 % V and |ddq| < 2 % A), ``velocity reversal (joint k)`` (dq_k changes
sign inside the window while moving), ``acceleration peak (joint k)`` (a local maximum of |ddq_k|
of at least 80 % of its largest lies in the window), else ``accelerating`` or ``braking`` by the
sign of dq . ddq at the window's peak. ``phase`` is the first of these that applies, in this
order; ``phases`` lists all that occur in the window.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from delta_twin.core.contract import AXES, CHANNELS, UNITS
from delta_twin.io.measurement import Measurement, noise_std
from delta_twin.plant.loop import Plant
from delta_twin.core.trajectory import JointCommand

WINDOW_S = 0.02
WINDOW_Z = 5.0
MAX_WINDOWS = 5
REST_FRACTION = 0.02
PEAK_FRACTION = 0.8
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
    result = plant.run(measurement.command, t_out=t_all, progress=progress)
    values = {}
    for name, idx in index.items():
        rows = np.searchsorted(t_all, measurement.channels[name].t[idx])
        attr, col = _MODEL_ARRAY[name]
        arr = getattr(result, attr)[rows]
        values[name] = arr if col is None else arr[:, col]
    info = {"wall_time_s": result.info.get("wall_time_s"), "n_steps": result.info.get("n_steps"),
            "effects": result.info.get("effects", {}), "n_stamps": len(t_all)}
    return ModelSamples(values, index, info)


# -- residuals ---------------------------------------------------------------------------------
@dataclass
class Window:
    """A time window where a channel's residual stands out."""

    t_start: float
    t_end: float
    t_peak: float
    peak: float                 # max |residual| in the window
    excess_rms: float           # sqrt(local mean square - noise variance) at its peak
    phase: str
    phases: list[str]

    def as_dict(self) -> dict:
        return {"t_start": self.t_start, "t_end": self.t_end, "t_peak": self.t_peak, "peak": self.peak,
                "excess_rms": self.excess_rms, "phase": self.phase, "phases": self.phases}


@dataclass
class ChannelResidual:
    """Residual = measured - model of one channel at its own compared stamps."""

    name: str
    unit: str
    t: np.ndarray
    measured: np.ndarray
    model: np.ndarray
    residual: np.ndarray                    # (N,) or (N, 3)
    noise_floor: float
    axis_noise_floor: dict[str, float] | None = None
    windows: list[Window] = field(default_factory=list)
    not_compared: int = 0                   # samples outside the command's span

    @property
    def is_vector(self) -> bool:
        return self.residual.ndim == 2

    @property
    def series(self) -> np.ndarray:
        """The scalar residual series: the value, or the norm of a vector residual."""
        return np.linalg.norm(self.residual, axis=1) if self.is_vector else self.residual

    @property
    def rms(self) -> float:
        return float(np.sqrt(np.mean(self.series**2))) if len(self.t) else math.nan

    @property
    def max(self) -> float:
        return float(np.max(np.abs(self.series))) if len(self.t) else math.nan

    def axis_stats(self) -> dict[str, dict]:
        if not self.is_vector:
            return {}
        return {ax: {"rms": float(np.sqrt(np.mean(self.residual[:, k] ** 2))),
                     "max": float(np.max(np.abs(self.residual[:, k]))),
                     "noise_floor": self.axis_noise_floor[ax]} for k, ax in enumerate(AXES)}

    def as_dict(self) -> dict:
        return {"unit": self.unit, "samples": int(len(self.t)), "not_compared": self.not_compared,
                "rms": self.rms, "max": self.max, "noise_floor": self.noise_floor,
                "axes": self.axis_stats(), "windows": [w.as_dict() for w in self.windows]}


def channel_noise_floor(t: np.ndarray, residual: np.ndarray) -> tuple[float, dict | None]:
    """Noise floor of a residual (module docstring); for a vector also the per-axis floors."""
    if residual.ndim == 2:
        axes = {ax: noise_std(residual[:, k], t) for k, ax in enumerate(AXES)}
        return float(math.sqrt(sum(v * v for v in axes.values()))), axes
    return noise_std(residual, t), None


def residuals(measurement: Measurement, model: ModelSamples, *, windows: bool = True,
              noise_floor: Mapping[str, float] | None = None) -> dict[str, ChannelResidual]:
    """ChannelResidual per compared channel; noise_floor given: use it instead of estimating."""
    out = {}
    for name, idx in model.index.items():
        ch = measurement.channels[name]
        t, measured = ch.t[idx], ch.values[idx]
        r = measured - model.values[name]
        floor, axes = channel_noise_floor(t, r)
        if noise_floor is not None and name in noise_floor:
            floor = float(noise_floor[name])
            if axes is not None:
                total = math.sqrt(sum(v * v for v in axes.values())) or 1.0
                axes = {k: v * floor / total for k, v in axes.items()}
        cr = ChannelResidual(name, UNITS[name], t, measured, model.values[name], r, floor, axes,
                             not_compared=int(len(ch.t) - len(idx)))
        if windows:
            series = cr.series
            step = quantisation_step(measured) if not cr.is_vector else 0.0
            if step > 0:        # a quantised sensor: offsets within half a step are not the model's
                series = np.sign(series) * np.maximum(np.abs(series) - 0.5 * step, 0.0)
            cr.windows = find_windows(t, series, floor, measurement.command)
        out[name] = cr
    return out


def quantisation_step(values: np.ndarray) -> float:
    """The step of a quantised series (an encoder's count), 0 if the values are not on a grid."""
    v = np.unique(np.asarray(values, dtype=float))
    if len(v) < 10:
        return 0.0
    step = float(np.min(np.diff(v)))
    if step <= 0:
        return 0.0
    k = (v - v[0]) / step
    return step if np.max(np.abs(k - np.round(k))) < 1e-3 else 0.0


# -- windows and phases --------------------------------------------------------------------------
def find_windows(t: np.ndarray, series: np.ndarray, noise: float, command: JointCommand,
                 window_s: float = WINDOW_S, max_windows: int = MAX_WINDOWS) -> list[Window]:
    """Windows where the residual's local excess power over the noise stands out (module docstring)."""
    n = len(t)
    if n < 3:
        return []
    sq = np.concatenate([[0.0], np.cumsum(series**2)])
    dt_med = float(np.median(np.diff(t))) if n > 1 else window_s
    half = 0.5 * max(window_s, 5 * dt_med)
    lo = np.searchsorted(t, t - half, side="left")
    hi = np.searchsorted(t, t + half, side="right")
    count = np.maximum(hi - lo, 1)
    ms = (sq[hi] - sq[lo]) / count
    excess = ms - noise**2
    peak = float(np.max(excess))
    if peak <= noise**2:
        return []               # nowhere does the excess RMS reach the noise floor itself
    threshold = np.maximum(np.maximum(WINDOW_Z * noise**2 * np.sqrt(2.0 / count), 0.25 * peak), noise**2)
    above = excess > threshold
    if not above.any():
        return []
    runs = []
    i = 0
    while i < n:
        if above[i]:
            j = i
            while j + 1 < n and above[j + 1]:
                j += 1
            if runs and t[i] - t[runs[-1][1]] < 2 * half:
                runs[-1] = (runs[-1][0], j)
            else:
                runs.append((i, j))
            i = j + 1
        else:
            i += 1
    found = []
    for i, j in runs:
        seg = slice(i, j + 1)
        k = i + int(np.argmax(excess[seg]))
        m = i + int(np.argmax(np.abs(series[seg])))
        t0, t1 = float(t[i] - half), float(t[j] + half)
        t0, t1 = max(t0, float(t[0])), min(t1, float(t[-1]))
        phase, phases = label_phase(command, t0, t1, float(t[k]))
        found.append(Window(t0, t1, float(t[m]), float(abs(series[m])), float(math.sqrt(excess[k])), phase, phases))
    found.sort(key=lambda w: -w.excess_rms)
    return sorted(found[:max_windows], key=lambda w: w.t_start)


def _command_at(command: JointCommand, t: np.ndarray):
    dq = np.stack([np.interp(t, command.t, command.dq[:, k]) for k in range(3)], axis=1)
    ddq = np.stack([np.interp(t, command.t, command.ddq[:, k]) for k in range(3)], axis=1)
    return dq, ddq


def label_phase(command: JointCommand, t0: float, t1: float, t_peak: float) -> tuple[str, list[str]]:
    """(phase, phases) of the motion in [t0, t1] (module docstring for the rules)."""
    joints = ("A", "B", "C")
    V = float(np.max(np.abs(command.dq))) or 1.0
    A = float(np.max(np.abs(command.ddq))) or 1.0
    inside = (command.t >= t0) & (command.t <= t1)
    ts = np.unique(np.concatenate([command.t[inside], [t0, t1, t_peak]]))
    dq, ddq = _command_at(command, ts)
    rest = (np.max(np.abs(dq), axis=1) < REST_FRACTION * V) & (np.max(np.abs(ddq), axis=1) < REST_FRACTION * A)
    phases: list[str] = []
    reversals = []
    for k in range(3):
        moving = np.abs(dq[:, k]) >= REST_FRACTION * V
        s = np.sign(dq[moving, k])
        if len(s) > 1 and np.any(s[1:] != s[:-1]):
            reversals.append(joints[k])
    peaks = []
    amax = np.max(np.abs(command.ddq), axis=0)
    for k in range(3):
        a = np.abs(command.ddq[:, k])
        if amax[k] < REST_FRACTION * A:
            continue
        local = np.flatnonzero((a[1:-1] >= a[:-2]) & (a[1:-1] >= a[2:]) & (a[1:-1] >= PEAK_FRACTION * amax[k])) + 1
        if np.any((command.t[local] >= t0) & (command.t[local] <= t1)):
            peaks.append(joints[k])
    power = np.einsum("ij,ij->i", dq, ddq)
    moving = ~rest
    if rest.any():
        phases.append("at rest")
    if np.any(moving & (power > 0)):
        phases.append("accelerating")
    if np.any(moving & (power < 0)):
        phases.append("braking")
    phases += [f"velocity reversal (joint {j})" for j in reversals]
    phases += [f"acceleration peak (joint {j})" for j in peaks]
    i_peak = int(np.argmin(np.abs(ts - t_peak)))
    if reversals:
        phase = f"velocity reversal (joint {', '.join(reversals)})"
    elif rest[i_peak]:
        phase = "at rest"
    elif peaks:
        phase = f"acceleration peak (joint {', '.join(peaks)})"
    else:
        phase = "accelerating" if power[i_peak] > 0 else "braking"
    return phase, phases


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
    from delta_twin.io.config import load_config
    from delta_twin.effects import build_effects
    from delta_twin.io.measurement import load_measurement

    cfg = load_config(list(models))
    build_effects(cfg)                  # bad effect parameters fail before the run
    measurement = load_measurement(measured, command_source=command_source, cfg=cfg)
    callback, close = _progress(progress, "compare")
    try:
        comparison = compare(measurement, cfg, progress=callback)
    finally:
        close()
    print_fn(format_table(comparison))
    if comparison.not_compared:
        print_fn(f"not compared (not measured): {', '.join(comparison.not_compared)}")
    if out is not None:
        paths = write_outputs(comparison, Path(out))
        print_fn(f"wrote {paths['report']}, {paths['json']}, {paths['plot']}")
    return comparison


def _progress(enabled: bool, desc: str):
    if not enabled:
        return None, lambda: None
    from delta_twin.io.progress import sim_time_bar

    return sim_time_bar(desc)
