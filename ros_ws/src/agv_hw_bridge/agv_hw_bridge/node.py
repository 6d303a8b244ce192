"""hw_bridge_node: the real ATS/AGV behind the simulator's topics (rclpy shell over agv_hw_bridge.bridge).

Subscribes /agv/actuator_command; publishes /agv/joint_states, /agv/imu, /agv/magnet_grid, /clock
(the vehicle's sample time) and /diagnostics. Towards the vehicle: CANopen over python-can, the
bridge the SYNC producer. lockstep: the next SYNC goes out once the command of the sample is
written (a sample whose command does not come within ``command_timeout`` is offered again);
realtime: SYNC on a timer at the control rate, a command older than ``stale_samples`` stops the
drives. /agv/bridge/reset (std_srvs/Trigger) releases a latched stop once its cause has cleared.
"""

from __future__ import annotations

import time

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from std_srvs.srv import Trigger

from agv_common import qos, topics, wire
from agv_common.node import (READER_DEPTH, Diagnostics, ParamSpec, Throttle, declare_params,
                             run_node)
from agv_common.latency import SampleTimeline
from agv_common.quick_log import QuickLoggingNode
from agv_common.wheels import JOINT_NAMES
from agv_msgs.msg import ActuatorCommand
from agv_plant_sim.realtime import RealtimeGrid
from agv_vehicle import load_vehicle_params

from .bridge import PAPER_SAMPLES, BringUpError, HardwareBridge
from .bus_budget import bus_cycles, check_budget
from .buses import INTERFACES, channels_from, open_buses
from .can_config import load_can_config
from .ros_logging import route_to_ros, unroute

REALTIME_ANSWER_SHARE = 0.4      # realtime: of the sample period, the wait for the drives' answers to a SYNC
DISTURBED_FOR_S = 2.0            # the status says WARN this long after a bus's last recovered error [s]
DRIVE_WARN_S = 2.0               # a drive's own status says WARN this long after an answer of its was missing [s]

PARAMS = (
    ParamSpec("time_mode", "lockstep", "lockstep: SYNC once the command is written; realtime: SYNC on a timer",
              choices=("lockstep", "realtime")),
    ParamSpec("can_interface", "socketcan", "python-can interface", choices=INTERFACES),
    ParamSpec("can_channels", [""], "BUS=CHANNEL per bus ([''] = the CAN configuration's channels)"),
    ParamSpec("bridge_params_file", "", "the vehicle's CAN configuration ('' = agv_hw_bridge's ats_agv_can.yaml)"),
    ParamSpec("vehicle_params_file", "", "vehicle parameter YAML ('' = agv_vehicle's ats_agv.yaml)"),
    ParamSpec("answer_timeout", 0.2, "lockstep: wall time to wait for the drives' answers to a SYNC "
              "(realtime: 0.4 of the sample period, or the worst case of the answers on the wire if longer)",
              "s", 0.0005, 10.0),
    ParamSpec("answer_burst_timeout", 0.025, "lockstep: wall time the rest of a SYNC's answers may take after the "
              "first (a frame missing after that is lost)", "s", 0.0005, 10.0),
    ParamSpec("command_timeout", 0.5, "lockstep: wall time to wait for a command before the sample is "
              "offered again", "s", 0.001, 3600.0),
    ParamSpec("realtime_lead_in_samples", 8, "realtime: the first samples, each SYNCed once the command of the "
              "one before is written (or after command_timeout), before the SYNC goes on the wall clock: the "
              "control chain's first passes are not paced (the vehicle stands, its drives at zero torque)", "",
              0, 1000),
    ParamSpec("stale_samples", 4, "realtime: no command for more than this many samples stops the drives", "",
              1, 1000),
    ParamSpec("master_stall_timeout", 0.1, "realtime, once on the wall clock: the cycle sends no SYNC for this long "
              "and the bridge's heartbeat is withheld, so the drives stop by themselves", "s", 0.005, 10.0),
    ParamSpec("magnet_rate", 100.0, "magnet-grid fix rate (for the bus budget)", "Hz", 0.1, 1000.0),
    ParamSpec("gyro_variance", 2.5e-5, "yaw-rate variance published with the IMU", "rad^2/s^2", 0.0, 1.0),
    ParamSpec("accel_variance", 2.5e-3, "acceleration variance published with the IMU", "m^2/s^4", 0.0, 100.0),
    ParamSpec("magnet_position_variance", 2.5e-5, "magnet-grid position variance", "m^2", 0.0, 1.0),
    ParamSpec("magnet_yaw_variance", 4e-6, "magnet-grid heading variance", "rad^2", 0.0, 1.0),
    ParamSpec("bring_up_timeout", 30.0, "how long to ask drives that do not answer yet (they may still boot)",
              "s", 0.0, 600.0),
    ParamSpec("autostart", True, "start cycling by itself (false: wait for /agv/bridge/start)"),
    ParamSpec("end_time", 0.0, "stop cycling at this sample time (0 = never)", "s", 0.0, 1e6),
    ParamSpec("timing_log", "", "realtime: write each sample's timing (SYNC out, command written, late) "
              "to this .npz when the run finishes or the node stops ('' = none)"),
    READER_DEPTH,
)


