"""The hardware bridge's core (no ROS): the CANopen master of the vehicle's eight CiA 402 drives and
the reader of its sensor frames, with the safety behaviour of a vehicle stack.

Start-up (``bring_up``): every drive is checked (device type, rated torque against the
configuration), its PDOs are mapped by SDO (unless the configuration says pre-mapped), it is put
in cyclic synchronous torque mode with its heartbeat on, started (NMT) and taken through the CiA
402 state machine to OPERATION ENABLED; a drive that does not come up is named in the error.

Each sample: ``begin_sample`` sends the SYNC on every bus; the drives answer with their TPDOs
(position, velocity, statusword) and the sensor units with their frames; ``collect`` waits for
them and returns the sample (a missing answer is counted and stands in with the previous value for
at most ``PAPER_SAMPLES`` samples, then the joint state is withheld); ``command`` takes the control
chain's answer and writes the RPDOs (controlword + target torque).

What bad input and faults get:
- a command that is stale (none for more than ``stale_samples``), non-finite, of the wrong length,
  outside the motor limits or of an unknown mode: not written; quick stop; an error naming it;
- a drive in fault (EMCY or statusword), a drive that leaves OPERATION ENABLED without one (its
  enable input or safe torque off: it is told to enable and its statusword says otherwise for
  longer than ``state_timeout``), a drive whose heartbeat says it is not OPERATIONAL (it booted
  again: its PDOs are off), a heartbeat missed for 3 periods, a bus that failed (bus-off, an
  error-passive or overflowing controller, no acknowledgement, a failed send: the error frames
  that agv_hw_bridge.can_errors says stop): every drive to quick stop in the same sample, and the
  stop is **latched**: MODE_RUN commands do not release it, ``reset`` does once the cause has
  cleared;
- an error frame of a disturbance the bus recovered from (a bit error the controller retransmitted
  over, the warning level): counted (``bus_disturbances``) and said, no stop.
"""

from __future__ import annotations

import logging
import math
import sys
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import can
import canopen
import cantools
import numpy as np

from agv_common.latency import LatencyRecorder, SampleTimeline

from . import cia402
from .buses import BusReader
from .can_errors import classify
from .can_peer import talking_to
from .can_config import SYNC_COUNTER_OVERFLOW, CanVehicleConfig, DriveConfig, tpdo_due
from .pdo_codec import PdoCodec, PdoCodecError

log = logging.getLogger("agv_hw_bridge")

PAPER_SAMPLES = 2                 # a missing drive answer stands in with the previous value this long
HEARTBEAT_PERIODS = 3             # heartbeats missed before the stop is latched
NMT_OPERATIONAL = 5               # the heartbeat's state byte of an operational node
EMCY_MEANING = {0x8130: "it lost the bridge's heartbeat and stopped by itself",   # CiA 301 life guard / heartbeat
                0x2310: "drive fault: overcurrent", 0x8110: "CAN overrun", 0x8120: "CAN error passive",
                0x8140: "recovered from bus-off"}
REENABLE_S = 0.025                # QUICK STOP ACTIVE to OPERATION ENABLED takes a drive at most this
MODE_RUN, MODE_HOLD = 0, 1        # agv_msgs/ActuatorCommand modes
NOTIFIER_CYCLE_S = 0.1            # a bus's receive thread looks up this often: it stops within it


def where_thread_is(ident: int | None, frames: int = 4) -> str:
    """The innermost ``frames`` Python frames of thread ``ident`` as "file:line in function",
    innermost first, each called from the next (what a stalled cycle is doing when its stall is
    found)."""
    frame = sys._current_frames().get(ident) if ident is not None else None
    if frame is None:
        return "not known (no such thread)"
    stack = traceback.extract_stack(frame)[-frames:]
    return " <- ".join(f"{Path(f.filename).name}:{f.lineno} in {f.name}" for f in reversed(stack))


class BringUpError(RuntimeError):
    """A drive did not come up; the message names it."""


def nmt_said(state: int, rebooted: bool) -> str:
    """What a drive's heartbeats said, in words (``state`` the last one's state byte)."""
    if rebooted:
        return "booted again (its boot-up frame)"
    return f"its heartbeat says {canopen.nmt.NMT_STATES.get(state, f'state {state}')}"


@dataclass
class DriveLink:
    """The bridge's view of one drive."""

    cfg: DriveConfig
    node: canopen.RemoteNode
    position_counts: int | None = None
    velocity_counts: int | None = None
    statusword: int | None = None
    tpdos: dict = field(default_factory=dict)      # TPDO number -> PdoCodec of its mapping
    tpdo_every: dict = field(default_factory=dict)  # TPDO number -> (every n-th SYNC, SYNC start value)
    expected: set = field(default_factory=set)     # the TPDOs due in the current sample
    rpdo: PdoCodec | None = None
    answered: set = field(default_factory=set)     # the TPDOs of the current sample that came
    status_fresh: bool = False                     # the statusword came in the current sample
    missing_run: int = 0                  # consecutive samples without its answer
    missing_total: int = 0
    last_missing_k: int | None = None     # the last sample it did not answer
    last_heartbeat_sample: int | None = None
    nmt_state: int | None = None          # what its heartbeat says, since the drives started
    rebooted: bool = False                # its boot-up frame came since the drives started
    emcy: list = field(default_factory=list)
    unwrapped_counts: float | None = None  # the position counter unwrapped across INT32 roll-over
    controlword: int | None = None        # the controlword written last
    enabled_by: int = 0                   # told to enable: the sample it must show OPERATION ENABLED by

    @property
    def answered_all(self) -> bool:
        """Every TPDO due in the current sample came."""
        return self.expected <= self.answered

    @property
    def not_operational(self) -> bool:
        """It booted again, or its heartbeat says a state other than OPERATIONAL (its PDOs are off)."""
        return self.rebooted or self.nmt_state not in (None, NMT_OPERATIONAL)

    def due(self, counter: int) -> set:
        """The TPDOs the drive sends on the SYNC with ``counter``."""
        return {n for n, (every, start) in self.tpdo_every.items() if tpdo_due(counter, every, start)}


