"""trajectory_node over real DDS: one reference per /clock tick, last sample marked, then a hold;
stream relay rejects bad samples and holds the last valid reference; config matches the spec."""

from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock

from agv_common import qos, topics
from agv_common.testing import check_config, spin_until
from agv_common.conversions import ns_to_stamp
from agv_msgs.msg import ReferenceState
from agv_trajectory.manoeuvres import generate
from agv_trajectory.node import PARAMS, TrajectoryNode

CONFIG = Path(__file__).resolve().parent.parent / "config" / "trajectory_node.yaml"


def test_config_keys_match_declared_parameters():
    check_config(CONFIG, PARAMS)


@pytest.fixture
def ros():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


@pytest.mark.parametrize("lookahead", [0, 1, 3])
def test_publishes_one_reference_per_clock_tick_then_holds(ros, lookahead):
    """Each tick of t publishes up to t + lookahead samples; every stamp exactly once, in order."""
    node = TrajectoryNode(context=ros, parameter_overrides=[
        Parameter("manoeuvre", value="spin"), Parameter("lookahead_samples", value=lookahead),
        Parameter("friction_delay_samples", value=max(2, lookahead + 1))])
    probe = rclpy.create_node("probe", context=ros)
    got = []
    probe.create_subscription(ReferenceState, topics.REFERENCE, got.append, qos.CONTROL)
    clock = probe.create_publisher(Clock, topics.CLOCK, qos.CLOCK)
    ex = SingleThreadedExecutor(context=ros)
    ex.add_node(node)
    ex.add_node(probe)
    assert spin_until(ex, lambda: clock.get_subscription_count() > 0
                      and node.pub.get_subscription_count() > 0)
    ref = generate("spin")
    ticks = len(ref) + 5
    for k in range(ticks):
        clock.publish(Clock(clock=ns_to_stamp(k * 2_500_000)))
        assert spin_until(ex, lambda: len(got) == k + 1 + lookahead, timeout=2.0)
    node.diag._next_ns = None             # the repeated tick also builds the diagnostic
    clock.publish(Clock(clock=ns_to_stamp((ticks - 1) * 2_500_000)))    # a repeated tick: nothing new
    spin_until(ex, lambda: len(got) > ticks + lookahead, timeout=0.3)
    n = ticks + lookahead
    assert len(got) == n and node.diag.message.startswith("finished")
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in got]
    assert stamps == [k * 2_500_000 for k in range(n)]
    np.testing.assert_allclose(np.array([m.pose for m in got[:len(ref)]]), ref.pose, atol=1e-12)
    assert [m.last_sample for m in got].count(True) == 1 and got[len(ref) - 1].last_sample
    for m in got[len(ref):]:
        np.testing.assert_allclose(m.pose, ref.pose[-1])
        np.testing.assert_allclose(m.velocity, 0.0)
    node.destroy_node()
    probe.destroy_node()


def test_stream_relay_rejects_nan_and_holds(ros):
    node = TrajectoryNode(context=ros, parameter_overrides=[Parameter("source", value="stream"),
                                                            Parameter("clock_ticks", value=False)])
    probe = rclpy.create_node("probe", context=ros)
    got = []
    probe.create_subscription(ReferenceState, topics.REFERENCE, got.append, qos.CONTROL)
    pub = probe.create_publisher(ReferenceState, topics.REFERENCE_INPUT, qos.CONTROL)
    ex = SingleThreadedExecutor(context=ros)
    ex.add_node(node)
    ex.add_node(probe)
    assert spin_until(ex, lambda: pub.get_subscription_count() > 0
                      and node.pub.get_subscription_count() > 0)

    def send(k, x):
        m = ReferenceState()
        m.header.stamp = ns_to_stamp(k * 2_500_000)
        m.pose = [x, 0.0, 0.0]
        m.velocity = [1.0, 0.0, 0.0]
        pub.publish(m)
        spin_until(ex, lambda: len(got) > k, timeout=2.0)

    send(0, 0.0)
    send(1, 0.0025)
    send(2, float("nan"))
    send(3, 5.0)   # a 5 m jump
    assert len(got) == 4
    assert got[1].pose[0] == pytest.approx(0.0025)
    for held in got[2:]:   # held at the last valid pose, restamped, never NaN or a jump
        assert np.all(np.isfinite(held.pose)) and held.pose[0] == pytest.approx(0.0025)
        np.testing.assert_allclose(held.velocity, 0.0)
    assert node.stream.rejected == 2
    node.destroy_node()
    probe.destroy_node()


