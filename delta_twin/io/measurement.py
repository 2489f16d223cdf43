"""Measured data (shared/measurement-format.md) as arrays: a rosbag2 bag or a CSV file.

``load_measurement(path)`` reads either form and returns a :class:`Measurement`: per channel
its own stamps and values, the commanded motion as a ``JointCommand``, which channels are
present and which are not, and where it all came from.

Channels (the names used by compare and diagnose)
-------------------------------------------------
``q_a, q_b, q_c`` motor angles [rad], ``dq_a, dq_b, dq_c`` motor rates [rad/s] (kept, not
compared), ``TA, TB, TC`` driving torques [N m] (the ``effort`` of /joint_states, CSV
``tau_a..c``), ``r_P`` position of P [m], ``v_P`` its velocity [m/s], ``a_P`` its acceleration
[m/s^2] (vectors, (N, 3) in frame ``base``). Every channel keeps the stamps at which it was
measured: rates may differ per channel and be irregular; an empty velocity or effort array in a
JointState, or an empty CSV cell, means "not measured at that sample".

Time
----
Stamps are in seconds from the alignment stamp: the first command stamp (the header stamp of
/delta/joint_reference) or, with no command in the file, the first joint state (CSV: the first
row holding a motor angle). ``t0_abs_s`` keeps the absolute time of that stamp, so a recording
may start at any absolute time (ROS time since the epoch, say).

The command
-----------
From /delta/joint_reference when the bag has it (velocities and accelerations a trajectory
leaves out are the derivatives of a quintic interpolating spline through its positions). Else
(and always for a CSV) from the measured motor angles: per motor a cubic smoothing spline
(scipy ``make_smoothing_spline``) whose smoothing is set by the discrepancy principle, i.e. the
spline leaves a residual RMS equal to the angle noise estimated from the data (``noise_std``:
robust RMS of the fourth divided differences, which white noise and quantisation pass and a
smooth motion does not).
Generalised cross-validation over-smooths the start and end of a rest-to-rest motion (17 % error
in the peak acceleration of the paper's motion, against 2 % here at 2^-19 rev quantisation).
dq and ddq are the spline's derivatives, sampled at the joint-state stamps. A recording that
starts (ends) at rest is padded with held samples before (after) it, and the command covers the
padding, so that it starts from rest as the plant does. The reconstructed accelerations are
off by a few % of their peak where the motion starts and stops, which the driving torques
(inertia x acceleration) show: record /delta/joint_reference when torques matter.

Bad input
---------
MeasurementError naming the file, the topic or column and the sample, for: NaN or infinite
samples, stamps out of order or duplicated, missing or wrong joint names, motor angles that
look like degrees (beyond +-pi, or matching the tracker only when read as degrees), a command
the robot cannot assemble, CSV columns outside the contract, cells that are not numbers, a
vector with only some of its axes. A missing channel is not an error: the measurement says
which are missing and ``load_measurement`` warns (``MeasurementWarning``).
"""
from __future__ import annotations

import csv
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np

from delta_twin.core.contract import (CHANNELS, CSV_COLUMNS, EE_ACCELERATION, EE_POSITION, EE_VELOCITY, FRAME,  # noqa: F401
                                      JOINT_REFERENCE, JOINT_STATES, JOINTS, MOTOR_NAMES, TOPIC_TYPES, UNITS,
                                      VECTOR_CHANNELS)
from delta_twin.core.errors import BagError, KinematicsError, MeasurementError
from delta_twin.core.trajectory import JointCommand

#: |q| beyond this cannot be a crank angle of a Delta robot in rad (the crank would point up)
DEGREES_THRESHOLD_RAD = math.pi
#: tolerance on |FK(q) - P| when testing the tracker against the motor angles [m]
FK_TOLERANCE_M = 5e-3
#: a reconstructed command "starts at rest" below this fraction of its peak speed; then padded
REST_SPEED_FRACTION = 0.05
PAD_SAMPLES = 20
#: CHOSEN: a step between stamps longer than 50 median steps and 0.1 s is a gap in the recording
#: (a 250 Hz tracker that drops 50 ms stays far below; an hour's shift is far above)
GAP_STEPS = 50.0
GAP_MIN_S = 0.1
#: CHOSEN: a recording whose median step is longer than 1 s is not in seconds (nanoseconds read as
#: seconds give steps of 1e6; a robot's drives and trackers sample at 100 Hz and faster)
MAX_MEDIAN_STEP_S = 1.0
#: CHOSEN: fewer samples than this in a channel make its noise floor and windows unreliable (warned)
FEW_SAMPLES = 50

_JOINT_STATES = JOINT_STATES
_EE = {"r_P": (EE_POSITION, "point"), "v_P": (EE_VELOCITY, "vector"), "a_P": (EE_ACCELERATION, "vector")}
_REFERENCE = JOINT_REFERENCE
_TYPES = {t: TOPIC_TYPES[t] for t in (JOINT_STATES, EE_POSITION, EE_VELOCITY, EE_ACCELERATION, JOINT_REFERENCE)}
_NS = 1_000_000_000


