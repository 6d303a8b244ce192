"""trajectory_node: publishes /agv/reference on every control tick (thin rclpy shell).

With ``clock_ticks`` (default; lockstep and the simulator's realtime mode) it publishes the sample
for t_k on each /clock message t_k; otherwise on a wall-clock timer at the control rate of the vehicle
parameters (one rate for the whole loop). Sources: the manoeuvre library, a CSV file, or a relayed
stream on /agv/reference_input (validated sample by sample). The service /agv/trajectory/start
starts a new manoeuvre at the next tick. A library or CSV manoeuvre is played through the reference
governor (agv_trajectory.governor): along its own path, slower where the friction estimate on
/agv/friction_estimate or the drives cannot give what its timing asks; each sample carries the
governed rate and the time lag.
"""

from __future__ import annotations

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from rosgraph_msgs.msg import Clock

from agv_common import qos, topics, wire
from agv_common.conversions import stamp_to_ns
from agv_common.node import (READER_DEPTH, Diagnostics, InputGuard, ParamSpec, declare_params,
                             run_node)
from agv_msgs.msg import FrictionEstimate, ReferenceState
from agv_msgs.srv import StartManoeuvre

from agv_common.quick_log import QuickLoggingNode
from agv_common.sync import StampedScales
from agv_vehicle import FRICTION_SCALE_BOUNDS, VehicleModel, load_vehicle_params
from agv_vehicle.envelope import ForceEnvelope

from .governor import GovernedPlayer, GovernorSettings
from .manoeuvres import MANOEUVRES, UnknownManoeuvreError, generate
from .user_input import StreamValidator, TrajectoryInputError, load_csv

PARAMS = (
    ParamSpec("source", "library", "where the reference comes from", choices=("library", "csv", "stream")),
    ParamSpec("manoeuvre", "j_turn", "library manoeuvre name"),
    ParamSpec("csv_path", "", "CSV file with columns t,x,y,psi (source = csv)"),
    ParamSpec("initial_pose", [0.0, 0.0, 0.0], "world pose the manoeuvre starts from", "m, m, rad"),
    ParamSpec("accel_limit", 15.0, "acceleration limit for CSV and streamed input", "m/s^2", 0.1, 100.0),
    ParamSpec("strict", False, "refuse CSV accelerations beyond accel_limit instead of warning"),
    ParamSpec("speed", 0.0, "manoeuvre speed override (0 = manoeuvre default)", "m/s", 0.0, 14.0),
    ParamSpec("radius", 0.0, "manoeuvre radius override (0 = manoeuvre default)", "m", 0.0, 1000.0),
    ParamSpec("non_smooth_yaw", True, "lane change with the report's non-smooth yaw profile"),
    ParamSpec("lookahead_samples", 1, "on the tick of t publish the reference of t + this many samples "
              "(the controller then has it before the state estimate of its sample)", "", 0, 40),
    ParamSpec("clock_ticks", True, "publish on each /clock message (sim time); false: a wall-clock timer"),
    ParamSpec("vehicle_params_file", "", "vehicle parameter YAML ('' = agv_vehicle's ats_agv.yaml)"),
    ParamSpec("governor", True, "play the manoeuvre slower where the friction estimate or the drives "
              "cannot give what its timing asks (the path is kept)"),
    ParamSpec("governor_utilisation", 0.9, "share of the tyres' envelope the governed feedforward may take",
              "", 0.1, 1.5),
    ParamSpec("governor_slow_down_share", 0.25, "share of the tyres' acceleration the planned slow-down may "
              "ask", "", 0.01, 1.0),
    ParamSpec("governor_emergency_share", 0.5, "the same after a drop of the friction estimate", "", 0.01, 1.0),
    ParamSpec("feedforward_preview", 0.06, "each sample carries the acceleration this far ahead, the "
              "tracking law's feedforward (the steer servos' and the tyres' lag)", "s", 0.0, 0.5),
    ParamSpec("friction_delay_samples", 2, "use the friction estimate stamped this many samples before the "
              "reference (it has arrived then in lockstep: deterministic)", "", 1, 400),
    READER_DEPTH,
)


def check_friction_delay(p: dict) -> None:
    """Raise ValueError when the governor would take a friction estimate that may not have come
    yet: the reference of t + lookahead_samples, published on the tick of t, is governed by the
    estimate stamped friction_delay_samples before it, and only the estimates stamped before t are
    sure to have come by that tick (in lockstep: a run that depends on the order of two messages
    is not deterministic; in realtime: the governor takes an older one, or none, at random)."""
    if p["governor"] and p["friction_delay_samples"] <= p["lookahead_samples"]:
        raise ValueError(
            f"friction_delay_samples {p['friction_delay_samples']} must exceed lookahead_samples "
            f"{p['lookahead_samples']} (the governor of the reference published ahead would take a friction "
            f"estimate that may not have come yet): set friction_delay_samples to "
            f"{p['lookahead_samples'] + 1} or more, or governor to false")


