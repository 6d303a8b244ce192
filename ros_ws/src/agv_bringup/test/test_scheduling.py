"""Real-time scheduling of the graph: every thread of a running process is moved to SCHED_FIFO
(or pinned to a CPU) when the user may do so, and nothing changes (False) when not."""

import contextlib
import json
import math
import os
import subprocess
import sys
import textwrap
import time

import pytest

from agv_bringup.spec import GRAPH
from agv_bringup.procstat import machine_cpu_times, steal_share
from agv_bringup.scheduling import (AHEAD_PRIORITY, CHAIN_PRIORITY, CPU_LATENCY_DEVICE, RECORDER_PRIORITY,
                                    WATCH_PRIORITY, CpuWakeLatency, chain_cpus, demote_to_default,
                                    hold_cpu_wake_latency, on_virtual_machine, pin_to_cpu,
                                    promote_to_realtime, read_cpu_wake_latency, thread_name)


def _policies(pid: int) -> set:
    return {os.sched_getscheduler(int(tid)) for tid in os.listdir(f"/proc/{pid}/task")}


@contextlib.contextmanager
def threaded_child(threads: int):
    """A child process with ``threads`` extra threads, as a node has (the DDS threads); killed after."""
    code = "import threading, time\n[threading.Thread(target=time.sleep, args=(5,), daemon=True).start() " \
           f"for _ in range({threads})]\ntime.sleep(5)\n"
    child = subprocess.Popen([sys.executable, "-c", code])
    try:
        deadline = time.monotonic() + 5.0
        while len(os.listdir(f"/proc/{child.pid}/task")) < threads + 1 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert len(os.listdir(f"/proc/{child.pid}/task")) == threads + 1
        yield child
    finally:
        child.kill()
        child.wait()


def test_promotion_moves_every_thread_or_reports_not_permitted():
    with threaded_child(3) as child:
        before = _policies(child.pid)
        if promote_to_realtime(child.pid, AHEAD_PRIORITY):
            assert _policies(child.pid) == {os.SCHED_FIFO}
            assert {os.sched_getparam(int(t)).sched_priority for t in os.listdir(f"/proc/{child.pid}/task")} \
                == {AHEAD_PRIORITY}
        else:      # not permitted here: the policy of every thread is what it was
            assert _policies(child.pid) == before
    assert promote_to_realtime(child.pid) is False      # a process that is gone: False, no exception


def test_fast_dds_housekeeping_threads_are_left_at_normal_scheduling():
    """A process with threads named as Fast DDS names its own: the asynchronous writer and the
    event thread stay SCHED_OTHER (the writer thread busy-waits on a lock: under SCHED_FIFO beside
    the lock's holder it spun a CPU for 20 minutes), a receive thread and the main thread are
    promoted."""
    code = textwrap.dedent("""
        import ctypes, threading, time
        libc = ctypes.CDLL(None)
        def named(name):
            libc.prctl(15, name.encode(), 0, 0, 0)        # PR_SET_NAME: this thread's kernel name
            time.sleep(5)
        for name in ("dds.asyn.0.0", "dds.ev.0", "dds.shm.7000", "dds.shm.wdog"):
            threading.Thread(target=named, args=(name,), daemon=True).start()
        print("up", flush=True)
        time.sleep(5)
    """)
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "up"
        deadline = time.monotonic() + 5.0
        while len(thread_names(child.pid)) < 4 and time.monotonic() < deadline:
            time.sleep(0.02)
        if not promote_to_realtime(child.pid, AHEAD_PRIORITY):
            pytest.skip("SCHED_FIFO is not permitted here (needs root or CAP_SYS_NICE)")
        policy = {name: os.sched_getscheduler(tid) for tid, name in thread_names(child.pid).items()}
        assert policy["dds.asyn.0.0"] == policy["dds.ev.0"] == policy["dds.shm.wdog"] == os.SCHED_OTHER
        assert policy["dds.shm.7000"] == os.SCHED_FIFO
        assert os.sched_getscheduler(child.pid) == os.SCHED_FIFO      # the node's own thread
    finally:
        child.kill()
        child.wait()


