"""The manoeuvre library of the report (docs/model.md, section 11) and the motions only an
over-actuated vehicle can do; each returns a :class:`Trajectory` sampled at the control rate.

Every manoeuvre starts and ends at rest (so holding the final pose at zero velocity after the last
sample is continuous) unless it is defined at speed, in which case it starts at its speed and the
caller starts the vehicle there (``Trajectory.initial_velocity``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.integrate import cumulative_simpson

from .profiles import PathProfile, StepSum, integrate_path, speed_change_steps

KMH = 1.0 / 3.6


class UnknownManoeuvreError(KeyError):
    """A manoeuvre name not in the library; the message lists the known ones."""

    def __str__(self) -> str:
        return self.args[0]


@dataclass(frozen=True)
class Trajectory:
    """Reference samples: time [s], pose (x, y, psi) [m, m, rad], and their first and second time
    derivatives in the world frame, each (N, 3)."""

    name: str
    t: np.ndarray
    pose: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    info: dict = field(default_factory=dict)

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0])

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    def __len__(self) -> int:
        return len(self.t)

    def initial_body_velocity(self) -> np.ndarray:
        """(vx, vy, r) in the body frame at the first sample."""
        psi = self.pose[0, 2]
        c, s = math.cos(psi), math.sin(psi)
        xd, yd, r = self.velocity[0]
        return np.array([c * xd + s * yd, -s * xd + c * yd, r])

    def shifted(self, pose0) -> "Trajectory":
        """The same manoeuvre started at world pose ``pose0`` = (x, y, psi): rotated and translated."""
        x0, y0, psi0 = pose0
        dpsi = psi0 - self.pose[0, 2]
        c, s = math.cos(dpsi), math.sin(dpsi)
        rot = np.array([[c, -s], [s, c]])
        p = self.pose.copy()
        p[:, :2] = (self.pose[:, :2] - self.pose[0, :2]) @ rot.T + [x0, y0]
        p[:, 2] += dpsi
        v, a = self.velocity.copy(), self.acceleration.copy()
        v[:, :2] = self.velocity[:, :2] @ rot.T
        a[:, :2] = self.acceleration[:, :2] @ rot.T
        return Trajectory(self.name, self.t.copy(), p, v, a, dict(self.info))


def smoother_step(u):
    """Seventh-order step s7(u) = 35u^4 - 84u^5 + 70u^6 - 20u^7 on [0, 1] (first three derivatives
    zero at both ends) and its first three derivatives."""
    u = np.clip(np.asarray(u, float), 0.0, 1.0)
    s = u ** 4 * (35.0 - 84.0 * u + 70.0 * u ** 2 - 20.0 * u ** 3)
    s1 = u ** 3 * (140.0 - 420.0 * u + 420.0 * u ** 2 - 140.0 * u ** 3)
    s2 = u ** 2 * (420.0 - 1680.0 * u + 2100.0 * u ** 2 - 840.0 * u ** 3)
    s3 = u * (840.0 - 5040.0 * u + 8400.0 * u ** 2 - 4200.0 * u ** 3)
    return s, s1, s2, s3


def _stop(profile: PathProfile, t0: float, v: float, decel: float, jerk: float) -> float:
    return speed_change_steps(profile.accel, t0, -v, decel, jerk)


def _path(name: str, profile: PathProfile, end: float, dt: float, settle: float = 0.5, **info):
    t, pose, vel, acc = integrate_path(profile, end + settle, dt)
    return Trajectory(name, t, pose, vel, acc, info)


def accel_sweep(dt: float, v0: float = 2.0, a_max: float = 15.0, ramp_time: float = 1.5,
                decel: float = 8.0, jerk: float = 50.0) -> Trajectory:
    """Straight line, tangential acceleration ramped 0 -> a_max over ramp_time (skew-sine), then a
    jerk-limited stop. Beyond about 13 m/s^2 the request exceeds the tyre limit on purpose."""
    p = PathProfile(v0=v0)
    t_lead = 0.25
    p.accel.add(t_lead, a_max, ramp_time)
    t_peak = t_lead + ramp_time
    drop = (a_max + decel) / jerk * 2.0
    p.accel.add(t_peak, -(a_max + decel), drop)
    v_peak = v0 + a_max * ramp_time / 2.0 + a_max * drop / 2.0 - decel * drop / 2.0
    # After the drop the acceleration is -decel; hold it until nearly stopped, then release.
    release = 2.0 * decel / jerk
    hold = max((v_peak - decel * release / 2.0) / decel, 0.0)
    t_rel = t_peak + drop + hold
    p.accel.add(t_rel, decel, release)
    return _path("accel_sweep", p, t_rel + release, dt, peak_accel=a_max)


def steady_cornering(dt: float, radius: float = 5.0, v_start: float = 2.0, v_end: float = 8.5,
                     ramp_time: float = 20.0, decel: float = 4.0, jerk: float = 50.0) -> Trajectory:
    """Circle of radius R driven with a slowly rising speed (lateral acceleration v^2/R grows past
    the tyre limit of about 13 m/s^2 at v_end = 8.5 m/s on R = 5 m), then a stop on the circle.
    Starts on the circle at v_start (the vehicle is started at the reference's velocity)."""
    p = PathProfile(v0=v_start, curvature=StepSum(f0=1.0 / radius))
    dv = v_end - v_start
    # A constant acceleration dv/ramp_time entered and left with short skew-sine ramps.
    a = dv / ramp_time
    p.accel.add(0.5, a, 0.5)
    p.accel.add(0.5 + ramp_time, -a, 0.5)
    t = _stop(p, ramp_time + 1.0, v_end, decel, jerk)
    return _path("steady_cornering", p, t, dt, radius=radius, starts_moving=True,
                 ramp_end=ramp_time + 1.0)


def lane_change(dt: float, speed: float = 22.0 * KMH, offset: float = 3.0, duration: float = 2.0,
                lead: float = 0.5, trail: float = 1.0, decel: float = 4.0, jerk: float = 50.0,
                non_smooth_yaw: bool = True) -> Trajectory:
    """Lateral offset of ``offset`` at constant ``speed``: y = offset * s7((t - lead)/duration) with the
    C3 smoother step s7, so that the tangent yaw has a continuous yaw acceleration; then a straight,
    jerk-limited stop. Starts at ``speed`` (the vehicle is started at the reference's velocity).

    With ``non_smooth_yaw`` (the report's reference) the yaw instead follows a bang-bang yaw
    acceleration (four phases of +-A, steps in psi_ddot) with the same peak heading.
    """
    braking = StepSum()
    t_brake = lead + duration + trail
    t_end = speed_change_steps(braking, t_brake, -speed, decel, jerk)
    n = int(round((t_end + 0.5) / dt)) + 1
    t = np.arange(n) * dt
    # Longitudinal: analytic speed, position by Simpson's rule on a 4x finer grid.
    xdd, _, _, dv = braking.value(t)
    xd = speed + dv
    fine = np.linspace(0.0, t[-1], 4 * (n - 1) + 1)
    x = cumulative_simpson(speed + braking.value(fine)[3], x=fine, initial=0.0)[::4]
    s, ds, dds, ddds = smoother_step((t - lead) / duration)
    y, yd, ydd = offset * s, offset * ds / duration, offset * dds / duration ** 2
    jerk_y = offset * ddds / duration ** 3
    if non_smooth_yaw:
        psi_max = math.atan2(yd.max(), speed)   # the path's peak heading
        amp = 16.0 * psi_max / duration ** 2
        q = duration / 4.0
        phases = [(lead, amp), (lead + q, -amp), (lead + 2 * q, -amp), (lead + 3 * q, amp)]
        psi, psid, psidd = np.zeros(n), np.zeros(n), np.zeros(n)
        for t0, a in phases:
            tau = np.clip(t - t0, 0.0, q)
            after = np.maximum(t - t0 - q, 0.0)
            psidd += np.where((t >= t0) & (t < t0 + q), a, 0.0)
            psid += a * tau
            psi += a * tau * tau / 2.0 + a * q * after
    else:
        v2 = xd ** 2 + yd ** 2
        psi = np.arctan2(yd, np.maximum(xd, 0.0))   # at rest (x' = y' = 0) psi = 0, the final heading
        # psi = atan2(y', x'); x' only changes after the lateral motion ended (y' = 0 there).
        xddd = braking.value(t)[1]
        num = xd * ydd - yd * xdd
        psid = np.where(v2 > 1e-12, num / np.maximum(v2, 1e-12), 0.0)
        dnum = xd * jerk_y - yd * xddd
        psidd = np.where(v2 > 1e-12, dnum / np.maximum(v2, 1e-12)
                         - num * 2.0 * (xd * xdd + yd * ydd) / np.maximum(v2, 1e-12) ** 2, 0.0)
    return Trajectory("lane_change", t, np.column_stack([x, y, psi]), np.column_stack([xd, yd, psid]),
                      np.column_stack([xdd, ydd, psidd]),
                      dict(offset=offset, speed=speed, non_smooth_yaw=non_smooth_yaw, starts_moving=True))


def j_turn(dt: float, speed: float = 21.6 * KMH, radius: float = 3.6, accel: float = 4.0,
           jerk: float = 50.0, transition: float = 0.338, straight: float = 1.0) -> Trajectory:
    """Accelerate from rest to ``speed``, drive one full circle of ``radius`` (lateral acceleration
    v^2/R, 90 % of it built within 0.74 * transition = 0.25 s), straighten and stop."""
    p = PathProfile()
    t = speed_change_steps(p.accel, 0.25, speed, accel, jerk) + straight
    c = 1.0 / radius
    p.curvature.add(t, c, transition)
    plateau = 2.0 * np.pi / (speed * c) - transition   # heading change v c (plateau + T) = 2 pi
    t_out = t + transition + plateau
    p.curvature.add(t_out, -c, transition)
    t = t_out + transition + straight
    t = _stop(p, t, speed, accel, jerk)
    return _path("j_turn", p, t, dt, radius=radius, speed=speed, lateral_accel=speed ** 2 * c,
                 turn_start=t_out - plateau - transition, turn_end=t_out + transition)


def eight_track(dt: float, speed: float = 16.0 * KMH, radius: float = 4.0, accel: float = 4.0,
                jerk: float = 50.0, transition: float = 0.5, straight: float = 1.0) -> Trajectory:
    """Accelerate to ``speed``, a full left circle then a full right circle of ``radius`` (an
    eight), straighten and stop. 16 km/h on R = 4 m is 4.9 m/s^2, 25 km/h is 12.1 m/s^2."""
    p = PathProfile()
    t1 = speed_change_steps(p.accel, 0.25, speed, accel, jerk) + straight
    c = 1.0 / radius
    circle = 2.0 * np.pi / (speed * c)
    p.curvature.add(t1, c, transition)
    t2 = t1 + transition / 2.0 + circle - transition / 2.0
    p.curvature.add(t2, -2.0 * c, transition)
    t3 = t2 + circle
    p.curvature.add(t3, c, transition)
    t = t3 + transition + straight
    t = _stop(p, t, speed, accel, jerk)
    return _path("eight_track", p, t, dt, radius=radius, speed=speed, lateral_accel=speed ** 2 * c,
                 circles=((t1, t2), (t2, t3)))


def double_lane_change_from_rest(dt: float, speed: float = 45.0 * KMH, accel: float = 6.0,
                                 lateral_accel: float = 4.0, pulse: float = 0.8, gap: float = 1.0,
                                 jerk: float = 50.0, transition: float = 0.3, straight: float = 1.0) -> Trajectory:
    """From rest to ``speed`` at ``accel``, a lane change out and one back (curvature pulses of
    ``lateral_accel`` / v^2, ``pulse`` long, ``gap`` apart), braking to rest at ``accel``. At 45 km/h
    and 6 m/s^2 the launch and the braking ask 36.5 kW, beyond the four 7.5 kW drives."""
    p = PathProfile()
    t = speed_change_steps(p.accel, 0.25, speed, accel, jerk) + straight
    c = lateral_accel / speed ** 2
    for sign in (1.0, -1.0):
        p.curvature.add(t, sign * c, transition)
        p.curvature.add(t + pulse, -2.0 * sign * c, transition)
        p.curvature.add(t + 2.0 * pulse, sign * c, transition)
        t += 2.0 * pulse + transition + gap
    t = _stop(p, t, speed, accel, jerk)
    return _path("double_lane_change_45", p, t, dt, speed=speed, lateral_accel=lateral_accel)


def straight(dt: float, speed: float = 16.0 * KMH, accel: float = 5.0, jerk: float = 50.0,
             cruise: float = 2.0) -> Trajectory:
    """Straight acceleration at ``accel`` (peak jerk ``jerk``) to ``speed``, cruise, stop."""
    p = PathProfile()
    t = speed_change_steps(p.accel, 0.25, speed, accel, jerk) + cruise
    t = _stop(p, t, speed, accel, jerk)
    return _path("straight", p, t, dt, speed=speed, peak_accel=accel)


def crab(dt: float, speed: float = 2.0, heading: float = np.pi / 2, distance: float = 6.0,
         accel: float = 2.0, jerk: float = 20.0) -> Trajectory:
    """Pure crab: translation in direction ``heading`` (world) at constant yaw psi = 0."""
    p = PathProfile(heading0=heading, yaw_rate=StepSum(), yaw0=0.0)
    t = speed_change_steps(p.accel, 0.25, speed, accel, jerk)
    ramp_dist = speed * (t - 0.25)  # accelerating and stopping together cover speed * ramp time
    t += max(distance - ramp_dist, 0.0) / speed
    t = _stop(p, t, speed, accel, jerk)
    return _path("crab", p, t, dt, speed=speed, heading=heading)


def spin(dt: float, yaw_rate: float = 1.5, turns: float = 1.0, yaw_accel: float = 3.0,
         yaw_jerk: float = 30.0) -> Trajectory:
    """Spin on the spot: position fixed, yaw rate up to ``yaw_rate``, ``turns`` full turns."""
    rate = StepSum()          # the yaw acceleration steps; the yaw rate is their integral
    _, t = _turns(rate, 0.25, yaw_rate, turns, yaw_accel, yaw_jerk)

    p = PathProfile(yaw_function=_yaw_of(rate))
    return _path("spin", p, t, dt, yaw_rate=yaw_rate, turns=turns)


def _yaw_of(rate: StepSum, yaw0: float = 0.0):
    """A PathProfile.yaw_function of a step sum of yaw acceleration: psi = yaw0 + the integral of
    the analytic yaw rate (Simpson on a grid four times finer than the samples), r, r_dot."""
    def yaw(tt):
        acc, _, _, r = rate.value(tt)
        fine = np.linspace(0.0, tt[-1], 4 * (len(tt) - 1) + 1)
        _, _, _, rf = rate.value(fine)
        return yaw0 + cumulative_simpson(rf, x=fine, initial=0.0)[::4], r, acc
    return yaw


def _turns(rate: StepSum, t0: float, yaw_rate: float, turns: float, yaw_accel: float, yaw_jerk: float) -> tuple:
    """Add to ``rate`` a spin of ``turns`` full turns from ``t0`` at up to ``yaw_rate`` (negative:
    clockwise); returns (the time the yaw rate starts to fall, the time it is at rest again)."""
    t = speed_change_steps(rate, t0, yaw_rate, yaw_accel, yaw_jerk)
    t += max(2.0 * np.pi * turns - abs(yaw_rate) * (t - t0), 0.0) / abs(yaw_rate)
    return t, speed_change_steps(rate, t, -yaw_rate, yaw_accel, yaw_jerk)


def spin_then_translate(dt: float, turns: float = 3.0, yaw_rate: float = 1.5, speed: float = 2.0,
                        distance: float = 6.0, heading: float = math.pi / 2, accel: float = 2.0,
                        jerk: float = 20.0) -> Trajectory:
    """``turns`` full turns on the spot, then a straight translation in world direction ``heading``
    (sideways to the body, whose heading is back at 0) with the heading held."""
    rate = StepSum()
    _, t_rest = _turns(rate, 0.25, yaw_rate, turns, 3.0, 30.0)
    p = PathProfile(heading0=heading, yaw_function=_yaw_of(rate))
    t_go = t_rest + 0.25
    t = speed_change_steps(p.accel, t_go, speed, accel, jerk)
    t += max(distance - speed * (t - t_go), 0.0) / speed
    return _path("spin_then_translate", p, _stop(p, t, speed, accel, jerk), dt, turns=turns, speed=speed)


def circle_backwards_spinning(dt: float, radius: float = 4.0, speed: float = 2.0, laps: float = 1.0,
                              yaw_rate: float = -1.0, accel: float = 1.5, jerk: float = 15.0) -> Trajectory:
    """A circle of ``radius`` (counter-clockwise, ``laps`` times) started facing backwards (the
    body's heading opposite to the path's) while the body spins at ``yaw_rate`` the other way."""
    p = PathProfile(curvature=StepSum(f0=1.0 / radius))
    t_end_acc = speed_change_steps(p.accel, 0.25, speed, accel, jerk)
    length = 2.0 * np.pi * radius * laps
    t = t_end_acc + max(length - speed * (t_end_acc - 0.25) - speed * speed / (2.0 * accel), 0.0) / speed
    t_stop = _stop(p, t, speed, accel, jerk)
    rate = StepSum()
    turns = abs(yaw_rate) * (t_stop - t_end_acc) / (2.0 * np.pi)
    _, t_rest = _turns(rate, 0.25, yaw_rate, turns, 2.0, 20.0)
    p.yaw_function = _yaw_of(rate, yaw0=np.pi)
    return _path("circle_backwards_spinning", p, max(t_stop, t_rest), dt, radius=radius, speed=speed,
                 yaw_rate=yaw_rate)


def translate_and_yaw(dt: float, speed: float = 3.0, yaw_rate: float = 1.0, distance: float = 12.0,
                      accel: float = 2.0, jerk: float = 20.0, turns: float = 1.0) -> Trajectory:
    """Straight translation along world x while the body yaws independently (``turns`` full turns
    at up to ``yaw_rate``): the path direction and the heading are decoupled."""
    p = PathProfile()
    t_end_acc = speed_change_steps(p.accel, 0.25, speed, accel, jerk)
    t = t_end_acc + max(distance - speed * (t_end_acc - 0.25), 0.0) / speed
    t_stop = _stop(p, t, speed, accel, jerk)
    spin_profile = StepSum()
    ts, _ = _turns(spin_profile, t_end_acc, yaw_rate, turns, 2.0, 20.0)
    p.yaw_function = _yaw_of(spin_profile)
    return _path("translate_and_yaw", p, max(t_stop, ts + 1.5), dt, speed=speed, yaw_rate=yaw_rate, turns=turns)


@dataclass(frozen=True)
class ManoeuvreSpec:
    build: Callable[..., Trajectory]
    description: str
    defaults: dict = field(default_factory=dict)


MANOEUVRES: dict[str, ManoeuvreSpec] = {
    "accel_sweep": ManoeuvreSpec(accel_sweep, "straight, a_p1 ramped 0 -> 15 m/s^2, then stop"),
    "steady_cornering": ManoeuvreSpec(steady_cornering, "R = 5 m circle, speed ramped 2 -> 8.5 m/s"),
    "lane_change": ManoeuvreSpec(lane_change, "3 m lane change at 22 km/h, non-smooth yaw profile"),
    "lane_change_smooth": ManoeuvreSpec(lane_change, "3 m lane change at 22 km/h, tangent yaw",
                                        dict(non_smooth_yaw=False)),
    "j_turn": ManoeuvreSpec(j_turn, "accelerate to 21.6 km/h, full circle R = 3.6 m (10 m/s^2), stop"),
    "j_turn_experiment": ManoeuvreSpec(j_turn, "experiment variant: R = 7.2 m at 5 m/s^2",
                                       dict(radius=7.2, speed=math.sqrt(5.0 * 7.2))),
    "eight_track": ManoeuvreSpec(eight_track, "two circles R = 4 m at 16 km/h (5 m/s^2)"),
    "eight_track_25": ManoeuvreSpec(eight_track, "two circles R = 4 m at 25 km/h (12 m/s^2, limit)",
                                    dict(speed=25.0 * KMH, transition=1.0)),
    "eight_track_experiment": ManoeuvreSpec(eight_track, "experiment variant at 16.1 km/h",
                                            dict(speed=16.1 * KMH)),
    "double_lane_change_45": ManoeuvreSpec(double_lane_change_from_rest,
                                           "double lane change at 45 km/h from rest to rest, launch and "
                                           "braking at 6 m/s^2 (36.5 kW, beyond the drives)"),
    "straight": ManoeuvreSpec(straight, "5 m/s^2 (peak jerk 50 m/s^3) to 16 km/h, cruise, stop"),
    "crab": ManoeuvreSpec(crab, "pure lateral translation at constant heading"),
    "spin": ManoeuvreSpec(spin, "spin on the spot, one turn at up to 1.5 rad/s"),
    "translate_and_yaw": ManoeuvreSpec(translate_and_yaw,
                                       "straight translation with one independent full yaw turn"),
    "translate_four_turns": ManoeuvreSpec(translate_and_yaw,
                                          "translation at 2 m/s while the body turns four revolutions in 10 s",
                                          dict(speed=2.0, distance=20.0, turns=4.0, yaw_rate=2.6)),
    "spin_then_translate": ManoeuvreSpec(spin_then_translate,
                                         "three revolutions on the spot, then a sideways translation"),
    "circle_backwards_spinning": ManoeuvreSpec(circle_backwards_spinning,
                                               "R = 4 m circle started facing backwards, the body spinning "
                                               "the other way"),
}


def generate(name: str, dt: float = 1.0 / 400.0, **options) -> Trajectory:
    """Build library manoeuvre ``name`` sampled every ``dt`` seconds; ``options`` override its
    parameters. Unknown names raise UnknownManoeuvreError listing the known ones."""
    if name not in MANOEUVRES:
        raise UnknownManoeuvreError(
            f"unknown manoeuvre '{name}'; known manoeuvres: {', '.join(sorted(MANOEUVRES))}")
    spec = MANOEUVRES[name]
    traj = spec.build(dt, **{**spec.defaults, **options})
    return Trajectory(name, traj.t, traj.pose, traj.velocity, traj.acceleration, traj.info)
