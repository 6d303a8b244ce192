"""The bridge against the emulated vehicle in one process, no ROS: the drives come up through CiA
402, the joint states are the plant's, and every fault path ends in what must reach the drives: the
RPDO frames on the bus. On python-can's virtual bus (the library's receive threads) and on
udp_multicast (the buses read in the cycle's thread, agv_hw_bridge.buses.BusReader)."""

from __future__ import annotations

import dataclasses
import itertools
import math
import time

import can
import canopen
import numpy as np
import pytest

from agv_common.wheels import WHEEL_ORDER
from agv_hw_bridge import cia402
from agv_hw_bridge.bridge import LEVEL_ERROR, LEVEL_OK, LEVEL_WARN, MODE_HOLD, MODE_RUN, BringUpError, HardwareBridge
from agv_hw_bridge.buses import bind_multicast_interface, free_bus_ports, parse_multicast_channel
from agv_hw_bridge.can_config import load_can_config, tpdo_due, write_changed_config
from agv_hw_bridge.emulator import AT_REST_SPEED, EmulatorSettings, VehicleEmulator
from agv_plant_sim.plant import STOP_TAPER_OMEGA
from agv_plant_sim.sensors import SensorSettings
from agv_vehicle import load_vehicle_params

VEHICLE = load_vehicle_params(None)
CONFIG = load_can_config(None, VEHICLE)
# A rig's bridge gives the drives a consumer time of 1 s for its heartbeat, not the vehicle's
# 100 ms: a test of another path must not have its drives stop by themselves when the host holds
# the test's process for 100 ms (seen once, in a fresh clone's CI on a slow host: the safe-torque-off
# test latched "drive_1L: EMCY 0x8130" after its reset). The tests of the consumer run on CONFIG.
PATIENT = dataclasses.replace(CONFIG, master_heartbeat=dataclasses.replace(CONFIG.master_heartbeat,
                                                                            consumer_time=1.0))
_channels = itertools.count()


def open_bus(interface: str, channel: str) -> can.BusABC:
    """One bus as the nodes open it: on udp_multicast over the loopback, not hearing itself."""
    if interface == "udp_multicast":
        group, port, network_interface = parse_multicast_channel(channel)
        bus = can.Bus(interface=interface, channel=group, port=port, fd=False)
        bind_multicast_interface(bus, group, network_interface)
        return bus
    return can.Bus(interface=interface, channel=channel)


class Rig:
    """Bridge and emulator on buses of their own; ``monitor`` sees every frame (a bus monitor)."""

    def __init__(self, settings=EmulatorSettings(), sensors=SensorSettings(noise=False), skip_drive=None,
                 interface="virtual", bridge_cfg=PATIENT, emulator_cfg=CONFIG):
        n = next(_channels)
        if interface == "udp_multicast":
            port = free_bus_ports(len(CONFIG.buses))
            channels = {name: f"239.74.163.7:{port + i}" for i, name in enumerate(CONFIG.buses)}
        else:
            channels = {name: f"agv_test_{n}_{name}" for name in CONFIG.buses}
        self.emulator = VehicleEmulator(VEHICLE, emulator_cfg, {b: open_bus(interface, c) for b, c in channels.items()},
                                        settings, sensors)
        if skip_drive:                 # a drive that is not on the bus: remove its node from the emulator
            d = self.emulator.drive(skip_drive)
            del self.emulator.networks[d.cfg.bus][d.cfg.node_id]
        self.bridge = HardwareBridge(bridge_cfg, {b: open_bus(interface, c) for b, c in channels.items()},
                                     VEHICLE.control.sample_time)
        self.monitor = {b: open_bus(interface, c) for b, c in channels.items()}
        self.seen = []
        self.frames = []                   # the ids of every frame the monitor saw (cleared by the tests)
        self.bus_frames = {b: [] for b in channels}   # the same per bus, in the bus's order
        self.bridge.rpdo_log = []
        self.emulator.start()
        self.bridge.connect()

    def close(self):
        self.bridge.disconnect()
        self.emulator.stop()
        for m in self.monitor.values():
            m.shutdown()

    def watch(self) -> None:
        """Take what the monitor saw (after every sample: a socket's buffer does not hold a run)."""
        for bus, m in self.monitor.items():
            while (msg := m.recv(timeout=0.0)) is not None:
                self.frames.append(msg.arbitration_id)
                self.bus_frames[bus].append(msg.arbitration_id)
                if 0x201 <= msg.arbitration_id <= 0x27F:
                    cw = int.from_bytes(msg.data[0:2], "little")
                    tq = int.from_bytes(msg.data[2:4], "little", signed=True)
                    self.seen.append((bus, msg.arbitration_id - 0x200, cw, tq))

    def settle(self) -> None:
        """Wait until the emulator has answered the sample in full: its heartbeats go out after the
        TPDOs the bridge waits for, and a host that holds the emulator's thread in between (seen in
        CI on a slow host: a bus's four heartbeats of a sample after its next SYNC) moves them into
        the next sample on the wire."""
        with self.emulator.lock:
            pass

    def drain_rpdos(self) -> list:
        """(bus, node id, controlword, target torque) of every RPDO the monitor saw since last time."""
        self.watch()
        out, self.seen = self.seen, []
        return out

    def step_until_latched(self, samples: int, drive=np.zeros(4)) -> int:
        """Samples (at most ``samples``) until the bridge latches; how many were taken."""
        k0 = self.bridge.k
        while self.bridge.latched is None and self.bridge.k < k0 + samples:
            self.step(drive=drive)
        return self.bridge.k - k0

    def step(self, drive=np.zeros(4), steer=np.zeros(4), mode=MODE_RUN):
        b = self.bridge
        b.begin_sample()
        b.wait_for_answers(0.2, burst_s=0.025)          # as hw_bridge_node in lockstep
        joints, sensors = b.collect()
        refused = b.command(b.stamp_ns, drive, steer, mode)
        self.watch()
        return joints, sensors, refused


def _rig(interface: str, bridge_cfg):
    r = Rig(EmulatorSettings(initial_velocity=(3.0, 0.0, 0.0)), interface=interface, bridge_cfg=bridge_cfg)
    r.bridge.bring_up()
    r.drain_rpdos()
    return r


@pytest.fixture(params=["virtual", "udp_multicast"])
def rig(request):
    r = _rig(request.param, PATIENT)
    yield r
    r.close()


@pytest.fixture(params=["virtual", "udp_multicast"])
def strict_rig(request):
    """A rig whose drives watch the bridge's heartbeat with the vehicle's consumer time (100 ms)."""
    r = _rig(request.param, CONFIG)
    yield r
    r.close()


def test_bring_up_enables_every_drive_in_cyclic_synchronous_torque(rig):
    for d in rig.emulator.drives:
        assert d.state == cia402.State.OPERATION_ENABLED and d.mode == cia402.MODE_CYCLIC_SYNC_TORQUE
        assert d.node.nmt.state == "OPERATIONAL"
    # Cycling reads the buses in the bridge's own thread where they can be waited on (udp_multicast);
    # the virtual bus keeps the library's receive threads.
    readable = next(iter(rig.bridge.networks.values())).bus.__class__.__name__ != "VirtualBus"
    assert (rig.bridge.reader is not None) == readable
    assert all((net.notifier is None) == readable for net in rig.bridge.networks.values())


@pytest.mark.parametrize("interface", ["virtual", "udp_multicast"])
def test_a_drive_holding_an_old_torque_target_is_enabled_at_zero_torque(interface):
    """A bridge that was killed leaves each drive's target torque (0x6071) at its last RPDO: the
    drives stop by their heartbeat consumer, but keep the value. In cyclic synchronous torque a
    drive applies its target as soon as it is in OPERATION ENABLED, before any SYNC or RPDO, so the
    next bridge's bring-up would have put the old torques on the wheels until its first sample (a
    bridge started by hand waits for the control chain: indefinitely). The bridge writes 0 by SDO
    before it enables a drive, and none becomes enabled with another target."""
    rig = Rig(EmulatorSettings(), interface=interface)
    try:
        enabled_with = []
        for d in rig.emulator.drives:
            d.target_permille = 400 if d.cfg.kind == "drive" else -300     # the last bridge's last RPDO
            d.mode = cia402.MODE_CYCLIC_SYNC_TORQUE

            def watched(word, d=d, apply=d.apply_controlword):
                apply(word)
                if d.state == cia402.State.OPERATION_ENABLED:
                    enabled_with.append((d.cfg.name, d.target_permille))
            d.apply_controlword = watched
        rig.bridge.bring_up()
        assert sorted(enabled_with) == sorted((d.cfg.name, 0) for d in rig.emulator.drives), enabled_with
        assert all(d.motor_torque(stop_torque=0.0) == 0.0 for d in rig.emulator.drives)
    finally:
        rig.close()


