"""Test-session set-up shared by every package: keep DDS traffic of the tests on this machine and
in a domain of their own, so a graph running beside the tests does not cross-talk with them."""

import os

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))
# Every compiled kernel bound to its call site's argument types checks them on each call
# (agv_vehicle.bound_kernel); the nodes the tests start inherit it. scripts/agv test sets it too.
os.environ.setdefault("AGV_CHECK_KERNEL_TYPES", "1")


SHM = "/dev/shm"
PORT_FILE_PREFIXES = ("fastrtps_port", "sem.fastrtps_port")
_ports_before: set = set()


def port_files() -> set:
    """Fast DDS's shared-memory port files (a port's segment and its mutex) in /dev/shm now."""
    try:
        return {n for n in os.listdir(SHM) if n.startswith(PORT_FILE_PREFIXES)}
    except OSError:
        return set()


def mapped_shm_files() -> set:
    """The /dev/shm files some live process has mapped (its /proc/PID/maps names them)."""
    held = set()
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/maps") as f:
                for line in f:
                    i = line.find(SHM + "/")
                    if i >= 0:
                        held.add(line[i + len(SHM) + 1:].split()[0])
        except OSError:
            continue
    return held


def pytest_sessionstart(session):
    _ports_before.update(port_files())


def remove_orphaned_port_files() -> int:
    """Remove the port files that came during this session and no live process maps: a node the
    fault tests kill with SIGKILL leaves its listening port's segment and mutex behind, and Fast
    DDS's tool does not take them (125 ports and their semaphores, 6.9 MB, after a day of test
    runs). A port file from before the session, or one a live process (a graph running beside the
    tests) maps, is left alone. Returns how many were removed."""
    held = mapped_shm_files()
    removed = 0
    for name in sorted(port_files() - _ports_before - held):
        try:
            os.unlink(os.path.join(SHM, name))
            removed += 1
        except OSError:
            pass
    return removed


def pytest_sessionfinish(session, exitstatus):
    """Fast DDS's shared-memory segments of the processes the fault tests kill on purpose (SIGKILL
    leaves them no chance to clean up) are removed by Fast DDS's own tool, which takes only the
    segments no live process holds, and then the port files it leaves (remove_orphaned_port_files);
    what was removed is said. Without the tool (another RMW, no Fast DDS command line) nothing is
    removed, and that is said too."""
    import shutil
    import subprocess
    tool = shutil.which("fastdds")
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    say = (lambda text: reporter.write_line("\n" + text)) if reporter is not None else print
    if tool is None or not os.path.isdir("/dev/shm"):
        say("shared memory: no fastdds tool or no /dev/shm here; left as it is")
        return
    try:
        out = subprocess.run([tool, "shm", "clean"], capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as exc:
        say(f"shared memory: fastdds shm clean failed: {exc}")
        return
    lines = [line.strip() for line in out.stdout.splitlines() if line.strip()]
    removed = remove_orphaned_port_files()
    say("shared memory after the tests (fastdds shm clean): " + "; ".join(lines[-3:])
        + f"; {removed} port files of this session's killed processes removed")
