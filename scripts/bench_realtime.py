#!/usr/bin/env python3
"""Benchmark: the J-turn in realtime through the node graph, recorded, N times per configuration.

For each run it prints what the simulator counted and measured:
- samples late (stepped on an older command), missing (no command yet) and skipped (the timer
  fell behind by more than its catch-up);
- the command latency, from a sample's sensors going out to its command coming back, p50 / p99 /
  max;
- the DIA solve time p99 (from the bag);
- the safe holds the nodes counted (the goal: none, at the start or later);
- the host's steal time;
- the machine's own wake-up lateness during the run (agv_bringup.jitter: a probe per CPU above
  the chain's priority, waking every millisecond), so a late sample can be told from a stalled
  machine;
- the machine's speed before and after the run: how long a fixed loop of 10^7 Python additions
  takes in a process of its own (0.5-0.6 s on this VM when its host is quiet). A host that slows
  the vCPUs (a slow spell) shows there and not in the wake-ups: the probes need little CPU, the
  loop needs all of it;
- the late episodes from the simulator's per-sample timing (agv_bringup.timeline): how many, the
  longest, and whether they start at one phase of the second (the kernel's RT throttling). The
  timing plot of every run goes to runs/bench_realtime_<time>/ (AGV_BENCH_PLOTS=0: none).

Configurations: 400 Hz in separate processes (the default), with the control chain in one process,
all composed in one process, 800 Hz, 400 Hz beside a CPU hog (one busy process of our own at the
default priority, stopped by its PID at the end, also on an interrupt), and the hardware bridge
with the vehicle emulator in the simulator's place, its control chain in one process, and the
bridge in that process too (udp_multicast; its counts are the bridge's:
commands late, missing, slots without a SYNC, and SYNC to command). Run: scripts/agv bench realtime
(about 9 minutes; AGV_BENCH_REPEATS=N runs per configuration instead of 5; AGV_BENCH_CONFIGS=bridge
or any comma-separated words: only the configurations whose name has one of them).
"""

import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from agv_bringup import metrics, timeline
from agv_bringup.graph import GraphRun, RunError, RunInterrupted, RunOptions
from agv_bringup.jitter import JitterProbes
from agv_bringup.procstat import machine_speed
from agv_bringup.run_params import TIMING_LOG
from agv_common.latency import load_timeline

ROOT = Path(__file__).resolve().parent.parent
REPEATS = int(os.environ.get("AGV_BENCH_REPEATS", "5"))
PLOTS = os.environ.get("AGV_BENCH_PLOTS", "1") != "0"

CONFIGS = (
    ("400 Hz, separate processes", dict(), False),
    ("400 Hz, control chain in one process", dict(layout="chain"), False),
    ("400 Hz, composed (one process)", dict(layout="composed"), False),
    ("800 Hz, separate processes", dict(rate=800.0), False),
    ("800 Hz, control chain in one process", dict(rate=800.0, layout="chain"), False),
    ("400 Hz, separate processes, one CPU hog beside", dict(), True),
    ("400 Hz, control chain in one process, one CPU hog beside", dict(layout="chain"), True),
    ("400 Hz, hardware bridge + emulator, control chain in one process", dict(plant="bridge", layout="chain"), False),
    ("400 Hz, hardware bridge + emulator, the bridge and the chain in one process",
     dict(plant="bridge", layout="bridge_chain"), False),
)
ONLY = [w.strip() for w in os.environ.get("AGV_BENCH_CONFIGS", "").split(",") if w.strip()]


def chosen(configs=CONFIGS, only=ONLY) -> tuple:
    """The configurations whose name has one of the words of ``only`` (all when it is empty)."""
    return tuple(c for c in configs if not only or any(w in c[0] for w in only))


class CpuHog:
    """One busy-looping process of our own for the duration of a ``with`` block."""

    def __enter__(self):
        self.proc = subprocess.Popen([sys.executable, "-c", "while True: pass"], start_new_session=True)
        return self

    def __exit__(self, *exc):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
        self.proc.wait()
        return False


