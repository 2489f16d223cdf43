"""Deviations between a measurement and the twin (no ROS): e_X = X_measured - X_model.

X runs over the paper's channels (``delta_twin.core.results.CHANNELS``): r_P, v_P, a_P are the
magnitudes |r_P| [m], |v_P| [m/s], |a_P| [m/s^2] of the position, velocity and acceleration
of P in `base` (so e_r_P = |r_P,measured| - |r_P,model|, as in the paper), TA, TB, TC the
driving torques [N m]. Samples are paired on equal stamps within a tolerance (default 1e-6 s);
each channel is paired on its own, so channels recorded at different rates or with gaps
compare wherever both sides have a sample.

Batch use (the study): :func:`compute_deviations` on two PlantResult-like objects (``t`` and
any of ``p``, ``v``, ``a``, ``tau``; a missing array or NaN entries mean "not measured").
Streaming use (the monitor node): :class:`DeviationMonitor` pairs samples as they arrive and
assembles rows of all six channels.

Where a channel stands out: :func:`stand_out_window` gives the time span [t_start, t_end] around
a channel's largest |e| over which |e| stays at or above its warning threshold (or, when the
channel never reaches that threshold, above half its maximum); the streaming monitor keeps the
recent pairs per channel (:class:`SeriesHistory`) to give the same window live.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterable, Mapping, Sequence

import numpy as np

from delta_twin.core import contract
from delta_twin.core.contract import PAPER_CHANNELS as CHANNELS

UNITS = {c: contract.UNITS[c] for c in CHANNELS}
DEFAULT_TOLERANCE_S = 1e-6
# the array each channel comes from, and how a sample becomes the scalar X
_SOURCE = {"r_P": ("p", None), "v_P": ("v", None), "a_P": ("a", None),
           "TA": ("tau", 0), "TB": ("tau", 1), "TC": ("tau", 2)}
# diagnostic levels (the numbers of diagnostic_msgs/DiagnosticStatus)
OK, WARN, ERROR, STALE = 0, 1, 2, 3
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}


def _check_channel(name: str) -> None:
    if name not in UNITS:
        raise KeyError(f"unknown channel '{name}' (known: {', '.join(CHANNELS)})")


def channel_values(result, name: str) -> np.ndarray | None:
    """The scalar series X for channel ``name`` of a PlantResult-like object, None if absent.

    r_P/v_P/a_P are row norms of p/v/a (a row with a NaN gives NaN), TA/TB/TC columns of tau.
    """
    _check_channel(name)
    attr, column = _SOURCE[name]
    arr = getattr(result, attr, None)
    if arr is None:
        return None
    arr = np.asarray(arr, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{attr} must have shape (N, 3), got {arr.shape}")
    if column is None:
        return np.sqrt(np.sum(arr * arr, axis=1))
    return arr[:, column].copy()


def match_stamps(t_model, t_measured, tolerance_s: float = DEFAULT_TOLERANCE_S
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i, j) with |t_model[i] - t_measured[j]| <= tolerance_s, one-to-one.

    Each model stamp takes its nearest measured stamp; a measured stamp claimed twice goes to
    the nearer model stamp. The pairs come sorted by model time. Neither input need be sorted.
    """
    if not tolerance_s >= 0:
        raise ValueError(f"tolerance_s = {tolerance_s} must not be negative")
    ta = np.asarray(t_model, dtype=float).ravel()
    tb = np.asarray(t_measured, dtype=float).ravel()
    empty = np.empty(0, dtype=int)
    if ta.size == 0 or tb.size == 0:
        return empty, empty
    order_b = np.argsort(tb, kind="stable")
    sb = tb[order_b]
    pos = np.searchsorted(sb, ta)
    left = np.clip(pos - 1, 0, sb.size - 1)
    right = np.clip(pos, 0, sb.size - 1)
    pick = np.where(np.abs(sb[left] - ta) <= np.abs(sb[right] - ta), left, right)
    dist = np.abs(sb[pick] - ta)
    ok = np.isfinite(ta) & (dist <= tolerance_s)
    ia = np.nonzero(ok)[0]
    jb = order_b[pick[ok]]
    d = dist[ok]
    # one-to-one: for a measured index claimed more than once keep the nearest model stamp
    order = np.lexsort((d, jb))
    first = np.ones(order.size, dtype=bool)
    first[1:] = jb[order][1:] != jb[order][:-1]
    keep = order[first]
    ia, jb = ia[keep], jb[keep]
    by_time = np.argsort(ta[ia], kind="stable")
    return ia[by_time], jb[by_time]


