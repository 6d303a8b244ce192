"""The command latency recorder of the simulator and the bridge."""

import numpy as np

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
