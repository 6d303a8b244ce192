"""The command line: unknown commands and manoeuvres, unreadable CSV files."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[4]
sys.path.insert(0, str(ROOT / "scripts"))

import agv_run  # noqa: E402
from agv_bringup.graph import RunError  # noqa: E402


def test_unknown_command_prints_usage_and_exits_2():
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "agv"), "fly"], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "invalid choice: 'fly'" in proc.stderr and "usage: scripts/agv" in proc.stderr


def test_help_lists_every_command_and_setup_refuses_unknown_options():
    agv = str(ROOT / "scripts" / "agv")
    out = subprocess.run([sys.executable, agv, "--help"], capture_output=True, text=True)
    assert out.returncode == 0
    for command in ("setup", "exec", "test", "bench", "demo", "run", "inspect", "evaluate", "faults"):
        assert f"    {command} " in out.stdout, command
    bad = subprocess.run([sys.executable, agv, "setup", "--fast"], capture_output=True, text=True)
    assert bad.returncode == 2 and "unrecognized arguments for setup: --fast" in bad.stderr


def test_unknown_manoeuvre_lists_the_known_ones():
    with pytest.raises(RunError, match=r"unknown manoeuvre 'barrel_roll'; known manoeuvres: .*j_turn"):
        agv_run.options_from_args(agv_run.parser().parse_args(["barrel_roll"]))


def test_missing_csv_is_named(tmp_path):
    with pytest.raises(RunError, match=r"nope\.csv: no such file"):
        agv_run.options_from_args(agv_run.parser().parse_args([str(tmp_path / "nope.csv")]))


def test_malformed_csv_is_named_with_the_line(tmp_path):
    from agv_bringup.graph import GraphRun
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,y,psi\n0,0,0,0\n1,1,0,0\n1,2,0,0\n2,3,0,0\n")
    opts = agv_run.options_from_args(agv_run.parser().parse_args([str(bad), "--no-record"]))
    with pytest.raises(RunError, match=r"bad\.csv:4: time 1\.0 does not increase"):
        GraphRun(opts, ROOT)


def test_plant_mu_out_of_range_is_refused():
    with pytest.raises(RunError, match="--plant-mu"):
        agv_run.options_from_args(agv_run.parser().parse_args(["spin", "--plant-mu", "7"]))
    with pytest.raises(RunError, match="one value or four"):
        agv_run.options_from_args(agv_run.parser().parse_args(["spin", "--plant-mu", "1.0,0.7"]))


def test_plant_mu_takes_one_value_or_one_per_wheel():
    """Four values are the wheels' [1L, 1R, 2L, 2R] friction (a slick rear axle), patches after them."""
    opts = agv_run.options_from_args(agv_run.parser().parse_args(
        ["j_turn", "--plant-mu", "1.0,1.0,0.7,0.7;0,5,-1,1=0.5", "--no-record"]))
    assert opts.wheel_mu == [1.0, 1.0, 0.7, 0.7] and opts.floor_patches == ("0,5,-1,1=0.5",)
    assert agv_run.options_from_args(agv_run.parser().parse_args(["spin", "--plant-mu", "0.8"])).wheel_mu == [0.8] * 4


def test_the_realtime_summary_counts_late_missing_and_skipped_samples():
    from agv_bringup.metrics import realtime_samples
    rt = realtime_samples(dict(steps=4471, late=658, missing=2, overruns=11, command_latency_p50_us=1315))
    assert (rt["off"], rt["steps"]) == (671, 4471)
    assert rt["off_pct"] == 100.0 * 671 / 4471
    assert realtime_samples({})["off_pct"] == 0.0        # nothing stepped yet: no division by zero
    bridge = realtime_samples(dict(steps=4472, samples=4470, late=10, missing=3, overruns=2))   # the bridge's
    assert (bridge["steps"], bridge["off"], bridge["skipped"]) == (4472, 15, 2)


def test_magnet_fixes_lost_on_the_bus_are_not_recording_losses():
    """A frame-loss run of the bridge: the fixes the bridge counted as lost on the CAN bus explain
    the magnet grid's gap in the bag; any other gap is still the recording's."""
    from agv_bringup.metrics import bag_losses
    report = {"/agv/magnet_grid": dict(received=656, missing=13), "/agv/imu": dict(received=2676, missing=0)}
    assert bag_losses(report, dict(missing_magnet=13)) == (0, 13)
    assert bag_losses(report, dict(missing_magnet=20)) == (0, 13)     # never more than the bag misses
    assert bag_losses(report, {}) == (13, 0)                           # the simulator loses none
    report["/agv/imu"]["missing"] = 2
    assert bag_losses(report, dict(missing_magnet=13)) == (2, 13)


