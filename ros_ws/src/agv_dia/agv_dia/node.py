"""dia_node: tracking controller + Dynamic Inverse Algorithm (thin rclpy shell).

Event-driven on matched (/agv/reference, /agv/state_estimate) pairs (identical stamps); in open
loop on /agv/reference alone. Publishes /agv/wheel_references and /agv/dia/status with the stamp of
the pair. A failed solve or an invalid input publishes the previous valid references decayed towards
a safe hold (wheel speed references decay, steer held, slips zero) and a diagnostic, never NaN.
A tracking error beyond the path-deviation limits latches a controlled stop (agv_dia.deviation):
every later sample is answered with stop references (the servos command MODE_HOLD) until
/agv/dia/reset (std_srvs/Trigger) releases it, at rest and back within the limits.
"""

from __future__ import annotations

import math
import time

import numpy as np
from nav_msgs.msg import Odometry
from std_srvs.srv import Trigger

from agv_common import qos, topics, wire
from agv_common.conversions import MessageError, finite_array, odometry_to_arrays, stamp_to_ns
from agv_common.deadline import LateSampleShedder
from agv_common.node import (READER_DEPTH, Diagnostics, InputGuard, LiveParameters, ParamSpec,
                             declare_params, run_node)
from agv_common.quick_log import QuickLoggingNode
from agv_common.sync import StampedScales, StampSynchronizer
from agv_msgs.msg import DiaStatus, FrictionEstimate, ReferenceState, WheelReferences
from agv_vehicle import FRICTION_SCALE_BOUNDS, PlausibilityLimits, VehicleModel, load_vehicle_params, wheel_friction
from agv_vehicle.envelope import ForceEnvelope

from .allocation import AllocationSettings, DynamicInverse
from .deviation import DeviationLimits, DeviationStop
from .objective import ObjectiveWeights
from .solver import SolverSettings
from .tracking import PathFrame, TrackingController, TrackingSettings, tracking_error

WHEEL_FIELDS = ("omega", "delta", "kappa", "alpha", "delta_ideal", "omega_dot", "fz")