def build_trajectory(p: dict, dt: float, manoeuvre: str | None = None, csv_path: str | None = None,
                     warnings: list | None = None):
    """The Trajectory selected by parameters ``p`` at sample time ``dt`` [s] (the vehicle parameters'
    control rate; raises UnknownManoeuvreError/TrajectoryInputError)."""
    source = "csv" if csv_path else p["source"]
    if source == "csv":
        traj = load_csv(csv_path or p["csv_path"], dt, p["accel_limit"], p["strict"], warnings)
        return traj.shifted(p["initial_pose"]) if any(p["initial_pose"]) else traj
    name = manoeuvre or p["manoeuvre"]
    options = {}
    if name not in MANOEUVRES:
        raise UnknownManoeuvreError(
            f"unknown manoeuvre '{name}'; known manoeuvres: {', '.join(sorted(MANOEUVRES))}")
    build = MANOEUVRES[name].build.__code__.co_varnames
    if p["speed"] > 0.0 and "speed" in build:
        options["speed"] = p["speed"]
    if p["radius"] > 0.0 and "radius" in build:
        options["radius"] = p["radius"]
    if "non_smooth_yaw" in build and name == "lane_change":
        options["non_smooth_yaw"] = p["non_smooth_yaw"]
    return generate(name, dt, **options).shifted(p["initial_pose"])


