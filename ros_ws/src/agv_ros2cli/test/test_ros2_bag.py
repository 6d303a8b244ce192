"""`ros2 bag play|record` and `ros2 param load` against a real bag of the node graph and live nodes:
the estimator-tuning workflow (a recorded run's sensor topics played into a fresh estimator give
its recorded estimates back), the playback window and clock, and what bad requests get."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from agv_bringup.bag import read_bag
from agv_bringup.graph import GraphRun, RunOptions
from agv_ros2cli.bag import BagCommandError, PlaybackClock, PlayOptions, select

ROOT = Path(__file__).resolve().parents[4]
ROS2 = [sys.executable, "-m", "agv_ros2cli.cli"]
SENSORS = ("/agv/joint_states", "/agv/imu", "/agv/magnet_grid")


def ros2(*args, timeout=60.0) -> subprocess.CompletedProcess:
    return subprocess.run([*ROS2, *args], capture_output=True, text=True, timeout=timeout)


def start(*args) -> subprocess.Popen:
    return subprocess.Popen([*ROS2, *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)


def stop(proc: subprocess.Popen, timeout: float = 10.0) -> str:
    """SIGINT (as Ctrl-C), then kill if it does not leave; its output."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.stdout.read()


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("played")
    opts = RunOptions(manoeuvre="lane_change", duration=2.0, bag=str(tmp / "run_bag"), run_dir=str(tmp / "run"),
                      quiet=True)
    GraphRun(opts, ROOT).run()
    return tmp


def estimates(bag) -> dict:
    out = {}
    for _, _, _, m in read_bag(bag, topics={"/agv/state_estimate"}):
        p, q, v = m.pose.pose.position, m.pose.pose.orientation, m.twist.twist
        out[m.header.stamp.sec * 10**9 + m.header.stamp.nanosec] = np.array(
            [p.x, p.y, q.z, q.w, v.linear.x, v.linear.y, v.angular.z, *m.pose.covariance])
    return out


