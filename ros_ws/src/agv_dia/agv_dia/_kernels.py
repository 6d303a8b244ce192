"""Compiled (numba) kernels of the DIA's hot path: residual + weighted Jacobian, the Gauss-Newton
step (8x8 Cholesky) and the step box. The tyre forces come from agv_vehicle's allocation kernel (the
one tyre model). Layout of r and J: see objective.py.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numba
import numpy as np

from agv_vehicle._kernels import (FX_B, FY_B, M_Z, N_Z, Z_DELTA, Z_KAPPA, AllocationOut, allocation,
                                  cholesky, corner_velocity, ideal_steer_angle, to_wheel_plane)

# First row of each block of the weighted residual r (objective.py documents the rows).
ROW_MODEL = 0             # 3: e1, e2 (p1, p2), e3 (yaw)
ROW_EQUAL_KAPPA = 3       # 3: equal longitudinal slip, wheels 1R, 2L, 2R against 1L
ROW_EQUAL_ALPHA = 6       # 3: the same with alpha
ROW_EFFORT_KAPPA = 9      # 4
ROW_EFFORT_ALPHA = 13     # 4
ROW_RATE_KAPPA = 17       # 4
ROW_RATE_STEER = 21       # 4
N_R = 25
E_P1, E_P2, E_YAW = 0, 1, 2   # model-error components (and of the command U)
W0 = 0                        # wheel 1L: the equal-slip rows compare wheels W0 + 1 + i (1R, 2L, 2R) with it

# The kernels' inputs, grouped (numba takes them as typed tuples; every field is an array or a number).
DiaModel = namedtuple("DiaModel", "allocation inv_m inv_iz sqrt_w rate_on_alpha")
DiaSample = namedtuple("DiaSample", "vcx vcy fz mu command c_pt s_pt z_prev alpha_prev delta_ideal align "
                                    "direction")
DiaPoint = namedtuple("DiaPoint", "z r jac model_error alpha dalpha vwx")     # an evaluation, filled in place
DiaScratch = namedtuple("DiaScratch", "force jf fx fy fade")
StepRules = namedtuple("StepRules", "max_iterations kappa_max alpha_max aim_room rate_step trust_kappa "
                                    "trust_delta armijo tolerance scale")
# The fallback iteration's own (apart: every argument of a kernel call costs when it is unpacked).
FallbackRules = namedtuple("FallbackRules", "levenberg backtrack max_backtracks qp_iterations")
NewtonWork = namedtuple("NewtonWork", "grad hess chol step lo hi h_history")
BoxQpWork = namedtuple("BoxQpWork", "h x g p state free sub chol")


def dia_point() -> DiaPoint:
    return DiaPoint(np.empty(N_Z), np.empty(N_R), np.empty((N_R, N_Z)), np.empty(3), np.empty(4), np.empty(4),
                    np.empty(4))


def box_qp_work(n: int = N_Z) -> BoxQpWork:
    """Buffers of the fallback QP: its matrix h, its solution x, and the active-set method's own."""
    return BoxQpWork(np.empty((n, n)), np.empty(n), np.empty(n), np.empty(n), np.zeros(n, np.int64),
                     np.zeros(n, np.int64), np.empty((n, n)), np.zeros((n, n)))


def dia_scratch() -> DiaScratch:
    return DiaScratch(np.empty(3), np.empty((3, N_Z)), np.empty(4), np.empty(4), np.empty(4))


