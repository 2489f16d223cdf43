"""The twin following measured motor angles as they arrive: the live form of a command rebuilt from angles.

Without a recorded command (a robot that publishes only its joint states, a CSV played back) the
twin takes the measured motor angles as its command, as ``compare`` does offline. Live, each
sample's rate and acceleration are estimated as the samples come: a local polynomial of degree
``DEGREE`` fitted by least squares to the angles from ``behind_s`` before the sample to ``ahead_s``
after it, on the samples' own stamps (jitter and gaps are fine). A sample is solved once a sample
``ahead_s`` after it has arrived, so the twin runs that far behind the robot; the window reaches
further back than ahead, because what is behind costs no waiting. At the start of a motion, and when
it ends (``finish``), the window is one-sided.

What it costs: the angles' noise reaches the estimated acceleration, and no polynomial follows the
jump of a rest-to-rest command's jerk where the motion starts and stops. With a 19-bit encoder
(1.2e-5 rad steps) at 1 kHz on the paper's motion, the twin's torques minus the measured ones
(with the drive's 0.2 N m torque noise) come to about 0.3 N m RMS more than 25 ms from the
motion's start and stop (as with 20 ms either side and a quartic, which waits twice as long). Near
the ends they are larger (seed 5, largest on T_A): up to 43 N m in the first 10 ms (a one-sided
window there), 62-86 N m within 10 ms of the stop, and up to 220 N m in the 25 ms after it, where the
window behind still reaches over the jerk step (20 ms either side: 6, 53-82 and 13 N m). A recorded command has neither
(``compare`` offline fits the whole rest-to-rest quintic instead: io/measurement.py).

The rigid models need no state (``Plant``'s kinematic analysis solves each stamp on its own), so
each sample is solved and handed back at once. A model that must be integrated (elastic rods,
clearance) is refused: it would need the whole command before its first step.
"""
from __future__ import annotations

import numpy as np

from delta_twin.core.errors import SimulationError

#: CHOSEN, with the window below: a quintic (the command's own degree) on 40 ms behind and 10 ms ahead
#: gives the torques of the paper's motion at 1 kHz from 19-bit angles to 0.23-0.30 N m RMS against the
#: measured ones (0.2 N m of it the drive's noise), what 20 ms either side with a quartic gives; measured
#: on seeds 5, 9: 10 ms ahead with a quartic 0.33-0.96 N m, 8 ms ahead 0.34-0.44, 5 ms ahead 0.54-1.04
DEGREE = 5
#: CHOSEN: the twin runs WINDOW_AHEAD_S behind the robot (10 ms: a fifth of the live twin's 50 ms budget)
WINDOW_AHEAD_S = 0.01
#: CHOSEN: 40 ms behind (waits for nothing); shorter lets more of the encoder's quantisation in
WINDOW_BEHIND_S = 0.04
#: CHOSEN: live, the samples that arrived are solved together at most every FOLLOW_BATCH_S [s] (wall clock).
#: A kinematic solve costs ~1 ms here however few samples it takes, so solving whatever came as soon as
#: the last solve ended kept the follower busy all the time at 1 kHz (a batch of ~2 samples per solve) and
#: behind the robot on a loaded 2-core machine; 5 ms batches cost at most 5 ms more lag
FOLLOW_BATCH_S = 0.005


def local_derivatives(t: np.ndarray, q: np.ndarray, i: int, behind_s: float, ahead_s: float,
                      degree: int = DEGREE):
    """q, dq/dt, d2q/dt2 (3,) at sample i from a polynomial fitted to the samples from behind_s before
    it to ahead_s after it [s]."""
    tau = t - t[i]
    inside = (tau >= -behind_s - 1e-12) & (tau <= ahead_s + 1e-12)
    tau = tau[inside]
    deg = min(degree, len(tau) - 1)
    scale = max(float(np.max(np.abs(tau))), 1e-12)        # conditioning: fit in tau / scale
    coef = np.linalg.lstsq(np.vander(tau / scale, deg + 1, increasing=True), q[inside], rcond=None)[0]
    zero = np.zeros(3)
    dq = coef[1] / scale if deg >= 1 else zero
    ddq = 2.0 * coef[2] / scale**2 if deg >= 2 else zero
    return coef[0], dq, ddq


