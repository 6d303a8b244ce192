"""The emulator's fault schedule is read and checked whole before anything runs: every entry that
names a drive, a bus, a sensor or a value the vehicle does not have is refused, naming the entry.
Before, such an entry was found at its sample time in the emulator's bus thread, the sample went
unanswered and the run carried on without the fault (3 samples missing in its bag, no word of it)."""

import pytest

from agv_hw_bridge.can_config import DRIVE_NAMES
from agv_hw_bridge.fault_schedule import FAULTS, ScheduledFault, parse_faults

BUSES = ("traction", "steer")


def parse(*entries):
    """As the runner and the node call it: the names as generators, read once."""
    return parse_faults(entries, (name for name in DRIVE_NAMES), (bus for bus in BUSES))


def test_a_schedule_is_sorted_by_time_with_its_arguments_as_written():
    assert parse("", "frame_loss:0.01@0.0", "drive_fault:drive_2R@3.0", "bus_off:0.2:steer@1.5",
                 "sensor_freeze:imu@1.5") == [
        ScheduledFault(0.0, "frame_loss", "0.01"), ScheduledFault(1.5, "bus_off", "0.2:steer"),
        ScheduledFault(1.5, "sensor_freeze", "imu"), ScheduledFault(3.0, "drive_fault", "drive_2R")]
    every = parse("drive_fault:steer_1L@1", "drive_disabled:drive_1R@1", "drive_reboot:drive_1L@1",
                  "heartbeat_loss:steer_2R@1", "frame_loss:1@1", "bus_off:60@1", "bit_errors:0:traction@1",
                  "sensor_freeze:magnet_grid@1")
    assert {f.fault for f in every} == set(FAULTS)
    twice = parse("drive_fault:drive_2R@3", "drive_fault:drive_2R@3.5", "bus_off:0.1:steer@4", "bus_off:0.1:steer@5")
    assert [f.at for f in twice] == [3.0, 3.5, 4.0, 5.0]


@pytest.mark.parametrize("entry,said", [
    ("melt_down@1.0", "unknown fault 'melt_down' (faults: drive_fault, "),
    ("drive_fault:drive_2R", "no sample time: FAULT[:ARG]@T"),
    ("drive_fault:drive_2R@soon", "sample time 'soon' is not a number"),
    ("drive_fault:drive_2R@-1", "sample time -1 s must be within [0, 3600] s"),
    ("drive_fault:drive_2R@inf", "sample time inf is not finite"),
    ("drive_fault:drive_9X@3", "drive_fault takes a drive, not 'drive_9X' (drives: drive_1L, "),
    ("heartbeat_loss@3", "heartbeat_loss takes a drive, not ''"),
    ("frame_loss:1.5@1", "frame loss probability 1.5 must be within [0, 1]"),
    ("frame_loss:x@1", "frame loss probability 'x' is not a number"),
    ("bus_off:-1@2", "bus-off duration -1 s must be within (0, 60] s"),
    ("bus_off:0@2", "bus-off duration 0 s must be within (0, 60] s"),
    ("bus_off:0.2:chassis@2", "no bus 'chassis' (buses: traction, steer)"),
    ("bit_errors:nan@1", "bit error probability nan is not finite"),
    ("bit_errors:0.1:can9@1", "no bus 'can9' (buses: traction, steer)"),
    ("sensor_freeze:lidar@1", "sensor_freeze takes imu or magnet_grid, not 'lidar'"),
])
def test_an_entry_the_vehicle_cannot_take_is_refused_naming_it(entry, said):
    with pytest.raises(ValueError) as refused:
        parse("frame_loss:0.01@0", entry)
    assert str(refused.value).startswith(f"fault '{entry}': {said}"), refused.value
