"""The sign check of a vehicle brought up for the first time, wheels off the ground (no ROS).

One joint after the other gets a short push of a small positive torque, and the joint states say
which joint moved, which way and how far. What the readings show:
- a joint whose reading goes the other way: the drive's torque and its position/velocity disagree
  in sign (its polarity, 0x607E, or its encoder's counting direction). The CAN configuration's
  ``direction`` flips the torque and the reading together and cannot cause or cure this;
- a response far from what the vehicle parameters make of the push: the encoder or velocity
  counts per revolution or the gear ratio in the configuration are off (or the parameters are);
- no response: the joint is braked, not enabled or blocked;
- another joint's reading moved: the command of one and the reading of the other are crossed (a
  PDO mapping or a joint order that mixes them up).
Each of these is a fault the control chain would turn into a runaway. What the readings cannot
show is a ``direction`` that is wrong in the configuration, or two drives whose node ids are
swapped: the command and the reading are then wrong together, and the joint reads as if it moved
right. Only someone watching the vehicle sees it, so every push is announced first with the wheel
that must move and how.

The phases of a joint's check:
- ``rest``: the drives in quick stop (MODE_HOLD) until every joint has been at rest (|wheel speed|
  and |steer rate| below their rest thresholds) for ``rest_settle_s``, within ``rest_timeout``;
- ``push``: MODE_RUN, and the joint's motor gets +``torque_share`` of its torque limit for
  ``push_s``, every other motor zero; ended early once it has moved enough to tell (the wheel at
  ``stop_wheel_speed``, the steer ``stop_steer_travel`` from where it began) or once any joint goes
  beyond what a push can explain (``abort_*``: the check ends, in quick stop);
- the response is every joint's change over the push: wheel speed for a drive, steer angle for a
  steer, each in units of its ``min_*_response``; the largest says which joint moved;
- the pushed joint's response against what the vehicle parameters make of the push (inertia,
  viscous friction, gear, the motor's lag, with the wheels off the ground), counted from its onset
  (the first sample it has moved a tenth of ``min_*_response``): outside
  1/``scale_tolerance`` .. ``scale_tolerance`` times that, the reading's scale is wrong (encoder
  counts, gear ratio) or the parameters are. How much later than the parameters say the joint
  started to move is said too (a drive slow to leave its quick stop, a late bus).

A push is cut short when the pushed joint slows down under it (its rate drops by twice its rest
threshold from the most it had): the drive stopped, e.g. the bridge's quick stop on late commands
in realtime. Such a push is not judged; the joint is pushed again after the next rest, up to
``push_attempts`` times, and then judged "interrupted".

Between pushes the joints are stopped by the drives' own quick stop, not by a loop of this
check's: a loop closed over a reading whose sign is wrong (what the check is there to find) pushes
the joint on instead of braking it, and a steer left to coast from 5 rad/s turns about 3 rad on its
viscous friction alone. A drive's quick stop runs on its own encoder and knows no sign of ours.

The ground check (``GroundCheck``) comes after it, on the ground: all four drives pushed forward
together, each rolling wheel's reading and the IMU's judged against the others, which finds the
``direction`` the check on stands cannot.

All torques are at the motor shaft (ActuatorCommand's convention), the responses in the joint's
frame (wheel forward, steer to the left positive). Wheel order [1L, 1R, 2L, 2R]."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from agv_common.wheels import WHEEL_ORDER

DRIVES = tuple(f"drive_{w}" for w in WHEEL_ORDER)
STEERS = tuple(f"steer_{w}" for w in WHEEL_ORDER)
JOINTS = DRIVES + STEERS      # the drives' names in the CAN configuration, in the command's order

OK, REVERSED, NO_RESPONSE, OTHER_JOINT, SCALE, INTERRUPTED, ABORTED = (
    "ok", "reversed", "no response", "another joint moved", "scale off", "interrupted", "aborted")
ONSET_SHARE = 0.1             # a joint has started to move once it moved this share of its min response
IMU = "imu"                   # the ground check's verdict on the IMU's forward axis
CORNERS = dict(zip(WHEEL_ORDER, ("front-left", "front-right", "rear-left", "rear-right")))
EXPECTED = {("drive", 1): "turn forward", ("steer", 1): "steer to the left (counter-clockwise seen from above)",
            ("steer", -1): "steer to the right (clockwise seen from above)"}


def what_must_move(joint: str, sign: int = 1) -> str:
    """'the front-left wheel must turn forward' for drive_1L (a push of ``sign``)."""
    kind, wheel = joint.split("_")
    return f"the {CORNERS[wheel]} wheel must {EXPECTED[(kind, sign)]}"


@dataclass(frozen=True)
class SignCheckSettings:
    torque_share: float = 0.1          # of the motor's torque limit, the push [-]
    push_s: float = 0.2                # longest push [s]
    rest_wheel_speed: float = 0.2      # [rad/s] a wheel slower than this is at rest
    rest_steer_rate: float = 0.03      # [rad/s]
    rest_settle_s: float = 0.05        # [s] at rest this long before a push (a quick stop rings out)
    rest_timeout: float = 3.0          # [s] a joint that does not come to rest by then ends the check
    stop_wheel_speed: float = 5.0      # [rad/s] a push ends once its wheel turns this fast
    stop_steer_travel: float = 0.3     # [rad] a push ends once its steer has turned this far
    min_wheel_response: float = 0.5    # [rad/s] less than this is no response
    min_steer_response: float = 0.02   # [rad]
    abort_wheel_speed: float = 15.0    # [rad/s] any wheel this fast: the check ends
    abort_steer_travel: float = 0.6    # [rad] any steer this far from where the check began: it ends
    scale_tolerance: float = 3.0       # the response within 1/this .. this times the parameters' [-]
    push_attempts: int = 3             # a joint's pushes cut short before it is judged "interrupted"

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if isinstance(value, bool) or not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"sign check: {name} must be a positive number, got {value}")
        if self.torque_share > 0.5:
            raise ValueError(f"sign check: torque_share {self.torque_share} is more than half of the motor's "
                             "torque limit; a sign check needs a small push")
        if self.stop_wheel_speed >= self.abort_wheel_speed or self.stop_steer_travel >= self.abort_steer_travel:
            raise ValueError("sign check: a push must end (stop_*) before the check is aborted (abort_*)")
        if self.scale_tolerance <= 1.0:
            raise ValueError(f"sign check: scale_tolerance {self.scale_tolerance} must be more than 1")


@dataclass(frozen=True)
class JointDynamics:
    """The eight joints off the ground, from the vehicle parameters, in JOINTS order: the motor's
    torque limit [N m], the gear, the joint's inertia [kg m^2] and viscous friction [N m s/rad]
    about its axis, the motor's time constant [s]."""
    torque_limit: np.ndarray
    gear: np.ndarray
    inertia: np.ndarray
    friction: np.ndarray
    motor_lag: np.ndarray

    @classmethod
    def from_params(cls, p) -> "JointDynamics":
        d, st, w = p.drive, p.steer, p.wheel
        four = lambda drive, steer: np.array([drive] * 4 + [steer] * 4, float)   # noqa: E731
        return cls(torque_limit=four(d.wheel_torque_limit / d.gear_ratio, st.torque_limit / st.gear_ratio),
                   gear=four(d.gear_ratio, st.gear_ratio), inertia=four(w.inertia, st.inertia),
                   friction=four(w.viscous_friction, st.viscous_friction),
                   motor_lag=four(d.motor_time_constant, st.motor_time_constant))

    def response(self, k: int, motor_torque: float, elapsed: float) -> float:
        """What a push of ``motor_torque`` for ``elapsed`` seconds does to joint ``k`` at rest:
        the wheel speed [rad/s] of a drive, the steer angle [rad] of a steer. J w' = i T - B w,
        the motor's lag taken as a dead time of its time constant."""
        t = max(elapsed - self.motor_lag[k], 0.0)
        tau = self.inertia[k] / self.friction[k]
        top = self.gear[k] * motor_torque / self.friction[k]          # the speed it would end at
        if k < 4:
            return top * -math.expm1(-t / tau)
        return top * (t + tau * math.expm1(-t / tau))

    def onset(self, k: int, motor_torque: float, threshold: float, longest: float) -> float:
        """When ``response`` reaches ``threshold`` [s after the push began] (``longest`` if not by then)."""
        lo, hi = 0.0, longest
        if self.response(k, motor_torque, hi) < threshold:
            return longest
        for _ in range(50):                  # bisection: the response rises monotonically
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if self.response(k, motor_torque, mid) < threshold else (lo, mid)
        return hi


