"""Wheel kinematics of the four-wheel-steered vehicle: corner velocities, ideal steer angles,
wheel-plane velocities and steady-state slips (docs/model.md, section 2).

Standstill convention (documented choice): slip denominators are ``max(|v_wx|, v_min)`` with
``v_min = kinematics.slip_speed_floor`` (0.5 m/s by default), so slips are finite everywhere and equal
the textbook definition above v_min; the DIA's wheel-speed reference uses the same floor, so the
forward (slip from speed) and inverse (speed from slip) maps are exact inverses. Ideal steer angles
are chosen on the branch ``atan2(v_cy, v_cx) + k*pi`` nearest the previous steer angle (odd k: the wheel
rolls backwards), and are held when the corner velocity vanishes.
All functions broadcast over leading dimensions; the last axis is the wheel, order [1L, 1R, 2L, 2R].
"""

from __future__ import annotations

import numpy as np

from . import _kernels
from .params import VehicleParams

WHEEL_NAMES = ("1L", "1R", "2L", "2R")
AXLE_NAMES = ("1", "2")                  # front, rear
AXLE_OF_WHEEL = np.array([0, 0, 1, 1])   # the axle of each wheel, in the wheel order


def wheel_friction(scales) -> np.ndarray:
    """The friction scale of each wheel [1L, 1R, 2L, 2R], a new array, of one for every wheel, one
    per axle [1, 2] or one per wheel."""
    values = np.asarray(scales, float)
    if values.ndim == 0:
        return np.full(len(WHEEL_NAMES), float(values))
    if values.shape == (len(AXLE_NAMES),):
        return values[AXLE_OF_WHEEL]
    if values.shape == (len(WHEEL_NAMES),):
        return values.copy()
    raise ValueError(f"friction scales must be one, one per axle or one per wheel, got {values.tolist()}")


def wheel_positions(params: VehicleParams) -> tuple[np.ndarray, np.ndarray]:
    """Wheel contact-point positions (x_ij, y_ij) in the body frame [m], wheel order."""
    c = params.chassis
    x = np.array([c.cog_to_front_axle, c.cog_to_front_axle, -c.cog_to_rear_axle, -c.cog_to_rear_axle])
    y = np.array([c.half_track_front, -c.half_track_front, c.half_track_rear, -c.half_track_rear])
    return x, y


def corner_velocities(vx, vy, r, x_w, y_w):
    """Velocity of each wheel contact point in the body frame: (vx - r y_ij, vy + r x_ij) [m/s]."""
    vx = np.asarray(vx, float)[..., None]
    vy = np.asarray(vy, float)[..., None]
    r = np.asarray(r, float)[..., None]
    return vx - r * y_w, vy + r * x_w


def ideal_steer_angles(vcx, vcy, previous, acx=None, acy=None, low_speed: float = 0.5,
                       lookahead: float = 0.1, hold_speed: float = 1.0e-3):
    """Zero-lateral-slip steer angles [rad] and a per-wheel 'rolls backwards' flag.

    Above ``low_speed`` the direction of the corner velocity is used; below it the look-ahead
    velocity v_c + lookahead * a_c (when accelerations are given), so that a vehicle starting from
    rest steers towards where it will move; when that too is below ``hold_speed`` the previous angle
    is held. The angle is atan2 + k pi nearest the previous one (odd k: the wheel rolls
    backwards); the rule is the compiled ``_kernels.ideal_steer_angle``.
    """
    if acx is None:
        acx = acy = 0.0
    vcx, vcy, previous, acx, acy = np.broadcast_arrays(*(np.asarray(v, float) for v in (vcx, vcy, previous, acx, acy)))
    flat = [np.ascontiguousarray(v).ravel() for v in (vcx, vcy, previous, acx, acy)]
    angle, backwards = np.empty(vcx.size), np.empty(vcx.size, bool)
    _kernels.ideal_steer_angles(*flat, float(low_speed), float(lookahead), float(hold_speed), angle, backwards)
    return angle.reshape(vcx.shape), backwards.reshape(vcx.shape)


def wheel_plane_velocities(vcx, vcy, delta):
    """Contact-point velocity resolved in the wheel plane (v_wx along the heading, v_wy to its left)."""
    c, s = np.cos(delta), np.sin(delta)
    return c * vcx + s * vcy, -s * vcx + c * vcy


def slip_denominator(vwx, v_floor: float):
    """max(|v_wx|, v_floor) [m/s]: the standstill-safe slip denominator."""
    return np.maximum(np.abs(vwx), v_floor)


def steady_state_slips(omega, vwx, vwy, wheel_radius: float, v_floor: float):
    """Steady-state slips kappa = (omega Re - v_wx)/d and alpha = -v_wy/d, d = max(|v_wx|, v_floor)."""
    d = slip_denominator(vwx, v_floor)
    return (np.asarray(omega, float) * wheel_radius - vwx) / d, -np.asarray(vwy, float) / d


def advance_transient_slips(kappa, alpha, omega, vwx, vwy, wheel_radius: float, sigma: float, h: float) -> None:
    """The tyres' transient slips (relaxation length ``sigma``) advanced in place over ``h``:
    sigma x' + |v_wx| x = (omega Re - v_wx) resp. (-v_wy), as the simulator integrates them."""
    _kernels.transient_slips(kappa, alpha, np.asarray(omega, float), np.asarray(vwx, float),
                             np.asarray(vwy, float), float(wheel_radius), float(sigma), float(h))
