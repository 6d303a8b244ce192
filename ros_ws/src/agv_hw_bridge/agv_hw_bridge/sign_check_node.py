"""sign_check: push each joint of a vehicle on stands and say whether it moves the way it is pushed;
with ``ground``, on the ground, all four drives pushed forward together and each wheel's reading
and the IMU's judged against the others (rclpy shell over agv_hw_bridge.sign_check).

Run it in place of the control chain, beside hw_bridge_node (a real vehicle, its wheels off the
ground) or beside the bridge and a vehicle_emulator with ``wheels_off_ground``. It answers every
/agv/joint_states sample with an /agv/actuator_command (MODE_RUN with the push, or MODE_HOLD: the
drives' quick stop between pushes), prints each push before it starts (the wheel that must move,
and how) and each joint's verdict, and ends with exit status 0 when every joint moved the way it
was pushed, 1 otherwise. A stop the bridge
latches, joint states that stop coming, or joint states beyond the vehicle's physics end the check
at once: the node then answers with MODE_HOLD until it leaves, and the bridge's stale-command rule
stops the drives after that.
"""

from __future__ import annotations

import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import Imu, JointState

from agv_common import qos, topics, wire
from agv_common.conversions import MessageError, joint_state_to_arrays
from agv_common.node import READER_DEPTH, Diagnostics, ParamSpec, declare_params, run_node
from agv_common.quick_log import QuickLoggingNode
from agv_msgs.msg import ActuatorCommand
from agv_vehicle import load_vehicle_params
from agv_vehicle.limits import PlausibilityLimits

from .sign_check import (JOINTS, GroundCheck, GroundCheckSettings, JointDynamics, JointSample, SignCheck,
                         SignCheckSettings, save_traces)

_D, _G = SignCheckSettings(), GroundCheckSettings()
PARAMS = (
    ParamSpec("ground", False, "the ground check: all four drives pushed forward together, the vehicle on the "
              "ground rolls a few centimetres; each wheel's reading and the IMU's judged against the others"),
    ParamSpec("ground_push_s", _G.push_s, "ground check: longest push", "s", 0.05, 3.0),
    ParamSpec("ground_stop_speed", _G.stop_speed, "ground check: the push ends at this vehicle speed", "m/s",
              0.05, 2.0),
    ParamSpec("ground_min_speed", _G.min_speed, "ground check: a reading that gained less moved not", "m/s",
              0.005, 1.0),
    ParamSpec("joints", [""], f"the joints to push, in this order ([''] = all: {', '.join(JOINTS)})"),
    ParamSpec("torque_share", _D.torque_share, "the push, a share of the motor's torque limit", "", 0.01, 0.5),
    ParamSpec("push_s", _D.push_s, "longest push of a joint", "s", 0.01, 2.0),
    ParamSpec("rest_wheel_speed", _D.rest_wheel_speed, "a wheel slower than this is at rest", "rad/s", 0.01, 5.0),
    ParamSpec("rest_steer_rate", _D.rest_steer_rate, "a steer slower than this is at rest", "rad/s", 0.001, 1.0),
    ParamSpec("rest_settle_s", _D.rest_settle_s, "every joint at rest this long before a push", "s", 0.0, 5.0),
    ParamSpec("rest_timeout", _D.rest_timeout, "a joint not at rest by then (in quick stop) ends the check", "s",
              0.1, 60.0),
    ParamSpec("stop_wheel_speed", _D.stop_wheel_speed, "a push ends once its wheel turns this fast", "rad/s",
              0.1, 50.0),
    ParamSpec("stop_steer_travel", _D.stop_steer_travel, "a push ends once its steer has turned this far", "rad",
              0.01, 2.0),
    ParamSpec("min_wheel_response", _D.min_wheel_response, "a wheel speed change below this is no response",
              "rad/s", 0.01, 10.0),
    ParamSpec("min_steer_response", _D.min_steer_response, "a steer angle change below this is no response", "rad",
              0.001, 1.0),
    ParamSpec("abort_wheel_speed", _D.abort_wheel_speed, "any wheel this fast ends the check", "rad/s", 0.2, 100.0),
    ParamSpec("abort_steer_travel", _D.abort_steer_travel, "any steer this far from where the check began ends it",
              "rad", 0.02, 6.0),
    ParamSpec("scale_tolerance", _D.scale_tolerance, "a push's response within 1/this .. this times what the "
              "vehicle parameters give is right", "", 1.1, 100.0),
    ParamSpec("push_attempts", _D.push_attempts, "pushes of a joint cut short (the drive stopped under it) before "
              "it is judged interrupted", "", 1, 20),
    ParamSpec("joint_state_timeout", 1.0, "once started, no joint state for this long ends the check", "s",
              0.05, 60.0),
    ParamSpec("start_timeout", 30.0, "no joint state at all for this long: the check fails", "s", 0.1, 600.0),
    ParamSpec("vehicle_params_file", "", "vehicle parameter YAML ('' = agv_vehicle's ats_agv.yaml)"),
    ParamSpec("trace_file", "", "write each push's response and the parameters' curve to this .npz at the end, "
              "for the plot ('' = none)"),
    READER_DEPTH,
)
SETTINGS = tuple(SignCheckSettings.__dataclass_fields__)


