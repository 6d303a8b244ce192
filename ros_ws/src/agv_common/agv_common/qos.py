"""QoS profiles of the stack.

Control streams (references, commands, sensors, estimates) are RELIABLE, KEEP_LAST: in lockstep
every sample matters and must not be lost; readers and writers keep a second of samples (a reader
that falls behind, a flood of rejected messages on the same topic; readers keep five). /clock follows the ROS convention (reliable, keep last). Diagnostics are reliable, depth 10.
"""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# Readers keep five seconds of samples: a flood of messages the node rejects (a broken or hostile
# sender on the same topic, all writers share one reader history) must not push the real samples
# out of the reader's history while the node works through the backlog.
CONTROL = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000,
                     reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
CLOCK = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=20,
                   reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
DIAGNOSTICS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
# Publishers of the loop's topics: the writer keeps one second of samples, so a reader that falls
# behind for a moment (the recorder runs below the control chain) gets them re-sent instead of
# losing them; a reliable KEEP_LAST writer drops what its history no longer holds. Matches the
# CONTROL and CLOCK readers (depth is not part of QoS matching).
PUBLISH = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=400,
                     reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
# For the recorder: deep enough to absorb a scheduling hiccup at 400 Hz, or a flood on a topic it
# records (12.5 s of samples), without loss.
RECORDER = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