@dataclass
class ChannelStats:
    """Summary of one channel's deviation series: max |e|, when, RMS, mean, sample count."""

    channel: str
    unit: str
    n: int = 0
    max_abs: float = math.nan
    t_max_s: float = math.nan
    rms: float = math.nan
    mean: float = math.nan

    def as_dict(self) -> dict:
        return {"channel": self.channel, "unit": self.unit, "n": self.n, "max_abs": self.max_abs,
                "t_max_s": self.t_max_s, "rms": self.rms, "mean": self.mean}


def channel_stats(channel: str, t, e) -> ChannelStats:
    """ChannelStats of the deviation series e at times t (NaN samples ignored)."""
    _check_channel(channel)
    t = np.asarray(t, dtype=float).ravel()
    e = np.asarray(e, dtype=float).ravel()
    if t.shape != e.shape:
        raise ValueError(f"{channel}: t and e differ in length ({t.size} vs {e.size})")
    ok = np.isfinite(e)
    stats = ChannelStats(channel, UNITS[channel], int(np.count_nonzero(ok)))
    if stats.n:
        te, ee = t[ok], e[ok]
        k = int(np.argmax(np.abs(ee)))
        stats.max_abs = float(abs(ee[k]))
        stats.t_max_s = float(te[k])
        stats.rms = float(np.sqrt(np.mean(ee * ee)))
        stats.mean = float(np.mean(ee))
    return stats


def deviation_series(t_model, x_model, t_measured, x_measured,
                     tolerance_s: float = DEFAULT_TOLERANCE_S) -> tuple[np.ndarray, np.ndarray]:
    """(t, e): e = x_measured - x_model at the paired stamps (t from the model), NaNs dropped."""
    x_model = np.asarray(x_model, dtype=float).ravel()
    x_measured = np.asarray(x_measured, dtype=float).ravel()
    t_model = np.asarray(t_model, dtype=float).ravel()
    t_measured = np.asarray(t_measured, dtype=float).ravel()
    if x_model.size != t_model.size or x_measured.size != t_measured.size:
        raise ValueError("each series needs as many values as stamps")
    keep_a = np.isfinite(x_model)
    keep_b = np.isfinite(x_measured)
    ia_all, jb_all = np.nonzero(keep_a)[0], np.nonzero(keep_b)[0]
    ia, jb = match_stamps(t_model[ia_all], t_measured[jb_all], tolerance_s)
    ia, jb = ia_all[ia], jb_all[jb]
    return t_model[ia], x_measured[jb] - x_model[ia]


@dataclass
class Deviations:
    """Per-channel deviation series and their summaries; ``missing`` says what was not compared."""

    series: dict = field(default_factory=dict)      # channel -> (t [s], e)
    stats: dict = field(default_factory=dict)       # channel -> ChannelStats
    missing: dict = field(default_factory=dict)     # channel -> reason

    def max_abs(self) -> dict:
        return {name: s.max_abs for name, s in self.stats.items()}

    def rms(self) -> dict:
        return {name: s.rms for name, s in self.stats.items()}


def compute_deviations(model, measured, tolerance_s: float = DEFAULT_TOLERANCE_S,
                       channels: Sequence[str] = CHANNELS) -> Deviations:
    """e_X = X_measured - X_model for each channel of two PlantResult-like objects.

    Both need ``t`` [s]; ``p``, ``v``, ``a``, ``tau`` ((N, 3) each) may be missing (None) or
    hold NaN where not measured. A channel that cannot be compared is listed in ``missing``.
    """
    out = Deviations()
    tm, tx = np.asarray(model.t, dtype=float), np.asarray(measured.t, dtype=float)
    for name in channels:
        xm, xx = channel_values(model, name), channel_values(measured, name)
        if xm is None or xx is None:
            side = "model" if xm is None else "measurement"
            out.missing[name] = f"no {_SOURCE[name][0]} in the {side}"
            continue
        t, e = deviation_series(tm, xm, tx, xx, tolerance_s)
        if t.size == 0:
            out.missing[name] = "no sample pairs on equal stamps"
            continue
        out.series[name] = (t, e)
        out.stats[name] = channel_stats(name, t, e)
    return out


