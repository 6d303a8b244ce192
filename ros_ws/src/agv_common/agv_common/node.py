"""Node-shell helpers: typed parameter declaration, diagnostics, and the main loop.

Every node declares its parameters from a tuple of :class:`ParamSpec` (type, default, unit,
description, range), so ranges are enforced by rclpy at declaration and the package's
``config/<node>.yaml`` is checked against the same spec by its tests.
"""

from __future__ import annotations

import os
import signal
import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.signals import SignalHandlerOptions

from . import qos, topics


@dataclass(frozen=True)
class ParamSpec:
    """One ROS parameter: name, default (its type is the parameter type), unit and range."""

    name: str
    default: Any
    description: str
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    choices: tuple = ()

    def descriptor(self) -> ParameterDescriptor:
        text = f"{self.description}" + (f" [{self.unit}]" if self.unit else "")
        if self.choices:
            text += f" (one of: {', '.join(map(str, self.choices))})"
        d = ParameterDescriptor(description=text)
        if self.lo is not None and isinstance(self.default, float):
            d.floating_point_range = [FloatingPointRange(from_value=float(self.lo), to_value=float(self.hi),
                                                         step=0.0)]
        elif self.lo is not None and isinstance(self.default, int) and not isinstance(self.default, bool):
            d.integer_range = [IntegerRange(from_value=int(self.lo), to_value=int(self.hi), step=1)]
        return d


class ParameterValueError(ValueError):
    """A declared parameter has a value outside its choices."""


def declare_params(node, specs: Sequence[ParamSpec]) -> dict:
    """Declare ``specs`` on ``node`` and return {name: value}; refuses values outside ``choices``."""
    values = {}
    for spec in specs:
        value = node.declare_parameter(spec.name, spec.default, spec.descriptor()).value
        if spec.choices and value not in spec.choices:
            raise ParameterValueError(f"parameter '{spec.name}' = {value!r} is not one of {spec.choices}")
        values[spec.name] = value
    return values


class Diagnostics:
    """Publishes a DiagnosticArray for one node at most every ``period_s`` (and on demand)."""

    def __init__(self, node, name: str, period_s: float = 1.0):
        self._node = node
        self._name = name
        self._pub = node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, qos.DIAGNOSTICS)
        self._period_ns = int(period_s * 1e9)
        self._last_ns = None
        self.level = DiagnosticStatus.OK
        self.message = "ok"
        self.values: dict = {}

    def set(self, level: int, message: str, **values) -> None:
        self.level, self.message = level, message
        self.values.update(values)

    def ok(self, message: str = "ok", **values) -> None:
        self.set(DiagnosticStatus.OK, message, **values)

    def warn(self, message: str, **values) -> None:
        self.set(DiagnosticStatus.WARN, message, **values)

    def error(self, message: str, **values) -> None:
        self.set(DiagnosticStatus.ERROR, message, **values)

    def due(self) -> bool:
        """True when the next ``publish()`` would send (a node builds its values only then)."""
        return self._last_ns is None or not 0 <= time.monotonic_ns() - self._last_ns < self._period_ns

    def publish(self, force: bool = False) -> None:
        if not force and not self.due():
            return
        self._last_ns = time.monotonic_ns()
        status = DiagnosticStatus(level=self.level, name=self._name, message=self.message,
                                  hardware_id="ats_agv")
        status.values = [KeyValue(key=str(k), value=str(v)) for k, v in self.values.items()]
        msg = DiagnosticArray()
        msg.header.stamp = self._node.get_clock().now().to_msg()
        msg.status = [status]
        self._pub.publish(msg)


def make_executor(context=None):
    """The executor the nodes spin on: rclpy's EventsExecutor (about 3x cheaper in CPU here) unless
    AGV_EXECUTOR=single asks for the SingleThreadedExecutor."""
    if os.environ.get("AGV_EXECUTOR", "events") == "single":
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor(context=context)
    from rclpy.experimental import EventsExecutor
    return EventsExecutor(context=context)


def spin_until_shutdown(executor, context=None, should_stop: Callable[[], bool] | None = None) -> None:
    """Spin in slices of 0.1 s until shutdown or ``should_stop()``: the EventsExecutor dispatches
    nothing from ``spin()`` without a timeout and ignores SIGTERM there (DESIGN.md section 12), so
    each slice is a ``spin_until_future_complete`` on a future that never completes, which keeps
    the dispatching inside the executor instead of returning to Python after every event."""
    from rclpy.task import Future
    never = Future()
    while rclpy.ok(context=context):
        executor.spin_until_future_complete(never, timeout_sec=0.1)
        if should_stop is not None and should_stop():
            break


class StopFlag:
    """SIGINT/SIGTERM set a flag that the spin loop checks: the node leaves its loop between two
    callbacks and shuts down cleanly (no KeyboardInterrupt in the middle of a callback)."""

    def __init__(self):
        self.stop = False
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._set)

    def _set(self, signum, frame):
        self.stop = True

    def __call__(self) -> bool:
        return self.stop


def run_node(node_factory: Callable[[], Any], args=None) -> int:
    """Standard main(): init, build the node, spin until SIGINT/SIGTERM, shut down cleanly; returns
    an exit code (1 when the node failed to start, e.g. a parameter outside its range)."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopFlag()
    node = None
    code = 0
    try:
        node = node_factory()
        executor = make_executor()
        executor.add_node(node)
        spin_until_shutdown(executor, should_stop=stop)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:  # a startup failure: say what and exit non-zero, no traceback spam
        from rclpy.logging import get_logger
        get_logger("agv").fatal(f"{type(exc).__name__}: {exc}")
        code = 1
    finally:
        if node is not None:
            close_node(node)
        rclpy.try_shutdown()
    return code


def close_node(node) -> None:
    """Let a node release what it holds (``close()``, e.g. the recorder's bag), then destroy it."""
    close = getattr(node, "close", None)
    if close is not None:
        close()
    node.destroy_node()
