"""The command latency recorder of the simulator and the bridge."""

import numpy as np
import pytest

from agv_common.latency import LatencyRecorder


def test_percentiles_and_max_of_known_latencies():
    rec = LatencyRecorder(keep=1000)
    values = np.linspace(0.0005, 0.0025, 101)          # 0.5 .. 2.5 ms
    for v in values:
        rec.add(float(v))
    p50, p99 = rec.percentiles_us(50, 99)
    assert p50 == 1500 and p99 == round(1e6 * np.percentile(values, 99))
    assert rec.summary() == dict(command_latency_p50_us=1500, command_latency_p99_us=p99, command_latency_max_us=2500)


def test_nothing_yet_reads_minus_one_and_the_max_outlives_the_window():
    rec = LatencyRecorder(keep=3)
    assert rec.summary() == dict(command_latency_p50_us=-1, command_latency_p99_us=-1, command_latency_max_us=-1)
    for v in (0.030, 0.001, 0.001, 0.001):                # the 30 ms outlier has left the window
        rec.add(v)
    assert rec.percentiles_us(99) == (1000,)
    assert rec.summary()["command_latency_max_us"] == 30000 and rec.count == 4


def test_an_answer_after_the_next_sample_counts_with_its_whole_latency():
    rec = LatencyRecorder(window=4)
    rec.sent(0, 10.0000)
    rec.sent(2_500_000, 10.0025)              # the next sample went out before the first's answer
    assert rec.answered(0, 10.0031)           # 3.1 ms: counted (it was dropped before)
    assert rec.answered(2_500_000, 10.0034)
    assert not rec.answered(2_500_000, 10.0040)        # answered twice: once
    rec.sent(5_000_000, 10.0050)
    rec.sent(5_000_000, 10.0060)              # offered again: latency from its first offer
    assert rec.answered(5_000_000, 10.0070)
    np.testing.assert_allclose(list(rec.values), [0.0031, 0.0009, 0.0020], atol=1e-9)
    for k in range(10):                       # only the newest ``window`` samples wait
        rec.sent(10_000_000 + k, 11.0 + k)
    assert not rec.answered(10_000_000, 20.0) and rec.answered(10_000_009, 20.5)
    assert rec.largest == pytest.approx(0.5)
