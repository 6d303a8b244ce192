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


def estimator_harness() -> NodeHarness:
    """An estimator node with publishers of its three sensor topics and a reader of its estimate."""
    return NodeHarness(lambda ctx: EstimatorNode(context=ctx),
                       outputs={"est": (Odometry, topics.STATE_ESTIMATE, qos.CONTROL)},
                       inputs={"joints": (JointState, topics.JOINT_STATES, qos.CONTROL),
                               "imu": (Imu, topics.IMU, qos.CONTROL),
                               "magnet": (PoseWithCovarianceStamped, topics.MAGNET_GRID, qos.CONTROL)})


def test_config_keys_match_declared_parameters():
    check_config(CONFIG, PARAMS)


def test_estimates_follow_the_sensor_stamps_and_reject_nan():
    h = estimator_harness()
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


def test_live_magnet_noise_changes_the_gain_of_the_next_fix():
    """ros2 param set on a noise: out of range refused with the range, nothing changes; a valid
    one is used from the next sample on. At standstill a fix offset by d moves the estimate by
    the Kalman gain K d, K = P / (P + R) with P the published variance before the fix and R the
    fix's noise squared: checked before and after the grid's noise goes from 5 mm to 50 mm."""
    from agv_common.testing import set_parameter, spin_until
    h = estimator_harness()
    try:
        got = h.got["est"]

        def feed(first, count, offset=0.0):
            """Samples first.. at standstill, a fix every 4th; the last one offset by ``offset`` in x."""
            for k in range(first, first + count):
                t = k * 2_500_000
                imu = Imu()
                imu.header.stamp = ns_to_stamp(t)
                if k % 4 == 0:
                    fix = PoseWithCovarianceStamped()
                    fix.header.stamp = ns_to_stamp(t)
                    fix.pose.pose.orientation.w = 1.0
                    fix.pose.pose.position.x = offset if k == first + count - 4 else 0.0
                    h.pubs["magnet"].publish(fix)
                h.pubs["imu"].publish(imu)
                h.pubs["joints"].publish(typed(testing.joint_state(t, JOINT_NAMES, *[np.zeros(4)] * 4), JointState))
                assert spin_until(h.ex, lambda: len(got) > k, 2.0), k

        def gain_of_offset_fix(first, d, noise):
            feed(first, 400, offset=d)
            at_fix, after = got[first + 396], got[first + 397]
            prior = at_fix.pose.covariance[0]
            gain = (after.pose.pose.position.x - at_fix.pose.pose.position.x) / (d - at_fix.pose.pose.position.x)
            return gain, prior / (prior + noise ** 2)

        gain, expected = gain_of_offset_fix(0, 0.005, 0.005)
        assert abs(gain - expected) < 0.02 * expected, (gain, expected)
        refused = set_parameter(h.ex, h.node, "magnet_noise", 5.0)
        assert not refused.successful and "1.0" in refused.reason, refused.reason
        assert h.node.ekf.s.magnet_noise == 0.005 and h.node.live.changes == 0
        assert set_parameter(h.ex, h.node, "magnet_noise", 0.05).successful
        assert h.node.ekf.s.magnet_noise == 0.005          # staged: the filter changes at the next sample
        gain_after, expected_after = gain_of_offset_fix(400, 0.005, 0.05)
        assert h.node.ekf.s.magnet_noise == 0.05 and h.node.live.changes == 1
        assert abs(gain_after - expected_after) < 0.02 * expected_after, (gain_after, expected_after)
        assert gain_after < 0.2 * gain, (gain, gain_after)
        assert h.node.diag.values["last_parameter_change"] == "magnet_noise=0.05"
    finally:
        h.close()


def test_the_friction_estimate_is_published_each_sample_and_holds_its_prior_at_rest():
    """At rest the tyres give nothing: /agv/friction_estimate carries the prior, not excited, with
    the stamp of each sensor sample."""
    from agv_msgs.msg import FrictionEstimate
    from agv_common.testing import spin_until
    h = NodeHarness(lambda ctx: EstimatorNode(context=ctx),
                    outputs={"friction": (FrictionEstimate, topics.FRICTION_ESTIMATE, qos.CONTROL)},
                    inputs={"joints": (JointState, topics.JOINT_STATES, qos.CONTROL),
                            "imu": (Imu, topics.IMU, qos.CONTROL)})
    try:
        got = h.got["friction"]
        for k in range(20):
            imu = Imu()
            imu.header.stamp = ns_to_stamp(k * 2_500_000)
            h.pubs["imu"].publish(imu)
            h.pubs["joints"].publish(typed(testing.joint_state(k * 2_500_000, JOINT_NAMES, *[np.zeros(4)] * 4),
                                           JointState))
            assert spin_until(h.ex, lambda: len(got) > k, 2.0), k
        assert [m.header.stamp.nanosec + m.header.stamp.sec * 10**9 for m in got] == [k * 2_500_000 for k in range(20)]
        assert all(m.mu_scale == 1.0 and list(m.axle_mu_scale) == [1.0, 1.0] and not m.excited for m in got)
        assert got[-1].mu_scale_std > got[0].mu_scale_std >= 0.3
        assert got[-1].axle_mu_scale_std[0] == got[-1].axle_mu_scale_std[1] == got[-1].mu_scale_std
    finally:
        h.close()


def test_a_fix_that_comes_after_the_next_sample_gives_the_same_estimates():
    """The magnet fix of sample 8 delivered after the IMU of sample 9 was predicted (late on a lossy
    link) is taken by going back to the state after estimate 8: the estimates are bit-identical to
    those of the fix arriving in time."""
    from agv_common.testing import spin_until

    def fix(k):
        msg = PoseWithCovarianceStamped()
        msg.header.stamp = ns_to_stamp(k * 2_500_000)
        msg.pose.pose.position.x = 0.003
        msg.pose.pose.orientation.w = 1.0
        return msg

    def run(late: bool):
        h = estimator_harness()
        got, node = h.got["est"], h.node
        try:
            for k in range(12):
                imu = Imu()
                imu.header.stamp = ns_to_stamp(k * 2_500_000)
                imu.angular_velocity.z, imu.linear_acceleration.x = 0.01 * k, 0.2
                h.pubs["imu"].publish(imu)
                if late and k == 9:
                    assert spin_until(h.ex, lambda: node.predicted_ns == 9 * 2_500_000, 2.0)
                    h.pubs["magnet"].publish(fix(8))
                    assert spin_until(h.ex, lambda: node.rewinds == 1, 2.0)
                h.pubs["joints"].publish(typed(testing.joint_state(k * 2_500_000, JOINT_NAMES, np.zeros(4),
                                                                   np.full(4, 0.1 * k), np.zeros(4), np.zeros(4)),
                                               JointState))
                assert spin_until(h.ex, lambda: len(got) > k, 2.0), k
                if k % 4 == 0 and not (late and k == 8):
                    h.pubs["magnet"].publish(fix(k))
                    assert spin_until(h.ex, lambda: k * 2_500_000 in node.applied_fixes, 2.0), k
            return [np.asarray([m.pose.pose.position.x, m.twist.twist.linear.x, *m.pose.covariance]).tobytes()
                    for m in got], node.rewinds
        finally:
            h.close()

    in_time, rewinds = run(late=False)
    assert len(in_time) == 12 and rewinds == 0
    late, rewinds = run(late=True)
    assert rewinds == 1 and late == in_time
