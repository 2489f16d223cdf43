"""Synthetic measurements: the plant with a hidden effect, sampled and disturbed like a real robot.

``make_measurement(cfg)`` runs the plant of ``cfg`` (the robot *with* the effect the model
under test lacks) on a sampled command and returns what a recording would hold: per channel
its own (optionally jittered) stamps and noisy values, and the command. ``write_bag`` and
``write_csv`` store it in the two forms of shared/measurement-format.md, so the tests and the
benchmark read it back through ``load_measurement`` like any user's file.

Noise model (``Noise``; every draw from one ``numpy.random.default_rng(seed)``):

* motor angles: encoder quantisation, 2^-19 rev (1.2e-5 rad): a 19-bit single-turn absolute
  encoder, common on servo motors (the quantisation error is uniform, 3.5e-6 rad RMS);
* motor rates: white, 2e-3 rad/s RMS (a drive's filtered speed estimate);
* driving torques: white, 0.2 N m RMS (a drive's current-based torque estimate);
* end-effector position: white, 10 um RMS per axis (a laser tracker or optical tracker);
* end-effector velocity and acceleration (optional topics): white, 5e-4 m/s and 0.05 m/s^2 RMS
  per axis (the tracker's velocity estimate, an accelerometer).

Stamps: each topic at its own rate (default joints 1 kHz, tracker 250 Hz), optionally
jittered by a uniform fraction of the period (irregular sampling), from an absolute start
(``t0_abs_s``) as a real recording has.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np

from delta_twin.core.contract import ANGLE_CHANNELS, PAPER_CHANNELS, VECTOR_CHANNELS
from delta_twin.core.trajectory import JointCommand, QuinticTrajectory
from delta_twin.plant.loop import Plant

_NS = 1_000_000_000


@dataclass(frozen=True)
class Noise:
    """Measurement noise and quantisation (see the module docstring for the choices)."""

    encoder_rev_bits: int | None = 19
    rate_rad_s: float = 2e-3
    torque_N_m: float = 0.2
    tracker_m: float = 10e-6
    velocity_m_s: float = 5e-4
    acceleration_m_s2: float = 0.05

    @property
    def encoder_step_rad(self) -> float:
        return 0.0 if self.encoder_rev_bits is None else 2 * math.pi / 2**self.encoder_rev_bits

    def std(self) -> dict:
        """The noise standard deviation each compared channel gets (vectors: per axis)."""
        q = self.encoder_step_rad / math.sqrt(12.0)
        return {"q_a": q, "q_b": q, "q_c": q, "r_P": self.tracker_m, "v_P": self.velocity_m_s,
                "a_P": self.acceleration_m_s2, "TA": self.torque_N_m, "TB": self.torque_N_m, "TC": self.torque_N_m}


NO_NOISE = Noise(encoder_rev_bits=None, rate_rad_s=0.0, torque_N_m=0.0, tracker_m=0.0, velocity_m_s=0.0,
                 acceleration_m_s2=0.0)


@dataclass
class SyntheticMeasurement:
    """What make_measurement gives: stamps [s] from the command start, per topic, and the values."""

    command: JointCommand
    t_joints: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    ee: dict = field(default_factory=dict)       # "r_P" / "v_P" / "a_P" -> (t, (N, 3))
    t0_abs_s: float = 0.0
    noise: Noise = Noise()
    truth: dict = field(default_factory=dict)    # the noise-free values at the same stamps
    info: dict = field(default_factory=dict)


def stamps(rate_hz: float, t_end: float, jitter: float, rng) -> np.ndarray:
    """Samples at rate_hz over [0, t_end], each moved by up to +-jitter periods (kept in order)."""
    n = int(math.floor(t_end * rate_hz + 1e-9)) + 1
    t = np.arange(n) / rate_hz
    if jitter > 0:
        t = t + rng.uniform(-jitter, jitter, n) / rate_hz
        t[0] = 0.0
        t = np.clip(np.sort(t), 0.0, t_end)
        t = np.unique(np.round(t, 9))
    return t


def quintic_command(cfg: Mapping, rate_hz: float = 1000.0, rest_after_s: float = 0.02) -> JointCommand:
    """The config's quintic rest-to-rest motion sampled at rate_hz, held rest_after_s at the end."""
    traj = QuinticTrajectory.from_config(cfg)
    return traj.sample(rate_hz, traj.duration_s + rest_after_s)


