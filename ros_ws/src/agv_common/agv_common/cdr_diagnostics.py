"""diagnostic_msgs/DiagnosticArray as CDR bytes, written directly (no ROS import).

Every node sends its status at 1 Hz and a heartbeat every 0.25 s (agv_common.node.Diagnostics),
and the bridge one status per drive: in the control chain's process of a realtime bridge run
that is some 20 arrays a second, each built from rclpy message objects (a KeyValue per value)
and serialized by rclpy for the publication: 64 us for a status of 25 values, in the same 2.5 ms
samples as the control chain. The type store's serializer (rosbags, agv_common.wire) takes 55 us
for it, these bytes 24 us (``scripts/agv bench wire``, 2026-12-25). They are the standard CDR
(XCDR1, little endian): a test holds them equal to the type store's, byte for byte, and has rclpy
read them back as the same message (rclpy's own bytes differ only in the padding, which Fast CDR
leaves unwritten)."""

from __future__ import annotations

import struct

ENCAPSULATION = b"\x00\x01\x00\x00"        # CDR, little endian
_UINT32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")              # builtin_interfaces/Time: int32 sec, uint32 nanosec
_PADDING = (b"", b"\x00\x00\x00", b"\x00\x00", b"\x00")


def _align4(buf: bytearray) -> None:
    """Pad to the next multiple of 4 (the encapsulation header is 4 bytes, so the offset from the
    start of the payload and from the start of the buffer align alike)."""
    buf += _PADDING[len(buf) % 4]


def _put_string(buf: bytearray, text: str) -> None:
    data = text.encode("utf-8")
    _align4(buf)
    buf += _UINT32.pack(len(data) + 1)
    buf += data
    buf += b"\x00"


def encode_diagnostic_array(stamp_ns: int, statuses, frame_id: str = "") -> bytes:
    """The CDR bytes of a DiagnosticArray stamped ``stamp_ns`` [ns] (the node clock's time) with
    one DiagnosticStatus per item of ``statuses``: (level, name, message, hardware_id, values),
    level the status's byte (``DiagnosticStatus.OK`` ...: bytes of one, or an int 0-255), values
    a mapping or (key, value) pairs, each turned into text with ``str``."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    buf = bytearray(ENCAPSULATION)
    buf += _STAMP.pack(sec, nanosec)
    _put_string(buf, frame_id)
    _align4(buf)
    buf += _UINT32.pack(len(statuses))
    for level, name, message, hardware_id, values in statuses:
        buf.append(level[0] if isinstance(level, (bytes, bytearray)) else int(level))
        _put_string(buf, name)
        _put_string(buf, message)
        _put_string(buf, hardware_id)
        items = list(values.items() if hasattr(values, "items") else values)
        _align4(buf)
        buf += _UINT32.pack(len(items))
        for key, value in items:
            _put_string(buf, str(key))
            _put_string(buf, str(value))
    return bytes(buf)
