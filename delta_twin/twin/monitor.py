"""The live monitor (no ROS): the residual engine over samples that arrive one message at a time.

:class:`ResidualMonitor` takes the model's (the twin's) and the measurement's samples as they
arrive (``add(side, t_ns, values)``), pairs them per channel on equal stamps (within a
tolerance, default 1e-6 s; one-to-one: a sample pairs once, with the nearest one waiting), keeps
the pairs and, on request, gives every channel's residual computed by the engine
(:func:`delta_twin.twin.residuals.channel_residual`): the same channels (``CHANNELS``: motor
angles q_a..c, r_P / v_P / a_P as vectors per axis, TA..TC), the same noise floor and the same
windows as ``delta-twin compare`` on the same data. The windows' phases need the command
(:meth:`ResidualMonitor.set_command`); without it the windows carry no phase.

Stamps are integer nanoseconds (a ROS header stamp; seconds since the epoch in a float would
round to 0.24 us). The engine's time is seconds from the command's stamp, the ``t = 0`` of the
command and of ``delta-twin compare`` (without a command: from the earliest paired stamp).

Rows: each model stamp gives one row of residuals, one column per channel component
(:data:`COLUMNS`), returned by ``add`` once every channel has been paired, or by
:meth:`ResidualMonitor.flush` once it lies ``window_s`` behind the newest paired stamp (channels
not paired stay NaN). Unpaired samples wait ``window_s`` behind the newest stamp of their
channel (at most ``max_pending`` per channel and side); two waiting samples of one side closer
than the tolerance are one sample, the newer replaces the older. The last ``history`` pairs per
channel are kept for the residuals; a stamp paired twice (a run played again) counts once, with
its latest pair.

Levels (:func:`assess`), per channel from the ratio RMS / noise floor (1 = noise only): OK below
the warning ratio (default ``NOISE_STOP`` = 1.25, diagnose's stop rule; for n samples at least
1 + 4 / sqrt(n), which noise reaches with an estimated floor), ERROR from the error ratio
(default 3: the model error's RMS is then about 2.8 times the noise), WARN between; STALE while
a channel has fewer than ``MIN_SAMPLES`` pairs (no noise floor yet). A residual whose RMS is below
``RESOLUTION`` (1e-9) of the measured values' RMS is OK whatever its floor: two noise-free
simulations of the same motion differ by rounding only, and that floor is rounding too.
"""
from __future__ import annotations

import math
import threading
from array import array
from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

import numpy as np

from delta_twin.core.contract import AXES, CHANNELS, JOINTS, VECTOR_CHANNELS
from delta_twin.core.trajectory import JointCommand
from delta_twin.twin.residuals import NOISE_STOP, ChannelResidual, channel_residual, noise_limit

NS = 1_000_000_000
DEFAULT_TOLERANCE_S = 1e-6
#: fewer pairs than this: no noise floor (4th differences need 6 samples), the channel is STALE
MIN_SAMPLES = 6
DEFAULT_WARN_RATIO = NOISE_STOP
DEFAULT_ERROR_RATIO = 3.0
#: an RMS below this fraction of the measured values' RMS is numerically zero: OK whatever its floor
RESOLUTION = 1e-9
# diagnostic levels (the numbers of diagnostic_msgs/DiagnosticStatus)
OK, WARN, ERROR, STALE = 0, 1, 2, 3
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}
SIDES = ("model", "measured")


def channel_columns(name: str) -> tuple[str, ...]:
    """The row columns of a channel: 'r_P.x', 'r_P.y', 'r_P.z' for a vector, else its name."""
    return tuple(f"{name}.{ax}" for ax in AXES) if name in VECTOR_CHANNELS else (name,)


#: the columns of a row (after its time), in CHANNELS order
COLUMNS = tuple(col for name in CHANNELS for col in channel_columns(name))


def _check_channel(name: str) -> None:
    if name not in CHANNELS:
        raise KeyError(f"unknown channel '{name}' (known: {', '.join(CHANNELS)})")


def values_from_sample(q=None, p=None, v=None, a=None, tau=None) -> dict:
    """{channel: value} of one sample (any may be None): motor angles q (3,) [rad], P's p, v, a
    (3,) each [m, m/s, m/s^2] (kept as vectors), driving torques tau (3,) [N m]."""
    out: dict = {}
    for vec, names in ((q, [f"q_{j}" for j in JOINTS]), (tau, [f"T{j.upper()}" for j in JOINTS])):
        if vec is not None:
            vec = np.asarray(vec, dtype=float).ravel()
            out.update({name: float(vec[k]) for k, name in enumerate(names)})
    for name, vec in zip(VECTOR_CHANNELS, (p, v, a)):          # r_P, v_P, a_P
        if vec is not None:
            out[name] = np.asarray(vec, dtype=float).ravel().copy()
    return out


