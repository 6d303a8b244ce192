"""The stamp window (untrusted stamps never become the time base) and process supervision (a
child dies with its supervisor; SIGTERM is never ignored)."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from agv_common.stamps import FUTURE, PAST, StampWindow

DT = 2_500_000


class FakeClock:
    def __init__(self):
        self.ns = 0

    def __call__(self):
        return self.ns


def test_window_accepts_the_next_samples_and_rejects_far_future_and_far_past():
    clock = FakeClock()
    w = StampWindow(DT, behind_samples=4, ahead_samples=8, max_time_rate=20.0, clock_ns=clock)
    for k in range(10):
        assert w.admit("/t", k * DT) is None
    assert w.now_ns == 9 * DT
    assert w.admit("/t", 2_000_000_000 * 10**9) == FUTURE        # sec = 2e9
    assert w.now_ns == 9 * DT                                      # never the new time base
    assert w.admit("/t", 9 * DT - 5 * DT) == PAST
    assert w.admit("/t", 9 * DT - 4 * DT) is None                  # inside: late but accepted
    assert w.admit("/t", 17 * DT) is None                          # 8 samples ahead
    assert w.admit("/t", 17 * DT + 9 * DT) == FUTURE
    assert w.rejected[("/t", FUTURE)] == 2 and w.rejected[("/t", PAST)] == 1
    assert w.counts() == {"past_stamps": 1, "future_stamps": 2}


def test_window_grows_with_wall_time_so_a_resumed_realtime_stream_is_accepted():
    clock = FakeClock()
    w = StampWindow(DT, ahead_samples=8, max_time_rate=20.0, clock_ns=clock)
    assert w.admit("/t", 0) is None
    clock.ns = 2 * 10**9                      # the node was stopped for 2 s of wall time
    assert w.admit("/t", 800 * DT) is None   # realtime moved on by 2 s: accepted
    assert w.admit("/t", 800 * DT + 100 * 10**9) == FUTURE


def test_window_refuses_bad_settings():
    with pytest.raises(ValueError):
        StampWindow(0)


def _child(code: str, env=None, stderr=subprocess.STDOUT):
    return subprocess.Popen([sys.executable, "-c", textwrap.dedent(code)], env=env,
                            stdout=subprocess.PIPE, stderr=stderr, text=True)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="parent-death signal is Linux only")
def test_a_supervised_grandchild_dies_within_a_second_of_its_supervisor_being_killed():
    """supervisor (SIGKILLed) -> node with AGV_SUPERVISOR_PID: the node gets SIGTERM and exits."""
    sup = _child("""
        import os, subprocess, sys, time
        env = dict(os.environ, AGV_SUPERVISOR_PID=str(os.getpid()))
        node = subprocess.Popen([sys.executable, "-c",
            "from agv_common.supervision import StopFlag, follow_supervisor\\n"
            "import time\\nfollow_supervisor(); stop = StopFlag()\\n"
            "print('supervised', flush=True)\\n"
            "while not stop(): time.sleep(0.01)\\n"], env=env, stdout=subprocess.PIPE, text=True)
        print(node.pid, flush=True)
        print(node.stdout.readline().strip(), flush=True)
        time.sleep(60)
    """)
    node_pid = int(sup.stdout.readline())
    assert sup.stdout.readline().strip() == "supervised"   # its parent-death signal is set
    os.kill(sup.pid, signal.SIGKILL)
    sup.wait()
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        if not _running(node_pid):
            break
        time.sleep(0.02)
    else:
        try:
            os.kill(node_pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        pytest.fail("the node outlived its supervisor by 2 s")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="parent-death signal is Linux only")
def test_pool_workers_die_with_their_parent_stopped_by_a_signal():
    """A process pool (evaluate, the rate test) with die_with_parent: SIGKILL the parent while its
    workers work, and both workers are gone within 2 s. Without it they live on as orphans."""
    parent = _child("""
        import os, time
        from concurrent.futures import ProcessPoolExecutor
        from agv_common.supervision import die_with_parent
        pool = ProcessPoolExecutor(2, initializer=die_with_parent, initargs=(os.getpid(),))
        jobs = [pool.submit(time.sleep, 60) for _ in range(2)]
        while len(pool._processes) < 2:
            time.sleep(0.01)
        time.sleep(0.2)
        print(" ".join(str(pid) for pid in pool._processes), flush=True)
        time.sleep(60)
    """)
    try:
        workers = [int(pid) for pid in parent.stdout.readline().split()]
        assert len(workers) == 2 and all(_running(pid) for pid in workers), workers
    finally:
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait()
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline and any(_running(pid) for pid in workers):
        time.sleep(0.02)
    left = [pid for pid in workers if _running(pid)]
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    assert not left, f"pool workers {left} outlived their parent by 2 s"


def _running(pid: int) -> bool:
    """Alive and not a zombie: an orphan that has exited stays in the table until init (or a
    subreaper) reaps it, which a loaded machine may take its time with."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            state = f.read().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False
    return state not in ("Z", "X")


