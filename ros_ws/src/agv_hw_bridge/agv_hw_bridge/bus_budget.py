"""The CAN bus budget of one control sample (no ROS): the frames each bus carries per sample and the
share of the bus they take at its bitrate, with the worst-case bit stuffing of a CAN 2.0A frame,
and the worst sample on the wire: how long after the SYNC the last answer can come (the realtime
bridge waits at least that long for its answers) and how long the RPDOs take.

A classic data frame with an 11-bit identifier and n data bytes is 44 + 8 n bits, of which
34 + 8 n are subject to stuffing (at most one stuff bit per 4 after the first), plus the 3-bit
interframe space: 47 + 8 n + floor((34 + 8 n - 1) / 4) bits (n = 8: 135 bits).
"""

from __future__ import annotations

from dataclasses import dataclass

from .can_config import CanVehicleConfig, tpdo_due

DLC = dict(sync=1, tpdo1=8, tpdo2=4, rpdo1=4, heartbeat=1, imu=8, magnet_position=8, magnet_heading=5)


def frame_bits(data_bytes: int) -> int:
    """Worst-case length on the bus of a standard-id data frame with ``data_bytes`` bytes."""
    if not 0 <= data_bytes <= 8:
        raise ValueError(f"a classic CAN frame carries 0..8 data bytes, not {data_bytes}")
    return 47 + 8 * data_bytes + (34 + 8 * data_bytes - 1) // 4


@dataclass(frozen=True)
class BusLoad:
    bus: str
    bitrate: int
    frames_per_sample: float      # averaged over the sample rate (heartbeats and magnet fixes are slower)
    bits_per_sample: float
    load: float                   # share of the bus

    def line(self) -> str:
        return (f"bus {self.bus}: {self.frames_per_sample:.2f} frames, {self.bits_per_sample:.0f} bits per sample "
                f"= {100.0 * self.load:.1f} % of {self.bitrate / 1000:.0f} kbit/s")


@dataclass(frozen=True)
class BusCycle:
    """The worst sample of one bus on the wire [s]: from the start of the SYNC to the end of the
    last answer the bridge waits for, and the RPDOs it writes back."""
    bus: str
    answers_s: float
    rpdos_s: float

    def line(self, period_s: float) -> str:
        return (f"bus {self.bus}: answers within {1e3 * self.answers_s:.2f} ms of the SYNC, RPDOs "
                f"{1e3 * self.rpdos_s:.2f} ms (worst case on the wire): {1e3 * (period_s - self.answers_s - self.rpdos_s):.2f} "
                f"ms of the {1e3 * period_s:.2f} ms sample left for the control chain")


class BusBudgetError(ValueError):
    pass


def bus_cycles(cfg: CanVehicleConfig) -> list:
    """The worst sample of every bus on the wire (bus_cycle)."""
    return [bus_cycle(cfg, name) for name in cfg.buses]


def bus_cycle(cfg: CanVehicleConfig, bus: str) -> BusCycle:
    """The worst sample of ``bus``: CAN arbitrates by identifier, so after the SYNC the sensor
    frames (0x110-0x121) go first, then the drives' TPDO1s (0x180 + node), then the TPDO2s due on
    the busiest SYNC (the drives' SYNC start values: one per bus when they take turns, all of them
    on one SYNC in four when they do not), and the heartbeats (0x700 + node) after those. A frame
    already on the wire is not pre-empted: one 8-byte frame more. The RPDOs (0x200 + node) and the
    bridge's own heartbeat follow the command."""
    drives = cfg.on_bus(bus)
    every = cfg.pdo.tpdo2_every_samples
    busiest = max(sum(tpdo_due(counter, every, cfg.tpdo2_start_value(d)) for d in drives)
                  for counter in range(1, every + 1))
    bits = frame_bits(DLC["sync"]) + frame_bits(8)                     # the SYNC, a frame on the wire
    if cfg.sensor_bus["imu"] == bus:
        bits += frame_bits(DLC["imu"])
    if cfg.sensor_bus["magnet_grid"] == bus:
        bits += frame_bits(DLC["magnet_position"]) + frame_bits(DLC["magnet_heading"])
    bits += len(drives) * frame_bits(DLC["tpdo1"]) + busiest * frame_bits(DLC["tpdo2"])
    rpdo_bits = len(drives) * frame_bits(DLC["rpdo1"]) + frame_bits(DLC["heartbeat"])
    bitrate = cfg.buses[bus].bitrate
    return BusCycle(bus, bits / bitrate, rpdo_bits / bitrate)


def bus_loads(cfg: CanVehicleConfig, sample_rate: float, magnet_rate: float) -> list:
    """The load of every bus at ``sample_rate`` samples per second."""
    out = []
    heartbeat_per_sample = 1.0 / (cfg.heartbeat_period * sample_rate)
    master_per_sample = 1.0 / (cfg.master_heartbeat.period * sample_rate)
    magnet_per_sample = min(1.0, magnet_rate / sample_rate)
    for name, bus in cfg.buses.items():
        frames = [(1.0, DLC["sync"]), (master_per_sample, DLC["heartbeat"])]      # the bridge's own
        for _ in cfg.on_bus(name):
            frames += [(1.0, DLC["tpdo1"]), (1.0 / cfg.pdo.tpdo2_every_samples, DLC["tpdo2"]), (1.0, DLC["rpdo1"]),
                       (heartbeat_per_sample, DLC["heartbeat"])]
        if cfg.sensor_bus["imu"] == name:
            frames.append((1.0, DLC["imu"]))
        if cfg.sensor_bus["magnet_grid"] == name:
            frames += [(magnet_per_sample, DLC["magnet_position"]), (magnet_per_sample, DLC["magnet_heading"])]
        count = sum(n for n, _ in frames)
        bits = sum(n * frame_bits(dlc) for n, dlc in frames)
        out.append(BusLoad(name, bus.bitrate, count, bits, bits * sample_rate / bus.bitrate))
    return out


def check_budget(cfg: CanVehicleConfig, sample_rate: float, magnet_rate: float) -> list:
    """The loads, or BusBudgetError naming each bus above ``cfg.max_bus_load`` and each whose worst
    sample (answers and RPDOs, bus_cycle) does not fit in the sample period."""
    loads = bus_loads(cfg, sample_rate, magnet_rate)
    period = 1.0 / sample_rate
    over = [b for b in loads if b.load > cfg.max_bus_load]
    long = [c for c in bus_cycles(cfg) if c.answers_s + c.rpdos_s >= period]
    if over or long:
        remedies = ["raise the bitrate", f"lower the control rate ({sample_rate:g} Hz)"]
        names = {b.bus for b in over} | {c.bus for c in long}
        if any(len({d.kind for d in cfg.on_bus(name)}) == 2 for name in names):   # both kinds on one bus
            remedies.insert(0, "put the traction and steer drives on separate buses")
        said = []
        if over:
            said.append("; ".join(b.line() for b in over) + f": above the {100 * cfg.max_bus_load:.0f} % budget")
        if long:
            said.append("; ".join(c.line(period) for c in long) + ": the cycle does not fit in the sample")
        raise BusBudgetError("; ".join(said) + f" ({', or '.join(remedies)})")
    return loads
