"""Node-shell helpers: typed parameter declaration, diagnostics, and the main loop.

Every node declares its parameters from a tuple of :class:`ParamSpec` (type, default, unit,
description, range), so ranges are enforced by rclpy at declaration and the package's
``config/<node>.yaml`` is checked against the same spec by its tests.
"""

from __future__ import annotations

import gc
import os
import sys
import time
import zlib
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.signals import SignalHandlerOptions

from . import hops, qos, topics
from .cdr_diagnostics import encode_diagnostic_array
from .stamps import StampWindow
from .supervision import StopFlag, dump_stacks_on_request, follow_supervisor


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
    live: bool = False          # may change at runtime (ros2 param set); else read-only

    def descriptor(self) -> ParameterDescriptor:
        text = f"{self.description}" + (f" [{self.unit}]" if self.unit else "")
        if self.choices:
            text += f" (one of: {', '.join(map(str, self.choices))})"
        if not self.live:
            text += " (read-only at runtime)"
        d = ParameterDescriptor(description=text, read_only=not self.live)
        if self.lo is not None and isinstance(self.default, float):
            d.floating_point_range = [FloatingPointRange(from_value=float(self.lo), to_value=float(self.hi),
                                                         step=0.0)]
        elif self.lo is not None and isinstance(self.default, int) and not isinstance(self.default, bool):
            d.integer_range = [IntegerRange(from_value=int(self.lo), to_value=int(self.hi), step=1)]
        return d


# The depth of a node's loop subscriptions, in samples (agv_common.qos.for_rate). Every node of the
# control loop declares it; the runner sets it for realtime runs.
READER_DEPTH = ParamSpec(
    "reader_depth", 0, "samples each loop subscription keeps (0: five seconds of samples, what lockstep "
    "needs; realtime runs keep a few: a node that fell behind answers the newest samples and drops the "
    "stale ones instead of working through a backlog)", "", 0, 100000)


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


class LiveParameters:
    """Runtime changes of a node's ``live`` parameters (``ros2 param set``, SetParameters).

    rclpy checks each value against its declared type, range and read-only flag first; then
    ``build(values)`` makes the node's new core objects from the full set of values (derived
    quantities recomputed here, in the parameter service's callback, not in a sample) and raises
    ValueError to refuse the change with its reason: then nothing changes. An accepted change is
    staged; the node calls :meth:`take` at a sample boundary and swaps the objects in whole, so a
    sample never sees half a change. Every change is logged and counted in the diagnostics."""

    def __init__(self, node, specs: Sequence[ParamSpec], values: dict, build, diag):
        self._node = node
        self._specs = {s.name: s for s in specs}
        self.values = values
        self._build = build
        self._diag = diag
        self._pending = None
        self.changes = 0
        node.add_on_set_parameters_callback(self._on_set)

    def _on_set(self, params):
        from rcl_interfaces.msg import SetParametersResult
        new = dict(self.values)
        for param in params:
            spec = self._specs.get(param.name)
            if spec is None or not spec.live:
                return SetParametersResult(successful=False, reason=f"{param.name} cannot change at runtime")
            if spec.choices and param.value not in spec.choices:
                return SetParametersResult(successful=False,
                                           reason=f"{param.name} = {param.value!r} is not one of {spec.choices}")
            new[param.name] = param.value
        try:
            built = self._build(new)
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        changed = {p.name: p.value for p in params}
        self._pending = (new, built, changed)
        return SetParametersResult(successful=True)

    def take(self):
        """The objects built for a staged change (None when there is none); call it between samples."""
        if self._pending is None:
            return None
        new, built, changed = self._pending
        self._pending = None
        self.values.update(new)
        self.changes += 1
        self._node.get_logger().info(f"parameters changed: {changed}")
        self._diag.values["parameter_changes"] = self.changes
        self._diag.values["last_parameter_change"] = ", ".join(f"{k}={v}" for k, v in changed.items())
        return built


class Throttle:
    """Says whether a repeating event is due to be logged: at most once per ``period_s`` per key.
    Cheaper than the logger's own throttling (no caller lookup), so a flood of rejected messages
    costs a dictionary look-up each, not a log call."""

    def __init__(self, period_s: float = 1.0):
        self._period_ns = int(period_s * 1e9)
        self._last: dict = {}

    def due(self, key) -> bool:
        now = time.monotonic_ns()
        last = self._last.get(key)
        if last is not None and 0 <= now - last < self._period_ns:
            return False
        self._last[key] = now
        return True


