"""estimator_node: Kalman filter on the vehicle's sensors (thin rclpy shell).

Event-driven: an IMU sample is predicted with (and its gyro used) when it arrives; on the matched
/agv/joint_states of the same stamp the encoders update the filter and the node publishes
/agv/state_estimate (nav_msgs/Odometry with covariance) stamped with that sensor stamp, then
/agv/friction_estimate (agv_estimation.friction). A magnet-grid fix of sample k is applied after
estimate k: when it comes ahead, it waits; when it comes after the next sample was predicted, the
filter goes back to its state after estimate k (the result does not depend on delivery order);
later still, it is taken against the state stored for its stamp. Fixes are Mahalanobis-gated.
Malformed or non-finite messages are rejected and counted; a magnet outage is dead-reckoned with
growing covariance and diagnosed; a diverging filter resets with a diagnostic instead of
publishing garbage. Runs unchanged behind the simulator or a bridge.
"""

from __future__ import annotations

import math

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu, JointState

from agv_common import qos, topics, wire
from agv_common.conversions import MessageError, finite_array, joint_state_to_arrays, planar_pose_of
from agv_common.node import (READER_DEPTH, Diagnostics, InputGuard, LiveParameters, ParamSpec,
                             declare_params, run_node)
from agv_common.quick_log import QuickLoggingNode
from agv_common.sync import StampSynchronizer
from agv_msgs.msg import FrictionEstimate
from agv_vehicle import PlausibilityLimits, VehicleModel, load_vehicle_params

from ._kernels import BG, BODY_TWIST, POSE, X, Y
from .ekf import EkfSettings, PlanarEkf
from .friction import FrictionEstimator, FrictionSettings

PARAMS = (
    ParamSpec("vehicle_params_file", "", "vehicle parameter YAML ('' = agv_vehicle's ats_agv.yaml)"),
    ParamSpec("initial_pose", [0.0, 0.0, 0.0], "initial world pose", "m, m, rad"),
    ParamSpec("initial_velocity", [0.0, 0.0, 0.0], "initial body velocity", "m/s, m/s, rad/s"),
    ParamSpec("slip_aware", True, "interpret the encoders through the tyre's slip curves"),
    ParamSpec("accel_noise", 0.05, "accelerometer noise per sample", "m/s^2", 0.0, 10.0, live=True),
    ParamSpec("accel_model_noise", 0.015, "planar-model error density on the velocity", "m/s^2/sqrt(Hz)", 0.0, 10.0,
              live=True),
    ParamSpec("gyro_noise", 0.005, "gyro noise", "rad/s", 1e-6, 1.0, live=True),
    ParamSpec("gyro_bias_walk", 1e-4, "gyro bias random walk", "rad/s/sqrt(s)", 0.0, 1.0, live=True),
    ParamSpec("wheel_speed_noise", 0.05, "wheel encoder noise", "rad/s", 1e-6, 10.0, live=True),
    ParamSpec("magnet_noise", 0.005, "magnet-grid position noise", "m", 1e-6, 1.0, live=True),
    ParamSpec("magnet_yaw_noise", 0.002, "magnet-grid heading noise", "rad", 1e-6, 1.0, live=True),
    ParamSpec("gate", 16.27, "Mahalanobis gate of the magnet fixes (chi^2, 3 dof)", "", 1.0, 1000.0, live=True),
    ParamSpec("friction_estimate", True, "estimate the floor's friction scale -> /agv/friction_estimate"),
    ParamSpec("friction_prior", 1.0, "friction scale before any evidence", "", 0.05, 3.0),
    ParamSpec("friction_prior_std", 0.3, "its standard deviation", "", 0.001, 3.0),
    ParamSpec("friction_drift", 0.1, "random walk of the friction scale", "1/sqrt(s)", 1e-4, 10.0),
    ParamSpec("friction_accel_noise", 0.5, "IMU noise and model error of the predicted acceleration", "m/s^2",
              0.01, 10.0),
    ParamSpec("friction_yaw_accel_noise", 1.0, "gyro-derivative noise and model error of the yaw acceleration",
              "rad/s^2", 0.01, 100.0),
    ParamSpec("friction_axle_correlation", 0.8, "correlation of the two axles' friction scales", "", 0.0, 0.99),
    ParamSpec("friction_timing", 0.03, "timing error of the tyre model: the noise grows by it times the "
              "measurement's rate of change", "s", 0.0, 1.0),
    ParamSpec("friction_excitation", 0.6, "update above this share of the nominal tyre's peak force", "", 0.05, 1.0),
    ParamSpec("outage_warning", 0.5, "diagnose when no fix was used for this long", "s", 0.01, 100.0, live=True),
    READER_DEPTH,
)


