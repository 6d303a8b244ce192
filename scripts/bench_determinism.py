#!/usr/bin/env python3
"""Benchmark: are lockstep runs of the node graph repeatable to the bit?

Runs the lane change in lockstep (one process per node, real DDS, recording) N times (20 by
default, AGV_BENCH_REPEATS=N to change it) and compares what each bag holds on
/agv/actuator_command: the serialized bytes of every command, in stamp order. A run passes when
its commands start at t = 0, have every sample up to the end (no gap, no two different commands
for one stamp; a command resent unchanged for a sample offered again counts once) and are
byte-for-byte the commands of the first run.

Realtime runs cannot be bit-identical (the wall clock paces them), so the same lane change is then
run M times in realtime (10 by default, AGV_BENCH_REALTIME_REPEATS=M): each must complete without a
safe hold (in particular none at the start). Plant stops (a command older than the 4-sample
timeout) and samples the simulator skipped on a late tick are counted and printed too: they
measure the machine's real-time margin (a separate matter), not a start-up fault. Prints one line
per run and a verdict; exits 1 when a lockstep run differs or fails, or a realtime run fails or
holds.
Run: scripts/agv bench determinism   (about 6 minutes on 2 cores)
"""

import hashlib
import os
import sys
import tempfile
import time
from pathlib import Path

from agv_bringup.bag import header_stamp_ns, open_bag
from agv_bringup.graph import GraphRun, RunError, RunOptions

ROOT = Path(__file__).resolve().parent.parent
REPEATS = int(os.environ.get("AGV_BENCH_REPEATS", "20"))
REALTIME_REPEATS = int(os.environ.get("AGV_BENCH_REALTIME_REPEATS", "10"))
MANOEUVRE = "lane_change"
TOPIC = "/agv/actuator_command"


def commands(bag: Path) -> dict[int, bytes]:
    """{stamp [ns]: serialized command} of the bag; a stamp seen twice maps to None."""
    from rosbags.rosbag2 import Reader
    open_bag(bag)
    out: dict[int, bytes] = {}
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == TOPIC]
        for _, _, raw in reader.messages(connections=conns):
            stamp = header_stamp_ns(bytes(raw))
            # A sample the simulator offered again gets the same command again (the servos resend
            # it): the same bytes twice are one command; different bytes for one stamp are a fault.
            out[stamp] = bytes(raw) if stamp not in out or out[stamp] == bytes(raw) else None
    return out


def coverage(cmds: dict, sample_ns: int) -> str:
    """'' when the commands hold every sample from t = 0 once, else what is wrong."""
    stamps = sorted(cmds)
    if not stamps:
        return "no commands"
    if stamps[0] != 0:
        return f"first command at t = {stamps[0] * 1e-9:.4f} s, not 0"
    dup = [s for s, v in cmds.items() if v is None]
    if dup:
        return f"{len(dup)} stamps with two different commands (first t = {min(dup) * 1e-9:.4f} s)"
    expected = stamps[-1] // sample_ns + 1
    if len(stamps) != expected or any(s % sample_ns for s in stamps):
        return f"{expected - len(stamps)} samples missing between 0 and {stamps[-1] * 1e-9:.4f} s"
    return ""


def digest(cmds: dict) -> str:
    h = hashlib.sha256()
    for s in sorted(cmds):
        h.update(cmds[s])
    return h.hexdigest()[:16]


def realtime_runs(tmp: Path) -> int:
    """The realtime repeats; returns how many completed without a safe hold."""
    from agv_bringup.faults import diagnostics_counters, path_error, plant_stop_sample
    from agv_bringup.metrics import recorder_report
    clean = stops = unanswered = 0
    for k in range(1, REALTIME_REPEATS + 1):
        bag, run_dir = Path(tmp) / f"rt_bag{k}", Path(tmp) / f"rt_run{k}"
        opts = RunOptions(manoeuvre=MANOEUVRE, mode="realtime", quiet=True, force=True, bag=str(bag),
                          run_dir=str(run_dir))
        try:
            result = GraphRun(opts, ROOT).run()
        except RunError as exc:
            print(f"realtime run {k:2d}/{REALTIME_REPEATS}: FAILED: {str(exc).splitlines()[0]}", flush=True)
            continue
        holds = sum(result["safe_holds"].values())
        stop = plant_stop_sample(run_dir, 0.0)
        missing = sum(r["missing"] for r in recorder_report(bag).values())
        err = path_error(bag, MANOEUVRE)
        plant = diagnostics_counters(bag).get("agv_plant_sim", {})
        ok = holds == 0
        clean += ok
        print(f"realtime run {k:2d}/{REALTIME_REPEATS}: safe holds {holds}, plant stop "
              f"{'none' if stop is None else f'at t = {stop[0]:.4f} s'}, {missing} samples missing in the bag "
              f"(plant: {plant.get('overruns', 0):.0f} overruns, {plant.get('late', 0):.0f} late commands), "
              f"path error {err:.3f} m: {'no safe hold' if ok else 'SAFE HOLDS'}", flush=True)
        stops += stop is not None
        unanswered += missing > 0
    print(f"{MANOEUVRE}, realtime: {clean} of {REALTIME_REPEATS} runs completed without a safe hold; "
          f"{stops} with a plant stop, {unanswered} with samples missing (real-time margin)", flush=True)
    return clean


def main() -> int:
    from agv_vehicle import load_vehicle_params
    sample_ns = round(1e9 / load_vehicle_params().control.sample_rate)
    reference = None
    identical = 0
    with tempfile.TemporaryDirectory(prefix="agv_bench_determinism_") as tmp:
        for k in range(1, REPEATS + 1):
            bag = Path(tmp) / f"bag{k}"
            opts = RunOptions(manoeuvre=MANOEUVRE, quiet=True, force=True, bag=str(bag),
                              run_dir=str(Path(tmp) / f"run{k}"))
            t0 = time.monotonic()
            try:
                result = GraphRun(opts, ROOT).run()
            except RunError as exc:
                print(f"run {k:2d}/{REPEATS}: FAILED: {str(exc).splitlines()[0]}", flush=True)
                continue
            cmds = commands(bag)
            problem = coverage(cmds, sample_ns)
            d = digest({s: v for s, v in cmds.items() if v is not None})
            if reference is None and not problem:
                reference = (d, cmds)
            first_diff = ""
            if not problem and d != reference[0]:
                diff = [s for s in sorted(set(cmds) | set(reference[1])) if cmds.get(s) != reference[1].get(s)]
                first_diff = f"differs from run 1 in {len(diff)} commands, first at t = {diff[0] * 1e-9:.4f} s"
            same = not problem and not first_diff
            identical += same
            print(f"run {k:2d}/{REPEATS}: {len(cmds)} commands, sha256 {d}, RTF {result['rtf']:.2f}, "
                  f"{time.monotonic() - t0:.1f} s wall, safe holds {sum(result['safe_holds'].values())}: "
                  f"{'identical' if same else problem or first_diff}", flush=True)
        clean_realtime = realtime_runs(Path(tmp))
    print(f"{MANOEUVRE}, lockstep: {identical} of {REPEATS} runs bit-identical on {TOPIC}, each with every "
          f"sample from t = 0", flush=True)
    return 0 if identical == REPEATS and clean_realtime == REALTIME_REPEATS else 1


if __name__ == "__main__":
    sys.exit(main())
