"""User-supplied references: CSV trajectories and streamed samples, with validation (no ROS).

CSV: a header line naming the columns, then one sample per line. Columns ``t,x,y,psi`` (any sampling,
strictly increasing t) are fitted with a C2 cubic spline, resampled at the control rate and
differentiated analytically; ``t,x,y,psi,x_dot,y_dot,psi_dot,x_ddot,y_ddot,psi_ddot`` are used as given
(sampled at the control rate). psi is unwrapped. Every rejection names the file and the line.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

from .manoeuvres import Trajectory

POSE_COLUMNS = ("t", "x", "y", "psi")
FULL_COLUMNS = POSE_COLUMNS + ("x_dot", "y_dot", "psi_dot", "x_ddot", "y_ddot", "psi_ddot")
MIN_POINTS = 4


class TrajectoryInputError(ValueError):
    """A user trajectory or streamed sample was rejected; the message names the line or sample."""


def load_csv(path: str | Path, dt: float = 1.0 / 400.0, accel_limit: float = 15.0,
             strict: bool = False, warnings: list | None = None) -> Trajectory:
    """Read a CSV trajectory and return it sampled every ``dt``.

    Accelerations beyond ``accel_limit`` [m/s^2] (translational magnitude) are appended to
    ``warnings`` or, with ``strict``, rejected.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise TrajectoryInputError(f"{path}: cannot read ({exc.strerror})") from None
    rows = list(csv.reader(line for line in text.splitlines()))
    rows = [(i + 1, r) for i, r in enumerate(rows) if r and not r[0].lstrip().startswith("#")]
    if not rows:
        raise TrajectoryInputError(f"{path}: empty file (expected a header line {','.join(POSE_COLUMNS)})")
    header_line, header = rows[0]
    header = tuple(h.strip() for h in header)
    if header not in (POSE_COLUMNS, FULL_COLUMNS):
        raise TrajectoryInputError(f"{path}:{header_line}: header {','.join(header)} is neither "
                                   f"{','.join(POSE_COLUMNS)} nor {','.join(FULL_COLUMNS)}")
    data = []
    for line, r in rows[1:]:
        if len(r) != len(header):
            raise TrajectoryInputError(f"{path}:{line}: {len(r)} values, expected {len(header)}")
        try:
            values = [float(v) for v in r]
        except ValueError:
            raise TrajectoryInputError(f"{path}:{line}: not a number in {r}") from None
        if not all(math.isfinite(v) for v in values):
            raise TrajectoryInputError(f"{path}:{line}: NaN or infinite value in {r}")
        data.append((line, values))
    if len(data) < MIN_POINTS:
        raise TrajectoryInputError(f"{path}: {len(data)} samples, at least {MIN_POINTS} are needed")
    lines = [ln for ln, _ in data]
    arr = np.array([v for _, v in data])
    t = arr[:, 0]
    bad = np.nonzero(np.diff(t) <= 0.0)[0]
    if bad.size:
        i = bad[0] + 1
        raise TrajectoryInputError(f"{path}:{lines[i]}: time {t[i]} does not increase "
                                   f"(previous {t[i - 1]} on line {lines[i - 1]})")
    psi = np.unwrap(arr[:, 3])
    t_out = t[0] + np.arange(int(math.floor((t[-1] - t[0]) / dt + 1e-9)) + 1) * dt
    if header == POSE_COLUMNS:
        spline = CubicSpline(t, np.column_stack([arr[:, 1], arr[:, 2], psi]), bc_type="natural")
        pose, vel, acc = spline(t_out), spline(t_out, 1), spline(t_out, 2)
    else:
        if np.max(np.abs(np.diff(t) - dt)) > 1e-6:
            raise TrajectoryInputError(f"{path}: a file with explicit derivatives must be sampled at "
                                       f"the control period {dt} s")
        pose = np.column_stack([arr[:, 1], arr[:, 2], psi])
        vel, acc = arr[:, 4:7], arr[:, 7:10]
        t_out = t
    a_mag = np.hypot(acc[:, 0], acc[:, 1])
    k = int(np.argmax(a_mag))
    if a_mag[k] > accel_limit:
        # Name the input line nearest the offending sample.
        line = lines[int(np.argmin(np.abs(t - t_out[k])))]
        msg = (f"{path}:{line}: acceleration {a_mag[k]:.2f} m/s^2 at t = {t_out[k]:.3f} s exceeds the "
               f"limit {accel_limit} m/s^2")
        if strict:
            raise TrajectoryInputError(msg)
        if warnings is not None:
            warnings.append(msg)
    return Trajectory(f"csv:{path.name}", t_out - t_out[0], pose, vel, acc,
                      {"source": str(path), "t0": float(t_out[0])})


@dataclass
class StreamSample:
    t: float
    pose: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray


class StreamValidator:
    """Accepts streamed reference samples one by one (the VEHIL use case) and rejects those with
    non-finite values, time that does not advance, accelerations beyond the limit, or pose jumps
    that the previous velocity cannot explain."""

    def __init__(self, accel_limit: float = 15.0, max_jump: float = 0.05, max_yaw_jump: float = 0.1):
        self.accel_limit = accel_limit
        self.max_jump = max_jump          # allowed position error of a constant-velocity step [m]
        self.max_yaw_jump = max_yaw_jump  # [rad]
        self.last: StreamSample | None = None
        self.accepted = 0
        self.rejected = 0

    def check(self, index: int, t: float, pose, velocity, acceleration) -> StreamSample:
        """Validate sample ``index``; returns it (psi unwrapped) or raises TrajectoryInputError."""
        try:
            sample = self._check(index, t, pose, velocity, acceleration)
        except TrajectoryInputError:
            self.rejected += 1
            raise
        self.accepted += 1
        self.last = sample
        return sample

    def _check(self, index, t, pose, velocity, acceleration) -> StreamSample:
        vals = [np.asarray(v, float) for v in (pose, velocity, acceleration)]
        if not (math.isfinite(t) and all(np.all(np.isfinite(v)) for v in vals)):
            raise TrajectoryInputError(f"sample {index}: NaN or infinite value")
        pose, vel, acc = vals
        if math.hypot(acc[0], acc[1]) > self.accel_limit:
            raise TrajectoryInputError(f"sample {index}: acceleration {math.hypot(acc[0], acc[1]):.2f} "
                                       f"m/s^2 exceeds the limit {self.accel_limit}")
        last = self.last
        if last is not None:
            dt = t - last.t
            if dt <= 0.0:
                raise TrajectoryInputError(f"sample {index}: time {t} does not advance past {last.t}")
            pose = pose.copy()
            pose[2] = last.pose[2] + math.remainder(pose[2] - last.pose[2], 2 * math.pi)
            predicted = last.pose + last.velocity * dt + 0.5 * last.acceleration * dt * dt
            jump = math.hypot(*(pose[:2] - predicted[:2]))
            if jump > self.max_jump:
                raise TrajectoryInputError(f"sample {index}: position jumps {jump:.3f} m from the "
                                           f"previous sample's prediction (limit {self.max_jump} m)")
            if abs(pose[2] - predicted[2]) > self.max_yaw_jump:
                raise TrajectoryInputError(f"sample {index}: yaw jumps {pose[2] - predicted[2]:.3f} rad")
        return StreamSample(t, pose, vel, acc)
