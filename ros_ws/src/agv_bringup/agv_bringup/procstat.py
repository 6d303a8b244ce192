"""CPU accounting from /proc (Linux): the machine's steal time and each process's CPU seconds, and
the machine's speed now (a fixed loop, timed)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

SPEED_LOOP = "import time\nt = time.perf_counter()\ns = 0\nfor i in range(10 ** 7):\n    s += i\nprint(time.perf_counter() - t)"


def machine_speed() -> float:
    """Seconds a fixed loop of 10^7 Python additions takes in a process of its own, at normal
    priority: how much CPU a process gets from the machine now (NaN when it cannot be run). A
    virtual machine whose host is busy slows its vCPUs without reporting steal time: it shows here
    (on the project's 2-core VM 0.5-0.6 s with the host quiet, 1.1-1.25 s in a slow spell)."""
    try:
        out = subprocess.run([sys.executable, "-c", SPEED_LOOP], capture_output=True, text=True, check=True,
                             timeout=60.0)
        return float(out.stdout.strip())
    except (OSError, subprocess.SubprocessError, ValueError):
        return float("nan")


def machine_cpu_times() -> list | None:
    """The machine's cumulative CPU times (the ``cpu`` line of /proc/stat), None off Linux."""
    try:
        return [int(v) for v in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    except (OSError, ValueError, IndexError):
        return None


def steal_share(start: list | None, end: list | None) -> float:
    """Share of the machine's CPU time the hypervisor gave to other guests between two readings
    (the 'steal' column): on a virtual machine it slows a latency-bound loop like this one."""
    if not start or not end or len(start) < 8 or len(end) < 8:
        return float("nan")
    total = sum(end[:8]) - sum(start[:8])
    return (end[7] - start[7]) / total if total > 0 else float("nan")


def process_cpu_seconds(pid: int) -> float:
    """CPU time (user + system) process ``pid`` has used so far; NaN when it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")
