#!/usr/bin/env python3
"""Benchmark: per-sample DIA solve time (nonlinear combined-slip model, 400 Hz), open loop.

Over the lane change and the eight-track (16 and 25 km/h) it prints the solve-time median/p99,
iterations per sample and how often the fallback fired; over requests at 150 % of the tyre limit it
prints the cost of samples with and without a fallback step. Run: scripts/agv bench dia
"""

import time

import numpy as np

from agv_dia.allocation import AllocationSettings, DynamicInverse
from agv_dia.objective import ObjectiveWeights
from agv_dia.offline import run_open_loop
from agv_dia.solver import SolverSettings
from agv_trajectory.manoeuvres import generate
from agv_vehicle import VehicleModel, load_vehicle_params

TS = 1.0 / 400.0


def make(model):
    return DynamicInverse(model, ObjectiveWeights(), SolverSettings(), AllocationSettings(), TS)


def report(name, run):
    us = run.solve_time_us
    print(f"{name:22s} samples {len(us):5d}  solve median {np.median(us):6.1f} us  p99 "
          f"{np.percentile(us, 99):6.1f} us  max {us.max():7.1f} us  iterations/sample "
          f"{run.iterations.mean():.2f}  fallback {100 * run.fallback.mean():5.1f} %")


def main():
    model = VehicleModel(load_vehicle_params())
    make(model).allocate(np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), 0.0)  # compile/warm
    all_us = []
    for name in ("lane_change", "eight_track", "eight_track_25"):
        tr = generate(name, TS)
        run = run_open_loop(make(model), tr.t, tr.pose, tr.velocity, tr.acceleration)
        report(name, run)
        all_us.append(run.solve_time_us)
    us = np.concatenate(all_us)
    print(f"{'all three':22s} samples {len(us):5d}  solve median {np.median(us):6.1f} us  p99 "
          f"{np.percentile(us, 99):6.1f} us")
    # Requests beyond the limit: fallback cost.
    n = 1200
    t = np.arange(n) * TS
    pose = np.column_stack([6.0 * t, np.zeros(n), np.zeros(n)])
    vel = np.tile([6.0, 0.0, 0.0], (n, 1))
    cmd = np.zeros((n, 3))
    g_mu = 1.325 * 9.81
    cmd[200:400, 0], cmd[400:600, 1], cmd[600:800, 2] = 1.5 * g_mu, -1.5 * g_mu, 30.0
    t0 = time.perf_counter()
    run = run_open_loop(make(model), t, pose, vel, np.zeros((n, 3)), commands=cmd)
    report("150 % of the limit", run)
    fb = run.fallback
    print(f"{'':22s} with fallback: median {np.median(run.solve_time_us[fb]):.1f} us "
          f"({fb.sum()} samples); without: {np.median(run.solve_time_us[~fb]):.1f} us; "
          f"wall {time.perf_counter() - t0:.2f} s")


if __name__ == "__main__":
    main()
