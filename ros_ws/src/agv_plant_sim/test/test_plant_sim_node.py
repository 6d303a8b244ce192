"""plant_sim_node in lockstep over real DDS (separate process): every sample is answered exactly
once, ground truth is identical across two runs; bad and mis-stamped commands are dropped and
counted; config matches the declared spec."""

import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from agv_common import qos, topics
from agv_common.testing import check_config
from agv_common.paths import node_executable
from agv_msgs.msg import ActuatorCommand
from agv_plant_sim.node import PARAMS

CONFIG = Path(__file__).resolve().parent.parent / "config" / "plant_sim_node.yaml"


def test_config_keys_match_declared_parameters():
    check_config(CONFIG, PARAMS)


def run_lockstep(samples=800, bad_every=0):
    proc = subprocess.Popen([node_executable("agv_plant_sim", "plant_sim_node"), "--ros-args",
                             "--params-file", str(CONFIG), "-p", "initial_velocity:=[3.0, 0.0, 0.0]",
                             "-p", "command_timeout:=5.0"])
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = rclpy.create_node("responder", context=ctx)
        cmd_pub = node.create_publisher(ActuatorCommand, topics.ACTUATOR_COMMAND, qos.CONTROL)
        stamps, truth, diag = [], [], []
        node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, diag.append, qos.DIAGNOSTICS)
        node.create_subscription(Clock, topics.CLOCK, lambda m: None, qos.CLOCK)

        def answer(js):
            stamps.append(js.header.stamp.sec * 10**9 + js.header.stamp.nanosec)
            if len(stamps) > samples:
                return
            cmd = ActuatorCommand()
            cmd.header.stamp = js.header.stamp
            k = len(stamps)
            cmd.drive_torque = [2.0] * 4
            cmd.steer_torque = [0.2 * np.sin(k / 40.0)] * 4
            if bad_every and k % bad_every == 0:
                stale = ActuatorCommand()
                stale.header.stamp.sec = 0       # from the past: must be dropped
                cmd_pub.publish(stale)
            cmd_pub.publish(cmd)

        node.create_subscription(JointState, topics.JOINT_STATES, answer, qos.CONTROL)
        node.create_subscription(Odometry, topics.GROUND_TRUTH,
                                 lambda m: truth.append([m.pose.pose.position.x, m.pose.pose.position.y,
                                                         m.twist.twist.linear.x]), qos.CONTROL)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        end = time.monotonic() + 60
        while time.monotonic() < end and len(stamps) <= samples:
            ex.spin_once(timeout_sec=0.05)
        end = time.monotonic() + 2.0
        while time.monotonic() < end:      # the sim diagnoses at 1 Hz and on events
            ex.spin_once(timeout_sec=0.05)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
        proc.terminate()
        proc.wait(timeout=10)
    counts = {}
    for d in diag:
        for st in d.status:
            counts.update({kv.key: kv.value for kv in st.values})
    return np.array(stamps), np.array(truth), counts


def test_lockstep_answers_each_sample_once_and_is_deterministic():
    stamps_a, truth_a, _ = run_lockstep()
    stamps_b, truth_b, _ = run_lockstep()
    assert len(stamps_a) > 800
    dt = 2_500_000
    np.testing.assert_array_equal(stamps_a[:801], np.arange(801) * dt)   # no sample skipped or repeated
    n = min(len(truth_a), len(truth_b), 800)
    assert n >= 800
    np.testing.assert_array_equal(truth_a[:n], truth_b[:n])
    assert truth_a[n - 1, 0] > 4.0                                    # it moved: 2 s from 3 m/s


def test_commands_from_the_past_are_dropped():
    stamps, truth, counts = run_lockstep(samples=200, bad_every=10)
    np.testing.assert_array_equal(stamps[:201], np.arange(201) * 2_500_000)
    assert int(counts["past"]) >= 15 and int(counts["rejected"]) == 0


