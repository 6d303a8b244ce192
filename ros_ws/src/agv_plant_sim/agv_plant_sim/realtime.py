"""The wall-clock grid of the simulator's realtime mode (no ROS): which sample is due at a timer
tick."""

from __future__ import annotations


class RealtimeGrid:
    """Sample k of a realtime run spans the wall-clock times [origin + k dt, origin + (k + 1) dt).

    The grid is anchored so that the tick that starts it (or re-anchors it after an overrun) falls
    half a sample into its sample (``PHASE``): the timer's later ticks, which keep its period, then
    fall mid-sample too, and a tick up to half a sample early or late still steps once. Anchored on
    a tick itself, every later tick that came with less delay than that one would find no sample
    due, and the next would step two."""

    PHASE = 0.5

    def __init__(self, sample_time: float):
        if not sample_time > 0.0:
            raise ValueError(f"sample time {sample_time} s must be positive")
        self.dt = sample_time
        self.origin: float | None = None     # wall time of the start of sample 0 [s]

    def anchor(self, now: float, sample: int) -> None:
        """The tick at wall time ``now`` lies mid-way through sample ``sample``."""
        self.origin = now - (sample + self.PHASE) * self.dt

    def due(self, now: float) -> int:
        """How many samples the simulation should have stepped by wall time ``now``: the one the
        tick lies in, stepped to its end."""
        return int((now - self.origin) / self.dt) + 1
