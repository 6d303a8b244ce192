"""The CAN configuration, its scaling and the bus budget: first principles (frame lengths, loads),
round trips through the CiA 402 units, and a clear error for each inconsistency."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from agv_hw_bridge import cia402
from agv_hw_bridge.bus_budget import BusBudgetError, bus_cycles, bus_loads, check_budget, frame_bits
from agv_hw_bridge.can_config import DRIVE_NAMES, CanConfigError, load_can_config, write_changed_config
from agv_vehicle import load_vehicle_params

VEHICLE = load_vehicle_params(None)
DEFAULT = Path(__file__).resolve().parent.parent / "config" / "ats_agv_can.yaml"


def edited(tmp_path, edit):
    return write_changed_config(tmp_path / "can.yaml", edit, DEFAULT)


def test_frame_lengths_with_worst_case_stuffing():
    assert frame_bits(8) == 135 and frame_bits(0) == 55 and frame_bits(4) == 95
    with pytest.raises(ValueError):
        frame_bits(9)


def test_the_default_configuration_fits_its_two_buses():
    cfg = load_can_config(DEFAULT, VEHICLE)
    loads = {b.bus: b for b in check_budget(cfg, VEHICLE.control.sample_rate, 100.0)}
    # traction: SYNC (1 B), the bridge's heartbeat every 4 samples (1 B), per drive TPDO1 (8 B) +
    # TPDO2 (4 B) on every 4th SYNC + RPDO1 (4 B) + a heartbeat every 4 samples (1 B), and the IMU
    # (8 B), at 400 samples/s on 1 Mbit/s.
    assert cfg.pdo.tpdo2_every_samples == 4
    traction = 65 + 65 / 4 + 4 * (135 + 95 / 4 + 95 + 65 / 4) + 135
    assert loads["traction"].bits_per_sample == pytest.approx(traction)
    assert loads["traction"].load == pytest.approx(traction * 400 / 1e6)
    assert max(b.load for b in loads.values()) < 0.70


def test_the_worst_sample_on_the_wire_and_the_realtime_answer_wait():
    """After a SYNC (1 B) and a frame already on the wire (8 B), the sensors (0x110-0x121) and the
    TPDO1s (0x180 + node) win the arbitration over the TPDO2s, and those over the heartbeats. With
    the drives of a bus taking turns (start values 1-4) one TPDO2 per bus and SYNC is due: traction
    65 + 135 + 135 (IMU) + 4 x 135 + 95 bits, steer the magnet fix (135 + 105) in place of the IMU,
    at 1 Mbit/s. With one start value for all it was 3 x 95 bits more on every 4th SYNC: 1.26 and
    1.36 ms, past the 1.0 ms (0.4 of the period) the realtime bridge waited on a real bus."""
    cfg = load_can_config(DEFAULT, VEHICLE)
    cycles = {c.bus: c for c in bus_cycles(cfg)}
    assert cycles["traction"].answers_s == pytest.approx((65 + 135 + 135 + 4 * 135 + 95) * 1e-6)      # 0.97 ms
    assert cycles["steer"].answers_s == pytest.approx((65 + 135 + 135 + 105 + 4 * 135 + 95) * 1e-6)   # 1.075 ms
    assert cycles["steer"].rpdos_s == pytest.approx((4 * 95 + 65) * 1e-6)
    every = cfg.pdo.tpdo2_every_samples
    assert [sum((c - cfg.tpdo2_start_value(d)) % every == 0 for d in cfg.on_bus("steer")) for c in range(1, 5)] == [1] * 4
    # The realtime bridge waits for the answers at least as long as they can take on the wire.
    from agv_hw_bridge.node import REALTIME_ANSWER_SHARE
    assert max(c.answers_s for c in cycles.values()) > REALTIME_ANSWER_SHARE * VEHICLE.control.sample_time


def test_the_statusword_rate_must_divide_the_sync_counter(tmp_path):
    def every(n):
        return lambda raw: raw["pdo"].__setitem__("tpdo2_every_samples", n)
    assert load_can_config(edited(tmp_path, every(1)), VEHICLE).pdo.tpdo2_every_samples == 1
    with pytest.raises(CanConfigError, match="'tpdo2_every_samples' = 7 must divide the SYNC counter's 240"):
        load_can_config(edited(tmp_path, every(7)), VEHICLE)
    with pytest.raises(CanConfigError, match=r"'tpdo2_every_samples' = 0 must be within \[1, 240\]"):
        load_can_config(edited(tmp_path, every(0)), VEHICLE)
    # One frame per drive and sample less on each bus than with the statusword on every SYNC.
    loads4 = {b.bus: b for b in bus_loads(load_can_config(edited(tmp_path, every(4)), VEHICLE), 400.0, 100.0)}
    loads1 = {b.bus: b for b in bus_loads(load_can_config(edited(tmp_path, every(1)), VEHICLE), 400.0, 100.0)}
    assert loads1["traction"].frames_per_sample - loads4["traction"].frames_per_sample == pytest.approx(4 * 0.75)


def test_one_bus_for_all_eight_drives_is_refused(tmp_path):
    def one_bus(raw):
        for d in raw["drives"].values():
            d["bus"] = "traction"
        raw["drives"]["steer_1L"]["node_id"] = 11
        for i, name in enumerate(("steer_1R", "steer_2L", "steer_2R")):
            raw["drives"][name]["node_id"] = 12 + i
        raw["sensors"]["magnet_grid"] = "traction"
    cfg = load_can_config(edited(tmp_path, one_bus), VEHICLE)
    assert max(b.load for b in bus_loads(cfg, 400.0, 100.0)) > 0.9
    with pytest.raises(BusBudgetError, match="bus traction: .* above the 70 % budget; bus traction: answers within "
                                             "1.84 ms .* the cycle does not fit in the sample .*separate buses"):
        check_budget(cfg, 400.0, 100.0)


@pytest.mark.parametrize("edit, message", [
    (lambda r: r["drives"]["steer_1R"].update(node_id=5), "node id 5 on bus 'steer' is taken by steer_1L"),
    (lambda r: r["drives"]["drive_1L"].update(direction=2), "direction must be 1 or -1"),
    (lambda r: r["drives"]["drive_1L"].update(bus="can7"), "bus 'can7' is not one of"),
    (lambda r: r["drives"].pop("steer_2R"), "missing \\['steer_2R'\\]"),
    (lambda r: r["drive_classes"]["steer"].update(rated_torque=0.001), "beyond the target torque range"),
    (lambda r: r.update(heartbeat_period=0.0105), "whole milliseconds"),
    (lambda r: r.update(dbc="nowhere.dbc"), "'dbc': .*nowhere.dbc does not exist"),
    (lambda r: r["master_heartbeat"].update(node_id=3), "master_heartbeat.node_id 3 is a drive's node id"),
    (lambda r: r["master_heartbeat"].update(consumer_time=0.015), "at least two periods"),
    (lambda r: r["master_heartbeat"].update(period=0.0025), "whole milliseconds"),
    (lambda r: r.pop("master_heartbeat"), "'master_heartbeat' .* is missing"),
    (lambda r: r["drives"]["drive_2L"].update(zero_position_counts=10), "'zero_position_counts' is a steer's"),
    (lambda r: r["drives"]["steer_2L"].update(zero_position_counts=1.5), "'zero_position_counts' = 1.5 must be an int"),
    (lambda r: r["drives"]["steer_2L"].update(zero_position_counts=2**31), "must be within"),
])
def test_inconsistent_configurations_are_named(tmp_path, edit, message):
    with pytest.raises(CanConfigError, match=message):
        load_can_config(edited(tmp_path, edit), VEHICLE)


def test_scaling_round_trips_and_wraps_like_a_drive_counter():
    cfg = load_can_config(DEFAULT, VEHICLE)
    right = cfg.drive("drive_1R").scaling
    assert right.direction == -1 and right.gear_ratio == VEHICLE.drive.gear_ratio
    counts = right.position_counts(12.5)
    assert right.joint_angle(counts) == pytest.approx(12.5, abs=2 * math.pi / (65536 * 10))
    assert right.joint_rate(right.velocity_counts(-40.0)) == pytest.approx(-40.0, abs=1e-4)
    assert right.motor_torque(right.torque_permille(-7.5)) == pytest.approx(-7.5, abs=0.015)
    assert right.torque_permille(7.5) == -250           # mirrored motor, 1/1000 of 30 N m
    far = 2**31 * 2 * math.pi / (65536 * 10) + 1.0       # past the INT32 range of the counter
    assert -2**31 <= right.position_counts(far) < 2**31
    assert [d.name for d in cfg.drives] == list(DRIVE_NAMES)


def test_a_steers_zero_is_where_its_angle_is_counted_from(tmp_path):
    """zero_position_counts: the position actual at which the steer points straight ahead. The
    angle is counted from there in both directions of the mapping, across the counter's roll-over,
    and a steer is implausible beyond its travel with the stack's margin (350 + 5.7 deg)."""
    def zeros(raw):
        raw["drives"]["steer_1L"]["zero_position_counts"] = 1_000_000
        raw["drives"]["steer_2R"]["zero_position_counts"] = 2**31 - 100      # the roll-over next to it
    cfg = load_can_config(edited(tmp_path, zeros), VEHICLE)
    s1, s2, plain = (cfg.drive(n).scaling for n in ("steer_1L", "steer_2R", "steer_1R"))
    per_rad = 65536 * VEHICLE.steer.gear_ratio / (2 * math.pi)          # counts per joint radian
    assert s1.joint_angle(1_000_000) == 0.0 and s1.position_counts(0.0) == 1_000_000
    assert s1.joint_angle(1_000_000 + per_rad) == pytest.approx(1.0)
    assert s1.joint_angle(s1.position_counts(-0.7)) == pytest.approx(-0.7, abs=1e-6)
    assert s2.position_counts(0.01) < 0                                   # the counter wrapped ...
    assert s2.position_counts(0.01) == s2.position_counts(0.0) + round(0.01 * per_rad) - 2**32
    assert plain.zero_counts == 0 and plain.joint_angle(0) == 0.0
    assert math.degrees(s1.angle_limit) == pytest.approx(350.0 + math.degrees(0.1))
    assert cfg.drive("drive_1L").scaling.angle_limit == math.inf


