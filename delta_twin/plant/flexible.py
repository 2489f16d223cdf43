"""Fast plant for elastic rods (S2, S4): the rods' bending linearised about the rigid robot's motion.

Assumption (``ASSUMPTION``, also in every result's ``info["assumption"]``)
--------------------------------------------------------------------------
The rods' elastic deflection is small (bending angles of about 5e-3 rad, mid-span deflections of a
few millimetres on the paper's motion) and their modes (pinned-pinned bending pairs from 33 Hz up
with the built-in rods) are stiff compared with the changes of the rigid motion, so the motion is
the rigid robot's motion plus a small elastic correction:

* the rigid motion is fixed by the prescribed motors alone (kinematic analysis): with straight
  rods (bending coordinates b = 0) the motor angles fix every body; its velocities and
  accelerations follow from the loop-closure Jacobians, its joint loads from Pinocchio's RNEA;
* the bending coordinates b (8 per rod: 4 two-axis bending joints) obey the linear
  time-varying system   M_r(t) b'' + C_r(t) b' + K_r(t) b = F(t),   the full model's equations
  (``delta_twin.plant.loop.Plant``: Pinocchio tree, loops closed at the platform-side balls)
  linearised about the rigid motion and projected on the loop-consistent bending directions
  q = q_rigid + T(t) b. M_r = T^T M T; C_r and K_r hold the structural damping and stiffness
  (``RodFlexibility``) plus every first-order term of the moving robot (Coriolis and gyroscopic
  terms, centrifugal stiffening, the geometric stiffness of the rigid loop forces), from finite
  differences of Pinocchio's RNEA (its analytical RNEA derivatives disagree with finite
  differences for the universal and Z-Y-X joints of this model in pin 4.1: a test keeps watch);
  F = -T^T RNEA(rigid motion): the rigid motion's inertial and gravity loads on the rods. To
  first order the bending moves neither the platform nor another rod (a rod's chord keeps its
  length), so the system splits into 6 systems of 8 coordinates (checked at every node);
* second order where it is the first visible effect: (1) a bent rod's chord is shorter by
  dL = -1/2 b^T Q b (13 um on the paper's motion), which moves the platform and P (r_P is asked
  within 1 um) and changes the platform's and rods' inertial loads on the motors; (2) the elastic
  part of the loop forces acting on the bent rods (geometric stiffness of dlambda(t), bilinear in
  the bending: one more pass with it as forcing; without it the 33 Hz vibration drifts in phase
  and r_P is off by 1.1 um instead of 0.3 um), from the balls' Jacobian derivatives in closed form
  (``_point_jacobian_derivatives``: a revolute axis turns what lies beyond it);
* outputs: torques, joint forces, P, v_P, a_P, energy are the rigid values plus these corrections,
  evaluated vectorised at the output stamps.

Where it holds: small deflection (checked: ``MAX_BENDING_RAD``) and the structure above (the
bending leaves the platform still to first order, the rods' systems uncoupled). Where a check
fails, ``run`` warns and, by default, falls back to the full model (``Plant``).

Accuracy against Plant (tests/integration/test_flexible_fast.py; paper motion, 10 kHz): S2 torque
maxima within 0.15 %, r_P within 0.31 um, v_P and a_P maxima within 0.003 %; S4 within 0.16 %,
0.29 um, 0.004 %; joint forces within 0.4 % of their peak.

Numerics
--------
The rigid motion and its loads are built at nodes every ``NODE_SPACING_S`` (10 ms), the
finite-difference linearisation at every ``LINEARISE_EVERY``-th node; the rigid loads are split
at each node into their parts in d2q/dt2, in (dq/dt)(dq/dt) and gravity, so that the command's
own rates and accelerations enter at every stamp (any smooth command, not only the quintic).
The elastic matrices are frozen at each node interval's midpoint and the system is stepped
exactly for a forcing linear over each step (matrix exponential and phi-functions: Taylor series
with scaling and squaring), steps of at most ``STEP_S`` and ``simulation.max_step_s``; outputs
between steps come from the quintic through b, b', b''.

Friction (S4): the ball-joint friction of ``effects/friction.py`` (its law, its parameters) is
evaluated at every stamp on the linearised motion: the joints' relative angular velocities
include the rods' elastic end rotations, and the joint forces are the rigid ones plus the
elastic correction plus friction's own feedback (Plant's three solves: the loop gain is about
1e-3). Friction's torques enter the motor torques and the joint forces; their effect on the
bending (a torque of ~0.05 N m against a bending stiffness of ~6e3 N m/rad) is left out.

The plant (``plant.loop.Plant``) takes this path for ``simulation.analysis: linearised``, and for
``auto`` where ``flexible_path_applies`` (flexibility on, no clearance, otherwise only friction,
payload_mass, encoder_offset, encoder_gain); where the assumption fails in a run, it warns and runs its dynamic
analysis instead (``fallback``).

Rods that stretch (``axial_compliance_scale`` c_a > 0; 0, axially rigid, is the default) move the
platform, and with it the other rods, to first order, which the six uncoupled systems above leave out.
Their axial modes (the stated steel rods: 2.3 kHz free-free, 70 times the robot's lowest elastic
mode) are condensed out instead (``AXIAL_ASSUMPTION``): each rod's chord is longer by its tension over
E A / (c_a L), put onto the platform, P and the motors' inertial loads as the chord shortening is
(rates by differences on the output stamps). What that leaves out, the stretch's coupling into the
bending (the rods' ringing shifts by < 1 %, and its phase drifts over a motion), is measured against
the dynamic analysis (prismatic axial coordinates, integrated) in tests/integration/test_independent_engine_beams.py:
S2 at c_a = 1, P within 2-10 um of the stretch's 56-119 um, torques 12-27 N m off (the stretch itself
changes them by 12-25 N m): a fast model for a fit, not a reference. So ``auto`` runs such rods in the
dynamic analysis; this path runs them where ``analysis: linearised`` asks (diagnose's second try of
flexibility: effects/flexibility.py ``fit_try_stated``).
"""
from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import pinocchio as pin
from scipy.interpolate import CubicSpline

from delta_twin.core.drawing import marker_indices
from delta_twin.core.errors import KinematicsError, SimulationError
from delta_twin.core.kinematics import PARALLEL_MARGIN, SERIAL_MARGIN, Z
from delta_twin.core.results import PlantResult
from delta_twin.core.robot import RobotParams
from delta_twin.core.settings import Config, SimulationSettings
from delta_twin.core.trajectory import JointCommand, QuinticTrajectory, SampledCommand
from delta_twin.effects import build_effects
from delta_twin.effects.base import Effect, ModelSpec
from delta_twin.effects.flexibility import AXIAL_RIGID_BELOW
from delta_twin.plant.model import DeltaModel

LWA = pin.LOCAL_WORLD_ALIGNED
#: CHOSEN: spacing of the nodes where the linear system is built [s]: the paper's 0.2 s motion
#: changes its configuration on tens of milliseconds; halving it to 5 ms moves r_P by < 0.1 um and the
#: torques by < 0.05 % of their peaks (tests/integration/test_flexible_fast.py checks the refinement)
NODE_SPACING_S = 1e-2
#: CHOSEN: largest |bending angle| [rad] for which the linearisation is trusted: the neglected
#: terms are O(angle^2) against the O(angle) kept, so 0.02 rad keeps them below 2 % of the
#: elastic correction (on the paper's motion the rods bend by about 3e-3 rad: 0.3 %)
MAX_BENDING_RAD = 0.02
#: CHOSEN: the bending must leave the platform still to first order; a larger platform row of
#: T (m per rad) means the structure assumed is not the model's
MAX_PLATFORM_COUPLING = 1e-9
#: CHOSEN: Taylor series bound ||A h||_1 for the exact step (error < 0.5^15 / 15! ~ 2e-17)
TAYLOR_NORM = 0.5
TAYLOR_TERMS = 16
#: CHOSEN: finite-difference step of the RNEA's configuration derivative [rad or m]: truncation
#: ~1e-6 relative, round-off ~1e-13 / 1e-6 of the loads
FD_STEP_RAD = 1e-6
#: CHOSEN: step of the velocity derivative [rad/s or m/s]: the RNEA is quadratic in v, so the forward
#: difference errs by FD_STEP_V x (a centrifugal term of order 1) against damping terms of order 1-10
FD_STEP_V = 1e-5
#: CHOSEN: passes for the elastic loop forces' geometric stiffness (bilinear in the bending): one pass
#: changes b by ~0.5 %, a second by < 1e-4 of that (tests/integration/test_flexible_fast.py)
SECOND_ORDER_PASSES = 1
#: CHOSEN: longest integration step [s] (also bounded by simulation.max_step_s): the step is exact for a
#: forcing linear over it; outputs between steps come from the quintic through b, b', b''.
#: 0.5 ms keeps r_P within 0.05 um and the torques within 0.02 % of their peaks of the 0.1 ms steps
STEP_S = 5e-4
#: friction from the frictionless joint forces, then once more from the forces with friction: the same
#: three solves as Plant (its loop gain is about 1e-3)
FRICTION_PASSES = 2
#: CHOSEN: the finite-difference linearisation at every 2nd node (20 ms), linear in between; the rigid
#: loads stay at every node (they carry the motion). Every node instead moves r_P by < 0.05 um
LINEARISE_EVERY = 2
#: CHOSEN: ``stream``'s chunks, in node intervals (10 ms each): one of 20 ms, then 40 ms each. A chunk
#: costs a fixed part plus a part per node built: on 2026-12-14's machine ~8 ms plus ~1.5 ms a node (S2 at
#: 1 kHz), on 2026-12-20's (about 2x slower) a 20 ms chunk took 21-27 ms, a 40 ms one ~26 ms: there 20 ms
#: chunks fall behind 1x and 40 ms ones keep ahead. Worst lag of a chunk's first sample behind its time
#: at 1x, in-process, 5 runs on the slower machine: 30-37 ms with (2, 4) then 4; 25-104 ms with four of
#: 20 ms first (the earlier choice); 33-80 ms with (1, 3). The nodes' splines see 2 nodes beyond each end
#: (a spline's end effect decays by ~4x per node: the chunked run agrees with the whole run to ~0.2 % of
#: the rods' torque deviation, tests/integration/test_flexible_fast.py)
STREAM_FIRST_CHUNKS = (2, 4)
STREAM_CHUNK_NODES = 4
STREAM_MARGIN_NODES = 2
#: effects this path models (anything else: use Plant)
SUPPORTED_EFFECTS = ("flexibility", "friction", "payload_mass", "encoder_offset", "encoder_gain")

ASSUMPTION = (
    "linearised elastic rods: the rigid robot's motion (fixed by the motors) plus a small elastic "
    "correction; bending coordinates obey the full model linearised about the rigid motion (Pinocchio "
    "RNEA derivatives: mass, damping, stiffness incl. centrifugal and geometric stiffness), first order in "
    "the bending, plus the chord shortening (second order) for the platform and P; valid while the rods "
    f"bend by less than {MAX_BENDING_RAD} rad and their modes stay above the motion's content; "
    "friction (S4) evaluated on that motion, its effect on the bending left out")