def test_stop_flag_watchdog_ends_a_process_that_does_not_leave():
    """A process whose main loop never checks the flag is still gone within the grace time."""
    child = _child("""
        from agv_common.supervision import StopFlag
        import time
        stop = StopFlag(grace_s=0.3)
        print("ready", flush=True)
        while True:
            time.sleep(0.01)          # never looks at the flag
    """)
    assert child.stdout.readline().strip() == "ready"
    t0 = time.monotonic()
    child.send_signal(signal.SIGTERM)
    code = child.wait(timeout=5)
    assert code == 128 + signal.SIGTERM
    assert time.monotonic() - t0 < 1.0


def test_a_process_blocked_holding_the_interpreter_lock_is_ended_by_the_kernel_and_says_where():
    """A call into a library that blocks with the interpreter lock held (as a DDS teardown can)
    stops the watchdog thread; the lock-free backstops still act: the stacks go to stderr at the
    grace time and SIGALRM ends the process, well inside the runner's 1.5 s."""
    from agv_common.supervision import BACKSTOP_S
    child = _child("""
        import ctypes, signal
        from agv_common.supervision import StopFlag
        stop = StopFlag(grace_s=0.3)
        print("ready", flush=True)
        while not stop():
            ctypes.CDLL(None).usleep(1000)
        ctypes.PyDLL(None).sleep(30)  # blocks in C with the interpreter lock held (PyDLL keeps it)
    """, stderr=subprocess.PIPE)
    assert child.stdout.readline().strip() == "ready"
    t0 = time.monotonic()
    child.send_signal(signal.SIGINT)
    try:
        code = child.wait(timeout=5)
    finally:
        if child.poll() is None:     # the backstop failed: do not leave it behind
            child.kill()
            child.wait()
    took = time.monotonic() - t0
    assert code == -signal.SIGALRM and took < BACKSTOP_S + 0.3
    stacks = child.stderr.read()
    assert "Thread" in stacks and "<string>" in stacks          # where it hung, in its log


