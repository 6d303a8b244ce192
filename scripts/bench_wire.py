#!/usr/bin/env python3
"""Benchmark: the cost of a message on the loop, rclpy's typed path against agv_common.wire.

1. In one process, per message type of the loop: rclpy serialize / deserialize (C conversion into
   the generated Python classes) against the wire encode / decode (rosbags' generated CDR code).
2. Two processes, real DDS: a ping-pong of nav_msgs/Odometry (the state estimate) through typed
   and raw subscriptions; round-trip time and the pinger's CPU per round trip (one delivery and
   one publication).
3. A log line of a node: rclpy's logger against agv_common.quick_log (the console output goes to
   /dev/null meanwhile; /rosout is published in both), and a throttled one that the throttle
   drops (rclpy's filter against QuickLogger's own).
4. A node's status (a DiagnosticArray of 25 values): rclpy's message objects and their
   serialization, the type store's dataclasses and serializer, and agv_common.cdr_diagnostics.
Run: scripts/agv bench wire
"""

import subprocess
import sys
import time
import timeit

import numpy as np

from agv_common import testing
from agv_common import wire
from agv_common.testing import fill_random, message_class

TYPES = ("sensor_msgs/msg/Imu", "sensor_msgs/msg/JointState", "nav_msgs/msg/Odometry",
         "agv_msgs/msg/ReferenceState", "agv_msgs/msg/WheelReferences", "agv_msgs/msg/ActuatorCommand",
         "agv_msgs/msg/DiaStatus", "agv_msgs/msg/PlantState")
ROUND_TRIPS = 3000


def per_call_us(fn, n=3000) -> float:
    return min(timeit.repeat(fn, number=n, repeat=3)) / n * 1e6


def codecs() -> None:
    from rclpy.serialization import deserialize_message, serialize_message
    rng = np.random.default_rng(3)
    print(f"{'type':32s} {'rclpy ser':>10s} {'rclpy de':>9s} {'wire enc':>9s} {'wire dec':>9s}  [us per message]")
    for name in TYPES:
        cls = message_class(name)
        msg = fill_random(cls(), rng)
        if name.endswith("JointState"):
            msg.name, msg.position, msg.velocity, msg.effort = [f"j{i}" for i in range(8)], [0.1] * 8, [1.0] * 8, []
        data = serialize_message(msg)
        codec = wire.WireType(cls)
        decoded = codec.decode(data)
        print(f"{name:32s} {per_call_us(lambda: serialize_message(msg)):10.1f} "
              f"{per_call_us(lambda: deserialize_message(data, cls)):9.1f} "
              f"{per_call_us(lambda: codec.encode(decoded)):9.1f} {per_call_us(lambda: codec.decode(data)):9.1f}")


PEER = r"""
import sys, rclpy
from rclpy.task import Future
from rclpy.experimental import EventsExecutor
from nav_msgs.msg import Odometry
from agv_common import qos
raw = sys.argv[1] == "raw"
rclpy.init()
node = rclpy.create_node("bench_wire_echo")
pub = node.create_publisher(Odometry, "/bench_wire/out", qos.CONTROL)
node.create_subscription(Odometry, "/bench_wire/in", pub.publish, qos.CONTROL, raw=raw)
ex = EventsExecutor()
ex.add_node(node)
never = Future()
try:
    while rclpy.ok():
        ex.spin_until_future_complete(never, timeout_sec=0.1)
except BaseException:
    pass
"""