LEVEL_OK, LEVEL_WARN, LEVEL_ERROR = 0, 1, 2      # the levels of diagnostic_msgs/DiagnosticStatus


@dataclass(frozen=True)
class DriveStatus:
    """One drive's diagnostic status (agv_hw_bridge.bridge.HardwareBridge.drive_statuses)."""
    drive: str
    hardware_id: str                      # where it is: "traction bus, node 1"
    level: int                            # LEVEL_OK / LEVEL_WARN / LEVEL_ERROR
    message: str
    values: dict


@dataclass(frozen=True)
class JointSample:
    stamp_ns: int
    wheel_angle: np.ndarray
    omega: np.ndarray
    delta: np.ndarray
    delta_rate: np.ndarray
    papered: tuple                        # the drives whose value stands in from an earlier sample


@dataclass(frozen=True)
class SensorFrames:
    imu: tuple | None                     # (yaw rate, ax, ay)
    magnet: tuple | None                  # (x, y, psi)


class _ErrorFrames(can.Listener):
    def __init__(self, bridge: "HardwareBridge", bus: str):
        self.bridge, self.bus = bridge, bus

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            frame = classify(msg.arbitration_id, msg.data)
            if frame.stop:
                self.bridge.on_bus_error(self.bus, frame.what)
            else:
                self.bridge.on_bus_disturbance(self.bus, frame.what)

    def stop(self) -> None:
        pass


