"""Path-deviation stop: a latched controlled stop when the vehicle is too far off its reference
(no ROS; the DIA node wires it, docs/interfaces.md "Missing or stale inputs" says what follows).

The tracking controller acts on the tracking error, but nothing else does: a vehicle whose commands
keep coming while it slides off its path (a floor far slicker than the controller knows, an
overloaded control chain, a drive that gives less than it is told) would keep going. This
supervisor watches the tracking error of the state estimate against the reference, the same error
the controller feeds back:

- position: |(e_p1, e_p2)|, the distance from the reference point [m];
- yaw: |e_psi| [rad].

When either stays beyond its limit for ``persistence`` seconds (a single sample beyond, such as
an estimate that jumps on a magnet fix, does not trip it) the stop **latches**. From then on every
sample is answered with a stop: the servos command MODE_HOLD, and the vehicle side brakes to rest
on its own (the simulator at its stop deceleration, the hardware bridge by CiA 402 quick stop), so
the stop does not depend on the control chain that may be the cause. A later sample whose error is
back inside does not release it. Only ``reset()`` does, and only with the vehicle at rest and the
error inside the limits (the reference put back where the vehicle is): a release that would make
the vehicle leap back to a path metres away is refused, with the reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class DeviationLimits:
    position: float = 0.5                    # [m] distance from the reference point; 0 = not watched
    yaw: float = math.radians(10.0)          # [rad] heading error; 0 = not watched
    persistence: float = 0.02                # [s] beyond a limit this long latches the stop
    rest_speed: float = 0.05                 # [m/s] a reset needs the estimated speed below this
    rest_yaw_rate: float = 0.05              # [rad/s] and the yaw rate below this

    def __post_init__(self) -> None:
        for name in ("position", "yaw", "persistence", "rest_speed", "rest_yaw_rate"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"deviation limit {name} = {value} must be finite and >= 0")

    @property
    def enabled(self) -> bool:
        return self.position > 0.0 or self.yaw > 0.0


@dataclass(frozen=True)
class Deviation:
    """How far one sample is off its reference."""
    position: float     # [m]
    yaw: float          # [rad], absolute

    @classmethod
    def of(cls, tracking_error) -> "Deviation":
        """From the tracking controller's error [e_p1, e_p2, e_psi] (m, m, rad)."""
        return cls(math.hypot(float(tracking_error[0]), float(tracking_error[1])), abs(float(tracking_error[2])))


class DeviationStop:
    """Latches when the tracking error stays beyond its limits; released only by ``reset``."""

    def __init__(self, limits: DeviationLimits, sample_time: float):
        if not (math.isfinite(sample_time) and sample_time > 0.0):
            raise ValueError(f"sample time {sample_time} must be finite and > 0")
        self.limits = limits
        # the samples beyond a limit that latch: the persistence in samples, at least one
        self.samples_to_latch = max(1, math.ceil(limits.persistence / sample_time - 1e-9))
        self.beyond = 0                      # samples in a row beyond a limit
        self.cause: str | None = None        # why it latched (None: not latched)
        self.latched_at_ns: int | None = None
        self.latches = 0                     # times it latched since start
        self.worst = Deviation(0.0, 0.0)     # the largest deviation seen, per axis

    @property
    def latched(self) -> bool:
        return self.cause is not None

    def exceeded(self, d: Deviation) -> str | None:
        """The limit ``d`` is beyond, as text (None: within both)."""
        lim = self.limits
        if lim.position > 0.0 and d.position > lim.position:
            return f"position {d.position:.3f} m off the reference (limit {lim.position:.3f} m)"
        if lim.yaw > 0.0 and d.yaw > lim.yaw:
            return f"yaw {math.degrees(d.yaw):.3g} deg off the reference (limit {math.degrees(lim.yaw):.3g} deg)"
        return None

    def update(self, stamp_ns: int, tracking_error) -> bool:
        """One sample's tracking error; True while the stop is latched (this sample included)."""
        d = Deviation.of(tracking_error)
        if not (math.isfinite(d.position) and math.isfinite(d.yaw)):
            beyond = "a tracking error that is not finite"
        else:
            self.worst = Deviation(max(self.worst.position, d.position), max(self.worst.yaw, d.yaw))
            beyond = self.exceeded(d)
        if self.latched or not self.limits.enabled:
            return self.latched
        if beyond is None:
            self.beyond = 0
            return False
        self.beyond += 1
        if self.beyond >= self.samples_to_latch:
            self.cause = f"tracking deviation: {beyond}"
            self.latched_at_ns = stamp_ns
            self.latches += 1
        return self.latched

    def reset(self, tracking_error, speed: float, yaw_rate: float) -> tuple[bool, str]:
        """Release the latch if the vehicle is at rest (estimated speed and yaw rate) and within
        the limits of its reference now; (released, why not or what was released)."""
        if not self.latched:
            return True, "no stop latched"
        lim = self.limits
        if not (math.isfinite(speed) and math.isfinite(yaw_rate)) or speed > lim.rest_speed \
                or abs(yaw_rate) > lim.rest_yaw_rate:
            return False, (f"refused: the vehicle is not at rest (speed {speed:.3f} m/s, yaw rate {yaw_rate:.3f} "
                           f"rad/s; at most {lim.rest_speed} m/s and {lim.rest_yaw_rate} rad/s)")
        d = Deviation.of(tracking_error)
        beyond = self.exceeded(d) if math.isfinite(d.position) and math.isfinite(d.yaw) else "not finite"
        if beyond is not None:
            return False, f"refused: still {beyond}; bring the reference to the vehicle first"
        released = self.cause
        self.cause, self.latched_at_ns, self.beyond = None, None, 0
        return True, f"released ({released})"
