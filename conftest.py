"""Test-session set-up shared by every package: keep DDS traffic of the tests on this machine and
in a domain of their own, so a graph running beside the tests does not cross-talk with them."""

import os

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))
# Every compiled kernel bound to its call site's argument types checks them on each call
# (agv_vehicle.bound_kernel); the nodes the tests start inherit it. scripts/agv test sets it too.
os.environ.setdefault("AGV_CHECK_KERNEL_TYPES", "1")


_sweep = None    # agv_bringup.shm.PortFileSweep of the session


def pytest_configure(config):
    """A SIGTERM (CI's timeout, a service manager, ``kill``) stops the suite the way Ctrl-C does:
    the running test's clean-up (a graph's shutdown) and the session's clean-up below run. Python's
    default for SIGTERM is to end at once, and the killed suite's last nodes then left their port
    files behind (30 files of one suite stopped mid-run)."""
    import signal

    config.addinivalue_line("markers", "inject(*faults): the vehicle emulator's fault schedule of a node test")

    def stop(signum, frame):
        session = getattr(config, "_agv_session", None)
        if session is not None:
            session.shouldstop = "SIGTERM"
        raise KeyboardInterrupt("SIGTERM")

    if signal.getsignal(signal.SIGTERM) in (signal.SIG_DFL, None):
        signal.signal(signal.SIGTERM, stop)


def pytest_sessionstart(session):
    global _sweep
    session.config._agv_session = session
    try:
        from agv_bringup.shm import PortFileSweep
    except ImportError:      # the workspace is not built: nothing of ours runs either
        return
    _sweep = PortFileSweep()


import pytest  # noqa: E402  (after the environment above)


@pytest.hookimpl(trylast=True)
def pytest_runtest_teardown(item, nextitem):
    """A SIGINT or SIGTERM that came while a test's graph run held those signals (the runner's
    handlers replace the session's for the length of a run: agv_bringup.interrupts) stopped that
    run, its nodes and the test; the session stops after the test's teardown too, as it does when
    the signal comes between runs, rather than going on with the next test."""
    try:
        from agv_bringup.interrupts import taken
    except ImportError:      # the workspace is not built: no runner of ours ran
        return
    import signal
    signals = taken()
    if signals and not item.session.shouldstop:
        item.session.shouldstop = f"{signal.Signals(signals[-1]).name} during a run of {item.nodeid}"
    note_dds_files_mapped_by(item.nodeid)


_first_mapped_by: dict = {}   # {a DDS file this process maps: the test after which it first did}


def note_dds_files_mapped_by(nodeid: str) -> None:
    """Which test's teardown first found each DDS file mapped in this process (a participant of
    the test process's own): at the session's end, a file still held names the test that left its
    ROS context alive."""
    if _sweep is None:
        return
    from agv_bringup.shm import dds_files, mapped_shm_files
    for name in mapped_shm_files(_sweep.shm, [os.getpid()]) & dds_files(_sweep.shm):
        _first_mapped_by.setdefault(name, nodeid)


# Last: after pytest's own sessionfinish has torn down the session's and modules' fixtures, whose
# DDS participants otherwise still hold their port files when they are swept.
@pytest.hookimpl(trylast=True)
def pytest_sessionfinish(session, exitstatus):
    """Fast DDS's shared-memory segments of the processes the fault tests kill on purpose (SIGKILL
    leaves them no chance to clean up) are removed by Fast DDS's own tool, which takes only the
    segments no live process holds, and then the port files it leaves (agv_bringup.shm.PortFileSweep);
    what was removed is said. Without the tool (another RMW, no Fast DDS command line) nothing is
    removed, and that is said too."""
    import shutil
    import subprocess
    tool = shutil.which("fastdds")
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    say = (lambda text: reporter.write_line("\n" + text)) if reporter is not None else print
    if tool is None or _sweep is None or not os.path.isdir(_sweep.shm):
        say("shared memory: no fastdds tool or no /dev/shm here; left as it is")
        return
    try:
        out = subprocess.run([tool, "shm", "clean"], capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as exc:
        say(f"shared memory: fastdds shm clean failed: {exc}")
        return
    lines = [line.strip() for line in out.stdout.splitlines() if line.strip()]
    removed = _sweep.sweep()
    own = _sweep.held_only_here()       # a participant of this process's own, still alive
    if own:
        _sweep.remove_at_exit(own)
    leavers = sorted({_first_mapped_by.get(name.removesuffix("_el"), "?") for name in own})  # a lock file: its segment's
    say("shared memory after the tests (fastdds shm clean): " + "; ".join(lines[-3:])
        + f"; {removed} port files this session's processes left removed"
        + (f"; {len(own)} still held by this test process ({', '.join(own)}: a test left a ROS context "
           f"alive: {', '.join(leavers)}), removed at its exit" if own else ""))
