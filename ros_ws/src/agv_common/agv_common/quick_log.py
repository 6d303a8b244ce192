"""A node's log lines at a fraction of rclpy's cost, said exactly as rclpy says them.

rclpy's logger finds its caller by reading each frame's source file and resolving its path
(``inspect.getframeinfo``, ``os.path.realpath``: 38 ``lstat`` calls a line). Measured here, one
``get_logger().warn(...)`` took 330-440 us, 13-17 % of a 2.5 ms sample. In a realtime run the
bridge's throttled "no answer from ..." warning came once a second, and each time it started a
late episode of its own (5 episodes of 13 in one run, at 1.01 s intervals).

:class:`QuickLogger` takes the caller from the calling frame as it is (function, file, line) and
hands the line to rcutils, as rclpy's logger does at its end: the console line, /rosout and the
log file are the same. rclpy's filters (``throttle_duration_sec``, ``once``, ``skip_first``) are
kept here too, by the call site (the calling frame's code and instruction, as rclpy keys them), on
the steady clock: a throttled line in a path that can repeat every sample (a safe hold, a gated
magnet fix) used to go to rclpy's logger, which looked its caller up on every call, also when the
filter then dropped the line, 0.3-0.4 ms each. Anything else (``name``, another time source)
still goes to rclpy's logger, which this module's file is registered with as internal, so that
rclpy keys a filter by the real call site, not by this module's line."""

from __future__ import annotations

import os
import sys
import time

from rclpy.impl import rcutils_logger
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.logging import LoggingSeverity
from rclpy.node import Node

rcutils_log = _rclpy.rclpy_logging_rcutils_log       # (severity, name, message, function, file, line)
rcutils_logger._internal_callers.append(os.path.realpath(__file__))
KEPT_FILTERS = frozenset(("throttle_duration_sec", "once", "skip_first"))
now_ns = time.monotonic_ns            # the throttle's clock (steady, as rclpy's default)


class QuickLogger:
    """rclpy's ``RcutilsLogger`` interface (``debug`` ... ``fatal``; anything else is the wrapped
    logger's own) with the caller taken from the calling frame."""

    def __init__(self, logger):
        self._logger = logger
        self._sites: dict = {}           # call site -> its filters' state (rclpy's context)

    def __getattr__(self, name):
        return getattr(self._logger, name)

    def log(self, message, severity, **kwargs) -> bool:
        return self._say(message, LoggingSeverity(severity), kwargs)

    def _say(self, message, severity: LoggingSeverity, kwargs: dict, depth: int = 2) -> bool:
        if kwargs and not KEPT_FILTERS.issuperset(kwargs):
            return self._logger.log(message, severity, **kwargs)     # rclpy's, keyed by the real call site
        if not self._logger.is_enabled_for(severity):
            return False
        caller = sys._getframe(depth)
        if kwargs and not self._passes(caller, kwargs):
            return False
        rcutils_log(severity, self._logger.name, str(message), caller.f_code.co_name, caller.f_code.co_filename,
                    caller.f_lineno)
        return True

    def _passes(self, caller, kwargs: dict) -> bool:
        """rclpy's filters at the call site of ``caller``, in rclpy's order: the throttle (the
        first call passes; then one per ``throttle_duration_sec``), skip_first (all but the first
        call that got this far), once (the first call only; alone, as rclpy allows it)."""
        once, skip_first = kwargs.get("once", False), kwargs.get("skip_first", False)
        duration = kwargs.get("throttle_duration_sec")
        if once and (skip_first or duration is not None):
            raise TypeError("once cannot be combined with skip_first or throttle_duration_sec (as in rclpy)")
        site = self._sites.setdefault((caller.f_code, caller.f_lasti), {})
        if duration is not None:
            now = now_ns()
            last = site.get("throttled_at")
            if last is not None and now < last + float(duration) * 1e9:
                return False
            site["throttled_at"] = now
        if skip_first and not site.get("skipped"):
            site["skipped"] = True
            return False
        if once:
            if site.get("said"):
                return False
            site["said"] = True
        return True

    def debug(self, message, **kwargs) -> bool:
        return self._say(message, LoggingSeverity.DEBUG, kwargs)

    def info(self, message, **kwargs) -> bool:
        return self._say(message, LoggingSeverity.INFO, kwargs)

    def warning(self, message, **kwargs) -> bool:
        return self._say(message, LoggingSeverity.WARN, kwargs)

    warn = warning

    def error(self, message, **kwargs) -> bool:
        return self._say(message, LoggingSeverity.ERROR, kwargs)

    def fatal(self, message, **kwargs) -> bool:
        return self._say(message, LoggingSeverity.FATAL, kwargs)

    def get_child(self, name: str) -> "QuickLogger":
        return QuickLogger(self._logger.get_child(name))


class QuickLoggingNode(Node):
    """An rclpy Node whose ``get_logger()`` is a :class:`QuickLogger` (the stack's nodes)."""

    def get_logger(self):
        quick = getattr(self, "_quick_logger", None)
        if quick is None:
            quick = self._quick_logger = QuickLogger(self._logger)
        return quick