@dataclass
class JointVerdict:
    joint: str
    verdict: str
    response: float = 0.0              # the pushed joint's change: rad/s (drive) or rad (steer)
    moved: str = ""                    # the joint that moved most
    scale: float = float("nan")        # the response over what the vehicle parameters give
    delay_s: float = float("nan")      # the joint started to move this much later than they say
    push_s: float = 0.0
    detail: str = ""
    rolled: bool = False               # a ground check's: the response is the vehicle's speed gained [m/s]
    push_sign: int = 1                 # the push's direction (a steer is pushed towards its centre)
    trace: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))   # rows (s into the push, the
    #                                    response so far, what the vehicle parameters make of the push: NaN
    #                                    where they say nothing), for the plot

    def line(self) -> str:
        if self.rolled and self.verdict != ABORTED:
            what = "its speed" if self.joint == IMU else "rolled"
            return f"{self.joint}: {self.verdict} ({what} {self.response:+.3f} m/s in {self.push_s:.3f} s)" + \
                (f"; {self.detail}" if self.detail else "")
        unit = "rad/s" if self.joint.startswith("drive") else "rad"
        what = "wheel speed" if self.joint.startswith("drive") else "steer angle"
        head = f"{self.joint}: {self.verdict}"
        if self.verdict in (OK, REVERSED, SCALE):
            push = "positive" if self.push_sign > 0 else "negative"
            head += f" ({what} {self.response:+.3f} {unit} after a {push} push of {self.push_s:.3f} s"
            if math.isfinite(self.scale):
                head += f", {self.scale:.2f} x the parameters, onset {1e3 * self.delay_s:+.0f} ms against them"
            head += ")"
        return head + (f"; {self.detail}" if self.detail else "")


