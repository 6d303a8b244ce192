"""hw_bridge_node and vehicle_emulator over DDS and a virtual CAN bus: the bridge cycles in lockstep
with whoever answers its joint states, publishes the simulator's topics with consecutive stamps,
and a drive fault injected on the vehicle ends in a latched stop said on /diagnostics that a MODE_RUN
command does not release; the config files match the declared parameters."""

from __future__ import annotations

import itertools
import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState
from std_srvs.srv import Trigger

from agv_common import qos, topics
from agv_common.conversions import ns_to_stamp
from agv_common.testing import NodeHarness, check_config, spin_until
from agv_hw_bridge import cia402
from agv_hw_bridge.can_config import write_changed_config
from agv_hw_bridge.emulator_node import PARAMS as EMULATOR_PARAMS, VehicleEmulatorNode
from agv_hw_bridge.node import PARAMS as BRIDGE_PARAMS, HwBridgeNode
from agv_msgs.msg import ActuatorCommand

CONFIG = Path(__file__).resolve().parent.parent / "config"
_runs = itertools.count()


def test_config_keys_match_declared_parameters():
    check_config(CONFIG / "hw_bridge_node.yaml", BRIDGE_PARAMS)
    check_config(CONFIG / "vehicle_emulator.yaml", EMULATOR_PARAMS)


def patient(cfg: dict) -> None:
    """The drives give the bridge's heartbeat 1 s, not the vehicle's 100 ms: both nodes, the test's
    probe and the buses' threads share one interpreter here, and a test held that long now and then
    (its drives stopped by themselves, EMCY 0x8130, at 0.65 s of a run meant to go on). The tests of
    the consumer are the bus rig's (test_bridge_on_the_bus)."""
    cfg["master_heartbeat"]["consumer_time"] = 1.0


def bridge_beside_emulator(tmp_path, inject, chain=True):
    """(harness, emulator node): the bridge node beside the emulator node on virtual buses of their
    own; the probe takes the joint states, IMU, clock and diagnostics and, as the control chain
    (``chain``), publishes the actuator commands."""
    can_yaml = write_changed_config(tmp_path / "patient.yaml", patient)
    n = next(_runs)
    channels = [f"traction=agv_node_test_{n}_t", f"steer=agv_node_test_{n}_s"]
    holder = {}

    def make(ctx):
        holder["emulator"] = VehicleEmulatorNode(context=ctx, parameter_overrides=[
            Parameter("can_interface", value="virtual"), Parameter("can_channels", value=channels),
            Parameter("bridge_params_file", value=can_yaml), Parameter("initial_velocity", value=[2.0, 0.0, 0.0]),
            Parameter("inject", value=inject)])
        # Patient on the answers too (lockstep's wait is wall time): with both nodes and the probe in
        # one interpreter on a loaded host (load 3), the first sample's answers once took longer than
        # 0.2 s + 25 ms, its joint state was withheld and the sample sequence began at 2.5 ms.
        return HwBridgeNode(context=ctx, parameter_overrides=[
            Parameter("can_interface", value="virtual"), Parameter("can_channels", value=channels),
            Parameter("bridge_params_file", value=can_yaml), Parameter("answer_timeout", value=1.0),
            Parameter("answer_burst_timeout", value=0.2)])
    h = NodeHarness(make, outputs={"js": (JointState, topics.JOINT_STATES, qos.CONTROL),
                                   "imu": (Imu, topics.IMU, qos.CONTROL),
                                   "clock": (Clock, topics.CLOCK, qos.CONTROL),
                                   "diag": (DiagnosticArray, topics.DIAGNOSTICS, qos.DIAGNOSTICS)},
                    inputs={"cmd": (ActuatorCommand, topics.ACTUATOR_COMMAND, qos.CONTROL)} if chain else {})
    return h, holder["emulator"]


@pytest.fixture
def graph(request, tmp_path):
    """The bridge node beside the emulator node (its faults: the test's ``inject`` mark, else a drive
    fault of drive_2R at 0.2 s)."""
    mark = request.node.get_closest_marker("inject")
    h, emulator = bridge_beside_emulator(tmp_path, list(mark.args) if mark else ["drive_fault:drive_2R@0.2"])
    try:
        yield h, emulator
    finally:
        h.close()
        emulator.destroy_node()


