"""Stamps as untrusted input: the window a node accepts its input stamps in (no ROS).

A node's notion of *now* is the newest stamp it has accepted (sim time starts at 0 in both time
modes, so before the first message it is 0 at the node's start). A stamp is accepted when it lies in

    [now - behind_samples * dt,  now + ahead_samples * dt + max_time_rate * (wall time since now)]

The forward bound grows with the wall time that passed since ``now`` was last advanced, by at most
``max_time_rate`` seconds of stamp time per second of wall time: a realtime stream that resumes
after its node was stopped for a while is accepted, one message stamped in the far future (a year
ahead, a clock of another epoch) is not, and it never becomes the new time base. Anything outside
is counted by reason and topic; the caller logs (throttled) and diagnoses.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable

PAST = "past"
FUTURE = "future"


@dataclass
class StampWindow:
    """The accepted stamp window of one node (every input of the node shares its ``now``)."""

    period_ns: int
    behind_samples: int = 40
    ahead_samples: int = 8
    max_time_rate: float = 20.0
    clock_ns: Callable[[], int] = time.monotonic_ns
    now_ns: int = 0
    rejected: Counter = field(default_factory=Counter)    # (topic, reason) -> count

    def __post_init__(self) -> None:
        if self.period_ns <= 0 or self.behind_samples < 0 or self.ahead_samples < 0 or self.max_time_rate < 0:
            raise ValueError("stamp window needs a positive period and non-negative bounds")
        self._behind_ns = self.behind_samples * self.period_ns
        self._ahead_ns = self.ahead_samples * self.period_ns
        self._since_ns = self.clock_ns()        # wall time ``now_ns`` was set

    def bounds(self) -> tuple[int, int]:
        """The accepted stamps [lo, hi] at this moment."""
        elapsed = max(self.clock_ns() - self._since_ns, 0)
        return self.now_ns - self._behind_ns, self.now_ns + self._ahead_ns + int(self.max_time_rate * elapsed)

    def check(self, stamp_ns: int) -> str | None:
        """None when ``stamp_ns`` is inside the window, else ``PAST`` or ``FUTURE``."""
        if stamp_ns < self.now_ns - self._behind_ns:
            return PAST
        if stamp_ns > self.now_ns + self._ahead_ns:     # the cheap test first; the wall clock only here
            if stamp_ns > self.bounds()[1]:
                return FUTURE
        return None

    def admit(self, topic: str, stamp_ns: int) -> str | None:
        """Check ``stamp_ns`` and, when accepted, advance ``now``; returns the rejection reason."""
        reason = self.check(stamp_ns)
        if reason is not None:
            self.rejected[(topic, reason)] += 1
            return reason
        if stamp_ns > self.now_ns:
            self.now_ns = stamp_ns
            self._since_ns = self.clock_ns()
        return None

    def total_rejected(self) -> int:
        return sum(self.rejected.values())

    def counts(self) -> dict:
        """{'<reason>_stamps': n} summed over topics (for a node's diagnostics)."""
        out = {f"{PAST}_stamps": 0, f"{FUTURE}_stamps": 0}
        for (_, reason), n in self.rejected.items():
            out[f"{reason}_stamps"] += n
        return out

    def describe(self, stamp_ns: int, reason: str) -> str:
        lo, hi = self.bounds()
        return (f"stamp {stamp_ns * 1e-9:.4f} s is in the {reason} (accepted {lo * 1e-9:.4f} .. "
                f"{hi * 1e-9:.4f} s)")
