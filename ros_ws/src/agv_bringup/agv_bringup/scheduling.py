"""OS scheduling of the graph's processes (Linux): SCHED_FIFO priorities and CPU pinning.

The nodes on the sample's critical path (sensors -> estimate -> wheel references -> torques ->
next sample) run above the trajectory, which publishes a sample ahead (lookahead_samples; six in
realtime, run_params) and so has that much slack: it never delays the critical path. The recorder runs below both (it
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

The runner's monitor judges the nodes by their heartbeats, so it must hear them whatever else the
machine runs (``watch_at``): in lockstep it runs one above the chain, in realtime just below it
(WATCH_PRIORITY: it never delays a sample, and nothing outside the real-time set delays it), and
its DDS receive threads with it. At normal priority beside a busy process of normal priority, a
realtime run's monitor heard nothing from the simulator for 1.0 s while the recorder (SCHED_FIFO
20) received the simulator's diagnostics at most 0.5 s apart, and it stopped the run as "not
responding".

In realtime on a real computer, the CPUs are also asked not to sleep between samples
(``CpuWakeLatency``: a PM QoS request of 0 us on /dev/cpu_dma_latency, as cyclictest and tuned's
latency profiles make): an idle CPU then polls instead of halting, and a wake-up sent to it is
taken at once. It costs the CPUs' idle power. On a virtual machine it is a trade (``--cpu-idle``
chooses; auto sleeps there): a halted vCPU took up to 2 ms to wake for the emulator's SYNC (a
kernel trace of a late sample: the bridge sent the SYNC at 172.7 ms, the emulator on the other,
idle CPU ran at 174.7 ms), but a polling vCPU is busy for the host, which then takes it away for
2.5-3.2 ms at a time. Measured here, realtime bridge J-turns alternating the two: with the host
idle, 4 samples off in 14 runs sleeping against 22 polling; with the host busy, polling had fewer
late samples in 9 of 10 pairs (e.g. 0.58 % against 40.85 %).
"""

from __future__ import annotations

import os
import struct
import threading

CHAIN_PRIORITY = 40
AHEAD_PRIORITY = 30
RECORDER_PRIORITY = 20
WATCH_PRIORITY = 35        # the runner's monitor in realtime: below the chain, above the trajectory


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
# Fast DDS's receive threads (shared memory, UDP, TCP: one per listening port), which take a sample
# off the transport into the reader and wake the thread that waits for it.
RECEIVE_THREADS = ("dds.shm.", "dds.udp.", "dds.tcp.")


def thread_name(pid: int, tid: int) -> str:
    """The kernel's name of thread ``tid`` of process ``pid`` ("" when it is gone)."""
    try:
        with open(f"/proc/{pid}/task/{tid}/comm") as f:
            return f.read().strip()
    except OSError:
        return ""


def _thread_ids(pid: int) -> list:
    """The thread ids of process ``pid``, in order (OSError when it is gone or not on Linux)."""
    return sorted(int(t) for t in os.listdir(f"/proc/{pid}/task"))


def _each_thread(pid: int, apply) -> bool:
    """``apply(tid)`` on every thread of process ``pid``; False when one fails (not permitted, the
    process is gone, not Linux)."""
    try:
        for tid in _thread_ids(pid):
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


def receive_threads(pid: int) -> list:
    """The thread ids of process ``pid`` that are Fast DDS receive threads (RECEIVE_THREADS, not
    HOUSEKEEPING_THREADS)."""
    try:
        tids = _thread_ids(pid)
    except OSError:
        return []
    names = {tid: thread_name(pid, tid) for tid in tids}
    return [tid for tid, name in names.items()
            if name.startswith(RECEIVE_THREADS) and not name.startswith(HOUSEKEEPING_THREADS)]


def watch_at(priority: int):
    """The calling thread and this process's DDS receive threads under SCHED_FIFO at ``priority``
    (the runner's monitor: it hears the heartbeats through those threads). The process's other
    threads are left alone (numpy's and the log readers' may spin or wake often). Returns a
    function that restores their previous scheduling (a no-op when not permitted)."""
    tids = [threading.get_native_id()] + receive_threads(os.getpid())
    before = []
    try:
        for tid in tids:
            before.append((tid, os.sched_getscheduler(tid), os.sched_getparam(tid)))
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError):
        _restore(before)
        return lambda: None
    return lambda: _restore(before)


def _restore(before: list) -> None:
    for tid, policy, param in before:
        try:
            os.sched_setscheduler(tid, policy, param)
        except OSError:
            pass


def watch_from_above():
    """``watch_at`` one above the chain (the monitor in lockstep, the fault injector)."""
    return watch_at(CHAIN_PRIORITY + 1)


CPU_LATENCY_DEVICE = "/dev/cpu_dma_latency"


class CpuWakeLatency:
    """A PM QoS request that caps how long any CPU takes to wake from idle, held while this object
    is open (the kernel drops it when the file is closed, also when the process dies: nothing is
    left behind). 0 us: the idle CPUs poll. ``effective_us()`` reads the machine's current cap."""

    def __init__(self, latency_us: int = 0, device: str = CPU_LATENCY_DEVICE):
        if not 0 <= latency_us < 2 ** 31:
            raise ValueError(f"a CPU wake-up latency of {latency_us} us is outside [0, 2^31)")
        self.latency_us = int(latency_us)
        self.device = device
        self._fd = os.open(device, os.O_RDWR)
        try:
            os.write(self._fd, struct.pack("=i", self.latency_us))
        except OSError:
            os.close(self._fd)
            raise

    @property
    def held(self) -> bool:
        return self._fd is not None

    def effective_us(self) -> int:
        """The cap in force on the machine now (every holder's smallest request) [us]."""
        return read_cpu_wake_latency(self.device)

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_cpu_wake_latency(device: str = CPU_LATENCY_DEVICE) -> int:
    """The machine's CPU wake-up latency cap [us] (2000000000 when nobody asks for one)."""
    with open(device, "rb") as fh:
        return struct.unpack("=i", fh.read(4))[0]


def on_virtual_machine(cpuinfo: str = "/proc/cpuinfo") -> bool:
    """True when the CPUs say they run under a hypervisor (the x86 ``hypervisor`` flag)."""
    try:
        with open(cpuinfo) as fh:
            return any(line.startswith("flags") and " hypervisor" in line for line in fh)
    except OSError:
        return False


def hold_cpu_wake_latency(latency_us: int = 0, device: str = CPU_LATENCY_DEVICE):
    """(holder, None), or (None, why not) when the request cannot be made (no such device, or not
    permitted: it needs root)."""
    try:
        return CpuWakeLatency(latency_us, device), None
    except OSError as exc:
        return None, f"{device}: {exc.strerror or exc}"
