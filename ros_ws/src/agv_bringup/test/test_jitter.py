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