class HardwareBridge:
    def __init__(self, cfg: CanVehicleConfig, buses: dict, sample_time: float, stale_samples: int = 4):
        self.cfg = cfg
        self.dt_ns = int(round(sample_time * 1e9))
        self.stale_samples = stale_samples
        self.db = cantools.database.load_file(str(cfg.dbc_path))
        self.msg_imu = self.db.get_message_by_name("Imu")
        self.msg_pos = self.db.get_message_by_name("MagnetGridPosition")
        self.msg_heading = self.db.get_message_by_name("MagnetGridHeading")
        self.cond = threading.Condition()
        self.networks = {}
        for name, bus in buses.items():
            net = canopen.Network(bus)
            net.NOTIFIER_CYCLE = NOTIFIER_CYCLE_S
            net.listeners.append(_ErrorFrames(self, name))
            self.networks[name] = net
        self.links = []
        for d in cfg.drives:
            node = canopen.RemoteNode(d.node_id, str(cfg.eds_path))
            node.sdo.RESPONSE_TIMEOUT = cfg.sdo_timeout
            self.networks[d.bus].add_node(node)
            self.links.append(DriveLink(d, node))
        self.heartbeat_samples = max(1, int(round(cfg.heartbeat_period / sample_time)))
        # A drive told to enable gets this long to show OPERATION ENABLED: state_timeout when it is
        # switched on (a real drive releasing its brake takes tens of ms), REENABLE_S back from
        # QUICK STOP ACTIVE (its power stage stayed on). After that, any other state is a drive
        # that dropped out.
        self.enable_samples = max(1, int(math.ceil(cfg.state_timeout / sample_time)))
        self.reenable_samples = max(1, int(math.ceil(REENABLE_S / sample_time)))
        self.torque_limits = {link.cfg.kind: link.cfg.scaling.torque_limit for link in self.links}   # motor [N m]
        self.k = -1                               # the current sample
        self.imu = None
        self.magnet_position = None
        self.magnet = None
        self.latched: str | None = None           # the cause of a latched stop
        self.latched_at_ns: int | None = None
        self.bus_errors: dict = {}                # bus -> (sample, what) of its last error
        self.bus_disturbed: dict = {}             # bus -> (sample, what) of its last recovered error
        self.stop_reason: str | None = None       # an unlatched quick stop (bad or missing commands)
        self.last_command_k: int | None = None
        self.enabling: list = []                  # controlwords still to send after a reset
        self.counts = dict(samples=0, commands=0, rejected=0, stale=0, missing_answers=0, withheld=0,
                           missing_imu=0, quick_stops=0, latches=0, bus_errors=0, emcy=0, bad_frames=0,
                           late=0,                # late: written after the SYNC of the next sample
                           overruns=0,            # realtime: sample slots that passed without a SYNC
                           missing_magnet=0,      # magnet-grid fixes with a frame lost: not published
                           bus_disturbances=0)    # error frames of errors the bus recovered from
        self.last_imu = None
        self.imu_missing_run = 0
        self.withheld_because: tuple = ()           # collect(): the drives whose answers the joint state lacks
        self.last_command_stamp_ns: int | None = None
        self.latency = LatencyRecorder()           # SYNC to the command of its sample written [s]
        self.timeline: SampleTimeline | None = None    # realtime, when asked for: per sample, for a plot
        self.rpdo_log: list | None = None         # tests: every (sample, drive, controlword, permille) written
        # The bridge's own heartbeat, which the drives watch (cfg.master_heartbeat): sent by a thread
        # of its own, so a lockstep wait for the chain is no silence; with ``master_stall_s`` set
        # (realtime) it stops once the cycle has sent no SYNC for that long, so a hung cycle stops
        # the drives too, not only a dead process.
        self.master_stall_s: float | None = None
        self.last_sync_wall: float | None = None
        self.cycle_thread: int | None = None       # the thread that sends the SYNC (where a stall is)
        self.master_heartbeats = 0
        self.master_heartbeats_withheld = 0
        self._master_stop = threading.Event()
        self._master_thread: threading.Thread | None = None
        self.reader: BusReader | None = None      # after bring-up: the buses read in the cycle's thread
        self.subscribe_sensors()

    # --- start-up -------------------------------------------------------------------------------
    def connect(self) -> None:
        for net in self.networks.values():
            net.connect()

    def disconnect(self) -> None:
        """Stop the heartbeat and receiving, and close the buses."""
        self.stop_master_heartbeat()
        for net in self.networks.values():
            net.disconnect()

    def start_master_heartbeat(self) -> None:
        """Send the bridge's heartbeat (OPERATIONAL) on every bus every ``master_heartbeat.period``
        until ``stop_master_heartbeat``."""
        if self._master_thread is not None:
            return
        hb = self.cfg.master_heartbeat
        self._master_stop.clear()

        def beat():
            next_t = time.monotonic()
            withholding = False
            while not self._master_stop.wait(max(0.0, next_t - time.monotonic())):
                now = time.monotonic()
                next_t = max(next_t + hb.period, now)      # after a stall of its own: on, no burst
                stalled = self.master_stall_s is not None and self.last_sync_wall is not None and \
                    now - self.last_sync_wall > self.master_stall_s
                if stalled:
                    if not withholding:
                        log.error("the cycle sent no SYNC for %.3f s: the bridge's heartbeat is withheld and "
                                  "the drives stop by themselves; the cycle is at: %s", now - self.last_sync_wall,
                                  where_thread_is(self.cycle_thread))
                    withholding = True
                    self.master_heartbeats_withheld += 1
                    continue
                withholding = False
                for name in self.networks:
                    self.send(name, 0x700 + hb.node_id, bytes([NMT_OPERATIONAL]))
                self.master_heartbeats += 1
        self._master_thread = threading.Thread(target=beat, name="master-heartbeat", daemon=True)
        self._master_thread.start()

    def stop_master_heartbeat(self) -> None:
        self._master_stop.set()
        if self._master_thread is not None:
            self._master_thread.join(timeout=1.0)
            self._master_thread = None

    def bring_up(self) -> list:
        """Configure and enable every drive; returns the lines said. BringUpError names a drive that
        does not answer, is not a CiA 402 drive, is scaled differently, or does not reach a state."""
        said = []
        self.start_master_heartbeat()              # before a drive is told to watch it
        for net in self.networks.values():
            net.nmt.state = "PRE-OPERATIONAL"      # broadcast: configuration is by SDO
        for link in self.links:
            said.append(self.configure(link))
        for net in self.networks.values():
            net.nmt.state = "OPERATIONAL"          # broadcast: PDOs on
        for link in self.links:
            self.enable(link)
        for link in self.links:
            link.nmt_state, link.rebooted = None, False   # a heartbeat from before the start said PRE-OPERATIONAL
        said.append(f"{len(self.links)} drives in OPERATION ENABLED (cyclic synchronous torque)")
        self.reader = BusReader.take_over(self.networks, lambda bus, exc: self.on_bus_error(bus, f"receive failed: {exc}"))
        said.append("buses read in the cycle's thread" if self.reader else
                    "buses read by receive threads (a bus without a file descriptor)")
        return said

    def _sdo(self, link: DriveLink, what: str, action):
        try:
            with talking_to(self.where(link)):         # canopen's own lines about it name the drive
                return action()
        except canopen.SdoCommunicationError as exc:
            raise BringUpError(f"{self.where(link)} does not answer SDO ({what}): {exc}") from exc
        except canopen.SdoAbortedError as exc:
            raise BringUpError(f"{self.where(link)} refused {what}: {exc}") from exc

    def _set_object(self, link: DriveLink, index: int, what: str, value: int, why: str,
                    will_do=lambda held, value: held == value) -> int | None:
        """Write ``value`` to the drive's ``index`` by SDO; None when written. A drive that refuses
        the write (some keep these objects read-only) is accepted when what it holds ``will_do``
        (by default: it holds ``value``), and what it holds is returned; otherwise BringUpError
        names the drive, the object, what it holds and ``why`` it matters."""
        sdo = link.node.sdo
        try:
            with talking_to(self.where(link)):
                sdo[index].raw = value
            return None
        except canopen.SdoCommunicationError as exc:
            raise BringUpError(f"{self.where(link)} does not answer SDO ({what} 0x{index:04X}): {exc}") from exc
        except canopen.SdoAbortedError as exc:
            refused = exc
        held = self._sdo(link, f"{what} 0x{index:04X}", lambda: sdo[index].raw)
        if not will_do(held, value):
            raise BringUpError(f"{self.where(link)} refused {what} 0x{index:04X} = {value} ({refused}) and holds "
                               f"{held}: {why}; set it with the drive's own tool")
        return held

    def where(self, link: DriveLink) -> str:
        return f"{link.cfg.name} (node {link.cfg.node_id} on bus {link.cfg.bus})"

    def configure(self, link: DriveLink) -> str:
        sdo, cfg, pdo = link.node.sdo, link.cfg, self.cfg.pdo
        device = self._sdo(link, "device type 0x1000", lambda: sdo[0x1000].raw)
        if device & 0xFFFF != 402:
            raise BringUpError(f"{self.where(link)} is not a CiA 402 drive (device type 0x{device:08X})")
        rated = self._sdo(link, "motor rated torque 0x6076", lambda: sdo[0x6076].raw) / 1000.0
        if not math.isclose(rated, cfg.scaling.rated_torque, rel_tol=1e-6):
            raise BringUpError(f"{self.where(link)} has a rated torque of {rated} N m, the configuration says "
                               f"{cfg.scaling.rated_torque} N m (the torque scaling would be wrong)")
        node = link.node
        if self.cfg.pre_mapped:
            node.tpdo.read(from_od=True)
            node.rpdo.read(from_od=True)
            node.tpdo[1].cob_id, node.tpdo[2].cob_id = pdo.tpdo1_cob_base + cfg.node_id, pdo.tpdo2_cob_base + cfg.node_id
            node.rpdo[1].cob_id = pdo.rpdo1_cob_base + cfg.node_id
            for p in (node.tpdo[1], node.tpdo[2]):
                p.subscribe()
        else:
            def save_mapping():
                node.tpdo.read(from_od=True)
                node.rpdo.read(from_od=True)
                for pdo_map, cob, objects in (
                        (node.tpdo[1], pdo.tpdo1_cob_base, (cia402.OBJ_POSITION_ACTUAL, cia402.OBJ_VELOCITY_ACTUAL)),
                        (node.tpdo[2], pdo.tpdo2_cob_base, (cia402.OBJ_STATUSWORD, cia402.OBJ_TORQUE_ACTUAL)),
                        (node.rpdo[1], pdo.rpdo1_cob_base, (cia402.OBJ_CONTROLWORD, cia402.OBJ_TARGET_TORQUE))):
                    pdo_map.clear()
                    for index in objects:
                        pdo_map.add_variable(index)
                    pdo_map.cob_id, pdo_map.trans_type, pdo_map.enabled = cob + cfg.node_id, 1, True
                    if pdo_map is node.tpdo[2]:       # the statusword: every n-th SYNC, the drives of a bus in turn
                        pdo_map.trans_type = pdo.tpdo2_every_samples
                        pdo_map.sync_start_value = self.cfg.tpdo2_start_value(cfg)
                    pdo_map.save()
            self._sdo(link, "the PDO mapping", save_mapping)
        self.compile_pdos(link)
        node.emcy.add_callback(lambda entry, link=link: self.on_emcy(link, entry))
        node.nmt.add_heartbeat_callback(lambda state, link=link: self.on_heartbeat(link, state))
        self._sdo(link, "modes of operation 0x6060", lambda: setattr(sdo[0x6060], "raw", cia402.MODE_CYCLIC_SYNC_TORQUE))
        # What the drive does by itself when the bridge falls silent or its bus goes off: the
        # drives' own quick stop is the stack's last line (a dead or hung bridge), so it is set
        # here, not left to the drive's factory value (often 0, no action: the last torque stays).
        self._set_object(link, cia402.OBJ_ABORT_CONNECTION_OPTION, "abort connection option code",
                         cia402.ABORT_QUICK_STOP, "a drive that loses the bridge must quick-stop by itself")
        self._set_object(link, cia402.OBJ_QUICK_STOP_OPTION, "quick stop option code", cia402.QUICK_STOP_STAY,
                         "a quick stop must ramp down and stay in QUICK STOP ACTIVE, which the bridge resets from")
        # The motor's torque limit of the vehicle parameters in the drive too: the bridge refuses a
        # command beyond it, and the drive would cap one that got through. A drive whose own limit
        # is fixed is taken when that limit is no lower (the bridge's check is then the only cap,
        # which is said); a lower one would cut torque the DIA counts on.
        own_limit = self._set_object(
            link, cia402.OBJ_MAX_TORQUE, "max torque", cfg.scaling.max_torque_permille(),
            f"its motor would be capped below the vehicle parameters' {cfg.scaling.torque_limit} N m, which the "
            "DIA counts on", will_do=lambda held, value: held >= value)
        self._sdo(link, "heartbeat time 0x1017",
                  lambda: setattr(sdo[0x1017], "raw", int(round(self.cfg.heartbeat_period * 1000))))
        master = self.cfg.master_heartbeat
        if master.consumer_time > 0:
            entry = (master.node_id << 16) | int(round(master.consumer_time * 1000))
            self._sdo(link, "consumer heartbeat time 0x1016 (the bridge's heartbeat, node "
                      f"{master.node_id}; set master_heartbeat.consumer_time 0 for a drive without one)",
                      lambda: setattr(sdo[0x1016][1], "raw", entry))
        said = f"{self.where(link)}: CiA 402, rated torque {rated} N m, PDOs " + \
            ("pre-mapped" if self.cfg.pre_mapped else "mapped by SDO")
        if own_limit is not None and own_limit != cfg.scaling.max_torque_permille():
            log.warning("%s: its own max torque 0x6072 is fixed at %d per mille (%.4g N m), above the vehicle "
                        "parameters' %.4g N m: only the bridge's command check caps its motor there",
                        self.where(link), own_limit, own_limit * rated / 1000.0, cfg.scaling.torque_limit)
        return said + self.check_travel(link)

    def check_travel(self, link: DriveLink) -> str:
        """A steer's angle at start-up, read by SDO: within its travel (what is said of it), or
        BringUpError. Beyond it, the configuration's zero (``zero_position_counts``) is not this
        vehicle's or the encoder lost its position, and every steer angle the bridge would publish
        would be off by the same: the servos would drive the wheel against its end stop."""
        s = link.cfg.scaling
        if not math.isfinite(s.angle_limit):
            return ""
        counts = self._sdo(link, "position actual 0x6064", lambda: link.node.sdo[cia402.OBJ_POSITION_ACTUAL].raw)
        angle = s.joint_angle(counts)
        if abs(angle) > s.angle_limit:
            raise BringUpError(
                f"{self.where(link)} stands at {math.degrees(angle):+.1f} deg (position actual {counts} counts, "
                f"zero_position_counts {s.zero_counts}), beyond its travel (+-{math.degrees(s.angle_limit):.0f} deg "
                "with the margin): the zero in the CAN configuration is not this vehicle's (scripts/agv steer-zero "
                "measures it), or the encoder lost its position (a steer without an absolute encoder is homed "
                "before the bridge starts)")
        return f", at {math.degrees(angle):+.1f} deg"

    def compile_pdos(self, link: DriveLink) -> None:
        """The codecs of the drive's PDO mapping, and its TPDOs' callbacks; BringUpError when the
        mapping does not carry what a sample needs."""
        node = link.node
        try:
            link.tpdos = {n: PdoCodec(node.tpdo[n]) for n in (1, 2)}
            link.rpdo = PdoCodec(node.rpdo[1])
        except PdoCodecError as exc:
            raise BringUpError(f"{self.where(link)}: {exc}") from exc
        carried = {i for codec in link.tpdos.values() for i in codec.indices}
        needed = {cia402.OBJ_POSITION_ACTUAL, cia402.OBJ_VELOCITY_ACTUAL, cia402.OBJ_STATUSWORD}
        if not needed <= carried or not link.rpdo.carries(cia402.OBJ_CONTROLWORD, cia402.OBJ_TARGET_TORQUE):
            raise BringUpError(f"{self.where(link)}: the PDOs must carry position, velocity and statusword "
                               f"(TPDOs: {sorted(carried)}) and controlword and target torque "
                               f"(RPDO: {list(link.rpdo.indices)})")
        for n in link.tpdos:
            link.tpdo_every[n] = self.transmission(link, n)
        for n, codec in link.tpdos.items():
            node.tpdo[n].add_callback(lambda m, link=link, n=n, codec=codec: self.on_tpdo(link, n, codec, m.data))

    def transmission(self, link: DriveLink, n: int) -> tuple:
        """(every n-th SYNC, SYNC start value) of the drive's TPDO ``n``, read from the drive (its
        own configuration when pre-mapped); BringUpError when the bridge cannot tell on which SYNCs
        it comes."""
        record = 0x1800 + n - 1
        trans_type = self._sdo(link, f"TPDO{n} transmission type 0x{record:04X}:02",
                               lambda: link.node.sdo[record][2].raw)
        if not 1 <= trans_type <= SYNC_COUNTER_OVERFLOW:
            raise BringUpError(f"{self.where(link)}: TPDO{n} has transmission type {trans_type}; the bridge "
                               f"needs a synchronous one (1-{SYNC_COUNTER_OVERFLOW}: on every n-th SYNC)")
        if trans_type == 1:
            return 1, 1
        try:
            start = link.node.sdo[record][6].raw
        except (KeyError, canopen.SdoAbortedError):
            start = 0
        if not 1 <= start <= SYNC_COUNTER_OVERFLOW or SYNC_COUNTER_OVERFLOW % trans_type:
            raise BringUpError(f"{self.where(link)}: TPDO{n} comes on every n-th SYNC (n = {trans_type}) with SYNC "
                               f"start value {start}; the bridge needs a start value of 1-{SYNC_COUNTER_OVERFLOW} and a "
                               f"transmission type that divides {SYNC_COUNTER_OVERFLOW} to tell which SYNCs carry it")
        return trans_type, start

    def enable(self, link: DriveLink) -> None:
        """Target torque 0, then fault reset, shutdown, switch on, enable operation (by SDO), each
        within state_timeout.

        Why the target first: a drive keeps its target torque (0x6071) from the last RPDO it had,
        a bridge's that was killed too, and in cyclic synchronous torque it applies it the moment it
        is in OPERATION ENABLED, before any SYNC. The old torques would be on the wheels until the
        first sample, which a bridge started before the control chain does not send."""
        sdo = link.node.sdo
        self._sdo(link, "target torque 0x6071", lambda: setattr(sdo[cia402.OBJ_TARGET_TORQUE], "raw", 0))
        state = cia402.state_of(self._sdo(link, "statusword 0x6041", lambda: sdo[0x6041].raw))
        if state == cia402.State.FAULT:
            self._sdo(link, "fault reset", lambda: setattr(sdo[0x6040], "raw", 0))
            self._sdo(link, "fault reset", lambda: setattr(sdo[0x6040], "raw", cia402.FAULT_RESET))
        for word, want in cia402.BRING_UP:
            self._sdo(link, f"controlword 0x{word:04X}", lambda: setattr(sdo[0x6040], "raw", word))
            deadline = time.monotonic() + self.cfg.state_timeout
            while True:
                state = cia402.state_of(self._sdo(link, "statusword 0x6041", lambda: sdo[0x6041].raw))
                if state == want:
                    break
                if time.monotonic() > deadline:
                    raise BringUpError(f"{self.where(link)} did not reach {want.value} within "
                                       f"{self.cfg.state_timeout} s (it is in {state.value if state else 'no state'})")
                time.sleep(0.005)
        link.controlword, link.enabled_by = cia402.ENABLE_OPERATION, -1     # enabled: watched from now on

    # --- receiving (the cycle's thread once the drives are up; before, the buses' receive threads)
    def on_tpdo(self, link: DriveLink, number: int, codec: PdoCodec, data) -> None:
        try:
            values = codec.unpack(data)
        except PdoCodecError:
            with self.cond:
                self.counts["bad_frames"] += 1     # not an answer: the drive counts as missing
            return
        with self.cond:
            link.position_counts = values.get(cia402.OBJ_POSITION_ACTUAL, link.position_counts)
            link.velocity_counts = values.get(cia402.OBJ_VELOCITY_ACTUAL, link.velocity_counts)
            if cia402.OBJ_STATUSWORD in values:
                link.statusword, link.status_fresh = values[cia402.OBJ_STATUSWORD], True
            link.answered.add(number)
            self.cond.notify_all()

    def on_emcy(self, link: DriveLink, entry) -> None:
        with self.cond:
            self.counts["emcy"] += 1
            if entry.code != 0:                     # 0x0000: error reset / no error
                link.emcy.append(entry.code)

    def on_heartbeat(self, link: DriveLink, state: int | None = None) -> None:
        with self.cond:
            link.last_heartbeat_sample = self.k
            link.nmt_state = state
            link.rebooted |= state == 0

    def on_bus_error(self, bus: str, what: str) -> None:
        with self.cond:
            self.counts["bus_errors"] += 1
            self.bus_errors[bus] = (self.k, what)

    def on_bus_disturbance(self, bus: str, what: str) -> None:
        with self.cond:
            self.counts["bus_disturbances"] += 1
            self.bus_disturbed[bus] = (self.k, what)

    def on_sensor(self, cob_id: int, data: bytes, timestamp: float = 0.0) -> None:
        with self.cond:
            if cob_id == self.msg_imu.frame_id:
                s = self.msg_imu.decode(data)
                self.imu = (float(s["YawRate"]), float(s["AccelX"]), float(s["AccelY"]))
            elif cob_id == self.msg_pos.frame_id:
                s = self.msg_pos.decode(data)
                self.magnet_position = (float(s["PositionX"]), float(s["PositionY"]))
            elif cob_id == self.msg_heading.frame_id:
                if self.magnet_position is None:
                    self.counts["missing_magnet"] += 1    # its position frame was lost: no fix
                    return
                s = self.msg_heading.decode(data)
                self.magnet = (*self.magnet_position, float(s["Heading"]))
                self.magnet_position = None

    def subscribe_sensors(self) -> None:
        for sensor, messages in (("imu", (self.msg_imu,)), ("magnet_grid", (self.msg_pos, self.msg_heading))):
            for m in messages:
                self.networks[self.cfg.sensor_bus[sensor]].subscribe(m.frame_id, self.on_sensor)

    # --- one sample -----------------------------------------------------------------------------
    @property
    def stamp_ns(self) -> int:
        return self.k * self.dt_ns

    def begin_sample(self, advance: int = 1) -> None:
        """The next sample, ``advance`` sample slots on (realtime: more than one when slots passed
        without a SYNC; the vehicle moved on meanwhile, so time stays the wall clock's and the SYNC
        counter tells the drives how far): SYNC on every bus (the drives sample and answer). What
        came since the last sample (heartbeats, EMCY, a late answer) is taken first, so it is not
        taken for an answer to this SYNC."""
        if advance < 1:
            raise ValueError(f"a sample advances by at least one slot, not {advance}")
        if self.reader is not None:
            self.reader.pump(0.0)
        if self.timeline is not None and self.k >= 0 and self.last_command_k != self.k:
            self.timeline.mark_late(self.k)       # the drives go on with an older command over sample k
        with self.cond:
            self.k += advance
            counter = self.k % SYNC_COUNTER_OVERFLOW + 1
            self.counts["samples"] += 1
            self.counts["overruns"] += advance - 1
            for link in self.links:
                if link.last_heartbeat_sample is None:
                    link.last_heartbeat_sample = self.k    # heartbeats are due from the first sample on
            for link in self.links:
                link.answered.clear()
                link.expected = link.due(counter)
                link.status_fresh = False
            self.imu = None
            # A fix still here came after its sample was collected, a position still here lost its
            # heading: neither is published (the stamp would be another sample's).
            if self.magnet is not None or self.magnet_position is not None:
                self.counts["missing_magnet"] += 1
            self.magnet = self.magnet_position = None
        now = time.monotonic()
        self.last_sync_wall = now
        self.cycle_thread = threading.get_ident()
        self.latency.sent(self.k * self.dt_ns, now)
        if self.timeline is not None:
            self.timeline.sent(self.k, now)
        for name, net in self.networks.items():
            self.send(name, self.cfg.sync_cob_id, bytes([counter]))

    def send(self, bus: str, cob_id: int, data: bytes) -> bool:
        try:
            self.networks[bus].send_message(cob_id, data)
            return True
        except (can.CanError, OSError) as exc:
            self.on_bus_error(bus, f"send failed: {exc}")
            return False

    def answers_complete(self, links=None) -> bool:
        return all(link.answered_all for link in (self.links if links is None else links))

    def wait_for_answers(self, timeout: float, straggler_s: float = 0.005, burst_s: float | None = None) -> bool:
        """Wait for the answers to the SYNC: up to ``timeout`` for the first; then, for the drives
        that answered the last sample, up to ``burst_s`` after the first (the answers to a SYNC
        come as one burst: a frame missing well after the others is lost, not late, and a lost
        frame must not cost the whole timeout); then at most ``straggler_s`` more for those that
        did not answer last time (a drive gone silent, a bus that is off). Nothing waits past
        ``timeout``. True when every drive has answered."""
        t0 = time.monotonic()
        deadline = t0 + timeout
        self.wait_until(lambda: any(link.answered for link in self.links), deadline)
        if burst_s is not None:
            deadline = min(deadline, time.monotonic() + burst_s)
        expected = [link for link in self.links if link.missing_run == 0]
        self.wait_until(lambda: self.answers_complete(expected), deadline)
        rest = max(0.0, min(straggler_s, t0 + timeout - time.monotonic()))
        return self.wait_until(self.answers_complete, time.monotonic() + rest)

    def wait_until(self, done, deadline: float) -> bool:
        """Take frames until ``done()`` or the monotonic ``deadline``; returns ``done()``."""
        if self.reader is not None:
            return self.reader.pump_until(done, deadline)
        with self.cond:                            # receive threads: they notify on every answer
            return self.cond.wait_for(done, max(0.0, deadline - time.monotonic()))

    def collect(self) -> tuple:
        """(JointSample or None when withheld, SensorFrames) of the current sample, after the fault
        checks (a new latch writes the quick stop at once)."""
        with self.cond:
            papered, withheld, reasons = [], False, []
            for link in self.links:
                if link.answered_all:
                    link.missing_run = 0
                    continue
                link.missing_run += 1
                link.missing_total += 1
                link.last_missing_k = self.k
                self.counts["missing_answers"] += 1
                if link.position_counts is None or link.statusword is None:
                    withheld = True
                    reasons.append(f"{link.cfg.name}: no answer from it yet")
                elif link.missing_run > PAPER_SAMPLES:
                    withheld = True
                    reasons.append(f"{link.cfg.name}: {link.missing_run} samples in a row without its answer")
                else:
                    papered.append(link.cfg.name)
            if self.imu is not None:
                self.imu_missing_run, self.last_imu = 0, self.imu
            else:
                self.counts["missing_imu"] += 1
                self.imu_missing_run += 1
                if self.imu_missing_run <= PAPER_SAMPLES and self.last_imu is not None:
                    self.imu = self.last_imu          # stands in, as a drive's answer does
            sensors = SensorFrames(self.imu, self.magnet)
            self.magnet = None                        # published with this sample, once
            joints = None if withheld else self.joint_sample(tuple(papered))
        self.withheld_because = tuple(reasons)    # why the joint state is withheld (empty: it is not)
        if withheld:
            self.counts["withheld"] += 1
        self.check_faults()                       # a new latch writes the quick stop at once
        return joints, sensors

    def joint_sample(self, papered: tuple) -> JointSample:
        arrays = {k: np.zeros(4) for k in ("wheel_angle", "omega", "delta", "delta_rate")}
        for link in self.links:
            s, w = link.cfg.scaling, link.cfg.wheel
            counts = self.unwrap(link)
            angle = s.joint_angle(counts)
            rate = s.joint_rate(link.velocity_counts)
            if link.cfg.kind == "drive":
                arrays["wheel_angle"][w], arrays["omega"][w] = angle, rate
            else:
                arrays["delta"][w], arrays["delta_rate"][w] = angle, rate
        return JointSample(self.stamp_ns, papered=papered, **arrays)

    @staticmethod
    def unwrap(link: DriveLink) -> float:
        """The position counter unwrapped across its INT32 roll-over (a wheel turns without end)."""
        raw = link.position_counts
        if link.unwrapped_counts is None:
            link.unwrapped_counts = float(raw)
        else:
            previous = (int(link.unwrapped_counts) + 2**31) % 2**32 - 2**31
            step = (raw - previous + 2**31) % 2**32 - 2**31
            link.unwrapped_counts += step
        return link.unwrapped_counts

    # --- faults ---------------------------------------------------------------------------------
    def check_faults(self) -> None:
        """Latch a stop on a drive fault, a heartbeat lost for 3 periods or a bus error."""
        cause = None
        with self.cond:
            for link in self.links:
                fault = self.drive_fault(link)
                if fault:
                    cause = f"{link.cfg.name}: {fault}"
                    break
            if cause is None and self.bus_errors:
                bus, (k, what) = next(iter(self.bus_errors.items()))
                cause = f"bus {bus}: {what}"
        if cause and not self.latched:
            self.latch(cause)

    def drive_fault(self, link: DriveLink) -> str | None:
        """What is wrong with the drive in this sample, in words (None: nothing): its EMCY, FAULT in
        its statusword, its heartbeat lost, not OPERATIONAL, or out of OPERATION ENABLED while told
        to be in it. The caller holds ``cond``."""
        state = cia402.state_of(link.statusword) if link.statusword is not None else None
        if link.emcy:
            code = link.emcy[-1]
            return f"EMCY 0x{code:04X} ({EMCY_MEANING.get(code, 'drive fault')})"
        if state in (cia402.State.FAULT, cia402.State.FAULT_REACTION_ACTIVE) and link.status_fresh:
            return f"drive in {state.value}"
        if self.heartbeat_lost(link):
            return (f"heartbeat lost (none for {self.k - link.last_heartbeat_sample} samples, {HEARTBEAT_PERIODS} "
                    "periods allowed)")
        if link.not_operational:
            return f"{nmt_said(link.nmt_state, link.rebooted)}, not OPERATIONAL: its PDOs are off"
        if link.status_fresh and state != cia402.State.OPERATION_ENABLED and \
                link.controlword == cia402.ENABLE_OPERATION and self.k > link.enabled_by:
            shows = state.value if state else f"statusword 0x{link.statusword:04X}"
            return (f"dropped out of OPERATION ENABLED without an EMCY (it shows {shows}: its enable input, "
                    "safe torque off, or its power stage)")
        return None

    def drive_statuses(self, recent_samples: int) -> list:
        """One DriveStatus a drive, for its own diagnostic status: ERROR with what ``drive_fault``
        says (or a FAULT its last statusword showed), WARN when an answer of its was missing within
        the last ``recent_samples``, else OK; the message leads with its CiA 402 state."""
        out = []
        with self.cond:
            for link in self.links:
                state = cia402.state_of(link.statusword) if link.statusword is not None else None
                shown = state.value if state else ("no statusword yet" if link.statusword is None else
                                                   f"statusword 0x{link.statusword:04X}")
                fault = self.drive_fault(link)
                if fault is None and state in (cia402.State.FAULT, cia402.State.FAULT_REACTION_ACTIVE):
                    fault = f"drive in {state.value}"
                recent_missing = link.last_missing_k is not None and self.k - link.last_missing_k < recent_samples
                level, message = ((LEVEL_ERROR, f"{shown}: {fault}") if fault else
                                  (LEVEL_WARN, f"{shown}: answers missing ({link.missing_total} so far)")
                                  if recent_missing else (LEVEL_OK, shown))
                heard = link.last_heartbeat_sample
                values = dict(bus=link.cfg.bus, node_id=link.cfg.node_id, state=shown,
                              statusword="" if link.statusword is None else f"0x{link.statusword:04X}",
                              controlword="" if link.controlword is None else f"0x{link.controlword:04X}",
                              nmt=canopen.nmt.NMT_STATES.get(link.nmt_state, "") if link.nmt_state is not None else "",
                              heartbeat_age_s=-1.0 if heard is None else round((self.k - heard) * self.dt_ns * 1e-9, 4),
                              missing_answers=link.missing_total,
                              last_emcy=f"0x{link.emcy[-1]:04X}" if link.emcy else "")
                out.append(DriveStatus(link.cfg.name, f"{link.cfg.bus} bus, node {link.cfg.node_id}", level, message,
                                       values))
        return out

    def heartbeat_lost(self, link: DriveLink) -> bool:
        """The drive's heartbeat went unheard for more than HEARTBEAT_PERIODS of its periods (a drive
        not heard yet is not lost: its heartbeats are due from the first sample on)."""
        return link.last_heartbeat_sample is not None and \
            self.k - link.last_heartbeat_sample > HEARTBEAT_PERIODS * self.heartbeat_samples

    def latch(self, cause: str) -> None:
        self.latched = cause
        self.latched_at_ns = self.stamp_ns
        self.enabling = []
        self.counts["latches"] += 1
        log.error("latched stop at t = %.4f s: %s (every drive in quick stop; call /agv/bridge/reset once the "
                  "cause has cleared)", self.stamp_ns * 1e-9, cause)
        self.write_quick_stop()

    def reset(self) -> tuple:
        """(done, message): release the latch when the cause has cleared; the drives are fault-reset
        and taken back to OPERATION ENABLED over the next samples."""
        with self.cond:
            if not self.latched:
                return True, "nothing latched"
            for link in self.links:
                link.emcy.clear()
            stale = [lk.cfg.name for lk in self.links if lk.last_heartbeat_sample is None or self.heartbeat_lost(lk)]
            booted = [lk.cfg.name for lk in self.links if lk.not_operational]
            if booted:
                return False, (f"cause not cleared: {', '.join(booted)} not OPERATIONAL (a drive that booted again "
                               "has lost its configuration: restart the bridge to bring it up)")
            recent_bus = [b for b, (k, _) in self.bus_errors.items() if self.k - k < 2 * self.heartbeat_samples]
            if stale or recent_bus:
                return False, (f"cause not cleared: heartbeat missing from {stale}" if stale else
                               f"cause not cleared: bus errors on {recent_bus}")
            self.bus_errors.clear()
            cause, self.latched = self.latched, None
            self.enabling = [word for word, _ in cia402.BRING_UP]
        for link in self.links:                       # at once: the next sample shows the reset
            self.write(link, cia402.FAULT_RESET_IN_QUICK_STOP, 0)
        log.warning("latch released at t = %.4f s (was: %s): drives being re-enabled", self.stamp_ns * 1e-9, cause)
        return True, f"released (was: {cause})"

    # --- writing --------------------------------------------------------------------------------
    def write(self, link: DriveLink, controlword: int, permille: int) -> None:
        if controlword == cia402.ENABLE_OPERATION and link.controlword != controlword:
            back = link.controlword == cia402.QUICK_STOP
            link.enabled_by = self.k + (self.reenable_samples if back else self.enable_samples)
        link.controlword = controlword
        data = link.rpdo.pack({cia402.OBJ_CONTROLWORD: controlword, cia402.OBJ_TARGET_TORQUE: permille})
        if self.rpdo_log is not None:
            self.rpdo_log.append((self.k, link.cfg.name, controlword, permille))
        self.send(link.cfg.bus, link.rpdo.cob_id, data)

    def write_quick_stop(self) -> None:
        self.counts["quick_stops"] += 1
        for link in self.links:
            self.write(link, cia402.QUICK_STOP, 0)

    def validate(self, stamp_ns: int, drive, steer, mode, window_ns: int = 0) -> str | None:
        """Why a command must not reach the drives (None: it may); ``window_ns``: how far back a
        command may answer (realtime: a late command still holds, zero-order)."""
        if not self.stamp_ns - window_ns <= stamp_ns <= self.stamp_ns:
            return f"stamp {stamp_ns * 1e-9:.4f} s is not the current sample {self.stamp_ns * 1e-9:.4f} s"
        if mode not in (MODE_RUN, MODE_HOLD):
            return f"unknown mode {mode}"
        for what, values, kind in (("drive", drive, "drive"), ("steer", steer, "steer")):
            v = np.asarray(values, float)
            if v.shape != (4,):
                return f"{what} torque has {v.size} values, not 4"
            if not np.all(np.isfinite(v)):
                return f"{what} torque is not finite: {v.tolist()}"
            limit = self.torque_limits[kind]
            peak = float(np.abs(v).max())
            if peak > limit * (1.0 + 1e-9):
                return f"{what} torque {peak:.4g} N m beyond the motor limit {limit:.4g} N m"
        return None

    def command(self, stamp_ns: int, drive, steer, mode: int, window_ns: int = 0) -> str | None:
        """Write the control chain's command for the current sample (or, within ``window_ns``, a
        late one); returns why it was refused (None: written, or the latch or a quick stop
        answered it)."""
        problem = self.validate(stamp_ns, drive, steer, mode, window_ns)
        if problem is not None and stamp_ns < self.stamp_ns - window_ns:
            return f"late: {problem}"              # an old sample: dropped, the current one stands
        if problem is not None:
            self.counts["rejected"] += 1
            self.stop_reason = f"command rejected: {problem}"
            self.write_quick_stop()
            return problem
        self.counts["commands"] += 1
        if stamp_ns < self.stamp_ns:
            self.counts["late"] += 1
        self.last_command_k = stamp_ns // self.dt_ns      # the sample it answers: staleness counts from there
        self.last_command_stamp_ns = stamp_ns
        now = time.monotonic()
        self.latency.answered(stamp_ns, now)
        if self.timeline is not None:
            self.timeline.answered(self.last_command_k, now)
        if self.latched:
            self.write_quick_stop()
            return None
        if mode == MODE_HOLD:
            self.stop_reason = "MODE_HOLD"
            self.write_quick_stop()
            return None
        self.stop_reason = None
        word = self.enabling.pop(0) if self.enabling else cia402.ENABLE_OPERATION
        drive, steer = np.asarray(drive, float), np.asarray(steer, float)
        for link in self.links:
            torque = (drive if link.cfg.kind == "drive" else steer)[link.cfg.wheel]
            self.write(link, word, link.cfg.scaling.torque_permille(torque) if word == cia402.ENABLE_OPERATION else 0)
        return None

    def samples_without_command(self) -> int:
        """Samples that passed without a command of their own, on time or late (the current sample
        is not counted while its command may still come). Every command accepted answers a sample
        of its own (hw_bridge_node refuses an older or repeated stamp)."""
        current_answered = self.last_command_k is not None and self.last_command_k >= self.k
        return max(0, self.counts["samples"] - (0 if current_answered else 1) - self.counts["commands"])

    def latency_us(self) -> tuple:
        """(p50, p99) of the SYNC-to-command latency [us] over the last samples ((-1, -1): none yet)."""
        return self.latency.percentiles_us(50, 99)

    def check_stale(self, next_k: int | None = None) -> str | None:
        """Realtime, before the SYNC of sample ``next_k`` (default: the next one): no command for more
        than ``stale_samples`` sample slots: quick stop (said by the caller)."""
        if self.last_command_k is None:
            reason = "no command yet"
        else:
            passed = (self.k if next_k is None else next_k - 1) - self.last_command_k
            if passed <= self.stale_samples:
                return None
            reason = f"stale command: none for {passed} samples"
        self.counts["stale"] += 1
        self.stop_reason = reason
        self.write_quick_stop()
        return reason