@pytest.fixture
def diag_probe():
    """(Diagnostics of a node of its own, the statuses it sent): its publisher replaced by a list
    (each publication's CDR bytes read back as rclpy's DiagnosticArray)."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message

    from agv_common.node import Diagnostics
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = rclpy.create_node("diag_probe", context=ctx)
        sent = []
        diag = Diagnostics(node, "probe", heartbeat_s=None)
        diag._pub.publish = lambda data: sent.append(deserialize_message(data, DiagnosticArray).status[0])
        yield diag, sent
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_an_unsent_error_is_not_hidden_by_a_later_ok(diag_probe):
    """Diagnostics are rate-limited: an ERROR set between two publications (one rejected
    message) goes out with the next one even when the next sample sets OK; after it is sent, the
    status follows the node again."""
    from diagnostic_msgs.msg import DiagnosticStatus
    diag, sent = diag_probe
    diag.ok("tracking")
    diag.publish()
    diag.error("wheel references rejected: NaN", rejected=1)
    diag.ok("tracking", rejected=1)
    diag.publish(force=True)
    assert sent[-1].level == DiagnosticStatus.ERROR and "rejected" in sent[-1].message
    assert {kv.key: kv.value for kv in sent[-1].values}["rejected"] == "1"
    diag.ok("tracking")
    diag.publish(force=True)
    assert sent[-1].level == DiagnosticStatus.OK


def test_each_status_says_how_long_ago_the_progress_last_advanced(diag_probe):
    import time
    diag, sent = diag_probe
    values = lambda: {kv.key: kv.value for kv in sent[-1].values}     # noqa: E731
    diag.progress_ns = 2_500_000
    time.sleep(0.2)
    diag.progress_ns = 2_500_000                 # the same stamp again is no progress
    diag.publish(force=True)
    assert values()["progress_s"] == "0.0025"
    assert 0.2 <= float(values()["progress_age_s"]) < 1.0
    diag.progress_ns = 5_000_000
    diag.publish(force=True)
    assert values()["progress_s"] == "0.0050" and float(values()["progress_age_s"]) < 0.2


def test_the_heartbeat_counts_the_links_when_it_sends_and_once_a_second_otherwise(diag_probe, monkeypatch):
    """The links (rmw calls, 50-90 us) are counted by a heartbeat that sends; one that does not
    (a status went out within its period) counts them only when the last count is a second old,
    so the runner's wait for the graph still sees them from a node whose statuses come often."""
    import agv_common.node as node_module
    diag, sent = diag_probe
    clock = {"ns": 10_000_000_000}
    monkeypatch.setattr(node_module.time, "monotonic_ns", lambda: clock["ns"])
    counted = []
    diag.links = lambda: counted.append(clock["ns"]) or "/agv/x>1"
    diag._heartbeat_ns = 250_000_000
    diag._beat()                                     # nothing sent yet: it sends, and counts
    assert len(sent) == 1 and counted == [10_000_000_000]
    assert {kv.key: kv.value for kv in sent[-1].values}["links"] == "/agv/x>1"
    for _ in range(12):                              # a status every 0.1 s: no heartbeat sends
        clock["ns"] += 100_000_000
        diag.publish(force=True)
        diag._beat()
    assert len(sent) == 13                           # the 12 forced statuses only
    assert counted == [10_000_000_000, 11_000_000_000]
    clock["ns"] += 300_000_000                       # quiet for longer than the period: it sends
    diag._beat()
    assert len(sent) == 14 and counted[-1] == clock["ns"]


def test_the_rate_limited_statuses_come_once_a_period_on_the_nodes_own_phase(diag_probe, monkeypatch):
    """Polled every sample (2.5 ms) for 10 s of a fake monotonic clock: the first status at once,
    then one a second, each within a sample after the node's phase of the second; a forced one
    in between does not bring the next closer than half a period."""
    import agv_common.node as node_module
    diag, sent = diag_probe
    diag._phase_ns = 300_000_000
    clock = {"ns": 50_000_000_000 + 123_000_000}
    monkeypatch.setattr(node_module.time, "monotonic_ns", lambda: clock["ns"])
    times = []
    for _ in range(4000):
        before = len(sent)
        diag.publish()
        if len(sent) > before:
            times.append(clock["ns"])
        clock["ns"] += 2_500_000
    assert times[0] == 50_123_000_000
    assert len(times) == 10                        # 50.123, then 51.3 ... 59.3
    for t in times[1:]:
        assert 0 <= (t - 300_000_000) % 1_000_000_000 < 2_500_000
    assert all(abs((b - a) - 1_000_000_000) <= 2_500_000 for a, b in zip(times[1:], times[2:]))
    clock["ns"] = 61_200_000_000                   # just before the phase: a forced status ...
    diag.publish(force=True)
    clock["ns"] = 61_300_000_000
    assert not diag.due()                          # ... and the phase 0.1 s later is skipped
    clock["ns"] = 62_300_000_000
    assert diag.due()


