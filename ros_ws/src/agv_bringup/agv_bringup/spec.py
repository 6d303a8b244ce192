"""What a run is: the node graph (which nodes, their scheduling, the order a sample passes them, the
links the first sample needs) and the options of one run, validated when they are made."""

from __future__ import annotations

import signal
from dataclasses import dataclass, field

from .run_params import RunError
from .scheduling import AHEAD_PRIORITY, CHAIN_PRIORITY, RECORDER_PRIORITY

__all__ = ["BRIDGE_PLANT", "CHAIN", "CHAIN_LINKS", "CHAIN_SHARED", "COMPOSED_LINKS", "CONTROL_CHAIN", "GRAPH", "LAYOUTS", "NodeSpec",
           "ProcessGroup", "REQUIRED_MATCHES", "RunError", "RunInterrupted", "RunOptions", "STOP_GRACE_S", "chain_of",
           "graph_of", "in_process_subscribers", "process_groups"]


class RunInterrupted(RunError):
    """SIGINT or SIGTERM stopped the run; ``signum`` says which (exit status 128 + signum)."""

    def __init__(self, signum: int):
        super().__init__(f"interrupted by {signal.Signals(signum).name}: every node stopped")
        self.signum = signum


@dataclass(frozen=True)
class NodeSpec:
    name: str
    package: str
    executable: str
    params_module: str                  # the module whose PARAMS the node declares
    status_name: str                    # the name of its DiagnosticStatus
    priority: int = 0                   # its SCHED_FIFO priority (0: normal scheduling)
    path_position: int | None = None    # place on the sample's critical path (CPU pinning)
    host: str = "vehicle"               # --split: the computer it runs on (vehicle or desk)


GRAPH = (
    NodeSpec("recorder_node", "agv_bringup", "recorder_node", "agv_bringup.recorder", "agv_recorder",
             RECORDER_PRIORITY, host="desk"),
    NodeSpec("plant_sim_node", "agv_plant_sim", "plant_sim_node", "agv_plant_sim.node", "agv_plant_sim",
             CHAIN_PRIORITY, 0),
    NodeSpec("estimator_node", "agv_estimation", "estimator_node", "agv_estimation.node", "agv_estimation",
             CHAIN_PRIORITY, 1),
    NodeSpec("trajectory_node", "agv_trajectory", "trajectory_node", "agv_trajectory.node", "agv_trajectory",
             AHEAD_PRIORITY, host="desk"),
    NodeSpec("dia_node", "agv_dia", "dia_node", "agv_dia.node", "agv_dia", CHAIN_PRIORITY, 2, host="desk"),
    NodeSpec("servo_node", "agv_servos", "servo_node", "agv_servos.node", "agv_servos", CHAIN_PRIORITY, 3),
)
# The order a sample passes the nodes (the liveness check names the first that holds it up).
CHAIN = ("plant_sim_node", "estimator_node", "trajectory_node", "dia_node", "servo_node")
# --plant bridge: the hardware bridge in the simulator's place, the vehicle emulator behind it on
# the CAN bus (outside the topic chain: it answers the bridge's SYNC, not a topic). The emulator is
# the vehicle, so it is on the critical path: at the chain's priority, on the other CPU than the
# bridge's. On the bridge's CPU the two took 73-78 % of it and every frame waited for the other's
# work: SYNC to command p50 1.63-1.81 ms and 0.85-10.8 % late in 4 realtime J-turns, against
# 1.22-1.29 ms and 0.04-0.20 % on the chain's CPU (4 runs, alternating; the bridge decodes a drive's
# answer while the emulator sends the next). Above the chain's priority, so that it would preempt a
# chain late with the sample before, it was worse: 31-62 % late against 18-58 % in 4 alternating
# pairs (2026-12-25, a slow host), the chain's part p50 0.98-2.50 ms against 0.79-1.05 ms.
BRIDGE_PLANT = (
    NodeSpec("vehicle_emulator", "agv_hw_bridge", "vehicle_emulator", "agv_hw_bridge.emulator_node",
             "agv_vehicle_emulator", CHAIN_PRIORITY, 1),
    NodeSpec("hw_bridge_node", "agv_hw_bridge", "hw_bridge_node", "agv_hw_bridge.node", "agv_hw_bridge",
             CHAIN_PRIORITY, 0),
)


