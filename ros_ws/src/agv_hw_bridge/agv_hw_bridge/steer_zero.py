"""Measuring each steer's zero (no ROS): the position actual (0x6064) its drive reads while its
wheel points straight ahead, for ``zero_position_counts`` in the CAN configuration.

A steer motor's encoder does not read 0 with the wheel straight: where its zero lies depends on how
the motor was mounted on the gear. Without the right zero every steer angle the bridge publishes is
off by a constant, and the servos steer the wheel to an angle that is not the one the DIA asked for
(beyond the travel, the bridge refuses to start). The procedure: align each steered wheel straight
ahead (a straight edge along both wheels of an axle, or the vehicle's jig), then read each steer
drive's position actual by SDO, twice, 0.1 s apart, so that a wheel still moving is noticed. The
drives are only read: nothing is enabled and no PDO, SYNC or NMT command is sent, so it runs with
the drives powered, in any NMT state, without the bridge (which must not run meanwhile: one master
on the bus).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import canopen

from . import cia402
from .can_config import CanVehicleConfig, DriveConfig

STEADY_COUNTS = 16          # two readings further apart than this: the wheel moved between them
REREAD_S = 0.1              # [s] between the two readings of a drive


class SteerZeroError(RuntimeError):
    """A steer could not be read, or moved while it was; the message names it."""


@dataclass(frozen=True)
class SteerReading:
    drive: DriveConfig
    counts: int                     # position actual with the wheel straight: its zero_position_counts
    angle_now: float                # [rad] what the configuration's zero makes of it

    def said(self) -> str:
        d = self.drive
        return (f"{d.name} (node {d.node_id} on bus {d.bus}): position actual {self.counts} counts; with the "
                f"configuration's zero ({d.scaling.zero_counts}) it reads {math.degrees(self.angle_now):+.2f} deg")


def read_steer_zeros(networks: dict, cfg: CanVehicleConfig, sdo_timeout: float | None = None) -> list:
    """A SteerReading for each steer of ``cfg``, its drive on ``networks`` ({bus: connected
    canopen.Network}). SteerZeroError names a drive that does not answer or whose wheel moved."""
    readings = []
    for d in (d for d in cfg.drives if d.kind == "steer"):
        node = canopen.RemoteNode(d.node_id, str(cfg.eds_path))
        node.sdo.RESPONSE_TIMEOUT = sdo_timeout or cfg.sdo_timeout
        networks[d.bus].add_node(node)
        try:
            first = _position(node, d)
            time.sleep(REREAD_S)
            second = _position(node, d)
        finally:
            networks[d.bus].nodes.pop(d.node_id, None)
        if abs(second - first) > STEADY_COUNTS:
            raise SteerZeroError(f"{d.name} moved while it was read ({first} then {second} counts, {REREAD_S} s "
                                 "apart): hold the wheel straight and read again")
        readings.append(SteerReading(d, second, d.scaling.joint_angle(second)))
    return readings


def _position(node, d: DriveConfig) -> int:
    try:
        return int(node.sdo[cia402.OBJ_POSITION_ACTUAL].raw)
    except (canopen.SdoCommunicationError, canopen.SdoAbortedError) as exc:
        raise SteerZeroError(f"{d.name} (node {d.node_id} on bus {d.bus}) does not answer SDO (position actual "
                             f"0x6064): {exc}") from exc


def with_zeros(readings: list):
    """A change for can_config.write_changed_config: each read steer's ``zero_position_counts``."""
    def change(raw: dict) -> None:
        for r in readings:
            raw["drives"][r.drive.name]["zero_position_counts"] = r.counts
    return change


def yaml_lines(raw_drives: dict, readings: list) -> list:
    """The ``drives:`` entries of the read steers with their zeros, as the configuration writes them
    (one flow mapping a drive), to paste over the old ones."""
    out = []
    for r in readings:
        entry = dict(raw_drives[r.drive.name], zero_position_counts=r.counts)
        out.append(f"{r.drive.name}: {{" + ", ".join(f"{k}: {v}" for k, v in entry.items()) + "}")
    return out
