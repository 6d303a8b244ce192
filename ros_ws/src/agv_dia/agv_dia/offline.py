"""Open-loop DIA runs over a sampled reference (no ROS, no vehicle): the report's section 5.4."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .allocation import DynamicInverse
from .tracking import PathFrame, rotate_to_path


@dataclass
class OpenLoopRun:
    t: np.ndarray
    accel_reference: np.ndarray   # (N, 3) U = a_ref in operational space
    model_error: np.ndarray       # (N, 3)
    kappa: np.ndarray             # (N, 4)
    alpha: np.ndarray             # (N, 4)
    delta: np.ndarray             # (N, 4)
    delta_ideal: np.ndarray
    omega: np.ndarray
    objective: np.ndarray         # (N,)
    iterations: np.ndarray
    fallback: np.ndarray          # (N,) bool
    converged: np.ndarray
    solve_time_us: np.ndarray
    h_increase: float             # largest rise of h within any sample's accepted steps


def run_open_loop(dia: DynamicInverse, t, pose, velocity, acceleration, commands=None) -> OpenLoopRun:
    """Allocate every sample of a reference with U = a_ref (or the given ``commands``, (N, 3))."""
    frame = PathFrame()
    n = len(t)
    out = {k: np.zeros((n, 4)) for k in ("kappa", "alpha", "delta", "delta_ideal", "omega")}
    u_all, e_all = np.zeros((n, 3)), np.zeros((n, 3))
    h, it, fb, conv, us = np.zeros(n), np.zeros(n, int), np.zeros(n, bool), np.zeros(n, bool), np.zeros(n)
    rise = 0.0
    dia.reset()
    for k in range(n):
        theta = frame.update(pose[k, 2], velocity[k], acceleration[k])
        if commands is None:
            u = np.concatenate([rotate_to_path(theta, acceleration[k, :2]), [acceleration[k, 2]]])
        else:
            u = commands[k]
        w = dia.allocate(pose[k], velocity[k], acceleration[k], u, theta)
        for key in out:
            out[key][k] = getattr(w, key)
        u_all[k], e_all[k] = u, w.model_error
        res = w.result
        h[k], it[k], fb[k], conv[k], us[k] = res.h, res.iterations, res.fallback_used, res.converged, \
            w.solve_time_us
        rise = max(rise, float(np.max(np.diff(res.h_history), initial=0.0)))
    return OpenLoopRun(np.asarray(t), u_all, e_all, out["kappa"], out["alpha"], out["delta"],
                       out["delta_ideal"], out["omega"], h, it, fb, conv, us, rise)