def test_the_nodes_of_the_stack_publish_their_statuses_in_phases_apart():
    """Every node's status has its own phase of the second, at least 10 ms (4 samples) from any
    other's: their 0.2-0.8 ms of CPU each do not land on one sample. The names are the ones the
    nodes of the workspace give their Diagnostics (a node added later is checked too)."""
    import pathlib
    import re

    from agv_common.node import diagnostics_phase_s
    src = pathlib.Path(__file__).resolve().parents[2]
    names = set()
    for path in src.glob("*/*/*.py"):
        names.update(re.findall(r'Diagnostics\(self, "(\w+)"', path.read_text()))
    assert {"agv_dia", "agv_hw_bridge", "agv_vehicle_emulator", "agv_recorder"} <= names, names
    phases = sorted(diagnostics_phase_s(n, 1.0) for n in names)
    gaps = [b - a for a, b in zip(phases, phases[1:])] + [1.0 + phases[0] - phases[-1]]
    assert min(gaps) >= 0.010, dict(zip(sorted(names, key=lambda n: diagnostics_phase_s(n, 1.0)), phases))


SHM = "/dev/shm"


def _shm_segments() -> set:
    return {f for f in os.listdir(SHM) if f.startswith("fastrtps_")}


def _in_use(names: set) -> set:
    """Those of the /dev/shm ``names`` that a live process maps or holds open: not left behind (the
    test process's own DDS participants may make a segment while the probe runs; seen once, on a
    slow host: fastrtps_port7001)."""
    paths = {os.path.join(SHM, n): n for n in names}
    used = set()
    for pid in (p for p in os.listdir("/proc") if p.isdigit()):
        try:
            with open(f"/proc/{pid}/maps") as maps:
                used.update(paths[line.split(None, 5)[5].strip()] for line in maps
                            if line.count(" ") >= 5 and line.split(None, 5)[-1].strip() in paths)
            for fd in os.listdir(f"/proc/{pid}/fd"):
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
                if target in paths:
                    used.add(paths[target])
        except (OSError, IndexError):
            continue                               # gone meanwhile, or not ours to read
    return used


@pytest.mark.skipif(not os.path.isdir(SHM), reason="no /dev/shm on this machine")
@pytest.mark.skipif(os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp") != "rmw_fastrtps_cpp",
                    reason="the shared-memory segments checked are Fast DDS's")
def test_a_supervised_node_process_leaves_no_shared_memory_behind():
    """A node process as the runner starts it (supervised: it leaves by os._exit once its nodes are
    closed) publishes and subscribes, is stopped by SIGINT and leaves none of the Fast DDS segments
    it made in /dev/shm. Before its executor was shut down first, each such process left three
    (about 400 MB of /dev/shm in a day of runs)."""
    before = _shm_segments()
    env = dict(os.environ, AGV_SUPERVISOR_PID=str(os.getpid()), ROS_DOMAIN_ID=str(150 + os.getpid() % 60))
    node = subprocess.Popen([sys.executable, "-c", textwrap.dedent("""
        from std_msgs.msg import String
        from agv_common.node import run_nodes
        import rclpy.node

        def make():
            n = rclpy.node.Node("agv_shm_probe")
            pub = n.create_publisher(String, "/agv_shm_probe", 10)
            n.create_subscription(String, "/agv_shm_probe", lambda m: None, 10)
            n.create_timer(0.05, lambda: pub.publish(String(data="x")))
            print("up", flush=True)
            return n

        raise SystemExit(run_nodes([make]))
    """)], env=env, stdout=subprocess.PIPE, text=True)
    try:
        assert node.stdout.readline().strip() == "up"
        time.sleep(0.5)                                     # discovery, a few publications
        made = _shm_segments() - before
        assert made, "the node made no shared-memory segment: nothing was checked"
        node.send_signal(signal.SIGINT)
        assert node.wait(timeout=10) == 0
    finally:
        if node.poll() is None:
            node.kill()
            node.wait()
    left = made & _shm_segments()
    left -= _in_use(left)                 # the probe is gone: a segment still in use is another's
    assert not left, f"left in {SHM}: {sorted(left)}"
