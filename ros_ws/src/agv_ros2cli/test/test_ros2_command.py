"""The ros2 command against a live node started the ROS way (`ros2 run agv_dia dia_node --ros-args
--params-file ...`), and against a real bag: what each sub-command prints, as ros2cli prints it."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[4]
ROS2 = [sys.executable, "-m", "agv_ros2cli.cli"]


def ros2(*args, timeout=30.0) -> subprocess.CompletedProcess:
    return subprocess.run([*ROS2, *args], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def dia():
    config = ROOT / "ros_ws/src/agv_dia/config/dia_node.yaml"
    proc = subprocess.Popen([*ROS2, "run", "agv_dia", "dia_node", "--ros-args", "--params-file", str(config)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        # Up means its publishers are there too: the node's name shows first, while it still
        # loads and warms its compiled kernels (seconds on a slow machine), and its topics after.
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and "/agv/wheel_references" not in ros2("topic", "list").stdout:
            assert proc.poll() is None, proc.stdout.read()
        yield proc
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_run_starts_the_installed_node_and_the_graph_shows_it(dia):
    assert "/dia_node" in ros2("node", "list").stdout.split()
    topics = ros2("topic", "list", "-t").stdout
    assert "/agv/wheel_references [agv_msgs/msg/WheelReferences]" in topics
    assert "/agv/state_estimate [nav_msgs/msg/Odometry]" in topics
    info = ros2("node", "info", "/dia_node").stdout
    assert "Publishers:" in info and "/agv/wheel_references: agv_msgs/msg/WheelReferences" in info
    assert "/dia_node/set_parameters: rcl_interfaces/srv/SetParameters" in info
    assert "Publisher count: 1" in ros2("topic", "info", "/agv/wheel_references").stdout


def test_param_get_set_refuses_out_of_range_and_applies_a_valid_value(dia):
    assert ros2("param", "get", "/dia_node", "bandwidth_yaw").stdout.strip() == "Double value is: 4.0"
    refused = ros2("param", "set", "/dia_node", "bandwidth_yaw", "1e9")
    assert refused.returncode == 1 and "Setting parameter failed" in refused.stdout and "50.0" in refused.stdout
    assert ros2("param", "set", "/dia_node", "bandwidth_yaw", "2.5").stdout.strip() == "Set parameter successful"
    assert ros2("param", "get", "/dia_node", "bandwidth_yaw").stdout.strip() == "Double value is: 2.5"
    read_only = ros2("param", "set", "/dia_node", "vehicle_params_file", "other.yaml")
    assert read_only.returncode == 1 and "read-only" in read_only.stdout.lower()
    assert "bandwidth_yaw" in ros2("param", "list", "/dia_node").stdout
    assert "Max value: 50.0" in ros2("param", "describe", "/dia_node", "bandwidth_yaw").stdout
    assert "bandwidth_yaw: 2.5" in ros2("param", "dump", "/dia_node").stdout


def test_echo_hz_and_service_call_on_live_topics(dia):
    echo = ros2("topic", "echo", "/diagnostics", "--once", timeout=20)
    assert echo.returncode == 0 and "status:" in echo.stdout and "agv_dia" in echo.stdout and "---" in echo.stdout
    # A field that is no message prints as it is, as ros2cli prints it (here a list of statuses).
    field = ros2("topic", "echo", "/diagnostics", "--once", "--field", "status", timeout=20)
    assert field.returncode == 0 and field.stdout.startswith("[diagnostic_msgs.msg.DiagnosticStatus(level=")
    assert "name='agv_dia'" in field.stdout and field.stdout.endswith("]\n---\n")
    hz = ros2("topic", "hz", "/diagnostics", "--times", "1", "-w", "3.0", timeout=20)
    assert hz.returncode == 0 and "average rate:" in hz.stdout
    call = ros2("service", "call", "/dia_node/get_parameters", "rcl_interfaces/srv/GetParameters",
                "{names: [bandwidth_yaw]}")
    assert call.returncode == 0 and "response:" in call.stdout and "'double_value': 2.5" in call.stdout
    assert "/dia_node/set_parameters" in ros2("service", "list").stdout


def test_pub_reaches_an_echo():
    echo = subprocess.Popen([*ROS2, "topic", "echo", "/agv_cli_test", "std_msgs/msg/String", "--once"],
                            stdout=subprocess.PIPE, text=True)
    pub = None
    try:
        time.sleep(0.5)
        pub = subprocess.Popen([*ROS2, "topic", "pub", "/agv_cli_test", "std_msgs/msg/String", "{data: hello}",
                                "-r", "5", "--times", "30"], stdout=subprocess.DEVNULL)
        out, _ = echo.communicate(timeout=30)
        pub.terminate()
        pub.wait(timeout=5)
        assert "data: hello" in out
    finally:
        for p in (echo, pub):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()


def test_a_verb_stopped_by_sigterm_ends_quietly():
    """`timeout 10 ros2 topic echo ...` on a topic nobody publishes: SIGTERM shuts rclpy's context
    down under the spinning verb, which used to end with a traceback of ExternalShutdownException."""
    echo = subprocess.Popen([*ROS2, "topic", "echo", "/agv_cli_silent", "std_msgs/msg/String"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(3.0)                          # past discovery: spinning on the subscription
        assert echo.poll() is None
        echo.send_signal(signal.SIGTERM)
        out, err = echo.communicate(timeout=15)
        assert echo.returncode == 128 + signal.SIGTERM, (echo.returncode, err)
        assert "Traceback" not in err, err
    finally:
        if echo.poll() is None:
            echo.kill()
            echo.wait()


def test_a_context_shut_down_under_a_wait_counts_as_the_signals_stop():
    """The signal can come while the executor sets up its next wait: rcl then raises RCLError
    ("the given context is not valid") rather than rclpy's ExternalShutdownException. Once the
    context is shut down, that is the signal's stop too; the same error on a live context, or any
    other error, is not."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from std_msgs.msg import String

    from agv_ros2cli.cli import shut_down_by_signal
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("agv_cli_shutdown_probe", context=ctx)
    node.create_subscription(String, "/agv_cli_silent", lambda _: None, 10)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    invalid = None
    try:
        rclpy.shutdown(context=ctx)
        try:
            ex.spin_once(timeout_sec=0.01)
        except Exception as exc:             # rcl's error on a context shut down under the executor
            invalid = exc
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    assert type(invalid).__name__ == "RCLError" and "context is not valid" in str(invalid), repr(invalid)
    assert shut_down_by_signal(invalid, context=ctx)
    assert shut_down_by_signal(ExternalShutdownException())
    live = rclpy.Context()
    rclpy.init(context=live)
    try:
        assert not shut_down_by_signal(invalid, context=live)     # a live context: a real failure
    finally:
        rclpy.try_shutdown(context=live)
    assert not shut_down_by_signal(RuntimeError("context is not valid"), context=ctx)