def test_realtime_mode_hold_brings_the_vehicle_to_a_controlled_stop():
    from rclpy.parameter import Parameter

    from agv_plant_sim.node import PlantSimNode
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        sim = PlantSimNode(context=ctx, parameter_overrides=[
            Parameter("time_mode", value="realtime"), Parameter("initial_velocity", value=[4.0, 0.0, 0.0]),
            Parameter("command_timeout", value=0.2), Parameter("sensor_noise", value=False)])
        probe = rclpy.create_node("probe", context=ctx)
        speeds, diag = [], []
        probe.create_subscription(Odometry, topics.GROUND_TRUTH,
                                  lambda m: speeds.append(m.twist.twist.linear.x), qos.CONTROL)
        probe.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, diag.append, qos.DIAGNOSTICS)
        pub = probe.create_publisher(ActuatorCommand, topics.ACTUATOR_COMMAND, qos.CONTROL)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(sim)
        ex.add_node(probe)
        end = time.monotonic() + 4.0
        while time.monotonic() < end:
            cmd = ActuatorCommand()
            cmd.header.stamp.sec, cmd.header.stamp.nanosec = divmod(sim.k * sim.dt_ns, 10**9)
            cmd.mode = ActuatorCommand.MODE_HOLD
            pub.publish(cmd)
            ex.spin_once(timeout_sec=0.002)
        assert speeds[0] == pytest.approx(4.0, abs=0.05)
        assert abs(speeds[-1]) < 0.05 * 4.0                 # stopped (wheels braked), not rolling on
        assert sim.stopping and sim.counts["steps"] > 400
        assert any("controlled stop" in st.message for d in diag for st in d.status)
        sim.destroy_node()
        probe.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def realtime_sim(ctx, command_timeout: float, lead_in: int = 1, timing_log: str = ""):
    """A realtime simulator with ideal sensors, stepped by hand (its timer is not spun)."""
    from rclpy.parameter import Parameter

    from agv_plant_sim.node import PlantSimNode
    return PlantSimNode(context=ctx, parameter_overrides=[
        Parameter("time_mode", value="realtime"), Parameter("sensor_noise", value=False),
        Parameter("command_timeout", value=command_timeout), Parameter("realtime_lead_in_samples", value=lead_in),
        Parameter("timing_log", value=timing_log)])


def command_for(k: int, dt_ns: int, torque: float = 1.0):
    """The decoded ActuatorCommand answering sample k."""
    from rclpy.serialization import serialize_message

    from agv_common import wire
    answer = ActuatorCommand(mode=ActuatorCommand.MODE_RUN)
    answer.header.stamp.sec, answer.header.stamp.nanosec = divmod(k * dt_ns, 10**9)
    answer.drive_torque, answer.steer_torque = [torque] * 4, [0.0] * 4
    return wire.LayoutDecoder(ActuatorCommand).decode(serialize_message(answer))


