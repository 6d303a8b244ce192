"""Compiled substep loop of the plant (numba). The tyre is agv_vehicle's kernel ``_tyre`` (the one
tyre model); the equations are those documented in plant.py."""

from __future__ import annotations

import math

import numba
import numpy as np

from agv_vehicle._kernels import _tyre, corner_velocity, to_wheel_plane

# State vector layout.
X, Y, PSI, VX, VY, R = range(6)
OMEGA = slice(6, 10)
WHEEL_ANGLE = slice(10, 14)
DRIVE_TORQUE = slice(14, 18)
DELTA = slice(18, 22)
DELTA_RATE = slice(22, 26)
STEER_TORQUE = slice(26, 30)
KAPPA = slice(30, 34)
ALPHA = slice(34, 38)
LOAD_FILTER = slice(38, 42)   # ax_f, ax_f', ay_f, ay_f'
TIME = 42
N_STATE = 43
# Output vector layout.
OUT_FX = slice(0, 4)
OUT_FY = slice(4, 8)
OUT_FZ = slice(8, 12)
OUT_ACCEL = slice(12, 15)     # ax, ay (inertial, body axes), r_dot
OUT_DRIVE_SAT = slice(15, 19)
OUT_STEER_SAT = slice(19, 23)
N_OUT = 23
# Parameter vector layout.
(P_RE, P_JW, P_BW, P_FR, P_ID, P_TLIM, P_PLIM, P_IST, P_SLIM, P_JS, P_BS, P_TRAVEL, P_TRAIL,
 P_ALIGN, P_SIGMA, P_MASS, P_IZ, P_DECAY_D, P_DECAY_S, P_RR_EPS, P_H) = range(21)
P_FZ_STATIC = 21
P_DFZ_DAX = 25
P_DFZ_DAY = 29
P_XW = 33
P_YW = 37
P_LT = 41            # load filter: ax block a11 a12 a21 a22 b1 b2, then ay block
N_PARAMS = 53


@numba.njit(cache=True, inline="always")
def _relax(x, u, rate, h):
    """Exact update of x' = u - rate * x over h (constant u, rate); finite for rate -> 0."""
    if rate * h > 1e-9:
        return x * math.exp(-rate * h) - u * math.expm1(-rate * h) / rate
    return x + u * h


