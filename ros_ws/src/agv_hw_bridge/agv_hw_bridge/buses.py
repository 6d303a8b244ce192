"""Opening the vehicle's buses with python-can (no ROS): ``socketcan`` on a vehicle (channels such as
can0), ``udp_multicast`` between processes on one machine (channel ``GROUP:PORT``: each bus its own
multicast group or port, and each run its own, so runs on one host do not hear each other),
``virtual`` within one process."""

from __future__ import annotations

import can

from .can_config import CanConfigError, CanVehicleConfig

INTERFACES = ("socketcan", "udp_multicast", "virtual")


def channels_from(entries, cfg: CanVehicleConfig) -> dict:
    """{bus: channel} from "bus=channel" strings (empty: the configuration's own)."""
    out = {}
    for entry in entries:
        if not entry:
            continue
        bus, sep, channel = entry.partition("=")
        if not sep or not channel:
            raise CanConfigError(f"can channel '{entry}' must be BUS=CHANNEL (buses: {', '.join(cfg.buses)})")
        out[bus] = channel
    return out


def open_buses(cfg: CanVehicleConfig, interface: str) -> dict:
    """{bus name: an open python-can bus} for every bus of ``cfg``."""
    if interface not in INTERFACES:
        raise CanConfigError(f"CAN interface '{interface}' is not one of {', '.join(INTERFACES)}")
    buses = {}
    try:
        for name, bus in cfg.buses.items():
            if interface == "udp_multicast":
                group, _, port = bus.channel.rpartition(":")
                if not group or not port.isdigit():
                    raise CanConfigError(f"bus {name}: udp_multicast channel '{bus.channel}' must be GROUP:PORT")
                buses[name] = can.Bus(interface=interface, channel=group, port=int(port), fd=False)
            elif interface == "socketcan":
                buses[name] = can.Bus(interface=interface, channel=bus.channel, bitrate=bus.bitrate)
            else:
                buses[name] = can.Bus(interface=interface, channel=bus.channel)
    except (can.CanError, OSError) as exc:
        for b in buses.values():
            b.shutdown()
        raise CanConfigError(f"cannot open CAN bus '{name}' ({interface} {cfg.buses[name].channel}): {exc}") from exc
    return buses
