#!/usr/bin/env python3
"""Benchmark: CPU time per sample of the per-axle friction estimator core (agv_estimation.friction),
fed the sensor quantities of an in-process J-turn on a 0.7 floor (recorded first, not timed).
Prints the median, p99 and max per sample, and the share of samples that updated the filter.
Run: scripts/agv bench friction
"""

import statistics
import time

import numpy as np

from agv_bringup.closed_loop import ClosedLoop, LoopConfig
from agv_estimation.friction import FrictionEstimator, FrictionSettings
from agv_plant_sim.plant import PlantSettings
from agv_trajectory.manoeuvres import generate
from agv_vehicle import VehicleModel, load_vehicle_params


def main() -> int:
    params = load_vehicle_params()
    print("running the J-turn on a 0.7 floor in process (the estimator's inputs) ...", flush=True)
    log = ClosedLoop(generate("j_turn"), LoopConfig(plant=PlantSettings(mu_scale=(0.7,) * 4))).run()
    twist = log["truth_twist"]
    dt = params.control.sample_time
    vdot = np.gradient(twist, dt, axis=0)
    accel = np.column_stack([vdot[:, 0] - twist[:, 2] * twist[:, 1], vdot[:, 1] + twist[:, 2] * twist[:, 0]])
    est = FrictionEstimator(VehicleModel(params), FrictionSettings(), dt)
    times = []
    for k in range(len(accel)):
        t0 = time.perf_counter()
        est.update(log["est_twist"][k], log["omega"][k], log["delta"][k], accel[k], twist[k, 2])
        times.append((time.perf_counter() - t0) * 1e6)
    times.sort()
    p99 = times[int(0.99 * (len(times) - 1))]
    print(f"friction estimator core: {len(times)} samples, median {statistics.median(times):.0f} us, "
          f"p99 {p99:.0f} us, max {times[-1]:.0f} us per sample; {est.updates} updates "
          f"({100 * est.updates / len(times):.0f} % of the samples), final axles "
          f"{est.axle_mu.round(3).tolist()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
