"""plant_sim_node: the simulated ATS/AGV behind the same topics as the real vehicle (rclpy shell).

lockstep (default): publish /clock = t_k and the sensor samples stamped t_k, wait for the
/agv/actuator_command stamped t_k, step, repeat. A command that does not come within
``command_timeout`` (wall clock) is logged and diagnosed and the sim holds (it never steps on an
unanswered sample). realtime: step on the wall clock with zero-order hold on the latest command,
counting late and missing commands (a step from sample k on a command older than k's is late); the
wall clock starts only once the first ``realtime_lead_in_samples`` samples have been answered, each
stepped as its command came (the chain's first passes, with their one-off costs, are not paced). MODE_HOLD, or no valid command for
longer than the timeout, brings the vehicle to a controlled stop (wheels braked to rest, steer
held) and says so.
"""

from __future__ import annotations

import time

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from std_srvs.srv import Trigger

from agv_common import qos, topics, wire
from agv_common.conversions import MessageError, finite_array
from agv_common.latency import LatencyRecorder, SampleTimeline
from agv_common.pacing import RecorderPacer
from agv_common.quick_log import QuickLoggingNode
from agv_common.wheels import JOINT_NAMES
from agv_common.node import (READER_DEPTH, Diagnostics, LiveParameters, ParamSpec, Throttle,
                             declare_params, run_node)
from agv_msgs.msg import ActuatorCommand, PlantState as PlantStateMsg
from agv_msgs.srv import ResetPlant
from agv_vehicle import load_vehicle_params

from .plant import (PATCH_FORMAT, Plant, PlantSettings, controlled_stop_motor_torque,
                    controlled_stop_torques, floor_patches_from)
from .realtime import RealtimeGrid
from .sensors import Sensors, sensor_settings_from

PARAMS = (
    ParamSpec("time_mode", "lockstep", "how simulated time advances", choices=("lockstep", "realtime")),
    ParamSpec("vehicle_params_file", "", "vehicle parameter YAML ('' = agv_vehicle's ats_agv.yaml)"),
    ParamSpec("plant_params_file", "", "a different vehicle/tyre YAML for the plant ('' = the same)"),
    ParamSpec("mu_scale", [1.0, 1.0, 1.0, 1.0], "plant friction per wheel relative to the tyre model "
              "(each in (0, 3]; live: a wet patch or a dusty floor mid-run)", live=True),
    ParamSpec("floor_patches", [""], "floor patches of their own friction, each " + PATCH_FORMAT
              + " ([''] = none)"),
    ParamSpec("integration_step", 1.0 / 6400.0, "longest integration substep (whole substeps per control "
              "sample)", "s", 1e-6, 0.01),
    ParamSpec("self_aligning", False, "add the self-aligning moment (pneumatic trail)"),
    ParamSpec("initial_pose", [0.0, 0.0, 0.0], "initial world pose", "m, m, rad"),
    ParamSpec("initial_velocity", [0.0, 0.0, 0.0], "initial body velocity", "m/s, m/s, rad/s"),
    ParamSpec("command_timeout", 1.0, "lockstep: wall time to wait for a command before the sample is "
              "offered again; realtime: the longest wait for the answer to the first sample before the "
              "wall clock starts anyway (wheels braked)", "s", 0.001, 3600.0),
    ParamSpec("realtime_lead_in_samples", 8, "realtime: samples stepped as their commands come, before "
              "the wall clock starts (the vehicle at rest; the chain's first passes take longer than a "
              "sample: first publications, first solves on live data)", "", 1, 4000),
    ParamSpec("command_timeout_samples", 4, "realtime: a command answering a sample older than this many "
              "samples is stale: controlled stop", "", 1, 1000),
    ParamSpec("stop_deceleration", 3.0, "deceleration of the controlled stop (within the tyres' envelope "
              "down to mu 0.3)", "m/s^2", 0.1, 10.0),
    ParamSpec("command_window_samples", 40, "realtime: commands stamped further back than this are "
              "refused", "", 1, 100000),
    ParamSpec("recorder_window", 0.05, "lockstep: hold a sample while it is this far ahead of what the recorder "
              "reports received on every loop topic (further behind, its shared-memory port overflows and the "
              "repair comes late or never); 0 = never wait", "s", 0.0, 0.9),
    ParamSpec("min_clock_subscribers", 1, "lockstep starts when this many nodes listen to /clock", "", 0, 100),
    ParamSpec("autostart", True, "start lockstep by itself (false: wait for the start service)"),
    ParamSpec("end_time", 0.0, "stop stepping at this simulated time (0 = never)", "s", 0.0, 1e6),
    ParamSpec("timing_log", "", "realtime: write each sample's timing (sensors out, command back, late) "
              "to this .npz when the run finishes or the node stops ('' = none)"),
    ParamSpec("sensor_noise", True, "noise and bias on the sensors (false: ideal sensors)"),
    ParamSpec("seed", 1, "sensor noise seed", "", 0, 2**31 - 1),
    ParamSpec("wheel_speed_noise", 0.05, "wheel encoder speed noise", "rad/s", 0.0, 10.0),
    ParamSpec("steer_angle_noise", 0.0005, "steer encoder angle noise", "rad", 0.0, 1.0),
    ParamSpec("steer_rate_noise", 0.01, "steer encoder rate noise", "rad/s", 0.0, 10.0),
    ParamSpec("gyro_noise", 0.005, "gyro noise", "rad/s", 0.0, 1.0),
    ParamSpec("gyro_bias", 0.002, "gyro bias", "rad/s", -1.0, 1.0),
    ParamSpec("accel_noise", 0.05, "accelerometer noise", "m/s^2", 0.0, 10.0),
    ParamSpec("accel_bias", 0.0, "accelerometer bias", "m/s^2", -5.0, 5.0),
    ParamSpec("magnet_rate", 100.0, "magnet-grid fix rate", "Hz", 0.1, 1000.0),
    ParamSpec("magnet_noise", 0.005, "magnet-grid position noise", "m", 0.0, 1.0),
    ParamSpec("magnet_yaw_noise", 0.002, "magnet-grid heading noise", "rad", 0.0, 1.0),
    READER_DEPTH,
)


