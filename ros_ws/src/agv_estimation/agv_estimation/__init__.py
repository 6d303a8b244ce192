"""agv_estimation: the state estimator of the ATS/AGV (its own package: it consumes only sensor
topics, so it runs unchanged behind the simulator or a hardware bridge, and a vehicle without the
simulator installs it without the plant).

``ekf`` is the pure core (no ROS); ``node`` the rclpy shell publishing /agv/state_estimate.
"""