def test_a_drive_that_is_not_on_the_bus_is_named():
    """In the error, and in canopen's own lines about the SDO it gave up on (which name no node)."""
    from agv_hw_bridge.ros_logging import route_to_ros, unroute

    class Lines:
        def __init__(self):
            self.said = []
        debug = info = warning = error = lambda self, text: self.said.append(text)

    lines = Lines()
    pairs = route_to_ros(lines, library_period_s=0.0)
    r = Rig(skip_drive="steer_2L")
    try:
        with pytest.raises(BringUpError, match=r"steer_2L \(node 7 on bus steer\) does not answer SDO"):
            r.bridge.bring_up()
    finally:
        r.close()
        unroute(pairs)
    sdo = [text for text in lines.said if text.startswith("canopen.sdo.client")]     # (the emulator is the server)
    assert sdo and all(text.endswith("(talking to steer_2L (node 7 on bus steer))") for text in sdo), sdo
    assert any("Transfer aborted by client with code 0x05040000" in text for text in sdo)


def patient(cfg):
    """``cfg`` with the rig's patient drives (PATIENT's heartbeat consumer time)."""
    return dataclasses.replace(cfg, master_heartbeat=PATIENT.master_heartbeat)


def test_a_steer_reads_its_angle_from_its_zero_and_one_beyond_its_travel_is_refused(tmp_path):
    """A vehicle whose steer encoders read 1e6, -2e6, 123 and 2^31 - 100 counts with the wheels
    straight (zero_position_counts): a bridge configured with those zeros reads every steer at 0
    and says so at start-up. One configured without them reads steer_1L at the 1e6 counts' angle
    (109.9 deg, within the travel: the servos would hold the wheel there), and refuses to start
    on steer_2R, which it reads 4118 rad (235930 deg) away."""
    zeros = {"steer_1L": 1_000_000, "steer_1R": -2_000_000, "steer_2L": 123, "steer_2R": 2**31 - 100}

    def zeroed(raw, names=tuple(zeros)):
        for name in names:
            raw["drives"][name]["zero_position_counts"] = zeros[name]

    def configured(name, names):
        return patient(load_can_config(write_changed_config(tmp_path / name, lambda raw: zeroed(raw, names)), VEHICLE))
    vehicle = load_can_config(write_changed_config(tmp_path / "vehicle.yaml", zeroed), VEHICLE)

    def brought_up(bridge_cfg):
        """The steer_1L line of the bring-up and the joint states of the 4th sample."""
        r = Rig(bridge_cfg=bridge_cfg, emulator_cfg=vehicle)
        try:
            said = [line for line in r.bridge.bring_up() if "steer_1L" in line][0]
            for _ in range(4):
                joints, _, _ = r.step()
            assert r.emulator.plant.state.delta.tolist() == [0.0] * 4             # all straight ahead
            return said, joints
        finally:
            r.close()
    said, joints = brought_up(patient(vehicle))
    assert said.endswith("PDOs mapped by SDO, at +0.0 deg") and np.abs(joints.delta).max() < 1e-5
    said, joints = brought_up(configured("no1l.yaml", ("steer_1R", "steer_2L", "steer_2R")))
    per_rad = 65536 * VEHICLE.steer.gear_ratio / (2 * math.pi)
    assert said.endswith(", at +109.9 deg") and joints.delta[0] == pytest.approx(1_000_000 / per_rad, abs=1e-5)
    assert np.abs(joints.delta[1:]).max() < 1e-5
    with pytest.raises(BringUpError, match=r"steer_2R \(node 8 on bus steer\) stands at \+235929.6 deg \(position actual "
                                           r"2147483548 counts, zero_position_counts 0\), beyond its travel \(\+-356"):
        brought_up(configured("no2r.yaml", ("steer_1R", "steer_2L")))


@pytest.mark.parametrize("index, value, message", [
    (0x1000, 0x00020191, r"drive_1R \(node 2 on bus traction\) is not a CiA 402 drive \(device type 0x00020191\)"),
    (0x6076, 25000, r"drive_1R .* has a rated torque of 25.0 N m, the configuration says 30.0 N m"),
])
def test_a_drive_of_another_kind_or_scaling_is_refused_by_name(index, value, message):
    r = Rig()
    d = r.emulator.drive("drive_1R")
    d.node.data_store.setdefault(index, {})[0] = d.node.object_dictionary[index].encode_raw(value)
    try:
        with pytest.raises(BringUpError, match=message):
            r.bridge.bring_up()
        assert d.state == cia402.State.SWITCH_ON_DISABLED       # never enabled
    finally:
        r.close()


def test_joint_states_are_the_plants_through_the_scaling_and_signs(rig):
    for _ in range(40):
        joints, sensors, refused = rig.step(drive=np.array([2.0, 2.0, 2.0, 2.0]), steer=np.array([0.3, 0.3, 0.3, 0.3]))
        assert refused is None
    st = rig.emulator.plant.state
    counts_per_rad = 65536 * VEHICLE.drive.gear_ratio / (2 * math.pi)
    assert np.allclose(joints.omega, st.omega, atol=1.0 / counts_per_rad)
    assert np.allclose(joints.wheel_angle, st.wheel_angle, atol=1.0 / counts_per_rad)
    assert np.allclose(joints.delta, st.delta, atol=1e-5) and np.all(st.delta > 0.0)   # steered left, every wheel
    # The right traction motors are mirrored: equal wheel torque means opposite target torques on the bus.
    last = {(bus, node): tq for bus, node, cw, tq in rig.drain_rpdos()}
    assert last[("traction", 1)] == -last[("traction", 2)] == round(2.0 / 30.0 * 1000)
    assert np.all(rig.emulator.motor_torques[0] == pytest.approx(2.0, abs=0.03 / 2))   # 1/1000 of 30 N m
    assert sensors.imu is not None


def test_a_drive_fault_quick_stops_every_drive_in_the_same_sample_and_latches(rig):
    for _ in range(20):
        rig.step(drive=np.full(4, 3.0))
    rig.drain_rpdos()
    rig.emulator.inject("drive_fault", "drive_2R")
    joints, _, _ = rig.step(drive=np.full(4, 3.0))
    k_fault = rig.bridge.k
    assert rig.bridge.latched and "drive_2R" in rig.bridge.latched
    frames = rig.drain_rpdos()
    # Every drive got a quick stop with zero torque in the sample the fault was seen, and nothing
    # else afterwards: MODE_RUN commands do not release the latch.
    assert {(bus, node) for bus, node, cw, tq in frames if cw == cia402.QUICK_STOP and tq == 0} == \
        {(d.bus, d.node_id) for d in CONFIG.drives}
    speeds = []
    for _ in range(800):                               # 2 s
        rig.step(drive=np.full(4, 3.0))
        speeds.append(np.hypot(*rig.emulator.plant.state.body_velocity[:2]))
    after = rig.drain_rpdos()
    assert after and all(tq == 0 for *_, tq in after) and all(cw == cia402.QUICK_STOP for _, _, cw, _ in after)
    assert all(tq == 0 for k, _, _, tq in rig.bridge.rpdo_log if k >= k_fault)
    assert speeds[-1] < 0.05                           # at rest within 2 s from 3 m/s
    faulted = rig.emulator.drive("drive_2R")
    assert faulted.state == cia402.State.FAULT
    assert all(d.state == cia402.State.QUICK_STOP_ACTIVE for d in rig.emulator.drives if d is not faulted)
    # A reset while the cause is still there leaves the drive in FAULT and the bridge latched.
    assert rig.bridge.reset()[0]
    for _ in range(8):
        rig.step(drive=np.full(4, 1.0))
    assert rig.bridge.latched                          # the drive reported FAULT again: latched again
    rig.emulator.clear("drive_fault", "drive_2R")
    assert rig.bridge.reset()[0]
    for _ in range(8):
        rig.step(drive=np.full(4, 1.0))
    assert rig.bridge.latched is None
    assert all(d.state == cia402.State.OPERATION_ENABLED for d in rig.emulator.drives)
    assert any(tq != 0 for *_, tq in rig.drain_rpdos())


