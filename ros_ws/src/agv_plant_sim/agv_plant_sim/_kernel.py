"""Compiled substep loop of the plant (numba). The tyre is agv_vehicle's kernel ``_tyre`` (the one
tyre model); the equations are those documented in plant.py."""

from __future__ import annotations

import math

import numba
import numpy as np

from agv_vehicle._kernels import _tyre, corner_velocity, relax as _relax, to_wheel_plane

# State vector layout: scalars, then per-wheel blocks of four (wheel order [1L, 1R, 2L, 2R]) that
# start at the *0 offsets; the kernel reads s[OMEGA0 + i] (numba folds the module constants).
X, Y, PSI, VX, VY, R = range(6)
OMEGA0 = 6                 # wheel spin rate [rad/s]
WHEEL_ANGLE0 = 10          # wheel rotation angle [rad]
DRIVE_TORQUE0 = 14         # drive torque at the wheel after the motor lag [N m]
DELTA0 = 18                # steer angle [rad]
DELTA_RATE0 = 22           # steer rate [rad/s]
STEER_TORQUE0 = 26         # steer torque at the steer axis after the motor lag [N m]
KAPPA0 = 30                # transient longitudinal slip [-]
ALPHA0 = 34                # transient lateral slip [-]
AX_F, AX_F_RATE, AY_F, AY_F_RATE = 38, 39, 40, 41   # load-transfer filter states [m/s^2, m/s^3]
TIME = 42
N_STATE = 43


def _wheels(first: int) -> slice:
    return slice(first, first + 4)


OMEGA, WHEEL_ANGLE, DRIVE_TORQUE = _wheels(OMEGA0), _wheels(WHEEL_ANGLE0), _wheels(DRIVE_TORQUE0)
DELTA, DELTA_RATE, STEER_TORQUE = _wheels(DELTA0), _wheels(DELTA_RATE0), _wheels(STEER_TORQUE0)
KAPPA, ALPHA = _wheels(KAPPA0), _wheels(ALPHA0)
LOAD_FILTER = slice(AX_F, AY_F_RATE + 1)
# Output vector layout.
OUT_FX0, OUT_FY0, OUT_FZ0 = 0, 4, 8                 # tyre forces in the wheel plane, loads [N]
OUT_AX, OUT_AY, OUT_R_DOT = 12, 13, 14              # inertial ax, ay (body axes), yaw acceleration
OUT_DRIVE_SAT0, OUT_STEER_SAT0 = 15, 19             # 1.0 where the command hit a limit
N_OUT = 23
OUT_FX, OUT_FY, OUT_FZ = _wheels(OUT_FX0), _wheels(OUT_FY0), _wheels(OUT_FZ0)
OUT_ACCEL = slice(OUT_AX, OUT_R_DOT + 1)
OUT_DRIVE_SAT, OUT_STEER_SAT = _wheels(OUT_DRIVE_SAT0), _wheels(OUT_STEER_SAT0)
# Parameter vector layout.
(P_RE, P_JW, P_BW, P_FR, P_ID, P_TLIM, P_PLIM, P_IST, P_SLIM, P_JS, P_BS, P_TRAVEL, P_TRAIL,
 P_ALIGN, P_SIGMA, P_MASS, P_IZ, P_DECAY_D, P_DECAY_S, P_RR_EPS, P_H) = range(21)
P_FZ_STATIC = 21     # four static loads [N]
P_DFZ_DAX = 25       # four load transfers per unit ax [N s^2/m]
P_DFZ_DAY = 29       # ... per unit ay
P_XW = 33            # four wheel positions x [m]
P_YW = 37            # ... y
# Load filters: the exact ZOH update [f, f'] <- A [f, f'] + B u of the ax block, then of the ay block.
P_LT_AX = 41
P_LT_AY = 47
LT_A11, LT_A12, LT_A21, LT_A22, LT_B1, LT_B2 = range(6)
N_PARAMS = 53