def local_derivatives_many(t: np.ndarray, q: np.ndarray, indices, behind_s: float, ahead_s: float,
                           degree: int = DEGREE):
    """``local_derivatives`` at each sample of ``indices`` at once: q, dq/dt, d2q/dt2, each (len(indices), 3).

    The same least-squares fits, stacked: each sample's window as rows of one (n_samples, n_window, degree + 1)
    Vandermonde array with the rows outside its window zeroed (a zero row leaves a least-squares solution
    as it is), solved by one batched QR. Live, one fit per sample cost ~0.1 ms of Python and LAPACK
    overhead, a tenth of the 1 ms between samples at 1 kHz; stacked, a few microseconds each. A sample
    whose window holds too few samples for the full degree (the first of a motion) is fitted alone."""
    indices = np.asarray(indices, dtype=int)
    t, q = np.asarray(t, dtype=float), np.asarray(q, dtype=float)
    out = np.empty((3, len(indices), q.shape[1]))
    if len(indices) == 0:
        return out[0], out[1], out[2]
    lo = np.searchsorted(t, t[indices] - behind_s - 1e-12, side="left")
    hi = np.searchsorted(t, t[indices] + ahead_s + 1e-12, side="right")
    full = hi - lo >= degree + 1
    for j in np.flatnonzero(~full):
        out[:, j] = local_derivatives(t, q, int(indices[j]), behind_s, ahead_s, degree)
    if np.any(full):
        idx, lo, hi = indices[full], lo[full], hi[full]
        width = int(np.max(hi - lo))
        rows = np.minimum(lo[:, None] + np.arange(width), len(t) - 1)       # (n, width) sample indices
        inside = np.arange(width) < (hi - lo)[:, None]
        tau = np.where(inside, t[rows] - t[idx][:, None], 0.0)
        scale = np.maximum(np.max(np.abs(tau), axis=1), 1e-12)              # conditioning: fit in tau / scale
        x = tau / scale[:, None]
        V = np.empty(x.shape + (degree + 1,))
        V[..., 0] = inside                                                  # zero rows outside the window
        for k in range(1, degree + 1):
            np.multiply(V[..., k - 1], x, out=V[..., k])
        Q, R = np.linalg.qr(V)
        coef = np.linalg.solve(R, np.swapaxes(Q, 1, 2) @ (q[rows] * V[..., :1]))
        out[0, full] = coef[:, 0]
        out[1, full] = coef[:, 1] / scale[:, None]
        out[2, full] = 2.0 * coef[:, 2] / scale[:, None] ** 2
    return out[0], out[1], out[2]


class AngleFollower:
    """Feeds a plant measured motor angles sample by sample; hands back the twin's outputs as they are solved."""

    def __init__(self, plant, behind_s: float = WINDOW_BEHIND_S, ahead_s: float = WINDOW_AHEAD_S):
        if plant.kinematic is None:
            raise SimulationError(f"{plant.name}: following measured angles needs the kinematic analysis (a rigid "
                                  f"model; this one is solved by its {plant.analysis} analysis, which needs the "
                                  "whole command first): record the command, or follow with a rigid model")
        self.plant = plant
        self.behind_s, self.ahead_s = float(behind_s), float(ahead_s)
        self.t: list[float] = []
        self.q: list[np.ndarray] = []
        self.solved = 0                     # samples handed back so far

    def push(self, t_s: float, q_rad) -> list[tuple[float, dict]]:
        """Take one measured sample (stamp [s], motor angles [rad]); the twin's (t, outputs) now solvable."""
        self.add(t_s, q_rad)
        return self.ready()

    def add(self, t_s: float, q_rad) -> None:
        """Take one measured sample without solving (``ready`` then solves every sample due at once)."""
        if self.t and t_s <= self.t[-1]:
            raise SimulationError(f"measured angles out of order: stamp {t_s:.6f} s after {self.t[-1]:.6f} s")
        self.t.append(float(t_s))
        self.q.append(np.asarray(q_rad, dtype=float))

    def ready(self) -> list[tuple[float, dict]]:
        """The twin's (t, outputs) of every sample whose window is complete (a sample ahead_s later has
        arrived), solved at once."""
        if not self.t:
            return []
        ready = int(np.searchsorted(np.asarray(self.t), self.t[-1] - self.ahead_s + 1e-12, side="right"))
        return self._solve(ready)

    def finish(self) -> list[tuple[float, dict]]:
        """The samples still waiting for their window (the motion ended): solved with one-sided windows."""
        return self._solve(len(self.t))

    def _solve(self, upto: int) -> list[tuple[float, dict]]:
        if upto <= self.solved:
            return []
        t, q = np.array(self.t), np.array(self.q)
        qs, dqs, ddqs = local_derivatives_many(t, q, np.arange(self.solved, upto), self.behind_s, self.ahead_s)
        rows = self.plant.rows_at(t[self.solved:upto], qs, dqs, ddqs)
        # keep only what the next windows reach back to: a long recording costs the same per sample
        keep = int(np.searchsorted(t, t[upto] - self.behind_s - 1e-12, side="left")) if upto < len(t) else upto
        keep = min(keep, upto)
        del self.t[:keep], self.q[:keep]
        self.solved = upto - keep
        return rows
