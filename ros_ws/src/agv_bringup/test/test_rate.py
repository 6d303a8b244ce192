"""The loop at other sample rates than 400 Hz: every design derives from the vehicle parameters'
control rate (the servo discretisation and LQR, the DIA's rate weights and steer-rate box, the
EKF's discrete and coloured noises, the friction estimate's rows, the simulator's substeps, the
QoS depths, the recorder's sample period). At 800 Hz the closed loop tracks within 10 % of the
400 Hz figures, in process and through the node graph in lockstep; at 200 Hz the position does,
the yaw not yet (xfail)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from agv_bringup.bag import read_bag
from agv_bringup.closed_loop import ClosedLoop, LoopConfig
from agv_bringup.graph import GraphRun, RunOptions
from agv_bringup.metrics import summary
from agv_plant_sim.sensors import SensorSettings
from agv_trajectory.manoeuvres import generate
from agv_vehicle import load_vehicle_params, write_at_rate

ROOT = Path(__file__).resolve().parents[4]
PARAMS = load_vehicle_params()


def at_rate(rate: float):
    return PARAMS.replace(control=dataclasses.replace(PARAMS.control, sample_rate=rate))


SEEDS = (1, 2, 3, 4)     # the sensor noise differs from rate to rate: figures are means over seeds


def run_at(name: str, rate: float, seed: int = 1) -> dict:
    sensors = dataclasses.replace(SensorSettings(), seed=seed)
    return summary(ClosedLoop(generate(name, 1.0 / rate), LoopConfig(params=at_rate(rate), sensors=sensors)).run())


@pytest.fixture(scope="module")
def lane_change():
    """{rate: [summary per seed]} of the lane change in process (two workers)."""
    import os
    from concurrent.futures import ProcessPoolExecutor

    from agv_common.supervision import die_with_parent
    cases = [(rate, seed) for rate in (200.0, 400.0, 800.0) for seed in SEEDS]
    with ProcessPoolExecutor(max_workers=2, initializer=die_with_parent, initargs=(os.getpid(),)) as pool:
        runs = list(pool.map(run_at, ["lane_change"] * len(cases), *zip(*cases)))
    out: dict = {}
    for (rate, _), s in zip(cases, runs):
        out.setdefault(rate, []).append(s)
    return out


def mean_of(runs, key):
    return float(np.mean([s[key] for s in runs]))


POSITION = ("max_position_error_m", "rms_position_error_m")
YAW = ("max_yaw_error_deg",)


def check_within_ten_percent(lane_change, rate, keys=POSITION + YAW):
    for key in keys:
        nominal, other = mean_of(lane_change[400.0], key), mean_of(lane_change[rate], key)
        assert other <= 1.10 * nominal, (key, other, nominal)


def test_the_lane_change_tracks_as_well_at_800_hz(lane_change):
    """Measured: mean max position error 3.01 mm at 800 Hz against 2.90 mm at 400 Hz (+4 %), RMS
    0 %, yaw -9 %."""
    check_within_ten_percent(lane_change, 800.0)


def test_the_lane_change_tracks_its_position_as_well_at_200_hz(lane_change):
    """Measured: mean max position error 3.06 mm at 200 Hz against 2.90 mm at 400 Hz (+6 %), RMS
    +7 %. (Before the EKF's prediction was second order it was +39 %.)"""
    check_within_ten_percent(lane_change, 200.0, POSITION)


@pytest.mark.xfail(strict=True, reason="not yet: at 200 Hz the lane change's mean max yaw error is "
                   "0.138 deg against 0.124 deg at 400 Hz (+11 %); the control loop itself has it: fed "
                   "the ground truth it is +14 % (0.131 against 0.115 deg), issue #19")
def test_the_lane_change_tracks_its_yaw_as_well_at_200_hz(lane_change):
    check_within_ten_percent(lane_change, 200.0, YAW)


def test_the_j_turn_tracks_as_well_at_800_hz():
    """One seed each: 5.9 mm / 0.21 deg at 800 Hz against 6.2 mm / 0.20 deg at 400 Hz."""
    nominal, other = run_at("j_turn", 400.0), run_at("j_turn", 800.0)
    for key in ("max_position_error_m", "max_yaw_error_deg", "max_side_slip_deg"):
        assert other[key] <= 1.10 * nominal[key], (key, other[key], nominal[key])


def test_a_trajectory_at_another_rate_than_the_loop_is_refused():
    with pytest.raises(ValueError, match="trajectory sampled at 400 Hz, the loop runs at 800 Hz"):
        ClosedLoop(generate("straight"), LoopConfig(params=at_rate(800.0)))


def test_the_parameter_file_at_a_rate_changes_that_rate_only(tmp_path):
    path = write_at_rate(None, 800.0, tmp_path / "v.yaml")
    assert load_vehicle_params(path) == at_rate(800.0)
    with pytest.raises(Exception, match="sample_rate"):
        write_at_rate(None, 1e6, tmp_path / "bad.yaml")


def test_the_lane_change_through_the_graph_at_800_hz(tmp_path):
    """`scripts/agv run lane_change --rate 800`: every node gets the vehicle parameters at 800 Hz,
    the bag holds one message a sample, 1.25 ms apart, and the graph tracks as the in-process loop
    at 800 Hz does (the same cores, within 1 mm)."""
    from agv_bringup import metrics
    opts = RunOptions(manoeuvre="lane_change", rate=800.0, bag=str(tmp_path / "bag"),
                      run_dir=str(tmp_path / "run"), quiet=True)
    result = GraphRun(opts, ROOT).run()
    stamps = np.array([t for _, _, t, _ in read_bag(result["bag"], topics={"/agv/actuator_command"})])
    steps = np.diff(np.sort(stamps))
    assert len(stamps) > 0.9 * 800 * generate("lane_change").duration
    assert np.all(np.abs(steps - 1.25e6) < 1e3), np.unique(steps)[:5]
    assert not result["safe_holds"], result["safe_holds"]
    files = list((tmp_path / "run" / "params").glob("vehicle_params_*"))
    assert files and all(load_vehicle_params(f).control.sample_rate == 800.0 for f in files)
    graph = metrics.summary(metrics.aligned(metrics.series_from_bag(result["bag"])))
    in_process = run_at("lane_change", 800.0)
    assert abs(graph["max_position_error_m"] - in_process["max_position_error_m"]) < 1e-3, (graph, in_process)


@pytest.mark.parametrize("rate", [10.0, 5000.0, float("nan")])
def test_a_rate_out_of_range_is_refused_before_anything_starts(rate):
    from agv_bringup.graph import RunError
    with pytest.raises(RunError, match="rate"):
        RunOptions(manoeuvre="lane_change", rate=rate)


def test_a_bridge_run_beyond_its_buses_is_refused_before_any_node_starts(tmp_path):
    """At 800 Hz the default CAN buses would carry 100.4 % and 92.0 % of 1 Mbit/s: the run stops
    while it sets up its parameters, naming both buses and what would fit."""
    from agv_bringup.graph import RunError
    opts = RunOptions(manoeuvre="lane_change", plant="bridge", rate=800.0, run_dir=str(tmp_path / "run"),
                      bag=str(tmp_path / "bag"), quiet=True)
    with pytest.raises(RunError, match=r"hw_bridge_node: bus traction: .*100\.4 %.*bus steer: .*92\.0 %.*lower the control rate"):
        GraphRun(opts, ROOT)
    assert not (tmp_path / "run" / "hw_bridge_node.log").exists()