# The nodes a sample starts from: the vehicle's side of the topic contract.
VEHICLE_SIDE = ("plant_sim_node", "hw_bridge_node")


def graph_of(plant: str, emulator: bool = True) -> tuple:
    """The run's nodes: GRAPH, or with the bridge (and the emulator, unless a real vehicle is on the
    bus) in the simulator's place."""
    if plant == "sim":
        return GRAPH
    return tuple(n for n in GRAPH if n.name != "plant_sim_node") + tuple(
        n for n in BRIDGE_PLANT if emulator or n.name != "vehicle_emulator")


def chain_of(plant: str) -> tuple:
    return CHAIN if plant == "sim" else ("hw_bridge_node",) + CHAIN[1:]

# --layout chain: the control chain's nodes in one process, the topics between them carried by a
# direct call (agv_common.wire.LocalLinks): a sample then wakes two processes (simulator, chain)
# instead of four. The plant, the trajectory and the recorder keep their own processes.
CONTROL_CHAIN = ("estimator_node", "dia_node", "servo_node")
CHAIN_LINKS = ("/agv/state_estimate", "/agv/friction_estimate", "/agv/wheel_references")
# ... and the joint states, which the estimator and the servos both take, taken once there and
# handed to the servos (which only keep them) before the estimator (whose callback runs the chain).
CHAIN_SHARED = ("/agv/joint_states",)
# --layout composed: every topic of the loop linked in the process but the actuator command, which
# closes the loop: in lockstep the simulator steps on it and publishes the next sample, so a direct
# call there would nest the whole run in one call. That one stays a DDS delivery.
COMPOSED_LINKS = ("/clock", "/agv/reference", "/agv/joint_states", "/agv/imu", "/agv/magnet_grid",
                  "/agv/sim/ground_truth", "/agv/sim/plant_state", "/agv/dia/status", "/agv/servos/status",
                  *CHAIN_LINKS)
# --layout bridge_chain (--plant bridge, realtime): the hardware bridge in the control chain's
# process, the vehicle's topics handed over by a direct call both ways: the joint states, the IMU
# and the magnet-grid fix to the estimator (and the servos), the actuator command back to the
# bridge, which writes the RPDOs in the same call. A sample then wakes no process between the
# drives' answers and the RPDOs. Realtime only: there the next SYNC waits for the wall clock, in
# lockstep it would follow the command inside that call and nest the whole run in it.
BRIDGE_CHAIN_LINKS = (*CHAIN_LINKS, "/agv/joint_states", "/agv/imu", "/agv/magnet_grid", "/agv/actuator_command")
LAYOUTS = ("separate", "chain", "composed", "bridge_chain")


@dataclass(frozen=True)
class ProcessGroup:
    """One process of a run: a node's own (``composed`` False) or several nodes on one executor
    (agv_bringup.composed, with ``links`` carried in the process)."""
    name: str
    nodes: tuple
    composed: bool = False
    links: tuple = ()
    shared: tuple = ()      # topics from other processes taken once for all their subscriptions here

    @property
    def priority(self) -> int:
        return max(n.priority for n in self.nodes)

    @property
    def path_position(self) -> int | None:
        positions = [n.path_position for n in self.nodes if n.path_position is not None]
        return min(positions) if positions else None


def process_groups(specs, layout: str) -> list:
    """The processes of a run of ``specs`` in ``layout``: one per node (separate), the control chain
    in one (chain), or all in one (composed)."""
    if layout == "composed":
        return [ProcessGroup("composed_graph", tuple(specs), True, COMPOSED_LINKS)]
    if layout == "bridge_chain":
        chain = tuple(n for n in specs if n.name in ("hw_bridge_node", *CONTROL_CHAIN))
        return [ProcessGroup(n.name, (n,)) for n in specs if n not in chain] + [
            ProcessGroup("control_chain", chain, True, BRIDGE_CHAIN_LINKS)]
    chain = tuple(n for n in specs if layout == "chain" and n.name in CONTROL_CHAIN)
    groups = [ProcessGroup(n.name, (n,)) for n in specs if n not in chain]
    if chain:
        groups.append(ProcessGroup("control_chain", chain, True, CHAIN_LINKS, CHAIN_SHARED))
    return groups


