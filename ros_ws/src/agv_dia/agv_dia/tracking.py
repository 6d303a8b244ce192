"""Tracking controller in operational space (report section 6.2; docs/model.md, section 7).

e = R(theta)^T [x_ref - x, y_ref - y], e3 = psi_ref - psi (wrapped), from the state estimate;
U = a_ref + Kp e + Kd e_dot + Ki integral(e), projected onto what the tyres and drives can give
together (agv_vehicle.envelope: the combined force and moment envelope at the current loads, steer
frame and friction estimate, and the drives' torque and power at the current speed) with the
priorities yaw, cross-track, along-track. Gains follow from a closed-loop bandwidth per axis: the
error dynamics e_ddot + Kd e_dot + Kp e = 0 get natural frequency 2 pi f and damping zeta. Open
loop: U = a_ref, projected the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agv_vehicle.envelope import ForceEnvelope


@dataclass(frozen=True)
class TrackingSettings:
    bandwidth_translation: float = 2.0   # [Hz] p1, p2
    bandwidth_yaw: float = 4.0           # [Hz]
    damping: float = 1.0                 # [-]
    velocity_feedback: bool = True       # Kd term (without it the loop is a bare double integrator)
    integral_bandwidth: float = 0.0      # [Hz]; 0 disables the integral term
    integral_limit: float = 0.5          # |integral of e| clamp [m s, m s, rad s]
    envelope_utilisation: float = 0.9    # share of the tyres' envelope the command may use [-]
    closed_loop: bool = True

    def __post_init__(self) -> None:
        for name in ("bandwidth_translation", "bandwidth_yaw", "damping", "envelope_utilisation"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"tracking setting {name} = {v} must be finite and > 0")
        if not (math.isfinite(self.integral_bandwidth) and self.integral_bandwidth >= 0.0):
            raise ValueError("integral_bandwidth must be >= 0")


@dataclass(frozen=True)
class TrackingOutput:
    command: np.ndarray        # U within the envelope [m/s^2, m/s^2, rad/s^2]
    accel_reference: np.ndarray  # a_ref in operational space
    error: np.ndarray          # [e_p1, e_p2, e_psi] [m, m, rad]
    saturated: bool            # the request was outside the envelope and was limited
    achieved: np.ndarray       # (3,) share of the request per axis that the command keeps [-]


class PathFrame:
    """The path angle theta of the reference velocity; at low speed from the reference acceleration
    (look-ahead), held when both vanish; initialised to the reference yaw."""

    def __init__(self, low_speed: float = 0.05, lookahead: float = 0.1):
        self.low_speed = low_speed
        self.lookahead = lookahead
        self.theta: float | None = None

    def reset(self) -> None:
        self.theta = None

    def update(self, ref_psi: float, ref_velocity, ref_acceleration) -> float:
        vx, vy = ref_velocity[0], ref_velocity[1]
        if self.theta is None:
            self.theta = ref_psi
        if math.hypot(vx, vy) < self.low_speed:
            vx += self.lookahead * ref_acceleration[0]
            vy += self.lookahead * ref_acceleration[1]
        if math.hypot(vx, vy) > 1e-6:
            raw = math.atan2(vy, vx)
            self.theta = raw + 2.0 * math.pi * round((self.theta - raw) / (2.0 * math.pi))
        return self.theta


def rotate_to_path(theta: float, vec_xy) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([c * vec_xy[0] + s * vec_xy[1], -s * vec_xy[0] + c * vec_xy[1]])


def tracking_error(theta: float, ref_pose, est_pose) -> np.ndarray:
    """[e_p1, e_p2, e_psi]: the reference minus the estimate, the position in the path frame of
    angle ``theta`` [m], the yaw wrapped to (-pi, pi] [rad]."""
    err = np.empty(3)
    err[:2] = rotate_to_path(theta, (ref_pose[0] - est_pose[0], ref_pose[1] - est_pose[1]))
    err[2] = math.remainder(ref_pose[2] - est_pose[2], 2.0 * math.pi)
    return err


class TrackingController:
    def __init__(self, settings: TrackingSettings, envelope: ForceEnvelope, sample_time: float):
        self.settings = settings
        self.envelope = envelope
        self.friction_scale = 1.0
        self.ts = sample_time
        wn = 2.0 * math.pi * np.array([settings.bandwidth_translation, settings.bandwidth_translation,
                                       settings.bandwidth_yaw])
        self.kp = wn * wn
        self.kd = 2.0 * settings.damping * wn if settings.velocity_feedback else np.zeros(3)
        self.ki = (2.0 * math.pi * settings.integral_bandwidth) * self.kp
        self.integral = np.zeros(3)

    def scale_limits(self, friction_scale: float) -> None:
        """The envelope of a floor of ``friction_scale`` (the tyres' forces scale with it)."""
        self.friction_scale = friction_scale

    def reset(self) -> None:
        self.integral[:] = 0.0

    def command(self, theta: float, ref_pose, ref_velocity, ref_acceleration, est_pose,
                est_world_velocity, loads, preview=None) -> TrackingOutput:
        """U for the sample. ``est_world_velocity`` = (x_dot, y_dot, r) of the estimate in world;
        ``loads`` the wheels' vertical loads [N] for the envelope (the DIA's latest estimate).
        With ``preview`` (the reference acceleration a little ahead, world frame) the feedforward's
        cross-track and yaw parts come from it: the forces they need reach the ground through the
        steer servo and the tyres' relaxation. The along-track part, which the faster drives give,
        stays the current one."""
        a_ref = np.empty(3)
        a_ref[:2] = rotate_to_path(theta, ref_acceleration[:2])
        a_ref[2] = ref_acceleration[2]
        if preview is not None:
            a_ref[1] = rotate_to_path(theta, preview[:2])[1]
            a_ref[2] = preview[2]
        err = tracking_error(theta, ref_pose, est_pose)
        if not self.settings.closed_loop:
            u = a_ref.copy()
        else:
            derr = np.empty(3)
            derr[:2] = rotate_to_path(theta, (ref_velocity[0] - est_world_velocity[0],
                                              ref_velocity[1] - est_world_velocity[1]))
            derr[2] = ref_velocity[2] - est_world_velocity[2]
            before = self.integral.copy()
            if self.settings.integral_bandwidth > 0.0:
                bound = self.settings.integral_limit
                self.integral = np.clip(self.integral + err * self.ts, -bound, bound)
            u = a_ref + self.kp * err + self.kd * derr + self.ki * self.integral
        speed = math.hypot(est_world_velocity[0], est_world_velocity[1])
        lim = self.envelope.limit(u, theta - est_pose[2], speed, loads, self.friction_scale,
                                  self.settings.envelope_utilisation)
        if self.settings.closed_loop and lim.limited:
            # Anti-windup: a command the envelope cut does not integrate (the tyres, not the loop
            # gain, are what is missing; an integral wound up past the adhesion limit spun the
            # vehicle out on a 0.7 floor).
            self.integral = before
        return TrackingOutput(lim.command, a_ref, err, lim.limited, lim.achieved)
