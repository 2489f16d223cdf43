"""What diagnose fits: the measured channels as one noise-weighted vector, its low-pass, the criterion.

Residuals are weighted by the noise floor of their channel (per axis for P), so that torques
in N m and positions in m count by their signal-to-noise ratio. Motor angles (measured minus
the model's: the command, as its encoders read it) are fitted when the command is recorded: no
effect on the dynamics changes them (the motion is prescribed), an effect on the measurement
(an encoder offset) does. With a command rebuilt from the motor angles they are the command's
own source, their residual is the reconstruction's, and they are not fitted.

Criterion: BIC = N ln(RSS_w / N) + k ln N with RSS_w the noise-weighted residual sum of squares
over the N fitted samples and k the number of fitted parameters (the weights fix the ratio of
the channel variances; one common scale is unknown, which the logarithm profiles out).

A chaotic effect (impacts) is fitted on the residual low-passed at ``LOWPASS_HZ``: a Gaussian
kernel per block, on the block's own (possibly irregular) stamps.
"""
from __future__ import annotations

import math
from typing import Mapping

import numpy as np
from scipy.sparse import csr_matrix

from delta_twin.core.contract import ANGLE_CHANNELS, AXES, CHANNELS, VECTOR_CHANNELS
from delta_twin.io.measurement import Measurement, noise_std
from delta_twin.twin.compare import ModelSamples

#: cut-off [Hz] of the low-pass a chaotic effect is fitted and judged on
LOWPASS_HZ = 50.0
#: the channels fitted when the command is recorded: every measured one, motor angles included
FIT_CHANNELS = CHANNELS


def fitted_channels(measurement: Measurement) -> tuple[str, ...]:
    """The channels diagnose fits and judges: all, but the motor angles only with a recorded command
    (rebuilt from the angles, their residual is what the reconstruction smoothed away)."""
    if measurement.command_source == "joint_reference":
        return FIT_CHANNELS
    return tuple(c for c in FIT_CHANNELS if c not in ANGLE_CHANNELS)


def block_key(name: str, k: int | None) -> str:
    """The name of one block: the channel, or ``channel.axis`` for a vector channel's axis."""
    return name if k is None else f"{name}.{AXES[k]}"