def test_unknown_manoeuvre_fails_start(ros):
    from agv_trajectory.manoeuvres import UnknownManoeuvreError
    with pytest.raises(UnknownManoeuvreError, match="known manoeuvres"):
        TrajectoryNode(context=ros, parameter_overrides=[Parameter("manoeuvre", value="nope")])


@pytest.mark.parametrize("lookahead, delay, governor, refused", [
    (1, 2, True, False), (3, 4, True, False), (3, 3, True, True), (3, 2, True, True), (3, 2, False, False)])
def test_a_friction_delay_within_the_lookahead_fails_start(ros, lookahead, delay, governor, refused):
    """The governor of the reference published lookahead_samples ahead must take an estimate that
    has come by the tick (lockstep: deterministic): a friction delay at or within the lookahead is
    refused at start, naming both and what to set; without the governor the pair does not matter."""
    overrides = [Parameter("manoeuvre", value="spin"), Parameter("lookahead_samples", value=lookahead),
                 Parameter("friction_delay_samples", value=delay), Parameter("governor", value=governor)]
    if refused:
        with pytest.raises(ValueError, match=rf"friction_delay_samples {delay} must exceed lookahead_samples "
                                             rf"{lookahead}.*set friction_delay_samples to {lookahead + 1} or more"):
            TrajectoryNode(context=ros, parameter_overrides=overrides)
    else:
        TrajectoryNode(context=ros, parameter_overrides=overrides).destroy_node()


def test_start_service_switches_manoeuvre_at_the_next_tick(ros):
    from agv_msgs.srv import StartManoeuvre
    node = TrajectoryNode(context=ros, parameter_overrides=[Parameter("manoeuvre", value="spin")])
    probe = rclpy.create_node("probe", context=ros)
    got = []
    probe.create_subscription(ReferenceState, topics.REFERENCE, got.append, qos.CONTROL)
    clock = probe.create_publisher(Clock, topics.CLOCK, qos.CLOCK)
    client = probe.create_client(StartManoeuvre, topics.START_MANOEUVRE)
    ex = SingleThreadedExecutor(context=ros)
    ex.add_node(node)
    ex.add_node(probe)
    assert spin_until(ex, lambda: clock.get_subscription_count() > 0 and client.service_is_ready()
                      and node.pub.get_subscription_count() > 0)
    clock.publish(Clock(clock=ns_to_stamp(0)))
    assert spin_until(ex, lambda: len(got) == 2)          # t = 0 and, one sample ahead, 2.5 ms
    bad = client.call_async(StartManoeuvre.Request(manoeuvre="barrel_roll"))
    assert spin_until(ex, bad.done)
    assert not bad.result().success and "known manoeuvres" in bad.result().message
    fut = client.call_async(StartManoeuvre.Request(manoeuvre="crab"))
    assert spin_until(ex, fut.done) and fut.result().success
    clock.publish(Clock(clock=ns_to_stamp(2_500_000)))
    assert spin_until(ex, lambda: len(got) == 4)
    assert [m.manoeuvre for m in got] == ["spin", "spin", "crab", "crab"]
    # The new manoeuvre starts at the tick (its first sample replaces the one published ahead).
    assert [m.header.stamp.nanosec for m in got[2:]] == [2_500_000, 5_000_000]
    np.testing.assert_allclose(got[2].pose, generate("crab").pose[0])
    np.testing.assert_allclose(got[3].pose, generate("crab").pose[1])
    node.destroy_node()
    probe.destroy_node()
