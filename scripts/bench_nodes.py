#!/usr/bin/env python3
"""Benchmark: CPU cost per control sample of each chain node's callbacks, without the DDS hops.

Records a J-turn through the real node graph (or takes BAG), then builds each node of the control
chain in this process with that run's parameters and feeds every recorded message of the topics it
subscribes to, raw CDR in bag order, straight into its subscription callback: decoding, the
node's work and its publications (real rclpy publishers) are timed, the wake-ups and deliveries
between processes are not. Prints per node and topic the median and p90 of the main-thread CPU time
of one callback and the node's total per sample, so a change to a node's hot path can be measured
without a whole graph run (``scripts/agv bench graph`` measures the real-time factor).
Run: scripts/agv bench nodes [BAG]   (about 1 minute; --profile NODE prints a cProfile of one node)
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
CHAIN = ("plant_sim_node", "estimator_node", "trajectory_node", "dia_node", "servo_node")


def record_bag(tmp: Path) -> Path:
    from agv_bringup.graph import GraphRun, RunOptions
    opts = RunOptions(manoeuvre="j_turn", quiet=True, force=True, run_dir=str(tmp / "run"), bag=str(tmp / "bag"))
    print("recording a J-turn through the node graph ...", flush=True)
    GraphRun(opts, ROOT).run()
    return tmp / "bag"


def read_messages(bag: Path) -> list:
    from rosbags.highlevel import AnyReader
    with AnyReader([bag]) as reader:
        return [(c.topic, bytes(raw)) for c, _, raw in reader.messages()]


def build_node(name: str):
    from rclpy.parameter import Parameter

    from agv_bringup.composed import node_classes
    from agv_bringup.graph import RunOptions, build_trajectory, node_parameters
    opts = RunOptions(manoeuvre="j_turn")
    params = node_parameters(opts, build_trajectory(opts)[0], None)[name]
    node = node_classes()[name](parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    if name == "plant_sim_node":
        node.started = True          # lockstep from k = 0: each recorded command answers sample k
    return node


def replay(name: str, messages: list, profile: bool = False) -> dict:
    node = build_node(name)
    callbacks = {s.topic_name: s.callback for s in node.subscriptions}
    per_topic: dict[str, list] = {}
    samples = 0
    profiler = cProfile.Profile() if profile else None
    clock = time.thread_time_ns
    for topic, raw in messages:
        cb = callbacks.get(topic)
        if cb is None:
            continue
        if profiler is not None:
            profiler.enable()
        t0 = clock()
        cb(raw)
        dt = clock() - t0
        if profiler is not None:
            profiler.disable()
        per_topic.setdefault(topic, []).append(dt / 1e3)
        samples = max(samples, len(per_topic[topic]))
    node.destroy_node()
    if profiler is not None:
        pstats.Stats(profiler).sort_stats("cumulative").print_stats(35)
    return {"topics": per_topic, "samples": samples}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bag", nargs="?", help="a recorded bag (default: record a J-turn now)")
    parser.add_argument("--profile", choices=CHAIN, help="print a cProfile of this node's callbacks")
    args = parser.parse_args()
    import rclpy
    with tempfile.TemporaryDirectory(prefix="agv_bench_nodes_") as tmp:
        bag = Path(args.bag) if args.bag else record_bag(Path(tmp))
        messages = read_messages(bag)
        rclpy.init()
        try:
            print(f"{len(messages)} messages from {bag}")
            print(f"{'node':16s} {'topic':28s} {'calls':>6s} {'median':>8s} {'p90':>8s}  [us CPU per callback]")
            total = 0.0
            for name in (args.profile,) if args.profile else CHAIN:
                result = replay(name, messages, profile=bool(args.profile))
                per_sample = 0.0
                for topic, us in result["topics"].items():
                    per_sample += sum(us) / max(result["samples"], 1)
                    print(f"{name:16s} {topic:28s} {len(us):6d} {statistics.median(us):8.1f} "
                          f"{np.percentile(us, 90):8.1f}")
                print(f"{name:16s} {'per sample (mean)':28s} {'':6s} {per_sample:8.1f}")
                total += per_sample
            print(f"{'chain':16s} {'per sample (mean)':28s} {'':6s} {total:8.1f}  (the 400 Hz budget is 2500 us "
                  "on two cores, with the DDS deliveries and the recorder on top)")
        finally:
            rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
