"""Fast DDS's shared-memory files left behind by killed processes, and their removal.

Fast DDS gives each participant's listening port a segment in /dev/shm (``fastrtps_port<N>``) and
a named semaphore beside it (``sem.fastrtps_port<N>_mutex``), and each participant a data segment
(``fastrtps_<16 hex digits>``, 0.5 MB) with a lock file beside it (``..._el``, never mapped). A
process that exits removes them; one that is killed (SIGKILL from a fault test, the runner's kill
after the stop grace time, a node's lock-free backstop) cannot. Fast DDS's own ``fastdds shm
clean`` takes the data segments but not the port files, and it takes every dead participant's on
the machine, not only a run's. A day of test runs left 125 ports and their semaphores (6.9 MB);
a run whose emulator died at start-up left a data segment and its lock file of a node killed
while it started, 0.5 MB a run.

``PortFileSweep`` takes these files present when a run (or a test session) starts and, at its end,
removes those that came since and that no live process maps (``/proc/PID/maps`` names every
mapped file; a lock file goes with its segment). A file from before, or one a live process holds
(a graph running beside), is left alone, and so is one younger than ``min_age_s``: a participant
starting beside maps its port right after it creates it, and its name must not go in between."""

from __future__ import annotations

import os
import re
import time

SHM = "/dev/shm"
PORT_FILE_PREFIXES = ("fastrtps_port", "sem.fastrtps_port")


DATA_SEGMENT = re.compile(r"^fastrtps_[0-9a-f]{16}(_el)?$")     # a participant's segment, its lock file
LOCK_SUFFIX = "_el"


def port_files(shm: str = SHM) -> set:
    """The Fast DDS port files (a port's segment and its mutex) in ``shm`` now."""
    try:
        return {n for n in os.listdir(shm) if n.startswith(PORT_FILE_PREFIXES)}
    except OSError:
        return set()


def dds_files(shm: str = SHM) -> set:
    """The port files and the participants' data segments with their lock files in ``shm`` now."""
    try:
        return {n for n in os.listdir(shm) if n.startswith(PORT_FILE_PREFIXES) or DATA_SEGMENT.match(n)}
    except OSError:
        return set()


def mapped_shm_files(shm: str = SHM, pids=None) -> set:
    """The names of the files in ``shm`` some live process (of ``pids``; None: any) has mapped."""
    held = set()
    prefix = shm.rstrip("/") + "/"
    for pid in (_live_pids() if pids is None else pids):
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
    """Port files and data segments that came after construction and that no live process maps,
    removed by ``sweep()`` (returns how many files)."""

    def __init__(self, shm: str = SHM, min_age_s: float = 1.0):
        self.shm = shm
        self.min_age_s = min_age_s
        self.before = dds_files(shm)

    def _unheld(self) -> dict:
        """{name: creation time} of the files that came since and no live process maps (a lock
        file is held while its segment is)."""
        new = dds_files(self.shm) - self.before
        held = mapped_shm_files(self.shm)
        held |= {name + LOCK_SUFFIX for name in held}
        out = {}
        for name in sorted(new - held):
            try:
                out[name] = os.stat(os.path.join(self.shm, name)).st_ctime
            except OSError:
                continue
        return out

    def orphans(self) -> list:
        old_enough = time.time() - self.min_age_s
        return [name for name, created in self._unheld().items() if created < old_enough]

    def sweep(self, wait_for_young: bool = False) -> int:
        """Remove the orphans; how many. ``wait_for_young``: then wait (at most ``min_age_s``) until
        the unmapped ones too young to judge are old enough and sweep again. For the end of a run
        whose own processes have all gone: a node killed while it was starting leaves a port file a
        moment old (one in each of three runs whose emulator died at start-up), and a participant
        beside it has mapped its own by then."""
        removed = self._remove(self.orphans())
        if wait_for_young:
            young = self._unheld()
            if young:
                time.sleep(max(0.0, min(self.min_age_s, max(young.values()) + self.min_age_s - time.time())) + 0.01)
                removed += self._remove(self.orphans())
        return removed

    def sweep_when_released(self, timeout_s: float = 2.0) -> int:
        """sweep(wait_for_young=True), then again every 0.1 s for at most ``timeout_s`` while this
        process still maps a file that came since: its own DDS objects, released just now, keep a
        dead peer's segment mapped a moment longer (a fault case's injector, whose killed node's
        data segment was left otherwise)."""
        removed = self.sweep(wait_for_young=True)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and self._held_here():
            time.sleep(0.1)
            removed += self.sweep()
        return removed

    def _held_here(self) -> bool:
        return bool(self._mapped_here())

    def _mapped_here(self, new: set | None = None) -> set:
        """Of the files that came since (``new``, when the caller has listed them), those this
        process maps."""
        new = dds_files(self.shm) - self.before if new is None else new
        return new & mapped_shm_files(self.shm, [os.getpid()])

    def held_only_here(self) -> list:
        """The files that came since and that this process maps and no other does (with a data
        segment, its lock file): the port and segment of a DDS participant of this process's own
        that is still alive. A test session's is a test's that never shut its context down; at
        interpreter exit Fast DDS does not remove them, so the session removes them then
        (``remove_at_exit``)."""
        new = dds_files(self.shm) - self.before
        others = mapped_shm_files(self.shm, [p for p in _live_pids() if p != os.getpid()])
        own = self._mapped_here(new) - others
        return sorted(own | {name + LOCK_SUFFIX for name in own if name + LOCK_SUFFIX in new})

    def remove_at_exit(self, names) -> None:
        """Unlink ``names`` when this process exits (atexit): its own mappings stay valid until
        then, and no other process maps them."""
        import atexit
        atexit.register(self._remove, list(names))

    def _remove(self, names) -> int:
        removed = 0
        for name in names:
            try:
                os.unlink(os.path.join(self.shm, name))
                removed += 1
            except OSError:
                pass
        return removed


def _live_pids() -> list:
    """The process ids /proc lists now."""
    return [int(p) for p in os.listdir("/proc") if p.isdigit()]