PARAMS = (
    ParamSpec("vehicle_params_file", "", "vehicle parameter YAML ('' = agv_vehicle's ats_agv.yaml)"),
    ParamSpec("q1", 1.0, "weight of the p1 model error", "", 1e-6, 1e6, live=True),
    ParamSpec("q2", 1.0, "weight of the p2 model error", "", 1e-6, 1e6, live=True),
    ParamSpec("q3", 2.0, "weight of the yaw model error", "", 1e-6, 1e6, live=True),
    ParamSpec("q4", 1000.0, "weight of the longitudinal weight-transfer criteria", "", 0.0, 1e8, live=True),
    ParamSpec("q5", 100.0, "weight of the lateral weight-transfer criteria", "", 0.0, 1e8, live=True),
    ParamSpec("q6", 0.1, "weight of the longitudinal slip effort", "", 0.0, 1e6, live=True),
    ParamSpec("q7", 0.1, "weight of the lateral slip effort", "", 0.0, 1e6, live=True),
    ParamSpec("q8", 0.01, "weight of the longitudinal slip rate", "", 0.0, 1e6, live=True),
    ParamSpec("q9", 0.005, "weight of the steer (or lateral slip) rate", "", 0.0, 1e6, live=True),
    ParamSpec("rate_on_alpha", True, "penalise the rate of alpha instead of delta", live=True),
    ParamSpec("max_iterations", 3, "iterations per sample", "", 1, 50, live=True),
    ParamSpec("tolerance", 1e-3, "scaled step tolerance", "", 1e-9, 1.0, live=True),
    ParamSpec("kappa_max", 0.08, "bound on |kappa|", "", 0.01, 1.0, live=True),
    ParamSpec("alpha_max", 0.16, "bound on |alpha|", "", 0.01, 1.0, live=True),
    ParamSpec("fallback", True, "OSQP fallback and line search (false: pure Newton)", live=True),
    ParamSpec("slip_compensation", True, "output slip-compensated references"),
    ParamSpec("lateral_compensation", True, "compensate lateral slip (delta_ref = z_delta)"),
    ParamSpec("load_estimate", "reference", "vertical load estimate", choices=("reference", "static")),
    ParamSpec("mu_scale", 1.0, "controller's friction scale", "", 0.05, 3.0),
    ParamSpec("use_friction_estimate", True, "scale mu by /agv/friction_estimate"),
    ParamSpec("closed_loop", True, "tracking feedback on the state estimate (false: DIA feedforward)"),
    ParamSpec("bandwidth_translation", 2.0, "tracking bandwidth p1, p2", "Hz", 0.01, 50.0, live=True),
    ParamSpec("bandwidth_yaw", 4.0, "tracking bandwidth yaw", "Hz", 0.01, 50.0, live=True),
    ParamSpec("damping", 1.0, "tracking damping ratio", "", 0.05, 5.0, live=True),
    ParamSpec("velocity_feedback", True, "tracking velocity (derivative) term", live=True),
    ParamSpec("integral_bandwidth", 0.0, "tracking integral term (0 = off)", "Hz", 0.0, 10.0, live=True),
    ParamSpec("envelope_utilisation", 0.9, "share of the tyres' combined force and moment envelope the "
              "command may use (yaw first, then cross-track, then along-track)", "", 0.1, 1.5, live=True),
    ParamSpec("hold_decay", 0.98, "per-sample decay of the wheel-speed references in safe hold", "", 0.0, 1.0),
    ParamSpec("sync_max_age", 0.1, "drop unmatched inputs older than this", "s", 0.001, 10.0),
    ParamSpec("input_timeout", 0.25, "a reference whose estimate has not come within this (wall time) "
              "is answered with the safe hold", "s", 0.001, 10.0),
    ParamSpec("shed_late_samples", 0.0, "realtime: skip a sample whose inputs came more than this many "
              "sample periods later than the fastest delivery seen, so that the next one is answered on time "
              "(never two in a row; 0 = compute every sample, as lockstep must)", "samples", 0.0, 100.0),
    ParamSpec("shed_after_samples", 8, "realtime: the first samples, never shed nor used to learn the delivery "
              "delay: at least the vehicle side's lead-in (samples it steps as their answers come)", "samples",
              0, 100000),
    ParamSpec("deviation_stop_position", 0.5, "latch a controlled stop when the estimate is this far from the "
              "reference point (0 = not watched)", "m", 0.0, 100.0),
    ParamSpec("deviation_stop_yaw", 0.1745, "latch a controlled stop when the heading is this far off the "
              "reference (0 = not watched)", "rad", 0.0, 3.15),
    ParamSpec("deviation_stop_persistence", 0.02, "a deviation beyond a limit this long latches the stop",
              "s", 0.0, 10.0),
    READER_DEPTH,
)