@numba.njit(cache=True)
def evaluate(point, sample, model, want_jac, scratch):
    """Fill the weighted residual ``point.r`` (N_R,), its Jacobian ``point.jac`` (N_R, N_Z) (when
    want_jac), the model error (3,) and the per-wheel alpha, d alpha/d delta, v_wx at ``point.z``;
    returns h = r.r (NaN on non-finite input)."""
    z, r, jac, model_error, alpha, dalpha = point.z, point.r, point.jac, point.model_error, point.alpha, point.dalpha
    kappa = z[Z_KAPPA:Z_KAPPA + 4]
    delta = z[Z_DELTA:Z_DELTA + 4]
    align, direction = sample.align, sample.direction
    c_pt, s_pt, inv_m = sample.c_pt, sample.s_pt, model.inv_m
    force, jf, fade = scratch.force, scratch.jf, scratch.fade
    # Lateral slip fades in from standstill: at rest misalignment produces no force in this
    # steady-state model (the real tyre builds it over its relaxation length) and the effort term
    # pulls delta towards the look-ahead ideal angle instead.
    for i in range(4):
        fade[i] = 1.0 - align[i]
    if not allocation(kappa, delta, sample.vcx, sample.vcy, sample.fz, sample.mu, fade, model.allocation,
                      AllocationOut(force, jf, alpha, dalpha, scratch.fx, scratch.fy, point.vwx)):
        return math.nan
    ax = (c_pt * force[FX_B] + s_pt * force[FY_B]) * inv_m
    ay = (-s_pt * force[FX_B] + c_pt * force[FY_B]) * inv_m
    ar = force[M_Z] * model.inv_iz
    model_error[E_P1] = ax - sample.command[E_P1]
    model_error[E_P2] = ay - sample.command[E_P2]
    model_error[E_YAW] = ar - sample.command[E_YAW]
    # Weight-transfer criteria on slips signed by the rolling direction (+1 forward, -1 backward),
    # so that wheels rolling backwards (crab, spin) are asked for the same utilisation, not sign.
    z_prev, rate_on_alpha = sample.z_prev, model.rate_on_alpha
    for i in range(3):
        r[ROW_MODEL + i] = model_error[i]
        j = W0 + 1 + i
        r[ROW_EQUAL_KAPPA + i] = direction[j] * kappa[j] - direction[W0] * kappa[W0]
        r[ROW_EQUAL_ALPHA + i] = direction[j] * alpha[j] - direction[W0] * alpha[W0]
    for i in range(4):
        r[ROW_EFFORT_KAPPA + i] = kappa[i]
        r[ROW_EFFORT_ALPHA + i] = alpha[i] + align[i] * (delta[i] - sample.delta_ideal[i])
        r[ROW_RATE_KAPPA + i] = kappa[i] - z_prev[Z_KAPPA + i]
        r[ROW_RATE_STEER + i] = (alpha[i] - sample.alpha_prev[i]) if rate_on_alpha else (delta[i] - z_prev[Z_DELTA + i])
    sqrt_w = model.sqrt_w
    h = 0.0
    for i in range(N_R):
        r[i] *= sqrt_w[i]
        h += r[i] * r[i]
    if want_jac:
        jac[:, :] = 0.0
        for j in range(N_Z):
            jac[ROW_MODEL + E_P1, j] = (c_pt * jf[FX_B, j] + s_pt * jf[FY_B, j]) * inv_m
            jac[ROW_MODEL + E_P2, j] = (-s_pt * jf[FX_B, j] + c_pt * jf[FY_B, j]) * inv_m
            jac[ROW_MODEL + E_YAW, j] = jf[M_Z, j] * model.inv_iz
        for i in range(3):
            j = W0 + 1 + i
            jac[ROW_EQUAL_KAPPA + i, Z_KAPPA + W0] = -direction[W0]
            jac[ROW_EQUAL_KAPPA + i, Z_KAPPA + j] = direction[j]
            jac[ROW_EQUAL_ALPHA + i, Z_DELTA + W0] = -direction[W0] * dalpha[W0]
            jac[ROW_EQUAL_ALPHA + i, Z_DELTA + j] = direction[j] * dalpha[j]
        for i in range(4):
            jac[ROW_EFFORT_KAPPA + i, Z_KAPPA + i] = 1.0
            jac[ROW_EFFORT_ALPHA + i, Z_DELTA + i] = dalpha[i] + align[i]
            jac[ROW_RATE_KAPPA + i, Z_KAPPA + i] = 1.0
            jac[ROW_RATE_STEER + i, Z_DELTA + i] = dalpha[i] if rate_on_alpha else 1.0
        for i in range(N_R):
            for j in range(N_Z):
                jac[i, j] *= sqrt_w[i]
    return h


