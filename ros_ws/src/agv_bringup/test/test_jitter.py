"""The machine's wake-up probe (agv_bringup.jitter): it counts what it is told to count, and its
processes are gone after the block."""

import os
import time

import pytest

from agv_bringup import jitter


def test_probe_counts_every_wakeup_and_orders_its_thresholds():
    r = jitter.probe(0.2, period=0.002)
    assert 95 <= r["wakeups"] <= 101
    assert r["max_us"] >= 0 and r["over_500_us"] >= r["over_1000_us"] >= r["over_2000_us"]


def test_probes_report_per_cpu_and_leave_nothing_behind():
    with jitter.JitterProbes() as probes:
        time.sleep(1.5)
        pids = [p.pid for p in probes.procs.values()]
    assert set(probes.results) == set(probes.procs)
    for r in probes.results.values():
        assert r["wakeups"] >= 900          # a full second at 1 kHz at least
    for pid in pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    assert "wake-ups over 1 ms" in probes.summary()


def test_merge_of_no_seconds_reads_empty():
    assert jitter._merge([])["wakeups"] == 0


def test_probes_whose_parent_is_killed_leave_too():
    """A benchmark killed with SIGKILL (no __exit__) leaves no probe running for its hour: each
    probe dies with the process that started it (parent-death signal)."""
    import signal
    import subprocess
    import sys
    code = ("import sys, time\nfrom agv_bringup import jitter\np = jitter.JitterProbes().__enter__()\n"
            "print(' '.join(str(q.pid) for q in p.procs.values()), flush=True)\ntime.sleep(60)\n")
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        pids = [int(v) for v in parent.stdout.readline().split()]
        assert pids
        time.sleep(0.5)
        parent.send_signal(signal.SIGKILL)
        parent.wait()
        deadline = time.monotonic() + 5.0
        alive = pids
        while alive and time.monotonic() < deadline:
            time.sleep(0.05)
            alive = [pid for pid in pids if _alive(pid)]
        assert not alive, alive
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()
        for pid in pids if "pids" in dir() else []:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


def _alive(pid: int) -> bool:
    """True while ``pid`` runs (a zombie of a parent that is gone is reaped by init)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False