class DiaNode(QuickLoggingNode):
    def __init__(self, **kwargs):
        super().__init__("dia_node", **kwargs)
        p = declare_params(self, PARAMS)
        self.p = p
        params = load_vehicle_params(p["vehicle_params_file"] or None)
        self.model = VehicleModel(params)
        ts = params.control.sample_time
        self.loop_qos = qos.for_rate(params.control.sample_rate, p["reader_depth"])
        self.ts = ts
        weights = self.weights_from(p)
        self.steer_rate = params.steer.rate_limit
        solver = self.solver_from(p)
        self.settings = AllocationSettings(p["slip_compensation"], p["lateral_compensation"],
                                           p["load_estimate"], mu_scale=p["mu_scale"])
        self.dia = DynamicInverse(self.model, weights, solver, self.settings, ts)
        self.envelope = ForceEnvelope(self.model)
        self.tracking = TrackingController(self.tracking_from(p), self.envelope, ts)
        self.tracking.scale_limits(p["mu_scale"])
        self.frame = PathFrame()
        self.diag = Diagnostics(self, "agv_dia")
        self.live = LiveParameters(self, PARAMS, p, self.build_live, self.diag)
        self.limits = PlausibilityLimits.from_params(params)
        self.guard = InputGuard(self, self.diag, int(round(ts * 1e9)))
        self.last_reference_pose = None     # pose of the last plausible reference
        self.pub_ref = wire.WirePublisher(self, WheelReferences, topics.WHEEL_REFERENCES, self.loop_qos.publish)
        self.pub_status = wire.WirePublisher(self, DiaStatus, topics.DIA_STATUS, self.loop_qos.publish)
        inputs = ("reference", "estimate") if p["closed_loop"] else ("reference",)
        self.sync = StampSynchronizer(inputs, self.on_pair, max_age_ns=int(p["sync_max_age"] * 1e9))
        wire.subscribe_decoded(self, ReferenceState, topics.REFERENCE, self.on_reference, self.loop_qos.control,
                               lambda exc: self.on_malformed("reference", exc))
        if p["closed_loop"]:
            wire.subscribe_decoded(self, Odometry, topics.STATE_ESTIMATE, self.on_estimate, self.loop_qos.control,
                                   lambda exc: self.on_malformed("state estimate", exc))
        # a second of estimates kept by stamp
        self.friction_estimates = StampedScales(FRICTION_SCALE_BOUNDS,
                                                maxlen=max(int(round(params.control.sample_rate)), 10))
        self.friction_scale = (1.0, 1.0)        # the estimate in use per axle (relative to mu_scale)
        if p["use_friction_estimate"]:
            wire.subscribe(self, FrictionEstimate, topics.FRICTION_ESTIMATE, self.on_friction, self.loop_qos.control,
                           lambda exc: self.guard.reject(topics.FRICTION_ESTIMATE, str(exc)))
        self.last_valid: dict | None = None     # wheel reference arrays last published
        self.waiting: dict[int, float] = {}   # reference stamp -> arrival wall time
        self.solved_stamp: int | None = None   # the stamp of the last sample solved
        self.stale = 0
        if p["closed_loop"]:
            self.create_timer(0.01, self.on_timer)
        self.shedder = LateSampleShedder(ts, p["shed_late_samples"], ignore_first=p["shed_after_samples"])
        self.deviation = DeviationStop(DeviationLimits(p["deviation_stop_position"], p["deviation_stop_yaw"],
                                                       p["deviation_stop_persistence"]), ts)
        self.rest_check = (np.zeros(3), math.inf, math.inf)   # newest (tracking error, speed, yaw rate)
        self.stops = 0                                         # samples answered with the stop
        self.create_service(Trigger, topics.RESET_DEVIATION_STOP, self.on_reset)
        self.samples = 0
        self.holds = 0
        self.failures = 0
        self.fallbacks = 0
        self.get_logger().info(
            f"DIA ready: {'closed' if p['closed_loop'] else 'open'} loop, slip compensation "
            f"{'on' if p['slip_compensation'] else 'off'}, Kp = {self.tracking.kp.round(2).tolist()}, "
            f"Kd = {self.tracking.kd.round(2).tolist()}")

    @staticmethod
    def weights_from(p: dict) -> ObjectiveWeights:
        return ObjectiveWeights(*(p[f"q{i}"] for i in range(1, 10)), rate_on_alpha=p["rate_on_alpha"])

    def solver_from(self, p: dict) -> SolverSettings:
        return SolverSettings(max_iterations=p["max_iterations"], tolerance=p["tolerance"], kappa_max=p["kappa_max"],
                              alpha_max=p["alpha_max"], steer_rate=self.steer_rate, fallback=p["fallback"])

    @staticmethod
    def tracking_from(p: dict) -> TrackingSettings:
        return TrackingSettings(p["bandwidth_translation"], p["bandwidth_yaw"], p["damping"], p["velocity_feedback"],
                                p["integral_bandwidth"], envelope_utilisation=p["envelope_utilisation"],
                                closed_loop=p["closed_loop"])

    def build_live(self, p: dict):
        """The tracking controller, the objective and its solver (OSQP set up) for new live
        parameter values (ValueError refuses them): built here, swapped in between two samples by
        apply_live()."""
        tracking = TrackingController(self.tracking_from(p), self.envelope, self.ts)
        tuned = self.dia.tuned(self.weights_from(p), self.solver_from(p))
        return tracking, tuned

    def apply_live(self) -> None:
        built = self.live.take()
        if built is None:
            return
        tracking, tuned = built
        tracking.integral[:] = self.tracking.integral      # the integral state carries over
        tracking.friction_scale = self.tracking.friction_scale   # and the friction scale of its envelope
        self.tracking = tracking
        self.dia.use(tuned)
        self.diag.publish(force=True)

    def on_malformed(self, what: str, exc) -> None:
        self.failures += 1
        self.guard.reject(what, str(exc))
        self.diag.error(f"{what} rejected: {exc}", failures=self.failures)

    def plausible_reference(self, pose, vel, *accelerations) -> None:
        """Raise MessageError when a finite reference (its accelerations: the sample's and the
        preview's) is beyond what the vehicle can do."""
        lim = self.limits
        bad = (lim.beyond("reference speed", float(np.hypot(vel[0], vel[1])), lim.speed, "m/s")
               or lim.beyond("reference yaw rate", vel[2], lim.yaw_rate, "rad/s"))
        for acc in accelerations:
            bad = (bad or lim.beyond("reference acceleration", float(np.hypot(acc[0], acc[1])), lim.acceleration,
                                     "m/s^2")
                   or lim.beyond("reference yaw acceleration", acc[2], lim.yaw_acceleration, "rad/s^2"))
        if not bad and self.last_reference_pose is not None:
            jump = float(np.hypot(*(pose[:2] - self.last_reference_pose[:2])))
            bad = lim.beyond("reference position jump", jump, lim.position_jump, "m")
        if bad:
            raise MessageError(bad)
        self.last_reference_pose = pose

    def on_estimate(self, msg) -> None:
        if not self.guard.admit(topics.STATE_ESTIMATE, msg.stamp_ns):
            return
        lim = self.limits
        bad = (lim.beyond("estimated speed", float(np.hypot(msg["twist.twist.linear.x"], msg["twist.twist.linear.y"])),
                          lim.speed, "m/s")
               or lim.beyond("estimated yaw rate", msg["twist.twist.angular.z"], lim.yaw_rate, "rad/s"))
        if bad:
            self.on_malformed("state estimate", bad)
            return
        self.sync.add("estimate", msg.stamp_ns, msg)

    def on_reference(self, msg) -> None:
        """Validate the reference and run the reference-only part of its sample now (the estimate
        of the sample comes later), then wait for the estimate of the same stamp. An invalid or
        implausible reference is answered with the safe hold when its sample is due."""
        stamp = msg.stamp_ns
        if not self.guard.admit(topics.REFERENCE, stamp):
            return
        try:
            pose = finite_array("reference.pose", msg["pose"], 3)
            vel = finite_array("reference.velocity", msg["velocity"], 3)
            acc = finite_array("reference.acceleration", msg["acceleration"], 3)
            preview = finite_array("reference.acceleration_preview", msg["acceleration_preview"], 3)
            self.plausible_reference(pose, vel, acc, preview)
            prepared = (pose, vel, acc, preview, self.dia.prepare(pose, vel, acc),
                        self.frame.update(pose[2], vel, acc))
        except (MessageError, ValueError, FloatingPointError) as exc:
            prepared = exc
            waiting = self.sync.waiting("reference", stamp)
            if waiting is not None and not isinstance(waiting, Exception):
                # A bad message never replaces the valid reference of its stamp (a hostile or broken
                # second sender): it is rejected and counted, the real sample goes on.
                self.guard.reject(topics.REFERENCE, str(exc))
                return
        if not self.sync.add("reference", stamp, prepared) and self.p["closed_loop"]:
            self.waiting[stamp] = time.monotonic()

    def on_timer(self) -> None:
        """References whose estimate did not come in time, while newer references keep coming (the
        reference stream is alive, so the estimate is what is missing): answered with the safe
        hold. A reference counts as timed out once ``input_timeout`` passed since it came and a
        newer one came more than half that after it: at the end of a run the trajectory has
        published its lookahead (one sample, six in realtime) beyond the last estimate, within a
        few samples of each other, and those are no fault; a stream that goes on brings newer
        ones all the time."""
        now = time.monotonic()
        timeout = self.p["input_timeout"]
        answered = self.sync.last_matched_ns if self.sync.last_matched_ns is not None else -1
        stamps = sorted(self.waiting)
        newest_arrival = max(self.waiting.values(), default=0.0)
        for stamp in stamps:
            arrived = self.waiting[stamp]
            if stamp <= answered:
                del self.waiting[stamp]
            elif now - arrived > timeout and newest_arrival - arrived > 0.5 * timeout:
                del self.waiting[stamp]
                self.stale += 1
                # A late estimate for this stamp must not produce a second answer.
                self.sync.skip(stamp)
                self.get_logger().error(f"no state estimate for t = {stamp * 1e-9:.4f} s within "
                                        f"{self.p['input_timeout']} s: safe hold", throttle_duration_sec=1.0)
                self.diag.error("safe hold: state estimate missing or stale", stale=self.stale)
                self.publish_hold(stamp)

    def on_friction(self, msg) -> None:
        """An estimate of the floor's friction scale per axle: kept by stamp, used from the next
        sample on (apply_friction). Out of range or not finite: rejected and counted."""
        refused = self.friction_estimates.add(stamp_to_ns(msg.header.stamp), msg.axle_mu_scale)
        if refused:
            self.guard.reject(topics.FRICTION_ESTIMATE, refused)

    def apply_friction(self, stamp_ns: int) -> None:
        """The newest friction estimate stamped before this sample scales, as one value per wheel
        (its axle's), the DIA's tyre model, its load clip, the tracking controller's achievable
        accelerations and the servos' feedforward (an estimate of the same stamp may still be on
        its way: the older one keeps lockstep runs deterministic)."""
        newest = self.friction_estimates.newest_up_to(stamp_ns - 1)
        if newest is None or newest == self.friction_scale:
            return
        self.friction_scale = newest
        self.dia.use_friction(self.p["mu_scale"] * wheel_friction(newest))
        self.tracking.scale_limits(self.dia.friction)

    def on_pair(self, stamp_ns: int, msgs: dict) -> None:
        if self.shedder.enabled and self.shedder.shed(stamp_ns, time.monotonic_ns()):
            self.on_shed(stamp_ns)
            return
        self.apply_live()                  # a parameter change takes effect at a sample boundary
        if self.p["use_friction_estimate"]:
            self.apply_friction(stamp_ns)
        prepared = msgs["reference"]
        if self.deviation.latched:
            self.answer_stopped(stamp_ns, prepared, msgs)
            return
        try:
            if isinstance(prepared, Exception):
                raise prepared
            pose, vel, acc, preview, kinematics, theta = prepared
            est_pose, est_world_vel, ground = self.estimate_of(msgs, pose, vel)
            track = self.tracking.command(theta, pose, vel, acc, est_pose, est_world_vel, self.dia.loads, preview)
            if "estimate" in msgs:
                self.rest_check = (track.error, math.hypot(ground[0], ground[1]), ground[2])
                if self.deviation.update(stamp_ns, track.error):
                    self.on_deviation(stamp_ns)
                    return
            elapsed = None if self.solved_stamp is None else (stamp_ns - self.solved_stamp) * 1e-9
            out = self.dia.solve(kinematics, track.command, theta, ground, elapsed)
            self.solved_stamp = stamp_ns
            wheel = {name: np.asarray(getattr(out, name), dtype=float) for name in WHEEL_FIELDS}
            if not np.isfinite(np.concatenate(list(wheel.values()))).all():
                bad = [name for name, value in wheel.items() if not np.isfinite(value).all()]
                raise FloatingPointError(f"DIA output {bad} is not finite")
        except (MessageError, ValueError, FloatingPointError) as exc:
            self.failures += 1
            if self.guard.throttle.due("failed sample"):
                self.get_logger().error(f"DIA sample at {stamp_ns * 1e-9:.4f} s failed: {exc}; "
                                        f"publishing the safe hold ({self.failures} failed so far)")
            self.diag.error(f"safe hold: {exc}", failures=self.failures)
            self.publish_hold(stamp_ns)
            return
        res = out.result
        self.samples += 1
        self.diag.progress_ns = stamp_ns
        self.fallbacks += int(res.fallback_used)
        self.pub_ref.send(stamp_ns, slip_compensation=bool(out.slip_compensation),
                          friction_scale=self.dia.friction, stop=False, **wheel)
        self.pub_status.send(
            stamp_ns, accel_reference=track.accel_reference, accel_command=track.command,
            tracking_error=track.error, model_error=out.model_error, objective=float(res.h),
            iterations=int(res.iterations), converged=bool(res.converged),
            fallback_used=bool(res.fallback_used), saturated=bool(track.saturated),
            achieved_fraction=track.achieved, safe_hold=False, stop_latched=False,
            solve_time_us=float(out.solve_time_us))
        self.last_valid = wheel
        if not self.diag.due():
            return
        if res.status != "ok":
            self.diag.warn(f"solver: {res.status}", samples=self.samples)
        else:
            qp = self.dia.solver.qp_counts
            self.diag.ok("allocating", samples=self.samples, fallbacks=self.fallbacks,
                         fallback_qp_active_set=qp["active_set"], fallback_qp_osqp=qp["osqp"] + qp["osqp_backstop"],
                         failures=self.failures, dropped=self.sync.total_dropped(),
                         steer_flips=self.dia.flips, steer_clipped_to_travel=self.dia.clipped,
                         slip_guarded=self.dia.slip_guarded, shed=self.shedder.shed_count,
                         tracking_error_m=round(math.hypot(track.error[0], track.error[1]), 4),
                         max_deviation_m=round(self.deviation.worst.position, 4),
                         max_deviation_deg=round(math.degrees(self.deviation.worst.yaw), 2))
        self.diag.publish()

    def on_shed(self, stamp_ns: int) -> None:
        """A realtime sample skipped because it came too late to be answered in time: no wheel
        references for it (the servos answer the next sample; the vehicle side holds the last
        command for one sample, and counts this one missing)."""
        shedder = self.shedder
        if self.guard.throttle.due("shed"):
            self.get_logger().warn(
                f"realtime: sample t = {stamp_ns * 1e-9:.4f} s came {shedder.last_late_ns * 1e-6:.2f} ms behind "
                f"the fastest delivery (budget {shedder.budget_ns * 1e-6:.2f} ms): skipped so that the next "
                f"one is answered in time ({shedder.shed_count} of {shedder.seen} so far)")
        self.diag.warn("shedding late samples", samples=self.samples, shed=shedder.shed_count,
                       worst_late_ms=round(shedder.worst_late_ns * 1e-6, 2))
        self.diag.publish()

    def estimate_of(self, msgs: dict, pose, vel):
        """(pose, world velocity, body twist) of the sample's estimate; in open loop the
        reference's, and no twist."""
        if "estimate" not in msgs:
            return pose, vel, None
        est = odometry_to_arrays(msgs["estimate"])
        tw = est["twist"]
        return est["pose"], np.array([*self.model.world_velocity(est["pose"][2], tw[0], tw[1]), tw[2]]), tw

    def on_deviation(self, stamp_ns: int) -> None:
        """The sample that latched the path-deviation stop: said once at ERROR, then answered
        with the stop like every sample after it."""
        dev = self.deviation
        self.get_logger().error(f"{dev.cause} at t = {stamp_ns * 1e-9:.4f} s: controlled stop latched "
                                f"(MODE_HOLD to the vehicle); {topics.RESET_DEVIATION_STOP} releases it at rest")
        self.publish_stop(stamp_ns, self.rest_check[0])

    def answer_stopped(self, stamp_ns: int, prepared, msgs: dict) -> None:
        """A sample while the stop is latched: no allocation, the stop references; the tracking
        error and the motion of the estimate are kept for a reset's checks."""
        error = self.rest_check[0]
        if not isinstance(prepared, Exception) and "estimate" in msgs:
            try:
                pose, vel, _, _, _, theta = prepared
                est_pose, _, twist = self.estimate_of(msgs, pose, vel)
                error = tracking_error(theta, pose, est_pose)
                self.rest_check = (error, math.hypot(twist[0], twist[1]), twist[2])
            except (MessageError, ValueError) as exc:
                self.guard.reject(topics.STATE_ESTIMATE, str(exc))
        self.publish_stop(stamp_ns, error)

    def publish_stop(self, stamp_ns: int, error) -> None:
        dev = self.deviation
        self.stops += 1
        self.diag.progress_ns = stamp_ns
        self.diag.error(f"deviation stop latched: {dev.cause}", latched=dev.cause,
                        latched_at=round(dev.latched_at_ns * 1e-9, 4), deviation_stops=dev.latches,
                        stop_samples=self.stops)
        self.publish_hold_references(stamp_ns, stop=True, error=error)
        self.diag.publish(force=self.stops == 1)

    def on_reset(self, request, response):
        """/agv/dia/reset: release a latched deviation stop if the vehicle is at rest and back within
        the limits of its reference (the newest sample's estimate); refused with the reason."""
        error, speed, yaw_rate = self.rest_check
        cause = self.deviation.cause
        response.success, response.message = self.deviation.reset(error, speed, yaw_rate)
        if cause is not None and response.success:
            self.tracking.reset()
            self.diag.ok(f"deviation stop released: {cause}", latched="", latched_at=-1.0)
            self.get_logger().info(f"reset: {response.message}")
        elif cause is not None:
            self.get_logger().warn(f"reset: {response.message}")
        self.diag.publish(force=True)
        return response

    def publish_hold(self, stamp_ns: int) -> None:
        """The safe hold of a sample that failed: counted, said, published. While the deviation
        stop is latched, the stop's references instead (an estimate that did not come must not
        release the vehicle side from its stop for a sample)."""
        if self.deviation.latched:
            self.publish_stop(stamp_ns, self.rest_check[0])
            return
        self.holds += 1
        self.diag.values["safe_holds"] = self.holds
        self.diag.progress_ns = stamp_ns
        self.publish_hold_references(stamp_ns, stop=False, error=np.zeros(3))
        self.diag.publish()

    def publish_hold_references(self, stamp_ns: int, stop: bool, error) -> None:
        """Previous valid references with wheel speeds decayed and slips zeroed (or all zero); with
        ``stop`` marked as the latched stop's."""
        zero = np.zeros(4)
        hold = {name: zero for name in WHEEL_FIELDS}
        if self.last_valid is not None:
            last = self.last_valid
            hold["omega"] = last["omega"] * self.p["hold_decay"]
            hold["delta"], hold["delta_ideal"], hold["fz"] = last["delta"], last["delta_ideal"], last["fz"]
            hold["omega_dot"] = (hold["omega"] - last["omega"]) / self.ts
        else:
            hold["fz"] = np.asarray(self.model.fz_static, dtype=float)
        self.last_valid = hold
        z3 = np.zeros(3)
        self.pub_ref.send(stamp_ns, slip_compensation=False, friction_scale=self.dia.friction, stop=stop,
                          **hold)
        self.pub_status.send(
            stamp_ns, accel_reference=z3, accel_command=z3, tracking_error=np.asarray(error, float),
            model_error=z3, objective=0.0, iterations=0, converged=False, fallback_used=False, saturated=False,
            achieved_fraction=np.zeros(3), safe_hold=not stop, stop_latched=stop, solve_time_us=0.0)


def main(args=None):
    return run_node(DiaNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
