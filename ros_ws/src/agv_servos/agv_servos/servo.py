"""The eight servo loops at run time (no ROS), vectorised over the four wheels (report section 6.1).

Drive (x4): u = Kp e + I + u_ff, e = w_ref - w, I+ = clamp(I + Ki Ts e, +-30 % of the nominal
motor torque) (anti-windup: the integrator also stops while the output is saturated in the
direction of e); u_ff = (J w_dot_ref + B w_ref + Re F_x,ref)/i_d with the tyre force estimate
F_x,ref = Re c_kappa Fz kappa_ref (report eq. 6.3, ``linear``) or the Magic Formula at the reference
slips (``magic_formula``). Torque and power limits at the motor.
Steer (x4): Davison servo-compensator u = b r / i_s - k (x - [d_ref, r, b r]) - k_int xi,
xi+ = xi + Ts (d - d_ref), x = (delta, delta_rate, steer torque model state at the steer axis); the
reference is rate-limited and taken on the 2 pi branch nearest the measured angle within the travel
limit, and r is its rate (sample to sample; 0 with steer_rate_feedforward off), b the steer's viscous
friction: a steer angle turning at a steady rate is followed without lag (the plain servo lags it
by about 0.044 s times the rate until the integrator catches up, seconds later).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agv_vehicle import VehicleModel, wheel_friction
from agv_vehicle.bound_kernel import BoundKernel

from . import _kernels
from .design import DriveGains, SteerGains


@dataclass(frozen=True)
class ServoSettings:
    feedforward: bool = True
    feedforward_tyre: str = "magic_formula"   # or "linear" (report eq. 6.3)
    integrator_limit: float = 0.3              # fraction of the nominal motor torque
    steer_rate_feedforward: bool = True        # the steer reference's rate (and the torque it needs)

    def __post_init__(self) -> None:
        if self.feedforward_tyre not in ("magic_formula", "linear"):
            raise ValueError("feedforward_tyre must be 'magic_formula' or 'linear'")
        if not 0.0 <= self.integrator_limit <= 1.0:
            raise ValueError("integrator_limit must be within [0, 1]")


@dataclass(frozen=True)
class ServoOutput:
    drive_torque: np.ndarray        # motor torques [N m]
    steer_torque: np.ndarray
    omega_error: np.ndarray
    delta_error: np.ndarray
    drive_feedforward: np.ndarray
    drive_feedback: np.ndarray
    drive_saturated: np.ndarray
    steer_saturated: np.ndarray


def nearest_reachable(delta_ref, delta, travel):
    """The angle delta_ref + 2 pi n nearest the measured delta among those within +-travel."""
    return _kernels.nearest_reachable(np.atleast_1d(np.asarray(delta_ref, float)),
                                      np.atleast_1d(np.asarray(delta, float)), float(travel))


class ServoBank:
    def __init__(self, model: VehicleModel, drive: DriveGains, steer: SteerGains,
                 settings: ServoSettings, sample_time: float):
        p = model.params
        self.model = model
        self.drive_gains, self.steer_gains = drive, steer
        self.settings = settings
        self.ts = sample_time
        K = _kernels
        i_d, i_s = p.drive.gear_ratio, p.steer.gear_ratio
        drive_limit = p.drive.wheel_torque_limit / i_d          # motor torque
        k = np.empty(K.N_CONSTANTS)
        k[K.KP], k[K.KI] = drive.kp, drive.ki
        k[K.K_DELTA], k[K.K_RATE], k[K.K_TORQUE], k[K.K_INT] = steer.k[0], steer.k[1], steer.k[2], steer.k_int
        k[K.TS], k[K.DRIVE_LIMIT], k[K.POWER_LIMIT], k[K.I_D] = sample_time, drive_limit, p.drive.power_limit, i_d
        k[K.INT_LIMIT] = settings.integrator_limit * drive_limit
        k[K.RATE_LIMIT], k[K.TRAVEL] = p.steer.rate_limit, p.steer.travel_limit
        k[K.STEER_LIMIT], k[K.I_S] = p.steer.torque_limit / i_s, i_s
        k[K.LAG_S] = math.exp(-sample_time / p.steer.motor_time_constant)
        k[K.INERTIA], k[K.VISCOUS], k[K.RE] = p.wheel.inertia, p.wheel.viscous_friction, p.wheel.effective_radius
        k[K.SLIP_STIFFNESS] = p.tyre.longitudinal.slip_stiffness
        k[K.STEER_VISCOUS] = p.steer.viscous_friction
        k[K.STEER_RATE_FF] = 1.0 if settings.steer_rate_feedforward else 0.0
        self.constants = k
        self.ff_mode = (K.FF_OFF if not settings.feedforward else
                        K.FF_LINEAR if settings.feedforward_tyre == "linear" else K.FF_MAGIC_FORMULA)
        _kernels.warm_up()
        self._servo_sample = BoundKernel(_kernels.servo_sample)   # agv_vehicle.bound_kernel
        self.reset()

    def continue_from(self, other: "ServoBank") -> "ServoBank":
        """This bank (new gains) carrying on with ``other``'s loop state: a retune at runtime moves
        no integrator, filter or torque model (no bump)."""
        self.integral = other.integral.copy()
        self.xi = other.xi.copy()
        self.steer_torque_model = other.steer_torque_model.copy()
        self.delta_ref_filtered = None if other.delta_ref_filtered is None else other.delta_ref_filtered.copy()
        return self

    def reset(self, delta=None) -> None:
        self.integral = np.zeros(4)
        self.xi = np.zeros(4)
        self.steer_torque_model = np.zeros(4)      # at the steer axis, from the commands sent
        self.delta_ref_filtered = None if delta is None else np.array(delta, float)

    def feedforward(self, omega_ref, omega_dot_ref, kappa_ref, alpha_ref, fz, friction_scale=1.0
                    ) -> np.ndarray:
        """The drive feedforward torques u_ff [N m at the motor] (``_kernels.drive_feedforward``)."""
        out = np.empty(4)
        as_array = lambda v: np.asarray(v, dtype=float)  # noqa: E731
        _kernels.drive_feedforward(as_array(omega_ref), as_array(omega_dot_ref), as_array(kappa_ref),
                                   as_array(alpha_ref), as_array(fz), wheel_friction(friction_scale),
                                   self.ff_mode, self.constants,
                                   self.model.tyre.coeffs, out)
        return out

    def update(self, omega_ref, omega_dot_ref, kappa_ref, alpha_ref, fz, delta_ref, omega, delta,
               delta_rate, friction_scale=1.0) -> ServoOutput:
        """One sample; ``friction_scale`` is the one the DIA allocated with, per wheel or one for
        all (the tyre-force feedforward uses it)."""
        as_array = lambda v: np.asarray(v, dtype=float)  # noqa: E731
        delta = as_array(delta)
        if self.delta_ref_filtered is None:
            self.delta_ref_filtered = np.array(delta, float)
        drive, steer, e, e_delta, fb, saturated, steer_sat, ff = self._servo_sample(
            _kernels.WheelReferences(as_array(omega_ref), as_array(omega_dot_ref), as_array(kappa_ref),
                                     as_array(alpha_ref), as_array(fz), as_array(delta_ref),
                                     wheel_friction(friction_scale)),
            _kernels.Joints(as_array(omega), delta, as_array(delta_rate)),
            _kernels.ServoState(self.integral, self.xi, self.steer_torque_model, self.delta_ref_filtered),
            self.constants, self.ff_mode, self.model.tyre.coeffs)
        return ServoOutput(drive, steer, e, e_delta, ff, fb, saturated, steer_sat)

    def hold(self, omega, delta, delta_rate, decel: float = 3.0) -> ServoOutput:
        """Safe hold: wheel-speed references ramp from the measured speed to rest at ``decel``
        [m/s^2] (the wheels follow the vehicle's rolling speed down to a stop); steer held."""
        re = self.model.wheel_radius
        dw = decel / re * self.ts
        omega_ref = np.sign(omega) * np.maximum(np.abs(omega) - dw, 0.0)
        zero = np.zeros(4)
        hold_delta = delta if self.delta_ref_filtered is None else self.delta_ref_filtered
        return self.update(omega_ref, -np.sign(omega) * decel / re * (np.abs(omega) > dw), zero, zero,
                           self.model.fz_static, hold_delta, omega, delta, delta_rate)
