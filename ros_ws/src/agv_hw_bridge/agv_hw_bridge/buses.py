"""Opening the vehicle's buses with python-can (no ROS): ``socketcan`` on a vehicle (channels such as
can0), ``udp_multicast`` between processes (channel ``GROUP:PORT[@INTERFACE]``: each bus its own
multicast group or port, and each run its own, so runs on one host do not hear each other),
``virtual`` within one process.

A udp_multicast bus stays on this machine unless its channel names a network interface: its
datagrams go over the loopback interface, not out of the host's network card (python-can's own
choice, the default route). That keeps the test buses off the network, and it is cheaper: on a
virtual machine a datagram sent out of the network card cost 27-30 us of the sender's CPU, 2-3
times the loopback's. ``@eth0`` carries a bus between two hosts."""

from __future__ import annotations

import ctypes
import errno
import ipaddress
import random
import select
import socket
import struct
import time
from pathlib import Path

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


def own_bus_channels(group: str, buses=("traction", "steer")) -> list:
    """"BUS=GROUP:PORT" of each of ``buses`` on consecutive free ports (free_bus_ports): the
    udp_multicast buses of a run of its own, which runs beside it do not hear."""
    port = free_bus_ports(len(buses))
    return [f"{bus}={group}:{port + i}" for i, bus in enumerate(buses)]


def run_bus_channels(interface: str, entries, emulator: bool, group: str, buses=("traction", "steer")) -> list:
    """The "BUS=CHANNEL" entries a run hands its bridge (and its emulator): on udp_multicast with
    an emulator, a bus pair of the run's own (own_bus_channels) with the named ``entries`` over it;
    otherwise the named ones over the CAN configuration's channels ([""]: all of its own). A
    socketcan run's buses are interfaces of the machine (can0, vcan0), never a multicast group."""
    entries = [e for e in entries if e]
    if interface == "udp_multicast" and emulator:
        return own_bus_channels(group, buses) + entries       # channels_from: a later entry wins
    return entries or [""]


SYS_CLASS_NET = Path("/sys/class/net")


def socketcan_problem(channels, sys_class_net: Path = SYS_CLASS_NET) -> str | None:
    """Why SocketCAN buses on ``channels`` cannot open on this machine (None: they can be tried):
    a kernel without SocketCAN, or an interface that does not exist. Said before anything starts,
    in place of python-can's "[Errno 97] Address family not supported by protocol"."""
    family = getattr(socket, "AF_CAN", None)
    if family is None:
        return "this Python has no SocketCAN (socket.AF_CAN): socketcan needs Linux"
    try:
        socket.socket(family, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError as exc:
        return (f"this machine's kernel has no SocketCAN ({exc.strerror}): a vehicle computer needs the can "
                "and can_raw modules and its CAN adapter's driver; without a vehicle use udp_multicast")
    for channel in channels:
        if not (Path(sys_class_net) / channel).exists():
            return (f"no network interface '{channel}' on this machine (`ip -details link show type can` lists "
                    f"the CAN ones): bring it up first, e.g. `ip link set {channel} up type can bitrate 1000000`")
    return None


def bus_channels_problem(interface: str, cfg: CanVehicleConfig, entries) -> str | None:
    """Why ``cfg``'s buses, on the channels the "BUS=CHANNEL" ``entries`` name over its own, cannot
    be opened with ``interface`` on this machine (None: they can be tried). A bring-up tool says it
    before it starts a node: a bus the configuration lacks, a udp_multicast channel that is not
    GROUP:PORT, on socketcan socketcan_problem."""
    try:
        cfg = cfg.with_channels(channels_from(entries, cfg))
        if interface == "udp_multicast":
            for bus in cfg.buses.values():
                try:
                    parse_multicast_channel(bus.channel)
                except CanConfigError as exc:
                    raise CanConfigError(f"bus {bus.name}: {exc}") from None
    except CanConfigError as exc:
        return str(exc)
    if interface != "socketcan":
        return None
    problem = socketcan_problem(b.channel for b in cfg.buses.values())
    return f"--can-interface socketcan: {problem}" if problem else None


LOCAL_INTERFACE = "lo"


def parse_multicast_channel(channel: str) -> tuple:
    """(group, port, network interface) of a udp_multicast channel ``GROUP:PORT[@INTERFACE]``
    (interface: ``lo`` when none is named); CanConfigError when it is not one."""
    address, _, interface = channel.partition("@")
    group, _, port = address.rpartition(":")
    group = group.strip("[]")                      # an IPv6 group may come as [ff15::1]:PORT
    try:
        is_multicast = ipaddress.ip_address(group).is_multicast
    except ValueError:
        is_multicast = False
    if not is_multicast or not port.isdigit() or not 0 < int(port) < 65536 or (interface == "" and "@" in channel):
        raise CanConfigError(f"udp_multicast channel '{channel}' must be GROUP:PORT[@INTERFACE] with a multicast "
                             "group (a real vehicle's buses: --can-interface socketcan)")
    return group, int(port), interface or LOCAL_INTERFACE


SO_ATTACH_FILTER = 26                     # Linux <asm-generic/socket.h>
SKF_NET_OFF = -0x100000                   # classic BPF: offsets from the network (IP) header
BPF_LD_W_ABS, BPF_JEQ_K, BPF_RET_K = 0x20, 0x15, 0x06


def drop_own_datagrams(sock: socket.socket, source: str) -> bool:
    """Attach a socket filter that drops the datagrams sent from ``source`` (IPv4) before they are
    queued; False when the kernel refuses it (the frames are then read and ignored, as before).

    Why: a multicast datagram is looped back to every member on the host, its sender too. A bus of
    python-can does not hear its own frames (``receive_own_messages`` is False, as on socketcan),
    but the udp_multicast interface does: the vehicle emulator read back each of the 20 frames it
    had just sent, 10-20 us each, on the CPU the control chain was about to need."""
    address = int.from_bytes(socket.inet_aton(source), "big")     # classic BPF loads are big-endian
    program = struct.pack("HBBI" * 4,
                          BPF_LD_W_ABS, 0, 0, (SKF_NET_OFF + 12) & 0xFFFFFFFF,   # the IPv4 source address
                          BPF_JEQ_K, 0, 1, address,                              # ours: to the drop
                          BPF_RET_K, 0, 0, 0,                                    # drop
                          BPF_RET_K, 0, 0, 0xFFFFFFFF)                           # keep all of it
    buffer = ctypes.create_string_buffer(program)
    fprog = struct.pack("@HP", 4, ctypes.addressof(buffer))    # struct sock_fprog (the kernel copies it)
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER, fprog)
    except OSError:
        return False
    return True


