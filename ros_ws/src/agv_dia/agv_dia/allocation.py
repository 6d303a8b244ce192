"""The Dynamic Inverse Algorithm per sample: reference kinematics -> objective -> solver -> wheel
references (report section 5.3, separation principle).

From the reference (pose, velocity, acceleration) it forms the reference corner velocities, the
ideal steer angles (branch nearest the previous steer angle; look-ahead below the low-speed
threshold) and the load estimate; the solver returns z = (kappa, delta); the outputs are
delta_ref = z_delta and omega_ref = (v_wx + kappa * max(|v_wx|, v_min)) / Re with v_wx the reference
corner velocity along the wheel heading. Without slip compensation delta_ref = delta_ideal and
kappa_ref = 0; with lateral compensation off only delta_ref = delta_ideal.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from agv_vehicle import FRICTION_SCALE_BOUNDS, VehicleModel, wheel_friction
from agv_vehicle.bound_kernel import BoundKernel

from . import _kernels
from .objective import DELTA, KAPPA, DiaObjective, ObjectiveWeights, SampleContext
from .solver import DiaSolver, SolveResult, SolverSettings


SLIP_GUARD = 1.5    # the wheel speeds never imply more than this many peak slips on the ground [-]
FLIP_LEAD = 0.1     # a wheel's flip is planned this long before its ideal angle reaches the limit [s]


@dataclass(frozen=True)
class AllocationSettings:
    slip_compensation: bool = True
    lateral_compensation: bool = True
    load_estimate: str = "reference"   # "reference" (from the commanded accelerations) | "static"
    low_speed: float = 0.5             # below it delta_ideal looks ahead [m/s]
    lookahead: float = 0.1             # [s]
    mu_scale: float = 1.0              # controller's friction scale (1 = nominal tyre); the base the
    #                                    friction estimate scales (DynamicInverse.use_friction)

    def __post_init__(self) -> None:
        if self.load_estimate not in ("reference", "static"):
            raise ValueError(f"load_estimate must be 'reference' or 'static', got {self.load_estimate!r}")
        if not (math.isfinite(self.mu_scale) and 0.05 <= self.mu_scale <= 3.0):
            raise ValueError(f"mu_scale = {self.mu_scale} must be within [0.05, 3]")


@dataclass(frozen=True)
class ReferenceKinematics:
    """What a sample's allocation needs from its reference alone (:meth:`DynamicInverse.prepare`)."""
    psi: float                  # reference heading [rad]
    vcx: np.ndarray             # reference corner velocities, body frame [m/s]
    vcy: np.ndarray
    delta_ideal: np.ndarray     # zero-lateral-slip steer angles [rad]
    direction: np.ndarray       # +1 rolling forwards, -1 backwards
    align: np.ndarray           # low-speed weight of the steer-alignment term [0, 1]
    elapsed_us: float           # time prepare() took (counted in the sample's solve time)
    flip: np.ndarray            # the branch change of each wheel this sample: 0 or +-pi [rad]


@dataclass(frozen=True)
class WheelReferenceOutput:
    omega: np.ndarray
    delta: np.ndarray
    kappa: np.ndarray
    alpha: np.ndarray
    delta_ideal: np.ndarray
    omega_dot: np.ndarray
    fz: np.ndarray
    slip_compensation: bool
    result: SolveResult
    model_error: np.ndarray
    solve_time_us: float