@numba.njit(cache=True)
def gauss_newton(jac, r, grad, hess, chol, step):
    """grad = 2 J^T r, hess = 2 J^T J and the step -hess^-1 grad by Cholesky; returns False when
    hess is not (numerically) positive definite (step undefined then)."""
    n = jac.shape[1]
    for i in range(n):
        g = 0.0
        for k in range(jac.shape[0]):
            g += jac[k, i] * r[k]
        grad[i] = 2.0 * g
        for j in range(i, n):
            s = 0.0
            for k in range(jac.shape[0]):
                s += jac[k, i] * jac[k, j]
            hess[i, j] = 2.0 * s
            hess[j, i] = 2.0 * s
    scale = 0.0
    for i in range(n):
        scale = max(scale, hess[i, i])
    if not cholesky(hess, chol, 1e-12 * scale):
        return False
    for i in range(n):            # forward: L y = -grad
        s = -grad[i]
        for k in range(i):
            s -= chol[i, k] * step[k]
        step[i] = s / chol[i, i]
    for i in range(n - 1, -1, -1):  # backward: L^T x = y
        s = step[i]
        for k in range(i + 1, n):
            s -= chol[k, i] * step[k]
        step[i] = s / chol[i, i]
    return True


@numba.njit(cache=True)
def step_box(z, z_prev, delta_ideal, alpha, dalpha, rules, lo, hi):
    """Box lo <= s <= hi of the step from z: |kappa| <= kappa_max, linearised |alpha| <= alpha_max,
    |delta - delta_ideal| <= aim_room, |delta - delta_prev| <= rate_step, a trust region; the rate
    limit wins over an unreachable alpha or aim bound (the steer then turns towards it), and s = 0
    is always inside. The aim bound keeps each wheel near its ideal angle where its slip does not
    (at rest the lateral slip fades out): a solver that aimed a wheel's force by steering it far off
    its ideal angle would turn it the wrong way round, onto the other rolling direction, which the
    flip planning alone decides."""
    for i in range(4):
        k, d = Z_KAPPA + i, Z_DELTA + i
        lo[k] = max(-rules.kappa_max - z[k], -rules.trust_kappa)
        hi[k] = min(rules.kappa_max - z[k], rules.trust_kappa)
        r_lo = max(z_prev[d] - rules.rate_step - z[d], -rules.trust_delta)
        r_hi = min(z_prev[d] + rules.rate_step - z[d], rules.trust_delta)
        lo_d, hi_d = r_lo, r_hi
        if dalpha[i] > 1e-6:
            lo_d = max(r_lo, (-rules.alpha_max - alpha[i]) / dalpha[i])
            hi_d = min(r_hi, (rules.alpha_max - alpha[i]) / dalpha[i])
            if lo_d > hi_d:
                lo_d, hi_d = r_lo, r_hi
        aim_lo = delta_ideal[i] - rules.aim_room - z[d]
        aim_hi = delta_ideal[i] + rules.aim_room - z[d]
        if aim_lo > hi_d:            # far below its ideal angle: turn up at the rate limit
            lo_d = hi_d
        elif aim_hi < lo_d:          # far above it: turn down
            hi_d = lo_d
        else:
            lo_d, hi_d = max(lo_d, aim_lo), min(hi_d, aim_hi)
        lo[d] = lo_d
        hi[d] = hi_d
    for i in range(N_Z):
        lo[i] = min(lo[i], 0.0)
        hi[i] = max(hi[i], 0.0)


@numba.njit(cache=True)
def take_trial(point, trial):
    """The trial evaluation becomes the current point (copied into its arrays)."""
    point.z[:] = trial.z
    point.r[:] = trial.r
    point.jac[:, :] = trial.jac
    point.model_error[:] = trial.model_error
    point.alpha[:] = trial.alpha
    point.dalpha[:] = trial.dalpha
    point.vwx[:] = trial.vwx


# Outcomes of newton_phase and solve_phase.
CONVERGED, MAX_ITERATIONS, NEEDS_FALLBACK, NON_FINITE, LINE_SEARCH_FAILED = 0, 1, 2, 3, 4