def test_cia402_bring_up_sequence_and_fault_reset():
    S = cia402.State
    state = S.SWITCH_ON_DISABLED
    for word, want in cia402.BRING_UP:
        state = cia402.next_state(state, word)
        assert state == want and cia402.state_of(cia402.statusword_of(state)) == want
    assert cia402.next_state(state, cia402.QUICK_STOP) == S.QUICK_STOP_ACTIVE
    assert cia402.next_state(S.QUICK_STOP_ACTIVE, cia402.SHUTDOWN) == S.QUICK_STOP_ACTIVE
    assert cia402.next_state(S.QUICK_STOP_ACTIVE, cia402.ENABLE_OPERATION) == S.OPERATION_ENABLED
    assert cia402.next_state(S.QUICK_STOP_ACTIVE, cia402.FAULT_RESET_IN_QUICK_STOP) == S.QUICK_STOP_ACTIVE
    # FAULT leaves only on the rising edge of bit 7, whatever else is sent.
    assert cia402.next_state(S.FAULT, cia402.ENABLE_OPERATION) == S.FAULT
    assert cia402.next_state(S.FAULT, cia402.FAULT_RESET, previous_controlword=cia402.FAULT_RESET) == S.FAULT
    assert cia402.next_state(S.FAULT, cia402.FAULT_RESET_IN_QUICK_STOP, cia402.QUICK_STOP) == S.SWITCH_ON_DISABLED
    assert cia402.state_of(0x0008) == S.FAULT and cia402.state_of(0x0237) == S.OPERATION_ENABLED


