"""The vehicle's CAN configuration (no ROS): which drive is which node on which bus, the scaling of
the CiA 402 objects, the PDO COB-ids, the sensors' DBC. Loaded from one YAML (config/ats_agv_can.yaml)
and validated as a whole; the gear ratios and the torque limits come from the vehicle parameters
(agv_vehicle), so the bridge, the emulator and the rest of the stack share one set of numbers.

Units on the bus (CiA 402): position actual in encoder counts, velocity actual in counts per second,
target and actual torque in 1/1000 of the motor's rated torque. ``DriveScaling`` converts them to
the joint's SI values (wheel angle and speed, steer angle and rate, motor torque in N m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import yaml

from agv_common.wheels import WHEEL_ORDER
from agv_vehicle import VehicleParams
from agv_vehicle.limits import PlausibilityLimits

DRIVE_CLASSES = ("drive", "steer")            # the joint each class of motor turns: wheel spin, steer axis
CLASS_KEYS = {"drive": "traction", "steer": "steer"}   # their names in the YAML's drive_classes
DRIVE_NAMES = tuple(f"{cls}_{w}" for cls in DRIVE_CLASSES for w in WHEEL_ORDER)   # drive_1L .. steer_2R
SENSORS = ("imu", "magnet_grid")
PERMILLE = 1000.0
INT16_MAX = 32767
UINT16_MAX = 65535


class CanConfigError(ValueError):
    """The CAN configuration is inconsistent; the message names the key."""


@dataclass(frozen=True)
class BusConfig:
    name: str
    channel: str
    bitrate: int


@dataclass(frozen=True)
class DriveScaling:
    """SI <-> CiA 402 units of one drive: joint = direction * motor / gear, the joint's angle
    counted from ``zero_counts`` (a steer's position actual when its wheel points straight ahead)."""

    gear_ratio: float               # joint torque = gear * motor torque; motor angle = gear * joint angle
    encoder_counts_per_rev: int
    velocity_counts_per_rev: int
    rated_torque: float             # [N m] motor
    torque_limit: float             # [N m] motor (the vehicle parameters)
    direction: int                  # +1 or -1
    zero_counts: int = 0            # position actual (0x6064) at the joint's zero
    angle_limit: float = math.inf   # [rad] a steer beyond this is implausible (its travel + margin)

    def joint_angle(self, counts: float) -> float:
        """The joint angle of a position actual (unwrapped across the counter's roll-over)."""
        return self.direction * (counts - self.zero_counts) * 2.0 * math.pi / (self.encoder_counts_per_rev *
                                                                                self.gear_ratio)

    def joint_rate(self, counts_per_s: int) -> float:
        return self.direction * counts_per_s * 2.0 * math.pi / (self.velocity_counts_per_rev * self.gear_ratio)

    def position_counts(self, joint_angle: float) -> int:
        """Position actual of a joint angle, wrapped into INTEGER32 as a drive's counter wraps."""
        motor_revs = self.direction * float(joint_angle) * self.gear_ratio / (2.0 * math.pi)
        counts = int(round(motor_revs * self.encoder_counts_per_rev)) + self.zero_counts
        return (counts + 2**31) % 2**32 - 2**31

    def velocity_counts(self, joint_rate: float) -> int:
        motor_revs_per_s = self.direction * float(joint_rate) * self.gear_ratio / (2.0 * math.pi)
        return int(round(motor_revs_per_s * self.velocity_counts_per_rev))

    def torque_permille(self, motor_torque: float) -> int:
        """Target torque (0x6071) of a motor torque in the joint's sense [N m]."""
        value = int(round(self.direction * float(motor_torque) / self.rated_torque * PERMILLE))
        return max(-INT16_MAX, min(INT16_MAX, value))

    def motor_torque(self, permille: int) -> float:
        """Motor torque in the joint's sense [N m] of a torque object (0x6071, 0x6077)."""
        return self.direction * permille * self.rated_torque / PERMILLE

    def max_torque_permille(self) -> int:
        """The drive's max torque (0x6072) of the motor's torque limit: per mille of the rated torque,
        rounded up so that the limit itself is reachable."""
        return min(UINT16_MAX, int(math.ceil(self.torque_limit / self.rated_torque * PERMILLE - 1e-9)))


@dataclass(frozen=True)
class DriveConfig:
    name: str                       # drive_1L .. steer_2R
    kind: str                       # "drive" (traction) or "steer"
    wheel: int                      # index in the wheel order 1L 1R 2L 2R
    node_id: int
    bus: str
    scaling: DriveScaling


SYNC_COUNTER_OVERFLOW = 240             # the SYNC counter runs 1..240 (CiA 301, 0x1019)


def tpdo_due(counter: int | None, every: int, start: int) -> bool:
    """A synchronous TPDO of transmission type ``every`` and SYNC start value ``start`` goes out
    with the SYNC carrying ``counter``: on the SYNC whose counter is the start value, then on every
    ``every``-th. Type 1, no start value (0) or a SYNC without a counter: on every SYNC."""
    return every <= 1 or not start or counter is None or (counter - start) % every == 0


@dataclass(frozen=True)
class PdoIds:
    tpdo1_cob_base: int
    tpdo2_cob_base: int
    rpdo1_cob_base: int
    tpdo2_every_samples: int = 1        # TPDO2 (statusword + torque actual) on every n-th SYNC


@dataclass(frozen=True)
class MasterHeartbeat:
    """The bridge's own heartbeat (0x700 + ``node_id``, every ``period``), which each drive watches
    (its consumer heartbeat time 0x1016): a drive that hears none for ``consumer_time`` stops by
    itself (abort connection, 0x6007 = 3: quick stop) and sends EMCY 0x8130. ``consumer_time`` 0:
    the drives are not told to watch (drives with a watchdog of their own)."""
    node_id: int
    period: float
    consumer_time: float


@dataclass(frozen=True)
class CanVehicleConfig:
    buses: dict                     # name -> BusConfig
    drives: tuple                   # DriveConfig in DRIVE_NAMES order
    pdo: PdoIds
    sync_cob_id: int
    heartbeat_period: float
    sdo_timeout: float
    state_timeout: float
    pre_mapped: bool
    max_bus_load: float
    eds_path: Path
    dbc_path: Path
    sensor_bus: dict                # sensor -> bus name
    master_heartbeat: MasterHeartbeat

    def drive(self, name: str) -> DriveConfig:
        for d in self.drives:
            if d.name == name:
                return d
        raise CanConfigError(f"no drive '{name}' (drives: {', '.join(DRIVE_NAMES)})")

    def on_bus(self, bus: str) -> tuple:
        return tuple(d for d in self.drives if d.bus == bus)

    def place_on_bus(self, drive: DriveConfig) -> int:
        """The drive's place among the drives of its bus (0, 1, ...)."""
        return self.on_bus(drive.bus).index(drive)

    def tpdo2_start_value(self, drive: DriveConfig) -> int:
        """The SYNC start value of the drive's TPDO2 (every ``tpdo2_every_samples``-th SYNC): the
        drives of a bus take turns, each on a SYNC of its own, so every sample carries the same
        share of statuswords rather than all of them on one SYNC in four (that sample's answers
        then take longest: 8 frames more on each bus, and on udp_multicast some 0.25 ms more)."""
        return 1 + self.place_on_bus(drive) % self.pdo.tpdo2_every_samples

    def with_channels(self, channels: dict) -> "CanVehicleConfig":
        """The same configuration on other channels ({bus name: channel})."""
        buses = dict(self.buses)
        for name, channel in channels.items():
            if name not in buses:
                raise CanConfigError(f"no bus '{name}' to put on channel '{channel}' (buses: {', '.join(buses)})")
            buses[name] = BusConfig(name, str(channel), buses[name].bitrate)
        return replace(self, buses=buses)


def default_config_path() -> Path:
    """The installed config/ats_agv_can.yaml (the source tree's when not installed)."""
    from agv_common.paths import find_installed
    found = find_installed("share/agv_hw_bridge/config/ats_agv_can.yaml")
    return Path(found) if found else Path(__file__).resolve().parent.parent / "config" / "ats_agv_can.yaml"


def _number(raw: dict, key: str, where: str, lo: float, hi: float, integer: bool = False):
    if key not in raw:
        raise CanConfigError(f"{where}: '{key}' is missing")
    value = raw[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (integer and not isinstance(value, int)):
        raise CanConfigError(f"{where}: '{key}' = {value!r} must be {'an integer' if integer else 'a number'}")
    if not (math.isfinite(value) and lo <= value <= hi):
        raise CanConfigError(f"{where}: '{key}' = {value} must be within [{lo}, {hi}]")
    return value


def _whole_ms(key: str, seconds: float, obj: str) -> float:
    """``seconds``, or CanConfigError when the drives' ``obj`` (in ms) cannot hold it."""
    if abs(seconds * 1000.0 - round(seconds * 1000.0)) > 1e-9:
        raise CanConfigError(f"{key} {seconds} s must be whole milliseconds ({obj})")
    return seconds


def config_files_problem(bridge_params: str, emulator_params: str | None, emulator: bool) -> str | None:
    """What is wrong with a bring-up tool's ``--bridge-params`` / ``--emulator-params`` (None:
    nothing): a file that is not there, or the emulator's configuration without an emulator."""
    for name, value in (("--bridge-params", bridge_params), ("--emulator-params", emulator_params)):
        if value and not Path(value).is_file():
            return f"{name} {value}: no such file"
    if emulator_params is not None and not emulator:
        return "--emulator-params needs the emulator (not --no-emulator)"
    return None


def write_changed_config(path: str | Path, change, source: str | Path | None = None) -> str:
    """Write the CAN configuration ``source`` (None: the package's) with ``change(raw mapping)``
    applied to ``path``, its EDS and DBC named by absolute path (they stay where they were); the
    comments are not kept. Returns the path as a string."""
    source = Path(source) if source else default_config_path()
    raw = yaml.safe_load(source.read_text())
    change(raw)
    for key in ("eds", "dbc"):
        raw[key] = str((source.parent / raw[key]).resolve())
    Path(path).write_text(yaml.safe_dump(raw, sort_keys=False))
    return str(path)


def load_can_config(path: str | Path | None, vehicle: VehicleParams) -> CanVehicleConfig:
    """The validated configuration of ``path`` (None: the default), with the vehicle's gear
    ratios and motor torque limits; CanConfigError names what is wrong."""
    path = Path(path) if path else default_config_path()
    try:
        raw = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise CanConfigError(f"cannot read the CAN configuration {path}: {exc}") from exc
    if not isinstance(raw, dict):
        raise CanConfigError(f"{path}: not a mapping")
    for key in ("buses", "drive_classes", "drives", "pdo", "sensors"):
        if not isinstance(raw.get(key), dict):
            raise CanConfigError(f"{path}: '{key}' must be a mapping")
    buses = {}
    for name, b in raw["buses"].items():
        if not isinstance(b, dict) or not str(b.get("channel", "")):
            raise CanConfigError(f"bus '{name}': needs a 'channel'")
        buses[name] = BusConfig(str(name), str(b["channel"]), int(_number(b, "bitrate", f"bus '{name}'", 10_000,
                                                                          1_000_000, True)))
    gear = {"drive": vehicle.drive.gear_ratio, "steer": vehicle.steer.gear_ratio}
    limit = {"drive": vehicle.drive.motor_torque_limit, "steer": vehicle.steer.motor_torque_limit}
    # a steer's angle beyond its travel is implausible, as the stack's input checks have it
    angle_limit = {"drive": math.inf, "steer": PlausibilityLimits.from_params(vehicle).steer_angle}
    classes = {}
    for kind, key in CLASS_KEYS.items():
        c = raw["drive_classes"].get(key)
        if not isinstance(c, dict):
            raise CanConfigError(f"drive_classes: '{key}' is missing")
        where = f"drive_classes.{key}"
        classes[kind] = dict(
            encoder_counts_per_rev=int(_number(c, "encoder_counts_per_rev", where, 1, 2**30, True)),
            velocity_counts_per_rev=int(_number(c, "velocity_counts_per_rev", where, 1, 2**30, True)),
            rated_torque=float(_number(c, "rated_torque", where, 1e-3, 1e4)))
        if limit[kind] / classes[kind]["rated_torque"] * PERMILLE > INT16_MAX:
            raise CanConfigError(f"{where}: the motor limit {limit[kind]:.4g} N m is beyond the target torque "
                                 f"range at rated torque {classes[kind]['rated_torque']} N m")
    unknown = set(raw["drives"]) - set(DRIVE_NAMES)
    missing = set(DRIVE_NAMES) - set(raw["drives"])
    if unknown or missing:
        raise CanConfigError(f"drives: unknown {sorted(unknown)}, missing {sorted(missing)} (want {', '.join(DRIVE_NAMES)})")
    drives, ids = [], {}
    for name in DRIVE_NAMES:
        d = raw["drives"][name]
        where = f"drives.{name}"
        if not isinstance(d, dict):
            raise CanConfigError(f"{where}: must be a mapping")
        node_id = int(_number(d, "node_id", where, 1, 127, True))
        bus = d.get("bus")
        if bus not in buses:
            raise CanConfigError(f"{where}: bus '{bus}' is not one of {', '.join(buses)}")
        if (bus, node_id) in ids:
            raise CanConfigError(f"{where}: node id {node_id} on bus '{bus}' is taken by {ids[(bus, node_id)]}")
        ids[(bus, node_id)] = name
        direction = d.get("direction")
        if direction not in (1, -1):
            raise CanConfigError(f"{where}: direction must be 1 or -1, got {direction!r}")
        kind, wheel = name.split("_")
        zero = 0
        if "zero_position_counts" in d:
            if kind != "steer":
                raise CanConfigError(f"{where}: 'zero_position_counts' is a steer's (a wheel's angle has no zero)")
            zero = int(_number(d, "zero_position_counts", where, -2**31, 2**31 - 1, True))
        drives.append(DriveConfig(name, kind, WHEEL_ORDER.index(wheel), node_id, bus,
                                  DriveScaling(gear_ratio=gear[kind], torque_limit=limit[kind], direction=direction,
                                               zero_counts=zero, angle_limit=angle_limit[kind], **classes[kind])))
    every = int(_number(raw["pdo"], "tpdo2_every_samples", "pdo", 1, SYNC_COUNTER_OVERFLOW, True)) \
        if "tpdo2_every_samples" in raw["pdo"] else 1
    if SYNC_COUNTER_OVERFLOW % every:
        raise CanConfigError(f"pdo: 'tpdo2_every_samples' = {every} must divide the SYNC counter's "
                             f"{SYNC_COUNTER_OVERFLOW} (the same samples every lap of the counter)")
    pdo = PdoIds(**{k: int(_number(raw["pdo"], k, "pdo", 0x180, 0x57F, True))
                    for k in ("tpdo1_cob_base", "tpdo2_cob_base", "rpdo1_cob_base")}, tpdo2_every_samples=every)
    sensor_bus = {}
    for sensor in SENSORS:
        bus = raw["sensors"].get(sensor)
        if bus not in buses:
            raise CanConfigError(f"sensors.{sensor}: bus '{bus}' is not one of {', '.join(buses)}")
        sensor_bus[sensor] = bus
    heartbeat = _whole_ms("heartbeat_period", float(_number(raw, "heartbeat_period", "ats_agv_can", 0.001, 10.0)),
                          "0x1017")
    master = raw.get("master_heartbeat")
    if not isinstance(master, dict):
        raise CanConfigError("ats_agv_can: 'master_heartbeat' (node_id, period, consumer_time) is missing")
    master = MasterHeartbeat(node_id=int(_number(master, "node_id", "master_heartbeat", 1, 127, True)),
                             period=float(_number(master, "period", "master_heartbeat", 0.001, 1.0)),
                             consumer_time=float(_number(master, "consumer_time", "master_heartbeat", 0.0, 10.0)))
    if master.node_id in {d.node_id for d in drives}:
        raise CanConfigError(f"master_heartbeat.node_id {master.node_id} is a drive's node id")
    for what, t in (("period", master.period), ("consumer_time", master.consumer_time)):
        _whole_ms(f"master_heartbeat.{what}", t, "0x1016")
    if master.consumer_time and master.consumer_time < 2 * master.period:
        raise CanConfigError(f"master_heartbeat.consumer_time {master.consumer_time} s must be 0 or at least two "
                             f"periods ({2 * master.period} s): one late heartbeat would stop the drives")
    cfg = CanVehicleConfig(
        buses=buses, drives=tuple(drives), pdo=pdo, master_heartbeat=master,
        sync_cob_id=int(_number(raw, "sync_cob_id", "ats_agv_can", 0x01, 0x7FF, True)),
        heartbeat_period=heartbeat,
        sdo_timeout=float(_number(raw, "sdo_timeout", "ats_agv_can", 0.01, 10.0)),
        state_timeout=float(_number(raw, "state_timeout", "ats_agv_can", 0.01, 30.0)),
        pre_mapped=bool(raw.get("pre_mapped", False)),
        max_bus_load=float(_number(raw, "max_bus_load", "ats_agv_can", 0.05, 1.0)),
        eds_path=(path.parent / str(raw.get("eds", ""))).resolve(),
        dbc_path=(path.parent / str(raw.get("dbc", ""))).resolve(),
        sensor_bus=sensor_bus)
    for what, file in (("eds", cfg.eds_path), ("dbc", cfg.dbc_path)):
        if not file.is_file():
            raise CanConfigError(f"'{what}': {file} does not exist")
    return cfg
