"""The wire codec against rclpy's own serializer: every message type of the loop decodes and
re-encodes to the same fields, the builders produce what the typed messages would hold, and
malformed bytes are refused with a MessageError (no exception escapes into a callback)."""

import math

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from agv_common import testing
from agv_common import wire
from agv_common.conversions import MessageError, odometry_to_arrays, quaternion_to_yaw
from agv_common.testing import fill_random, message_class, message_fields

TYPES = [
    "agv_msgs/msg/ReferenceState", "agv_msgs/msg/WheelReferences", "agv_msgs/msg/DiaStatus",
    "agv_msgs/msg/ActuatorCommand", "agv_msgs/msg/PlantState", "agv_msgs/msg/ServoStatus",
    "agv_msgs/msg/FrictionEstimate", "sensor_msgs/msg/JointState", "sensor_msgs/msg/Imu",
    "nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseWithCovarianceStamped", "rosgraph_msgs/msg/Clock",
]


@pytest.mark.parametrize("type_name", TYPES)
def test_decode_then_encode_keeps_every_field(type_name):
    cls = message_class(type_name)
    rng = np.random.default_rng(7)
    for _ in range(5):
        original = fill_random(cls(), rng)
        codec = wire.WireType(cls)
        assert codec.name == type_name
        decoded = codec.decode(serialize_message(original))
        back = deserialize_message(codec.encode(decoded), cls)
        assert message_fields(back) == message_fields(original)


def test_odometry_builder_matches_the_typed_message():
    pose, twist = np.array([1.5, -2.0, 2.9]), np.array([3.0, -0.4, 0.7])
    pose_cov = np.arange(9.0).reshape(3, 3) + 1.0
    twist_cov = -np.arange(9.0).reshape(3, 3)
    msg = testing.odometry(12_345_678_901, "world", "base_link", pose, twist, pose_cov, twist_cov)
    typed = deserialize_message(wire.WireType(message_class("nav_msgs/msg/Odometry")).encode(msg),
                                message_class("nav_msgs/msg/Odometry"))
    assert (typed.header.stamp.sec, typed.header.stamp.nanosec) == (12, 345_678_901)
    assert typed.header.frame_id == "world" and typed.child_frame_id == "base_link"
    arrays = odometry_to_arrays(wire.LayoutDecoder(message_class("nav_msgs/msg/Odometry")).decode(
        serialize_message(typed)))
    np.testing.assert_allclose(arrays["pose"], pose, atol=1e-12)
    np.testing.assert_allclose(arrays["twist"], twist, atol=1e-12)
    cov = np.asarray(typed.pose.covariance).reshape(6, 6)
    np.testing.assert_array_equal(cov[np.ix_([0, 1, 5], [0, 1, 5])], pose_cov)
    assert np.count_nonzero(cov) == 9           # nothing outside the (x, y, yaw) block
    np.testing.assert_array_equal(np.asarray(typed.twist.covariance).reshape(6, 6)[np.ix_([0, 1, 5], [0, 1, 5])],
                                  twist_cov)


def test_sensor_builders_match_the_typed_messages():
    js_cls, imu_cls = message_class("sensor_msgs/msg/JointState"), message_class("sensor_msgs/msg/Imu")
    names = [f"j{i}" for i in range(8)]
    js = deserialize_message(wire.WireType(js_cls).encode(
        testing.joint_state(5, names, np.arange(4.0), np.arange(4.0) + 10, -np.arange(4.0), np.ones(4))), js_cls)
    assert list(js.name) == names and js.header.stamp.nanosec == 5
    assert list(js.position) == [0, 1, 2, 3, 0, -1, -2, -3]
    assert list(js.velocity) == [10, 11, 12, 13, 1, 1, 1, 1] and len(js.effort) == 0
    imu = deserialize_message(wire.WireType(imu_cls).encode(
        testing.imu(7, "base_link", 0.25, 1.5, -2.5, 1e-4, 4e-3)), imu_cls)
    assert imu.angular_velocity.z == 0.25 and imu.linear_acceleration.x == 1.5
    assert imu.linear_acceleration.y == -2.5 and imu.orientation_covariance[0] == -1.0
    assert imu.angular_velocity_covariance[8] == 1e-4 and imu.linear_acceleration_covariance[4] == 4e-3
    fix_cls = message_class("geometry_msgs/msg/PoseWithCovarianceStamped")
    fix = deserialize_message(wire.WireType(fix_cls).encode(
        testing.pose_with_covariance_stamped(9, "world", [1.0, 2.0, -3.0], np.diag([1.0, 2.0, 3.0]))), fix_cls)
    assert math.isclose(quaternion_to_yaw(fix.pose.pose.orientation), -3.0, abs_tol=1e-12)
    assert [fix.pose.covariance[i] for i in (0, 7, 35)] == [1.0, 2.0, 3.0]