def in_process_subscribers(layout: str, required: dict) -> dict:
    """{topic: subscriptions served in their publisher's process} of ``layout``, given the
    ``required`` {topic: (publishers, subscribers)}: they do not show in the DDS graph. In the
    chain each linked topic has one reader there (the DIA or the servos), and the joint states'
    two readers share one subscription; composed, all linked topics' readers are there."""
    if layout == "chain":
        return {topic: 1 for topic in CHAIN_LINKS + CHAIN_SHARED}
    if layout == "bridge_chain":      # the joint states' two readers (estimator, servos) are both there
        return {topic: 2 if topic == "/agv/joint_states" else 1 for topic in BRIDGE_CHAIN_LINKS}
    if layout == "composed":
        return {topic: subs for topic, (_, subs) in required.items() if topic in COMPOSED_LINKS}
    return {}


# (topic, publishers, subscribers) that must be matched before the start.
REQUIRED_MATCHES = (
    ("/clock", 1, 1), ("/agv/reference", 1, 1), ("/agv/state_estimate", 1, 1),
    ("/agv/wheel_references", 1, 1), ("/agv/actuator_command", 1, 1), ("/agv/joint_states", 1, 2),
    ("/agv/imu", 1, 1), ("/agv/magnet_grid", 1, 1),
)
STOP_GRACE_S = 1.5       # a node gets this long after SIGINT before it is killed


