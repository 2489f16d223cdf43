"""When diagnose stops adding effects, its verdict, and what an unexplained residual goes with.

Stop rule: an effect is kept if it lowers the criterion by more than ``MIN_BIC_DROP`` (10,
"very strong" evidence) and removes at least ``MIN_EXCESS_FRACTION`` (10 %) of the residual
power above the noise; the notes say whether the residual was then within ``NOISE_STOP`` (1.25)
times its noise floor on every fitted channel (or 1 + 5 / sqrt(n) for a channel of n samples,
which noise alone reaches with an estimated floor).

Verdict: "nominal" when nothing was selected and every fitted channel (motor angles included,
with a recorded command) is within ``NOISE_STOP`` of its noise floor (``noise_limit``); with
nothing selected otherwise "unexplained", naming the channels that stand out and what their
residual looks like (``describe``: offset, drift, oscillation at a frequency, its strongest
window and the motion phase there; for a motor angle also a scale of the angle). An effect whose
fit takes a channel that was within its noise above ``HARM_RATIO`` (2) times its floor is not
selected (``harmed_blocks``; not for chaotic effects, whose impacts the twin puts at other
instants). "explained" when effects were selected and on every fitted
channel whose residual stood out (RMS > ``EXPLAINED_RATIO`` = 1.5 x noise floor, or 1 + 5 / sqrt(n)
for few samples: ``SPREAD``) the residual RMS fell by at least ``EXPLAINED_FALL`` (80 %) or to
within that limit. The floor is the nominal model's residual's, or the final model's where that is below
``FLOOR_DROP`` (half) of it (``floor_scales``: the nominal floor held the effect's own vibrations). With a
chaotic effect selected (impacts), the residual low-passed at LOWPASS_HZ is judged so (the
position offset, slow levels) on the channels whose residual stands out as measured, and on
channels where impacts dominate, the level of the deviation from the nominal model is, both as the sensor reads them: the
model's RMS deviation with the noise floor added within a factor ``LEVEL_FACTOR`` (1.5) of the measured deviation's RMS. Not where the selected model's balls never leave
their walls (held by a preload: ``held``): there the deviation is smooth and repeatable, the low-passed residual
must fall as for any effect, and a level matched by a fit on the wrong ridge explains nothing (our 0.08 mm /
1.4 kN fitted as 0.12 mm / 2.2 kN, torques 17-32 % down, was "explained" by the level rule until 2026-12-21). Otherwise "unexplained", with what
the remaining residual correlates with: joint position, velocity, acceleration, velocity sign,
one arm, a dominant frequency. A selection under which no channel that stood out is explained is dropped before the
verdict (``diagnosis.diagnose``): it was fitted to the shadow of a cause in no library (a torque delay of 1 ms took a
viscous friction of 0.38 N m s, every torque left at 7-20 x its floor); the verdict is then "unexplained" with
nothing selected.
"""
from __future__ import annotations

import math

import numpy as np

from delta_twin.core.contract import PAPER_CHANNELS, UNITS, VECTOR_CHANNELS
from delta_twin.io.measurement import Measurement
from delta_twin.twin.diagnose.objective import ANGLE_CHANNELS, Objective, block_key
from delta_twin.twin.residuals import NOISE_STOP, dominant_frequency, find_windows, worst_window

MIN_BIC_DROP = 10.0
MIN_EXCESS_FRACTION = 0.10
EXPLAINED_RATIO = 1.5
EXPLAINED_FALL = 0.8
LEVEL_FACTOR = 1.5
#: CHOSEN: a block's noise floor re-estimated from the final model's residual replaces the nominal model's where
#: it is below half of it: the nominal floor then held the effect's own high-frequency content (clearance's
#: contact vibrations aliased at 1 kHz: 32-50 N m on the torques of held balls, against the sensor's 0.2 N m, which
#: the fitted model's residual gives back: 0.21-0.28 N m). Noise alone moves the estimate by ~14 % (56 samples).
FLOOR_DROP = 0.5
#: CHOSEN: an effect is not selected where its fit takes a channel that was within its noise on the nominal model
#: above HARM_RATIO times its noise floor (``harmed_blocks``): an effect the robot has leaves the channels it
#: does not act on as they were, and one fitted to another cause (a drive's torque constant 0.8 % low on A, in
#: no library) makes up for it at the others' expense: a payload error of -56 g took TA from 8.7 to 4.5 x its
#: floor and TB from 1.0 to 4.2 x. Twice the floor is far above what noise reaches (``noise_limit``) and what
#: a present effect fitted in another form leaves
HARM_RATIO = 2.0
#: CHOSEN: how far noise alone takes RMS / estimated floor on a block of n samples: 1 + SPREAD / sqrt(n).
#: The residual engine's 4 (monitor, compare) leaves 0.35 % of pure-noise blocks of 56 samples (a 250 Hz
#: tracker over the 0.22 s motion) above it (4000 draws, noise_std's estimate); a diagnosis judges 15 blocks,
#: so 5 % of noise-only recordings had a block "standing out" (an independent engine's v_P.z, floor
#: estimated 0.61 x the truth, made a correct diagnosis "unexplained"). With 5 its 99.9th percentile
#: (1.65) stays below the limit (1.67); at 221 samples the limit is 1.34, beyond 400 the ratios rule.
SPREAD = 5.0


