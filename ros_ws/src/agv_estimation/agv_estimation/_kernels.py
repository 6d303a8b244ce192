"""Compiled (numba) linear algebra of the planar EKF: covariance propagation, the Kalman update in
Joseph form with an SPD (Cholesky) inverse of the innovation covariance, and the per-wheel
encoder update with its gating. ``ekf.PlanarEkf`` owns the model; these own the arithmetic only
(the 7-state filter is too small for numpy's per-call overhead: about 10x faster compiled).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from agv_vehicle._kernels import cholesky, corner_velocity, to_wheel_plane

N = 7
X, Y, PSI, VX, VY, R, BG = range(N)


@numba.njit(cache=True)
def spd_inverse(a):
    """Inverse of a symmetric positive-definite matrix by Cholesky; (inverse, ok)."""
    n = a.shape[0]
    low = np.zeros((n, n))
    if not cholesky(a, low, 0.0):
        return low, False
    inv_low = np.zeros((n, n))      # L^-1 by forward substitution
    for j in range(n):
        inv_low[j, j] = 1.0 / low[j, j]
        for i in range(j + 1, n):
            v = 0.0
            for k in range(j, i):
                v -= low[i, k] * inv_low[k, j]
            inv_low[i, j] = v / low[i, i]
    return inv_low.T @ inv_low, True


@numba.njit(cache=True)
def predict_covariance(p, dt, psi, vx, vy, r, q):
    """F P F^T + diag(q) for the planar model's Jacobian F at (psi, vx, vy, r) over ``dt``."""
    c, s = math.cos(psi), math.sin(psi)
    f = np.eye(N)
    f[X, PSI] = dt * (-s * vx - c * vy)
    f[X, VX] = dt * c
    f[X, VY] = -dt * s
    f[Y, PSI] = dt * (c * vx - s * vy)
    f[Y, VX] = dt * s
    f[Y, VY] = dt * c
    f[PSI, BG] = -dt
    f[VX, VY] = dt * r
    f[VX, R] = dt * vy
    f[VY, VX] = -dt * r
    f[VY, R] = -dt * vx
    out = f @ p @ f.T
    for i in range(N):
        out[i, i] += q[i]
    return out


@numba.njit(cache=True)
def kalman_update(x, p, innovation, h, r_cov, gate, mask):
    """In-place update of ``x`` and ``p``; only the states with ``mask`` True are corrected (a
    Schmidt 'consider' update: the others' gain is zero, the Joseph form keeps P consistent).
    Returns (accepted, d2): rejected when S is not positive definite or d2 exceeds ``gate`` > 0."""
    pht = p @ h.T
    s_inv, ok = spd_inverse(h @ pht + r_cov)
    if not ok:
        return False, np.inf
    s_innov = s_inv @ innovation
    d2 = innovation @ s_innov
    if gate > 0.0 and d2 > gate:
        return False, d2
    k = pht @ s_inv
    for i in range(N):
        if not mask[i]:
            k[i, :] = 0.0
    x += k @ innovation
    i_kh = np.eye(N) - k @ h
    p[:, :] = i_kh @ p @ i_kh.T + k @ r_cov @ k.T
    return True, d2