class HwBridgeNode(QuickLoggingNode):
    def __init__(self, **kwargs):
        super().__init__("hw_bridge_node", **kwargs)
        p = declare_params(self, PARAMS)
        self.p = p
        vehicle = load_vehicle_params(p["vehicle_params_file"] or None)
        cfg = load_can_config(p["bridge_params_file"] or None, vehicle)
        cfg = cfg.with_channels(channels_from(p["can_channels"], cfg))
        self.log = self.get_logger()
        self.log_routes = route_to_ros(self.log)     # canopen's SDO aborts and the core's latches, here
        for load in check_budget(cfg, vehicle.control.sample_rate, p["magnet_rate"]):
            self.log.info(load.line())
        self.lockstep = p["time_mode"] == "lockstep"
        self.dt = vehicle.control.sample_time
        cycles = bus_cycles(cfg)
        for cycle in cycles:
            self.log.info(cycle.line(self.dt))
        self.loop_qos = qos.for_rate(vehicle.control.sample_rate, p["reader_depth"])
        # Realtime: a share of the period, but never less than the answers can take on the wire
        # (an answer still on the bus is not missing).
        self.answer_timeout = p["answer_timeout"] if self.lockstep else \
            max(REALTIME_ANSWER_SHARE * self.dt, max(c.answers_s for c in cycles))
        self.bridge = HardwareBridge(cfg, open_buses(cfg, p["can_interface"]), self.dt, p["stale_samples"])
        self.bridge.connect()
        if p["timing_log"] and not self.lockstep:
            self.bridge.timeline = SampleTimeline(self.dt, label="SYNC to command written")
        self.diag = Diagnostics(self, "agv_hw_bridge")
        deadline = time.monotonic() + p["bring_up_timeout"]
        while True:
            try:
                for line in self.bridge.bring_up():
                    self.log.info(line)
                break
            except BringUpError as exc:
                if "does not answer" in str(exc) and time.monotonic() < deadline:
                    self.log.info(f"waiting for the vehicle: {exc}", throttle_duration_sec=5.0)
                    continue                        # drives still booting: ask again
                self.diag.error(f"bring-up failed: {exc}")
                self.diag.publish(force=True)
                self.bridge.disconnect()
                raise
        self.throttle = Throttle(1.0)
        self.disturbances_said = 0          # the bridge's bus_disturbances count at the last line about them
        self.disturbed_since_k = -1         # ... and its sample: the line names the buses disturbed since
        self.drive_parts: list = []         # the drives' statuses still to send (agv_common.node.Diagnostics.publish_part)
        self.pub_clock = wire.WirePublisher(self, Clock, topics.CLOCK, self.loop_qos.publish)
        self.pub_joint = wire.WirePublisher(self, JointState, topics.JOINT_STATES, self.loop_qos.publish)
        self.pub_imu = wire.WirePublisher(self, Imu, topics.IMU, self.loop_qos.publish)
        self.pub_magnet = wire.WirePublisher(self, PoseWithCovarianceStamped, topics.MAGNET_GRID, self.loop_qos.publish)
        self.encoders = dict(imu=wire.ImuEncoder(topics.BODY_FRAME), joint=wire.JointStateEncoder(JOINT_NAMES),
                             magnet=wire.PoseWithCovarianceEncoder(topics.WORLD_FRAME), clock=wire.ClockEncoder())
        pv, yv = p["magnet_position_variance"], p["magnet_yaw_variance"]
        self.magnet_cov = np.diag([pv, pv, yv])
        wire.subscribe_decoded(self, ActuatorCommand, topics.ACTUATOR_COMMAND, self.on_command, self.loop_qos.control,
                               self.on_bad_message)
        self.create_service(Trigger, topics.RESET_BRIDGE, self.on_reset)
        self.create_service(Trigger, topics.START_BRIDGE, self.on_start)
        self.start_requested = p["autostart"]
        self.started = False
        self.done = False
        self.waiting_since = None
        self.offered = None                       # the encoded messages of the current sample
        self.counts = dict(republished=0, dropped=0, bad_messages=0)
        self.create_timer(0.05, self.on_watchdog)
        self.grid = RealtimeGrid(self.dt)           # realtime: sample k's slot on the wall clock
        self.lead_in_left = 0 if self.lockstep else p["realtime_lead_in_samples"]
        self.lead_in_offered = None                 # realtime: wall time the lead-in's sample went out
        self.lead_in_began = None
        self.in_lead_in = False                     # within lead_in_sample (its loop takes the next sample on)
        self.lead_in_next = False                   # ... and the current one was answered within it
        if not self.lockstep:
            self.create_timer(self.dt, self.on_tick)

    # --- samples --------------------------------------------------------------------------------
    def cycle(self) -> None:
        """Lockstep: samples until one the control chain can answer (its joint state and IMU out);
        a sample it cannot answer passes at once, the drives keeping their last RPDO, as on a bus
        that does not wait."""
        while not self.sample() and not self.finished():
            pass

    def sample(self, advance: int = 1) -> bool:
        """SYNC (``advance`` sample slots on), the drives' answers, the fault checks, then the
        sample's messages; True when the control chain can answer it. The realtime lead-in waits
        for the answers as lockstep does (the vehicle's first answers are not paced either)."""
        b = self.bridge
        b.begin_sample(advance)
        paced = self.lockstep or self.lead_in_left > 0
        b.wait_for_answers(self.p["answer_timeout"] if paced else self.answer_timeout,
                           burst_s=self.p["answer_burst_timeout"] if paced else None)
        was_latched = b.latched
        joints, sensors = b.collect()
        newly_latched = b.latched and not was_latched      # the core said it (agv_hw_bridge.ros_logging)
        if joints is not None and joints.papered and self.throttle.due("papered"):
            self.log.warn(f"no answer from {', '.join(joints.papered)} at t = {b.stamp_ns * 1e-9:.4f} s: previous "
                          f"value ({b.counts['missing_answers']} missing so far)")
        self.say_disturbances()
        if joints is None and self.throttle.due("withheld"):
            self.log.error(f"joint state of t = {b.stamp_ns * 1e-9:.4f} s withheld: " + "; ".join(b.withheld_because)
                           + f" (a missing answer stands in with the previous value for at most {PAPER_SAMPLES} samples)")
        self.offered = self.encode(joints, sensors)
        self.publish_offered()
        if self.lockstep or newly_latched:     # realtime: the 1 Hz status waits for the RPDOs (on_command)
            self.say_state(force=bool(newly_latched))
        answerable = joints is not None and sensors.imu is not None
        if not answerable:
            self.waiting_since = None
        return answerable

    def say_disturbances(self) -> None:
        """A line (at most one a second) when error frames of errors the bus recovered from came."""
        b = self.bridge
        if b.counts["bus_disturbances"] > self.disturbances_said and self.throttle.due("disturbed"):
            self.disturbances_said = b.counts["bus_disturbances"]
            with b.cond:                    # the buses' reader adds to it
                disturbed = dict(b.bus_disturbed)
            said = "; ".join(f"bus {bus}: {what}" for bus, (k, what) in disturbed.items() if k >= self.disturbed_since_k)
            self.disturbed_since_k = b.k
            self.log.warn(f"{said} at t = {b.stamp_ns * 1e-9:.4f} s: recovered by the controllers, no stop "
                          f"({self.disturbances_said} error frames so far)")

    def encode(self, joints, sensors) -> list:
        t_ns, enc, out = self.bridge.stamp_ns, self.encoders, []
        if sensors.imu is not None:
            yaw_rate, ax, ay = sensors.imu
            out.append((self.pub_imu, enc["imu"].encode(t_ns, yaw_rate, ax, ay, self.p["gyro_variance"],
                                                         self.p["accel_variance"])))
        if joints is not None:
            out.append((self.pub_joint, enc["joint"].encode(t_ns, joints.wheel_angle, joints.omega, joints.delta,
                                                             joints.delta_rate)))
        if sensors.magnet is not None:
            out.append((self.pub_magnet, enc["magnet"].encode(t_ns, np.asarray(sensors.magnet), self.magnet_cov)))
        out.append((self.pub_clock, enc["clock"].encode(t_ns)))
        return out

    def publish_offered(self) -> None:
        """The sample's messages out, the command awaited from now on (the timeline's "published"
        is when they begin to go out). Said before they go: with the control chain in this process
        (agv_bringup --layout bridge_chain) its command comes back inside the joint state's
        publication, by a direct call, before that returns."""
        self.waiting_since = time.monotonic()
        # every sample (not only with the 1 Hz status): the runner dates a lockstep stall by it
        self.diag.progress_ns = self.bridge.stamp_ns
        if self.bridge.timeline is not None:
            self.bridge.timeline.published(self.bridge.k, self.waiting_since)
        for pub, data in self.offered:
            pub.publish_bytes(data)

    def say_waiting(self, readers: int, writers: int) -> None:
        """Before the first SYNC: what the bridge waits for, in its status (1 Hz) and its log (every
        10 s). The drives are enabled, at zero torque, and no SYNC goes out meanwhile. A bridge started
        by hand without the control chain used to say nothing at all."""
        if not self.start_requested:
            what = f"a call of {topics.START_BRIDGE}"
        else:
            what = " and ".join(need for need, missing in (
                (f"a subscriber of {topics.JOINT_STATES}", readers < 1),
                (f"a publisher of {topics.ACTUATOR_COMMAND} (the control chain)", writers < 1)) if missing)
        message = f"not cycling yet: waiting for {what}"
        self.log.info(f"{message}; the drives are enabled at zero torque, no SYNC is sent",
                      throttle_duration_sec=10.0)
        if self.diag.due():
            self.diag.ok(message, joint_state_subscribers=readers, actuator_command_publishers=writers)
            self.diag.publish()

    def say_state(self, force: bool = False) -> None:
        b = self.bridge
        if not (force or self.diag.due()):
            if self.drive_parts:            # the drives' own statuses, one a sample after the bridge's
                self.diag.publish_part(*self.drive_parts.pop(0))
            return
        p50, p99 = b.latency_us()
        unanswered = b.samples_without_command()
        values = dict(sim_time=b.stamp_ns * 1e-9, latched=b.latched or "", sync_to_command_p50_us=p50,
                      sync_to_command_p99_us=p99,
                      latched_at=b.latched_at_ns * 1e-9 if b.latched else -1.0,
                      missing=unanswered, steps=b.k + 1, **b.counts, **self.counts,
                      # for the run's bag accounting (agv_bringup.metrics.bag_losses)
                      unanswered=unanswered, unsynced_slots=b.counts["overruns"])
        self.diag.progress_ns = b.stamp_ns
        self.drive_parts = [(bytes([d.level]), f"agv_hw_bridge: {d.drive}", d.message, d.hardware_id, d.values)
                            for d in b.drive_statuses(int(round(DRIVE_WARN_S / self.dt)))]
        with b.cond:
            disturbed = dict(b.bus_disturbed)
        if self.done:                        # said to the runner even when latched (the values say it)
            (self.diag.error if b.latched else self.diag.ok)("finished", **values)
        elif b.latched:
            self.diag.error(f"latched stop: {b.latched}", **values)
        elif b.stop_reason == "MODE_HOLD":
            self.diag.warn("controlled stop: MODE_HOLD (drives in quick stop)", **values)
        elif b.stop_reason and b.stop_reason != "no command yet":     # as the simulator says it
            self.diag.error(f"controlled stop: {b.stop_reason} (drives in quick stop)", **values)
        elif any((b.k - k) * self.dt < DISTURBED_FOR_S for k, _ in disturbed.values()):
            self.diag.warn("running; the bus is disturbed: " + "; ".join(
                f"{bus}: {what}" for bus, (_, what) in disturbed.items()), **values)
        else:
            self.diag.ok("running", **values)
        self.diag.publish(force=force)

    def finished(self) -> bool:
        end = self.p["end_time"]
        if end > 0.0 and self.bridge.stamp_ns >= end * 1e9 and not self.done:
            self.done = True
            self.waiting_since = None
            # The cycle ends on purpose: the drives get a quick stop rather than keep the last
            # torque target, and the heartbeat goes on (no stall) until the bridge leaves.
            self.bridge.master_stall_s = None
            self.bridge.write_quick_stop()
            self.log.info(f"end_time {end:.3f} s reached: bridge finished (drives in quick stop)")
            self.save_timeline()
            self.say_state(force=True)
        return self.done

    # --- commands -------------------------------------------------------------------------------
    def on_bad_message(self, exc) -> None:
        self.counts["bad_messages"] += 1
        if self.throttle.due("bad"):
            self.log.error(f"actuator command not decodable: {exc}")

    def on_command(self, msg) -> None:
        if not self.started or self.done:
            return
        b = self.bridge
        window = 0 if self.lockstep else self.p["stale_samples"] * b.dt_ns   # realtime: a late answer still holds
        answered = b.last_command_stamp_ns
        if not b.stamp_ns - window <= msg.stamp_ns <= b.stamp_ns or (answered is not None and msg.stamp_ns <= answered):
            self.counts["dropped"] += 1
            if self.throttle.due("dropped"):
                self.log.warn(f"command stamped {msg.stamp_ns * 1e-9:.4f} s dropped (current sample "
                              f"{b.stamp_ns * 1e-9:.4f} s; {self.counts['dropped']} so far)")
            return
        if self.lockstep and self.waiting_since is None:
            return                                 # already answered (a command sent again)
        refused = b.command(msg.stamp_ns, msg["drive_torque"], msg["steer_torque"], int(msg["mode"]), window)
        if refused is not None and self.throttle.due("refused"):
            self.log.error(f"command for t = {msg.stamp_ns * 1e-9:.4f} s not written: {refused}; quick stop")
        self.waiting_since = None
        if self.lockstep and not self.finished():
            self.cycle()
            return
        if self.lead_in_left > 0 and msg.stamp_ns == b.stamp_ns:
            self.lead_in_answered()
        # Realtime: the rate-limited status (0.2-0.7 ms of this CPU) once the sample's RPDOs are
        # out, in the time to the next SYNC, rather than between the joint states and the command.
        self.say_state()

    def lead_in_sample(self) -> None:
        """Realtime lead-in: the next sample's SYNC now (its answers waited for as in lockstep). A
        sample the chain cannot answer (a joint state withheld) passes at once and uses up one of
        the lead-in's samples; the wall clock takes over when they are used up. A command that
        comes back inside the sample (the chain in this process) moves the loop on here rather
        than nesting the next sample in its own call."""
        self.in_lead_in = True
        try:
            while True:
                self.lead_in_offered = time.monotonic()
                self.lead_in_began = self.lead_in_began or self.lead_in_offered
                self.lead_in_next = False
                answerable = self.sample()
                if self.lead_in_next and self.lead_in_left > 0 and not self.finished():
                    continue                       # answered within the sample: the next one now
                if answerable or self.finished() or self.lead_in_next:
                    return
                self.lead_in_left -= 1
                if self.lead_in_left <= 0:
                    self.lead_in_left = 0
                    return
        finally:
            self.in_lead_in = False

    def lead_in_answered(self) -> None:
        """The lead-in's current sample has its command: the next one at once, or, after the last,
        the SYNC goes on the wall clock from the next tick."""
        self.lead_in_left -= 1
        if self.lead_in_left > 0 and not self.finished():
            if self.in_lead_in:
                self.lead_in_next = True           # lead_in_sample's loop takes it on
            else:
                self.lead_in_sample()
            return
        self.lead_in_left = 0
        self.bridge.master_stall_s = self.p["master_stall_timeout"]     # a hung cycle stops the drives
        self.log.info(f"realtime SYNC on the wall clock from now: the lead-in of {self.p['realtime_lead_in_samples']} "
                      f"samples took {1e3 * (time.monotonic() - self.lead_in_began):.0f} ms")

    # --- timers and services --------------------------------------------------------------------
    def on_watchdog(self) -> None:
        if not self.started:
            # (the joint states' readers in this process too: the control chain composed with the bridge)
            readers, writers = self.pub_joint.get_subscription_count(), self.count_publishers(topics.ACTUATOR_COMMAND)
            if not (self.start_requested and readers >= 1 and writers >= 1):
                self.say_waiting(readers, writers)
            else:
                self.started = True
                self.log.info(f"cycling started ({self.p['time_mode']})")
                if self.lockstep:
                    self.cycle()
                elif self.lead_in_left > 0:
                    self.lead_in_sample()
            return
        # realtime: not while a command that can still be on time is awaited (on_command says it then)
        if self.lockstep or self.waiting_since is None or time.monotonic() - self.waiting_since > self.dt:
            self.say_state()
        if self.lockstep and self.waiting_since is not None and not self.done and \
                time.monotonic() - self.waiting_since > self.p["command_timeout"]:
            self.counts["republished"] += 1
            if self.throttle.due("timeout"):
                self.log.error(f"no command for t = {self.bridge.stamp_ns * 1e-9:.4f} s within "
                               f"{self.p['command_timeout']} s: sample offered again (drives keep their last RPDO)")
            self.publish_offered()

    def on_tick(self) -> None:
        """Realtime: the SYNC of the sample slot the wall clock is in (agv_plant_sim.realtime's
        grid, ticks mid-slot). A tick late by more than a slot skips the slots in between: they are
        counted as overruns, and the sample time stays the wall clock's (the vehicle did not wait;
        the estimator integrates over the time that really passed)."""
        if not self.started or self.finished():
            return
        b = self.bridge
        now = time.monotonic()
        if self.lead_in_left > 0:
            if self.lead_in_offered is None or now - self.lead_in_offered <= self.p["command_timeout"]:
                return                             # the lead-in: SYNC as the commands come
            self.log.warn(f"realtime lead-in: no command for t = {b.stamp_ns * 1e-9:.4f} s within "
                          f"{self.p['command_timeout']} s: the SYNC goes on the wall clock anyway")
            self.lead_in_left = 0
        if self.grid.origin is None:
            self.grid.anchor(now, b.k + 1)
        slot = self.grid.due(now) - 1
        if slot <= b.k:
            return                                 # an early tick: this slot has had its SYNC
        stale = b.check_stale(slot) if b.k >= 0 else None
        if stale and self.throttle.due("stale"):
            self.log.error(f"t = {slot * self.dt:.4f} s: {stale}: quick stop")
        skipped = slot - b.k - 1
        self.sample(slot - b.k)
        if skipped and self.throttle.due("overrun"):
            self.log.warn(f"realtime: {skipped} sample slots passed without a SYNC before t = "
                          f"{slot * self.dt:.4f} s ({b.counts['overruns']} so far)")

    def on_start(self, request, response):
        self.start_requested = True
        response.success, response.message = True, "cycling starts once the control chain is matched"
        return response

    def on_reset(self, request, response):
        response.success, response.message = self.bridge.reset()
        (self.log.info if response.success else self.log.warn)(f"reset: {response.message}")
        self.say_state(force=True)
        return response

    def save_timeline(self) -> None:
        if self.bridge.timeline is not None:
            self.bridge.timeline.save_once(self.p["timing_log"], self.log)

    def destroy_node(self):
        self.save_timeline()
        try:
            self.bridge.write_quick_stop()         # leaving: the drives stop, they are not left running
        finally:
            self.bridge.disconnect()
            unroute(self.log_routes)
        return super().destroy_node()


def main(args=None):
    return run_node(HwBridgeNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
