"""The graph's node processes: launched as the installed executables (as ``ros2 run`` would, with
``--ros-args --params-file``), their logs, SCHED_FIFO and CPU pinning once they are up, death
detection, CPU accounting and the bounded shutdown (SIGINT, wait, kill)."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import time
from pathlib import Path

import yaml

from agv_common.paths import node_executable
from agv_common.supervision import SUPERVISOR_ENV

from .procstat import process_cpu_seconds
from .run_params import RunError
from .scheduling import (chain_cpus, demote_to_default, hold_cpu_wake_latency, on_virtual_machine, pin_to_cpu,
                         promote_to_realtime, run_priority)
from .shm import PortFileSweep
from .spec import STOP_GRACE_S, VEHICLE_SIDE


# The exit status of a node that left by itself after its SIGINT: cleanly, by its own watchdog
# (128 + SIGINT: its teardown outlasted the grace time) or by its lock-free backstop (SIGALRM: a
# call into the DDS library held the interpreter lock); agv_common.supervision. A node the runner
# had to kill (-SIGKILL) did not.
LEFT_BY_ITSELF = (0, -signal.SIGINT, 128 + signal.SIGINT, -signal.SIGALRM)


def run_environment() -> dict:
    """The environment of a run's node processes: this process's, DDS discovery on this machine
    (unless set), a domain of the run's own (``AGV_ROS_DOMAIN_ID``, else drawn from 1-99) and this
    process as the nodes' supervisor (they die with it: agv_common.supervision)."""
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["ROS_DOMAIN_ID"] = os.environ.get("AGV_ROS_DOMAIN_ID", str(random.randint(1, 99)))
    env[SUPERVISOR_ENV] = str(os.getpid())
    return env


def cpu_plan(groups, cpus: list) -> dict:
    """{process name: CPU} for the processes ``groups`` under SCHED_FIFO: those on the sample's
    critical path on the CPUs in turn, by their place on it (scheduling.chain_cpus). When one
    process carries the sample from the vehicle's side through the DIA (the bridge in the control
    chain's process) on a 2-CPU machine, the processes off the path (trajectory, recorder) go on
    the other CPU: below the chain in priority they never run first, but a kernel built without
    preemption finishes their system call before the chain's wake-up is taken. Otherwise they
    float."""
    plan, path_cpu = {}, None
    for g in groups:
        cpu = None if g.path_position is None else chain_cpus(g.path_position, cpus)
        if cpu is None:
            continue
        plan[g.name] = cpu
        names = {n.name for n in g.nodes}
        if "dia_node" in names and names & set(VEHICLE_SIDE):
            path_cpu = cpu
    if path_cpu is not None and len(cpus) == 2:
        other = cpus[1 - cpus.index(path_cpu)]
        plan.update({g.name: other for g in groups if g.path_position is None})
    return plan


