"""agv_common: what every node of the ATS/AGV stack needs.

Topic names, QoS profiles, wheel order and joint names, message <-> numpy conversion, a stamp-matching
input synchroniser (message_filters is not available here), parameter declaration from a typed spec,
diagnostics and the node main loop. ``topics``, ``wheels`` and ``sync`` import no ROS, so cores can use
them; ``conversions``, ``qos`` and ``node`` are for the node shells.
"""
