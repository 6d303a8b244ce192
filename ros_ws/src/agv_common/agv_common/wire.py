"""The control loop's wire path: serialized (CDR) messages, encoded and decoded in Python.

Every topic of the 400 Hz loop is published and subscribed *raw* (rclpy hands over / takes the
CDR bytes) and the bytes are converted here by the code that the rosbags type store generates per
message type. Field names are those of the ROS messages, numeric arrays are numpy arrays, the
bytes on the wire are standard CDR (any ROS 2 node, ``ros2 topic echo`` and the recorder read
them unchanged; tests check the round trip against rclpy's own serializer field by field).

Why not rclpy's typed path: it builds a tree of generated Python message objects per message
inside the executor's take. Measured with ``scripts/agv bench wire`` on this 2-core machine: a
two-process ping-pong of nav_msgs/Odometry costs the pinger 290 us of CPU per delivery plus
publication through typed subscriptions and 133 us raw with this codec (round trip 558 vs 187 us);
with about 20 deliveries per control sample that decides whether the graph keeps up with 400 Hz.

The same type store (ROS 2 Jazzy definitions + agv_msgs registered from their installed ``.msg``
files) gives the recorder its schemas, so there is one description of every message.
"""

from __future__ import annotations

import functools
import struct
from pathlib import Path

import numpy as np
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from .conversions import MessageError, yaw_to_quaternion
from .paths import find_installed

AGV_MSG_PACKAGE = "agv_msgs"
EMPTY = np.zeros(0)


def find_msg_dir(package: str = AGV_MSG_PACKAGE) -> Path | None:
    """share/<package>/msg of the installed interface package (through AMENT_PREFIX_PATH)."""
    return find_installed(f"share/{package}/msg")