class Objective:
    """Measured channels as one noise-weighted vector; a model run becomes the same vector."""

    def __init__(self, measurement: Measurement, base: ModelSamples, noise: Mapping[str, dict],
                 channels: tuple[str, ...] | None = None):
        """noise: per channel its noise floor, {axis: floor} for a vector channel, {"value": floor} else (SI);
        channels: those fitted (default: ``fitted_channels(measurement)``)."""
        self.measurement = measurement
        self.channels = fitted_channels(measurement) if channels is None else tuple(channels)
        self.index = base.index
        self.blocks: list[tuple[str, int | None, slice]] = []      # (channel, axis or None, slice)
        data, weights, times = [], [], []
        start = 0
        for name in self.channels:
            if name not in base.index:
                continue
            ch = measurement.channels[name]
            t = ch.t[base.index[name]]
            vals = ch.values[base.index[name]]
            cols = range(3) if name in VECTOR_CHANNELS else [None]
            for k in cols:
                sigma = noise[name][AXES[k]] if k is not None else noise[name]["value"]
                y = vals[:, k] if k is not None else vals
                scale = float(np.sqrt(np.mean(y**2))) or 1.0
                sigma = max(sigma, 1e-9 * scale, 1e-300)
                n = len(t)
                self.blocks.append((name, k, slice(start, start + n)))
                data.append(y / sigma)
                weights.append(np.full(n, sigma))
                times.append(t)
                start += n
        self.data = np.concatenate(data) if data else np.zeros(0)
        self.sigma = np.concatenate(weights) if weights else np.zeros(0)
        self.times = times
        self._lowpass: dict[float, list] = {}
        self.N = len(self.data)

    def vector(self, model: ModelSamples) -> np.ndarray:
        """The model's samples at the fitted stamps, weighted like ``data`` (dimensionless)."""
        out = np.empty(self.N)
        for (name, k, sl) in self.blocks:
            v = model.values[name]
            out[sl] = (v[:, k] if k is not None else v) / self.sigma[sl]
        return out

    def _lowpass_matrices(self, cutoff_Hz: float | None = None) -> list:
        """Per block the sparse Gaussian smoothing matrix at cutoff_Hz (default LOWPASS_HZ; built once per
        cut-off: 4 sigma of support)."""
        hz = LOWPASS_HZ if cutoff_Hz is None else float(cutoff_Hz)
        if hz not in self._lowpass:
            mats = []
            s = 1.0 / (2 * math.pi * hz)
            for t in self.times:
                lo = np.searchsorted(t, t - 4 * s)
                hi = np.searchsorted(t, t + 4 * s, side="right")
                rows, cols, vals = [], [], []
                for i in range(len(t)):
                    j = np.arange(lo[i], hi[i])
                    w = np.exp(-0.5 * ((t[j] - t[i]) / s) ** 2)
                    rows.append(np.full(len(j), i))
                    cols.append(j)
                    vals.append(w / w.sum())
                mats.append(csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                                       shape=(len(t), len(t))))
            self._lowpass[hz] = mats
        return self._lowpass[hz]

    def lowpass(self, x: np.ndarray, cutoff_Hz: float | None = None) -> np.ndarray:
        """Gaussian smoothing of each block at cutoff_Hz (default LOWPASS_HZ; irregular stamps allowed)."""
        out = np.empty_like(x)
        for (_n, _k, sl), mat in zip(self.blocks, self._lowpass_matrices(cutoff_Hz)):
            out[sl] = mat @ x[sl]
        return out

    def lowpass_noise(self) -> dict:
        """RMS of unit white noise after the low-pass, per channel and axis (what the low-passed floor is)."""
        out = {}
        for (name, k, _sl), mat in zip(self.blocks, self._lowpass_matrices()):
            out[block_key(name, k)] = float(np.sqrt(mat.multiply(mat).sum() / mat.shape[0]))
        return out

    def lowpass_ratio(self, residual: np.ndarray) -> dict:
        """Per channel and axis RMS / noise floor of a weighted residual, low-passed."""
        return self.block_ratio(self.lowpass(residual))

    def channel_rms(self, residual: np.ndarray) -> dict[str, float]:
        """Per channel the RMS of the unweighted residual (vectors: of the norm), in the channel's unit."""
        ms: dict[str, float] = {}
        for (name, _k, sl) in self.blocks:
            r = residual[sl] * self.sigma[sl]
            ms[name] = ms.get(name, 0.0) + float(np.mean(r**2))
        return {n: math.sqrt(v) for n, v in ms.items()}

    def block_ratio(self, residual: np.ndarray) -> dict[str, float]:
        """Per channel and axis RMS / noise floor of a weighted residual."""
        return {block_key(name, k): float(np.sqrt(np.mean(residual[sl] ** 2))) for (name, k, sl) in self.blocks}

    def block_floors(self, residual: np.ndarray) -> dict[str, float]:
        """Per channel and axis the noise floor of a weighted residual, re-estimated from it (``noise_std``):
        ~1 where the weights' floor is the residual's noise, below 1 where that floor held model error."""
        return {block_key(name, k): noise_std(residual[sl], t) for (name, k, sl), t in zip(self.blocks, self.times)}

    def block_sizes(self) -> dict[str, int]:
        """Per channel and axis the number of fitted samples."""
        return {block_key(name, k): sl.stop - sl.start for (name, k, sl) in self.blocks}

    def bic(self, residual: np.ndarray, k: int) -> float:
        """BIC = N ln(RSS_w / N) + k ln N of a weighted residual with k fitted parameters."""
        rss = float(residual @ residual)
        return self.N * math.log(max(rss, 1e-300) / self.N) + k * math.log(self.N)
