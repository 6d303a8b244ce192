"""Compiled (numba) kernels of the tyre and allocation model: the one implementation of the
combined-slip Magic Formula used by TyreModel (simulator, estimator, tests) and by the DIA's
allocation Jacobian; and the Cholesky factorisation the DIA and the EKF share. Scalar per-wheel code, compiled; called once per array, so there is no Python
loop over wheels anywhere. Formulas: see tyre.py.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numba
import numpy as np

# Rows of tyre_forces' output (the order of _tyre's results and of tyre.TyreForces' fields).
(TYRE_FX, TYRE_FY, TYRE_DFX_DKAPPA, TYRE_DFX_DALPHA, TYRE_DFX_DFZ, TYRE_DFY_DKAPPA, TYRE_DFY_DALPHA,
 TYRE_DFY_DFZ) = range(8)
# Indices into the coefficient vector built by TyreModel.
BX, CX, DX, BY, CY, DY, RX1, RX2, RY1, RY2, FZ0, EZ = range(12)
N_COEFFS = 12


@numba.njit(cache=True, inline="always")
def _tyre(kappa, alpha, fz, mu, c):
    """Combined-slip forces and the six partials of one wheel (fz already floored at 0)."""
    load = 1.0 + c[EZ] * (fz - c[FZ0]) / c[FZ0]
    lf = mu * fz * load                                  # mu_scale * Fz * (1 + ez dFz/Fz0)
    dlf = mu * (load + fz * c[EZ] / c[FZ0]) if fz > 0.0 else 0.0
    # Pure slip shapes sin(C atan(B x)) and their slopes.
    ux = c[BX] * kappa
    phx = math.atan(ux)
    sx = math.sin(c[CX] * phx)
    dsx = math.cos(c[CX] * phx) * c[CX] * c[BX] / (1.0 + ux * ux)
    uy = c[BY] * alpha
    phy = math.atan(uy)
    sy = math.sin(c[CY] * phy)
    dsy = math.cos(c[CY] * phy) * c[CY] * c[BY] / (1.0 + uy * uy)
    fx0 = lf * c[DX] * sx
    fy0 = lf * c[DY] * sy
    # Weighting functions G = cos(atan(u)) = 1/sqrt(1+u^2), dG/du = -u/(1+u^2)^1.5.
    w2 = c[RX2] * kappa
    cx2 = 1.0 / math.sqrt(1.0 + w2 * w2)
    dcx2 = -w2 * cx2 * cx2 * cx2
    bxa = c[RX1] * cx2
    gu = bxa * alpha
    gx = 1.0 / math.sqrt(1.0 + gu * gu)
    dgx = -gu * gx * gx * gx
    v2 = c[RY2] * alpha
    cy2 = 1.0 / math.sqrt(1.0 + v2 * v2)
    dcy2 = -v2 * cy2 * cy2 * cy2
    byk = c[RY1] * cy2
    hu = byk * kappa
    gy = 1.0 / math.sqrt(1.0 + hu * hu)
    dgy = -hu * gy * gy * gy
    fx = gx * fx0
    fy = gy * fy0
    dfx_dk = dgx * alpha * c[RX1] * dcx2 * c[RX2] * fx0 + gx * lf * c[DX] * dsx
    dfx_da = dgx * bxa * fx0
    dfx_dfz = gx * dlf * c[DX] * sx
    dfy_dk = dgy * byk * fy0
    dfy_da = dgy * kappa * c[RY1] * dcy2 * c[RY2] * fy0 + gy * lf * c[DY] * dsy
    dfy_dfz = gy * dlf * c[DY] * sy
    return fx, fy, dfx_dk, dfx_da, dfx_dfz, dfy_dk, dfy_da, dfy_dfz


@numba.njit(cache=True)
def corner_velocity(vx, vy, r, x, y):
    """Body-frame velocity of the contact point at (x, y) of a body moving with (vx, vy, r)."""
    return vx - r * y, vy + r * x


@numba.njit(cache=True, inline="always")
def relax(x, u, rate, h):
    """Exact update of x' = u - rate * x over h (constant u, rate); finite for rate -> 0. The
    transient slip of a tyre (relaxation length sigma): sigma x' + |v_wx| x = s, so u = s / sigma
    and rate = |v_wx| / sigma (the simulator's substeps, the estimator's samples)."""
    if rate * h > 1e-9:
        return x * math.exp(-rate * h) - u * math.expm1(-rate * h) / rate
    return x + u * h


@numba.njit(cache=True)
def transient_slips(kappa, alpha, omega, vwx, vwy, wheel_radius, sigma, h):
    """Advance the transient slips ``kappa``, ``alpha`` (4,) in place over ``h`` by the
    relaxation-length law of the simulator."""
    for i in range(kappa.size):
        rate = abs(vwx[i]) / sigma
        kappa[i] = relax(kappa[i], (omega[i] * wheel_radius - vwx[i]) / sigma, rate, h)
        alpha[i] = relax(alpha[i], -vwy[i] / sigma, rate, h)


@numba.njit(cache=True)
def to_wheel_plane(vcx, vcy, c, s):
    """A body-frame vector resolved in the plane of a wheel steered by (cos, sin) = (c, s): (along
    the wheel heading, to its left). The one implementation the allocation, the plant and the
    estimator's encoder model compile in."""
    return c * vcx + s * vcy, -s * vcx + c * vcy


