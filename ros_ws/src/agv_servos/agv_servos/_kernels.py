"""Compiled (numba) sample of the eight servo loops: the drive PI with anti-windup and limits and
the steer servo-compensator with its rate-limited reference, over the four wheels in one call.
``servo.ServoBank`` owns the state and the settings; this owns the arithmetic (the per-wheel
numpy expressions cost more in call overhead than in arithmetic at 400 Hz).
"""

from __future__ import annotations

import math
from collections import namedtuple

import numba
import numpy as np

from agv_vehicle._kernels import _tyre


@numba.njit(cache=True)
def _sign(v):
    return 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)


@numba.njit(cache=True)
def nearest_reachable(delta_ref, delta, travel):
    """The angle delta_ref + 2 pi n (|n| <= 2) nearest the measured delta among those within
    +-travel (the first such n on ties), clipped to the travel."""
    out = np.empty(delta_ref.shape[0])
    for i in range(delta_ref.shape[0]):
        best = delta_ref[i] - 4.0 * math.pi
        best_cost = np.inf
        for n in range(-2, 3):
            cand = delta_ref[i] + 2.0 * math.pi * n
            if abs(cand) <= travel and abs(cand - delta[i]) < best_cost:
                best, best_cost = cand, abs(cand - delta[i])
        out[i] = min(max(best, -travel), travel)
    return out


# Feedforward tyre force models (ServoSettings.feedforward / feedforward_tyre).
FF_OFF, FF_LINEAR, FF_MAGIC_FORMULA = 0, 1, 2
# Layout of the constants vector of servo_sample (ServoBank builds it once).
(KP, KI, K_DELTA, K_RATE, K_TORQUE, K_INT, TS, DRIVE_LIMIT, POWER_LIMIT, I_D, INT_LIMIT, RATE_LIMIT, TRAVEL,
 STEER_LIMIT, I_S, LAG_S, INERTIA, VISCOUS, RE, SLIP_STIFFNESS, STEER_VISCOUS, STEER_RATE_FF) = range(22)
N_CONSTANTS = 22


# The servo kernels' inputs, grouped (numba takes them as typed tuples of four-wheel arrays).
WheelReferences = namedtuple("WheelReferences", "omega omega_dot kappa alpha fz delta mu")
Joints = namedtuple("Joints", "omega delta delta_rate")
# Loop state, updated in place: drive integrators, steer integrators, the steer torque the motor lag
# model expects from the commands sent, and the rate-limited steer reference.
ServoState = namedtuple("ServoState", "integral xi steer_torque_model delta_ref_filtered")


