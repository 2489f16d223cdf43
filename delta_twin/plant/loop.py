"""The dynamics plant: the Delta robot following a prescribed motor motion, with effects.

The plant loop, in one place (``Plant._evaluate``): at time t the command gives the motor
angles, rates and accelerations; Pinocchio gives the mass matrix M, the bias forces h, the
Jacobians and the drift accelerations of the 12 spherical joints; every effect adds its
generalized force f; then the accelerations a_u of the free coordinates and the loop forces
lambda solve

    [ M_uu  -J_u^T ] [ a_u    ]   [ f_u - h_u - M_um a_m                ]
    [ J_u     0    ] [ lambda ] = [ -gamma - J_m a_m - 2 w e' - w^2 e   ]   (Baumgarte, w = baumgarte_rad_s)

and the driving torques follow from the motor rows,
T = M_mu a_u + M_mm a_m + h_m - f_m - J_m^T lambda.  Without loop constraints (clearance) the
KKT system reduces to M_uu a_u = f_u - h_u - M_um a_m.  Joint reaction forces (for friction)
are lambda at the platform-side balls and the force the crank transmits at the crank-side
balls (Pinocchio's RNEA with lambda as external forces); friction depends on them and they on
friction, so the solve runs three times: without joint forces, then twice with the forces of
the previous pass (the loop gain is about 1e-3: converged to 1e-6, and the right-hand side
depends on the state alone).

Why not Pinocchio's ``constraintDynamics``: the motors' motion is prescribed (as in the
paper), so the motor coordinates leave the unknowns and their torques become outputs; the
partitioned KKT system above does that with Pinocchio's CRBA, RNEA and frame Jacobians.

The state [q_u, v_u] is integrated by one of scipy's error-controlled ``OdeSolver`` classes
(method, rtol, atol and max_step from ``simulation`` in config), stepped one step at a time
(``Plant.stream``): each step's dense output gives the outputs at the output times it covers,
as soon as it is taken, so a node can publish them while the run goes on. ``run`` collects the
stream; its outputs equal solve_ivp's dense solution on the same stamps.
"""
from __future__ import annotations

import time
from typing import Callable, Iterator, Protocol, Sequence

import numpy as np
import pinocchio as pin
from scipy.linalg import lapack
from scipy.integrate import BDF, DOP853, LSODA, RK23, RK45, Radau, cumulative_simpson

from delta_twin.core.robot import RobotParams
from delta_twin.effects import build_effects
from delta_twin.core.settings import Config, SimulationSettings
from delta_twin.effects.base import Effect, ModelSpec, PlantState, StartContext
from delta_twin.core.errors import SimulationError
from delta_twin.core.kinematics import DeltaKinematics
from delta_twin.plant.flexible import FlexiblePlant, build_effects_like, flexible_path_applies, stretching_rods
from delta_twin.plant.kinematic import KinematicAnalysis
from delta_twin.plant.model import DeltaModel
from delta_twin.core.results import PlantResult
from delta_twin.core.trajectory import JointCommand, QuinticTrajectory, SampledCommand

LWA = pin.LOCAL_WORLD_ALIGNED
#: the integrators of simulation.method (scipy's OdeSolver classes, as solve_ivp names them)
SOLVERS = {"RK45": RK45, "RK23": RK23, "DOP853": DOP853, "Radau": Radau, "BDF": BDF, "LSODA": LSODA}
#: CHOSEN: the command's path is checked against the workspace at 2 kHz (a 0.5 ms grid: the
#: paper's motion moves less than 0.4 degree per sample)
PATH_CHECK_RATE_HZ = 2000.0
#: simulation.analysis: kinematic (rigid robot, ideal joints: no integration), linearised (elastic rods:
#: the rigid motion plus the bending linearised about it, plant/flexible.py), compiled (clearance: the same
#: equations and RK45 as dynamic, compiled, plant/compiled.py), dynamic (integrated: the reference), auto
ANALYSES = ("auto", "kinematic", "linearised", "compiled", "dynamic")
#: CHOSEN: stamps the kinematic analysis solves at once when streaming (a node publishes the first of
#: 64 samples about a millisecond after the command arrives; the batch run solves all stamps at once)
KINEMATIC_CHUNK = 64