@dataclass
class JointSample:
    """One joint-state sample in the check's terms: wheel speeds and steer angles and rates in
    wheel order (the bridge's /agv/joint_states, direction already applied)."""
    t: float
    wheel_speed: np.ndarray
    steer_angle: np.ndarray
    steer_rate: np.ndarray
    accel_x: float = float("nan")      # the IMU's forward acceleration of the sample [m/s^2] (ground check)


@dataclass
class _Push:
    index: int                         # into JOINTS (-1: all four drives, the ground check)
    start: JointSample
    t0: float
    sign: int = 1                      # +1, or -1 for a steer left of its centre: pushed back towards it
    onset: float | None = None         # when the joint had moved ONSET_SHARE of its min response
    fastest: float = 0.0               # the most |rate| it had in the push
    trace: list = field(default_factory=list)   # (s into the push, [the responses so far])


@dataclass
class SignCheck:
    """Feed it each joint-state sample (``step``); it returns the motor torques to command for
    that sample and whether the drives are to be in quick stop (MODE_HOLD). ``done`` once every
    joint is checked or the check ended; ``verdicts`` then holds a verdict for every joint asked
    for (ABORTED for those it did not reach)."""
    joints_of: JointDynamics
    settings: SignCheckSettings = field(default_factory=SignCheckSettings)
    joints: tuple = JOINTS
    verdicts: list = field(default_factory=list)
    done: bool = False
    ended: str = ""                    # why the check ended early ("" when it did not)
    said: list = field(default_factory=list)   # lines to show as they come (a push begins, a verdict)

    TITLE = "sign check"
    PASSED = "joints move the way they are pushed"

    def __post_init__(self) -> None:
        self._todo = self._plan()                    # the pushes still to make
        self._push: _Push | None = None
        self._resting_since: float | None = None     # the rest phase began
        self._calm_since: float | None = None        # every joint at rest since
        self._attempts = 0                           # the current joint's pushes cut short
        self._first: JointSample | None = None
        self._push_torque = self.settings.torque_share * self.joints_of.torque_limit

    def _plan(self) -> list:
        unknown = [j for j in self.joints if j not in JOINTS]
        if unknown or not self.joints:
            raise ValueError(f"sign check: unknown joints {unknown}; the joints are {', '.join(JOINTS)}")
        return list(self.joints)

    # --- the torques --------------------------------------------------------------------------------
    def step(self, js: JointSample) -> tuple[np.ndarray, np.ndarray, bool]:
        """(drive torques, steer torques) at the motor [N m] for this sample, and True when the
        drives are to be in quick stop."""
        if self._first is None:
            self._first = js
        torque = np.zeros(8)
        if not self.done:
            why = self._beyond_abort(js)
            if why:
                self._end(why)
        if not self.done and self._push is None:
            self._wait_for_rest(js)
        if self._push is not None:
            torque = self._pushing(js, torque)
        return torque[:4], torque[4:], self._push is None

    def _beyond_abort(self, js: JointSample) -> str:
        s = self.settings
        fast = np.abs(js.wheel_speed) > s.abort_wheel_speed
        if fast.any():
            k = int(np.argmax(np.abs(js.wheel_speed)))
            return f"{DRIVES[k]} turned at {js.wheel_speed[k]:+.2f} rad/s (limit {s.abort_wheel_speed} rad/s)"
        travel = np.abs(js.steer_angle - self._first.steer_angle)
        if (travel > s.abort_steer_travel).any():
            k = int(np.argmax(travel))
            return f"{STEERS[k]} turned {travel[k]:.3f} rad from where the check began (limit {s.abort_steer_travel} rad)"
        return ""

    def _wait_for_rest(self, js: JointSample) -> None:
        s = self.settings
        at_rest = (np.abs(js.wheel_speed) < s.rest_wheel_speed).all() and \
            (np.abs(js.steer_rate) < s.rest_steer_rate).all()
        if self._resting_since is None:
            self._resting_since = js.t
        first = self._first is js                     # at the start the vehicle stands: no stop to settle
        self._calm_since = (self._calm_since if self._calm_since is not None else js.t) if at_rest else None
        if at_rest and (first or js.t - self._calm_since >= s.rest_settle_s - 1e-9):
            self._resting_since = self._calm_since = None
            self._begin_push(js)
        elif js.t - self._resting_since > s.rest_timeout:
            moving = [f"{DRIVES[k]} {v:+.2f} rad/s" for k, v in enumerate(js.wheel_speed) if abs(v) >= s.rest_wheel_speed]
            moving += [f"{STEERS[k]} {v:+.3f} rad/s" for k, v in enumerate(js.steer_rate) if abs(v) >= s.rest_steer_rate]
            self._end(f"not at rest {s.rest_timeout} s after the last push, in quick stop: {', '.join(moving)} "
                      "(a drive that turns with no torque asked, or does not stop)")

    def _begin_push(self, js: JointSample) -> None:
        joint = self._todo[0]
        k = JOINTS.index(joint)
        # A steer is pushed towards its centre: checks run again and again do not walk it to its travel end.
        sign = -1 if k >= 4 and js.steer_angle[k - 4] > 0.0 else 1
        self._push = _Push(k, js, js.t, sign=sign)
        self.said.append(f"t = {js.t:.3f} s: pushing {joint} with {sign * self._push_torque[k]:+.2f} N m at "
                         f"the motor: {what_must_move(joint, sign)} (if it goes the other way, flip the sign of its "
                         "direction in the CAN configuration; if another wheel moves, the node ids are swapped)")

    def _pushing(self, js: JointSample, torque: np.ndarray) -> np.ndarray:
        s, push = self.settings, self._push
        k = push.index
        elapsed = js.t - push.t0
        if k < 4:        # what moved is counted in the push's direction
            moved, rate = push.sign * (js.wheel_speed[k] - push.start.wheel_speed[k]), abs(js.wheel_speed[k])
            enough, least, slack = abs(moved) >= s.stop_wheel_speed, s.min_wheel_response, 2 * s.rest_wheel_speed
        else:
            moved = push.sign * (js.steer_angle[k - 4] - push.start.steer_angle[k - 4])
            rate = abs(js.steer_rate[k - 4])
            enough, least, slack = abs(moved) >= s.stop_steer_travel, s.min_steer_response, 2 * s.rest_steer_rate
        push.trace.append((elapsed, [moved]))
        if push.onset is None and abs(moved) >= ONSET_SHARE * least:
            push.onset = js.t
        push.fastest = max(push.fastest, rate)
        if push.onset is not None and rate < push.fastest - slack and not enough:
            self._cut_short(push, js, rate)
            return torque                                   # this sample: quick stop
        if enough or elapsed >= s.push_s - 1e-9:
            self._judge(push, js, elapsed)
            return torque
        torque[k] = push.sign * self._push_torque[k]
        return torque

    def _cut_short(self, push: _Push, js: JointSample, rate: float) -> None:
        joint = JOINTS[push.index]
        self._attempts += 1
        what = (f"{joint}'s push was cut short at t = {js.t:.3f} s: it slowed from {push.fastest:.3f} to {rate:.3f} "
                f"{'rad/s' if push.index < 4 else 'rad/s (steer rate)'} under the push (the drive stopped; in "
                "realtime, late commands make the bridge stop the drives)")
        self._push = None
        if self._attempts < self.settings.push_attempts:
            self.said.append(f"{what}; pushed again after the next rest")
            return
        v = JointVerdict(joint, INTERRUPTED, detail=f"{self._attempts} pushes cut short, the last: {what}")
        self._record(v)

    # --- the verdict --------------------------------------------------------------------------------
    def _judge(self, push: _Push, js: JointSample, elapsed: float) -> None:
        s = self.settings
        change = np.concatenate([js.wheel_speed - push.start.wheel_speed, js.steer_angle - push.start.steer_angle])
        scale = np.array([s.min_wheel_response] * 4 + [s.min_steer_response] * 4)
        strength = np.abs(change) / scale
        k, most, sign = push.index, int(np.argmax(strength)), push.sign
        joint = JOINTS[k]
        v = JointVerdict(joint, OK, response=float(change[k]), moved=JOINTS[most], push_s=elapsed, push_sign=sign)
        if strength[most] < 1.0:
            v.verdict = NO_RESPONSE
            v.detail = (f"no joint moved by more than {s.min_wheel_response} rad/s or {s.min_steer_response} rad in "
                        f"{elapsed:.3f} s of {self._push_torque[k]:.2f} N m (brake on, drive not enabled, "
                        "or the joint blocked)")
        elif most != k:
            v.verdict = OTHER_JOINT
            unit = "rad/s" if most < 4 else "rad"
            v.detail = (f"{JOINTS[most]} moved ({change[most]:+.3f} {unit}) when {joint} was pushed: the command of "
                        "one and the reading of the other are crossed (PDO mapping, joint order)")
        elif sign * change[k] < 0:
            v.verdict = REVERSED
            v.detail = (f"{joint}'s torque and its reading disagree in sign: set the drive's polarity (0x607E) or "
                        "its encoder direction (the CAN configuration's direction flips both and cannot fix it)")
        else:
            # from the onset: a push that a drive took up late is judged by the motion it made
            dyn, torque = self.joints_of, self._push_torque[k]
            least = s.min_wheel_response if k < 4 else s.min_steer_response
            onset_model = dyn.onset(k, torque, ONSET_SHARE * least, s.push_s)
            onset = push.onset if push.onset is not None else push.t0 + onset_model
            v.delay_s = float(onset - push.t0 - onset_model)
            expected = dyn.response(k, torque, max(js.t - onset + onset_model, 0.0))
            v.scale = float(sign * change[k] / expected) if expected > 0 else math.inf
            v.trace = np.array([(t, r[0], dyn.response(k, torque, max(push.t0 + t - onset + onset_model, 0.0)))
                                for t, r in push.trace])
            if not 1.0 / s.scale_tolerance <= v.scale <= s.scale_tolerance:
                v.verdict = SCALE
                unit = "rad/s" if k < 4 else "rad"
                v.detail = (f"{v.scale:.2f} times the {expected:.3f} {unit} the vehicle parameters give (inertia, "
                            "friction, gear): the encoder counts or velocity counts per revolution or the gear "
                            "ratio in the configuration, or those parameters, are off")
        if not len(v.trace):
            v.trace = np.array([(t, r[0], math.nan) for t, r in push.trace]).reshape(-1, 3)
        self._push = None
        self._record(v)

    def _record(self, v: JointVerdict) -> None:
        self.verdicts.append(v)
        self.said.append(v.line())
        self._todo.pop(0)
        self._attempts = 0
        if not self._todo:
            self.done = True

    def _end(self, why: str) -> None:
        self.ended = why
        self.said.append(f"{self.TITLE} ended: {why}")
        for joint in self._todo:
            self.verdicts.append(JointVerdict(joint, ABORTED, detail=why))
        self._todo, self._push, self.done = [], None, True

    def abort(self, why: str) -> None:
        """End the check from outside (the bridge latched a stop, the joint states stopped)."""
        if not self.done:
            self._end(why)

    @property
    def passed(self) -> bool:
        return self.done and not self.ended and all(v.verdict == OK for v in self.verdicts)

    def report(self) -> list:
        """The lines of the result, one per joint, and a last one with the verdict."""
        lines = [v.line() for v in self.verdicts]
        if self.passed:
            lines.append(f"{self.TITLE} passed: {len(self.verdicts)} of {len(self.verdicts)} {self.PASSED}")
        else:
            bad = [v.joint for v in self.verdicts if v.verdict != OK]
            lines.append(f"{self.TITLE} FAILED: {', '.join(bad)}" + (f" (ended: {self.ended})" if self.ended else ""))
        return lines