class EstimatorNode(QuickLoggingNode):
    def __init__(self, **kwargs):
        super().__init__("estimator_node", **kwargs)
        p = declare_params(self, PARAMS)
        self.p = p
        params = load_vehicle_params(p["vehicle_params_file"] or None)
        model = VehicleModel(params)
        self.relaxation_length = params.tyre.relaxation_length
        self.sample_time = params.control.sample_time
        self.loop_qos = qos.for_rate(params.control.sample_rate, p["reader_depth"])
        self.ekf = PlanarEkf(self.settings_of(p), model, self.sample_time, p["slip_aware"])
        self.friction = None
        if p["friction_estimate"]:
            self.friction = FrictionEstimator(model, FrictionSettings(
                prior=p["friction_prior"], prior_std=p["friction_prior_std"], drift=p["friction_drift"],
                accel_noise=p["friction_accel_noise"], yaw_accel_noise=p["friction_yaw_accel_noise"],
                axle_correlation=p["friction_axle_correlation"], timing=p["friction_timing"],
                excitation=p["friction_excitation"]),
                self.sample_time)
        x0 = np.zeros(7)
        x0[:3], x0[3:6] = p["initial_pose"], p["initial_velocity"]
        self.ekf.reset(x0)
        self.diag = Diagnostics(self, "agv_estimation")
        self.live = LiveParameters(self, PARAMS, p, self.build_tuning, self.diag)
        self.limits = PlausibilityLimits.from_params(params)
        self.guard = InputGuard(self, self.diag, int(round(params.control.sample_time * 1e9)))
        self.pub = wire.WirePublisher(self, Odometry, topics.STATE_ESTIMATE, self.loop_qos.publish)
        if self.friction is not None:
            self.pub_friction = wire.WirePublisher(self, FrictionEstimate, topics.FRICTION_ESTIMATE, self.loop_qos.publish)
        self.encoder = wire.OdometryEncoder(topics.WORLD_FRAME, topics.BODY_FRAME)
        self.sync = StampSynchronizer(("joints", "imu"), self.on_pair, max_age_ns=100_000_000)
        wire.subscribe_decoded(self, JointState, topics.JOINT_STATES, self.on_joint_state, self.loop_qos.control,
                               lambda exc: self.reject("joint states", exc))
        wire.subscribe_decoded(self, Imu, topics.IMU, self.on_imu, self.loop_qos.control, lambda exc: self.reject("imu", exc))
        wire.subscribe_decoded(self, PoseWithCovarianceStamped, topics.MAGNET_GRID, self.on_magnet, self.loop_qos.control,
                               lambda exc: self.reject("magnet fix", exc))
        self.rejected = 0
        self.published = 0
        self.pending_fixes: dict[int, np.ndarray] = {}   # fixes stamped ahead of the filter
        self.applied_fixes: dict[int, None] = {}         # stamps of the fixes used (recent ones)
        self.duplicate_fixes = 0
        self.last_reset = ""
        self.predicted_ns = -1           # stamp of the last IMU sample predicted with
        self.predicted_inputs = (0.0, np.zeros(2))   # its gyro and accelerometer readings
        self.after_published: dict | None = None     # the filter's state after the last estimate
        self.rewinds = 0                 # late fixes taken by going back one sample
        self.published_ns = -1           # stamp of the last estimate published

    def settings_of(self, p: dict) -> EkfSettings:
        return EkfSettings(accel_noise=p["accel_noise"], accel_model_noise=p["accel_model_noise"],
                           gyro_noise=p["gyro_noise"], gyro_bias_walk=p["gyro_bias_walk"],
                           wheel_speed_noise=p["wheel_speed_noise"], magnet_noise=p["magnet_noise"],
                           magnet_yaw_noise=p["magnet_yaw_noise"], gate=p["gate"], outage_warning=p["outage_warning"],
                           relaxation_length=self.relaxation_length)

    def build_tuning(self, p: dict):
        """The filter's tuning of a (live) set of noises and gates; ValueError refuses it."""
        return PlanarEkf.derive(self.settings_of(p), self.sample_time)

    def reject(self, what: str, exc) -> None:
        """Malformed, non-finite or implausible input: dropped, logged (throttled), counted."""
        self.rejected += 1
        self.guard.reject(what, str(exc))
        self.diag.error(f"{what} rejected: {exc}", rejected=self.rejected)

    def on_imu(self, msg) -> None:
        """Validate; the prediction and the gyro update of the sample run now when it is the next
        one (the encoders of the same stamp are then the only work left when they arrive)."""
        stamp = msg.stamp_ns
        if not self.guard.admit(topics.IMU, stamp):
            return
        try:
            gyro = finite_array("imu.angular_velocity", [msg["angular_velocity.z"]], 1)[0]
            accel = finite_array("imu.linear_acceleration", [msg["linear_acceleration.x"],
                                                             msg["linear_acceleration.y"]], 2)
        except MessageError as exc:
            self.reject("imu", exc)
            return
        lim = self.limits
        bad = lim.beyond("gyro z", gyro, lim.yaw_rate, "rad/s") or \
            lim.beyond("acceleration", float(np.hypot(accel[0], accel[1])), lim.acceleration, "m/s^2")
        if bad:
            self.reject("imu", bad)
            return
        if stamp > self.predicted_ns and stamp > self.published_ns:
            self.predict(stamp, gyro, accel)
        self.sync.add("imu", stamp, (gyro, accel))

    def on_joint_state(self, msg) -> None:
        if not self.guard.admit(topics.JOINT_STATES, msg.stamp_ns):
            return
        try:
            joints = joint_state_to_arrays(msg)
        except MessageError as exc:
            self.reject("joint states", exc)
            return
        bad = self.limits.joint_violation(joints["omega"], joints["delta"], joints["delta_rate"])
        if bad:
            self.reject("joint states", bad)
            return
        self.sync.add("joints", msg.stamp_ns, joints)

    def predict(self, stamp_ns: int, gyro: float, accel) -> None:
        tuning = self.live.take()            # a parameter change takes effect at a sample boundary
        if tuning is not None:
            self.ekf.tune(tuning)
        self.ekf.predict(stamp_ns * 1e-9, gyro, accel)
        self.ekf.update_gyro(gyro)
        self.predicted_ns = stamp_ns
        self.predicted_inputs = (gyro, accel)

    def rewind_for_fix(self, stamp: int, fix) -> None:
        """A fix for the estimate just published that comes after the next sample was predicted
        (delivered late: a resent UDP datagram, another host): back to the state after that
        estimate, the fix, the prediction again. The filter then does what it does when the fix
        comes in time, bit for bit, whatever order the topics arrived in."""
        self.ekf.restore(self.after_published)
        self.apply_fix(stamp, fix)
        gyro, accel = self.predicted_inputs
        self.ekf.predict(self.predicted_ns * 1e-9, gyro, accel)
        self.ekf.update_gyro(gyro)
        self.rewinds += 1

    def on_pair(self, stamp_ns: int, msgs: dict) -> None:
        joints = msgs["joints"]
        if self.predicted_ns != stamp_ns:
            self.predict(stamp_ns, *msgs["imu"])
        ekf = self.ekf
        ekf.update_wheels(joints["omega"], joints["delta"])
        reason = ekf.check_health()
        if reason:
            if self.guard.throttle.due("reset"):
                self.get_logger().error(f"estimator reset: {reason} ({ekf.counters.resets} so far)")
            self.diag.error(f"estimator reset: {reason}", resets=ekf.counters.resets)
            self.diag.publish(force=True)
        self.pub.publish_bytes(self.encoder.encode(stamp_ns, ekf.x[POSE], ekf.x[BODY_TWIST], ekf.pose_covariance,
                                                   ekf.twist_covariance))
        self.published += 1
        self.published_ns = stamp_ns
        if self.friction is not None:
            gyro, accel = msgs["imu"]
            fr = self.friction.update(ekf.x[BODY_TWIST], joints["omega"], joints["delta"], accel, gyro)
            self.pub_friction.send(stamp_ns, axle_mu_scale=fr.axle_mu, axle_mu_scale_std=fr.axle_std,
                                   mu_scale=fr.mu, mu_scale_std=fr.std, excited=fr.excited)
        self.diag.progress_ns = stamp_ns
        # A fix stamped t_k is applied after the estimate of t_k is out, whatever order the topics
        # arrived in (the filter's result then does not depend on DDS delivery order).
        for stamp in sorted(s for s in self.pending_fixes if s <= stamp_ns):
            self.apply_fix(stamp, self.pending_fixes.pop(stamp))
        self.after_published = self.ekf.snapshot()      # for a fix of this stamp that comes late
        if not self.diag.due():
            return
        outage = ekf.fix_outage()
        c = ekf.counters
        values = dict(magnet_used=c.magnet_used, magnet_gated=c.magnet_gated, magnet_late=c.magnet_late,
                      magnet_too_old=c.magnet_too_old, wheel_gated=c.wheel_gated, resets=c.resets,
                      rejected=self.rejected, position_std_m=round(float(np.sqrt(ekf.P[0, 0])), 4),
                      gyro_bias=round(float(ekf.x[BG]), 5), dropped=self.sync.total_dropped(),
                      duplicate_fixes=self.duplicate_fixes, fixes_rewound=self.rewinds)
        if self.friction is not None:
            values.update(friction_scale=[round(float(v), 4) for v in self.friction.axle_mu],
                          friction_std=[round(float(v), 4) for v in np.sqrt(np.diag(self.friction.cov))],
                          friction_updates=self.friction.updates)
        if outage > self.p["outage_warning"]:
            self.diag.warn(f"no magnet fix for {outage:.2f} s: dead reckoning", **values)
        elif not reason:
            self.diag.ok("tracking", **values)
        self.diag.publish()

    def on_magnet(self, msg) -> None:
        stamp = msg.stamp_ns
        if not self.guard.admit(topics.MAGNET_GRID, stamp):
            return
        try:
            fix = planar_pose_of(msg)
        except MessageError as exc:
            self.reject("magnet fix", exc)
            return
        jump = float(np.hypot(fix[X] - self.ekf.x[X], fix[Y] - self.ekf.x[Y]))
        # beyond any plausible error of the estimate (a bound that grows with its uncertainty)
        bound = self.limits.position_jump + 6.0 * float(np.sqrt(self.ekf.P[0, 0] + self.ekf.P[1, 1]))
        bad = self.limits.beyond("distance of the fix from the estimate", jump, bound, "m")
        if bad:
            self.reject("magnet fix", bad)
            return
        if stamp in self.applied_fixes or stamp in self.pending_fixes:
            self.duplicate_fixes += 1           # a sample offered again: one fix, one update
            return
        if stamp == self.published_ns and self.predicted_ns > self.published_ns and self.after_published:
            self.rewind_for_fix(stamp, fix)
            return
        if stamp > self.published_ns:
            self.pending_fixes[stamp] = fix     # ahead of the estimate: wait for its sensor sample
            for old in [s for s in self.pending_fixes if s < stamp - 1_000_000_000]:
                del self.pending_fixes[old]
            return
        self.apply_fix(stamp, fix)

    def apply_fix(self, stamp: int, fix) -> None:
        self.applied_fixes[stamp] = None
        if len(self.applied_fixes) > 200:
            del self.applied_fixes[next(iter(self.applied_fixes))]
        status = self.ekf.update_magnet(stamp * 1e-9, fix)
        if status == "gated":
            self.get_logger().warn(f"magnet fix {fix[:2].round(3).tolist()} gated out as an outlier",
                                   throttle_duration_sec=1.0)


def main(args=None):
    return run_node(EstimatorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
