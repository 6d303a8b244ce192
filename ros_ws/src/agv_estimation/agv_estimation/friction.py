"""Online estimate of the floor's friction scale per axle: a two-state Kalman filter (no ROS).

The tyre model scales its whole force curve by the friction scale s (agv_vehicle.tyre): at the slips
the wheels have, the tyres of axle j give ``s_j`` times the forces of the nominal tyre. So the
body's acceleration measured by the IMU, and its yaw acceleration from the gyro, are, to the
model's accuracy, ``y = s_1 h_1 + s_2 h_2`` with ``h_j`` what the nominal tyres of axle j alone
would give at those slips and loads::

    slips    kappa_i, alpha_i   from the estimated body velocity, the wheel speeds and steer angles,
                                through the tyres' relaxation length (the simulator's transient law)
    loads    Fz_i               from the measured acceleration through the body's pitch and roll
                                filter (agv_vehicle.LoadTransferFilter, as the simulator)
    h_j      the nominal tyre forces (s = 1) of axle j in body axes / m, and their yaw moment / Iz
    y        (ax, ay) of the IMU, and the gyro's rate of change; the yaw row of y and of h both
             through the same first-order filter (``yaw_filter``), which a slowly moving s passes
    update   y - H s,  H = [h_1 h_2],  R = diag(sigma_a^2, sigma_a^2, sigma_r^2) + (timing * dy/dt)^2
             (linear in s; a fast-changing measurement, a turn-in, is trusted less: the model's
             timing, the steer lag and the tyres' relaxation, is only roughly right)

The axles are told apart by the yaw moment: on a J-turn the front and the rear axle both push
sideways, and only how the body turns says which of them gives less. The prior and the random walk
correlate the two axles by ``axle_correlation`` (a floor is mostly the same under both): a
measurement that sees only their sum moves both, and the difference keeps its prior, with the
variance that says so.

Observability: far from the tyres' peak the slips are small, a wrong velocity estimate or a tyre
transient (relaxation length) is a large share of them, and ``h`` is then not to be trusted. The
filter updates only while the tyres work hard: the nominal tyre at the measured slips would use
more than ``excitation`` of its peak force, summed over the wheels, for ``sustained`` seconds, above
``min_speed`` and after ``settle_relaxations`` relaxation lengths rolled above it, no wheel slides
beyond ``max_slip_ratio`` peak slips (a vehicle that slides or spins is not the quasi-static one of
the model), and the slips are steady: within ``steadiness``
of their 0.05 s average (a wheel that spins up or grips again is a transient the relaxation-length
model follows only roughly; seen at a J-turn's exit: 0.70 read as 0.82 within 10 ms). Otherwise it
holds its estimate: the variance grows by the random walk, and ``excited`` says the estimate is not
fresh. It never invents a drop on a gentle manoeuvre. An innovation outside the chi-square gate (a
kerb, a bump, an estimator reset) is not used.

The scale for the whole vehicle (``FrictionState.mu``) is the lower axle's: what a planner can
count on under both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agv_vehicle import AXLE_OF_WHEEL, FRICTION_SCALE_BOUNDS, LoadTransferFilter, kinematics
from agv_vehicle.bound_kernel import BoundKernel

from . import _kernels
from .ekf import NOISE_SAMPLE_TIME   # the sample time the rows' noise settings are given at

MU_BOUNDS = FRICTION_SCALE_BOUNDS   # the range of the friction scale everywhere in the stack
STEADY_TIME = 0.05            # averaging time of the slips' steadiness check [s]


@dataclass(frozen=True)
class FrictionSettings:
    prior: float = 1.0            # the friction scale before any evidence [-]
    prior_std: float = 0.3        # its standard deviation [-]
    drift: float = 0.1            # random walk of the scale (a floor that changes) [1/sqrt(s)]
    accel_noise: float = 0.5      # IMU noise and model error of the predicted acceleration, per 2.5 ms sample [m/s^2]
    yaw_accel_noise: float = 1.0  # gyro-derivative noise and model error of the yaw acceleration, per 2.5 ms sample [rad/s^2]
    yaw_filter: float = 0.02      # time constant of the yaw rows' first-order filter [s]
    timing: float = 0.03          # the model's timing error (steer lag, tyre relaxation) [s]: a row's noise
    #                               grows by it times the rate of change of the measurement
    axle_correlation: float = 0.8  # correlation of the two axles' scales in the prior and the walk [-]
    excitation: float = 0.6       # update above this share of the nominal tyre's peak force [-]
    gate: float = 16.27           # chi-square gate of the 3-dof innovation (99.9 %)
    fresh: float = 0.25           # 'excited' while updated within this [s]
    sustained: float = 0.05       # the excitation must have lasted this long [s]
    min_speed: float = 2.0        # no update below this speed [m/s]: a slip is read from the state
    #                               estimate's velocity, whose few mm/s of error are a slip error of
    #                               delta_v / v (braking to rest on a 0.7 floor at 1.2 m/s, 8 mm/s read
    #                               a slip of -0.019 for the plant's -0.012 and took the scale to 0.49)
    settle_relaxations: float = 3.0   # ... nor before the wheels have rolled this many relaxation
    #                                   lengths above it [-] (see update)
    max_slip_ratio: float = 1.0   # no update while a wheel slides beyond this multiple of its peak slip [-]
    steadiness: float = 0.15      # no update while the slips move by more than this share of their
    #                               0.05 s average (a wheel spinning up or gripping again) [-]

    def __post_init__(self) -> None:
        for name, v in self.__dict__.items():
            if name not in ("axle_correlation", "timing") and not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"friction setting {name} = {v} must be finite and > 0")
        if not (math.isfinite(self.timing) and self.timing >= 0.0):
            raise ValueError(f"friction setting timing = {self.timing} must be finite and >= 0")
        if not 0.0 <= self.axle_correlation < 1.0:
            raise ValueError(f"friction setting axle_correlation = {self.axle_correlation} must be in [0, 1)")
        lo, hi = MU_BOUNDS
        if not lo <= self.prior <= hi:
            raise ValueError(f"friction prior {self.prior} must be within {MU_BOUNDS}")


@dataclass(frozen=True)
class FrictionState:
    axle_mu: tuple                # estimated friction scale per axle (1, 2) [-]
    axle_std: tuple               # their standard deviations [-]
    mu: float                     # the lower axle's scale: what the whole vehicle can count on [-]
    std: float                    # its standard deviation [-]
    excited: bool                 # updated within ``fresh`` seconds
    utilisation: float            # the nominal tyre's share of its peak force at the measured slips [-]


class FrictionEstimator:
    def __init__(self, model, settings: FrictionSettings, sample_time: float):
        self.model = model
        self.s = settings
        self.dt = sample_time
        tp = model.params.tyre
        self.slip_peak = np.array([tp.longitudinal.slip_peak, tp.lateral.slip_peak])
        self.slip_ratio = 0.0           # the largest combined slip of the last sample, in peak slips
        self.relaxation_length = tp.relaxation_length
        rho = settings.axle_correlation
        self.correlation = np.array([[1.0, rho], [rho, 1.0]])   # of the prior and of the random walk
        self.walk = (settings.drift ** 2 * sample_time) * self.correlation   # the random walk per sample
        self.axle_of_wheel = AXLE_OF_WHEEL.tolist()
        self.lever_x, self.lever_y = model.x_w.tolist(), model.y_w.tolist()   # the yaw moment's arms [m]
        self.yaw_gain = 1.0 - math.exp(-sample_time / settings.yaw_filter)   # the yaw rows' filter
        # The rows' noise is mostly model error, which lasts longer than a sample: the settings are
        # per-sample deviations at NOISE_SAMPLE_TIME, and the per-sample variance grows with the
        # rate, so that a second of samples carries the same information at any rate.
        self.noise = (np.array([settings.accel_noise, settings.accel_noise, settings.yaw_accel_noise]) ** 2
                      * (NOISE_SAMPLE_TIME / sample_time))
        # the simulator's load-transfer filter on the measured accelerations (its discretisation,
        # scipy's expm, made here: nothing in a sample calls LAPACK, whose threads a real-time
        # node must not wake)
        self.load_filter = LoadTransferFilter(model, sample_time)
        # The compiled model of a sample (_kernels.friction_rows); ``compiled`` False: the readable
        # twin, nominal_forces and measurement_model (a test holds the two equal).
        lon, lat = tp.longitudinal, tp.lateral
        self.geometry = _kernels.FrictionGeometry(
            model.x_w, model.y_w, AXLE_OF_WHEEL.astype(np.int64), float(model.wheel_radius), float(model.v_floor),
            float(self.relaxation_length), model.tyre.coeffs, float(max(lon.mu_peak, lat.mu_peak)),
            float(lon.slip_peak), float(lat.slip_peak), float(model.mass), float(model.yaw_inertia))
        self.compiled = True
        self._friction_rows = BoundKernel(_kernels.friction_rows)
        # compile (or load) the kernels now, not in the first sample
        kinematics.advance_transient_slips(np.zeros(4), np.zeros(4), np.zeros(4), np.ones(4), np.zeros(4),
                                           1.0, 1.0, sample_time)
        for start in (True, False):
            self._friction_rows(0.0, 0.0, 0.0, np.zeros(4), np.zeros(4), np.ones(4), start, sample_time,
                                   self.geometry, np.zeros(4), np.zeros(4), np.zeros(2), 0.5, np.empty((3, 2)))
        self.reset()

    def reset(self) -> None:
        self.axle_mu = np.full(2, self.s.prior)
        self.cov = self.s.prior_std ** 2 * self.correlation
        self.since_update = math.inf
        self.excited_for = 0.0          # how long the tyres have been working hard [s]
        self.rolled = math.inf          # distance rolled above min_speed since last below it [m]
        #                                 (from a start at speed the slips start from their steady state)
        self.slip_ratio_average = None  # the slips' 0.05 s first-order average (from the first sample)
        self.kappa_t = self.alpha_t = None   # the transient slips (relaxation length) [-]
        self.load_filter_started = False     # the load-transfer filter starts at the first measurement
        self.yaw_rate_prev = None            # the gyro of the last sample [rad/s]
        self.yaw_accel = 0.0                 # the filtered yaw acceleration measured [rad/s^2]
        self.measured_prev = None            # the last sample's measurement (ax, ay, yaw accel)
        self.yaw_columns = np.zeros(2)       # the filtered nominal yaw accelerations of the axles [rad/s^2]
        self.updates = 0
        self.gated = 0

    @property
    def mu(self) -> float:
        """The lower axle's scale [-]."""
        return min(self.axle_mu.tolist())

    @property
    def var(self) -> float:
        """The variance of :attr:`mu` [-] (the first axle's when they are equal)."""
        front, rear = self.axle_mu.tolist()
        lower = 0 if front <= rear else 1
        return float(self.cov[lower, lower])

    def nominal_forces(self, body_velocity, omega, delta, accel) -> tuple:
        """(fx_body (4,), fy_body (4,), utilisation): the nominal tyres' forces in body axes at the
        slips of ``body_velocity`` (vx, vy, r), wheel speeds ``omega`` and steer angles ``delta``,
        the loads of the measured ``accel`` (ax, ay); and the share of the peak force they use."""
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
        fz = self.loads(ax, ay)
        f = m.tyre.forces(kappa, alpha, fz, 1.0)
        fxb, fyb = m.body_forces(f.fx, f.fy, np.asarray(delta, float))
        utilisation = m.tyre.utilisation(f.fx, f.fy, fz)
        kappa_peak, alpha_peak = self.slip_peak
        self.slip_ratio = float(np.max(np.hypot(kappa / kappa_peak, alpha / alpha_peak)))
        return fxb, fyb, utilisation

    def loads(self, ax: float, ay: float) -> np.ndarray:
        """The wheels' loads [N] of the measured acceleration through the body's pitch and roll lag
        (the filter starts at the first measurement)."""
        if not self.load_filter_started:
            self.load_filter.reset(ax, ay)
            self.load_filter_started = True
        return self.load_filter.step(ax, ay)

    def rows(self, body_velocity, omega, delta, accel) -> tuple:
        """(H (3, 2), utilisation) of a sample: ``nominal_forces`` then ``measurement_model``, by
        the compiled kernel unless ``compiled`` is False (the same to round-off; with the kernel a
        whole update took 50-68 us instead of 164-222 us, alternated on a J-turn)."""
        if not self.compiled:
            fxb, fyb, utilisation = self.nominal_forces(body_velocity, omega, delta, accel)
            return self.measurement_model(fxb, fyb), utilisation
        vx, vy, r = (float(v) for v in body_velocity)
        fz = self.loads(float(accel[0]), float(accel[1]))
        start = self.kappa_t is None
        if start:
            self.kappa_t, self.alpha_t = np.empty(4), np.empty(4)
        h = np.empty((3, 2))
        utilisation, self.slip_ratio = self._friction_rows(
            vx, vy, r, np.asarray(omega, float), np.asarray(delta, float), fz, start, self.dt, self.geometry,
            self.kappa_t, self.alpha_t, self.yaw_columns, self.yaw_gain, h)
        return h, utilisation

    def measurement_model(self, fxb, fyb) -> np.ndarray:
        """H (3, 2): per axle, the body acceleration (x, y) and the filtered yaw acceleration its
        nominal tyres give."""
        m = self.model
        # Per axle the sums over its wheels, in plain floats (four wheels: cheaper than numpy).
        sums = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
        for fx, fy, x, y, axle in zip(fxb.tolist(), fyb.tolist(), self.lever_x, self.lever_y, self.axle_of_wheel):
            total = sums[axle]
            total[0] += fx
            total[1] += fy
            total[2] += x * fy - y * fx
        h = np.empty((3, 2))
        for j, (fx, fy, moment) in enumerate(sums):
            h[0, j] = fx / m.mass
            h[1, j] = fy / m.mass
            self.yaw_columns[j] += (moment / m.yaw_inertia - self.yaw_columns[j]) * self.yaw_gain
        h[2] = self.yaw_columns
        return h

    def measure_yaw_accel(self, yaw_rate: float) -> None:
        """The gyro's rate of change through the yaw rows' filter."""
        if self.yaw_rate_prev is not None:
            raw = (yaw_rate - self.yaw_rate_prev) / self.dt
            self.yaw_accel += (raw - self.yaw_accel) * self.yaw_gain
        self.yaw_rate_prev = yaw_rate

    def correct(self, y, h, noise) -> bool:
        """The measurement update, one row at a time (R = diag(``noise``) is diagonal: the same as
        all rows at once, and no matrix inverse); the innovations' chi-square sum gates the whole."""
        # Two states: the 2x2 algebra in plain floats.
        mu0, mu1 = self.axle_mu.tolist()
        (c00, c01), (c10, c11) = self.cov.tolist()
        nis = 0.0
        for (h0, h1), measured, var in zip(h.tolist(), list(y), list(noise)):
            p0, p1 = c00 * h0 + c01 * h1, c10 * h0 + c11 * h1          # P h
            innovation_var = h0 * p0 + h1 * p1 + var
            innovation = measured - (h0 * mu0 + h1 * mu1)
            nis += innovation * innovation / innovation_var
            g0, g1 = p0 / innovation_var, p1 / innovation_var
            mu0, mu1 = mu0 + g0 * innovation, mu1 + g1 * innovation
            c00, c01, c10, c11 = c00 - g0 * p0, c01 - g0 * p1, c10 - g1 * p0, c11 - g1 * p1
        if nis > self.s.gate:
            self.gated += 1
            return False
        lo, hi = MU_BOUNDS
        self.axle_mu = np.array([min(max(mu0, lo), hi), min(max(mu1, lo), hi)])
        off = 0.5 * (c01 + c10)
        self.cov = np.array([[c00 + 1e-10, off], [off, c11 + 1e-10]])
        self.since_update = 0.0
        self.updates += 1
        return True

    def update(self, body_velocity, omega, delta, accel, yaw_rate: float) -> FrictionState:
        """One sample: the random walk, then the measurement update when the tyres work hard.
        ``accel`` is the IMU's (ax, ay) in body axes, ``yaw_rate`` its gyro [rad/s]."""
        self.cov = self.cov + self.walk
        largest = max(self.cov[0, 0], self.cov[1, 1])
        if largest > 4.0:
            self.cov = self.cov * (4.0 / largest)
        self.since_update += self.dt
        accel = np.asarray(accel, float)
        h, utilisation = self.rows(body_velocity, omega, delta, accel)
        self.measure_yaw_accel(float(yaw_rate))
        vx, vy, _ = (float(v) for v in body_velocity)
        speed = math.hypot(vx, vy)
        # The transient slips carry what they integrated near rest, where a velocity error of a few
        # mm/s is a large slip error, for a few relaxation lengths rolled (they decay as
        # exp(-distance / relaxation length)): a launch that spins the wheels up would otherwise read
        # as hard work of weak tyres.
        self.rolled = self.rolled + speed * self.dt if speed > self.s.min_speed else 0.0
        settled = self.rolled >= self.s.settle_relaxations * self.relaxation_length
        hard = utilisation > self.s.excitation and settled and math.isfinite(float(h.sum()))
        if self.slip_ratio_average is None:
            self.slip_ratio_average = self.slip_ratio
        self.slip_ratio_average += (self.slip_ratio - self.slip_ratio_average) * min(self.dt / STEADY_TIME, 1.0)
        steady = abs(self.slip_ratio - self.slip_ratio_average) <= self.s.steadiness * max(self.slip_ratio_average, 0.1)
        self.excited_for = self.excited_for + self.dt if hard else 0.0
        measured = (float(accel[0]), float(accel[1]), self.yaw_accel)
        previous = measured if self.measured_prev is None else self.measured_prev
        self.measured_prev = measured
        if self.excited_for >= self.s.sustained and self.slip_ratio <= self.s.max_slip_ratio and steady:
            noise = [var + (self.s.timing * ((now - before) / self.dt)) ** 2   # (timing x rate of change)^2
                     for var, now, before in zip(self.noise.tolist(), measured, previous)]
            self.correct(measured, h, noise)
        axle_std = (math.sqrt(max(self.cov[0, 0], 0.0)), math.sqrt(max(self.cov[1, 1], 0.0)))
        return FrictionState(tuple(self.axle_mu.tolist()), axle_std, self.mu, math.sqrt(max(self.var, 0.0)),
                             self.since_update <= self.s.fresh, utilisation)