def make_measurement(cfg: Mapping, *, command: JointCommand | None = None, joint_rate_hz: float = 1000.0,
                     tracker_rate_hz: float | None = 250.0, velocity: bool = True, acceleration: bool = True,
                     jitter: float = 0.0, noise: Noise = Noise(), seed: int = 0, t0_abs_s: float = 1.7e9,
                     progress=None) -> SyntheticMeasurement:
    """Run the plant of cfg (with its hidden effects) and sample it as a recording would.

    Effects on the measurement (``Effect.acts_on_measurement``: an encoder offset) change what is
    recorded exactly as the twin's ``compare.evaluate_model`` applies them to the model: each
    channel's ``measured`` values, before the sensor's noise and quantisation; ``truth`` keeps
    the plant's true values.

    tracker_rate_hz None: no end-effector topics; velocity / acceleration: whether the tracker
    also gives /delta/ee_velocity and /delta/ee_acceleration (at the tracker's stamps).
    """
    rng = np.random.default_rng(seed)
    command = quintic_command(cfg) if command is None else command
    t_end = float(command.t[-1])
    t_j = stamps(joint_rate_hz, t_end, jitter, rng) + float(command.t[0])
    t_e = stamps(tracker_rate_hz, t_end, jitter, rng) + float(command.t[0]) if tracker_rate_hz else np.zeros(0)
    t_all = np.unique(np.concatenate([t_j, t_e]))
    plant = Plant.from_config(cfg)
    result = plant.run(command, t_out=t_all, progress=progress)
    ij = np.searchsorted(t_all, t_j)
    ie = np.searchsorted(t_all, t_e)
    sensing = [e for e in plant.effects if e.acts_on_measurement]

    def sensed(channel: str, values: np.ndarray) -> np.ndarray:
        """What the sensor reads before its noise: the effects on the measurement applied (an encoder offset)."""
        for e in sensing:
            values = np.asarray(e.measured(channel, values))
        return values

    angles = ANGLE_CHANNELS                                                  # q_a, q_b, q_c
    torques = tuple(c for c in PAPER_CHANNELS if c not in VECTOR_CHANNELS)   # TA, TB, TC
    step = noise.encoder_step_rad
    q_true = result.q[ij]
    q_read = np.column_stack([sensed(ch, q_true[:, k]) for k, ch in enumerate(angles)])
    q = np.round(q_read / step) * step if step > 0 else q_read.copy()
    dq = result.dq[ij] + rng.normal(0.0, noise.rate_rad_s, q.shape) if noise.rate_rad_s else result.dq[ij].copy()
    tau_read = np.column_stack([sensed(ch, result.tau[ij][:, k]) for k, ch in enumerate(torques)])
    tau = tau_read + rng.normal(0.0, noise.torque_N_m, q.shape) if noise.torque_N_m else tau_read.copy()
    truth = {"q": q_true, "dq": result.dq[ij], "tau": result.tau[ij]}
    ee = {}
    if tracker_rate_hz:
        for name, arr, sigma, on in (("r_P", result.p, noise.tracker_m, True),
                                     ("v_P", result.v, noise.velocity_m_s, velocity),
                                     ("a_P", result.a, noise.acceleration_m_s2, acceleration)):
            if on:
                clean = arr[ie]
                read = sensed(name, clean)
                ee[name] = (t_e, read + rng.normal(0.0, sigma, clean.shape) if sigma else read.copy())
                truth[name] = clean
    info = {"effects": result.info.get("effects", {}), "wall_time_s": result.info.get("wall_time_s"),
            "seed": seed, "jitter": jitter}
    return SyntheticMeasurement(command, t_j, q, dq, tau, ee, t0_abs_s, noise, truth, info)


def drop(m: SyntheticMeasurement, *channels: str) -> SyntheticMeasurement:
    """A copy without some channels: q, dq, tau (whole joint fields) or r_P, v_P, a_P."""
    out = copy.copy(m)
    out.ee = {k: v for k, v in m.ee.items() if k not in channels}
    for name in ("q", "dq", "tau"):
        if name in channels:
            setattr(out, name, None)
    return out