def test_packages_interfaces_bags_and_unknown_commands(tmp_path):
    assert "agv_dia dia_node" in ros2("pkg", "executables", "agv_dia").stdout
    assert "agv_hw_bridge" in ros2("pkg", "list").stdout.split()
    show = ros2("interface", "show", "agv_msgs/msg/ActuatorCommand").stdout
    assert "float64[4] drive_torque" in show or "drive_torque" in show
    bad = ros2("frobnicate")
    assert bad.returncode == 2 and "supported here: run, pkg, node, topic, service, param, interface, bag" in bad.stderr
    missing = ros2("run", "agv_dia", "no_such_node")
    assert missing.returncode == 1 and "dia_node" in missing.stderr
    # a real bag, written with the recorder's own writer (rosbag2 layout + MCAP): 400 commands over 1 s
    from agv_bringup.bag import BagWriter, make_typestore
    store = make_typestore()
    cmd, hdr, tm = (store.types[t] for t in ("agv_msgs/msg/ActuatorCommand", "std_msgs/msg/Header",
                                              "builtin_interfaces/msg/Time"))
    import numpy as np
    w = BagWriter(tmp_path / "bag")
    w.add_topic("/agv/actuator_command", "agv_msgs/msg/ActuatorCommand")
    for k in range(400):
        msg = cmd(header=hdr(stamp=tm(sec=0, nanosec=k * 2_500_000), frame_id=""), drive_torque=np.zeros(4),
                  steer_torque=np.zeros(4), mode=0)
        w.write("/agv/actuator_command", k * 2_500_000, store.serialize_cdr(msg, "agv_msgs/msg/ActuatorCommand"))
    w.close()
    info = ros2("bag", "info", str(tmp_path / "bag")).stdout
    assert "Messages:          400" in info and "Duration:          0.997500000s" in info
    assert "Topic: /agv/actuator_command | Type: agv_msgs/msg/ActuatorCommand | Count: 400" in info