def test_a_bridge_without_the_control_chain_says_what_it_waits_for_and_sends_no_sync(tmp_path):
    """Started by hand before the chain (or without it), the bridge used to say nothing: its status
    now says what it waits for, and no SYNC goes out (no joint state, no clock)."""
    h, emulator = bridge_beside_emulator(tmp_path, [""], chain=False)
    try:
        def waiting():
            return [st for a in h.got["diag"] for st in a.status if st.name == "agv_hw_bridge"
                    and st.message.startswith("not cycling yet")]
        spin_until(h.ex, lambda: waiting(), 20.0)
        said = waiting()
        assert said, [st.message for a in h.got["diag"] for st in a.status]
        assert said[-1].message == ("not cycling yet: waiting for a publisher of /agv/actuator_command "
                                    "(the control chain)")
        assert said[-1].level == DiagnosticStatus.OK
        assert {kv.key: kv.value for kv in said[-1].values}["actuator_command_publishers"] == "0"
        assert not h.got["js"] and not h.got["clock"]
        assert emulator.emulator.samples == 0                            # no SYNC reached the vehicle
    finally:
        h.close()
        emulator.destroy_node()


def samples_seen(h) -> int:
    """The joint-state samples the probe has had so far (answer_until answers until that many)."""
    return len({js.header.stamp.sec * 10**9 + js.header.stamp.nanosec for js in h.got["js"]})


def answer_until(h, samples, torque=1.0, timeout=30.0):
    answered = set()
    end = time.monotonic() + timeout
    while len(answered) < samples and time.monotonic() < end:
        h.ex.spin_once(timeout_sec=0.01)
        for js in h.got["js"]:
            stamp = js.header.stamp.sec * 10**9 + js.header.stamp.nanosec
            if stamp not in answered:
                answered.add(stamp)
                c = ActuatorCommand()
                c.header.stamp = ns_to_stamp(stamp)
                c.drive_torque, c.steer_torque = [torque] * 4, [0.0] * 4
                c.mode = ActuatorCommand.MODE_RUN
                h.pubs["cmd"].publish(c)
    return sorted(answered)


def test_lockstep_cycles_with_the_chain_and_latches_a_drive_fault(graph):
    h, emulator = graph
    stamps = answer_until(h, 160)
    assert stamps[:160] == [k * 2_500_000 for k in range(160)]          # every sample, in order
    clock = [c.clock.sec * 10**9 + c.clock.nanosec for c in h.got["clock"]]
    assert clock[:150] == stamps[:150] and len(h.got["imu"]) >= 150
    by_stamp = {js.header.stamp.sec * 10**9 + js.header.stamp.nanosec: js for js in h.got["js"]}
    omega_at = lambda k: float(np.mean(by_stamp[k * 2_500_000].velocity[:3]))     # noqa: E731  (2R is free)
    assert omega_at(79) == pytest.approx(2.0 / 0.26, rel=0.05)           # 2 m/s on 0.26 m wheels before the fault
    # After the latch the drives' own quick stop (5 m/s^2 on three wheels, the faulted one free).
    deceleration = (omega_at(100) - omega_at(159)) * 0.26 / (59 * 0.0025)
    assert 2.5 < deceleration < 5.5
    bridge = h.node
    assert bridge.bridge.latched and "drive_2R" in bridge.bridge.latched
    assert bridge.bridge.latched_at_ns == 80 * 2_500_000                 # the sample the fault came in

    def latched_said():
        return any(st.name == "agv_hw_bridge" and st.level == DiagnosticStatus.ERROR and "drive_2R" in st.message
                   for d in h.got["diag"] for st in d.status)
    end = time.monotonic() + 3.0
    while not latched_said() and time.monotonic() < end:
        h.ex.spin_once(timeout_sec=0.05)
    assert latched_said()
    # MODE_RUN commands after the latch: every drive stays in quick stop (or in FAULT).
    assert all(d.state in (cia402.State.QUICK_STOP_ACTIVE, cia402.State.FAULT) for d in emulator.emulator.drives)
    # each drive's own status after the bridge's, one a sample: the faulted one ERROR, the others in
    # quick stop (MODE_RUN commands go on meanwhile)
    answer_until(h, samples_seen(h) + 12)
    end = time.monotonic() + 2.0
    while time.monotonic() < end and not sum(st.name.startswith("agv_hw_bridge: ") for d in h.got["diag"]
                                             for st in d.status) >= 8:
        h.ex.spin_once(timeout_sec=0.05)
    parts = {st.name: st for d in h.got["diag"] for st in d.status if st.name.startswith("agv_hw_bridge: ")}
    assert set(parts) == {f"agv_hw_bridge: {d.cfg.name}" for d in emulator.emulator.drives}
    faulted = parts["agv_hw_bridge: drive_2R"]
    assert faulted.level == DiagnosticStatus.ERROR and "EMCY 0x2310" in faulted.message
    assert faulted.hardware_id == "traction bus, node 4"
    assert {kv.key: kv.value for kv in faulted.values}["last_emcy"] == "0x2310"
    assert parts["agv_hw_bridge: steer_1L"].level == DiagnosticStatus.OK
    client = h.probe.create_client(Trigger, topics.RESET_BRIDGE)
    assert client.wait_for_service(timeout_sec=5.0)
    emulator.emulator.clear("drive_fault", "drive_2R")
    future = client.call_async(Trigger.Request())
    end = time.monotonic() + 5.0
    while not future.done() and time.monotonic() < end:
        h.ex.spin_once(timeout_sec=0.01)
    assert future.result().success
    answer_until(h, samples_seen(h) + 15)                # 15 samples after the reset
    assert bridge.bridge.latched is None
    assert all(d.state == cia402.State.OPERATION_ENABLED for d in emulator.emulator.drives)