@numba.njit(cache=True)
def tyre_forces(kappa, alpha, fz, mu, coeffs, out):
    """Flat arrays of length n in; ``out`` (8, n) gets fx, fy, dfx/dk, dfx/da, dfx/dfz, dfy/dk,
    dfy/da, dfy/dfz."""
    for i in range(kappa.size):
        f = _tyre(kappa[i], alpha[i], max(fz[i], 0.0), mu[i], coeffs)
        for j in range(8):
            out[j, i] = f[j]


# The allocation's decision layout (the DIA's z) and its generalised force rows.
Z_KAPPA, Z_DELTA, N_Z = 0, 4, 8          # z = [kappa (4), delta (4)], wheel order [1L, 1R, 2L, 2R]
FX_B, FY_B, M_Z = 0, 1, 2                # sum Fx_B [N], sum Fy_B [N], Mz [N m]
# What the allocation kernel needs of the vehicle, and the arrays it fills.
AllocationModel = namedtuple("AllocationModel", "x_w y_w v_floor coeffs")
AllocationOut = namedtuple("AllocationOut", "force jac alpha dalpha fx fy vwx")


@numba.njit(cache=True)
def allocation(kappa, delta, vcx, vcy, fz, mu, alpha_scale, model, out):
    """Generalised force ``out.force`` (FX_B, FY_B, M_Z) of the allocation (kappa, delta) of the
    four wheels and its Jacobian ``out.jac`` (3, 8) with respect to z = (kappa, delta);
    alpha = alpha_scale * (-v_wy / max(|v_wx|, v_min)) (alpha_scale = 1 is the tyre's steady-state
    slip; the DIA fades it in from standstill). Returns False (outputs undefined) when an input is not finite."""
    for i in range(4):
        if not (math.isfinite(kappa[i]) and math.isfinite(delta[i]) and math.isfinite(vcx[i])
                and math.isfinite(vcy[i]) and math.isfinite(fz[i]) and math.isfinite(mu[i])):
            return False
    x_w, y_w, v_floor, coeffs = model.x_w, model.y_w, model.v_floor, model.coeffs
    force, jac = out.force, out.jac
    force[FX_B] = 0.0
    force[FY_B] = 0.0
    force[M_Z] = 0.0
    for i in range(4):
        cd = math.cos(delta[i])
        sd = math.sin(delta[i])
        vwx, vwy = to_wheel_plane(vcx[i], vcy[i], cd, sd)
        d = max(abs(vwx), v_floor)
        alpha = -alpha_scale[i] * vwy / d
        dd = (1.0 if vwx > 0.0 else -1.0) * vwy if abs(vwx) > v_floor else 0.0
        dalpha = alpha_scale[i] * (vwx / d + vwy * dd / (d * d))
        fx, fy, dfx_dk, dfx_da, _, dfy_dk, dfy_da, _ = _tyre(kappa[i], alpha, max(fz[i], 0.0), mu[i],
                                                            coeffs)
        fxb = cd * fx - sd * fy
        fyb = sd * fx + cd * fy
        dfxb_dk = cd * dfx_dk - sd * dfy_dk
        dfyb_dk = sd * dfx_dk + cd * dfy_dk
        dfxb_dd = -fyb + (cd * dfx_da - sd * dfy_da) * dalpha
        dfyb_dd = fxb + (sd * dfx_da + cd * dfy_da) * dalpha
        force[FX_B] += fxb
        force[FY_B] += fyb
        force[M_Z] += x_w[i] * fyb - y_w[i] * fxb
        jac[FX_B, Z_KAPPA + i] = dfxb_dk
        jac[FY_B, Z_KAPPA + i] = dfyb_dk
        jac[M_Z, Z_KAPPA + i] = x_w[i] * dfyb_dk - y_w[i] * dfxb_dk
        jac[FX_B, Z_DELTA + i] = dfxb_dd
        jac[FY_B, Z_DELTA + i] = dfyb_dd
        jac[M_Z, Z_DELTA + i] = x_w[i] * dfyb_dd - y_w[i] * dfxb_dd
        out.alpha[i] = alpha
        out.dalpha[i] = dalpha
        out.fx[i] = fx
        out.fy[i] = fy
        out.vwx[i] = vwx
    return True


