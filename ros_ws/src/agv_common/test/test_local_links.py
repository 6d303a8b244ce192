"""In-process links of the composed control chain (agv_common.wire.LocalLinks): the subscriber gets
the very bytes DDS would give it, before they go out on DDS, and no DDS subscription is made."""

import numpy as np
import pytest
from agv_msgs.msg import WheelReferences

from agv_common import wire


class FakeNode:
    """What wire needs of an rclpy node: publishers that log what they publish and subscriptions."""

    def __init__(self, log: list):
        self.log = log
        self.subscribed: list = []

    def create_publisher(self, ros_cls, topic, qos_profile):
        log = self.log

        class Pub:
            def publish(self, data):
                log.append(("dds", topic, bytes(data)))

            def get_subscription_count(self):
                return 1
        return Pub()

    def create_subscription(self, ros_cls, topic, callback, qos_profile, raw=False):
        self.subscribed.append(topic)
        return object()


@pytest.fixture
def links():
    wire.link_locally(["/agv/wheel_references"])
    yield wire.LOCAL_LINKS
    wire.link_locally([])             # unlinked again: the other tests' publishers are plain


def references(stamp_ns: int) -> dict:
    fields = {n: np.full(4, 0.1 * i) for i, n in enumerate(("omega", "delta", "kappa", "alpha", "omega_dot",
                                                            "delta_ideal", "fz", "friction_scale"))}
    return dict(stamp_ns=stamp_ns, slip_compensation=True, stop=False, **fields)


def test_a_linked_topic_reaches_the_process_first_then_dds(links):
    log = []
    dia, servos = FakeNode(log), FakeNode(log)
    got = []
    sub = wire.subscribe_decoded(servos, WheelReferences, "/agv/wheel_references",
                                 lambda msg: log.append(("local", msg.stamp_ns, msg["omega"].copy())),
                                 None, got.append)
    pub = wire.WirePublisher(dia, WheelReferences, "/agv/wheel_references", None)
    assert servos.subscribed == [] and sub.topic_name == "/agv/wheel_references"
    assert pub.get_subscription_count() == 2          # one DDS reader (the fake's) and the servos
    fields = references(7_500_000)
    stamp = fields.pop("stamp_ns")
    pub.send(stamp, **fields)
    (where, local_stamp, omega), (dds, topic, data) = log
    assert (where, local_stamp, dds, topic) == ("local", 7_500_000, "dds", "/agv/wheel_references")
    np.testing.assert_array_equal(omega, fields["omega"])
    decoded = wire.LayoutDecoder(WheelReferences).decode(data)     # the DDS bytes say the same
    np.testing.assert_array_equal(decoded["omega"], omega)
    assert got == []


def test_a_malformed_local_message_goes_to_the_error_callback(links):
    errors, taken = [], []
    node = FakeNode([])
    wire.subscribe_decoded(node, WheelReferences, "/agv/wheel_references", taken.append, None, errors.append)
    pub = wire.WirePublisher(node, WheelReferences, "/agv/wheel_references", None)
    pub.publish_bytes(b"\x00\x01\x00\x00\x01")
    assert taken == [] and len(errors) == 1 and "WheelReferences" in str(errors[0])


def test_other_topics_stay_on_dds(links):
    log = []
    node = FakeNode(log)
    wire.subscribe_decoded(node, WheelReferences, "/agv/other_references", lambda msg: None, None, None)
    pub = wire.WirePublisher(node, WheelReferences, "/agv/other_references", None)
    pub.publish_bytes(b"\x00\x01\x00\x00")
    assert node.subscribed == ["/agv/other_references"] and [e[0] for e in log] == ["dds"]
