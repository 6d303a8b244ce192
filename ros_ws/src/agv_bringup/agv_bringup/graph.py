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
import signal
import time
from pathlib import Path

from agv_common import hops

from . import monitor, split_run
from .hop_report import format_rows, hop_rows
from .interrupts import held_by_the_run
from .liveness import LivenessMonitor, parse_links
from .processes import NodeProcesses, run_environment
from .procstat import machine_cpu_times, steal_share
from .run_params import RunError, build_trajectory, node_parameters
from .scheduling import WATCH_PRIORITY, watch_at, watch_from_above
from .spec import GRAPH, NodeSpec, RunInterrupted, RunOptions, chain_of, graph_of, process_groups

__all__ = ["GRAPH", "GraphRun", "NodeSpec", "RunError", "RunInterrupted", "RunOptions"]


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
        self.params = node_parameters(opts, self.nodes(), self.trajectory, self.bag_path, self.run_dir)
        self.end_time = opts.duration if opts.duration > 0 else self.trajectory.duration + opts.settle
        self.env = run_environment()
        if opts.split:
            split_run.prepare_environment(self.env)
        if opts.split or opts.measure_hops:
            self.env[hops.ENV] = "1"
        self.hosts = None            # netns.SplitHosts of a split run, in its own process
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
        """Topic matches to wait for before the start (agv_bringup.monitor.required_matches)."""
        return monitor.required_matches(self.opts, self.params)

    def check_alive(self) -> None:
        if self.interrupted is not None:
            raise RunInterrupted(self.interrupted)
        self.processes.check_alive()

    def _on_signal(self, signum: int) -> None:
        self.interrupted = signum

    def scheduling(self) -> str:
        """The run's scheduling: the option's, but every node at the default priority when the DDS
        hops are measured. --split: the two hosts share this machine's CPUs, and the vehicle chain
        under SCHED_FIFO would starve the desk's recorder, whose UDP socket buffers then overflow
        (measured: 6751 samples lost of a lane change); each computer of a real deployment has its
        own. --measure-hops: the same conditions, for the one-host column of the hop table (and the
        SingleThreadedExecutor under SCHED_FIFO stalled a lockstep run once, cause not found)."""
        if self.opts.scheduling != "auto" or not (self.hosts is not None or self.opts.measure_hops):
            return self.opts.scheduling
        self.say(f"{'--split on one machine' if self.hosts is not None else '--measure-hops'}: every node at the "
                 "default priority (as the two hosts of a split run share its CPUs)")
        return "default"

    # --- the run ---------------------------------------------------------------------------------
    def run(self) -> dict:
        with held_by_the_run(self._on_signal):
            return self._run()

    def _run(self) -> dict:
        """On one host, or (--split) on two (agv_bringup.split_run: in a process of its own, the
        namespaces made, the runner's node on the desk host)."""
        if not self.opts.split:
            return self._run_graph()
        if not self.in_split_process:
            return split_run.run_in_own_process(self)
        return split_run.run_on_two_hosts(self)

    def _run_graph(self) -> dict:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from diagnostic_msgs.msg import DiagnosticArray
        from std_srvs.srv import Trigger

        from agv_common import qos, topics

        os.environ["ROS_DOMAIN_ID"] = self.env["ROS_DOMAIN_ID"]
        prefix_of = (lambda spec: self.hosts.prefix(spec.host)) if self.hosts is not None else None
        groups = process_groups(self.nodes(), self.opts.layout)
        self.processes.start(groups, self.params, prefix_of)
        ctx = rclpy.Context()
        rclpy.init(context=ctx, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        names = {n.status_name: n.name for n in self.nodes()}
        self.liveness = live = LivenessMonitor(list(chain_of(self.opts.plant)), names, self.opts.mode == "lockstep",
                                               self.trajectory.dt, stall_s=self.opts.stall_timeout)
        links: dict[str, dict] = {}
        restore_scheduling = lambda: None  # noqa: E731
        cpu_wake = None
        state = {"err": 0.0, "recorder": [], "hops": {}, "diagnostics": 0}
        failure = None
        mon = None
        try:
            mon = rclpy.create_node("agv_run_monitor", context=ctx)
            ex = SingleThreadedExecutor(context=ctx)
            ex.add_node(mon)

            def on_diag(msg):
                state["diagnostics"] += 1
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

            mon.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diag, qos.DIAGNOSTICS_READER)
            start_client = mon.create_client(Trigger, topics.START_SIM if self.opts.plant == "sim"
                                             else topics.START_BRIDGE)
            monitor.wait_for_graph(self, ex, mon, start_client, links)
            scheduling = self.scheduling()
            self.realtime = self.processes.schedule(groups, scheduling, self.opts.mode == "lockstep")
            if self.realtime:
                # The monitor where it hears every heartbeat in time (scheduling.watch_at). In
                # lockstep above the chain it watches: at normal priority, RT throttling leaves it
                # (and a fault injector sharing its interpreter lock) a few percent of a CPU, and
                # liveness verdicts come late. It sleeps between diagnostics. In realtime just
                # below the chain, which leaves the CPUs idle between samples: above it, it would
                # delay samples; at normal priority a busy process beside the run starved it, and
                # it took a simulator that was running for one not responding.
                lockstep = self.opts.mode == "lockstep"
                restore_scheduling = watch_from_above() if lockstep else watch_at(WATCH_PRIORITY)
            cpu_wake = self.processes.keep_cpus_awake(self.opts.cpu_idle, self.opts.mode, self.realtime)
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
                monitor.take_diagnostics(ex, state)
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
                self.recorder_behind = monitor.wait_for_recorder(self, ex, state["recorder"])
            if state["hops"]:
                self.hops = hop_rows(state["hops"], links, self.host_of)
                for line in format_rows(self.hops, self.host_of):
                    self.say("hop latency " + line)
        except RunError as exc:
            failure = exc
            self.failed_at = time.monotonic()
        except KeyboardInterrupt:
            failure = RunInterrupted(signal.SIGINT)
        finally:
            restore_scheduling()
            if cpu_wake is not None:
                cpu_wake.close()
            if mon is not None:  # also on a failure: a context shut down with its node alive leaves
                mon.destroy_node()  # the node's DDS participant and its port file behind
            rclpy.try_shutdown(context=ctx)
            ctx.destroy()        # the monitor's DDS participant closes before the port files are swept
            self.cpu = self.processes.cpu_seconds()
            self.machine_end = machine_cpu_times()
            self.processes.shutdown(at_once=failure is not None)
        if failure is not None:
            raise failure
        return {"wall": self.wall, "sim_time": self.sim_time, "rtf": self.sim_time / max(self.wall, 1e-9),
                "bag": str(self.bag_path) if self.bag_path else None, "run_dir": str(self.run_dir),
                "exit_codes": dict(self.processes.exit_codes), "safe_holds": live.holds(),
                "latched_stop": live.latched_stop(), "latched_stop_at_s": live.latched_stop_at(),
                "cpu_polling": cpu_wake is not None,
                "recorder_behind": self.recorder_behind, "hops": self.hops,
                "split": self.hosts.link() if self.hosts is not None else None,
                "plant_counts": dict(live.nodes[live.simulator].values),
                "steal": steal_share(self.machine_start, self.machine_end),
                "cpu_share": {n: (c - self.cpu_start.get(n, 0.0)) / max(self.wall, 1e-9)
                              for n, c in self.cpu.items()}}
