"""The vehicle emulator's fault schedule (no ROS): "FAULT[:ARG]@T" entries read and checked whole
before anything runs.

Why here and not when a fault comes due: an argument the emulator could not apply (a drive that
does not exist, a probability of 1.5, a bus-off of -1 s) was found only at its sample time, in the
emulator's bus thread, where the CAN library logged the error and the sample went unanswered. The
run went on without the fault and said nothing of it. Now the runner and the emulator's node
refuse such an entry at start-up, naming it and what it may be; ``VehicleEmulator.inject`` applies
the same checks to a fault injected directly (tests).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

FAULTS = ("drive_fault", "drive_disabled", "drive_reboot", "heartbeat_loss", "frame_loss", "bus_off", "bit_errors",
          "sensor_freeze")
DRIVE_FAULTS = ("drive_fault", "drive_disabled", "drive_reboot", "heartbeat_loss")   # ARG: a drive's name
SENSORS = ("imu", "magnet_grid")
MAX_BUS_OFF_S = 60.0             # a longer bus-off is a bus that is gone: the bridge latched long before
MAX_FAULT_TIME_S = 3600.0        # a sample time past any run's end is a typing error


@dataclass(frozen=True)
class ScheduledFault:
    at: float        # [s] the vehicle's sample time at which it is injected
    fault: str       # one of FAULTS
    arg: str         # its argument as written (a drive, a probability, SECONDS[:BUS], P[:BUS], a sensor)


def _number(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"{what} '{text}' is not a number") from None
    if not math.isfinite(value):
        raise ValueError(f"{what} {text} is not finite")
    return value


def probability(text: str, what: str) -> float:
    p = _number(text, what)
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"{what} {p:g} must be within [0, 1]")
    return p


def bus_off_seconds(text: str) -> float:
    seconds = _number(text, "bus-off duration")
    if not 0.0 < seconds <= MAX_BUS_OFF_S:
        raise ValueError(f"bus-off duration {seconds:g} s must be within (0, {MAX_BUS_OFF_S:g}] s")
    return seconds


def check_fault(fault: str, arg: str, drives, buses) -> None:
    """ValueError saying what is wrong with ``fault`` and its argument on a vehicle of ``drives``
    and ``buses`` (names)."""
    drives, buses = tuple(drives), tuple(buses)

    def known_bus(bus: str) -> None:
        if bus and bus not in buses:
            raise ValueError(f"no bus '{bus}' (buses: {', '.join(buses)})")

    if fault in DRIVE_FAULTS:
        if arg not in drives:
            raise ValueError(f"{fault} takes a drive, not '{arg}' (drives: {', '.join(drives)})")
    elif fault == "frame_loss":
        probability(arg, "frame loss probability")
    elif fault == "bus_off":
        seconds, _, bus = arg.partition(":")
        bus_off_seconds(seconds)
        known_bus(bus)
    elif fault == "bit_errors":
        value, _, bus = arg.partition(":")
        probability(value, "bit error probability")
        known_bus(bus)
    elif fault == "sensor_freeze":
        if arg not in SENSORS:
            raise ValueError(f"sensor_freeze takes {' or '.join(SENSORS)}, not '{arg}'")
    else:
        raise ValueError(f"unknown fault '{fault}' (faults: {', '.join(FAULTS)})")


def parse_faults(entries, drives, buses) -> list:
    """[ScheduledFault] sorted by time from "FAULT[:ARG]@T" strings (empty ones skipped), each
    checked on a vehicle of ``drives`` and ``buses``; ValueError names the entry and its fault."""
    drives, buses = tuple(drives), tuple(buses)       # each entry is checked against them
    out = []
    for entry in entries:
        if not entry:
            continue
        what, sep, at = entry.rpartition("@")
        fault, _, arg = what.partition(":")
        try:
            if not sep:
                raise ValueError(f"no sample time: FAULT[:ARG]@T with FAULT one of {', '.join(FAULTS)}")
            t = _number(at, "sample time")
            if not 0.0 <= t <= MAX_FAULT_TIME_S:
                raise ValueError(f"sample time {t:g} s must be within [0, {MAX_FAULT_TIME_S:g}] s")
            check_fault(fault, arg, drives, buses)
        except ValueError as exc:
            raise ValueError(f"fault '{entry}': {exc}") from None
        out.append(ScheduledFault(t, fault, arg))
    return sorted(out, key=lambda f: f.at)
