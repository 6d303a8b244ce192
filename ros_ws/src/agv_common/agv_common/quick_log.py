"""A node's log lines at a fraction of rclpy's cost, said exactly as rclpy says them.

rclpy's logger finds its caller by reading each frame's source file and resolving its path
(``inspect.getframeinfo``, ``os.path.realpath``: 38 ``lstat`` calls a line). Measured here, one
``get_logger().warn(...)`` took 330-440 us, 13-17 % of a 2.5 ms sample. In a realtime run the
bridge's throttled "no answer from ..." warning came once a second, and each time it started a
late episode of its own (5 episodes of 13 in one run, at 1.01 s intervals).

:class:`QuickLogger` takes the caller from the calling frame as it is (function, file, line) and
hands the line to rcutils, as rclpy's logger does at its end: the console line, /rosout and the
log file are the same. Calls with rclpy's filters (``throttle_duration_sec``, ``once``,
``skip_first``) go to rclpy's logger, which this module's file is registered with as internal, so
that rclpy keys a filter by the real call site, not by this module's line."""

from __future__ import annotations

import os
import sys

from rclpy.impl import rcutils_logger
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.logging import LoggingSeverity
from rclpy.node import Node

rcutils_log = _rclpy.rclpy_logging_rcutils_log       # (severity, name, message, function, file, line)
rcutils_logger._internal_callers.append(os.path.realpath(__file__))


class QuickLogger:
    """rclpy's ``RcutilsLogger`` interface (``debug`` ... ``fatal``; anything else is the wrapped
    logger's own) with the caller taken from the calling frame."""

    def __init__(self, logger):
        self._logger = logger

    def __getattr__(self, name):
        return getattr(self._logger, name)

    def log(self, message, severity, **kwargs) -> bool:
        return self._say(message, LoggingSeverity(severity), kwargs)

    def _say(self, message, severity: LoggingSeverity, kwargs: dict, depth: int = 2) -> bool:
        if kwargs:                                   # rclpy's filters, keyed by the real call site
            return self._logger.log(message, severity, **kwargs)
        if not self._logger.is_enabled_for(severity):
            return False
        caller = sys._getframe(depth)
        rcutils_log(severity, self._logger.name, str(message), caller.f_code.co_name, caller.f_code.co_filename,
                    caller.f_lineno)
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
