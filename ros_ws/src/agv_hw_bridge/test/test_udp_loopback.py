"""The udp_multicast buses of one host: their datagrams on the loopback interface, and a bus that
does not hear its own frames (python-can's receive_own_messages=False, which its udp_multicast
interface does not keep on its own: multicast loops every datagram back to its sender too)."""

import ipaddress
import socket
import time

import can
import pytest

from agv_hw_bridge import buses
from agv_hw_bridge.can_config import CanConfigError, load_can_config
from agv_vehicle import load_vehicle_params

GROUP = "239.74.163.11"


def frame(cob_id: int) -> can.Message:
    return can.Message(arbitration_id=cob_id, data=bytes(2), is_extended_id=False)


def heard(bus: can.BusABC, settle: float = 0.05) -> list:
    deadline, out = time.monotonic() + settle, []
    while (left := deadline - time.monotonic()) > 0:
        msg = bus.recv(left)
        if msg is not None:
            out.append(msg.arbitration_id)
    return out


def test_channels_parse_with_the_loopback_as_the_default_interface():
    assert buses.parse_multicast_channel("239.74.163.2:6000") == ("239.74.163.2", 6000, "lo")
    assert buses.parse_multicast_channel("239.74.163.2:6000@eth0") == ("239.74.163.2", 6000, "eth0")
    assert buses.parse_multicast_channel("[ff15::7]:6000") == ("ff15::7", 6000, "lo")
    for bad in ("can0", "10.0.0.1:6000", "239.74.163.2:", "239.74.163.2:70000", "239.74.163.2:6000@",
                "nonsense:6000"):
        with pytest.raises(CanConfigError, match="must be GROUP:PORT"):
            buses.parse_multicast_channel(bad)


def test_an_unknown_network_interface_is_named():
    vehicle = load_vehicle_params(None)
    port = buses.free_bus_ports(2)
    cfg = load_can_config(None, vehicle).with_channels({"traction": f"{GROUP}:{port}@nosuchif0",
                                                        "steer": f"{GROUP}:{port + 1}@nosuchif0"})
    with pytest.raises(CanConfigError, match="no network interface 'nosuchif0' for the udp_multicast group"):
        buses.open_buses(cfg, "udp_multicast")


def test_two_buses_hear_each_other_not_themselves_and_send_on_the_loopback():
    port = buses.free_bus_ports(1)
    a = can.Bus(interface="udp_multicast", channel=GROUP, port=port, fd=False)
    b = can.Bus(interface="udp_multicast", channel=GROUP, port=port, fd=False)
    try:
        said = [buses.bind_multicast_interface(bus, GROUP, "lo") for bus in (a, b)]
        if not all("own frames dropped" in s for s in said):
            pytest.skip(f"the kernel refused the socket filter ({said}): own frames are read and ignored")
        for cob in (0x181, 0x182, 0x183):
            a.send(frame(cob))
        b.send(frame(0x201))
        assert heard(a) == [0x201]
        assert heard(b) == [0x181, 0x182, 0x183]
        # Each sends from an address of its own on the loopback, not from the network card's.
        for bus in (a, b):
            s = socket.fromfd(bus.fileno(), socket.AF_INET, socket.SOCK_DGRAM)
            try:
                source = ipaddress.ip_address(s.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, 4))
            finally:
                s.close()
            assert source.is_loopback and str(source) != "127.0.0.1"
    finally:
        a.shutdown()
        b.shutdown()


def test_a_third_bus_on_the_group_hears_both_sides():
    """A bus monitor (candump's place; the tests' frame checks) hears every frame of the bus."""
    port = buses.free_bus_ports(1)
    opened = [can.Bus(interface="udp_multicast", channel=GROUP, port=port, fd=False) for _ in range(3)]
    try:
        for bus in opened:
            buses.bind_multicast_interface(bus, GROUP, "lo")
        bridge, vehicle, monitor = opened
        bridge.send(frame(0x80))
        vehicle.send(frame(0x181))
        assert sorted(heard(monitor)) == [0x80, 0x181]
    finally:
        for bus in opened:
            bus.shutdown()


def test_open_buses_puts_every_bus_on_the_loopback():
    vehicle = load_vehicle_params(None)
    port = buses.free_bus_ports(2)
    cfg = load_can_config(None, vehicle).with_channels({"traction": f"{GROUP}:{port}", "steer": f"{GROUP}:{port + 1}"})
    side_a, side_b = buses.open_buses(cfg, "udp_multicast"), buses.open_buses(cfg, "udp_multicast")
    try:
        side_a["steer"].send(frame(0x80))
        assert heard(side_b["steer"]) == [0x80]
        assert heard(side_b["traction"]) == []          # each bus its own port
        assert heard(side_a["steer"]) == []
    finally:
        for opened in (side_a, side_b):
            for bus in opened.values():
                bus.shutdown()

