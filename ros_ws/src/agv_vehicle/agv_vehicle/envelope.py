"""What the four tyres and the four drives can give together: the combined force and moment
envelope, and the projection of a request onto it with priorities (docs/model.md, section 8).

The envelope is that of the four tyres together, each carrying the translation in proportion to its
grip G_i = s_i Fz_i (its load times the friction scale under it, s_i per wheel or one s for all)
and the yaw moment by a force tangential to its arm r_i. With

    u_t = |a| / a_max,         a_max = mu_peak sum(G_i) / m                    (translation)
    u_y = |psi_ddot| / y_max,  y_max = mu_peak sum(G_i r_i) / Iz               (yaw)

wheel i uses |u_t e + u_y t_i| of its friction circle (e the unit direction of the translation, t_i
the unit tangent at the wheel in the sense of psi_ddot, body axes). The envelope bounds the
grip-weighted mean square of that share,

    u^2 = u_t^2 + u_y^2 + 2 u_t u_y (e . t_mean),   t_mean = sum(G_i t_i) / sum(G_i),

by ``utilisation``^2. Pure translation and pure yaw give the exact limits; for the symmetric ATS/AGV
on an even floor t_mean vanishes at static loads and the envelope is the ellipse
u_t^2 + u_y^2 <= eta^2. The DIA may use the wheels unevenly, so the mean is what it can reach: a test holds its allocation error on
the boundary at eta = 0.9 below 12 % of the command (4 % in yaw) while the yaw takes up to 60 %. The
traction drives add the along-track bound |a_p1| <= min(4 T_max / Re, 4 P_max / |v|) / m (torque and
power at the current speed).

Priorities when a request is outside (``limit``): the yaw acceleration first (yaw stability), then
the cross-track acceleration a_p2, then the along-track a_p1 (speed): each gets what the wheels
have left after the ones before it, except that each translation axis keeps up to ``reserve``
(30 %) of the envelope when it asks for it (a saturated cross-track correction must not take the
brakes away). The result reports the share of each axis achieved.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .body import VehicleModel


@dataclass(frozen=True)
class EnvelopeLimit:
    command: np.ndarray      # (3,) [a_p1, a_p2, psi_ddot] within the envelope
    achieved: np.ndarray     # (3,) command / request per axis (1 where the request is 0) [-]
    limited: bool            # some axis was reduced
    utilisation: float       # the request's share of the envelope (before the projection) [-]


class ForceEnvelope:
    """Built from the shared :class:`VehicleModel` (wheel positions, mass, inertia, tyre peaks,
    drive limits)."""

    def __init__(self, model: VehicleModel):
        p = model.params
        self.model = model
        self.mass = model.mass
        self.yaw_inertia = model.yaw_inertia
        self.arm = np.hypot(model.x_w, model.y_w)
        # Unit tangent at each wheel for a positive yaw acceleration: z x r / |r|.
        self.tangent_x = -model.y_w / self.arm
        self.tangent_y = model.x_w / self.arm
        self.mu_peak = min(p.tyre.longitudinal.mu_peak, p.tyre.lateral.mu_peak)
        self.drive_force = 4.0 * p.drive.wheel_torque_limit / p.wheel.effective_radius
        self.drive_power = 4.0 * p.drive.power_limit
        self.static_loads = model.fz_static
        # The per-wheel constants as floats: the sums over four wheels below run in plain Python
        # (a numpy reduction costs more than the four products it adds up).
        self._arm = self.arm.tolist()
        self._tangent_x, self._tangent_y = self.tangent_x.tolist(), self.tangent_y.tolist()

    def _terms(self, loads, friction_scale) -> tuple:
        """(a_max, psi_ddot_max, t_mean x, t_mean y for a positive yaw) at ``loads`` and
        ``friction_scale``: one pass over the wheels' grip."""
        grip = self.grip(loads, friction_scale).tolist()
        total = arm = tx = ty = 0.0
        for g, r, ex, ey in zip(grip, self._arm, self._tangent_x, self._tangent_y):
            total += g
            arm += g * r
            tx += g * ex
            ty += g * ey
        return (self.mu_peak * total / self.mass, self.mu_peak * arm / self.yaw_inertia, tx / total,
                ty / total)

    @staticmethod
    def grip(loads, friction_scale) -> np.ndarray:
        """Each wheel's share of the envelope: its load times its friction scale [N] (``friction_scale``
        a scalar, or one per wheel)."""
        return np.asarray(friction_scale, float) * np.asarray(loads, float)

    def capacities(self, loads, friction_scale) -> tuple:
        """(a_max [m/s^2], psi_ddot_max [rad/s^2]) at ``loads`` [N] and ``friction_scale`` (a
        scalar, or one per wheel: each tyre gives its own scale of the nominal forces)."""
        return self._terms(loads, friction_scale)[:2]

    def drive_accel_limit(self, speed: float) -> float:
        """Along-track acceleration the traction drives give at ``speed`` [m/s] (torque, power)."""
        force = self.drive_force
        if abs(speed) > 1e-6:
            force = min(force, self.drive_power / abs(speed))
        return force / self.mass

    def utilisation(self, accel_body_xy, yaw_accel: float, loads, friction_scale) -> float:
        """The share of the envelope a body-axes translation acceleration and a yaw acceleration
        take [-] (1 = the tyres at their peak)."""
        return self._utilisation(float(accel_body_xy[0]), float(accel_body_xy[1]), float(yaw_accel),
                                 self._terms(loads, friction_scale))

    @staticmethod
    def _utilisation(ax: float, ay: float, yaw_accel: float, terms: tuple) -> float:
        a_max, y_max, tx, ty = terms
        sign_yaw = math.copysign(1.0, yaw_accel)
        tx, ty = sign_yaw * tx, sign_yaw * ty
        u_y = abs(yaw_accel) / y_max
        ux, uy = ax / a_max, ay / a_max
        return math.sqrt(max(0.0, ux * ux + uy * uy + u_y * u_y + 2.0 * u_y * (ux * tx + uy * ty)))

    @staticmethod
    def _room(base_x: float, base_y: float, ex: float, ey: float, u_y: float, mean_tangent: tuple,
              eta: float) -> float:
        """Largest x >= 0 with u(base + x e)^2 <= eta^2 (unit e, base inside): with
        w = u_y t_mean, u(v)^2 = |v + w|^2 + u_y^2 (1 - |t_mean|^2), a quadratic in x."""
        wx, wy = u_y * mean_tangent[0], u_y * mean_tangent[1]
        px, py = base_x + wx, base_y + wy
        b = ex * px + ey * py
        rest = u_y * u_y * (1.0 - mean_tangent[0] ** 2 - mean_tangent[1] ** 2)
        q = px * px + py * py + rest - eta * eta
        return max(0.0, -b + math.sqrt(max(b * b - q, 0.0)))

    def limit(self, request, path_to_body: float, speed: float, loads, friction_scale,
              utilisation: float = 1.0, reserve: float = 0.3) -> EnvelopeLimit:
        """Project ``request`` = [a_p1, a_p2, psi_ddot] (path axes; ``path_to_body`` = theta - psi
        rotates them into body axes) onto the envelope with the priorities yaw, cross-track,
        along-track. ``speed`` is the vehicle's speed for the drives' power bound. ``reserve`` is
        the share of the envelope a lower priority keeps when it asks for it: a large cross-track
        error never leaves the vehicle without brakes, nor a yaw error without path keeping."""
        a1, a2, yaw = float(request[0]), float(request[1]), float(request[2])
        eta = utilisation
        terms = self._terms(loads, friction_scale)
        a_max, y_max = terms[0], terms[1]
        c, s = math.cos(path_to_body), math.sin(path_to_body)
        # Path axes p1, p2 in body axes.
        e1x, e1y = c, s
        e2x, e2y = -s, c
        d1, d2 = math.copysign(1.0, a1), math.copysign(1.0, a2)
        drive_share = self.drive_accel_limit(speed) / a_max
        u1_kept = min(abs(a1) / a_max, reserve * eta, drive_share)
        u2_kept = min(abs(a2) / a_max, reserve * eta)
        sign_yaw = math.copysign(1.0, yaw)
        mean = (sign_yaw * terms[2], sign_yaw * terms[3])
        # Yaw first, beside what the two translations keep (T): u^2 = |T|^2 + u_y^2 + 2 u_y T.t_mean.
        tx = d1 * u1_kept * e1x + d2 * u2_kept * e2x
        ty = d1 * u1_kept * e1y + d2 * u2_kept * e2y
        tb = tx * mean[0] + ty * mean[1]
        yaw_room = -tb + math.sqrt(max(tb * tb - tx * tx - ty * ty + eta * eta, 0.0))
        u_y = min(abs(yaw) / y_max, max(yaw_room, 0.0))
        yaw_out = sign_yaw * u_y * y_max
        # Cross-track next: its room along +-p2 beside the yaw and what the along-track keeps.
        kx, ky = d1 * u1_kept * e1x, d1 * u1_kept * e1y
        room2 = self._room(kx, ky, d2 * e2x, d2 * e2y, u_y, mean, eta)
        u2 = min(abs(a2) / a_max, max(room2, u2_kept))
        bx, by = d2 * u2 * e2x, d2 * u2 * e2y
        # Along-track last: the tyres' room along +-p1 beside the two, and the drives' bound.
        room1 = self._room(bx, by, d1 * e1x, d1 * e1y, u_y, mean, eta)
        u1 = min(abs(a1) / a_max, max(room1, u1_kept), drive_share)
        command = (d1 * u1 * a_max, d2 * u2 * a_max, yaw_out)
        achieved = tuple(out / req if abs(req) > 1e-12 else 1.0 for out, req in zip(command, (a1, a2, yaw)))
        limited = min(achieved) < 1.0 - 1e-9
        return EnvelopeLimit(np.array(command), np.array(achieved), limited,
                             self._utilisation(e1x * a1 + e2x * a2, e1y * a1 + e2y * a2, yaw, terms))