@dataclass(frozen=True)
class RunOptions:
    manoeuvre: str = "j_turn"
    csv_path: str = ""
    mode: str = "lockstep"
    closed_loop: bool = True
    slip_compensation: bool = True
    plant_mu: object = 1.0        # the plant's friction: one for every wheel, or four [1L, 1R, 2L, 2R]
    floor_patches: tuple = ()     # "X0,X1,Y0,Y1=MU[@T0,T1]" (agv_plant_sim.plant.FloorPatch) over plant_mu
    plant: str = "sim"            # sim: plant_sim_node; bridge: hw_bridge_node + vehicle_emulator over CAN
    inject: tuple = ()            # --plant bridge: faults for the emulator, "FAULT[:ARG]@T"
    emulator: bool = True         # --plant bridge: the vehicle emulator on the bus (False: a real vehicle)
    can_interface: str = "udp_multicast"   # --plant bridge: python-can interface
    can_channels: tuple = ()      # --plant bridge: "BUS=CHANNEL" ((): a bus pair of the run's own)
    bridge_params: str = ""       # --plant bridge: the vehicle's CAN configuration ("": agv_hw_bridge's)
    params_file: str = ""
    bag: str = ""
    record: bool = True
    force: bool = False
    settle: float = 1.0
    run_dir: str = ""
    quiet: bool = False
    layout: str = "separate"      # separate: a process per node; chain: the control chain in one; composed: all in one
    split: bool = False           # vehicle and desk nodes on two hosts (network namespaces) joined by a link
    measure_hops: bool = False    # report the per-hop DDS latency of every subscription (on with split)
    scheduling: str = "auto"      # control chain under SCHED_FIFO: auto (when allowed) | realtime | default
    cpu_idle: str = "auto"        # realtime: idle CPUs poll (auto: with SCHED_FIFO, not on a VM) | poll | sleep
    duration: float = 0.0         # > 0: stop at this simulated time instead of the manoeuvre's end
    startup_timeout: float = 60.0
    stall_timeout: float = 1.5    # lockstep: no progress for this long (wall) fails the run
    rate: float = 0.0             # the loop's sample rate [Hz] (0: the vehicle parameters' own, 400)
    overrides: dict = field(default_factory=dict)   # {node_name: {param: value}} for tests and tools

    @property
    def composed(self) -> bool:
        """Every node in one process."""
        return self.layout == "composed"

    @property
    def sample_rate(self) -> float:
        """The loop's sample rate of the run [Hz]: ``rate``, or the packaged vehicle parameters'."""
        if self.rate:
            return float(self.rate)
        from agv_vehicle import load_vehicle_params
        return load_vehicle_params().control.sample_rate

    @property
    def wheel_mu(self) -> list:
        """The plant's friction of each wheel [1L, 1R, 2L, 2R]."""
        if isinstance(self.plant_mu, (tuple, list)):
            return [float(mu) for mu in self.plant_mu]
        return [float(self.plant_mu)] * 4

    def __post_init__(self) -> None:
        from agv_plant_sim.plant import floor_patches_from
        try:
            floor_patches_from(self.floor_patches)
        except ValueError as exc:
            raise RunError(str(exc)) from None
        checks = (
            (self.mode in ("lockstep", "realtime"), f"mode '{self.mode}' is not lockstep or realtime"),
            (self.plant in ("sim", "bridge"), f"plant '{self.plant}' is not sim or bridge"),
            (self.plant == "bridge" or not self.inject, "faults are injected by the vehicle emulator: --plant bridge"),
            (self.layout in LAYOUTS, f"layout '{self.layout}' is not one of {', '.join(LAYOUTS)}"),
            (self.plant == "sim" or self.layout != "composed", "--composed runs the simulator, not the bridge"),
            (self.layout != "bridge_chain" or (self.plant == "bridge" and self.mode == "realtime"),
             "--layout bridge_chain puts the hardware bridge in the control chain's process: --plant bridge "
             "--mode realtime (in lockstep the next SYNC would follow each command inside its call)"),
            (not (self.split and self.layout != "separate"),
             "--split puts the nodes on two hosts, each in its own process (--layout separate)"),
            (self.emulator or not self.inject, "faults are injected by the vehicle emulator (not with --no-emulator)"),
            (self.plant == "bridge" or not self.bridge_params,
             "--bridge-params is the hardware bridge's CAN configuration: --plant bridge"),
            (self.plant == "bridge" or not self.can_channels,
             "--can-channel is a bus of the hardware bridge: --plant bridge"),
            (self.can_interface in ("udp_multicast", "socketcan", "virtual"),
             f"CAN interface '{self.can_interface}' is not udp_multicast, socketcan or virtual"),
            (self.can_interface != "virtual" or not self.emulator,
             "the virtual CAN interface stays within one process: the bridge and the emulator are two"),
            (self.scheduling in ("auto", "realtime", "default"),
             f"scheduling '{self.scheduling}' is not one of auto, realtime, default"),
            (self.cpu_idle in ("auto", "poll", "sleep"), f"CPU idle '{self.cpu_idle}' is not one of auto, poll, sleep"),
            (self.cpu_idle != "poll" or self.mode == "realtime", "--cpu-idle poll is for --mode realtime"),
            (len(self.wheel_mu) == 4 and all(0.05 <= mu <= 3.0 for mu in self.wheel_mu),
             f"plant mu {self.plant_mu} must be one value or four, each within [0.05, 3]"),
            (0.0 <= self.settle <= 60.0, f"settle {self.settle} s must be within [0, 60] s"),
            (0.0 <= self.duration <= 3600.0, f"duration {self.duration} s must be within [0, 3600] s"),
            (1.0 <= self.startup_timeout <= 600.0, f"startup timeout {self.startup_timeout} s must be within [1, 600] s"),
            (0.2 <= self.stall_timeout <= 60.0, f"stall timeout {self.stall_timeout} s must be within [0.2, 60] s"),
            (self.rate == 0.0 or 50.0 <= self.rate <= 2000.0,
             f"rate {self.rate} Hz must be within [50, 2000] Hz (0: the vehicle parameters' rate)"),
            (bool(self.manoeuvre) or bool(self.csv_path), "a manoeuvre or a CSV file is needed"),
        )
        for ok, message in checks:
            if not ok:
                raise RunError(message)