def test_a_drive_that_drops_out_of_operation_enabled_without_an_emcy_latches_a_stop(rig):
    """Safe torque off on one drive (its enable input opens): it drops to SWITCH ON DISABLED with no
    EMCY and its motor goes free while the other seven would go on driving. The bridge latches a
    quick stop of all eight at the drive's next statusword (every 4th SYNC), names the drive and
    what it shows, and writes no torque after it. A reset while the input is still open releases
    the latch, the drive does not come back within state_timeout, and the stop latches again;
    once the input has closed a reset brings all eight back."""
    for _ in range(20):
        rig.step(drive=np.full(4, 3.0))
    rig.drain_rpdos()
    rig.emulator.inject("drive_disabled", "steer_2L")
    took = rig.step_until_latched(20, drive=np.full(4, 3.0))
    k_latch = rig.bridge.k
    assert rig.bridge.latched == ("steer_2L: dropped out of OPERATION ENABLED without an EMCY (it shows SWITCH ON "
                                  "DISABLED: its enable input, safe torque off, or its power stage)"), rig.bridge.latched
    assert 1 <= took <= 4, took                                       # the next statusword
    frames = rig.drain_rpdos()
    assert {(bus, node) for bus, node, cw, tq in frames if cw == cia402.QUICK_STOP and tq == 0} == \
        {(d.bus, d.node_id) for d in CONFIG.drives}
    for _ in range(40):
        rig.step(drive=np.full(4, 3.0))                               # MODE_RUN does not release it
    assert all(tq == 0 for k, _, _, tq in rig.bridge.rpdo_log if k >= k_latch)
    assert all(cw == cia402.QUICK_STOP and tq == 0 for *_, cw, tq in rig.drain_rpdos())
    disabled = rig.emulator.drive("steer_2L")
    assert disabled.state == cia402.State.SWITCH_ON_DISABLED and rig.emulator.drive("drive_1L").state == \
        cia402.State.QUICK_STOP_ACTIVE
    assert rig.bridge.reset()[0]
    took = rig.step_until_latched(rig.bridge.enable_samples + 20, drive=np.full(4, 1.0))
    assert rig.bridge.latched and "steer_2L: dropped out" in rig.bridge.latched
    assert took > rig.bridge.enable_samples                           # given state_timeout to come up
    rig.emulator.clear("drive_disabled", "steer_2L")
    assert rig.bridge.reset()[0]
    for _ in range(rig.bridge.enable_samples + 8):
        rig.step(drive=np.full(4, 1.0))
    assert rig.bridge.latched is None
    assert all(d.state == cia402.State.OPERATION_ENABLED for d in rig.emulator.drives)


def test_a_drive_back_from_a_quick_stop_is_watched_after_a_short_grace(rig):
    """MODE_HOLD (a quick stop the chain asked for), then MODE_RUN: the drives come back from QUICK
    STOP ACTIVE at once and nothing latches; one whose enable input opened during the hold does not
    come back and is named within the short re-enable grace, not state_timeout."""
    for _ in range(8):
        rig.step(drive=np.full(4, 1.0), mode=MODE_HOLD)
    for _ in range(rig.bridge.reenable_samples + 8):
        rig.step(drive=np.full(4, 1.0))
    assert rig.bridge.latched is None
    for _ in range(8):
        rig.step(mode=MODE_HOLD)
    rig.emulator.inject("drive_disabled", "drive_1R")
    took = rig.step_until_latched(100, drive=np.full(4, 1.0))
    assert rig.bridge.latched and rig.bridge.latched.startswith("drive_1R: dropped out of OPERATION ENABLED")
    assert took <= rig.bridge.reenable_samples + 5, took


def test_a_drive_that_boots_again_latches_a_stop_and_a_reset_is_refused(rig):
    """A power glitch reboots one drive: its boot-up frame, then heartbeats saying PRE-OPERATIONAL
    and no PDOs. The bridge latches the quick stop of all eight in that sample, naming the drive; a
    reset is refused (the drive lost its configuration: the bridge must be restarted)."""
    for _ in range(20):
        rig.step(drive=np.full(4, 3.0))
    rig.drain_rpdos()
    rig.emulator.inject("drive_reboot", "drive_1L")
    took = rig.step_until_latched(10, drive=np.full(4, 3.0))
    assert took == 1 and rig.bridge.latched == \
        "drive_1L: booted again (its boot-up frame), not OPERATIONAL: its PDOs are off", (took, rig.bridge.latched)
    frames = rig.drain_rpdos()
    assert {(bus, node) for bus, node, cw, tq in frames if cw == cia402.QUICK_STOP and tq == 0} == \
        {(d.bus, d.node_id) for d in CONFIG.drives}
    for _ in range(40):
        rig.step(drive=np.full(4, 3.0))
    assert all(cw == cia402.QUICK_STOP and tq == 0 for *_, cw, tq in rig.drain_rpdos())
    booted = rig.emulator.drive("drive_1L")
    assert booted.node.nmt.state == "PRE-OPERATIONAL" and booted.motor_torque(0.0) == 0.0
    assert rig.bridge.links[0].nmt_state == 127                       # its heartbeats go on
    ok, message = rig.bridge.reset()
    assert not ok and "drive_1L not OPERATIONAL" in message and "restart the bridge" in message
    assert rig.bridge.latched


def emcy_codes(rig) -> dict:
    """{node id: [EMCY error codes]} of the EMCY frames (0x080 + node) the monitor saw."""
    out = {}
    for bus, m in rig.monitor.items():
        while (msg := m.recv(timeout=0.0)) is not None:
            if 0x081 <= msg.arbitration_id <= 0x0FF:
                out.setdefault(msg.arbitration_id - 0x80, []).append(int.from_bytes(msg.data[0:2], "little"))
    return out


def test_the_drives_stop_by_themselves_when_the_bridge_falls_silent(strict_rig):
    """The bridge dies (its heartbeat stops and no more SYNC or RPDO comes): every drive's consumer
    of the bridge's heartbeat (0x1016, 100 ms) times out, and each goes to QUICK STOP ACTIVE on its
    own and sends EMCY 0x8130, rather than holding its last torque target. A bridge that comes back
    latches the stop for that EMCY, and a reset brings the drives back."""
    rig = strict_rig
    for _ in range(20):
        rig.step(drive=np.full(4, 3.0))
    assert all(d.consumer == (CONFIG.master_heartbeat.node_id, 0.1) for d in rig.emulator.drives)
    rig.drain_rpdos()
    emcy_codes(rig)
    rig.bridge.stop_master_heartbeat()
    t0 = time.monotonic()
    while not all(d.master_lost for d in rig.emulator.drives) and time.monotonic() - t0 < 1.0:
        time.sleep(0.002)
    took = time.monotonic() - t0
    assert 0.09 < took < 0.3, took                               # the consumer time, 100 ms
    assert all(d.state == cia402.State.QUICK_STOP_ACTIVE for d in rig.emulator.drives)
    stop = 1.0
    assert all(d.motor_torque(stop) == stop for d in rig.emulator.drives)   # the stop ramp, not the target
    time.sleep(0.05)
    codes = emcy_codes(rig)
    assert {n for n, c in codes.items() if 0x8130 in c} == {d.node_id for d in CONFIG.drives}, codes
    rig.bridge.start_master_heartbeat()
    rig.step(drive=np.full(4, 3.0))
    assert rig.bridge.latched and "EMCY 0x8130 (it lost the bridge's heartbeat and stopped by itself)" in \
        rig.bridge.latched, rig.bridge.latched
    assert rig.bridge.reset()[0]
    for _ in range(8):
        rig.step(drive=np.full(4, 1.0))
    assert rig.bridge.latched is None
    assert all(d.state == cia402.State.OPERATION_ENABLED for d in rig.emulator.drives)
    t0 = time.monotonic()                             # the consumers look every 10 ms
    while any(d.master_lost for d in rig.emulator.drives) and time.monotonic() - t0 < 1.0:
        time.sleep(0.005)
    assert not any(d.master_lost for d in rig.emulator.drives)