def _bridge_statuses(h) -> list:
    return [st for d in h.got["diag"] for st in d.status if st.name == "agv_hw_bridge"]


@pytest.mark.inject("bit_errors:1.0:steer@0.05")
def test_error_frames_the_bus_recovered_from_are_said_and_the_drives_drive_on(graph):
    """An error frame of a bit error in every sample of the steer bus from 0.05 s: the bridge goes
    on, says it (WARN, with the count) and stops nothing."""
    h, emulator = graph
    end = time.monotonic() + 5.0
    answer_until(h, 120)
    while not any(st.level == DiagnosticStatus.WARN for st in _bridge_statuses(h)) and time.monotonic() < end:
        answer_until(h, samples_seen(h) + 20)           # the status comes once a second (wall time)
    warned = [st for st in _bridge_statuses(h) if st.level == DiagnosticStatus.WARN]
    assert warned, [(st.level, st.message) for st in _bridge_statuses(h)]
    assert warned[-1].message == ("running; the bus is disturbed: steer: protocol violation (single bit error; "
                                  "location 0x0A); bus error")
    count = int(next(kv.value for kv in warned[-1].values if kv.key == "bus_disturbances"))
    assert count > 0 and emulator.emulator.bit_errors_sent >= count
    assert h.node.bridge.latched is None and h.node.bridge.counts["bus_errors"] == 0
    assert all(d.state == cia402.State.OPERATION_ENABLED for d in emulator.emulator.drives)