#: what a run whose rods stretch (flexibility.axial_compliance_scale > 0) adds to ASSUMPTION
AXIAL_ASSUMPTION = (
    "; the rods' stretching quasi-static: their axial modes (above 1 kHz) condensed out, each rod's chord "
    "longer by its tension / (E A / (c_a L)), which moves the platform and P and loads the motors as the "
    "chord shortening does; its coupling into the bending (a shift of the rods' ringing by < 1 %) left out")
#: CHOSEN: the quasi-static stretch holds while the rods' first free-free axial mode is at least this many
#: times the lowest elastic frequency of the robot (the stated steel rods: 2.3 kHz against 33 Hz, 70 times;
#: a response at 1/10 of a mode is amplified by 1 %)
MIN_AXIAL_FREQUENCY_RATIO = 10.0


def stretching_rods(effects) -> bool:
    """Whether the flexibility among effects has rods that stretch (axial_compliance_scale at or above
    AXIAL_RIGID_BELOW): the linearised path then condenses the stretch (AXIAL_ASSUMPTION), so ``auto``
    runs the dynamic analysis and the linearised path runs where asked (``analysis: linearised``)."""
    flex = next((e for e in effects if e.name == "flexibility"), None)
    return flex is not None and float(flex.params.get("axial_compliance_scale", 0.0)) >= AXIAL_RIGID_BELOW


def flexible_path_applies(cfg_or_effects) -> tuple[bool, str]:
    """(True, "") where ``FlexiblePlant`` models the config's effects, else (False, why)."""
    effects = cfg_or_effects
    if isinstance(cfg_or_effects, Config):
        effects = build_effects(cfg_or_effects)
    names = [e.name for e in effects]
    if "flexibility" not in names:
        return False, "no flexibility effect: the rods are rigid (use the rigid/kinematic path)"
    other = [n for n in names if n not in SUPPORTED_EFFECTS]
    if other:
        return False, f"effects {', '.join(other)} are not modelled by the linearised flexible path"
    return True, ""


def _quintic_like(command):
    """A vectorised evaluate(t_array) -> (q, dq, ddq) for the command."""
    if isinstance(command, JointCommand):
        sampled = SampledCommand(command)
        return sampled.evaluate_many, sampled.t0, sampled.t1
    if isinstance(command, QuinticTrajectory):
        return command.evaluate, 0.0, command.duration_s
    # any object with evaluate(t) -> (q, dq, ddq) for a scalar t
    t0 = float(getattr(command, "t0", 0.0))
    t1 = float(getattr(command, "t1", getattr(command, "duration_s", 0.0)))

    def evaluate(t):
        rows = [command.evaluate(float(ti)) for ti in np.asarray(t, dtype=float)]
        return tuple(np.array([r[i] for r in rows]) for i in range(3))

    return evaluate, t0, t1


@dataclass
class _Prepared:
    """One run's command, stamps, node grid and step, and its node rows as they are built."""
    evaluate: Callable
    t_start: float
    t_end: float
    t_out: np.ndarray
    t0: float
    nodes: np.ndarray
    kin: "_Kinematics"
    qn: np.ndarray
    dqn: np.ndarray
    ddqn: np.ndarray
    Pn: np.ndarray
    h: float
    rows: dict = field(default_factory=dict)        # node index -> row
    ready: set = field(default_factory=set)         # rows with their linearisation and geometric stiffness


def _row_of_result(result: PlantResult, k: int) -> dict:
    """Sample k of a PlantResult as a stream row."""
    row = {"tau": result.tau[k], "p": result.p[k], "v": result.v[k], "a": result.a[k], "q": result.q[k],
           "dq": result.dq[k], "ddq": result.ddq[k], "energy": float(result.info["energy_J"][k]),
           "joint_forces": result.info["joint_forces_N"][k],
           "closure_error": result.info.get("max_closure_error_m", 0.0)}
    for key in ("balls", "sockets", "rod_nodes"):
        if f"{key}_m" in result.info:
            row[key] = result.info[f"{key}_m"][k]
    return row


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _phi_functions(A: np.ndarray, h: float):
    """exp(A h), h phi1(A h), h phi2(A h) for a stack of matrices (..., n, n).

    Taylor series on h / 2^s with ||A h / 2^s||_1 <= TAYLOR_NORM, then s doublings:
    E(2h) = E^2, P1(2h) = (E + I) P1, P2(2h) = (E P2 + P2 + P1) / 2, where
    P1(h) = int_0^h exp(A (h - s)) ds and P2(h) = int_0^h exp(A (h - s)) s / h ds.
    """
    norm = float(np.max(np.abs(A).sum(axis=-2))) * h
    squarings = max(0, int(math.ceil(math.log2(norm / TAYLOR_NORM)))) if norm > 0 else 0
    hs = h / 2**squarings
    Z_ = A * hs
    n = A.shape[-1]
    eye = np.broadcast_to(np.eye(n), A.shape)
    E = eye.copy()
    P1 = eye.copy()
    P2 = eye / 2.0
    term = eye.copy()
    for k in range(1, TAYLOR_TERMS):
        term = term @ Z_
        E = E + term / math.factorial(k)
        P1 = P1 + term / math.factorial(k + 1)
        P2 = P2 + term / math.factorial(k + 2)
    P1, P2 = hs * P1, hs * P2
    for _ in range(squarings):
        P2 = 0.5 * (E @ P2 + P2 + P1)
        P1 = E @ P1 + P1
        E = E @ E
    return E, P1, P2


def _runs(k: np.ndarray):
    """(start, stop) of each run of equal values in k (sorted: one interval's points, or steps, each run)."""
    cuts = np.concatenate([[0], np.flatnonzero(np.diff(k)) + 1, [len(k)]])
    return zip(cuts[:-1], cuts[1:])


def _interval_basis(x: np.ndarray, t: np.ndarray, nu: int = 0):
    """(interval of each t among the knots x, the cubic's basis (len(t), 4), highest power first, for derivative
    nu at t): a spline's value is basis[i] @ c[:, k[i], :]."""
    k = np.clip(np.searchsorted(x, t, side="right") - 1, 0, len(x) - 2)
    ds = (t - x[k])[:, None]
    if nu == 0:
        basis = np.hstack([ds**3, ds**2, ds, np.ones_like(ds)])
    elif nu == 1:
        basis = np.hstack([3 * ds**2, 2 * ds, np.ones_like(ds), np.zeros_like(ds)])
    else:
        basis = np.hstack([6 * ds, 2 * np.ones_like(ds), np.zeros_like(ds), np.zeros_like(ds)])
    return k, basis


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis, broadcast (np.cross takes ~5x longer on these small broadcast stacks)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _point_jacobian_derivatives(J_lin: np.ndarray, J_ang: np.ndarray, chain: np.ndarray, coords: np.ndarray
                                ) -> np.ndarray:
    """dJ/dq_c of points' world-aligned linear Jacobians, (points, 3, nv, len(c)) for the coordinates c of each
    point's own chain (coords (points, nc)); J_lin, J_ang (points, 3, nv): Pinocchio's LOCAL_WORLD_ALIGNED frame
    Jacobian rows; chain (points, n): the columns each point's Jacobian has (its chain's coordinates, in order,
    coords among them). On a chain of one-axis joints numbered along it (Pinocchio's depth-first order; a universal
    or Z-Y-X joint is its axes in series), a revolute axis w turns what lies beyond it, so column j's derivative
    along c is w_min(j,c) x J_lin[:, max(j,c)] (a prismatic joint, w = 0, turns nothing). Exact; it replaces 20
    finite-difference Jacobians a node (checked against central differences: tests/integration/test_flexible_fast.py)."""
    pts = np.arange(len(chain))[:, None]
    Jl = np.swapaxes(J_lin, 1, 2)[pts, chain]                              # (points, n, 3)
    Jw = np.swapaxes(J_ang, 1, 2)[pts, chain]
    Jl_c, Jw_c = np.swapaxes(J_lin, 1, 2)[pts, coords], np.swapaxes(J_ang, 1, 2)[pts, coords]   # (points, nc, 3)
    before = chain[:, None, :] < coords[:, :, None]                        # column j before coordinate c
    d = np.where(before[..., None], _cross(Jw[:, None], Jl_c[:, :, None]), _cross(Jw_c[:, :, None], Jl[:, None]))
    out = np.zeros((len(chain), 3, J_lin.shape[2], coords.shape[1]))
    out[pts, :, chain] = np.transpose(d, (0, 2, 3, 1))                     # (points, n) by (3, nc)
    return out


def _step_exactly(E: np.ndarray, k_step: np.ndarray, c: np.ndarray, X: np.ndarray) -> None:
    """X[s + 1] = E[k_step[s]] X[s] + c[s] for every step s, in place from X[0] (E: (intervals, rods, n, n),
    c: (steps, rods, n)); one interval's matrices taken once for all its steps."""
    x = X[0][..., None]
    cs = c[..., None]
    for a, b in _runs(k_step):
        Ek = E[k_step[a]]
        for s in range(a, b):
            x = np.matmul(Ek, x)
            x += cs[s]
            X[s + 1] = x[..., 0]


def _rowwise(M, x):            # M (r, i, j), x (n, r, j) -> (n, r, i): one (n, j) by (j, i) product per r
    return np.matmul(x.transpose(1, 0, 2), M.transpose(0, 2, 1)).transpose(1, 0, 2)


def _rowwise_by_axis(M, x):    # M (r, x, i, j), x (n, r, j) -> (n, r, x, i), as _rowwise over (x, i) at once
    r, nx, ni, nj = M.shape
    return _rowwise(M.reshape(r, nx * ni, nj), x).reshape(len(x), r, nx, ni)


#: the products this module takes, as matmul, one matrix product per rod: 4-8x faster than einsum on these
#: small shapes (a (6, 16, 16) stack by (100, 6, 16): 16 against 48 us by broadcasting, ~120 by einsum), the
#: einsum spec kept as the name of what each computes
_CONTRACTIONS = {
    "rij,nrj->nri": _rowwise,
    "jxi,nji->njx": _rowwise,
    "rxij,nrj->nrxi": _rowwise_by_axis,
    "rxoi,nri->nrxo": _rowwise_by_axis,
    "de,ne->nd": lambda M, x: x @ M.T,
    "oi,ni->no": lambda M, x: x @ M.T,
    "jxd,njx->nd": lambda M, x: x.reshape(len(x), -1) @ M.reshape(-1, M.shape[-1]),
}


def _contract(spec: str, M: np.ndarray, x: np.ndarray) -> np.ndarray:
    """np.einsum(spec, M, x), through matmul where _CONTRACTIONS has the spec."""
    form = _CONTRACTIONS.get(spec)
    return form(M, x) if form is not None else np.einsum(spec, M, x)


def _lin_apply(Mn: np.ndarray, spec: str, k: np.ndarray, s: np.ndarray, x: np.ndarray) -> np.ndarray:
    """einsum(spec, M(t), x) with M linear between nodes: (1 - s) f(M[k]) + s f(M[k + 1]) (``_const_apply`` at
    both ends of each point's interval: no gathered copies of M)."""
    y0 = _const_apply(Mn, spec, k, x)
    y1 = _const_apply(Mn, spec, k + 1, x)
    return y0 + s.reshape((len(k),) + (1,) * (y0.ndim - 1)) * (y1 - y0)


