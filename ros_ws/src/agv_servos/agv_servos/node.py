"""servo_node: the eight servo loops (thin rclpy shell).

Event-driven on matched (/agv/wheel_references, /agv/joint_states) pairs by stamp; publishes
/agv/actuator_command stamped with the joint-state stamp it answers and /agv/servos/status.
A joint-state sample whose references have not come within ``reference_timeout`` (wall clock) is
answered with a safe hold (wheels follow the rolling speed down to rest, steer held, MODE_HOLD);
references that carry the tracking controller's latched stop (``stop``) are answered the same way;
invalid references or joint states are rejected with a log line and a diagnostic and never reach
the command.
"""

from __future__ import annotations

import time

import numpy as np
from sensor_msgs.msg import JointState

from agv_common import qos, topics, wire
from agv_common.conversions import MessageError, finite_array, joint_state_to_arrays
from agv_common.quick_log import QuickLoggingNode
from agv_common.sync import StampSynchronizer
from agv_common.node import (READER_DEPTH, Diagnostics, InputGuard, LiveParameters, ParamSpec,
                             declare_params, run_node)
from agv_msgs.msg import ActuatorCommand, ServoStatus, WheelReferences
from agv_vehicle import FRICTION_SCALE_BOUNDS, PlausibilityLimits, VehicleModel, load_vehicle_params

from .design import design_drive, design_steer
from .servo import ServoBank, ServoSettings

PARAMS = (
    ParamSpec("vehicle_params_file", "", "vehicle parameter YAML ('' = agv_vehicle's ats_agv.yaml)"),
    ParamSpec("drive_bandwidth", 15.0, "drive servo closed-loop bandwidth target", "Hz", 0.5, 100.0, live=True),
    ParamSpec("steer_bandwidth", 5.0, "steer servo closed-loop bandwidth target", "Hz", 0.5, 50.0, live=True),
    ParamSpec("drive_integral_ratio", 0.15, "PI zero as a fraction of the drive bandwidth", "", 0.01, 1.0, live=True),
    ParamSpec("steer_q_rate", 0.001, "LQR weight on the steer rate (relative to the angle)", "", 0.0, 100.0, live=True),
    ParamSpec("steer_q_integral", 0.1, "LQR weight on the integral state (relative to the angle)", "", 1e-6, 1e4, live=True),
    ParamSpec("feedforward", True, "drive feedforward (inertia, friction, tyre force)", live=True),
    ParamSpec("feedforward_tyre", "magic_formula", "tyre force estimate in the feedforward",
              choices=("magic_formula", "linear")),
    ParamSpec("integrator_limit", 0.3, "drive integrator clamp as a fraction of nominal torque", "", 0.0, 1.0, live=True),
    ParamSpec("steer_rate_feedforward", True, "steer servo feeds the reference's rate forward (no lag behind a "
              "turning reference)", live=True),
    ParamSpec("reference_timeout", 0.1, "wait for references before a safe hold", "s", 0.001, 10.0),
    ParamSpec("rejected_reference_grace", 0.02, "after a rejected reference, wait this long for a valid one "
              "of the same stamp before the safe hold", "s", 0.001, 10.0),
    ParamSpec("max_omega_reference", 150.0, "wheel-speed references beyond this are rejected", "rad/s", 1.0, 1000.0),
    READER_DEPTH,
)


