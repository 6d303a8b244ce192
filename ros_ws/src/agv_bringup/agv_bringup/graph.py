"""The node-graph runner: starts each node as its own process (the installed executable, as
``ros2 run`` would, with ``--ros-args --params-file``), waits until every node is up and every link
the first sample needs is matched, starts the simulator, shows progress, watches liveness, stops
after the manoeuvre plus a settling time and shuts everything down (SIGINT, bounded wait, then
kill). Launch is not available here, so this is the launch file.

Supervision: every node gets the runner's pid (``AGV_SUPERVISOR_PID``) and dies with it
(parent-death signal); SIGINT/SIGTERM to the runner stop the whole run within 2 s and end it with
:class:`RunInterrupted`. A node that dies, hangs, stops making progress or stays in its safe hold
ends the run with a :class:`RunError` naming it and the cause (agv_bringup.liveness).
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from agv_common.paths import node_executable
from agv_common.supervision import SUPERVISOR_ENV

from .liveness import LivenessMonitor, links_missing, parse_links
from .procstat import machine_cpu_times, process_cpu_seconds, steal_share
from .run_params import RunError, build_trajectory, node_parameters
from .scheduling import (AHEAD_PRIORITY, CHAIN_PRIORITY, RECORDER_PRIORITY, chain_cpus, pin_to_cpu,
                         promote_to_realtime)

__all__ = ["GRAPH", "GraphRun", "NodeSpec", "RunError", "RunInterrupted", "RunOptions"]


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


GRAPH = (
    NodeSpec("recorder_node", "agv_bringup", "recorder_node", "agv_bringup.recorder", "agv_recorder",
             RECORDER_PRIORITY),
    NodeSpec("plant_sim_node", "agv_plant_sim", "plant_sim_node", "agv_plant_sim.node", "agv_plant_sim",
             CHAIN_PRIORITY, 0),
    NodeSpec("estimator_node", "agv_estimation", "estimator_node", "agv_estimation.node", "agv_estimation",
             CHAIN_PRIORITY, 1),
    NodeSpec("trajectory_node", "agv_trajectory", "trajectory_node", "agv_trajectory.node", "agv_trajectory",
             AHEAD_PRIORITY),
    NodeSpec("dia_node", "agv_dia", "dia_node", "agv_dia.node", "agv_dia", CHAIN_PRIORITY, 2),
    NodeSpec("servo_node", "agv_servos", "servo_node", "agv_servos.node", "agv_servos", CHAIN_PRIORITY, 3),
)
# The order a sample passes the nodes (the liveness check names the first that holds it up).
CHAIN = ("plant_sim_node", "estimator_node", "trajectory_node", "dia_node", "servo_node")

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
    plant_mu: float = 1.0
    params_file: str = ""
    bag: str = ""
    record: bool = True
    force: bool = False
    settle: float = 1.0
    run_dir: str = ""
    quiet: bool = False
    composed: bool = False        # all nodes in one process (one executor) instead of one each
    scheduling: str = "auto"      # control chain under SCHED_FIFO: auto (when allowed) | realtime | default
    duration: float = 0.0         # > 0: stop at this simulated time instead of the manoeuvre's end
    startup_timeout: float = 60.0
    stall_timeout: float = 1.5    # lockstep: no progress for this long (wall) fails the run
    overrides: dict = field(default_factory=dict)   # {node_name: {param: value}} for tests and tools

    def __post_init__(self) -> None:
        checks = (
            (self.mode in ("lockstep", "realtime"), f"mode '{self.mode}' is not lockstep or realtime"),
            (self.scheduling in ("auto", "realtime", "default"),
             f"scheduling '{self.scheduling}' is not one of auto, realtime, default"),
            (0.05 <= self.plant_mu <= 3.0, f"plant mu {self.plant_mu} must be within [0.05, 3]"),
            (0.0 <= self.settle <= 60.0, f"settle {self.settle} s must be within [0, 60] s"),
            (0.0 <= self.duration <= 3600.0, f"duration {self.duration} s must be within [0, 3600] s"),
            (1.0 <= self.startup_timeout <= 600.0, f"startup timeout {self.startup_timeout} s must be within [1, 600] s"),
            (0.2 <= self.stall_timeout <= 60.0, f"stall timeout {self.stall_timeout} s must be within [0.2, 60] s"),
            (bool(self.manoeuvre) or bool(self.csv_path), "a manoeuvre or a CSV file is needed"),
        )
        for ok, message in checks:
            if not ok:
                raise RunError(message)


class GraphRun:
    def __init__(self, opts: RunOptions, root: Path):
        self.opts = opts
        self.root = root
        self.trajectory, _ = build_trajectory(opts)
        name = Path(opts.csv_path).stem if opts.csv_path else opts.manoeuvre
        stamp = time.strftime("%Y%m%d-%H%M%S")
        self.run_dir = Path(opts.run_dir) if opts.run_dir else root / "runs" / f"{stamp}_{name}"
        self.bag_path = None
        if opts.record:
            self.bag_path = Path(opts.bag) if opts.bag else root / "bags" / f"{stamp}_{name}"
            if self.bag_path.exists() and not opts.force:
                raise RunError(f"bag directory {self.bag_path} exists already (use --force to overwrite)")
        self.params = node_parameters(opts, self.nodes(), self.trajectory, self.bag_path)
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}
        self.end_time = opts.duration if opts.duration > 0 else self.trajectory.duration + opts.settle
        self.env = dict(os.environ)
        self.env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        self.env["ROS_DOMAIN_ID"] = os.environ.get("AGV_ROS_DOMAIN_ID", str(random.randint(1, 99)))
        self.env[SUPERVISOR_ENV] = str(os.getpid())
        self.exit_codes: dict[str, int | None] = {}
        self.realtime = False      # the nodes run under SCHED_FIFO (set at the start)
        self.machine_start = self.machine_end = None   # /proc/stat around the stepping phase
        self.cpu: dict[str, float] = {}
        self.cpu_start: dict[str, float] = {}
        self.wall = 0.0
        self.sim_time = 0.0
        self.liveness: LivenessMonitor | None = None
        self.interrupted: int | None = None
        self.failed_at: float | None = None   # wall time the run was found failed

    def say(self, text: str) -> None:
        if not self.opts.quiet:
            print(f"[agv run] {text}", flush=True)

    def nodes(self):
        return [n for n in GRAPH if self.opts.record or n.name != "recorder_node"]

    # --- processes -------------------------------------------------------------------------------
    def start_processes(self) -> None:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        (self.run_dir / "params").mkdir(exist_ok=True)
        pfiles = []
        for spec in self.nodes():
            pfile = self.run_dir / "params" / f"{spec.name}.yaml"
            pfile.write_text(yaml.safe_dump({spec.name: {"ros__parameters": self.params[spec.name]}}))
            pfiles.append(pfile)
            if not self.opts.composed:
                self.launch(spec.name, [node_executable(spec.package, spec.executable), "--ros-args",
                                        "--params-file", str(pfile)])
        if self.opts.composed:
            args = [node_executable("agv_bringup", "composed_graph"), "--nodes",
                    ",".join(n.name for n in self.nodes()), "--ros-args"]
            for f in pfiles:
                args += ["--params-file", str(f)]
            self.launch("composed_graph", args)
        self.say(f"started {len(self.procs)} node processes (ROS_DOMAIN_ID {self.env['ROS_DOMAIN_ID']}); "
                 f"logs in {self.run_dir}")

    def launch(self, name: str, args: list) -> None:
        log = self.run_dir / f"{name}.log"
        self.logs[name] = log
        with open(log, "w") as fh:        # the child keeps its own copy of the descriptor
            self.procs[name] = subprocess.Popen(args, stdout=fh, stderr=subprocess.STDOUT, env=self.env,
                                                start_new_session=True)

    def schedule_chain(self) -> None:
        """Once every node is up (imports, compilation and discovery ran at normal priority), put
        the nodes under SCHED_FIFO at their priorities and pin the critical path to the CPUs in
        turn, as a real-time deployment would (agv_bringup.scheduling)."""
        if self.opts.scheduling == "default" or self.opts.composed:
            return
        chain = [n for n in self.nodes() if n.priority > 0]
        self.realtime = all(promote_to_realtime(self.procs[n.name].pid, n.priority) for n in chain)
        if self.realtime:
            self.say("SCHED_FIFO priorities: " + ", ".join(f"{n.name} {n.priority}" for n in chain))
            cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
            pinned = []
            for n in chain:
                cpu = None if n.path_position is None else chain_cpus(n.path_position, cpus)
                if cpu is not None and pin_to_cpu(self.procs[n.name].pid, cpu):
                    pinned.append(f"{n.name} CPU {cpu}")
            if pinned:
                self.say("critical path pinned: " + ", ".join(pinned))
        elif self.opts.scheduling == "realtime":
            raise RunError("real-time scheduling (SCHED_FIFO) is not permitted here: it needs root or "
                           "CAP_SYS_NICE (use --scheduling default)")
        else:
            self.say("real-time scheduling not permitted (needs root or CAP_SYS_NICE): every node at the "
                     "default priority (the real-time factor is lower)")

    def required_matches(self) -> list:
        """Topic matches to wait for; when recording, every recorded topic also needs the
        recorder's subscription, so the bag starts with the first sample."""
        need = {t: (p, s) for t, p, s in REQUIRED_MATCHES}
        if self.opts.record:
            from .recorder import KNOWN_TOPICS
            for topic in KNOWN_TOPICS:
                if topic == "/diagnostics":
                    continue
                p, s = need.get(topic, (1, 0))
                need[topic] = (p, s + 1)
        return [(t, p, s) for t, (p, s) in need.items()]

    def check_alive(self) -> None:
        if self.interrupted is not None:
            raise RunInterrupted(self.interrupted)
        for name, proc in self.procs.items():
            code = proc.poll()
            if code is not None:
                tail = self.logs[name].read_text().splitlines()[-5:]
                raise RunError(f"node '{name}' died (exit code {code}); log: {self.logs[name]}\n    "
                               + "\n    ".join(tail))

    def _on_signal(self, signum, frame) -> None:
        self.interrupted = signum

    # --- the run ---------------------------------------------------------------------------------
    def run(self) -> dict:
        previous = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            return self._run()
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)

    def _run(self) -> dict:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from diagnostic_msgs.msg import DiagnosticArray
        from std_srvs.srv import Trigger

        from agv_common import qos, topics

        os.environ["ROS_DOMAIN_ID"] = self.env["ROS_DOMAIN_ID"]
        self.start_processes()
        ctx = rclpy.Context()
        rclpy.init(context=ctx, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        names = {n.status_name: n.name for n in self.nodes()}
        self.liveness = live = LivenessMonitor(list(CHAIN), names, self.opts.mode == "lockstep",
                                               self.trajectory.dt, stall_s=self.opts.stall_timeout)
        links: dict[str, dict] = {}
        state = {"err": 0.0}
        failure = None
        try:
            mon = rclpy.create_node("agv_run_monitor", context=ctx)
            ex = SingleThreadedExecutor(context=ctx)
            ex.add_node(mon)

            def on_diag(msg):
                for st in msg.status:
                    values = {kv.key: kv.value for kv in st.values}
                    node = names.get(st.name)
                    if node is not None and "links" in values:
                        links[node] = parse_links(values["links"])
                    level = st.level[0] if isinstance(st.level, bytes) else int(st.level)
                    live.on_status(st.name, level, st.message, values)
                    if st.name == "agv_dia" and "tracking_error_m" in values:
                        state["err"] = float(values["tracking_error_m"])

            mon.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diag, qos.DIAGNOSTICS)
            start_client = mon.create_client(Trigger, topics.START_SIM)
            self.wait_for_graph(ex, mon, start_client, links)
            self.schedule_chain()
            future = start_client.call_async(Trigger.Request())
            while not future.done():
                self.check_alive()
                ex.spin_once(timeout_sec=0.1)
            self.say(f"graph ready; {self.trajectory.name}: {self.trajectory.duration:.2f} s + "
                     f"{self.opts.settle:.1f} s settling, {self.opts.mode}")
            t0 = time.monotonic()
            self.cpu_start = self.cpu_seconds()
            self.machine_start = machine_cpu_times()
            live.start()
            last_print = t0
            while not live.finished:
                self.check_alive()
                ex.spin_once(timeout_sec=0.05)
                for _ in range(64):            # every diagnostic that waits, before judging liveness
                    ex.spin_once(timeout_sec=0.0)
                reason = live.check()
                if reason is not None:
                    raise RunError(f"{reason}; logs in {self.run_dir}")
                now = time.monotonic()
                if now - last_print > 1.0:
                    last_print = now
                    rtf = live.sim_time / max(now - t0, 1e-9)
                    self.say(f"t = {live.sim_time:6.2f} / {self.end_time:.2f} s  real-time factor {rtf:4.2f}  "
                             f"tracking error {state['err'] * 100:6.2f} cm")
            self.wall = time.monotonic() - t0
            self.sim_time = live.sim_time
            time.sleep(0.3)   # let the last messages reach the recorder
            mon.destroy_node()
        except RunError as exc:
            failure = exc
            self.failed_at = time.monotonic()
        except KeyboardInterrupt:
            failure = RunInterrupted(signal.SIGINT)
        finally:
            rclpy.try_shutdown(context=ctx)
            self.shutdown(at_once=failure is not None)
        if failure is not None:
            raise failure
        return {"wall": self.wall, "sim_time": self.sim_time, "rtf": self.sim_time / max(self.wall, 1e-9),
                "bag": str(self.bag_path) if self.bag_path else None, "run_dir": str(self.run_dir),
                "exit_codes": dict(self.exit_codes), "safe_holds": live.holds(),
                "steal": steal_share(self.machine_start, self.machine_end),
                "cpu_share": {n: (c - self.cpu_start.get(n, 0.0)) / max(self.wall, 1e-9)
                              for n, c in self.cpu.items()}}

    def wait_for_graph(self, ex, mon, start_client, links: dict) -> None:
        """Every node up, every required topic in the graph, and every node's own endpoints
        matched (from its heartbeat: a topic seen in the graph is not yet a matched link, and a
        sample published before its reader matched is lost)."""
        deadline = time.monotonic() + self.opts.startup_timeout
        wanted = {n.name for n in self.nodes()}
        required = self.required_matches()
        while True:
            self.check_alive()
            ex.spin_once(timeout_sec=0.05)
            up = set(mon.get_node_names())
            in_graph = all(mon.count_publishers(t) >= p and mon.count_subscribers(t) >= s for t, p, s in required)
            unmatched = links_missing(links, required)
            if wanted <= up and in_graph and set(links) >= wanted and not unmatched and start_client.service_is_ready():
                return
            if time.monotonic() > deadline:
                raise RunError(f"graph not ready after {self.opts.startup_timeout:.0f} s: nodes up "
                               f"{sorted(up & wanted)}, missing {sorted(wanted - up)}, links not matched "
                               f"{unmatched[:4]}; see the logs in {self.run_dir}")

    def cpu_seconds(self) -> dict:
        return {name: process_cpu_seconds(proc.pid) for name, proc in self.procs.items()}

    def shutdown(self, at_once: bool = False) -> None:
        """SIGINT to every node at once (the recorder last, after the others have stopped, so it
        gets everything they published), bounded wait, then kill. At once: a node stopped late would
        see its inputs end and answer them as missing. After a failure or an interrupt the recorder
        stops with the others (the whole run is down within 2 s)."""
        self.cpu = self.cpu_seconds()
        self.machine_end = machine_cpu_times()
        if at_once:
            self._stop(list(self.procs), STOP_GRACE_S)
            return
        self._stop([n for n in self.procs if n != "recorder_node"], STOP_GRACE_S)
        if "recorder_node" in self.procs:
            self._stop(["recorder_node"], STOP_GRACE_S)

    def _stop(self, names: list, grace: float) -> None:
        for name in names:
            if self.procs[name].poll() is None:
                self.procs[name].send_signal(signal.SIGINT)
        deadline = time.monotonic() + grace
        for name in names:
            proc = self.procs[name]
            try:
                proc.wait(timeout=max(deadline - time.monotonic(), 0.01))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
                self.say(f"{name} did not stop within {grace:.1f} s: killed")
            self.exit_codes[name] = proc.returncode
        bad = {n: c for n, c in self.exit_codes.items() if c not in (0, -signal.SIGINT)}
        self.say("exit status: " + ", ".join(f"{n} {c}" for n, c in self.exit_codes.items())
                 + ("" if not bad else f"  (non-zero: {bad})"))
