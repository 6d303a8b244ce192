"""agv_servos: the slave level of the master-slave architecture (four drive and four steer servos).

``design`` (gains from bandwidth targets, verified by the discretised loops' frequency response) and
``servo`` (the run-time loops) are the pure core; ``node`` is the rclpy shell.
"""