@numba.njit(cache=True)
def servo_step(omega_ref, feedforward, delta_ref, joints, state, k):
    """One sample with the constants vector ``k``; updates ``state`` in place and returns (drive,
    steer, omega_error, delta_error, feedback, drive_saturated, steer_saturated)."""
    omega, delta, delta_rate = joints.omega, joints.delta, joints.delta_rate
    integral, xi, steer_torque_model, delta_ref_filtered = (state.integral, state.xi, state.steer_torque_model,
                                                            state.delta_ref_filtered)
    kp, ki, ts, int_limit = k[KP], k[KI], k[TS], k[INT_LIMIT]
    drive_limit, power_limit, i_d = k[DRIVE_LIMIT], k[POWER_LIMIT], k[I_D]
    k_delta, k_rate, k_torque, k_int = k[K_DELTA], k[K_RATE], k[K_TORQUE], k[K_INT]
    steer_limit, i_s, lag_s = k[STEER_LIMIT], k[I_S], k[LAG_S]
    n = omega.shape[0]
    drive = np.empty(n)
    steer = np.empty(n)
    e_omega = np.empty(n)
    e_delta = np.empty(n)
    feedback = np.empty(n)
    drive_sat = np.zeros(n, dtype=np.bool_)
    steer_sat = np.zeros(n, dtype=np.bool_)
    target = nearest_reachable(delta_ref, delta, k[TRAVEL])
    max_step = k[RATE_LIMIT] * ts
    for i in range(n):
        # --- drive: PI + feedforward, torque and power limits, anti-windup ---
        e = omega_ref[i] - omega[i]
        fb = kp * e + integral[i]
        raw = feedforward[i] + fb
        limit = min(drive_limit, power_limit / i_d / max(abs(omega[i]), 1e-3))
        u = min(max(raw, -limit), limit)
        saturated = u != raw
        # Clamp, and freeze while saturated in the direction of the error.
        if not saturated or _sign(e) != _sign(raw):
            integral[i] += ki * ts * e
        integral[i] = min(max(integral[i], -int_limit), int_limit)
        drive[i], e_omega[i], feedback[i], drive_sat[i] = u, e, fb, saturated
        # --- steer: rate-limited reference, state feedback + integral ---
        step = min(max(target[i] - delta_ref_filtered[i], -max_step), max_step)
        ref = delta_ref_filtered[i] + step
        delta_ref_filtered[i] = ref
        ed = delta[i] - ref
        # The reference's own motion (step / ts of the rate-limited reference, when STEER_RATE_FF is
        # 1): the state it implies, x_ref = (ref, rate, b rate) and its input b rate / i_s, so that
        # a steer angle turning at a steady rate is followed without the lag that the rate and
        # torque feedback would otherwise hold against it (b = the steer's viscous friction).
        rate_ref = k[STEER_RATE_FF] * step / ts
        torque_ref = k[STEER_VISCOUS] * rate_ref
        raw_s = (torque_ref / i_s - (k_delta * ed + k_rate * (delta_rate[i] - rate_ref)
                                      + k_torque * (steer_torque_model[i] - torque_ref)) - k_int * xi[i])
        us = min(max(raw_s, -steer_limit), steer_limit)
        sat_s = us != raw_s
        if not (sat_s and _sign(ed) == _sign(xi[i])):
            xi[i] += ts * ed
        steer_torque_model[i] = i_s * us + (steer_torque_model[i] - i_s * us) * lag_s
        steer[i], e_delta[i], steer_sat[i] = us, target[i] - delta[i], sat_s
    return drive, steer, e_omega, e_delta, feedback, drive_sat, steer_sat


@numba.njit(cache=True)
def drive_feedforward(omega_ref, omega_dot_ref, kappa_ref, alpha_ref, fz, mu, mode, k, coeffs, out):
    """u_ff = (J w_dot_ref + B w_ref + Re F_x,ref) / i_d per wheel, F_x,ref from the linear slip
    stiffness (c_kappa Fz kappa_ref, report eq. 6.3) or the shared Magic Formula at the reference
    slips, both scaled by the friction scale ``mu`` the DIA allocated with; zero with FF_OFF."""
    for i in range(omega_ref.shape[0]):
        if mode == FF_OFF:
            out[i] = 0.0
            continue
        if mode == FF_LINEAR:
            fx = mu[i] * k[SLIP_STIFFNESS] * fz[i] * kappa_ref[i]
        else:
            fx = _tyre(kappa_ref[i], alpha_ref[i], max(fz[i], 0.0), mu[i], coeffs)[0]
        out[i] = (k[INERTIA] * omega_dot_ref[i] + k[VISCOUS] * omega_ref[i] + k[RE] * fx) / k[I_D]


@numba.njit(cache=True)
def servo_sample(refs, joints, state, k, ff_mode, coeffs):
    """Feedforward and one servo_step with the constants vector ``k``: (drive, steer, omega_error,
    delta_error, feedback, drive_saturated, steer_saturated, feedforward)."""
    ff = np.empty(refs.omega.shape[0])
    drive_feedforward(refs.omega, refs.omega_dot, refs.kappa, refs.alpha, refs.fz, refs.mu, ff_mode, k, coeffs, ff)
    drive, steer, e, e_delta, fb, sat, steer_sat = servo_step(refs.omega, ff, refs.delta, joints, state, k)
    return drive, steer, e, e_delta, fb, sat, steer_sat, ff


def warm_up() -> None:
    """Compile (or load from the numba cache) now, not on the first control sample."""
    z = np.zeros(4)
    k = np.ones(N_CONSTANTS)
    k[TS] = 0.0025
    for mode in (FF_OFF, FF_LINEAR, FF_MAGIC_FORMULA):
        servo_sample(WheelReferences(z, z, z, z, np.full(4, 1000.0), z, np.ones(4)), Joints(z, z, z),
                     ServoState(z.copy(), z.copy(), z.copy(), z.copy()), k, mode, np.ones(12))