def _od_value(drive, index: int) -> int:
    return int(drive.node.sdo[index].raw)


def test_bring_up_sets_what_a_drive_does_when_it_loses_the_bridge():
    """Drives whose factory values are "no action" on a lost connection (0x6007 = 0) and "quick
    stop, then switch on disabled" (0x605A = 2) come up with 3 (quick stop) and 6 (stay in QUICK
    STOP ACTIVE): the stop a dead bridge relies on is the bridge's setting, not the drive's. Their
    max torque (0x6072) is the vehicle parameters' motor limit, whatever it was."""
    rig = Rig(EmulatorSettings())
    try:
        for d in rig.emulator.drives:
            d.node.sdo[cia402.OBJ_ABORT_CONNECTION_OPTION].raw = cia402.ABORT_NO_ACTION
            d.node.sdo[cia402.OBJ_QUICK_STOP_OPTION].raw = 2
            d.node.sdo[cia402.OBJ_MAX_TORQUE].raw = 3000                  # 300 % of the rated torque
        rig.bridge.bring_up()
        assert {_od_value(d, cia402.OBJ_ABORT_CONNECTION_OPTION) for d in rig.emulator.drives} == {cia402.ABORT_QUICK_STOP}
        assert {_od_value(d, cia402.OBJ_QUICK_STOP_OPTION) for d in rig.emulator.drives} == {cia402.QUICK_STOP_STAY}
        # the motor limits of the vehicle parameters: 45 N m of 30 N m rated, 5 N m of 3 N m (rounded up)
        assert {d.cfg.name: _od_value(d, cia402.OBJ_MAX_TORQUE) for d in rig.emulator.drives} == {
            d.cfg.name: 1500 if d.cfg.kind == "drive" else 1667 for d in rig.emulator.drives}
        assert VEHICLE.drive.motor_torque_limit == 45.0 and VEHICLE.steer.motor_torque_limit == 5.0
    finally:
        rig.close()


def test_an_emulated_drive_caps_its_torque_at_its_max_torque(rig):
    """The emulator models 0x6072: a drive limited to 500 per mille applies 15 N m of a 1500 per
    mille target (30 N m rated), the others their 45 N m."""
    d = rig.emulator.drive("drive_2L")
    d.node.sdo[cia402.OBJ_MAX_TORQUE].raw = 500
    for drive in rig.emulator.drives:
        drive.target_permille = 1500 * drive.scaling.direction
    torques = {x.cfg.name: abs(x.motor_torque(0.0)) for x in rig.emulator.drives if x.cfg.kind == "drive"}
    assert torques == {"drive_1L": 45.0, "drive_1R": 45.0, "drive_2L": 15.0, "drive_2R": 45.0}


def hold_read_only(drive, obj: int, value: int) -> None:
    """The emulated ``drive`` holds ``value`` in object ``obj`` and refuses any SDO write to it, as
    a drive that keeps the object read-only does."""
    drive.node.sdo[obj].raw = value

    def read_only(index, subindex, od, data):          # canopen passes these by name
        if index == obj:
            raise canopen.SdoAbortedError(0x06010002)        # attempt to write a read only object
    drive.node.add_write_callback(read_only)


@pytest.mark.parametrize("holds,accepted", [(cia402.ABORT_QUICK_STOP, True), (cia402.ABORT_NO_ACTION, False)])
def test_a_drive_that_keeps_its_abort_option_read_only_is_taken_only_when_it_holds_quick_stop(holds, accepted):
    rig = Rig(EmulatorSettings())
    try:
        hold_read_only(rig.emulator.drive("steer_2L"), cia402.OBJ_ABORT_CONNECTION_OPTION, holds)
        if accepted:
            rig.bridge.bring_up()
            return
        with pytest.raises(BringUpError) as refused:
            rig.bridge.bring_up()
        assert str(refused.value).startswith("steer_2L (node 7 on bus steer) refused abort connection option code "
                                             "0x6007 = 3 (Code 0x06010002, Attempt to write a read only object) "
                                             "and holds 0: a drive that loses the bridge must quick-stop by itself")
    finally:
        rig.close()


@pytest.mark.parametrize("holds,accepted", [(1667, True), (2000, True), (1666, False)])
def test_a_steer_drive_with_a_fixed_max_torque_is_taken_only_when_it_caps_no_lower(holds, accepted, caplog):
    """0x6072 read-only on steer_1R (3 N m rated, the vehicle's 5 N m = 1667 per mille): holding
    that or more, it is taken (above it, with a warning that only the bridge's own check caps the
    motor); holding less, it would cut torque the DIA counts on, and bring-up is refused."""
    rig = Rig(EmulatorSettings())
    try:
        hold_read_only(rig.emulator.drive("steer_1R"), cia402.OBJ_MAX_TORQUE, holds)
        if accepted:
            with caplog.at_level("WARNING", logger="agv_hw_bridge"):
                rig.bridge.bring_up()
            warned = [r.getMessage() for r in caplog.records if "0x6072" in r.getMessage()]
            assert warned == ([] if holds == 1667 else [
                "steer_1R (node 6 on bus steer): its own max torque 0x6072 is fixed at 2000 per mille (6 N m), above "
                "the vehicle parameters' 5 N m: only the bridge's command check caps its motor there"]), warned
            return
        with pytest.raises(BringUpError) as refused:
            rig.bridge.bring_up()
        assert str(refused.value) == (
            "steer_1R (node 6 on bus steer) refused max torque 0x6072 = 1667 (Code 0x06010002, Attempt to write a "
            "read only object) and holds 1666: its motor would be capped below the vehicle parameters' 5.0 N m, "
            "which the DIA counts on; set it with the drive's own tool"), refused.value
    finally:
        rig.close()


@pytest.mark.parametrize("option,state,torque", [
    (cia402.ABORT_NO_ACTION, cia402.State.OPERATION_ENABLED, "target"),
    (cia402.ABORT_FAULT, cia402.State.FAULT, "free"),
    (cia402.ABORT_DISABLE_VOLTAGE, cia402.State.SWITCH_ON_DISABLED, "free"),
    (cia402.ABORT_QUICK_STOP, cia402.State.QUICK_STOP_ACTIVE, "ramp")])
def test_an_emulated_drive_that_loses_the_bridge_does_what_its_abort_option_says(rig, option, state, torque):
    """The emulator models 0x6007, so the test above means something: with 0 (no action) a drive
    whose bridge died keeps its last torque target on the motor."""
    for _ in range(5):
        rig.step(drive=np.full(4, 3.0))
    d = rig.emulator.drive("drive_1R")
    d.node.sdo[cia402.OBJ_ABORT_CONNECTION_OPTION].raw = option
    target = d.motor_torque(stop_torque=0.5)
    assert target != 0.0
    d.abort_connection()
    assert d.state == state
    assert d.motor_torque(stop_torque=0.5) == {"target": target, "free": 0.0, "ramp": 0.5}[torque]