class MeasurementWarning(UserWarning):
    """Something in a measurement worth knowing that does not stop the comparison (a missing channel)."""


@dataclass(frozen=True)
class Channel:
    """One measured channel: stamps t [s] (N,) from the alignment stamp, values (N,) or (N, 3)."""

    name: str
    t: np.ndarray
    values: np.ndarray
    unit: str
    origin: str                 # topic and field, or CSV column(s)
    rows: np.ndarray | None = None   # index of each sample among the topic's messages / the CSV's rows

    def where(self, i: int) -> str:
        """'sample k (t = ...)' of the channel's i-th sample, with the CSV line where there is one."""
        k = int(self.rows[i]) if self.rows is not None else i
        line = f"line {k + 2}, " if self.origin.startswith("column") else ""
        return f"{self.origin} {line}sample {k} (t = {self.t[i]:.6f} s)"

    def __len__(self) -> int:
        return len(self.t)

    @property
    def is_vector(self) -> bool:
        return self.values.ndim == 2


@dataclass
class Measurement:
    """A loaded measurement (see the module docstring for channels, time and the command)."""

    source: Path
    form: str                                   # "bag" or "csv"
    channels: dict[str, Channel]
    command: JointCommand
    command_source: str                         # "joint_reference" or "motor_angles"
    t0_abs_s: float                             # absolute time of the alignment stamp [s]
    notes: list[str] = field(default_factory=list)

    @property
    def present(self) -> list[str]:
        """The compared channels this measurement has, in report order."""
        return [c for c in CHANNELS if c in self.channels]

    @property
    def missing(self) -> list[str]:
        """The compared channels it lacks."""
        return [c for c in CHANNELS if c not in self.channels]

    def channel(self, name: str) -> Channel:
        if name not in self.channels:
            raise KeyError(f"{self.source}: channel '{name}' was not measured "
                           f"(present: {', '.join(self.channels) or 'none'})")
        return self.channels[name]

    def describe(self) -> str:
        """One paragraph for reports: channels, rates, command, what is missing."""
        parts = []
        for name in self.present:
            ch = self.channels[name]
            parts.append(f"{name} ({len(ch)} samples, {_rate(ch.t)})")
        source = JOINT_REFERENCE if self.command_source == "joint_reference" else "the measured motor angles"
        text = (f"{self.source} ({self.form}): {', '.join(parts)}; command from {source}"
                f" ({len(self.command.t)} stamps, {self.command.t[0]:.4f} .. {self.command.t[-1]:.4f} s)")
        if self.missing:
            text += f"; not measured: {', '.join(self.missing)}"
        return text


def _rate(t: np.ndarray) -> str:
    if len(t) < 2:
        return "1 sample"
    dt = np.diff(t)
    med = float(np.median(dt))
    irregular = np.max(np.abs(dt - med)) > 0.01 * med
    return f"{1.0 / med:.0f} Hz" + (" irregular" if irregular else "")


# -- entry point -------------------------------------------------------------------------------
def load_measurement(path, *, command_source: str = "auto", cfg: Mapping | None = None,
                     check_kinematics: bool = True) -> Measurement:
    """Read a bag directory or a CSV file as a Measurement.

    command_source: "auto" (the reference if present, else the motor angles), "joint_reference"
    (an error if absent) or "motor_angles". cfg: the merged config whose robot checks the
    kinematics (default: the built-in robot); check_kinematics=False skips the reachability and
    degree-versus-tracker checks.
    """
    if command_source not in ("auto", "joint_reference", "motor_angles"):
        raise ValueError(f"command_source must be auto, joint_reference or motor_angles, got {command_source!r}")
    path = Path(path)
    if not path.exists():
        raise MeasurementError(f"{path}: no such measurement (a rosbag2 bag directory or a .csv file)")
    if path.is_dir():
        channels, reference, t0_abs, origin_q = _read_bag(path)
        form = "bag"
    elif path.suffix.lower() == ".csv":
        channels, reference, t0_abs, origin_q = _read_csv(path)
        form = "csv"
    else:
        raise MeasurementError(f"{path}: not a measurement: expected a rosbag2 bag directory or a .csv file")
    notes: list[str] = []
    for name, ch in channels.items():
        if name.startswith("q_"):
            _check_radians(path, ch)
    if command_source == "joint_reference" and reference is None:
        raise MeasurementError(f"{path}: no {_REFERENCE} in this measurement (command_source='joint_reference')")
    if reference is not None and command_source != "motor_angles":
        command, used = reference, "joint_reference"
        _check_radians(path, Channel("command", reference.t, reference.q, "rad", f"{_REFERENCE} positions"))
    else:
        qs = [channels.get(f"q_{j}") for j in JOINTS]
        if any(c is None for c in qs):
            lacking = [f"q_{j}" for j, c in zip(JOINTS, qs) if c is None]
            raise MeasurementError(f"{path}: no command: there is no {_REFERENCE} and the motor angles "
                                   f"{', '.join(lacking)} were not measured ({origin_q})")
        command, info = command_from_angles(qs, where=str(path))
        used = "motor_angles"
        notes.append(f"command reconstructed from the measured motor angles: {info}")
    if not any(c in channels for c in CHANNELS):
        what = f"only {_REFERENCE}" if reference is not None else "no channel of the contract"
        raise MeasurementError(f"{path}: nothing measured to compare: the {form} holds {what} (no motor angles, "
                               "torques or tool point; see shared/measurement-format.md)")
    few = {c: len(ch) for c, ch in channels.items() if c in CHANNELS and len(ch) < FEW_SAMPLES}
    if few:
        text = (f"{path}: few samples ({', '.join(f'{c} {n}' for c, n in few.items())}; fewer than {FEW_SAMPLES}): "
                "noise floors and windows from so few samples are unreliable")
        notes.append(text)
        warnings.warn(text, MeasurementWarning, stacklevel=2)
    missing = [c for c in CHANNELS if c not in channels]
    if missing:
        text = f"{path}: not measured, so not compared: {', '.join(missing)}"
        notes.append(text)
        warnings.warn(text, MeasurementWarning, stacklevel=2)
    m = Measurement(path, form, channels, command, used, t0_abs, notes)
    if check_kinematics:
        _check_kinematics(m, cfg)
    return m


