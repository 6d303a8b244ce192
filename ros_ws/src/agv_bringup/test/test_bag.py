"""Bag writer: round trip through an independent reader (rosbags), ros2msg schemas with their
dependencies, rosbag2 metadata, and corruption detected (CRC / truncation)."""

from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from agv_bringup.bag import (BagError, BagWriter, header_stamp_ns, make_typestore, read_bag,
                             validate_independently)


def write_bag(path: Path, n=2000):
    store = make_typestore()
    cls = store.types["agv_msgs/msg/DiaStatus"]
    hdr = store.types["std_msgs/msg/Header"]
    tm = store.types["builtin_interfaces/msg/Time"]
    w = BagWriter(path, chunk_size=16 * 1024)
    w.add_topic("/agv/dia/status", "agv_msgs/msg/DiaStatus")
    sent = []
    for k in range(n):
        msg = cls(header=hdr(stamp=tm(sec=k // 400, nanosec=(k % 400) * 2_500_000), frame_id=""),
                  accel_reference=np.array([k, 0.5, 0.25]), accel_command=np.zeros(3),
                  tracking_error=np.zeros(3), model_error=np.array([0.0, 0.0, float(k)]), objective=float(k),
                  iterations=k % 7, converged=True, fallback_used=bool(k % 2), saturated=False, safe_hold=False,
                  solve_time_us=123.0)
        data = store.serialize_cdr(msg, "agv_msgs/msg/DiaStatus")
        assert header_stamp_ns(data) == k * 2_500_000
        w.write("/agv/dia/status", k * 2_500_000, data)
        sent.append(k)
    w.close()
    return sent


def test_round_trip_with_the_independent_reader(tmp_path):
    sent = write_bag(tmp_path / "bag")
    got = [(t, m) for _, _, t, m in read_bag(tmp_path / "bag")]
    assert len(got) == len(sent)
    assert all(m.objective == float(k) and m.iterations == k % 7 for k, (_, m) in zip(sent, got))
    ok, line = validate_independently(tmp_path / "bag" / "bag.mcap", Path(__file__).resolve().parents[4])
    assert ok, line
    meta = (tmp_path / "bag" / "metadata.yaml").read_text()
    assert "version: 9" in meta and "storage_identifier: mcap" in meta and "RIHS01_" in meta
    with open(tmp_path / "bag" / "bag.mcap", "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        schemas = reader.get_summary().schemas
        text = next(iter(schemas.values())).data.decode()
        assert "MSG: std_msgs/Header" in text and "MSG: builtin_interfaces/Time" in text
        chunks = reader.get_summary().chunk_indexes
        assert chunks and all(c.compression == "zstd" for c in chunks)


def test_corruption_is_detected(tmp_path):
    write_bag(tmp_path / "bag")
    mcap = tmp_path / "bag" / "bag.mcap"
    with open(mcap, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[1]
    data = bytearray(mcap.read_bytes())
    # One flipped byte inside the compressed data of the second chunk (record opcode and length,
    # then times, sizes, CRC, compression name, size: 9 + 8 + 8 + 8 + 4 + 4 + 4 + 8 bytes).
    data[chunk.chunk_start_offset + 9 + 44 + len(chunk.compression) + 30] ^= 0xFF
    mcap.write_bytes(bytes(data))
    with pytest.raises(Exception):
        list(read_bag(tmp_path / "bag"))
    with open(mcap, "rb") as f, pytest.raises(Exception):
        for _ in make_reader(f, validate_crcs=True).iter_messages():
            pass
    root = Path(__file__).resolve().parents[4]
    ok, line = validate_independently(mcap, root)       # the independent TypeScript reader too
    assert not ok and "INVALID" in line          # a bad CRC or undecodable zstd data


def test_existing_directory_refused(tmp_path):
    (tmp_path / "bag").mkdir()
    with pytest.raises(BagError, match="exists already"):
        BagWriter(tmp_path / "bag")


def test_recorder_config_matches_declared_parameters():
    from agv_bringup.recorder import PARAMS
    from agv_common.testing import check_config
    check_config(Path(__file__).resolve().parent.parent / "config" / "recorder_node.yaml", PARAMS)
