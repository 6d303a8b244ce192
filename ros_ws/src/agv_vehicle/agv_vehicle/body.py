"""Two-track body model: tyre forces in the body frame, total force and yaw moment, the allocation
Jacobian d(Fx, Fy, Mz)/d(kappa, delta) used by the DIA, the planar equations of motion and the
vertical-load (load transfer) model (docs/model.md, sections 3 and 5).

:class:`VehicleModel` is the one object DIA, simulator, servos and estimator build from the parameter
file; everything is vectorised over the wheel axis (last axis, order [1L, 1R, 2L, 2R]).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from . import _kernels, kinematics
from .params import VehicleParams
from .tyre import TyreModel, TyreModelError


def require_finite(name: str, value) -> None:
    """Raise ValueError naming ``name`` when ``value`` holds NaN or inf."""
    if not np.all(np.isfinite(value)):
        raise TyreModelError(f"'{name}' is not finite: {value}")


def require_all_finite(named: dict) -> None:
    """Check several arrays at once (one sum: NaN and inf propagate through it); on failure name the
    first offending quantity."""
    total = 0.0
    for value in named.values():
        total += np.sum(value)
    if not np.isfinite(total):
        for name, value in named.items():
            require_finite(name, value)


@dataclass(frozen=True)
class AllocationForces:
    """Generalised body forces of a candidate allocation z = (kappa, delta) and their Jacobian."""

    force: np.ndarray          # (3,) [sum Fx_B [N], sum Fy_B [N], Mz [N m]]
    jacobian: np.ndarray       # (3, 8) d force / d [kappa_1L..2R, delta_1L..2R]
    alpha: np.ndarray          # (4,) lateral slips alpha(delta) [-]
    dalpha_ddelta: np.ndarray  # (4,) d alpha / d delta [1/rad]
    fx: np.ndarray             # (4,) wheel-plane forces [N]
    fy: np.ndarray             # (4,)
    vwx: np.ndarray            # (4,) wheel-plane longitudinal velocity [m/s]


class VehicleModel:
    """Physics of the ATS/AGV built from one :class:`VehicleParams`."""

    def __init__(self, params: VehicleParams):
        self.params = params
        self.tyre = TyreModel(params.tyre)
        self.x_w, self.y_w = kinematics.wheel_positions(params)
        c = params.chassis
        self.mass = c.mass
        self.yaw_inertia = c.yaw_inertia
        self.gravity = c.gravity
        self.v_floor = params.kinematics.slip_speed_floor
        self.wheel_radius = params.wheel.effective_radius
        self._ones4 = np.ones(4)
        self.allocation_model = _kernels.AllocationModel(self.x_w, self.y_w, float(self.v_floor),
                                                         self.tyre.coeffs)
        wheelbase = c.cog_to_front_axle + c.cog_to_rear_axle
        # Static loads: axle loads by the lever rule, split evenly left/right.
        front = c.mass * c.gravity * c.cog_to_rear_axle / wheelbase / 2.0
        rear = c.mass * c.gravity * c.cog_to_front_axle / wheelbase / 2.0
        self.fz_static = np.array([front, front, rear, rear])
        # Load transfer per unit acceleration [N / (m/s^2)]: front loses under +ax, left loses under
        # +ay (the outer side of a left turn is the right side).
        self.dfz_dax = -c.mass * c.cog_height / (2.0 * wheelbase) * np.array([1.0, 1.0, -1.0, -1.0])
        track = c.half_track_front + c.half_track_rear
        self.dfz_day = -c.mass * c.cog_height / (2.0 * track) * np.array([1.0, -1.0, 1.0, -1.0])

    # --- vertical loads --------------------------------------------------------------------------
    def quasi_static_loads(self, ax, ay, accel_limit: float | None = None):
        """Vertical loads [N] for steady CoG accelerations (ax, ay) in body axes [m/s^2].

        ``accel_limit`` clips each acceleration to +-limit first (the DIA clips to mu g so requests
        beyond adhesion do not unload wheels to nothing); loads are floored at 0 (a lifted wheel).
        Broadcasts over leading dimensions of ax, ay.
        """
        if isinstance(ax, float) and isinstance(ay, float):   # one sample (the DIA's): plain floats
            if accel_limit is not None:
                ax = min(max(ax, -accel_limit), accel_limit)
                ay = min(max(ay, -accel_limit), accel_limit)
        else:
            ax = np.asarray(ax, float)[..., None]
            ay = np.asarray(ay, float)[..., None]
            if accel_limit is not None:
                ax = np.clip(ax, -accel_limit, accel_limit)
                ay = np.clip(ay, -accel_limit, accel_limit)
        return np.maximum(self.fz_static + self.dfz_dax * ax + self.dfz_day * ay, 0.0)

    # --- forces ----------------------------------------------------------------------------------
    @staticmethod
    def body_forces(fx, fy, delta):
        """Wheel-plane forces rotated by +delta into the body frame (Fx_B, Fy_B) [N]."""
        c, s = np.cos(delta), np.sin(delta)
        return c * fx - s * fy, s * fx + c * fy

    def generalized_forces(self, fxb, fyb):
        """(sum Fx_B [N], sum Fy_B [N], Mz [N m]) about the CoG; broadcasts over leading axes."""
        return (np.sum(fxb, axis=-1), np.sum(fyb, axis=-1),
                np.sum(self.x_w * fyb - self.y_w * fxb, axis=-1))

    def allocation_forces(self, kappa, delta, vcx, vcy, fz, mu_scale=1.0) -> AllocationForces:
        """Generalised force of the allocation (kappa, delta) for reference corner velocities
        (vcx, vcy) [m/s] and loads fz [N], with its analytic Jacobian with respect to (kappa, delta).

        The lateral slip follows from the steer angle: alpha = -v_wy / max(|v_wx|, v_min). Four
        wheels, arrays of shape (4,). A non-finite input raises ValueError naming it (checked inside the
        compiled kernel, named here).
        """
        mu = np.broadcast_to(np.asarray(mu_scale, float), (4,))
        out = _kernels.allocation_out()
        finite = _kernels.allocation(np.asarray(kappa, float), np.asarray(delta, float),
                                     np.asarray(vcx, float), np.asarray(vcy, float),
                                     np.asarray(fz, float), np.ascontiguousarray(mu), self._ones4,
                                     self.allocation_model, out)
        if not finite:  # name the offending quantity (the kernel checked them all at once)
            require_all_finite({"kappa": kappa, "delta": delta, "corner velocity x": vcx,
                                "corner velocity y": vcy, "fz": fz, "mu_scale": mu})
        return AllocationForces(out.force, out.jac, out.alpha, out.dalpha, out.fx, out.fy, out.vwx)

    # --- equations of motion ---------------------------------------------------------------------
    def body_accelerations(self, vx, vy, r, fx_total, fy_total, mz):
        """Two-track planar dynamics: (vx_dot, vy_dot, r_dot) from m(vx_dot - r vy) = sum Fx_B,
        m(vy_dot + r vx) = sum Fy_B, Iz r_dot = Mz."""
        return (fx_total / self.mass + r * vy, fy_total / self.mass - r * vx, mz / self.yaw_inertia)

    @staticmethod
    def world_velocity(psi, vx, vy):
        """Body velocity rotated into the world frame (x_dot, y_dot) by R(psi)."""
        c, s = np.cos(psi), np.sin(psi)
        return c * vx - s * vy, s * vx + c * vy


class LoadTransferFilter:
    """Second-order low-pass filters on ax (pitch) and ay (roll) feeding the vertical loads.

    x_f'' + 2 zeta w x_f' + w^2 x_f = w^2 u per axis, discretised exactly (zero-order hold on u) for
    the step ``dt``; the state is [ax_f, ax_f', ay_f, ay_f'].
    """

    def __init__(self, model: VehicleModel, dt: float):
        lt = model.params.load_transfer
        self.model = model
        self.dt = dt
        blocks = []
        for f, z in ((lt.pitch_frequency, lt.pitch_damping), (lt.roll_frequency, lt.roll_damping)):
            w = 2.0 * np.pi * f
            a = np.array([[0.0, 1.0, 0.0], [-w * w, -2.0 * z * w, w * w], [0.0, 0.0, 0.0]])
            e = expm(a * dt)
            blocks.append((e[:2, :2], e[:2, 2]))
        (self.ax_a, self.ax_b), (self.ay_a, self.ay_b) = blocks
        # The same two blocks as floats, (a00, a01, a10, a11, b0, b1): the step is a few products.
        self._blocks = tuple(tuple(a.ravel().tolist() + b.tolist()) for a, b in blocks)
        self.state = np.zeros(4)

    # State layout: the pitch block [ax_f, ax_f'], then the roll block [ay_f, ay_f'].
    AX_F, AY_F = 0, 2

    def reset(self, ax: float = 0.0, ay: float = 0.0) -> None:
        self.state = np.zeros(4)
        self.state[self.AX_F], self.state[self.AY_F] = ax, ay

    def step(self, ax: float, ay: float) -> np.ndarray:
        """Advance by dt with inputs (ax, ay) [m/s^2]; returns the filtered loads [N]."""
        x0, x1, y0, y1 = self.state.tolist()
        (a00, a01, a10, a11, b0, b1), (c00, c01, c10, c11, d0, d1) = self._blocks
        self.state = np.array([a00 * x0 + a01 * x1 + b0 * ax, a10 * x0 + a11 * x1 + b1 * ax,
                               c00 * y0 + c01 * y1 + d0 * ay, c10 * y0 + c11 * y1 + d1 * ay])
        return self.loads()

    def loads(self) -> np.ndarray:
        return self.model.quasi_static_loads(self.state[self.AX_F], self.state[self.AY_F])