def _spline_at(spline, t: np.ndarray, nu: int = 0) -> np.ndarray:
    """A spline (a scipy CubicSpline or _NodeSpline: axis 0, 2-D values) and its derivative nu at sorted t, one interval at a time
    (a (points x 4) by (4 x values) product per interval: scipy's pointwise evaluation is ~10x slower here)."""
    c = spline.c                                            # (4, intervals, values), highest power first
    k, basis = _interval_basis(spline.x, t, nu)
    out = np.empty((len(t), c.shape[2]))
    for a, b in _runs(k):
        out[a:b] = basis[a:b] @ c[:, k[a], :]
    return out


def _weighted_spline_at(spline, t: np.ndarray, w: np.ndarray) -> np.ndarray:
    """sum_c w[:, c] y_c(t) (len(t), m) for a spline of values y (nodes, parts c, m) flattened to (nodes, c m), at
    sorted t, with weights w (len(t), parts): the weights enter the interval's product with the spline basis, so
    the parts are never evaluated one by one (10 parts by 180 values at 2001 stamps: a 29 MB array before)."""
    c = spline.c                                            # (4, intervals, parts m), highest power first
    n_parts = w.shape[1]
    m = c.shape[2] // n_parts
    k, basis = _interval_basis(spline.x, t)
    B = (basis[:, :, None] * w[:, None, :]).reshape(len(t), 4 * n_parts)
    out = np.empty((len(t), m))
    for a, b in _runs(k):
        out[a:b] = B[a:b] @ c[:, k[a], :].reshape(4 * n_parts, m)
    return out


class _NodeSpline:
    """``CubicSpline(nodes, y, axis=0)`` (scipy's, not-a-knot) as a linear map of the values y (n, ...).

    A cubic spline is linear in its values, so on evenly spaced nodes its coefficients are those of the
    identity's spline (built by scipy once per node count and spacing, cached) times y: one product instead
    of scipy's input checks and banded solve, ~0.2 ms each and nine splines a chunk (measured: half of a
    streamed chunk's fixed cost in splines and their checks). Equal to scipy's to rounding
    (tests/unit/test_flexible_numerics.py). Uneven nodes go to scipy as they are."""

    _basis: dict = {}

    def __init__(self, nodes, y):
        self.x = np.asarray(nodes, dtype=float)
        y = np.asarray(y, dtype=float)
        n = len(self.x)
        self.shape = y.shape[1:]
        flat = y.reshape(n, -1)
        spacing = np.diff(self.x)
        if n >= 4 and np.allclose(spacing, spacing[0], rtol=1e-9, atol=0.0):
            key = (n, float(f"{spacing[0]:.12e}"))
            basis = self._basis.get(key)
            if basis is None:
                basis = CubicSpline(self.x - self.x[0], np.eye(n), axis=0).c.reshape(-1, n)   # (4 (n-1), n)
                if len(self._basis) > 256:
                    self._basis.clear()
                self._basis[key] = basis
            self.c = (basis @ flat).reshape(4, n - 1, -1)
        else:
            self.c = CubicSpline(self.x, flat, axis=0).c

    def __call__(self, t, nu: int = 0) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        return _spline_at(self, t, nu).reshape((len(t),) + self.shape)


def _bundle(nodes, arrays: dict, t, derivatives=(0,)) -> list[dict]:
    """One cubic spline through many node arrays (n, ...) at once; [{name: value at t}] per derivative."""
    names = list(arrays)
    flat = [np.asarray(arrays[k]).reshape(len(nodes), -1) for k in names]
    sizes = np.cumsum([0] + [f.shape[1] for f in flat])
    spline = _NodeSpline(nodes, np.concatenate(flat, axis=1))
    out = []
    for nu in derivatives:
        y = _spline_at(spline, t, nu)
        out.append({k: y[:, sizes[i]:sizes[i + 1]].reshape((len(t),) + np.shape(arrays[k])[1:])
                    for i, k in enumerate(names)})
    return out


def _quintic_hermite(p0, v0, a0, p1, v1, a1, s, h):
    """Value, first and second time derivative of the quintic through (p, p', p'') at both ends of a step h."""
    s2, s3, s4, s5 = s * s, s**3, s**4, s**5
    H = (1 - 10 * s3 + 15 * s4 - 6 * s5, s - 6 * s3 + 8 * s4 - 3 * s5, 0.5 * s2 - 1.5 * s3 + 1.5 * s4 - 0.5 * s5,
         10 * s3 - 15 * s4 + 6 * s5, -4 * s3 + 7 * s4 - 3 * s5, 0.5 * s3 - s4 + 0.5 * s5)
    dH = (-30 * s2 + 60 * s3 - 30 * s4, 1 - 18 * s2 + 32 * s3 - 15 * s4, s - 4.5 * s2 + 6 * s3 - 2.5 * s4,
          30 * s2 - 60 * s3 + 30 * s4, -12 * s2 + 28 * s3 - 15 * s4, 1.5 * s2 - 4 * s3 + 2.5 * s4)
    ddH = (-60 * s + 180 * s2 - 120 * s3, -36 * s + 96 * s2 - 60 * s3, 1 - 9 * s + 18 * s2 - 10 * s3,
           60 * s - 180 * s2 + 120 * s3, -24 * s + 84 * s2 - 60 * s3, 3 * s - 12 * s2 + 10 * s3)
    # the three derivatives of every point as one batched product: (N, 3, 6) basis by (N, 6, values) ends
    basis = np.stack([np.stack(H, axis=1), np.stack(dH, axis=1) / h, np.stack(ddH, axis=1) / (h * h)], axis=1)
    ends = np.stack([p0, h * v0, h * h * a0, p1, h * v1, h * h * a1], axis=1).reshape(len(s), 6, -1)
    out = basis @ ends
    return tuple(out[:, i].reshape(p0.shape) for i in range(3))


def _const_apply(Mk: np.ndarray, spec: str, k: np.ndarray, x: np.ndarray) -> np.ndarray:
    """einsum(spec, M[k(n)], x[n]) for M constant on each interval (the frozen elastic matrices), one interval at
    a time (the points are sorted, so each interval's points are one slice)."""
    n = len(k)
    out = None
    for a, b in _runs(k):
        y = _contract(spec, Mk[k[a]], x[a:b])
        if out is None:
            out = np.empty((n,) + y.shape[1:])
        out[a:b] = y
    return out


class _Kinematics:
    """Vectorised closed-form kinematics of P (the formulas of core/kinematics.DeltaKinematics, over N samples)."""

    def __init__(self, kin):
        self.kin = kin
        self.u = kin.u
        self.l0, self.l1, self.L, self.tool = kin.l0, kin.l1, kin.L, kin.tool

    def centres(self, q):
        return ((self.l0 + self.l1 * np.cos(q))[..., None] * self.u
                - (self.l1 * np.sin(q))[..., None] * Z)

    def motion(self, q, dq, ddq):
        """P, v_P, a_P (N, 3) and the serial/parallel singularity measures (N, 3), (N,)."""
        c = self.centres(q)
        dc = (-self.l1 * np.sin(q))[..., None] * self.u - (self.l1 * np.cos(q))[..., None] * Z
        ddc = (-self.l1 * np.cos(q))[..., None] * self.u + (self.l1 * np.sin(q))[..., None] * Z
        e1 = c[:, 1] - c[:, 0]
        e2 = c[:, 2] - c[:, 0]
        n = np.cross(e1, e2)
        A = np.stack([e1, e2], axis=1)                                   # (N, 2, 3)
        b = 0.5 * np.stack([np.einsum("ij,ij->i", e1, c[:, 1] + c[:, 0]),
                            np.einsum("ij,ij->i", e2, c[:, 2] + c[:, 0])], axis=1)
        AAt = A @ np.swapaxes(A, 1, 2)
        x0 = np.einsum("nji,nj->ni", A, np.linalg.solve(AAt, b[..., None])[..., 0])
        d = n / np.linalg.norm(n, axis=1)[:, None]
        w = x0 - c[:, 0]
        bq = np.einsum("ij,ij->i", w, d)
        cq = np.einsum("ij,ij->i", w, w) - self.L**2
        disc = bq * bq - cq
        if np.any(disc < 0):
            raise KinematicsError("the command leaves the reachable workspace: no assembly "
                                  f"(first at sample {int(np.argmax(disc < 0))})")
        roots = np.stack([-bq + np.sqrt(disc), -bq - np.sqrt(disc)], axis=1)
        pts = x0[:, None, :] + roots[..., None] * d[:, None, :]
        pick = np.argmin(pts[..., 2], axis=1)
        centre = pts[np.arange(len(q)), pick]
        wv = centre[:, None, :] - c                                      # (N, 3 arms, 3)
        jq = np.einsum("nij,nij->ni", wv, dc)
        v = np.linalg.solve(wv, (jq * dq)[..., None])[..., 0]
        wdot = v[:, None, :] - dc * dq[..., None]
        rhs = jq * ddq + np.einsum("nij,nij->ni", wv, ddc) * dq**2 - np.einsum("nij,nij->ni", wdot, wdot)
        a = np.linalg.solve(wv, rhs[..., None])[..., 0]
        norms = np.linalg.norm(wv, axis=2)
        serial = jq / (norms * self.l1)
        parallel = np.abs(np.linalg.det(wv / norms[..., None]))
        return centre + self.tool, v, a, serial, parallel