@numba.njit(cache=True, inline="always")
def ideal_steer_angle(dx, dy, previous, hold_speed):
    """Zero-lateral-slip steer angle of one wheel moving along (dx, dy): atan2(dy, dx) + k pi
    nearest ``previous``, and whether k is odd (the wheel then rolls backwards); ``previous`` held
    (not backwards) when |(dx, dy)| <= hold_speed. The one implementation of the rule
    (kinematics.ideal_steer_angles and the DIA's reference kinematics compile it in)."""
    if not math.hypot(dx, dy) > hold_speed:
        return previous, False
    raw = math.atan2(dy, dx)
    k = np.round((previous - raw) / math.pi)
    return raw + k * math.pi, (int(k) % 2) == 1


@numba.njit(cache=True)
def ideal_steer_angles(vcx, vcy, previous, acx, acy, low_speed, lookahead, hold_speed, angle_out, back_out):
    """Flat arrays: the ideal angle of each corner velocity, below ``low_speed`` of the look-ahead
    velocity v_c + lookahead * a_c."""
    for i in range(vcx.size):
        dx, dy = vcx[i], vcy[i]
        if math.hypot(vcx[i], vcy[i]) < low_speed:
            dx = vcx[i] + lookahead * acx[i]
            dy = vcy[i] + lookahead * acy[i]
        angle_out[i], back_out[i] = ideal_steer_angle(dx, dy, previous[i], hold_speed)


@numba.njit(cache=True)
def cholesky(a, low, min_pivot):
    """Lower Cholesky factor of the symmetric matrix ``a`` written into ``low`` (its strict upper
    part is not touched); False when a pivot is not finite or not above ``min_pivot`` (not
    positive definite, or not enough). The one factorisation of the DIA's Gauss-Newton step and the
    EKF's innovation covariance."""
    n = a.shape[0]
    for j in range(n):
        d = a[j, j]
        for k in range(j):
            d -= low[j, k] * low[j, k]
        if not (d > min_pivot) or not math.isfinite(d):
            return False
        low[j, j] = math.sqrt(d)
        for i in range(j + 1, n):
            v = a[i, j]
            for k in range(j):
                v -= low[i, k] * low[j, k]
            low[i, j] = v / low[j, j]
    return True


def warm_up(coeffs: np.ndarray) -> None:
    """Compile (or load from cache) the kernels once, outside any timed path."""
    z = np.zeros(4)
    ideal_steer_angles(z, z, z, z, z, 0.5, 0.1, 1e-3, np.empty(4), np.empty(4, np.bool_))
    out = np.empty((8, 4))
    tyre_forces(z, z, np.full(4, 1000.0), np.ones(4), coeffs, out)
    allocation(z, z, np.ones(4), z, np.full(4, 1000.0), np.ones(4), np.ones(4), AllocationModel(z, z, 0.5, coeffs),
               allocation_out())


def allocation_out() -> AllocationOut:
    """Fresh output arrays of :func:`allocation`."""
    return AllocationOut(np.empty(3), np.empty((3, N_Z)), np.empty(4), np.empty(4), np.empty(4), np.empty(4),
                         np.empty(4))