def test_realtime_starts_with_a_lead_in_paced_by_the_commands():
    """Realtime: the first 8 samples are each SYNCed once the command of the one before is written
    (the chain's first passes are slow; on the wall clock the vehicle's first samples went out
    unanswered, with a quick stop for "no command yet"), then the SYNC goes on the wall clock and no
    longer waits. Without commands in the first 0.3 s only sample 0 went out (the wall clock would
    have made 120)."""
    n = next(_runs)
    channels = [f"traction=agv_node_test_{n}_t", f"steer=agv_node_test_{n}_s"]
    holder = {}

    def make(ctx):
        holder["emulator"] = VehicleEmulatorNode(context=ctx, parameter_overrides=[
            Parameter("can_interface", value="virtual"), Parameter("can_channels", value=channels)])
        return HwBridgeNode(context=ctx, parameter_overrides=[
            Parameter("can_interface", value="virtual"), Parameter("can_channels", value=channels),
            Parameter("time_mode", value="realtime")])
    h = NodeHarness(make, outputs={"js": (JointState, topics.JOINT_STATES, qos.CONTROL)},
                    inputs={"cmd": (ActuatorCommand, topics.ACTUATOR_COMMAND, qos.CONTROL)})
    try:
        def stamps():
            return [js.header.stamp.sec * 10**9 + js.header.stamp.nanosec for js in h.got["js"]]

        def spin(seconds):
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                h.ex.spin_once(timeout_sec=0.005)
        end = time.monotonic() + 10.0
        while not stamps() and time.monotonic() < end:
            h.ex.spin_once(timeout_sec=0.01)
        spin(0.3)
        assert stamps() == [0]                                # waits for the command of sample 0
        assert h.node.lead_in_left == 8
        answer_until(h, 8, torque=0.0)
        spin(0.5)                                             # no more commands: the wall clock goes on (200 slots;
        # 20 asked for: with two busy processes beside on two cores, 0.2 s once gave 13)
        got = stamps()
        assert got[:8] == [k * 2_500_000 for k in range(8)], got[:10]
        assert h.node.lead_in_left == 0 and len(got) >= 8 + 20, len(got)
        # The rate-limited status: never while a command that can still be on time is awaited
        # (between the joint states and the RPDOs it took 0.2-0.7 ms of the bridge's CPU).
        node, said = h.node, []
        publish = node.diag.publish

        def recording(force=False):
            if force or node.diag.due():
                waited = None if node.waiting_since is None else time.monotonic() - node.waiting_since
                said.append((force, waited))
            publish(force)
        node.diag.publish = recording
        node.diag._next_ns = None                             # due now
        # Answer the samples from now on, one second's worth after the first regular status. (Counting
        # the joint states received before too, as answer_until does, ended this at once on a slow
        # host: the wall clock had made them all while the test's process was held, and no status
        # was due in the no time the loop then took.)
        answered, first_status, end = set(stamps()), None, time.monotonic() + 20.0
        while time.monotonic() < end and (first_status is None or time.monotonic() < first_status + 1.0):
            h.ex.spin_once(timeout_sec=0.005)
            for stamp in stamps():
                if stamp not in answered:
                    answered.add(stamp)
                    c = ActuatorCommand()
                    c.header.stamp = ns_to_stamp(stamp)
                    c.drive_torque, c.steer_torque, c.mode = [0.0] * 4, [0.0] * 4, ActuatorCommand.MODE_RUN
                    h.pubs["cmd"].publish(c)
            if first_status is None and any(not force for force, _ in said):
                first_status = time.monotonic()
        regular = [waited for force, waited in said if not force]
        assert regular, said
        assert all(waited is None or waited > node.dt for waited in regular), said
    finally:
        h.close()
        holder["emulator"].destroy_node()


def test_a_lead_in_answered_within_its_own_sample_loops_rather_than_nests():
    """With the control chain in the bridge's process (agv_bringup --layout bridge_chain) the
    command of a lead-in sample can come back inside that sample's publication, by a direct call.
    The next lead-in sample is then taken by lead_in_sample's loop, at the same depth of the call
    stack, not inside the call of the one before (1000 nested samples would pass Python's recursion
    limit). The node's sample is the chain answering at once; nothing else of the node runs."""
    import sys
    from types import SimpleNamespace
    node = object.__new__(HwBridgeNode)        # only the lead-in's own state (no ROS, no bus)
    node.lead_in_left, node.lead_in_began, node.lead_in_offered = 1000, None, None
    node.in_lead_in, node.lead_in_next = False, False
    node.p = {"realtime_lead_in_samples": 1000, "master_stall_timeout": 0.1}
    node.bridge = SimpleNamespace(master_stall_s=None)
    node.log = SimpleNamespace(info=lambda *args, **kwargs: None)
    node.finished = lambda: False
    depths = []

    def answered_at_once() -> bool:
        frame, depth = sys._getframe(), 0
        while frame is not None:
            frame, depth = frame.f_back, depth + 1
        depths.append(depth)
        node.lead_in_answered()               # the chain's command, within the joint states' call
        return True

    node.sample = answered_at_once
    node.lead_in_sample()
    assert len(depths) == 1000 and max(depths) == min(depths)
    assert node.lead_in_left == 0 and node.bridge.master_stall_s == 0.1 and not node.in_lead_in
