"""The node-graph runner: starts each node as its own process (the installed executable, as
``ros2 run`` would, with ``--ros-args --params-file``), waits until every node is up and every topic
matched, starts the lockstep simulator, shows progress, stops after the manoeuvre plus a settling
time and shuts everything down cleanly (SIGINT, bounded wait, then kill). A node that dies stops
the run with its name and log file. Launch is not available here, so this is the launch file.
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

from agv_common.paths import find_installed, node_executable


class RunError(RuntimeError):
    """The run could not start or was stopped by a failure; the message says which and where."""


@dataclass(frozen=True)
class NodeSpec:
    name: str
    package: str
    executable: str
    priority: int = 0             # its SCHED_FIFO priority (0: normal scheduling)
    path_position: int | None = None   # place on the sample's critical path (CPU pinning)


# SCHED_FIFO priorities (the kernel's RT throttling stays on): the nodes on the sample's critical
# path (sensors -> estimate -> wheel references -> torques -> next sample) above the trajectory,
# which publishes a sample ahead (lookahead_samples) and so has a sample period of slack: it
# never delays the critical path. The recorder runs below both (it takes what the chain leaves,
# before any normal-priority work; the publishers keep a second of samples for it, qos.PUBLISH).
# The critical-path nodes are also pinned to the CPUs in turn along the path (plant 0, estimator
# 1, DIA 0, servos 1 on two CPUs): each hop lands on the CPU the previous node is not still busy
# on (its status and recording-only publications), and each process keeps its CPU's caches.
CHAIN_PRIORITY = 40
AHEAD_PRIORITY = 30
RECORDER_PRIORITY = 20

GRAPH = (
    NodeSpec("recorder_node", "agv_bringup", "recorder_node", RECORDER_PRIORITY),
    NodeSpec("plant_sim_node", "agv_plant_sim", "plant_sim_node", CHAIN_PRIORITY, 0),
    NodeSpec("estimator_node", "agv_estimation", "estimator_node", CHAIN_PRIORITY, 1),
    NodeSpec("trajectory_node", "agv_trajectory", "trajectory_node", AHEAD_PRIORITY),
    NodeSpec("dia_node", "agv_dia", "dia_node", CHAIN_PRIORITY, 2),
    NodeSpec("servo_node", "agv_servos", "servo_node", CHAIN_PRIORITY, 3),
)


def _each_thread(pid: int, apply) -> bool:
    """``apply(tid)`` on every thread of process ``pid``; False when one fails (not permitted, the
    process is gone, not Linux)."""
    try:
        for tid in sorted(int(t) for t in os.listdir(f"/proc/{pid}/task")):
            apply(tid)
    except (OSError, AttributeError):
        return False
    return True


def promote_to_realtime(pid: int, priority: int = CHAIN_PRIORITY) -> bool:
    """Every thread of process ``pid`` under SCHED_FIFO at ``priority`` (threads it starts later
    inherit it); False when not permitted (it needs root or CAP_SYS_NICE) or not on Linux."""
    return _each_thread(pid, lambda tid: os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority)))


def pin_to_cpu(pid: int, cpu: int) -> bool:
    """Every thread of process ``pid`` on CPU ``cpu`` only; False when that fails (or not Linux)."""
    return _each_thread(pid, lambda tid: os.sched_setaffinity(tid, {cpu}))


def chain_cpus(path_position: int, cpus: list) -> int | None:
    """The CPU of the node at ``path_position`` on the critical path: the CPUs in turn (None with a
    single CPU: nothing to alternate)."""
    return None if len(cpus) < 2 else cpus[path_position % len(cpus)]


def machine_cpu_times() -> list | None:
    """The machine's cumulative CPU times (the ``cpu`` line of /proc/stat), None off Linux."""
    try:
        return [int(v) for v in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    except (OSError, ValueError, IndexError):
        return None


def steal_share(start: list | None, end: list | None) -> float:
    """Share of the machine's CPU time the hypervisor gave to other guests between two readings
    (the 'steal' column): on a virtual machine it slows a latency-bound loop like this one."""
    if not start or not end or len(start) < 8 or len(end) < 8:
        return float("nan")
    total = sum(end[:8]) - sum(start[:8])
    return (end[7] - start[7]) / total if total > 0 else float("nan")


# (topic, minimum publishers, minimum subscribers) that must be matched before the start.
REQUIRED_MATCHES = (
    ("/agv/reference", 1, 1), ("/agv/state_estimate", 1, 1), ("/agv/wheel_references", 1, 1),
    ("/agv/actuator_command", 1, 1), ("/agv/joint_states", 1, 2), ("/agv/imu", 1, 1),
    ("/agv/magnet_grid", 1, 1),
)


@dataclass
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
    overrides: dict = field(default_factory=dict)   # {node_name: {param: value}} for tests


def share_config(package: str, executable: str) -> dict:
    """Default parameters of a node from its installed config/<executable>.yaml."""
    f = find_installed(f"share/{package}/config/{executable}.yaml")
    if f is not None:
        data = yaml.safe_load(f.read_text()) or {}
        return dict(data.get("/**", {}).get("ros__parameters", {}))
    raise RunError(f"{package} has no installed config/{executable}.yaml (run scripts/agv setup)")


def load_user_params(path: str) -> dict:
    """A ROS 2 params file keyed by node name (or '/**' for every node)."""
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except OSError as exc:
        raise RunError(f"params file {p}: cannot read ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise RunError(f"params file {p}: not valid YAML ({exc})") from None
    if not isinstance(data, dict):
        raise RunError(f"params file {p}: expected a mapping of node names to ros__parameters")
    known = {n.name for n in GRAPH} | {"/**"}
    out = {}
    for node, section in data.items():
        key = node.lstrip("/") if node != "/**" else node
        if key not in known:
            raise RunError(f"params file {p}: unknown node '{node}' (known: {', '.join(sorted(known))})")
        if not isinstance(section, dict) or "ros__parameters" not in section:
            raise RunError(f"params file {p}: node '{node}' needs a 'ros__parameters' mapping")
        out[key] = dict(section["ros__parameters"])
    return out


def build_trajectory(opts: RunOptions):
    from agv_trajectory.node import PARAMS, build_trajectory as build
    p = {s.name: s.default for s in PARAMS}
    p.update(share_config("agv_trajectory", "trajectory_node"))
    if opts.csv_path:
        p["source"], p["csv_path"] = "csv", opts.csv_path
    else:
        p["manoeuvre"] = opts.manoeuvre
    from agv_trajectory.manoeuvres import UnknownManoeuvreError
    from agv_trajectory.user_input import TrajectoryInputError
    try:
        return build(p), p
    except (TrajectoryInputError, UnknownManoeuvreError) as exc:
        raise RunError(str(exc)) from None


def node_parameters(opts: RunOptions, trajectory, bag_path: Path | None) -> dict:
    pose0 = [float(v) for v in trajectory.pose[0]]
    vel0 = [float(v) for v in trajectory.initial_body_velocity()]
    params = {n.name: share_config(n.package, n.executable) for n in GRAPH}
    # Every node is event-driven on stamped messages (the trajectory ticks on /clock by itself), so
    # none needs use_sim_time: it would add a /clock subscription at 400 Hz to each process.
    traj = params["trajectory_node"]
    if opts.csv_path:
        traj["source"], traj["csv_path"] = "csv", str(Path(opts.csv_path).resolve())
    else:
        traj["source"], traj["manoeuvre"] = "library", opts.manoeuvre
    sim = params["plant_sim_node"]
    sim.update(time_mode=opts.mode, initial_pose=pose0, initial_velocity=vel0, autostart=False,
               mu_scale=[float(opts.plant_mu)] * 4, command_timeout=5.0,
               end_time=float(opts.duration if opts.duration > 0 else trajectory.duration + opts.settle))
    params["estimator_node"].update(initial_pose=pose0, initial_velocity=vel0)
    params["dia_node"].update(closed_loop=opts.closed_loop, slip_compensation=opts.slip_compensation)
    if opts.mode == "lockstep":
        # Simulated time waits for the graph: a wall-clock hiccup of the machine is no stale input
        # (the same bound as the simulator's command_timeout; a dead node is still caught).
        params["dia_node"]["input_timeout"] = 5.0
        params["servo_node"]["reference_timeout"] = 5.0
    if bag_path is not None:
        params["recorder_node"].update(bag_path=str(bag_path), force=opts.force)
    if opts.params_file:
        user = load_user_params(opts.params_file)
        for node, values in user.items():
            targets = params if node == "/**" else {node: params[node]}
            for t in targets.values():
                t.update(values)
    for node, values in opts.overrides.items():
        params[node].update(values)
    return params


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
        self.params = node_parameters(opts, self.trajectory, self.bag_path)
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}
        self.end_time = opts.duration if opts.duration > 0 else self.trajectory.duration + opts.settle
        self.env = dict(os.environ)
        self.env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        self.env["ROS_DOMAIN_ID"] = os.environ.get("AGV_ROS_DOMAIN_ID", str(random.randint(1, 99)))
        self.exit_codes: dict[str, int | None] = {}
        if opts.scheduling not in ("auto", "realtime", "default"):
            raise RunError(f"scheduling '{opts.scheduling}' is not one of auto, realtime, default")
        self.realtime = False      # the nodes run under SCHED_FIFO (set at the start)
        self.machine_start = self.machine_end = None   # /proc/stat around the lockstep phase
        self.cpu: dict[str, float] = {}
        self.cpu_start: dict[str, float] = {}
        self.wall = 0.0
        self.sim_time = 0.0

    def say(self, text: str) -> None:
        if not self.opts.quiet:
            print(f"[agv run] {text}", flush=True)

    def nodes(self):
        return [n for n in GRAPH if self.opts.record or n.name != "recorder_node"]

    def start_processes(self) -> None:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        (self.run_dir / "params").mkdir(exist_ok=True)
        pfiles = []
        for spec in self.nodes():
            pfile = self.run_dir / "params" / f"{spec.name}.yaml"
            pfile.write_text(yaml.safe_dump({spec.name: {"ros__parameters": self.params[spec.name]}}))
            pfiles.append(pfile)
            if self.opts.composed:
                continue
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


    def schedule_chain(self) -> None:
        """Once every node is up (imports, compilation and discovery ran at normal priority), put
        the nodes under SCHED_FIFO at their priorities (critical path, trajectory, recorder) and pin
        the critical path to the CPUs in turn, as a real-time deployment would."""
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

    def launch(self, name: str, args: list) -> None:
        log = self.run_dir / f"{name}.log"
        self.logs[name] = log
        fh = open(log, "w")
        self.procs[name] = subprocess.Popen(args, stdout=fh, stderr=subprocess.STDOUT, env=self.env,
                                            start_new_session=True)

    def check_alive(self) -> None:
        for name, proc in self.procs.items():
            code = proc.poll()
            if code is not None:
                tail = self.logs[name].read_text().splitlines()[-5:]
                raise RunError(f"node '{name}' died (exit code {code}); log: {self.logs[name]}\n    "
                               + "\n    ".join(tail))

    def run(self) -> dict:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from diagnostic_msgs.msg import DiagnosticArray
        from std_srvs.srv import Trigger

        from agv_common import qos, topics

        os.environ["ROS_DOMAIN_ID"] = self.env["ROS_DOMAIN_ID"]
        self.start_processes()
        ctx = rclpy.Context()
        rclpy.init(context=ctx, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        failure = None
        try:
            mon = rclpy.create_node("agv_run_monitor", context=ctx)
            ex = SingleThreadedExecutor(context=ctx)
            ex.add_node(mon)
            state = {"t": 0.0, "err": 0.0, "finished": False}

            def on_diag(msg):
                # Progress from the diagnostics only (1 Hz per node): the monitor must not be a load.
                for st in msg.status:
                    values = {kv.key: kv.value for kv in st.values}
                    if st.name == "agv_plant_sim" and "sim_time" in values:
                        state["t"] = float(values["sim_time"])
                        state["finished"] |= st.message == "finished"
                    elif st.name == "agv_dia" and "tracking_error_m" in values:
                        state["err"] = float(values["tracking_error_m"])

            mon.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diag, qos.DIAGNOSTICS)
            start_client = mon.create_client(Trigger, topics.START_SIM)
            # --- wait for the graph ---
            deadline = time.monotonic() + self.opts.startup_timeout
            wanted = {n.name for n in self.nodes()}
            required = self.required_matches()
            while True:
                self.check_alive()
                ex.spin_once(timeout_sec=0.1)
                names = set(mon.get_node_names())
                matched = all(mon.count_publishers(t) >= p and mon.count_subscribers(t) >= s
                              for t, p, s in required)
                if wanted <= names and matched and start_client.service_is_ready():
                    break
                if time.monotonic() > deadline:
                    raise RunError(f"graph not ready after {self.opts.startup_timeout:.0f} s: nodes up "
                                   f"{sorted(names & wanted)}, missing {sorted(wanted - names)}; "
                                   f"see the logs in {self.run_dir}")
            time.sleep(0.5)   # let late matches (recorder) settle
            self.schedule_chain()
            future = start_client.call_async(Trigger.Request())
            while not future.done():
                ex.spin_once(timeout_sec=0.1)
            self.say(f"graph ready; {self.trajectory.name}: {self.trajectory.duration:.2f} s + "
                     f"{self.opts.settle:.1f} s settling, {self.opts.mode}")
            t0 = time.monotonic()
            self.cpu_start = self.cpu_seconds()
            self.machine_start = machine_cpu_times()
            last_print = t0
            last_progress = (t0, 0.0)
            while not state["finished"]:
                self.check_alive()
                ex.spin_once(timeout_sec=0.05)
                now = time.monotonic()
                if state["t"] > last_progress[1]:
                    last_progress = (now, state["t"])
                elif now - last_progress[0] > 30.0:
                    raise RunError(f"simulation stalled at t = {state['t']:.3f} s for 30 s (no progress "
                                   f"in its diagnostics); "
                                   f"see the logs in {self.run_dir}")
                if now - last_print > 1.0:
                    last_print = now
                    rtf = state["t"] / max(now - t0, 1e-9)
                    self.say(f"t = {state['t']:6.2f} / {self.end_time:.2f} s  real-time factor {rtf:4.2f}  "
                             f"tracking error {state['err'] * 100:6.2f} cm")
            self.wall = time.monotonic() - t0
            self.sim_time = state["t"]
            time.sleep(0.3)   # let the last messages reach the recorder
            mon.destroy_node()
        except RunError as exc:
            failure = exc
        except KeyboardInterrupt:
            failure = RunError("interrupted by the user")
        finally:
            rclpy.try_shutdown(context=ctx)
            self.shutdown()
        if failure is not None:
            raise failure
        return {"wall": self.wall, "sim_time": self.sim_time, "rtf": self.sim_time / max(self.wall, 1e-9),
                "bag": str(self.bag_path) if self.bag_path else None, "run_dir": str(self.run_dir),
                "exit_codes": dict(self.exit_codes),
                "steal": steal_share(self.machine_start, self.machine_end),
                "cpu_share": {n: (c - self.cpu_start.get(n, 0.0)) / max(self.wall, 1e-9)
                              for n, c in self.cpu.items()}}

    def cpu_seconds(self) -> dict:
        """CPU time (user + system) each node process has used so far, from /proc."""
        out = {}
        tick = os.sysconf("SC_CLK_TCK")
        for name, proc in self.procs.items():
            try:
                fields = Path(f"/proc/{proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
                out[name] = (int(fields[11]) + int(fields[12])) / tick
            except (OSError, IndexError, ValueError):
                out[name] = float("nan")
        return out

    def shutdown(self, grace: float = 8.0) -> None:
        """SIGINT to every node at once (the recorder last, after the others have stopped, so it
        gets everything they published), bounded wait, then kill. At once: a node stopped late would
        see its inputs end and answer them as missing (the DIA's safe hold after input_timeout)."""
        self.cpu = self.cpu_seconds()
        self.machine_end = machine_cpu_times()
        self._stop([n for n in self.procs if n != "recorder_node"], grace)
        if "recorder_node" in self.procs:
            self._stop(["recorder_node"], grace)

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
                self.say(f"{name} did not stop within {grace:.0f} s: killed")
            self.exit_codes[name] = proc.returncode
        bad = {n: c for n, c in self.exit_codes.items() if c not in (0, -signal.SIGINT)}
        self.say("exit status: " + ", ".join(f"{n} {c}" for n, c in self.exit_codes.items())
                 + ("" if not bad else f"  (non-zero: {bad})"))
