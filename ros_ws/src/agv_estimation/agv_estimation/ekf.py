"""Extended Kalman filter for the planar state of the ATS/AGV (no ROS; report section 8, App. A).

State x = [x, y, psi, vx, vy, r, b_g]: world position and heading, body velocity, yaw rate and the
gyro bias. Prediction at the control rate with the IMU as input, second order in the sample time:
the heading integrates the gyro minus its bias, the velocities the accelerometers (body-frame
inertial acceleration) and turn with that rate, the position the mean of the velocities at the
interval's ends; r and b_g are random walks. Updates: the gyro (r + b_g) every sample; the wheel
encoders and steer encoders through the wheel kinematics (the velocity of each contact point along
its wheel heading is omega*Re, across it zero), with a noise that grows with the acceleration the tyre
transmits (slip-aware); magnet-grid fixes (x, y, psi) at their own rate, Mahalanobis-gated, also when
they arrive late (corrected against the state stored for their stamp). A covariance that blows up,
or a non-finite state, resets the filter with the reason recorded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from agv_vehicle.bound_kernel import BoundKernel

from . import _kernels
from ._kernels import BG, N, POSE, PSI, R, VX, VY, X, Y
CHI2_3DOF_999 = 16.27   # 99.9 % gate for a 3-dof innovation
CHI2_1DOF_999 = 10.83
NOISE_SAMPLE_TIME = 1.0 / 400.0   # the sample time the coloured noises are given at [s] (the encoder
#                                   inflation here, the friction estimate's rows)


DERIVATIVE_LAG_FACTOR = 2.0   # the derivative filters' bandwidth is this over accel_filter: their lag
#                               (2 / bandwidth) is then the acceleration low-pass's time constant


class DerivativeFilter:
    """A signal's band-limited value and rate: the critically damped state-variable filter
    y'' = w^2 (u - y) - 2 w y', discretised exactly for a held input. The rate y' is smooth (no
    direct path from the input), so white noise per sample does not grow it with the sample rate as
    a difference quotient does. Its lag at low frequencies is 2 / w."""

    def __init__(self, bandwidth: float, channels: int):
        self.channels = channels
        self.retune(bandwidth)
        self.reset()

    def retune(self, bandwidth: float) -> None:
        """A new bandwidth [rad/s] from the next step on (the filter's state carries over)."""
        if not (math.isfinite(bandwidth) and bandwidth > 0.0):
            raise ValueError(f"derivative filter bandwidth {bandwidth} must be finite and > 0")
        self.bandwidth = float(bandwidth)
        self._discrete: tuple | None = None

    def reset(self, value=0.0) -> None:
        self.value = [float(value)] * self.channels
        self.rate = [0.0] * self.channels

    def _transition(self, dt: float) -> tuple:
        """Phi = exp(A dt) of A = [[0, 1], [-w^2, -2 w]] in closed form (a double pole at -w), and
        Gamma = (I - Phi) [1, 0]^T (a held input u is the filter's rest at value u, rate 0)."""
        if self._discrete is None or self._discrete[0] != dt:
            w = self.bandwidth
            decay = math.exp(-w * dt)
            p00, p01 = (1.0 + w * dt) * decay, dt * decay
            p10, p11 = -w * w * dt * decay, (1.0 - w * dt) * decay
            self._discrete = (dt, (p00, p01, p10, p11, 1.0 - p00, -p10))
        return self._discrete[1]

    def step(self, u, dt: float) -> tuple:
        """Advance by ``dt`` with the inputs ``u`` (one per channel) held; returns (value, rate),
        lists of the channels (new lists). Plain floats: the channels are one or two, too few for
        numpy's per-call cost."""
        p00, p01, p10, p11, g0, g1 = self._transition(dt)
        value = [p00 * y + p01 * r + g0 * x for y, r, x in zip(self.value, self.rate, u)]
        rate = [p10 * y + p11 * r + g1 * x for y, r, x in zip(self.value, self.rate, u)]
        self.value, self.rate = value, rate
        return value, rate

    def copy(self) -> "DerivativeFilter":
        other = DerivativeFilter.__new__(DerivativeFilter)
        other.__dict__.update(self.__dict__)
        return other      # value and rate are replaced, never changed in place, by step()


@dataclass(frozen=True)
class EkfSettings:
    accel_noise: float = 0.05            # accelerometer white noise per sample [m/s^2]
    accel_model_noise: float = 0.015     # planar-model error density on v [m/s^2 / sqrt(Hz)]
    yaw_accel_noise: float = 20.0        # random walk of r [rad/s^2 / sqrt(Hz)]
    gyro_noise: float = 0.005            # [rad/s]
    gyro_bias_walk: float = 1e-4         # [rad/s / sqrt(s)]
    wheel_speed_noise: float = 0.05      # encoder noise [rad/s]
    slip_noise_per_g: float = 0.005      # longitudinal slip std per g of acceleration [-]
    lateral_noise: float = 0.01          # lateral velocity of a contact point, std [m/s]
    lateral_noise_per_g: float = 0.03    # ... plus this fraction of |v_wx| per g of acceleration
    correlation: float = 6.0             # inflation of the encoder rows' variance at 2.5 ms samples: slip
    #                                      errors are coloured, so it grows with the rate (same information per s)
    transient_gain: float = 2.0          # weight of the transient-slip error term [-]
    slip_model_floor_long: float = 0.09  # the slip model's error floor, contact-point velocity along
    slip_model_floor_lat: float = 0.17   # and across the wheel, std per 2.5 ms sample [m/s] (see below)
    relaxation_length: float = 0.2       # tyre relaxation length assumed by the filter [m]
    accel_filter: float = 0.02           # time constant of the acceleration low-pass [s]
    magnet_noise: float = 0.005          # [m]
    magnet_yaw_noise: float = 0.002      # [rad]
    gate: float = CHI2_3DOF_999
    wheel_gate: float = 25.0
    gate_lockout: int = 10               # this many fixes gated in a row re-synchronise the position
    max_position_std: float = 5.0        # covariance blow-up threshold [m]
    history: int = 80                    # stored states for late magnet fixes (samples)
    outage_warning: float = 0.5          # no fix for this long: diagnostic [s]

    def __post_init__(self) -> None:
        for name, v in self.__dict__.items():
            if isinstance(v, float) and not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"EKF setting {name} = {v} must be finite and >= 0")
        if self.accel_filter <= 0.0:
            raise ValueError(f"EKF setting accel_filter = {self.accel_filter} must be > 0 (it sets the "
                             "derivative filters' bandwidth)")