@dataclass(frozen=True)
class GroundCheckSettings:
    push_s: float = 0.6                # longest push of all four drives [s]
    stop_speed: float = 0.3            # [m/s] the push ends once the vehicle (the wheels' mean) is this fast
    min_speed: float = 0.05            # [m/s] less than this gained is no motion

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"ground check: {name} must be a positive number, got {value}")
        if self.min_speed >= self.stop_speed:
            raise ValueError("ground check: min_speed must be below stop_speed")


@dataclass
class GroundCheck(SignCheck):
    """The check on the ground: all four drives pushed forward together, the vehicle rolls a few
    centimetres. Rolling, a wheel turns with the vehicle whatever its own drive does, so its reading
    says which way the vehicle went as every other wheel's and the IMU's do. A wheel whose reading
    goes against the others has the wrong ``direction`` in the CAN configuration: the one fault the
    check on stands cannot see. The IMU's forward acceleration, integrated over the push, is judged
    the same way. The others' verdict is the majority of the five (four wheels, the IMU); with no
    majority the directions cannot be told apart and the check fails saying so."""
    wheel_radius: float = 0.26         # [m] the vehicle parameters' effective radius
    ground: GroundCheckSettings = field(default_factory=GroundCheckSettings)

    TITLE = "ground check"
    PASSED = "agree that the vehicle rolled forward"

    def __post_init__(self) -> None:
        super().__post_init__()
        self._speed_gain = 0.0            # the IMU's forward speed gained over the push [m/s]
        self._last_t: float | None = None

    def _plan(self) -> list:
        self.joints = DRIVES + (IMU,)     # what is judged; one push of all drives together
        return ["all drives"]

    def _begin_push(self, js: JointSample) -> None:
        self._push = _Push(-1, js, js.t)
        self._speed_gain, self._last_t = 0.0, js.t
        self.said.append(f"t = {js.t:.3f} s: pushing all four drives forward with {self._push_torque[0]:.2f} N m each: "
                         f"the vehicle must roll forward, slowly (up to {self.ground.stop_speed} m/s)")

    def _pushing(self, js: JointSample, torque: np.ndarray) -> np.ndarray:
        push = self._push
        if math.isfinite(js.accel_x):
            self._speed_gain += js.accel_x * (js.t - self._last_t)
        self._last_t = js.t
        gained = (js.wheel_speed - push.start.wheel_speed) * self.wheel_radius
        push.trace.append((js.t - push.t0, list(gained) + [self._speed_gain]))
        if np.abs(gained).mean() >= self.ground.stop_speed or js.t - push.t0 >= self.ground.push_s - 1e-9:
            self._judge_ground(push, js, gained)
            return torque                                   # this sample: quick stop
        torque[:4] = self._push_torque[:4]
        return torque

    def _judge_ground(self, push: _Push, js: JointSample, gained: np.ndarray) -> None:
        g, elapsed = self.ground, js.t - push.t0
        readings = list(gained) + [self._speed_gain]
        names = DRIVES + (IMU,)
        moving = [v for v in readings if abs(v) >= g.min_speed]
        forward, backward = sum(v > 0 for v in moving), sum(v < 0 for v in moving)
        self._push = None
        said = ", ".join(f"{n} {v:+.3f} m/s" for n, v in zip(names, readings))
        if not math.isfinite(self._speed_gain):
            self._end(f"no IMU acceleration in the joint states' samples ({said})")
            return
        if forward + backward < 3 or forward == backward:
            why = ("the vehicle did not move" if forward + backward < 3 else
                   "the wheels and the IMU split evenly on which way the vehicle went")
            self._end(f"{why} in {elapsed:.3f} s of the push ({said}): brakes, too little torque, or the "
                      "wheels off the ground")
            return
        went = 1.0 if forward > backward else -1.0
        imu = readings[-1]
        imu_agrees = went > 0 and imu >= g.min_speed        # the IMU says forward, as the majority does
        tolerance = self.settings.scale_tolerance
        for n, (name, v) in enumerate(zip(names, readings)):
            verdict = JointVerdict(name, OK, response=float(v), push_s=elapsed, rolled=True,
                                   trace=np.array([(t, r[n], math.nan) for t, r in push.trace]).reshape(-1, 3))
            if abs(v) < g.min_speed:
                verdict.verdict, verdict.detail = NO_RESPONSE, f"{v:+.3f} m/s while the vehicle rolled"
            elif np.sign(v) != went:
                verdict.verdict = REVERSED
                verdict.detail = (f"{v:+.3f} m/s while the others say the vehicle went "
                                  f"{'forward' if went > 0 else 'backward'}: " +
                                  ("the IMU's forward axis is reversed (its mounting, or the sign of AccelX in the "
                                   "DBC)" if name == IMU else
                                   f"flip the sign of {name}'s direction in the CAN configuration"))
            elif went < 0:
                verdict.verdict = REVERSED
                verdict.detail = "the vehicle went backward when every drive was pushed forward"
            elif name != IMU and imu_agrees and not 1.0 / tolerance <= v / imu <= tolerance:
                # a rolling wheel is as fast as the body it carries: its speed against the IMU's
                verdict.verdict = SCALE
                verdict.detail = (f"{v / imu:.2f} times the {imu:+.3f} m/s the IMU gained: the velocity counts per "
                                  "revolution or the gear ratio in the configuration, or the wheel radius, are off")
            self.verdicts.append(verdict)
            self.said.append(verdict.line())
        self._todo, self.done = [], True


def save_traces(check: SignCheck, path) -> None:
    """Each verdict's trace (``trace_<joint>``), verdict and line into an .npz for the plot."""
    arrays = {f"trace_{v.joint}": v.trace for v in check.verdicts}
    arrays["joints"] = np.array([v.joint for v in check.verdicts])
    arrays["verdicts"] = np.array([v.verdict for v in check.verdicts])
    arrays["rolled"] = np.array([v.rolled for v in check.verdicts])
    arrays["title"] = np.array(check.report()[-1])
    np.savez(path, **arrays)
