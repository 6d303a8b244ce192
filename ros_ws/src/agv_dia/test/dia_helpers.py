"""Shared helpers of the agv_dia tests."""

import numpy as np

TS = 1.0 / 400.0


def constant_speed_reference(n, speed=8.0, psi=0.0):
    """Straight reference at constant speed (pose, velocity, acceleration), n samples."""
    t = np.arange(n) * TS
    pose = np.column_stack([speed * t, np.zeros(n), np.full(n, psi)])
    vel = np.tile([speed, 0.0, 0.0], (n, 1))
    return t, pose, vel, np.zeros((n, 3))