@numba.njit(cache=True)
def newton_phase(it, point, h, sample, model, rules, work, trial, scratch, history_at=0):
    """Gauss-Newton iterations it, it+1, ... < rules.max_iterations from the evaluation ``point``
    (objective h), which is updated in place on each accepted step (work.h_history gets the h of
    each accepted step, from ``history_at`` on); ``trial`` holds the trial evaluations. A step is taken when H is positive
    definite, the step is a descent direction inside the box and Armijo holds on the true h.
    Returns (outcome, iterations, h, accepted steps): CONVERGED (stationary, a step below round-off
    or below the tolerance), MAX_ITERATIONS or NON_FINITE with the iterations counted so far, or
    NEEDS_FALLBACK with the index of the iteration that needs it and work.grad, hess, lo and hi of
    the current point set for the fallback QP (DiaSolver runs OSQP and the line search there, then
    calls this again)."""
    steps = 0
    z = point.z
    grad, step, lo, hi = work.grad, work.step, work.lo, work.hi
    n = z.shape[0]
    while it < rules.max_iterations:
        pd = gauss_newton(point.jac, point.r, grad, work.hess, work.chol, step)
        g_max = 0.0
        for i in range(n):
            g_max = max(g_max, abs(grad[i]))
        if g_max <= 1e-12 * (1.0 + h):               # stationary already
            return CONVERGED, it + 1, h, steps
        step_box(z, sample.z_prev, sample.delta_ideal, point.alpha, point.dalpha, rules, lo, hi)
        if not pd:
            return NEEDS_FALLBACK, it, h, steps
        slope = 0.0
        inside = True
        for i in range(n):
            slope += grad[i] * step[i]
            if step[i] < lo[i] - 1e-12 or step[i] > hi[i] + 1e-12:
                inside = False
        if -slope <= 1e-12 * (1.0 + h):               # Newton step below round-off: optimum
            return CONVERGED, it + 1, h, steps
        if not (slope < 0.0 and inside):
            return NEEDS_FALLBACK, it, h, steps
        for i in range(n):
            trial.z[i] = z[i] + step[i]
        h_t = evaluate(trial, sample, model, True, scratch)
        if not h_t <= h + rules.armijo * slope:      # (a NaN trial also goes to the fallback)
            return NEEDS_FALLBACK, it, h, steps
        take_trial(point, trial)
        h = h_t
        work.h_history[history_at + steps] = h
        steps += 1
        it += 1
        small = True
        for i in range(n):
            if not math.isfinite(z[i]):
                return NON_FINITE, it, h, steps
            if abs(step[i]) / rules.scale[i] >= rules.tolerance:
                small = False
        if not math.isfinite(h):
            return NON_FINITE, it, h, steps
        if small:
            return CONVERGED, it, h, steps
    return MAX_ITERATIONS, it, h, steps


@numba.njit(cache=True)
def solve_phase(it, point, h, sample, model, rules, fallback, work, trial, scratch, qp, tally, resume):
    """The solver's iterations it, it+1, ... < rules.max_iterations: the Gauss-Newton iterations
    (newton_phase) and, where a Newton step is not taken, the fallback iteration compiled: the QP
    min 1/2 s^T (H + lambda I) s + grad^T s in the step box (lambda = levenberg * trace(H) / n),
    solved exactly by box_qp, then the Armijo line search on the true h along its step. ``point``
    is updated in place; work.h_history gets the h of every accepted step from 0 on; ``tally`` (int
    array of 3) counts the Newton steps, the fallback steps and the fallback QPs set up.

    ``resume``: newton_phase has just returned NEEDS_FALLBACK at iteration ``it`` (work is set), so
    the first iteration is the fallback one (the solver calls newton_phase first: the common sample
    never needs this kernel, and a call with these arguments costs 6 us).

    Returns (outcome, iterations, h): CONVERGED, MAX_ITERATIONS, NON_FINITE, LINE_SEARCH_FAILED, or
    NEEDS_FALLBACK when box_qp gave up at iteration ``iterations`` (work.grad, hess, lo and hi are
    set: the caller solves that QP with OSQP and goes on)."""
    n = point.z.shape[0]
    taken = 0
    h_now = h
    while it < rules.max_iterations:
        if not resume:
            outcome, it, h_now, steps = newton_phase(it, point, h_now, sample, model, rules, work, trial,
                                                     scratch, taken)
            taken += steps
            tally[0] += steps
            if outcome != NEEDS_FALLBACK:
                return outcome, it, h_now
        resume = False
        tally[2] += 1
        hess, grad = work.hess, work.grad
        trace = 0.0
        for i in range(n):
            trace += hess[i, i]
        reg = fallback.levenberg * max(trace / n, 1e-12)
        for i in range(n):
            for j in range(n):
                qp.h[i, j] = hess[i, j]
            qp.h[i, i] += reg
        if box_qp(qp.h, grad, work.lo, work.hi, qp.x, qp, fallback.qp_iterations) < 0:
            return NEEDS_FALLBACK, it, h_now
        slope = 0.0
        for i in range(n):
            slope += grad[i] * qp.x[i]
        if -slope <= 1e-12 * (1.0 + h_now):           # at the optimum within round-off
            return CONVERGED, it + 1, h_now
        h_t = line_search(point.z, h_now, qp.x, slope, sample, model, rules, fallback, trial, scratch)
        if not math.isfinite(h_t):
            return LINE_SEARCH_FAILED, it + 1, h_now
        small = True
        for i in range(n):
            if abs(trial.z[i] - point.z[i]) / rules.scale[i] >= rules.tolerance:
                small = False
        take_trial(point, trial)
        h_now = h_t
        work.h_history[taken] = h_now
        taken += 1
        tally[1] += 1
        it += 1
        if small:
            return CONVERGED, it, h_now
    return MAX_ITERATIONS, it, h_now


