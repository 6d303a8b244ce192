#!/usr/bin/env python3
"""Benchmark: CPU cost per control sample of each chain node's callbacks, without the DDS hops.

Records a J-turn through the real node graph (or takes BAG), then builds each node of the control
chain in this process with that run's parameters and feeds every recorded message of the topics it
subscribes to, raw CDR in bag order, straight into its subscription callback: decoding, the
node's work and its publications (real rclpy publishers) are timed, the wake-ups and deliveries
between processes are not. Prints per node and topic the median and p90 of the main-thread CPU time
of one callback and the node's total per sample, so a change to a node's hot path can be measured
without a whole graph run (``scripts/agv bench graph`` measures the real-time factor).
Run: scripts/agv bench nodes (records the J-turn first; about 1 minute), or on a bag of your own
scripts/agv exec python scripts/bench_nodes.py BAG [--profile NODE] (a cProfile of one node).
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
CHAIN = ("plant_sim_node", "estimator_node", "trajectory_node", "dia_node", "servo_node")


def record_bag(tmp: Path) -> tuple[Path, Path]:
    from agv_bringup.graph import GraphRun, RunOptions
    opts = RunOptions(manoeuvre="j_turn", quiet=True, force=True, run_dir=str(tmp / "run"), bag=str(tmp / "bag"))
    print("recording a J-turn through the node graph ...", flush=True)
    GraphRun(opts, ROOT).run()
    return tmp / "bag", tmp / "run"


def replay(name: str, messages: list, run_dir: Path | None, profile: bool = False) -> dict:
    from agv_bringup import replay as rp
    if run_dir is not None:
        params = rp.run_parameters(run_dir, name)
    else:
        from agv_bringup.graph import GRAPH, RunOptions
        from agv_bringup.run_params import build_trajectory, node_parameters
        opts = RunOptions(manoeuvre="j_turn")
        params = node_parameters(opts, GRAPH, build_trajectory(opts)[0], None)[name]
    node = rp.build_node(name, params)
    profiler = cProfile.Profile() if profile else None
    per_topic = rp.replay(node, messages, profiler)
    node.destroy_node()
    if profiler is not None:
        pstats.Stats(profiler).sort_stats("cumulative").print_stats(35)
    return {"topics": per_topic, "samples": max((len(v) for v in per_topic.values()), default=0)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bag", nargs="?", help="a J-turn bag recorded with the default parameters "
                        "(default: record one now)")
    parser.add_argument("--profile", choices=CHAIN, help="print a cProfile of this node's callbacks")
    args = parser.parse_args()
    import rclpy
    with tempfile.TemporaryDirectory(prefix="agv_bench_nodes_") as tmp:
        from agv_bringup.replay import read_messages
        bag, run_dir = (Path(args.bag), None) if args.bag else record_bag(Path(tmp))
        messages = read_messages(bag)
        rclpy.init()
        try:
            print(f"{len(messages)} messages from {bag}")
            print(f"{'node':16s} {'topic':28s} {'calls':>6s} {'median':>8s} {'p90':>8s}  [us CPU per callback]")
            total = 0.0
            for name in (args.profile,) if args.profile else CHAIN:
                result = replay(name, messages, run_dir, profile=bool(args.profile))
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
