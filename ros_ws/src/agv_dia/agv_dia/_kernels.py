"""Compiled (numba) kernels of the DIA's hot path: residual + weighted Jacobian, the Gauss-Newton
step (8x8 Cholesky) and the step box. The tyre forces come from agv_vehicle's allocation kernel (the
one tyre model). Layout of r and J: see objective.py.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from agv_vehicle._kernels import allocation, cholesky, corner_velocity, ideal_steer_angle


@numba.njit(cache=True)
def evaluate(z, vcx, vcy, fz, mu, x_w, y_w, v_floor, coeffs, command, c_pt, s_pt, inv_m, inv_iz,
             z_prev, alpha_prev, delta_ideal, align, direction, sqrt_w, rate_on_alpha, want_jac,
             r, jac, model_error, alpha, dalpha, vwx, force, jf, fx, fy, fade):
    """Fill the weighted residual r (25,), its Jacobian jac (25, 8) (when want_jac), the model error
    (3,) and the per-wheel alpha, d alpha/d delta, v_wx; returns h = r.r (NaN on non-finite input)."""
    kappa = z[:4]
    delta = z[4:]
    # Lateral slip fades in from standstill: at rest misalignment produces no force in this
    # steady-state model (the real tyre builds it over its relaxation length) and the effort term
    # pulls delta towards the look-ahead ideal angle instead.
    for i in range(4):
        fade[i] = 1.0 - align[i]
    if not allocation(kappa, delta, vcx, vcy, fz, mu, fade, x_w, y_w, v_floor, coeffs, force, jf,
                      alpha, dalpha, fx, fy, vwx):
        return math.nan
    ax = (c_pt * force[0] + s_pt * force[1]) * inv_m
    ay = (-s_pt * force[0] + c_pt * force[1]) * inv_m
    ar = force[2] * inv_iz
    model_error[0] = ax - command[0]
    model_error[1] = ay - command[1]
    model_error[2] = ar - command[2]
    # Weight-transfer criteria on slips signed by the rolling direction (+1 forward, -1 backward),
    # so that wheels rolling backwards (crab, spin) are asked for the same utilisation, not sign.
    for i in range(3):
        r[i] = model_error[i]
        r[3 + i] = direction[1 + i] * kappa[1 + i] - direction[0] * kappa[0]
        r[6 + i] = direction[1 + i] * alpha[1 + i] - direction[0] * alpha[0]
    for i in range(4):
        r[9 + i] = kappa[i]
        r[13 + i] = alpha[i] + align[i] * (delta[i] - delta_ideal[i])
        r[17 + i] = kappa[i] - z_prev[i]
        r[21 + i] = (alpha[i] - alpha_prev[i]) if rate_on_alpha else (delta[i] - z_prev[4 + i])
    h = 0.0
    for i in range(25):
        r[i] *= sqrt_w[i]
        h += r[i] * r[i]
    if want_jac:
        jac[:, :] = 0.0
        for j in range(8):
            jac[0, j] = (c_pt * jf[0, j] + s_pt * jf[1, j]) * inv_m
            jac[1, j] = (-s_pt * jf[0, j] + c_pt * jf[1, j]) * inv_m
            jac[2, j] = jf[2, j] * inv_iz
        for i in range(3):
            jac[3 + i, 0] = -direction[0]
            jac[3 + i, 1 + i] = direction[1 + i]
            jac[6 + i, 4] = -direction[0] * dalpha[0]
            jac[6 + i, 5 + i] = direction[1 + i] * dalpha[1 + i]
        for i in range(4):
            jac[9 + i, i] = 1.0
            jac[13 + i, 4 + i] = dalpha[i] + align[i]
            jac[17 + i, i] = 1.0
            jac[21 + i, 4 + i] = dalpha[i] if rate_on_alpha else 1.0
        for i in range(25):
            for j in range(8):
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
def step_box(z, z_prev, alpha, dalpha, kappa_max, alpha_max, rate_step, trust_kappa, trust_delta,
             lo, hi):
    """Box lo <= s <= hi of the step from z: |kappa| <= kappa_max, linearised |alpha| <= alpha_max,
    |delta - delta_prev| <= rate_step, a trust region; the rate limit wins over an unreachable alpha
    bound, and s = 0 is always inside."""
    for i in range(4):
        lo[i] = max(-kappa_max - z[i], -trust_kappa)
        hi[i] = min(kappa_max - z[i], trust_kappa)
        d = z[4 + i]
        r_lo = max(z_prev[4 + i] - rate_step - d, -trust_delta)
        r_hi = min(z_prev[4 + i] + rate_step - d, trust_delta)
        lo_d, hi_d = r_lo, r_hi
        if dalpha[i] > 1e-6:
            lo_d = max(r_lo, (-alpha_max - alpha[i]) / dalpha[i])
            hi_d = min(r_hi, (alpha_max - alpha[i]) / dalpha[i])
            if lo_d > hi_d:
                lo_d, hi_d = r_lo, r_hi
        lo[4 + i] = lo_d
        hi[4 + i] = hi_d
    for i in range(8):
        lo[i] = min(lo[i], 0.0)
        hi[i] = max(hi[i], 0.0)


# Outcomes of newton_phase.
CONVERGED, MAX_ITERATIONS, NEEDS_FALLBACK, NON_FINITE = 0, 1, 2, 3


@numba.njit(cache=True)
def newton_phase(it, max_iterations, z, r, jac, model_error, alpha, dalpha, vwx, h,
                 vcx, vcy, fz, mu, x_w, y_w, v_floor, coeffs, command, c_pt, s_pt, inv_m, inv_iz,
                 z_prev, alpha_prev, delta_ideal, align, direction, sqrt_w, rate_on_alpha,
                 kappa_max, alpha_max, rate_step, trust_kappa, trust_delta, armijo, tolerance, scale,
                 grad, hess, chol, step, lo, hi, h_history,
                 z_t, r_t, jac_t, me_t, alpha_t, dalpha_t, vwx_t, force, jf, fx, fy, fade):
    """Gauss-Newton iterations it, it+1, ... < max_iterations from the evaluation (z, r, jac,
    model_error, alpha, dalpha, vwx, h), which is updated in place on each accepted step (h_history
    gets the h of each accepted step). A step is taken when H is positive definite, the step is a
    descent direction inside the box and Armijo holds on the true h. Returns (outcome, iterations,
    h, accepted steps): CONVERGED (stationary, a step below round-off or below the tolerance),
    MAX_ITERATIONS or NON_FINITE with the iterations counted so far, or NEEDS_FALLBACK with the
    index of the iteration that needs it and grad, hess, lo and hi of the current point set for the
    fallback QP (DiaSolver runs OSQP and the line search there, then calls this again)."""
    steps = 0
    n = z.shape[0]
    while it < max_iterations:
        pd = gauss_newton(jac, r, grad, hess, chol, step)
        g_max = 0.0
        for i in range(n):
            g_max = max(g_max, abs(grad[i]))
        if g_max <= 1e-12 * (1.0 + h):               # stationary already
            return CONVERGED, it + 1, h, steps
        step_box(z, z_prev, alpha, dalpha, kappa_max, alpha_max, rate_step, trust_kappa, trust_delta, lo, hi)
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
            z_t[i] = z[i] + step[i]
        h_t = evaluate(z_t, vcx, vcy, fz, mu, x_w, y_w, v_floor, coeffs, command, c_pt, s_pt, inv_m, inv_iz,
                       z_prev, alpha_prev, delta_ideal, align, direction, sqrt_w, rate_on_alpha, True,
                       r_t, jac_t, me_t, alpha_t, dalpha_t, vwx_t, force, jf, fx, fy, fade)
        if not h_t <= h + armijo * slope:            # (a NaN trial also goes to the fallback)
            return NEEDS_FALLBACK, it, h, steps
        z[:] = z_t
        r[:] = r_t
        jac[:, :] = jac_t
        model_error[:] = me_t
        alpha[:] = alpha_t
        dalpha[:] = dalpha_t
        vwx[:] = vwx_t
        h = h_t
        h_history[steps] = h
        steps += 1
        it += 1
        small = True
        for i in range(n):
            if not math.isfinite(z[i]):
                return NON_FINITE, it, h, steps
            if abs(step[i]) / scale[i] >= tolerance:
                small = False
        if not math.isfinite(h):
            return NON_FINITE, it, h, steps
        if small:
            return CONVERGED, it, h, steps
    return MAX_ITERATIONS, it, h, steps


@numba.njit(cache=True)
def reference_kinematics(psi, xd, yd, r, ax_w, ay_w, r_dot, x_w, y_w, previous, backwards, low_speed,
                         lookahead, travel_limit, vcx, vcy, delta_ideal, direction, align):
    """The reference-only part of a sample (DynamicInverse.prepare): the body-frame reference
    corner velocities (vcx, vcy), the ideal steer angles (look-ahead below ``low_speed``, branch
    nearest ``previous``, the other branch where the travel limit forces it: that wheel then rolls
    the other way), the rolling direction (``backwards`` is updated in place: kept for wheels at
    rest) and the low-speed alignment weight."""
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