ReferenceMotion = namedtuple("ReferenceMotion", "psi xd yd r ax ay r_dot")   # world-frame reference
SteerRules = namedtuple("SteerRules", "low_speed lookahead travel_limit")
ReferenceOut = namedtuple("ReferenceOut", "vcx vcy delta_ideal direction align")


@numba.njit(cache=True)
def reference_kinematics(ref, x_w, y_w, rules, previous, backwards, out):
    """The reference-only part of a sample (DynamicInverse.prepare): the body-frame reference
    corner velocities (out.vcx, out.vcy), the ideal steer angles (look-ahead below
    ``rules.low_speed``, branch nearest ``previous``, the other branch where the travel limit
    forces it: that wheel then rolls the other way), the rolling direction (``backwards`` is
    updated in place: kept for wheels at rest) and the low-speed alignment weight."""
    psi, xd, yd, r, ax_w, ay_w, r_dot = ref.psi, ref.xd, ref.yd, ref.r, ref.ax, ref.ay, ref.r_dot
    low_speed, lookahead, travel_limit = rules.low_speed, rules.lookahead, rules.travel_limit
    vcx, vcy, delta_ideal, direction, align = out.vcx, out.vcy, out.delta_ideal, out.direction, out.align
    c, s = math.cos(psi), math.sin(psi)
    vx, vy = c * xd + s * yd, -s * xd + c * yd
    # Body-frame derivative of the reference body velocity (for the look-ahead).
    ax_b, ay_b = c * ax_w + s * ay_w + r * vy, -s * ax_w + c * ay_w - r * vx
    over = np.zeros(4, dtype=np.bool_)
    back = np.zeros(4, dtype=np.bool_)
    for i in range(4):
        vcx[i], vcy[i] = corner_velocity(vx, vy, r, x_w[i], y_w[i])
        dx, dy = vcx[i], vcy[i]
        if math.hypot(vcx[i], vcy[i]) < low_speed:
            dx = vcx[i] + lookahead * (ax_b - r_dot * y_w[i])
            dy = vcy[i] + lookahead * (ay_b + r_dot * x_w[i])
        angle, back[i] = ideal_steer_angle(dx, dy, previous[i], 1.0e-3)
        if abs(angle) > travel_limit:
            over[i] = True
            angle -= math.copysign(math.pi, angle)
        delta_ideal[i] = angle
    any_over = False
    for i in range(4):
        any_over = any_over or over[i]
    for i in range(4):
        speed = math.hypot(vcx[i], vcy[i])
        if any_over:
            backwards[i] = (not back[i]) if over[i] else back[i]
        elif speed > 1e-6:
            backwards[i] = back[i]
        direction[i] = -1.0 if backwards[i] else 1.0
        align[i] = min(max(1.0 - speed / low_speed, 0.0), 1.0)


FlipRules = namedtuple("FlipRules", "sample_time transit_rate margin lead")


