"""Unlimited body rotation: trajectories that keep the body turning while it translates stay within
the +-350 deg steer travel in every sample (the DIA flips a wheel by 180 deg, rolling direction
reversed, and lets the others carry the load while it turns), and they are tracked: in process and
through the node graph in lockstep, max position error < 0.25 m."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agv_bringup.bag import read_bag
from agv_bringup.closed_loop import ClosedLoop
from agv_bringup.graph import GraphRun, RunOptions
from agv_trajectory.manoeuvres import generate
from agv_vehicle import load_vehicle_params

ROOT = Path(__file__).resolve().parents[4]
TRAVEL = load_vehicle_params().steer.travel_limit


@pytest.mark.parametrize("name, flips", [("translate_four_turns", 0), ("spin_then_translate", 0),
                                         ("circle_backwards_spinning", 12)])
def test_rotating_manoeuvres_stay_within_the_travel_and_track(name, flips):
    """translate_four_turns and spin_then_translate never bring a wheel near the travel (the ideal
    angles stay below 280 deg); the backwards circle with the body spinning the other way turns
    each wheel about 3.3 times relative to the body and needs flips (12 at least, one per half
    turn beyond the travel of each wheel)."""
    loop = ClosedLoop(generate(name))
    log = loop.run()
    assert np.abs(log["delta_ref"]).max() <= TRAVEL + 1e-12
    err = np.hypot(*(log["ref_pose"][:, :2] - log["truth_pose"][:, :2]).T)
    assert err.max() < 0.25, err.max()
    assert (loop.dia.flips >= flips) if flips else loop.dia.flips == 0, loop.dia.flips
    # A flip's transit is rate-limited: no steer reference jumps by more than the transit step.
    jumps = np.abs(np.diff(log["delta_ref"], axis=0)).max()
    assert jumps <= loop.dia.transit_rate * loop.dia.ts + 0.05, np.degrees(jumps)


def test_the_backwards_spinning_circle_through_the_node_graph(tmp_path):
    """Every /agv/wheel_references sample the DIA node publishes is inside the travel, the servos
    accept them all (no safe hold) and the path is tracked to < 0.25 m."""
    from agv_bringup import metrics
    opts = RunOptions(manoeuvre="circle_backwards_spinning", bag=str(tmp_path / "bag"),
                      run_dir=str(tmp_path / "run"), quiet=True)
    result = GraphRun(opts, ROOT).run()
    deltas = np.array([m.delta for _, _, _, m in read_bag(result["bag"], topics={"/agv/wheel_references"})])
    assert len(deltas) > 5000 and np.abs(deltas).max() <= TRAVEL + 1e-12, np.degrees(np.abs(deltas).max())
    assert not result["safe_holds"], result["safe_holds"]
    figures = metrics.summary(metrics.aligned(metrics.series_from_bag(result["bag"])))
    assert figures["max_position_error_m"] < 0.25, figures
