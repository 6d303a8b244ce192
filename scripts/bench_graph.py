#!/usr/bin/env python3
"""Benchmark: lockstep real-time factor of the whole node graph (one process per node, real DDS).

Runs the J-turn (the demo's manoeuvre, 11.2 s simulated) several times per configuration and prints
the real-time factor (simulated / wall time from the start of the lockstep to the end) as median,
min and max, with the CPU share of each node: recording on and off, the control chain under
SCHED_FIFO (when permitted) and at the default priority, and the composed graph (one process).
Each run also reports the host's steal time (the share of CPU time the hypervisor gave to other
guests, from /proc/stat): the loop is latency-bound, so a busy host slows it far more than its
share. The spread is the point of the repeats. Run: scripts/agv bench graph   (about 4 minutes; AGV_BENCH_REPEATS=N to change the 3)
"""

import os
import statistics
import sys
import tempfile
from pathlib import Path

from agv_bringup.graph import GraphRun, RunError, RunOptions

ROOT = Path(__file__).resolve().parent.parent
REPEATS = int(os.environ.get("AGV_BENCH_REPEATS", "3"))

CONFIGS = (
    ("separate processes, recording, chain SCHED_FIFO", dict(record=True, scheduling="auto")),
    ("separate processes, recording, default priority", dict(record=True, scheduling="default")),
    ("separate processes, no recording, chain SCHED_FIFO", dict(record=False, scheduling="auto")),
    ("control chain in one process, recording, SCHED_FIFO", dict(record=True, layout="chain")),
    ("composed (one process), no recording", dict(record=False, layout="composed")),
    ("composed (one process), recording", dict(record=True, layout="composed")),
)


def one_run(tmp: Path, k: int, **options) -> dict:
    opts = RunOptions(manoeuvre="j_turn", quiet=True, force=True, run_dir=str(tmp / f"run{k}"),
                      bag=str(tmp / f"bag{k}"), **options)
    run = GraphRun(opts, ROOT)
    result = run.run()
    result["realtime"] = run.realtime
    return result


def main() -> int:
    with tempfile.TemporaryDirectory(prefix="agv_bench_graph_") as tmp:
        k = 0
        for name, options in CONFIGS:
            rtf, cpu, realtime, steal = [], {}, False, []
            for _ in range(REPEATS):
                k += 1
                try:
                    result = one_run(Path(tmp), k, **options)
                except RunError as exc:
                    print(f"{name}: run failed: {exc}", file=sys.stderr)
                    return 1
                rtf.append(result["rtf"])
                steal.append(result["steal"])
                realtime = result["realtime"]
                for node, share in result["cpu_share"].items():
                    cpu.setdefault(node, []).append(share)
                print(f"  {name}: run {len(rtf)}/{REPEATS} real-time factor {rtf[-1]:.2f} (host steal "
                      f"{100 * steal[-1]:.0f} %)", flush=True)
            if options.get("scheduling") == "auto" and options.get("layout") != "composed" and not realtime:
                name += " (SCHED_FIFO not permitted: default priority)"
            shares = ", ".join(f"{n.replace('_node', '')} {100 * statistics.median(v):.0f} %"
                               for n, v in cpu.items())
            print(f"{name}: real-time factor median {statistics.median(rtf):.2f} (min {min(rtf):.2f}, "
                  f"max {max(rtf):.2f}, {REPEATS} runs; host steal {100 * min(steal):.0f}-{100 * max(steal):.0f} %); "
                  f"CPU {shares}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
