"""Compiled (numba) sample of the eight servo loops: the drive PI with anti-windup and limits and
the steer servo-compensator with its rate-limited reference, over the four wheels in one call.
``servo.ServoBank`` owns the state and the settings; this owns the arithmetic (the per-wheel
numpy expressions cost more in call overhead than in arithmetic at 400 Hz).
"""

from __future__ import annotations

import math

import numba
import numpy as np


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


@numba.njit(cache=True)
def servo_step(omega_ref, omega, feedforward, delta_ref, delta, delta_rate,
               integral, xi, steer_torque_model, delta_ref_filtered,
               kp, ki, k_delta, k_rate, k_torque, k_int, ts, drive_limit, power_limit, i_d, int_limit,
               rate_limit, travel, steer_limit, i_s, lag_s):
    """One sample; updates ``integral``, ``xi``, ``steer_torque_model`` and ``delta_ref_filtered``
    in place and returns (drive, steer, omega_error, delta_error, feedback, drive_saturated,
    steer_saturated)."""
    n = omega.shape[0]
    drive = np.empty(n)
    steer = np.empty(n)
    e_omega = np.empty(n)
    e_delta = np.empty(n)
    feedback = np.empty(n)
    drive_sat = np.zeros(n, dtype=np.bool_)
    steer_sat = np.zeros(n, dtype=np.bool_)
    target = nearest_reachable(delta_ref, delta, travel)
    max_step = rate_limit * ts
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
        raw_s = -(k_delta * ed + k_rate * delta_rate[i] + k_torque * steer_torque_model[i]) - k_int * xi[i]
        us = min(max(raw_s, -steer_limit), steer_limit)
        sat_s = us != raw_s
        if not (sat_s and _sign(ed) == _sign(xi[i])):
            xi[i] += ts * ed
        steer_torque_model[i] = i_s * us + (steer_torque_model[i] - i_s * us) * lag_s
        steer[i], e_delta[i], steer_sat[i] = us, target[i] - delta[i], sat_s
    return drive, steer, e_omega, e_delta, feedback, drive_sat, steer_sat


def warm_up() -> None:
    """Compile (or load from the numba cache) now, not on the first control sample."""
    z = np.zeros(4)
    servo_step(z, z, z, z, z, z, z.copy(), z.copy(), z.copy(), z.copy(),
               1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0025, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.5)