def bind_multicast_interface(bus: can.BusABC, group: str, interface: str, rng: random.Random | None = None) -> str:
    """Send and receive ``bus``'s datagrams on the network ``interface`` (python-can joins the group
    on the default route's interface and sends there); returns what was done. On the loopback
    interface (IPv4) the bus sends from an address of its own in 127.0.0.0/8 and drops what comes
    from it: it does not hear its own frames. Set through a duplicate of the bus's public file
    descriptor: socket options belong to the socket, not to the descriptor."""
    try:
        index = socket.if_nametoindex(interface)
    except OSError as exc:
        raise CanConfigError(f"no network interface '{interface}' for the udp_multicast group {group}") from exc
    ip = ipaddress.ip_address(group)
    family = socket.AF_INET6 if ip.version == 6 else socket.AF_INET
    sock = socket.fromfd(bus.fileno(), family, socket.SOCK_DGRAM)
    said = f"{group} on {interface}"
    try:
        if ip.version == 6:
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_IF, index)
            _join(sock, socket.IPPROTO_IPV6, socket.IPV6_JOIN_GROUP, ip.packed + struct.pack("@I", index))
            return said
        source = "0.0.0.0"                         # the interface's own address
        if interface == LOCAL_INTERFACE:
            rng = rng or random.Random()
            source = f"127.{rng.randint(1, 254)}.{rng.randint(0, 255)}.{rng.randint(1, 254)}"
        # struct ip_mreqn: group, source address, interface index
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF,
                        ip.packed + socket.inet_aton(source) + struct.pack("@i", index))
        _join(sock, socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
              ip.packed + socket.inet_aton("0.0.0.0") + struct.pack("@i", index))
        if source != "0.0.0.0":
            said += f", sending from {source}" + (", own frames dropped" if drop_own_datagrams(sock, source) else "")
        return said
    except OSError as exc:
        raise CanConfigError(f"cannot put the udp_multicast group {group} on '{interface}': {exc}") from exc
    finally:
        sock.close()


def _join(sock: socket.socket, level: int, option: int, request: bytes) -> None:
    try:
        sock.setsockopt(level, option, request)
    except OSError as exc:
        if exc.errno != errno.EADDRINUSE:          # already a member there (the default route's interface)
            raise


def open_buses(cfg: CanVehicleConfig, interface: str) -> dict:
    """{bus name: an open python-can bus} for every bus of ``cfg``."""
    if interface not in INTERFACES:
        raise CanConfigError(f"CAN interface '{interface}' is not one of {', '.join(INTERFACES)}")
    buses = {}
    try:
        for name, bus in cfg.buses.items():
            if interface == "udp_multicast":
                try:
                    group, port, network_interface = parse_multicast_channel(bus.channel)
                except CanConfigError as exc:
                    raise CanConfigError(f"bus {name}: {exc}") from None
                buses[name] = can.Bus(interface=interface, channel=group, port=port, fd=False)
                bind_multicast_interface(buses[name], group, network_interface)
            elif interface == "socketcan":
                problem = socketcan_problem([bus.channel])
                if problem:
                    raise CanConfigError(f"bus {name}: {problem}")
                buses[name] = can.Bus(interface=interface, channel=bus.channel, bitrate=bus.bitrate)
            else:
                buses[name] = can.Bus(interface=interface, channel=bus.channel)
    except (can.CanError, OSError, CanConfigError) as exc:
        for b in buses.values():
            b.shutdown()
        if isinstance(exc, CanConfigError):
            raise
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