def test_samples_the_bridge_skipped_or_got_no_command_for_are_not_recording_losses():
    """A realtime bridge run: a slot without a SYNC misses on every topic of the slot, a sample the
    DIA shed (no command came for it) on the chain's outputs only; a gap beyond those, or one of
    the chain's inputs, is still the recording's."""
    from agv_bringup.metrics import CHAIN_OUTPUTS, bag_losses
    inputs = ("/clock", "/agv/imu", "/agv/joint_states", "/agv/state_estimate")
    report = {t: dict(received=4470, missing=1) for t in inputs}
    report.update({t: dict(received=4468, missing=3) for t in CHAIN_OUTPUTS})
    counts = dict(unsynced_slots=1, unanswered=2)
    assert bag_losses(report, counts) == (0, 4 + 4 * 3)
    assert bag_losses(report, dict(unsynced_slots=1)) == (4 * 2, 4 + 4)
    assert bag_losses(report, dict(unanswered=2)) == (4 + 4, 4 * 2)        # a shed sample has its inputs
    report["/agv/joint_states"]["missing"] = 2
    assert bag_losses(report, counts) == (1, 4 + 4 * 3)
    assert bag_losses(report, dict(unsynced_slots=1, unanswered=9)) == (1, 4 + 4 * 3)   # capped by the bag
    # a joint state withheld: it and the estimate miss, the chain's outputs are unanswered
    report = {t: dict(received=4471, missing=1) for t in ("/agv/joint_states", "/agv/state_estimate", "/agv/imu")}
    report.update({t: dict(received=4471, missing=1) for t in CHAIN_OUTPUTS})
    assert bag_losses(report, dict(withheld=1, unanswered=1)) == (1, 2 + 4)      # the IMU's gap is a loss


def test_samples_a_late_realtime_tick_stepped_unpublished_are_not_recording_losses():
    """A realtime tick one period late steps two samples and publishes the newer: the sample in
    between misses on every topic of the sample (the simulator counts it, and it is counted late);
    a gap beyond that is still the recording's."""
    from agv_bringup.metrics import bag_losses
    topics = ("/clock", "/agv/imu", "/agv/joint_states", "/agv/state_estimate", "/agv/actuator_command")
    report = {t: dict(received=4470, missing=1) for t in topics}
    report["/agv/reference"] = dict(received=4472, missing=0)
    assert bag_losses(report, dict(unpublished=1)) == (0, 5)
    assert bag_losses(report, {}) == (5, 0)
    report["/agv/imu"]["missing"] = 3
    assert bag_losses(report, dict(unpublished=1)) == (2, 5)


@pytest.mark.parametrize("argv, layout", [
    (["j_turn"], "chain"),                                      # the default: the chain in one process
    (["j_turn", "--mode", "realtime"], "chain"),
    (["j_turn", "--layout", "separate"], "separate"),
    (["j_turn", "--composed"], "composed"),
    (["j_turn", "--split"], "separate"),                        # the hops between nodes are measured
    (["j_turn", "--measure-hops"], "separate"),
    (["j_turn", "--plant", "bridge"], "chain"),                 # lockstep: the bridge in its own process
    (["j_turn", "--plant", "bridge", "--mode", "realtime"], "bridge_chain"),   # realtime: in the chain's
    (["j_turn", "--plant", "bridge", "--mode", "realtime", "--layout", "chain"], "chain"),
])
def test_run_layout_defaults_to_the_chain_in_one_process(argv, layout):
    assert agv_run.options_from_args(agv_run.parser().parse_args(argv)).layout == layout


def test_the_bridge_chain_layout_puts_the_bridge_in_the_chains_process():
    from agv_bringup.spec import graph_of, in_process_subscribers, process_groups
    groups = {g.name: g for g in process_groups(graph_of("bridge"), "bridge_chain")}
    assert set(groups) == {"recorder_node", "trajectory_node", "vehicle_emulator", "control_chain"}
    chain = groups["control_chain"]
    assert {n.name for n in chain.nodes} == {"hw_bridge_node", "estimator_node", "dia_node", "servo_node"}
    assert chain.composed and chain.path_position == 0 and groups["vehicle_emulator"].path_position == 1
    # the vehicle's topics both ways in the process, the clock (rclpy's time source) over DDS
    assert {"/agv/joint_states", "/agv/imu", "/agv/magnet_grid", "/agv/actuator_command"} <= set(chain.links)
    assert "/clock" not in chain.links and not chain.shared
    local = in_process_subscribers("bridge_chain", {})
    assert local["/agv/joint_states"] == 2 and local["/agv/actuator_command"] == 1   # estimator + servos; bridge


def test_unknown_layout_and_split_with_a_composed_layout_are_refused():
    from agv_bringup.graph import RunOptions
    with pytest.raises(RunError, match="layout 'merged'"):
        RunOptions(layout="merged")
    with pytest.raises(RunError, match="--split"):
        RunOptions(layout="chain", split=True)
    for plant, mode in (("bridge", "lockstep"), ("sim", "realtime")):
        with pytest.raises(RunError, match="bridge_chain .* --plant bridge --mode realtime"):
            RunOptions(layout="bridge_chain", plant=plant, mode=mode)
    RunOptions(layout="bridge_chain", plant="bridge", mode="realtime")
