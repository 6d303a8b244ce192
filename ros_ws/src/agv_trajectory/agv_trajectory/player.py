"""Plays a Trajectory sample by sample against a clock (no ROS): the reference at time t is the
sample k = round((t - t_start)/dt); after the last sample the final pose is held at zero velocity."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .manoeuvres import Trajectory


@dataclass(frozen=True)
class ReferenceSample:
    pose: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    last_sample: bool   # true on the final sample of the manoeuvre only
    finished: bool      # true on the final sample and on every held sample after it


class ReferencePlayer:
    def __init__(self, trajectory: Trajectory):
        self.trajectory = trajectory
        self.t_start: float | None = None

    def start(self, t: float) -> None:
        self.t_start = t

    def sample(self, t: float) -> ReferenceSample:
        """Reference at time ``t`` [s]; the first call starts the manoeuvre at ``t``."""
        if self.t_start is None:
            self.start(t)
        tr = self.trajectory
        k = int(round((t - self.t_start) / tr.dt))
        last = len(tr) - 1
        if k <= last:
            k = max(k, 0)
            return ReferenceSample(tr.pose[k], tr.velocity[k], tr.acceleration[k], k == last, k == last)
        zero = np.zeros(3)
        return ReferenceSample(tr.pose[last], zero, zero, False, True)