def one_run(tmp: Path, k: int, **options) -> dict:
    opts = RunOptions(manoeuvre="j_turn", mode="realtime", quiet=True, force=True, run_dir=str(tmp / f"run{k}"),
                      bag=str(tmp / f"bag{k}"), **options)
    before = machine_speed()
    with JitterProbes() as probes:
        result = GraphRun(opts, ROOT).run()
    after = machine_speed()
    c = result["plant_counts"]
    log = metrics.aligned(metrics.series_from_bag(result["bag"]))
    figures = metrics.summary(log, stopped_at_s=result.get("latched_stop_at_s"))
    timing = Path(result["run_dir"]) / TIMING_LOG
    tl = load_timeline(timing) if timing.exists() else None
    work = timeline.work_rate_of_run(tl, log) if tl is not None else None
    # the simulator's command latency, or the bridge's SYNC to command (it keeps no maximum)
    p50 = c.get("command_latency_p50_us", c.get("sync_to_command_p50_us", -1))
    p99 = c.get("command_latency_p99_us", c.get("sync_to_command_p99_us", -1))
    return dict(metrics.realtime_samples(c), p50=p50, p99=p99, max=c.get("command_latency_max_us", -1),
                dia_p99=figures.get("dia_solve_us_p99", float("nan")),
                position=figures["max_position_error_m"], steal=100.0 * result["steal"], machine=probes.summary(),
                holds=sum(result["safe_holds"].values()), speed=(before, after), latched=result["latched_stop"],
                timeline=tl, work=work)


def episodes_line(tl) -> str:
    """The late episodes of a run's per-sample timeline, as one line."""
    if tl is None:
        return "no per-sample timing"
    return "late episodes: " + timeline.episodes_text(timeline.figures(tl))


def main() -> int:
    """Round by round: each round runs every configuration once, so a stretch of time in which the
    machine itself stalls more (its wake-up counts say so) falls on every configuration alike."""
    # SIGTERM unwinds like SIGINT, so the hog and the run's nodes are stopped on the way out.
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    configs = chosen()
    if not configs:
        print(f"no configuration's name has any of {ONLY}: {', '.join(name for name, _, _ in CONFIGS)}")
        return 2
    shares = {name: [] for name, _, _ in configs}
    failed = dict.fromkeys(shares, 0)
    plots = ROOT / "runs" / time.strftime("bench_realtime_%Y%m%d-%H%M%S") if PLOTS else None
    with tempfile.TemporaryDirectory(prefix="agv_bench_realtime_") as tmp:
        k = 0
        for attempt in range(1, REPEATS + 1):
            for name, options, hog in configs:
                k += 1
                try:
                    if hog:
                        with CpuHog():
                            r = one_run(Path(tmp), k, **options)
                    else:
                        r = one_run(Path(tmp), k, **options)
                except RunInterrupted:             # Ctrl-C or SIGTERM: the benchmark stops, it is no failed run
                    raise
                except RunError as exc:            # measured too: the loop did not hold at this rate
                    failed[name] += 1
                    print(f"{name}, run {attempt}/{REPEATS} FAILED: {str(exc).splitlines()[0]}", flush=True)
                    continue
                shares[name].append(r["off_pct"])
                print(f"{name}, run {attempt}/{REPEATS}: late / missing / skipped {r['late']} / {r['missing']} / "
                      f"{r['skipped']} of {r['steps']} ({r['off_pct']:.2f} %); command latency p50 / p99 / max "
                      f"{r['p50']} / {r['p99']} / {r['max']} us; DIA solve p99 {r['dia_p99']:.0f} us; "
                      f"max position error {1000 * r['position']:.1f} mm; safe holds {r['holds']}; "
                      f"host steal {r['steal']:.0f} %", flush=True)
                if r["latched"]:                   # the vehicle side stopped the vehicle: that explains the error
                    print(f"    {r['latched']}", flush=True)
                print(f"    the machine's own wake-ups meanwhile: {r['machine']}; its speed (a fixed loop) "
                      f"{r['speed'][0]:.2f} s before, {r['speed'][1]:.2f} s after", flush=True)
                print(f"    {episodes_line(r['timeline'])}", flush=True)
                if r["work"] is not None:
                    print(f"    DIA time per Newton iteration: {timeline.work_rate_text(r['work'])}", flush=True)
                if plots is not None and r["timeline"] is not None:
                    png = timeline.plot(r["timeline"], plots / f"run{k:02d}_timing.png",
                                        title=f"{name}, run {attempt}: {r['off_pct']:.2f} % late, missing or skipped")
                    print(f"    timing plot {png}", flush=True)
    print("summary:")
    for name, values in shares.items():
        if values:
            print(f"  {name}: late + missing + skipped median {statistics.median(values):.2f} %, range "
                  f"{min(values):.2f}-{max(values):.2f} % (target < 0.1 %, < 1 % with a hog); "
                  f"{failed[name]} of {REPEATS} runs failed", flush=True)
        else:
            print(f"  {name}: every run failed", flush=True)
    return 1 if any(failed.values()) else 0


if __name__ == "__main__":
    sys.exit(main())