def thread_names(pid: int) -> dict:
    """{tid: kernel name} of the threads of ``pid`` named like Fast DDS's."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        name = thread_name(pid, int(tid))
        if name.startswith("dds."):
            out[int(tid)] = name
    return out


def test_a_stopping_node_is_demoted_to_normal_scheduling_on_every_cpu():
    """Before the SIGINT that ends a run every node goes back to SCHED_OTHER, unpinned: teardown at
    SCHED_FIFO starved the node below the chain past its grace period."""
    with threaded_child(2) as child:
        promote_to_realtime(child.pid, CHAIN_PRIORITY)         # where permitted; demotion holds either way
        pin_to_cpu(child.pid, sorted(os.sched_getaffinity(0))[0])
        assert demote_to_default(child.pid)
        assert _policies(child.pid) == {os.SCHED_OTHER}
        assert {frozenset(os.sched_getaffinity(int(t))) for t in os.listdir(f"/proc/{child.pid}/task")} \
            == {frozenset(os.sched_getaffinity(0))}
    assert demote_to_default(child.pid) is False        # a process that is gone


def test_critical_path_above_the_trajectory_above_the_recorder():
    priority = {n.name: n.priority for n in GRAPH if n.priority > 0}
    assert set(priority) == {"recorder_node", "plant_sim_node", "estimator_node", "trajectory_node", "dia_node",
                             "servo_node"}
    # The critical path above the trajectory (a sample ahead, it has slack), the recorder below both.
    assert priority.pop("recorder_node") == RECORDER_PRIORITY < AHEAD_PRIORITY
    assert priority.pop("trajectory_node") == AHEAD_PRIORITY < CHAIN_PRIORITY
    assert set(priority.values()) == {CHAIN_PRIORITY}


def test_steal_share_is_the_steal_column_over_all_cpu_time():
    # user nice system idle iowait irq softirq steal
    start = [100, 0, 10, 800, 0, 0, 0, 10]
    end = [150, 0, 20, 900, 0, 0, 0, 40]
    assert steal_share(start, end) == 30 / 190
    assert math.isnan(steal_share(None, end)) and math.isnan(steal_share(start, start))
    now = machine_cpu_times()
    assert now is None or (len(now) >= 8 and all(v >= 0 for v in now))


def test_critical_path_alternates_over_the_cpus():
    path = sorted((n.path_position, n.name) for n in GRAPH if n.path_position is not None)
    assert [name for _, name in path] == ["plant_sim_node", "estimator_node", "dia_node", "servo_node"]
    assert [chain_cpus(pos, [0, 1]) for pos, _ in path] == [0, 1, 0, 1]
    assert [chain_cpus(pos, [2, 5, 7]) for pos, _ in path] == [2, 5, 7, 2]
    assert chain_cpus(0, [3]) is None                   # one CPU: nothing to alternate


def test_pinning_moves_every_thread():
    with threaded_child(2) as child:
        cpu = sorted(os.sched_getaffinity(0))[-1]
        assert pin_to_cpu(child.pid, cpu)
        assert all(os.sched_getaffinity(int(t)) == {cpu} for t in os.listdir(f"/proc/{child.pid}/task"))
    assert pin_to_cpu(child.pid, 0) is False     # a process that is gone: False, no exception


def test_the_recorder_runs_at_the_chains_priority_in_lockstep_only():
    from agv_bringup.scheduling import run_priority
    assert run_priority(RECORDER_PRIORITY, lockstep=True) == CHAIN_PRIORITY      # keep every message
    assert run_priority(RECORDER_PRIORITY, lockstep=False) == RECORDER_PRIORITY  # keep the deadline
    assert run_priority(AHEAD_PRIORITY, lockstep=True) == AHEAD_PRIORITY
    assert run_priority(CHAIN_PRIORITY, lockstep=False) == CHAIN_PRIORITY


def test_the_monitor_and_its_receive_threads_are_raised_and_restored():
    """watch_at (the runner's monitor): the calling thread and the process's DDS receive threads go
    to SCHED_FIFO at the priority given, Fast DDS's housekeeping and the process's other threads
    stay as they were, and the returned function puts every one back. At normal priority beside a
    busy process the monitor took a running simulator for one not responding."""
    code = textwrap.dedent("""
        import ctypes, json, os, threading, time
        from agv_bringup.scheduling import WATCH_PRIORITY, watch_at
        libc = ctypes.CDLL(None)
        def named(name):
            libc.prctl(15, name.encode(), 0, 0, 0)        # PR_SET_NAME: this thread's kernel name
            time.sleep(10)
        names = ("dds.shm.7000", "dds.udp.7001", "dds.asyn.0.0", "dds.ev.0", "dds.shm.wdog", "python")
        for name in names:
            threading.Thread(target=named, args=(name,), daemon=True).start()
        time.sleep(0.3)
        def policies():
            out = {}
            for tid in os.listdir("/proc/self/task"):
                with open(f"/proc/self/task/{tid}/comm") as f:
                    name = f.read().strip()
                if name in names:
                    out[name] = os.sched_getscheduler(int(tid))
            out["main"] = os.sched_getscheduler(0)
            return out
        restore = watch_at(WATCH_PRIORITY)
        raised, priority = policies(), os.sched_getparam(0).sched_priority
        restore()
        print(json.dumps([raised, priority, policies()]), flush=True)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    raised, priority, restored = json.loads(out.stdout)
    if raised["main"] != os.SCHED_FIFO:
        assert raised == restored, "not permitted: nothing changes"
        pytest.skip("SCHED_FIFO is not permitted here (needs root or CAP_SYS_NICE)")
    assert priority == WATCH_PRIORITY
    assert raised["dds.shm.7000"] == raised["dds.udp.7001"] == os.SCHED_FIFO
    assert raised["dds.asyn.0.0"] == raised["dds.ev.0"] == raised["dds.shm.wdog"] == raised["python"] == os.SCHED_OTHER
    assert set(restored.values()) == {os.SCHED_OTHER}


def test_the_monitor_sits_below_the_chain_and_above_the_trajectory():
    assert AHEAD_PRIORITY < WATCH_PRIORITY < CHAIN_PRIORITY


def _writable(path: str) -> bool:
    return os.path.exists(path) and os.access(path, os.W_OK)


@pytest.mark.skipif(not _writable(CPU_LATENCY_DEVICE), reason=f"{CPU_LATENCY_DEVICE} is missing or not writable "
                    "here (a PM QoS request needs root)")
def test_a_cpu_wake_latency_request_holds_while_open_and_ends_with_its_process():
    """The machine's cap is the request while it is held, and back to what it was once it is closed,
    also when its holder is killed (the kernel drops the request with the file)."""
    before = read_cpu_wake_latency()
    with CpuWakeLatency(0) as held:
        assert held.held and held.effective_us() == 0
    assert not held.held and read_cpu_wake_latency() == before
    code = ("import sys, time; from agv_bringup.scheduling import CpuWakeLatency\n"
            "h = CpuWakeLatency(0); print('held', flush=True); time.sleep(30)\n")
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "held"
        assert read_cpu_wake_latency() == 0
    finally:
        child.kill()
        child.wait()
    assert read_cpu_wake_latency() == before


def test_a_cpu_wake_latency_request_that_cannot_be_made_says_why(tmp_path):
    holder, why = hold_cpu_wake_latency(0, device=str(tmp_path / "no_such_device"))
    assert holder is None and "no_such_device" in why
    with pytest.raises(ValueError):
        CpuWakeLatency(-1, device=str(tmp_path / "x"))


def test_a_virtual_machine_is_told_by_the_hypervisor_flag(tmp_path):
    vm, metal = tmp_path / "vm", tmp_path / "metal"
    vm.write_text("processor\t: 0\nflags\t\t: fpu vme sse2 hypervisor avx\n")
    metal.write_text("processor\t: 0\nflags\t\t: fpu vme sse2 avx\n")
    assert on_virtual_machine(str(vm)) and not on_virtual_machine(str(metal))
    assert not on_virtual_machine(str(tmp_path / "none"))


def test_the_machine_speed_is_the_loops_own_time_or_nan_when_it_cannot_run(monkeypatch):
    """machine_speed times the loop in a process of its own and reads back what that process
    measured (a positive, finite number of seconds); a Python that cannot be started gives NaN, not
    an exception in the middle of a run's summary."""
    import math
    import sys

    from agv_bringup import procstat
    seconds = procstat.machine_speed()
    assert math.isfinite(seconds) and seconds > 0.0
    monkeypatch.setattr(sys, "executable", "/nonexistent/python")
    assert math.isnan(procstat.machine_speed())


def test_the_processes_off_the_path_leave_the_cpu_of_a_process_that_carries_the_whole_sample():
    """The CPU plan of each layout on two CPUs: the critical path's processes in turn; the
    trajectory and the recorder on the other CPU only when one process takes the sample from the
    vehicle's side through the DIA (the bridge in the chain's process), floating otherwise; on
    one CPU nothing is pinned."""
    from agv_bringup.processes import cpu_plan
    from agv_bringup.spec import graph_of, process_groups
    bridge, sim = graph_of("bridge"), graph_of("sim")
    plan = cpu_plan(process_groups(bridge, "bridge_chain"), [0, 1])
    assert plan == {"vehicle_emulator": 1, "control_chain": 0, "trajectory_node": 1, "recorder_node": 1}, plan
    plan = cpu_plan(process_groups(sim, "chain"), [0, 1])
    assert plan == {"plant_sim_node": 0, "control_chain": 1}, plan
    plan = cpu_plan(process_groups(bridge, "separate"), [2, 3])
    assert plan == {"hw_bridge_node": 2, "vehicle_emulator": 3, "estimator_node": 3, "dia_node": 2,
                    "servo_node": 3}, plan
    assert cpu_plan(process_groups(bridge, "bridge_chain"), [0]) == {}
