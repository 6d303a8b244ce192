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
                  iterations=k % 7, converged=True, fallback_used=bool(k % 2), saturated=False,
                  achieved_fraction=np.ones(3), safe_hold=False, stop_latched=False, solve_time_us=123.0)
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


def test_messages_leave_the_reordering_window_in_log_time_order(tmp_path):
    """Arrival order is not log-time order (topics come from different processes): the file is
    in strict log-time order, and a message older than the window is written at the window's time."""
    store = make_typestore()
    clock = store.types["rosgraph_msgs/msg/Clock"]
    tm = store.types["builtin_interfaces/msg/Time"]
    w = BagWriter(tmp_path / "bag", reorder_ns=50_000_000)
    w.add_topic("/clock", "rosgraph_msgs/msg/Clock")
    rng = np.random.default_rng(3)
    stamps = np.arange(400) * 2_500_000
    order = np.argsort(stamps + rng.integers(-5, 5, 400) * 2_500_000, kind="stable")  # jittered arrival
    for k in order:
        ns = int(stamps[k])
        w.write("/clock", ns, store.serialize_cdr(clock(clock=tm(sec=0, nanosec=ns)), "rosgraph_msgs/msg/Clock"))
    w.write("/clock", 0, store.serialize_cdr(clock(clock=tm(sec=0, nanosec=0)), "rosgraph_msgs/msg/Clock"))
    w.close()
    times = [t for _, _, t, _ in read_bag(tmp_path / "bag")]
    assert times == sorted(times) and len(times) == 401
    assert w.late == 1


def test_a_killed_recorder_leaves_a_bag_that_is_recovered_up_to_its_last_flush(tmp_path):
    """The file of a recorder killed after a flush and in the middle of the next chunk: no summary,
    no footer, a cut-off record at the end. open_bag recovers every flushed message."""
    import shutil
    store = make_typestore()
    clock = store.types["rosgraph_msgs/msg/Clock"]
    tm = store.types["builtin_interfaces/msg/Time"]
    w = BagWriter(tmp_path / "live" / "dead", reorder_ns=0)
    w.add_topic("/clock", "rosgraph_msgs/msg/Clock")
    dead = tmp_path / "dead"
    dead.mkdir()
    for k in range(1000):
        w.write("/clock", k * 2_500_000, store.serialize_cdr(clock(clock=tm(sec=0, nanosec=k * 2_500_000)),
                                                             "rosgraph_msgs/msg/Clock"))
        if k == 799:                  # the last flush before the kill: a snapshot of the file then
            w.flush()
            w.write_metadata()
            data = (tmp_path / "live" / "dead" / "dead.mcap").read_bytes()
            (dead / "dead.mcap").write_bytes(data + b"\x06\x40\x00\x00\x00\x00")   # a cut-off record
            shutil.copy(tmp_path / "live" / "dead" / "metadata.yaml", dead / "metadata.yaml")
    w.close()
    from rosbags.rosbag2 import Reader
    with pytest.raises(Exception):
        with Reader(dead) as reader:
            list(reader.messages())
    from agv_bringup.bag import open_bag
    line = open_bag(dead)
    assert "recovered 800 messages" in line
    times = [t for _, _, t, _ in read_bag(dead)]
    assert times == [k * 2_500_000 for k in range(800)]
    assert (dead / "dead.mcap.damaged").exists()
    assert open_bag(dead) is None                              # now a valid bag
    root = Path(__file__).resolve().parents[4]
    try:
        ok, report = validate_independently(dead / "dead.mcap", root)
        assert ok, report
    except BagError as exc:                 # no Node.js on this machine
        pytest.skip(f"independent validator not available: {exc}")


def test_padding_after_a_message_decodes_and_garbage_is_skipped_and_counted(tmp_path):
    """rclpy publishes a JointState with an empty effort array followed by pad bytes; a message of
    garbage bytes is skipped and counted, never a traceback."""
    from agv_bringup.bag import ReadCounts
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    js = JointState(name=["wheel_1L"], position=[1.0], velocity=[2.0], effort=[])
    js.header.stamp.sec = 1
    data = serialize_message(js) + b"\x00\x00\x00\x00"
    w = BagWriter(tmp_path / "bag", reorder_ns=0)
    w.add_topic("/agv/joint_states", "sensor_msgs/msg/JointState")
    w.write("/agv/joint_states", 1_000_000_000, data)
    w.write("/agv/joint_states", 1_000_000_001, b"\x00\x01\x00\x00\xff\xff\xff\x7f garbage")
    w.close()
    counts = ReadCounts()
    got = list(read_bag(tmp_path / "bag", counts=counts))
    assert len(got) == 1 and list(got[0][3].velocity) == [2.0]
    assert counts.read == 1 and counts.skipped == {"/agv/joint_states": 1}


def test_the_independent_validator_flags_messages_out_of_log_time_order(tmp_path):
    """The check `mcap doctor --strict-message-order` makes, in the TypeScript validator: a file
    written by plain mcap with one message late in log time is refused, ours is accepted."""
    from mcap.writer import Writer
    root = Path(__file__).resolve().parents[4]
    path = tmp_path / "unordered.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        schema = w.register_schema("std_msgs/msg/Empty", "ros2msg", b"")
        channel = w.register_channel("/x", "cdr", schema)
        for t in (0, 2_500_000, 1_000_000, 5_000_000):
            w.add_message(channel, log_time=t, data=b"\x00\x01\x00\x00\x00", publish_time=t)
        w.finish()
    ok, line = validate_independently(path, root)
    assert not ok and "1 messages out of log-time order" in line
    write_bag(tmp_path / "bag", n=50)
    assert validate_independently(tmp_path / "bag" / "bag.mcap", root)[0]


def test_recorder_counts_a_sample_missing_only_when_it_never_came():
    """A second sender's message stamped ahead makes the stamps jump; the real samples that come
    after it fill the jump and are not missing. A sample that never comes is."""
    from agv_bringup.recorder import TopicStats
    period = 2_500_000
    filled = TopicStats(400.0)
    for k in (0, 1, 3, 2, 3, 4):                 # 3 ahead (hostile), then 2 and the real 3
        filled.add(k * period)
    assert filled.gaps == 0 and filled.out_of_order == 1 and filled.expected() == 5
    lost = TopicStats(400.0)
    for k in (0, 1, 3, 4, 7):
        lost.add(k * period)
    assert lost.gaps == 3                        # 2, 5 and 6
