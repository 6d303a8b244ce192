"""rosbag2-layout MCAP bags (no ROS): writing serialized CDR messages and reading them back.

Writer: the official ``mcap`` writer with zstd-compressed chunks and CRCs (chunk and summary CRCs,
so a bit flip or a truncation is detected), ros2msg schemas with their full dependency text and
RIHS01 type hashes from the rosbags type store (custom agv_msgs registered from their .msg files),
and a rosbag2 v9 ``metadata.yaml`` beside the .mcap, rewritten periodically while recording.

Surviving a crash: messages pass a reordering window (``reorder_ns`` of log time) and leave it in
log-time order, so the file is in strict log-time order; the recorder flushes a chunk at least once
a second (:meth:`BagWriter.flush`), so a killed recorder loses at most that much. Such a file has
no summary and no footer: :func:`recover` reads its complete chunks and writes a valid bag in its
place (the damaged file is kept beside it), and :func:`open_bag` does that on its own when a bag
does not open. Reader: rosbags (the independent implementation); :func:`decode` also takes what
rclpy pads (trailing bytes) and :func:`read_bag` skips and counts what does not decode.
"""

from __future__ import annotations

import heapq
import os
import struct
from pathlib import Path

from mcap.writer import CompressionType, Writer as McapWriter

from agv_common.wire import typestore


class BagError(RuntimeError):
    """A bag cannot be written or read (existing directory, unknown type, corrupt file)."""


def make_typestore():
    """The ROS 2 Jazzy type store with the agv_msgs messages registered (agv_common.wire's, the
    one the nodes encode and decode with)."""
    try:
        return typestore()
    except FileNotFoundError as exc:
        raise BagError(str(exc)) from None


def header_stamp_ns(data: bytes) -> int | None:
    """The stamp of a CDR message whose first field is a builtin_interfaces/Time (every header
    message and rosgraph_msgs/Clock); None when the bytes are too short."""
    if len(data) < 12:
        return None
    fmt = "<iI" if data[1] == 1 else ">iI"      # encapsulation: 0x0001 little endian CDR
    sec, nsec = struct.unpack_from(fmt, data, 4)
    return sec * 1_000_000_000 + nsec


QOS_RELIABLE = ("- history: 1\n  depth: 20\n  reliability: 1\n  durability: 2\n"
                "  deadline:\n    sec: 9223372036\n    nsec: 854775807\n"
                "  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n"
                "  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n"
                "  avoid_ros_namespace_conventions: false")


