"""The sign check's core against a vehicle on stands (eight free joints: inertia, viscous friction,
the motor's gear): a vehicle wired right passes; a reversed direction, crossed readings, a blocked
joint, a wheel that turns by itself and a reading scaled wrong are each named; no command is ever
more than the push, and the joints end at rest."""

from __future__ import annotations

import re

import numpy as np
import pytest

from agv_hw_bridge.sign_check import (ABORTED, DRIVES, IMU, INTERRUPTED, JOINTS, NO_RESPONSE, OK, OTHER_JOINT, REVERSED,
                                      SCALE, GroundCheck, JointDynamics, JointSample, SignCheck, SignCheckSettings,
                                      what_must_move)
from agv_plant_sim.plant import controlled_stop_motor_torque, controlled_stop_torques
from agv_vehicle import load_vehicle_params

DT = 0.0025
SUBSTEPS = 10


class StandsVehicle:
    """Eight joints off the ground: J w' = gear * torque - B w (+ a disturbance), the motor torque
    lagging the command by its time constant; in quick stop the drives' own braking on their own
    encoders (the emulator's, agv_plant_sim.plant). With what the CAN configuration can get wrong:
    a reading's sign or scale, readings crossed between joints; and a joint blocked, or one whose
    drive does not brake in quick stop."""

    def __init__(self, params, reading_sign=None, reading_scale=None, crossed=(), blocked=(), disturbance=None,
                 no_quick_stop=(), late_start_s=0.0, stopped_pushes=0):
        self.late_start_s = late_start_s       # a drive takes a push up this late (leaving its quick stop)
        self.stopped_pushes = stopped_pushes   # the first pushes the bridge cuts short (quick stop after 30 ms)
        self.pushed_for = np.zeros(8)          # how long each command has been non-zero [s]
        self.pushes = 0
        w, st, d = params.wheel, params.steer, params.drive
        self.inertia = np.array([w.inertia] * 4 + [st.inertia] * 4)
        self.friction = np.array([w.viscous_friction] * 4 + [st.viscous_friction] * 4)
        self.gear = np.array([d.gear_ratio] * 4 + [st.gear_ratio] * 4)
        self.lag = np.array([d.motor_time_constant] * 4 + [st.motor_time_constant] * 4)
        self.motor = np.zeros(8)               # the motors' torque, lagging the command
        self.brakes = ~np.isin(np.arange(8), no_quick_stop)
        self.rate, self.angle = np.zeros(8), np.zeros(8)
        self.sign = np.ones(8) if reading_sign is None else np.asarray(reading_sign, float)
        self.scale = np.ones(8) if reading_scale is None else np.asarray(reading_scale, float)
        self.order = np.arange(8)            # reading k comes from joint order[k]
        for a, b in crossed:
            self.order[[a, b]] = self.order[[b, a]]
        self.blocked = np.isin(np.arange(8), blocked)
        self.disturbance = np.zeros(8) if disturbance is None else np.asarray(disturbance, float)
        self.stop_torque = controlled_stop_motor_torque(params, 5.0)
        self.t = 0.0

    def step(self, drive, steer, quick_stop):
        command = np.concatenate([drive, steer])
        started = (command != 0.0) & (self.pushed_for == 0.0)
        self.pushes += int(started.any())
        self.pushed_for = np.where(command != 0.0, self.pushed_for + DT, 0.0)
        command = np.where(self.pushed_for > self.late_start_s + 1e-9, command, 0.0)
        if self.pushes <= self.stopped_pushes and (self.pushed_for > 0.03).any():
            quick_stop = True                  # the bridge stopped the drives under the push
        if quick_stop:
            command = np.concatenate(controlled_stop_torques(self.rate[:4], self.rate[4:], self.stop_torque))
            command[~self.brakes] = 0.0
        h = DT / SUBSTEPS
        for _ in range(SUBSTEPS):
            self.motor += (command - self.motor) * -np.expm1(-h / self.lag)
            torque = self.gear * self.motor + self.disturbance
            self.rate = (self.rate * self.inertia + h * torque) / (self.inertia + h * self.friction)
            self.rate[self.blocked] = 0.0
            self.angle += h * self.rate
        self.t += DT

    def sample(self) -> JointSample:
        rate = (self.sign * self.scale * self.rate)[self.order]
        angle = (self.sign * self.scale * self.angle)[self.order]
        return JointSample(self.t, rate[:4], angle[4:], rate[4:])