# -- writers ------------------------------------------------------------------------------------
def write_bag(path, m: SyntheticMeasurement, *, with_reference: bool = True, overwrite: bool = False) -> Path:
    """The measurement as a rosbag2 bag (MCAP) in the contract's topics; stamps absolute from t0_abs_s."""
    from delta_twin.core.contract import (AXES, EE_ACCELERATION, EE_POSITION, EE_VELOCITY, FRAME, JOINT_REFERENCE,
                                          JOINT_STATES, MOTOR_NAMES)
    from delta_twin.io.bag import BagWriter, ros_time
    from delta_twin.io.records import TOPICS

    t0 = int(round(m.t0_abs_s * _NS))

    def ns(t):
        return t0 + int(round(float(t) * _NS))
    topics = {"r_P": EE_POSITION, "v_P": EE_VELOCITY, "a_P": EE_ACCELERATION}
    with BagWriter(path, overwrite=overwrite) as bag:
        bag.add_topic(JOINT_STATES, *TOPICS[JOINT_STATES])
        for name in m.ee:
            bag.add_topic(topics[name], *TOPICS[topics[name]])
        if with_reference:
            c = m.command
            bag.add_topic(JOINT_REFERENCE, *TOPICS[JOINT_REFERENCE])
            bag.write(JOINT_REFERENCE, ns(c.t[0]), {
                "header": {"stamp": ros_time(ns(c.t[0])), "frame_id": ""},
                "joint_names": list(MOTOR_NAMES),
                "points": [{"positions": q, "velocities": dq, "accelerations": ddq,
                            "time_from_start": ros_time(int(round((t - c.t[0]) * _NS)))}
                           for q, dq, ddq, t in zip(c.q, c.dq, c.ddq, c.t)]})
        events = [(ns(t), 0, i, None) for i, t in enumerate(m.t_joints)]
        for k, (name, (t, _v)) in enumerate(m.ee.items()):
            events += [(ns(ti), k + 1, i, name) for i, ti in enumerate(t)]
        for t_ns, _order, i, name in sorted(events):
            stamp = ros_time(t_ns)
            if name is None:
                bag.write(JOINT_STATES, t_ns, {
                    "header": {"stamp": stamp, "frame_id": ""}, "name": list(MOTOR_NAMES),
                    "position": [] if m.q is None else m.q[i],
                    "velocity": [] if m.dq is None else m.dq[i],
                    "effort": [] if m.tau is None else m.tau[i]})
            else:
                v = m.ee[name][1][i]
                key = "point" if name == "r_P" else "vector"
                bag.write(topics[name], t_ns, {"header": {"stamp": stamp, "frame_id": FRAME},
                                               key: {axis: float(x) for axis, x in zip(AXES, v)}})
    return Path(path)


def write_csv(path, m: SyntheticMeasurement, *, t0_abs_s: float | None = None) -> Path:
    """The measurement as the contract's CSV: one row per distinct stamp, empty cells where not measured.

    The CSV form has no command: the twin takes it from the motor angles. Stamps are
    t0_abs_s (default: the measurement's) + t, written with 17 significant digits.
    """
    from delta_twin.io.files import write_text

    t0 = m.t0_abs_s if t0_abs_s is None else float(t0_abs_s)
    columns = ["t"]
    if m.q is not None:
        columns += ["q_a", "q_b", "q_c"]
    if m.dq is not None:
        columns += ["dq_a", "dq_b", "dq_c"]
    if m.tau is not None:
        columns += ["tau_a", "tau_b", "tau_c"]
    if "r_P" in m.ee:
        columns += ["x", "y", "z"]
    t_all = np.unique(np.concatenate([m.t_joints] + ([m.ee["r_P"][0]] if "r_P" in m.ee else [])))
    rows = {t: [""] * (len(columns) - 1) for t in t_all}
    for arr, names in ((m.q, ("q_a", "q_b", "q_c")), (m.dq, ("dq_a", "dq_b", "dq_c")),
                       (m.tau, ("tau_a", "tau_b", "tau_c"))):
        if arr is None:
            continue
        cols = [columns.index(n) - 1 for n in names]
        for t, row in zip(m.t_joints, arr):
            for c, v in zip(cols, row):
                rows[t][c] = repr(float(v))
    if "r_P" in m.ee:
        cols = [columns.index(n) - 1 for n in "xyz"]
        for t, row in zip(*m.ee["r_P"]):
            for c, v in zip(cols, row):
                rows[t][c] = repr(float(v))
    lines = [",".join(columns)] + [",".join([repr(t0 + float(t))] + rows[t]) for t in t_all]
    return write_text(path, "\n".join(lines) + "\n")


def config_with(base_overlays=(), effects: Mapping | None = None, simulation: Mapping | None = None):
    """A Config: built-in robot, overlay files, then effects switched on / simulation settings given as dicts."""
    from delta_twin.io.config import load_config

    cfg = load_config(list(base_overlays))
    if effects:
        cfg = cfg.with_effects(effects)
    if simulation:
        cfg = cfg.with_simulation(**simulation)
    return cfg


def benchmark_measurement(folder) -> Path:
    """The benchmark's measurement: the paper's S1 (spherical-joint friction) hidden, as a bag in folder."""
    cfg = config_with(effects={"friction": {}})
    return write_bag(Path(folder) / "benchmark_S1_friction", make_measurement(cfg, seed=2024), overwrite=True)
