"""Helpers for tests over real DDS: random message filling, field-by-field comparison, the wire
messages the nodes publish built from their encoders (to feed a node in a test), and the node
processes a runner supervises."""

from __future__ import annotations

import functools
import importlib
import os

import numpy as np

from . import wire

_SCALARS = {
    "double": lambda r: float(r.normal() * 100.0),
    "float": lambda r: float(np.float32(r.normal() * 10.0)),
    "boolean": lambda r: bool(r.integers(0, 2)),
    "uint8": lambda r: int(r.integers(0, 256)),
    "uint16": lambda r: int(r.integers(0, 65536)),
    "uint32": lambda r: int(r.integers(0, 2**32)),
    "int32": lambda r: int(r.integers(-2**31, 2**31)),
    "int64": lambda r: int(r.integers(-2**62, 2**62)),
    "string": lambda r: "agv_" + "".join(r.choice(list("abcxyz_01"), 6)),
}


def message_class(type_name: str):
    """'agv_msgs/msg/DiaStatus' or 'std_msgs/Header' -> the Python class."""
    parts = type_name.split("/")
    pkg, name = parts[0], parts[-1]
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def fill_random(msg, rng: np.random.Generator):
    """Fill every field of ``msg`` (recursively) with random values; returns msg."""
    for field, ftype in msg.get_fields_and_field_types().items():
        base, count = ftype, None
        if base.endswith("]"):
            base, _, rest = base.partition("[")
            count = int(rest[:-1]) if rest[:-1] else int(rng.integers(0, 5))
        elif base.startswith("sequence<"):
            base, count = base[len("sequence<"):-1], int(rng.integers(0, 5))
        if base in _SCALARS:
            value = [_SCALARS[base](rng) for _ in range(count)] if count is not None else _SCALARS[base](rng)
            setattr(msg, field, value)
        elif base == "builtin_interfaces/Time":
            getattr(msg, field).sec = int(rng.integers(0, 2**31))
            getattr(msg, field).nanosec = int(rng.integers(0, 10**9))
        else:
            cls = message_class(base)
            if count is None:
                fill_random(getattr(msg, field), rng)
            else:
                setattr(msg, field, [fill_random(cls(), rng) for _ in range(count)])
    return msg


def message_fields(msg) -> dict:
    """Nested plain-Python view of a message, for equality checks."""
    out = {}
    for field in msg.get_fields_and_field_types():
        value = getattr(msg, field)
        if hasattr(value, "get_fields_and_field_types"):
            out[field] = message_fields(value)
        elif isinstance(value, (list, tuple)) and value and hasattr(value[0], "get_fields_and_field_types"):
            out[field] = [message_fields(v) for v in value]
        elif isinstance(value, np.ndarray):
            out[field] = value.tolist()
        else:
            out[field] = list(value) if isinstance(value, (list, tuple)) else value
    return out



def typed(wire_msg, ros_cls):
    """The rclpy message of a wire (agv_common.wire) message: tests publish typed messages into the
    nodes, as any other ROS 2 node would."""
    from rclpy.serialization import deserialize_message

    from .wire import WireType
    return deserialize_message(WireType(ros_cls).encode(wire_msg), ros_cls)


def spin_until(executor, condition, timeout: float = 10.0) -> bool:
    """Spin ``executor`` until ``condition()`` holds or ``timeout`` [s] passes; returns condition()."""
    import time
    end = time.monotonic() + timeout
    while time.monotonic() < end and not condition():
        executor.spin_once(timeout_sec=0.005)
    return condition()