def test_realtime_mode_keeps_wall_time_on_late_ticks():
    """A late timer tick steps the samples the wall clock asks for (catch-up, zero-order hold)
    and publishes the newest (the ones in between are counted unpublished); beyond MAX_CATCH_UP the
    rest are counted as overruns and the clock is re-anchored."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        sim = realtime_sim(ctx, command_timeout=0.02)
        dt = sim.dt_ns * 1e-9
        sim.on_realtime_tick()                      # sample 0 offered; the clock waits for its answer
        assert sim.k == 0 and not sim.started
        time.sleep(0.03)
        sim.on_realtime_tick()                      # no answer within command_timeout: the clock starts
        assert sim.k == 1 and sim.started
        time.sleep(4.5 * dt)
        k0, before, unpublished = sim.k, time.monotonic(), sim.counts["unpublished"]
        sim.on_realtime_tick()                      # late by a few samples: caught up
        due = sim.grid.due(before)
        assert sim.k >= min(due, k0 + sim.MAX_CATCH_UP) >= 5
        # only the newest of them was published: the ones stepped on the way are counted
        assert sim.counts["unpublished"] - unpublished == sim.k - k0 - 1 >= 3
        time.sleep(40 * dt)
        k0, before = sim.k, time.monotonic()
        behind = sim.grid.due(before) - k0
        sim.on_realtime_tick()                      # 40 samples late: 8 steps, the rest skipped
        assert sim.k == k0 + sim.MAX_CATCH_UP
        assert sim.counts["overruns"] >= behind - sim.MAX_CATCH_UP >= 20
        k0 = sim.k
        sim.on_realtime_tick()                      # re-anchored: only what came due since
        assert sim.k - k0 <= int((time.monotonic() - before) / dt) + 1
        assert sim.counts["missing"] == sim.k        # no controller answered: every step counted
        sim.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_realtime_clock_starts_when_the_lead_in_is_answered():
    """Realtime start: the simulator offers sample 0 and steps nothing until a command answers it;
    the lead-in's samples are then stepped as their commands come, and only then does the wall
    clock start, so the chain's first passes are not paced by it (no stale first commands)."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        sim = realtime_sim(ctx, command_timeout=5.0, lead_in=3)
        for _ in range(5):                          # 5 ticks, 25 ms: still waiting, nothing stepped
            sim.on_realtime_tick()
            time.sleep(0.005)
        assert sim.k == 0 and not sim.started
        sim.on_command(command_for(0, sim.dt_ns))   # answered: stepped at once, sample 1 offered
        assert sim.k == 1 and not sim.started
        time.sleep(0.01)
        sim.on_realtime_tick()                      # no wall-clock steps during the lead-in
        assert sim.k == 1 and not sim.started
        sim.on_command(command_for(1, sim.dt_ns))
        sim.on_command(command_for(2, sim.dt_ns))   # the third: the lead-in is answered
        assert sim.k == 2 and not sim.started
        sim.on_realtime_tick()
        assert sim.started and sim.k == 3
        assert sim.counts["missing"] == 0 and sim.counts["late"] == 0 and not sim.stopping
        before = time.monotonic()
        sim.on_realtime_tick()                      # steps what the wall clock asks, no more
        assert sim.grid.due(before) <= sim.k <= sim.grid.due(time.monotonic())
        time.sleep(1.2 * sim.dt_ns * 1e-9)
        sim.on_realtime_tick()                      # stepped from 3 on sample 2's command: late
        assert sim.k >= 4 and sim.counts["late"] == sim.k - 3
        sim.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_realtime_timing_log_holds_each_sample_as_the_counts_saw_it(tmp_path):
    """timing_log: the samples offered, their answers' latencies and the steps that took a held
    command, written when the node closes; the late rows are the late count, sample by sample."""
    from agv_common.latency import load_timeline
    path = tmp_path / "timing.npz"
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        sim = realtime_sim(ctx, command_timeout=5.0, lead_in=3, timing_log=str(path))
        sim.on_realtime_tick()
        for k in range(3):                          # the lead-in: each sample answered at once
            sim.on_command(command_for(k, sim.dt_ns))
        sim.on_realtime_tick()                      # the clock starts: sample 3 offered
        time.sleep(3.5 * sim.dt_ns * 1e-9)
        sim.on_realtime_tick()                      # 3 unanswered: stepped on sample 2's command
        late = sim.counts["late"]
        assert late >= 1
        sim.close()
        sim.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    tl = load_timeline(path)
    assert tl["sample_time"] == pytest.approx(sim.dt_ns * 1e-9)
    assert np.isfinite(tl["latency_s"][:3]).all() and (tl["latency_s"][:3] >= 0.0).all()
    assert np.isnan(tl["answered_s"][3:]).all()      # nothing answered after the lead-in
    assert int(tl["late"].sum()) == late and not tl["late"][:3].any() and tl["late"][3]
    assert np.isfinite(tl["sent_s"][[0, 1, 2, 3]]).all()


