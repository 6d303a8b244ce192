"""The per-hop latency meter (agv_common.hops) and the run's hop table, without DDS: percentiles
against known latencies, the window, the summary's round trip, which hops cross the link."""

import numpy as np
import pytest

from agv_bringup.hop_report import format_rows, hop_rows
from agv_common.hops import HopMeter, parse_summary


def test_percentiles_of_known_latencies_and_the_window():
    meter = HopMeter(window=1000)
    for k in range(1000):                    # 1..1000 us
        meter.add("/a", 10_000, 10_000 + (k + 1) * 1000)
    p50, p99, mx = meter.stats_us("/a")
    assert p50 == pytest.approx(np.percentile(np.arange(1, 1001), 50), abs=0.1)
    assert p99 == pytest.approx(np.percentile(np.arange(1, 1001), 99), abs=0.1) and mx == 1000.0
    for _ in range(1000):                    # the window keeps the newest: 5 us each
        meter.add("/a", 0, 5000)
    p50, p99, mx = meter.stats_us("/a")
    assert p50 == p99 == 5.0 and mx == 1000.0        # the max is over every message
    meter.add("/b", 0, 250_000)
    assert parse_summary(meter.summary()) == {"/a": (5.0, 5.0, 1000.0), "/b": (250.0, 250.0, 250.0)}


def test_a_hop_crosses_the_link_when_its_publisher_is_on_the_other_host():
    links = {"estimator_node": {("/agv/state_estimate", ">"): 1, ("/agv/imu", "<"): 1},
             "plant_sim_node": {("/agv/imu", ">"): 1},
             "dia_node": {("/agv/state_estimate", "<"): 1}}
    hops = {"dia_node": "/agv/state_estimate=200.0/2000.0/5000.0", "estimator_node": "/agv/imu=100.0/900.0/1000.0"}
    host_of = {"estimator_node": "vehicle", "plant_sim_node": "vehicle", "dia_node": "desk"}
    rows = hop_rows(hops, links, host_of)
    assert [(h.topic, h.publisher, h.subscriber, h.crosses_link) for h in rows] == [
        ("/agv/imu", "plant_sim_node", "estimator_node", False),
        ("/agv/state_estimate", "estimator_node", "dia_node", True)]
    assert rows[1].p50_us == 200.0 and rows[1].p99_us == 2000.0 and rows[1].max_us == 5000.0
    lines = format_rows(rows, host_of)
    assert "vehicle -> desk" in lines[2] and "(across the link)" in lines[2] and "across" not in lines[1]
