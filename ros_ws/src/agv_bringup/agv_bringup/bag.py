"""rosbag2-layout MCAP bags (no ROS): writing serialized CDR messages and reading them back.

Writer: the official ``mcap`` writer with zstd-compressed chunks and CRCs (chunk and summary CRCs,
so a bit flip or a truncation is detected), ros2msg schemas with their full dependency text and
RIHS01 type hashes from the rosbags type store (custom agv_msgs registered from their .msg files),
and a rosbag2 v9 ``metadata.yaml`` beside the .mcap, rewritten periodically while recording so a
bag cut short by a crash still opens. Reader: rosbags (the independent implementation).
"""

from __future__ import annotations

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

    def __init__(self, path: str | Path, force: bool = False, chunk_size: int = 512 * 1024):
        path = Path(path)
        if path.exists():
            if not force:
                raise BagError(f"bag directory {path} exists already (use --force to overwrite)")
            for f in path.iterdir():
                f.unlink()
        path.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.mcap_path = path / f"{path.name}.mcap"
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
        ch = self.channels[topic]
        self.writer.add_message(channel_id=ch["id"], log_time=log_time_ns, data=bytes(data),
                                publish_time=log_time_ns, sequence=ch["count"])
        ch["count"] += 1
        if self.start_ns is None:
            self.start_ns = log_time_ns
        self.start_ns = min(self.start_ns, log_time_ns)
        self.end_ns = max(self.end_ns, log_time_ns)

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
        self.writer.finish()
        self._file.close()
        self.write_metadata()
        self.closed = True


def read_bag(path: str | Path, topics=None):
    """Yield (topic, msgtype, log_time_ns, message) from a bag, deserialised by rosbags."""
    from rosbags.rosbag2 import Reader
    store = make_typestore()
    with Reader(Path(path)) as reader:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        for conn, t, raw in reader.messages(connections=conns):
            yield conn.topic, conn.msgtype, t, store.deserialize_cdr(raw, conn.msgtype)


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
