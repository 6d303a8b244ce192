"""OS scheduling of the graph's processes (Linux): SCHED_FIFO priorities and CPU pinning.

The nodes on the sample's critical path (sensors -> estimate -> wheel references -> torques ->
next sample) run above the trajectory, which publishes a sample ahead (lookahead_samples) and so
has a sample period of slack: it never delays the critical path. The recorder runs below both (it
takes what the chain leaves; the publishers keep a second of samples for it, qos.PUBLISH). The
critical-path nodes are also pinned to the CPUs in turn along the path (plant 0, estimator 1, DIA
0, servos 1 on two CPUs): each hop lands on the CPU the previous node is not still busy on.
The kernel's RT throttling stays on.

Fast DDS's housekeeping threads stay at normal priority (HOUSEKEEPING_THREADS): its asynchronous
writer thread retries a writer's lock in a loop that never sleeps. Under SCHED_FIFO, pinned to the
CPU of the node's own thread that holds that lock and waits (for a reader's shared-memory port),
it never lets the holder run again: measured here, the simulator and the estimator each spun a
CPU for 20 minutes in "dds.asyn.0.0" and starved the runner, which never stopped the run. Fast DDS
issue 5272 and rmw_fastrtps issue 666 describe the same loop. At normal priority the holder
preempts the spinner as soon as it can go on. The receive threads, which hand the samples to the
node, keep the node's priority.
"""

from __future__ import annotations

import os

CHAIN_PRIORITY = 40
AHEAD_PRIORITY = 30
RECORDER_PRIORITY = 20


def run_priority(priority: int, lockstep: bool) -> int:
    """A process's SCHED_FIFO priority in a run: its own, but in lockstep the recorder's is the
    chain's. Lockstep has no deadline to keep, only data to keep: below the chain, the recorder fell
    more than a second behind a lockstep lane change at 800 Hz (6222 messages written outside their
    reordering window, 15 lost when the publishers' history overflowed). At the chain's priority it
    is not preempted by it, and the chain waits instead."""
    return CHAIN_PRIORITY if lockstep and priority == RECORDER_PRIORITY else priority


# Fast DDS thread names (their prefixes) that are no part of the data path: the asynchronous writer
# (resends, heartbeats; it busy-waits on a writer's lock), the timed events, the shared-memory
# watchdog. They stay under normal scheduling (see the module's docstring).
HOUSEKEEPING_THREADS = ("dds.asyn.", "dds.ev.", "dds.shm.wdog")


def thread_name(pid: int, tid: int) -> str:
    """The kernel's name of thread ``tid`` of process ``pid`` ("" when it is gone)."""
    try:
        with open(f"/proc/{pid}/task/{tid}/comm") as f:
            return f.read().strip()
    except OSError:
        return ""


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
    inherit it), but Fast DDS's HOUSEKEEPING_THREADS, which are set to normal scheduling; False
    when not permitted (it needs root or CAP_SYS_NICE) or not on Linux."""
    def apply(tid: int) -> None:
        if thread_name(pid, tid).startswith(HOUSEKEEPING_THREADS):
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        else:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
    return _each_thread(pid, apply)


def demote_to_default(pid: int) -> bool:
    """Every thread of process ``pid`` back under normal scheduling on every CPU (the stop of a run
    is no real-time phase: at SCHED_FIFO the nodes tearing down starve the one below them past its
    grace period). False when that fails (the process is gone, not Linux)."""
    cpus = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None

    def apply(tid: int) -> None:
        os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        if cpus:
            os.sched_setaffinity(tid, cpus)
    return _each_thread(pid, apply)


def pin_to_cpu(pid: int, cpu: int) -> bool:
    """Every thread of process ``pid`` on CPU ``cpu`` only; False when that fails (or not Linux)."""
    return _each_thread(pid, lambda tid: os.sched_setaffinity(tid, {cpu}))


def chain_cpus(path_position: int, cpus: list) -> int | None:
    """The CPU of the node at ``path_position`` on the critical path: the CPUs in turn (None with a
    single CPU: nothing to alternate)."""
    return None if len(cpus) < 2 else cpus[path_position % len(cpus)]


def watch_from_above():
    """The calling thread under SCHED_FIFO one above the chain (the runner's monitor); returns a
    function that restores its previous scheduling (a no-op when not permitted)."""
    try:
        policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(CHAIN_PRIORITY + 1))
    except (OSError, AttributeError):
        return lambda: None

    def restore() -> None:
        try:
            os.sched_setscheduler(0, policy, param)
        except OSError:
            pass
    return restore