@numba.njit(cache=True)
def advance(s, u_d, u_s, substeps, p, coeffs, mu, out):
    """Advance state ``s`` by ``substeps`` substeps of p[P_H] with motor torque commands."""
    h = p[P_H]
    re = p[P_RE]
    for _ in range(substeps):
        vx, vy, r = s[VX], s[VY], s[R]
        # Loads from the filtered accelerations (state before this substep).
        ax_f, ay_f = s[AX_F], s[AY_F]
        fx_tot = 0.0
        fy_tot = 0.0
        mz = 0.0
        for i in range(4):
            # Actuators: command at the wheel, torque and power limits, first-order motor lag.
            omega = s[OMEGA0 + i]
            t_cmd = min(max(p[P_ID] * u_d[i], -p[P_TLIM]), p[P_TLIM])
            p_lim = p[P_PLIM] / max(abs(omega), 1e-3)
            out[OUT_DRIVE_SAT0 + i] = 1.0 if abs(t_cmd) >= min(p[P_TLIM], p_lim) - 1e-9 else 0.0
            t_cmd = min(max(t_cmd, -p_lim), p_lim)
            s[DRIVE_TORQUE0 + i] = t_cmd + (s[DRIVE_TORQUE0 + i] - t_cmd) * p[P_DECAY_D]
            st_cmd = min(max(p[P_IST] * u_s[i], -p[P_SLIM]), p[P_SLIM])
            out[OUT_STEER_SAT0 + i] = 1.0 if abs(st_cmd) >= p[P_SLIM] - 1e-9 else 0.0
            s[STEER_TORQUE0 + i] = st_cmd + (s[STEER_TORQUE0 + i] - st_cmd) * p[P_DECAY_S]
            # Contact-point kinematics in the wheel plane.
            xw, yw = p[P_XW + i], p[P_YW + i]
            cd, sd = math.cos(s[DELTA0 + i]), math.sin(s[DELTA0 + i])
            vcx, vcy = corner_velocity(vx, vy, r, xw, yw)
            vwx, vwy = to_wheel_plane(vcx, vcy, cd, sd)
            # Transient slips: sigma x' + |v_wx| x = (omega Re - v_wx) resp. (-v_wy).
            rate = abs(vwx) / p[P_SIGMA]
            s[KAPPA0 + i] = _relax(s[KAPPA0 + i], (omega * re - vwx) / p[P_SIGMA], rate, h)
            s[ALPHA0 + i] = _relax(s[ALPHA0 + i], -vwy / p[P_SIGMA], rate, h)
            fz = max(p[P_FZ_STATIC + i] + p[P_DFZ_DAX + i] * ax_f + p[P_DFZ_DAY + i] * ay_f, 0.0)
            fx, fy, _, _, _, _, _, _ = _tyre(s[KAPPA0 + i], s[ALPHA0 + i], fz, mu[i], coeffs)
            out[OUT_FX0 + i] = fx
            out[OUT_FY0 + i] = fy
            out[OUT_FZ0 + i] = fz
            fxb = cd * fx - sd * fy
            fyb = sd * fx + cd * fy
            fx_tot += fxb
            fy_tot += fyb
            mz += xw * fyb - yw * fxb
            # Wheel spin, semi-implicit in the viscous term; rolling resistance with a smooth sign.
            rolling = p[P_FR] * fz * re * math.tanh(omega / p[P_RR_EPS])
            s[OMEGA0 + i] = (omega * p[P_JW] + h * (s[DRIVE_TORQUE0 + i] - re * fx - rolling)) / (p[P_JW] + h * p[P_BW])
            s[WHEEL_ANGLE0 + i] += h * s[OMEGA0 + i]
            # Steering: Js delta'' = Ts - Bs delta' - aligning moment; end stops at the travel limit.
            align = p[P_TRAIL] * fy if p[P_ALIGN] > 0.5 else 0.0
            s[DELTA_RATE0 + i] = (s[DELTA_RATE0 + i] * p[P_JS] + h * (s[STEER_TORQUE0 + i] - align)) / (p[P_JS] + h * p[P_BS])
            s[DELTA0 + i] += h * s[DELTA_RATE0 + i]
            if abs(s[DELTA0 + i]) > p[P_TRAVEL]:
                s[DELTA0 + i] = p[P_TRAVEL] if s[DELTA0 + i] > 0.0 else -p[P_TRAVEL]
                s[DELTA_RATE0 + i] = 0.0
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
        a0, a1 = s[AX_F], s[AX_F_RATE]
        s[AX_F] = p[P_LT_AX + LT_A11] * a0 + p[P_LT_AX + LT_A12] * a1 + p[P_LT_AX + LT_B1] * ax_in
        s[AX_F_RATE] = p[P_LT_AX + LT_A21] * a0 + p[P_LT_AX + LT_A22] * a1 + p[P_LT_AX + LT_B2] * ax_in
        b0, b1 = s[AY_F], s[AY_F_RATE]
        s[AY_F] = p[P_LT_AY + LT_A11] * b0 + p[P_LT_AY + LT_A12] * b1 + p[P_LT_AY + LT_B1] * ay_in
        s[AY_F_RATE] = p[P_LT_AY + LT_A21] * b0 + p[P_LT_AY + LT_A22] * b1 + p[P_LT_AY + LT_B2] * ay_in
        out[OUT_AX] = ax_in
        out[OUT_AY] = ay_in
        out[OUT_R_DOT] = r_dot


def warm_up(p, coeffs) -> None:
    s = np.zeros(N_STATE)
    advance(s, np.zeros(4), np.zeros(4), 1, p, coeffs, np.ones(4), np.zeros(N_OUT))