@numba.njit(cache=True)
def encoder_update(x, p, omega, delta, x_w, y_w, re, kappa_e, alpha_e, var_long, var_lat,
                   correlation, wheel_gate, mask):
    """Wheel encoders: omega_i Re = v_wx,i + kappa_e |v_wx,i| and 0 = v_wy,i + alpha_e |v_wx,i|
    (contact-point velocity in each wheel plane), per-row gating against ``wheel_gate``; returns the
    number of gated rows. ``var_long`` / ``var_lat`` are the rows' variances before ``correlation``."""
    vx, vy, r = x[VX], x[VY], x[R]
    rows = np.zeros((8, N))
    innovation = np.zeros(8)
    r_diag = np.zeros(8)
    for i in range(4):
        c, s = math.cos(delta[i]), math.sin(delta[i])
        vcx, vcy = corner_velocity(vx, vy, r, x_w[i], y_w[i])
        vwx, vwy = to_wheel_plane(vcx, vcy, c, s)
        sgn = 1.0 if vwx > 0.0 else (-1.0 if vwx < 0.0 else 0.0)
        speed = abs(vwx)
        # d|v_wx|/dx = sign(v_wx) dv_wx/dx: the slip terms add to the measurement Jacobian.
        hx_vx, hx_vy, hx_r = c, s, -c * y_w[i] + s * x_w[i]
        gain = 1.0 + kappa_e[i] * sgn
        rows[i, VX], rows[i, VY], rows[i, R] = hx_vx * gain, hx_vy * gain, hx_r * gain
        lat = alpha_e[i] * sgn
        rows[4 + i, VX] = -s + lat * hx_vx
        rows[4 + i, VY] = c + lat * hx_vy
        rows[4 + i, R] = s * y_w[i] + c * x_w[i] + lat * hx_r
        innovation[i] = omega[i] * re - vwx - kappa_e[i] * speed
        innovation[4 + i] = -vwy - alpha_e[i] * speed
        r_diag[i] = correlation * var_long[i]
        r_diag[4 + i] = correlation * var_lat[i]
    ok = np.zeros(8, dtype=np.bool_)
    n_ok = 0
    for i in range(8):
        hp = rows[i] @ p
        s_ii = hp @ rows[i] + r_diag[i]
        if innovation[i] * innovation[i] / s_ii < wheel_gate:
            ok[i] = True
            n_ok += 1
    if n_ok > 0:
        h = np.zeros((n_ok, N))
        innov = np.zeros(n_ok)
        r_cov = np.zeros((n_ok, n_ok))
        j = 0
        for i in range(8):
            if ok[i]:
                h[j] = rows[i]
                innov[j] = innovation[i]
                r_cov[j, j] = r_diag[i]
                j += 1
        kalman_update(x, p, innov, h, r_cov, -1.0, mask)
    return 8 - n_ok


@numba.njit(cache=True)
def encoder_model(delta, fz, ax, ay, share, mass, x_w, y_w, kx, fx, ky, fy, vx, vy, r, a_tot,
                  base_long, slip_noise_per_g, base_lat, lateral_noise_per_g, transient_long, transient_lat,
                  kappa_e, alpha_e, var_long, var_lat):
    """The slip-aware encoder model of each wheel: the slips (kappa_e, alpha_e) its tyre needs for
    the measured acceleration (a quarter of m a plus the wheel's ``share`` of the yaw moment over
    its load ``fz``, resolved in the wheel plane and passed through the inverse pure-slip curves
    (kx, fx) and (ky, fy); no curves: zero) and the variances of the two encoder rows: a base
    (speed noise, lateral noise), a part growing with |a| |v_wx| and the transient-slip part."""
    use_curves = kx.shape[0] > 1
    for i in range(4):
        c, s = math.cos(delta[i]), math.sin(delta[i])
        if use_curves:
            fxb = mass * ax / 4.0 - share * y_w[i]
            fyb = mass * ay / 4.0 + share * x_w[i]
            load = max(fz[i], 1.0)
            mu_x, mu_y = (c * fxb + s * fyb) / load, (-s * fxb + c * fyb) / load
            kappa_e[i] = math.copysign(np.interp(abs(mu_x), fx, kx), mu_x) if mu_x != 0.0 else 0.0
            alpha_e[i] = math.copysign(np.interp(abs(mu_y), fy, ky), mu_y) if mu_y != 0.0 else 0.0
        else:
            kappa_e[i] = 0.0
            alpha_e[i] = 0.0
        vcx, vcy = corner_velocity(vx, vy, r, x_w[i], y_w[i])
        speed = abs(c * vcx + s * vcy)
        grow_long = slip_noise_per_g * a_tot * speed
        grow_lat = lateral_noise_per_g * a_tot * speed
        var_long[i] = base_long + grow_long * grow_long + transient_long
        var_lat[i] = base_lat + grow_lat * grow_lat + transient_lat


def warm_up() -> None:
    """Compile (or load from the numba cache) now, not on the first sensor sample."""
    x, p, z4 = np.zeros(N), np.eye(N), np.zeros(4)
    predict_covariance(p, 0.0025, 0.0, 0.0, 0.0, 0.0, np.zeros(N))
    kalman_update(x, p, np.zeros(1), np.ones((1, N)), np.eye(1), -1.0, np.ones(N, np.bool_))
    encoder_update(x, p, z4, z4, z4, z4, 0.3, z4, z4, np.ones(4), np.ones(4), 1.0, 25.0, np.ones(N, np.bool_))
    curve = np.linspace(0.0, 1.0, 3)
    for table in (curve, np.zeros(1)):
        encoder_model(z4, np.ones(4), 0.0, 0.0, 0.0, 1.0, z4, z4, table, table, table, table, 0.0, 0.0, 0.0,
                      0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, z4.copy(), z4.copy(), z4.copy(), z4.copy())
