"""Python logging of the CAN libraries (canopen, python-can) and of the bridge's own cores, into a
node's ROS logger (so it reaches /rosout and the node's log with the node's name and time), with
the libraries' repeats throttled (no ROS).

canopen logs every SDO it gives up on at ERROR ("Transfer aborted by client with code 0x05040000"):
a bridge that waits for a vehicle still booting asks twice a second, and its log was 60 such lines
in 30 s around its own 6 throttled "waiting for the vehicle" lines. A library's message comes at
most once per ``period_s`` per message template, and the next one that is let through says how
many were held back. The bridge's cores log only what they throttle themselves, once per event (a
latched stop, its release), and none of it is held back. A library line logged while a core talks
to a named node (agv_hw_bridge.can_peer.talking_to) names that node, and each node's lines are
throttled apart: one silent drive does not hide another."""

from __future__ import annotations

import logging

from agv_common.node import Throttle

from .can_peer import current_peer

LIBRARIES = ("canopen", "can")      # loggers of the field's CAN libraries
OWN = ("agv_hw_bridge",)            # the bridge's and the emulator's cores


class RosLogHandler(logging.Handler):
    """Hands each record to ``ros_logger`` (rclpy's RcutilsLogger, or anything with debug, info,
    warning and error methods), at most once per ``period_s`` per (logger, template) when
    ``period_s`` > 0."""

    def __init__(self, ros_logger, period_s: float = 0.0):
        super().__init__(level=logging.NOTSET)
        self.ros_logger = ros_logger
        self.throttle = Throttle(period_s) if period_s > 0 else None
        self.held_back: dict = {}

    def emit(self, record: logging.LogRecord) -> None:
        peer = current_peer()
        key = (record.name, str(record.msg), peer)
        if self.throttle is not None and not self.throttle.due(key):
            self.held_back[key] = self.held_back.get(key, 0) + 1
            return
        try:
            text = f"{record.name}: {record.getMessage()}"
        except Exception:                       # a library's bad format arguments: say it as it is
            text = f"{record.name}: {record.msg} {record.args}"
        if peer is not None and not record.name.startswith(OWN):
            text += f" (talking to {peer})"
        held = self.held_back.pop(key, 0)
        if held:
            text += f" ({held} more like it held back since the last)"
        if record.levelno >= logging.ERROR:
            self.ros_logger.error(text)
        elif record.levelno >= logging.WARNING:
            self.ros_logger.warning(text)
        elif record.levelno >= logging.INFO:
            self.ros_logger.info(text)
        else:
            self.ros_logger.debug(text)


def route_to_ros(ros_logger, library_period_s: float = 5.0) -> list:
    """Route the CAN libraries' logging (throttled) and the bridge cores' logging (not, from INFO
    up) to ``ros_logger``, in place of Python's last-resort print to stderr; a handler this function
    installed before on the same logger is replaced. Returns the (logger, handler) pairs."""
    pairs = []
    for names, period in ((LIBRARIES, library_period_s), (OWN, 0.0)):
        for name in names:
            logger = logging.getLogger(name)
            for old in [h for h in logger.handlers if isinstance(h, RosLogHandler)]:
                logger.removeHandler(old)
            handler = RosLogHandler(ros_logger, period)
            logger.addHandler(handler)
            logger.propagate = False
            if names is OWN and logger.level == logging.NOTSET:
                logger.setLevel(logging.INFO)       # the cores' information reaches the node's log too
            pairs.append((logger, handler))
    return pairs


def unroute(pairs: list) -> None:
    """Undo ``route_to_ros`` (a node that is destroyed: its process may go on, as a test's does)."""
    for logger, handler in pairs:
        logger.removeHandler(handler)
        if not any(isinstance(h, RosLogHandler) for h in logger.handlers):
            logger.propagate = True
            if logger.name in OWN and logger.level == logging.INFO:
                logger.setLevel(logging.NOTSET)
