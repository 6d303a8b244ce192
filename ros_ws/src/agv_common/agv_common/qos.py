"""QoS profiles of the stack.

Control streams (references, commands, sensors, estimates) are RELIABLE, KEEP_LAST with a small depth:
in lockstep every sample matters and must not be lost; a stale sample is worthless, so the history is
short. /clock follows the ROS convention (reliable, keep last). Diagnostics are reliable, depth 10.
"""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

CONTROL = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=20,
                     reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
CLOCK = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=20,
                   reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
DIAGNOSTICS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
# For the recorder: deep enough to absorb a scheduling hiccup at 400 Hz without loss.
RECORDER = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
