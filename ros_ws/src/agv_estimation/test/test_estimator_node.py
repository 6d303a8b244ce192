"""estimator_node over DDS: estimate stamped with the sensor stamp, NaN sensor samples rejected and
counted, never a NaN estimate; config matches the spec."""

import time
from pathlib import Path

import numpy as np
import rclpy
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import Imu, JointState

from agv_common import testing
from agv_common import qos, topics
from agv_common.testing import check_config
from agv_common import wire
from agv_common.conversions import ns_to_stamp
from agv_common.testing import typed
from agv_common.wheels import JOINT_NAMES
from agv_estimation.node import PARAMS, EstimatorNode

CONFIG = Path(__file__).resolve().parent.parent / "config" / "estimator_node.yaml"


def test_config_keys_match_declared_parameters():
    check_config(CONFIG, PARAMS)


def test_estimates_follow_the_sensor_stamps_and_reject_nan():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = EstimatorNode(context=ctx)
        probe = rclpy.create_node("probe", context=ctx)
        got = []
        probe.create_subscription(Odometry, topics.STATE_ESTIMATE, got.append, qos.CONTROL)
        pj = probe.create_publisher(JointState, topics.JOINT_STATES, qos.CONTROL)
        pi = probe.create_publisher(Imu, topics.IMU, qos.CONTROL)
        pm = probe.create_publisher(PoseWithCovarianceStamped, topics.MAGNET_GRID, qos.CONTROL)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        ex.add_node(probe)
        end = time.monotonic() + 10
        while time.monotonic() < end and not (pj.get_subscription_count() and pi.get_subscription_count()
                                              and node.pub.get_subscription_count()):
            ex.spin_once(timeout_sec=0.01)
        for k in range(40):
            stamp = ns_to_stamp(k * 2_500_000)
            js = typed(testing.joint_state(k * 2_500_000, JOINT_NAMES, *[np.zeros(4)] * 4), JointState)
            imu = Imu()
            imu.header.stamp = stamp
            imu.angular_velocity.z = float("nan") if k == 20 else 0.0
            pj.publish(js)
            pi.publish(imu)
            if k % 4 == 0:
                fix = PoseWithCovarianceStamped()
                fix.header.stamp = stamp
                fix.pose.pose.orientation.w = 1.0
                pm.publish(fix)
            n = len(got)
            end = time.monotonic() + 1
            while time.monotonic() < end and len(got) == n and k != 20:
                ex.spin_once(timeout_sec=0.005)
        stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in got]
        assert stamps == [k * 2_500_000 for k in range(40) if k != 20]
        assert node.rejected == 1
        for m in got:
            assert np.isfinite(m.pose.pose.position.x) and np.all(np.isfinite(m.pose.covariance))
        assert got[-1].pose.covariance[0] > 0.0 and node.ekf.counters.magnet_used >= 9
        node.destroy_node()
        probe.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