def noise_limit(ratio: float, n: int) -> float:
    """A ratio limit no smaller than what noise alone reaches on n samples with an estimated floor (SPREAD)."""
    return max(ratio, 1.0 + SPREAD / math.sqrt(max(n, 1)))


#: the driving torques TA, TB, TC: one per arm A, B, C, in joint order
TORQUE_CHANNELS = tuple(c for c in PAPER_CHANNELS if c not in VECTOR_CHANNELS)


# -- stop rule ----------------------------------------------------------------------------------
def at_noise_floor(obj: Objective, residual: np.ndarray) -> bool:
    """Every fitted block of the weighted residual within NOISE_STOP of its noise floor."""
    sizes = obj.block_sizes()
    return all(v <= noise_limit(NOISE_STOP, sizes[k]) for k, v in obj.block_ratio(residual).items())


def excess_fraction(obj: Objective, before: np.ndarray, after: np.ndarray) -> float:
    """The share of the weighted residual power above the noise (RSS - N) that going before -> after removes."""
    rss = float(before @ before)
    excess = rss - obj.N
    gained = rss - float(after @ after)
    return gained / excess if excess > gained else 1.0


def harmed_blocks(obj: Objective, r_before: np.ndarray, r_after: np.ndarray) -> dict[str, tuple[float, float]]:
    """The blocks within their noise before (``NOISE_STOP``, ``noise_limit``) and above ``HARM_RATIO`` times their
    floor after: {block: (RMS / floor before, after)}."""
    sizes = obj.block_sizes()
    before, after = obj.block_ratio(r_before), obj.block_ratio(r_after)
    return {k: (before[k], after[k]) for k in before
            if before[k] <= noise_limit(NOISE_STOP, sizes[k]) and after[k] > noise_limit(HARM_RATIO, sizes[k])}


def significant(bic_before: float, bic_after: float, fraction: float) -> bool:
    """The stop rule: keep an effect only if the criterion falls by > MIN_BIC_DROP and enough power goes."""
    return bic_after < bic_before - MIN_BIC_DROP and fraction >= MIN_EXCESS_FRACTION


# -- verdict ------------------------------------------------------------------------------------
def floor_scales(floors: dict[str, float]) -> dict[str, float]:
    """Per fitted block the factor on its noise floor the verdict judges by, from the block floors of the final
    model's residual (``Objective.block_floors``: over the nominal model's): that, where it fell below FLOOR_DROP;
    else 1. Motor angles keep theirs (their floor is raised to an encoder's quantisation, which the differences
    do not see at rest)."""
    return {key: (f if 0.0 < f < FLOOR_DROP and not key.startswith(ANGLE_CHANNELS) else 1.0)
            for key, f in floors.items()}


