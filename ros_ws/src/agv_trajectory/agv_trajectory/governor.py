"""Reference governor: plays a trajectory along its own path, slower where the floor or the drives
cannot give what its timing asks (no ROS).

The trajectory is played at a rate lambda = d tau / dt <= 1 (tau: the manoeuvre's own time). The
path is unchanged; only the speed along it is scaled. At rate lambda the reference's velocity is
lambda v(tau) and its acceleration lambda^2 a(tau) + lambda_dot v(tau), so the tyres' share of
the envelope (agv_vehicle.envelope, at the friction estimate) scales with lambda^2 and the drives'
power with lambda^3. The rate profile over the rest of the manoeuvre is planned like a speed
profile: each sample's cap keeps the feedforward within ``utilisation`` of the envelope (the rest is
the tracking feedback's), and a backward pass slows down *before* a sample whose cap is low, by at
most ``slow_down_share`` of the tyres' acceleration (lambda_dot v). A forward pass starts from the
current rate. The plan is made again when the friction estimate moves by ``replan_threshold``: on
a floor that turns out slicker than planned, the rate drops from where the vehicle is at up to
``emergency_share`` of the tyres' acceleration.

Once the request is feasible again the rate returns to 1 and the manoeuvre continues, late by
``lag`` = t - tau (reported): the path and the heading are kept, the timing is given up. With
``enabled`` false the player is the plain one (rate 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agv_vehicle.envelope import ForceEnvelope

from .manoeuvres import Trajectory
from .player import ReferenceSample


@dataclass(frozen=True)
class GovernorSettings:
    enabled: bool = True
    utilisation: float = 0.9        # share of the envelope the governed feedforward may take [-]
    slow_down_share: float = 0.25   # the planned slow-down may ask this share of the tyres' a_max [-]
    emergency_share: float = 0.5    # after a drop of the friction estimate, this share [-]
    replan_threshold: float = 0.02  # replan when the friction scale moved by this much [-]
    min_rate: float = 0.2           # the governed rate never drops below this [-]
    min_speed: float = 0.5          # speed floor of lambda_dot v (near rest the rate may change freely) [m/s]

    def __post_init__(self) -> None:
        for name in ("utilisation", "slow_down_share", "emergency_share", "replan_threshold", "min_rate",
                     "min_speed"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"governor setting {name} = {v} must be finite and > 0")
        if self.min_rate > 1.0:
            raise ValueError("governor min_rate must be <= 1")


@dataclass(frozen=True)
class GovernedSample(ReferenceSample):
    rate: float = 1.0     # lambda = d tau / dt [-]
    lag: float = 0.0      # t - tau: how far the reference trails the manoeuvre's timing [s]
    acceleration_preview: np.ndarray | None = None   # the acceleration ``preview`` s ahead [world]


class GovernedPlayer:
    """The trajectory at the governed rate, sample by sample (``sample`` is called with t in
    steps of dt; a t already sampled returns its sample again)."""

    def __init__(self, trajectory: Trajectory, envelope: ForceEnvelope, settings: GovernorSettings,
                 friction_scale: float = 1.0, preview: float = 0.0):
        """``preview`` [s]: each sample also carries the governed acceleration that far ahead, the
        tracking law's feedforward (it makes up for the steer servo's and the tyres' lag)."""
        self.trajectory = trajectory
        self.preview_samples = preview / trajectory.dt
        self.settings = settings
        self.envelope = envelope
        tr = trajectory
        self.dt = tr.dt
        n = len(tr)
        loads = envelope.static_loads
        c, s = np.cos(tr.pose[:, 2]), np.sin(tr.pose[:, 2])
        ax_b = c * tr.acceleration[:, 0] + s * tr.acceleration[:, 1]
        ay_b = -s * tr.acceleration[:, 0] + c * tr.acceleration[:, 1]
        # The tyres' share of the envelope at rate 1 and friction scale 1, per sample.
        self.demand = np.array([envelope.utilisation((ax_b[j], ay_b[j]), tr.acceleration[j, 2], loads, 1.0)
                                for j in range(n)])
        speed = np.hypot(tr.velocity[:, 0], tr.velocity[:, 1])
        tangential = np.abs(np.einsum("ij,ij->i", tr.velocity[:, :2], tr.acceleration[:, :2])) / np.maximum(speed, 1e-9)
        # Drives: the along-path force at rate lambda scales with lambda^2 (torque) and its power
        # with lambda^3: the rate that keeps both within the drives' limits.
        mass = envelope.mass
        with np.errstate(divide="ignore"):
            torque_cap = np.sqrt(envelope.drive_force / np.maximum(mass * tangential, 1e-12))
            power_cap = np.cbrt(envelope.drive_power / np.maximum(mass * tangential * speed, 1e-12))
        self.drive_cap = np.minimum(np.minimum(torque_cap, power_cap), 1.0)
        arm = float(np.max(envelope.arm))
        self.v_eff = np.maximum(np.maximum(speed, np.abs(tr.velocity[:, 2]) * arm), settings.min_speed)
        self.tau = 0.0                  # manoeuvre time as a sample index (float)
        self.rate = 1.0
        self.k: int | None = None       # samples played (t = t_start + k dt)
        self.t_start: float | None = None
        self.last: GovernedSample | None = None
        self.replans = 0
        self.friction_scale = friction_scale
        self.plan = np.ones(n)
        if settings.enabled:
            self.replan(friction_scale, emergency=False)

    # --- planning --------------------------------------------------------------------------------
    def caps(self, friction_scale: float) -> np.ndarray:
        st = self.settings
        with np.errstate(divide="ignore"):
            tyre_cap = np.sqrt(st.utilisation * friction_scale / np.maximum(self.demand, 1e-12))
        return np.clip(np.minimum(tyre_cap, self.drive_cap), st.min_rate, 1.0)

    def replan(self, friction_scale: float, emergency: bool = True) -> None:
        """The rate profile from the current sample on for ``friction_scale``."""
        st = self.settings
        self.friction_scale = friction_scale
        a_max = self.envelope.capacities(self.envelope.static_loads, friction_scale)[0]
        j0 = min(int(self.tau), len(self.plan) - 1)
        cap = self.caps(friction_scale)[j0:]
        # Rate change per trajectory sample that lambda_dot v = share * a_max allows (at rate 1;
        # slower rates allow more per sample, so this is on the safe side).
        step = st.slow_down_share * a_max * self.dt / self.v_eff[j0:]
        cum = np.concatenate([[0.0], np.cumsum(step[:-1])])
        backward = np.minimum.accumulate((cap + cum)[::-1])[::-1] - cum
        # Forward: from the current rate, no faster speed-up than the same share allows.
        start = backward.copy()
        start[0] = min(start[0], self.rate)
        plan = np.minimum.accumulate(start - cum) + cum
        if emergency:
            fast = np.concatenate([[0.0], np.cumsum((st.emergency_share / st.slow_down_share * step)[:-1])])
            plan = np.maximum(plan, self.rate - fast)                 # the fastest slow-down allowed
        plan[plan > 1.0 - 1e-9] = 1.0          # (the passes' sums round: a free stretch plays at 1 exactly)
        self.plan[j0:] = np.clip(plan, st.min_rate, 1.0)
        self.replans += 1

    def set_friction(self, friction_scale: float) -> None:
        """A new friction estimate: replan when it moved by more than the threshold."""
        if self.settings.enabled and abs(friction_scale - self.friction_scale) > self.settings.replan_threshold:
            self.replan(friction_scale)

    # --- playing ---------------------------------------------------------------------------------
    def _interp(self, arr: np.ndarray, tau: float) -> np.ndarray:
        last = len(arr) - 1
        if tau >= last:
            return arr[last]
        j = int(tau)
        f = tau - j
        return arr[j] + f * (arr[j + 1] - arr[j])

    def _advance(self) -> GovernedSample:
        tr = self.trajectory
        last = len(tr) - 1
        if self.last is not None:
            if self.tau < last:
                rate = float(self._interp(self.plan, self.tau)) if self.settings.enabled else 1.0
                self.tau = min(self.tau + rate, float(last))
            else:
                rate = 0.0
        else:
            rate = float(self.plan[0]) if self.settings.enabled else 1.0
        if self.tau >= last and self.last is not None and self.last.finished:
            zero = np.zeros(3)
            return GovernedSample(tr.pose[last], zero, zero, False, True, 0.0, self.last.lag, zero)
        rate_dot = (rate - self.rate) / self.dt if self.last is not None else 0.0
        self.rate = rate
        tau = self.tau
        v = self._interp(tr.velocity, tau)
        a = self._interp(tr.acceleration, tau)
        at_end = tau >= last
        accel = rate * rate * a + rate_dot * v
        if self.preview_samples > 0.0:
            ahead = min(tau + rate * self.preview_samples, float(last))
            preview = rate * rate * self._interp(tr.acceleration, ahead) + rate_dot * self._interp(tr.velocity, ahead)
        else:
            preview = accel
        return GovernedSample(self._interp(tr.pose, tau), rate * v, accel, at_end, at_end, rate, self.lag(),
                              preview)

    def lag(self) -> float:
        """t - tau [s] at the newest sample."""
        if self.k is None:
            return 0.0
        return max(0.0, (self.k - self.tau) * self.dt)

    def sample(self, t: float) -> GovernedSample:
        if self.t_start is None:
            self.t_start, self.k = t, 0
            self.last = self._advance()
            return self.last
        steps = int(round((t - self.t_start) / self.dt)) - self.k
        for _ in range(max(steps, 0)):
            self.k += 1
            self.last = self._advance()
        return self.last