class SignCheckNode(QuickLoggingNode):
    def __init__(self, **kwargs):
        super().__init__("sign_check", **kwargs)
        p = declare_params(self, PARAMS)
        self.p = p
        vehicle = load_vehicle_params(p["vehicle_params_file"] or None)
        dynamics, settings = JointDynamics.from_params(vehicle), SignCheckSettings(**{k: p[k] for k in SETTINGS})
        if p["ground"]:
            self.check = GroundCheck(dynamics, settings, wheel_radius=vehicle.wheel.effective_radius,
                                     ground=GroundCheckSettings(p["ground_push_s"], p["ground_stop_speed"],
                                                                p["ground_min_speed"]))
        else:
            self.check = SignCheck(dynamics, settings, tuple(j for j in p["joints"] if j) or JOINTS)
        self.limits = PlausibilityLimits.from_params(vehicle)
        self.loop_qos = qos.for_rate(vehicle.control.sample_rate, p["reader_depth"])
        self.log = self.get_logger()
        self.diag = Diagnostics(self, "agv_sign_check")
        self.pub_cmd = wire.WirePublisher(self, ActuatorCommand, topics.ACTUATOR_COMMAND, self.loop_qos.publish)
        wire.subscribe_decoded(self, JointState, topics.JOINT_STATES, self.on_joint_state, self.loop_qos.control,
                               lambda exc: self.end(f"joint states that do not decode: {exc}"))
        self.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self.on_diagnostics, qos.DIAGNOSTICS_READER)
        self.accel_x: dict = {}            # stamp -> the IMU's forward acceleration (ground check)
        if p["ground"]:
            wire.subscribe_decoded(self, Imu, topics.IMU, self.on_imu, self.loop_qos.control,
                                   lambda exc: self.end(f"IMU messages that do not decode: {exc}"))
        self.last = None                   # (stamp, command fields) of the newest answer
        self.started = time.monotonic()
        self.last_joint_state = None       # wall time of the newest joint state
        self.done_exit_code: int | None = None   # the check is over and said: run_nodes ends the spin
        self.create_timer(0.05, self.on_timer)
        where = ("on the ground, a metre clear ahead" if p["ground"] else "wheels off the ground")
        self.log.info(f"{self.check.TITLE} of {', '.join(self.check.joints)}: {where}, the emergency stop in "
                      f"reach; pushes of {100 * p['torque_share']:.0f} % of each motor's torque limit")

    def on_joint_state(self, msg) -> None:
        stamp = msg.stamp_ns
        if self.last is not None and stamp <= self.last[0]:
            if stamp == self.last[0]:      # the bridge offers a sample again (lockstep): the same answer
                self.pub_cmd.send(stamp, **self.last[1])
            return
        self.last_joint_state = time.monotonic()
        try:
            j = joint_state_to_arrays(msg)
            bad = self.limits.joint_violation(j["omega"], j["delta"], j["delta_rate"])
            if bad:
                raise MessageError(bad)
        except MessageError as exc:
            self.end(f"joint states rejected: {exc}")
            self.answer(stamp, np.zeros(4), np.zeros(4), ActuatorCommand.MODE_HOLD)
            return
        accel = self.accel_x.pop(stamp, self.accel_x[max(self.accel_x)] if self.accel_x else float("nan"))
        for old in [k for k in self.accel_x if k < stamp]:
            del self.accel_x[old]
        drive, steer, hold = self.check.step(JointSample(stamp * 1e-9, j["omega"], j["delta"], j["delta_rate"],
                                                         accel_x=accel))
        self.say()
        self.answer(stamp, drive, steer, ActuatorCommand.MODE_HOLD if hold else ActuatorCommand.MODE_RUN)

    def on_imu(self, msg) -> None:
        accel = float(msg["linear_acceleration.x"])
        if not np.isfinite(accel) or abs(accel) > self.limits.acceleration:
            self.end(f"IMU acceleration {accel} m/s^2 rejected (beyond {self.limits.acceleration:.1f} m/s^2)")
            return
        self.accel_x[msg.stamp_ns] = accel

    def answer(self, stamp: int, drive, steer, mode: int) -> None:
        self.last = (stamp, dict(drive_torque=np.asarray(drive, float), steer_torque=np.asarray(steer, float),
                                 mode=mode))
        self.pub_cmd.send(stamp, **self.last[1])

    def on_diagnostics(self, msg) -> None:
        for st in msg.status:
            if st.name == "agv_hw_bridge":
                latched = next((kv.value for kv in st.values if kv.key == "latched"), "")
                if latched:
                    self.end(f"the bridge latched a stop: {latched}")

    def on_timer(self) -> None:
        now = time.monotonic()
        if self.last_joint_state is None:
            if now - self.started > self.p["start_timeout"]:
                self.end(f"no joint states on {topics.JOINT_STATES} for {self.p['start_timeout']} s: is the bridge "
                         "running and the vehicle up?")
        elif not self.check.done and now - self.last_joint_state > self.p["joint_state_timeout"]:
            self.end(f"no joint states for {now - self.last_joint_state:.2f} s")
        if self.check.done and self.done_exit_code is None:
            self.finish()
        elif self.diag.due():
            self.diag.ok("checking", verdicts=len(self.check.verdicts), of=len(self.check.joints))
            self.diag.publish()

    def end(self, why: str) -> None:
        self.check.abort(why)
        self.say()

    def say(self) -> None:
        for line in self.check.said:
            (self.log.error if " ended: " in line else self.log.info)(line)
        self.check.said.clear()

    def finish(self) -> None:
        self.say()                           # each verdict was said as it came: the summary line
        (self.log.info if self.check.passed else self.log.error)(self.check.report()[-1])
        (self.diag.ok if self.check.passed else self.diag.error)(self.check.report()[-1])
        self.diag.publish(force=True)
        if self.p["trace_file"]:
            try:
                save_traces(self.check, self.p["trace_file"])
            except OSError as exc:
                self.log.error(f"the pushes' traces could not be written to {self.p['trace_file']}: {exc}")
        self.done_exit_code = 0 if self.check.passed else 1


def main(args=None):
    return run_node(SignCheckNode, args)