class FlexiblePlant:
    """The plant with elastic rods, linearised about the rigid motion (see the module docstring).

    Same inputs as ``Plant`` (robot, effects, simulation, name) and the same ``run`` result
    (a PlantResult with t, q, dq, ddq, tau, p, v, a and info: energy_J, joint_forces_N, effects,
    n_steps, ..., plus ``assumption`` and ``flexible``: the checks of the assumption).
    ``fallback``: what runs the full model where the assumption fails (``Plant`` passes its dynamic
    analysis: ``run(command, t_out, progress) -> PlantResult``); None: warn and keep this result.
    """

    def __init__(self, robot: RobotParams, effects: Sequence[Effect] = (),
                 simulation: SimulationSettings | None = None, name: str = "S2",
                 node_spacing_s: float = NODE_SPACING_S, fallback: Callable | None = None):
        if simulation is None:
            raise SimulationError(f"{name}: the plant needs its simulation settings (output rate, max_step_s)")
        ok, why = flexible_path_applies(list(effects))
        if not ok:
            raise SimulationError(f"{name}: the linearised flexible path does not apply: {why}")
        self.robot, self.effects, self.simulation, self.name = robot, list(effects), simulation, name
        self.node_spacing_s = float(node_spacing_s)
        self.fallback = fallback
        spec = ModelSpec(robot)
        for effect in self.effects:
            effect.configure(spec)
        if spec.clearance:
            raise SimulationError(f"{name}: the linearised flexible path does not model clearance")
        # rods that stretch: their axial modes are condensed out (AXIAL_ASSUMPTION), so the model has no axial
        # coordinates; each rod's whole axial stiffness E A / (c_a L) [N/m] stretches its chord in _solve
        self.flex = next(e for e in self.effects if e.name == "flexibility")
        self.rod_axial_stiffness_N_m = self.flex.EA / robot.rod_length_m if spec.rod_axial else math.inf
        spec.rod_axial = False
        self.dm = DeltaModel(spec)
        for effect in self.effects:
            effect.bind(self.dm)
        self.friction = next((e for e in self.effects if e.name == "friction"), None)
        self._prepare_indices()

    @classmethod
    def from_config(cls, cfg: Config, **kwargs) -> "FlexiblePlant":
        return cls(cfg.robot, build_effects(cfg), cfg.simulation, cfg.scenario_name, **kwargs)

    # -- structure ----------------------------------------------------------------------------
    def _prepare_indices(self) -> None:
        dm, m = self.dm, self.dm.model
        self.model = m
        self.data = dm.data               # one Pinocchio data (creating one costs ~10 ms on this model)
        self.mv = dm.motor_v
        self.rods = dm.rods
        self.bv = np.concatenate([np.r_[sl.start:sl.stop] for rod in self.rods for sl in rod.bending_v])
        self.nb_rod = 2 * len(self.rods[0].bending_v)
        self.univ_joint = [rod.joint_ids[0] for rod in self.rods]
        self.univ_v = np.array([[m.joints[j].idx_v, m.joints[j].idx_v + 1] for j in self.univ_joint])
        jt = m.joints[dm.platform_joint - 1]
        jr = m.joints[dm.platform_joint]
        self.plat_q = np.r_[jt.idx_q:jt.idx_q + 3]
        self.plat_v = np.r_[jt.idx_v:jt.idx_v + 3, jr.idx_v:jr.idx_v + 3]
        self.p0 = m.jointPlacements[dm.platform_joint - 1].translation.copy()
        self.dv = np.concatenate([self.univ_v.ravel(), self.plat_v])        # dependent coordinates (18)
        rod_index = {(rod.arm, rod.rod): i for i, rod in enumerate(self.rods)}
        self.closure_rod = [rod_index[(c.arm, c.rod)] for c in dm.closures]
        assert self.closure_rod == list(range(len(self.rods))), "closures in rod order"
        self.closure_parent = [m.frames[c.ball_frame].parentJoint for c in dm.closures]
        self.closure_r = [m.frames[c.ball_frame].placement.translation.copy() for c in dm.closures]
        self.closure_rskew = [_skew(r) for r in self.closure_r]
        self.rod_mass = np.array([sum(m.inertias[j].mass for j in rod.joint_ids) for rod in self.rods])
        # spherical joints in dm.spherical order: crank side (end 1) -> crank force of its rod; platform side -> lambda
        self.sph_rod = np.array([rod_index[(s.arm, s.rod)] for s in dm.spherical])
        self.sph_end = np.array([s.end for s in dm.spherical])
        # chord shortening dL = -1/2 b^T Q b of one rod (the rods are alike): cumulative bending angles
        lengths = np.asarray(self.rods[0].element_lengths_m)
        Lr = lengths.sum()
        nj = len(lengths) - 1
        C = np.tril(np.ones((nj + 1, nj)), -1)      # element e turned by the joints before it
        Qp = C.T @ (np.diag(lengths) - np.outer(lengths, lengths) / Lr) @ C
        Q = np.zeros((2 * nj, 2 * nj))
        Q[0::2, 0::2] = Qp                              # rotations about local y (bending in x-z)
        Q[1::2, 1::2] = Qp                              # rotations about local z (bending in x-y)
        self.Q = Q
        k, dmp = self.flex.k, self.flex.d
        self.K_el = np.zeros(m.nv)
        self.K_el[self.bv] = k
        self.D_el = np.zeros(m.nv)
        self.D_el[self.bv] = dmp
        self._eye3 = np.eye(3)
        self._eye_b = np.eye(len(self.bv))
        self._zeros = np.zeros(m.nv)
        self._lower = np.tril_indices(m.nv, -1)
        self._diag = np.diag_indices(m.nv)
        e = np.eye(3)
        self._basis_v = [e[0], e[1], e[2], e[0] + e[1], e[0] + e[2], e[1] + e[2]]
        # finite differences of the RNEA (Pinocchio's RNEA derivatives disagree with finite differences for
        # universal and Z-Y-X spherical joints in pin 4.1: checked in tests/integration/test_flexible_fast.py)
        self.rod_coords = [np.concatenate([self.univ_v[i], self.bv[i * self.nb_rod:(i + 1) * self.nb_rod]])
                           for i in range(len(self.rods))]
        arm_motor = {k: self.mv[k] for k in range(3)}
        self.rod_rows = [np.concatenate([[arm_motor[rod.arm]], self.rod_coords[i]]) for i, rod in enumerate(self.rods)]
        self._rod_chain, self._rod_coords_arr = np.array(self.rod_rows), np.array(self.rod_coords)   # a ball's chain
        self.rod_coords_in_T = self.rod_coords        # rows of T that a rod's columns touch
        self.fd_groups = [[i for i, rod in enumerate(self.rods) if rod.rod == j] for j in sorted({r.rod for r in self.rods})]
        self._closure_frames = [(c.ball_frame, c.socket_frame) for c in dm.closures]
        self._accel_frames = [f for pair in self._closure_frames for f in pair]
        n_rod = len(self.rods)
        self._u_rows = np.arange(3 * n_rod)
        self._u_cols = np.repeat(np.arange(n_rod), 3)
        # the finite differences' perturbations: per group (its rods on different arms) and coordinate, the
        # coordinates moved at once; each rod's column of KqR/DvR takes its rows (rod_rows) of that perturbation
        nc = len(self.rod_coords[0])
        self._fd_perturb = []
        fd_rows, fd_cols, fd_src = [], [], []
        for group in self.fd_groups:
            for c_ in range(nc):
                k = len(self._fd_perturb)
                self._fd_perturb.append(np.array([self.rod_coords[i][c_] for i in group]))
                for i in group:
                    rows = self.rod_rows[i]
                    fd_rows.append(rows)
                    fd_cols.append(np.full(len(rows), i * nc + c_))
                    fd_src.append(np.full(len(rows), k))
        self._fd_rows, self._fd_cols, self._fd_src = (np.concatenate(fd_rows), np.concatenate(fd_cols),
                                                       np.concatenate(fd_src))
        self._grav_parts = np.zeros((10, len(self.rods), 3))
        self._grav_parts[0] = -self.rod_mass[:, None] * m.gravity.linear[None, :]

    # -- the rigid configuration ----------------------------------------------------------------
    def _rigid_q(self, qm: np.ndarray, p_centre: np.ndarray) -> np.ndarray:
        """Full configuration with straight rods at motor angles qm, platform centre p_centre."""
        m, d, dm = self.model, self.data, self.dm
        q = np.zeros(m.nq)
        q[self.mv] = qm
        q[self.plat_q] = p_centre - self.p0
        pin.framesForwardKinematics(m, d, q)
        L = self.robot.rod_length_m
        for i, c in enumerate(dm.closures):
            oM = d.oMi[self.univ_joint[i]]
            dloc = oM.rotation.T @ (d.oMf[c.socket_frame].translation - oM.translation) / L
            q[self.univ_v[i, 1]] = math.asin(max(-1.0, min(1.0, dloc[1])))
            q[self.univ_v[i, 0]] = math.atan2(-dloc[2], dloc[0])
        return q

    def _tau_rows(self, Gtau_node) -> np.ndarray:
        """(6, 3 force components, 3 motors, 8): a rod's torque sensitivity on the three motors."""
        return Gtau_node

    def _rod_momentum_rate(self, d, R_univ: np.ndarray) -> np.ndarray:
        """(6, 3) m a_com of every rod [N], world frame, after pin.centerOfMass (acom of a subtree is in its joint's
        frame, R_univ (6, 3, 3): the rods' first joints' rotations)."""
        acom = np.array([d.acom[j] for j in self.univ_joint])
        return self.rod_mass[:, None] * (R_univ @ acom[:, :, None])[:, :, 0]

    # -- one node: the rigid motion's loads and the linear system ------------------------------
    def _node(self, q: np.ndarray, dqm: np.ndarray, ddqm: np.ndarray, linearise: bool = True) -> dict:
        """The rigid motion at one node and the full model linearised about it (one Pinocchio data)."""
        m, d, dm = self.model, self.data, self.dm
        mv, dv, bv = self.mv, self.dv, self.bv
        nv, nb, n_rod = m.nv, self.nb_rod, len(self.rods)
        pin.computeJointJacobians(m, d, q)
        pin.updateFramePlacements(m, d)
        Phi = np.empty((3 * n_rod, nv))
        U = np.zeros((3 * n_rod, n_rod))
        L = self.robot.rod_length_m
        Jb0, Jw0 = [], []
        for i, (ball, socket) in enumerate(self._closure_frames):
            Jb = pin.getFrameJacobian(m, d, ball, LWA)
            Jb0.append(Jb[:3].copy())
            Jw0.append(Jb[3:].copy())
            Phi[3 * i:3 * i + 3] = Jb0[i] - pin.getFrameJacobian(m, d, socket, LWA)[:3]
        oMf, oMi = d.oMf, d.oMi
        balls = np.array([oMf[b].translation for b, _s in self._closure_frames])
        sockets = np.array([oMf[s_].translation for _b, s_ in self._closure_frames])
        err = float(np.max(np.abs(balls - sockets)))
        rod_dir = (sockets - np.array([oMi[j].translation for j in self.univ_joint])) / L      # (6, 3)
        U[self._u_rows, self._u_cols] = rod_dir.ravel()
        R_univ = np.array([oMi[j].rotation for j in self.univ_joint])      # the rods' frames (same for every v)
        Jb0_arr = np.array(Jb0)
        Pinv = np.linalg.inv(Phi[:, dv])      # (18, 18): one inverse, then products (no multi-RHS solves)
        Tm = np.zeros((nv, 3))
        Tm[mv] = self._eye3
        Tm[dv] = -Pinv @ Phi[:, mv]
        T = np.zeros((nv, len(bv)))
        T[bv] = self._eye_b
        T[dv] = -Pinv @ Phi[:, bv]
        TL = np.zeros((nv, n_rod))
        TL[dv] = -Pinv @ U
        JP = pin.getFrameJacobian(m, d, dm.tool_frame, LWA)[:3]
        W = None
        if self.friction is not None:
            W = np.array([(pin.getFrameJacobian(m, d, s.ball_frame, LWA)[3:]
                           - pin.getFrameJacobian(m, d, s.socket_frame, LWA)[3:]) for s in dm.spherical])
        # rigid loads split into gravity, d2q/dt2 and (dq/dt)(dq/dt) parts: RNEA vector, rod momentum rates
        zeros = self._zeros
        g_tau = pin.rnea(m, d, q, zeros, zeros).copy()
        parts_tau = np.empty((10, nv))
        parts_mom = np.empty((10, n_rod, 3))            # rate of the rods' linear momentum (gravity part: 0)
        parts_a = np.zeros((10, nv))
        parts_tau[0] = g_tau
        parts_mom[0] = 0.0
        for c_, v3 in enumerate(self._basis_v):
            v = Tm @ v3
            pin.forwardKinematics(m, d, q, v, zeros)
            acc = np.array([pin.getFrameClassicalAcceleration(m, d, f, LWA).linear for f in self._accel_frames])
            gamma = (acc[0::2] - acc[1::2]).ravel()                       # ball minus socket, closure by closure
            a = parts_a[4 + c_]
            a[dv] = -Pinv @ gamma
            parts_tau[4 + c_] = pin.rnea(m, d, q, v, a) - g_tau
            pin.centerOfMass(m, d, q, v, a, True)
            parts_mom[4 + c_] = self._rod_momentum_rate(d, R_univ)
        for lst in (parts_tau, parts_mom, parts_a):      # polarisation: q0 q1, q0 q2, q1 q2 cross terms
            lst[7] -= lst[4] + lst[5]
            lst[8] -= lst[4] + lst[6]
            lst[9] -= lst[5] + lst[6]
        w = np.concatenate([[1.0], ddqm, dqm**2, [dqm[0] * dqm[1], dqm[0] * dqm[2], dqm[1] * dqm[2]]])
        v_r = Tm @ dqm
        parts_a[1:4] = Tm.T
        a_r = w @ parts_a
        for j in range(3):
            parts_tau[1 + j] = pin.rnea(m, d, q, zeros, Tm[:, j]) - g_tau
        # the rods' centre-of-mass Jacobians (world frame): their acceleration parts and the bending's
        Jloc = np.empty((n_rod, 3, nb))
        for i, jj in enumerate(self.univ_joint):
            Jc = pin.jacobianSubtreeCenterOfMass(m, d, q, jj)
            Jloc[i] = Jc[:, self.rod_coords[i]] @ T[self.rod_coords[i], i * nb:(i + 1) * nb]
            parts_mom[1:4, i] = self.rod_mass[i] * (Jc @ Tm).T
        lam_parts = parts_tau[:, dv] @ Pinv                                   # (10, 18): Phi_d^-T R_d
        lam_r = (w @ lam_parts).reshape(-1, 3)
        # linearisation by finite differences of the RNEA with the rigid loop forces as external forces:
        # d/dq with the forces fixed in the rods' frames (plus, below, their turning), d/dv forward (the RNEA
        # is quadratic in v); the rods of one group lie on different arms, so one perturbation
        # serves them all (a rod's coordinates load only that rod and its arm's motor)
        fext = pin.StdVec_Force()
        for _ in range(m.njoints):
            fext.append(pin.Force.Zero())
        pin.forwardKinematics(m, d, q)
        Rs = []
        for i, (parent, r) in enumerate(zip(self.closure_parent, self.closure_r)):
            f_loc = d.oMi[parent].rotation.T @ lam_r[i]
            fext[parent] = pin.Force(f_loc, self.closure_rskew[i] @ f_loc)
            Rs.append(f_loc)
        nc = len(self.rod_coords[0])
        Mfull = pin.crba(m, d, q).copy()
        Mfull[self._lower] = Mfull.T[self._lower]
        pin.computePotentialEnergy(m, d, q)
        row = {"T": T, "Tm": Tm, "TL": TL, "Pinv": Pinv, "M": Mfull,
               "F_parts": -parts_tau @ T, "tau_parts": parts_tau @ Tm, "lam_parts": lam_parts,
               "fc_parts": parts_mom - lam_parts.reshape(10, -1, 3) + self._grav_parts,
               "GP": JP @ TL, "Jloc": Jloc, "W": W, "err": err,
               "rod_dir": rod_dir,
               "platform_coupling": float(np.max(np.abs(T[self.plat_v]))),
               "v_r": v_r, "a_r": a_r, "Mm": Tm.T @ Mfull @ Tm, "Vg": float(d.potential_energy),
               "p_mom": Mfull @ v_r, "grav": g_tau, "rnea_r": w @ parts_tau}
        if not linearise:
            return row
        KqR = np.zeros((nv, n_rod * nc))
        DvR = np.zeros((nv, n_rod * nc))
        eps = FD_STEP_RAD
        R0 = pin.rnea(m, d, q, v_r, a_r, fext).copy()
        dRs = np.empty((len(self._fd_perturb), nv))
        dDs = np.empty((len(self._fd_perturb), nv))
        for k, idx in enumerate(self._fd_perturb):
            qp = q.copy()
            qp[idx] += eps
            dRs[k] = (pin.rnea(m, d, qp, v_r, a_r, fext) - R0) / eps
            vp = v_r.copy()
            vp[idx] += FD_STEP_V
            dDs[k] = (pin.rnea(m, d, q, vp, a_r, fext) - R0) / FD_STEP_V
        # a perturbation of a group moves its rods' rows only: each rod's column takes its rows of it
        KqR[self._fd_rows, self._fd_cols] = dRs[self._fd_src, self._fd_rows]
        DvR[self._fd_rows, self._fd_cols] = dDs[self._fd_src, self._fd_rows]
        DvP = np.zeros((nv, len(self.plat_v)))
        for c_, iv in enumerate(self.plat_v):
            vp = v_r.copy()
            vp[iv] += FD_STEP_V
            DvP[:, c_] = (pin.rnea(m, d, q, vp, a_r, fext) - R0) / FD_STEP_V
        # ... plus the turning of the world-fixed loop force in the rod's frame: -J^T G J_w
        pin.computeJointJacobians(m, d, q)
        for i, (parent, r) in enumerate(zip(self.closure_parent, self.closure_r)):
            Jl = pin.getJointJacobian(m, d, parent, pin.LOCAL)
            Sf = _skew(Rs[i])
            G = np.vstack([Sf, self.closure_rskew[i] @ Sf])
            KqR[:, i * nc:(i + 1) * nc] -= Jl.T @ (G @ Jl[3:, self.rod_coords[i]])
        # geometric stiffness of a unit world-fixed force at each rod's platform-side ball (x, y, z): the
        # elastic part of the loop forces (second pass of _solve) acting on the bent rods
        Gq = _point_jacobian_derivatives(Jb0_arr, np.array(Jw0), self._rod_chain, self._rod_coords_arr)
        row.update({"KqR": KqR, "DvR": DvR, "DvP": DvP, "Gq": Gq})
        return row

    def _geometric(self, row: dict) -> None:
        """Project a node's unit-force geometric stiffness on the bending: Gt (6, 3, 8, 8), Gtau (6, 3, 3, 8)."""
        n_rod, nb, mv, dv = len(self.rods), self.nb_rod, self.mv, self.dv
        T, Tm, Gq = row["T"], row["Tm"], row["Gq"]
        Gt = np.empty((n_rod, 3, nb, nb))
        Gtau = np.empty((n_rod, 3, 3, nb))
        for i in range(n_rod):
            ci = slice(i * nb, (i + 1) * nb)
            X = Gq[i] @ T[self.rod_coords[i], ci]                  # (3, nv, 8)
            Gt[i] = T[:, ci].T @ X
            Gtau[i] = X[:, mv] + Tm[dv].T @ X[:, dv]
        row["Gt"], row["Gtau"] = Gt, Gtau

    # -- a whole run, or a stream of chunks -------------------------------------------------------
    def _prepare_run(self, command, t_out) -> "_Prepared":
        """The command, the output stamps, the node grid and the step of a run (checked against the workspace)."""
        evaluate, t_start, t_end = _quintic_like(command)
        sim = self.simulation
        if t_out is None:
            if isinstance(command, JointCommand):
                t_out = command.t
            else:
                n = int(round((t_end - t_start) * sim.output_rate_hz)) + 1
                t_out = np.linspace(t_start, t_end, n)
        t_out = np.asarray(t_out, dtype=float)
        if len(t_out) > 1 and np.any(np.diff(t_out) < 0):
            raise SimulationError(f"{self.name}: output stamps must be in increasing order")
        t0 = t_start - sim.settle_s
        t_last = max(t_end, float(t_out[-1]) if len(t_out) else t_end)
        n_nodes = max(4, int(math.ceil((t_last - t0) / self.node_spacing_s - 1e-9)) + 1)
        nodes = np.linspace(t0, t_last, n_nodes)
        kin = _Kinematics(self.dm.kin)
        qn, dqn, ddqn = evaluate(nodes)
        # the workspace check of core/kinematics (its margins), vectorised; its own message where it fails
        try:
            Pn, _, _, sn, pn = kin.motion(qn, dqn, ddqn)
            bad = bool(np.any(np.abs(sn) < SERIAL_MARGIN) or np.any(pn < PARALLEL_MARGIN)
                       or np.any(np.diff(np.sign(sn), axis=0) != 0))
        except KinematicsError:
            bad = True
        if bad:
            self.dm.kin.check_path(nodes, qn, what=f"{self.name}: the command")
        # the step: at most max_step_s, dividing the output spacing
        h_max = min(sim.max_step_s, STEP_S)
        uniform = len(t_out) > 1 and np.allclose(np.diff(t_out), t_out[1] - t_out[0], rtol=1e-9, atol=1e-12)
        spacing = (t_out[1] - t_out[0]) if uniform else h_max
        if spacing >= h_max:            # a step that divides the output spacing: every stamp on the grid
            h = spacing / math.ceil(spacing / h_max - 1e-9)
        else:                           # stamps denser than the steps: quintic Hermite between grid points
            h = h_max
        return _Prepared(evaluate, t_start, t_end, t_out, t0, nodes, kin, qn, dqn, ddqn, Pn, h)

    def _rows(self, prep: "_Prepared", lo: int, hi: int, progress=None) -> list[dict]:
        """The node rows lo..hi (built once per run, kept in ``prep``): the rigid motion and its loads at each,
        the finite-difference linearisation at every LINEARISE_EVERY-th node and the last, linear in between."""
        nodes, n = prep.nodes, len(prep.nodes)
        linearised = lambda k: k % LINEARISE_EVERY == 0 or k == n - 1

        def raw(k):
            if k not in prep.rows:
                q = self._rigid_q(prep.qn[k], prep.Pn[k] - prep.kin.tool)
                row = self._node(q, prep.dqn[k], prep.ddqn[k], linearise=linearised(k))
                row["node_t"] = float(nodes[k])
                prep.rows[k] = row
                if progress is not None:
                    progress(float(nodes[k]), prep.t_end)
            return prep.rows[k]

        for k in range(lo, hi + 1):
            r = raw(k)
            if k in prep.ready:
                continue
            if "KqR" not in r:       # between two linearised nodes (built here if the window ends short of them)
                a = k - k % LINEARISE_EVERY
                b = min(a + LINEARISE_EVERY, n - 1)
                ra, rb = raw(a), raw(b)
                s = (nodes[k] - nodes[a]) / (nodes[b] - nodes[a])
                for key in ("KqR", "DvR", "DvP", "Gq"):
                    r[key] = (1 - s) * ra[key] + s * rb[key]
            self._geometric(r)
            prep.ready.add(k)
        return [prep.rows[k] for k in range(lo, hi + 1)]

    def _result(self, prep: "_Prepared", out: dict, wall0: float) -> PlantResult:
        info = out["info"]
        info["wall_time_s"] = time.perf_counter() - wall0
        info["bodies_drawn"] = self._bodies_drawn(prep.t_out, out)
        return PlantResult(t=prep.t_out, scenario=self.name, info=info,
                           **{k: out[k] for k in ("q", "dq", "ddq", "tau", "p", "v", "a")})

    def run(self, command, t_out: np.ndarray | None = None,
            progress: Callable[[float, float], None] | None = None) -> PlantResult:
        """The run over ``command`` (QuinticTrajectory, JointCommand or any evaluate(t) command) at t_out:
        the whole run as one chunk (``stream`` steps the same system in chunks)."""
        wall0 = time.perf_counter()
        prep = self._prepare_run(command, t_out)
        rows = self._rows(prep, 0, len(prep.nodes) - 1, progress)
        out = self._solve(rows, prep.nodes, prep.evaluate, prep.kin, prep.t0, prep.t_out, prep.h)
        result = self._result(prep, out, wall0)
        problems = out["info"]["flexible"]["problems"]
        if problems:
            message = f"{self.name}: the linearised flexible path's assumption fails: {'; '.join(problems)}"
            if not self.fallback:
                warnings.warn(message + " (results kept: fallback off)", RuntimeWarning, stacklevel=2)
                return result
            warnings.warn(message + "; falling back to the full model (Plant)", RuntimeWarning, stacklevel=2)
            full = self.fallback(command, prep.t_out, progress)
            full.info["assumption"] = "full model (fallback): " + message
            full.info["flexible"] = out["info"]["flexible"]
            return full
        return result

    def stream(self, command, t_out: np.ndarray | None = None,
               progress: Callable[[float, float], None] | None = None,
               chunk_nodes: int = STREAM_CHUNK_NODES):
        """(t, outputs) per stamp: ``stream_batches`` one row at a time."""
        for batch in self.stream_batches(command, t_out, progress, chunk_nodes):
            yield from batch

    def stream_batches(self, command, t_out: np.ndarray | None = None,
                       progress: Callable[[float, float], None] | None = None,
                       chunk_nodes: int = STREAM_CHUNK_NODES):
        """Lists of (t, outputs), a chunk each, as Plant.stream yields them one by one (tau, p, v, a, q, dq, ddq,
        energy, joint_forces, closure_error, and ``bending_rad``: the rods' bending coordinates (6, 8)).

        The same system as ``run``, stepped in chunks of ``chunk_nodes`` node intervals (the first of
        STREAM_FIRST_CHUNKS), each chunk continuing from the state the one before ended in (on the common step
        grid) and built on the nodes it covers plus STREAM_MARGIN_NODES either side (the nodes' splines): the
        first outputs come after a few nodes' work, not after the whole run. Agrees with ``run`` to
        a small fraction of the elastic correction (tests/integration/test_flexible_fast.py). Where a chunk's
        assumption check fails, the rest of the run comes from ``fallback`` (the full model), with a warning.
        """
        prep = self._prepare_run(command, t_out)
        nodes, t_out, h, t0 = prep.nodes, prep.t_out, prep.h, prep.t0
        n = len(nodes)
        first = list(np.cumsum(STREAM_FIRST_CHUNKS))
        ends = first + list(range(first[-1] + chunk_nodes, n - 1, max(LINEARISE_EVERY, int(chunk_nodes))))
        ends = sorted({e - e % LINEARISE_EVERY for e in ends if e < n - 1}) + [n - 1]
        step_of = lambda t: int(math.ceil((t - t0) / h - 1e-9))       # the first grid step at or after t
        x, i_out, a_k, n_steps, problems_all = None, 0, 0, 0, []
        max_bend = 0.0
        for c, b in enumerate(ends):
            last = b == n - 1
            b_k = None if last else step_of(nodes[b])
            b_t = math.inf if last else t0 + h * b_k
            j = len(t_out) if last else int(np.searchsorted(t_out, b_t - 1e-9 * h))
            if j == i_out and not last:             # no stamp in this chunk: it joins the next
                continue
            a_t = t0 + h * a_k
            a = int(np.searchsorted(nodes, a_t + 1e-12, side="right")) - 1
            lo = max(0, a - STREAM_MARGIN_NODES)
            lo -= lo % LINEARISE_EVERY
            hi = n - 1 if last else min(n - 1, b + STREAM_MARGIN_NODES)
            rows = self._rows(prep, lo, hi, progress)
            out = self._solve(rows, nodes[lo:hi + 1], prep.evaluate, prep.kin, t0, t_out[i_out:j], h,
                              x0=x, first_step=a_k, state_step=b_k)
            info = out["info"]
            n_steps += info["n_steps"]
            max_bend = max(max_bend, info["flexible"]["max_bending_angle_rad"])
            problems = info["flexible"]["problems"]
            if problems:
                message = (f"{self.name}: the linearised flexible path's assumption fails from t = {a_t:.4f} s: "
                           f"{'; '.join(problems)}")
                if self.fallback:
                    warnings.warn(message + "; the rest of the run from the full model (Plant)", RuntimeWarning,
                                  stacklevel=2)
                    full = self.fallback(command, t_out, progress)
                    yield [(float(t_out[k]), _row_of_result(full, k)) for k in range(i_out, len(t_out))]
                    self.last_stream_info = {"n_steps": n_steps + int(full.info.get("n_steps", 0)),
                                             "n_evaluations": len(prep.rows) + int(full.info.get("n_evaluations", 0))}
                    return
                if not problems_all:
                    warnings.warn(message + " (results kept: fallback off)", RuntimeWarning, stacklevel=2)
                problems_all += problems
            yield [(float(t_out[i_out + k]), {
                "tau": out["tau"][k], "p": out["p"][k], "v": out["v"][k], "a": out["a"][k],
                "q": out["q"][k], "dq": out["dq"][k], "ddq": out["ddq"][k],
                "energy": float(info["energy_J"][k]), "joint_forces": info["joint_forces_N"][k],
                "closure_error": info["max_closure_error_m"], "bending_rad": out["bending_rad"][k]})
                for k in range(j - i_out)]
            i_out, a_k, x = j, b_k, out.get("state")
        self.last_stream_info = {"n_steps": n_steps, "n_evaluations": len(prep.rows),
                                 "max_bending_angle_rad": max_bend}

    # -- the bodies, for drawing (core.drawing): rods bent -----------------------------------------
    def bodies_at(self, q_motor: np.ndarray, bending_rad: np.ndarray) -> dict:
        """Ball and socket centres (12, 3) and each rod's joints (6, n, 3) [m] at motor angles q_motor and bending
        coordinates (6, 8): the configuration q_rigid + T b of the linearisation (q_rigid: the closed form)."""
        m, d, dm = self.model, self.data, self.dm
        q_motor = np.asarray(q_motor, dtype=float)
        q = self._rigid_q(q_motor, dm.kin.forward(q_motor) - dm.kin.tool)
        pin.computeJointJacobians(m, d, q)
        pin.updateFramePlacements(m, d)
        Phi = np.vstack([pin.getFrameJacobian(m, d, c.ball_frame, LWA)[:3]
                         - pin.getFrameJacobian(m, d, c.socket_frame, LWA)[:3] for c in dm.closures])
        b = np.asarray(bending_rad, dtype=float).ravel()
        dq = np.zeros(m.nv)
        dq[self.bv] = b
        dq[self.dv] = -np.linalg.solve(Phi[:, self.dv], Phi[:, self.bv] @ b)
        sockets = np.array([d.oMf[s.socket_frame].translation for s in dm.spherical])
        pin.framesForwardKinematics(m, d, q + dq)       # every coordinate is an angle or a length (nq = nv)
        nodes = np.array([[d.oMi[j].translation for j in rod.joint_ids] + [d.oMf[dm.closures[i].ball_frame].translation]
                          for i, rod in enumerate(self.rods)])                  # (6, n, 3)
        # the joints are ideal: each ball on its socket. To first order the bent chain ends there too; its
        # chord's second-order shortening (~13 um, which the outputs carry through P) is spread along the rod
        s = np.concatenate([[0.0], np.cumsum(self.rods[0].element_lengths_m)])
        s = s / s[-1]
        gap = sockets[1::2] - nodes[:, -1]
        nodes = nodes + s[None, :, None] * gap[:, None, :]
        return {"balls": sockets.copy(), "sockets": sockets, "rod_nodes": nodes}

    def _bodies_drawn(self, t_out: np.ndarray, out: dict) -> dict:
        """The bodies at the samples a bag draws (core.drawing.marker_indices at its default rate)."""
        idx = marker_indices(t_out)
        try:
            drawn = [self.bodies_at(out["q"][i], out["bending_rad"][i]) for i in idx]
        except (np.linalg.LinAlgError, KinematicsError):        # a pose the closed form refuses: drawn rigid
            idx, drawn = idx[:0], []
        return {"index": idx, **{f"{k}_m": np.array([b[k] for b in drawn]) if drawn else np.zeros((0, 12, 3))
                                 for k in ("balls", "sockets", "rod_nodes")}}

    def _solve(self, rows, nodes, evaluate, kin, t0, t_out, h, x0=None, first_step=0, state_step=None) -> dict:
        """The elastic system over the node rows on the run's step grid t0 + h k, stepped from k = first_step
        and state x0 (None: the static sag), the outputs at t_out; with state_step, also the state there
        (``state``). The grid's times are the whole run's, to the bit (the frozen matrices change at the nodes)."""
        n_rod, nb = len(self.rods), self.nb_rod
        dv, bv, mv = self.dv, self.bv, self.mv
        nn = len(nodes)
        stack = lambda key: np.array([r[key] for r in rows])
        spl = lambda y: _NodeSpline(nodes, y)
        cols = [slice(i * nb, (i + 1) * nb) for i in range(n_rod)]
        # T, Tm, TL are nonzero on the dependent rows (18) only (T: plus the identity on the bending rows)
        Td_ = stack("T")[:, dv]                                          # (n, 18, 48)
        sT = spl(Td_)
        Tdot, Tddot = sT(nodes, 1), sT(nodes, 2)
        TLd_ = stack("TL")[:, dv]
        sTL = spl(TLd_)
        TLdot, TLddot = sTL(nodes, 1), sTL(nodes, 2)
        Tmd_ = stack("Tm")[:, dv]
        M, KqR, DvR, DvP = stack("M"), stack("KqR"), stack("DvR"), stack("DvP")
        nc = len(self.rod_coords[0])

        def rod_apply(XR, Y, rows_of=None):
            """X Y for X known on the rod coordinates' columns (XR) and Y zero elsewhere (Y rod-local: T, dT/dt)."""
            out = np.zeros((nn, XR.shape[1], Y.shape[-1]))
            for i in range(n_rod):
                Yi = Y[:, self.rod_coords_in_T[i]][:, :, cols[i]]
                out[:, :, cols[i]] = XR[:, :, i * nc:(i + 1) * nc] @ Yi
            return out

        T_full = stack("T")
        Tdot_full = np.zeros_like(T_full)
        Tdot_full[:, dv] = Tdot
        Tddot_full = np.zeros_like(T_full)
        Tddot_full[:, dv] = Tddot

        def times_T(X, Td, with_identity=True):
            out = X[..., dv] @ Td
            if with_identity:
                out = out + X[..., bv]
            return out

        MT = times_T(M, Td_)
        DvT = rod_apply(DvR, T_full)
        DvT[:, bv] += self.flex.d * np.eye(len(bv))
        DvTdot = rod_apply(DvR, Tdot_full)
        KqT = rod_apply(KqR, T_full)
        KqT[:, bv] += self.flex.k * np.eye(len(bv))
        Cfull = 2 * times_T(M, Tdot, False) + DvT                           # coefficient of b' (69 x 48)
        Kfull = times_T(M, Tddot, False) + DvTdot + KqT                     # of b

        def dv_TL(Y):        # Dv Y for Y on the universal (rod) and platform rows
            out = DvP @ Y[:, self.plat_v]
            for i in range(n_rod):
                out = out + DvR[:, :, i * nc:i * nc + 2] @ Y[:, self.univ_v[i]]
            return out

        TL_full = stack("TL")
        TLdot_full = np.zeros_like(TL_full)
        TLdot_full[:, dv] = TLdot
        proj = lambda X: np.swapaxes(Td_, 1, 2) @ X[:, dv] + X[:, bv]   # T^T X
        Mr, Cr, Kr = proj(MT), proj(Cfull), proj(Kfull)                  # (n, 48, 48)
        blk = lambda X: np.stack([X[:, c, c] for c in cols], axis=1)     # per-rod diagonal blocks
        Mb, Cb, Kb = blk(Mr), blk(Cr), blk(Kr)
        off = Mr.copy()
        for c in cols:
            off[:, c, c] = 0.0
        coupling = float(np.max(np.abs(off)) / np.max(np.abs(Mr)))
        tm_proj = lambda X: X[:, mv] + np.swapaxes(Tmd_, 1, 2) @ X[:, dv]   # Tm^T X
        Ga, Gv, Gq = tm_proj(MT), tm_proj(Cfull), tm_proj(Kfull)          # torque sensitivities (n, 3, 48)
        MTL = M[..., dv] @ TLd_
        Ha = tm_proj(MTL)
        Hv = tm_proj(2 * M[..., dv] @ TLdot + dv_TL(TL_full))
        Hq = tm_proj(M[..., dv] @ TLddot + dv_TL(TLdot_full))
        # loop forces: the bending of rod r loads its own universal joint's rows only
        uv = self.univ_v
        Ua = np.stack([MT[:, uv[i]][:, :, cols[i]] for i in range(n_rod)], axis=1)      # (n, 6, 2, 8)
        Uv = np.stack([Cfull[:, uv[i]][:, :, cols[i]] for i in range(n_rod)], axis=1)
        Uq = np.stack([Kfull[:, uv[i]][:, :, cols[i]] for i in range(n_rod)], axis=1)
        PdTu = np.swapaxes(stack("Pinv"), 1, 2)[:, :, :2 * n_rod]                    # (n, 18, 12)
        Jloc = stack("Jloc")                                                  # (n, 6, 3, 8) rod COM Jacobians on b
        # the elastic system, frozen at each node interval's midpoint
        mids = 0.5 * (nodes[1:] + nodes[:-1])
        Mm, Cm, Km = spl(Mb)(mids), spl(Cb)(mids), spl(Kb)(mids)        # (n-1, 6, 8, 8)
        Minv = np.linalg.inv(Mm)
        A = np.zeros(Mm.shape[:2] + (2 * nb, 2 * nb))
        A[..., :nb, nb:] = np.eye(nb)
        A[..., nb:, :nb] = -Minv @ Km
        A[..., nb:, nb:] = -Minv @ Cm
        # the steps: from first_step to one past the last output stamp and the next chunk's start (a chunk's
        # margin nodes serve its splines; stepping over them was a third of a streamed chunk's steps)
        t_need = nodes[-1]
        needed = ([t0 + h * state_step] if state_step is not None else []) + ([float(t_out[-1])] if len(t_out) else [])
        if needed:
            t_need = min(t_need, max(needed) + h)
        n_steps = max(1, int(math.ceil((t_need - (t0 + h * first_step)) / h - 1e-9)))
        grid = t0 + h * np.arange(first_step, first_step + n_steps + 1)
        k_step = np.clip(np.searchsorted(nodes, 0.5 * (grid[1:] + grid[:-1])) - 1, 0, nn - 2)
        stepped = slice(int(k_step[0]), int(k_step[-1]) + 1)          # the intervals the steps lie in
        # balanced first-order form [w b, b'] (w ~ the highest elastic frequency): ||A h|| drops from ~w^2 h
        # to ~w h, so the exponential needs a few squarings instead of ~14
        w_s = math.sqrt(float(np.max(np.abs(A[..., nb:, :nb]).sum(axis=-1))))
        D = np.concatenate([np.full(nb, w_s), np.ones(nb)])
        Ab = A * D[:, None] / D[None, :]
        E, P1, P2 = np.zeros_like(A), np.zeros_like(A), np.zeros_like(A)
        E[stepped], P1[stepped], P2[stepped] = _phi_functions(Ab[stepped], h)
        E = E / D[:, None] * D[None, :]
        P1, P2 = P1 / D[:, None] * D[None, :], P2 / D[:, None] * D[None, :]
        G0 = (P1 - P2)[..., nb:] @ Minv                                     # input F, not M^-1 F
        G1 = P2[..., nb:] @ Minv
        # loads on the grid from the command's own rates and accelerations
        F_nodes = stack("F_parts")
        sF = _NodeSpline(nodes, F_nodes.reshape(nn, -1))
        qg, dqg, ddqg = evaluate(grid)
        wg = self._weights(dqg, ddqg)
        Fg = _weighted_spline_at(sF, grid, wg).reshape(len(grid), n_rod, nb)
        c = _const_apply(G0, "rij,nrj->nri", k_step, Fg[:-1]) + _const_apply(G1, "rij,nrj->nri", k_step, Fg[1:])
        # start: static sag under gravity (as RodFlexibility.initial_state)
        x = np.zeros((n_rod, 2 * nb))
        if x0 is not None:
            x = np.array(x0, dtype=float)
        elif self.flex.params["start_in_static_equilibrium"]:
            F0 = stack("F_parts")[0, 0].reshape(n_rod, nb)                   # gravity part at the start
            x[:, :nb] = np.linalg.solve(Kb[0], F0[..., None])[..., 0]
            # the effect's own report (RodFlexibility.initial_state sets it in Plant's start)
            self.flex.stats["static_sag_max_joint_angle_rad"] = float(np.max(np.abs(x[:, :nb])))
        X = np.empty((len(grid), n_rod, 2 * nb))
        X[0] = x
        _step_exactly(E, k_step, c, X)
        k_grid = np.clip(np.searchsorted(nodes, grid, side="right") - 1, 0, nn - 2)
        acc_grid = self._acc(X, Fg, Minv, Cm, Km, k_grid, nb)
        # second pass: the elastic part of the loop forces acting on the bent rods (geometric stiffness
        # of dlambda(t), bilinear: forcing sum_x dlambda_x Gt_x b from the first pass' motion)
        s_grid = (grid - nodes[k_grid]) / (nodes[k_grid + 1] - nodes[k_grid])

        def lin_at(Xn, k, s):
            return Xn[k] + s.reshape((len(k),) + (1,) * (Xn.ndim - 1)) * (Xn[k + 1] - Xn[k])

        Gt_n = stack("Gt")
        for _ in range(SECOND_ORDER_PASSES):
            bg, bdg = X[..., :nb], X[..., nb:]
            dRu_g = _lin_apply(np.concatenate([Ua, Uv, Uq], axis=3), "rij,nrj->nri", k_grid, s_grid,
                               np.concatenate([acc_grid, bdg, bg], axis=2)).reshape(len(grid), -1)
            dlam_g = _lin_apply(PdTu, "de,ne->nd", k_grid, s_grid, dRu_g).reshape(len(grid), n_rod, 3)
            F_extra = np.einsum("nrxi,nrx->nri", _lin_apply(Gt_n, "rxij,nrj->nrxi", k_grid, s_grid, bg), dlam_g)
            Ft = Fg + F_extra
            c = _const_apply(G0, "rij,nrj->nri", k_step, Ft[:-1]) + _const_apply(G1, "rij,nrj->nri", k_step, Ft[1:])
            _step_exactly(E, k_step, c, X)
            acc_grid = self._acc(X, Ft, Minv, Cm, Km, k_grid, nb)
        Fg = Ft if SECOND_ORDER_PASSES else Fg
        # states at the output stamps: on the grid, or quintic Hermite (b, b', b'') between grid points
        j = np.clip(np.round((t_out - t0) / h).astype(int) - first_step, 0, n_steps)
        if np.allclose(grid[j], t_out, rtol=0.0, atol=1e-9 * h):
            b, bd, bdd = X[j, :, :nb], X[j, :, nb:], acc_grid[j]
        else:
            j = np.clip(np.searchsorted(grid, t_out, side="right") - 1, 0, n_steps - 1)
            b, bd, bdd = _quintic_hermite(X[j, :, :nb], X[j, :, nb:], acc_grid[j], X[j + 1, :, :nb],
                                          X[j + 1, :, nb:], acc_grid[j + 1], (t_out - grid[j]) / h, h)
        N = len(t_out)
        B, Bd, Bdd = b.reshape(N, -1), bd.reshape(N, -1), bdd.reshape(N, -1)
        # chord shortening of every rod and its rates
        Q = self.Q
        bQ = b @ Q
        dL = -0.5 * np.sum(bQ * b, axis=2)
        dLd = -np.sum(bQ * bd, axis=2)
        dLdd = -(np.sum((bd @ Q) * bd, axis=2) + np.sum(bQ * bdd, axis=2))
        # outputs: rigid (the command's rates at every stamp) + elastic corrections
        qo, dqo, ddqo = evaluate(t_out)
        wo = self._weights(dqo, ddqo)
        ko = np.clip(np.searchsorted(nodes, t_out, side="right") - 1, 0, nn - 2)
        so = (t_out - nodes[ko]) / (nodes[ko + 1] - nodes[ko])

        def lin(X):          # linear interpolation between nodes (the large, slowly varying sensitivities)
            sh = (N,) + (1,) * (X.ndim - 1)
            return X[ko] + so.reshape(sh) * (X[ko + 1] - X[ko])

        mv_ = lambda S, x: np.einsum("n...i,ni->n...", S, x)
        pm, gr = stack("p_mom"), stack("grav")
        eT = (pm[:, None, dv] @ Td_)[:, 0] + pm[:, bv]
        eTd = (pm[:, None, dv] @ Tdot)[:, 0]
        # dE/dq = dKE/dq + g = d(M v)/dt + 2 g - RNEA (Lagrange's equations along the rigid motion)
        pdot = _NodeSpline(nodes, pm)(nodes, 1)
        dEq = pdot + 2 * gr - stack("rnea_r")
        gT = (dEq[:, None, dv] @ Td_)[:, 0] + dEq[:, bv]
        (o,) = _bundle(nodes, {"Ha": Ha, "Hv": Hv, "Hq": Hq, "Mm": stack("Mm"),
                               "Vg": stack("Vg"), "eT": eT, "eTdgT": eTd + gT}, t_out)
        # the rigid loads at the stamps from their parts (gravity, d2q/dt2, dq/dt dq/dt) and the command's rates
        parts = {key: stack(key).reshape(nn, 10, -1) for key in ("tau_parts", "lam_parts", "fc_parts")}
        sizes = np.cumsum([0] + [v.shape[2] for v in parts.values()])
        rigid = _weighted_spline_at(_NodeSpline(nodes, np.concatenate(list(parts.values()), axis=2).reshape(nn, -1)),
                                    t_out, wo)
        tau_rigid, lam_rigid, fc_rigid = (rigid[:, sizes[i]:sizes[i + 1]] for i in range(3))
        o0, o1, o2 = _bundle(nodes, {"GP": stack("GP"), "Jloc": Jloc}, t_out, (0, 1, 2))
        tau = (tau_rigid
               + _lin_apply(np.concatenate([Ga, Gv, Gq], axis=2), "oi,ni->no", ko, so, np.concatenate([Bdd, Bd, B], 1))
               + mv_(o["Ha"], dLdd) + mv_(o["Hv"], dLd) + mv_(o["Hq"], dL))
        p_r, v_r, a_r, serial, parallel = kin.motion(qo, dqo, ddqo)
        if (np.any(np.abs(serial) < SERIAL_MARGIN) or np.any(parallel < PARALLEL_MARGIN)
                or np.any(np.diff(np.sign(serial), axis=0) != 0)):
            self.dm.kin.check_path(t_out, qo, what=f"{self.name}: the command")   # names the time and arm
        GP, GPd, GPdd = o0["GP"], o1["GP"], o2["GP"]
        p = p_r + mv_(GP, dL)
        v = v_r + mv_(GPd, dL) + mv_(GP, dLd)
        a = a_r + mv_(GPdd, dL) + 2 * mv_(GPd, dLd) + mv_(GP, dLdd)
        # joint forces: loop forces (platform side) and crank forces (crank side), rigid + elastic
        U3 = np.concatenate([Ua, Uv, Uq], axis=3)
        dRu = _lin_apply(U3, "rij,nrj->nri", ko, so, np.concatenate([bdd, bd, b], axis=2)).reshape(N, -1)
        dlam = _lin_apply(PdTu, "de,ne->nd", ko, so, dRu).reshape(N, n_rod, 3)
        lam3 = lam_rigid.reshape(N, n_rod, 3) + dlam
        tau = tau - np.einsum("nrxo,nrx->no", _lin_apply(stack("Gtau"), "rxoi,nri->nrxo", ko, so, b), dlam)
        dacom = (np.einsum("nrxi,nri->nrx", o0["Jloc"], bdd) + 2 * np.einsum("nrxi,nri->nrx", o1["Jloc"], bd)
                 + np.einsum("nrxi,nri->nrx", o2["Jloc"], b))
        fc = (fc_rigid.reshape(N, n_rod, 3) + self.rod_mass[None, :, None] * dacom - dlam)
        forces = self._joint_forces(fc, lam3)
        stretch = None
        if math.isfinite(self.rod_axial_stiffness_N_m):
            # each rod's chord stretched quasi-statically by its tension (the mean of its two ends' pulls along
            # it), rates by differences on the output stamps; onto P and the motors as the chord shortening
            u = lin(stack("rod_dir"))                                         # (N, 6, 3) crank -> platform
            tension = 0.5 * (np.einsum("nrx,nrx->nr", lam3, u) - np.einsum("nrx,nrx->nr", fc, u))
            dLs = tension / self.rod_axial_stiffness_N_m
            dLsd = np.gradient(dLs, t_out, axis=0) if N > 2 else np.zeros_like(dLs)
            dLsdd = np.gradient(dLsd, t_out, axis=0) if N > 2 else np.zeros_like(dLs)
            p = p + mv_(GP, dLs)
            v = v + mv_(GPd, dLs) + mv_(GP, dLsd)
            a = a + mv_(GPdd, dLs) + 2 * mv_(GPd, dLsd) + mv_(GP, dLsdd)
            tau = tau + mv_(o["Ha"], dLsdd) + mv_(o["Hv"], dLsd) + mv_(o["Hq"], dLs)
            stretch = dLs
        fric_info = {}
        if self.friction is not None:
            tau, forces, fric_info = self._friction(rows, (ko, so), t_out, Td_, Tdot, Tmd_, cols, dqo, b, bd,
                                                    tau, fc, lam3)
        # energy (kinetic + gravity, as Plant reports it): rigid, to first order in the bending
        energy = (0.5 * np.einsum("ni,ni->n", np.einsum("nij,nj->ni", o["Mm"], dqo), dqo) + o["Vg"]
                  + np.einsum("ni,ni->n", o["eT"], Bd) + np.einsum("ni,ni->n", o["eTdgT"], B)
                  + 0.5 * np.sum(_const_apply(Mm, "rij,nrj->nri", ko, bd) * bd, axis=(1, 2)))   # the bending's own
        # the assumption's checks
        max_bend = float(np.max(np.abs(X[..., :nb])))
        w2 = np.linalg.eigvals(np.linalg.solve(Mb[0], Kb[0]))
        f_low = float(np.sqrt(np.min(np.real(w2))) / (2 * np.pi))
        problems = []
        if max_bend > MAX_BENDING_RAD:
            problems.append(f"the rods bend by {max_bend:.3g} rad > {MAX_BENDING_RAD} rad")
        pc = max(r["platform_coupling"] for r in rows)
        if pc > MAX_PLATFORM_COUPLING:
            problems.append(f"the bending moves the platform to first order ({pc:.3g} m/rad)")
        if coupling > 1e-9:
            problems.append(f"the rods' elastic systems are coupled (relative {coupling:.3g})")
        axial = {}
        if stretch is not None:
            f_axial = float(self.flex.stats["free_free_axial_frequency_Hz"])
            if f_axial < MIN_AXIAL_FREQUENCY_RATIO * f_low:
                problems.append(f"the rods' axial modes ({f_axial:.3g} Hz) are not far above the robot's elastic "
                                f"ones ({f_low:.3g} Hz): their stretching is not quasi-static")
            axial = {"max_stretch_m": float(np.max(np.abs(stretch))), "free_free_axial_frequency_Hz": f_axial}
        info = {
            "n_steps": int(n_steps),
            "n_evaluations": int(len(rows)),
            "method": "linearised-flexible",
            "rtol": None,
            "max_closure_error_m": float(max(r["err"] for r in rows)),
            "energy_J": energy,
            "joint_forces_N": forces,
            "effects": {e.name: e.report() for e in self.effects},
            "assumption": ASSUMPTION + (AXIAL_ASSUMPTION if stretch is not None else ""),
            "flexible": {
                "problems": problems,
                "max_bending_angle_rad": max_bend,
                "max_chord_shortening_m": float(np.max(-dL)) if len(dL) else 0.0,
                "lowest_elastic_frequency_Hz": f_low,
                "node_spacing_s": float(nodes[1] - nodes[0]),
                "step_s": float(h),
                "platform_coupling_m_rad": pc,
                **axial,
                **fric_info,
            },
        }
        out = {"q": qo, "dq": dqo, "ddq": ddqo, "tau": tau, "p": p, "v": v, "a": a, "info": info, "bending_rad": b}
        if state_step is not None:          # the next chunk starts there
            out["state"] = X[state_step - first_step].copy()
        return out

    @staticmethod
    def _weights(dq, ddq) -> np.ndarray:
        """Weights of the load parts [1, ddq (3), dq0^2, dq1^2, dq2^2, dq0 dq1, dq0 dq2, dq1 dq2] (N, 10)."""
        return np.concatenate([np.ones((len(dq), 1)), ddq, dq**2, dq[:, :1] * dq[:, 1:2], dq[:, :1] * dq[:, 2:3],
                               dq[:, 1:2] * dq[:, 2:3]], axis=1)

    @staticmethod
    def _acc(X, Fg, Minv, Cm, Km, k, nb):
        b, bd = X[..., :nb], X[..., nb:]
        return _const_apply(Minv, "rij,nrj->nri", k, Fg - _const_apply(Cm, "rij,nrj->nri", k, bd)
                            - _const_apply(Km, "rij,nrj->nri", k, b))

    def _joint_forces(self, fc, lam3) -> np.ndarray:
        """(N, 12, 3) forces on the balls in dm.spherical order."""
        out = np.empty((fc.shape[0], len(self.sph_rod), 3))
        crank = self.sph_end == 1
        out[:, crank] = fc[:, self.sph_rod[crank]]
        out[:, ~crank] = lam3[:, self.sph_rod[~crank]]
        return out

    def _friction(self, rows, lin, t_out, Td_, Tdot, Tmd_, cols, dqo, b, bd, tau, fc, lam3):
        """Ball-joint friction on the linearised motion (the law and parameters of effects/friction.py).

        Relative angular velocities W (Tm dq + T b' + dT/dt b) at every stamp; joint forces as
        computed above plus friction's own feedback (FRICTION_PASSES; Plant: the loop gain is ~1e-3).
        """
        fr = self.friction
        par = fr.params
        dv, bv, mv = self.dv, self.bv, self.mv
        W = np.array([r["W"] for r in rows])                                  # (n, 12, 3, nv)
        WTm = W[..., mv] + W[..., dv] @ Tmd_[:, None]                         # (n, 12, 3, 3)
        rod = self.sph_rod
        WT = np.stack([W[:, j][..., dv] @ Td_[:, :, cols[r]] + W[:, j][..., bv[cols[r]]]
                       for j, r in enumerate(rod)], axis=1)                    # (n, 12, 3, 8)
        WTd = np.stack([W[:, j][..., dv] @ Tdot[:, :, cols[r]] for j, r in enumerate(rod)], axis=1)
        Wd = W[..., dv]                                                       # (n, 12, 3, 18)
        PW = -(Wd @ np.array([r["Pinv"] for r in rows])[:, None])              # (n, 12, 3, 18): lambda per torque
        (WTm_o,) = [o["WTm"] for o in _bundle(np.array([r["node_t"] for r in rows]), {"WTm": WTm}, t_out)]
        ko, so = lin
        w = (np.einsum("njxk,nk->njx", WTm_o, dqo)
             + _lin_apply(np.concatenate([WT, WTd], axis=3), "jxi,nji->njx", ko, so,
                          np.concatenate([bd, b], axis=2)[:, rod]))
        speed = np.linalg.norm(w, axis=2)
        with np.errstate(invalid="ignore", divide="ignore"):
            direction = np.where(speed[..., None] > 0.0, w / speed[..., None], 0.0)
        law = fr.coefficient(speed) * par["ball_radius_m"] * np.tanh(speed / par["regularisation_velocity_rad_s"])
        N = len(dqo)
        dlam = np.zeros_like(lam3)
        changes = []
        for _ in range(FRICTION_PASSES):
            forces = self._joint_forces(fc - dlam, lam3 + dlam)
            torques = -(law * np.linalg.norm(forces, axis=2))[..., None] * direction     # (N, 12, 3)
            new = _lin_apply(PW, "jxd,njx->nd", ko, so, torques).reshape(N, -1, 3)     # -Phi_d^-T W_d^T torques
            changes.append(float(np.max(np.abs(new - dlam))))
            dlam = new
        forces = self._joint_forces(fc - dlam, lam3 + dlam)
        tau = tau - np.einsum("njxk,njx->nk", WTm_o, torques)
        return tau, forces, {"friction_last_pass_change_N": changes[-1],
                             "friction_elastic_coupling": "friction torques load the motors and the joints; "
                                                          "their effect on the bending is left out"}


def build_effects_like(effects: Sequence[Effect]) -> list[Effect]:
    """Fresh copies of ``effects`` (same classes and parameters), for a fallback run."""
    return [type(e)(dict(e.params)) for e in effects]