class EkfTuning(NamedTuple):
    settings: EkfSettings
    encoder_gate: object          # _kernels.EncoderGate
    gyro_r: np.ndarray
    q_cache: tuple                # (sample time, diagonal of Q)


@dataclass
class EkfCounters:
    magnet_used: int = 0
    magnet_gated: int = 0
    magnet_late: int = 0
    magnet_too_old: int = 0
    wheel_gated: int = 0
    rejected_inputs: int = 0
    resets: int = 0


class PlanarEkf:
    def __init__(self, settings: EkfSettings, model, sample_time: float, slip_aware: bool = True):
        """``model`` is the shared agv_vehicle VehicleModel (geometry, loads, tyre); with
        ``slip_aware`` the encoders are interpreted through the tyre's slip curves."""
        self.s = settings
        self.model = model
        self.x_w = model.x_w
        self.y_w = model.y_w
        self.re = model.wheel_radius
        self.dt = sample_time
        self.g = model.gravity
        self._lever2 = float(np.sum(self.x_w ** 2 + self.y_w ** 2))
        self._arm = float(np.sqrt(self._lever2 / 4.0))
        tp = model.params.tyre
        self._c_long, self._c_lat = tp.longitudinal.slip_stiffness, tp.lateral.slip_stiffness
        self.counters = EkfCounters()
        self.slip_curves = None
        self.r_dot = 0.0
        self.r_dot_rate = 0.0
        self.jerk = 0.0
        bandwidth = self.derivative_bandwidth(settings)
        self._jerk_filter = DerivativeFilter(bandwidth, 2)
        self._yaw_accel_filter = DerivativeFilter(bandwidth, 1)
        self._yaw_jerk_filter = DerivativeFilter(bandwidth, 1)
        tyre = model.tyre
        if slip_aware:   # tabulated pure-slip curves up to their peaks, for inversion
            kx = np.linspace(0.0, tyre.params.longitudinal.slip_peak, 200)
            ky = np.linspace(0.0, tyre.params.lateral.slip_peak, 200)
            fx = tyre.pure_longitudinal(kx, 1.0)
            fy = tyre.pure_lateral(ky, 1.0)
            self.slip_curves = ((kx, fx), (ky, fy))
        self.gated_in_a_row = 0
        self.reset_reason = ""
        self._q_cache = None
        self._all_states = np.ones(N, bool)
        self._velocity_states = self._mask((VX, VY, R))
        self._encoder_rows = _kernels.EncoderRows(*(np.zeros(4) for _ in range(4)))
        self._encoder_geometry = _kernels.EncoderGeometry(self.x_w, self.y_w, float(self.re))
        self._no_curve, self._no_loads = np.zeros(1), np.ones(4)
        self._jacobian = np.eye(N)
        self._gyro_h = np.zeros((1, N))
        self._gyro_h[0, R] = self._gyro_h[0, BG] = 1.0
        self.tune(self.derive(settings, sample_time))
        _kernels.warm_up()
        # the per-sample kernels with named tuples, bound to their argument types (agv_vehicle.bound_kernel)
        self._encoder_model = BoundKernel(_kernels.encoder_model)
        self._encoder_update = BoundKernel(_kernels.encoder_update)
        self.last_fix_time: float | None = None
        self.time: float | None = None
        self.reset(np.zeros(N))

    @staticmethod
    def derive(settings: EkfSettings, sample_time: float) -> EkfTuning:
        """What the filter computes from its settings, made ahead (a live change builds it in the
        parameter callback; :meth:`tune` then only swaps references between samples)."""
        # Slip-model errors last longer than a sample: their per-sample variance grows with the rate,
        # so that a second of encoder samples tells the same at any rate.
        inflation = float(settings.correlation) * NOISE_SAMPLE_TIME / sample_time
        return EkfTuning(settings, _kernels.EncoderGate(inflation, float(settings.wheel_gate)),
                         np.array([[settings.gyro_noise ** 2]]),
                         (sample_time, PlanarEkf.process_noise(settings, sample_time)))

    def tune(self, tuning: EkfTuning) -> None:
        """New noises and gates from the next sample on; the state, its covariance and the
        history of late fixes carry over."""
        self.s, self._encoder_gate, self._gyro_r, self._q_cache = tuning
        for f in (self._jerk_filter, self._yaw_accel_filter, self._yaw_jerk_filter):
            f.retune(self.derivative_bandwidth(self.s))

    @staticmethod
    def derivative_bandwidth(settings: EkfSettings) -> float:
        """The derivative filters' bandwidth [rad/s]: their lag is the acceleration low-pass's."""
        return DERIVATIVE_LAG_FACTOR / settings.accel_filter

    # The filter's state between samples (what snapshot() copies and restore() puts back).
    _STATE = ("x", "P", "history", "last_accel", "_gyro_prev", "_accel_prev", "time", "r_dot", "r_dot_rate",
              "jerk", "_jerk_filter", "_yaw_accel_filter", "_yaw_jerk_filter", "gated_in_a_row",
              "last_fix_time", "reset_reason", "counters")

    @staticmethod
    def _copy_of(value):
        """A state entry's own copy (the arrays, the history, the filters, the counters; the
        numbers, strings and None are immutable). Dispatched on the exact type: the snapshot is
        taken after every published estimate, and the isinstance and dataclass checks of every
        entry took 13 of its 43 us."""
        copy = _STATE_COPIES.get(type(value))
        return value if copy is None else copy(value)

    def snapshot(self) -> dict:
        """A copy of the filter's state (to go back to it: :meth:`restore`)."""
        copy_of = self._copy_of
        return {name: copy_of(getattr(self, name)) for name in self._STATE}

    def restore(self, snap: dict) -> None:
        for name, value in snap.items():
            setattr(self, name, self._copy_of(value))

    def reset(self, x0, p0=None) -> None:
        self.x = np.array(x0, float)
        self.P = np.diag([0.05, 0.05, 0.01, 0.1, 0.1, 0.05, 0.003]) ** 2 if p0 is None else np.array(p0, float)
        # pose by sample time, oldest first (a dict keeps insertion order; its copy, in every
        # snapshot, is a fraction of an OrderedDict's)
        self.history: dict[float, np.ndarray] = {}
        self.last_accel = np.zeros(2)
        self._gyro_prev = None
        self._accel_prev = None
        self._jerk_filter.reset()
        self._yaw_accel_filter.reset(self.x[R])
        self._yaw_jerk_filter.reset()

    # --- prediction ------------------------------------------------------------------------------
    def predict(self, t: float, gyro_z: float, accel) -> None:
        """Propagate to time ``t`` with the IMU sample (gyro [rad/s], body accelerations [m/s^2])."""
        dt = self.dt if self.time is None else t - self.time
        self.time = t
        if dt <= 0.0:
            return
        if math.isclose(dt, self.dt, rel_tol=1e-9):
            dt = self.dt          # a difference of stamps is the sample time to round-off: the same
            #                       for the cached Q and derivative-filter steps, which are by dt
        x = self.x
        ax, ay = float(accel[0]), float(accel[1])
        # Low-passed acceleration, its rate (jerk) and the yaw acceleration (from the r state) and
        # its rate, for the slip-aware encoder model. The rates are the derivative outputs of
        # state-variable filters, not differences of noisy samples (whose noise grows with the rate).
        k = dt / (self.s.accel_filter + dt)
        self.last_accel = self.last_accel + k * (np.array([ax, ay]) - self.last_accel)
        _, jerk = self._jerk_filter.step((ax, ay), dt)
        self.jerk = math.hypot(*jerk)
        _, r_dot = self._yaw_accel_filter.step((float(x[R]),), dt)
        _, r_dot_rate = self._yaw_jerk_filter.step(r_dot, dt)
        self.r_dot, self.r_dot_rate = r_dot[0], abs(r_dot_rate[0])
        # The IMU is sampled at the ends of the interval: the trapezoidal mean of the last two
        # samples is the interval's rate and acceleration. With the two-ended position step and
        # the turning velocity's Heun step (_kernels.propagate) the prediction is second order in
        # dt, so the estimate does not lag or lead the vehicle by a share of the sample time.
        gyro_mean = gyro_z if self._gyro_prev is None else 0.5 * (gyro_z + self._gyro_prev)
        ax_mean, ay_mean = (ax, ay) if self._accel_prev is None else \
            (0.5 * (ax + self._accel_prev[0]), 0.5 * (ay + self._accel_prev[1]))
        self._gyro_prev, self._accel_prev = gyro_z, (ax, ay)
        xn = np.empty(N)
        _kernels.propagate(x, dt, gyro_mean, ax_mean, ay_mean, xn, self._jacobian)
        self.x = xn
        self.P = _kernels.predict_covariance(self.P, self._jacobian, self._process_noise(dt))
        self.history[t] = self.x[POSE].copy()
        while len(self.history) > self.s.history:
            del self.history[next(iter(self.history))]

    def _process_noise(self, dt: float) -> np.ndarray:
        """Diagonal of Q over ``dt`` (cached: the sample time is constant in the loop)."""
        if self._q_cache is None or self._q_cache[0] != dt:
            self._q_cache = (dt, self.process_noise(self.s, dt))
        return self._q_cache[1]

    @staticmethod
    def process_noise(s: EkfSettings, dt: float) -> np.ndarray:
        q = np.zeros(N)
        # Accelerometer white noise per sample, plus a density for what the planar model misses.
        q[VX] = q[VY] = (s.accel_noise * dt) ** 2 + s.accel_model_noise ** 2 * dt
        q[R] = s.yaw_accel_noise ** 2 * dt
        q[BG] = s.gyro_bias_walk ** 2 * dt
        q[X] = q[Y] = 1e-10
        q[PSI] = (s.gyro_noise * dt) ** 2
        return q

    # --- updates ---------------------------------------------------------------------------------
    def _update(self, innovation, h, r_cov, gate=None, states=None) -> bool:
        """Kalman update (Joseph form: P stays symmetric PSD); with ``states`` only those states are
        corrected (a Schmidt-Kalman 'consider' update: the gain of the others is zero)."""
        mask = self._all_states if states is None else self._mask(states)
        accepted, _ = _kernels.kalman_update(self.x, self.P, np.asarray(innovation, float),
                                             np.asarray(h, float), np.asarray(r_cov, float),
                                             -1.0 if gate is None else float(gate), mask)
        return accepted

    @staticmethod
    def _mask(states) -> np.ndarray:
        mask = np.zeros(N, bool)
        mask[list(states)] = True
        return mask

    def update_gyro(self, gyro_z: float) -> None:
        """The gyro measures r + b_g."""
        self._update(np.array([gyro_z - self.x[R] - self.x[BG]]), self._gyro_h, self._gyro_r)

    def update_wheels(self, omega, delta) -> None:
        """Encoders: omega_i Re = v_wx,i + kappa_e |v_wx,i| and 0 = v_wy,i + alpha_e |v_wx,i|, with the
        slips kappa_e, alpha_e the measured acceleration needs (slip-aware: each wheel carries a
        quarter of m a plus its share of the yaw moment Iz r_dot, least-norm split over the contact
        points, over its quasi-static load, through the inverse of the pure-slip curves below their
        peaks) and a noise for what that estimate misses; inflated by ``correlation`` because slip
        errors are not white. The arithmetic is ``_kernels.encoder_model`` and ``encoder_update``.

        What it misses has a floor (``slip_model_floor_long``/``_lat``): the least-norm split gives
        every wheel a quarter of m a, where the plant's wheels share it by load, so in a hard turn
        the encoders alone would bias the lateral velocity. The filter was tuned with that floor
        in place, but hidden: the yaw jerk came from a difference of differences of the r state, whose
        noise made it about 100 rad/s^3 at 400 Hz (more at higher rates, less at lower ones) and
        inflated the transient term to about these values. The jerks now come from state-variable
        filters (:class:`DerivativeFilter`) and the floor is stated, the same at every rate."""
        st, m = self.s, self.model
        ax, ay = float(self.last_accel[0]), float(self.last_accel[1])
        fz = m.quasi_static_loads(ax, ay) if self.slip_curves is not None else self._no_loads
        (kx, fx), (ky, fy) = self.slip_curves if self.slip_curves is not None else (self._no_curve,) * 2
        # Transient slips lag the steady-state ones by sigma/|v|: an error ~ d(slip)/dt * sigma/|v|,
        # i.e. a contact-point velocity error ~ (jerk / (g c)) * sigma, c the slip stiffness.
        transient = st.transient_gain * (self.jerk / self.g + self.r_dot_rate * self._arm / self.g) \
            * st.relaxation_length
        rows = self._encoder_rows
        self._encoder_model(
            np.asarray(delta, float), fz,
            _kernels.MeasuredMotion(ax, ay, m.yaw_inertia * self.r_dot / self._lever2, math.hypot(ax, ay) / self.g),
            m.mass, self.x_w, self.y_w, _kernels.SlipCurves(kx, fx, ky, fy), self.x,
            _kernels.EncoderNoise((st.wheel_speed_noise * self.re) ** 2, st.slip_noise_per_g, st.lateral_noise ** 2,
                                  st.lateral_noise_per_g,
                                  (transient / self._c_long) ** 2 + st.slip_model_floor_long ** 2,
                                  (transient / self._c_lat) ** 2 + st.slip_model_floor_lat ** 2), rows)
        # Per-wheel gating (a wheel spinning or locking is an outlier for this model); the encoders
        # inform the velocities only: their slip-model errors are coloured, and through the
        # cross-covariances they would otherwise drag position and heading.
        self.counters.wheel_gated += int(self._encoder_update(
            self.x, self.P, np.asarray(omega, float), np.asarray(delta, float), self._encoder_geometry, rows,
            self._encoder_gate, self._velocity_states))

    def update_magnet(self, t: float, fix) -> str:
        """Fix (x, y, psi) stamped ``t``; returns 'used', 'gated', 'late' (used) or 'too old'."""
        fix = np.asarray(fix, float)
        status = "used"
        ref = self.x[POSE]
        if self.time is not None and t < self.time - 1e-9:
            stored = self.history.get(t)
            if stored is None:
                self.counters.magnet_too_old += 1
                return "too old"
            ref = stored       # innovation against the state at the fix's stamp, applied now
            status = "late"
        h = np.zeros((3, N))
        h[0, X] = h[1, Y] = h[2, PSI] = 1.0
        innovation = fix - ref
        innovation[2] = math.remainder(innovation[2], 2 * math.pi)
        r_cov = np.diag([self.s.magnet_noise ** 2, self.s.magnet_noise ** 2, self.s.magnet_yaw_noise ** 2])
        if not self._update(innovation, h, r_cov, self.s.gate):
            self.counters.magnet_gated += 1
            self.gated_in_a_row += 1
            if self.gated_in_a_row < self.s.gate_lockout:
                return "gated"
            # Many consistent fixes rejected in a row: the filter, not the grid, is wrong. Re-open
            # the position covariance and take the fix.
            self.P[:3, :] *= 0.0
            self.P[:, :3] *= 0.0
            self.P[:3, :3] = np.diag([0.05, 0.05, 0.02]) ** 2
            self._update(innovation, h, r_cov)
            self.counters.resets += 1
            self.reset_reason = f"{self.gated_in_a_row} magnet fixes gated in a row: position re-synchronised"
        self.gated_in_a_row = 0
        self.counters.magnet_used += 1
        self.counters.magnet_late += status == "late"
        self.last_fix_time = t
        return status

    # --- health ----------------------------------------------------------------------------------
    def check_health(self) -> str | None:
        """Reset (keeping the last sane position with an inflated covariance) when the state is not
        finite or the position covariance blew up; returns the reason or None."""
        reason = None
        if not math.isfinite(float(self.x.sum()) + float(self.P.sum())):   # NaN and inf propagate
            reason = "non-finite state or covariance"
        elif max(self.P[X, X], self.P[Y, Y]) > self.s.max_position_std ** 2:
            reason = f"position covariance blew up (std {math.sqrt(max(self.P[X, X], self.P[Y, Y])):.2f} m)"
        if reason is None:
            return None
        last = next(reversed(self.history.values())) if self.history else np.zeros(3)
        x0 = np.zeros(N)
        x0[:3] = last if np.all(np.isfinite(last)) else 0.0
        self.reset(x0, np.diag([1.0, 1.0, 0.5, 1.0, 1.0, 0.5, 0.01]) ** 2)
        self.counters.resets += 1
        self.reset_reason = reason
        return reason

    def fix_outage(self) -> float:
        """Seconds since the last used magnet fix (inf before the first)."""
        if self.last_fix_time is None or self.time is None:
            return float("inf")
        return self.time - self.last_fix_time

    @property
    def pose_covariance(self) -> np.ndarray:
        return self.P[:3, :3]

    @property
    def twist_covariance(self) -> np.ndarray:
        return self.P[3:6, 3:6]


def _copy_counters(counters: EkfCounters) -> EkfCounters:
    other = EkfCounters.__new__(EkfCounters)
    other.__dict__.update(counters.__dict__)
    return other


# The copy of each mutable type in PlanarEkf._STATE (any other type there is immutable).
_STATE_COPIES = {np.ndarray: np.ndarray.copy, dict: dict.copy,
                 DerivativeFilter: DerivativeFilter.copy, EkfCounters: _copy_counters}