@numba.njit(cache=True)
def plan_flip(delta_ideal, direction, previous, backwards, transit, rules, flip):
    """The 180 deg steer flip of DynamicInverse.plan_flip, decided for the four wheels together.
    ``flip`` gets each wheel's branch change this sample (0 or +-pi): first the flips
    reference_kinematics forced at the travel (a change of the ideal angle beyond pi/2); when there
    is none and no wheel is turning (``transit``), the wheel whose ideal angle moves outwards and
    would pass +-rules.margin within ``rules.lead`` (its rate capped at ``rules.transit_rate``) is
    flipped now, the one nearest its margin first: its ``delta_ideal``, ``direction`` and
    ``backwards`` change in place. Returns the flips planned (0 or 1)."""
    forced = False
    turning = False
    for i in range(4):
        change = delta_ideal[i] - previous[i]
        flip[i] = 0.0
        if abs(change) > 0.5 * math.pi:
            flip[i] = float(round(change / math.pi)) * math.pi
            forced = True
        turning = turning or transit[i]
    if forced or turning:
        return 0
    pick, nearest = -1, math.inf
    for i in range(4):
        rate = min(max((delta_ideal[i] - previous[i]) / rules.sample_time, -rules.transit_rate),
                   rules.transit_rate)
        room = rules.margin - abs(rate) * rules.lead - abs(delta_ideal[i])
        outwards = (delta_ideal[i] > 0.0 and rate > 0.0) or (delta_ideal[i] < 0.0 and rate < 0.0)
        if outwards and room < 0.0 and room < nearest:
            pick, nearest = i, room
    if pick < 0:
        return 0
    flip[pick] = -math.copysign(math.pi, delta_ideal[pick])
    delta_ideal[pick] += flip[pick]
    backwards[pick] = not backwards[pick]
    direction[pick] = -direction[pick]
    return 1


WheelRules = namedtuple("WheelRules", "x_w y_w wheel_radius v_floor slip_guard travel_limit")


@numba.njit(cache=True)
def wheel_references(vcx, vcy, delta_ref, kappa_ref, warm_delta, rules, guard, ground, omega):
    """The end of a DIA sample (DynamicInverse.solve). The steer references ``delta_ref`` and the
    warm start's steer angles ``warm_delta`` are held within +-rules.travel_limit (in place); the
    wheel speeds ``omega`` = (v_wx + kappa_ref max(|v_wx|, v_floor)) / Re follow from the reference
    corner velocities (vcx, vcy) along each wheel heading. With ``guard``, the slip each speed
    implies on the estimated ground velocity ``ground`` = (vx, vy, r) along the wheel heading is
    held within +-rules.slip_guard. Returns (references clipped to the travel, speeds guarded)."""
    clipped, guarded = 0, 0
    limit = rules.travel_limit
    re, v_floor, bound = rules.wheel_radius, rules.v_floor, rules.slip_guard
    for i in range(4):
        if abs(delta_ref[i]) > limit:
            clipped += 1
            delta_ref[i] = min(max(delta_ref[i], -limit), limit)
        warm_delta[i] = min(max(warm_delta[i], -limit), limit)
        c, s = math.cos(delta_ref[i]), math.sin(delta_ref[i])
        vwx, _ = to_wheel_plane(vcx[i], vcy[i], c, s)
        speed = (vwx + kappa_ref[i] * max(abs(vwx), v_floor)) / re
        if guard:
            gcx, gcy = corner_velocity(ground[0], ground[1], ground[2], rules.x_w[i], rules.y_w[i])
            gwx, _ = to_wheel_plane(gcx, gcy, c, s)
            denominator = max(abs(gwx), v_floor)
            implied = (speed * re - gwx) / denominator
            if abs(implied) > bound:
                guarded += 1
                speed = (gwx + min(max(implied, -bound), bound) * denominator) / re
        omega[i] = speed
    return clipped, guarded


@numba.njit(cache=True)
def aim_start(z, delta_ideal, delta_prev, aim_room, rate_step):
    """DiaSolver.aimed_start in place on ``z``: each steer angle outside its aim room of the ideal
    angle moves a rate step from the previous sample's towards that room (at most onto its edge).
    Returns whether any did."""
    moved = False
    for i in range(4):
        d = Z_DELTA + i
        target = min(max(z[d], delta_ideal[i] - aim_room), delta_ideal[i] + aim_room)
        if target != z[d]:
            z[d] = delta_prev[i] + min(max(target - delta_prev[i], -rate_step), rate_step)
            moved = True
    return moved


# Bound states of the box QP's variables.
FREE, AT_LOWER, AT_UPPER = 0, -1, 1


