"""The CAN bus budget of one control sample (no ROS): the frames each bus carries per sample and the
share of the bus they take at its bitrate, with the worst-case bit stuffing of a CAN 2.0A frame.

A classic data frame with an 11-bit identifier and n data bytes is 44 + 8 n bits, of which
34 + 8 n are subject to stuffing (at most one stuff bit per 4 after the first), plus the 3-bit
interframe space: 47 + 8 n + floor((34 + 8 n - 1) / 4) bits (n = 8: 135 bits).
"""

from __future__ import annotations

from dataclasses import dataclass

from .can_config import CanVehicleConfig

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


class BusBudgetError(ValueError):
    pass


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
    """The loads, or BusBudgetError naming each bus above ``cfg.max_bus_load``."""
    loads = bus_loads(cfg, sample_rate, magnet_rate)
    over = [b for b in loads if b.load > cfg.max_bus_load]
    if over:
        remedies = ["raise the bitrate", f"lower the control rate ({sample_rate:g} Hz)"]
        if any(len({d.kind for d in cfg.on_bus(b.bus)}) == 2 for b in over):   # both kinds on one bus
            remedies.insert(0, "put the traction and steer drives on separate buses")
        raise BusBudgetError("; ".join(b.line() for b in over) + f": above the {100 * cfg.max_bus_load:.0f} % "
                             f"budget ({', or '.join(remedies)})")
    return loads
