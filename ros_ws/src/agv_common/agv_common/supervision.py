"""Process supervision for node processes and the graph runner (no ROS).

What a node process does so that nothing it belongs to is left behind:

- **Parent death.** A process started by the graph runner gets ``AGV_SUPERVISOR_PID`` in its
  environment. :func:`follow_supervisor` asks the kernel to send it SIGTERM when that parent dies
  (``prctl(PR_SET_PDEATHSIG)``), and exits at once if the parent is already gone (the race between
  fork and the prctl call). A SIGKILLed runner therefore takes its nodes with it.
- **Bounded stop.** :class:`StopFlag` turns SIGINT/SIGTERM into a flag that the spin loop checks
  between callbacks, so a node leaves cleanly (the recorder closes its bag). If the process has
  not left within ``grace_s`` of the first signal (a callback that does not return, an executor that
  does not wake up), a watchdog thread ends it with ``os._exit``: a node never ignores SIGTERM.
  A second signal ends it at once. That thread needs the interpreter lock, which a call into the
  DDS library may hold while it blocks (seen: a node still there 1.5 s after SIGINT, once in about
  ten clean-clone CI runs), so two lock-free backstops are armed with it: faulthandler writes every
  thread's stack to the node's log at ``grace_s``, and the kernel ends the process with SIGALRM
  (``BACKSTOP_S`` after the signal) if it is still there. A hung node tells where it hung.
- **Asked where it is.** SIGUSR1 writes every thread's stack to stderr (the node's log), without the
  interpreter lock: the runner sends it to a node it is about to kill.
"""

from __future__ import annotations

import ctypes
import faulthandler
import os
import signal
import sys
import threading

SUPERVISOR_ENV = "AGV_SUPERVISOR_PID"
PR_SET_PDEATHSIG = 1
STOP_GRACE_S = 0.8          # a node exits within this of SIGTERM (the contract says 1 s)
BACKSTOP_S = 1.1            # the kernel ends a node still there this long after the signal (SIGALRM)


def dump_stacks_on_request(sig: int = signal.SIGUSR1) -> bool:
    """``sig`` writes every thread's Python stack to stderr (no interpreter lock needed)."""
    try:
        faulthandler.register(sig, file=sys.stderr, all_threads=True)
        return True
    except (AttributeError, ValueError, RuntimeError, OSError):
        return False


def set_parent_death_signal(sig: int = signal.SIGTERM) -> bool:
    """Ask the kernel to send ``sig`` to this process when its parent exits (Linux only)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def die_with_parent(parent_pid: int, who: str = "parent") -> None:
    """Get SIGTERM when the parent ``parent_pid`` exits, and exit now if it is already gone (it died
    before the prctl call took effect). Also the initializer of pool workers (ProcessPoolExecutor),
    so that a parent stopped by SIGTERM or SIGKILL leaves no worker behind."""
    set_parent_death_signal(signal.SIGTERM)
    if os.getppid() != parent_pid:
        print(f"[agv] {who} {parent_pid} is gone: exiting", file=sys.stderr, flush=True)
        os._exit(1)


def follow_supervisor(environ=os.environ) -> int | None:
    """When started by a supervisor (``AGV_SUPERVISOR_PID`` set), die with it: parent-death signal,
    and exit now if it is already gone. Returns the supervisor's pid (None when unsupervised)."""
    value = environ.get(SUPERVISOR_ENV, "")
    if not value:
        return None
    try:
        pid = int(value)
    except ValueError:
        return None
    die_with_parent(pid, "supervisor")
    return pid


class StopFlag:
    """SIGINT/SIGTERM set a flag that the spin loop checks (the node leaves its loop between two
    callbacks and shuts down cleanly); a watchdog ends the process ``grace_s`` after the first
    signal if it has not left by then, and a second signal ends it at once."""

    def __init__(self, grace_s: float = STOP_GRACE_S, install: bool = True):
        self.stop = False
        self.signum: int | None = None
        self.grace_s = grace_s
        self._watchdog: threading.Timer | None = None
        if install:
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, self._set)

    def _set(self, signum, frame):
        if self.stop:                       # second signal: no more patience
            os._exit(128 + signum)
        self.stop = True
        self.signum = signum
        self._watchdog = threading.Timer(self.grace_s, os._exit, args=(128 + signum,))
        self._watchdog.daemon = True
        self._watchdog.start()
        faulthandler.dump_traceback_later(self.grace_s, exit=False, file=sys.stderr)
        signal.signal(signal.SIGALRM, signal.SIG_DFL)          # the kernel's action: end the process
        signal.setitimer(signal.ITIMER_REAL, max(BACKSTOP_S, self.grace_s + 0.1))

    def disarm(self) -> None:
        """The process has finished its clean-up: the watchdog and its backstops are no longer needed."""
        if self._watchdog is not None:
            self._watchdog.cancel()
            faulthandler.cancel_dump_traceback_later()
            signal.setitimer(signal.ITIMER_REAL, 0.0)

    def __call__(self) -> bool:
        return self.stop
