"""Command latency of a realtime loop, as the vehicle side sees it: from the moment a sample's
sensors went out (the simulator's publication, the bridge's SYNC) to the moment the command that
answers that sample came back. No ROS; the simulator and the CANopen bridge keep one each."""

from __future__ import annotations

from collections import OrderedDict, deque

import numpy as np


class LatencyRecorder:
    """The newest ``keep`` latencies [s] and the largest of all. ``sent``/``answered`` pair a
    sample with its answer by the sample's stamp, over the newest ``window`` samples sent: a
    command that comes after the next sample went out still counts, with its whole latency (the
    tail that matters), and a sample answered twice counts once."""

    def __init__(self, keep: int = 100_000, window: int = 64):
        self.values: deque = deque(maxlen=keep)
        self.largest = 0.0
        self.count = 0
        self.window = window
        self._sent: OrderedDict = OrderedDict()      # stamp -> wall time it went out [s]

    def sent(self, stamp: int, now: float) -> None:
        """Sample ``stamp`` went out at wall time ``now`` [s] (a sample sent again keeps its first time)."""
        if stamp in self._sent:
            return
        self._sent[stamp] = now
        while len(self._sent) > self.window:
            self._sent.popitem(last=False)

    def answered(self, stamp: int, now: float) -> bool:
        """The answer to sample ``stamp`` came at wall time ``now``: its latency is kept; False
        when the sample is not (or no longer) waiting for its answer."""
        sent = self._sent.pop(stamp, None)
        if sent is None:
            return False
        self.add(now - sent)
        return True

    def add(self, seconds: float) -> None:
        self.values.append(seconds)
        self.largest = max(self.largest, seconds)
        self.count += 1

    def percentiles_us(self, *percent: float) -> tuple:
        """The percentiles ``percent`` of the kept latencies [us, rounded] (-1 each: none yet)."""
        if not self.values:
            return tuple(-1 for _ in percent)
        return tuple(int(round(1e6 * v)) for v in np.percentile(np.fromiter(self.values, float), percent))

    def summary(self) -> dict:
        """p50, p99 and max [us] (-1: none yet), for a diagnostic's values."""
        p50, p99 = self.percentiles_us(50, 99)
        return dict(command_latency_p50_us=p50, command_latency_p99_us=p99,
                    command_latency_max_us=int(round(1e6 * self.largest)) if self.count else -1)
