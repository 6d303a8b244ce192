#!/usr/bin/env python3
"""Benchmark: one full force + Jacobian evaluation of the shared vehicle model (agv_vehicle).

Times VehicleModel.allocation_forces (combined-slip tyre forces, their partials, body rotation,
generalised force and the 3x8 allocation Jacobian) on random states: median and p99 over 10,000 calls.
Run: scripts/agv bench vehicle
"""

import time

import numpy as np

from agv_vehicle import VehicleModel, kinematics, load_vehicle_params


def main(n: int = 10_000) -> None:
    model = VehicleModel(load_vehicle_params())
    rng = np.random.default_rng(0)
    states = []
    for _ in range(256):
        vcx, vcy = kinematics.corner_velocities(rng.uniform(1, 12), rng.uniform(-1, 1),
                                                rng.uniform(-1, 1), model.x_w, model.y_w)
        delta = np.arctan2(vcy, vcx) + rng.uniform(-0.1, 0.1, 4)
        states.append((rng.uniform(-0.1, 0.1, 4), delta, vcx, vcy, rng.uniform(800, 1600, 4)))
    for s in states:  # warm-up
        model.allocation_forces(*s)
    times = np.empty(n)
    for i in range(n):
        s = states[i % len(states)]
        t0 = time.perf_counter_ns()
        model.allocation_forces(*s)
        times[i] = time.perf_counter_ns() - t0
    us = times / 1000.0
    print(f"allocation_forces (forces + 3x8 Jacobian, compiled kernel), {n} calls: "
          f"median {np.median(us):.1f} us, p99 {np.percentile(us, 99):.1f} us, max {us.max():.1f} us")


if __name__ == "__main__":
    main()
