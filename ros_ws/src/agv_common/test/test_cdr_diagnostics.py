"""The DiagnosticArray bytes written directly (agv_common.cdr_diagnostics) are the standard CDR of
the same message: byte for byte the type store's serializer (rosbags, which writes its padding as
zeros), and rclpy's own serialization but for its padding bytes (Fast CDR leaves them as they
were in memory: not comparable), so rclpy reads them back as the same message. Strings of every
length mod 4 (the padding), empty values, several statuses, non-ASCII text, the stamp's two
fields, an int level."""

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.serialization import deserialize_message, serialize_message

from agv_common import wire
from agv_common.cdr_diagnostics import encode_diagnostic_array


def rclpy_message(stamp_ns, statuses, frame_id=""):
    msg = DiagnosticArray()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    msg.header.frame_id = frame_id
    for level, name, message, hardware_id, values in statuses:
        items = values.items() if hasattr(values, "items") else values
        msg.status.append(DiagnosticStatus(
            level=level if isinstance(level, bytes) else bytes([level]), name=name, message=message,
            hardware_id=hardware_id, values=[KeyValue(key=str(k), value=str(v)) for k, v in items]))
    return msg


def typestore_bytes(msg) -> bytes:
    """The type store's CDR of rclpy message ``msg`` (converted field by field)."""
    store = wire.typestore()
    T = store.types
    out = T["diagnostic_msgs/msg/DiagnosticArray"](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
            sec=msg.header.stamp.sec, nanosec=msg.header.stamp.nanosec), frame_id=msg.header.frame_id),
        status=[T["diagnostic_msgs/msg/DiagnosticStatus"](
            level=s.level[0], name=s.name, message=s.message, hardware_id=s.hardware_id,
            values=[T["diagnostic_msgs/msg/KeyValue"](key=v.key, value=v.value) for v in s.values])
            for s in msg.status])
    return bytes(store.serialize_cdr(out, "diagnostic_msgs/msg/DiagnosticArray"))


def assert_same_message(ours: bytes, msg) -> None:
    assert ours == typestore_bytes(msg)
    theirs = serialize_message(msg)
    assert len(ours) == len(theirs)
    back = deserialize_message(ours, DiagnosticArray)
    assert back == msg


CASES = {
    "the bridge's status": (1_234_567_890_123, [(DiagnosticStatus.OK, "agv_hw_bridge", "running", "ats_agv",
                                                  {"sim_time": 3.0025, "latched": "", "missing": 0,
                                                   "sync_to_command_p50_us": 1603, "progress_age_s": "0.001"})]),
    "no values, empty strings": (0, [(DiagnosticStatus.WARN, "", "", "", {})]),
    "no status": (5, []),
    "every padding": (999_999_999, [(DiagnosticStatus.ERROR, "a" * n, "b" * (n + 1), "c" * (n + 2),
                                     [("k" * m, "v" * (m + 3)) for m in range(5)]) for n in range(4)]),
    "a drive's part, int level": (2_500_000, [(2, "agv_hw_bridge: drive_2R", "QUICK STOP ACTIVE: EMCY 0x8130",
                                               "traction bus, node 4", {"heartbeat_age_s": 0.0125})]),
    "non-ASCII": (7, [(DiagnosticStatus.STALE, "Lenkung 1L", "Überlast: 3 N·m", "ats_agv", {"μ": "0.6"})]),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_bytes_are_the_standard_cdr_of_the_message(case):
    stamp_ns, statuses = CASES[case]
    ours = encode_diagnostic_array(stamp_ns, statuses)
    assert_same_message(ours, rclpy_message(stamp_ns, statuses))
    back = deserialize_message(ours, DiagnosticArray)
    assert (back.header.stamp.sec * 1_000_000_000 + back.header.stamp.nanosec) == stamp_ns
    assert [s.name for s in back.status] == [s[1] for s in statuses]


def test_a_frame_id_is_written_as_rclpy_writes_it():
    statuses = CASES["the bridge's status"][1]
    assert_same_message(encode_diagnostic_array(3, statuses, frame_id="base"),
                        rclpy_message(3, statuses, frame_id="base"))