def diagnostics_phase_s(name: str, period_s: float) -> float:
    """Where in each period of the monotonic clock the node called ``name`` publishes its status:
    a phase of its own, spread by a hash of the name (stable from run to run and host to host).

    Why: every node used to publish one period after its first sample, so all of them built and
    sent their statuses in the same sample of each second, 0.2-0.8 ms of CPU each (measured in a
    realtime bridge run), on the CPUs the next sample needed. The late samples of a realtime run
    then came in a burst at each whole second (8 of 9 episodes in one 100 ms phase window)."""
    return (zlib.crc32(name.encode()) % 1000) / 1000.0 * period_s


LINKS_EVERY_NS = 1_000_000_000       # the heartbeat counts the links at least this often [ns]


class Diagnostics:
    """Publishes a DiagnosticArray for one node once a period ``period_s``, in a phase of the
    monotonic clock's period of its own (``diagnostics_phase_s``; and on demand), and a heartbeat
    every ``heartbeat_s`` from a timer: the graph runner tells a hung or stopped node (no
    heartbeat) from one that is alive but makes no progress (heartbeat, ``progress_s`` behind)."""

    HEARTBEAT_S = 0.25

    def __init__(self, node, name: str, period_s: float = 1.0, heartbeat_s: float | None = HEARTBEAT_S):
        self._node = node
        self._name = name
        self._pub = node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, qos.DIAGNOSTICS)
        self._period_ns = int(period_s * 1e9)
        self._phase_ns = int(round(diagnostics_phase_s(name, period_s) * 1e9)) % self._period_ns
        self._next_ns = None                    # when the next rate-limited status is due (None: at once)
        self._last_any_ns = None
        self._links_at_ns = None                # when the links were last counted (monotonic)
        self.level = DiagnosticStatus.OK
        self.message = "ok"
        self._unsent = False                    # a status was set since the last publication
        self.values: dict = {}
        self._progress_ns: int | None = None    # newest sample stamp the node produced output for
        self._progress_wall_ns = 0              # when it last advanced (monotonic)
        if heartbeat_s:
            self._heartbeat_ns = int(heartbeat_s * 1e9)
            node.create_timer(heartbeat_s, self._beat)

    @property
    def progress_ns(self) -> int | None:
        """The newest sample stamp the node produced output for. Each status also says how long
        ago it last advanced (``progress_age_s``), so the runner dates a lockstep stall from the
        last step itself rather than from the heartbeat that brought the news up to 0.25 s later
        (a stopped DIA was named 1.65-1.95 s after it stopped, against a 1.5 s stall time)."""
        return self._progress_ns

    @progress_ns.setter
    def progress_ns(self, stamp_ns: int | None) -> None:
        if stamp_ns != self._progress_ns:
            self._progress_ns = stamp_ns
            self._progress_wall_ns = time.monotonic_ns()

    def set(self, level: int, message: str, **values) -> None:
        """The node's status from now on. A more severe status that has not been sent yet stays
        until it is (an ERROR of one rejected message is not hidden by the WARN or OK of the next
        sample before the rate-limited publication gets to it); the values always update."""
        if not (self._unsent and self.level > level):
            self.level, self.message = level, message
        self._unsent = True
        self.values.update(values)

    def ok(self, message: str = "ok", **values) -> None:
        self.set(DiagnosticStatus.OK, message, **values)

    def warn(self, message: str, **values) -> None:
        self.set(DiagnosticStatus.WARN, message, **values)

    def error(self, message: str, **values) -> None:
        self.set(DiagnosticStatus.ERROR, message, **values)

    def due(self) -> bool:
        """True when the next ``publish()`` would send (a node builds its values only then)."""
        return self._next_ns is None or time.monotonic_ns() >= self._next_ns

    def next_slot_ns(self, now_ns: int) -> int:
        """The node's first phase after half a period from ``now_ns``: the rate-limited statuses
        come half a period to a period and a half apart (one a period on average), on the phase."""
        earliest = now_ns + self._period_ns // 2
        return earliest + (self._phase_ns - earliest) % self._period_ns

    def _beat(self) -> None:
        """The heartbeat: publish unless something was published within the last period (it does
        not move the node's own 1 Hz schedule, so values built when ``due()`` stay fresh). The
        links (the endpoints' matched counts: 50-90 us of rmw calls in a realtime run's chain
        process) are counted by the heartbeats that send, off the samples' path, and at least once
        a second (a node whose statuses come faster than its heartbeats); every heartbeat used to
        count them."""
        now = time.monotonic_ns()
        sending = self._last_any_ns is None or not 0 <= now - self._last_any_ns < self._heartbeat_ns
        if sending or self._links_at_ns is None or now - self._links_at_ns >= LINKS_EVERY_NS:
            self._links_at_ns = now
            self.values["links"] = self.links()
            meter = getattr(self._node, "_agv_hop_meter", None)       # agv_common.hops, when measured
            if meter is not None:
                self.values["hops"] = meter.summary()
        if sending:
            self._send()

    def links(self) -> str:
        """The matched count of each of the node's /clock and /agv endpoints, as
        'topic>readers' (publishers) and 'topic<writers' (subscriptions): the graph runner starts
        lockstep only once every link the first sample needs is matched."""
        items = []
        for pub in self._node.publishers:
            if pub.topic_name.startswith(("/agv/", "/clock")):
                items.append(f"{pub.topic_name}>{pub.get_subscription_count()}")
        for sub in self._node.subscriptions:
            if sub.topic_name.startswith(("/agv/", "/clock")):
                items.append(f"{sub.topic_name}<{sub.get_publisher_count()}")
        return ",".join(items)

    def publish(self, force: bool = False) -> None:
        if not force and not self.due():
            return
        self._next_ns = self.next_slot_ns(time.monotonic_ns())
        self._send()

    def publish_part(self, level: bytes, name: str, message: str, hardware_id: str, values: dict) -> None:
        """The status of a part of what the node runs (one of the bridge's drives), in an array of
        its own: a node with several sends them one a sample, each a fraction of its own status's
        cost, rather than all in one (measured: 95 us for the bridge's status, 264 us with its eight
        drives'). ROS diagnostics keeps the newest status of each name, whichever array brought it."""
        self._pub.publish(encode_diagnostic_array(self._node.get_clock().now().nanoseconds,
                                                  [(level, name, message, hardware_id, values)]))

    def _send(self) -> None:
        """The node's status as CDR bytes (agv_common.cdr_diagnostics: 24 us against 64 us through
        rclpy's message objects for 25 values, ``scripts/agv bench wire``)."""
        self._last_any_ns = time.monotonic_ns()
        self._unsent = False
        values = dict(self.values)
        if self._progress_ns is not None:
            values["progress_s"] = f"{self._progress_ns * 1e-9:.4f}"
            values["progress_age_s"] = f"{(self._last_any_ns - self._progress_wall_ns) * 1e-9:.3f}"
        self._pub.publish(encode_diagnostic_array(self._node.get_clock().now().nanoseconds,
                                                  [(self.level, self._name, self.message, "ats_agv", values)]))


