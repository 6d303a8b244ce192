"""agv_plant_sim: the ATS/AGV simulator (stands in for the real vehicle behind the same topics).

``plant`` (two-track physics with actuators and transient tyres) and ``sensors`` (noisy joint
encoders, IMU, magnet grid) are the pure core; ``node`` is the rclpy shell with the lockstep and
realtime time modes.
"""