# -- checks ------------------------------------------------------------------------------------
def _check_finite(values: np.ndarray, where_fn, what: str) -> None:
    bad = ~np.isfinite(values)
    if bad.any():
        i = int(np.argmax(bad.reshape(len(values), -1).any(axis=1)))
        raise MeasurementError(f"{where_fn(i)}: {what} is {values[i].tolist()} (NaN or infinite sample)")


def _check_stamps(t: np.ndarray, where_fn, unit_s: float = 1.0) -> None:
    """Strictly increasing stamps without gaps, in the order recorded; names the first sample that breaks it.

    A gap (a step longer than GAP_STEPS median steps and GAP_MIN_S) means two recordings in one, or
    a clock that jumped: the plant would simulate the whole gap, so it is refused with where it is.
    ``unit_s``: the stamps' unit in seconds (1e-9 for a bag's integer nanoseconds).
    """
    if len(t) < 2:
        return
    dt = np.diff(t) * unit_s
    if np.any(dt <= 0):
        i = int(np.argmax(dt <= 0)) + 1
        kind = "duplicated stamp (equal to the sample before)" if dt[i - 1] == 0 else \
            f"stamp out of order ({-dt[i - 1]:.6g} s before the sample before it)"
        raise MeasurementError(f"{where_fn(i)}: {kind}")
    median = float(np.median(dt))
    if median > MAX_MEDIAN_STEP_S:
        raise MeasurementError(f"{where_fn(1)}: the samples are {median:.6g} s apart (median): not a robot's "
                               "recording in seconds (stamps in milli- or nanoseconds?); the contract wants seconds")
    gaps = dt > max(GAP_STEPS * median, GAP_MIN_S)
    if gaps.any():
        i = int(np.argmax(gaps)) + 1
        raise MeasurementError(f"{where_fn(i)}: the stamps jump by {dt[i - 1]:.6g} s after the sample before "
                               f"(the median step is {median:.3g} s): a gap in the recording (two recordings in "
                               "one, or a clock that jumped); split the file at the gap or remove the rows")


def _check_radians(path: Path, ch: Channel) -> None:
    """Motor angles beyond +-pi cannot be crank angles in rad: they look like degrees."""
    v = np.abs(ch.values).reshape(len(ch.values), -1).max(axis=1)
    if np.max(v) > DEGREES_THRESHOLD_RAD:
        i = int(np.argmax(v > DEGREES_THRESHOLD_RAD))
        raise MeasurementError(
            f"{path}: {ch.where(i)}: motor angle {float(v[i]):.4g} looks like degrees (largest "
            f"{float(np.max(v)):.4g}): a crank cannot turn beyond +-pi rad; the contract wants radians")


def _check_kinematics(m: Measurement, cfg: Mapping | None) -> None:
    """Every command sample assembles; the tracker agrees with the motor angles read as radians."""
    from delta_twin.io.config import load_config
    from delta_twin.core.kinematics import DeltaKinematics

    kin = DeltaKinematics((cfg if cfg is not None else load_config()).robot)
    origin = JOINT_REFERENCE if m.command_source == "joint_reference" else "the command from the motor angles"
    for i, q in enumerate(m.command.q):
        try:
            kin.forward(q)
        except KinematicsError as exc:
            raise MeasurementError(f"{m.source}: {origin} sample {i} (t = {m.command.t[i]:.6f} s): the robot "
                                   f"cannot reach this command: {exc}") from exc
    if "r_P" not in m.channels:
        return
    p = m.channels["r_P"]
    inside = (p.t >= m.command.t[0]) & (p.t <= m.command.t[-1])
    idx = np.flatnonzero(inside)
    if not len(idx):
        return
    idx = idx[np.linspace(0, len(idx) - 1, min(20, len(idx))).astype(int)]
    q_at = np.stack([np.interp(p.t[idx], m.command.t, m.command.q[:, k]) for k in range(3)], axis=1)

    def median_error(q):
        try:
            return float(np.median([np.linalg.norm(kin.forward(qi) - p.values[j]) for qi, j in zip(q, idx)]))
        except KinematicsError:
            return math.inf
    err = median_error(q_at)
    if err <= FK_TOLERANCE_M:
        return
    if median_error(np.radians(q_at)) <= FK_TOLERANCE_M:
        raise MeasurementError(f"{m.source}: {origin}: motor angles look like degrees: the end-effector positions "
                               f"({p.origin}) match their forward kinematics only when the angles are read as "
                               "degrees; the contract wants radians")
    text = (f"{m.source}: {p.origin} is {err * 1e3:.1f} mm (median) from the forward kinematics of {origin}: "
            "check the frame (base, Z up, X towards motor A), the units (m) and the robot config")
    m.notes.append(text)
    warnings.warn(text, MeasurementWarning, stacklevel=3)