@pytest.mark.parametrize("damage", ["truncated", "empty", "bad_encapsulation", "bad_length"])
def test_malformed_bytes_raise_message_error(damage):
    cls = message_class("sensor_msgs/msg/JointState")
    data = bytearray(serialize_message(fill_random(cls(), np.random.default_rng(1))))
    if damage == "truncated":
        data = data[: len(data) // 2]
    elif damage == "empty":
        data = bytearray()
    elif damage == "bad_encapsulation":
        data[0:2] = b"\x07\x07"
    else:                      # the name sequence claims 2^31 elements
        data[16:20] = (2**31).to_bytes(4, "little")
    with pytest.raises(MessageError, match="sensor_msgs/msg/JointState"):
        wire.WireType(cls).decode(bytes(data))


FLAT_TYPES = ["agv_msgs/msg/ReferenceState", "agv_msgs/msg/WheelReferences", "agv_msgs/msg/DiaStatus",
              "agv_msgs/msg/ActuatorCommand", "agv_msgs/msg/PlantState", "agv_msgs/msg/ServoStatus",
              "agv_msgs/msg/FrictionEstimate"]


@pytest.mark.parametrize("type_name", FLAT_TYPES)
def test_fields_encoder_bytes_deserialize_to_the_same_message(type_name):
    """The precompiled layout of every flat loop type against rclpy's deserializer: random fields
    in, the same fields out (stamp, strings, floats, bools, integers)."""
    cls = message_class(type_name)
    rng = np.random.default_rng(11)
    for _ in range(5):
        original = fill_random(cls(), rng)
        fields = {k: v for k, v in message_fields(original).items() if k != "header"}
        strings = {k: fields.pop(k) for k in [k for k, v in fields.items() if isinstance(v, str)]}
        strings["header.frame_id"] = original.header.frame_id
        encoder = wire.FieldsEncoder(cls, strings)
        ns = original.header.stamp.sec * 1_000_000_000 + original.header.stamp.nanosec
        back = deserialize_message(encoder.encode(ns, **fields), cls)
        assert message_fields(back) == message_fields(original)


def test_layout_refuses_what_it_cannot_lay_out():
    from agv_common.cdr_layout import FixedLayout, LayoutError
    store = wire.typestore()
    with pytest.raises(LayoutError, match="give the sequence"):
        FixedLayout(store, "sensor_msgs/msg/JointState")                 # sequence lengths unknown
    with pytest.raises(LayoutError, match="no string/sequence field"):
        FixedLayout(store, "sensor_msgs/msg/Imu", {"header.frame": "x"})  # a typo in a path
    layout = FixedLayout(store, "agv_msgs/msg/ActuatorCommand")
    with pytest.raises(LayoutError, match="expected 8 floats"):
        layout.encode(0, np.zeros(7), [0])
    with pytest.raises(LayoutError, match="fields"):
        wire.FieldsEncoder(message_class("agv_msgs/msg/ActuatorCommand")).encode(0, drive_torque=np.zeros(4))


def test_stale_covariance_is_not_carried_to_the_next_message():
    """The encoders reuse their float buffer: a message without covariance after one with it has
    zeros there."""
    cls = message_class("nav_msgs/msg/Odometry")
    enc = wire.OdometryEncoder("world", "base_link")
    enc.encode(1, [1.0, 2.0, 0.3], [1.0, 0.0, 0.0], np.eye(3), np.eye(3))
    msg = deserialize_message(enc.encode(2, [1.0, 2.0, 0.3], [1.0, 0.0, 0.0]), cls)
    assert not np.any(msg.pose.covariance) and not np.any(msg.twist.covariance)


@pytest.mark.parametrize("type_name", TYPES)
def test_layout_decoder_gives_every_leaf_of_rclpys_message(type_name):
    """Random messages serialized by rclpy: the first of a shape through the type store's code,
    the next of that shape through the learned layout; both give every leaf as rclpy holds it."""
    cls = message_class(type_name)
    rng = np.random.default_rng(5)
    decoder = wire.LayoutDecoder(cls)
    for _ in range(4):
        original = fill_random(cls(), rng)
        data = serialize_message(original)
        for attempt in range(2):                       # slow path (new shape), then fast path
            decoded = decoder.decode(data)
            fields = message_fields(original)
            stamp = fields.get("header", {}).get("stamp") or fields.get("clock")
            if stamp is not None:
                assert decoded.stamp_ns == stamp["sec"] * 1_000_000_000 + stamp["nanosec"]
            for path in decoded.float_paths():
                value = fields
                for part in path.split("."):
                    value = value[part]
                np.testing.assert_array_equal(decoded[path], value)
        assert decoder.layouts and len(decoder.layouts) <= decoder.max_shapes


def test_layout_decoder_reads_another_joint_order_and_refuses_malformed_bytes():
    cls = message_class("sensor_msgs/msg/JointState")
    decoder = wire.LayoutDecoder(cls)
    names = ["steer_1L", "wheel_1L", "steer_1R", "wheel_1R", "steer_2L", "wheel_2L", "steer_2R", "wheel_2R"]
    msg = cls(name=names, position=[float(i) for i in range(8)], velocity=[10.0 + i for i in range(8)])
    for _ in range(2):
        decoded = decoder.decode(serialize_message(msg))
        assert decoded["name"] == names and list(decoded["velocity"]) == [10.0 + i for i in range(8)]
    from agv_common.conversions import joint_state_to_arrays
    joints = joint_state_to_arrays(decoded)
    np.testing.assert_array_equal(joints["omega"], [11.0, 13.0, 15.0, 17.0])
    np.testing.assert_array_equal(joints["delta"], [0.0, 2.0, 4.0, 6.0])
    data = bytearray(serialize_message(msg))
    with pytest.raises(MessageError, match="JointState"):
        decoder.decode(bytes(data[: len(data) // 2]))          # truncated: not the learned shape either