def test_realtime_lead_in_that_stops_being_answered_starts_the_clock_after_the_timeout():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        sim = realtime_sim(ctx, command_timeout=0.05, lead_in=8)
        sim.on_realtime_tick()
        sim.on_command(command_for(0, sim.dt_ns))
        sim.on_realtime_tick()
        assert sim.k == 1 and not sim.started
        time.sleep(0.08)
        sim.on_realtime_tick()                      # sample 1 unanswered for longer than the timeout
        assert sim.started and sim.k == 2
        sim.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_realtime_start_with_a_command_before_any_offer():
    """A command stamped 0 that comes before the simulator offered sample 0 (a controller already
    running) starts the clock at the first tick instead of failing."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        sim = realtime_sim(ctx, command_timeout=5.0)
        sim.on_command(command_for(0, sim.dt_ns, torque=0.0))
        sim.on_realtime_tick()
        assert sim.started and sim.k == 1
        sim.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_live_friction_takes_the_floor_away_at_a_sample_boundary():
    """ros2 param set mu_scale mid-run: out of (0, 3] refused; 0.3 on every wheel caps the body's
    acceleration under full drive torque at mu D g = 0.3 * 1.325 * 9.81 = 3.9 m/s^2 from the next
    sample on (at mu 1 the same torque gives more than 5 m/s^2)."""
    from rclpy.parameter import Parameter
    from agv_common.testing import NodeHarness, set_parameter, spin_until
    from agv_msgs.msg import PlantState
    from agv_plant_sim.node import PlantSimNode
    h = NodeHarness(lambda ctx: PlantSimNode(context=ctx, parameter_overrides=[
                        Parameter("initial_velocity", value=[3.0, 0.0, 0.0]), Parameter("sensor_noise", value=False)]),
                    outputs={"js": (JointState, topics.JOINT_STATES, qos.CONTROL),
                             "state": (PlantState, topics.PLANT_STATE, qos.CONTROL),
                             "clock": (Clock, topics.CLOCK, qos.CONTROL)},
                    inputs={"cmd": (ActuatorCommand, topics.ACTUATOR_COMMAND, qos.CONTROL)})
    try:
        def run(samples):
            start = len(h.got["js"])
            for k in range(samples):
                assert spin_until(h.ex, lambda: len(h.got["js"]) > start + k, 5.0)
                cmd = ActuatorCommand()
                cmd.header.stamp = h.got["js"][start + k].header.stamp
                cmd.drive_torque, cmd.steer_torque = [45.0] * 4, [0.0] * 4       # the motor limit
                h.pubs["cmd"].publish(cmd)
            spin_until(h.ex, lambda: len(h.got["state"]) >= len(h.got["js"]), 2.0)
            return [s.body_acceleration[0] for s in h.got["state"][-samples // 2:]]

        assert min(run(120)) > 5.0            # the tyres grip (the power limit caps it from above)
        refused = set_parameter(h.ex, h.node, "mu_scale", [0.0, 1.0, 1.0, 1.0])
        assert not refused.successful and "(0, 3]" in refused.reason
        assert set_parameter(h.ex, h.node, "mu_scale", [0.3] * 4).successful
        slippery = run(120)
        assert max(slippery) < 0.3 * 1.325 * 9.81 + 0.05
        assert h.node.live.changes == 1 and list(h.node.plant.mu) == [0.3] * 4
    finally:
        h.close()


def test_realtime_counts_the_samples_sent_out_that_no_command_answered():
    """A sample the control chain never answers (the DIA shed it) is counted late by the simulator,
    which holds the last command, and unanswered for the run's bag accounting. The current sample
    is not unanswered while its command may still come, and a command sent again counts once."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        sim = realtime_sim(ctx, command_timeout=5.0, lead_in=2)
        sim.on_realtime_tick()
        for k in range(2):                          # the lead-in: each sample answered at once
            sim.on_command(command_for(k, sim.dt_ns))
        assert sim.unanswered() == 0 and sim.counts["published"] == 2
        sim.on_realtime_tick()                      # the clock starts: sample 2 offered
        assert sim.unanswered() == 0                # its command may still come
        start = sim.k
        while sim.k < start + 3:                    # samples on, none answered
            time.sleep(0.5 * sim.dt_ns * 1e-9)
            sim.on_realtime_tick()
        sent_since = sim.counts["published"] - 2    # the samples sent out after the lead-in
        assert sent_since >= 2                      # sample 2 and the current one at least
        assert sim.unanswered() == sent_since - 1   # all of them but the current one
        assert sim.counts["late"] >= sim.unanswered()
        sim.on_command(command_for(sim.k, sim.dt_ns))       # the current one answered
        sim.on_command(command_for(sim.k, sim.dt_ns))       # ... and sent again
        assert sim.unanswered() == sent_since - 1 and sim.counts["answered"] == 3
        sim.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