def classify(value: float, warn: float, error: float) -> int:
    """OK / WARN / ERROR for a max |e| against two thresholds (STALE when value is NaN)."""
    if not math.isfinite(value):
        return STALE
    if value >= error:
        return ERROR
    if value >= warn:
        return WARN
    return OK


def assess(stats: Mapping[str, ChannelStats], warn: Mapping[str, float], error: Mapping[str, float]
           ) -> tuple[dict, str | None, int]:
    """Levels per channel, the worst channel and the overall level.

    The worst channel has the largest max |e| relative to its warning threshold (channels
    have different units); the overall level is the highest of the compared channels, STALE
    if none was compared.
    """
    levels = {name: classify(s.max_abs, warn[name], error[name]) for name, s in stats.items()}
    compared = [name for name, s in stats.items() if s.n > 0]
    if not compared:
        return levels, None, STALE
    worst = max(compared, key=lambda n: (levels[n], stats[n].max_abs / warn[n] if warn[n] > 0 else math.inf))
    return levels, worst, max(levels[n] for n in compared)


class _RunningStats:
    __slots__ = ("n", "total", "total_sq", "max_abs", "t_max")

    def __init__(self) -> None:
        self.n, self.total, self.total_sq = 0, 0.0, 0.0
        self.max_abs, self.t_max = math.nan, math.nan

    def add(self, t: float, e: float) -> None:
        self.n += 1
        self.total += e
        self.total_sq += e * e
        if not self.max_abs >= abs(e):       # also true while max_abs is NaN
            self.max_abs, self.t_max = abs(e), t

    def result(self, channel: str) -> ChannelStats:
        s = ChannelStats(channel, UNITS[channel], self.n)
        if self.n:
            s.max_abs, s.t_max_s = self.max_abs, self.t_max
            s.rms = math.sqrt(self.total_sq / self.n)
            s.mean = self.total / self.n
        return s


@dataclass
class Row:
    """One deviation row: time [s] and e_X per channel in CHANNELS order (NaN = not compared)."""

    t: float
    values: list

    @property
    def complete(self) -> bool:
        return all(math.isfinite(v) for v in self.values)