def ratio_thresholds(values: Iterable[float], what: str) -> dict:
    """{channel: ratio} from one number (every channel) or one per channel in CHANNELS order (> 0)."""
    values = [float(x) for x in values]
    if len(values) == 1:
        values = values * len(CHANNELS)
    if len(values) != len(CHANNELS):
        raise ValueError(f"{what} needs 1 or {len(CHANNELS)} values ({', '.join(CHANNELS)}): ratios RMS / noise "
                         f"floor, got {len(values)}")
    bad = [f"{c}={x}" for c, x in zip(CHANNELS, values) if not (math.isfinite(x) and x > 0)]
    if bad:
        raise ValueError(f"{what} must all be positive and finite: {', '.join(bad)}")
    return dict(zip(CHANNELS, values))


def level(residual: ChannelResidual | None, warn: float, error: float) -> int:
    """OK / WARN / ERROR of a channel from RMS / noise floor (module docstring); STALE with too few samples."""
    if residual is None or len(residual.t) < MIN_SAMPLES:
        return STALE
    ratio = residual.ratio
    if math.isnan(ratio):
        return STALE
    if residual.rms <= RESOLUTION * float(np.sqrt(np.mean(residual.measured ** 2))):
        return OK                   # numerically zero (a noise-free twin against itself): nothing to judge
    limit = noise_limit(warn, len(residual.t))
    if ratio >= max(error, limit):
        return ERROR
    if ratio >= limit:
        return WARN
    return OK


def assess(residuals: Mapping[str, ChannelResidual], warn: Mapping[str, float], error: Mapping[str, float]
           ) -> tuple[dict, str | None, int]:
    """(levels per channel, the worst channel, the overall level).

    The worst channel has the highest level, then the largest RMS / noise floor relative to its
    warning ratio; the overall level is the highest of the judged channels, STALE if none is.
    """
    levels = {name: level(residuals.get(name), warn[name], error[name]) for name in warn}
    judged = [name for name, lv in levels.items() if lv != STALE]
    if not judged:
        return levels, None, STALE
    worst = max(judged, key=lambda n: (levels[n], residuals[n].ratio / warn[n]))
    return levels, worst, max(levels[n] for n in judged)


@dataclass
class Row:
    """One row: the model stamp t_ns [ns] and the residual per column of COLUMNS (NaN = not paired)."""

    t_ns: int
    values: list

    @property
    def t(self) -> float:
        """The stamp in seconds."""
        return self.t_ns / NS

    @property
    def complete(self) -> bool:
        return all(math.isfinite(v) for v in self.values)


