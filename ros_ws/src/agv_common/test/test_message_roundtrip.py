"""Every agv_msgs message (and the standard ones the stack uses) round-trips through real DDS between
two processes with every field intact."""

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor

from agv_common import qos
from agv_common.testing import fill_random, message_class, message_fields

TYPES = [
    "agv_msgs/msg/ReferenceState", "agv_msgs/msg/WheelReferences", "agv_msgs/msg/DiaStatus",
    "agv_msgs/msg/ActuatorCommand", "agv_msgs/msg/PlantState", "agv_msgs/msg/ServoStatus",
    "agv_msgs/msg/FrictionEstimate", "sensor_msgs/msg/JointState", "sensor_msgs/msg/Imu",
    "nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseWithCovarianceStamped",
]


@pytest.fixture
def echo_process():
    proc = subprocess.Popen([sys.executable, str(Path(__file__).with_name("echo_node.py")), *TYPES])
    yield proc
    proc.terminate()
    proc.wait(timeout=10)


def test_messages_round_trip_between_processes(echo_process):
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = None
    try:
        node = rclpy.create_node("agv_roundtrip_test", context=ctx)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        received = {}
        pubs = []
        for i, type_name in enumerate(TYPES):
            cls = message_class(type_name)
            pubs.append(node.create_publisher(cls, f"/rt/in/m{i}", qos.CONTROL))
            node.create_subscription(cls, f"/rt/out/m{i}",
                                     lambda msg, i=i: received.setdefault(i, msg), qos.CONTROL)
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and not all(
                p.get_subscription_count() > 0 for p in pubs):
            ex.spin_once(timeout_sec=0.05)
        assert all(p.get_subscription_count() > 0 for p in pubs), "echo process never matched"
        rng = np.random.default_rng(7)
        sent = [fill_random(message_class(t)(), rng) for t in TYPES]
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and len(received) < len(TYPES):
            for i, msg in enumerate(sent):
                if i not in received:
                    pubs[i].publish(msg)
            ex.spin_once(timeout_sec=0.1)
        assert sorted(received) == list(range(len(TYPES))), f"missing: {set(range(len(TYPES))) - set(received)}"
        for i, type_name in enumerate(TYPES):
            assert message_fields(received[i]) == message_fields(sent[i]), type_name
    finally:
        # the node first: a context shut down with its node alive keeps the DDS participant to the
        # process's end, and the suite's sweep (conftest) then cannot remove its port files
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)
