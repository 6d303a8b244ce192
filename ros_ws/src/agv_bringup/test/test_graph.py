"""The real node graph (one process per node) in lockstep: the bag, the tracking, agreement with
the in-process runner, and a node killed mid-run."""

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from agv_bringup import metrics
from agv_bringup.bag import read_bag, validate_independently
from agv_bringup.closed_loop import ClosedLoop
from agv_bringup.processes import LEFT_BY_ITSELF
from agv_bringup.graph import GraphRun, RunError, RunOptions
from agv_trajectory.manoeuvres import generate

ROOT = Path(__file__).resolve().parents[4]


@pytest.fixture(scope="module")
def lane_change_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("graph")
    opts = RunOptions(manoeuvre="lane_change", bag=str(tmp / "bag"), run_dir=str(tmp / "run"), duration=3.0,
                      quiet=True)
    run = GraphRun(opts, ROOT)
    result = run.run()
    return run, result


def test_graph_bag_is_complete_and_consistent(lane_change_run):
    run, result = lane_change_run
    # Every node left by itself: the recorder cleanly (it closes the bag); a control node may also
    # have been ended by its own watchdog or lock-free backstop when its teardown was slow or hung
    # (agv_bringup.processes.LEFT_BY_ITSELF), but none was killed by the runner.
    codes = result["exit_codes"]
    assert codes.pop("recorder_node") == 0, result["exit_codes"]
    assert all(code in LEFT_BY_ITSELF for code in codes.values()), result["exit_codes"]
    bag = Path(result["bag"])
    assert (bag / "metadata.yaml").exists() and (bag / f"{bag.name}.mcap").exists()
    counts, clock, references, republished, resent = {}, [], [], 0, 0
    for topic, _, t, msg in read_bag(bag):
        counts[topic] = counts.get(topic, 0) + 1
        if topic == "/clock":
            clock.append(msg.clock.sec * 10**9 + msg.clock.nanosec)
        elif topic == "/agv/reference":
            references.append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
        elif topic == "/diagnostics":
            for st in msg.status:
                values = {kv.key: kv.value for kv in st.values}
                if st.name == "agv_plant_sim":
                    republished = max(republished, int(values.get("republished", 0)))
                elif st.name == "agv_servos":
                    resent = max(resent, int(values.get("resent", 0)))
    # The simulator offers a sample again when its command is late (0.5 s: a first sample that
    # compiles something); /clock and the sensors then come twice for that stamp, and the servos
    # send the command they answered it with again (it may be what was lost); nothing else twice.
    assert len(clock) - len(set(clock)) == republished
    assert resent <= republished
    clock = sorted(set(clock))
    for topic in ("/clock", "/agv/reference", "/agv/wheel_references", "/agv/dia/status", "/agv/actuator_command",
                  "/agv/joint_states", "/agv/imu", "/agv/magnet_grid", "/agv/state_estimate",
                  "/agv/sim/ground_truth", "/agv/sim/plant_state", "/agv/servos/status", "/diagnostics"):
        assert counts.get(topic, 0) > 0, topic
    n = int(round(3.0 * 400))
    assert np.array_equal(np.diff(clock), np.full(len(clock) - 1, 2_500_000))     # no gap in /clock
    assert len(clock) == n
    for topic, extra in (("/agv/state_estimate", 0), ("/agv/wheel_references", 0), ("/agv/actuator_command", resent)):
        assert counts[topic] == n + extra, (topic, counts[topic], extra)
    assert counts["/agv/joint_states"] == n + republished
    # The trajectory publishes one sample ahead (lookahead_samples = 1): every stamp once, in order.
    assert references == clock + [clock[-1] + 2_500_000]
    assert abs(counts["/agv/magnet_grid"] - n / 4) <= 1
    report = metrics.recorder_report(bag)
    assert sum(r["missing"] for r in report.values()) == 0
    # One time line (the /diagnostics of each node carry wall-clock stamps; they are logged at the
    # newest sim stamp): the bag lasts the simulated 3 s and each 400 Hz topic inspects at 400 Hz.
    from agv_bringup.inspect_bag import describe
    info = describe(bag)
    assert 2.99 <= info["duration_s"] <= 3.01, info["duration_s"]
    for topic in ("/clock", "/agv/imu", "/agv/state_estimate", "/agv/actuator_command"):
        assert abs(info["topics"][topic]["rate_hz"] - 400.0) < 1.0, (topic, info["topics"][topic])
    assert abs(info["topics"]["/agv/magnet_grid"]["rate_hz"] - 100.0) < 1.0
    ok, line = validate_independently(bag / f"{bag.name}.mcap", ROOT)
    assert ok, line


def test_graph_tracks_the_lane_change(lane_change_run):
    run, result = lane_change_run
    fig = metrics.summary(metrics.aligned(metrics.series_from_bag(result["bag"])))
    assert fig["max_position_error_m"] < 0.05
    assert fig["max_yaw_error_deg"] < 3.0


def test_graph_and_in_process_runner_agree(lane_change_run):
    run, result = lane_change_run
    log_graph = metrics.aligned(metrics.series_from_bag(result["bag"]))
    loop = ClosedLoop(generate("lane_change"), settle=0.0)
    loop.n = len(log_graph["t"])
    log = loop.run()
    truth_g = log_graph["truth_pose"]
    truth_p = log["truth_pose"][: len(truth_g)]
    assert len(truth_g) == 1200
    # Whole trajectories, not just the final value: the same computations in the same order, so
    # equal to round-off at every sample (the estimate's yaw passes through a quaternion).
    assert np.abs(truth_g[:, :2] - truth_p[:, :2]).max() < 1e-9
    assert np.abs(metrics.wrap(truth_g[:, 2] - truth_p[:, 2])).max() < 1e-9


