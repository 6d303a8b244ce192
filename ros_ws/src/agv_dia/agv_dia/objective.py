"""The DIA objective h(z) = r(z)^T r(z) and its analytic Jacobian (report ch. 5; docs/model.md, section 6).

Decision vector z = [kappa_1L, kappa_1R, kappa_2L, kappa_2R, delta_1L, delta_1R, delta_2L, delta_2R].
The weighted residual r (weights folded in as square roots) stacks, in this order:

=========  ====  ==================================================================  ===========
block      rows  residual                                                            weight
=========  ====  ==================================================================  ===========
model      3     e1, e2 = (sum F in p1, p2)/m - U1, U2;  e3 = Mz/Iz - U3              q1, q2, q3
g_kappa    3     s k_1R - s k_1L, s k_2L - s k_1L, s k_2R - s k_1L (s = +-1: rolling   q4
                 direction, so backward-rolling wheels share the utilisation)
g_alpha    3     the same with alpha                                                  q5
effort_k   4     kappa                                                               q6
effort_a   4     alpha (+ w (delta - delta_ideal) below the low-speed threshold)     q7
rate_k     4     (kappa - kappa_prev)/Ts                                             q8
rate_d     4     (delta - delta_prev)/Ts, or (alpha - alpha_prev)/Ts                  q9
=========  ====  ==================================================================  ===========

Forces come from the shared combined-slip model (agv_vehicle.VehicleModel.allocation_forces): the
DIA never has a tyre model of its own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agv_vehicle import VehicleModel, wheel_friction
from agv_vehicle.bound_kernel import BoundKernel

from . import _kernels

from ._kernels import N_R, N_Z, Z_DELTA, Z_KAPPA

KAPPA = slice(Z_KAPPA, Z_KAPPA + 4)
DELTA = slice(Z_DELTA, Z_DELTA + 4)


@dataclass(frozen=True)
class ObjectiveWeights:
    """Weights q1..q9 of the DIA objective (docs/model.md, section 6)."""

    q1: float = 1.0
    q2: float = 1.0
    q3: float = 2.0
    q4: float = 1000.0
    q5: float = 100.0
    q6: float = 0.1
    q7: float = 0.1
    q8: float = 0.01
    q9: float = 0.005
    rate_on_alpha: bool = True   # penalise the change of alpha (kinematic steering is free)

    def __post_init__(self) -> None:
        for name in ("q1", "q2", "q3", "q4", "q5", "q6", "q7", "q8", "q9"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"DIA weight {name} = {v} must be finite and >= 0")
        if min(self.q1, self.q2, self.q3) <= 0.0:
            raise ValueError("DIA weights q1, q2, q3 (model errors) must be > 0")


@dataclass
class SampleContext:
    """Everything of one sample that the objective needs besides z (all from references)."""

    vcx: np.ndarray          # (4,) reference corner velocities in the body frame [m/s]
    vcy: np.ndarray
    fz: np.ndarray           # (4,) estimated vertical loads [N]
    command: np.ndarray      # (3,) U = [a_p1, a_p2, psi_ddot] [m/s^2, m/s^2, rad/s^2]
    path_minus_yaw: float    # theta - psi [rad]: rotates body-frame forces into the path frame
    z_prev: np.ndarray       # (8,) previous solution
    alpha_prev: np.ndarray   # (4,) lateral slips of the previous solution
    delta_ideal: np.ndarray  # (4,) ideal steer angles (look-ahead at low speed) [rad]
    align_weight: np.ndarray  # (4,) in [0, 1]: 1 at standstill, 0 above the low-speed threshold
    direction: np.ndarray    # (4,) +1 wheel rolls forward, -1 backwards (steer branch)
    mu_scale: object = 1.0   # friction scale of the controller's tyre model: one, or one per wheel

    def __post_init__(self) -> None:
        self.mu = wheel_friction(self.mu_scale)


@dataclass
class Evaluation:
    """Residual, objective and (optionally) Jacobian at one z."""

    z: np.ndarray
    r: np.ndarray
    h: float
    jac: np.ndarray | None
    model_error: np.ndarray   # (3,) achieved - commanded [m/s^2, m/s^2, rad/s^2]
    alpha: np.ndarray         # (4,) lateral slips alpha(delta)
    dalpha: np.ndarray        # (4,) d alpha / d delta
    vwx: np.ndarray           # (4,) reference corner velocity along each wheel heading [m/s]


class DiaObjective:
    """Builds r(z), h(z) and J(z) = dr/dz for a sample (compiled kernel ``_kernels.evaluate``)."""

    def __init__(self, model: VehicleModel, weights: ObjectiveWeights, sample_time: float):
        self.model = model
        self.weights = weights
        self.ts = sample_time
        w = weights
        sq = np.sqrt
        self.sqrt_w = np.concatenate([
            [sq(w.q1), sq(w.q2), sq(w.q3)], np.full(3, sq(w.q4)), np.full(3, sq(w.q5)),
            np.full(4, sq(w.q6)), np.full(4, sq(w.q7)), np.full(4, sq(w.q8) / sample_time),
            np.full(4, sq(w.q9) / sample_time)])
        self.inv_mass = 1.0 / model.mass
        self.inv_iz = 1.0 / model.yaw_inertia
        self.kernel_model = _kernels.DiaModel(model.allocation_model, self.inv_mass, self.inv_iz, self.sqrt_w,
                                              bool(weights.rate_on_alpha))
        self.evaluations = 0
        self.scratch = _kernels.dia_scratch()
        self._evaluate = BoundKernel(_kernels.evaluate)

    @staticmethod
    def kernel_sample(ctx: SampleContext) -> _kernels.DiaSample:
        """The sample's inputs as the kernels take them."""
        c, s = math.cos(ctx.path_minus_yaw), math.sin(ctx.path_minus_yaw)
        return _kernels.DiaSample(ctx.vcx, ctx.vcy, ctx.fz, ctx.mu, ctx.command, c, s, ctx.z_prev, ctx.alpha_prev,
                                  ctx.delta_ideal, ctx.align_weight, ctx.direction)

    def evaluate(self, z: np.ndarray, ctx: SampleContext, jacobian: bool = True, sample=None) -> Evaluation:
        """r, h and (with ``jacobian``) J at ``z``; ``sample`` is ctx's :meth:`kernel_sample` when the
        caller has it already."""
        self.evaluations += 1
        p = _kernels.dia_point()
        p.z[:] = z                         # its own copy: the solver's kernel updates it in place
        h = self._evaluate(p, self.kernel_sample(ctx) if sample is None else sample, self.kernel_model,
                           jacobian, self.scratch)
        z = p.z
        if not math.isfinite(h):
            # Name the offending input (ValueError), as the shared model does.
            self.model.allocation_forces(z[KAPPA], z[DELTA], ctx.vcx, ctx.vcy, ctx.fz, ctx.mu)
            raise ValueError(f"DIA objective is not finite at z = {z.tolist()}")
        return Evaluation(z, p.r, h, p.jac if jacobian else None, p.model_error, p.alpha, p.dalpha, p.vwx)