def judged_blocks(obj: Objective, r_before, r_after, selected, chaotic: bool, lp_noise: dict, levels: dict,
                  held: bool = False, scales: dict | None = None) -> dict:
    """Per fitted block (channel, or channel.axis) that stands out: its RMS / floor before and after, and
    whether the final model explains it (module docstring). With nothing selected a block stands out above
    the noise (NOISE_STOP); with a selection, above EXPLAINED_RATIO (low-passed for a chaotic effect).
    held: the chaotic effect's final run has no impacts (no ball left its wall): no level rule. scales: per block
    the factor on its floor (``floor_scales``; default 1)."""
    sizes = obj.block_sizes()
    raw_b, raw_a = obj.block_ratio(r_before), obj.block_ratio(r_after)
    out = {}
    if not selected:
        for key, v in raw_b.items():
            if v > noise_limit(NOISE_STOP, sizes[key]):
                out[key] = {"ratio_before": v, "ratio_after": raw_a[key], "explained": False}
        return out
    lp_b = obj.lowpass_ratio(r_before) if chaotic else raw_b
    lp_a = obj.lowpass_ratio(r_after) if chaotic else raw_a
    for key in raw_b:
        limit = noise_limit(EXPLAINED_RATIO, sizes[key])
        if chaotic and raw_b[key] <= limit:
            # within the noise as measured: its low-passed ratio is no evidence. The low-passed floor is that
            # of white noise, and an encoder's quantisation error is constant while a motor rests (an offset
            # that no low-pass lowers): a clearance run's q_b, at 0.97 x its floor, stood out at 1.64 low-passed
            continue
        floor = (lp_noise[key] if chaotic else 1.0) * (1.0 if scales is None else scales[key])
        stood = lp_b[key] > limit * floor                   # a (low-frequency) residual stood out
        impacts = chaotic and not held                      # (it stands out as measured: above)
        if not (stood or impacts):
            continue
        if stood and (lp_a[key] <= (1 - EXPLAINED_FALL) * lp_b[key] or lp_a[key] <= limit * floor):
            explained = True
        elif impacts:                                       # impacts: is their level reproduced?
            # both as the sensor reads them (the floor added to the model's level, not taken off the measured one):
            # rattling balls' floor is their impacts' own content aliased at 1 kHz (210-260 N m against the drives'
            # 0.2 N m), and taking it off the measured level put the independent engine's 0.07 mm gap, fitted as
            # 0.069 mm, at 1.6 x the robot's impacts on TB (387 against 322 N m RMS as measured: 1.2 x)
            measured, model = levels[key]
            as_measured = math.hypot(measured, 1.0)
            explained = as_measured / LEVEL_FACTOR <= math.hypot(model, 1.0) <= as_measured * LEVEL_FACTOR
        else:
            explained = False
        out[key] = {"ratio_before": lp_b[key] / floor, "ratio_after": lp_a[key] / floor, "explained": explained}
    return out


def judge(obj: Objective, r_before, r_after, selected, chaotic: bool, lp_noise: dict, levels: dict,
          held: bool = False, scales: dict | None = None) -> str:
    """nominal / explained / unexplained (module docstring); levels: {block: (measured, model)} for chaotic effects."""
    return verdict_of(judged_blocks(obj, r_before, r_after, selected, chaotic, lp_noise, levels, held, scales), selected)


def verdict_of(blocks: dict, selected) -> str:
    """nominal / explained / unexplained from ``judged_blocks``' blocks and the selection."""
    if not selected:
        return "nominal" if not blocks else "unexplained"
    return "explained" if all(b["explained"] for b in blocks.values()) else "unexplained"


def describe(obj: Objective, residual: np.ndarray, key: str, command=None) -> dict:
    """What a block's residual looks like: offset, drift, oscillation at a frequency, its strongest window
    and the motion phase there (the residual engine's windows and dominant frequency); values in the
    channel's unit (``text``: one line for the report)."""
    i = [block_key(n, k) for n, k, _ in obj.blocks].index(key)
    name, _k, sl = obj.blocks[i]
    t, sigma = obj.times[i], obj.sigma[sl]
    r = residual[sl] * sigma
    unit = UNITS[name]
    ms = float(np.mean(r ** 2))
    mean = float(np.mean(r))
    slope, intercept = np.polyfit(t - t[0], r, 1) if len(t) > 2 else (0.0, mean)
    trend = slope * (t - t[0]) + intercept
    rest = float(np.mean((r - trend) ** 2))
    out: dict = {"rms": math.sqrt(ms), "ratio": math.sqrt(ms) / float(np.mean(sigma)), "offset": mean,
                 "drift_per_s": float(slope), "frequency_Hz": None, "window": None}
    scale = _angle_scale(name, t, r, command)
    if ms > 0 and mean ** 2 >= 0.8 * ms:
        out["shape"], text = "offset", f"an offset of {mean:.3g} {unit}"
    elif ms > 0 and scale is not None and scale[1] <= min(rest, 0.2 * (ms - mean ** 2)):
        # a motor angle's residual that grows with the angle (an encoder's gain), not with time
        out["shape"], out["scale"] = "scale", scale[0]
        text = f"a scale of {scale[0]:.3g} x the motor angle"
    elif ms > 0 and rest <= 0.2 * (ms - mean ** 2):
        out["shape"], text = "drift", f"a drift of {slope:.3g} {unit}/s"
    else:
        f = dominant_frequency(t, r, above_hz=20.0, min_share=0.3) if len(t) >= 32 else None
        out["frequency_Hz"] = f
        out["shape"], text = ("oscillation", f"an oscillation at {f:.0f} Hz") if f else ("irregular", "no simple shape")
    windows = find_windows(t, r, float(np.mean(sigma)), command)
    w = worst_window(windows)
    if w is not None:
        out["window"] = w.as_dict()
        if w.t_end - w.t_start >= 0.9 * (t[-1] - t[0]):
            text += ", over the whole record"
        else:
            text += f", strongest {w.t_start:.3f}-{w.t_end:.3f} s" + (f" ({w.phase})" if w.phase else "")
    out["text"] = f"{key}: {text} (RMS {out['ratio']:.3g} x its noise floor)"
    return out