class DeviationMonitor:
    """Streaming pairing of model and measured samples, per channel, on equal stamps.

    ``add(side, t, values)`` takes one message's channel values (``side`` 'model' or
    'measured', ``values`` {channel: X}); it returns the rows completed by it: a row (one
    model stamp, all six channels) is returned once every channel has been paired, or by
    :meth:`flush` once it lies more than ``window_s`` behind the newest paired stamp
    (channels not measured stay NaN). Paired samples are forgotten; unpaired ones are kept
    for ``window_s`` behind the newest stamp of their channel (and at most ``max_pending``).
    """

    SIDES = ("model", "measured")

    def __init__(self, tolerance_s: float = DEFAULT_TOLERANCE_S, window_s: float = 0.1,
                 channels: Sequence[str] = CHANNELS, max_pending: int = 100_000,
                 history: int = 0):
        if not tolerance_s > 0:
            raise ValueError(f"tolerance_s = {tolerance_s} must be positive")
        if not window_s >= 0:
            raise ValueError(f"window_s = {window_s} must not be negative")
        for name in channels:
            _check_channel(name)
        self.tolerance_s = float(tolerance_s)
        self.window_s = float(window_s)
        self.channels = tuple(channels)
        self.max_pending = int(max_pending)
        self._index = {name: i for i, name in enumerate(self.channels)}
        self._pending = {(side, name): {} for side in self.SIDES for name in self.channels}
        self._newest = {name: -math.inf for name in self.channels}
        self._rows: dict[int, Row] = {}
        self._stats = {name: _RunningStats() for name in self.channels}
        self.newest_paired_t = -math.inf
        self.rows_out = 0
        # the last `history` pairs (t, e) per channel, for stand_out_window (0: none kept)
        self.history = SeriesHistory(self.channels, history) if history > 0 else None

    def _key(self, t: float) -> int:
        return int(round(t / self.tolerance_s))

    def _lookup(self, table: dict, t: float):
        k = self._key(t)
        best = None
        for kk in (k, k - 1, k + 1):
            item = table.get(kk)
            if item is not None and abs(item[0] - t) <= self.tolerance_s:
                if best is None or abs(item[0] - t) < abs(best[1][0] - t):
                    best = (kk, item)
        return best

    def add(self, side: str, t: float, values: Mapping[str, float]) -> list[Row]:
        if side not in self.SIDES:
            raise ValueError(f"side must be one of {self.SIDES}, got {side!r}")
        other = "measured" if side == "model" else "model"
        done: list[Row] = []
        t = float(t)
        for name, x in values.items():
            if name not in self._index or x is None or not math.isfinite(x):
                continue
            self._newest[name] = max(self._newest[name], t)
            hit = self._lookup(self._pending[(other, name)], t)
            if hit is None:
                mine = self._pending[(side, name)]
                mine[self._key(t)] = (t, float(x))
                if len(mine) > self.max_pending:
                    mine.pop(next(iter(mine)))
                continue
            key, (t_other, x_other) = hit
            del self._pending[(other, name)][key]
            t_model, x_model, x_meas = (t, x, x_other) if side == "model" else (t_other, x_other, x)
            e = float(x_meas) - float(x_model)
            self._stats[name].add(t_model, e)
            if self.history is not None:
                self.history.add(name, t_model, e)
            self.newest_paired_t = max(self.newest_paired_t, t_model)
            row_hit = self._lookup_row(t_model)
            if row_hit is None:
                row = Row(t_model, [math.nan] * len(self.channels))
                self._rows[self._key(t_model)] = row
                row_key = self._key(t_model)
            else:
                row_key, row = row_hit
            row.values[self._index[name]] = e
            if row.complete:
                del self._rows[row_key]
                done.append(row)
        self.rows_out += len(done)
        return done

    def _lookup_row(self, t: float):
        k = self._key(t)
        for kk in (k, k - 1, k + 1):
            row = self._rows.get(kk)
            if row is not None and abs(row.t - t) <= self.tolerance_s:
                return kk, row
        return None

    def flush(self, everything: bool = False) -> list[Row]:
        """Rows left incomplete for longer than window_s (all of them with everything=True)."""
        limit = math.inf if everything else self.newest_paired_t - self.window_s
        out = [self._rows.pop(k) for k, row in list(self._rows.items()) if row.t < limit]
        out.sort(key=lambda r: r.t)
        for (_side, name), table in self._pending.items():
            cut = self._newest[name] - self.window_s
            for k in [k for k, (t, _x) in table.items() if t < cut]:
                del table[k]
        self.rows_out += len(out)
        return out

    def stats(self) -> dict:
        """{channel: ChannelStats} over every pair so far."""
        return {name: s.result(name) for name, s in self._stats.items()}

    def pending(self) -> int:
        """Rows waiting for more channels."""
        return len(self._rows)

    def window(self, name: str, warn: float, gap_s: float = 0.0) -> "Window | None":
        """:func:`stand_out_window` of the channel's kept pairs (None without ``history``)."""
        if self.history is None:
            return None
        t, e = self.history.series(name)
        return stand_out_window(name, t, e, warn, gap_s)


def values_from_sample(p=None, v=None, a=None, tau=None) -> dict:
    """{channel: X} from one sample's vectors (any may be None): magnitudes and torques."""
    out = {}
    for name, vec in (("r_P", p), ("v_P", v), ("a_P", a)):
        if vec is not None:
            out[name] = float(np.linalg.norm(np.asarray(vec, dtype=float)))
    if tau is not None:
        tau = np.asarray(tau, dtype=float).ravel()
        for k, name in enumerate(("TA", "TB", "TC")):
            out[name] = float(tau[k])
    return out


def thresholds(values: Iterable[float], what: str) -> dict:
    """{channel: threshold} from six numbers in CHANNELS order (all positive)."""
    values = [float(x) for x in values]
    if len(values) != len(CHANNELS):
        raise ValueError(f"{what} needs {len(CHANNELS)} values ({', '.join(CHANNELS)}), got {len(values)}")
    bad = [f"{c}={x}" for c, x in zip(CHANNELS, values) if not (math.isfinite(x) and x > 0)]
    if bad:
        raise ValueError(f"{what} must all be positive and finite: {', '.join(bad)}")
    return dict(zip(CHANNELS, values))


# -- where a channel stands out ---------------------------------------------------------------
HALF_MAX = "half_max"
WARN_THRESHOLD = "warn"


