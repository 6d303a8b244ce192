"""estimator_node over DDS: estimate stamped with the sensor stamp, NaN sensor samples rejected and
counted, never a NaN estimate; config matches the spec."""

import time
from pathlib import Path

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu, JointState

from agv_common import testing
from agv_common import qos, topics
from agv_common.testing import NodeHarness, check_config, typed
from agv_common.conversions import ns_to_stamp
from agv_common.wheels import JOINT_NAMES
from agv_estimation.node import PARAMS, EstimatorNode

CONFIG = Path(__file__).resolve().parent.parent / "config" / "estimator_node.yaml"


def test_config_keys_match_declared_parameters():
    check_config(CONFIG, PARAMS)


def test_estimates_follow_the_sensor_stamps_and_reject_nan():
    h = NodeHarness(lambda ctx: EstimatorNode(context=ctx),
                    outputs={"est": (Odometry, topics.STATE_ESTIMATE, qos.CONTROL)},
                    inputs={"joints": (JointState, topics.JOINT_STATES, qos.CONTROL),
                            "imu": (Imu, topics.IMU, qos.CONTROL),
                            "magnet": (PoseWithCovarianceStamped, topics.MAGNET_GRID, qos.CONTROL)})
    try:
        node, got, ex = h.node, h.got["est"], h.ex
        for k in range(40):
            stamp = ns_to_stamp(k * 2_500_000)
            js = typed(testing.joint_state(k * 2_500_000, JOINT_NAMES, *[np.zeros(4)] * 4), JointState)
            imu = Imu()
            imu.header.stamp = stamp
            imu.angular_velocity.z = float("nan") if k == 20 else 0.0
            h.pubs["joints"].publish(js)
            h.pubs["imu"].publish(imu)
            if k % 4 == 0:
                fix = PoseWithCovarianceStamped()
                fix.header.stamp = stamp
                fix.pose.pose.orientation.w = 1.0
                h.pubs["magnet"].publish(fix)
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
        # A sample offered again (the lockstep simulator re-offers a late one): its fix is used once.
        used, x = node.ekf.counters.magnet_used, node.ekf.x.copy()
        h.pubs["magnet"].publish(fix)
        end = time.monotonic() + 1
        while time.monotonic() < end and node.duplicate_fixes == 0:
            ex.spin_once(timeout_sec=0.005)
        assert node.duplicate_fixes == 1 and node.ekf.counters.magnet_used == used
        assert np.array_equal(node.ekf.x, x)
    finally:
        h.close()