def _angle_scale(name: str, t: np.ndarray, r: np.ndarray, command) -> tuple[float, float] | None:
    """For a motor angle's residual r [rad]: (k, mean square left) of r ~ c + k q, q the commanded angle
    (an encoder reading (1 + k) q); None for other channels or without a command."""
    if name not in ANGLE_CHANNELS or command is None or len(t) < 3:
        return None
    q = np.interp(t, command.t, command.q[:, ANGLE_CHANNELS.index(name)])
    if np.ptp(q) <= 0:
        return None
    A = np.column_stack([np.ones_like(q), q])
    coef = np.linalg.lstsq(A, r, rcond=None)[0]
    return float(coef[1]), float(np.mean((r - A @ coef) ** 2))


def deviation_levels(obj: Objective, y0: np.ndarray, y_final: np.ndarray) -> dict:
    """Per block the RMS level of the deviation from the nominal model: measured (less the noise) and modelled."""
    dm = obj.data - y0
    ds = y_final - y0
    out = {}
    for (name, k, sl) in obj.blocks:
        out[block_key(name, k)] = (math.sqrt(max(float(np.mean(dm[sl] ** 2)) - 1.0, 0.0)),
                                   float(np.sqrt(np.mean(ds[sl] ** 2))))
    return out


# -- what an unexplained residual goes with -------------------------------------------------------
def correlations(measurement: Measurement, obj: Objective, residual: np.ndarray) -> dict:
    """What the remaining residual goes with: per torque channel |corr| with the joint's motion; arm; frequency."""
    cmd = measurement.command
    out: dict = {"channels": {}}
    power = {}
    for (name, k, sl), t in zip(obj.blocks, obj.times):
        r = residual[sl]
        power[name] = power.get(name, 0.0) + float(np.mean(r**2)) - 1.0
        if name not in TORQUE_CHANNELS:                     # P per axis, motor angles: described by describe()
            continue
        j = TORQUE_CHANNELS.index(name)
        q = np.interp(t, cmd.t, cmd.q[:, j])
        dq = np.interp(t, cmd.t, cmd.dq[:, j])
        feats = {"position": q - q[0], "velocity": dq, "acceleration": np.interp(t, cmd.t, cmd.ddq[:, j]),
                 "velocity sign": np.tanh(dq / (0.05 * np.max(np.abs(cmd.dq[:, j])) + 1e-12))}
        out["channels"][name] = {f: _corr(r, v) for f, v in feats.items()}
        out["channels"][name]["frequency_Hz"] = _dominant_frequency(t, r)
    torque = {n: p for n, p in power.items() if n in TORQUE_CHANNELS}
    total = sum(max(p, 0.0) for p in torque.values())
    out["arm"] = None
    if total > 0:
        arm, p = max(torque.items(), key=lambda kv: kv[1])
        if p / total > 0.7:
            out["arm"] = arm[1]                             # TA -> "A"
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
    """Pearson correlation of two series; None where one is constant."""
    a = a - a.mean()
    b = b - b.mean()
    d = math.sqrt(float(a @ a) * float(b @ b))
    return float(a @ b / d) if d > 0 else None


def _dominant_frequency(t: np.ndarray, r: np.ndarray) -> float | None:
    """A spectral peak [Hz] above 20 Hz holding > 30 % of the power above 20 Hz (the residual engine's
    estimator), reported only for a residual of some size (mean square above 2 in weighted units)."""
    if len(t) < 32 or float(np.mean((r - r.mean()) ** 2)) <= 2.0:
        return None
    return dominant_frequency(t, r, above_hz=20.0, min_share=0.3)