class TrajectoryNode(QuickLoggingNode):
    def __init__(self, **kwargs):
        super().__init__("trajectory_node", **kwargs)
        self.p = declare_params(self, PARAMS)
        check_friction_delay(self.p)
        self.diag = Diagnostics(self, "agv_trajectory")
        vehicle = load_vehicle_params(self.p["vehicle_params_file"] or None)
        self.sample_time = vehicle.control.sample_time       # the rate of the whole loop: one parameter
        self.dt_ns = int(round(self.sample_time * 1e9))
        self.loop_qos = qos.for_rate(vehicle.control.sample_rate, self.p["reader_depth"])
        self.guard = InputGuard(self, self.diag, self.dt_ns)
        self.pub = wire.WirePublisher(self, ReferenceState, topics.REFERENCE, self.loop_qos.publish)
        self.player = None
        self.stream = None
        self.last_pose = None      # pose of the last published reference
        self.encoders: dict[str, wire.FieldsEncoder] = {}   # per manoeuvre name (a string of the message)
        self.next_ns: int | None = None     # the next stamp to publish (ticks publish ahead)
        self.published = 0
        p = self.p
        self.envelope = ForceEnvelope(VehicleModel(vehicle))
        self.governor = GovernorSettings(enabled=p["governor"], utilisation=p["governor_utilisation"],
                                         slow_down_share=p["governor_slow_down_share"],
                                         emergency_share=p["governor_emergency_share"])
        self.friction_estimates = StampedScales(FRICTION_SCALE_BOUNDS)
        self.friction_scale = 1.0
        if p["governor"]:
            wire.subscribe(self, FrictionEstimate, topics.FRICTION_ESTIMATE, self.on_friction, self.loop_qos.control,
                           lambda exc: self.guard.reject(topics.FRICTION_ESTIMATE, str(exc)))
        if self.p["source"] == "stream":
            self.stream = StreamValidator(self.p["accel_limit"])
            wire.subscribe(self, ReferenceState, topics.REFERENCE_INPUT, self.on_stream, self.loop_qos.control,
                           self.on_malformed)
        else:
            warnings: list = []
            self.player = self.governed(build_trajectory(self.p, self.sample_time, warnings=warnings))
            for w in warnings:
                self.get_logger().warn(w)
            self.get_logger().info(
                f"manoeuvre '{self.player.trajectory.name}': {len(self.player.trajectory)} samples, "
                f"{self.player.trajectory.duration:.2f} s")
        self.create_service(StartManoeuvre, topics.START_MANOEUVRE, self.on_start)
        if self.p["clock_ticks"]:
            wire.subscribe_decoded(self, Clock, topics.CLOCK, self.on_clock, qos.CLOCK,
                                   lambda exc: self.guard.reject(topics.CLOCK, str(exc)))
        else:
            self.create_timer(self.sample_time, self.on_timer)

    def governed(self, trajectory) -> GovernedPlayer:
        return GovernedPlayer(trajectory, self.envelope, self.governor, self.friction_scale,
                              self.p["feedforward_preview"])

    def on_friction(self, msg) -> None:
        """Kept by stamp; the governor takes it when the reference ``friction_delay_samples`` later
        is published. Out of range or not finite: rejected and counted."""
        refused = self.friction_estimates.add(stamp_to_ns(msg.header.stamp), msg.mu_scale)
        if refused:
            self.guard.reject(topics.FRICTION_ESTIMATE, refused)

    def apply_friction(self, stamp_ns: int, dt_ns: int) -> None:
        newest = self.friction_estimates.newest_up_to(stamp_ns - self.p["friction_delay_samples"] * dt_ns)
        if newest is not None:
            self.friction_scale = newest
            self.player.set_friction(newest)

    # --- ticks -----------------------------------------------------------------------------------
    def on_clock(self, msg) -> None:
        if self.guard.admit(topics.CLOCK, msg.stamp_ns):
            self.tick(msg.stamp_ns)

    def on_timer(self) -> None:
        self.tick(self.get_clock().now().nanoseconds)

    def tick(self, t_ns: int) -> None:
        """Publish every sample stamp from t (or after the last one published) to t + lookahead."""
        if self.player is not None:
            dt_ns = self.dt_ns
            ahead = self.p["lookahead_samples"] * dt_ns
            if self.next_ns is None or t_ns >= self.next_ns or t_ns + ahead + dt_ns < self.next_ns:
                first = t_ns        # the start, ticks missed, or a clock that went back
            else:
                first = self.next_ns
            for stamp in range(first, t_ns + ahead + 1, dt_ns):
                self.apply_friction(stamp, dt_ns)
                s = self.player.sample(stamp * 1e-9)
                self.publish(stamp, self.player.trajectory.name, s.pose, s.velocity, s.acceleration,
                             s.last_sample, s.rate, s.lag, s.acceleration_preview)
            self.next_ns = t_ns + ahead + dt_ns
            self.diag.progress_ns = t_ns
            if self.diag.due():      # (a repeated tick publishes nothing: ask the player for t)
                finished = self.player.sample(t_ns * 1e-9).finished
                self.diag.ok("finished, holding the final pose" if finished else "playing",
                             manoeuvre=self.player.trajectory.name, published=self.published,
                             governed_rate=round(self.player.rate, 4), time_lag_s=round(self.player.lag(), 4),
                             friction_scale=round(self.friction_scale, 4), replans=self.player.replans)
        self.diag.publish()

    def publish(self, stamp_ns: int, manoeuvre: str, pose, velocity, acceleration, last_sample: bool,
                rate: float = 1.0, lag: float = 0.0, acceleration_preview=None) -> None:
        """One /agv/reference sample (world frame), encoded by the layout of its manoeuvre name."""
        encoder = self.encoders.get(manoeuvre)
        if encoder is None:
            encoder = self.encoders[manoeuvre] = wire.FieldsEncoder(
                ReferenceState, {"header.frame_id": topics.WORLD_FRAME, "manoeuvre": manoeuvre})
        self.pub.publish_bytes(encoder.encode(stamp_ns, pose=pose, velocity=velocity, acceleration=acceleration,
                                              acceleration_preview=(acceleration if acceleration_preview is None
                                                                    else acceleration_preview),
                                              last_sample=bool(last_sample), progress_rate=float(rate),
                                              time_lag=float(lag)))
        self.last_pose = np.array(pose, dtype=float)
        self.published += 1

    # --- stream relay ----------------------------------------------------------------------------
    def on_malformed(self, exc) -> None:
        self.stream.rejected += 1
        self.say_rejected(exc)

    def say_rejected(self, exc) -> None:
        self.guard.reject(topics.REFERENCE_INPUT, f"streamed reference rejected: {exc}")
        self.diag.warn(f"streamed reference rejected: {exc}", rejected=self.stream.rejected)

    def on_stream(self, msg) -> None:
        t = stamp_to_ns(msg.header.stamp)
        if not self.guard.admit(topics.REFERENCE_INPUT, t):
            return
        try:
            s = self.stream.check(self.stream.accepted + self.stream.rejected, t * 1e-9, msg.pose,
                                  msg.velocity, msg.acceleration)
        except TrajectoryInputError as exc:
            self.say_rejected(exc)
            if self.last_pose is not None:   # hold the last valid reference, restamped, never a jump
                self.publish(t, "stream", self.last_pose, np.zeros(3), np.zeros(3), False)
            self.diag.publish()
            return
        self.publish(t, "stream", s.pose, s.velocity, s.acceleration, msg.last_sample)
        self.diag.ok("relaying", accepted=self.stream.accepted, rejected=self.stream.rejected)
        self.diag.publish()

    # --- service ---------------------------------------------------------------------------------
    def on_start(self, request, response):
        try:
            traj = build_trajectory(self.p, self.sample_time, request.manoeuvre if request.manoeuvre != "csv" else None,
                                    request.csv_path or None)
        except (UnknownManoeuvreError, TrajectoryInputError) as exc:
            response.success, response.message = False, str(exc)
            self.get_logger().error(str(exc))
            self.diag.set(DiagnosticStatus.WARN, f"start refused: {exc}")
            return response
        self.player = self.governed(traj)
        self.next_ns = None       # the new manoeuvre starts at the next tick
        response.success = True
        response.message = f"started '{traj.name}' ({traj.duration:.2f} s) at the next tick"
        self.get_logger().info(response.message)
        return response


def main(args=None):
    return run_node(TrajectoryNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