# -- the command from the motor angles ---------------------------------------------------------
def difference_weights(t: np.ndarray, order: int = 4) -> np.ndarray:
    """Weights (N - order, order + 1) of the order-th divided difference on stamps t, unit norm per row.

    Each row annihilates every polynomial of degree < order over its order + 1 stamps, so on a
    smooth signal it is nearly zero; on white noise of standard deviation s it has standard
    deviation s (unit norm), whether or not the stamps are regular. Uniform stamps give the
    binomial weights / sqrt(C(2 order, order)).
    """
    t = np.asarray(t, dtype=float)
    n = len(t) - order
    if n <= 0:
        return np.zeros((0, order + 1))
    win = np.stack([t[j:j + n] for j in range(order + 1)], axis=1)       # (n, order + 1)
    scale = (win[:, -1] - win[:, 0])[:, None]
    scale[scale == 0] = 1.0
    x = (win - win[:, :1]) / scale
    w = np.empty_like(x)
    for j in range(order + 1):
        others = np.delete(x, j, axis=1)
        w[:, j] = 1.0 / np.prod(x[:, j:j + 1] - others, axis=1)
    return w / np.linalg.norm(w, axis=1, keepdims=True)


def noise_std(y: np.ndarray, t: np.ndarray | None = None, order: int = 4) -> float:
    """White-noise standard deviation of a sampled series, from its unit-norm 4th divided differences d.

    Robust and efficient: s0 = 1.4826 MAD(d) first, then the RMS of the d within 4 s0 (spikes
    such as impacts are dropped; on Gaussian noise this keeps the efficiency of an RMS: 14 %
    scatter of RMS / estimate at 56 samples, where the MAD alone scatters 21 %). With no stamps
    the samples are taken as equally spaced. When most differences are exactly zero (a
    quantised signal at rest) the RMS of all of them is used.
    """
    y = np.asarray(y, dtype=float)
    if len(y) < order + 2:
        return 0.0
    w = difference_weights(np.arange(len(y), dtype=float) if t is None else t, order)
    d = np.einsum("ij,ij->i", w, np.stack([y[j:j + len(w)] for j in range(order + 1)], axis=1))
    s0 = 1.4826 * float(np.median(np.abs(d - np.median(d))))
    if s0 == 0:
        return float(np.sqrt(np.mean(d * d)))
    kept = d[np.abs(d - np.median(d)) <= 4.0 * s0]
    return float(np.sqrt(np.mean((kept - np.median(d)) ** 2)))


def command_from_angles(qs, where: str = "") -> tuple[JointCommand, str]:
    """JointCommand from measured motor angles (three Channels): the rest-to-rest quintic it is, where
    it fits (``quintic_from_angles``), else the smoothing spline (``spline_from_angles``)."""
    fitted, why = quintic_from_angles(qs, where=where)
    if fitted is not None:
        return fitted, why
    command, info = spline_from_angles(qs, where=where)
    return command, f"{info}; not a rest-to-rest quintic ({why})"


def _quintic_shape(s):
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s * s)


#: where the quintic's shape 10 s^3 - 15 s^4 + 6 s^5 crosses 5 % (and, by symmetry, 95 % at 1 - s)
_S05 = 0.1541
#: CHOSEN: the quintic fits when each motor's residual RMS is within 1.5 x its angle noise (white noise
#: leaves 1.0 x, a motion of another shape far more: 0.1 % of a 70 degree stroke is 100 x the encoder's)
QUINTIC_FIT_RATIO = 1.5
#: CHOSEN: a motor moving less than this [rad] (10 encoder steps) fits any start and duration: it does not steer them
QUINTIC_MIN_STROKE_RAD = 1.2e-4


