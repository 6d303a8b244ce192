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

import contextlib
import dataclasses
import os
import random
import signal
import time
from pathlib import Path

from agv_common import hops
from agv_common.supervision import SUPERVISOR_ENV

from . import netns
from .hop_report import format_rows, hop_rows

from .liveness import LivenessMonitor, links_missing, parse_links
from .processes import NodeProcesses
from .procstat import machine_cpu_times, steal_share
from .run_params import RunError, build_trajectory, node_parameters
from .scheduling import watch_from_above
from .spec import GRAPH, REQUIRED_MATCHES, NodeSpec, RunInterrupted, RunOptions, chain_of, graph_of

__all__ = ["GRAPH", "GraphRun", "NodeSpec", "RunError", "RunInterrupted", "RunOptions"]


# --split: discovery on the link's subnet (not localhost), over UDP only: shared memory reaches
# across network namespaces on one machine and would bypass the link.
SPLIT_ENV = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}


@contextlib.contextmanager
def _environ(values: dict, drop=()):
    """``os.environ`` with ``values`` set and ``drop`` removed, restored afterwards."""
    saved = {k: os.environ.get(k) for k in (*values, *drop)}
    os.environ.update(values)
    for k in drop:
        os.environ.pop(k, None)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class GraphRun:
    def __init__(self, opts: RunOptions, root: Path, in_split_process: bool = False):
        self.opts = opts
        self.in_split_process = in_split_process    # the process agv_bringup.split_run started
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
        self.end_time = opts.duration if opts.duration > 0 else self.trajectory.duration + opts.settle
        self.env = dict(os.environ)
        self.env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        self.env["ROS_DOMAIN_ID"] = os.environ.get("AGV_ROS_DOMAIN_ID", str(random.randint(1, 99)))
        self.env[SUPERVISOR_ENV] = str(os.getpid())
        if opts.split:
            reason = netns.unavailable_reason()
            if reason is not None:
                raise RunError(f"--split needs two network namespaces joined by a veth pair: {reason}")
            self.env.update(SPLIT_ENV)
            for key in ("ROS_STATIC_PEERS", "ROS_LOCALHOST_ONLY"):
                self.env.pop(key, None)
        if opts.split or opts.measure_hops:
            self.env[hops.ENV] = "1"
        self.hosts: netns.SplitHosts | None = None
        self.host_of = {n.name: (n.host if opts.split else "host") for n in self.nodes()}
        self.hops: list = []        # hop_report.Hop rows, when measured
        self.processes = NodeProcesses(self.run_dir, self.env, self.say)
        self.realtime = False      # the nodes run under SCHED_FIFO (set at the start)
        self.machine_start = self.machine_end = None   # /proc/stat around the stepping phase
        self.cpu: dict[str, float] = {}
        self.cpu_start: dict[str, float] = {}
        self.wall = 0.0
        self.sim_time = 0.0
        self.recorder_behind: str | None = None   # the recorder had not caught up at the end
        self.liveness: LivenessMonitor | None = None
        self.interrupted: int | None = None
        self.failed_at: float | None = None   # wall time the run was found failed

    def say(self, text: str) -> None:
        if not self.opts.quiet:
            print(f"[agv run] {text}", flush=True)

    def nodes(self):
        return [n for n in graph_of(self.opts.plant, self.opts.emulator) if self.opts.record or n.name != "recorder_node"]

    @property
    def procs(self) -> dict:
        """{node name: Popen} of the run's processes."""
        return self.processes.procs

    def required_matches(self) -> list:
        """Topic matches to wait for; when recording, every recorded topic also needs the
        recorder's subscription, so the bag starts with the first sample."""
        need = {t: (p, s) for t, p, s in REQUIRED_MATCHES}
        if self.opts.record:
            from .recorder import KNOWN_TOPICS
            simulated = self.opts.plant == "sim" or self.opts.emulator
            for topic in KNOWN_TOPICS:
                if topic == "/diagnostics" or (topic.startswith("/agv/sim/") and not simulated):
                    continue                     # a real vehicle has no ground truth
                p, s = need.get(topic, (1, 0))
                need[topic] = (p, s + 1)
        return [(t, p, s) for t, (p, s) in need.items()]

    def check_alive(self) -> None:
        if self.interrupted is not None:
            raise RunInterrupted(self.interrupted)
        self.processes.check_alive()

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
        """On one host, or (--split) on two: the namespaces made, the environment of the two-host
        discovery set for this process too, and the runner's own node on the desk host."""
        if not self.opts.split:
            return self._run_graph()
        if not self.in_split_process:
            return self._run_in_split_process()
        with netns.SplitHosts() as self.hosts, _environ(SPLIT_ENV, drop=("ROS_STATIC_PEERS", "ROS_LOCALHOST_ONLY")):
            link = self.hosts.link()
            self.say("two hosts: " + ", ".join(f"{h} {dev} {addr}" for h, (dev, addr) in link.items())
                     + f" (network namespaces {', '.join(self.hosts.names.values())}); discovery SUBNET, "
                     f"ROS_DOMAIN_ID {self.env['ROS_DOMAIN_ID']}")
            leave_desk = self.hosts.enter("desk")
            try:
                return self._run_graph()
            finally:
                leave_desk()

    def _run_in_split_process(self) -> dict:
        """The split run in a process of its own (agv_bringup.split_run: a DDS participant keeps
        the network it was made in for the life of its process); SIGINT/SIGTERM forwarded to it."""
        import pickle
        import subprocess
        import sys
        opts = dataclasses.replace(self.opts, run_dir=str(self.run_dir),
                                   bag=str(self.bag_path) if self.bag_path else "")
        self.run_dir.mkdir(parents=True, exist_ok=True)
        request, answer = self.run_dir / "split_request.pickle", self.run_dir / "split_answer.pickle"
        request.write_bytes(pickle.dumps((opts, self.root)))
        answer.unlink(missing_ok=True)
        env = dict(os.environ)
        env[SUPERVISOR_ENV] = str(os.getpid())          # it dies with this process
        proc = subprocess.Popen([sys.executable, "-m", "agv_bringup.split_run", str(request), str(answer)], env=env)
        forwarded_at = None
        try:
            while proc.poll() is None:
                if self.interrupted is not None and forwarded_at is None:
                    proc.send_signal(self.interrupted)
                    forwarded_at = time.monotonic()
                if forwarded_at is not None and time.monotonic() - forwarded_at > 10.0:
                    proc.kill()                          # its own shutdown is bounded well below this
                time.sleep(0.05)
        finally:
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(timeout=10.0)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
        if not answer.exists():
            if self.interrupted is not None:
                raise RunInterrupted(self.interrupted)
            raise RunError(f"the split run's process ended (exit code {proc.returncode}) without a result; "
                           f"logs in {self.run_dir}")
        kind, value, extra = pickle.loads(answer.read_bytes())
        if kind == "ok":
            self.realtime = extra
            return value
        if kind == "interrupted":
            raise RunInterrupted(value)
        raise RunError(value)

    def _run_graph(self) -> dict:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from diagnostic_msgs.msg import DiagnosticArray
        from std_srvs.srv import Trigger

        from agv_common import qos, topics

        os.environ["ROS_DOMAIN_ID"] = self.env["ROS_DOMAIN_ID"]
        prefix_of = (lambda spec: self.hosts.prefix(spec.host)) if self.hosts is not None else None
        self.processes.start(self.nodes(), self.params, self.opts.composed, prefix_of)
        ctx = rclpy.Context()
        rclpy.init(context=ctx, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        names = {n.status_name: n.name for n in self.nodes()}
        self.liveness = live = LivenessMonitor(list(chain_of(self.opts.plant)), names, self.opts.mode == "lockstep",
                                               self.trajectory.dt, stall_s=self.opts.stall_timeout)
        links: dict[str, dict] = {}
        restore_scheduling = lambda: None  # noqa: E731
        state = {"err": 0.0, "recorder": [], "hops": {}}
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
                    if node is not None and "hops" in values:
                        state["hops"][node] = values["hops"]
                    if st.name == "agv_recorder" and "stamped" in values:
                        state["recorder"].append(values)
                    if st.name == "agv_dia" and "tracking_error_m" in values:
                        state["err"] = float(values["tracking_error_m"])

            mon.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diag, qos.DIAGNOSTICS)
            start_client = mon.create_client(Trigger, topics.START_SIM if self.opts.plant == "sim"
                                             else topics.START_BRIDGE)
            self.wait_for_graph(ex, mon, start_client, links)
            scheduling = self.opts.scheduling
            if self.hosts is not None and scheduling == "auto":
                # The two hosts share this machine's CPUs: the vehicle chain under SCHED_FIFO would
                # starve the desk's recorder, whose UDP socket buffers then overflow (measured: 6751
                # samples lost of a lane change). Each computer of a real deployment has its own.
                scheduling = "default"
                self.say("--split on one machine: every node at the default priority (the two hosts share its CPUs)")
            elif self.opts.measure_hops and scheduling == "auto":
                # The same conditions as a split run, for the one-host column of the hop table; and
                # the SingleThreadedExecutor under SCHED_FIFO stalled a lockstep run once in the
                # test suite (the simulator without a heartbeat for 1.5 s; cause not found).
                scheduling = "default"
                self.say("--measure-hops: every node at the default priority (as in a --split run)")
            self.realtime = self.processes.schedule(self.nodes(), scheduling, self.opts.composed)
            if self.realtime:
                # The monitor above the chain it watches: at normal priority, RT throttling leaves
                # it (and a fault injector sharing its interpreter lock) a few percent of a CPU in
                # lockstep, and liveness verdicts come late. It sleeps between diagnostics.
                restore_scheduling = watch_from_above()
            future = start_client.call_async(Trigger.Request())
            while not future.done():
                self.check_alive()
                ex.spin_once(timeout_sec=0.1)
            self.say(f"graph ready; {self.trajectory.name}: {self.trajectory.duration:.2f} s + "
                     f"{self.opts.settle:.1f} s settling, {self.opts.mode}")
            t0 = time.monotonic()
            self.cpu_start = self.processes.cpu_seconds()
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
                    latched = live.latched_stop()     # the vehicle's own stop comes first: it is the cause
                    raise RunError(f"{latched + '; then: ' if latched else ''}{reason}; logs in {self.run_dir}")
                now = time.monotonic()
                if now - last_print > 1.0:
                    last_print = now
                    rtf = live.sim_time / max(now - t0, 1e-9)
                    self.say(f"t = {live.sim_time:6.2f} / {self.end_time:.2f} s  real-time factor {rtf:4.2f}  "
                             f"tracking error {state['err'] * 100:6.2f} cm")
            self.wall = time.monotonic() - t0
            self.sim_time = live.sim_time
            if self.bag_path:
                self.wait_for_recorder(ex, state["recorder"])
            if state["hops"]:
                self.hops = hop_rows(state["hops"], links, self.host_of)
                for line in format_rows(self.hops, self.host_of):
                    self.say("hop latency " + line)
            mon.destroy_node()
        except RunError as exc:
            failure = exc
            self.failed_at = time.monotonic()
        except KeyboardInterrupt:
            failure = RunInterrupted(signal.SIGINT)
        finally:
            restore_scheduling()
            rclpy.try_shutdown(context=ctx)
            self.cpu = self.processes.cpu_seconds()
            self.machine_end = machine_cpu_times()
            self.processes.shutdown(at_once=failure is not None)
        if failure is not None:
            raise failure
        return {"wall": self.wall, "sim_time": self.sim_time, "rtf": self.sim_time / max(self.wall, 1e-9),
                "bag": str(self.bag_path) if self.bag_path else None, "run_dir": str(self.run_dir),
                "exit_codes": dict(self.processes.exit_codes), "safe_holds": live.holds(),
                "plant_latched": live.latched_stop(), "recorder_behind": self.recorder_behind, "hops": self.hops,
                "split": self.hosts.link() if self.hosts is not None else None,
                "plant_counts": dict(live.nodes[live.simulator].values),
                "steal": steal_share(self.machine_start, self.machine_end),
                "cpu_share": {n: (c - self.cpu_start.get(n, 0.0)) / max(self.wall, 1e-9)
                              for n, c in self.cpu.items()}}

    def wait_for_recorder(self, ex, reports: list, timeout_s: float = 10.0) -> None:
        """Until the recorder has every message published before the end: its newest stamp at
        the end of the run and its count of stamped messages the same in two reports in a row.
        Below the real-time chain in lockstep it can be seconds behind when the chain stops; a
        fixed pause lost the last samples of a run now and then."""
        end_s = self.sim_time - 0.5 * self.trajectory.dt
        deadline = time.monotonic() + timeout_s
        seen = len(reports)
        while time.monotonic() < deadline:
            self.check_alive()
            ex.spin_once(timeout_sec=0.05)
            fresh = reports[seen:]
            if len(fresh) >= 2 and fresh[-1]["stamped"] == fresh[-2]["stamped"] and \
                    float(fresh[-1].get("progress_s", "0")) >= end_s:
                return
        last = reports[-1] if reports else {}
        self.recorder_behind = (f"newest stamp {last.get('progress_s', '?')} s of {self.sim_time:.3f} s, "
                                f"{last.get('stamped', '?')} stamped messages")
        self.say(f"warning: the recorder did not catch up within {timeout_s:.0f} s of the end (newest stamp "
                 f"{last.get('progress_s', '?')} s of {self.sim_time:.3f} s): the bag may miss the last samples")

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
