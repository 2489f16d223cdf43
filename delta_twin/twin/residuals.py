"""The residual engine (no ROS): residual = measured - model per channel, its noise floor and windows.

One engine for every twin that judges a measurement: ``delta-twin compare`` and ``diagnose``
(batch, over a loaded measurement) and the live ``monitor`` node (streaming,
:mod:`delta_twin.twin.monitor`) all get their per-channel numbers from :func:`channel_residual`,
so the live and the offline twin answer the same question on the same data. The study gets the
paper's deviations e_X (:func:`deviation_series`) and their dominant frequency
(:func:`dominant_frequency`) from here too.

Residual = measured - model, per channel of ``delta_twin.core.contract.CHANNELS``:

* ``q_a, q_b, q_c`` [rad]: motor angle (against the plant's, which follows the command);
* ``r_P, v_P, a_P`` [m, m/s, m/s^2]: the vector residual of P's position, velocity,
  acceleration in `base` (x, y, z); its scalar series is the norm |p_meas - p_model|;
* ``TA, TB, TC`` [N m]: driving torques.

Per channel: RMS, maximum of |residual|, a noise-floor estimate and the windows where the
residual stands out, each labelled with the motion phase (when the command is known).

Noise floor: the robust standard deviation of the unit-norm 4th divided differences of the
residual (``measurement.noise_std``: MAD first, then the RMS of the differences within 4 MAD
sigmas): the differences cancel anything locally cubic - the model error of a smooth motion -
and pass white noise and quantisation unchanged, on regular or irregular stamps; the clipping
drops spikes (impacts). Its scatter is about 1 / sqrt(N) relative (14 % at 56 samples). For a
vector channel the floor is sqrt(sum of the per-axis floors squared), the RMS the norm of pure
noise has, so RMS / noise floor ~ 1 means "nothing left but noise" on every channel.
Narrow-band model error near the Nyquist frequency (rod vibrations sampled at less than ~4x
their frequency) also passes the differences and inflates the floor: sample fast enough.
Noise alone keeps RMS / noise floor below ``NOISE_STOP`` (1.25) or, for a channel of few
samples (its floor is estimated), below 1 + 4 / sqrt(n): :func:`noise_limit`.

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
order; ``phases`` lists all that occur in the window. Without a command a window has no phase
(``phase`` "" and ``phases`` empty).

The paper's deviation (the study): e_X = X_p - X between two runs on the same stamps, X the
magnitudes |r_P| [m], |v_P| [m/s], |a_P| [m/s^2] and the torques TA, TB, TC [N m] (the paper's
channels ``PAPER_CHANNELS``; magnitudes, as the paper reports them).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from delta_twin.core.contract import AXES, JOINTS, PAPER_CHANNELS, UNITS
from delta_twin.core.trajectory import JointCommand
from delta_twin.io.measurement import noise_std

WINDOW_S = 0.02
WINDOW_Z = 5.0
MAX_WINDOWS = 5
REST_FRACTION = 0.02
PEAK_FRACTION = 0.8
#: RMS / noise floor below which a residual is noise (diagnose's stop rule uses the same)
NOISE_STOP = 1.25
#: stamps of the paper's deviations must agree to this [s] (the same plant output stamps)
STAMP_MATCH_S = 1e-9


# -- per-channel residual ----------------------------------------------------------------------
@dataclass
class Window:
    """A time window [t_start, t_end] [s] where a channel's residual stands out.

    ``peak`` [channel unit] is the largest |residual| in it (at ``t_peak``), ``excess_rms`` the
    local excess RMS over the noise at its strongest; ``phase`` / ``phases`` the motion there
    ("" / [] without a command).
    """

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
    """Residual = measured - model of one channel at its own compared stamps t [s]."""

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

    @property
    def t_max(self) -> float:
        """When |residual| is largest [s] (NaN without samples)."""
        return float(self.t[int(np.argmax(np.abs(self.series)))]) if len(self.t) else math.nan

    @property
    def ratio(self) -> float:
        """RMS / noise floor: ~1 is noise only (0 for a zero residual, inf above a zero floor)."""
        rms = self.rms
        if not math.isfinite(rms):
            return math.nan
        if self.noise_floor > 0:
            return rms / self.noise_floor
        return 0.0 if rms == 0 else math.inf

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


def noise_limit(ratio: float, n: int) -> float:
    """A ratio limit no smaller than what noise alone reaches with an estimated floor (~3 / sqrt(n))."""
    return max(ratio, 1.0 + 4.0 / math.sqrt(max(n, 1)))


def channel_residual(name: str, t, measured, model, command: JointCommand | None = None, *,
                     windows: bool = True, noise_floor: float | None = None,
                     not_compared: int = 0) -> ChannelResidual:
    """The residual measured - model of channel ``name`` at stamps t [s] (sorted), with its statistics.

    measured, model: (N,) or, for r_P / v_P / a_P, (N, 3) in the channel's unit. command: the
    commanded motion (times in the same base as t) for the windows' phases; None: no phase.
    noise_floor given: used instead of the estimate (a vector's axis floors scaled to it).
    """
    t = np.asarray(t, dtype=float)
    measured = np.asarray(measured, dtype=float)
    model = np.asarray(model, dtype=float)
    r = measured - model
    floor, axes = channel_noise_floor(t, r)
    if noise_floor is not None:
        floor = float(noise_floor)
        if axes is not None:
            total = math.sqrt(sum(v * v for v in axes.values())) or 1.0
            axes = {k: v * floor / total for k, v in axes.items()}
    cr = ChannelResidual(name, UNITS[name], t, measured, model, r, floor, axes, not_compared=int(not_compared))
    if windows:
        series = cr.series
        step = quantisation_step(measured) if not cr.is_vector else 0.0
        if step > 0:        # a quantised sensor: offsets within half a step are not the model's
            series = np.sign(series) * np.maximum(np.abs(series) - 0.5 * step, 0.0)
        cr.windows = find_windows(t, series, floor, command)
    return cr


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


def worst_window(windows: list[Window]) -> Window | None:
    """The window with the largest excess RMS (None if there is none)."""
    return max(windows, key=lambda w: w.excess_rms) if windows else None


# -- windows and phases --------------------------------------------------------------------------
def _runs(above: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) index of every run of True in a boolean array."""
    edges = np.diff(np.concatenate([[0], above.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1).tolist(), (np.flatnonzero(edges == -1) - 1).tolist()))


def find_windows(t: np.ndarray, series: np.ndarray, noise: float, command: JointCommand | None,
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
    runs: list[tuple[int, int]] = []
    for i, j in _runs(above):
        if runs and t[i] - t[runs[-1][1]] < 2 * half:       # closer than W: one window
            runs[-1] = (runs[-1][0], j)
        else:
            runs.append((i, j))
    found = []
    for i, j in runs:
        seg = slice(i, j + 1)
        k = i + int(np.argmax(excess[seg]))
        m = i + int(np.argmax(np.abs(series[seg])))
        t0, t1 = float(t[i] - half), float(t[j] + half)
        t0, t1 = max(t0, float(t[0])), min(t1, float(t[-1]))
        found.append((Window(t0, t1, float(t[m]), float(abs(series[m])), float(math.sqrt(excess[k])), "", []),
                      float(t[k])))
    found.sort(key=lambda wk: -wk[0].excess_rms)
    kept = found[:max_windows]
    if command is not None:             # only the kept ones: a long noisy record has hundreds of runs
        for w, t_k in kept:
            w.phase, w.phases = label_phase(command, w.t_start, w.t_end, t_k)
    return sorted((w for w, _t_k in kept), key=lambda w: w.t_start)


def _command_at(command: JointCommand, t: np.ndarray):
    dq = np.stack([np.interp(t, command.t, command.dq[:, k]) for k in range(3)], axis=1)
    ddq = np.stack([np.interp(t, command.t, command.ddq[:, k]) for k in range(3)], axis=1)
    return dq, ddq


def label_phase(command: JointCommand, t0: float, t1: float, t_peak: float) -> tuple[str, list[str]]:
    """(phase, phases) of the motion in [t0, t1] [s] (module docstring for the rules)."""
    joints = tuple(j.upper() for j in JOINTS)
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


# -- spectrum --------------------------------------------------------------------------------------
def dominant_frequency(t: np.ndarray, r: np.ndarray, *, above_hz: float = 0.0,
                       min_share: float = 0.0) -> float | None:
    """Frequency [Hz] of the largest peak of a residual's spectrum (mean and linear trend removed).

    Hann-windowed FFT of r on its stamps t [s] (the study's estimator: its report prints this for
    the deviations e_X). Irregular stamps (steps more than 1 % off their mean) are first
    interpolated onto as many regular ones over the same span. Only frequencies above
    ``above_hz`` (and above zero) count; with ``min_share`` > 0 the peak (its bin and four on each
    side) must hold that share of the power above ``above_hz``, else None: "no dominant
    frequency" (diagnose asks this of an unexplained residual). NaN for fewer than 4 samples.
    """
    t = np.asarray(t, dtype=float)
    e = np.asarray(r, dtype=float)
    if len(t) < 4:
        return math.nan
    dt = np.diff(t)
    if np.max(np.abs(dt - np.mean(dt))) > 0.01 * np.mean(dt):
        regular = np.linspace(t[0], t[-1], len(t))
        t, e = regular, np.interp(regular, t, e)
    x = e - np.polyval(np.polyfit(t, e, 1), t)
    spectrum = np.abs(np.fft.rfft(x * np.hanning(len(x))))
    freqs = np.fft.rfftfreq(len(x), d=float(np.mean(np.diff(t))))
    band = np.flatnonzero(freqs > max(above_hz, 0.0))
    if len(band) == 0:
        return None if min_share > 0 else math.nan
    k = band[int(np.argmax(spectrum[band]))]
    if min_share > 0:
        power = spectrum**2
        total = float(power[band].sum())
        near = float(power[max(k - 4, band[0]):k + 5].sum())
        if total <= 0 or near / total <= min_share:
            return None
    return float(freqs[k])


# -- the paper's deviations (the study) -----------------------------------------------------------
def deviation_series(result, reference, channels=PAPER_CHANNELS) -> dict[str, np.ndarray]:
    """The paper's e_X(t) = X_p - X on the common stamps, X in its channels (module docstring).

    result, reference: PlantResult (``channel(name)`` gives |r_P|, |v_P|, |a_P| or a torque)
    sampled on the same stamps [s]; ValueError if they differ.
    """
    if result.t.shape != reference.t.shape or np.max(np.abs(result.t - reference.t)) > STAMP_MATCH_S:
        raise ValueError(f"{result.scenario}: stamps differ from the reference's; cannot form e_X sample by sample")
    return {ch: result.channel(ch) - reference.channel(ch) for ch in channels}