def quintic_from_angles(qs, where: str = "") -> tuple[JointCommand | None, str]:
    """The command as the rest-to-rest quintic the motor angles follow, or (None, why not).

    q_k(t) = q0_k + d_k shape((t - t_s) / T): per motor a start q0_k and a stroke d_k, one start time
    t_s and duration T for all three (a coordinated move); fitted by least squares on every sample
    (scipy ``least_squares``; q0 and d are linear given t_s and T, so they are solved exactly inside),
    then per motor with its own t_s, T where the shared timing does not fit. The fit is accepted when
    every motor's residual RMS is within QUINTIC_FIT_RATIO x its angle noise (``noise_std``). The
    command is the fitted profile and its exact derivatives at the motor-angle stamps: consistent
    rates and accelerations, no smoothing bias at the start and end of the motion.
    """
    from scipy.optimize import least_squares

    t_start = max(float(c.t[0]) for c in qs)
    t_end = min(float(c.t[-1]) for c in qs)
    t = np.unique(np.concatenate([c.t for c in qs]))
    t = t[(t >= t_start) & (t <= t_end)]
    if len(t) < 12:
        return None, f"too few samples ({len(t)})"
    sigmas = [max(noise_std(c.values, c.t), 1e-12) for c in qs]
    strokes = [float(np.max(c.values) - np.min(c.values)) for c in qs]
    if max(strokes) < QUINTIC_MIN_STROKE_RAD:
        return None, "the motors do not move"

    def linear(ts, T, k):
        """Best (q0, d) of motor k at timing ts, T, and its residual in units of its angle noise."""
        ch = qs[k]
        A = np.column_stack([np.ones(len(ch.t)), _quintic_shape((ch.t - ts) / T)])
        coef, *_ = np.linalg.lstsq(A, ch.values, rcond=None)
        return coef, (ch.values - A @ coef) / sigmas[k]

    def guess(motors):
        ch = qs[max(motors, key=lambda k: strokes[k])]
        y = (ch.values - ch.values[0]) / (ch.values[-1] - ch.values[0] or 1.0)
        i05 = int(np.argmax(y >= 0.05)) if np.any(y >= 0.05) else 0
        i95 = int(np.argmax(y >= 0.95)) if np.any(y >= 0.95) else len(y) - 1
        T = max((ch.t[i95] - ch.t[i05]) / (1.0 - 2.0 * _S05), 10.0 * float(np.median(np.diff(ch.t))))
        return np.array([ch.t[i05] - _S05 * T, T])

    def fit(motors):
        span = float(t_end - t_start)

        def res(x):
            return np.concatenate([linear(x[0], x[1], k)[1] for k in motors])
        x0 = guess(motors)
        dt = float(np.median(np.diff(t)))
        sol = least_squares(res, x0, x_scale=[0.01 * span, 0.01 * span],
                            bounds=([t_start - span, 2.0 * dt], [t_end, 4.0 * span]))
        return sol.x, [linear(sol.x[0], sol.x[1], k) for k in motors]

    def accepted(fits):
        ratios = [float(np.sqrt(np.mean(r**2))) for _, r in fits]
        return all(x <= QUINTIC_FIT_RATIO for x in ratios), ratios

    timing, fits = fit([0, 1, 2])
    ok, ratios = accepted(fits)
    timings = [timing] * 3
    if not ok:                          # each motor its own timing (a motor at rest keeps the shared one)
        fits, timings = list(fits), list(timings)
        for k in range(3):
            if strokes[k] >= QUINTIC_MIN_STROKE_RAD and ratios[k] > QUINTIC_FIT_RATIO:
                timings[k], (fits[k],) = fit([k])
        ok, ratios = accepted(fits)
    if not ok:
        return None, ("residual of the best quintic " + ", ".join(f"{x:.2g}" for x in ratios)
                      + f" x the angle noise (accepted up to {QUINTIC_FIT_RATIO})")
    q, dq, ddq = (np.zeros((len(t), 3)) for _ in range(3))
    for k, (((q0, d), _), (ts, T)) in enumerate(zip(fits, timings)):
        s = (t - ts) / T
        inside = (s >= 0.0) & (s <= 1.0)
        sc = np.clip(s, 0.0, 1.0)
        q[:, k] = q0 + d * _quintic_shape(s)
        dq[:, k] = d * 30.0 * sc**2 * (1.0 - sc) ** 2 / T * inside
        ddq[:, k] = d * 60.0 * sc * (1.0 - sc) * (1.0 - 2.0 * sc) / T**2 * inside
    shared = all(np.array_equal(x, timings[0]) for x in timings)
    when = (f"start {timings[0][0]:.6f} s, duration {timings[0][1]:.6f} s" if shared else
            "; ".join(f"{MOTOR_NAMES[k]} start {ts:.6f} s, duration {T:.6f} s" for k, (ts, T) in enumerate(timings)))
    info = (f"rest-to-rest quintic fitted to the motor angles by least squares ({when}; strokes "
            + ", ".join(f"{d:.6f}" for ((_, d), _) in fits) + " rad; residual "
            + ", ".join(f"{x:.2f}" for x in ratios) + " x the angle noise); rates and accelerations its derivatives")
    if min(ts for ts, _ in timings) < t[0] - 0.5 * float(np.median(np.diff(t))):
        info += "; the recording starts in motion: the plant starts at rest, expect a start transient"
    return JointCommand(t, q, dq, ddq), info


