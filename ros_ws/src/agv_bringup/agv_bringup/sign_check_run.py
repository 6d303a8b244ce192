"""``scripts/agv sign-check``: the bridge and the sign check (agv_hw_bridge.sign_check) started
together, with the vehicle emulator on stands unless the vehicle is real, supervised as a run's
nodes are: each dies with this process, SIGINT/SIGTERM stop all of them, and the exit status is the
check's (0 passed, 1 failed, 128 + the signal when stopped). The check's lines are shown as they
come; the nodes' logs and parameter files are kept in the run folder.

In realtime (a real vehicle's check) the nodes run under SCHED_FIFO at the control chain's priority,
pinned as a run's bridge and emulator are, once the bridge cycles and the check has started: the
check's pushes are then not cut short by whatever else the computer runs (a push cut short is
pushed again, three times at most). Before that they import and configure at normal priority."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import yaml

from agv_common.paths import node_executable

from .interrupts import held_by_the_run
from .processes import NodeProcesses, run_environment
from .run_params import SIGN_CHECK_MULTICAST_GROUP, RunError, can_config_of
from .scheduling import CHAIN_PRIORITY
from .spec import BRIDGE_PLANT, NodeSpec, ProcessGroup

CHECK = "sign_check"
BRIDGE = "hw_bridge_node"
EMULATOR = "vehicle_emulator"
SAID = f"[{CHECK}]:"               # the check's own lines in its log (rcutils' console format)
CYCLING = "cycling started"        # the bridge's line once its drives are up and it sends SYNC
# The check answers the bridge's joint states as the control chain does: at the chain's priority, on
# the other CPU than the bridge's (with the emulator, which waits for the command it answers).
CHECK_SPEC = NodeSpec(CHECK, "agv_hw_bridge", CHECK, "agv_hw_bridge.sign_check_node", "agv_sign_check",
                      CHAIN_PRIORITY, 1)


@dataclass(frozen=True)
class SignCheckOptions:
    emulator: bool = True                  # False: a real vehicle on the buses
    can_interface: str = "udp_multicast"
    can_channels: tuple = ()               # "BUS=CHANNEL"; (): a bus pair of the run's own (emulator)
    bridge_params: str = ""                # the vehicle's CAN configuration ('' = the package's)
    emulator_params: str | None = None     # the emulated vehicle's (None: the bridge's)
    mode: str = ""                         # lockstep | realtime; '': lockstep with the emulator, else realtime
    joints: tuple = ()                     # (): all eight
    torque_share: float = 0.1
    ground: bool = False                   # the ground check: all drives forward together, on the ground
    run_dir: str = ""
    timeout: float = 180.0                 # the whole check, from the start of the nodes [s]
    scheduling: str = "auto"               # auto: SCHED_FIFO in realtime when allowed | realtime | default


class SignCheckRun:
    def __init__(self, opts: SignCheckOptions, root: Path, say=print):
        self.opts = opts
        self.say = say
        stamp = time.strftime("%Y%m%d-%H%M%S")
        self.run_dir = Path(opts.run_dir) if opts.run_dir else root / "runs" / f"{stamp}_sign_check"
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.mode = opts.mode or ("lockstep" if opts.emulator else "realtime")
        self.env = run_environment()
        self.processes = NodeProcesses(self.run_dir, self.env, lambda text: say(f"[agv sign-check] {text}"))
        self.interrupted: int | None = None
        self.check_started = False         # the check said its first line (its node is up)
        self.scheduled = False             # the scheduling was settled (SCHED_FIFO or not)
        self.traces = self.run_dir / "sign_check_traces.npz"   # the check writes them at its end
        self.traces.unlink(missing_ok=True)                      # not an earlier check's (--run-dir again)
        self.can_config = None             # the bridge's CAN configuration, once parameters() loaded it

    def parameters(self) -> dict:
        """Each node's parameters; RunError when the CAN configuration (or the vehicle parameters
        it is checked against) is wrong."""
        o = self.opts
        from agv_hw_bridge.buses import run_bus_channels
        _, cfg = can_config_of(BRIDGE, {"bridge_params_file": o.bridge_params})
        # On udp_multicast with the emulator, a bus pair of the run's own (one multicast port per bus
        # the configuration names): runs beside do not cross-talk.
        channels = run_bus_channels(o.can_interface, o.can_channels, o.emulator, SIGN_CHECK_MULTICAST_GROUP,
                                    tuple(cfg.buses))
        bus = dict(can_interface=o.can_interface, can_channels=channels)
        params = {BRIDGE: dict(bus, bridge_params_file=o.bridge_params, time_mode=self.mode, autostart=True),
                  CHECK: dict(joints=list(o.joints) or [""], torque_share=float(o.torque_share), ground=o.ground,
                              trace_file=str(self.traces))}
        if o.emulator:
            vehicle = o.bridge_params if o.emulator_params is None else o.emulator_params
            params[EMULATOR] = dict(bus, bridge_params_file=vehicle, wheels_off_ground=not o.ground)
        self.can_config = cfg
        return params

    def buses_problem(self, bridge: dict) -> str | None:
        """Why the bridge's buses cannot be opened here (agv_hw_bridge.buses.bus_channels_problem)."""
        from agv_hw_bridge.buses import bus_channels_problem
        return bus_channels_problem(bridge["can_interface"], self.can_config, bridge["can_channels"])

    def run(self) -> int:
        with held_by_the_run(self._on_signal):
            try:
                code = self._run()
            finally:
                self.processes.shutdown(at_once=True)
        if self.interrupted is None:
            self.plot()                    # after the nodes: the bridge does not hold the drives meanwhile
        return code

    def _on_signal(self, signum: int) -> None:
        self.interrupted = signum

    def _run(self) -> int:
        try:
            params = self.parameters()
            problem = self.buses_problem(params[BRIDGE])
        except RunError as exc:
            problem = str(exc)
        if problem:
            self.say(f"[agv sign-check] FAILED before any node started: {problem}")
            return 1
        (self.run_dir / "params").mkdir(exist_ok=True)
        on = "on the ground" if self.opts.ground else "on stands"
        where = f"the vehicle emulator {on}" if self.opts.emulator else "the vehicle"
        self.say(f"[agv sign-check] {where}, {self.mode}, {self.opts.can_interface}; logs in {self.run_dir}")
        if not self.opts.emulator:
            self.say("[agv sign-check] " + ("the vehicle on the ground with a metre clear ahead" if self.opts.ground
                                            else "the wheels must be off the ground")
                     + ", the emergency stop in reach")
        for name in (EMULATOR, BRIDGE, CHECK):
            if name not in params:
                continue
            pfile = self.run_dir / "params" / f"{name}.yaml"
            pfile.write_text(yaml.safe_dump({name: {"ros__parameters": params[name]}}))
            self.processes.launch(name, [node_executable("agv_hw_bridge", name), "--ros-args", "--params-file",
                                         str(pfile)])
        check = self.processes.procs[CHECK]
        shown = 0
        deadline = time.monotonic() + self.opts.timeout
        while True:
            shown = self.show_new_lines(shown)
            code = check.poll()
            if code is not None:
                self.show_new_lines(shown, final=True)
                return code
            if self.interrupted is not None:
                self.say(f"[agv sign-check] stopped by signal {self.interrupted}")
                return 128 + self.interrupted
            try:
                self.schedule_when_up()
            except RunError as exc:
                self.say(f"[agv sign-check] FAILED: {exc}")
                return 1
            for name, proc in self.processes.procs.items():
                if name != CHECK and proc.poll() is not None:
                    tail = "\n    ".join(self.processes.logs[name].read_text().splitlines()[-5:])
                    self.say(f"[agv sign-check] FAILED: {name} ended (exit {proc.returncode}); log "
                             f"{self.processes.logs[name]}:\n    {tail}")
                    return 1
            if time.monotonic() > deadline:
                self.say(f"[agv sign-check] FAILED: not finished within {self.opts.timeout:.0f} s")
                return 1
            time.sleep(0.05)

    def scheduling(self) -> str:
        """The option's, where auto is SCHED_FIFO (when allowed) in realtime only: a lockstep check
        waits for every answer and has no deadline to keep."""
        if self.opts.scheduling == "auto" and self.mode != "realtime":
            return "default"
        return self.opts.scheduling

    def schedule_when_up(self) -> None:
        """Once the bridge cycles and the check has started (every node imported and configured at
        normal priority), the nodes under SCHED_FIFO and pinned (NodeProcesses.schedule), once;
        RunError when --scheduling realtime is not permitted."""
        if self.scheduled or not self.check_started:
            return
        try:
            if CYCLING not in self.processes.logs[BRIDGE].read_text():
                return
        except OSError:
            return
        self.scheduled = True
        groups = [ProcessGroup(spec.name, (spec,)) for spec in (*BRIDGE_PLANT, CHECK_SPEC)
                  if spec.name in self.processes.procs]
        self.processes.schedule(groups, self.scheduling(), lockstep=self.mode == "lockstep")

    def plot(self) -> None:
        """plots/sign_check.png of the pushes, when the check wrote its traces."""
        if not self.traces.exists():
            return
        from .sign_check_plot import plot
        try:
            self.say(f"[agv sign-check] plot {plot(self.traces, self.run_dir / 'plots' / 'sign_check.png')}")
        except (OSError, ValueError, KeyError) as exc:
            self.say(f"[agv sign-check] the pushes could not be plotted from {self.traces}: {exc}")

    def show_new_lines(self, shown: int, final: bool = False) -> int:
        """Print the check's lines its log got since ``shown`` of them; returns how many there are."""
        try:
            text = self.processes.logs[CHECK].read_text()
        except OSError:
            return shown
        lines = text.splitlines()
        complete = lines if final or text.endswith("\n") else lines[:-1]   # the last may still be written
        for line in complete[shown:]:
            if SAID in line:
                self.check_started = True
                self.say(f"[sign check] {line.split(SAID, 1)[1].strip()}")
        return max(shown, len(complete))
