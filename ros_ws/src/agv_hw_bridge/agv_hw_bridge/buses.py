"""Opening the vehicle's buses with python-can (no ROS): ``socketcan`` on a vehicle (channels such as
can0), ``udp_multicast`` between processes on one machine (channel ``GROUP:PORT``: each bus its own
multicast group or port, and each run its own, so runs on one host do not hear each other),
``virtual`` within one process."""

from __future__ import annotations

import random
import select
import socket
import time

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


EPHEMERAL_RANGE_FILE = "/proc/sys/net/ipv4/ip_local_port_range"


def _port_is_free(port: int) -> bool:
    """True when no UDP socket is bound to ``port``: a plain bind (no address or port reuse) fails
    on any socket there, another run's bus too."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("", port))
        except OSError:
            return False
    return True


def free_bus_ports(count: int, rng: random.Random | None = None, attempts: int = 200) -> int:
    """The first of ``count`` consecutive ports, each free now, for the udp_multicast buses of one
    run. They come from above the kernel's ephemeral range (where the ports of other sockets, DDS's
    among them, are drawn from; a bus whose port another socket held failed to open with "Address
    already in use"), or from below it if there is no room above."""
    rng = rng or random.Random()
    low, high = 32768, 60999
    try:
        with open(EPHEMERAL_RANGE_FILE) as f:
            low, high = (int(v) for v in f.read().split())
    except (OSError, ValueError):
        pass
    spans = [(high + 1, 65535 - count + 1), (20000, low - count)]
    spans = [(a, b) for a, b in spans if b - a >= 100]
    if not spans:
        raise CanConfigError(f"no room for {count} udp_multicast ports outside the ephemeral range {low}-{high}")
    a, b = spans[0]                       # above the range when there is room, else below it
    for _ in range(attempts):
        base = rng.randint(a, b)
        if all(_port_is_free(base + i) for i in range(count)):
            return base
    raise CanConfigError(f"no {count} free consecutive UDP ports found in {attempts} tries")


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
                    raise CanConfigError(f"bus {name}: udp_multicast channel '{bus.channel}' must be GROUP:PORT "
                                         "(a real vehicle's buses: --can-interface socketcan)")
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


class BusReader:
    """Reads the vehicle's buses in the calling thread and hands each frame to its network's
    listeners (canopen's dispatch to the PDO maps, the heartbeat and EMCY consumers, the SDO
    client), as python-can's Notifier would in a receive thread of its own per bus.

    Why: in a cycle of a few milliseconds every frame that a receive thread takes costs a hand-over
    of the interpreter lock to that thread and back, and with two buses the three threads of a
    process contend for it; reading in the thread that waits for the answers costs neither. A frame
    that comes between two reads waits in the socket (the kernel keeps it; CAN frames are small).
    """

    def __init__(self, networks: dict, on_error=None):
        """``networks``: {bus name: canopen.Network with its bus}; ``on_error(bus name, exception)``
        hears a frame that could not be read (the bus is not read further in that pump)."""
        self.networks = dict(networks)
        self.fds = {net.bus.fileno(): (name, net) for name, net in self.networks.items()}
        self.on_error = on_error

    @staticmethod
    def readable(networks: dict) -> bool:
        """True when every bus can be waited on (a file descriptor: socketcan, udp_multicast; python-can's
        virtual bus has none and keeps its receive threads)."""
        try:
            return all(net.bus.fileno() >= 0 for net in networks.values())
        except NotImplementedError:
            return False

    @classmethod
    def take_over(cls, networks: dict, on_error=None) -> "BusReader | None":
        """Stop the networks' receive threads and read them with a BusReader from now on (None, the
        threads kept, when a bus cannot be waited on)."""
        if not cls.readable(networks):
            return None
        for net in networks.values():
            if net.notifier is not None:
                net.notifier.stop(net.NOTIFIER_SHUTDOWN_TIMEOUT)
                net.notifier = None
        return cls(networks, on_error)

    def pump(self, timeout: float) -> int:
        """Wait up to ``timeout`` [s] for a frame on any bus, then hand on every frame waiting on the
        buses that have one; returns how many."""
        ready, _, _ = select.select(list(self.fds), [], [], max(0.0, timeout))
        count = 0
        for fd in ready:
            name, net = self.fds[fd]
            try:
                while (msg := net.bus.recv(0.0)) is not None:
                    count += 1
                    for listener in net.listeners:
                        listener.on_message_received(msg)
            except (can.CanError, OSError) as exc:
                if self.on_error is None:
                    raise
                self.on_error(name, exc)
        return count

    def pump_until(self, done, deadline: float) -> bool:
        """Read until ``done()`` or the monotonic ``deadline``; returns ``done()``."""
        while not done():
            left = deadline - time.monotonic()
            if left <= 0.0:
                return done()
            self.pump(left)
        return True