@numba.njit(cache=True)
def advance(s, u_d, u_s, substeps, p, coeffs, mu, out):
    """Advance state ``s`` by ``substeps`` substeps of p[P_H] with motor torque commands."""
    h = p[P_H]
    re = p[P_RE]
    for _ in range(substeps):
        vx, vy, r = s[VX], s[VY], s[R]
        # Loads from the filtered accelerations (state before this substep).
        ax_f, ay_f = s[38], s[40]
        fx_tot = 0.0
        fy_tot = 0.0
        mz = 0.0
        for i in range(4):
            # Actuators: command at the wheel, torque and power limits, first-order motor lag.
            omega = s[6 + i]
            t_cmd = min(max(p[P_ID] * u_d[i], -p[P_TLIM]), p[P_TLIM])
            p_lim = p[P_PLIM] / max(abs(omega), 1e-3)
            out[15 + i] = 1.0 if abs(t_cmd) >= min(p[P_TLIM], p_lim) - 1e-9 else 0.0
            t_cmd = min(max(t_cmd, -p_lim), p_lim)
            s[14 + i] = t_cmd + (s[14 + i] - t_cmd) * p[P_DECAY_D]
            st_cmd = min(max(p[P_IST] * u_s[i], -p[P_SLIM]), p[P_SLIM])
            out[19 + i] = 1.0 if abs(st_cmd) >= p[P_SLIM] - 1e-9 else 0.0
            s[26 + i] = st_cmd + (s[26 + i] - st_cmd) * p[P_DECAY_S]
            # Contact-point kinematics in the wheel plane.
            xw, yw = p[P_XW + i], p[P_YW + i]
            cd, sd = math.cos(s[18 + i]), math.sin(s[18 + i])
            vcx, vcy = corner_velocity(vx, vy, r, xw, yw)
            vwx, vwy = to_wheel_plane(vcx, vcy, cd, sd)
            # Transient slips: sigma x' + |v_wx| x = (omega Re - v_wx) resp. (-v_wy).
            rate = abs(vwx) / p[P_SIGMA]
            s[30 + i] = _relax(s[30 + i], (omega * re - vwx) / p[P_SIGMA], rate, h)
            s[34 + i] = _relax(s[34 + i], -vwy / p[P_SIGMA], rate, h)
            fz = max(p[P_FZ_STATIC + i] + p[P_DFZ_DAX + i] * ax_f + p[P_DFZ_DAY + i] * ay_f, 0.0)
            f = _tyre(s[30 + i], s[34 + i], fz, mu[i], coeffs)
            fx, fy = f[0], f[1]
            out[i] = fx
            out[4 + i] = fy
            out[8 + i] = fz
            fxb = cd * fx - sd * fy
            fyb = sd * fx + cd * fy
            fx_tot += fxb
            fy_tot += fyb
            mz += xw * fyb - yw * fxb
            # Wheel spin, semi-implicit in the viscous term; rolling resistance with a smooth sign.
            rolling = p[P_FR] * fz * re * math.tanh(omega / p[P_RR_EPS])
            s[6 + i] = (omega * p[P_JW] + h * (s[14 + i] - re * fx - rolling)) / (p[P_JW] + h * p[P_BW])
            s[10 + i] += h * s[6 + i]
            # Steering: Js delta'' = Ts - Bs delta' - aligning moment; end stops at the travel limit.
            align = p[P_TRAIL] * fy if p[P_ALIGN] > 0.5 else 0.0
            s[22 + i] = (s[22 + i] * p[P_JS] + h * (s[26 + i] - align)) / (p[P_JS] + h * p[P_BS])
            s[18 + i] += h * s[22 + i]
            if abs(s[18 + i]) > p[P_TRAVEL]:
                s[18 + i] = p[P_TRAVEL] if s[18 + i] > 0.0 else -p[P_TRAVEL]
                s[22 + i] = 0.0
        # Body: two-track equations, semi-implicit Euler.
        ax_in = fx_tot / p[P_MASS]
        ay_in = fy_tot / p[P_MASS]
        r_dot = mz / p[P_IZ]
        vx_new = vx + h * (ax_in + r * vy)
        vy_new = vy + h * (ay_in - r * vx)
        r_new = r + h * r_dot
        s[VX], s[VY], s[R] = vx_new, vy_new, r_new
        cp, sp = math.cos(s[PSI]), math.sin(s[PSI])
        s[X] += h * (cp * vx_new - sp * vy_new)
        s[Y] += h * (sp * vx_new + cp * vy_new)
        s[PSI] += h * r_new
        s[TIME] += h
        # Load-transfer filters (exact ZOH discretisation, precomputed).
        a0, a1 = s[38], s[39]
        s[38] = p[P_LT] * a0 + p[P_LT + 1] * a1 + p[P_LT + 4] * ax_in
        s[39] = p[P_LT + 2] * a0 + p[P_LT + 3] * a1 + p[P_LT + 5] * ax_in
        b0, b1 = s[40], s[41]
        s[40] = p[P_LT + 6] * b0 + p[P_LT + 7] * b1 + p[P_LT + 10] * ay_in
        s[41] = p[P_LT + 8] * b0 + p[P_LT + 9] * b1 + p[P_LT + 11] * ay_in
        out[12] = ax_in
        out[13] = ay_in
        out[14] = r_dot


def warm_up(p, coeffs) -> None:
    s = np.zeros(N_STATE)
    advance(s, np.zeros(4), np.zeros(4), 1, p, coeffs, np.ones(4), np.zeros(N_OUT))
