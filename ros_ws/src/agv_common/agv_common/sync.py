"""Stamp-matching synchroniser for event-driven nodes (pure Python, no ROS).

Inputs arrive on several topics, each message tagged with an integer stamp [ns]. When every input
has a message with the same stamp, the set is released (newest first wins). Messages older than the
last released stamp are stale and dropped, as are messages that wait longer than ``max_age_ns`` of
stamp time for their partners or overflow the per-input queue. Every drop is counted per input and
reason, so a node can report what it lost.
"""

from __future__ import annotations

import collections
import math
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence


@dataclass
class DropCounts:
    stale: int = 0       # arrived with a stamp at or before the last matched stamp
    unmatched: int = 0   # partners never came within max_age_ns / the queue size
    duplicate: int = 0   # same stamp twice on one input (the newer replaced the older)

    @property
    def total(self) -> int:
        return self.stale + self.unmatched + self.duplicate


@dataclass
class StampSynchronizer:
    """Pairs messages of ``inputs`` by identical stamps and calls ``callback(stamp_ns, msgs)``."""

    inputs: Sequence[str]
    callback: Callable[[int, dict], Any]
    queue_size: int = 50
    max_age_ns: int = 1_000_000_000
    last_matched_ns: int | None = None
    matched: int = 0
    drops: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if len(set(self.inputs)) != len(self.inputs) or not self.inputs:
            raise ValueError(f"synchroniser inputs must be distinct and non-empty: {self.inputs}")
        if self.queue_size < 1:
            raise ValueError("queue_size must be >= 1")
        self._queues = {name: OrderedDict() for name in self.inputs}
        self.drops = {name: DropCounts() for name in self.inputs}

    def add(self, name: str, stamp_ns: int, msg: Any) -> bool:
        """Offer ``msg`` stamped ``stamp_ns`` on input ``name``; returns True when it completed a set."""
        if name not in self._queues:
            raise KeyError(f"unknown synchroniser input '{name}' (known: {list(self.inputs)})")
        if self.last_matched_ns is not None and stamp_ns <= self.last_matched_ns:
            self.drops[name].stale += 1
            return False
        queue = self._queues[name]
        if stamp_ns in queue:
            self.drops[name].duplicate += 1
        queue[stamp_ns] = msg
        if len(queue) > self.queue_size:
            queue.popitem(last=False)
            self.drops[name].unmatched += 1
        if all(stamp_ns in q for q in self._queues.values()):
            msgs = {n: q.pop(stamp_ns) for n, q in self._queues.items()}
            self._release(stamp_ns)
            self.callback(stamp_ns, msgs)
            return True
        self._expire(stamp_ns)
        return False

    def _release(self, stamp_ns: int) -> None:
        self.last_matched_ns = stamp_ns
        self.matched += 1
        for name, queue in self._queues.items():
            for old in [s for s in queue if s <= stamp_ns]:
                del queue[old]
                self.drops[name].unmatched += 1

    def _expire(self, newest_ns: int) -> None:
        for name, queue in self._queues.items():
            for old in [s for s in queue if newest_ns - s > self.max_age_ns]:
                del queue[old]
                self.drops[name].unmatched += 1

    def waiting(self, name: str, stamp_ns: int):
        """The message of input ``name`` waiting with ``stamp_ns`` (None if none); it stays."""
        return self._queues[name].get(stamp_ns)

    def take(self, name: str, stamp_ns: int):
        """Remove and return the message of input ``name`` waiting with ``stamp_ns`` (None if none)."""
        return self._queues[name].pop(stamp_ns, None)

    def skip(self, stamp_ns: int) -> None:
        """Give up on ``stamp_ns``: the node answered it without a full set (a safe hold). It and
        every older stamp are stale from now on; what waits for them is dropped as unmatched."""
        if self.last_matched_ns is None or stamp_ns > self.last_matched_ns:
            self.last_matched_ns = stamp_ns
        for name, queue in self._queues.items():
            for old in [s for s in queue if s <= stamp_ns]:
                del queue[old]
                self.drops[name].unmatched += 1

    def pending(self) -> dict:
        """Number of messages waiting per input."""
        return {n: len(q) for n, q in self._queues.items()}

    def total_dropped(self) -> int:
        return sum(d.total for d in self.drops.values())

    def summary(self) -> str:
        parts = [f"{n}: stale {d.stale}, unmatched {d.unmatched}, duplicate {d.duplicate}"
                 for n, d in self.drops.items()]
        return f"matched {self.matched}; dropped " + "; ".join(parts)


class StampedScales:
    """Estimates kept by stamp until a sample takes them (the friction estimate in the DIA, per
    axle, and in the trajectory node, for the whole vehicle): a scalar or an array, refused when a
    value is outside ``bounds`` or not finite."""

    def __init__(self, bounds: tuple, maxlen: int = 4000):
        self.bounds = bounds
        self.values: collections.deque = collections.deque(maxlen=maxlen)

    def add(self, stamp_ns: int, value) -> str | None:
        """Keep ``value`` (a scalar or a sequence); the reason when it is refused."""
        lo, hi = self.bounds
        sequence = hasattr(value, "__len__")
        values = [float(v) for v in value] if sequence else [float(value)]
        if not values or not all(math.isfinite(v) and lo <= v <= hi for v in values):
            return f"friction scale {value} outside [{lo}, {hi}]"
        self.values.append((stamp_ns, tuple(values) if sequence else values[0]))
        return None

    def newest_up_to(self, stamp_ns: int):
        """The newest value stamped at or before ``stamp_ns`` (None: none); it and older ones go."""
        newest = None
        while self.values and self.values[0][0] <= stamp_ns:
            newest = self.values.popleft()[1]
        return newest

    def __len__(self) -> int:
        return len(self.values)
