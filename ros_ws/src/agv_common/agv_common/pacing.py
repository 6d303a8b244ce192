"""Lockstep pacing by the recorder (no ROS): the producer of the samples (the simulator) does not
run further ahead of what the recorder has received than its window.

In lockstep the graph runs as fast as its slowest node on the critical path, and the recorder is
not on that path. When it falls behind, its deliveries queue in its process's shared-memory port,
which holds a few hundred of them for all its readers together (14 topics). What overflows is
dropped and only repaired after the writer's next heartbeat, seconds later, and by then a writer
that keeps one second of samples may no longer have them. That happened as soon as the chain got
cheaper (a latched stop skips the allocation): 4-15 samples lost at a real-time factor of 4.7.
Pacing the simulator by a window of 0.5 s was not enough: the recorder's readers then stalled
until the repair, and the run was failed for making no progress.

So the recorder reports the newest stamp it has received on every loop topic
(``/agv/recorder/progress``, rosgraph_msgs/Clock, every few samples), and the simulator holds
the next sample while it would be more than ``window`` ahead of that: a few samples per topic
queue at most, well inside the port.

Without a recorder (no report ever came) nothing waits. A recorder that stops reporting while the
producer waits is waited for ``give_up`` seconds (wall), below the runner's 1.5 s stall check, then
the producer goes on alone from then on, and says so: a recording that died must not stall the
vehicle's loop.
"""

from __future__ import annotations

import math


class RecorderPacer:
    def __init__(self, window_s: float, give_up_s: float = 1.0):
        if not (math.isfinite(window_s) and window_s >= 0.0):
            raise ValueError(f"recorder window {window_s} s must be finite and >= 0 (0: never wait)")
        if not (math.isfinite(give_up_s) and give_up_s > 0.0):
            raise ValueError(f"give-up time {give_up_s} s must be finite and > 0")
        self.window_ns = int(round(window_s * 1e9))
        self.give_up_s = give_up_s
        self.received_ns: int | None = None     # newest stamp the recorder has on every loop topic
        self.waiting_since: float | None = None  # wall time the current wait began
        self.waits = 0                           # samples held for the recorder
        self.waited_s = 0.0                      # wall time spent holding
        self.gave_up = False                     # the recorder stopped reporting: not waited for again

    @property
    def enabled(self) -> bool:
        return self.window_ns > 0 and self.received_ns is not None and not self.gave_up

    def report(self, received_ns: int) -> None:
        """The recorder's progress (a stamp that goes back, an old message, is ignored)."""
        if self.received_ns is None or received_ns > self.received_ns:
            self.received_ns = received_ns

    def hold(self, stamp_ns: int, now: float) -> bool:
        """True while sample ``stamp_ns`` must wait for the recorder. Call again on each report and
        on a timer; the first False after a wait ends (and counts) it."""
        if self.enabled and stamp_ns - self.received_ns > self.window_ns:
            if self.waiting_since is None:
                self.waiting_since = now
                self.waits += 1
            elif now - self.waiting_since > self.give_up_s:
                self.gave_up = True
                self._end_wait(now)
                return False
            return True
        self._end_wait(now)
        return False

    def _end_wait(self, now: float) -> None:
        if self.waiting_since is not None:
            self.waited_s += now - self.waiting_since
            self.waiting_since = None