class ServoNode(QuickLoggingNode):
    def __init__(self, **kwargs):
        super().__init__("servo_node", **kwargs)
        p = declare_params(self, PARAMS)
        self.p = p
        params = load_vehicle_params(p["vehicle_params_file"] or None)
        ts = params.control.sample_time
        self.loop_qos = qos.for_rate(params.control.sample_rate, p["reader_depth"])
        self.vehicle = params
        self.travel = params.steer.travel_limit
        self.bank = self.build_bank(p)
        self.diag = Diagnostics(self, "agv_servos")
        self.live = LiveParameters(self, PARAMS, p, self.build_bank, self.diag)
        self.limits = PlausibilityLimits.from_params(params)
        self.guard = InputGuard(self, self.diag, int(round(ts * 1e9)))
        self.diag.ok("ready", drive_bandwidth_hz=round(self.bank.drive_gains.bandwidth, 2),
                     steer_bandwidth_hz=round(self.bank.steer_gains.bandwidth, 2))
        self.pub_cmd = wire.WirePublisher(self, ActuatorCommand, topics.ACTUATOR_COMMAND, self.loop_qos.publish)
        self.pub_status = wire.WirePublisher(self, ServoStatus, topics.SERVO_STATUS, self.loop_qos.publish)
        wire.subscribe_decoded(self, WheelReferences, topics.WHEEL_REFERENCES, self.on_references, self.loop_qos.control,
                               lambda exc: self.reject("references", "wheel references", exc))
        wire.subscribe_decoded(self, JointState, topics.JOINT_STATES, self.on_joint_state, self.loop_qos.control,
                               lambda exc: self.reject("joint_states", "joint states", exc))
        # Joint states and wheel references paired by stamp; a joint state whose references do
        # not come within reference_timeout (wall clock) is answered with the safe hold.
        self.sync = StampSynchronizer(("joints", "references"), self.on_pair, queue_size=160,
                                      max_age_ns=400_000_000)
        self.joints_arrived: dict[int, float] = {}   # stamp -> wall time its joint state came
        self.last_ref_ns = None
        self.last_command = None            # (stamp, fields) of the newest command sent
        self.rejected_stamps: dict = {}     # {stamp: why} of references rejected before their joints came
        self.counts = dict(commands=0, holds=0, stops=0, resent=0, rejected_references=0, rejected_joint_states=0)
        self.create_timer(0.01, self.on_timer)

    REFERENCE_FIELDS = ("omega", "delta", "kappa", "alpha", "omega_dot", "fz")

    def validate_references(self, msg) -> dict:
        if not np.isfinite(msg.floats).all():      # one check; the name of the culprit when it fails
            for n in self.REFERENCE_FIELDS:
                finite_array(f"wheel_references.{n}", msg[n], 4)
        out = {n: msg[n] for n in self.REFERENCE_FIELDS}      # views of the message's own float copy
        if any(v.shape != (4,) for v in out.values()):
            raise MessageError("wheel references need four values per field")
        # (the checks on plain floats: four values each, cheaper than numpy's reductions)
        if max(map(abs, out["omega"].tolist())) > self.p["max_omega_reference"]:
            raise MessageError(f"omega reference {out['omega'].tolist()} beyond "
                               f"{self.p['max_omega_reference']} rad/s")
        if max(map(abs, out["delta"].tolist())) > self.travel + 1e-6:
            raise MessageError(f"steer reference {out['delta'].tolist()} beyond the travel limit")
        if min(out["fz"].tolist()) < 0.0:
            raise MessageError("negative vertical load in the references")
        lim = self.limits
        bad = lim.peak_violation((("kappa reference", out["kappa"], lim.kappa, ""),
                                  ("alpha reference", out["alpha"], lim.alpha, ""),
                                  ("omega_dot reference", out["omega_dot"], lim.wheel_acceleration, "rad/s^2"),
                                  ("vertical load reference", out["fz"], lim.vertical_load, "N")))
        if bad:
            raise MessageError(bad)
        scale = finite_array("friction_scale", msg["friction_scale"], 4)
        lo, hi = FRICTION_SCALE_BOUNDS
        if not all(lo <= v <= hi for v in scale.tolist()):
            raise MessageError(f"friction scale {scale.tolist()} outside [{lo}, {hi}]")
        out["friction_scale"] = scale
        out["stop"] = bool(msg["stop"])
        return out

    def reject(self, counter: str, what: str, exc) -> None:
        self.counts[f"rejected_{counter}"] += 1
        self.guard.reject(what, str(exc))
        self.diag.error(f"{what} rejected: {exc}", **self.counts)

    def on_references(self, msg) -> None:
        stamp = msg.stamp_ns
        if not self.guard.admit(topics.WHEEL_REFERENCES, stamp):
            return
        try:
            refs = self.validate_references(msg)
        except MessageError as exc:
            self.reject("references", "wheel references", exc)
            answered = self.sync.last_matched_ns
            if answered is None or stamp > answered:
                self.rejected_stamps[stamp] = str(exc)
            return
        self.rejected_stamps.pop(stamp, None)     # a valid one came: it wins
        self.last_ref_ns = stamp
        self.sync.add("references", stamp, refs)

    def on_joint_state(self, msg) -> None:
        stamp = msg.stamp_ns
        if not self.guard.admit(topics.JOINT_STATES, stamp):
            return
        try:
            joints = joint_state_to_arrays(msg)
        except MessageError as exc:
            self.reject("joint_states", "joint states", exc)
            return
        bad = self.limits.joint_violation(joints["omega"], joints["delta"], joints["delta_rate"])
        if bad:
            self.reject("joint_states", "joint states", bad)
            return
        answered = self.sync.last_matched_ns
        if answered is not None and stamp <= answered:
            self.answer_again(stamp)
            return
        self.joints_arrived[stamp] = time.monotonic()
        self.sync.add("joints", stamp, joints)

    def build_bank(self, p: dict) -> ServoBank:
        """The servo loops of parameters ``p``: the designs (and their margins) recomputed here, in
        the parameter service's callback for a live change, never in a sample; a design that fails
        refuses the change (ValueError)."""
        params, ts = self.vehicle, self.vehicle.control.sample_time
        drive = design_drive(params, ts, p["drive_bandwidth"], p["drive_integral_ratio"])
        steer = design_steer(params, ts, p["steer_bandwidth"], p["steer_q_rate"], p["steer_q_integral"])
        bank = ServoBank(VehicleModel(params), drive, steer,
                         ServoSettings(p["feedforward"], p["feedforward_tyre"], p["integrator_limit"],
                                       p["steer_rate_feedforward"]), ts)
        self.get_logger().info(
            f"drive PI: Kp {drive.kp:.3f} N m s/rad, Ki {drive.ki:.2f} N m/rad, bandwidth {drive.bandwidth:.2f} Hz, "
            f"GM {drive.gain_margin_db:.1f} dB, PM {drive.phase_margin_deg:.1f} deg")
        self.get_logger().info(
            f"steer LQR: K {np.round(steer.k, 4).tolist()}, K_int {steer.k_int:.3f}, bandwidth "
            f"{steer.bandwidth:.2f} Hz, GM {steer.gain_margin_db:.1f} dB, PM {steer.phase_margin_deg:.1f} deg, "
            f"overshoot {100 * steer.overshoot:.2f} %")
        return bank

    def answer_again(self, stamp: int) -> None:
        """A sample offered again that this node has answered: the simulator offers a sample again
        when no command reached it, so the command may be what was lost. The same command goes out
        once more (not a new servo update: the loops' integrators step once per sample)."""
        if self.last_command is None or self.last_command[0] != stamp:
            return   # an older sample: the simulator has moved past it
        self.counts["resent"] += 1
        if self.guard.throttle.due("resent"):
            self.get_logger().warn(f"joint states for t = {stamp * 1e-9:.4f} s offered again: the command "
                                   f"sent again ({self.counts['resent']} so far)")
        self.pub_cmd.send(stamp, **self.last_command[1])

    def on_pair(self, stamp: int, msgs: dict) -> None:
        self.answer(stamp, msgs["joints"], msgs["references"])

    def on_timer(self) -> None:
        now = time.monotonic()
        for stamp in sorted(self.joints_arrived):
            # References that were rejected for this stamp: a valid one, if any, comes at once (the
            # rejected one came from another sender); waiting the whole timeout for it would only
            # stall a lockstep run (5 s there).
            timeout = min(self.p["reference_timeout"], self.p["rejected_reference_grace"]) \
                if stamp in self.rejected_stamps else self.p["reference_timeout"]
            if now - self.joints_arrived[stamp] > timeout:
                joints = self.sync.take("joints", stamp)
                if joints is not None:
                    self.sync.skip(stamp)          # late references for it are stale now
                    self.answer(stamp, joints, None)
        self.diag.values.update(self.counts)
        self.diag.publish()

    def answer(self, stamp: int, joints: dict, refs: dict | None) -> None:
        retuned = self.live.take()          # a parameter change takes effect at a sample boundary
        if retuned is not None:
            self.bank = retuned.continue_from(self.bank)
        hold = refs is None
        stop = not hold and refs["stop"]
        if hold:
            out = self.bank.hold(joints["omega"], joints["delta"], joints["delta_rate"])
            self.counts["holds"] += 1
            why = self.rejected_stamps.get(stamp)       # the sample's own references were refused
            if self.guard.throttle.due("hold"):
                cause = f"wheel references rejected ({why})" if why is not None else \
                    f"no wheel references within {self.p['reference_timeout']} s"
                self.get_logger().warn(f"t = {stamp * 1e-9:.4f} s: {cause}: safe hold ({self.counts['holds']} so far)")
            if why is not None:
                self.diag.error(f"safe hold: wheel references rejected: {why}", **self.counts)
            else:
                self.diag.warn("safe hold: references stale", **self.counts)
        elif stop:
            # The tracking controller latched a controlled stop: the vehicle side brakes to rest on
            # MODE_HOLD; the torques are the safe hold's (wheels to the rolling speed, steer held).
            out = self.bank.hold(joints["omega"], joints["delta"], joints["delta_rate"])
            self.counts["stops"] += 1
            if self.counts["stops"] == 1:
                self.get_logger().warn(f"stop references from t = {stamp * 1e-9:.4f} s on: MODE_HOLD to the vehicle")
            self.diag.warn("stop: the tracking controller latched a controlled stop", **self.counts)
        else:
            out = self.bank.update(refs["omega"], refs["omega_dot"], refs["kappa"], refs["alpha"], refs["fz"],
                                   refs["delta"], joints["omega"], joints["delta"], joints["delta_rate"],
                                   refs["friction_scale"])
            if self.diag.due():
                self.diag.ok("tracking", **self.counts)
        if not (np.all(np.isfinite(out.drive_torque)) and np.all(np.isfinite(out.steer_torque))):
            if self.guard.throttle.due("non-finite"):
                self.get_logger().error("non-finite servo output replaced by zero torque")
            drive, steer = np.zeros(4), np.zeros(4)
        else:
            drive, steer = out.drive_torque, out.steer_torque
        self.last_command = (stamp, dict(drive_torque=drive, steer_torque=steer,
                                         mode=ActuatorCommand.MODE_HOLD if hold or stop else ActuatorCommand.MODE_RUN))
        self.pub_cmd.send(stamp, **self.last_command[1])
        age = 0.0 if not hold or self.last_ref_ns is None else (stamp - self.last_ref_ns) * 1e-9
        self.pub_status.send(
            stamp, omega_error=out.omega_error, delta_error=out.delta_error,
            drive_feedforward=out.drive_feedforward, drive_feedback=out.drive_feedback,
            drive_saturated=out.drive_saturated, steer_saturated=out.steer_saturated, safe_hold=bool(hold),
            reference_age=float(age))
        self.diag.progress_ns = stamp
        self.counts["commands"] += 1
        for old in [s for s in self.joints_arrived if s <= stamp]:
            del self.joints_arrived[old]
        self.rejected_stamps = {s: why for s, why in self.rejected_stamps.items() if s > stamp}
        self.diag.values["safe_holds"] = self.counts["holds"]
        self.diag.publish()


def main(args=None):
    return run_node(ServoNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