@functools.cache
def typestore():
    """The ROS 2 Jazzy type store with the agv_msgs messages registered (built once per process)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    msg_dir = find_msg_dir()
    if msg_dir is None:
        raise FileNotFoundError("agv_msgs is not installed (no share/agv_msgs/msg on AMENT_PREFIX_PATH)")
    types = {}
    for f in sorted(msg_dir.glob("*.msg")):
        types.update(get_types_from_msg(f.read_text(), f"{AGV_MSG_PACKAGE}/msg/{f.stem}"))
    store.register(types)
    return store


def type_name(ros_cls) -> str:
    """'nav_msgs/msg/Odometry' for the rclpy class nav_msgs.msg.Odometry."""
    package = ros_cls.__module__.split(".")[0]
    return f"{package}/msg/{ros_cls.__name__}"


def message_type(name: str):
    """The wire (rosbags) class of a message type name, e.g. ``message_type('std_msgs/msg/Header')``."""
    return typestore().types[name]


class WireType:
    """Encoder/decoder of one message type; ``make(**fields)`` builds a message to encode."""

    def __init__(self, ros_cls):
        self.ros_cls = ros_cls
        self.name = type_name(ros_cls)
        store = typestore()
        self.make = store.types[self.name]
        self._store = store
        msgdef = store.get_msgdef(self.name)
        self._decoders = (msgdef.deserialize_cdr_be, msgdef.deserialize_cdr_le)
        self._cls = msgdef.cls

    def decode(self, data: bytes):
        """The message in ``data``; malformed bytes raise :class:`MessageError` naming the type.

        Trailing bytes after the message are allowed: rmw_fastrtps sizes its buffer for the
        alignment of empty sequences and publishes those padding bytes (rosbags' own
        ``deserialize_cdr`` refuses them, so the generated decoder is called directly)."""
        if len(data) < 4 or data[0] != 0 or data[1] > 1:
            raise MessageError(f"malformed {self.name} ({len(data)} bytes): not a CDR encapsulation")
        try:
            msg, _ = self._decoders[data[1]](memoryview(data)[4:], 0, self._cls, self._store)
        except (SerdeError, struct.error, UnicodeDecodeError, ValueError, IndexError, TypeError) as exc:
            raise MessageError(f"malformed {self.name} ({len(data)} bytes): {exc}") from None
        return msg

    def encode(self, msg) -> bytes:
        return bytes(self._store.serialize_cdr(msg, self.name))


class WirePublisher:
    """A publisher of wire messages on ``topic`` (the topic's type is the rclpy class)."""

    def __init__(self, node, ros_cls, topic: str, qos_profile):
        self.type = WireType(ros_cls)
        self.make = self.type.make
        self._pub = node.create_publisher(ros_cls, topic, qos_profile)

    def publish(self, msg) -> None:
        self._pub.publish(self.type.encode(msg))

    def get_subscription_count(self) -> int:
        return self._pub.get_subscription_count()


def subscribe(node, ros_cls, topic: str, callback, qos_profile, on_error):
    """A raw subscription whose messages reach ``callback`` decoded; bytes that do not decode go
    to ``on_error(MessageError)`` (the node logs and counts them) instead of raising."""
    wire = WireType(ros_cls)

    def take(data: bytes) -> None:
        try:
            msg = wire.decode(data)
        except MessageError as exc:
            on_error(exc)
            return
        callback(msg)

    return node.create_subscription(ros_cls, topic, take, qos_profile, raw=True)


# --- builders of the messages the nodes publish ------------------------------------------------
def stamp(ns: int):
    """A wire builtin_interfaces/Time of ``ns`` nanoseconds."""
    return message_type("builtin_interfaces/msg/Time")(sec=int(ns // 1_000_000_000),
                                                       nanosec=int(ns % 1_000_000_000))


def header(ns: int, frame_id: str = ""):
    return message_type("std_msgs/msg/Header")(stamp=stamp(ns), frame_id=frame_id)


# Row-major positions of the (x, y, yaw) rows and columns in a 6x6 ROS covariance.
_PLANAR_IN_6X6 = np.array([6 * i + j for i in (0, 1, 5) for j in (0, 1, 5)])


def _covariance(cov) -> np.ndarray:
    """The 6x6 ROS covariance (row-major, 36) with the 3x3 (x, y, yaw) block ``cov``."""
    full = np.zeros(36)
    if cov is not None:
        full[_PLANAR_IN_6X6] = np.asarray(cov, dtype=float).ravel()
    return full


def pose(x: float, y: float, psi: float):
    point = message_type("geometry_msgs/msg/Point")(x=float(x), y=float(y), z=0.0)
    qx, qy, qz, qw = yaw_to_quaternion(psi)
    quat = message_type("geometry_msgs/msg/Quaternion")(x=qx, y=qy, z=qz, w=qw)
    return message_type("geometry_msgs/msg/Pose")(position=point, orientation=quat)


def vector3(x: float = 0.0, y: float = 0.0, z: float = 0.0):
    return message_type("geometry_msgs/msg/Vector3")(x=float(x), y=float(y), z=float(z))


def odometry(ns: int, frame_id: str, child_frame_id: str, planar_pose, body_twist,
             pose_cov=None, twist_cov=None):
    """nav_msgs/Odometry of a planar pose [x, y, psi] and body twist [vx, vy, r]; ``pose_cov`` /
    ``twist_cov`` are 3x3 covariances of (x, y, psi) / (vx, vy, r) placed in the 6x6 ROS ones."""
    twist = message_type("geometry_msgs/msg/Twist")(linear=vector3(body_twist[0], body_twist[1]),
                                                    angular=vector3(0.0, 0.0, body_twist[2]))
    return message_type("nav_msgs/msg/Odometry")(
        header=header(ns, frame_id), child_frame_id=child_frame_id,
        pose=message_type("geometry_msgs/msg/PoseWithCovariance")(
            pose=pose(*planar_pose[:3]), covariance=_covariance(pose_cov)),
        twist=message_type("geometry_msgs/msg/TwistWithCovariance")(
            twist=twist, covariance=_covariance(twist_cov)))


def pose_with_covariance_stamped(ns: int, frame_id: str, planar_pose, cov):
    """geometry_msgs/PoseWithCovarianceStamped of [x, y, psi] with a 3x3 (x, y, psi) covariance."""
    return message_type("geometry_msgs/msg/PoseWithCovarianceStamped")(
        header=header(ns, frame_id),
        pose=message_type("geometry_msgs/msg/PoseWithCovariance")(pose=pose(*planar_pose[:3]),
                                                                  covariance=_covariance(cov)))


def joint_state(ns: int, names, wheel_angle, omega, delta, delta_rate):
    """sensor_msgs/JointState of the eight joints (``names`` order: four wheels, four steers)."""
    return message_type("sensor_msgs/msg/JointState")(
        header=header(ns), name=list(names),
        position=np.concatenate([wheel_angle, delta]).astype(float),
        velocity=np.concatenate([omega, delta_rate]).astype(float), effort=EMPTY)


def clock(ns: int):
    return message_type("rosgraph_msgs/msg/Clock")(clock=stamp(ns))


def imu(ns: int, frame_id: str, gyro_z: float, accel_x: float, accel_y: float,
        gyro_var: float, accel_var: float):
    """sensor_msgs/Imu with yaw rate and planar accelerations (no orientation: covariance[0] = -1)."""
    orientation_cov = np.zeros(9)
    orientation_cov[0] = -1.0
    gyro_cov = np.zeros(9)
    gyro_cov[8] = gyro_var
    accel_cov = np.zeros(9)
    accel_cov[0] = accel_cov[4] = accel_var
    quat = message_type("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=0.0, w=1.0)
    return message_type("sensor_msgs/msg/Imu")(
        header=header(ns, frame_id), orientation=quat, orientation_covariance=orientation_cov,
        angular_velocity=vector3(0.0, 0.0, gyro_z), angular_velocity_covariance=gyro_cov,
        linear_acceleration=vector3(accel_x, accel_y, 0.0), linear_acceleration_covariance=accel_cov)
