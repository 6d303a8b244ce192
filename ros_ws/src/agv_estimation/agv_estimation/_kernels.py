"""Compiled (numba) linear algebra of the planar EKF: covariance propagation, the Kalman update in
Joseph form with an SPD (Cholesky) inverse of the innovation covariance, and the per-wheel
encoder update with its gating. ``ekf.PlanarEkf`` owns the model; these own the arithmetic only
(the 7-state filter is too small for numpy's per-call overhead: about 10x faster compiled).
The friction estimate's per-sample rows (``friction_rows``) are compiled the same way, from the
vehicle's own tyre, slip and kinematics kernels.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numba
import numpy as np

from agv_vehicle._kernels import _tyre, cholesky, corner_velocity, relax, to_wheel_plane

N = 7
X, Y, PSI, VX, VY, R, BG = range(N)
POSE, BODY_TWIST = slice(X, PSI + 1), slice(VX, R + 1)     # [x, y, psi], [vx, vy, r]
# Rows of the encoder measurement: four longitudinal (omega Re), then four lateral (zero side speed).
ROW_LONG0, ROW_LAT0, N_ENCODER_ROWS = 0, 4, 8

# The encoder kernels' inputs, grouped (numba takes them as typed tuples).
EncoderGeometry = namedtuple("EncoderGeometry", "x_w y_w wheel_radius")
EncoderRows = namedtuple("EncoderRows", "kappa_e alpha_e var_long var_lat")    # filled by encoder_model
EncoderGate = namedtuple("EncoderGate", "correlation wheel_gate")
SlipCurves = namedtuple("SlipCurves", "kappa fx alpha fy")    # inverse pure-slip curves; length 1: none
MeasuredMotion = namedtuple("MeasuredMotion", "ax ay yaw_share a_over_g")
EncoderNoise = namedtuple("EncoderNoise", "base_long slip_per_g base_lat lateral_per_g transient_long "
                                          "transient_lat")
# What friction_rows needs of the vehicle: the wheel positions and axles, the slip law's constants,
# the tyre's coefficients (agv_vehicle.TyreModel.coeffs), the larger peak coefficient, the peak slips,
# mass and yaw inertia.
FrictionGeometry = namedtuple("FrictionGeometry", "x_w y_w axle wheel_radius v_floor relaxation_length coeffs "
                                                  "adhesion_peak kappa_peak alpha_peak mass yaw_inertia")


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
def propagate(x, dt, rate, ax, ay, xn, f):
    """One prediction step of the planar model over ``dt``, second order in ``dt``: the new state
    into ``xn`` and its Jacobian d xn / d x into ``f``. Inputs over the interval: the yaw rate the
    gyro measured (``rate``, bias not removed) and the body accelerations (``ax``, ``ay``), each
    the mean of the samples at the interval's ends. The body velocity turns with the interval's
    rate (the gyro's less the bias; Heun: the mean of the start's and a predicted end's velocity),
    the position integrates the mean of the world-frame velocities at the two ends."""
    psi, vx, vy, bg = x[PSI], x[VX], x[VY], x[BG]
    rm = rate - bg
    # Velocity: v' = v + dt (a - r x v) with r x v at the mean of v and the Euler end v1.
    vx1, vy1 = vx + dt * (ax + rm * vy), vy + dt * (ay - rm * vx)
    vxn = vx + dt * (ax + rm * 0.5 * (vy + vy1))
    vyn = vy + dt * (ay - rm * 0.5 * (vx + vx1))
    psin = psi + dt * rm
    c, s, cn, sn = math.cos(psi), math.sin(psi), math.cos(psin), math.sin(psin)
    for i in range(N):
        xn[i] = x[i]
    h = 0.5 * dt
    xn[X] += h * ((c * vx - s * vy) + (cn * vxn - sn * vyn))
    xn[Y] += h * ((s * vx + c * vy) + (sn * vxn + cn * vyn))
    xn[PSI], xn[VX], xn[VY] = psin, vxn, vyn
    # Jacobian (r, the yaw-rate state, does not enter: the gyro is the input; it couples through
    # b_g, and the gyro's update).
    f[:, :] = 0.0
    for i in range(N):
        f[i, i] = 1.0
    a2 = dt * dt * rm * rm * 0.5
    dvx_dvx, dvx_dvy = 1.0 - a2, dt * rm
    dvy_dvx, dvy_dvy = -dt * rm, 1.0 - a2
    dvx_dbg = -dt * 0.5 * (vy + vy1) + 0.5 * dt * dt * rm * vx
    dvy_dbg = dt * 0.5 * (vx + vx1) + 0.5 * dt * dt * rm * vy
    f[VX, VX], f[VX, VY], f[VX, BG] = dvx_dvx, dvx_dvy, dvx_dbg
    f[VY, VX], f[VY, VY], f[VY, BG] = dvy_dvx, dvy_dvy, dvy_dbg
    f[PSI, BG] = -dt
    wxn, wyn = cn * vxn - sn * vyn, sn * vxn + cn * vyn      # end velocity, world frame
    f[X, PSI] = h * ((-s * vx - c * vy) - wyn)
    f[X, VX] = h * (c + cn * dvx_dvx - sn * dvy_dvx)
    f[X, VY] = h * (-s + cn * dvx_dvy - sn * dvy_dvy)
    f[X, BG] = h * (wyn * dt + cn * dvx_dbg - sn * dvy_dbg)
    f[Y, PSI] = h * ((c * vx - s * vy) + wxn)
    f[Y, VX] = h * (s + sn * dvx_dvx + cn * dvy_dvx)
    f[Y, VY] = h * (c + sn * dvx_dvy + cn * dvy_dvy)
    f[Y, BG] = h * (-wxn * dt + sn * dvx_dbg + cn * dvy_dbg)


@numba.njit(cache=True)
def predict_covariance(p, f, q):
    """F P F^T + diag(q)."""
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
def encoder_update(x, p, omega, delta, geometry, model, gate, mask):
    """Wheel encoders: omega_i Re = v_wx,i + kappa_e |v_wx,i| and 0 = v_wy,i + alpha_e |v_wx,i|
    (contact-point velocity in each wheel plane; ``model`` from encoder_model), per-row gating
    against ``gate.wheel_gate``; returns the number of gated rows. The rows' variances are
    inflated by ``gate.correlation``."""
    vx, vy, r = x[VX], x[VY], x[R]
    x_w, y_w, re = geometry.x_w, geometry.y_w, geometry.wheel_radius
    kappa_e, alpha_e = model.kappa_e, model.alpha_e
    rows = np.zeros((N_ENCODER_ROWS, N))
    innovation = np.zeros(N_ENCODER_ROWS)
    r_diag = np.zeros(N_ENCODER_ROWS)
    for i in range(4):
        lon, lat_row = ROW_LONG0 + i, ROW_LAT0 + i
        c, s = math.cos(delta[i]), math.sin(delta[i])
        vcx, vcy = corner_velocity(vx, vy, r, x_w[i], y_w[i])
        vwx, vwy = to_wheel_plane(vcx, vcy, c, s)
        sgn = 1.0 if vwx > 0.0 else (-1.0 if vwx < 0.0 else 0.0)
        speed = abs(vwx)
        # d|v_wx|/dx = sign(v_wx) dv_wx/dx: the slip terms add to the measurement Jacobian.
        hx_vx, hx_vy, hx_r = c, s, -c * y_w[i] + s * x_w[i]
        gain = 1.0 + kappa_e[i] * sgn
        rows[lon, VX], rows[lon, VY], rows[lon, R] = hx_vx * gain, hx_vy * gain, hx_r * gain
        lat = alpha_e[i] * sgn
        rows[lat_row, VX] = -s + lat * hx_vx
        rows[lat_row, VY] = c + lat * hx_vy
        rows[lat_row, R] = s * y_w[i] + c * x_w[i] + lat * hx_r
        innovation[lon] = omega[i] * re - vwx - kappa_e[i] * speed
        innovation[lat_row] = -vwy - alpha_e[i] * speed
        r_diag[lon] = gate.correlation * model.var_long[i]
        r_diag[lat_row] = gate.correlation * model.var_lat[i]
    ok = np.zeros(N_ENCODER_ROWS, dtype=np.bool_)
    n_ok = 0
    for i in range(N_ENCODER_ROWS):
        hp = rows[i] @ p
        s_ii = hp @ rows[i] + r_diag[i]
        if innovation[i] * innovation[i] / s_ii < gate.wheel_gate:
            ok[i] = True
            n_ok += 1
    if n_ok > 0:
        h = np.zeros((n_ok, N))
        innov = np.zeros(n_ok)
        r_cov = np.zeros((n_ok, n_ok))
        j = 0
        for i in range(N_ENCODER_ROWS):
            if ok[i]:
                h[j] = rows[i]
                innov[j] = innovation[i]
                r_cov[j, j] = r_diag[i]
                j += 1
        kalman_update(x, p, innov, h, r_cov, -1.0, mask)
    return N_ENCODER_ROWS - n_ok


@numba.njit(cache=True)
def encoder_model(delta, fz, motion, mass, x_w, y_w, curves, x, noise, out):
    """The slip-aware encoder model of each wheel (into ``out``, EncoderRows): the slips
    (kappa_e, alpha_e) its tyre needs for the measured acceleration (a quarter of m a plus the
    wheel's ``motion.yaw_share`` of the yaw moment over its load ``fz``, resolved in the wheel plane
    and passed through the inverse pure-slip ``curves``; no curves: zero) and the variances of the
    two encoder rows: a base (speed noise, lateral noise), a part growing with |a| |v_wx| and the
    transient-slip part. ``x`` is the filter state (its body velocity)."""
    ax, ay, share, a_tot = motion.ax, motion.ay, motion.yaw_share, motion.a_over_g
    kx, fx, ky, fy = curves.kappa, curves.fx, curves.alpha, curves.fy
    vx, vy, r = x[VX], x[VY], x[R]
    kappa_e, alpha_e, var_long, var_lat = out.kappa_e, out.alpha_e, out.var_long, out.var_lat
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
        grow_long = noise.slip_per_g * a_tot * speed
        grow_lat = noise.lateral_per_g * a_tot * speed
        var_long[i] = noise.base_long + grow_long * grow_long + noise.transient_long
        var_lat[i] = noise.base_lat + grow_lat * grow_lat + noise.transient_lat


@numba.njit(cache=True)
def friction_rows(vx, vy, r, omega, delta, fz, start, dt, geometry, kappa_t, alpha_t, yaw_columns, yaw_gain, h):
    """One sample of the friction estimate's model (friction.FrictionEstimator, readable twin:
    ``nominal_forces`` then ``measurement_model``): the transient slips ``kappa_t``, ``alpha_t``
    (4,) of body velocity (vx, vy, r), wheel speeds ``omega`` and steer angles ``delta``, advanced
    in place over ``dt`` (``start``: set to their steady state); the nominal tyres' forces at them
    and the loads ``fz``; into ``h`` (3, 2) per axle the body acceleration (x, y) they give and the
    filtered yaw acceleration (``yaw_columns`` (2,), first-order filter of gain ``yaw_gain``, in
    place). Returns (utilisation: the tyres' share of their peak force, the largest combined
    slip in peak slips)."""
    g = geometry
    sums = np.zeros((2, 3))
    force, adhesion, slip_ratio, finite = 0.0, 0.0, 0.0, True
    for i in range(4):
        vcx, vcy = corner_velocity(vx, vy, r, g.x_w[i], g.y_w[i])
        c, s = math.cos(delta[i]), math.sin(delta[i])
        vwx, vwy = to_wheel_plane(vcx, vcy, c, s)
        if start:
            d = max(abs(vwx), g.v_floor)
            kappa_t[i] = (omega[i] * g.wheel_radius - vwx) / d
            alpha_t[i] = -vwy / d
        else:
            rate = abs(vwx) / g.relaxation_length
            kappa_t[i] = relax(kappa_t[i], (omega[i] * g.wheel_radius - vwx) / g.relaxation_length, rate, dt)
            alpha_t[i] = relax(alpha_t[i], -vwy / g.relaxation_length, rate, dt)
        kappa, alpha = kappa_t[i], alpha_t[i]
        fx, fy = _tyre(kappa, alpha, max(fz[i], 0.0), 1.0, g.coeffs)[:2]
        fxb, fyb = c * fx - s * fy, s * fx + c * fy
        force += math.hypot(fx, fy)
        adhesion += fz[i]
        combined = math.hypot(kappa / g.kappa_peak, alpha / g.alpha_peak)
        finite = finite and math.isfinite(combined)
        slip_ratio = max(slip_ratio, combined)
        axle = g.axle[i]
        sums[axle, 0] += fxb
        sums[axle, 1] += fyb
        sums[axle, 2] += g.x_w[i] * fyb - g.y_w[i] * fxb
    for j in range(2):
        h[0, j] = sums[j, 0] / g.mass
        h[1, j] = sums[j, 1] / g.mass
        yaw_columns[j] += (sums[j, 2] / g.yaw_inertia - yaw_columns[j]) * yaw_gain
        h[2, j] = yaw_columns[j]
    adhesion *= g.adhesion_peak
    return (force / adhesion if adhesion > 0.0 else 0.0), (slip_ratio if finite else math.nan)


def warm_up() -> None:
    """Compile (or load from the numba cache) now, not on the first sensor sample."""
    x, p, z4 = np.zeros(N), np.eye(N), np.zeros(4)
    f = np.empty((N, N))
    propagate(x, 0.0025, 0.0, 0.0, 0.0, np.empty(N), f)
    predict_covariance(p, f, np.zeros(N))
    kalman_update(x, p, np.zeros(1), np.ones((1, N)), np.eye(1), -1.0, np.ones(N, np.bool_))
    rows = EncoderRows(z4.copy(), z4.copy(), np.ones(4), np.ones(4))
    encoder_update(x, p, z4, z4, EncoderGeometry(z4, z4, 0.3), rows, EncoderGate(1.0, 25.0), np.ones(N, np.bool_))
    curve = np.linspace(0.0, 1.0, 3)
    for table in (curve, np.zeros(1)):
        encoder_model(z4, np.ones(4), MeasuredMotion(0.0, 0.0, 0.0, 0.0), 1.0, z4, z4,
                      SlipCurves(table, table, table, table), x, EncoderNoise(1.0, 0.0, 1.0, 0.0, 0.0, 0.0), rows)