@pytest.fixture(scope="module")
def params():
    return load_vehicle_params()


def run(params, vehicle, settings=SignCheckSettings(), joints=JOINTS, seconds=30.0):
    check = SignCheck(JointDynamics.from_params(params), settings, joints)
    commands, holds = [], []
    for k in range(int(seconds / DT)):
        if check.done and k > 0 and holds[-400:].count(True) == 400:
            break                            # a second in quick stop after the end
        drive, steer, hold = check.step(vehicle.sample())
        commands.append(np.concatenate([drive, steer]))
        holds.append(hold)
        vehicle.step(drive, steer, hold)
    return check, np.array(commands), np.array(holds)


def verdicts(check):
    return {v.joint: v.verdict for v in check.verdicts}


def test_a_vehicle_wired_right_passes_within_the_push_and_ends_at_rest(params):
    vehicle = StandsVehicle(params)
    check, commands, holds = run(params, vehicle)
    assert verdicts(check) == dict.fromkeys(JOINTS, OK) and check.passed
    s = SignCheckSettings()
    push = s.torque_share * JointDynamics.from_params(params).torque_limit
    assert ((commands == 0.0) | np.isclose(commands, push)).all()     # the push or nothing, never negative
    assert ((commands != 0.0).sum(axis=1) <= 1).all()                 # one joint at a time
    assert not commands[holds].any()                                  # nothing asked in quick stop
    assert holds[-1] and np.allclose(vehicle.rate, 0.0, atol=0.05)    # at rest, in quick stop
    # each push ends once its joint has moved enough to tell (first principles: on stands a drive's
    # wheel speeds up at gear * torque / J, 37.5 rad/s^2, so 5 rad/s take 0.13 s, not the 0.2 s allowed)
    drive = check.verdicts[0]
    assert drive.response >= s.stop_wheel_speed
    assert drive.push_s == pytest.approx(s.stop_wheel_speed * params.wheel.inertia
                                         / (params.drive.gear_ratio * push[0]), abs=0.02)
    # and each response is what the vehicle parameters make of the push (JointDynamics.response)
    assert all(v.scale == pytest.approx(1.0, abs=0.08) for v in check.verdicts), [v.scale for v in check.verdicts]
    # the quick stop keeps a pushed steer from coasting: it stops well within the abort travel
    assert np.abs(vehicle.angle[4:]).max() < s.abort_steer_travel
    lines = check.report()
    assert lines[-1] == "sign check passed: 8 of 8 joints move the way they are pushed"
    # each verdict keeps its push for the plot: the response, sample by sample, on the parameters' curve
    for v in check.verdicts:
        assert v.trace.shape == (round(v.push_s / DT) + 1, 3)
        assert np.allclose(v.trace[-1, 1], v.response) and np.allclose(v.trace[:, 1], v.trace[:, 2],
                                                                       atol=0.1 * abs(v.response))


def test_every_push_is_announced_with_the_wheel_that_must_move(params):
    check, _, _ = run(params, StandsVehicle(params), joints=("drive_2R", "steer_1L"))
    pushes = [line for line in check.said if "pushing" in line]
    tail = " (if it goes the other way, flip the sign of its direction in the CAN configuration; if another " \
        "wheel moves, the node ids are swapped)"
    assert [p.split(": ", 1)[1] for p in pushes] == [
        "pushing drive_2R with +4.50 N m at the motor: the rear-right wheel must turn forward" + tail,
        "pushing steer_1L with +0.50 N m at the motor: the front-left wheel must steer to the left "
        "(counter-clockwise seen from above)" + tail]
    assert what_must_move("drive_1L") == "the front-left wheel must turn forward"