class _Pairs:
    """One channel's pairs (stamp [ns], measured, model), compactly; the last ``limit`` are kept."""

    def __init__(self, width: int, limit: int):
        self.width, self.limit = width, limit
        self.t = array("q")
        self.measured = array("d")
        self.model = array("d")
        self.total = 0

    def add(self, t_ns: int, measured: np.ndarray, model: np.ndarray) -> None:
        self.t.append(t_ns)
        self.measured.extend(measured)
        self.model.extend(model)
        self.total += 1
        if len(self.t) > self.limit + max(1, self.limit // 4):      # drop the oldest in chunks
            cut = len(self.t) - self.limit
            del self.t[:cut]
            del self.measured[:cut * self.width]
            del self.model[:cut * self.width]

    def __len__(self) -> int:
        return min(len(self.t), self.limit)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t_ns, measured, model) of the last ``limit`` pairs sorted by stamp, copies; a stamp paired
        twice keeps its latest pair."""
        n = len(self)
        w = self.width
        t = np.array(self.t[len(self.t) - n:], dtype=np.int64)
        meas = np.array(self.measured[len(self.measured) - n * w:], dtype=float)
        model = np.array(self.model[len(self.model) - n * w:], dtype=float)
        if w > 1:
            meas, model = meas.reshape(n, w), model.reshape(n, w)
        order = np.argsort(t, kind="stable")
        t, meas, model = t[order], meas[order], model[order]
        last = np.append(t[1:] != t[:-1], True)
        return t[last], meas[last], model[last]


class ResidualMonitor:
    """Streaming pairing of model and measured samples per channel; the engine's residuals on request.

    ``add(side, t_ns, values)``: one message's channel values ({channel: float, or (3,) for
    r_P / v_P / a_P}; NaN or None: not measured) at stamp t_ns [ns], ``side`` 'model' or
    'measured'; returns the rows it completed (module docstring).
    """

    SIDES = SIDES

    def __init__(self, tolerance_s: float = DEFAULT_TOLERANCE_S, window_s: float = 0.1,
                 channels: Sequence[str] = CHANNELS, max_pending: int = 100_000, history: int = 600_000):
        if not tolerance_s > 0:
            raise ValueError(f"tolerance_s = {tolerance_s} must be positive")
        if not window_s >= 0:
            raise ValueError(f"window_s = {window_s} must not be negative")
        if int(history) < 1:
            raise ValueError(f"history = {history} must be at least 1")
        for name in channels:
            _check_channel(name)
        self.tolerance_ns = max(1, int(round(tolerance_s * NS)))
        self.window_ns = int(round(window_s * NS))
        self.channels = tuple(channels)
        self.max_pending = int(max_pending)
        self.history = int(history)
        self._width = {name: 3 if name in VECTOR_CHANNELS else 1 for name in self.channels}
        self._cols: dict[str, slice] = {}
        k = 0
        for name in self.channels:
            self._cols[name] = slice(k, k + self._width[name])
            k += self._width[name]
        self.columns = tuple(col for name in self.channels for col in channel_columns(name))
        self._pending = {(side, name): {} for side in SIDES for name in self.channels}
        self._newest = {name: None for name in self.channels}
        self._rows: dict[int, Row] = {}
        self._pairs = {name: _Pairs(self._width[name], self.history) for name in self.channels}
        self.newest_paired_ns: int | None = None
        self._first_paired_ns: int | None = None
        self.rows_out = 0
        self.command: JointCommand | None = None
        self.command_t0_ns: int | None = None
        self._version = 0
        self._cache: tuple | None = None            # (version, residuals, t = 0) of the last computation
        # add / flush / set_command and the snapshot residuals() takes may run in different threads
        self._lock = threading.RLock()

    # -- the command ------------------------------------------------------------------------
    def set_command(self, command: JointCommand | None, t0_ns: int = 0) -> None:
        """The commanded motion, its times [s] from t0_ns [ns] (a JointTrajectory's header stamp)."""
        with self._lock:
            self.command = command
            self.command_t0_ns = None if command is None else int(t0_ns)
            self._version += 1

    @property
    def origin_ns(self) -> int | None:
        """The engine's t = 0 [ns]: the command's stamp, else the earliest paired stamp (None before)."""
        return self.command_t0_ns if self.command is not None else self._first_paired_ns

    # -- pairing ----------------------------------------------------------------------------
    def _key(self, t_ns: int) -> int:
        return (t_ns + self.tolerance_ns // 2) // self.tolerance_ns

    def _lookup(self, table: dict, t_ns: int):
        """(key, item) of the entry nearest t_ns within the tolerance, None if there is none."""
        k = self._key(t_ns)
        best = None
        for kk in (k, k - 1, k + 1):
            item = table.get(kk)
            if item is not None and abs(item[0] - t_ns) <= self.tolerance_ns:
                if best is None or abs(item[0] - t_ns) < abs(best[1][0] - t_ns):
                    best = (kk, item)
        return best

    def add(self, side: str, t_ns: int, values: Mapping[str, object]) -> list[Row]:
        if side not in SIDES:
            raise ValueError(f"side must be one of {SIDES}, got {side!r}")
        with self._lock:
            return self._add(side, t_ns, values)

    def _add(self, side: str, t_ns: int, values: Mapping[str, object]) -> list[Row]:
        other = "measured" if side == "model" else "model"
        t_ns = int(t_ns)
        done: list[Row] = []
        for name, x in values.items():
            if name not in self._width or x is None:
                continue
            x = np.asarray(x, dtype=float).ravel()
            if x.size != self._width[name]:
                raise ValueError(f"{name}: {x.size} values, expected {self._width[name]}")
            if not np.all(np.isfinite(x)):
                continue                        # not measured at this sample
            newest = self._newest[name]
            self._newest[name] = t_ns if newest is None else max(newest, t_ns)
            hit = self._lookup(self._pending[(other, name)], t_ns)
            if hit is None:
                mine = self._pending[(side, name)]
                mine[self._key(t_ns)] = (t_ns, x)
                if len(mine) > self.max_pending:
                    mine.pop(next(iter(mine)))
                continue
            key, (t_other, x_other) = hit
            del self._pending[(other, name)][key]
            t_model, x_model, x_meas = (t_ns, x, x_other) if side == "model" else (t_other, x_other, x)
            self._pairs[name].add(t_model, x_meas, x_model)
            self._version += 1
            if self._first_paired_ns is None or t_model < self._first_paired_ns:
                self._first_paired_ns = t_model
            self.newest_paired_ns = t_model if self.newest_paired_ns is None else max(self.newest_paired_ns, t_model)
            row_hit = self._lookup_row(t_model)
            if row_hit is None:
                row_key, row = self._key(t_model), Row(t_model, [math.nan] * len(self.columns))
                self._rows[row_key] = row
            else:
                row_key, row = row_hit
            row.values[self._cols[name]] = (x_meas - x_model).tolist()
            if row.complete:
                del self._rows[row_key]
                done.append(row)
        self.rows_out += len(done)
        return done

    def _lookup_row(self, t_ns: int):
        k = self._key(t_ns)
        for kk in (k, k - 1, k + 1):
            row = self._rows.get(kk)
            if row is not None and abs(row.t_ns - t_ns) <= self.tolerance_ns:
                return kk, row
        return None

    def flush(self, everything: bool = False) -> list[Row]:
        """Rows left incomplete window_s behind the newest pair (all of them with everything=True);
        unpaired samples window_s behind their channel's newest stamp are forgotten."""
        with self._lock:
            return self._flush(everything)

    def _flush(self, everything: bool) -> list[Row]:
        if everything:
            out = list(self._rows.values())
            self._rows.clear()
        elif self.newest_paired_ns is None:
            out = []
        else:
            limit = self.newest_paired_ns - self.window_ns
            out = [self._rows.pop(k) for k, row in list(self._rows.items()) if row.t_ns < limit]
        out.sort(key=lambda r: r.t_ns)
        for (_side, name), table in self._pending.items():
            if self._newest[name] is None:
                continue
            cut = self._newest[name] - self.window_ns
            for k in [k for k, (t, _x) in table.items() if t < cut]:
                del table[k]
        self.rows_out += len(out)
        return out

    def pending(self) -> int:
        """Rows waiting for more channels."""
        return len(self._rows)

    def pending_samples(self, side: str, name: str) -> int:
        """Unpaired samples of a channel waiting on one side."""
        return len(self._pending[(side, name)])

    def samples(self, name: str) -> int:
        """Pairs of a channel kept for its residual (at most ``history``)."""
        return len(self._pairs[name])

    def paired(self, name: str) -> int:
        """Pairs of a channel so far (kept or not)."""
        return self._pairs[name].total

    # -- the engine -------------------------------------------------------------------------
    def residuals(self) -> dict[str, ChannelResidual]:
        """The engine's ChannelResidual of every channel with a pair, over its kept pairs.

        Times t [s] from :attr:`origin_ns`. Computed again only when a pair or the command came
        since the last time; safe to call from another thread than ``add`` (the pairs are copied
        under a lock, the engine runs outside it).
        """
        with self._lock:
            version = self._version
            if self._cache is not None and self._cache[0] == version:
                return self._cache[1]
            origin, command = self.origin_ns, self.command
            snapshot = [(name, *self._pairs[name].arrays()) for name in self.channels if len(self._pairs[name])]
        out = {}
        for name, t_ns, meas, model in snapshot:
            t = (t_ns - np.int64(origin)) / NS          # as compare's (stamp - t0) / 1e9
            out[name] = channel_residual(name, t, meas, model, command)
        with self._lock:
            if self._cache is None or self._cache[0] < version:
                self._cache = (version, out, origin)
        return out

    def measured_samples(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """{channel: (stamps [ns], measured values)} of the kept pairs (the latest pair per stamp)."""
        with self._lock:
            return {name: self._pairs[name].arrays()[:2] for name in self.channels if len(self._pairs[name])}

    @property
    def result_origin_ns(self) -> int | None:
        """The t = 0 [ns] of the residuals last computed (the command may have come since)."""
        with self._lock:
            return self._cache[2] if self._cache is not None else self.origin_ns

    def latest(self) -> tuple[dict[str, ChannelResidual], bool]:
        """The residuals last computed (never computes; {} before the first) and whether they are
        up to date with every pair and the command."""
        with self._lock:
            if self._cache is None:
                return {}, self._version == 0
            return self._cache[1], self._cache[0] == self._version
