"""Per-hop latency of a node's subscriptions: the DDS reception time of each message minus its
source time (both stamped by DDS from the system clock: the writer's when it wrote the sample, the
reader's when the sample arrived, before the executor takes it), per topic.

On one machine both stamps come from the same clock; across two machines the figure is only as good
as their clock synchronisation (chrony or PTP: docs/two_machines.md). It is switched on for a run by
``AGV_MEASURE_HOPS=1`` (``scripts/agv run --split`` does): rclpy's EventsExecutor of Jazzy cannot
hand a callback the message info, so the nodes then spin on the SingleThreadedExecutor
(agv_common.node.make_executor).
"""

from __future__ import annotations

import os

import numpy as np

ENV = "AGV_MEASURE_HOPS"


def enabled() -> bool:
    return os.environ.get(ENV, "") == "1"


class HopMeter:
    """Latencies per topic, the newest ``window`` of each kept for the percentiles."""

    def __init__(self, window: int = 4000):
        self.window = window
        self._lat: dict[str, np.ndarray] = {}
        self._n: dict[str, int] = {}
        self._max: dict[str, int] = {}

    def add(self, topic: str, source_ns: int, received_ns: int) -> None:
        buf = self._lat.get(topic)
        if buf is None:
            buf = self._lat[topic] = np.zeros(self.window, np.int64)
            self._n[topic] = 0
            self._max[topic] = 0
        d = received_ns - source_ns
        buf[self._n[topic] % self.window] = d
        self._n[topic] += 1
        if d > self._max[topic]:
            self._max[topic] = d

    def stats_us(self, topic: str) -> tuple:
        """(p50, p99, max) in microseconds over the window (max over every message)."""
        n = self._n[topic]
        lat = self._lat[topic][:min(n, self.window)]
        p50, p99 = np.percentile(lat, (50, 99))
        return round(p50 * 1e-3, 1), round(p99 * 1e-3, 1), round(self._max[topic] * 1e-3, 1)

    def summary(self) -> str:
        """'topic=p50/p99/max;...' in microseconds (a diagnostic value)."""
        return ";".join(f"{t}=" + "/".join(str(v) for v in self.stats_us(t)) for t in sorted(self._lat))


def parse_summary(text: str) -> dict:
    """{topic: (p50, p99, max)} from :meth:`HopMeter.summary`."""
    out = {}
    for item in filter(None, text.split(";")):
        topic, _, values = item.partition("=")
        out[topic] = tuple(float(v) for v in values.split("/"))
    return out


def meter_of(node) -> HopMeter:
    meter = getattr(node, "_agv_hop_meter", None)
    if meter is None:
        meter = node._agv_hop_meter = HopMeter()
    return meter