class DynamicInverse:
    """Stateful per-sample allocator (warm start, previous steer branch, omega_ref history)."""

    def __init__(self, model: VehicleModel, weights: ObjectiveWeights, solver: SolverSettings,
                 settings: AllocationSettings, sample_time: float):
        self.model = model
        self.settings = settings
        self.ts = sample_time
        self.objective = DiaObjective(model, weights, sample_time)
        self.solver = DiaSolver(self.objective, solver)
        self.accel_limit = model.params.tyre.longitudinal.mu_peak * model.gravity
        self.travel_limit = model.params.steer.travel_limit
        # The steer flip (plan_flip): the transit runs at this share of the steer rate bound; a
        # flip is planned when the ideal angle would reach the travel less the slip correction's
        # room (alpha_max, and a degree) within FLIP_LEAD; the kernel's own flip, at the travel
        # less that room, is the last resort. The transit itself turns towards the centre, so it
        # needs no room beyond that.
        self.transit_rate = 0.9 * solver.steer_rate
        self.slip_room = solver.aim_room
        self.flips = 0                       # flips planned so far
        self.slip_guard = SLIP_GUARD * model.params.tyre.longitudinal.slip_peak
        self.slip_guarded = 0                # wheel speeds held to the slip guard (see solve)
        self.friction = np.full(4, settings.mu_scale)   # the friction scale of each wheel in use
        self.friction_mean = float(np.mean(self.friction))
        self.clipped = 0                     # outputs clipped to the travel (the last guard; at rest the
        #                                      solver may steer a wheel to aim its force and meets it)
        # The compiled steps' constant inputs.
        self._steer_rules = _kernels.SteerRules(float(settings.low_speed), float(settings.lookahead),
                                                float(self.travel_limit - self.slip_room))
        self._flip_rules = _kernels.FlipRules(float(sample_time), float(self.transit_rate),
                                              float(self.travel_limit - self.slip_room), FLIP_LEAD)
        self._wheel_rules = _kernels.WheelRules(model.x_w, model.y_w, float(model.wheel_radius),
                                                float(model.v_floor), float(self.slip_guard),
                                                float(self.travel_limit))
        self._no_ground = np.zeros(3)
        # the per-sample kernels, bound to their argument types (agv_vehicle.bound_kernel)
        self._reference_kinematics = BoundKernel(_kernels.reference_kinematics)
        self._plan_flip = BoundKernel(_kernels.plan_flip)
        self._wheel_references = BoundKernel(_kernels.wheel_references)
        self._warm_up()
        self.reset()

    def _warm_up(self) -> None:
        """Compile (or load from the numba cache) this class's kernels now, not on the first control
        sample (the solver does the same for its own)."""
        four = np.zeros(4)
        self._reference_kinematics(_kernels.ReferenceMotion(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), self.model.x_w,
                                   self.model.y_w, self._steer_rules, four, np.zeros(4, bool),
                                   _kernels.ReferenceOut(*(np.empty(4) for _ in range(5))))
        self._plan_flip(four.copy(), np.ones(4), four, np.zeros(4, bool), np.zeros(4, bool), self._flip_rules,
                        np.empty(4))
        self._wheel_references(four, four, four.copy(), four, four.copy(), self._wheel_rules, True,
                               self._no_ground, np.empty(4))

    def tuned(self, weights: ObjectiveWeights, solver: SolverSettings) -> tuple:
        """A new objective with ``weights`` and its solver with ``solver`` (for :meth:`use`;
        nothing changes yet). ValueError when a setting is out of its range."""
        objective = DiaObjective(self.model, weights, self.ts)
        return objective, DiaSolver(objective, solver)

    def use(self, tuned: tuple) -> None:
        """Solve with the objective and solver of :meth:`tuned` from the next sample on (the warm
        start, the steer branches and the rolling directions carry over)."""
        self.objective, self.solver = tuned

    def use_friction(self, wheel_scales) -> None:
        """The controller's friction scale of each wheel [1L, 1R, 2L, 2R] (or one for all) from the
        next sample on: the tyre model per wheel, their mean in the load clip."""
        lo, hi = FRICTION_SCALE_BOUNDS
        self.friction = np.clip(wheel_friction(wheel_scales), lo, hi)
        self.friction_mean = float(np.mean(self.friction))

    def reset(self) -> None:
        self.z_prev: np.ndarray | None = None
        self.delta_ideal_prev: np.ndarray | None = None
        self.backwards = np.zeros(4, bool)
        self.alpha_prev = np.zeros(4)
        self.omega_prev: np.ndarray | None = None
        self.transit = np.zeros(4, bool)     # wheels turning to their new branch
        self.steer_out: np.ndarray | None = None   # the steer references last output
        self.loads = self.model.fz_static.copy()    # the vertical loads of the last sample [N]

    def allocate(self, ref_pose, ref_velocity, ref_acceleration, command, theta: float,
                 ground_velocity=None) -> WheelReferenceOutput:
        """Wheel references for world-frame reference (pose, velocity, acceleration), the
        operational-space command U (3,), the path angle theta [rad] and the estimated body
        velocity (vx, vy, r) for the slip guard (None: no guard, open loop)."""
        return self.solve(self.prepare(ref_pose, ref_velocity, ref_acceleration), command, theta,
                          ground_velocity)

    def prepare(self, ref_pose, ref_velocity, ref_acceleration) -> ReferenceKinematics:
        """The part of a sample that needs the reference alone (a node runs it when the reference
        arrives, before the state estimate of that sample). References must be prepared in
        stamp order; :meth:`solve` of a sample may come after later samples were prepared."""
        t0 = time.perf_counter()
        m = self.model
        # Branch continuity on the ideal angle itself (not on the solution, which may wander near
        # standstill); the travel limit forces the other branch (the wheel then rolls backwards).
        previous = self.delta_ideal_prev if self.delta_ideal_prev is not None else np.zeros(4)
        vcx, vcy, delta_ideal, direction, align = (np.empty(4) for _ in range(5))
        self._reference_kinematics(
            _kernels.ReferenceMotion(float(ref_pose[2]), float(ref_velocity[0]), float(ref_velocity[1]),
                                     float(ref_velocity[2]), float(ref_acceleration[0]),
                                     float(ref_acceleration[1]), float(ref_acceleration[2])),
            m.x_w, m.y_w, self._steer_rules, previous, self.backwards,
            _kernels.ReferenceOut(vcx, vcy, delta_ideal, direction, align))
        flip = self.plan_flip(delta_ideal, direction, previous, first=self.delta_ideal_prev is None)
        self.delta_ideal_prev = delta_ideal
        return ReferenceKinematics(psi=float(ref_pose[2]), vcx=vcx, vcy=vcy, delta_ideal=delta_ideal,
                                   direction=direction, align=align,
                                   elapsed_us=(time.perf_counter() - t0) * 1e6, flip=flip)

    def plan_flip(self, delta_ideal, direction, previous, first: bool) -> np.ndarray:
        """The 180 deg steer flip (steer by pi, rolling direction reversed), decided for the four
        wheels together: a wheel whose ideal angle moves outwards and would reach the travel less
        the slip correction's room within FLIP_LEAD is flipped now, the one nearest its limit
        first, and only while no other wheel is turning (the others carry the load meanwhile;
        the kernel still flips a wheel that reaches that limit while another turns): the compiled
        ``_kernels.plan_flip``. ``delta_ideal`` and ``direction`` are changed in place; returns
        each wheel's branch change (0 or +-pi; the kernel's last-resort flips included)."""
        flip = np.zeros(4)
        if not first:
            self._plan_flip(delta_ideal, direction, previous, self.backwards, self.transit, self._flip_rules,
                            flip)
        return flip

    def turn(self, delta_ref, kappa_ref) -> tuple:
        """The transiting wheels: their steer reference moves from the last output towards the
        new branch at the transit rate, free rolling (kappa 0) until it arrives."""
        delta_ref, kappa_ref = delta_ref.copy(), kappa_ref.copy()
        step = self.transit_rate * self.ts
        last = self.steer_out if self.steer_out is not None else delta_ref
        for i in np.flatnonzero(self.transit):
            gap = delta_ref[i] - last[i]
            if abs(gap) <= step:
                self.transit[i] = False          # arrived: the solver's angle from now on
                continue
            delta_ref[i] = last[i] + math.copysign(step, gap)
            kappa_ref[i] = 0.0
        return delta_ref, kappa_ref

    def solve(self, kin: ReferenceKinematics, command, theta: float, ground_velocity=None,
              elapsed: float | None = None) -> WheelReferenceOutput:
        """The rest of the sample: loads from the command U, the solve, the wheel references.

        The wheel speeds come from the reference's corner velocities; a vehicle that lags its
        reference would have its wheels spun (or locked) by the difference. So with
        ``ground_velocity`` (the estimated body velocity vx, vy, r) the slip each wheel speed
        implies on that ground speed along the wheel heading is kept within +-SLIP_GUARD peak
        slips (counted in ``slip_guarded``); inside that the reference's speeds are untouched. No
        steer reference beyond the travel leaves the DIA (the flip planning keeps them inside;
        the clip is the last guard, counted in ``clipped``). ``elapsed`` is the time since the previous sample solved
        [s] (None: one sample time); a realtime node that dropped stale samples passes the gap, so
        that the wheel accelerations are not the whole gap's change in one sample."""
        t0 = time.perf_counter()
        m = self.model
        st = self.settings
        psi, vcx, vcy, delta_ideal, direction = kin.psi, kin.vcx, kin.vcy, kin.delta_ideal, kin.direction
        # Loads from the commanded accelerations in body axes, clipped to mu g.
        if st.load_estimate == "reference":
            cb, sb = math.cos(theta - psi), math.sin(theta - psi)
            a_bx, a_by = cb * command[0] - sb * command[1], sb * command[0] + cb * command[1]
            fz = m.quasi_static_loads(a_bx, a_by, accel_limit=self.accel_limit * self.friction_mean)
        else:
            fz = m.fz_static.copy()
        self.loads = fz
        flipped = kin.flip != 0.0
        if flipped.any():
            self.flips += int(flipped.sum())
            self.transit |= flipped
            if self.z_prev is not None:          # the warm start on the new branch, the wheel unloaded
                self.z_prev[DELTA][flipped] += kin.flip[flipped]
                self.z_prev[KAPPA][flipped] = 0.0
        first = self.z_prev is None
        if first:
            z0 = np.concatenate([np.zeros(4), delta_ideal])
            z_prev = z0.copy()
        else:
            z0 = self.z_prev.copy()
            z_prev = self.z_prev
        # A wheel turning to its new branch carries no load in the allocation: the others do.
        transiting = bool(self.transit.any())
        fz_alloc = np.where(self.transit, 0.0, fz) if transiting else fz
        ctx = SampleContext(vcx, vcy, fz_alloc, np.asarray(command, float), theta - psi, z_prev,
                            self.alpha_prev, delta_ideal, kin.align, direction, self.friction)
        result = self.solver.solve(z0, ctx)
        ev = result.evaluation
        z = result.z
        kappa_ref, delta_ref, alpha_ref = z[KAPPA].copy(), z[DELTA].copy(), ev.alpha.copy()
        if not st.slip_compensation:
            kappa_ref[:] = 0.0
            delta_ref = delta_ideal.copy()
            alpha_ref[:] = 0.0
        elif not st.lateral_compensation:
            delta_ref = delta_ideal.copy()
            alpha_ref[:] = 0.0
        if transiting:
            delta_ref, kappa_ref = self.turn(delta_ref, kappa_ref)
            z[KAPPA][self.transit] = 0.0
        # The warm start stays inside the travel too (at rest the solver may steer a wheel to aim
        # its longitudinal force, and would otherwise walk past the travel sample by sample).
        guard = ground_velocity is not None and st.slip_compensation
        omega = np.empty(4)
        clipped, guarded = self._wheel_references(
            vcx, vcy, delta_ref, kappa_ref, z[DELTA], self._wheel_rules, guard,
            np.asarray(ground_velocity, float) if guard else self._no_ground, omega)
        self.clipped += clipped
        self.slip_guarded += guarded
        self.steer_out = delta_ref.copy()
        step = self.ts if elapsed is None else max(float(elapsed), self.ts)
        omega_dot = np.zeros(4) if self.omega_prev is None else (omega - self.omega_prev) / step
        self.z_prev = z.copy()
        self.alpha_prev = ev.alpha.copy()
        self.omega_prev = omega
        elapsed = kin.elapsed_us + (time.perf_counter() - t0) * 1e6
        return WheelReferenceOutput(omega, delta_ref, kappa_ref, alpha_ref, delta_ideal, omega_dot, fz,
                                    st.slip_compensation, result, ev.model_error.copy(), elapsed)
