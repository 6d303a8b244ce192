"""CPU accounting from /proc (Linux): the machine's steal time and each process's CPU seconds."""

from __future__ import annotations

import os
from pathlib import Path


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
