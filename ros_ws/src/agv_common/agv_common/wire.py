"""The control loop's wire path: serialized (CDR) messages, encoded and decoded in Python.

Every topic of the 400 Hz loop is published and subscribed *raw* (rclpy hands over / takes the
CDR bytes). The hot path goes through precompiled layouts (``cdr_layout``): publishers encode with
``FieldsEncoder`` / the standard-message encoders here, subscriptions decode with
``LayoutDecoder`` into flat ``Decoded`` messages; any shape a layout does not cover goes through
the code the rosbags type store generates per message type. The bytes on the wire are standard CDR
(any ROS 2 node, ``ros2 topic echo`` and the recorder read them unchanged; tests check both paths
against rclpy's own serializer).

Why not rclpy's typed path: it builds a tree of generated Python message objects per message
inside the executor's take. Measured with ``scripts/agv bench wire`` on this 2-core machine: a
two-process ping-pong of nav_msgs/Odometry costs the pinger 290 us of CPU per delivery plus
publication through typed subscriptions and 133 us raw with the type store's codec (round trip
558 vs 187 us); the layouts cut the codec's part again (decode 3-9 us instead of 9-25 us, encode
2-5 us instead of 15-30 us with message objects), and with about 20 deliveries per control sample
that decides whether the graph keeps up with 400 Hz.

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

from . import hops
from .cdr_layout import Decoded, FixedLayout, LayoutError, flatten_with_shape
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
        """``ros_cls``: the rclpy message class or its type name ('nav_msgs/msg/Odometry')."""
        self.ros_cls = ros_cls
        self.name = ros_cls if isinstance(ros_cls, str) else type_name(ros_cls)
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


class FieldsEncoder:
    """Fast encoder of a flat message type (a header, then numeric fields and arrays: the agv_msgs
    messages) through its precompiled layout: ``encode(stamp_ns, field=value, ...)`` with every
    field but the header given by name; ``strings`` fixes the string fields (e.g. the header's
    frame_id) for this publisher."""

    def __init__(self, ros_cls, strings: dict | None = None):
        self.name = type_name(ros_cls)
        self.layout = FixedLayout(typestore(), self.name, strings)
        self._float_fields, start = [], 0
        for path, count in self.layout.float_paths:
            if "." in path:
                raise LayoutError(f"{self.name}.{path}: FieldsEncoder takes flat messages only")
            self._float_fields.append((path, start, start + count))
            start += count
        self._other_fields = [path for path, _, _ in self.layout.other_paths]
        if any("." in path for path in self._other_fields):
            raise LayoutError(f"{self.name}: FieldsEncoder takes flat messages only")
        self._n_fields = len(self._float_fields) + len(self._other_fields)

    def encode(self, stamp_ns: int, **fields) -> bytes:
        if len(fields) != self._n_fields:
            expected = sorted(p for p, _, _ in self._float_fields) + sorted(self._other_fields)
            raise LayoutError(f"{self.name}: fields {sorted(fields)} given, expected {expected}")
        floats = np.empty(self.layout.n_floats)
        for name, a, b in self._float_fields:
            floats[a:b] = fields[name]
        return self.layout.encode(stamp_ns, floats, [fields[name] for name in self._other_fields])


class LocalLinks:
    """The topics a process carries between its own nodes by a direct call (``link_locally``): the
    composed control chain (agv_bringup.composed) hands the estimate to the DIA and the wheel
    references to the servos this way, instead of a DDS delivery that wakes the process again and
    takes the message a second time.

    A publisher of a linked topic calls the take of each subscription of that topic in the process
    with the same CDR bytes first, then publishes them on DDS for every other process (the recorder,
    ``ros2 topic echo``): so the subscriber sees exactly the bytes a DDS delivery would give it, and
    the chain's command goes out before the recordings of its intermediate results. A subscription
    of a linked topic makes no DDS subscription, so another process's publisher of that topic is
    not heard in this process (the chain's own estimator is its one source of estimates)."""

    def __init__(self):
        self.topics: frozenset = frozenset()
        self.shared: frozenset = frozenset()
        self.takes: dict[str, list] = {}
        self.fan_outs: dict[str, list] = {}

    def link(self, topic_names, shared=()) -> None:
        """Link ``topic_names`` from now on, and take each of ``shared`` (topics published by other
        processes) once for every subscription of it in this process (the takes registered so far
        are forgotten)."""
        self.topics = frozenset(topic_names)
        self.shared = frozenset(shared)
        self.takes = {}
        self.fan_outs = {}

    def takes_of(self, topic: str) -> list | None:
        """The (shared, growing) list of the in-process takes of ``topic``; None when not linked."""
        return self.takes.setdefault(topic, []) if topic in self.topics else None

    def fan_out(self, node, ros_cls, topic: str, take, qos_profile, subscribe) -> object | None:
        """On a shared topic: ``take`` joins the process's one DDS subscription of it (made by the
        first, with ``subscribe(node, ros_cls, topic, callback, qos_profile)``), which hands every
        message to its takes in the order they came (the nodes are made downstream first:
        agv_bringup.composed). None when ``topic`` is not shared."""
        if topic not in self.shared:
            return None
        takes = self.fan_outs.get(topic)
        if takes is None:
            takes = self.fan_outs[topic] = []

            def deliver(data, takes=takes) -> None:
                for each in takes:
                    each(data)
            subscribe(node, ros_cls, topic, deliver, qos_profile)
        takes.append(take)
        return LocalSubscription(topic, take)


LOCAL_LINKS = LocalLinks()


def link_locally(topic_names, shared=()) -> None:
    """Carry ``topic_names`` between the nodes of this process by direct calls, and take each of
    ``shared`` once for all its subscriptions here (:class:`LocalLinks`); call it before the nodes
    are made."""
    LOCAL_LINKS.link(topic_names, shared)


class LocalSubscription:
    """What a subscription of a locally linked topic returns in place of an rclpy Subscription."""

    def __init__(self, topic: str, take):
        self.topic_name = topic
        self.callback = take


class WirePublisher:
    """A publisher of the loop's CDR bytes on ``topic`` (the topic's type is the rclpy class):
    ``send(stamp_ns, **fields)`` encodes a flat message with the publisher's
    :class:`FieldsEncoder`, ``publish_bytes`` takes the bytes of any encoder of this module. On a
    locally linked topic (:class:`LocalLinks`) the bytes reach the process's own subscriptions by a
    direct call first."""

    def __init__(self, node, ros_cls, topic: str, qos_profile):
        # The encoder of a flat type is built now (its layout compiles the type store's code: 5 to
        # 15 ms that made the first sample of a realtime run late); other types publish bytes only.
        try:
            self._encoder, self._no_encoder = FieldsEncoder(ros_cls), None
        except LayoutError as exc:
            self._encoder, self._no_encoder = None, exc
        self._pub = node.create_publisher(ros_cls, topic, qos_profile)
        self._local_takes = LOCAL_LINKS.takes_of(topic)

    def publish_bytes(self, data: bytes) -> None:
        if self._local_takes:
            for take in self._local_takes:
                take(data)
        self._pub.publish(data)

    def send(self, stamp_ns: int, **fields) -> None:
        if self._encoder is None:
            raise self._no_encoder
        self.publish_bytes(self._encoder.encode(stamp_ns, **fields))

    def get_subscription_count(self) -> int:
        """Its matched DDS readers plus the subscriptions of this process it calls directly."""
        return self._pub.get_subscription_count() + len(self._local_takes or ())


class LayoutDecoder:
    """Decoder of a hot subscription into :class:`Decoded`: the first message of each shape (its
    strings and sequence lengths) is decoded by the type store's code and a precompiled layout of
    that shape is made, so the next ones of the shape take the fast path (up to ``max_shapes``
    shapes; a type that cannot be laid out always takes the type store's path). Malformed bytes
    raise :class:`MessageError`."""

    def __init__(self, ros_cls, max_shapes: int = 4):
        self.wire = WireType(ros_cls)
        self.layouts: list[FixedLayout] = []
        self.max_shapes = max_shapes
        self._layoutable = True

    def decode(self, data: bytes) -> Decoded:
        for layout in self.layouts:
            decoded = layout.decode(data)
            if decoded is not None:
                return decoded
        decoded, strings, sequences = flatten_with_shape(typestore(), self.wire.name, self.wire.decode(data))
        if self._layoutable and len(self.layouts) < self.max_shapes:
            try:
                self.layouts.append(FixedLayout(typestore(), self.wire.name, strings, sequences))
            except LayoutError:
                self._layoutable = False
        return decoded


def subscribe_decoded(node, ros_cls, topic: str, callback, qos_profile, on_error):
    """A raw subscription whose messages reach ``callback`` as :class:`Decoded` (the loop's hot
    subscriptions); bytes that do not decode go to ``on_error(MessageError)``."""
    return _raw_subscription(node, ros_cls, topic, LayoutDecoder(ros_cls).decode, callback, qos_profile, on_error)


def subscribe(node, ros_cls, topic: str, callback, qos_profile, on_error):
    """A raw subscription whose messages reach ``callback`` decoded as type-store message objects;
    bytes that do not decode go to ``on_error(MessageError)`` (the node logs and counts them)
    instead of raising."""
    return _raw_subscription(node, ros_cls, topic, WireType(ros_cls).decode, callback, qos_profile, on_error)


def subscribe_raw(node, ros_cls, topic: str, callback, qos_profile):
    """A subscription whose CDR bytes reach ``callback`` undecoded (the recorder's; its DDS hops are
    not metered); on a locally linked topic the process's own publisher calls it directly."""
    return _take_from(node, ros_cls, topic, callback, qos_profile, metered=False)


def _raw_subscription(node, ros_cls, topic, decode, callback, qos_profile, on_error):
    def take(data: bytes) -> None:
        try:
            msg = decode(data)
        except MessageError as exc:
            on_error(exc)
            return
        callback(msg)

    return _take_from(node, ros_cls, topic, take, qos_profile)


def _take_from(node, ros_cls, topic, take, qos_profile, metered: bool = True):
    """Where ``take`` gets the CDR bytes of ``topic`` from (:class:`LocalLinks`): this process's
    own publisher of a linked topic, the one shared subscription of a shared topic, or a DDS
    subscription of its own."""
    local_takes = LOCAL_LINKS.takes_of(topic)
    if local_takes is not None:        # delivered by this process's own publisher
        local_takes.append(take)
        return LocalSubscription(topic, take)
    subscribe = functools.partial(_dds_raw_subscription, metered=metered)
    shared = LOCAL_LINKS.fan_out(node, ros_cls, topic, take, qos_profile, subscribe)
    if shared is not None:
        return shared
    return subscribe(node, ros_cls, topic, take, qos_profile)


def _dds_raw_subscription(node, ros_cls, topic, take, qos_profile, metered: bool = True):
    if metered and hops.enabled():     # the DDS stamps of each message, for the per-hop latency
        meter = hops.meter_of(node)

        def take_with_info(data: bytes, info: dict) -> None:
            meter.add(topic, info["source_timestamp"], info["received_timestamp"])
            take(data)
        return node.create_subscription(ros_cls, topic, take_with_info, qos_profile, raw=True)
    return node.create_subscription(ros_cls, topic, take, qos_profile, raw=True)


# Row-major positions of the (x, y, yaw) rows and columns in a 6x6 ROS covariance, and of the
# diagonal entries of a 3x3 one.
_PLANAR_IN_6X6 = np.array([6 * i + j for i in (0, 1, 5) for j in (0, 1, 5)])
_XX_IN_3X3, _YY_IN_3X3, _ZZ_IN_3X3 = 0, 4, 8


# The hot messages of the standard types, laid out once per publisher (frame ids, joint names):
# the builders below return the same message as a wire object, decoded from these bytes, so the
# field mapping exists once.
class OdometryEncoder:
    """nav_msgs/Odometry of a planar pose [x, y, psi] and body twist [vx, vy, r] with optional 3x3
    covariances of (x, y, psi) / (vx, vy, r) placed in the 6x6 ROS ones."""

    def __init__(self, frame_id: str, child_frame_id: str):
        self.layout = FixedLayout(typestore(), "nav_msgs/msg/Odometry",
                                  {"header.frame_id": frame_id, "child_frame_id": child_frame_id})
        self._floats = np.zeros(self.layout.n_floats)
        at = self.layout.float_index
        self._pose = PoseOffsets.of(self.layout, "pose.")
        self._twist = [at("twist.twist.linear.x"), at("twist.twist.linear.y"), at("twist.twist.angular.z")]
        self._twist_cov = at("twist.covariance")

    def encode(self, ns: int, planar_pose, body_twist, pose_cov=None, twist_cov=None) -> bytes:
        f = self._floats
        self._pose.put(f, planar_pose, pose_cov)
        f[self._twist] = body_twist[:3]
        _put_covariance(f, self._twist_cov, twist_cov)
        return self.layout.encode(ns, f)


class PoseWithCovarianceEncoder:
    """geometry_msgs/PoseWithCovarianceStamped of [x, y, psi] with a 3x3 (x, y, psi) covariance."""

    def __init__(self, frame_id: str):
        self.layout = FixedLayout(typestore(), "geometry_msgs/msg/PoseWithCovarianceStamped",
                                  {"header.frame_id": frame_id})
        self._floats = np.zeros(self.layout.n_floats)
        self._pose = PoseOffsets.of(self.layout, "pose.")

    def encode(self, ns: int, planar_pose, cov) -> bytes:
        self._pose.put(self._floats, planar_pose, cov)
        return self.layout.encode(ns, self._floats)


class JointStateEncoder:
    """sensor_msgs/JointState of the eight joints (``names`` order: four wheels, four steers;
    positions and velocities, no efforts)."""

    def __init__(self, names):
        if len(names) != 8:
            raise LayoutError(f"JointStateEncoder: eight joint names expected, got {len(names)}")
        self.layout = FixedLayout(typestore(), "sensor_msgs/msg/JointState", None,
                                  {"name": list(names), "position": 8, "velocity": 8, "effort": 0})
        self._floats = np.zeros(self.layout.n_floats)
        # position: the four wheel angles then the four steer angles; velocity: the same rates.
        position, velocity = self.layout.float_index("position"), self.layout.float_index("velocity")
        self._slices = (slice(position, position + 4), slice(position + 4, position + 8),
                        slice(velocity, velocity + 4), slice(velocity + 4, velocity + 8))

    def encode(self, ns: int, wheel_angle, omega, delta, delta_rate) -> bytes:
        f = self._floats
        wheel_angles, steer_angles, wheel_rates, steer_rates = self._slices
        f[wheel_angles], f[steer_angles], f[wheel_rates], f[steer_rates] = wheel_angle, delta, omega, delta_rate
        return self.layout.encode(ns, f)


class ImuEncoder:
    """sensor_msgs/Imu with yaw rate and planar accelerations (no orientation: covariance[0] = -1)."""

    def __init__(self, frame_id: str):
        self.layout = FixedLayout(typestore(), "sensor_msgs/msg/Imu", {"header.frame_id": frame_id})
        at = self.layout.float_index
        f = np.zeros(self.layout.n_floats)
        f[at("orientation.w")] = 1.0
        f[at("orientation_covariance")] = -1.0          # no orientation (REP 145)
        self._floats = f
        gyro_cov, accel_cov = at("angular_velocity_covariance"), at("linear_acceleration_covariance")
        self._gyro = [at("angular_velocity.z"), gyro_cov + _ZZ_IN_3X3]
        self._accel = [at("linear_acceleration.x"), at("linear_acceleration.y"), accel_cov + _XX_IN_3X3,
                       accel_cov + _YY_IN_3X3]

    def encode(self, ns: int, gyro_z: float, accel_x: float, accel_y: float, gyro_var: float,
               accel_var: float) -> bytes:
        f = self._floats
        f[self._gyro] = gyro_z, gyro_var
        f[self._accel] = accel_x, accel_y, accel_var, accel_var
        return self.layout.encode(ns, f)


class ClockEncoder:
    def __init__(self):
        self.layout = FixedLayout(typestore(), "rosgraph_msgs/msg/Clock")

    def encode(self, ns: int) -> bytes:
        return self.layout.encode(ns, EMPTY)


class PoseOffsets:
    """Where a geometry_msgs/PoseWithCovariance (under ``prefix``) lands in a layout's floats."""

    def __init__(self, position_x: int, position_y: int, orientation: int, covariance: int):
        self.position = [position_x, position_y]
        self.orientation = slice(orientation, orientation + 4)     # x, y, z, w
        self.covariance = covariance

    @classmethod
    def of(cls, layout: FixedLayout, prefix: str) -> "PoseOffsets":
        at = layout.float_index
        return cls(at(prefix + "pose.position.x"), at(prefix + "pose.position.y"),
                   at(prefix + "pose.orientation.x"), at(prefix + "covariance"))

    def put(self, floats: np.ndarray, planar_pose, cov) -> None:
        """A planar pose [x, y, psi] and its 3x3 covariance (None: zeros)."""
        floats[self.position] = planar_pose[0], planar_pose[1]
        floats[self.orientation] = yaw_to_quaternion(planar_pose[2])
        _put_covariance(floats, self.covariance, cov)


def _put_covariance(floats: np.ndarray, start: int, cov) -> None:
    """The 3x3 (x, y, yaw) block ``cov`` (None: zeros) into the row-major 6x6 ROS covariance at
    ``start`` (its other entries stay zero)."""
    floats[start + _PLANAR_IN_6X6] = 0.0 if cov is None else np.asarray(cov, dtype=float).ravel()