def test_a_vehicle_that_hears_no_sync_rolls_on_and_its_drives_brake_it_to_rest():
    """Realtime (free_run_after): the bridge dies at 3 m/s and the vehicle does not wait for it. It
    rolls on by the wall clock on the last torque targets (zero here) until the drives' consumers
    of the bridge's heartbeat stop them (100 ms after the last one, looked at every 10 ms), then
    their quick-stop ramp brakes it to rest. Time and distance are the first-principles ones: the
    hold, slowed by rolling resistance alone (f_r g), then a constant deceleration a + f_r g (a the
    drives' quick-stop setting) down to the speed where the stop torque tapers (STOP_TAPER_OMEGA
    times the wheel radius, v_t), then an exponential tail down to the at-rest speed; the tyres'
    compliance rocks the body back once after that (up to 0.1 s more). The drives' heartbeats go
    on meanwhile; nothing a SYNC would trigger is sent."""
    decel = 5.0
    r = Rig(EmulatorSettings(initial_velocity=(3.0, 0.0, 0.0), quick_stop_deceleration=decel, free_run_after=0.02),
            bridge_cfg=CONFIG)
    try:
        r.bridge.bring_up()
        for _ in range(20):
            r.step()
        e = r.emulator
        v0 = float(np.hypot(*e.plant.state.body_velocity[:2]))
        r.bridge.stop_master_heartbeat()              # the bridge dies: no SYNC, RPDO or heartbeat any more
        r.frames.clear()
        t0 = time.monotonic()
        while not (e.free_run and e.free_run["at_rest"]) and time.monotonic() - t0 < 3.0:
            time.sleep(0.01)
            r.watch()
        run = e.free_run
        assert run is not None and run["at_rest"], run
        assert all(d.state == cia402.State.QUICK_STOP_ACTIVE for d in e.drives)
        assert abs(run["speed"] - v0) < 0.05
        a_roll = VEHICLE.chassis.rolling_resistance * VEHICLE.chassis.gravity
        a_brake = decel + a_roll
        v_t = STOP_TAPER_OMEGA * VEHICLE.wheel.effective_radius
        tau = v_t / a_brake
        # The hold: 100 ms after the last heartbeat heard (up to 10 ms before the bridge died), seen
        # within the consumers' 10 ms look, the physics caught up in 10 ms steps; at rest seen
        # within 10 ms, after the rocking back.
        for hold, late, bound in ((0.09, 0.0, min), (0.13, 0.11, max)):
            v1 = v0 - a_roll * hold
            t_rest = hold + (v1 - v_t) / a_brake + tau * math.log(v_t / AT_REST_SPEED) + late
            d_rest = (v0 + v1) / 2.0 * hold + (v1 ** 2 - v_t ** 2) / (2.0 * a_brake) + tau * (v_t - AT_REST_SPEED)
            if bound is min:
                assert run["rest_after_s"] > 0.97 * t_rest and run["distance_m"] > 0.97 * d_rest, (run, t_rest, d_rest)
            else:
                assert run["rest_after_s"] < 1.03 * t_rest and run["distance_m"] < 1.03 * d_rest, (run, t_rest, d_rest)
        beats = {f - 0x700 for f in r.frames if 0x701 <= f <= 0x77F} - {CONFIG.master_heartbeat.node_id}
        assert beats == {d.node_id for d in CONFIG.drives}
        assert not any(0x181 <= f <= 0x2FF for f in r.frames)      # nothing a SYNC would trigger
    finally:
        r.close()


def test_in_lockstep_a_vehicle_without_sync_waits_where_it_is():
    """free_run_after 0 (lockstep): the vehicle steps on SYNC only, so a bridge that pauses (the
    control chain is slow) finds it where it left it, however long the pause."""
    r = Rig(EmulatorSettings(initial_velocity=(3.0, 0.0, 0.0)))
    try:
        r.bridge.bring_up()
        for _ in range(5):
            r.step()
        e = r.emulator
        pose, samples = e.plant.state.pose.copy(), e.samples
        time.sleep(0.2)
        assert e.samples == samples and np.array_equal(e.plant.state.pose, pose) and e.free_run is None
    finally:
        r.close()


def test_a_hung_cycle_stops_the_drives_in_realtime_but_a_lockstep_wait_does_not(strict_rig, caplog):
    """Lockstep waits for the chain (here 0.3 s between two samples): the bridge's heartbeat goes on
    and no drive stops. With the realtime stall limit set (the node sets it in realtime), a cycle that
    sends no SYNC for longer withholds the heartbeat, and the drives stop by themselves although the
    process is alive; the error names where the cycle's thread is (here: this test, waiting)."""
    caplog.set_level("ERROR", logger="agv_hw_bridge")
    rig = strict_rig
    rig.step(drive=np.full(4, 1.0))
    time.sleep(0.3)
    rig.step(drive=np.full(4, 1.0))
    assert not any(d.master_lost for d in rig.emulator.drives) and rig.bridge.latched is None
    assert rig.bridge.master_heartbeats_withheld == 0
    rig.bridge.master_stall_s = 0.02
    rig.step(drive=np.full(4, 1.0))
    t0 = time.monotonic()
    while not all(d.master_lost for d in rig.emulator.drives) and time.monotonic() - t0 < 1.0:
        time.sleep(0.002)
    assert all(d.master_lost for d in rig.emulator.drives)
    assert 0.1 < time.monotonic() - t0 < 0.35                    # 20 ms stall + 100 ms consumer time
    assert rig.bridge.master_heartbeats_withheld > 0
    said = [r.getMessage() for r in caplog.records if "the cycle sent no SYNC" in r.getMessage()]
    assert len(said) == 1, said
    where = said[0].split("the cycle is at: ")[1]
    assert where.startswith("test_bridge_on_the_bus.py:") and \
        "in test_a_hung_cycle_stops_the_drives_in_realtime_but_a_lockstep_wait_does_not" in where, where


def test_a_lost_heartbeat_latches_after_three_periods(rig):
    for _ in range(4):                                  # the statusword comes on every 4th SYNC
        rig.step()
    assert {(d.drive, d.level, d.message) for d in rig.bridge.drive_statuses(400)} == {
        (name, LEVEL_OK, "OPERATION ENABLED") for name in (d.name for d in CONFIG.drives)}
    rig.emulator.inject("heartbeat_loss", "steer_1R")
    heard = next(lk for lk in rig.bridge.links if lk.cfg.name == "steer_1R").last_heartbeat_sample
    since_heard = rig.bridge.k - heard + rig.step_until_latched(40, drive=np.full(4, 1.0))
    period = rig.bridge.heartbeat_samples
    assert rig.bridge.latched and "steer_1R: heartbeat lost" in rig.bridge.latched
    assert since_heard == 3 * period + 1                # the first sample more than 3 periods on
    for _ in range(4):                                  # the drives' statuswords show the quick stop
        rig.step(drive=np.full(4, 1.0))
    statuses = {d.drive: d for d in rig.bridge.drive_statuses(400)}      # each drive's own status
    lost = statuses.pop("steer_1R")
    assert lost.level == LEVEL_ERROR and lost.message.startswith("QUICK STOP ACTIVE: heartbeat lost (none for ")
    assert lost.hardware_id == "steer bus, node 6" and lost.values["heartbeat_age_s"] > 3 * period * 0.0025
    assert all(d.level == LEVEL_OK and d.message == "QUICK STOP ACTIVE" for d in statuses.values())
    rig.drain_rpdos()
    rig.step(drive=np.full(4, 1.0))
    assert all(cw == cia402.QUICK_STOP and tq == 0 for *_, cw, tq in rig.drain_rpdos())
    ok, message = rig.bridge.reset()
    assert not ok and "steer_1R" in message             # the heartbeat is still missing


def test_a_missing_answer_stands_in_for_two_samples_then_the_joint_state_is_withheld(rig):
    """A drive whose TPDOs stop (a loose connector on its stub): its previous reading stands in for
    2 samples, named in ``papered``, then the joint state is withheld, saying which drive and for
    how long, until it answers again; every missing answer is counted. No latch: its heartbeat
    still comes (a lost heartbeat latches, the test above)."""
    for _ in range(3):
        joints, _, _ = rig.step(drive=np.full(4, 1.0))
    before = joints.omega[WHEEL_ORDER.index("2L")]
    d = rig.emulator.drive("drive_2L")
    transmit = d.transmit
    d.transmit = lambda send, stepped_for: None                      # its TPDOs no longer come
    seen = []
    for _ in range(4):
        joints, _, _ = rig.step(drive=np.full(4, 1.0))
        seen.append((None if joints is None else joints.papered, rig.bridge.withheld_because))
    assert seen[:2] == [(("drive_2L",), ()), (("drive_2L",), ())], seen
    assert seen[2:] == [(None, ("drive_2L: 3 samples in a row without its answer",)),
                        (None, ("drive_2L: 4 samples in a row without its answer",))], seen
    d.transmit = transmit
    joints, _, _ = rig.step(drive=np.full(4, 1.0))
    assert joints is not None and not joints.papered and rig.bridge.withheld_because == ()
    assert joints.omega[WHEEL_ORDER.index("2L")] != before             # a fresh reading, not the old one
    assert rig.bridge.counts["missing_answers"] == 4 and rig.bridge.counts["withheld"] == 2
    assert rig.bridge.latched is None


