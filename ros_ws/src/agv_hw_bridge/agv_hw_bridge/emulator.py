"""The vehicle emulator (no ROS): the simulator's plant (agv_plant_sim, the same physics and sensor
models) behind eight emulated CiA 402 drives and the sensor units on the vehicle's CAN buses, with
the object dictionary of config/agv_drive.eds. What the bridge sees on the bus is what a real
vehicle would put there; faults are injected on demand.

Each drive is a canopen LocalNode: its SDO server answers the bridge's configuration, its RPDO
(controlword + target torque) is latched, and on SYNC it answers with its TPDOs (the mapping the
bridge wrote by SDO). The physics steps once per sample: when the SYNC of a new sample has come on
every bus that is up (each bus's SYNC follows that bus's RPDOs, so every command of the sample is
in), the drives' torques are applied for one step and every bus is answered. The step is taken
ahead once every drive has the sample's RPDO (the SYNC then only reports it) and taken back if a
drive's input changes before the SYNC, so the outcome is the same either way. The first SYNC
reports the initial state. Heartbeats go out on the SYNC clock (every heartbeat period's worth of
samples, each drive of a bus on a sample of its own), so lockstep runs stay deterministic.

A real vehicle does not wait for its master. With ``free_run_after`` set (realtime runs), a vehicle
that has heard no SYNC for that long moves on by the wall clock, a step per sample period, each
drive applying what it holds: its last torque target until its heartbeat consumer stops it, then
its quick-stop ramp. So a bridge that dies or hangs leaves a vehicle that rolls on and is braked
by its drives, as it would be. Lockstep (0, the default) steps on SYNC only.

Faults (``inject``): ``drive_fault`` (EMCY + the drive in FAULT until cleared and reset),
``drive_disabled`` (the drive's enable input opens, as safe torque off does: it drops to SWITCH
ON DISABLED without an EMCY and stays there until cleared), ``drive_reboot`` (a power glitch: the
drive boots again, sends its boot-up frame and stays PRE-OPERATIONAL, its heartbeat on and its
PDOs off, until the bridge starts it), ``heartbeat_loss`` (the drive's heartbeat stops),
``frame_loss`` (each frame the vehicle sends is lost with a probability), ``bus_off`` (an error
frame, then the bus is silent for a while), ``bit_errors`` (in each sample, with a probability, an
error frame of a bit error the controllers recovered from: no frame is lost), ``sensor_freeze`` (a
sensor repeats its last frame).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass

import can
import canopen
import cantools
import numpy as np

from agv_plant_sim.plant import Plant, PlantSettings, controlled_stop_motor_torque, controlled_stop_torques
from agv_plant_sim.sensors import SensorSettings, Sensors
from agv_vehicle import VehicleParams

from . import cia402
from .bridge import NOTIFIER_CYCLE_S
from .buses import BusReader
from .can_errors import CAN_ERR_BUSERROR, CAN_ERR_BUSOFF, CAN_ERR_PROT
from .can_config import PERMILLE, SYNC_COUNTER_OVERFLOW, CanVehicleConfig, DriveConfig, tpdo_due
from .fault_schedule import bus_off_seconds, check_fault, probability
from .pdo_codec import PdoCodec, PdoCodecError

log = logging.getLogger("agv_hw_bridge.emulator")

EMCY_OVERCURRENT = 0x2310          # CiA 301 error code of an injected drive fault
EMCY_HEARTBEAT = 0x8130            # CiA 301: life guard or heartbeat error (the master's heartbeat lost)
ERROR_REGISTER_COMMUNICATION = 0x10    # 0x1001 bit 4: communication error
CONSUMER_CHECK_S = 0.01            # how often the drives' heartbeat consumers look at the clock (a tenth of 100 ms;
                                   # the thread shares the interpreter with the answers to the SYNC)
ERROR_REGISTER_CURRENT = 0x02      # 0x1001 bit 1: current
# The error frame of a bit error that the controllers recovered from (the frame was sent again):
# protocol violation + bus error, a single bit error (data[2]) in the data field (data[3] 0x0A).
BIT_ERROR_ID, BIT_ERROR_DATA = CAN_ERR_PROT | CAN_ERR_BUSERROR, bytes([0, 0, 0x01, 0x0A, 0, 0, 0, 0])
NMT_ENTER_PRE_OPERATIONAL = 0x80    # the NMT command a booted node ends in by itself
AT_REST_SPEED = 0.01               # [m/s] a vehicle slower than this (and turning slower than AT_REST_YAW_RATE) is at rest
AT_REST_YAW_RATE = 0.01            # [rad/s]
AT_REST_HOLD_S = 0.1               # [s] ... for this long
MODELLED_OBJECTS = (cia402.OBJ_POSITION_ACTUAL, cia402.OBJ_VELOCITY_ACTUAL, cia402.OBJ_STATUSWORD,
                    cia402.OBJ_TORQUE_ACTUAL)          # what a TPDO of an emulated drive can carry


@dataclass(frozen=True)
class EmulatorSettings:
    integration_step: float = 1.0 / 6400.0   # the longest plant substep [s]
    mu_scale: tuple = (1.0, 1.0, 1.0, 1.0)
    floor_patches: tuple = ()               # agv_plant_sim.plant.FloorPatch
    initial_pose: tuple = (0.0, 0.0, 0.0)
    initial_velocity: tuple = (0.0, 0.0, 0.0)
    quick_stop_deceleration: float = 5.0    # [m/s^2] the drives' own quick-stop ramp
    seed: int = 1                            # frame-loss draws
    speculative_step: bool = True            # step once the sample's RPDOs are in, not on the SYNC
    free_run_after: float = 0.0              # [s] realtime: no SYNC for this long and the vehicle moves on by the
                                             # wall clock (0: it steps on SYNC only, as lockstep needs)
    wheels_off_ground: bool = False          # the vehicle on stands, as for its first power-up and sign check


class _DriveNode(canopen.LocalNode):
    """A LocalNode whose heartbeat the emulator sends on the SYNC clock: the library's own would run
    on a wall-clock timer thread, so a lockstep run's heartbeats would depend on the host's load."""

    def __init__(self, node_id: int, od):
        super().__init__(node_id, od)
        self._write_callbacks.remove(self.nmt.on_write)


class EmulatedDrive:
    """One CiA 402 drive in cyclic synchronous torque mode."""

    def __init__(self, cfg: DriveConfig, od_path: str, network: canopen.Network):
        self.cfg = cfg
        self.scaling = cfg.scaling
        self.node = _DriveNode(cfg.node_id, od_path)
        network.add_node(self.node)
        self.node.data_store.setdefault(0x6076, {})[0] = self.node.object_dictionary[0x6076].encode_raw(
            int(round(self.scaling.rated_torque * 1000.0)))                     # mN m
        self.node.add_write_callback(self.on_write)
        self.node.add_read_callback(self.on_read)
        self.state = cia402.State.SWITCH_ON_DISABLED
        self.controlword = 0
        self.target_permille = 0
        self.max_torque_permille = int(self.node.object_dictionary[cia402.OBJ_MAX_TORQUE].default)  # 0x6072 until written
        self.mode = 0
        self.fault_active = False          # the cause of an injected fault is present
        self.enable_input_open = False     # its enable input (safe torque off) is open: no power stage
        self.consumer = (0, 0.0)           # 0x1016 sub 1: (the master's node id, consumer time [s]; 0: off)
        self.master_lost = False           # its consumer timed out (until the master is heard again)
        self.error_code = 0
        self.heartbeat_alive = True
        self.heartbeat_phase = 0           # its sample on the heartbeat grid (the emulator sets it)
        self.last_heartbeat: int | None = None   # the sample of its last heartbeat
        self.pdo_loaded = False
        self.tpdos: list = []              # PdoCodec of each enabled TPDO (the mapping the bridge wrote)
        self.tpdo_every: list = []         # (every n-th SYNC, SYNC start value) of each
        self.unmodelled: tuple = ()        # objects the TPDOs carry that the emulator does not model (sent as 0)
        self.bad_rpdos = 0                 # RPDOs that do not fit the mapping
        self.position_counts = 0
        self.velocity_counts = 0
        self.torque_permille = 0
        self.rpdos_received = 0
        self.sample_index = -1             # the emulator's current sample
        self.on_bus = True                 # False while its bus is off
        self.last_torque_sample = None     # the sample of the last RPDO with a non-zero target torque
        self.rpdo_fresh = False            # an RPDO came since the last SYNC was answered
        self.on_input = None               # called with the drive after each RPDO it takes

    # --- the object dictionary ------------------------------------------------------------------
    def on_read(self, index, subindex, od):
        values = {0x6041: self.statusword, 0x6061: self.mode, 0x6064: self.position_counts,
                  0x606C: self.velocity_counts, 0x6077: self.torque_permille, 0x603F: self.error_code,
                  0x1001: ERROR_REGISTER_CURRENT if self.state == cia402.State.FAULT else 0}
        return values.get(index)

    def on_write(self, index, subindex, od, data):
        if index == 0x6040:
            self.apply_controlword(od.decode_raw(data))
        elif index == 0x6060:
            self.mode = od.decode_raw(data)
        elif index == 0x6071:
            self.target_permille = od.decode_raw(data)
        elif index == cia402.OBJ_MAX_TORQUE:
            self.max_torque_permille = od.decode_raw(data)

    @property
    def statusword(self) -> int:
        return cia402.statusword_of(self.state)

    @property
    def takes_rpdos(self) -> bool:
        """Its RPDO is mapped and it is operational on a bus that is up: a sample's RPDO is due."""
        return self.pdo_loaded and self.on_bus and self.node.nmt.state == "OPERATIONAL"

    def inputs(self) -> tuple:
        """What the torque it applies depends on, besides the plant's state."""
        return (self.state, self.controlword, self.target_permille, self.mode, self.node.nmt.state,
                self.pdo_loaded, self.on_bus)

    def apply_controlword(self, word: int) -> None:
        previous, self.controlword = self.controlword, word
        if self.state == cia402.State.FAULT and self.fault_active:
            return                         # the cause is still there: a reset does not clear it
        if self.enable_input_open and self.state != cia402.State.FAULT:
            self.state = cia402.State.SWITCH_ON_DISABLED
            return                         # no power stage: it cannot be switched on
        self.state = cia402.next_state(self.state, word, previous)
        if self.state == cia402.State.SWITCH_ON_DISABLED and previous & cia402.FAULT_RESET:
            self.error_code = 0

    def on_rpdo(self, codec: PdoCodec, data) -> None:
        if not self.on_bus or self.node.nmt.state != "OPERATIONAL":
            return                         # its bus is off, or its PDOs are (PRE-OPERATIONAL after a boot)
        try:
            values = codec.unpack(data)
        except PdoCodecError:
            self.bad_rpdos += 1            # a frame of another length: a drive ignores it
            return
        self.rpdos_received += 1
        self.target_permille = values.get(cia402.OBJ_TARGET_TORQUE, self.target_permille)
        if self.target_permille != 0:
            self.last_torque_sample = self.sample_index
        if cia402.OBJ_CONTROLWORD in values:
            self.apply_controlword(values[cia402.OBJ_CONTROLWORD])
        self.rpdo_fresh = True
        if self.on_input is not None:
            self.on_input(self)

    def load_consumer(self) -> None:
        """Its consumer heartbeat time (0x1016 sub 1, as the bridge wrote it): the master's node id
        in bits 16-23, the time in ms in bits 0-15."""
        entry = int(self.node.sdo[0x1016][1].raw)
        self.consumer = ((entry >> 16) & 0x7F, (entry & 0xFFFF) / 1000.0)
        self.master_lost = False

    def abort_connection(self) -> None:
        """Its consumer timed out: what its abort connection option (0x6007) says, and EMCY 0x8130."""
        self.master_lost = True
        self.lose_connection()
        self.error_code = EMCY_HEARTBEAT
        self.node.emcy.send(EMCY_HEARTBEAT, ERROR_REGISTER_COMMUNICATION)

    def lose_connection(self) -> None:
        """The connection to the master is lost (its heartbeat, or the bus): as 0x6007 says, with
        the option the bridge wrote or the dictionary's default. 0: no action (the last target
        torque stays on the motor), 1: fault, 2: disable voltage (the motor is free), 3: quick stop."""
        option = int(self.node.sdo[cia402.OBJ_ABORT_CONNECTION_OPTION].raw)
        if self.state != cia402.State.OPERATION_ENABLED or option == cia402.ABORT_NO_ACTION:
            return
        if option == cia402.ABORT_FAULT:
            self.state = cia402.State.FAULT
        elif option == cia402.ABORT_DISABLE_VOLTAGE:
            self.state = cia402.State.SWITCH_ON_DISABLED
        else:
            self.state = cia402.State.QUICK_STOP_ACTIVE

    def load_pdo_mapping(self) -> None:
        """Read the PDO mapping the bridge wrote (or the EDS defaults) from the drive's own dictionary."""
        self.node.tpdo.read()
        self.node.rpdo.read()
        for pdo in self.node.rpdo.map.values():
            if pdo.enabled:
                codec = PdoCodec(pdo)
                pdo.add_callback(lambda m, codec=codec: self.on_rpdo(codec, m.data))
        enabled = [pdo for pdo in self.node.tpdo.map.values() if pdo.enabled]
        self.tpdos = [PdoCodec(pdo) for pdo in enabled]
        self.tpdo_every = [self.transmission(pdo) for pdo in enabled]
        self.unmodelled = tuple(sorted({i for codec in self.tpdos for i in codec.indices} - set(MODELLED_OBJECTS)))
        if self.unmodelled:
            log.warning("%s: its TPDOs carry %s, which the emulator does not model: sent as 0", self.cfg.name,
                        ", ".join(f"0x{i:04X}" for i in self.unmodelled))
        self.pdo_loaded = True

    @staticmethod
    def transmission(pdo) -> tuple:
        """(every n-th SYNC, SYNC start value) of a TPDO as its communication record says
        (transmission types 1-240 are synchronous; the others are sent on every SYNC here)."""
        every = pdo.trans_type if pdo.trans_type and 1 <= pdo.trans_type <= SYNC_COUNTER_OVERFLOW else 1
        try:
            start = pdo.com_record[6].raw
        except (KeyError, canopen.SdoAbortedError):
            start = 0
        return every, start

    # --- faults ---------------------------------------------------------------------------------
    def fault(self) -> None:
        self.fault_active = True
        self.state = cia402.State.FAULT
        self.error_code = EMCY_OVERCURRENT
        self.node.emcy.send(EMCY_OVERCURRENT, ERROR_REGISTER_CURRENT)

    def clear_fault(self) -> None:
        self.fault_active = False

    def reboot(self, send) -> None:
        """A power glitch: the drive boots again. Its boot-up frame through ``send(cob_id, data)``,
        then PRE-OPERATIONAL (heartbeat on, PDOs off) until an NMT start, SWITCH ON DISABLED, no
        mode of operation; the motor is free."""
        self.state = cia402.State.SWITCH_ON_DISABLED
        self.mode = 0
        self.controlword = 0
        self.target_permille = 0
        # the base class's command: the slave's own would start canopen's timer heartbeat, and
        # the emulator sends its heartbeats on the SYNC clock
        canopen.nmt.NmtBase.send_command(self.node.nmt, NMT_ENTER_PRE_OPERATIONAL)
        send(0x700 + self.cfg.node_id, bytes([0]))

    def open_enable_input(self) -> None:
        """Safe torque off: the power stage goes, the drive drops to SWITCH ON DISABLED (no EMCY:
        for many drives this is an operating state, not a fault) and the motor is free."""
        self.enable_input_open = True
        if self.state != cia402.State.FAULT:
            self.state = cia402.State.SWITCH_ON_DISABLED

    # --- one sample -----------------------------------------------------------------------------
    def motor_torque(self, stop_torque: float) -> float:
        """The motor torque the drive applies this sample (joint sense) [N m]."""
        if self.state == cia402.State.OPERATION_ENABLED and self.mode == cia402.MODE_CYCLIC_SYNC_TORQUE:
            torque = self.scaling.motor_torque(self.target_permille)
            # the motor's own limit, and the drive's max torque (0x6072) as the bridge wrote it
            limit = min(self.scaling.torque_limit, self.max_torque_permille * self.scaling.rated_torque / PERMILLE)
            return float(min(max(torque, -limit), limit))
        if self.state == cia402.State.QUICK_STOP_ACTIVE:
            return stop_torque
        return 0.0                         # FAULT, disabled, not in torque mode: the motor is free

    def report(self, joint_angle: float, joint_rate: float, motor_torque: float) -> None:
        self.position_counts = self.scaling.position_counts(joint_angle)
        self.velocity_counts = self.scaling.velocity_counts(joint_rate)
        self.torque_permille = self.scaling.torque_permille(motor_torque)

    def transmit(self, send, counter: int | None) -> None:
        """The TPDOs due on the SYNC with ``counter`` (can_config.tpdo_due), through
        ``send(cob_id, data)`` (which may lose them)."""
        if not self.pdo_loaded or self.node.nmt.state != "OPERATIONAL":
            return
        values = {cia402.OBJ_POSITION_ACTUAL: self.position_counts, cia402.OBJ_VELOCITY_ACTUAL: self.velocity_counts,
                  cia402.OBJ_STATUSWORD: self.statusword, cia402.OBJ_TORQUE_ACTUAL: self.torque_permille}
        for index in self.unmodelled:
            values[index] = 0
        for codec, (every, start) in zip(self.tpdos, self.tpdo_every):
            if tpdo_due(counter, every, start):
                send(codec.cob_id, codec.pack(values))


