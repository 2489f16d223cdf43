"""Quintic rest-to-rest joint profiles (the paper's reference motion, section 2).

q(t) = q0 + dq * (10 s^3 - 15 s^4 + 6 s^5), s = t / T: zero velocity and acceleration at both
ends. Closed-form peaks: velocity 1.875 dq / T at s = 1/2, acceleration 10 / sqrt(3) dq / T^2
(5.7735) at s = 1/2 -/+ sqrt(3)/6 (0.2113 T and 0.7887 T).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import BPoly

from delta_twin.core.errors import ConfigError

PEAK_VELOCITY_FACTOR = 1.875
PEAK_ACCELERATION_FACTOR = 10.0 / np.sqrt(3.0)


@dataclass(frozen=True)
class JointCommand:
    """Sampled commanded motor motion: t [s] (N,), q [rad], dq [rad/s], ddq [rad/s^2] (N, 3)."""

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.t)
        for name in ("q", "dq", "ddq"):
            arr = getattr(self, name)
            if arr.shape != (n, 3):
                raise ValueError(f"JointCommand.{name} must have shape ({n}, 3), got {arr.shape}")
        if n < 2 or np.any(np.diff(self.t) <= 0):
            raise ValueError("JointCommand.t must hold at least two strictly increasing stamps")

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0])


class QuinticTrajectory:
    """Fifth-degree rest-to-rest profile per motor, from q0 by dq over duration T.

    All angles in rad; ``from_config`` reads degrees from the ``trajectory`` section.
    """

    def __init__(self, q0_rad, dq_rad, duration_s: float):
        self.q0 = np.asarray(q0_rad, dtype=float).reshape(3)
        self.dq = np.asarray(dq_rad, dtype=float).reshape(3)
        if not duration_s > 0:
            raise ConfigError(f"trajectory.duration_s = {duration_s} must be positive")
        self.duration_s = float(duration_s)

    @classmethod
    def from_config(cls, cfg) -> "QuinticTrajectory":
        """The trajectory of a ``Config`` (its ``trajectory``: degrees and seconds)."""
        return cls.from_settings(cfg.trajectory)

    @classmethod
    def from_settings(cls, tr) -> "QuinticTrajectory":
        """From ``TrajectorySettings`` (start and displacement in degrees, duration in seconds)."""
        return cls(np.radians(tr.start_deg), np.radians(tr.displacement_deg), tr.duration_s)

    def evaluate(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q, dq/dt, d2q/dt2 at times t [s]; shape (3,) for a scalar t, (N, 3) for an array."""
        if np.ndim(t) == 0:  # the plant's hot path: plain floats, no array broadcasting
            T = self.duration_s
            s = min(max(float(t) / T, 0.0), 1.0)
            inside = 0.0 <= t <= T
            shape = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
            dshape = 30.0 * s * s * (1.0 - s) ** 2 / T if inside else 0.0
            ddshape = 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / T**2 if inside else 0.0
            return self.q0 + self.dq * shape, self.dq * dshape, self.dq * ddshape
        t_arr = np.atleast_1d(np.asarray(t, dtype=float))
        T = self.duration_s
        s = np.clip(t_arr / T, 0.0, 1.0)[:, None]
        inside = ((t_arr >= 0.0) & (t_arr <= T))[:, None]
        shape = 10 * s**3 - 15 * s**4 + 6 * s**5
        dshape = (30 * s**2 - 60 * s**3 + 30 * s**4) / T * inside
        ddshape = (60 * s - 180 * s**2 + 120 * s**3) / T**2 * inside
        q = self.q0 + self.dq * shape
        dq = self.dq * dshape
        ddq = self.dq * ddshape
        if np.ndim(t) == 0:
            return q[0], dq[0], ddq[0]
        return q, dq, ddq

    def evaluate_many(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q, dq/dt, d2q/dt2 (N, 3) at the stamps t (N,) [s]."""
        return self.evaluate(np.atleast_1d(np.asarray(t, dtype=float)))

    def sample(self, rate_hz: float, t_end_s: float | None = None) -> JointCommand:
        """The command sampled at rate_hz from 0 to t_end_s (default: the duration), both included."""
        t_end = self.duration_s if t_end_s is None else float(t_end_s)
        n = int(round(t_end * rate_hz)) + 1
        t = np.linspace(0.0, t_end, n)
        q, dq, ddq = self.evaluate(t)
        return JointCommand(t, q, dq, ddq)

    def peaks(self) -> dict:
        """Closed-form absolute peaks per joint: velocity [rad/s], acceleration [rad/s^2] and their times [s]."""
        T = self.duration_s
        return {
            "velocity": np.abs(self.dq) * PEAK_VELOCITY_FACTOR / T,
            "acceleration": np.abs(self.dq) * PEAK_ACCELERATION_FACTOR / T**2,
            "t_velocity": 0.5 * T,
            "t_acceleration": ((0.5 - np.sqrt(3) / 6) * T, (0.5 + np.sqrt(3) / 6) * T),
        }


class SampledCommand:
    """A sampled command as a C2 piecewise quintic (Bernstein) through q, dq, ddq; held outside its span."""

    def __init__(self, command: JointCommand):
        self.command = command
        # the quintic Hermite pieces' Bernstein control points in closed form (what BPoly.from_derivatives
        # computes interval by interval, in Python: 120 ms for a 201-sample command, 0.1 ms here)
        h = np.diff(command.t)[:, None]
        q0, q1, d0, d1 = command.q[:-1], command.q[1:], command.dq[:-1], command.dq[1:]
        a0, a1 = command.ddq[:-1], command.ddq[1:]
        control = np.stack([q0, q0 + h * d0 / 5, q0 + 2 * h * d0 / 5 + h * h * a0 / 20,
                            q1 - 2 * h * d1 / 5 + h * h * a1 / 20, q1 - h * d1 / 5, q1])   # (6, N - 1, 3)
        self._poly = BPoly(control, command.t)
        self.t0, self.t1 = float(command.t[0]), float(command.t[-1])

    @property
    def bernstein(self) -> tuple[np.ndarray, np.ndarray]:
        """(control points (6, N - 1, 3), knots (N,)): the pieces as Bernstein quintics (plant.compiled evaluates them)."""
        return self._poly.c, self._poly.x

    def evaluate_many(self, t: np.ndarray):
        """q, dq, ddq (N, 3) at the stamps t at once; at the command's own stamps, its own samples (the
        polynomial's second derivative there carries the cancellation of its control points: 1e-9 relative)."""
        tc = np.clip(t, self.t0, self.t1)
        inside = ((t >= self.t0) & (t <= self.t1))[:, None]
        q, dq, ddq = self._poly(tc), self._poly(tc, 1) * inside, self._poly(tc, 2) * inside
        knots = self.command.t
        k = np.minimum(np.searchsorted(knots, t), len(knots) - 1)
        at = knots[k] == t
        q[at], dq[at], ddq[at] = self.command.q[k[at]], self.command.dq[k[at]], self.command.ddq[k[at]]
        return q, dq, ddq

    def evaluate(self, t: float):
        tc = min(max(t, self.t0), self.t1)
        inside = self.t0 <= t <= self.t1
        q = self._poly(tc)
        dq = self._poly(tc, 1) if inside else np.zeros(3)
        ddq = self._poly(tc, 2) if inside else np.zeros(3)
        return q, dq, ddq