def test_a_reading_reversed_against_the_torque_is_named(params):
    sign = np.ones(8)
    sign[[JOINTS.index("drive_1R"), JOINTS.index("steer_2L")]] = -1.0
    check, _, holds = run(params, StandsVehicle(params, reading_sign=sign))
    got = verdicts(check)
    assert got["drive_1R"] == got["steer_2L"] == REVERSED
    assert all(v == OK for j, v in got.items() if j not in ("drive_1R", "steer_2L"))
    line = next(v for v in check.verdicts if v.joint == "drive_1R").line()
    assert "wheel speed -" in line and "disagree in sign" in line and "0x607E" in line
    assert not check.passed and check.report()[-1] == "sign check FAILED: drive_1R, steer_2L"


def test_crossed_readings_name_the_joint_that_moved(params):
    a, b = JOINTS.index("drive_2L"), JOINTS.index("drive_2R")
    check, _, _ = run(params, StandsVehicle(params, crossed=[(a, b)]))
    pushed = {v.joint: v for v in check.verdicts}
    assert pushed["drive_2L"].verdict == pushed["drive_2R"].verdict == OTHER_JOINT
    assert pushed["drive_2L"].moved == "drive_2R" and "crossed" in pushed["drive_2L"].detail


def test_a_blocked_joint_is_no_response(params):
    check, commands, _ = run(params, StandsVehicle(params, blocked=[JOINTS.index("steer_1R")]))
    got = verdicts(check)
    assert got["steer_1R"] == NO_RESPONSE and sum(v == OK for v in got.values()) == 7
    # pushed for the whole push time, no longer
    k = JOINTS.index("steer_1R")
    pushing = np.abs(commands[:, k]) > 0.999 * SignCheckSettings().torque_share * 5.0
    assert pushing.sum() == round(SignCheckSettings().push_s / DT)


def test_a_wheel_that_turns_by_itself_ends_the_check_and_names_it(params):
    disturbance = np.zeros(8)
    disturbance[JOINTS.index("drive_2L")] = 0.4          # at the wheel [N m]: it runs up to 0.8 rad/s
    # a drive in quick stop holds it:
    check, _, _ = run(params, StandsVehicle(params, disturbance=disturbance))
    assert check.passed
    # one whose quick stop does not brake does not:
    check, _, _ = run(params, StandsVehicle(params, disturbance=disturbance, no_quick_stop=[2]))
    assert check.done and not check.passed and "drive_2L" in check.ended and "not at rest" in check.ended
    assert check.verdicts[-1].verdict == ABORTED and "drive_2L +" in check.ended


def test_a_reading_scaled_wrong_is_named_with_its_factor(params):
    # velocity counts per revolution 10x too small in the configuration: the reading 10x too fast;
    # a steer's encoder counts 4x too large: the reading a quarter
    scale = np.ones(8)
    scale[JOINTS.index("drive_1L")], scale[JOINTS.index("steer_2R")] = 10.0, 0.25
    check, _, _ = run(params, StandsVehicle(params, reading_scale=scale))
    pushed = {v.joint: v for v in check.verdicts}
    assert pushed["drive_1L"].verdict == pushed["steer_2R"].verdict == SCALE
    assert pushed["drive_1L"].scale == pytest.approx(10.0, rel=0.25)     # a short push: the lag weighs
    assert pushed["steer_2R"].scale == pytest.approx(0.25, rel=0.25)
    assert "encoder counts" in pushed["drive_1L"].detail
    assert sum(v.verdict == OK for v in check.verdicts) == 6


def test_a_wheel_beyond_what_a_push_explains_ends_the_check_at_once(params):
    # 10 N m at the wheel from the start: it runs past the abort speed before its own push
    disturbance = np.zeros(8)
    disturbance[JOINTS.index("drive_1R")] = 30.0
    vehicle = StandsVehicle(params, disturbance=disturbance, no_quick_stop=[1])
    check, commands, holds = run(params, vehicle)
    assert "drive_1R turned at" in check.ended and "limit 15.0 rad/s" in check.ended
    assert verdicts(check)["drive_1R"] == ABORTED and holds[-1]


