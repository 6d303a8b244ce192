"""servo_node over DDS: answers matched pairs with the joint-state stamp, holds within one timeout
when references go stale, rejects NaN references with a diagnostic; config matches the spec."""

import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from agv_common import testing
from agv_common import qos, topics
from agv_common.testing import NodeHarness, check_config, set_parameter, typed
from agv_common.conversions import ns_to_stamp
from agv_common.wheels import JOINT_NAMES
from agv_msgs.msg import ActuatorCommand, ServoStatus, WheelReferences
from agv_servos.node import PARAMS, ServoNode

CONFIG = Path(__file__).resolve().parent.parent / "config" / "servo_node.yaml"


def test_config_keys_match_declared_parameters():
    check_config(CONFIG, PARAMS)


def servo_graph(reference_timeout: float):
    h = NodeHarness(lambda ctx: ServoNode(context=ctx, parameter_overrides=[
                        Parameter("reference_timeout", value=reference_timeout)]),
                    outputs={"cmd": (ActuatorCommand, topics.ACTUATOR_COMMAND, qos.CONTROL),
                             "status": (ServoStatus, topics.SERVO_STATUS, qos.CONTROL),
                             "diag": (DiagnosticArray, topics.DIAGNOSTICS, qos.DIAGNOSTICS)},
                    inputs={"ref": (WheelReferences, topics.WHEEL_REFERENCES, qos.CONTROL),
                            "js": (JointState, topics.JOINT_STATES, qos.CONTROL)})
    return h


@pytest.fixture
def graph():
    h = servo_graph(0.1)
    yield h.node, h.pubs, h.got, h.ex
    h.close()


@pytest.fixture
def graph_lockstep_timeout():
    """The reference timeout of a lockstep run (5 s): a hold within a second of a rejected
    reference can only come from the short grace, however slow the machine is that moment."""
    h = servo_graph(5.0)
    yield h.node, h.pubs, h.got, h.ex
    h.close()


def joint_state(k, omega=10.0):
    return typed(testing.joint_state(k * 2_500_000, JOINT_NAMES, np.zeros(4), np.full(4, omega), np.zeros(4),
                                  np.zeros(4)), JointState)


def references(k, omega=11.0, delta=0.05):
    w = WheelReferences()
    w.header.stamp = ns_to_stamp(k * 2_500_000)
    w.omega, w.delta, w.fz = [omega] * 4, [delta] * 4, [1200.0] * 4
    w.friction_scale = [1.0] * 4
    return w


def spin_for(ex, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.005)


def test_answers_pairs_with_the_joint_state_stamp(graph):
    node, pubs, got, ex = graph
    for k in range(10):
        pubs["js"].publish(joint_state(k))
        pubs["ref"].publish(references(k))
        spin_for(ex, 0.02)
    assert len(got["cmd"]) == 10
    stamps = [c.header.stamp.sec * 10**9 + c.header.stamp.nanosec for c in got["cmd"]]
    assert stamps == [k * 2_500_000 for k in range(10)]
    c = got["cmd"][-1]
    assert c.mode == ActuatorCommand.MODE_RUN and np.all(np.asarray(c.drive_torque) > 0)   # speeding up
    assert np.all(np.asarray(c.steer_torque) > 0)                                          # steering left


def test_a_sample_offered_again_gets_the_same_command_again(graph):
    """The simulator offers a sample again when no command reached it: the lost command goes out
    once more, unchanged, and the loops do not step a second time on it."""
    node, pubs, got, ex = graph
    for k in range(3):
        pubs["js"].publish(joint_state(k))
        pubs["ref"].publish(references(k))
        spin_for(ex, 0.02)
    assert len(got["cmd"]) == 3
    pubs["js"].publish(joint_state(2))       # offered again
    pubs["js"].publish(joint_state(1))       # an older sample: the simulator is past it
    spin_for(ex, 0.05)
    assert len(got["cmd"]) == 4 and node.counts["resent"] == 1 and node.counts["commands"] == 3
    first, again = got["cmd"][2], got["cmd"][3]
    assert again.header.stamp == first.header.stamp and again.mode == first.mode
    assert list(again.drive_torque) == list(first.drive_torque)
    assert list(again.steer_torque) == list(first.steer_torque)
    pubs["js"].publish(joint_state(3))       # the next sample continues from the loops' state
    pubs["ref"].publish(references(3))
    spin_for(ex, 0.02)
    assert len(got["cmd"]) == 5 and node.counts["commands"] == 4


