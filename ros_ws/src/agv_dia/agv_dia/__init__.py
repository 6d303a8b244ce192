"""agv_dia: the Dynamic Inverse Algorithm and the tracking controller of the ATS/AGV.

Pure core (no ROS): ``objective`` (residuals, Jacobian), ``solver`` (Gauss-Newton + OSQP fallback,
Armijo), ``allocation`` (reference kinematics, load estimate, wheel references), ``tracking``
(operational-space controller), ``offline`` (open-loop runs over a trajectory). ``node`` is the
rclpy shell.
"""
