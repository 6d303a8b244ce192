"""The udp_multicast buses' ports of a run: free when chosen and outside the kernel's ephemeral range.
A bus whose random port another socket held (an ephemeral port of some UDP socket) failed to open
with "Address already in use", and the run with it."""

import random
import socket

import can
import pytest

from agv_hw_bridge import buses
from agv_hw_bridge.can_config import CanConfigError


def ephemeral_range():
    with open(buses.EPHEMERAL_RANGE_FILE) as f:
        return tuple(int(v) for v in f.read().split())


def test_the_ports_are_outside_the_ephemeral_range_and_open_as_buses():
    low, high = ephemeral_range()
    for seed in range(20):
        base = buses.free_bus_ports(2, random.Random(seed))
        assert not (low <= base <= high) and not (low <= base + 1 <= high)
    opened = [can.Bus(interface="udp_multicast", channel="239.74.163.9", port=base + i, fd=False) for i in range(2)]
    for b in opened:
        b.shutdown()


def test_a_port_another_socket_holds_is_not_chosen(monkeypatch):
    held = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    held.bind(("", 0))
    port = held.getsockname()[1]
    try:
        with pytest.raises(can.CanInitializationError):      # what the runs met
            can.Bus(interface="udp_multicast", channel="239.74.163.9", port=port, fd=False)
        picks = iter([port - 1, port, port + 5])              # the first pair overlaps the held port
        monkeypatch.setattr(random.Random, "randint", lambda self, a, b: next(picks))
        assert buses.free_bus_ports(2, random.Random(0)) == port + 5
    finally:
        held.close()


def test_no_room_outside_the_ephemeral_range_is_said(tmp_path, monkeypatch):
    wide = tmp_path / "range"
    wide.write_text("1024\t65535\n")
    monkeypatch.setattr(buses, "EPHEMERAL_RANGE_FILE", str(wide))
    with pytest.raises(CanConfigError, match="no room for 2 udp_multicast ports"):
        buses.free_bus_ports(2)


def test_a_runs_own_channels_are_its_buses_on_consecutive_ports_of_the_group():
    channels = buses.own_bus_channels("239.74.163.9")
    assert [c.split("=")[0] for c in channels] == ["traction", "steer"]
    ports = [int(c.rsplit(":", 1)[1]) for c in channels]
    assert ports[1] == ports[0] + 1 and all(c.split("=")[1].startswith("239.74.163.9:") for c in channels)
    assert buses.own_bus_channels("239.74.163.9", ("a", "b", "c"))[2].startswith("c=239.74.163.9:")


def test_a_runs_channels_are_its_own_pair_only_on_udp_multicast_with_an_emulator():
    """The emulated vehicle on udp_multicast gets a pair of the run's own, a named channel over it;
    on socketcan, or with a real vehicle, the named channels over the configuration's own ([""]).
    A socketcan run once got the multicast pair and died on "[Errno 97]"."""
    own = buses.run_bus_channels("udp_multicast", (), True, "239.74.163.9")
    assert [c.split("=")[0] for c in own] == ["traction", "steer"] and all("239.74.163.9:" in c for c in own)
    named = buses.run_bus_channels("udp_multicast", ("steer=239.1.2.3:5000",), True, "239.74.163.9")
    assert named[-1] == "steer=239.1.2.3:5000" and len(named) == 3    # channels_from: the last entry wins
    assert buses.run_bus_channels("socketcan", (), True, "239.74.163.9") == [""]
    assert buses.run_bus_channels("socketcan", ("traction=vcan0", ""), True, "g") == ["traction=vcan0"]
    assert buses.run_bus_channels("udp_multicast", (), False, "g") == [""]
    assert buses.run_bus_channels("udp_multicast", (), True, "239.74.163.9", ("can",))[0].startswith("can=")


class _Refused:
    def __init__(self, *args):
        raise OSError(97, "Address family not supported by protocol")


class _Opens:
    def __init__(self, *args):
        pass

    def close(self):
        pass


def test_socketcan_that_cannot_open_is_said_before_python_can_tries(tmp_path, monkeypatch):
    """A kernel without SocketCAN, and an interface that is not there, each get a line saying what
    to do; the bus is not tried (open_buses raises the same words)."""
    from agv_hw_bridge.can_config import load_can_config
    from agv_vehicle import load_vehicle_params
    monkeypatch.setattr(socket, "AF_CAN", 29, raising=False)
    monkeypatch.setattr(socket, "CAN_RAW", 1, raising=False)
    monkeypatch.setattr(socket, "socket", _Refused)
    problem = buses.socketcan_problem(["can0"])
    assert problem.startswith("this machine's kernel has no SocketCAN (Address family not supported by protocol)")
    cfg = load_can_config(None, load_vehicle_params())
    with pytest.raises(CanConfigError, match=r"^bus traction: this machine's kernel has no SocketCAN"):
        buses.open_buses(cfg, "socketcan")
    monkeypatch.setattr(socket, "socket", _Opens)
    (tmp_path / "can0").mkdir()
    assert buses.socketcan_problem(["can0"], tmp_path) is None
    problem = buses.socketcan_problem(["can0", "can1"], tmp_path)
    assert problem.startswith("no network interface 'can1' on this machine") and "ip link set can1 up" in problem
    monkeypatch.delattr(socket, "AF_CAN")
    assert "no SocketCAN (socket.AF_CAN)" in buses.socketcan_problem(["can0"], tmp_path)


def test_a_bus_channel_that_cannot_be_opened_is_said_before_a_node_starts():
    """The bring-up tools ask before they start a node: an unknown bus, a udp_multicast channel
    that is not GROUP:PORT (the bridge died on port 70000 once the graph was up), fine ones pass."""
    from agv_hw_bridge.can_config import load_can_config
    from agv_vehicle import load_vehicle_params
    cfg = load_can_config(None, load_vehicle_params())
    own = buses.own_bus_channels("239.74.163.9")
    assert buses.bus_channels_problem("udp_multicast", cfg, own) is None
    assert buses.bus_channels_problem("udp_multicast", cfg, own + ["traction=239.1.1.1:70000"]).startswith(
        "bus traction: udp_multicast channel '239.1.1.1:70000' must be GROUP:PORT[@INTERFACE]")
    assert buses.bus_channels_problem("udp_multicast", cfg, ["traction=can0"]).startswith(
        "bus traction: udp_multicast channel 'can0' must be")
    assert buses.bus_channels_problem("virtual", cfg, ["chassis=x"]) == (
        "no bus 'chassis' to put on channel 'x' (buses: traction, steer)")
    assert buses.bus_channels_problem("virtual", cfg, [""]) is None
