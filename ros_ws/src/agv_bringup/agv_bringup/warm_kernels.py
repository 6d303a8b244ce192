"""Compile the stack's numba kernels into their on-disk cache ahead of the first run (no ROS).

A node compiles the kernels it calls when it starts, unless numba's cache (``__pycache__`` next to
the installed module) already holds them. On a cold cache that takes about a minute of CPU in all.
A node process does it at start-up, before the graph is ready, and the control chain compiles its
three nodes' kernels one after the other. A first run after a fresh build then outlasted the
runner's 60 s start-up limit ("graph not ready").

``scripts/agv setup`` therefore runs this module when the sources a cached kernel can depend on
changed, after it threw every cached kernel away (numba's cache misses an edit of a kernel that
another module's kernel calls). It builds the cores the nodes build, with the packaged
parameters, in a pool of one worker per CPU (the simulator, the DIA, the estimator and the servos
are independent), and then runs the in-process closed loop (agv_bringup.closed_loop) for a short
stretch in this process. The loop calls every per-sample kernel with the argument types the nodes
use, so the kernels compiled only on their first call land in the cache too; the cores it builds
again load their kernels from the cache the pool filled (7-10 s of the 48-91 s).

    python -m agv_bringup.warm_kernels [--samples N]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed

from agv_common.supervision import die_with_parent


def _build_plant() -> None:
    from agv_plant_sim.plant import Plant, PlantSettings
    from agv_plant_sim.sensors import SensorSettings, Sensors
    from agv_vehicle import load_vehicle_params
    params = load_vehicle_params()
    Plant(params, PlantSettings())
    Sensors(SensorSettings(), params.control.sample_rate)


def _build_dia() -> None:
    from agv_dia.allocation import AllocationSettings, DynamicInverse
    from agv_dia.objective import ObjectiveWeights
    from agv_dia.solver import SolverSettings
    from agv_dia.tracking import TrackingController, TrackingSettings
    from agv_vehicle import VehicleModel, load_vehicle_params
    from agv_vehicle.envelope import ForceEnvelope
    params = load_vehicle_params()
    model = VehicleModel(params)
    ts = params.control.sample_time
    TrackingController(TrackingSettings(), ForceEnvelope(model), ts)
    DynamicInverse(model, ObjectiveWeights(), SolverSettings(), AllocationSettings(), ts)


def _build_estimator() -> None:
    from agv_estimation.ekf import EkfSettings, PlanarEkf
    from agv_estimation.friction import FrictionEstimator, FrictionSettings
    from agv_vehicle import VehicleModel, load_vehicle_params
    params = load_vehicle_params()
    model = VehicleModel(params)
    ts = params.control.sample_time
    PlanarEkf(EkfSettings(), model, ts)
    FrictionEstimator(model, FrictionSettings(), ts)


def _build_servos() -> None:
    from agv_servos.servo import ServoBank, ServoSettings
    from agv_servos.design import design_drive, design_steer
    from agv_bringup.closed_loop import LoopConfig
    from agv_vehicle import VehicleModel, load_vehicle_params
    params = load_vehicle_params()
    cfg = LoopConfig(params=params)
    ts = params.control.sample_time
    ServoBank(VehicleModel(params), design_drive(params, ts, cfg.drive_bandwidth),
              design_steer(params, ts, cfg.steer_bandwidth), cfg.servo, ts)


CORES = {"plant": _build_plant, "dia": _build_dia, "estimator": _build_estimator, "servos": _build_servos}


def _timed(name: str) -> tuple:
    t0 = time.perf_counter()
    CORES[name]()
    return name, time.perf_counter() - t0


def run_closed_loop(samples: int) -> None:
    """``samples`` of the closed-loop J-turn: every per-sample kernel called as the nodes call it."""
    from agv_bringup.closed_loop import ClosedLoop
    from agv_trajectory.manoeuvres import generate
    from agv_vehicle import load_vehicle_params
    loop = ClosedLoop(generate("j_turn", dt=load_vehicle_params().control.sample_time), settle=0.0)
    loop.n = min(loop.n, samples)
    loop.run()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="warm_kernels", description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=400,
                        help="closed-loop samples run after the cores are built (default 400)")
    parser.add_argument("--workers", type=int, default=0, help="pool size (default: one per CPU)")
    args = parser.parse_args(argv)
    if args.samples < 1:
        parser.error("--samples must be at least 1")
    workers = args.workers or max(1, min(len(CORES), len(os.sched_getaffinity(0))))
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=workers, initializer=die_with_parent,
                             initargs=(os.getpid(), "warm_kernels")) as pool:
        for done in as_completed([pool.submit(_timed, name) for name in CORES]):
            name, seconds = done.result()
            print(f"[warm_kernels] {name}: {seconds:.1f} s", flush=True)
    t1 = time.perf_counter()
    run_closed_loop(args.samples)
    print(f"[warm_kernels] cores {t1 - t0:.1f} s on {workers} workers, closed loop ({args.samples} samples) "
          f"{time.perf_counter() - t1:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