class PlantSimNode(QuickLoggingNode):
    def __init__(self, **kwargs):
        super().__init__("plant_sim_node", **kwargs)
        p = declare_params(self, PARAMS)
        self.p = p
        params = load_vehicle_params(p["vehicle_params_file"] or None)
        plant_params = load_vehicle_params(p["plant_params_file"]) if p["plant_params_file"] else params
        self.plant = Plant(plant_params, PlantSettings(integration_step=p["integration_step"],
                                                       mu_scale=tuple(p["mu_scale"]),
                                                       self_aligning=p["self_aligning"],
                                                       floor_patches=floor_patches_from(p["floor_patches"])))
        self.dt_ns = int(round(params.control.sample_time * 1e9))
        self.loop_qos = qos.for_rate(params.control.sample_rate, p["reader_depth"])
        self.sensors = Sensors(sensor_settings_from(p), params.control.sample_rate)
        self.plant.reset(p["initial_pose"], p["initial_velocity"])
        self.gear = (params.drive.gear_ratio, params.steer.gear_ratio)
        self.motor_limits = (params.drive.motor_torque_limit, params.steer.motor_torque_limit)
        self.stop_motor_torque = controlled_stop_motor_torque(params, p["stop_deceleration"])
        self.throttle = Throttle(1.0)
        self.diag = Diagnostics(self, "agv_plant_sim")
        self.live = LiveParameters(self, PARAMS, p, self.build_friction, self.diag)
        self.pub_clock = wire.WirePublisher(self, Clock, topics.CLOCK, self.loop_qos.publish)
        self.pub_joint = wire.WirePublisher(self, JointState, topics.JOINT_STATES, self.loop_qos.publish)
        self.pub_imu = wire.WirePublisher(self, Imu, topics.IMU, self.loop_qos.publish)
        self.pub_magnet = wire.WirePublisher(self, PoseWithCovarianceStamped, topics.MAGNET_GRID, self.loop_qos.publish)
        self.pub_truth = wire.WirePublisher(self, Odometry, topics.GROUND_TRUTH, self.loop_qos.publish)
        self.pub_state = wire.WirePublisher(self, PlantStateMsg, topics.PLANT_STATE, self.loop_qos.publish)
        self.encoders = dict(imu=wire.ImuEncoder(topics.BODY_FRAME), joint=wire.JointStateEncoder(JOINT_NAMES),
                             magnet=wire.PoseWithCovarianceEncoder(topics.WORLD_FRAME), clock=wire.ClockEncoder(),
                             truth=wire.OdometryEncoder(topics.WORLD_FRAME, topics.BODY_FRAME))
        wire.subscribe_decoded(self, ActuatorCommand, topics.ACTUATOR_COMMAND, self.on_command, self.loop_qos.control,
                               self.reject_command)
        gn, an, mn, myn = p["gyro_noise"], p["accel_noise"], p["magnet_noise"], p["magnet_yaw_noise"]
        self.sensor_variances = (gn * gn, an * an, np.diag([mn * mn, mn * mn, myn * myn]))
        self.create_service(ResetPlant, topics.RESET_PLANT, self.on_reset)
        self.pacer = RecorderPacer(p["recorder_window"])
        self.held_for_recorder = False          # lockstep: sample k stepped, not yet published
        if p["time_mode"] == "lockstep" and p["recorder_window"] > 0.0:
            wire.subscribe_decoded(self, Clock, topics.RECORDER_PROGRESS, self.on_recorder_progress, qos.CLOCK,
                                   lambda exc: self.get_logger().warn(f"recorder progress rejected: {exc}",
                                                                      throttle_duration_sec=1.0))
        self.create_service(Trigger, topics.START_SIM, self.on_start)
        self.start_requested = p["autostart"]
        self.k = 0
        self.lockstep = p["time_mode"] == "lockstep"
        self.started = False
        self.waiting_since = None           # wall time the current lockstep sample was published
        self.last_valid = None              # (drive, steer) motor torques
        self.last_valid_stamp = None        # stamp of the sample the last valid command answered
        self.hold_mode = False
        self.counts = dict(steps=0, rejected=0, past=0, future=0, late=0, missing=0, timeouts=0,
                           overruns=0, republished=0, stops=0, unpublished=0,
                           published=0, answered=0)   # distinct samples sent out / given a command of their own
        self.last_published_k = None
        self.stopping = False
        self.stop_reason: str | None = None     # why the vehicle is being stopped (said once)
        self.grid = RealtimeGrid(params.control.sample_time)   # realtime: the wall-clock grid
        self.lead_in_done = False               # realtime: the lead-in's samples are answered
        self.lead_in_offered = None             # realtime: wall time the lead-in's current sample was offered
        self.first_offer = None                 # realtime: wall times sample 0 was first / a sample last offered
        self.last_offer = 0.0
        self.stopping_done = False
        self.latency = LatencyRecorder(keep=20_000)   # realtime: sample published -> its command back [s]
        self.timeline = SampleTimeline(params.control.sample_time) \
            if p["timing_log"] and not self.lockstep else None          # realtime: per sample, for a plot
        self.last_sample = None
        self.create_timer(0.05, self.on_watchdog)
        if not self.lockstep:
            self.create_timer(params.control.sample_time, self.on_realtime_tick)
        self.get_logger().info(f"plant sim ready: {p['time_mode']}, dt {self.dt_ns / 1e6:.3f} ms, "
                               f"{self.plant.substeps} substeps of {self.plant.h * 1e6:.0f} us, mu {p['mu_scale']}")

    # --- publishing ------------------------------------------------------------------------------
    def publish_sample(self) -> None:
        """Publish the sensors of sample k first (the IMU first: the estimator predicts with it while
        the encoders are on their way; the servos wait for the encoders), then /clock (the
        trajectory), then ground truth and the plant state (only recorded)."""
        t_ns = self.k * self.dt_ns
        st, out = self.plant.state, self.plant.outputs
        if self.last_published_k != self.k:
            self.last_published_k = self.k
            self.counts["published"] += 1
        if self.last_sample is None or self.last_sample[0] != self.k:   # a re-offer keeps its noise
            self.last_sample = (self.k, self.sensors.sample(st, out))
        s = self.last_sample[1]
        gyro_var, accel_var, magnet_cov = self.sensor_variances
        enc = self.encoders
        if not self.lockstep:     # before the sensors go out: a subscriber in this process may answer inside
            now = time.monotonic()
            self.latency.sent(t_ns, now)
            if self.timeline is not None:
                self.timeline.sent(self.k, now)
        self.pub_imu.publish_bytes(enc["imu"].encode(t_ns, s.gyro_z, s.accel[0], s.accel[1], gyro_var, accel_var))
        self.pub_joint.publish_bytes(enc["joint"].encode(t_ns, s.wheel_angle, s.omega, s.delta, s.delta_rate))
        if s.magnet is not None:
            self.pub_magnet.publish_bytes(enc["magnet"].encode(t_ns, s.magnet, magnet_cov))
        self.pub_clock.publish_bytes(enc["clock"].encode(t_ns))
        self.pub_truth.publish_bytes(enc["truth"].encode(t_ns, st.pose, st.body_velocity))
        self.pub_state.send(
            t_ns, kappa=st.kappa, alpha=st.alpha, fx=out.fx, fy=out.fy, fz=out.fz, omega=st.omega,
            delta=st.delta, drive_torque=st.drive_torque, steer_torque=st.steer_torque,
            body_velocity=st.body_velocity, body_acceleration=out.body_acceleration, mu_scale=self.plant.mu)
        self.waiting_since = time.monotonic()

    # --- commands --------------------------------------------------------------------------------
    def validate(self, msg: ActuatorCommand):
        drive = finite_array("actuator_command.drive_torque", msg["drive_torque"], 4)
        steer = finite_array("actuator_command.steer_torque", msg["steer_torque"], 4)
        if msg["mode"] not in (ActuatorCommand.MODE_RUN, ActuatorCommand.MODE_HOLD):
            raise MessageError(f"unknown mode {msg['mode']}")
        for name, torque, limit in (("drive", drive, self.motor_limits[0]), ("steer", steer, self.motor_limits[1])):
            peak = float(np.abs(torque).max())
            if peak > limit * (1.0 + 1e-9):
                raise MessageError(f"{name} torque {peak:.4g} N m beyond the motor limit {limit:.4g} N m")
        return drive, steer

    def reject_command(self, exc: MessageError) -> None:
        self.counts["rejected"] += 1
        if self.throttle.due("rejected"):
            self.get_logger().error(f"command rejected: {exc}; holding the last valid command "
                                    f"({self.counts['rejected']} rejected so far)")
        self.diag.error(f"command rejected: {exc}", **self.counts)

    def on_command(self, msg) -> None:
        stamp = msg.stamp_ns
        current = self.k * self.dt_ns
        if self.lockstep:
            if not self.started:
                return
            if stamp != current:
                self.refuse_stamp(stamp, "past" if stamp < current else "future", "waiting for")
                return
        elif stamp > current or stamp < current - self.p["command_window_samples"] * self.dt_ns:
            self.refuse_stamp(stamp, "future" if stamp > current else "past", "current sample")
            return
        try:
            drive, steer = self.validate(msg)
            if not self.lockstep:
                now = time.monotonic()
                self.latency.answered(stamp, now)
                if self.timeline is not None:
                    self.timeline.answered(stamp // self.dt_ns, now)
            self.hold_mode = msg["mode"] == ActuatorCommand.MODE_HOLD
            self.last_valid = (drive, steer)
            if self.last_valid_stamp is None or stamp > self.last_valid_stamp:
                self.counts["answered"] += 1
            self.last_valid_stamp = stamp
        except MessageError as exc:
            self.reject_command(exc)
        if not self.lockstep:
            if not self.started and self.start_requested and stamp == current and self.last_valid_stamp == stamp:
                self.lead_in_answered()
            return
        self.advance()
        if self.finished():
            return
        self.publish_paced()

    def publish_paced(self) -> None:
        """Lockstep: publish sample k unless the recorder is too far behind it; then it goes out
        with the recorder's next report (or the watchdog's check)."""
        if self.pacer.hold(self.k * self.dt_ns, time.monotonic()):
            self.held_for_recorder = True
            self.waiting_since = None        # not waiting for a command: nothing is offered yet
            return
        if self.held_for_recorder and self.pacer.gave_up:
            self.get_logger().error(f"the recorder reported no progress for {self.pacer.give_up_s} s: "
                                    "going on without waiting for it (the bag may lose samples)")
        self.held_for_recorder = False
        self.publish_sample()

    def on_recorder_progress(self, msg) -> None:
        self.pacer.report(msg.stamp_ns)
        if self.held_for_recorder:
            self.publish_paced()

    def refuse_stamp(self, stamp: int, key: str, what: str) -> None:
        self.counts[key] += 1
        if self.throttle.due(key):
            self.get_logger().warn(f"command stamped {stamp * 1e-9:.4f} s dropped ({key}; {what} "
                                   f"{self.k * self.dt_ns * 1e-9:.4f} s; {self.counts[key]} so far)")

    def finished(self) -> bool:
        """True (and said once) when the simulated time reached ``end_time``."""
        end = self.p["end_time"]
        if end <= 0.0 or self.k * self.dt_ns < end * 1e9:
            return False
        if not self.stopping_done:
            self.stopping_done = True
            self.waiting_since = None
            self.get_logger().info(f"end_time {end:.3f} s reached: simulation finished")
            latency = self.latency.summary() if not self.lockstep else {}
            if latency:
                self.get_logger().info(
                    f"realtime: {self.counts['steps']} samples, {self.counts['late']} late, {self.counts['missing']} "
                    f"missing, {self.counts['overruns']} skipped; command latency p50 / p99 / max "
                    f"{latency['command_latency_p50_us']} / {latency['command_latency_p99_us']} / "
                    f"{latency['command_latency_max_us']} us")
            self.save_timeline()
            self.diag.ok("finished", sim_time=self.k * self.dt_ns * 1e-9, **self.counts, **latency)
            self.diag.publish(force=True)
        return True

    def save_timeline(self) -> None:
        if self.timeline is not None:
            self.timeline.save_once(self.p["timing_log"], self.get_logger())

    def close(self) -> None:
        self.save_timeline()

    def safe_stop_torques(self):
        """Controlled stop: each wheel braked towards rest at ``stop_deceleration`` (not at the
        torque limit: the tyres stay far inside their envelope), the steer angles held."""
        st = self.plant.state
        return controlled_stop_torques(st.omega, st.delta_rate, self.stop_motor_torque)

    def command_stale(self) -> bool:
        """No valid command, or (realtime) the newest answers a sample more than
        ``command_timeout_samples`` old; lockstep never steps on an unanswered sample."""
        if self.last_valid is None:
            return True
        if self.lockstep:
            return False
        return self.k * self.dt_ns - self.last_valid_stamp > self.p["command_timeout_samples"] * self.dt_ns

    @staticmethod
    def build_friction(p: dict) -> np.ndarray:
        """The plant's friction of a (live) mu_scale; ValueError refuses it."""
        return np.asarray(PlantSettings(mu_scale=tuple(p["mu_scale"])).mu_scale, float)

    def advance(self) -> None:
        mu = self.live.take()               # a parameter change takes effect at a sample boundary
        if mu is not None:
            self.plant.set_friction(mu)
        stale = self.command_stale()
        announce = False
        if self.hold_mode or stale:
            reason = "MODE_HOLD" if self.hold_mode else \
                "no command yet" if self.last_valid is None else \
                f"no valid command for {self.p['command_timeout_samples']} samples"
            if reason != self.stop_reason:      # said once per reason
                if reason == "no command yet":  # realtime start: it steps before the first answer
                    self.get_logger().info("no command yet: wheels braked, steer held until the first one")
                else:
                    self.counts["stops"] += 1
                    last = "" if self.last_valid_stamp is None else \
                        f" (last valid command for t = {self.last_valid_stamp * 1e-9:.4f} s)"
                    self.get_logger().warn(f"controlled stop at t = {self.k * self.dt_ns * 1e-9:.4f} s: {reason}{last}")
                    announce = True
                self.stop_reason = reason
            self.stopping = True
            drive, steer = self.safe_stop_torques()
        else:
            if self.stop_reason not in (None, "no command yet"):
                self.get_logger().info(f"commands back at t = {self.k * self.dt_ns * 1e-9:.4f} s: running")
                announce = True
            self.stopping = False
            self.stop_reason = None
            drive, steer = self.last_valid
        self.plant.step(drive, steer)
        self.k += 1
        self.counts["steps"] += 1
        self.diag.progress_ns = self.k * self.dt_ns
        self.say_state(force=announce)

    def unanswered(self) -> int:
        """Samples sent out that got no command of their own (realtime: the DIA shed them; the
        simulator held the last command and counted them late). The current sample is not counted
        while its command may still come. For the run's bag accounting."""
        current_answered = self.last_valid_stamp is not None and self.last_valid_stamp >= self.k * self.dt_ns
        pending = self.last_published_k == self.k and not current_answered    # sent out, may still come
        c = self.counts
        return max(0, c["published"] - c["answered"] - int(pending))

    def say_state(self, force: bool = False) -> None:
        """The diagnostic of the current state (at most 1 Hz unless forced): running, or the
        controlled stop and its reason (ERROR when commands were lost, WARN on MODE_HOLD)."""
        if not force and not self.diag.due():
            return
        values = dict(sim_time=self.k * self.dt_ns * 1e-9, unanswered=self.unanswered(), **self.counts)
        if not self.lockstep:
            values.update(self.latency.summary())
        if not self.stopping or self.stop_reason == "no command yet":
            self.diag.ok("running", **values)
        elif self.stop_reason == "MODE_HOLD":
            self.diag.warn("controlled stop: MODE_HOLD", **values)
        else:
            self.diag.error(f"controlled stop: {self.stop_reason}", **values)
        self.diag.publish(force=force)

    # --- timers ----------------------------------------------------------------------------------
    def on_watchdog(self) -> None:
        if self.held_for_recorder:
            self.publish_paced()              # the recorder may have stopped reporting
            if self.held_for_recorder:
                self.diag.warn("holding the next sample for the recorder", **self.counts)
        self.diag.values.update(self.counts, recorder_waits=self.pacer.waits,
                                recorder_waited_s=round(self.pacer.waited_s, 3))
        self.diag.values["sim_time"] = self.k * self.dt_ns * 1e-9
        self.diag.publish()                 # at most 1 Hz: the counters stay visible while waiting
        if self.lockstep and not self.started:
            if (self.start_requested and self.pub_clock.get_subscription_count() >= self.p["min_clock_subscribers"]
                    and self.count_publishers(topics.ACTUATOR_COMMAND) >= 1):
                self.started = True
                self.get_logger().info("lockstep started")
                self.publish_sample()
            return
        if self.lockstep and self.waiting_since is not None:
            waited = time.monotonic() - self.waiting_since
            if waited > self.p["command_timeout"]:
                self.counts["timeouts"] += 1
                if self.throttle.due("timeout"):
                    self.get_logger().error(
                        f"no command for t = {self.k * self.dt_ns * 1e-9:.4f} s within "
                        f"{self.p['command_timeout']} s: holding (not stepping)")
                self.diag.error("holding: command missing", waiting_for=self.k * self.dt_ns * 1e-9,
                                **self.counts)
                self.diag.publish()
                self.counts["republished"] += 1
                self.publish_sample()   # offer the sample again (a message may have been lost)

    MAX_CATCH_UP = 8     # realtime: at most this many steps on one late timer tick

    def on_realtime_tick(self) -> None:
        """Step as many samples as the wall clock asks since the start (a late tick catches up, up
        to MAX_CATCH_UP steps; beyond that the samples are counted as overruns and the clock is
        re-anchored), then publish the newest sample only: an overloaded host shows as gaps in
        the sensor stamps, not as simulated time falling behind the wall clock. The ticks fall
        mid-sample (agv_plant_sim.realtime.RealtimeGrid)."""
        if not self.start_requested or self.finished():
            return
        now = time.monotonic()
        if not self.started:
            if not self.lead_in_complete(now):
                return
            self.started = True
            self.grid.anchor(now, self.k)
        due = self.grid.due(now)
        steps = 0
        while self.k < due and steps < self.MAX_CATCH_UP and not self.finished():
            # The step from sample k takes k's own command: an older one (held) is late.
            if self.last_valid is None or self.last_valid_stamp < self.k * self.dt_ns:
                self.counts["missing" if self.last_valid is None else "late"] += 1
                if self.timeline is not None:
                    self.timeline.mark_late(self.k)
            self.advance()
            steps += 1
        if self.k < due and not self.finished():
            self.counts["overruns"] += due - self.k
            if self.throttle.due("overrun"):
                self.get_logger().warn(f"realtime: {due - self.k} samples behind the wall clock after "
                                       f"{steps} catch-up steps: skipped ({self.counts['overruns']} so far)")
            self.grid.anchor(now, self.k - 1)
        if steps:
            # the samples stepped on the way (a late tick) were never published: no sensors, no
            # command, nothing in the bag for them (each is counted late above)
            self.counts["unpublished"] += steps - 1
            self.publish_sample()

    def lead_in_answered(self) -> None:
        """Realtime lead-in: the current sample was answered; step it at once and offer the next,
        until ``realtime_lead_in_samples`` are answered (then the next tick starts the clock)."""
        if self.k + 1 >= self.p["realtime_lead_in_samples"]:
            self.lead_in_done = True
            return
        self.advance()
        self.publish_sample()
        self.last_offer = self.lead_in_offered = time.monotonic()

    def lead_in_complete(self, now: float) -> bool:
        """Realtime start: offer the lead-in's current sample (again every 0.25 s) until the
        lead-in's samples are answered, so the chain's first passes (first publications, first
        solves on live data) are not paced by the wall clock and the run does not begin with stale
        commands. When a lead-in sample has no answer after ``command_timeout``, the clock starts
        anyway (with the wheels braked until a command comes, if none came yet)."""
        if self.lead_in_done:
            waited = 0.0 if self.first_offer is None else now - self.first_offer
            self.get_logger().info(f"realtime stepping started: {self.k + 1} lead-in samples answered in "
                                   f"{1e3 * waited:.0f} ms")
            return True
        if self.lead_in_offered is not None and now - self.lead_in_offered > self.p["command_timeout"]:
            braked = " with the wheels braked" if self.last_valid is None else ""
            self.get_logger().error(f"no answer to lead-in sample {self.k} within {self.p['command_timeout']} s: "
                                    f"realtime stepping starts{braked}")
            return True
        if self.first_offer is None or now - self.last_offer >= 0.25:
            self.first_offer = self.first_offer or now
            self.lead_in_offered = self.lead_in_offered or now
            self.last_offer = now
            self.publish_sample()
        return False

    def on_start(self, request, response):
        self.start_requested = True
        response.success = True
        response.message = "lockstep starts once /clock and the command are matched" if self.lockstep \
            else "running in realtime"
        return response

    def on_reset(self, request, response):
        self.plant.reset(list(request.pose), list(request.body_velocity))
        response.success, response.message = True, f"reset to {list(request.pose)} at t = {self.k * self.dt_ns * 1e-9:.3f} s"
        self.get_logger().info(response.message)
        return response


def main(args=None):
    return run_node(PlantSimNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