class InputGuard:
    """A node's checks on what it receives: the stamp window (agv_common.stamps) shared by all of
    its inputs, plausibility rejections, throttled log lines and the counters in its diagnostics.
    A rejection costs a comparison and a counter; the log line comes at most once a second per
    topic and reason, the diagnostic with the node's next (rate-limited) publication."""

    def __init__(self, node, diag: Diagnostics, period_ns: int, behind_samples: int = 40,
                 ahead_samples: int = 8, max_time_rate: float = 20.0):
        self._node = node
        self._diag = diag
        self.window = StampWindow(period_ns, behind_samples, ahead_samples, max_time_rate)
        self.throttle = Throttle(1.0)
        self.implausible = 0

    def admit(self, topic: str, stamp_ns: int) -> bool:
        """True when ``stamp_ns`` of a message on ``topic`` is inside the node's window."""
        reason = self.window.admit(topic, stamp_ns)
        if reason is None:
            return True
        if self.throttle.due((topic, reason)):
            self._node.get_logger().warn(f"{topic}: {self.window.describe(stamp_ns, reason)}: dropped "
                                         f"({self.window.rejected[(topic, reason)]} so far)")
        self._diag.values.update(self.window.counts())
        return False

    def reject(self, topic: str, what: str) -> None:
        """A message on ``topic`` whose values are implausible (``what`` says which)."""
        self.implausible += 1
        if self.throttle.due((topic, "implausible")):
            self._node.get_logger().error(f"{topic}: {what}: rejected ({self.implausible} so far)")
        self._diag.values["implausible"] = self.implausible


STOP_GRACE_EXECUTOR_S = 0.5      # the executor's own shutdown at the end of a node process


def make_executor(context=None):
    """The executor the nodes spin on: rclpy's EventsExecutor (about 3x cheaper in CPU here) unless
    AGV_EXECUTOR=single asks for the SingleThreadedExecutor, or the per-hop latency is measured
    (agv_common.hops: Jazzy's EventsExecutor cannot pass a callback the message info)."""
    if os.environ.get("AGV_EXECUTOR", "events") == "single" or hops.enabled():
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor(context=context)
    from rclpy.experimental import EventsExecutor
    return EventsExecutor(context=context)


