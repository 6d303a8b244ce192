"""Servo design and verification in the frequency domain (no ROS; report section 6.1).

Drive (per wheel): motor lag tau_d and wheel inertia, T' = (i_d u - T)/tau_d, J w' = T - B w (the tyre
force is a disturbance the feedforward compensates); a discrete PI on w whose proportional gain is
found by root-finding so the closed loop's -3 dB bandwidth equals the target, integral zero at
0.15 of it (``integral_ratio``).
Steer (per wheel): motor lag tau_s and steer inertia, Ts' = (i_st u - Ts)/tau_s, Js d'' = Ts - Bs d';
Davison servo-compensator: integral of the steer error plus state feedback, gains by discrete LQR on
the augmented model, the weight scale found by root-finding for the target bandwidth.
Every figure (bandwidth, gain and phase margin) is computed from the discretised loop's frequency
response, not assumed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_are
from scipy.optimize import brentq
from scipy.signal import cont2discrete

from agv_vehicle import VehicleParams

_FREQS = None


def frequency_grid(ts: float, n: int = 4000) -> np.ndarray:
    """Frequencies [Hz] from 0.01 Hz to just below Nyquist, log-spaced."""
    return np.logspace(-2, math.log10(0.499 / ts), n)


def state_response(a, b, ts, freqs) -> np.ndarray:
    """(z I - A)^-1 B at z = e^{j w ts} for each of ``freqs`` [Hz], shape (len(freqs), n): one
    batched solve (a design's bandwidth search evaluates it some 40 times on 4000 frequencies; a
    solve per frequency made the servos' start-up take seconds)."""
    n = a.shape[0]
    z = np.exp(2j * math.pi * np.asarray(freqs) * ts)
    systems = z[:, None, None] * np.eye(n) - a
    rhs = np.broadcast_to(np.asarray(b, dtype=complex).reshape(1, n, 1), (len(z), n, 1))
    return np.linalg.solve(systems, rhs)[:, :, 0]


def freq_response(a, b, c, d, ts, freqs):
    """H(e^{j w ts}) of a discrete SISO state-space system at ``freqs`` [Hz]."""
    return state_response(a, b, ts, freqs) @ np.asarray(c, dtype=float).reshape(-1) + d


def bandwidth_hz(h: np.ndarray, freqs: np.ndarray) -> float:
    """First frequency where |H| falls below |H(0)|/sqrt(2) (log-interpolated)."""
    mag = np.abs(h) / abs(h[0])
    below = np.nonzero(mag < 1.0 / math.sqrt(2.0))[0]
    if below.size == 0:
        return float(freqs[-1])
    i = below[0]
    if i == 0:
        return float(freqs[0])
    m0, m1 = mag[i - 1], mag[i]
    target = 1.0 / math.sqrt(2.0)
    frac = (m0 - target) / (m0 - m1)
    return float(10 ** (math.log10(freqs[i - 1]) + frac * (math.log10(freqs[i]) - math.log10(freqs[i - 1]))))


def margins(loop: np.ndarray, freqs: np.ndarray):
    """Gain margin [dB] and phase margin [deg] of an open-loop frequency response."""
    mag = np.abs(loop)
    phase = np.unwrap(np.angle(loop))
    # Phase margin at the (first) gain crossover.
    cross = np.nonzero((mag[:-1] >= 1.0) & (mag[1:] < 1.0))[0]
    pm = float("inf")
    if cross.size:
        i = cross[0]
        pm = math.degrees(phase[i] + math.pi)
        pm = (pm + 180.0) % 360.0 - 180.0
    # Gain margin where the (unwrapped) phase crosses -180 deg + k 360 deg.
    branch = np.floor((phase + math.pi) / (2 * math.pi))
    pc = np.nonzero(np.diff(branch) != 0)[0]
    gm = float("inf")
    if pc.size:
        gm = float(-20.0 * math.log10(max(mag[pc].max(), 1e-300)))
    return gm, pm


@dataclass(frozen=True)
class DriveGains:
    kp: float      # motor torque per rad/s error [N m s/rad]
    ki: float      # [N m /rad]
    bandwidth: float
    gain_margin_db: float
    phase_margin_deg: float


@dataclass(frozen=True)
class SteerGains:
    k: np.ndarray  # state feedback on [delta, delta_rate, steer_torque] (motor torque units)
    k_int: float   # gain on the integral of (delta - delta_ref)
    bandwidth: float
    gain_margin_db: float
    phase_margin_deg: float
    overshoot: float


def drive_plant(params: VehicleParams, ts: float):
    d, w = params.drive, params.wheel
    a = np.array([[-1.0 / d.motor_time_constant, 0.0], [1.0 / w.inertia, -w.viscous_friction / w.inertia]])
    b = np.array([[d.gear_ratio / d.motor_time_constant], [0.0]])
    c = np.array([[0.0, 1.0]])
    ad, bd, cd, _, _ = cont2discrete((a, b, c, np.zeros((1, 1))), ts, method="zoh")
    return ad, bd, cd


def drive_closed_loop(ad, bd, cd, kp, ki, ts):
    """Closed loop r -> w of the PI u = kp e + I, I+ = I + ki ts e (e = r - w)."""
    n = ad.shape[0]
    acl = np.zeros((n + 1, n + 1))
    acl[:n, :n] = ad - bd @ (kp * cd)
    acl[:n, n:] = bd
    acl[n:, :n] = -ki * ts * cd
    acl[n, n] = 1.0
    bcl = np.vstack([bd * kp, [[ki * ts]]])
    ccl = np.hstack([cd, [[0.0]]])
    return acl, bcl, ccl


def design_drive(params: VehicleParams, ts: float, bandwidth: float, integral_ratio: float = 0.15
                 ) -> DriveGains:
    ad, bd, cd = drive_plant(params, ts)
    freqs = frequency_grid(ts)
    w = params.wheel

    def gains(scale):
        kp = scale * 2 * math.pi * bandwidth * w.inertia / params.drive.gear_ratio
        return kp, kp * 2 * math.pi * bandwidth * integral_ratio

    def bw_error(scale):
        kp, ki = gains(scale)
        return bandwidth_hz(freq_response(*drive_closed_loop(ad, bd, cd, kp, ki, ts), 0.0, ts, freqs),
                            freqs) - bandwidth

    scale = brentq(bw_error, 0.05, 20.0, xtol=1e-6)
    kp, ki = gains(scale)
    bw = bandwidth_hz(freq_response(*drive_closed_loop(ad, bd, cd, kp, ki, ts), 0.0, ts, freqs), freqs)
    plant = freq_response(ad, bd, cd, 0.0, ts, freqs)
    z = np.exp(2j * math.pi * freqs * ts)
    controller = kp + ki * ts / (z - 1.0)
    gm, pm = margins(controller * plant, freqs)
    return DriveGains(kp, ki, bw, gm, pm)


def steer_plant(params: VehicleParams, ts: float):
    s = params.steer
    a = np.array([[0.0, 1.0, 0.0], [0.0, -s.viscous_friction / s.inertia, 1.0 / s.inertia],
                  [0.0, 0.0, -1.0 / s.motor_time_constant]])
    b = np.array([[0.0], [0.0], [s.gear_ratio / s.motor_time_constant]])
    c = np.array([[1.0, 0.0, 0.0]])
    ad, bd, cd, _, _ = cont2discrete((a, b, c, np.zeros((1, 1))), ts, method="zoh")
    return ad, bd, cd


def steer_lqr(ad, bd, cd, ts, q_angle, q_rate, q_int, r):
    n = ad.shape[0]
    aa = np.zeros((n + 1, n + 1))
    aa[:n, :n] = ad
    aa[n, :n] = ts * cd
    aa[n, n] = 1.0
    ba = np.vstack([bd, [[0.0]]])
    q = np.diag([q_angle, q_rate, 0.0, q_int])
    p = solve_discrete_are(aa, ba, q, np.array([[r]]))
    k = np.linalg.solve(np.array([[r]]) + ba.T @ p @ ba, ba.T @ p @ aa)
    return k[0, :n], float(k[0, n])


def steer_closed_loop(ad, bd, cd, k, k_int, ts):
    """Closed loop r -> delta of u = -k (x - [r, 0, 0]) - k_int xi, xi+ = xi + ts (delta - r)."""
    n = ad.shape[0]
    acl = np.zeros((n + 1, n + 1))
    acl[:n, :n] = ad - bd @ k[None, :]
    acl[:n, n] = -bd[:, 0] * k_int
    acl[n, :n] = ts * cd
    acl[n, n] = 1.0
    bcl = np.zeros((n + 1, 1))
    bcl[:n, 0] = bd[:, 0] * k[0]
    bcl[n, 0] = -ts
    ccl = np.hstack([cd, [[0.0]]])
    return acl, bcl, ccl


def step_overshoot(acl, bcl, ccl, steps=2000) -> float:
    x = np.zeros(acl.shape[0])
    y = np.empty(steps)
    for i in range(steps):
        x = acl @ x + bcl[:, 0]
        y[i] = (ccl @ x).item()
    return float(max(y.max() / y[-1] - 1.0, 0.0))


def design_steer(params: VehicleParams, ts: float, bandwidth: float, q_rate: float = 0.001,
                 q_int: float = 0.1, r: float = 1.0) -> SteerGains:
    """LQR weights Q = rho * diag(1, q_rate, 0, q_int), R = r; rho by root-finding for the bandwidth."""
    ad, bd, cd = steer_plant(params, ts)
    freqs = frequency_grid(ts)

    def closed(rho):
        k, ki = steer_lqr(ad, bd, cd, ts, rho, rho * q_rate, rho * q_int, r)
        return k, ki, steer_closed_loop(ad, bd, cd, k, ki, ts)

    def bw_error(log_rho):
        return bandwidth_hz(freq_response(*closed(10 ** log_rho)[2], 0.0, ts, freqs), freqs) - bandwidth

    log_rho = brentq(bw_error, 0.0, 6.0, xtol=1e-6)
    k, ki, cl = closed(10 ** log_rho)
    bw = bandwidth_hz(freq_response(*cl, 0.0, ts, freqs), freqs)
    # Loop broken at the plant input: L = K_total(z) P_x(z) (state feedback + integral).
    z = np.exp(2j * math.pi * freqs * ts)
    x_per_u = state_response(ad, bd, ts, freqs)
    delta_per_u = x_per_u @ cd.reshape(-1)
    loop = x_per_u @ k + ki * ts / (z - 1.0) * delta_per_u
    gm, pm = margins(loop, freqs)
    return SteerGains(k, ki, bw, gm, pm, step_overshoot(*cl))
