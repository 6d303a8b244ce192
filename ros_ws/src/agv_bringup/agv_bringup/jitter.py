"""The machine's own wake-up lateness, beside a realtime run (no ROS): what a thread of the control
chain's priority gets from this machine's scheduler when it asks to wake at a given time.

One probe process per CPU, pinned to it, under SCHED_FIFO one above the chain when permitted,
wakes every millisecond at an absolute time and records how late it woke. A virtual machine's
host can hold a vCPU for milliseconds; a chain that needs 0.9 ms of a 2.5 ms sample then misses its
deadline whatever the software does. ``scripts/agv bench realtime`` prints these counts beside
each run, so a late sample can be told apart from a stalled machine.

Run alone: ``python -m agv_bringup.jitter --seconds 10`` (prints one JSON line per CPU).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time

from agv_common.supervision import die_with_parent

from .scheduling import CHAIN_PRIORITY

THRESHOLDS_US = (500, 1000, 2000)


def probe(seconds: float, period: float = 0.001) -> dict:
    """Wake every ``period`` for ``seconds`` at absolute times; the lateness of each wake-up."""
    late = []
    start = time.monotonic()
    target = start
    while target - start < seconds:
        target += period
        delay = target - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        late.append(time.monotonic() - target)
    late_us = sorted(1e6 * max(v, 0.0) for v in late)
    n = len(late_us)
    out = {"wakeups": n, "max_us": round(late_us[-1]) if n else -1,
           "p99_9_us": round(late_us[min(n - 1, int(0.999 * n))]) if n else -1}
    for thr in THRESHOLDS_US:
        out[f"over_{thr}_us"] = sum(1 for v in late_us if v > thr)
    return out


class JitterProbes:
    """One probe process per CPU for a ``with`` block (killed by PID on the way out, also on an
    error); ``results`` holds {cpu: probe()} once the block ends."""

    def __init__(self, seconds_max: float = 3600.0):
        self.seconds_max = seconds_max
        self.procs: dict[int, subprocess.Popen] = {}
        self.results: dict[int, dict] = {}

    def __enter__(self):
        cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else [0]
        for cpu in cpus:
            self.procs[cpu] = subprocess.Popen(
                [sys.executable, "-m", "agv_bringup.jitter", "--cpu", str(cpu), "--seconds", str(self.seconds_max),
                 "--until-signal", "--parent", str(os.getpid())], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                text=True,
                start_new_session=True)
        return self

    def __exit__(self, *exc):
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGUSR1)       # report and leave
        for cpu, proc in self.procs.items():
            try:
                out, _ = proc.communicate(timeout=5.0)
                self.results[cpu] = json.loads(out.strip().splitlines()[-1])
            except (subprocess.TimeoutExpired, ValueError, IndexError):
                proc.kill()
                proc.wait()
        return False

    def summary(self) -> str:
        """'CPU 0: 3 wake-ups over 1 ms (max 1.7 ms); CPU 1: ...' ('' when none measured)."""
        return "; ".join(f"CPU {cpu}: {r['over_1000_us']} of {r['wakeups']} wake-ups over 1 ms, "
                         f"{r['over_2000_us']} over 2 ms (max {r['max_us'] / 1000:.1f} ms)"
                         for cpu, r in sorted(self.results.items()))


class _Stop(Exception):
    pass


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="agv_bringup.jitter", description=__doc__.splitlines()[0])
    ap.add_argument("--cpu", type=int, default=None, help="pin to this CPU")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--until-signal", action="store_true", help="stop at SIGUSR1 (or after --seconds)")
    ap.add_argument("--parent", type=int, default=None,
                    help="exit when this process dies (the one that started the probe: a killed benchmark "
                         "leaves no probe running for the rest of its --seconds)")
    args = ap.parse_args(argv)
    if args.parent is not None:
        die_with_parent(args.parent, "the probe's parent")
    cpus = [args.cpu] if args.cpu is not None else sorted(os.sched_getaffinity(0))
    if len(cpus) > 1:      # one process per CPU: each pinned
        with JitterProbes() as probes:
            time.sleep(args.seconds)
        for cpu, r in sorted(probes.results.items()):
            print(json.dumps({"cpu": cpu, **r}))
        return 0
    os.sched_setaffinity(0, {cpus[0]})
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(CHAIN_PRIORITY + 5))
    except (OSError, AttributeError):
        pass                               # measured at normal priority then
    if args.until_signal:
        def stop(signum, frame):
            raise _Stop

        signal.signal(signal.SIGUSR1, stop)
        chunk = []
        try:
            while True:
                chunk.append(probe(1.0))
        except _Stop:
            pass
        print(json.dumps(_merge(chunk)), flush=True)
        return 0
    print(json.dumps(probe(args.seconds)), flush=True)
    return 0


def _merge(chunks: list) -> dict:
    """The probes of consecutive seconds as one (the p99.9 of the worst second)."""
    if not chunks:
        return {"wakeups": 0, "max_us": -1, "p99_9_us": -1, **{f"over_{t}_us": 0 for t in THRESHOLDS_US}}
    out = {"wakeups": sum(c["wakeups"] for c in chunks), "max_us": max(c["max_us"] for c in chunks),
           "p99_9_us": max(c["p99_9_us"] for c in chunks)}
    for t in THRESHOLDS_US:
        out[f"over_{t}_us"] = sum(c[f"over_{t}_us"] for c in chunks)
    return out


if __name__ == "__main__":
    sys.exit(main())
