"""The CAN libraries' Python logging in the node's ROS logger: a library's repeats are held back
for the period and counted in the next line let through; the bridge's own lines never are."""

import logging
import time

from agv_hw_bridge.can_peer import current_peer, talking_to
from agv_hw_bridge.ros_logging import RosLogHandler, route_to_ros, unroute


class FakeRosLogger:
    def __init__(self):
        self.lines = []

    def debug(self, text):
        self.lines.append(("debug", text))

    def info(self, text):
        self.lines.append(("info", text))

    def warning(self, text):
        self.lines.append(("warning", text))

    def error(self, text):
        self.lines.append(("error", text))


def test_a_library_repeat_is_held_back_and_counted():
    ros = FakeRosLogger()
    pairs = route_to_ros(ros, library_period_s=0.2)
    try:
        sdo = logging.getLogger("canopen.sdo.client")
        for _ in range(10):
            sdo.error("Transfer aborted by client with code 0x%08X", 0x05040000)
        logging.getLogger("can.interfaces.udp_multicast").warning("a different message")
        assert ros.lines == [("error", "canopen.sdo.client: Transfer aborted by client with code 0x05040000"),
                             ("warning", "can.interfaces.udp_multicast: a different message")]
        time.sleep(0.25)
        sdo.error("Transfer aborted by client with code 0x%08X", 0x05040000)
        assert ros.lines[-1] == ("error", "canopen.sdo.client: Transfer aborted by client with code 0x05040000 "
                                          "(9 more like it held back since the last)")
        sdo.info("below the WARNING threshold of the root logger")
        assert len(ros.lines) == 3
    finally:
        unroute(pairs)
    assert logging.getLogger("canopen").propagate and not logging.getLogger("canopen").handlers


def test_the_bridges_own_lines_are_never_held_back():
    ros = FakeRosLogger()
    pairs = route_to_ros(ros, library_period_s=10.0)
    try:
        core = logging.getLogger("agv_hw_bridge")
        for k in range(3):
            core.error("latched stop at t = %.4f s: %s", 1.0 + k, "drive_2R in FAULT")
        assert [text for _, text in ros.lines] == [f"agv_hw_bridge: latched stop at t = {1.0 + k:.4f} s: drive_2R in FAULT"
                                                   for k in range(3)]
        again = route_to_ros(ros, library_period_s=10.0)     # a second node in the process replaces the first
        assert sum(isinstance(h, RosLogHandler) for h in logging.getLogger("agv_hw_bridge").handlers) == 1
        unroute(again)
    finally:
        unroute(pairs)


def test_a_bad_format_from_a_library_is_said_not_raised():
    ros = FakeRosLogger()
    handler = RosLogHandler(ros)
    record = logging.LogRecord("can", logging.WARNING, __file__, 1, "bus %s %d", ("x",), None)
    handler.emit(record)
    assert ros.lines and ros.lines[0][1].startswith("can: bus %s %d")


def test_a_library_line_names_the_node_it_was_about_and_each_node_is_throttled_apart():
    ros = FakeRosLogger()
    pairs = route_to_ros(ros, library_period_s=10.0)
    sdo, core = logging.getLogger("canopen.sdo.client"), logging.getLogger("agv_hw_bridge")
    try:
        with talking_to("drive_2R (node 4 on bus traction)"):
            sdo.error("Transfer aborted by client with code 0x%08X", 0x05040000)
            sdo.error("Transfer aborted by client with code 0x%08X", 0x05040000)     # held back
            with talking_to("steer_1L (node 5 on bus steer)"):
                assert current_peer() == "steer_1L (node 5 on bus steer)"
                sdo.error("Transfer aborted by client with code 0x%08X", 0x05040000)  # another drive: said
            core.error("latched stop: %s", "drive_2R in FAULT")      # the bridge's own lines name it themselves
        sdo.error("Transfer aborted by client with code 0x%08X", 0x05040000)          # about no node: said
        assert current_peer() is None
    finally:
        unroute(pairs)
    assert [text for _, text in ros.lines] == [
        "canopen.sdo.client: Transfer aborted by client with code 0x05040000 "
        "(talking to drive_2R (node 4 on bus traction))",
        "canopen.sdo.client: Transfer aborted by client with code 0x05040000 (talking to steer_1L (node 5 on bus steer))",
        "agv_hw_bridge: latched stop: drive_2R in FAULT",
        "canopen.sdo.client: Transfer aborted by client with code 0x05040000"]


def test_library_lines_unthrottled_keep_the_librarys_own_level():
    """route_to_ros with the libraries' throttle off (0 s) used to lower canopen's and python-can's
    level to INFO as it does the bridge's own (and unroute left it there): every SDO transfer's INFO
    line reached the node's log, and the next test's process saw them too."""
    before = {name: logging.getLogger(name).level for name in ("canopen", "can")}
    ros = FakeRosLogger()
    pairs = route_to_ros(ros, library_period_s=0.0)
    try:
        logging.getLogger("canopen.sdo.server").info("Expedited upload for 0x%04X:%02X", 0x1000, 0)
        logging.getLogger("canopen.sdo.client").error("Transfer aborted by client with code 0x%08X", 0x05040000)
        assert [level for level, _ in ros.lines] == ["error"]
    finally:
        unroute(pairs)
    assert {name: logging.getLogger(name).level for name in ("canopen", "can")} == before