def test_bus_off_latches_and_frame_loss_is_counted_without_a_stop(rig):
    rig.emulator.inject("frame_loss", "0.01")
    for _ in range(400):
        joints, _, _ = rig.step(drive=np.full(4, 1.0))
    assert rig.bridge.latched is None
    assert rig.emulator.frames_lost > 0 and rig.bridge.counts["missing_answers"] > 0
    statuses = rig.bridge.drive_statuses(400)       # a lost answer within the last second: WARN
    assert sum(d.values["missing_answers"] for d in statuses) == rig.bridge.counts["missing_answers"]
    assert {d.level for d in statuses if d.values["missing_answers"]} == {LEVEL_WARN}
    assert all(d.message.startswith("OPERATION ENABLED: answers missing (") for d in statuses if d.level)
    rig.emulator.clear("frame_loss")
    rig.emulator.inject("bus_off", "0.1")
    rig.step()
    rig.step()
    assert rig.bridge.latched and "bus traction: bus-off" in rig.bridge.latched


@pytest.mark.parametrize("fault,arg,said", [
    ("drive_fault", "drive_9X", "drive_fault takes a drive, not 'drive_9X'"),
    ("frame_loss", "1.5", "frame loss probability 1.5 must be within [0, 1]"),
    ("bus_off", "-1", "bus-off duration -1 s must be within (0, 60] s"),
    ("bus_off", "0.1:chassis", "no bus 'chassis' (buses: traction, steer)"),
    ("bit_errors", "nan", "bit error probability nan is not finite"),
    ("sensor_freeze", "lidar", "sensor_freeze takes imu or magnet_grid, not 'lidar'"),
])
def test_a_fault_the_vehicle_cannot_take_is_refused_with_nothing_done(rig, fault, arg, said):
    """A fault injected directly with a bad argument: ValueError saying what is wrong, and the bus
    carries on as before (no error frame, no drive stopped, the same answers)."""
    for _ in range(5):
        rig.step(drive=np.full(4, 1.0))
    rig.drain_rpdos()
    with pytest.raises(ValueError) as refused:
        rig.emulator.inject(fault, arg)
    assert str(refused.value).startswith(said), refused.value
    e = rig.emulator
    assert e.frame_loss == 0.0 and not e.bus_off_until and not e.bit_errors and not e.frozen
    for _ in range(5):
        rig.step(drive=np.full(4, 1.0))
    assert rig.bridge.latched is None and rig.bridge.counts["missing_answers"] == 0
    rpdos = rig.drain_rpdos()
    assert len(rpdos) == 40 and all(cw != cia402.QUICK_STOP for *_, cw, _ in rpdos), rpdos
    assert sum(tq != 0 for *_, tq in rpdos) == 20, rpdos             # the four drives' torques, as asked


def test_error_frames_of_a_recovered_bus_are_counted_and_a_failed_bus_latches(rig):
    """Bit errors the controllers recovered from (the emulator's ``bit_errors``): the drives keep
    their torques, every error frame is counted, no stop. Then the bus's controller goes error
    passive: a latched stop naming it, a quick stop in every RPDO of the next sample, and a reset
    refused while the bus's last error is recent."""
    rig.emulator.inject("bit_errors", "0.5:traction")
    for _ in range(200):
        rig.step(drive=np.full(4, 1.0))
    rig.settle()
    rig.step(drive=np.full(4, 1.0))
    b = rig.bridge
    sent = rig.emulator.bit_errors_sent
    assert b.latched is None and 70 <= sent <= 130                  # 201 samples at 0.5
    assert b.counts["bus_disturbances"] == sent and b.counts["bus_errors"] == 0
    assert b.bus_disturbed["traction"][1] == "protocol violation (single bit error; location 0x0A); bus error"
    rpdos = rig.drain_rpdos()
    assert rpdos and all(cw == cia402.ENABLE_OPERATION for *_, cw, _ in rpdos)
    assert {tq for bus, _, _, tq in rpdos if bus == "traction"} != {0}
    rig.emulator.clear("bit_errors")
    rig.monitor["traction"].send(can.Message(arbitration_id=0x004, is_error_frame=True, is_extended_id=False,
                                             data=bytes([0, 0x20, 0, 0, 0, 0, 128, 0])))
    took = rig.step_until_latched(3, drive=np.full(4, 1.0))
    assert b.latched == "bus traction: controller error passive (transmit errors over 127)" and took <= 2
    rig.drain_rpdos()
    rig.step(drive=np.full(4, 1.0))
    rpdos = rig.drain_rpdos()
    assert len(rpdos) == 8 and all(cw == cia402.QUICK_STOP and tq == 0 for *_, cw, tq in rpdos)
    ok, message = b.reset()
    assert not ok and "bus errors on ['traction']" in message


def test_bad_and_missing_commands_stop_the_drives_without_latching(rig):
    rig.step()
    b = rig.bridge
    for bad, why in (((np.full(4, np.nan), np.zeros(4), MODE_RUN), "not finite"),
                     ((np.full(4, 1e3), np.zeros(4), MODE_RUN), "beyond the motor limit"),
                     ((np.zeros(3), np.zeros(4), MODE_RUN), "3 values"),
                     ((np.zeros(4), np.zeros(4), 7), "unknown mode")):
        b.begin_sample()
        b.wait_for_answers(0.2)
        b.collect()
        rig.drain_rpdos()
        assert why in b.command(b.stamp_ns, *bad)
        assert all(cw == cia402.QUICK_STOP and tq == 0 for *_, cw, tq in rig.drain_rpdos())
    assert b.latched is None
    _, _, refused = rig.step(drive=np.full(4, 1.0))
    assert refused is None and b.stop_reason is None
    assert all(cw == cia402.ENABLE_OPERATION for *_, cw, _ in rig.drain_rpdos())
    rig.step(mode=MODE_HOLD)
    assert all(cw == cia402.QUICK_STOP for *_, cw, _ in rig.drain_rpdos())
    for _ in range(5):                                  # realtime: no command for more than 4 samples
        b.begin_sample()
        b.wait_for_answers(0.2)
        b.collect()
    assert "stale command" in b.check_stale()
    assert all(cw == cia402.QUICK_STOP and tq == 0 for *_, cw, tq in rig.drain_rpdos())


def test_a_late_command_is_written_and_counted_and_a_sample_without_one_is_missing(rig):
    """Realtime: a command that comes after the next SYNC still holds (written, counted late); a
    sample that never gets one is counted missing. The per-sample timeline says the same: sample 0
    answered in time, 1 answered late, 2 never (both ran on a held command)."""
    from agv_common.latency import SampleTimeline
    b = rig.bridge
    b.timeline = SampleTimeline(b.dt_ns * 1e-9, label="SYNC to command written")
    rig.step()                                          # sample 0, answered on time
    for _ in range(2):                                  # samples 1 and 2: the SYNC does not wait
        b.begin_sample()
        b.wait_for_answers(0.2)
        b.collect()
    rig.drain_rpdos()
    late = b.stamp_ns - b.dt_ns                         # sample 1's command, during sample 2
    assert b.command(late, np.full(4, 1.5), np.zeros(4), MODE_RUN, window_ns=4 * b.dt_ns) is None
    assert b.counts["late"] == 1 and b.counts["commands"] == 2
    assert {tq for bus, node, cw, tq in rig.drain_rpdos() if bus == "traction"} == {50, -50}   # 1.5 of 30 N m
    b.begin_sample()                                    # sample 3: sample 2 passed without a command
    assert b.samples_without_command() == 1
    b.wait_for_answers(0.2)
    b.collect()
    assert b.command(b.stamp_ns, np.zeros(4), np.zeros(4), MODE_RUN) is None
    assert b.samples_without_command() == 1             # sample 3 answered: still sample 2 alone (the
    #                                                     count at a run's end, its last sample answered)
    tl = b.timeline
    assert tl.count == 4 and np.isfinite(tl.sent_s[:4]).all()
    assert tl.late[:3].tolist() == [False, True, True]
    assert np.isfinite(tl.answered_s[:2]).all() and np.isnan(tl.answered_s[2])
    assert tl.answered_s[1] > tl.sent_s[2]             # sample 1's command came during sample 2


