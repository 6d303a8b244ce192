"""Physical plausibility ranges of the stack's inputs, derived from the vehicle parameters.

A number that is finite but beyond what this vehicle can physically do (an IMU acceleration of
1e30 m/s^2, a wheel speed above the top speed, a slip reference of 1e30) is a fault of the sender,
never a state to act on. Every node checks its inputs against these ranges and rejects what is
outside. The ranges are generous on purpose (a factor ``margin`` over the physics, plus the sensor
noise): they catch broken or hostile input, they do not police the controller.

- speed: the top speed; wheel speed: that speed over the rolling radius.
- acceleration: the tyres' peak friction times g (the most the floor can push the body with);
  yaw rate: the top speed over the smallest distance of a wheel from the CoG (a spin in place
  with every wheel at top speed); yaw acceleration: the peak tyre force of all four wheels at the
  wheel's lever arm over the yaw inertia.
- steer angle: the travel; steer rate: what the steer servo can reach (torque limit over the
  viscous friction, capped) and the DIA's rate limit, whichever is larger.
- slips: |kappa| <= 1 (locked or spinning at twice the ground speed), |alpha| <= tan(80 deg).
- vertical load: 0 .. the whole weight plus full load transfer on one wheel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import VehicleParams

FRICTION_SCALE_BOUNDS = (0.05, 3.0)   # the range of a friction scale everywhere in the stack [-]


@dataclass(frozen=True)
class PlausibilityLimits:
    speed: float                  # |v| of the body [m/s]
    wheel_speed: float            # |omega| of a wheel [rad/s]
    acceleration: float           # |a| of the body, planar [m/s^2]
    yaw_rate: float               # |r| [rad/s]
    yaw_acceleration: float       # |r_dot| [rad/s^2]
    wheel_acceleration: float     # |omega_dot| [rad/s^2]
    steer_angle: float            # |delta| [rad]
    steer_rate: float             # |delta_dot| [rad/s]
    kappa: float                  # |kappa| [-]
    alpha: float                  # |alpha| [-]
    vertical_load: float          # Fz of one wheel [N]
    position_jump: float          # a pose fix this far from the estimate is implausible [m]

    @classmethod
    def from_params(cls, p: VehicleParams, margin: float = 2.0) -> "PlausibilityLimits":
        c, w, t = p.chassis, p.wheel, p.tyre
        mu = max(t.longitudinal.mu_peak, t.lateral.mu_peak)
        lever = min(math.hypot(c.cog_to_front_axle, c.half_track_front),
                    math.hypot(c.cog_to_rear_axle, c.half_track_rear))
        lever_max = max(math.hypot(c.cog_to_front_axle, c.half_track_front),
                        math.hypot(c.cog_to_rear_axle, c.half_track_rear))
        accel = mu * c.gravity
        weight = c.mass * c.gravity
        steer_rate = max(p.steer.rate_limit, min(p.steer.torque_limit / max(p.steer.viscous_friction, 1e-3), 50.0))
        return cls(
            speed=margin * c.top_speed,
            wheel_speed=margin * c.top_speed / w.effective_radius,
            acceleration=margin * accel + 10.0,          # + accelerometer noise and bumps
            yaw_rate=margin * c.top_speed / lever,
            yaw_acceleration=margin * mu * weight * lever_max / c.yaw_inertia,
            wheel_acceleration=margin * (p.drive.wheel_torque_limit / w.inertia),
            steer_angle=p.steer.travel_limit + 0.1,
            steer_rate=margin * steer_rate,
            kappa=1.0,
            alpha=math.tan(math.radians(80.0)),
            vertical_load=margin * weight,
            position_jump=5.0,
        )

    def joint_violation(self, omega, delta, delta_rate) -> str | None:
        """Why a joint-state sample is implausible (None when it is plausible)."""
        return self.peak_violation((("wheel speed", omega, self.wheel_speed, "rad/s"),
                                    ("steer angle", delta, self.steer_angle, "rad"),
                                    ("steer rate", delta_rate, self.steer_rate, "rad/s")))

    def peak_violation(self, checks) -> str | None:
        """The first of ``checks`` — (name, values, bound, unit) — whose largest |value| is beyond its
        bound, said as by :meth:`beyond` (None when every one is plausible)."""
        for name, values, bound, unit in checks:
            # (plain floats: a few values each, where numpy's reductions cost more than the work)
            magnitudes = [abs(v) for v in np.asarray(values, float).ravel().tolist()]
            if all(m <= bound for m in magnitudes):
                continue
            worst = next((m for m in magnitudes if math.isnan(m)), max(magnitudes))   # a NaN first
            return self.beyond(name, worst, bound, unit)
        return None

    def beyond(self, name: str, value: float, bound: float, unit: str) -> str | None:
        """'<name> <value> beyond the plausible <bound>' when |value| > bound or value is NaN (never
        plausible), else None."""
        if not abs(value) <= bound:
            return f"{name} {value:.4g} {unit} beyond the plausible {bound:.4g} {unit}"
        return None
