"""Load shedding for a realtime control loop (pure Python, no ROS).

In a realtime run the vehicle side steps on the wall clock and needs each sample's command within
one sample period of its sensors. When the control chain falls behind (a stall of the machine, a
CPU that is short of time for a while, or a rate the chain cannot keep), every sample still
waiting is answered late, and so is every sample after it until the backlog is gone. At a rate
the chain cannot keep, the backlog never goes and the vehicle side stops after a few stale
samples.

:class:`LateSampleShedder` lets the expensive stage (the DIA and, behind it, the servos) skip a
sample that is already late when its inputs reach it, so that the next one is answered on time.
The estimator still takes every sample, so the state estimate keeps all the data.

How late a sample is: the sample's stamp is the vehicle side's sample time, the arrival is this
process's monotonic clock, and the offset between the two clocks is not known. The shedder keeps
the smallest ``arrival - stamp`` seen as the delivery of a sample that waited for nothing. A
sample is late by how much its own exceeds that. A sample later than ``budget_samples`` sample
periods is shed. The exception is the sample after a shed one, which is always computed
(``max_in_a_row``).

The smallest delay is kept for the whole run, not for a sliding window: under a load the chain
cannot carry, no sample comes without waiting any more, and a window would learn the backlog as
the normal delay and let it grow. The clock offset can move, though: a vehicle side that skipped
slots has stamps that fall behind the wall clock. Then no sample is on time any more, although
every other one is shed, while under overload with shedding the computed ones come on time. So
after ``relearn_after`` late samples in a row the shedder takes the smallest delay among them as
the new reference.

The first ``ignore_first`` samples are neither shed nor used for the reference. A realtime start
steps its first samples as their commands come (the vehicle side's lead-in, before its wall clock
starts): the vehicle side waits for each of those answers, so shedding one would stall it, and
their stamps are not on the wall clock's grid, so their delays would set a reference that every
later sample seems late against. The first sample after the lead-in finds the chain idle (it has
just answered the last one), so the reference starts right even when the chain is overloaded
from there on; a window that learnt it instead would learn a backlog as the normal delay.
"""

from __future__ import annotations

import collections
import math


class LateSampleShedder:
    """Decides per sample whether to compute it (``shed(stamp_ns, arrival_ns)`` False) or skip it.

    ``budget_samples`` <= 0 disables it: nothing is shed (lockstep runs, which must stay
    deterministic, and runs that want every sample computed whatever it costs)."""

    def __init__(self, sample_time_s: float, budget_samples: float, ignore_first: int = 8,
                 max_in_a_row: int = 1, relearn_after: int = 8):
        if not (math.isfinite(sample_time_s) and sample_time_s > 0.0):
            raise ValueError(f"sample time {sample_time_s} s must be finite and > 0")
        if not math.isfinite(budget_samples):
            raise ValueError(f"shedding budget {budget_samples} samples must be finite")
        if ignore_first < 0:
            raise ValueError(f"ignore_first {ignore_first} must be >= 0")
        if max_in_a_row < 1:
            raise ValueError("max_in_a_row must be >= 1 (0 would never shed: set the budget to 0)")
        if relearn_after < 2 * max_in_a_row:
            raise ValueError(f"relearn_after {relearn_after} must cover a shed sample and a computed one "
                             f"(>= {2 * max_in_a_row})")
        self.enabled = budget_samples > 0.0
        self.budget_ns = int(round(budget_samples * sample_time_s * 1e9))
        self.ignore_first = ignore_first
        self.max_in_a_row = max_in_a_row
        self.relearn_after = relearn_after
        self._recent: collections.deque = collections.deque(maxlen=relearn_after)   # the last delays
        self._late_in_a_row = 0
        self.reference_ns: int | None = None       # the smallest delay: a sample that waited for nothing
        self.in_a_row = 0           # samples shed in a row
        self.shed_count = 0         # samples shed so far
        self.seen = 0               # samples offered so far (the ignored first ones included)
        self.relearnt = 0           # times the reference was taken anew (the clock offset moved)
        self.worst_late_ns = 0      # the latest sample seen, shed or not [ns]
        self.last_late_ns = 0       # how late the last sample judged was [ns]

    def lateness_ns(self, stamp_ns: int, arrival_ns: int) -> int:
        """How much later than the fastest delivery this sample came [ns] (>= 0)."""
        delay = arrival_ns - stamp_ns
        self._recent.append(delay)
        if self.reference_ns is None or delay < self.reference_ns:
            self.reference_ns = delay
        late = delay - self.reference_ns
        if late <= self.budget_ns:
            self._late_in_a_row = 0
            return late
        self._late_in_a_row += 1
        if self._late_in_a_row >= self.relearn_after:
            # Not one sample on time, although every other one was shed: the offset moved.
            self.reference_ns = min(self._recent)
            self._late_in_a_row = 0
            self.relearnt += 1
            late = delay - self.reference_ns
        return late

    def shed(self, stamp_ns: int, arrival_ns: int) -> bool:
        """True: skip this sample (it came more than the budget late and the one before was
        computed)."""
        if not self.enabled:
            return False
        self.seen += 1
        if self.seen <= self.ignore_first:
            return False
        late = self.lateness_ns(stamp_ns, arrival_ns)
        self.last_late_ns = late
        if late > self.worst_late_ns:
            self.worst_late_ns = late
        if late > self.budget_ns and self.in_a_row < self.max_in_a_row:
            self.in_a_row += 1
            self.shed_count += 1
            return True
        self.in_a_row = 0
        return False