def ping_pong(mode: str) -> None:
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.experimental import EventsExecutor
    from rclpy.task import Future

    from agv_common import qos
    raw = mode == "raw"
    peer = subprocess.Popen([sys.executable, "-c", PEER, mode], stderr=subprocess.DEVNULL)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = rclpy.create_node("bench_wire_ping", context=ctx)
        pub = node.create_publisher(Odometry, "/bench_wire/in", qos.CONTROL)
        codec = wire.WireType(Odometry)
        est = testing.odometry(0, "world", "base_link", [1.0, 2.0, 0.3], [4.0, 0.1, 0.2], np.eye(3), np.eye(3))
        done, count = Future(), [0]

        def on_message(msg):
            count[0] += 1
            if count[0] == ROUND_TRIPS:
                done.set_result(True)
            elif raw:      # what a node does: decode what came, encode what goes
                codec.decode(msg)
                pub.publish(codec.encode(est))
            else:
                pub.publish(msg)

        node.create_subscription(Odometry, "/bench_wire/out", on_message, qos.CONTROL, raw=raw)
        ex = EventsExecutor(context=ctx)
        ex.add_node(node)
        end = time.monotonic() + 20
        while (pub.get_subscription_count() < 1 or node.count_publishers("/bench_wire/out") < 1) \
                and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        time.sleep(0.5)
        t0, c0 = time.perf_counter(), time.process_time()
        pub.publish(codec.encode(est) if raw else wire_to_typed(codec, est))
        ex.spin_until_future_complete(done, timeout_sec=60)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        print(f"ping-pong, {mode:5s}: round trip {wall / ROUND_TRIPS * 1e6:6.0f} us, pinger CPU "
              f"{cpu / ROUND_TRIPS * 1e6:5.0f} us per round trip (one delivery + one publication)")
    finally:
        rclpy.try_shutdown(context=ctx)
        peer.terminate()
        peer.wait(timeout=10)


def log_lines(n: int = 2000) -> None:
    import os

    import rclpy

    from agv_common.quick_log import QuickLoggingNode
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = QuickLoggingNode("bench_log_line", context=ctx)
    quick, plain = node.get_logger(), node._logger
    text = "no answer from drive_1L, drive_1R at t = 7.0150 s: previous value (1022 missing so far)"
    saved = os.dup(2)
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 2)
        try:
            rclpy_us = per_call_us(lambda: plain.warn(text), n)
            quick_us = per_call_us(lambda: quick.warn(text), n)
            plain.warn(text, throttle_duration_sec=3600.0)          # the first one of each is said
            quick.warn(text, throttle_duration_sec=3600.0)
            rclpy_dropped_us = per_call_us(lambda: plain.warn(text, throttle_duration_sec=3600.0), n)
            quick_dropped_us = per_call_us(lambda: quick.warn(text, throttle_duration_sec=3600.0), n)
        finally:
            os.dup2(saved, 2)
            os.close(saved)
    node.destroy_node()
    rclpy.try_shutdown(context=ctx)
    print(f"a log line (WARN): rclpy's logger {rclpy_us:.0f} us, agv_common.quick_log {quick_us:.1f} us")
    print(f"a throttled log line the throttle drops: rclpy's logger {rclpy_dropped_us:.0f} us, "
          f"agv_common.quick_log {quick_dropped_us:.1f} us")


def diagnostics(values: int = 25) -> None:
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rclpy.serialization import serialize_message

    from agv_common.cdr_diagnostics import encode_diagnostic_array
    status = {f"value_{i}": f"{1.2345 * i:.4f}" for i in range(values)}

    def typed():
        s = DiagnosticStatus(level=DiagnosticStatus.OK, name="agv_dia", message="tracking", hardware_id="ats_agv")
        s.values = [KeyValue(key=str(k), value=str(v)) for k, v in status.items()]
        msg = DiagnosticArray()
        msg.status = [s]
        return serialize_message(msg)
    store = wire.typestore()
    T = store.types

    def type_store():
        msg = T["diagnostic_msgs/msg/DiagnosticArray"](
            header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=""),
            status=[T["diagnostic_msgs/msg/DiagnosticStatus"](
                level=0, name="agv_dia", message="tracking", hardware_id="ats_agv",
                values=[T["diagnostic_msgs/msg/KeyValue"](key=str(k), value=str(v)) for k, v in status.items()])])
        return store.serialize_cdr(msg, "diagnostic_msgs/msg/DiagnosticArray")
    statuses = [(DiagnosticStatus.OK, "agv_dia", "tracking", "ats_agv", status)]
    typed_us, store_us = per_call_us(typed), per_call_us(type_store)
    direct_us = per_call_us(lambda: encode_diagnostic_array(0, statuses))
    print(f"a node's status ({values} values): rclpy's message objects serialized {typed_us:.1f} us, "
          f"the type store's {store_us:.1f} us, agv_common.cdr_diagnostics {direct_us:.1f} us")


def wire_to_typed(codec, msg):
    from rclpy.serialization import deserialize_message
    return deserialize_message(codec.encode(msg), codec.ros_cls)


if __name__ == "__main__":
    codecs()
    ping_pong("typed")
    ping_pong("raw")
    log_lines()
    diagnostics()