def spin_until_shutdown(executor, context=None, should_stop: Callable[[], bool] | None = None) -> None:
    """Spin in slices of 0.1 s until shutdown or ``should_stop()``: the EventsExecutor dispatches
    nothing from ``spin()`` without a timeout and ignores SIGTERM there (rclpy Jazzy, measured), so
    each slice is a ``spin_until_future_complete`` on a future that never completes, which keeps
    the dispatching inside the executor instead of returning to Python after every event."""
    from rclpy.task import Future
    never = Future()
    while rclpy.ok(context=context):
        executor.spin_until_future_complete(never, timeout_sec=0.1)
        if should_stop is not None and should_stop():
            break


def done_exit_code(node) -> int | None:
    """The exit code of a node whose job has ended (its ``done_exit_code``), None for one that works
    on (every node of the loop)."""
    code = getattr(node, "done_exit_code", None)
    return code if isinstance(code, int) and not isinstance(code, bool) else None


def run_node(node_factory: Callable[[], Any], args=None) -> int:
    """Standard main() of one node: :func:`run_nodes` with one factory."""
    return run_nodes([node_factory], args)


def run_nodes(node_factories: Sequence[Callable[[], Any]], args=None) -> int:
    """init, build the nodes, spin them on one executor until SIGINT/SIGTERM, close them in
    reverse order and shut down; returns an exit code (1 when a node failed to start, e.g. a
    parameter outside its range). Started by the graph runner, the process dies with it
    (agv_common.supervision); it leaves within ``supervision.STOP_GRACE_S`` of SIGTERM, cleanly or
    by the watchdog. A node with a job that ends (a tool such as the sign check) sets its
    ``done_exit_code`` (None while it works): the spin then ends, with that exit code."""
    supervisor = follow_supervisor()
    dump_stacks_on_request()
    stop = StopFlag()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    nodes = []
    code = 0
    executor = None
    try:
        for factory in node_factories:
            nodes.append(factory())
        executor = make_executor()
        for node in nodes:
            executor.add_node(node)
        frozen, took = freeze_startup_objects()
        from rclpy.logging import get_logger
        get_logger("agv").debug(f"{frozen} objects of the start-up frozen (the collection took {1e3 * took:.0f} ms)")
        spin_until_shutdown(executor, should_stop=lambda: stop() or any(done_exit_code(n) is not None for n in nodes))
        code = max((done_exit_code(n) for n in nodes if done_exit_code(n) is not None), default=0)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:  # a startup failure: say what and exit non-zero, no traceback spam
        from rclpy.logging import get_logger
        get_logger("agv").fatal(f"{type(exc).__name__}: {exc}")
        code = 1
    finally:
        for node in reversed(nodes):
            close_node(node)
        if executor is not None:
            # Before the process leaves: an EventsExecutor not shut down keeps the DDS participant
            # alive to os._exit below, and Fast DDS then leaves its shared-memory segments in
            # /dev/shm (measured: 3 segments a process, 4 a run, about 400 MB in a day of runs).
            executor.shutdown(timeout_sec=STOP_GRACE_EXECUTOR_S)
        rclpy.try_shutdown()
        if supervisor is not None:
            # Everything the nodes hold is released: leave now. The interpreter's own teardown
            # (module and thread finalisation) took over 1.5 s on a loaded machine, the runner
            # then killed a node that had stopped cleanly (exit -SIGUSR1).
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
        stop.disarm()
    return code


def freeze_startup_objects() -> tuple:
    """Collect once, then put every object alive after start-up out of the cyclic collector's
    reach (``gc.freeze``). Why: a node's process holds some hundred thousand objects of rclpy,
    canopen, cantools, numba and its own, all long-lived, and a full collection walks every one of
    them: gc.callbacks in the vehicle emulator measured full collections of 94-101 ms. Before the
    freeze, 3 of 5 realtime bridge runs latched a lost heartbeat at 1.2-2.3 s (the emulator silent
    for 13 samples); after it, none of 20. Objects made later (the samples' own) are still
    collected; the frozen ones are never garbage in a node's life.
    Returns (objects frozen, the collection's time [s])."""
    t0 = time.perf_counter()
    gc.collect()
    took = time.perf_counter() - t0
    gc.freeze()
    return gc.get_freeze_count(), took


def close_node(node) -> None:
    """Let a node release what it holds (``close()``, e.g. the recorder's bag), then destroy it."""
    close = getattr(node, "close", None)
    if close is not None:
        close()
    node.destroy_node()