@dataclass
class Window:
    """Where one channel's |e| stands out: [t_start_s, t_end_s] around its largest |e|.

    ``level`` is the |e| the window was taken at and ``basis`` says which: WARN_THRESHOLD
    ('warn', the channel's warning threshold) or HALF_MAX ('half_max', half its max |e|).
    ``samples`` counts the samples in the window at or above the level; ``peak_t_s`` and
    ``peak_abs`` are the largest |e| and when.
    """

    channel: str
    t_start_s: float
    t_end_s: float
    level: float
    basis: str
    samples: int
    peak_t_s: float
    peak_abs: float

    @property
    def duration_s(self) -> float:
        return self.t_end_s - self.t_start_s

    def as_dict(self) -> dict:
        return {"channel": self.channel, "t_start_s": self.t_start_s, "t_end_s": self.t_end_s,
                "level": self.level, "basis": self.basis, "samples": self.samples,
                "peak_t_s": self.peak_t_s, "peak_abs": self.peak_abs}


def window_level(max_abs: float, warn: float) -> tuple[float, str]:
    """The |e| level a window is taken at: the warn threshold if max |e| reaches it, else half max |e|."""
    if math.isfinite(warn) and warn > 0 and max_abs >= warn:
        return float(warn), WARN_THRESHOLD
    return 0.5 * float(max_abs), HALF_MAX


def stand_out_window(channel: str, t, e, warn: float, gap_s: float = 0.0) -> Window | None:
    """The span around the largest |e| where |e| stays >= the level of :func:`window_level`.

    Samples are taken in time order (NaN ignored). The window is the run of samples at or above
    the level that contains the largest |e|; a dip below the level does not end it when the two
    samples at or above the level on either side of the dip are at most ``gap_s`` apart (so
    that noise near the level does not cut the window short; 0 = any dip ends it). The window
    runs from the first to the last of its samples at or above the level. None when no finite
    sample is there or max |e| is 0 (nothing stands out).
    """
    _check_channel(channel)
    if not gap_s >= 0:
        raise ValueError(f"gap_s = {gap_s} must not be negative")
    t = np.asarray(t, dtype=float).ravel()
    a = np.abs(np.asarray(e, dtype=float).ravel())
    if t.shape != a.shape:
        raise ValueError(f"{channel}: t and e differ in length ({t.size} vs {a.size})")
    ok = np.isfinite(a) & np.isfinite(t)
    t, a = t[ok], a[ok]
    if t.size == 0:
        return None
    if not np.all(t[1:] >= t[:-1]):                    # pairs come mostly in order: sort only if not
        order = np.argsort(t, kind="stable")
        t, a = t[order], a[order]
    k = int(np.argmax(a))
    peak = float(a[k])
    if not peak > 0:
        return None
    level, basis = window_level(peak, warn)
    above = np.nonzero(a >= level)[0]                    # holds k
    # a break between consecutive samples above the level: a sample below lies between them
    # and they are more than gap_s apart
    breaks = (np.diff(above) > 1) & (np.diff(t[above]) > gap_s)
    episode = np.concatenate([[0], np.cumsum(breaks)])
    mine = above[episode == episode[int(np.searchsorted(above, k))]]
    return Window(channel, float(t[mine[0]]), float(t[mine[-1]]), level, basis, int(mine.size),
                  float(t[k]), peak)


class SeriesHistory:
    """The last ``limit`` deviation pairs (t, e) of each channel, kept compactly (float arrays).

    Appending is O(1) amortised; past the limit the oldest pairs are dropped (in chunks, so
    that up to a quarter more than ``limit`` may be kept for a while).
    """

    def __init__(self, channels: Sequence[str], limit: int):
        from array import array

        if int(limit) < 1:
            raise ValueError(f"limit = {limit} must be at least 1")
        self.limit = int(limit)
        self._t = {name: array("d") for name in channels}
        self._e = {name: array("d") for name in channels}

    def add(self, name: str, t: float, e: float) -> None:
        ts, es = self._t[name], self._e[name]
        ts.append(t)
        es.append(e)
        if len(ts) > self.limit + max(1, self.limit // 4):
            cut = len(ts) - self.limit
            del ts[:cut]
            del es[:cut]

    def series(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(t, e) copies, at most the last ``limit`` pairs, in arrival order.

        (Slicing copies first, so no view of the growing arrays is ever handed out.)
        """
        ts, es = self._t[name], self._e[name]
        n = min(len(ts), len(es), self.limit)
        return (np.frombuffer(ts[len(ts) - n:], dtype=float),
                np.frombuffer(es[len(es) - n:], dtype=float))

    def __len__(self) -> int:
        return max((len(v) for v in self._t.values()), default=0)