def test_bad_settings_and_joints_are_refused():
    with pytest.raises(ValueError, match="torque_share 0.8"):
        SignCheckSettings(torque_share=0.8)
    with pytest.raises(ValueError, match="push_s must be a positive number"):
        SignCheckSettings(push_s=float("nan"))
    with pytest.raises(ValueError, match="before the check is aborted"):
        SignCheckSettings(stop_wheel_speed=20.0)
    with pytest.raises(ValueError, match=r"unknown joints \['wheel_1L'\]"):
        SignCheck(JointDynamics.from_params(load_vehicle_params()), joints=("wheel_1L",))


def test_a_push_a_drive_takes_up_late_is_judged_from_its_onset(params):
    # each drive leaves its quick stop 60 ms after the push began (a slow drive, a late bus)
    check, _, _ = run(params, StandsVehicle(params, late_start_s=0.06), joints=("drive_1L", "steer_2R"))
    assert check.passed
    assert all(v.scale == pytest.approx(1.0, abs=0.1) and v.delay_s == pytest.approx(0.06, abs=0.01)
               for v in check.verdicts), [(v.scale, v.delay_s) for v in check.verdicts]
    assert re.search(r"onset \+(5[5-9]|6[0-5]) ms against them", check.verdicts[0].line())


def test_a_push_cut_short_is_pushed_again_and_judged_interrupted_when_it_keeps_happening(params):
    # the first two pushes stopped under the push (late commands in realtime): the third counts
    check, _, _ = run(params, StandsVehicle(params, stopped_pushes=2), joints=("steer_1L", "drive_2R"))
    assert check.passed and check.verdicts[0].scale == pytest.approx(1.0, abs=0.08)
    cut = [line for line in check.said if "cut short" in line]
    assert len(cut) == 2 and all("steer_1L" in line and "pushed again" in line for line in cut)
    # every push of steer_1L stopped: after push_attempts it is judged
    check, _, _ = run(params, StandsVehicle(params, stopped_pushes=100), joints=("steer_1L",))
    assert [v.verdict for v in check.verdicts] == [INTERRUPTED] and not check.passed
    assert "3 pushes cut short" in check.verdicts[0].detail


class GroundVehicle:
    """The vehicle on the ground, rolling straight: four wheels on one body (each wheel turning with
    it: m v' = sum(i T_k) / Re, the wheels' inertia and the rolling resistance left out), each
    wheel's drive pushing the way its mounting makes it, and the IMU's forward axis."""

    def __init__(self, params, mounting=np.ones(4), imu_sign=1.0, braked=False, reading_scale=np.ones(4)):
        self.mass, self.re, self.gear = params.chassis.mass, params.wheel.effective_radius, params.drive.gear_ratio
        self.mounting, self.imu_sign, self.braked = np.asarray(mounting, float), imu_sign, braked
        self.reading_scale = np.asarray(reading_scale, float)
        self.v, self.a, self.t = 0.0, 0.0, 0.0

    def step(self, drive, steer, quick_stop):
        force = 0.0 if quick_stop or self.braked else float(np.sum(self.mounting * drive) * self.gear / self.re)
        brake = -np.sign(self.v) * min(abs(self.v) / DT, 5.0) * self.mass if quick_stop else 0.0
        self.a = (force + brake) / self.mass
        self.v += self.a * DT
        self.t += DT

    def sample(self) -> JointSample:
        speed = self.reading_scale * self.mounting * self.v / self.re   # a wrong mounting reads it backward
        return JointSample(self.t, speed, np.zeros(4), np.zeros(4), accel_x=self.imu_sign * self.a)


def ground_run(params, vehicle):
    check = GroundCheck(JointDynamics.from_params(params), wheel_radius=params.wheel.effective_radius)
    for _ in range(2000):
        if check.done:
            break
        drive, steer, hold = check.step(vehicle.sample())
        vehicle.step(drive, steer, hold)
    return check, {v.joint: v.verdict for v in check.verdicts}