def raw_by_stamp(bag: Path, topics) -> dict:
    """{topic: {header stamp: CDR bytes}} of a bag (a sample offered again keeps its last copy)."""
    from rosbags.rosbag2 import Reader
    from agv_common.wire import LayoutDecoder
    out = {t: {} for t in topics}
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic in topics]
        decoders = {c.topic: LayoutDecoder(c.msgtype) for c in conns}
        for conn, _, raw in reader.messages(connections=conns):
            out[conn.topic][decoders[conn.topic].decode(raw).stamp_ns] = bytes(raw)
    return out


def test_control_chain_in_one_process_is_bit_identical_to_separate_processes(lane_change_run, tmp_path):
    """--layout chain hands the estimate and the wheel references over by a direct call: the same
    bytes, so every message of the loop is the same, to the bit, as with a process per node."""
    _, separate = lane_change_run
    opts = RunOptions(manoeuvre="lane_change", bag=str(tmp_path / "bag"), run_dir=str(tmp_path / "run"),
                      duration=3.0, quiet=True, layout="chain")
    run = GraphRun(opts, ROOT)
    chain = run.run()
    assert set(chain["exit_codes"]) == {"plant_sim_node", "trajectory_node", "control_chain", "recorder_node"}
    assert all(code in LEFT_BY_ITSELF for code in chain["exit_codes"].values()), chain["exit_codes"]
    # (/agv/dia/status is left out: it carries the solve time, which is measured.)
    topics = ("/agv/state_estimate", "/agv/friction_estimate", "/agv/wheel_references", "/agv/actuator_command",
              "/agv/servos/status", "/agv/sim/ground_truth")
    a, b = raw_by_stamp(Path(separate["bag"]), topics), raw_by_stamp(Path(chain["bag"]), topics)
    for topic in topics:
        assert len(a[topic]) >= 1200, topic
        differ = [t for t in a[topic] if a[topic][t] != b[topic].get(t)]
        assert a[topic].keys() == b[topic].keys() and not differ, (topic, differ[:3])
    assert sum(r["missing"] for r in metrics.recorder_report(Path(chain["bag"])).values()) == 0


def test_killing_a_node_fails_fast_and_leaves_a_readable_bag(tmp_path):
    opts = RunOptions(manoeuvre="j_turn", bag=str(tmp_path / "bag"), run_dir=str(tmp_path / "run"), quiet=True)
    run = GraphRun(opts, ROOT)

    def killer():
        """Kill the DIA once the recorder has written more than 1000 messages (its metadata.yaml,
        rewritten every 2 s, says how many)."""
        meta = tmp_path / "bag" / "metadata.yaml"
        end = time.monotonic() + 90
        while time.monotonic() < end:
            proc = run.procs.get("dia_node")
            if proc is not None and meta.exists():
                text = meta.read_text()
                count = int(text.split("message_count:")[1].split()[0]) if "message_count:" in text else 0
                if count > 1000:
                    proc.kill()
                    return
            time.sleep(0.1)

    threading.Thread(target=killer, daemon=True).start()
    t0 = time.monotonic()
    with pytest.raises(RunError, match=r"node 'dia_node' died .*dia_node\.log"):
        run.run()
    assert time.monotonic() - t0 < 90
    msgs = sum(1 for _ in read_bag(tmp_path / "bag"))
    assert msgs > 1000


def test_existing_bag_directory_is_not_overwritten(tmp_path):
    (tmp_path / "bag").mkdir()
    with pytest.raises(RunError, match="exists already"):
        GraphRun(RunOptions(manoeuvre="spin", bag=str(tmp_path / "bag"), quiet=True), ROOT)


def test_bad_params_file_is_named(tmp_path):
    bad = tmp_path / "p.yaml"
    bad.write_text("wrong_node:\n  ros__parameters: {a: 1}\n")
    with pytest.raises(RunError, match=r"p.yaml: unknown node 'wrong_node'"):
        GraphRun(RunOptions(manoeuvre="spin", params_file=str(bad), record=False, quiet=True), ROOT)
    with pytest.raises(RunError, match="cannot read"):
        GraphRun(RunOptions(manoeuvre="spin", params_file=str(tmp_path / "none.yaml"), record=False,
                            quiet=True), ROOT)


def test_each_node_replayed_from_the_bag_publishes_what_the_graph_recorded(lane_change_run):
    """A node's outputs depend on its inputs alone: built in this process with the run's parameters
    and fed the recorded inputs, every node publishes, stamp by stamp and bit for bit, what the
    graph recorded (the DDS hops, process boundaries and delivery order add nothing)."""
    import rclpy

    from agv_bringup import replay
    run, result = lane_change_run
    rclpy.init()
    try:
        outcome = replay.compare_with_bag(result["bag"], run.run_dir)
    finally:
        rclpy.try_shutdown()
    for name, (recorded, common, differ, first) in outcome.items():
        assert common >= recorded - 1, (name, common, recorded)
        assert not differ, f"{name}: {differ} of {common} samples differ, first at {first} ns"
