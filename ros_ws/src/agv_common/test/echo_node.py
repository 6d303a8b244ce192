"""Echo process for the DDS round-trip test: republishes /rt/in/<i> on /rt/out/<i> unchanged."""

import sys

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

from agv_common import qos
from agv_common.testing import message_class


def main():
    rclpy.init()
    node = rclpy.create_node("agv_echo")
    pubs = []
    for i, type_name in enumerate(sys.argv[1:]):
        cls = message_class(type_name)
        pub = node.create_publisher(cls, f"/rt/out/m{i}", qos.CONTROL)
        node.create_subscription(cls, f"/rt/in/m{i}", pub.publish, qos.CONTROL)
        pubs.append(pub)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    try:
        ex.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