def test_a_bus_that_cannot_be_read_latches_a_stop(monkeypatch):
    """The buses read in the cycle's thread (udp_multicast): a receive failure is a bus error, not a
    crash of the bridge's node."""
    rig = Rig(EmulatorSettings(initial_velocity=(3.0, 0.0, 0.0)), interface="udp_multicast")
    try:
        rig.bridge.bring_up()
        assert rig.bridge.reader is not None
        rig.step()
        bus = rig.bridge.networks["steer"].bus
        real_recv = bus.recv

        def failing(timeout=None):
            monkeypatch.setattr(bus, "recv", real_recv)     # once: the bus comes back
            raise can.CanOperationError("Failed to wait for IP/UDP socket")

        monkeypatch.setattr(bus, "recv", failing)
        rig.drain_rpdos()
        rig.step(drive=np.full(4, 1.0))
        assert rig.bridge.latched == "bus steer: receive failed: Failed to wait for IP/UDP socket"
        assert all(cw == cia402.QUICK_STOP and tq == 0 for *_, cw, tq in rig.drain_rpdos()[-8:])
    finally:
        rig.close()


def test_a_magnet_fix_with_a_frame_lost_or_too_late_is_counted_not_published(rig):
    b, db = rig.bridge, rig.bridge.db
    position = db.get_message_by_name("MagnetGridPosition")
    heading = db.get_message_by_name("MagnetGridHeading")
    pos = position.encode(dict(PositionX=1.0, PositionY=2.0))
    head = heading.encode(dict(Heading=0.5, FixCounter=0), strict=False)
    rig.step()
    before = b.counts["missing_magnet"]
    b.on_sensor(position.frame_id, pos)                 # its heading is lost
    b.begin_sample()
    assert b.counts["missing_magnet"] == before + 1
    b.on_sensor(heading.frame_id, head)                 # its position was lost
    assert b.counts["missing_magnet"] == before + 2
    b.on_sensor(position.frame_id, pos)
    b.on_sensor(heading.frame_id, head)
    _, sensors = b.collect()
    assert sensors.magnet == pytest.approx((1.0, 2.0, 0.5), abs=1e-6)
    _, sensors = b.collect()
    assert sensors.magnet is None                       # published once
    b.on_sensor(position.frame_id, pos)                 # a fix after its sample was collected
    b.on_sensor(heading.frame_id, head)
    b.begin_sample()
    assert b.counts["missing_magnet"] == before + 3
    assert b.collect()[1].magnet is None


def test_an_emulated_drive_sends_an_object_it_does_not_model_as_zero(rig):
    """A mapping the bridge may write that the emulator has no model for (here the error code
    0x603F in TPDO2's second entry) goes out as 0, with a warning naming it; the drive keeps answering."""
    d = rig.emulator.drive("drive_1L")
    mapping = d.node.sdo[0x1A01]                        # its own dictionary, as the bridge's SDO writes it
    mapping[0].raw = 0
    mapping[2].raw = (0x603F << 16) | 16                # index, subindex 0, 16 bits
    mapping[0].raw = 2
    d.load_pdo_mapping()
    assert d.unmodelled == (0x603F,)
    sent = []
    d.transmit(lambda cob, data: sent.append((cob, data)), 1)        # counter 1: TPDO2 is due
    assert sent[-1] == (d.node.tpdo[2].cob_id, cia402.statusword_of(d.state).to_bytes(2, "little") + bytes(2))


def test_a_sync_that_skips_slots_moves_the_vehicle_on_by_them(rig):
    """Realtime: a tick late by more than a sample skips the slots in between. The SYNC counter
    says how far; the vehicle moved on meanwhile (holding its torques), so the stamp stays the wall
    clock's and the emulator steps as often. The heartbeats keep their period in time."""
    b, e = rig.bridge, rig.emulator
    dt = VEHICLE.control.sample_time
    for _ in range(10):
        rig.step(drive=np.full(4, 2.0))
    b.begin_sample(3)
    b.wait_for_answers(0.2, burst_s=0.025)
    joints, _ = b.collect()
    assert b.k == 12 and b.counts["overruns"] == 2 and joints.stamp_ns == 12 * b.dt_ns
    assert e.plant.time == pytest.approx(12 * dt) and e.samples == 13
    counts_per_rad = 65536 * VEHICLE.drive.gear_ratio / (2 * math.pi)
    assert np.allclose(joints.wheel_angle, e.plant.state.wheel_angle, atol=1.0 / counts_per_rad)
    for _ in range(80):                                 # 240 slots in steps of 3: the SYNC counter wraps
        b.command(b.stamp_ns, np.full(4, 2.0), np.zeros(4), MODE_RUN)
        b.begin_sample(3)
        b.wait_for_answers(0.2, burst_s=0.025)
        b.collect()
    assert b.latched is None and b.counts["overruns"] == 162   # heartbeats on time throughout
    assert e.samples == b.k + 1 and e.plant.time == pytest.approx(b.k * dt)
    b.command(b.stamp_ns, np.full(4, 2.0), np.zeros(4), MODE_RUN)
    assert b.check_stale(b.k + 5) is None               # 4 slots without a command: still held
    assert b.check_stale(b.k + 6) == "stale command: none for 5 samples"
    with pytest.raises(ValueError, match="at least one slot"):
        b.begin_sample(0)


def test_pre_mapped_drives_come_up_on_their_own_mapping_and_one_that_lacks_an_object_is_named():
    """pre_mapped: the bridge writes no mapping and takes the drives' own (the EDS defaults, the same
    as the one it would write); a drive whose TPDOs do not carry the statusword is refused by name."""
    pre_mapped = dataclasses.replace(PATIENT, pre_mapped=True)
    r = Rig(EmulatorSettings(initial_velocity=(3.0, 0.0, 0.0)), bridge_cfg=pre_mapped)
    try:
        r.bridge.bring_up()
        for _ in range(5):
            joints, sensors, refused = r.step(drive=np.full(4, 1.0))
        assert joints is not None and refused is None and not joints.papered
    finally:
        r.close()
    r = Rig(bridge_cfg=pre_mapped)
    try:
        link = next(lk for lk in r.bridge.links if lk.cfg.name == "steer_2R")
        link.node.object_dictionary[0x1A01][1].default = (cia402.OBJ_TORQUE_ACTUAL << 16) | 16
        with pytest.raises(BringUpError, match=r"steer_2R \(node 8 on bus steer\): the PDOs must carry position, "
                                               r"velocity and statusword"):
            r.bridge.bring_up()
    finally:
        r.close()


def test_the_ground_truth_goes_out_after_the_samples_answers_are_on_the_bus():
    """The emulator's ground truth (two ROS messages in the node) is not on the bridge's critical
    path: the hook after the answers sees every TPDO of the sample on the bus; the fault hook
    before them comes first, so an injected fault is in the same sample's frames."""
    r = Rig(EmulatorSettings(initial_velocity=(3.0, 0.0, 0.0)))
    try:
        r.bridge.bring_up()
        r.drain_rpdos()
        order, tpdos_at_answered = [], []

        def on_answered(emulator):
            order.append("answered")
            frames = [m.arbitration_id for bus in r.monitor.values() for m in iter(lambda bus=bus: bus.recv(0.0), None)]
            every = CONFIG.pdo.tpdo2_every_samples
            due = sum(1 + tpdo_due(emulator.stepped_for, every, CONFIG.tpdo2_start_value(d)) for d in CONFIG.drives)
            tpdos_at_answered.append(sum(0x181 <= f <= 0x1FF or 0x281 <= f <= 0x2FF for f in frames) - due)

        r.emulator.on_sample = lambda emulator: order.append("sample")
        r.emulator.on_answered = on_answered
        for _ in range(5):
            r.step(drive=np.full(4, 1.0))
        assert order == ["sample", "answered"] * 5
        assert tpdos_at_answered == [0] * 5                # every TPDO due in the sample was on the bus
    finally:
        r.close()


