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


PATCH_FORMAT = "X0,X1,Y0,Y1=MU or X0,X1,Y0,Y1=MU@T0,T1 (world frame [m], friction scale in (0, 3], sim time [s])"


@dataclass(frozen=True)
class FloorPatch:
    """A rectangle of the floor (world frame) with a friction scale of its own, optionally only
    from t0 to t1 (simulated time): a wet patch, a dusty lane. A wheel whose contact point is on it
    has its friction; elsewhere a wheel has the plant's own (``mu_scale``)."""

    x0: float
    x1: float
    y0: float
    y1: float
    mu: float
    t0: float = 0.0
    t1: float = math.inf

    def __post_init__(self) -> None:
        if not (self.x0 < self.x1 and self.y0 < self.y1 and self.t0 < self.t1):
            raise ValueError(f"floor patch {self}: needs x0 < x1, y0 < y1 and t0 < t1")
        if not (math.isfinite(self.mu) and 0.0 < self.mu <= 3.0):
            raise ValueError(f"floor patch friction {self.mu} must be in (0, 3]")

    @classmethod
    def parse(cls, text: str) -> "FloorPatch":
        """From ``X0,X1,Y0,Y1=MU[@T0,T1]``; ValueError naming the format."""
        try:
            box, _, rest = text.partition("=")
            mu, _, window = rest.partition("@")
            x0, x1, y0, y1 = (float(v) for v in box.split(","))
            t0, t1 = (float(v) for v in window.split(",")) if window else (0.0, math.inf)
            return cls(x0, x1, y0, y1, float(mu), t0, t1)
        except ValueError as exc:
            raise ValueError(f"floor patch '{text}': {exc} (format: {PATCH_FORMAT})") from None

    def covers(self, x, y, t: float):
        """Which of the points (x, y) are on the patch at time t."""
        return (self.x0 <= x) & (x <= self.x1) & (self.y0 <= y) & (y <= self.y1) & (self.t0 <= t < self.t1)


def floor_patches_from(texts) -> tuple:
    """FloorPatch objects of parameter strings (empty strings skipped)."""
    return tuple(FloorPatch.parse(t) for t in texts if t)


@dataclass(frozen=True)
class PlantSettings:
    integration_step: float = 1.0 / 6400.0   # the longest substep [s] (16 a sample at 400 Hz): halving
    #                                          it moves a 5 s run < 1 mm
    mu_scale: tuple = (1.0, 1.0, 1.0, 1.0)   # plant friction per wheel relative to the tyre model
    rolling_speed_eps: float = 0.5           # [rad/s] smoothing of the rolling-resistance sign
    self_aligning: bool = False              # add the pneumatic-trail aligning moment
    floor_patches: tuple = ()                # FloorPatch, a later one over an earlier one
    wheels_off_ground: bool = False          # the vehicle on stands (a first power-up): no wheel load, so
    #                                          no tyre force, no rolling resistance, and the body stays put

    def __post_init__(self) -> None:
        if not (math.isfinite(self.integration_step) and 1e-6 <= self.integration_step <= 0.01):
            raise ValueError(f"integration_step {self.integration_step} s must be within [1e-6, 0.01] s")
        if len(self.mu_scale) != 4 or not all(math.isfinite(m) and 0.0 < m <= 3.0 for m in self.mu_scale):
            raise ValueError(f"mu_scale must be four values in (0, 3], got {self.mu_scale}")
        if not all(isinstance(p, FloorPatch) for p in self.floor_patches):
            raise ValueError("floor_patches must be FloorPatch objects")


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
        # Whole substeps per control sample, none longer than the integration step: the same
        # integration at any control rate.
        self.substeps = max(1, math.ceil(self.dt / settings.integration_step - 1e-9))
        self.h = self.dt / self.substeps
        self.base_mu = np.array(settings.mu_scale, float)    # the plant's own friction per wheel
        self.mu = self.base_mu.copy()                         # what each wheel has now (floor patches)
        self.time = 0.0                                       # simulated time of the state [s]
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
        on_ground = 0.0 if settings.wheels_off_ground else 1.0
        pv[K.P_FZ_STATIC:K.P_FZ_STATIC + 4] = on_ground * m.fz_static
        pv[K.P_DFZ_DAX:K.P_DFZ_DAX + 4] = on_ground * m.dfz_dax
        pv[K.P_DFZ_DAY:K.P_DFZ_DAY + 4] = on_ground * m.dfz_day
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
        self._out[K.OUT_FZ] = self._p[K.P_FZ_STATIC:K.P_FZ_STATIC + 4]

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
        if self.settings.floor_patches:
            self.mu[:] = self.floor_friction()
        K.advance(self.state.vector, u_d, u_s, self.substeps, self._p, self.model.tyre.coeffs,
                  self.mu, self._out)
        self.time += self.dt
        return self.outputs

    def snapshot(self) -> tuple:
        """What :meth:`step` changes, to :meth:`restore` (a step taken ahead and then not wanted)."""
        return self.state.vector.copy(), self._out.copy(), self.mu.copy(), self.time

    def restore(self, snapshot: tuple) -> None:
        """Back to a :meth:`snapshot` (in place: views of the state stay valid)."""
        vector, out, mu, self.time = snapshot
        self.state.vector[:], self._out[:], self.mu[:] = vector, out, mu

    def set_friction(self, mu_scale) -> None:
        """The plant's own friction per wheel from now on (a live parameter; patches stay on top)."""
        self.base_mu[:] = mu_scale
        self.mu[:] = self.floor_friction() if self.settings.floor_patches else self.base_mu

    def floor_friction(self) -> np.ndarray:
        """Each wheel's friction where its contact point is now: the patch it is on (the last
        listed one that covers it), else the plant's own."""
        x, y, psi = self.state.pose
        c, s = math.cos(psi), math.sin(psi)
        m = self.model
        px, py = x + c * m.x_w - s * m.y_w, y + s * m.x_w + c * m.y_w
        mu = self.base_mu.copy()
        for patch in self.settings.floor_patches:
            mu[patch.covers(px, py, self.time)] = patch.mu
        return mu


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
