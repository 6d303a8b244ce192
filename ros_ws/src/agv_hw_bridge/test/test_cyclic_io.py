"""The cyclic exchange's two fast paths, held to the libraries they stand in for: the PDO codec
against canopen's own accessors on the same mapping, and the bus reader against what python-can's
receive threads would hand canopen (the same frames, in order, to the same subscribers)."""

from __future__ import annotations

import random
import time

import can
import canopen
import numpy as np
import pytest

from agv_hw_bridge import cia402
from agv_hw_bridge.buses import BusReader, free_bus_ports
from agv_hw_bridge.can_config import load_can_config
from agv_hw_bridge.pdo_codec import PdoCodec, PdoCodecError
from agv_vehicle import load_vehicle_params

CONFIG = load_can_config(None, load_vehicle_params(None))
BRIDGE_MAPPING = {       # as the bridge writes it by SDO (bridge.HardwareBridge.configure)
    ("tpdo", 1): (cia402.OBJ_POSITION_ACTUAL, cia402.OBJ_VELOCITY_ACTUAL),
    ("tpdo", 2): (cia402.OBJ_STATUSWORD, cia402.OBJ_TORQUE_ACTUAL),
    ("rpdo", 1): (cia402.OBJ_CONTROLWORD, cia402.OBJ_TARGET_TORQUE),
}


def mapped_node():
    node = canopen.RemoteNode(3, str(CONFIG.eds_path))
    canopen.Network().add_node(node)                    # not connected: nothing is sent
    node.tpdo.read(from_od=True)
    node.rpdo.read(from_od=True)
    for (kind, n), objects in BRIDGE_MAPPING.items():
        pdo_map = getattr(node, kind)[n]
        pdo_map.clear()
        for index in objects:
            pdo_map.add_variable(index)
        pdo_map.cob_id = (0x180 if kind == "tpdo" else 0x200) + 0x100 * (n - 1) + node.id
    return node


def random_raw(var, rng):
    """A value of the variable's own type across its whole range."""
    bits = var.length
    signed = var.od.data_type in canopen.objectdictionary.SIGNED_TYPES
    low, high = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
    return int(rng.integers(low, high, endpoint=True))


@pytest.mark.parametrize("key", list(BRIDGE_MAPPING))
def test_the_codec_packs_and_unpacks_as_canopens_accessors(key):
    rng = np.random.default_rng(7)
    kind, n = key
    pdo_map = getattr(mapped_node(), kind)[n]
    codec = PdoCodec(pdo_map)
    assert codec.indices == BRIDGE_MAPPING[key] and codec.cob_id == pdo_map.cob_id
    for _ in range(200):
        values = {var.index: random_raw(var, rng) for var in pdo_map.map if var.length}
        for var in pdo_map.map:
            if var.length:
                var.raw = values[var.index]             # canopen's way
        assert codec.pack(values) == bytes(pdo_map.data)
        frame = bytes(rng.integers(0, 256, len(pdo_map.data), dtype=np.uint8))
        pdo_map.data = bytearray(frame)
        assert codec.unpack(frame) == {var.index: var.raw for var in pdo_map.map if var.length}


def test_every_default_mapping_of_the_drives_dictionary_compiles():
    node = canopen.RemoteNode(3, str(CONFIG.eds_path))
    canopen.Network().add_node(node)
    node.tpdo.read(from_od=True)
    node.rpdo.read(from_od=True)
    maps = [m for m in list(node.tpdo.map.values()) + list(node.rpdo.map.values()) if m.enabled]
    assert maps
    for pdo_map in maps:
        codec = PdoCodec(pdo_map)
        assert codec.struct.size == len(pdo_map.data)


def test_a_mapping_off_whole_bytes_and_a_frame_of_another_length_are_refused():
    node = mapped_node()
    pdo_map = node.tpdo[2]
    pdo_map.clear()
    pdo_map.add_variable(cia402.OBJ_STATUSWORD, length=12)
    with pytest.raises(PdoCodecError, match="not mapped on whole bytes"):
        PdoCodec(pdo_map)
    codec = PdoCodec(mapped_node().tpdo[1])
    with pytest.raises(PdoCodecError, match="7 bytes, the mapping has 8"):
        codec.unpack(bytes(7))
    with pytest.raises(PdoCodecError, match="cannot pack"):
        codec.pack({cia402.OBJ_POSITION_ACTUAL: 1})            # the velocity is missing


# --- the bus reader ---------------------------------------------------------------------------
@pytest.fixture
def buses():
    """Two udp_multicast buses of their own, each as a canopen network and as a second station."""
    port = free_bus_ports(2)
    opened = []

    def bus(i):
        b = can.Bus(interface="udp_multicast", channel="239.74.163.8", port=port + i, fd=False)
        opened.append(b)
        return b

    networks = {"a": canopen.Network(bus(0)), "b": canopen.Network(bus(1))}
    stations = {"a": bus(0), "b": bus(1)}
    yield networks, stations
    for b in opened:
        b.shutdown()


def test_the_reader_hands_every_frame_in_order_to_the_networks_subscribers(buses):
    networks, stations = buses
    heard = []
    for name, net in networks.items():
        for cob in (0x181, 0x701):
            net.subscribe(cob, lambda cob_id, data, ts, name=name: heard.append((name, cob_id, bytes(data))))
    reader = BusReader(networks)
    sent = []
    for i in range(20):
        name = "ab"[i % 2]
        cob, data = (0x181, i.to_bytes(8, "little")) if i % 3 else (0x701, bytes([5]))
        stations[name].send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
        sent.append((name, cob, data))
    deadline = time.monotonic() + 5.0
    assert reader.pump_until(lambda: len(heard) == len(sent), deadline)
    for name in networks:
        assert [h for h in heard if h[0] == name] == [s for s in sent if s[0] == name]
    t0 = time.monotonic()
    assert reader.pump(0.05) == 0 and time.monotonic() - t0 >= 0.04     # nothing waiting: it waits


def test_taking_over_stops_the_receive_threads_and_frames_wait_for_the_reader(buses):
    networks, stations = buses
    heard = []
    networks["a"].subscribe(0x80, lambda *a: heard.append(a))
    for net in networks.values():
        net.connect()
    reader = BusReader.take_over(networks)
    assert reader is not None and all(net.notifier is None for net in networks.values())
    stations["a"].send(can.Message(arbitration_id=0x80, data=b"\x01", is_extended_id=False))
    time.sleep(0.05)
    assert heard == []                                  # nobody reads behind the cycle's back
    assert reader.pump_until(lambda: len(heard) == 1, time.monotonic() + 5.0)


def test_a_bus_without_a_file_descriptor_keeps_its_receive_threads():
    networks = {"v": canopen.Network(can.Bus(interface="virtual", channel=f"agv_reader_{random.random()}"))}
    networks["v"].connect()
    try:
        assert BusReader.take_over(networks) is None and networks["v"].notifier is not None
    finally:
        networks["v"].disconnect()


def test_a_frame_that_cannot_be_read_goes_to_the_error_handler_not_up_the_cycle(buses, monkeypatch):
    networks, stations = buses
    errors = []
    reader = BusReader(networks, lambda bus, exc: errors.append((bus, str(exc))))
    stations["b"].send(can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False))

    def broken(timeout=None):
        raise can.CanOperationError("could not unpack received message")

    monkeypatch.setattr(networks["b"].bus, "recv", broken)
    assert reader.pump(5.0) == 0
    assert errors == [("b", "could not unpack received message")]
    with pytest.raises(can.CanOperationError):          # no handler: the caller hears it
        BusReader(networks).pump(5.0)