def _scripted_run(speculative: bool) -> tuple:
    """A lockstep script over the paths a step's inputs take: torques, MODE_HOLD (quick stop), a
    drive fault and its reset, a bus-off, a second RPDO written after the sample's command. Returns
    (joint states, plant states, the emulator)."""
    settings = EmulatorSettings(initial_velocity=(3.0, 0.0, 0.0), speculative_step=speculative)
    r = Rig(settings, sensors=SensorSettings(noise=True))
    joints, states = [], []
    try:
        r.bridge.bring_up()
        for k in range(160):
            drive = np.full(4, 2.0 + np.sin(0.1 * k))
            steer = np.full(4, 0.2 * np.cos(0.07 * k))
            mode = MODE_HOLD if 40 <= k < 50 else MODE_RUN
            # Inputs that change between the sample's RPDOs and the SYNC, with no RPDO of their own
            # (once the emulator has taken the RPDOs: its receive threads are its own).
            if k in (71, 91, 121):
                e, deadline = r.emulator, time.monotonic() + 2.0
                while time.monotonic() < deadline and not (
                        e.speculation is not None if speculative else all(d.rpdo_fresh for d in e.drives if d.takes_rpdos)):
                    time.sleep(0.001)
                assert speculative is (e.speculation is not None), k
            if k == 71:
                r.emulator.inject("drive_fault", "drive_2L")
            if k == 91:
                r.emulator.clear("drive_fault", "drive_2L")
                r.bridge.reset()
            if k == 121:
                r.emulator.inject("bus_off", "0.01:steer")
            j, _, _ = r.step(drive, steer, mode)
            if k % 3 == 2 and r.bridge.latched is None:          # a second write in the same sample
                b = r.bridge
                for link in b.links:
                    b.write(link, cia402.ENABLE_OPERATION, link.cfg.scaling.torque_permille(1.5 if link.cfg.kind == "drive" else 0.0))
            joints.append(None if j is None else np.concatenate([j.wheel_angle, j.omega, j.delta, j.delta_rate]))
            states.append(r.emulator.plant.state.vector.copy())
        return joints, states, r.emulator
    finally:
        r.close()


def test_a_step_taken_ahead_gives_the_same_vehicle_as_a_step_on_the_sync():
    """The emulator steps once every drive has the sample's RPDO, before the SYNC; a drive input
    that changes after that (a second RPDO, a fault, a reset) takes the step back. Either way the
    vehicle is the one stepped on the SYNC, bit for bit, with noise on."""
    ahead_joints, ahead_states, ahead = _scripted_run(True)
    sync_joints, sync_states, on_sync = _scripted_run(False)
    assert ahead.steps_ahead_kept > 50 and ahead.steps_ahead_dropped > 20     # both paths were taken
    assert on_sync.steps_ahead_kept == on_sync.steps_ahead_dropped == 0
    for a, b in zip(ahead_joints, sync_joints):
        assert (a is None and b is None) or np.array_equal(a, b)
    for a, b in zip(ahead_states, sync_states):
        assert np.array_equal(a, b)


def test_the_statusword_comes_on_every_fourth_sync_and_its_absence_between_is_no_loss(rig):
    """TPDO2 (statusword + torque actual) has transmission type 4, and the drives of a bus take
    turns: SYNC start values 1, 2, 3, 4 in their order on the bus, so each drive sends it on every
    4th SYNC counter from its own, the bridge expects it only then, and every SYNC carries one
    statusword per bus. The drives' heartbeats take turns too (one per bus and sample). TPDO1
    comes on every SYNC. A TPDO2 lost on its SYNC is a missing answer like any other."""
    assert CONFIG.pdo.tpdo2_every_samples == 4
    for bus in CONFIG.buses:
        assert [lk.tpdo_every for lk in rig.bridge.links if lk.cfg.bus == bus] == \
            [{1: (1, 1), 2: (4, start)} for start in (1, 2, 3, 4)]
    for frames in rig.bus_frames.values():
        frames.clear()
    k0 = rig.bridge.k + 1
    for _ in range(24):
        rig.step(drive=np.full(4, 1.0))
        rig.settle()                       # each sample's heartbeats out before the next SYNC
    time.sleep(0.05)                       # and on the monitor's socket
    rig.watch()
    # A sample's frames: those after its SYNC on each bus, up to that bus's next SYNC (a heartbeat
    # the monitor read only after the bridge had its answers still counts for its own sample).
    samples = [[] for _ in range(24)]
    for frames in rig.bus_frames.values():
        k = -1
        for f in frames:
            if f == CONFIG.sync_cob_id:
                k += 1
            elif 0 <= k < 24:
                samples[k].append(f)
    seen = []
    for i, frames in enumerate(samples):
        counter = (k0 + i) % 240 + 1
        seen.append((counter, [f for f in frames if 0x181 <= f <= 0x1FF], [f - 0x280 for f in frames if 0x281 <= f <= 0x2FF],
                     [f - 0x700 for f in frames if 0x701 <= f <= 0x77F and f != 0x700 + CONFIG.master_heartbeat.node_id]))
    assert len(seen[0][3]) == len(CONFIG.drives)          # the first sample: every drive's heartbeat
    for i, (counter, tpdo1, tpdo2, beats) in enumerate(seen):
        assert len(tpdo1) == len(CONFIG.drives)
        assert sorted(tpdo2) == sorted(d.node_id for d in CONFIG.drives
                                       if (counter - CONFIG.tpdo2_start_value(d)) % 4 == 0), (counter, tpdo2)
        assert len(tpdo2) == len(CONFIG.buses)
        assert i == 0 or len(beats) == len(CONFIG.buses), (counter, beats)   # then one drive's per bus
    assert sorted(n for _, _, _, beats in seen[1:5] for n in beats) == sorted(d.node_id for d in CONFIG.drives)
    assert rig.bridge.counts["missing_answers"] == 0
    # A drive in FAULT without an EMCY (one that does not send it) is seen by its next statusword,
    # within 4 samples, and latches the stop.
    start = CONFIG.tpdo2_start_value(CONFIG.drive("steer_1R"))
    while (rig.bridge.k + 1 - start) % 4 != 0:           # the next SYNC (counter k + 2) carries no TPDO2 of it
        rig.step(drive=np.full(4, 1.0))
    rig.emulator.drive("steer_1R").state = cia402.State.FAULT
    k0 = rig.bridge.k
    while rig.bridge.latched is None and rig.bridge.k < k0 + 8:
        rig.step(drive=np.full(4, 1.0))
    assert rig.bridge.latched == "steer_1R: drive in FAULT" and 1 < rig.bridge.k - k0 <= 4


def test_a_drive_whose_statusword_comes_on_unknown_syncs_is_refused_by_name():
    """Pre-mapped drives keep their own transmission types; one whose TPDO2 comes on every n-th
    SYNC without a SYNC start value would be missing on SYNCs the bridge cannot tell: refused."""
    pre_mapped = dataclasses.replace(PATIENT, pre_mapped=True)
    r = Rig(bridge_cfg=pre_mapped)
    try:
        drive = r.emulator.drive("drive_1R")
        drive.node.sdo[0x1801][2].raw = 4                # its own configuration: type 4, start value 0
        with pytest.raises(BringUpError, match=r"drive_1R \(node 2 on bus traction\): TPDO2 comes on every n-th "
                                               r"SYNC \(n = 4\) with SYNC start value 0"):
            r.bridge.bring_up()
    finally:
        r.close()