def test_stop_references_are_answered_with_mode_hold_at_once(graph):
    """References that carry the DIA's latched stop: the command of the same sample is MODE_HOLD
    (the vehicle side brakes to rest) with the safe hold's torques: the wheels at 10 rad/s are
    braked towards rest, not driven towards their 11 rad/s reference. Counted as stops, not as
    safe holds."""
    node, pubs, got, ex = graph
    for k in range(3):
        pubs["js"].publish(joint_state(k))
        pubs["ref"].publish(references(k))
        spin_for(ex, 0.02)
    stop = references(3)
    stop.stop = True
    pubs["js"].publish(joint_state(3))
    pubs["ref"].publish(stop)
    assert testing.spin_until(ex, lambda: len(got["cmd"]) >= 4, 1.0)
    cmd = got["cmd"][3]
    assert cmd.header.stamp == stop.header.stamp and cmd.mode == ActuatorCommand.MODE_HOLD
    assert np.all(np.isfinite(cmd.drive_torque)) and np.all(np.asarray(cmd.drive_torque) <= 1e-9)
    assert node.counts["stops"] == 1 and node.counts["holds"] == 0 and node.diag.values["safe_holds"] == 0
    assert got["cmd"][2].mode == ActuatorCommand.MODE_RUN


def test_stale_references_trigger_a_hold_within_one_timeout(graph):
    node, pubs, got, ex = graph
    pubs["js"].publish(joint_state(0))
    pubs["ref"].publish(references(0))
    spin_for(ex, 0.02)
    t0 = time.monotonic()
    pubs["js"].publish(joint_state(1))       # no references follow
    end = t0 + 1.0
    while time.monotonic() < end and len(got["cmd"]) < 2:
        ex.spin_once(timeout_sec=0.005)
    waited = time.monotonic() - t0
    assert len(got["cmd"]) == 2 and 0.1 <= waited < 2 * 0.1   # after one timeout, not much later
    hold = got["cmd"][-1]
    assert hold.mode == ActuatorCommand.MODE_HOLD
    assert np.all(np.asarray(hold.drive_torque) < 0)      # braking the wheels towards rest
    spin_for(ex, 0.05)
    assert got["status"][-1].safe_hold


def test_rejected_references_are_answered_with_a_hold_after_a_short_grace(graph_lockstep_timeout):
    """A stamp whose references were rejected gets the safe hold after the short grace for a valid
    one (another sender may have sent the bad one), not after the whole reference timeout (in
    lockstep that timeout is 5 s and the run would stall), whichever of the two came first; a
    valid one within the grace is used."""
    node, pubs, got, ex = graph_lockstep_timeout
    bad = references(0, omega=float("nan"))
    for k, first in ((0, "ref"), (1, "js")):
        bad.header.stamp = ns_to_stamp(k * 2_500_000)
        t0 = time.monotonic()
        for what in ((first, "js" if first == "ref" else "ref")):
            pubs[what].publish(bad if what == "ref" else joint_state(k))
            spin_for(ex, 0.01)
        while time.monotonic() < t0 + 1.0 and len(got["cmd"]) < k + 1:
            ex.spin_once(timeout_sec=0.002)
        assert len(got["cmd"]) == k + 1 and time.monotonic() - t0 < 1.0      # the grace, not the 5 s timeout
        assert got["cmd"][-1].mode == ActuatorCommand.MODE_HOLD
    assert node.counts["rejected_references"] == 2 and node.counts["holds"] == 2
    bad.header.stamp = ns_to_stamp(2 * 2_500_000)
    pubs["ref"].publish(bad)                 # a bad one, then the valid one of the same stamp
    pubs["js"].publish(joint_state(2))
    pubs["ref"].publish(references(2))
    spin_for(ex, 0.06)
    assert len(got["cmd"]) == 3 and got["cmd"][-1].mode == ActuatorCommand.MODE_RUN and node.counts["holds"] == 2


