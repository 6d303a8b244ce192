"""trajectory_node: publishes /agv/reference on every control tick (thin rclpy shell).

With ``clock_ticks`` (default; lockstep and the simulator's realtime mode) it publishes the sample
for t_k on each /clock message t_k; otherwise on a wall-clock timer at sample_rate. Sources: the manoeuvre library, a CSV file, or a relayed
stream on /agv/reference_input (validated sample by sample). The service /agv/trajectory/start
starts a new manoeuvre at the next tick.
"""

from __future__ import annotations

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from agv_common import qos, topics, wire
from agv_common.conversions import stamp_to_ns
from agv_common.node import Diagnostics, InputGuard, ParamSpec, declare_params, run_node
from agv_msgs.msg import ReferenceState
from agv_msgs.srv import StartManoeuvre

from .manoeuvres import MANOEUVRES, UnknownManoeuvreError, generate
from .player import ReferencePlayer
from .user_input import StreamValidator, TrajectoryInputError, load_csv

PARAMS = (
    ParamSpec("source", "library", "where the reference comes from", choices=("library", "csv", "stream")),
    ParamSpec("manoeuvre", "j_turn", "library manoeuvre name"),
    ParamSpec("csv_path", "", "CSV file with columns t,x,y,psi (source = csv)"),
    ParamSpec("initial_pose", [0.0, 0.0, 0.0], "world pose the manoeuvre starts from", "m, m, rad"),
    ParamSpec("sample_rate", 400.0, "control rate", "Hz", 1.0, 5000.0),
    ParamSpec("accel_limit", 15.0, "acceleration limit for CSV and streamed input", "m/s^2", 0.1, 100.0),
    ParamSpec("strict", False, "refuse CSV accelerations beyond accel_limit instead of warning"),
    ParamSpec("speed", 0.0, "manoeuvre speed override (0 = manoeuvre default)", "m/s", 0.0, 14.0),
    ParamSpec("radius", 0.0, "manoeuvre radius override (0 = manoeuvre default)", "m", 0.0, 1000.0),
    ParamSpec("non_smooth_yaw", True, "lane change with the report's non-smooth yaw profile"),
    ParamSpec("lookahead_samples", 1, "on the tick of t publish the reference of t + this many samples "
              "(the controller then has it before the state estimate of its sample)", "", 0, 40),
    ParamSpec("clock_ticks", True, "publish on each /clock message (sim time); false: a wall-clock timer"),
)


def build_trajectory(p: dict, manoeuvre: str | None = None, csv_path: str | None = None,
                     warnings: list | None = None):
    """The Trajectory selected by parameters ``p`` (raises UnknownManoeuvreError/TrajectoryInputError)."""
    dt = 1.0 / p["sample_rate"]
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


class TrajectoryNode(Node):
    def __init__(self, **kwargs):
        super().__init__("trajectory_node", **kwargs)
        self.p = declare_params(self, PARAMS)
        self.diag = Diagnostics(self, "agv_trajectory")
        self.guard = InputGuard(self, self.diag, int(round(1e9 / self.p["sample_rate"])))
        self.pub = wire.WirePublisher(self, ReferenceState, topics.REFERENCE, qos.PUBLISH)
        self.player = None
        self.stream = None
        self.last_pose = None      # pose of the last published reference
        self.encoders: dict[str, wire.FieldsEncoder] = {}   # per manoeuvre name (a string of the message)
        self.next_ns: int | None = None     # the next stamp to publish (ticks publish ahead)
        self.published = 0
        if self.p["source"] == "stream":
            self.stream = StreamValidator(self.p["accel_limit"])
            wire.subscribe(self, ReferenceState, topics.REFERENCE_INPUT, self.on_stream, qos.CONTROL,
                           self.on_malformed)
        else:
            warnings: list = []
            self.player = ReferencePlayer(build_trajectory(self.p, warnings=warnings))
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
            self.create_timer(1.0 / self.p["sample_rate"], self.on_timer)

    # --- ticks -----------------------------------------------------------------------------------
    def on_clock(self, msg) -> None:
        if self.guard.admit(topics.CLOCK, msg.stamp_ns):
            self.tick(msg.stamp_ns)

    def on_timer(self) -> None:
        self.tick(self.get_clock().now().nanoseconds)

    def tick(self, t_ns: int) -> None:
        """Publish every sample stamp from t (or after the last one published) to t + lookahead."""
        if self.player is not None:
            dt_ns = int(round(1e9 / self.p["sample_rate"]))
            ahead = self.p["lookahead_samples"] * dt_ns
            if self.next_ns is None or t_ns >= self.next_ns or t_ns + ahead + dt_ns < self.next_ns:
                first = t_ns        # the start, ticks missed, or a clock that went back
            else:
                first = self.next_ns
            for stamp in range(first, t_ns + ahead + 1, dt_ns):
                s = self.player.sample(stamp * 1e-9)
                self.publish(stamp, self.player.trajectory.name, s.pose, s.velocity, s.acceleration,
                             s.last_sample)
            self.next_ns = t_ns + ahead + dt_ns
            self.diag.progress_ns = t_ns
            if self.diag.due():      # (a repeated tick publishes nothing: ask the player for t)
                finished = self.player.sample(t_ns * 1e-9).finished
                self.diag.ok("finished, holding the final pose" if finished else "playing",
                             manoeuvre=self.player.trajectory.name, published=self.published)
        self.diag.publish()

    def publish(self, stamp_ns: int, manoeuvre: str, pose, velocity, acceleration, last_sample: bool) -> None:
        """One /agv/reference sample (world frame), encoded by the layout of its manoeuvre name."""
        encoder = self.encoders.get(manoeuvre)
        if encoder is None:
            encoder = self.encoders[manoeuvre] = wire.FieldsEncoder(
                ReferenceState, {"header.frame_id": topics.WORLD_FRAME, "manoeuvre": manoeuvre})
        self.pub.publish_bytes(encoder.encode(stamp_ns, pose=pose, velocity=velocity, acceleration=acceleration,
                                              last_sample=bool(last_sample)))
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
            traj = build_trajectory(self.p, request.manoeuvre if request.manoeuvre != "csv" else None,
                                    request.csv_path or None)
        except (UnknownManoeuvreError, TrajectoryInputError) as exc:
            response.success, response.message = False, str(exc)
            self.get_logger().error(str(exc))
            self.diag.set(DiagnosticStatus.WARN, f"start refused: {exc}")
            return response
        self.player = ReferencePlayer(traj)
        self.next_ns = None       # the new manoeuvre starts at the next tick
        response.success = True
        response.message = f"started '{traj.name}' ({traj.duration:.2f} s) at the next tick"
        self.get_logger().info(response.message)
        return response


def main(args=None):
    return run_node(TrajectoryNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