class BagWriter:
    """Writes a rosbag2 v9 directory ``path`` (``<name>.mcap`` + ``metadata.yaml``)."""

    def __init__(self, path: str | Path, force: bool = False, chunk_size: int = 512 * 1024,
                 reorder_ns: int = 250_000_000, _keep: bool = False, _mcap_name: str = ""):
        path = Path(path)
        if path.exists() and not _keep:
            if not force:
                raise BagError(f"bag directory {path} exists already (use --force to overwrite)")
            for f in path.iterdir():
                f.unlink()
        path.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.mcap_path = path / (_mcap_name or f"{path.name}.mcap")
        self.store = make_typestore()
        self._file = open(self.mcap_path, "wb")
        self.writer = McapWriter(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD,
                                 enable_crcs=True)
        self.writer.start(profile="ros2", library="agv_bringup")
        self.channels: dict[str, dict] = {}
        self.schemas: dict[str, int] = {}
        self.start_ns: int | None = None
        self.end_ns = 0
        self.closed = False
        self.reorder_ns = reorder_ns
        self._pending: list = []            # heap of (log time, arrival, topic, data)
        self._arrivals = 0
        self.newest_ns = 0                  # the newest log time queued
        self.written_ns = 0                 # the log time of the last message written
        self.late = 0                       # messages older than the window (written at written_ns)

    def add_topic(self, topic: str, msgtype: str) -> None:
        """Register ``topic`` of ROS type ``msgtype`` ('pkg/msg/Name')."""
        if topic in self.channels:
            return
        if msgtype not in self.schemas:
            try:
                text, _ = self.store.generate_msgdef(msgtype, ros_version=2)
            except KeyError:
                raise BagError(f"unknown message type {msgtype} for {topic}") from None
            self.schemas[msgtype] = self.writer.register_schema(name=msgtype, encoding="ros2msg",
                                                                data=text.encode())
        cid = self.writer.register_channel(topic=topic, message_encoding="cdr",
                                           schema_id=self.schemas[msgtype],
                                           metadata={"offered_qos_profiles": QOS_RELIABLE})
        self.channels[topic] = {"id": cid, "type": msgtype, "count": 0,
                                "hash": self.store.hash_rihs01(msgtype)}

    def write(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """Queue a message; it is written once the reordering window has passed its log time. A
        message older than what was already written is written at that time (counted as late)."""
        if log_time_ns < self.written_ns:
            self.late += 1
            log_time_ns = self.written_ns
        heapq.heappush(self._pending, (log_time_ns, self._arrivals, topic, bytes(data)))
        self._arrivals += 1
        if log_time_ns > self.newest_ns:
            self.newest_ns = log_time_ns
            self._drain(self.newest_ns - self.reorder_ns)

    def _drain(self, up_to_ns: int | None) -> None:
        pending = self._pending
        while pending and (up_to_ns is None or pending[0][0] <= up_to_ns):
            log_time_ns, _, topic, data = heapq.heappop(pending)
            ch = self.channels[topic]
            self.writer.add_message(channel_id=ch["id"], log_time=log_time_ns, data=data,
                                    publish_time=log_time_ns, sequence=ch["count"])
            ch["count"] += 1
            if self.start_ns is None:
                self.start_ns = log_time_ns
            self.written_ns = self.end_ns = log_time_ns

    def flush(self) -> None:
        """Finish the chunk in progress and hand it to the file (what a crash after this keeps)."""
        self.writer.flush()
        self._file.flush()

    def write_metadata(self) -> None:
        """(Re)write metadata.yaml with the counts so far (atomic replace)."""
        start = self.start_ns or 0
        duration = max(0, self.end_ns - start)
        count = sum(c["count"] for c in self.channels.values())
        lines = ["rosbag2_bagfile_information:", "  version: 9", "  storage_identifier: mcap",
                 f"  relative_file_paths:\n  - {self.mcap_path.name}",
                 f"  duration:\n    nanoseconds: {duration}",
                 f"  starting_time:\n    nanoseconds_since_epoch: {start}",
                 f"  message_count: {count}", "  topics_with_message_count:"]
        for topic, c in self.channels.items():
            qos = "\n".join("        " + ln for ln in QOS_RELIABLE.splitlines())
            lines += ["  - topic_metadata:", f"      name: {topic}", f"      type: {c['type']}",
                      "      serialization_format: cdr", "      offered_qos_profiles:", qos,
                      f"      type_description_hash: {c['hash']}", f"    message_count: {c['count']}"]
        lines += ["  compression_format: ''", "  compression_mode: ''", "  files:",
                  f"  - path: {self.mcap_path.name}", f"    starting_time:\n      nanoseconds_since_epoch: {start}",
                  f"    duration:\n      nanoseconds: {duration}", f"    message_count: {count}",
                  "  custom_data: null", "  ros_distro: jazzy"]
        tmp = self.path / "metadata.yaml.tmp"
        tmp.write_text("\n".join(lines) + "\n")
        tmp.replace(self.path / "metadata.yaml")

    def close(self) -> None:
        if self.closed:
            return
        self._drain(None)
        self.writer.finish()
        self._file.close()
        self.write_metadata()
        self.closed = True


_DECODERS: dict = {}


def decode(raw: bytes, msgtype: str):
    """Deserialise CDR ``raw`` of ``msgtype`` (agv_common.wire: trailing bytes, which rmw pads
    after an empty sequence at the end of a message, are accepted as every DDS reader accepts
    them); raises agv_common.wire.MessageError on bytes that do not decode."""
    from agv_common.wire import WireType
    wire_type = _DECODERS.get(msgtype)
    if wire_type is None:
        wire_type = _DECODERS[msgtype] = WireType(msgtype)
    return wire_type.decode(raw)


class ReadCounts:
    """What :func:`read_bag` read and what it had to skip (undecodable messages)."""

    def __init__(self):
        self.read = 0
        self.skipped: dict[str, int] = {}
        self.first_error = ""


def read_bag(path: str | Path, topics=None, counts: ReadCounts | None = None):
    """Yield (topic, msgtype, log_time_ns, message) from a bag, deserialised by rosbags; a message
    that does not decode is skipped and counted in ``counts``. A bag that does not open (a
    recorder killed before it wrote its summary) is recovered first (:func:`open_bag`)."""
    from rosbags.rosbag2 import Reader
    counts = counts if counts is not None else ReadCounts()
    open_bag(path)
    with Reader(Path(path)) as reader:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        for conn, t, raw in reader.messages(connections=conns):
            try:
                msg = decode(raw, conn.msgtype)
            except Exception as exc:   # any decoding failure of one message: skip and count
                counts.skipped[conn.topic] = counts.skipped.get(conn.topic, 0) + 1
                counts.first_error = counts.first_error or f"{conn.topic}: {type(exc).__name__}: {exc}"
                continue
            counts.read += 1
            yield conn.topic, conn.msgtype, t, msg


def open_bag(path: str | Path) -> str | None:
    """Make sure the bag at ``path`` opens with rosbags; recover it when it does not. Returns a
    line saying what was recovered (None when the bag was fine)."""
    from rosbags.rosbag2 import Reader
    path = Path(path)
    try:
        with Reader(path) as reader:
            for _ in reader.messages():
                break
        return None
    except Exception as exc:      # rosbags raises its own error types for every kind of damage
        reason = f"{type(exc).__name__}: {exc}"
    mcaps = sorted(path.glob("*.mcap"))
    if len(mcaps) != 1:
        raise BagError(f"{path}: does not open ({reason}) and has {len(mcaps)} .mcap files to recover")
    n, lost = recover(mcaps[0])
    return f"{path}: recovered {n} messages from a damaged bag ({reason}){'; ' + lost if lost else ''}"


def recover(mcap_file: str | Path) -> tuple[int, str]:
    """Rewrite a truncated or footer-less MCAP file (a killed recorder) from its complete chunks:
    the original is kept as ``<name>.mcap.damaged``, a valid bag with a fresh summary and
    metadata.yaml takes its place. Returns (messages recovered, what was lost)."""
    from mcap.records import Channel, Chunk, Message, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk
    mcap_file = Path(mcap_file)
    damaged = mcap_file.with_name(mcap_file.name + ".damaged")
    mcap_file.replace(damaged)
    schemas, channels, messages = {}, {}, []
    lost = ""

    def take(record):
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Message):
            messages.append(record)
        elif isinstance(record, Chunk):
            for inner in breakup_chunk(record, validate_crc=True):
                take(inner)

    with open(damaged, "rb") as fh:
        try:
            for record in StreamReader(fh, skip_magic=False, emit_chunks=True, validate_crcs=True).records:
                take(record)
        except Exception as exc:     # McapError, EOF, struct, or a decompressor's error on a cut-off chunk
            lost = f"stopped at {type(exc).__name__}: {exc}"
    writer = BagWriter(mcap_file.parent, _keep=True, _mcap_name=mcap_file.name)
    for cid, ch in channels.items():
        schema = schemas.get(ch.schema_id)
        if schema is not None:
            writer.add_topic(ch.topic, schema.name)
    for m in sorted(messages, key=lambda m: (m.log_time, m.sequence)):
        ch = channels.get(m.channel_id)
        if ch is not None and ch.topic in writer.channels:
            writer.write(ch.topic, m.log_time, m.data)
    writer.close()
    return sum(c["count"] for c in writer.channels.values()), lost


def validate_independently(mcap_file, root=None) -> tuple[bool, str]:
    """Run the independent MCAP validator (tools/mcap_validate, Foxglove's TypeScript reader) on a
    file; returns (valid, its report line). Raises BagError when Node.js or the tool is missing."""
    import shutil
    import subprocess
    root = Path(root) if root else Path(os.environ.get("AGV_ROOT", Path.cwd()))
    tool = root / "tools" / "mcap_validate" / "validate.js"
    node = shutil.which("node")
    if node is None or not (tool.parent / "node_modules" / "@mcap" / "core").exists():
        raise BagError("the independent MCAP validator is not installed (needs Node.js; scripts/agv setup)")
    proc = subprocess.run([node, str(tool), str(mcap_file)], capture_output=True, text=True, timeout=300)
    return proc.returncode == 0, (proc.stdout or proc.stderr).strip()
