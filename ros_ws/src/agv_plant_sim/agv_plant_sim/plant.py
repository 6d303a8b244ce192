"""Two-track vehicle plant of the ATS/AGV (no ROS): the simulator's physics (docs/model.md, sections 3-5).

State: world pose (x, y, psi), body velocity (vx, vy, r), per wheel: spin rate omega, wheel angle,
drive torque at the wheel (after the motor lag), steer angle and rate, steer torque at the steer
axis (after the motor lag), transient slips kappa' and alpha', and the load-transfer filter.
Inputs: four drive and four steer *motor* torque commands.

Integration: fixed control step split into ``substeps``; the stiff parts are updated exactly for
constant inputs over a substep (first-order motor lags, tyre relaxation sigma x' + |v_wx| x' = u,
which stays finite at v = 0), the rest by semi-implicit Euler (velocities first, then positions).
Tyre forces come from agv_vehicle's tyre kernel (the same code the DIA inverts); the substep loop is
compiled (``_kernel.advance``) so the simulator runs many times faster than real time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agv_vehicle import LoadTransferFilter, VehicleModel, VehicleParams, kinematics

from . import _kernel as K


class PlantInputError(ValueError):
    """A torque command is malformed (wrong shape or non-finite)."""


@dataclass(frozen=True)
class PlantSettings:
    substeps: int = 16               # 0.156 ms at 400 Hz: halving it moves a 5 s run < 1 mm
    mu_scale: tuple = (1.0, 1.0, 1.0, 1.0)   # plant friction per wheel relative to the tyre model
    rolling_speed_eps: float = 0.5           # [rad/s] smoothing of the rolling-resistance sign
    self_aligning: bool = False              # add the pneumatic-trail aligning moment

    def __post_init__(self) -> None:
        if self.substeps < 1:
            raise ValueError("substeps must be >= 1")
        if len(self.mu_scale) != 4 or not all(math.isfinite(m) and 0.0 < m <= 3.0 for m in self.mu_scale):
            raise ValueError(f"mu_scale must be four values in (0, 3], got {self.mu_scale}")


class PlantState:
    """Named views into the flat state vector of the compiled kernel (no copies)."""

    def __init__(self, vector: np.ndarray):
        self.vector = vector

    pose = property(lambda self: self.vector[K.X:K.PSI + 1])
    body_velocity = property(lambda self: self.vector[K.VX:K.R + 1])
    omega = property(lambda self: self.vector[K.OMEGA])
    wheel_angle = property(lambda self: self.vector[K.WHEEL_ANGLE])
    drive_torque = property(lambda self: self.vector[K.DRIVE_TORQUE])   # at the wheel [N m]
    delta = property(lambda self: self.vector[K.DELTA])
    delta_rate = property(lambda self: self.vector[K.DELTA_RATE])
    steer_torque = property(lambda self: self.vector[K.STEER_TORQUE])   # at the steer axis [N m]
    kappa = property(lambda self: self.vector[K.KAPPA])                 # transient slips
    alpha = property(lambda self: self.vector[K.ALPHA])
    time = property(lambda self: float(self.vector[K.TIME]))

    def copy(self) -> "PlantState":
        return PlantState(self.vector.copy())


@dataclass(frozen=True)
class PlantOutputs:
    """Quantities of the last substep, for sensors and ground truth."""

    fx: np.ndarray
    fy: np.ndarray
    fz: np.ndarray
    body_acceleration: np.ndarray   # (ax, ay) CoG inertial acceleration in body axes, and r_dot
    drive_saturated: np.ndarray
    steer_saturated: np.ndarray


class Plant:
    def __init__(self, params: VehicleParams, settings: PlantSettings = PlantSettings(),
                 tyre_params=None):
        """``tyre_params`` may differ from ``params.tyre`` for model-error studies."""
        self.params = params
        self.settings = settings
        model_params = params if tyre_params is None else params.replace(tyre=tyre_params)
        self.model = VehicleModel(model_params)
        self.dt = params.control.sample_time
        self.h = self.dt / settings.substeps
        self.mu = np.asarray(settings.mu_scale, float)
        m = self.model
        d, st, w, c = params.drive, params.steer, params.wheel, params.chassis
        lt = LoadTransferFilter(m, self.h)
        pv = np.zeros(K.N_PARAMS)
        pv[K.P_RE], pv[K.P_JW], pv[K.P_BW], pv[K.P_FR] = m.wheel_radius, w.inertia, w.viscous_friction, \
            c.rolling_resistance
        pv[K.P_ID], pv[K.P_TLIM], pv[K.P_PLIM] = d.gear_ratio, d.wheel_torque_limit, d.power_limit
        pv[K.P_IST], pv[K.P_SLIM], pv[K.P_JS], pv[K.P_BS] = st.gear_ratio, st.torque_limit, st.inertia, \
            st.viscous_friction
        pv[K.P_TRAVEL], pv[K.P_TRAIL] = st.travel_limit, st.pneumatic_trail
        pv[K.P_ALIGN] = 1.0 if settings.self_aligning else 0.0
        pv[K.P_SIGMA], pv[K.P_MASS], pv[K.P_IZ] = m.params.tyre.relaxation_length, m.mass, m.yaw_inertia
        pv[K.P_DECAY_D] = math.exp(-self.h / d.motor_time_constant)
        pv[K.P_DECAY_S] = math.exp(-self.h / st.motor_time_constant)
        pv[K.P_RR_EPS], pv[K.P_H] = settings.rolling_speed_eps, self.h
        pv[K.P_FZ_STATIC:K.P_FZ_STATIC + 4] = m.fz_static
        pv[K.P_DFZ_DAX:K.P_DFZ_DAX + 4] = m.dfz_dax
        pv[K.P_DFZ_DAY:K.P_DFZ_DAY + 4] = m.dfz_day
        pv[K.P_XW:K.P_XW + 4], pv[K.P_YW:K.P_YW + 4] = m.x_w, m.y_w
        pv[K.P_LT_AX:K.P_LT_AX + 6] = np.concatenate([lt.ax_a.ravel(), lt.ax_b])   # A11 A12 A21 A22 B1 B2
        pv[K.P_LT_AY:K.P_LT_AY + 6] = np.concatenate([lt.ay_a.ravel(), lt.ay_b])
        self._p = pv
        self._out = np.zeros(K.N_OUT)
        K.warm_up(pv, m.tyre.coeffs)
        self.state = PlantState(np.zeros(K.N_STATE))
        self.reset()

    def reset(self, pose=(0.0, 0.0, 0.0), body_velocity=(0.0, 0.0, 0.0), delta=None) -> None:
        """Start at ``pose`` with ``body_velocity``; wheels roll without slip, steered along their
        corner velocity (or at ``delta``), torques zero, loads static."""
        v = np.zeros(K.N_STATE)
        v[K.X:K.PSI + 1] = pose
        v[K.VX:K.R + 1] = body_velocity
        vx, vy, r = body_velocity
        vcx, vcy = kinematics.corner_velocities(vx, vy, r, self.model.x_w, self.model.y_w)
        if delta is None:
            delta = np.where(np.hypot(vcx, vcy) > 1e-6, np.arctan2(vcy, vcx), 0.0)
        v[K.DELTA] = delta
        vwx, _ = kinematics.wheel_plane_velocities(vcx, vcy, v[K.DELTA])
        v[K.OMEGA] = vwx / self.model.wheel_radius
        self.state = PlantState(v)
        self._out[:] = 0.0
        self._out[K.OUT_FZ] = self.model.fz_static

    @property
    def outputs(self) -> PlantOutputs:
        o = self._out
        return PlantOutputs(o[K.OUT_FX].copy(), o[K.OUT_FY].copy(), o[K.OUT_FZ].copy(),
                            o[K.OUT_ACCEL].copy(), o[K.OUT_DRIVE_SAT] > 0.5, o[K.OUT_STEER_SAT] > 0.5)

    def step(self, drive_motor_torque, steer_motor_torque) -> PlantOutputs:
        """Advance one control step with zero-order-hold motor torque commands [N m]."""
        u_d = np.asarray(drive_motor_torque, float)
        u_s = np.asarray(steer_motor_torque, float)
        for name, u in (("drive_torque", u_d), ("steer_torque", u_s)):
            if u.shape != (4,):
                raise PlantInputError(f"{name} must have 4 elements, got shape {u.shape}")
            if not np.all(np.isfinite(u)):
                raise PlantInputError(f"{name} is not finite: {u.tolist()}")
        K.advance(self.state.vector, u_d, u_s, self.settings.substeps, self._p, self.model.tyre.coeffs,
                  self.mu, self._out)
        return self.outputs


def controlled_stop_motor_torque(params: VehicleParams, deceleration: float) -> float:
    """The drive motor torque [N m] of a controlled stop: it decelerates a quarter of the mass and
    the wheel's own inertia at ``deceleration`` [m/s^2], within the motor limit."""
    radius = params.wheel.effective_radius
    wheel_torque = params.chassis.mass / 4.0 * deceleration * radius + params.wheel.inertia * deceleration / radius
    return min(wheel_torque / params.drive.gear_ratio, params.drive.motor_torque_limit)


STOP_TAPER_OMEGA = 0.5        # [rad/s] the stop torque tapers to zero over the last of the wheel speed
STOP_STEER_DAMPING = 2.0      # [N m s/rad] motor torque per steer rate while the steer is held
STOP_STEER_TORQUE = 5.0       # [N m] motor torque bound of that hold


def controlled_stop_torques(omega, delta_rate, stop_motor_torque: float):
    """Motor torques of a controlled stop (what the simulator does without a valid command, and what
    an emulated CiA 402 drive does in quick stop): each wheel braked towards rest at the stop
    torque, tapered to zero over the last STOP_TAPER_OMEGA, the steer angles held by damping."""
    drive = np.clip(-(stop_motor_torque / STOP_TAPER_OMEGA) * np.asarray(omega, float),
                    -stop_motor_torque, stop_motor_torque)
    steer = np.clip(-STOP_STEER_DAMPING * np.asarray(delta_rate, float), -STOP_STEER_TORQUE, STOP_STEER_TORQUE)
    return drive, steer