class NodeHarness:
    """The fixture of a node test over real DDS: the node under test (``make_node(context)``) on a
    context of its own, a probe node publishing its ``inputs`` and recording its ``outputs``
    ({key: (message class, topic, QoS)}; received messages in ``got[key]``), one executor spinning
    both, and a wait until every link is matched (a message sent before would be lost).
    :meth:`close` destroys both nodes and shuts the context down."""

    def __init__(self, make_node, outputs: dict, inputs: dict, match_timeout: float = 10.0):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.node = make_node(self.ctx)
        self.probe = rclpy.create_node("probe", context=self.ctx)
        self.got = {key: [] for key in outputs}
        subs = [self.probe.create_subscription(cls, topic, self.got[key].append, qos)
                for key, (cls, topic, qos) in outputs.items()]
        self.pubs = {key: self.probe.create_publisher(cls, topic, qos) for key, (cls, topic, qos) in inputs.items()}
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.ex.add_node(self.probe)
        spin_until(self.ex, lambda: all(p.get_subscription_count() for p in self.pubs.values())
                   and all(s.get_publisher_count() for s in subs), match_timeout)

    def close(self) -> None:
        import rclpy
        self.node.destroy_node()
        self.probe.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def supervised_by(pid: int) -> list:
    """The live processes (zombies left out) whose environment names ``pid`` as their supervisor:
    the node processes a runner started (agv_common.supervision)."""
    from .supervision import SUPERVISOR_ENV
    mark = f"{SUPERVISOR_ENV}={pid}".encode()
    out = []
    for entry in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{entry}/environ", "rb") as fh:
                env = fh.read().split(b"\0")
            with open(f"/proc/{entry}/stat") as fh:
                state = fh.read().split(") ")[1].split()[0]
        except (OSError, IndexError):
            continue
        if mark in env and state != "Z":
            out.append(int(entry))
    return out


def check_config(config_path, specs) -> None:
    """Assert that a node's config YAML sets exactly the declared parameters, with their types."""
    from pathlib import Path

    import yaml
    data = yaml.safe_load(Path(config_path).read_text())["/**"]["ros__parameters"]
    declared = {s.name for s in specs}
    assert set(data) == declared, (f"{config_path}: extra {sorted(set(data) - declared)}, "
                                   f"missing {sorted(declared - set(data))}")
    for spec in specs:
        assert type(data[spec.name]) is type(spec.default), f"{config_path}: {spec.name} has the wrong type"


# --- the nodes' wire messages, built from their encoders ------------------------------------
@functools.lru_cache(maxsize=32)
def _encoder(cls, *args):
    return cls(*args)


def _decoded(type_name_: str, data: bytes):
    return _wire_type(type_name_).decode(data)


@functools.lru_cache(maxsize=32)
def _wire_type(type_name_: str):
    return wire.WireType(type_name_)


def odometry(ns: int, frame_id: str, child_frame_id: str, planar_pose, body_twist,
             pose_cov=None, twist_cov=None):
    """The wire message of :class:`OdometryEncoder`."""
    return _decoded("nav_msgs/msg/Odometry", _encoder(wire.OdometryEncoder, frame_id, child_frame_id).encode(
        ns, planar_pose, body_twist, pose_cov, twist_cov))


def pose_with_covariance_stamped(ns: int, frame_id: str, planar_pose, cov):
    """The wire message of :class:`PoseWithCovarianceEncoder`."""
    return _decoded("geometry_msgs/msg/PoseWithCovarianceStamped",
                    _encoder(wire.PoseWithCovarianceEncoder, frame_id).encode(ns, planar_pose, cov))


def joint_state(ns: int, names, wheel_angle, omega, delta, delta_rate):
    """The wire message of :class:`JointStateEncoder`."""
    return _decoded("sensor_msgs/msg/JointState", _encoder(wire.JointStateEncoder, tuple(names)).encode(
        ns, wheel_angle, omega, delta, delta_rate))


def clock(ns: int):
    return _decoded("rosgraph_msgs/msg/Clock", _encoder(wire.ClockEncoder).encode(ns))


def imu(ns: int, frame_id: str, gyro_z: float, accel_x: float, accel_y: float,
        gyro_var: float, accel_var: float):
    """The wire message of :class:`ImuEncoder`."""
    return _decoded("sensor_msgs/msg/Imu", _encoder(wire.ImuEncoder, frame_id).encode(
        ns, gyro_z, accel_x, accel_y, gyro_var, accel_var))


def set_parameter(ex, node, name, value):
    """``ros2 param set``, the ROS way: the node's SetParameters service called from the executor's
    other node (the probe); returns the SetParametersResult."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    probe = ex.get_nodes()[1]
    client = probe.create_client(SetParameters, f"/{node.get_name()}/set_parameters")
    assert spin_until(ex, client.service_is_ready, 5.0)
    request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
    future = client.call_async(request)
    assert spin_until(ex, future.done, 5.0)
    probe.destroy_client(client)
    return future.result().results[0]