class MotorCommand(Protocol):
    def evaluate(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


class Plant:
    """Pinocchio-based plant: robot from config, effects switched on by config (see module docstring)."""

    def __init__(self, robot: RobotParams, effects: Sequence[Effect] = (),
                 simulation: SimulationSettings | None = None, name: str = "reference"):
        """The plant of ``robot`` with ``effects`` (built, in evaluation order), solved as
        ``simulation`` says. The start pose comes from the command it runs (``run``)."""
        if simulation is None:
            raise SimulationError(f"{name}: the plant needs its simulation settings (rtol, atol, max_step_s, output rate)")
        self.robot = robot
        self.effects = list(effects)
        self.simulation = simulation
        self.spec = ModelSpec(self.robot)
        for effect in self.effects:
            effect.configure(self.spec)
        self.rtol = simulation.rtol
        self.atol = simulation.atol
        self.max_step = simulation.max_step_s
        self.method = simulation.method
        self.baumgarte = simulation.baumgarte_rad_s
        self.output_rate_hz = simulation.output_rate_hz
        self.settle_s = simulation.settle_s
        self.name = name
        self.kin = DeltaKinematics(robot)
        self.n_evaluations = 0
        self.analysis = self._choose_analysis(simulation.analysis)
        self.kinematic = (KinematicAnalysis(robot, self.effects, self.spec.payload_mass_delta_kg)
                          if self.analysis == "kinematic" else None)
        self.linearised = (FlexiblePlant(robot, self.effects, simulation, name, fallback=self._run_dynamic)
                           if self.analysis == "linearised" else None)
        self._dm: DeltaModel | None = None
        self.compiled = None
        if self.analysis in ("dynamic", "compiled"):
            self._build()
        if self.analysis == "compiled":
            from delta_twin.plant.compiled import CompiledDynamics

            self.compiled = CompiledDynamics(self)

    def kinematic_obstacle(self) -> str | None:
        """Why the kinematic analysis cannot solve this plant (None: it can): the model is not rigid
        with ideal joints, or an effect has no ``rigid_loads``."""
        if self.spec.clearance:
            return "clearance frees the balls in their sockets (the motion is no longer fixed by the motors)"
        if self.spec.rod_element_lengths_m and len(self.spec.rod_element_lengths_m) > 1:
            return "elastic rods add coordinates of their own (the motion is no longer fixed by the motors)"
        for effect in self.effects:
            if not effect.in_kinematic_analysis():
                return f"effect '{effect.name}' has no rigid_loads (it needs the dynamic analysis)"
        return None

    def _choose_analysis(self, wanted: str) -> str:
        """``simulation.analysis``: auto (kinematic where it applies, else linearised where it applies, else
        dynamic), kinematic, linearised or dynamic."""
        if wanted not in ANALYSES:
            raise SimulationError(f"{self.name}: simulation.analysis '{wanted}' is not one of {', '.join(ANALYSES)}")
        obstacle = self.kinematic_obstacle()
        if wanted == "kinematic" and obstacle:
            raise SimulationError(f"{self.name}: simulation.analysis 'kinematic' cannot solve this plant: {obstacle}; "
                                  "use 'auto' or 'dynamic'")
        flexible_ok, why = flexible_path_applies(self.effects)
        if self.spec.clearance:
            flexible_ok, why = False, "clearance frees the balls in their sockets"
        if wanted == "linearised" and not flexible_ok:
            raise SimulationError(f"{self.name}: simulation.analysis 'linearised' cannot solve this plant: {why}; "
                                  "use 'auto' or 'dynamic'")
        not_compiled = compiled_obstacle(self)
        if wanted == "compiled" and not_compiled:
            raise SimulationError(f"{self.name}: simulation.analysis 'compiled' cannot solve this plant: {not_compiled}; "
                                  "use 'auto' or 'dynamic'")
        if wanted == "auto":
            if flexible_ok and stretching_rods(self.effects):
                return "dynamic"        # the linearised path condenses the stretch (an approximation): asked, not chosen
            if obstacle and not flexible_ok and not not_compiled:
                return "compiled"       # the same equations and integrator as dynamic, compiled (plant/compiled.py)
            return "kinematic" if not obstacle else ("linearised" if flexible_ok else "dynamic")
        return wanted

    def _run_dynamic(self, command, t_out=None, progress=None) -> PlantResult:
        """The same plant integrated (the reference solution): where a faster analysis's assumption fails."""
        dynamic = Plant(self.robot, build_effects_like(self.effects), self.simulation.replace(analysis="dynamic"),
                        self.name)
        return dynamic.run(command, t_out, progress)

    @property
    def dm(self) -> DeltaModel:
        """The Pinocchio model of the dynamic analysis (built on first use: the kinematic analysis needs none)."""
        if self._dm is None:
            self._build()
        return self._dm

    def _build(self) -> None:
        self._dm = DeltaModel(self.spec)    # assembled at q = 0; run() re-assembles where the command starts
        for effect in self.effects:
            effect.bind(self._dm)
        m = self._dm.model
        self._data = m.createData()
        self._rnea_data = m.createData()
        self._mv, self._uv = self._dm.motor_v, self._dm.u_v
        self._nu = len(self._uv)
        self._zeros = np.zeros(m.nv)
        self._needs_forces = any(e.uses_joint_forces for e in self.effects)
        self._flexible = any(len(rod.joint_ids) > 1 for rod in self._dm.rods)
        self._prepare_indices()
        # friction depends on the joint forces and they on friction: start from no joint force (the
        # frictionless solve) and repeat twice; the loop gain is about 1e-3, so this converges to 1e-6,
        # and the right-hand side stays a function of the state alone (no memory of earlier calls)
        self._passes = 3

    @classmethod
    def from_config(cls, cfg: Config) -> "Plant":
        """The plant a Config describes: its robot, the effects it switches on, its simulation settings."""
        return cls(cfg.robot, build_effects(cfg), cfg.simulation, cfg.scenario_name)

    # -- one evaluation of the equations of motion -------------------------------------------
    def _prepare_indices(self) -> None:
        """Index arrays computed once: the 24 ball and socket frames, the KKT blocks."""
        m, dm = self.dm.model, self.dm
        frames = [sj.ball_frame for sj in dm.spherical] + [sj.socket_frame for sj in dm.spherical]
        self._lower = np.tril_indices(m.nv, -1)
        self._frames = frames
        self._frames_index = np.array(frames, dtype=int)
        self._closure_idx = np.array([dm.spherical.index(c) for c in dm.closures], dtype=int)
        self._closure_frames = [c.ball_frame for c in dm.closures]
        self._closure_parents = [m.frames[c.ball_frame].parentJoint for c in dm.closures]
        uv, mv = self._uv, self._mv
        self._ix_uu, self._ix_um = np.ix_(uv, uv), np.ix_(uv, mv)
        self._ix_mu, self._ix_mm = np.ix_(mv, uv), np.ix_(mv, mv)

    def _frame_jacobians(self, d) -> tuple[np.ndarray, np.ndarray]:
        """Positions (n, 3) and LOCAL_WORLD_ALIGNED Jacobians (n, 6, nv) of the ball and socket frames."""
        m = self.dm.model
        # every frame's translation, then the 24 picked: indexing d.oMf frame by frame costs more (measured:
        # 61 against 75 us for both arrays; building the Jacobians from data.J instead saved nothing)
        pos = np.array([placement.translation for placement in d.oMf])[self._frames_index]
        J = np.array([pin.getFrameJacobian(m, d, f, LWA) for f in self._frames])
        return pos, J

    def _evaluate(self, t: float, y: np.ndarray, command: MotorCommand, full: bool = False):
        dm, m, d = self.dm, self.dm.model, self._data
        mv, uv, nu = self._mv, self._uv, self._nu
        qm, dqm, ddqm = command.evaluate(t)
        q = np.empty(m.nq)
        v = np.empty(m.nv)
        q[mv], v[mv] = qm, dqm
        q[uv], v[uv] = y[:nu], y[nu:]
        # crba and nle overwrite kinematic quantities in data: call them before the kinematics
        M = pin.crba(m, d, q).copy()
        M[self._lower] = M.T[self._lower]          # crba fills the upper triangle only
        h = pin.nonLinearEffects(m, d, q, v).copy()
        pin.forwardKinematics(m, d, q, v, self._zeros)
        pin.computeJointJacobians(m, d)
        pin.updateFramePlacements(m, d)
        n_sj = len(dm.spherical)
        pos, J = self._frame_jacobians(d)
        state = PlantState(t, q, v, dm, J[:n_sj], J[n_sj:], pos[:n_sj], pos[n_sj:], np.zeros((n_sj, 3)))
        idx = self._closure_idx
        closures = len(idx) > 0
        M_uu, M_um = M[self._ix_uu], M[self._ix_um]
        if closures:
            Jc = (state.J_ball[idx, :3] - state.J_socket[idx, :3]).reshape(-1, m.nv)
            sj = dm.spherical
            gamma = np.concatenate([
                pin.getFrameClassicalAcceleration(m, d, sj[i].ball_frame, LWA).linear
                - pin.getFrameClassicalAcceleration(m, d, sj[i].socket_frame, LWA).linear for i in idx])
            err = (state.p_ball[idx] - state.p_socket[idx]).ravel()
            derr = Jc @ v
            w = self.baumgarte
            rhs_c = -gamma - Jc[:, mv] @ ddqm - 2 * w * derr - w * w * err
            n_c = len(rhs_c)
            K = np.empty((nu + n_c, nu + n_c))
            K[:nu, :nu] = M_uu
            K[:nu, nu:] = -Jc[:, uv].T
            K[nu:, :nu] = Jc[:, uv]
            K[nu:, nu:] = 0.0
            lu, piv, info = lapack.dgetrf(K)       # LAPACK itself: scipy's lu_factor wrapper costs more than it
            if info > 0:                            # (the same routine, the same figures to the bit)
                raise np.linalg.LinAlgError(f"the loop equations are singular at t = {t:.6f} s (a singular pose)")
        else:
            chol, info = lapack.dpotrf(M_uu, lower=0, clean=0)
            if info > 0:
                raise np.linalg.LinAlgError(f"the mass matrix is not positive definite at t = {t:.6f} s")
        passes = self._passes if (self._needs_forces and closures) else 1
        for _ in range(passes):
            f = np.zeros(m.nv)
            for effect in self.effects:
                f += effect.generalized_force(state)
            rhs_u = f[uv] - h[uv] - M_um @ ddqm
            if closures:
                sol = lapack.dgetrs(lu, piv, np.concatenate([rhs_u, rhs_c]))[0]
                a_u, lam = sol[:nu], sol[nu:].reshape(-1, 3)
                state.joint_forces = self._reactions(q, v, a_u, ddqm, lam, idx, all_joints=full)
            else:
                a_u, lam = lapack.dpotrs(chol, rhs_u, lower=0)[0], None
        self.n_evaluations += 1
        dy = np.concatenate([y[nu:], a_u])
        if not np.isfinite(dy.sum()):           # a NaN or an infinity anywhere makes the sum one
            bad = int(np.argmax(~np.isfinite(dy)))
            raise SimulationError(f"{self.name}: the equations of motion gave a non-finite value at t = {t:.6f} s "
                                  f"(state index {bad}); the run diverged")
        if not full:
            return dy
        tau = M[self._ix_mu] @ a_u + M[self._ix_mm] @ ddqm + h[mv] - f[mv]
        if closures:
            tau -= Jc[:, mv].T @ lam.ravel()
        a = np.empty(m.nv)
        a[mv], a[uv] = ddqm, a_u
        pin.forwardKinematics(m, d, q, v, a)
        pin.updateFramePlacements(m, d)
        tool = dm.tool_frame
        out = {
            "tau": tau,
            "p": d.oMf[tool].translation.copy(),
            "v": pin.getFrameVelocity(m, d, tool, LWA).linear.copy(),
            "a": pin.getFrameClassicalAcceleration(m, d, tool, LWA).linear.copy(),
            "q": qm, "dq": dqm, "ddq": ddqm,
            "energy": 0.5 * v @ M @ v + pin.computePotentialEnergy(m, d, q),
            "joint_forces": state.joint_forces,
            "closure_error": float(np.max(np.abs(err))) if closures else 0.0,
            # the bodies, for drawing (core.drawing): ball and socket centres, a flexible rod's joints
            "balls": pos[:n_sj].copy(), "sockets": pos[n_sj:].copy(),
        }
        if self._flexible:
            out["rod_nodes"] = np.array([[d.oMi[j].translation for j in rod.joint_ids] + [pos[2 * i + 1]]
                                         for i, rod in enumerate(dm.rods)])
        return dy, out

    def _reactions(self, q, v, a_u, ddqm, lam, idx, all_joints=False) -> np.ndarray:
        """Forces on the balls: lambda at the closed joints, the crank's force at the crank-side balls."""
        forces = np.zeros((len(self.dm.spherical), 3))
        sj = self.dm.spherical
        for i, f in zip(idx, lam):
            forces[i] = f
        if not (self._needs_forces or all_joints):
            return forces
        m, d = self.dm.model, self._rnea_data
        a = np.empty(m.nv)
        a[self._mv], a[self._uv] = ddqm, a_u
        fext = pin.StdVec_Force()
        for _ in range(m.njoints):
            fext.append(pin.Force.Zero())
        pin.framesForwardKinematics(m, d, q)
        frames, parents = self._closure_frames, self._closure_parents
        # the moments about the origin of every loop force at once (one np.cross, not one per joint)
        moments = np.cross(np.array([d.oMf[fr].translation for fr in frames]), lam)
        for f, n, parent in zip(lam, moments, parents):
            fext[parent] += d.oMi[parent].actInv(pin.Force(f, n))
        pin.rnea(m, d, q, v, a, fext)
        for i, s in enumerate(sj):
            if s.tree_joint is not None:
                forces[i] = d.oMi[s.tree_joint].rotation @ d.f[s.tree_joint].linear
        return forces

    def _ideal_statics(self, q_motor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Joint forces on the balls [N] and ball centres [m] of the ideal robot held at rest at q_motor."""
        ideal = Plant(self.robot, (), self.simulation.replace(analysis="dynamic"), f"{self.name} (ideal)")
        ideal.dm.q_start = ideal.dm.assemble(np.asarray(q_motor, dtype=float))
        nu = len(ideal._uv)
        y = np.concatenate([ideal.dm.q_start[ideal._uv], np.zeros(nu)])
        _, out = ideal._evaluate(0.0, y, _Hold(ideal.dm.q_start[ideal._mv]), full=True)
        m, d = ideal.dm.model, ideal.dm.data
        pin.framesForwardKinematics(m, d, ideal.dm.q_start)
        positions = np.array([d.oMf[sj.ball_frame].translation for sj in ideal.dm.spherical])
        return out["joint_forces"], positions

    def start_state(self, command: MotorCommand, t0: float) -> np.ndarray:
        """State [q_u, v_u] at t0 where the command starts, after every effect's ``initial_state``.

        The robot is assembled at the command's motor angles at t0, at rest or moving with its
        rates there (loop-consistent rod and platform rates).
        """
        q0_motor, dq0_motor, _ = command.evaluate(t0)
        if not np.allclose(q0_motor, self.dm.q_start[self._mv], rtol=0.0, atol=1e-12):
            self.dm.q_start = self.dm.assemble(np.asarray(q0_motor, dtype=float))
        y0 = np.concatenate([self.dm.q_start[self._uv], self.dm.consistent_velocity(self.dm.q_start, dq0_motor)])
        start = StartContext(self.dm.q_start.copy(), lambda: self._ideal_statics(self.dm.q_start[self._mv]))
        for effect in self.effects:
            y0 = effect.initial_state(y0, start)
        return y0

    def check_reachable(self, command: MotorCommand, t0: float, t1: float) -> None:
        """Refuse a command whose path leaves the workspace, before any integration (it would crawl there).

        Checked with the closed-form kinematics at PATH_CHECK_RATE_HZ and at the command's own samples.
        """
        n = max(2, int(np.ceil((t1 - t0) * PATH_CHECK_RATE_HZ)) + 1)
        t = np.linspace(t0, t1, n)
        if isinstance(command, SampledCommand):
            t = np.union1d(t, command.command.t[(command.command.t >= t0) & (command.command.t <= t1)])
        q = _command_samples(command, t)[0]
        self.kin.check_path(t, q, what=f"{self.name}: the command")

    def evaluate(self, t: float, y: np.ndarray, command: MotorCommand):
        """One evaluation at (t, y) with every output: (dy/dt, {tau, p, v, a, q, dq, ddq, energy, joint_forces, ...})."""
        return self._evaluate(t, y, command, full=True)

    # -- a whole run -------------------------------------------------------------------------
    def _prepare(self, command, t_out):
        """(command as a MotorCommand, output stamps, t_start, t_end) of a run."""
        if isinstance(command, JointCommand):
            t_out = command.t if t_out is None else t_out
            command = SampledCommand(command)
        t_start = float(getattr(command, "t0", 0.0))
        t_end = float(getattr(command, "t1", getattr(command, "duration_s", 0.0)))
        if t_out is None:
            n = int(round((t_end - t_start) * self.output_rate_hz)) + 1
            t_out = np.linspace(t_start, t_end, n)
        t_out = np.asarray(t_out, dtype=float)
        if len(t_out) > 1 and np.any(np.diff(t_out) < 0):
            raise SimulationError(f"{self.name}: output stamps must be in increasing order")
        return command, t_out, t_start, t_end

    def stream(self, command, t_out: np.ndarray | None = None,
               progress: Callable[[float, float], None] | None = None) -> Iterator[tuple[float, dict]]:
        """The run as it is computed: (t, outputs) at each output stamp, as soon as the integrator has passed it.

        Steps scipy's OdeSolver (the method of ``simulation.method``) one step at a time and
        samples each step's dense output at the stamps it covers, so the first outputs come
        after the first step, not after the whole run (the ``plant`` node publishes them at once).
        ``run`` is built on it. Outputs as in ``evaluate`` (tau, p, v, a, q, dq, ddq, energy,
        joint_forces, closure_error); after the last one, ``self.last_stream_info`` holds the
        integrator's statistics.
        """
        for batch in self.stream_batches(command, t_out, progress):
            yield from batch

    def stream_batches(self, command, t_out: np.ndarray | None = None,
                       progress: Callable[[float, float], None] | None = None) -> Iterator[list[tuple[float, dict]]]:
        """``stream`` in the batches the analysis computes at once: a chunk of the kinematic analysis
        (KINEMATIC_CHUNK stamps) or of the linearised flexible path (20-40 ms of motion), the stamps of one
        integrator step (a process that sends the rows on sends a batch at a time: plant.ahead)."""
        if self.linearised is not None:      # stepped in chunks (plant.flexible: the first after ~15 ms of work)
            yield from self.linearised.stream_batches(command, t_out, progress)
            self.last_stream_info = self.linearised.last_stream_info
            return
        command, t_out, t_start, t_end = self._prepare(command, t_out)
        self.check_reachable(command, t_start - self.settle_s, t_end)
        if self.kinematic is not None:
            yield from self._stream_kinematic(command, t_out, t_end, progress)
            return
        y0 = self.start_state(command, t_start - self.settle_s)
        if self.compiled is not None and self.compiled.follows(command):
            yield from self.compiled.stream_batches(self, command, y0, t_start - self.settle_s, t_end, t_out, progress)
            self.last_stream_info = self.compiled.last_stream_info
            return
        self.n_evaluations = 0
        budget = self.simulation.evaluation_budget_per_s * (t_end - t_start + self.settle_s)

        def fun(t, y):
            if progress is not None:
                progress(t, t_end)
            if self.n_evaluations > budget:
                raise SimulationError(
                    f"{self.name}: the integrator is crawling: {self.n_evaluations} evaluations by t = {t:.6f} s "
                    f"of {t_end:.6f} s (budget {self.simulation.evaluation_budget_per_s:.3g} per simulated second, "
                    "simulation.evaluation_budget_per_s); likely causes: an effect diverging (check its parameters), "
                    "a contact too stiff for the tolerances, or a pose near a singularity")
            return self._evaluate(t, y, command)

        solver_class = SOLVERS.get(self.method)
        if solver_class is None:
            raise SimulationError(f"{self.name}: simulation.method '{self.method}' is not one of "
                                  f"{', '.join(SOLVERS)}")
        # a stamp on a step boundary belongs to the step before it, except for BDF and LSODA
        # (as scipy's OdeSolution decides, so that run() equals solve_ivp's dense solution)
        after = solver_class in (BDF, LSODA)
        t0 = t_start - self.settle_s
        i, n, steps = 0, len(t_out), 1
        try:
            solver = solver_class(fun, t0, y0, t_end, rtol=self.rtol, atol=self.atol, max_step=self.max_step)
            while solver.status == "running":
                message = solver.step()
                if solver.status == "failed":
                    raise SimulationError(f"{self.name}: integration stopped at t = {solver.t:.6f} s: {message}")
                steps += 1
                dense = solver.dense_output()
                last = solver.status == "finished"
                # the last step also serves stamps past t_end (extrapolated, as OdeSolution does)
                j = i
                while j < n and (t_out[j] < solver.t or last or (t_out[j] == solver.t and not after)):
                    j += 1
                if j > i:                   # the step's stamps in one call, as OdeSolution evaluates them
                    Y = dense(t_out[i:j])
                    yield [(float(t_out[k]), self._output(float(t_out[k]), Y[:, k - i], command)) for k in range(i, j)]
                    i = j
        except SimulationError:
            raise
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise SimulationError(f"{self.name}: integration failed: {exc}") from exc
        self.last_stream_info = {"n_steps": steps, "n_evaluations": int(self.n_evaluations)}
        if self.compiled is not None:       # a command the kernel cannot evaluate: the reference path stepped it
            self.last_stream_info["analysis"] = "dynamic"

    # -- the kinematic analysis (rigid robot, ideal joints): no integration ----------------------------
    def _solve_kinematic(self, command, t: np.ndarray) -> dict:
        """Every output at the stamps t at once (plant.kinematic), as arrays over the samples."""
        out = self.kinematic.solve(t, *_command_samples(command, t))
        self.n_evaluations += len(t)
        if not all(np.all(np.isfinite(out[k])) for k in ("tau", "p", "joint_forces")):
            raise SimulationError(f"{self.name}: the kinematic analysis gave a non-finite value (a singular pose?)")
        return out

    def _stream_kinematic(self, command, t_out, t_end, progress) -> Iterator[list[tuple[float, dict]]]:
        """``stream_batches`` for the kinematic analysis: the stamps in chunks of KINEMATIC_CHUNK, each solved at once."""
        self.n_evaluations = 0
        for i in range(0, len(t_out), KINEMATIC_CHUNK):
            t = t_out[i:i + KINEMATIC_CHUNK]
            yield self.rows_at(t, *_command_samples(command, t))
            if progress is not None:
                progress(float(t[-1]), t_end)
        self.last_stream_info = {"n_steps": 0, "n_evaluations": int(self.n_evaluations)}

    def rows_at(self, t: np.ndarray, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> list[tuple[float, dict]]:
        """(t, outputs) at the stamps t [s] for the motor motion q, dq, ddq (N, 3) given there, as ``stream``
        yields them: the kinematic analysis solves each stamp on its own (no state), so a caller may feed
        the motion as it arrives (``twin.follow``: the twin following measured angles)."""
        if self.kinematic is None:
            raise SimulationError(f"{self.name}: outputs at given stamps need the kinematic analysis (this plant "
                                  f"is solved by its {self.analysis} analysis)")
        out = self.kinematic.solve(np.asarray(t, dtype=float), q, dq, ddq)
        self.n_evaluations += len(t)
        if not all(np.all(np.isfinite(out[k])) for k in ("tau", "p", "joint_forces")):
            raise SimulationError(f"{self.name}: the kinematic analysis gave a non-finite value (a singular pose?)")
        keys = _ROW_KEYS + ("balls", "sockets")
        return [(float(tj), {**{key: out[key][j] for key in keys}, "closure_error": 0.0}) for j, tj in enumerate(t)]

    def drawn_bodies(self, row: dict) -> dict:
        """``row`` with its bodies for drawing (core.drawing.RobotPose.from_row: balls, sockets, rod_nodes): the
        row's own where the analysis gives them; the linearised path's bent rods computed here (a few
        Pinocchio calls: for the rows drawn, not every row); else the row as it is (the rigid closed form)."""
        if "bending_rad" in row and "rod_nodes" not in row and self.linearised is not None:
            return {**row, **self.linearised.bodies_at(row["q"], row["bending_rad"])}
        return row

    def _output(self, t: float, y: np.ndarray, command) -> dict:
        row = self._evaluate(t, y, command, full=True)[1]
        if row["closure_error"] > 1e-6:
            raise SimulationError(f"{self.name}: loop closure opened by {row['closure_error']:.3e} m at "
                                  f"t = {t:.6f} s; tighten rtol/atol")
        return row

    def run(self, command, t_out: np.ndarray | None = None,
            progress: Callable[[float, float], None] | None = None) -> PlantResult:
        """Integrate over the command; outputs at t_out (default: the command's own stamps or the output rate)."""
        wall0 = time.perf_counter()
        if self.linearised is not None:
            result = self.linearised.run(command, t_out, progress)
            result.info.setdefault("analysis", "linearised")
            return result
        if self.kinematic is not None:       # every stamp at once: no rows to build
            command, t_out, t_start, t_end = self._prepare(command, t_out)
            self.check_reachable(command, t_start - self.settle_s, t_end)
            self.n_evaluations = 0
            out = self._solve_kinematic(command, t_out)
            if progress is not None:
                progress(t_end, t_end)
            self.last_stream_info = {"n_steps": 0, "n_evaluations": int(self.n_evaluations)}
            return self._result(t_out, out, 0.0, time.perf_counter() - wall0)
        samples = list(self.stream(command, t_out, progress))
        return self.result(samples, time.perf_counter() - wall0)

    def result(self, samples: Sequence[tuple[float, dict]], wall_time_s: float = float("nan")) -> PlantResult:
        """The PlantResult of a streamed run: its (t, outputs) samples, in order."""
        t_out = np.array([t for t, _row in samples])
        rows = [row for _t, row in samples]
        keys = _ROW_KEYS + tuple(k for k in _BODY_KEYS if k in rows[0])
        stack = {k: np.array([r[k] for r in rows]) for k in keys}
        return self._result(t_out, stack, max(r["closure_error"] for r in rows), wall_time_s)

    def _result(self, t_out, stack: dict, closure_error: float, wall_time_s: float) -> PlantResult:
        bodies = {f"{k}_m": stack[k] for k in _BODY_KEYS if k in stack}     # for drawing (core.drawing)
        stack = {k: stack[k] for k in _ROW_KEYS}
        info = {
            "wall_time_s": wall_time_s,
            "n_steps": self.last_stream_info["n_steps"],
            "n_evaluations": self.last_stream_info["n_evaluations"],
            "method": self.method,
            "analysis": self.last_stream_info.get("analysis", self.analysis),
            "rtol": self.rtol,
            "max_closure_error_m": closure_error,
            "energy_J": stack.pop("energy"),
            "joint_forces_N": stack.pop("joint_forces"),
            "effects": {e.name: e.report() for e in self.effects},
            **bodies,
        }
        return PlantResult(t=t_out, scenario=self.name, info=info, **stack)


#: the outputs of every sample (besides the closure error), in PlantResult and in every streamed row
_ROW_KEYS = ("q", "dq", "ddq", "tau", "p", "v", "a", "energy", "joint_forces")
#: the bodies' positions [m] where a plant gives them (ball and socket centres (12, 3), a flexible rod's
#: joints), kept in PlantResult.info as KEY_m for drawing (core.drawing)
_BODY_KEYS = ("balls", "sockets", "rod_nodes")


def compiled_obstacle(plant) -> str | None:
    """Why the compiled kernel (plant/compiled.py) cannot integrate ``plant`` (None: it can); asked before the
    model is built, here rather than there so that choosing an analysis does not import numba (0.4 s)."""
    if not plant.spec.clearance:
        return "the kernel integrates the models without loop constraints (clearance) only"
    if plant.method != "RK45":
        return f"the kernel integrates with RK45 only (simulation.method is {plant.method})"
    for effect in plant.effects:
        if type(effect).compiled_terms is Effect.compiled_terms and not effect.acts_on_measurement:
            return f"effect '{effect.name}' has no compiled_terms (its force is known to the reference path only)"
    return None


def _command_samples(command, t: np.ndarray):
    """q, dq, ddq (N, 3) of a command at the stamps t: at once where the command can, else stamp by stamp."""
    many = getattr(command, "evaluate_many", None)
    if many is not None:
        return many(np.asarray(t, dtype=float))
    rows = [command.evaluate(float(ti)) for ti in t]
    return tuple(np.array([r[i] for r in rows]) for i in range(3))


class _Hold:
    """A command that holds the motors still at q [rad]."""

    def __init__(self, q):
        self.q = np.asarray(q, dtype=float)

    def evaluate(self, t):
        return self.q, np.zeros(3), np.zeros(3)


def simulate(cfg: Config, command=None, t_out=None, progress=None) -> PlantResult:
    """Run the plant of ``cfg`` over ``command`` (default: the config's quintic trajectory)."""
    plant = Plant.from_config(cfg)
    if command is None:
        command = QuinticTrajectory.from_config(cfg)
    return plant.run(command, t_out=t_out, progress=progress)


def energy_balance_rel_error(result: PlantResult) -> float:
    """max_t |integral(sum T_k dq_k/dt) - (E(t) - E(0))| / max_t |E(t) - E(0)| (ideal model: work = energy).

    The work is integrated with Simpson's rule (scipy), so that the quadrature's own error (about 1e-11 at
    10 kHz) stays far below what the check looks for (the trapezoid's was 7e-7)."""
    power = np.einsum("ij,ij->i", result.tau, result.dq)
    work = cumulative_simpson(power, x=result.t, initial=0.0)
    dE = result.info["energy_J"] - result.info["energy_J"][0]
    return float(np.max(np.abs(work - dE)) / np.max(np.abs(dE)))