def spline_from_angles(qs, where: str = "") -> tuple[JointCommand, str]:
    """JointCommand from measured motor angles (three Channels), smoothed as the module docstring says.

    A recording that starts (ends) at rest is padded before (after) its span with PAD_SAMPLES
    held samples, so that the spline rests there too, and the command covers the padding: the
    plant starts from rest, and a command starting with a spurious velocity would open its loops.
    """
    from scipy.interpolate import make_smoothing_spline

    t_start = max(float(c.t[0]) for c in qs)
    t_end = min(float(c.t[-1]) for c in qs)
    t = np.unique(np.concatenate([c.t for c in qs]))
    t = t[(t >= t_start) & (t <= t_end)]
    if len(t) < 6:
        raise MeasurementError(f"{where}: too few motor-angle samples ({len(t)}) in the span all three motors "
                               "share to reconstruct the command")
    splines, sigmas, padded = [], [], set()
    for ch in qs:
        spline, sigma = _discrepancy_spline(ch.t, ch.values, make_smoothing_spline)
        speed = np.abs(spline(ch.t, 1))
        scale = max(float(np.max(speed)), 1e-12)
        tt, yy = ch.t, ch.values
        dt = float(np.median(np.diff(ch.t)))
        pad = np.arange(1, PAD_SAMPLES + 1) * dt
        if speed[0] < REST_SPEED_FRACTION * scale:
            tt, yy = np.concatenate([tt[0] - pad[::-1], tt]), np.concatenate([np.full(len(pad), spline(tt[0])), yy])
            padded.add("start")
        if speed[-1] < REST_SPEED_FRACTION * scale:
            tt, yy = np.concatenate([tt, tt[-1] + pad]), np.concatenate([yy, np.full(len(pad), spline(tt[-1]))])
            padded.add("end")
        if len(tt) > len(ch.t):
            spline, sigma = _discrepancy_spline(tt, yy, make_smoothing_spline, sigma)
        splines.append(spline)
        sigmas.append(sigma)
    # the command covers the padding too, so that it starts (ends) at rest
    dt = float(np.median(np.diff(t)))
    pad = np.arange(1, PAD_SAMPLES + 1) * dt
    if "start" in padded:
        t = np.concatenate([t[0] - pad[::-1], t])
    if "end" in padded:
        t = np.concatenate([t, t[-1] + pad])
    q, dq, ddq = (np.stack([s(t, d) for s in splines], axis=1) for d in (0, 1, 2))
    info = ("cubic smoothing spline per motor, residual RMS set to the angle noise "
            f"({', '.join(f'{s:.2e}' for s in sigmas)} rad, from 4th divided differences)"
            + (f"; held at rest before/after the recording ({', '.join(sorted(padded))})" if padded else ""))
    if "start" not in padded:
        info += "; the recording starts in motion: the plant starts at rest, expect a start transient"
    info += ("; the torques compare only to within the error of the reconstructed accelerations (a few % of "
             "their peak where the motion starts and stops): record /delta/joint_reference where you can")
    return JointCommand(t, q, dq, ddq), info


def _discrepancy_spline(t, y, make_smoothing_spline, sigma=None):
    sigma = noise_std(y, t) if sigma is None else sigma
    if sigma == 0.0:
        return make_smoothing_spline(t, y, lam=1e-30), 0.0
    scale = float(np.mean(np.diff(t))) ** 3        # lam has units of time^3 (penalty on y'')
    lo, hi = -12.0, 8.0                              # log10(lam / scale)
    best = None
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        s = make_smoothing_spline(t, y, lam=scale * 10**mid)
        rms = float(np.sqrt(np.mean((y - s(t)) ** 2)))
        if rms > sigma:
            hi = mid
        else:
            lo, best = mid, s
        if hi - lo < 0.05:
            break
    if best is None:
        best = make_smoothing_spline(t, y, lam=scale * 10**lo)
    return best, sigma