def test_the_default_buses_do_not_fit_800_hz_and_say_what_would():
    """At 800 Hz the 1 Mbit/s buses carry twice the frames: 100.4 % and 92.0 %. They already separate
    the traction and steer drives, so the error suggests the bitrate or the rate, not that."""
    cfg = load_can_config(DEFAULT, VEHICLE)
    with pytest.raises(BusBudgetError) as err:
        check_budget(cfg, 800.0, 100.0)
    text = str(err.value)
    assert "bus traction" in text and "bus steer" in text
    assert "lower the control rate (800 Hz)" in text and "separate buses" not in text


def test_bus_channels_that_cannot_be_opened_are_named_before_anything_starts():
    from agv_hw_bridge.buses import channels_from, open_buses
    cfg = load_can_config(DEFAULT, VEHICLE)
    with pytest.raises(CanConfigError, match=r"'traction0' must be BUS=CHANNEL \(buses: traction, steer\)"):
        channels_from(["traction0"], cfg)
    assert channels_from(["", "steer=vcan1"], cfg) == {"steer": "vcan1"}
    # The configuration's own channels are a vehicle's (can0, can1): on udp_multicast they are refused
    # with the hint a user who meant the real vehicle needs.
    with pytest.raises(CanConfigError, match=r"bus traction: udp_multicast channel 'can0' must be GROUP:PORT\[@INTERFACE\] with a multicast group "
                                             r"\(a real vehicle's buses: --can-interface socketcan\)"):
        open_buses(cfg, "udp_multicast")
    with pytest.raises(CanConfigError, match="CAN interface 'kvaser' is not one of socketcan, udp_multicast, virtual"):
        open_buses(cfg, "kvaser")
