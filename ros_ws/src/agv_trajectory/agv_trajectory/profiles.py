"""Smooth motion profiles: the skew-sine step and path profiles built from it (no ROS).

The skew-sine step sigma(u) = u - sin(2 pi u)/(2 pi) on [0, 1] rises from 0 to 1 with zero first and
second derivatives at both ends. Speed profiles are sums of skew-sine *acceleration* steps (so the
acceleration is C1, peak jerk = 2 * step / duration), curvature and yaw-rate profiles are sums of
skew-sine steps of curvature (lateral acceleration C1). Everything is analytic in time except the
heading and position of a curved path, which :func:`integrate_path` integrates by Simpson's rule on a fine grid.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

TWO_PI = 2.0 * np.pi


def skew_sine(u):
    """sigma(u), sigma'(u), sigma''(u) and the integral of sigma from 0 to u, for any u."""
    u = np.asarray(u, float)
    uc = np.clip(u, 0.0, 1.0)
    inside = (u > 0.0) & (u < 1.0)
    s = uc - np.sin(TWO_PI * uc) / TWO_PI
    ds = np.where(inside, 1.0 - np.cos(TWO_PI * uc), 0.0)
    dds = np.where(inside, TWO_PI * np.sin(TWO_PI * uc), 0.0)
    integral = uc * uc / 2.0 + (np.cos(TWO_PI * uc) - 1.0) / (TWO_PI ** 2) + np.maximum(u - 1.0, 0.0)
    return s, ds, dds, integral


@dataclass
class StepSum:
    """f(t) = f0 + sum_k h_k sigma((t - t_k)/T_k): value, first and second derivative, integral."""

    f0: float = 0.0
    steps: list = field(default_factory=list)  # (t_k, h_k, T_k)

    def add(self, t0: float, height: float, duration: float) -> float:
        """Add a step; returns the time it ends."""
        if duration <= 0.0:
            raise ValueError(f"step duration must be positive, got {duration}")
        self.steps.append((float(t0), float(height), float(duration)))
        return t0 + duration

    def value(self, t):
        t = np.asarray(t, float)
        f, df, ddf, integ = np.full_like(t, self.f0), np.zeros_like(t), np.zeros_like(t), self.f0 * t
        for t0, h, T in self.steps:
            s, ds, dds, si = skew_sine((t - t0) / T)
            f = f + h * s
            df = df + h * ds / T
            ddf = ddf + h * dds / (T * T)
            integ = integ + h * T * si
        return f, df, ddf, integ

    def final(self) -> float:
        return self.f0 + sum(h for _, h, _ in self.steps)


def speed_change_steps(accel: StepSum, t0: float, dv: float, a_max: float, jerk_max: float) -> float:
    """Add acceleration steps to ``accel`` that change the speed by ``dv`` starting at ``t0`` with at
    most ``a_max`` and peak jerk ``jerk_max``; returns the end time."""
    if dv == 0.0:
        return t0
    a = a_max
    ramp = 2.0 * a / jerk_max            # skew-sine peak slope is 2: jerk = 2 a / ramp
    if abs(dv) < a * ramp:                # no room for a plateau: lower the peak acceleration
        a = np.sqrt(abs(dv) * jerk_max / 2.0)
        ramp = 2.0 * a / jerk_max
    hold = abs(dv) / a - ramp
    sign = np.sign(dv)
    accel.add(t0, sign * a, ramp)
    accel.add(t0 + ramp + hold, -sign * a, ramp)
    return t0 + 2.0 * ramp + hold


@dataclass
class PathProfile:
    """A path driven at speed v(t) with curvature c(t) and a yaw mode.

    Speed: v(t) = v0 + integral of the acceleration step sum. Curvature: step sum c(t). Yaw: tangent
    to the path plus ``yaw_offset``, or an independent step sum of yaw rate (``yaw_rate``), or a
    fixed function (``yaw_function`` returning psi, psi_dot, psi_ddot).
    """

    v0: float = 0.0
    accel: StepSum = field(default_factory=StepSum)
    curvature: StepSum = field(default_factory=StepSum)
    heading0: float = 0.0          # path direction at t = 0 [rad]
    yaw_offset: float = 0.0        # psi - path direction for tangent yaw [rad]
    yaw_rate: StepSum | None = None  # independent yaw: psi_dot(t) as a step sum
    yaw0: float = 0.0
    yaw_function: object = None

    def speed(self, t):
        a, jerk, _, vint = self.accel.value(t)
        return self.v0 + vint, a, jerk


def integrate_path(profile: PathProfile, duration: float, dt: float, substeps: int = 8,
                   start=(0.0, 0.0)):
    """Sample ``profile`` at t = 0, dt, ..., duration: returns t, pose, velocity, acceleration (N, 3).

    Heading theta' = v c and position (x', y') = v (cos theta, sin theta) are integrated by Simpson's
    rule at dt / substeps (theta' depends on time only, so this is exact to O(h^4)); velocity and
    acceleration are analytic in (v, a, c, c', theta)."""
    n = int(round(duration / dt)) + 1
    t = np.arange(n) * dt
    h = dt / substeps
    m = (n - 1) * substeps                       # fine intervals
    # Heading on the half grid by Simpson's rule on a quarter grid (theta' = v c depends on t only).
    tq = np.arange(4 * m + 1) * (h / 4.0)
    vq, _, _ = profile.speed(tq)
    cq, _, _, _ = profile.curvature.value(tq)
    wq = vq * cq
    dtheta = (h / 2.0) * (wq[0:-1:2] + 4.0 * wq[1::2] + wq[2::2]) / 6.0
    theta_half = profile.heading0 + np.concatenate([[0.0], np.cumsum(dtheta)])
    v_half = vq[::2]
    fx, fy = v_half * np.cos(theta_half), v_half * np.sin(theta_half)
    # Position on the fine grid by Simpson's rule on the half grid.
    x = start[0] + np.concatenate([[0.0], np.cumsum(h * (fx[0:-1:2] + 4.0 * fx[1::2] + fx[2::2]) / 6.0)])
    y = start[1] + np.concatenate([[0.0], np.cumsum(h * (fy[0:-1:2] + 4.0 * fy[1::2] + fy[2::2]) / 6.0)])
    theta = theta_half[::2]
    sel = slice(0, None, substeps)
    theta, x, y = theta[sel], x[sel], y[sel]
    v, a, _ = profile.speed(t)
    c, cd, _, _ = profile.curvature.value(t)
    ct, st = np.cos(theta), np.sin(theta)
    vel = np.column_stack([v * ct, v * st, np.zeros(n)])
    acc = np.column_stack([a * ct - v * v * c * st, a * st + v * v * c * ct, np.zeros(n)])
    pose = np.column_stack([x, y, np.zeros(n)])
    if profile.yaw_function is not None:
        pose[:, 2], vel[:, 2], acc[:, 2] = profile.yaw_function(t)
    elif profile.yaw_rate is not None:
        r, rd, _, rint = profile.yaw_rate.value(t)
        pose[:, 2], vel[:, 2], acc[:, 2] = profile.yaw0 + rint, r, rd
    else:
        pose[:, 2] = theta + profile.yaw_offset
        vel[:, 2] = v * c
        acc[:, 2] = a * c + v * cd
    return t, pose, vel, acc