class VehicleEmulator:
    """The vehicle on its buses: ``buses`` maps each configured bus name to an open python-can bus."""

    def __init__(self, vehicle: VehicleParams, cfg: CanVehicleConfig, buses: dict,
                 settings: EmulatorSettings = EmulatorSettings(), sensors: SensorSettings = SensorSettings()):
        self.cfg = cfg
        self.vehicle = vehicle
        self.settings = settings
        self.plant = Plant(vehicle, PlantSettings(integration_step=settings.integration_step, mu_scale=tuple(settings.mu_scale),
                                                  floor_patches=tuple(settings.floor_patches),
                                                  wheels_off_ground=settings.wheels_off_ground))
        self.plant.reset(settings.initial_pose, settings.initial_velocity)
        self.sensors = Sensors(sensors, vehicle.control.sample_rate)
        self.stop_torque = controlled_stop_motor_torque(vehicle, settings.quick_stop_deceleration)
        self.db = cantools.database.load_file(str(cfg.dbc_path))
        self.lock = threading.RLock()
        self.rng = np.random.default_rng(settings.seed)
        self.networks = {}
        self.drives = []
        for name, bus in buses.items():
            net = canopen.Network(bus)
            net.NOTIFIER_CYCLE = NOTIFIER_CYCLE_S
            self.networks[name] = net
        for d in cfg.drives:
            self.drives.append(EmulatedDrive(d, str(cfg.eds_path), self.networks[d.bus]))
        st = self.plant.state               # the encoders read where the joints are from power-up on
        for d in self.drives:
            w = d.cfg.wheel
            d.report(st.wheel_angle[w] if d.cfg.kind == "drive" else st.delta[w], 0.0, 0.0)
        if settings.speculative_step:
            for d in self.drives:
                d.on_input = self.on_drive_input
        self.speculation = None               # (inputs, what the step changed) of a step taken ahead
        self.steps_ahead_kept = 0             # steps taken ahead and kept
        self.steps_ahead_dropped = 0          # steps taken ahead, then dropped (an input changed)
        for name, net in self.networks.items():
            net.subscribe(cfg.sync_cob_id, lambda cob, data, ts, bus=name: self.on_sync(bus, data))
        self.heartbeat_every = max(1, int(round(cfg.heartbeat_period * vehicle.control.sample_rate)))
        self.dt = vehicle.control.sample_time
        self.last_step_wall: float | None = None              # monotonic time of the slot last stepped
        self.free_run: dict | None = None                     # while moving on without SYNC: where it began
        self.free_run_slots = 0                               # sample slots stepped without a SYNC, in all
        self.sync_seen = {name: None for name in buses}       # the last SYNC counter per bus
        self.stepped_for = None                               # the counter of the SYNC last stepped for and answered
        self.samples = 0                                      # sample slots reported (the SYNC counter's)
        for d in self.drives:     # each drive of a bus beats on a sample of its own, as free-running
            d.heartbeat_phase = cfg.place_on_bus(d.cfg) % self.heartbeat_every   # producer timers would
        self.frame_loss = 0.0
        self.frames_lost = 0
        self.bit_errors = {}                                  # bus -> probability of a bit error a sample
        self.bit_errors_sent = 0
        self.bus_off_until = {}                               # bus -> sample index it comes back at
        self.frozen = {}                                      # sensor -> the frames it repeats
        self.last_sensor_frames = {}
        self.sample = None
        self.motor_torques = (np.zeros(4), np.zeros(4))
        self.on_sample = None                                 # called after each step with the emulator
        self.on_answered = None                               # called once the step's frames are out
        self._nmt_code = {name: code for code, name in canopen.nmt.NMT_STATES.items()}
        self._receiving = threading.Event()
        self.receive_errors = 0
        self._receive_error_said = -math.inf
        self._receiver: threading.Thread | None = None
        # The drives' heartbeat consumers (0x1016): when each drive last heard the master it names
        self.master_heard: dict = {}                          # master node id -> monotonic time
        for net in self.networks.values():
            net.subscribe(0x700 + cfg.master_heartbeat.node_id,
                          lambda cob, data, ts: self.on_master_heartbeat(cob - 0x700))
        self._watching = threading.Event()
        self._watcher: threading.Thread | None = None

    def on_master_heartbeat(self, node_id: int) -> None:
        self.master_heard[node_id] = time.monotonic()

    def check_consumers(self, now: float | None = None) -> list:
        """Each drive with a consumer time that has not heard its master for longer than that stops
        by itself (abort connection); returns the drives that did now. A consumer watches from the
        first heartbeat it hears (CiA 301), so a bridge still starting is no loss."""
        now = time.monotonic() if now is None else now
        stopped, driving = [], False
        with self.lock:
            for d in self.drives:
                master, timeout = d.consumer
                heard = self.master_heard.get(master)
                if timeout <= 0 or heard is None or not d.pdo_loaded:
                    continue
                if now - heard > timeout:
                    if not d.master_lost:
                        driving |= d.state == cia402.State.OPERATION_ENABLED
                        d.abort_connection()
                        stopped.append(d.cfg.name)
                elif d.master_lost:
                    d.master_lost = False            # heard again: it stays stopped until re-enabled
        if stopped:
            # ERROR when a drive was driving; a bridge that left after its quick stop (every run's
            # end) is said as a warning
            (log.error if driving else log.warning)(
                "%s: no heartbeat of the master's for longer than their consumer time: quick stop by themselves "
                "(abort connection), EMCY 0x%04X", ", ".join(stopped), EMCY_HEARTBEAT)
        return stopped

    def start(self) -> None:
        """Start receiving: one thread reads every bus (a thread per bus would contend with the other
        for the interpreter lock on every frame); python-can's receive threads, one per bus, when a bus
        cannot be waited on (the virtual bus)."""
        self._watching.set()

        def watch():
            while self._watching.is_set():
                now = time.monotonic()
                self.move_on(now)              # the physics up to now, with what the drives held
                self.check_consumers(now)
                time.sleep(CONSUMER_CHECK_S)

        self._watcher = threading.Thread(target=watch, name="vehicle emulator heartbeat consumers", daemon=True)
        self._watcher.start()
        if not BusReader.readable(self.networks):
            for net in self.networks.values():
                net.connect()
            return
        reader = BusReader(self.networks, self.on_receive_error)
        self._receiving.set()

        def receive():
            while self._receiving.is_set():
                errors = self.receive_errors
                if reader.pump(NOTIFIER_CYCLE_S) == 0 and self.receive_errors > errors:
                    time.sleep(NOTIFIER_CYCLE_S)        # a bus that keeps failing: do not spin on it

        self._receiver = threading.Thread(target=receive, name="vehicle emulator buses", daemon=True)
        self._receiver.start()

    def on_receive_error(self, bus: str, exc: Exception) -> None:
        self.receive_errors += 1
        now = time.monotonic()
        if now - self._receive_error_said > 1.0:
            self._receive_error_said = now
            log.error("bus %s: a frame could not be read (%d so far): %s", bus, self.receive_errors, exc)

    def stop(self) -> None:
        """Stop the heartbeat consumers and receiving, and close the buses."""
        self._watching.clear()
        if self._watcher is not None:
            self._watcher.join()
            self._watcher = None
        run = self.free_run
        if run is not None and not run["at_rest"]:
            st = self.plant.state
            log.warning("stopped with the vehicle still moving at %.2f m/s, %.2f s after its last SYNC",
                        float(np.hypot(*st.body_velocity[:2])), (self.samples - 1 - run["sample"]) * self.dt)
        if self._receiver is not None:
            self._receiving.clear()
            self._receiver.join()
            self._receiver = None
        for net in self.networks.values():
            net.disconnect()

    # --- faults ---------------------------------------------------------------------------------
    def inject(self, fault: str, arg: str = "") -> str:
        """Inject ``fault`` (one of fault_schedule.FAULTS) with its argument; returns what was done. ValueError,
        with nothing done, for an argument this vehicle cannot take (fault_schedule.check_fault)."""
        check_fault(fault, arg, (d.cfg.name for d in self.drives), self.networks)
        with self.lock:
            if fault == "drive_fault":
                self.drive(arg).fault()
                return f"{arg}: fault (EMCY 0x{EMCY_OVERCURRENT:04X})"
            if fault == "drive_disabled":
                self.drive(arg).open_enable_input()
                return f"{arg}: enable input open (safe torque off): SWITCH ON DISABLED, no EMCY"
            if fault == "drive_reboot":
                drive = self.drive(arg)
                drive.reboot(lambda cob, data: self.send(drive.cfg.bus, cob, data))
                return f"{arg}: rebooted (boot-up frame, PRE-OPERATIONAL: PDOs off)"
            if fault == "heartbeat_loss":
                self.drive(arg).heartbeat_alive = False
                return f"{arg}: heartbeat stopped"
            if fault == "frame_loss":
                self.frame_loss = probability(arg, "frame loss probability")
                return f"frame loss {self.frame_loss:g}"
            if fault == "bus_off":
                seconds, _, bus = arg.partition(":")
                bus = bus or next(iter(self.networks))
                samples = int(math.ceil(bus_off_seconds(seconds) * self.vehicle.control.sample_rate))
                self.send_error_frame(bus, CAN_ERR_BUSOFF, bytes(8))
                self.bus_off_until[bus] = self.samples + samples
                for d in self.drives:          # the drives lose the bus: their abort connection option
                    if d.cfg.bus == bus:
                        d.on_bus = False
                        d.lose_connection()
                return f"bus {bus} off for {samples} samples (its drives as their abort connection option says)"
            if fault == "bit_errors":
                value, _, bus = arg.partition(":")
                p = probability(value, "bit error probability")
                buses = [bus] if bus else list(self.networks)
                for b in buses:
                    self.bit_errors[b] = p
                return f"bit errors with probability {p:g} a sample on {', '.join(buses)} (recovered: no frame lost)"
            # sensor_freeze (check_fault let nothing else through)
            self.frozen[arg] = self.last_sensor_frames.get(arg, [])
            return f"{arg} frozen"

    def clear(self, fault: str, arg: str = "") -> None:
        with self.lock:
            if fault == "drive_fault":
                self.drive(arg).clear_fault()
            elif fault == "drive_disabled":
                self.drive(arg).enable_input_open = False
            elif fault == "heartbeat_loss":
                self.drive(arg).heartbeat_alive = True
            elif fault == "frame_loss":
                self.frame_loss = 0.0
            elif fault == "bit_errors":
                self.bit_errors.clear()
            elif fault == "sensor_freeze":
                self.frozen.pop(arg, None)

    def drive(self, name: str) -> EmulatedDrive:
        for d in self.drives:
            if d.cfg.name == name:
                return d
        raise ValueError(f"no drive '{name}' (drives: {', '.join(d.cfg.name for d in self.drives)})")

    # --- the bus --------------------------------------------------------------------------------
    def bus_up(self, bus: str) -> bool:
        return self.samples >= self.bus_off_until.get(bus, 0)

    def send(self, bus: str, cob_id: int, data: bytes) -> None:
        if not self.bus_up(bus):
            return
        if self.frame_loss > 0.0 and self.rng.random() < self.frame_loss:
            self.frames_lost += 1
            return
        try:
            self.networks[bus].send_message(cob_id, data)
        except can.CanError as exc:
            log.warning("bus %s: send of 0x%03X failed: %s", bus, cob_id, exc)

    def on_sync(self, bus: str, data: bytes) -> None:
        with self.lock:
            if not self.bus_up(bus):
                return
            counter = data[0] if data else None
            self.sync_seen[bus] = counter
            live = [b for b in self.networks if self.bus_up(b)]
            if any(self.sync_seen[b] != counter for b in live) or counter == self.stepped_for and counter is not None:
                return                     # wait for the SYNC of the sample on every bus that is up
            # The counter says how many sample slots passed (realtime: the bridge skips the slots it
            # missed, and the vehicle moved on meanwhile, holding its torques).
            slots = 1 if self.stepped_for is None or counter is None else (counter - self.stepped_for) % SYNC_COUNTER_OVERFLOW
            self.stepped_for = counter
            if self.free_run is not None:
                log.warning("SYNC again after %.3f s without: the vehicle steps on the bus's SYNC again",
                            time.monotonic() - self.free_run["wall"])
                self.free_run, slots = None, 1
            self.advance(slots)
            self.last_step_wall = time.monotonic()
            if self.on_sample is not None:
                self.on_sample(self)
            frames = self.sensor_frames()
            beats = self.heartbeats_due()
            for b in live:
                self.answer(b, frames, beats)
            for d in self.drives:
                d.rpdo_fresh = False
            if self.on_answered is not None:    # after the answers: not on the bridge's critical path
                self.on_answered(self)

    def move_on(self, now: float) -> int:
        """Realtime (``free_run_after`` > 0): once no SYNC has come for that long, the vehicle goes
        on by the wall clock, one step per sample period since the last step, the drives applying
        what they hold (their last targets, or the quick-stop ramp once their heartbeat consumers
        have stopped them), and the drives' heartbeats go on. Nothing is sent that a SYNC would
        trigger, and ``on_answered`` (the ground truth of the tests, which mirrors the bridge's
        samples) is not called. A vehicle at rest with no drive enabled stays so without being
        stepped. Returns the slots that passed. The first SYNC after it steps one slot from here."""
        after = self.settings.free_run_after
        if after <= 0.0:
            return 0
        with self.lock:
            if self.last_step_wall is None or now - self.last_step_wall < after:
                return 0
            slots = int((now - self.last_step_wall) / self.dt)
            if slots <= 0:
                return 0
            st = self.plant.state
            driving = any(d.state == cia402.State.OPERATION_ENABLED for d in self.drives)
            if self.free_run is None:
                self.free_run = dict(wall=self.last_step_wall, sample=self.samples - 1, x=st.pose[0], y=st.pose[1],
                                     speed=float(np.hypot(*st.body_velocity[:2])), at_rest=False, driving=driving)
                # a warning while drives are enabled; a run that ended with its drives in quick
                # stop (every realtime run's end) is said as information
                (log.warning if driving else log.info)(
                    "t = %.4f s: no SYNC for %.0f ms: the vehicle moves on by the wall clock at %.2f m/s, each drive "
                    "applying what it holds", self.free_run["sample"] * self.dt, 1e3 * (now - self.last_step_wall),
                    self.free_run["speed"])
            self.stepped_for = None
            if self.free_run["at_rest"] and not driving:
                self.samples += slots              # it stays at rest: time passes, nothing to step
            else:
                self.advance(slots)
            self.last_step_wall += slots * self.dt
            self.free_run_slots += slots
            if self.on_sample is not None:
                self.on_sample(self)
            beats = self.heartbeats_due()
            for bus in self.networks:
                if self.bus_up(bus):
                    self.send_heartbeats(bus, beats)
            self.say_when_at_rest()
        return slots

    def say_when_at_rest(self) -> None:
        """Log once when a vehicle moving on without SYNC has come to rest (below AT_REST_SPEED and
        AT_REST_YAW_RATE for AT_REST_HOLD_S: a tyre's compliance rocks it back once after the wheels
        stop): how long after its last SYNC, and how far from where it was then."""
        run, st = self.free_run, self.plant.state
        if run["at_rest"]:
            return
        now = self.samples - 1
        if float(np.hypot(*st.body_velocity[:2])) > AT_REST_SPEED or abs(st.body_velocity[2]) > AT_REST_YAW_RATE:
            run["calm_since"] = None
            return
        if run.get("calm_since") is None:
            run["calm_since"], run["calm_pose"] = now, (float(st.pose[0]), float(st.pose[1]))
        if (now - run["calm_since"]) * self.dt < AT_REST_HOLD_S:
            return
        run["at_rest"] = True
        run["rest_after_s"] = (run["calm_since"] - run["sample"]) * self.dt
        run["distance_m"] = float(np.hypot(run["calm_pose"][0] - run["x"], run["calm_pose"][1] - run["y"]))
        (log.warning if run["driving"] else log.info)(
            "t = %.4f s: the vehicle is at rest, %.2f s and %.2f m after its last SYNC (from %.2f m/s)",
            run["calm_since"] * self.dt, run["rest_after_s"], run["distance_m"], run["speed"])

    def heartbeats_due(self) -> set:
        """The drives whose heartbeat goes out with this sample's answers: a heartbeat period's
        worth of sample slots since the drive's last one (the first sample: every drive's), on the
        drive's own phase of the grid. A sample of a bus then carries one drive's heartbeat rather
        than all four on one sample in four."""
        now = self.samples - 1
        due = set()
        for d in self.drives:
            if d.last_heartbeat is not None and now - d.last_heartbeat < self.heartbeat_every:
                continue
            d.last_heartbeat = now - (now - d.heartbeat_phase) % self.heartbeat_every
            due.add(d.cfg.name)
        return due

    def refresh_drives(self) -> None:
        """Each drive's bus state, and its PDO mapping once it is operational (the bridge wrote it)."""
        for d in self.drives:
            d.on_bus = self.bus_up(d.cfg.bus)
            if d.node.nmt.state == "OPERATIONAL" and not d.pdo_loaded:
                d.load_pdo_mapping()
                d.load_consumer()
            elif d.node.nmt.state != "OPERATIONAL":
                d.pdo_loaded = False

    def step_inputs(self) -> tuple:
        """Everything a step depends on besides the plant's and the sensors' state."""
        return tuple(d.inputs() for d in self.drives), tuple(sorted(self.bus_off_until.items())), self.samples

    def on_drive_input(self, drive: EmulatedDrive) -> None:
        """A drive took an RPDO. Once every drive that takes them has had the sample's, the physics
        steps at once, ahead of the SYNC, so that the SYNC is answered without waiting for the step
        (150-180 us on the critical path of a realtime run here). The step is kept if nothing it
        depends on changes before the SYNC; otherwise it is taken back: by an RPDO that changes an
        input (a second write in the sample: the next step ahead waits for all of it), or at the
        SYNC (a fault, an SDO write), which then steps as usual."""
        with self.lock:
            if self.speculation is not None:
                if self.speculation[0] == self.step_inputs():
                    return                         # the same again (a quick stop written twice)
                self.take_back()
                for d in self.drives:
                    d.rpdo_fresh = d is drive
            if self.samples == 0 or not all(d.rpdo_fresh for d in self.drives if d.takes_rpdos):
                return
            self.refresh_drives()
            inputs = self.step_inputs()
            before = self.snapshot()
            self.step_once()
            self.speculation = (inputs, self.snapshot())
            self.restore(before)           # until the SYNC, the vehicle is the one last reported

    def snapshot(self) -> tuple:
        return self.plant.snapshot(), self.sensors.snapshot(), self.motor_torques, self.sample

    def restore(self, snapshot: tuple) -> None:
        plant, sensors, self.motor_torques, self.sample = snapshot
        self.plant.restore(plant)
        self.sensors.restore(sensors)

    def take_back(self) -> None:
        """Drop the step taken ahead (the vehicle was never moved to it)."""
        self.speculation = None
        self.steps_ahead_dropped += 1

    def step_once(self) -> None:
        """One sample slot of physics: the drives' torques (held; the quick-stop ramp the drives'
        own), then the sensors."""
        st = self.plant.state
        stop_drive, stop_steer = controlled_stop_torques(st.omega, st.delta_rate, self.stop_torque)
        drive, steer = np.zeros(4), np.zeros(4)
        for d in self.drives:
            w = d.cfg.wheel
            if d.cfg.kind == "drive":
                drive[w] = d.motor_torque(stop_drive[w])
            else:
                steer[w] = d.motor_torque(stop_steer[w])
        self.motor_torques = (drive, steer)
        self.plant.step(drive, steer)
        self.sample = self.sensors.sample(self.plant.state, self.plant.outputs)

    def advance(self, slots: int = 1) -> None:
        """``slots`` samples on: the drives' torques for that many steps (not before the first
        report), then the sensors; a magnet fix of a slot in between is not sent. A step taken
        ahead for this SYNC stands if it was for one slot and its inputs are unchanged."""
        self.refresh_drives()
        ahead = False
        if self.speculation is not None:
            if slots == 1 and self.speculation[0] == self.step_inputs():
                self.restore(self.speculation[1])
                self.speculation = None
                self.steps_ahead_kept += 1
                ahead = True
            else:
                self.take_back()
        if self.samples == 0:
            slots = 1                      # the first SYNC reports the initial state
            self.sample = self.sensors.sample(self.plant.state, self.plant.outputs)
        elif not ahead:
            for _ in range(slots):
                self.step_once()
        s = self.sample
        for d in self.drives:
            d.sample_index = self.samples + slots - 1
            w = d.cfg.wheel
            k = 0 if d.cfg.kind == "drive" else 1
            if d.cfg.kind == "drive":
                d.report(s.wheel_angle[w], s.omega[w], self.motor_torques[k][w])
            else:
                d.report(s.delta[w], s.delta_rate[w], self.motor_torques[k][w])
        self.samples += slots

    def sensor_frames(self) -> dict:
        """{sensor: [(cob_id, data)]} of this sample (a frozen sensor repeats its last frames)."""
        s = self.sample
        frames = {"imu": [self.encode("Imu", YawRate=s.gyro_z, AccelX=s.accel[0], AccelY=s.accel[1])],
                  "magnet_grid": []}
        if s.magnet is not None:
            counter = (self.samples - 1) % 256
            frames["magnet_grid"] = [self.encode("MagnetGridPosition", PositionX=s.magnet[0], PositionY=s.magnet[1]),
                                     self.encode("MagnetGridHeading", Heading=s.magnet[2], FixCounter=counter)]
        for sensor in list(frames):
            if sensor in self.frozen:
                frames[sensor] = self.frozen[sensor]
            elif frames[sensor]:
                self.last_sensor_frames[sensor] = frames[sensor]
        return frames

    def encode(self, message: str, **signals) -> tuple:
        m = self.db.get_message_by_name(message)
        return m.frame_id, m.encode(signals, strict=False)

    def answer(self, bus: str, sensor_frames: dict, heartbeats: set) -> None:
        """The sample's frames on ``bus``: the sensor units first (they answer the SYNC at once; a
        bus keeps its order, so the bridge has them when the last drive has answered), the drives'
        TPDOs, the heartbeats that are due; first, with ``bit_errors``, perhaps an error frame."""
        if self.bit_errors.get(bus, 0.0) > 0.0 and self.rng.random() < self.bit_errors[bus]:
            self.send_error_frame(bus, BIT_ERROR_ID, BIT_ERROR_DATA)
            self.bit_errors_sent += 1
        for sensor, frames in sensor_frames.items():
            if self.cfg.sensor_bus[sensor] == bus:
                for cob, data in frames:
                    self.send(bus, cob, data)
        for d in self.drives:
            if d.cfg.bus == bus:
                d.transmit(lambda cob, data, b=bus: self.send(b, cob, data), self.stepped_for)
        self.send_heartbeats(bus, heartbeats)

    def send_error_frame(self, bus: str, can_id: int, data: bytes) -> None:
        """An error frame on ``bus`` as SocketCAN reports one (``can_id``: its error classes)."""
        self.networks[bus].bus.send(can.Message(arbitration_id=can_id, is_error_frame=True, is_extended_id=False,
                                                dlc=8, data=data))

    def send_heartbeats(self, bus: str, heartbeats: set) -> None:
        """The heartbeats of the drives named in ``heartbeats`` on ``bus`` (each drive's NMT state)."""
        for d in self.drives:
            if d.cfg.name in heartbeats and d.cfg.bus == bus and d.heartbeat_alive and \
                    d.node.nmt.state != "INITIALISING":
                self.send(bus, 0x700 + d.cfg.node_id, bytes([self._nmt_code[d.node.nmt.state]]))