def _reference_command(t: np.ndarray, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> JointCommand:
    """A JointCommand from trajectory points; missing rates and accelerations from a quintic spline."""
    from scipy.interpolate import make_interp_spline

    if np.isnan(dq).any() or np.isnan(ddq).any():
        k = 5 if len(t) > 5 else (3 if len(t) > 3 else 1)
        spline = make_interp_spline(t, q, k=k, axis=0)
        if np.isnan(dq).any():
            dq = spline(t, 1)
        if np.isnan(ddq).any():
            ddq = spline(t, 2) if k > 1 else np.zeros_like(q)
    return JointCommand(t, q, dq, ddq)


# -- bag ---------------------------------------------------------------------------------------
def _read_bag(path: Path):
    from delta_twin.io.bag import BagReader, stamp_ns

    try:
        reader = BagReader(path)
    except BagError as exc:
        raise MeasurementError(str(exc)) from exc
    present = reader.topics()
    for topic, msgtype in _TYPES.items():
        if topic in present and present[topic][0] != msgtype:
            raise MeasurementError(f"{path}: topic {topic} has type {present[topic][0]}, expected {msgtype}")
    wanted = [t for t in _TYPES if t in present]
    msgs: dict[str, list] = {t: [] for t in wanted}
    try:
        for topic, _log, msg in reader.messages(wanted):
            msgs[topic].append(msg)
    except BagError as exc:
        raise MeasurementError(str(exc)) from exc
    stamps = {t: np.array([stamp_ns(m.header.stamp) for m in ms], dtype=np.int64) for t, ms in msgs.items()}
    if msgs.get(_REFERENCE):
        t0 = int(stamps[_REFERENCE].min())
    elif msgs.get(_JOINT_STATES):
        t0 = int(stamps[_JOINT_STATES].min())
    else:
        raise MeasurementError(f"{path}: neither {_REFERENCE} nor {_JOINT_STATES} in this bag: there is no command "
                               f"(topics: {', '.join(present) or 'none'})")

    def where(topic, ts):
        return lambda i: f"{path}: {topic} sample {i} (t = {(int(ts[i]) - t0) / _NS:.6f} s)"

    channels: dict[str, Channel] = {}
    if msgs.get(_JOINT_STATES):
        channels.update(_bag_joint_states(msgs[_JOINT_STATES], stamps[_JOINT_STATES], t0,
                                          where(_JOINT_STATES, stamps[_JOINT_STATES])))
    for name, (topic, attr) in _EE.items():
        if not msgs.get(topic):
            continue
        ts = stamps[topic]
        w = where(topic, ts)
        _check_stamps(ts, w, 1.0 / _NS)
        xyz = np.empty((len(ts), 3))
        for i, m in enumerate(msgs[topic]):
            if m.header.frame_id not in (FRAME, ""):
                raise MeasurementError(f"{w(i)}: frame_id '{m.header.frame_id}', expected '{FRAME}'")
            v = getattr(m, attr)
            xyz[i] = (v.x, v.y, v.z)
        _check_finite(xyz, w, f"{attr} (x, y, z)")
        channels[name] = Channel(name, (ts - t0) / _NS, xyz, UNITS[name], topic)
    reference = _bag_reference(path, msgs[_REFERENCE], t0) if msgs.get(_REFERENCE) else None
    return channels, reference, t0 / _NS, f"no position in {_JOINT_STATES}"


def _motor_columns(names: list, where: str) -> list[int]:
    """Indices of motor_a, motor_b, motor_c in a message's joint names; MeasurementError naming the sample."""
    missing = [j for j in MOTOR_NAMES if j not in names]
    if missing:
        raise MeasurementError(f"{where}: joint names {names} lack {', '.join(missing)} "
                               f"(the contract names the motors {', '.join(MOTOR_NAMES)})")
    return [names.index(j) for j in MOTOR_NAMES]


def _bag_joint_states(msgs, ts, t0, where) -> dict[str, Channel]:
    _check_stamps(ts, where, 1.0 / _NS)
    n = len(msgs)
    fields = {"position": np.full((n, 3), np.nan), "velocity": np.full((n, 3), np.nan),
              "effort": np.full((n, 3), np.nan)}
    for i, m in enumerate(msgs):
        names = list(m.name)
        cols = _motor_columns(names, where(i))
        for key, arr in fields.items():
            values = list(getattr(m, key))
            if not values:
                continue            # an empty array: not measured at this sample
            if len(values) != len(names):
                raise MeasurementError(f"{where(i)}: {len(values)} {key} values for {len(names)} joint names")
            row = np.asarray(values, dtype=float)[cols]
            if not np.all(np.isfinite(row)):
                k = int(np.argmax(~np.isfinite(row)))
                raise MeasurementError(f"{where(i)}: {key}[{MOTOR_NAMES[k]}] = {row[k]} (NaN or infinite sample)")
            arr[i] = row
    t = (ts - t0) / _NS
    out = {}
    for key, prefix in (("position", "q_"), ("velocity", "dq_"), ("effort", "T")):
        arr = fields[key]
        for k, j in enumerate(JOINTS):
            ok = np.isfinite(arr[:, k])
            if ok.any():
                name = f"{prefix}{j}" if prefix != "T" else f"T{j.upper()}"
                out[name] = Channel(name, t[ok], arr[ok, k], UNITS[name], f"{_JOINT_STATES} {key}[{MOTOR_NAMES[k]}]",
                                    np.flatnonzero(ok))
    return out


def _bag_reference(path: Path, msgs, t0) -> JointCommand:
    from delta_twin.io.bag import stamp_ns

    t_ns, q, dq, ddq, origin = [], [], [], [], []
    for i, m in enumerate(msgs):
        start = stamp_ns(m.header.stamp)
        names = list(m.joint_names)
        cols = _motor_columns(names, f"{path}: {_REFERENCE} message {i}")
        for k, p in enumerate(m.points):
            stamp = start + stamp_ns(p.time_from_start)
            where = f"{path}: {_REFERENCE} message {i} point {k} (t = {(stamp - t0) / _NS:.6f} s)"
            rows = []
            for key, required in (("positions", True), ("velocities", False), ("accelerations", False)):
                values = list(getattr(p, key))
                if not values:
                    if required:
                        raise MeasurementError(f"{where}: no positions")
                    rows.append(np.full(3, np.nan))
                    continue
                if len(values) != len(names):
                    raise MeasurementError(f"{where}: {len(values)} {key} for {len(names)} joint names")
                row = np.asarray(values, dtype=float)[cols]
                if not np.all(np.isfinite(row)):
                    j = int(np.argmax(~np.isfinite(row)))
                    raise MeasurementError(f"{where}: {key}[{MOTOR_NAMES[j]}] = {row[j]} (NaN or infinite sample)")
                rows.append(row)
            t_ns.append(stamp)
            q.append(rows[0])
            dq.append(rows[1])
            ddq.append(rows[2])
            origin.append(where)
    t_ns = np.asarray(t_ns, dtype=np.int64)
    if len(t_ns) < 2:
        raise MeasurementError(f"{path}: {_REFERENCE} holds {len(t_ns)} point(s); a command needs at least two")
    dt = np.diff(t_ns)
    if np.any(dt <= 0):
        i = int(np.argmax(dt <= 0)) + 1
        kind = "duplicated time" if dt[i - 1] == 0 else "time out of order"
        raise MeasurementError(f"{origin[i]}: {kind} (points must follow each other in time)")
    return _reference_command((t_ns - t0) / _NS, np.array(q), np.array(dq), np.array(ddq))


# -- CSV ---------------------------------------------------------------------------------------
def _read_csv(path: Path):
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise MeasurementError(f"{path}: cannot read the CSV: {exc}") from exc
    rows = [r for r in rows if any(cell.strip() for cell in r)]
    if not rows:
        raise MeasurementError(f"{path}: empty CSV (no header row)")
    header = [h.strip() for h in rows[0]]
    unknown = [h for h in header if h not in CSV_COLUMNS]
    if unknown:
        raise MeasurementError(f"{path}: unknown column(s) {', '.join(repr(u) for u in unknown)} in the header "
                               f"(the contract's columns: {','.join(CSV_COLUMNS)})")
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise MeasurementError(f"{path}: column(s) {', '.join(dup)} appear more than once in the header")
    if "t" not in header:
        raise MeasurementError(f"{path}: no 't' column (the contract's columns: {','.join(CSV_COLUMNS)})")
    n = len(rows) - 1
    if n == 0:
        raise MeasurementError(f"{path}: the CSV has its header line only: no samples")
    data = np.full((n, len(header)), np.nan)
    for i, row in enumerate(rows[1:]):
        line = i + 2
        if len(row) != len(header):
            raise MeasurementError(f"{path}: line {line} (sample {i}) has {len(row)} cells, the header {len(header)}")
        for j, cell in enumerate(row):
            cell = cell.strip()
            if not cell:
                continue
            try:
                value = float(cell)
            except ValueError:
                raise MeasurementError(f"{path}: line {line} (sample {i}), column {header[j]}: "
                                       f"'{cell}' is not a number") from None
            if not math.isfinite(value):
                raise MeasurementError(f"{path}: line {line} (sample {i}), column {header[j]}: {cell} "
                                       "(NaN or infinite sample; leave the cell empty for 'not measured')")
            data[i, j] = value
    col = {h: data[:, j] for j, h in enumerate(header)}
    t_abs = col["t"]
    if np.isnan(t_abs).any():
        i = int(np.argmax(np.isnan(t_abs)))
        raise MeasurementError(f"{path}: line {i + 2} (sample {i}), column t: empty stamp")

    def where_row(i):
        return f"{path}: line {i + 2} (sample {i}), column t = {t_abs[i]!r}"
    _check_stamps(t_abs, where_row)
    has_q = np.zeros(n, dtype=bool)
    for j in JOINTS:
        if f"q_{j}" in col:
            has_q |= np.isfinite(col[f"q_{j}"])
    t0 = float(t_abs[np.argmax(has_q)]) if has_q.any() else float(t_abs[0])
    t = t_abs - t0
    channels: dict[str, Channel] = {}
    for column, name in ([(f"q_{j}", f"q_{j}") for j in JOINTS] + [(f"dq_{j}", f"dq_{j}") for j in JOINTS]
                         + [(f"tau_{j}", f"T{j.upper()}") for j in JOINTS]):
        if column in col:
            ok = np.isfinite(col[column])
            if ok.any():
                channels[name] = Channel(name, t[ok], col[column][ok], UNITS[name], f"column {column}",
                                         np.flatnonzero(ok))
    axes = [a for a in ("x", "y", "z") if a in col]
    if axes:
        if len(axes) != 3:
            raise MeasurementError(f"{path}: columns {', '.join(axes)} without "
                                   f"{', '.join(a for a in 'xyz' if a not in axes)}: P needs all three axes")
        xyz = np.stack([col[a] for a in "xyz"], axis=1)
        fin = np.isfinite(xyz)
        partial = fin.any(axis=1) & ~fin.all(axis=1)
        if partial.any():
            i = int(np.argmax(partial))
            raise MeasurementError(f"{path}: line {i + 2} (sample {i}), columns x,y,z: only some axes given "
                                   f"({xyz[i].tolist()}); give all three or none")
        ok = fin.all(axis=1)
        if ok.any():
            channels["r_P"] = Channel("r_P", t[ok], xyz[ok], "m", "columns x,y,z", np.flatnonzero(ok))
    return channels, None, t0, "no q_a/q_b/q_c columns with values"
