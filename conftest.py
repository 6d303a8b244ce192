"""Test-session set-up shared by every package: keep DDS traffic of the tests on this machine and
in a domain of their own, so a graph running beside the tests does not cross-talk with them."""

import os

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))
# Every compiled kernel bound to its call site's argument types checks them on each call
# (agv_vehicle.bound_kernel); the nodes the tests start inherit it. scripts/agv test sets it too.
os.environ.setdefault("AGV_CHECK_KERNEL_TYPES", "1")


def pytest_sessionfinish(session, exitstatus):
    """Fast DDS's shared-memory segments of the processes the fault tests kill on purpose (SIGKILL
    leaves them no chance to clean up) are removed by Fast DDS's own tool, which takes only the
    segments no live process holds; what it removed is said. Without the tool (another RMW, no Fast
    DDS command line) nothing is removed, and that is said too."""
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
    say("shared memory after the tests (fastdds shm clean): " + "; ".join(lines[-3:]))
