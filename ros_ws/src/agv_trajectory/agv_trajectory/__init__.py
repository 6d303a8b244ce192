"""agv_trajectory: reference trajectories of the ATS/AGV (manoeuvre library, CSV input, streaming).

``profiles``, ``manoeuvres``, ``user_input`` and ``player`` are the pure core (no ROS); ``node`` is the
rclpy shell that publishes /agv/reference.
"""
