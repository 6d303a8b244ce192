"""QoS profiles of the stack.

Control streams (references, commands, sensors, estimates) are RELIABLE, KEEP_LAST: in lockstep
every sample matters and must not be lost; writers keep a second of samples (a reader that falls
behind), readers five (a flood of rejected messages on the same topic), the recorder 12.5. The
depths are in seconds: :func:`for_rate` gives the profiles of a loop's sample rate, and every node
takes them from the rate of its vehicle parameters. The module's constants are those at 400 Hz,
for tests and tools. /clock follows the ROS convention (reliable, keep last). Diagnostics are
reliable: writers keep 10, the readers that watch or record all nodes' (the runner's monitor, the
recorder) DIAGNOSTICS_READER_DEPTH.
"""

import math
from typing import NamedTuple

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

CONTROL_SECONDS = 5.0      # a reader's history
PUBLISH_SECONDS = 1.0      # a writer's history
RECORDER_SECONDS = 12.5    # the recorder's reader history


def _reliable(depth: int) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


class LoopQos(NamedTuple):
    """The profiles of a loop at one sample rate."""
    control: QoSProfile
    publish: QoSProfile
    recorder: QoSProfile


def for_rate(sample_rate: float, reader_depth: int = 0) -> LoopQos:
    """The profiles whose depths hold their seconds of samples at ``sample_rate`` [Hz]; with
    ``reader_depth`` > 0 the control readers keep that many samples instead (realtime: the newest)."""
    if not (math.isfinite(sample_rate) and sample_rate > 0.0):
        raise ValueError(f"sample rate {sample_rate} must be finite and > 0")

    def depth(seconds):
        return max(int(math.ceil(seconds * sample_rate)), 10)
    control = _reliable(int(reader_depth)) if reader_depth > 0 else _reliable(depth(CONTROL_SECONDS))
    return LoopQos(control, _reliable(depth(PUBLISH_SECONDS)), _reliable(depth(RECORDER_SECONDS)))


# Readers keep five seconds of samples: a flood of messages the node rejects (a broken or hostile
# sender on the same topic, all writers share one reader history) must not push the real samples
# out of the reader's history while the node works through the backlog.
# Publishers of the loop's topics keep one second of samples, so a reader that falls behind for a
# moment (the recorder runs below the control chain) gets them re-sent instead of losing them; a
# reliable KEEP_LAST writer drops what its history no longer holds. They match the control and
# clock readers (depth is not part of QoS matching).
# The recorder's readers absorb a scheduling hiccup, or a flood on a topic it records, without loss.
CONTROL, PUBLISH, RECORDER = for_rate(400.0)
CLOCK = _reliable(20)
DIAGNOSTICS = _reliable(10)
# One keyless topic carries every node's diagnostics, and a reader's KEEP_LAST history holds its
# depth over all of them: at depth 10, a monitor or recorder that falls behind for half a second
# (seven nodes at 4 Hz or more, and bursts of forced publications on faults) can lose the
# heartbeats of the quieter nodes, which then look silent. 256 hold seconds of them.
DIAGNOSTICS_READER_DEPTH = 256
DIAGNOSTICS_READER = _reliable(DIAGNOSTICS_READER_DEPTH)