class NodeProcesses:
    """The processes of one run; ``say`` prints progress lines."""

    def __init__(self, run_dir: Path, env: dict, say):
        self.run_dir = run_dir
        self.env = env
        self.say = say
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}
        self.exit_codes: dict[str, int | None] = {}
        self.port_sweep = PortFileSweep()     # the Fast DDS port files its nodes leave

    def start(self, groups, params: dict, prefix_of=None) -> None:
        """Write each node's parameter file and start each process of ``groups``
        (agv_bringup.spec.process_groups: a node's own, or several composed in one);
        ``prefix_of(spec)`` is the command that starts a node on its host (--split)."""
        (self.run_dir / "params").mkdir(parents=True, exist_ok=True)
        pfiles = {}
        for group in groups:
            for spec in group.nodes:
                pfile = self.run_dir / "params" / f"{spec.name}.yaml"
                pfile.write_text(yaml.safe_dump({spec.name: {"ros__parameters": params[spec.name]}}))
                pfiles[spec.name] = pfile
        for group in groups:
            if not group.composed:
                spec = group.nodes[0]
                prefix = prefix_of(spec) if prefix_of is not None else []
                self.launch(spec.name, [*prefix, node_executable(spec.package, spec.executable), "--ros-args",
                                        "--params-file", str(pfiles[spec.name])])
                continue
            args = [node_executable("agv_bringup", "composed_graph"), "--nodes", ",".join(n.name for n in group.nodes)]
            if group.links:
                args += ["--local-links", ",".join(group.links)]
            if group.shared:
                args += ["--shared-inputs", ",".join(group.shared)]
            args.append("--ros-args")
            for spec in group.nodes:
                args += ["--params-file", str(pfiles[spec.name])]
            self.launch(group.name, args)
        self.say(f"started {len(self.procs)} node processes (ROS_DOMAIN_ID {self.env['ROS_DOMAIN_ID']}); "
                 f"logs in {self.run_dir}")

    def launch(self, name: str, args: list) -> None:
        log = self.run_dir / f"{name}.log"
        self.logs[name] = log
        with open(log, "w") as fh:        # the child keeps its own copy of the descriptor
            self.procs[name] = subprocess.Popen(args, stdout=fh, stderr=subprocess.STDOUT, env=self.env,
                                                start_new_session=True)

    def schedule(self, groups, scheduling: str, lockstep: bool = True) -> bool:
        """Once every node is up (imports, compilation and discovery ran at normal priority), put
        the processes under SCHED_FIFO at their priorities and pin them as :func:`cpu_plan` says,
        as a real-time deployment would (agv_bringup.scheduling). True when it did. A graph
        composed whole into one process stays at normal priority: under SCHED_FIFO it would hold a
        CPU against everything else (the runner's monitor included)."""
        if scheduling == "default" or (len(groups) == 1 and groups[0].composed):
            return False
        chain = [g for g in groups if g.priority > 0]
        priority = {g.name: run_priority(g.priority, lockstep) for g in chain}
        realtime = all(promote_to_realtime(self.procs[g.name].pid, priority[g.name]) for g in chain)
        if realtime:
            self.say("SCHED_FIFO priorities: " + ", ".join(f"{g.name} {priority[g.name]}" for g in chain))
            cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
            pinned = [f"{name} CPU {cpu}" for name, cpu in cpu_plan(chain, cpus).items()
                      if pin_to_cpu(self.procs[name].pid, cpu)]
            if pinned:
                self.say("critical path pinned: " + ", ".join(pinned))
        elif scheduling == "realtime":
            raise RunError("real-time scheduling (SCHED_FIFO) is not permitted here: it needs root or "
                           "CAP_SYS_NICE (use --scheduling default)")
        else:
            self.say("real-time scheduling not permitted (needs root or CAP_SYS_NICE): every node at the "
                     "default priority (the real-time factor is lower)")
        return realtime

    def keep_cpus_awake(self, cpu_idle: str, mode: str, realtime: bool):
        """Realtime: the idle CPUs poll while the run lasts (agv_bringup.scheduling.CpuWakeLatency),
        with SCHED_FIFO off a virtual machine (``cpu_idle`` auto) or required (poll); the holder (the
        caller closes it), or None."""
        if mode != "realtime" or cpu_idle == "sleep" or (cpu_idle == "auto" and not realtime):
            return None
        if cpu_idle == "auto" and on_virtual_machine():
            self.say("idle CPUs sleep between samples: a virtual machine (its host takes a polling vCPU "
                     "away; --cpu-idle poll when the host is busy)")
            return None
        holder, why = hold_cpu_wake_latency(0)
        if holder is None:
            if cpu_idle == "poll":
                raise RunError(f"--cpu-idle poll: the CPUs cannot be kept from sleeping ({why}; it needs root)")
            self.say(f"idle CPUs sleep between samples ({why})")
            return None
        self.say(f"idle CPUs poll while the run lasts (PM QoS wake-up latency {holder.effective_us()} us)")
        return holder

    def check_alive(self) -> None:
        """RunError naming the first node that died, with the tail of its log."""
        for name, proc in self.procs.items():
            code = proc.poll()
            if code is not None:
                tail = self.logs[name].read_text().splitlines()[-5:]
                raise RunError(f"node '{name}' died (exit code {code}); log: {self.logs[name]}\n    "
                               + "\n    ".join(tail))

    def cpu_seconds(self) -> dict:
        return {name: process_cpu_seconds(proc.pid) for name, proc in self.procs.items()}

    def shutdown(self, at_once: bool = False) -> None:
        """SIGINT to every node at once (the recorder last, after the others have stopped, so it
        gets everything they published), bounded wait, then kill. At once: a node stopped late would
        see its inputs end and answer them as missing. After a failure or an interrupt the recorder
        stops with the others (the whole run is down within 2 s). Then the Fast DDS port files the
        nodes left (a killed node, or one that ended on an exception or a signal's default action)
        and data segments are removed (agv_bringup.shm.PortFileSweep)."""
        if at_once:
            self._stop(list(self.procs), STOP_GRACE_S)
        else:
            self._stop([n for n in self.procs if n != "recorder_node"], STOP_GRACE_S)
            if "recorder_node" in self.procs:
                self._stop(["recorder_node"], STOP_GRACE_S)
        removed = self.port_sweep.sweep(wait_for_young=True)   # every node of the run has gone
        if removed:
            self.say(f"removed {removed} Fast DDS shared-memory files (ports, segments) the run's processes left "
                     "(agv_bringup.shm)")

    def _stop(self, names: list, grace: float) -> None:
        if not names:                      # nothing was started (refused before the first node)
            return
        for name in names:
            if self.procs[name].poll() is None:
                demote_to_default(self.procs[name].pid)
        for name in names:
            if self.procs[name].poll() is None:
                self.procs[name].send_signal(signal.SIGINT)
        deadline = time.monotonic() + grace
        for name in names:
            proc = self.procs[name]
            try:
                proc.wait(timeout=max(deadline - time.monotonic(), 0.01))
            except subprocess.TimeoutExpired:
                proc.send_signal(signal.SIGUSR1)        # its threads' stacks into its log first
                try:
                    proc.wait(timeout=0.2)
                except subprocess.TimeoutExpired:
                    pass
                proc.kill()
                proc.wait()
                self.say(f"{name} did not stop within {grace:.1f} s: killed (its threads' stacks are in "
                         f"{self.logs[name]})")
            self.exit_codes[name] = proc.returncode
        bad = {n: c for n, c in self.exit_codes.items() if c not in (0, -signal.SIGINT)}
        self.say("exit status: " + ", ".join(f"{n} {c}" for n, c in self.exit_codes.items())
                 + ("" if not bad else f"  (non-zero: {bad})"))