def test_on_the_ground_every_wheel_and_the_imu_agree_that_the_vehicle_rolled_forward(params):
    check, got = ground_run(params, GroundVehicle(params))
    assert got == dict.fromkeys(DRIVES + (IMU,), OK) and check.passed
    # first principles: four pushes of 4.5 N m at the motor, i = 10, on 487 kg: 0.355 m/s^2
    speed = check.verdicts[-1].response
    assert speed == pytest.approx(4 * 4.5 * 10 / 0.26 / 487 * check.verdicts[-1].push_s, rel=0.02)
    assert check.report()[-1] == "ground check passed: 5 of 5 agree that the vehicle rolled forward"


def test_on_the_ground_a_direction_wrong_in_the_configuration_is_named(params):
    # drive_1R's direction wrong in the YAML: its motor pushes backward and its rolling wheel reads backward
    check, got = ground_run(params, GroundVehicle(params, mounting=[1, -1, 1, 1]))
    assert got["drive_1R"] == REVERSED and sum(v == OK for v in got.values()) == 4
    line = next(v for v in check.verdicts if v.joint == "drive_1R").line()
    assert "flip the sign of drive_1R's direction in the CAN configuration" in line and "rolled -" in line
    # the IMU mounted backward
    check, got = ground_run(params, GroundVehicle(params, imu_sign=-1.0))
    assert got[IMU] == REVERSED and "IMU's forward axis is reversed" in check.verdicts[-1].detail


def test_on_the_ground_a_vehicle_that_does_not_move_or_splits_is_not_judged(params):
    check, _ = ground_run(params, GroundVehicle(params, braked=True))
    assert not check.passed and "the vehicle did not move" in check.ended
    check, _ = ground_run(params, GroundVehicle(params, mounting=[1, -1, 1, -1]))     # net force 0
    assert not check.passed and "did not move" in check.ended


def test_a_steer_left_of_centre_is_pushed_back_towards_it(params):
    """Checks run again and again must not walk a steer to its travel end: one at +0.5 rad is pushed
    to the right, and judged the same way (a reading reversed against its torque too)."""
    vehicle = StandsVehicle(params)
    vehicle.angle[JOINTS.index("steer_1R")] = 0.5
    check, commands, _ = run(params, vehicle, joints=("steer_1R", "steer_2L"))
    assert check.passed
    right, left = check.verdicts
    assert right.push_sign == -1 and right.response < -0.25 and left.push_sign == 1 and left.response > 0.25
    assert commands[:, JOINTS.index("steer_1R")].min() < 0 <= commands[:, JOINTS.index("steer_1R")].max() + 1e-12
    assert vehicle.angle[JOINTS.index("steer_1R")] < 0.5 - 0.25
    assert "after a negative push" in right.line() and right.scale == pytest.approx(1.0, abs=0.08)
    assert "must steer to the right (clockwise seen from above)" in next(line for line in check.said
                                                                         if "pushing steer_1R" in line)
    sign = np.ones(8)
    sign[JOINTS.index("steer_1R")] = -1.0
    vehicle = StandsVehicle(params, reading_sign=sign)
    vehicle.angle[JOINTS.index("steer_1R")] = -0.5          # it reads +0.5: pushed to the right, and turns left
    check, _, _ = run(params, vehicle, joints=("steer_1R",))
    assert check.verdicts[0].push_sign == -1 and check.verdicts[0].verdict == REVERSED


def test_on_the_ground_a_wheel_reading_at_the_wrong_scale_is_named_against_the_imu(params):
    # drive_2L's velocity counts per revolution 4x too small in the YAML: it reads 4x too fast
    check, got = ground_run(params, GroundVehicle(params, reading_scale=[1, 1, 4, 1]))
    assert got["drive_2L"] == SCALE and sum(v == OK for v in got.values()) == 4
    v = next(v for v in check.verdicts if v.joint == "drive_2L")
    assert "4.00 times the" in v.detail and "m/s the IMU gained" in v.detail
