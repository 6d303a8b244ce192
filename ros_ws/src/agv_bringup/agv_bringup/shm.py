"""Fast DDS's shared-memory port files left behind by killed processes, and their removal.

Fast DDS gives each participant's listening port a segment in /dev/shm (``fastrtps_port<N>``) and
a named semaphore beside it (``sem.fastrtps_port<N>_mutex``). A process that exits removes them;
one that is killed (SIGKILL from a fault test, the runner's kill after the stop grace time, a
node's lock-free backstop) cannot, and Fast DDS's own ``fastdds shm clean`` takes the data
segments but not these. A day of test runs left 125 ports and their semaphores (6.9 MB).

``PortFileSweep`` takes the port files present when a run (or a test session) starts and, at its
end, removes those that came since and that no live process maps (``/proc/PID/maps`` names every
mapped file). A port file from before, or one a live process holds (a graph running beside), is
left alone, and so is one younger than ``min_age_s``: a participant starting beside maps its port
right after it creates it, and its name must not go in between."""

from __future__ import annotations

import os
import time

SHM = "/dev/shm"
PORT_FILE_PREFIXES = ("fastrtps_port", "sem.fastrtps_port")


def port_files(shm: str = SHM) -> set:
    """The Fast DDS port files (a port's segment and its mutex) in ``shm`` now."""
    try:
        return {n for n in os.listdir(shm) if n.startswith(PORT_FILE_PREFIXES)}
    except OSError:
        return set()


def mapped_shm_files(shm: str = SHM) -> set:
    """The names of the files in ``shm`` some live process has mapped."""
    held = set()
    prefix = shm.rstrip("/") + "/"
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/maps") as f:
                for line in f:
                    i = line.find(prefix)
                    if i >= 0:
                        held.add(line[i + len(prefix):].split()[0])
        except OSError:
            continue
    return held


class PortFileSweep:
    """Port files that came after construction and that no live process maps, removed by
    ``sweep()`` (returns how many)."""

    def __init__(self, shm: str = SHM, min_age_s: float = 1.0):
        self.shm = shm
        self.min_age_s = min_age_s
        self.before = port_files(shm)

    def orphans(self) -> list:
        new = port_files(self.shm) - self.before
        held = mapped_shm_files(self.shm)
        old_enough = time.time() - self.min_age_s
        out = []
        for name in sorted(new - held):
            try:
                if os.stat(os.path.join(self.shm, name)).st_ctime < old_enough:
                    out.append(name)
            except OSError:
                continue
        return out

    def sweep(self) -> int:
        removed = 0
        for name in self.orphans():
            try:
                os.unlink(os.path.join(self.shm, name))
                removed += 1
            except OSError:
                pass
        return removed
