"""Online estimate of the floor's friction scale: a scalar Kalman filter on mu (no ROS).

The tyre model scales its whole force curve by the friction scale s (agv_vehicle.tyre): at the slips
the wheels have, the four tyres give ``s`` times the forces of the nominal tyre. So the body's
acceleration measured by the IMU is, to the model's accuracy, ``a = s * a_1`` with ``a_1`` the
acceleration the nominal tyre would give at those slips and loads::

    slips    kappa_i, alpha_i   from the estimated body velocity, the wheel speeds and steer angles,
                                through the tyres' relaxation length (the simulator's transient law)
    loads    Fz_i               from the measured acceleration through the body's pitch and roll
                                filter (agv_vehicle.LoadTransferFilter, as the simulator)
    a_1      sum of the nominal tyre forces (s = 1) in body axes / m          (x, y)
    update   y = a_meas - s a_1,  H = a_1,  R = sigma_a^2 I                  (linear in s)

Observability: far from the tyres' peak the slips are small, a wrong velocity estimate or a tyre
transient (relaxation length) is a large share of them, and ``a_1`` is then not to be trusted. The
filter updates only while the tyres work hard: the nominal tyre at the measured slips would use
more than ``excitation`` of its peak force, summed over the wheels, for ``sustained`` seconds, above
``min_speed``, no wheel slides beyond ``max_slip_ratio`` peak slips (a vehicle that slides or
spins is not the quasi-static one of the model), and the slips are steady: within ``steadiness``
of their 0.05 s average (a wheel that spins up or grips again is a transient the relaxation-length
model follows only roughly; seen at a J-turn's exit: 0.70 read as 0.82 within 10 ms). Otherwise it holds its estimate:
the variance grows by the random walk, and ``excited`` says the estimate is not fresh. It never
invents a drop on a gentle manoeuvre. An innovation outside the chi-square gate (a kerb, a bump, an
estimator reset) is not used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agv_vehicle import FRICTION_SCALE_BOUNDS, LoadTransferFilter, kinematics

MU_BOUNDS = FRICTION_SCALE_BOUNDS   # the range of the friction scale everywhere in the stack
STEADY_TIME = 0.05            # averaging time of the slips' steadiness check [s]


@dataclass(frozen=True)
class FrictionSettings:
    prior: float = 1.0            # the friction scale before any evidence [-]
    prior_std: float = 0.3        # its standard deviation [-]
    drift: float = 0.1            # random walk of the scale (a floor that changes) [1/sqrt(s)]
    accel_noise: float = 0.5      # IMU noise and model error of the predicted acceleration [m/s^2]
    excitation: float = 0.6       # update above this share of the nominal tyre's peak force [-]
    gate: float = 13.8            # chi-square gate of the 2-dof innovation (99.9 %)
    fresh: float = 0.25           # 'excited' while updated within this [s]
    sustained: float = 0.05       # the excitation must have lasted this long [s]
    min_speed: float = 1.0        # no update below this speed (slips are ill-defined near rest) [m/s]
    max_slip_ratio: float = 1.0   # no update while a wheel slides beyond this multiple of its peak slip [-]
    steadiness: float = 0.15      # no update while the slips move by more than this share of their
    #                               0.05 s average (a wheel spinning up or gripping again) [-]

    def __post_init__(self) -> None:
        for name, v in self.__dict__.items():
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"friction setting {name} = {v} must be finite and > 0")
        lo, hi = MU_BOUNDS
        if not lo <= self.prior <= hi:
            raise ValueError(f"friction prior {self.prior} must be within {MU_BOUNDS}")


@dataclass(frozen=True)
class FrictionState:
    mu: float                     # estimated friction scale [-]
    std: float                    # its standard deviation [-]
    excited: bool                 # updated within ``fresh`` seconds
    utilisation: float            # the nominal tyre's share of its peak force at the measured slips [-]


class FrictionEstimator:
    def __init__(self, model, settings: FrictionSettings, sample_time: float):
        self.model = model
        self.s = settings
        self.dt = sample_time
        tp = model.params.tyre
        self.peak = np.array([tp.longitudinal.mu_peak, tp.lateral.mu_peak])
        self.slip_peak = np.array([tp.longitudinal.slip_peak, tp.lateral.slip_peak])
        self.slip_ratio = 0.0           # the largest combined slip of the last sample, in peak slips
        self.relaxation_length = tp.relaxation_length
        # the simulator's load-transfer filter on the measured accelerations (its discretisation,
        # scipy's expm, made here: nothing in a sample calls LAPACK, whose threads a real-time
        # node must not wake)
        self.load_filter = LoadTransferFilter(model, sample_time)
        # compile (or load) the transient-slip kernel now, not in the first sample
        kinematics.advance_transient_slips(np.zeros(4), np.zeros(4), np.zeros(4), np.ones(4), np.zeros(4),
                                           1.0, 1.0, sample_time)
        self.reset()

    def reset(self) -> None:
        self.mu = self.s.prior
        self.var = self.s.prior_std ** 2
        self.since_update = math.inf
        self.excited_for = 0.0          # how long the tyres have been working hard [s]
        self.slip_ratio_average = None  # the slips' 0.05 s first-order average (from the first sample)
        self.kappa_t = self.alpha_t = None   # the transient slips (relaxation length) [-]
        self.load_filter_started = False     # the load-transfer filter starts at the first measurement
        self.updates = 0
        self.gated = 0

    def nominal_acceleration(self, body_velocity, omega, delta, accel) -> tuple:
        """(a_1 (2,), utilisation): the body acceleration the nominal tyre gives at the slips of
        ``body_velocity`` (vx, vy, r), wheel speeds ``omega`` and steer angles ``delta``, the loads
        of the measured ``accel`` (ax, ay); and the share of the peak force it uses."""
        m = self.model
        vx, vy, r = (float(v) for v in body_velocity)
        ax, ay = (float(a) for a in accel)
        vcx, vcy = kinematics.corner_velocities(vx, vy, r, m.x_w, m.y_w)
        vwx, vwy = kinematics.wheel_plane_velocities(vcx, vcy, np.asarray(delta, float))
        if self.kappa_t is None:              # start from the steady state
            self.kappa_t, self.alpha_t = (np.array(x, float) for x in kinematics.steady_state_slips(
                omega, vwx, vwy, m.wheel_radius, m.v_floor))
        else:                                  # the tyres' lag, as the simulator integrates it
            kinematics.advance_transient_slips(self.kappa_t, self.alpha_t, omega, vwx, vwy, m.wheel_radius,
                                               self.relaxation_length, self.dt)
        kappa, alpha = self.kappa_t, self.alpha_t
        if not self.load_filter_started:
            self.load_filter.reset(ax, ay)
            self.load_filter_started = True
        fz = self.load_filter.step(ax, ay)           # the body's pitch and roll lag
        f = m.tyre.forces(kappa, alpha, fz, 1.0)
        fxb, fyb = m.body_forces(f.fx, f.fy, np.asarray(delta, float))
        a1 = np.array([np.sum(fxb), np.sum(fyb)]) / m.mass
        capacity = float(np.sum(fz)) * float(np.max(self.peak))
        utilisation = float(np.sum(np.hypot(f.fx, f.fy))) / capacity if capacity > 0.0 else 0.0
        kappa_peak, alpha_peak = self.slip_peak
        self.slip_ratio = float(np.max(np.hypot(kappa / kappa_peak, alpha / alpha_peak)))
        return a1, utilisation

    def update(self, body_velocity, omega, delta, accel) -> FrictionState:
        """One sample: the random walk, then the measurement update when the tyres work hard."""
        self.var = min(self.var + self.s.drift ** 2 * self.dt, 4.0)
        self.since_update += self.dt
        accel = np.asarray(accel, float)
        a1, utilisation = self.nominal_acceleration(body_velocity, omega, delta, accel)
        vx, vy, _ = (float(v) for v in body_velocity)
        speed = math.hypot(vx, vy)
        hard = utilisation > self.s.excitation and speed > self.s.min_speed and np.all(np.isfinite(a1))
        if self.slip_ratio_average is None:
            self.slip_ratio_average = self.slip_ratio
        self.slip_ratio_average += (self.slip_ratio - self.slip_ratio_average) * min(self.dt / STEADY_TIME, 1.0)
        steady = abs(self.slip_ratio - self.slip_ratio_average) <= self.s.steadiness * max(self.slip_ratio_average, 0.1)
        self.excited_for = self.excited_for + self.dt if hard else 0.0
        if self.excited_for >= self.s.sustained and self.slip_ratio <= self.s.max_slip_ratio and steady:
            innovation = accel - self.mu * a1
            r2 = self.s.accel_noise ** 2            # S = var a1 a1^T + r2 I, inverted in closed form
            a1x, a1y = a1
            s00, s01, s11 = self.var * a1x * a1x + r2, self.var * a1x * a1y, self.var * a1y * a1y + r2
            det = s00 * s11 - s01 * s01
            s_inv = np.array([[s11, -s01], [-s01, s00]]) / det
            if float(innovation @ s_inv @ innovation) <= self.s.gate:
                gain = self.var * a1 @ s_inv
                self.mu = float(np.clip(self.mu + gain @ innovation, *MU_BOUNDS))
                self.var = max(float((1.0 - gain @ a1) * self.var), 1e-8)
                self.since_update = 0.0
                self.updates += 1
            else:
                self.gated += 1
        return FrictionState(self.mu, math.sqrt(self.var), self.since_update <= self.s.fresh, utilisation)