def test_nan_references_never_reach_the_command(graph):
    node, pubs, got, ex = graph
    bad = references(0)
    bad.omega = [float("nan"), 1.0, 1.0, 1.0]
    pubs["ref"].publish(bad)
    pubs["js"].publish(joint_state(0))
    def rejection_said():
        return any(st.level == DiagnosticStatus.ERROR and "rejected" in st.message
                   for d in got["diag"] for st in d.status)
    end = time.monotonic() + 2.0            # the heartbeat (4 Hz) carries it; a later OK must not hide it
    while time.monotonic() < end and not (rejection_said() and got["cmd"]):
        ex.spin_once(timeout_sec=0.01)
    assert node.counts["rejected_references"] == 1
    assert all(np.all(np.isfinite(c.drive_torque)) and np.all(np.isfinite(c.steer_torque)) for c in got["cmd"])
    assert got["cmd"] and got["cmd"][-1].mode == ActuatorCommand.MODE_HOLD
    assert rejection_said()


def test_unknown_joint_names_are_rejected(graph):
    node, pubs, got, ex = graph
    js = joint_state(0)
    js.name = list(js.name[:-1]) + ["steer_3X"]
    pubs["js"].publish(js)
    spin_for(ex, 0.1)
    assert node.counts["rejected_joint_states"] == 1 and not got["cmd"]


def test_a_live_bandwidth_is_range_checked_and_retunes_without_a_bump(graph):
    """ros2 param set drive_bandwidth: 1e9 is refused by its range and changes nothing; 30 Hz
    retunes the next sample, carrying the loops' state over: the command equals that of banks
    designed offline for 15 Hz and then 30 Hz, continued from the same state."""
    from agv_servos.design import design_drive, design_steer
    from agv_servos.servo import ServoBank, ServoSettings
    from agv_vehicle import VehicleModel, load_vehicle_params
    node, pubs, got, ex = graph
    params = load_vehicle_params(None)
    ts = params.control.sample_time

    def bank(hz):
        return ServoBank(VehicleModel(params), design_drive(params, ts, hz, 0.15),
                         design_steer(params, ts, 5.0, 0.001, 0.1), ServoSettings(True, "magic_formula", 0.3), ts)

    offline = bank(15.0)

    def step(k):
        pubs["js"].publish(joint_state(k))
        pubs["ref"].publish(references(k))
        spin_for(ex, 0.03)
        assert len(got["cmd"]) == k + 1
        return np.asarray(got["cmd"][k].drive_torque)

    def expected(b):
        return b.update(np.full(4, 11.0), np.zeros(4), np.zeros(4), np.zeros(4), np.full(4, 1200.0), np.full(4, 0.05),
                        np.full(4, 10.0), np.zeros(4), np.zeros(4)).drive_torque

    for k in range(3):
        assert np.allclose(step(k), expected(offline), atol=1e-9)
    refused = set_parameter(ex, node, "drive_bandwidth", 1e9)
    assert not refused.successful and node.live._pending is None
    assert np.allclose(step(3), expected(offline), atol=1e-9)             # nothing changed
    read_only = set_parameter(ex, node, "reference_timeout", 1.0)
    assert not read_only.successful and "read" in read_only.reason.lower()
    assert set_parameter(ex, node, "drive_bandwidth", 30.0).successful
    retuned = bank(30.0).continue_from(offline)
    after = step(4)
    assert np.allclose(after, expected(retuned), atol=1e-9)
    assert np.all(after > np.asarray(got["cmd"][3].drive_torque))         # a stiffer loop on the same error
    assert node.live.changes == 1 and node.bank.drive_gains.bandwidth == pytest.approx(30.0, rel=0.05)
