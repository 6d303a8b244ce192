"""SIGINT and SIGTERM held by a runner for the length of its run: the runner's own handler records
the signal, and the run stops its nodes and ends with agv_bringup.spec.RunInterrupted. The handler
the process had before (a test session's, which stops the session) is put back afterwards; the
signals taken meanwhile stay on record here, so a caller whose handler was replaced can still act
on them (the repository's conftest.py stops the test session after such a test)."""

from __future__ import annotations

import signal
from contextlib import contextmanager

RUN_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_taken: list[int] = []          # every signal a runner took in this process, in order


@contextmanager
def held_by_the_run(on_signal):
    """Within the block, SIGINT and SIGTERM call ``on_signal(signum)`` (and are recorded) instead
    of the process's handlers, which are restored at its end, however it ends."""
    def take(signum, frame) -> None:
        _taken.append(signum)
        on_signal(signum)

    previous = {s: signal.signal(s, take) for s in RUN_SIGNALS}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def taken() -> tuple:
    """The signals runners took in this process so far (their numbers, in order)."""
    return tuple(_taken)