@numba.njit(cache=True)
def box_qp(hess, grad, lo, hi, x, work, max_iterations):
    """The exact minimiser x of 1/2 x^T hess x + grad^T x subject to lo <= x <= hi (hess symmetric
    positive definite, lo <= 0 <= hi) by the primal active-set method (Nocedal & Wright, Numerical
    Optimization, 16.5) from x = 0: the Newton step of the free variables, shortened at the first
    bound it meets (which joins the active set), and, where the step is zero, the bound whose
    multiplier has the wrong sign leaves it. Returns the iterations taken, or -1 when a reduced
    Hessian is not positive definite or ``max_iterations`` run out (the caller falls back to OSQP)."""
    n = grad.shape[0]
    g, p, state, free, sub, chol = work.g, work.p, work.state, work.free, work.sub, work.chol
    scale = 0.0
    for i in range(n):
        x[i] = 0.0
        state[i] = FREE
        scale = max(scale, abs(grad[i]))
    on_minimiser = False    # x minimises over the working set (the last step was a full one)
    for it in range(max_iterations):
        for i in range(n):                   # the gradient at x
            v = grad[i]
            for j in range(n):
                v += hess[i, j] * x[j]
            g[i] = v
        m = 0
        for i in range(n):
            if state[i] == FREE:
                free[m] = i
                m += 1
        step_size = 0.0
        if m > 0 and not on_minimiser:       # the Newton step of the free variables: sub p = -g
            for a in range(m):
                for b in range(m):
                    sub[a, b] = hess[free[a], free[b]]
            pivot = 0.0
            for a in range(m):
                pivot = max(pivot, sub[a, a])
            if not cholesky(sub[:m, :m], chol[:m, :m], 1e-14 * pivot):
                return -1
            for a in range(m):
                v = -g[free[a]]
                for k in range(a):
                    v -= chol[a, k] * p[k]
                p[a] = v / chol[a, a]
            for a in range(m - 1, -1, -1):
                v = p[a]
                for k in range(a + 1, m):
                    v -= chol[k, a] * p[k]
                p[a] = v / chol[a, a]
            for a in range(m):
                step_size = max(step_size, abs(p[a]))
        if step_size <= 1e-15 * (1.0 + scale):
            # Stationary on the working set: optimal unless a bound pulls the wrong way.
            worst, leave = -1e-13 * (1.0 + scale), -1
            for i in range(n):
                if state[i] == AT_LOWER and g[i] < worst:
                    worst, leave = g[i], i
                elif state[i] == AT_UPPER and -g[i] < worst:
                    worst, leave = -g[i], i
            if leave < 0:
                return it + 1
            state[leave] = FREE
            on_minimiser = False
            continue
        length, block, bound = 1.0, -1, FREE   # the longest step inside the box, at most the full one
        for a in range(m):
            i = free[a]
            if p[a] < 0.0 and x[i] + p[a] < lo[i]:
                t = (lo[i] - x[i]) / p[a]
                if t < length:
                    length, block, bound = t, i, AT_LOWER
            elif p[a] > 0.0 and x[i] + p[a] > hi[i]:
                t = (hi[i] - x[i]) / p[a]
                if t < length:
                    length, block, bound = t, i, AT_UPPER
        length = max(length, 0.0)
        for a in range(m):
            x[free[a]] += length * p[a]
        if block >= 0:                       # onto the bound exactly, and into the working set
            x[block] = lo[block] if bound == AT_LOWER else hi[block]
            state[block] = bound
        on_minimiser = block < 0
    return -1


@numba.njit(cache=True)
def line_search(z, h, step, slope, sample, model, rules, fallback, trial, scratch):
    """Backtracking Armijo search along ``step`` from ``z`` (objective h, directional slope
    ``slope`` < 0): the first t = 1, b, b^2, ... (b = fallback.backtrack) with h(z + t step) <= h +
    armijo t slope. On success ``trial`` holds that evaluation (with its Jacobian) and its h is
    returned; NaN when none of fallback.max_backtracks trials is accepted (a non-finite one is not)."""
    t = 1.0
    for _ in range(fallback.max_backtracks):
        for i in range(z.shape[0]):
            trial.z[i] = z[i] + t * step[i]
        h_t = evaluate(trial, sample, model, True, scratch)
        if h_t <= h + rules.armijo * t * slope:
            return h_t
        t *= fallback.backtrack
    return math.nan