def wait_for_recorder(stamp_ns: int, timeout: float = 30.0) -> bool:
    """Until the recorder's diagnostics say it has recorded up to ``stamp_ns``."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("bag_test_watch", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    seen = {"progress": -1.0}

    def on_diag(msg):
        for st in msg.status:
            values = {kv.key: kv.value for kv in st.values}
            if st.name == "agv_recorder" and "progress_s" in values:
                seen["progress"] = float(values["progress_s"])

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)
    try:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and seen["progress"] < stamp_ns * 1e-9 - 1e-6:
            ex.spin_once(timeout_sec=0.1)
        return seen["progress"] >= stamp_ns * 1e-9 - 1e-6
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def test_sensor_topics_played_into_a_fresh_estimator_give_its_recorded_estimates(recorded):
    bag, params = recorded / "run_bag", recorded / "run" / "params" / "estimator_node.yaml"
    recorded_estimates = estimates(bag)
    estimator = start("run", "agv_estimation", "estimator_node", "--ros-args", "--params-file", str(params))
    recorder = start("bag", "record", "-o", str(recorded / "replayed"), "/agv/state_estimate")
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and "Subscription count: 1" not in \
                ros2("topic", "info", "/agv/state_estimate").stdout:
            assert estimator.poll() is None and recorder.poll() is None
        play = ros2("bag", "play", str(bag), "--topics", *SENSORS, "--clock", "--wait-for-subscribers", "30")
        assert play.returncode == 0, play.stderr
        assert "played" in play.stdout
        assert wait_for_recorder(max(recorded_estimates))
    finally:
        stop(estimator)
        out = stop(recorder)
    assert recorder.returncode == 0, out
    replayed = estimates(recorded / "replayed")
    assert sorted(replayed) == sorted(recorded_estimates), (len(replayed), len(recorded_estimates),
                                                            sorted(set(replayed) ^ set(recorded_estimates))[:10])
    assert len(replayed) == 800                         # 2 s at 400 Hz
    worst = max(float(np.max(np.abs(replayed[t] - recorded_estimates[t]))) for t in replayed)
    assert worst <= 1e-9, worst


def test_the_playback_window_clock_and_bad_requests(recorded):
    from rosbags.rosbag2 import Reader
    with Reader(recorded / "run_bag") as reader:
        everything = select(reader, PlayOptions())
        assert "/clock" in everything.topics and everything.end_ns is None
        clocked = select(reader, PlayOptions(clock_hz=40.0, start_offset_s=0.5, duration_s=1.0))
        assert "/clock" not in clocked.topics                  # the player's clock replaces the bag's
        assert clocked.start_ns == reader.start_time + 500_000_000 and clocked.end_ns == clocked.start_ns + 10**9
        with pytest.raises(BagCommandError, match="not in the bag: /agv/nothing"):
            select(reader, PlayOptions(topics=("/agv/imu", "/agv/nothing")))
        with pytest.raises(BagCommandError, match="nothing to play"):
            select(reader, PlayOptions(exclude="."))
    with pytest.raises(BagCommandError, match="rate"):
        PlayOptions(rate=0.0)
    clock = PlaybackClock(start_ns=2_000_000_000, rate=2.0, wall0=100.0)
    assert clock.due(3_000_000_000) == pytest.approx(100.5)   # 1 s of bag at twice the speed
    assert clock.now_ns(100.5) == 3_000_000_000
    # Half a second of the bag from its 1.5 s mark: that many samples of each 400 Hz topic, and no more.
    played = ros2("bag", "play", str(recorded / "run_bag"), "--topics", "/agv/imu", "--start-offset", "1.5",
                  "--playback-duration", "0.4975", "-r", "4")
    assert played.returncode == 0 and "played 200 messages on 1 topics" in played.stdout, played.stdout + played.stderr
    missing = ros2("bag", "play", str(recorded / "no_such_bag"))
    assert missing.returncode == 1 and "cannot read bag" in missing.stderr
    exists = ros2("bag", "record", "-o", str(recorded / "run_bag"), "-a")
    assert exists.returncode == 1 and "exists already" in exists.stderr
    unknown = ros2("bag", "convert", "x")
    assert unknown.returncode == 2 and "info" in unknown.stderr and "play" in unknown.stderr


def test_param_load_applies_a_file_and_refuses_its_bad_values(tmp_path):
    config = ROOT / "ros_ws/src/agv_dia/config/dia_node.yaml"
    dia = start("run", "agv_dia", "dia_node", "--ros-args", "--params-file", str(config))
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and "/dia_node" not in ros2("node", "list").stdout:
            assert dia.poll() is None
        good = tmp_path / "good.yaml"
        good.write_text("dia_node:\n  ros__parameters:\n    bandwidth_yaw: 3.0\n")
        loaded = ros2("param", "load", "/dia_node", str(good))
        assert loaded.returncode == 0 and "Set parameter bandwidth_yaw successful" in loaded.stdout, loaded.stdout
        assert ros2("param", "get", "/dia_node", "bandwidth_yaw").stdout.strip() == "Double value is: 3.0"
        bad = tmp_path / "bad.yaml"
        bad.write_text("/**:\n  ros__parameters:\n    bandwidth_yaw: 1.0e9\n")
        refused = ros2("param", "load", "/dia_node", str(bad))
        assert refused.returncode == 1 and "Set parameter bandwidth_yaw failed" in refused.stdout, refused.stdout
        assert ros2("param", "get", "/dia_node", "bandwidth_yaw").stdout.strip() == "Double value is: 3.0"
        empty = tmp_path / "other.yaml"
        empty.write_text("servo_node:\n  ros__parameters:\n    bandwidth_drive: 3.0\n")
        none = ros2("param", "load", "/dia_node", str(empty))
        assert none.returncode == 1 and "no parameters for /dia_node" in none.stderr, none.stderr
    finally:
        stop(dia)
