"""Per-sample minimisation of the DIA objective: Gauss-Newton steps with an OSQP fallback.

Each iteration takes the Gauss-Newton step s = -H^-1 grad h (H = 2 J^T J). It is accepted when H is
positive definite, s is a descent direction inside the box bounds and the Armijo condition holds on
the true h. Otherwise the fallback solves the convexified, box-constrained QP

    min_s 1/2 s^T (H + lambda I) s + grad^T s   s.t.  l <= s <= u

and runs a backtracking Armijo line search on the true h along it. The QP is solved exactly by a
compiled primal active-set method (``_kernels.box_qp``; eight variables, a few microseconds); OSQP
(set up once with a fixed sparsity pattern, then only updated and warm-started) solves it where that
method gives up, and for every fallback with ``fallback_qp="osqp"``. A test holds the two equal. The box holds |kappa| <= kappa_max, the
linearised |alpha| <= alpha_max, the steer within its aim room of the ideal angle, the steer rate
|delta - delta_prev| <= rate * Ts and a trust region. Hence h never increases across an accepted step
and z stays within its bounds. A steer angle outside its aim room (the ideal angle jumped, at rest)
starts the sample a rate step nearer it and cannot move away: it turns towards it at the rate limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import osqp
import scipy.sparse as sp

from agv_vehicle.bound_kernel import BoundKernel

from . import _kernels
from .objective import DELTA, N_Z, DiaObjective, Evaluation, SampleContext


AIM_MARGIN = math.radians(1.0)   # the steer's room off its ideal angle beyond atan(alpha_max) [rad]
FALLBACK_QP_SOLVERS = ("active_set", "osqp")
ACTIVE_SET_ITERATIONS = 4 * N_Z + 8   # the active-set method's cap (it needs at most a few per bound)


@dataclass(frozen=True)
class SolverSettings:
    max_iterations: int = 3
    tolerance: float = 1e-3          # on max |s_i| / scale_i
    kappa_scale: float = 0.06
    delta_scale: float = 0.12
    kappa_max: float = 0.08          # a little past the longitudinal peak slip (0.06)
    alpha_max: float = 0.16          # a little past the lateral peak slip (tan 7 deg = 0.123)
    steer_rate: float = 10.0         # [rad/s]
    trust_kappa: float = 0.05        # per-iteration trust region
    trust_delta: float = 0.3         # [rad]
    armijo: float = 1e-4
    backtrack: float = 0.5
    max_backtracks: int = 12
    levenberg: float = 1e-8          # relative diagonal regularisation of the fallback QP
    fallback: bool = True            # False: pure Newton (full steps, no bounds) for comparisons
    fallback_qp: str = "active_set"  # the fallback QP's solver: active_set (compiled, OSQP behind it) | osqp

    @property
    def aim_room(self) -> float:
        """How far the solver may steer a wheel off its ideal angle [rad]: the slip correction's
        room, atan(alpha_max) and a degree (also the flip planning's margin to the travel)."""
        return math.atan(self.alpha_max) + AIM_MARGIN

    def __post_init__(self) -> None:
        if self.max_iterations < 1:
            raise ValueError("max_iterations must be >= 1")
        for name in ("tolerance", "kappa_scale", "delta_scale", "kappa_max", "alpha_max",
                     "steer_rate", "trust_kappa", "trust_delta"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"solver setting {name} = {v} must be finite and > 0")
        if not 0.0 < self.armijo < 0.5 or not 0.0 < self.backtrack < 1.0:
            raise ValueError("armijo must be in (0, 0.5) and backtrack in (0, 1)")
        if self.fallback_qp not in FALLBACK_QP_SOLVERS:
            raise ValueError(f"fallback_qp '{self.fallback_qp}' is not one of {', '.join(FALLBACK_QP_SOLVERS)}")


@dataclass
class SolveResult:
    """Outcome of one sample's minimisation (never raises for numerical trouble)."""

    z: np.ndarray
    h: float
    h_initial: float
    iterations: int
    converged: bool
    fallback_used: bool
    newton_steps: int = 0
    fallback_steps: int = 0
    status: str = "ok"
    evaluation: Evaluation | None = None
    h_history: list = field(default_factory=list)

    @property
    def model_error(self) -> np.ndarray:
        return self.evaluation.model_error


class BoxQP:
    """The fallback QP on OSQP with a fixed dense upper-triangular P and A = I."""

    def __init__(self, n: int = N_Z):
        self.n = n
        rows, cols = [], []
        for j in range(n):
            for i in range(j + 1):
                rows.append(i)
                cols.append(j)
        self.rows, self.cols = np.array(rows), np.array(cols)
        indptr = np.concatenate([[0], np.cumsum(np.arange(1, n + 1))])
        p = sp.csc_matrix((np.eye(n)[self.rows, self.cols] + 1e-3, self.rows, indptr), shape=(n, n))
        a = sp.csc_matrix(np.eye(n))
        self.solver = osqp.OSQP()
        self.solver.setup(p, np.zeros(n), a, -np.ones(n), np.ones(n), verbose=False, polishing=False,
                          warm_starting=True, check_termination=1, eps_abs=1e-7, eps_rel=1e-7,
                          max_iter=400, adaptive_rho=True)
        self.solves = 0

    def solve(self, hess: np.ndarray, grad: np.ndarray, lo: np.ndarray, hi: np.ndarray):
        self.solver.update(Px=hess[self.rows, self.cols], q=grad, l=lo, u=hi)
        res = self.solver.solve(raise_error=False)
        self.solves += 1
        x = res.x
        if x is None or not np.all(np.isfinite(x)):
            return None
        return np.clip(x, lo, hi)


class DiaSolver:
    """Minimises the DIA objective once per sample from a warm start."""

    def __init__(self, objective: DiaObjective, settings: SolverSettings):
        self.objective = objective
        self.settings = settings
        self.qp = BoxQP()
        self.scale = np.concatenate([np.full(4, settings.kappa_scale), np.full(4, settings.delta_scale)])
        self._grad, self._step = np.empty(N_Z), np.empty(N_Z)
        self._hess, self._chol = np.empty((N_Z, N_Z)), np.zeros((N_Z, N_Z))
        self._lo, self._hi = np.empty(N_Z), np.empty(N_Z)
        self._h_steps = np.empty(settings.max_iterations)
        # Workspace, trial evaluation and scratch buffers of the compiled iterations.
        self._work = _kernels.NewtonWork(self._grad, self._hess, self._chol, self._step, self._lo, self._hi,
                                         self._h_steps)
        self._trial = _kernels.dia_point()
        self._scratch = _kernels.dia_scratch()
        self._qp_work = _kernels.box_qp_work()
        # the per-sample kernels, bound to their argument types (agv_vehicle.bound_kernel)
        self._aim_start = BoundKernel(_kernels.aim_start)
        self._newton_phase = BoundKernel(_kernels.newton_phase)
        self._solve_phase = BoundKernel(_kernels.solve_phase)
        self.qp_counts = dict(active_set=0, osqp=0, osqp_backstop=0)
        self._rules = _kernels.StepRules(
            int(settings.max_iterations), float(settings.kappa_max), float(settings.alpha_max),
            settings.aim_room, float(settings.steer_rate * objective.ts), float(settings.trust_kappa),
            float(settings.trust_delta), float(settings.armijo), float(settings.tolerance), self.scale)
        self._fallback_rules = _kernels.FallbackRules(float(settings.levenberg), float(settings.backtrack),
                                                      int(settings.max_backtracks), ACTIVE_SET_ITERATIONS)
        self._tally = np.zeros(3, np.int64)
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile (or load from the numba cache) every kernel now, not on the first control
        sample: a first sample that takes seconds would trip the servos' reference timeout."""
        m = self.objective.model
        vcx, zeros = np.full(4, 1.0), np.zeros(4)
        ctx = SampleContext(vcx, zeros, m.fz_static, np.zeros(3), 0.0, np.zeros(N_Z), zeros, zeros, zeros,
                            np.ones(4))
        self.solve(np.zeros(N_Z), ctx)
        self._solve_pure_newton(self.objective.evaluate(np.zeros(N_Z), ctx), ctx,
                                SolveResult(np.zeros(N_Z), 0.0, 0.0, 0, False, False))
        ev = self.objective.evaluate(np.zeros(N_Z), ctx)          # the fallback's kernels
        self._line_search(ev, -np.ones(N_Z), -1.0, self.objective.kernel_sample(ctx))
        point = _kernels.DiaPoint(ev.z, ev.r, ev.jac, ev.model_error, ev.alpha, ev.dalpha, ev.vwx)
        self._solve_phase(0, point, ev.h, self.objective.kernel_sample(ctx), self.objective.kernel_model,
                          self._rules, self._fallback_rules, self._work, self._trial, self._scratch,
                          self._qp_work, self._tally, False)
        self.objective.evaluations = 0
        self.qp_counts = dict.fromkeys(self.qp_counts, 0)

    def aimed_start(self, z0: np.ndarray, ctx: SampleContext) -> np.ndarray:
        """``z0`` with each steer angle outside its aim room (|delta - delta_ideal| <= aim_room)
        moved a rate step from the previous sample's towards it (at most onto its edge)."""
        z = z0.copy()
        moved = self._aim_start(z, ctx.delta_ideal, ctx.z_prev[DELTA], self._rules.aim_room,
                                self._rules.rate_step)
        return z if moved else z0

    def solve(self, z0: np.ndarray, ctx: SampleContext) -> SolveResult:
        st = self.settings
        if st.fallback:
            z0 = self.aimed_start(z0, ctx)
        sample = self.objective.kernel_sample(ctx)
        ev = self.objective.evaluate(z0, ctx, sample=sample)
        result = SolveResult(z0, ev.h, ev.h, 0, False, False, evaluation=ev, h_history=[ev.h])
        if st.fallback:
            ev = self._solve_with_fallback(ev, sample, result)
        else:
            ev = self._solve_pure_newton(ev, ctx, result)
        result.z, result.h, result.evaluation = ev.z, ev.h, ev
        return result

    def _solve_with_fallback(self, ev: Evaluation, sample, result: SolveResult) -> Evaluation:
        """The compiled iterations (``_kernels.solve_phase``: Gauss-Newton steps, and where one is
        not taken the fallback QP by the active-set method and the line search); where that QP
        method gives up (or ``fallback_qp="osqp"``), one OSQP step with the line search here, then
        the kernel again."""
        st = self.settings
        obj = self.objective
        compiled_qp = st.fallback_qp == "active_set"
        grad, hess, lo, hi = self._grad, self._hess, self._lo, self._hi
        tally = self._tally
        it = 0
        while it < st.max_iterations:
            point = _kernels.DiaPoint(ev.z, ev.r, ev.jac, ev.model_error, ev.alpha, ev.dalpha, ev.vwx)
            outcome, it, h, newton = self._newton_phase(it, point, ev.h, sample, obj.kernel_model, self._rules,
                                                        self._work, self._trial, self._scratch)
            result.iterations = it
            result.newton_steps += newton
            result.h_history.extend(self._h_steps[:newton].tolist())
            if outcome == _kernels.NEEDS_FALLBACK and compiled_qp:
                tally[:] = 0
                outcome, it, h = self._solve_phase(it, point, h, sample, obj.kernel_model, self._rules,
                                                   self._fallback_rules, self._work, self._trial, self._scratch,
                                                   self._qp_work, tally, True)
                newton, fallback, qps = (int(v) for v in tally)
                result.iterations = it
                result.newton_steps += newton
                result.fallback_steps += fallback
                result.fallback_used = True
                self.qp_counts["active_set"] += qps - (outcome == _kernels.NEEDS_FALLBACK)
                result.h_history.extend(self._h_steps[:newton + fallback].tolist())
            ev.h = h
            if outcome == _kernels.CONVERGED:
                result.converged = True
                return ev
            if outcome == _kernels.NON_FINITE:
                result.status = "non-finite iterate"
                return ev
            if outcome == _kernels.LINE_SEARCH_FAILED:
                result.status = "line search failed"
                return ev
            if outcome == _kernels.MAX_ITERATIONS:
                return ev
            # NEEDS_FALLBACK: iteration ``it`` takes the OSQP step (grad, hess, lo, hi are set).
            self.qp_counts["osqp_backstop" if compiled_qp else "osqp"] += 1
            result.iterations = it + 1
            reg = st.levenberg * max(float(np.trace(hess)) / N_Z, 1e-12)
            qp_step = self.qp.solve(hess + reg * np.eye(N_Z), grad, lo, hi)
            result.fallback_used = True
            result.fallback_steps += 1
            if qp_step is None:
                result.status = "fallback QP failed"
                return ev
            slope = float(grad @ qp_step)
            if -slope <= 1e-12 * (1.0 + ev.h):   # at the optimum within round-off
                result.converged = True
                return ev
            new = self._line_search(ev, qp_step, slope, sample)
            if new is None:
                result.status = "line search failed"
                return ev
            taken = new.z - ev.z
            ev = new
            result.h_history.append(ev.h)
            it += 1
            if not np.all(np.isfinite(ev.z)) or not math.isfinite(ev.h):
                result.status = "non-finite iterate"
                return ev
            if np.max(np.abs(taken) / self.scale) < st.tolerance:
                result.converged = True
                return ev
        return ev

    def _solve_pure_newton(self, ev: Evaluation, ctx: SampleContext, result: SolveResult) -> Evaluation:
        """Full Newton steps without bounds or line search, whatever h does (for comparisons)."""
        st = self.settings
        for it in range(st.max_iterations):
            result.iterations = it + 1
            pd = _kernels.gauss_newton(ev.jac, ev.r, self._grad, self._hess, self._chol, self._step)
            step = self._step
            if not pd:
                try:
                    step = np.linalg.solve(self._hess, -self._grad)
                except np.linalg.LinAlgError:
                    result.status = "singular Hessian"
                    break
            ev = self.objective.evaluate(ev.z + step, ctx)
            result.newton_steps += 1
            result.h_history.append(ev.h)
            if not np.all(np.isfinite(ev.z)) or not math.isfinite(ev.h):
                result.status = "non-finite iterate"
                break
            if np.max(np.abs(step) / self.scale) < st.tolerance:
                result.converged = True
                break
        return ev

    def _line_search(self, ev: Evaluation, step, slope, sample) -> Evaluation | None:
        """The compiled Armijo backtracking along ``step`` (``_kernels.line_search``); None when no
        trial is accepted."""
        trial = _kernels.dia_point()
        h = _kernels.line_search(ev.z, ev.h, step, slope, sample, self.objective.kernel_model, self._rules,
                                 self._fallback_rules, trial, self._scratch)
        if not math.isfinite(h):
            return None
        self.objective.evaluations += 1
        return Evaluation(trial.z, trial.r, h, trial.jac, trial.model_error, trial.alpha, trial.dalpha, trial.vwx)
