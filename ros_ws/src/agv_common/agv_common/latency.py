"""Command latency of a realtime loop, as the vehicle side sees it: from the moment a sample's
sensors went out (the simulator's publication, the bridge's SYNC) to the moment the command that
answers that sample came back. No ROS; the simulator and the CANopen bridge keep one each."""

from __future__ import annotations

import math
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


class SampleTimeline:
    """Sample by sample, a realtime run's timing for a plot or a later look: when sample k's sensors
    went out, when the command answering it came back (NaN: never) and whether the step from k had
    to take an older, held command (late). A vehicle side whose sensors take a while to come (the
    bridge: SYNC out, then the drives' answers) also marks when the sample's messages were
    published, which splits the latency into the vehicle's part and the control chain's. Sample k
    is row k (stamp k * sample period): nothing to look up. The rows grow by doubling up to
    ``max_samples`` (4 MB a million samples; at 400 Hz about 42 minutes); later samples are counted
    in ``dropped`` only."""

    def __init__(self, sample_time: float, max_samples: int = 1_000_000, label: str = "sensors out to command"):
        """``label`` names the latency measured (the plot's axis)."""
        self.sample_time = float(sample_time)
        self.label = label
        self.max_samples = int(max_samples)
        self.count = 0                       # rows in use (the highest sample seen + 1)
        self.saved = False                   # save_once has written the rows
        self.dropped = 0                     # samples beyond max_samples, not kept
        self._alloc(min(4096, self.max_samples))

    def _alloc(self, n: int) -> None:
        old = getattr(self, "sent_s", None)
        sent, published, answered = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
        late = np.zeros(n, bool)
        if old is not None:
            m = len(old)
            sent[:m], published[:m], answered[:m], late[:m] = self.sent_s, self.published_s, self.answered_s, self.late
        self.sent_s, self.published_s, self.answered_s, self.late = sent, published, answered, late

    def _row(self, k: int) -> int:
        """Row of sample ``k``, -1 when it is not kept (negative, or beyond max_samples)."""
        if k < 0:
            return -1
        if k >= len(self.sent_s):
            if k >= self.max_samples:
                self.dropped += 1
                return -1
            self._alloc(min(self.max_samples, max(2 * len(self.sent_s), k + 1)))
        self.count = max(self.count, k + 1)
        return k

    def sent(self, k: int, now: float) -> None:
        """Sample ``k``'s sensors went out at wall time ``now`` [s] (a sample sent again keeps its first time)."""
        i = self._row(k)
        if i >= 0 and math.isnan(self.sent_s[i]):
            self.sent_s[i] = now

    def published(self, k: int, now: float) -> None:
        """Sample ``k``'s messages went out to the control chain at ``now`` [s] (the first time counts)."""
        i = self._row(k)
        if i >= 0 and math.isnan(self.published_s[i]):
            self.published_s[i] = now

    def answered(self, k: int, now: float) -> None:
        """The command answering sample ``k`` came at ``now`` [s] (the first answer counts)."""
        i = self._row(k)
        if i >= 0 and math.isnan(self.answered_s[i]):
            self.answered_s[i] = now

    def mark_late(self, k: int) -> None:
        """Sample ``k`` ran on an older, held command: its own came after the next sample began (or never)."""
        i = self._row(k)
        if i >= 0:
            self.late[i] = True

    def save(self, path) -> None:
        """The rows as an .npz: sample_time [s], sent_s, published_s and answered_s (monotonic wall
        time [s], NaN where none), late (bool), dropped (samples not kept), label."""
        n = self.count
        np.savez(path, sample_time=self.sample_time, sent_s=self.sent_s[:n], published_s=self.published_s[:n],
                 answered_s=self.answered_s[:n], late=self.late[:n], dropped=self.dropped, label=self.label)


    def save_once(self, path, log) -> None:
        """:meth:`save` the first time only (the end of a run, or a node stopping before it), said
        on ``log`` (a node's logger: ``info``/``error``); a failed write is said, not raised: the
        run's own outcome stands."""
        if self.saved:
            return
        self.saved = True
        try:
            self.save(path)
            log.info(f"realtime timing of {self.count} samples in {path}")
        except OSError as exc:
            log.error(f"could not write the timing log {path}: {exc}")


def load_timeline(path) -> dict:
    """A saved :class:`SampleTimeline` as arrays: the saved fields plus ``latency_s`` (answered
    - sent, NaN where either is missing), ``vehicle_s`` (published - sent) and ``chain_s``
    (answered - published), and ``wall_s`` (the time each sample went out, from the first that
    did). A vehicle side that does not mark its publishing (the simulator publishes as it sends)
    has published_s = sent_s."""
    with np.load(path) as f:
        out = {k: f[k] for k in f.files}
    out["sample_time"] = float(out["sample_time"])
    out["label"] = str(out.get("label", "sensors out to command"))
    out["latency_s"] = out["answered_s"] - out["sent_s"]
    published = out.get("published_s")
    if published is None or not np.isfinite(published).any():
        published = out["published_s"] = out["sent_s"].copy()
    out["vehicle_s"] = published - out["sent_s"]
    out["chain_s"] = out["answered_s"] - published
    sent = out["sent_s"]
    first = sent[np.isfinite(sent)]
    out["wall_s"] = sent - (first[0] if len(first) else 0.0)
    return out
