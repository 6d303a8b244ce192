"""The path-deviation stop through the node graph: a tracking error beyond the DIA's limit latches
a controlled stop, the vehicle side brakes to rest, and the run ends with an exit status and a
last line that name it. The J-turn keeps its heading within 0.2 deg; a yaw limit of 0.1 deg (a
params file, as a user would set one) makes it deviate 'too far' while it runs at speed, in lockstep
and in realtime. (A position limit that tight trips at the start instead: the estimate starts some
8 mm off.)"""

import re
import sys
from pathlib import Path

import numpy as np
import pytest

from agv_bringup.bag import read_bag
from agv_vehicle import load_vehicle_params

ROOT = Path(__file__).resolve().parents[4]
sys.path.insert(0, str(ROOT / "scripts"))
import agv_run  # noqa: E402

LIMIT_DEG = 0.1
# How long the deviation must last: in realtime on a slow host (a fresh clone's suite, 2026-12-25)
# late and shed samples made the yaw error 0.113 deg for the 0.01 s once asked for, at t = 0.41 s,
# before the vehicle was at speed; the J-turn's own deviation lasts well beyond 0.05 s.
PERSISTENCE_S = 0.05
STOP_DECELERATION = 3.0          # [m/s^2] the simulator's stop_deceleration


def params_file(tmp_path: Path) -> Path:
    path = tmp_path / "tight_deviation.yaml"
    path.write_text("dia_node:\n  ros__parameters:\n"
                    f"    deviation_stop_position: 0.0\n    deviation_stop_yaw: {np.radians(LIMIT_DEG)}\n"
                    f"    deviation_stop_persistence: {PERSISTENCE_S}\n")
    return path


def stamp_s(header) -> float:
    return header.stamp.sec + 1e-9 * header.stamp.nanosec


def bag_after_the_latch(bag: Path):
    """(commands [(t, mode)], status [(t, stop_latched)], ground truth [(t, speed, yaw rate)])."""
    commands, status, truth = [], [], []
    for topic, _, _, msg in read_bag(bag):
        if topic == "/agv/actuator_command":
            commands.append((stamp_s(msg.header), msg.mode, np.abs(msg.drive_torque).max()))
        elif topic == "/agv/dia/status":
            status.append((stamp_s(msg.header), msg.stop_latched))
        elif topic == "/agv/sim/ground_truth":
            tw = msg.twist.twist
            truth.append((stamp_s(msg.header), float(np.hypot(tw.linear.x, tw.linear.y)), tw.angular.z))
    return commands, status, np.array(truth)


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_deviation_beyond_the_limit_stops_the_vehicle_and_fails_the_run(tmp_path, capsys, mode):
    run_dir, bag = tmp_path / "run", tmp_path / "bag"
    code = agv_run.main(["j_turn", "--mode", mode, "--params", str(params_file(tmp_path)), "--no-plot",
                         "--run-dir", str(run_dir), "--bag", str(bag)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 3, err
    last = err[-1]
    assert "COMPLETED WITH FAULTS" in last and "dia_node: latched stop: tracking deviation" in last, last
    assert f"(limit {LIMIT_DEG:.3g} deg)" in last, last
    latched_at = float(re.search(r"detected at t = ([0-9.]+) s", last).group(1))
    commands, status, truth = bag_after_the_latch(bag)
    # Every sample from the latch on is a stop, every one before it was not (the latch holds).
    assert all(stop == (t >= latched_at - 1e-9) for t, stop in status), latched_at
    assert all(mode_ == 1 for t, mode_, _ in commands if t >= latched_at - 1e-9)   # MODE_HOLD
    assert any(mode_ == 0 for t, mode_, _ in commands if t < latched_at)
    # The vehicle side brakes to rest at its stop deceleration (with 0.5 s to spare), and stays.
    speed_at = float(np.interp(latched_at, truth[:, 0], truth[:, 1]))
    assert speed_at > 0.5, speed_at             # it was moving: the stop is a real stop
    at_rest = latched_at + speed_at / STOP_DECELERATION + 0.5
    after = truth[truth[:, 0] >= at_rest]
    assert len(after) > 400 and after[:, 1].max() < 0.02 and np.abs(after[:, 2]).max() < 0.02, \
        (latched_at, speed_at, after[:, 1].max())
    # Decelerating at the stop's rate on average, down to 0.5 m/s; at its peak, far from what the
    # tyres can give (no wheel near its adhesion limit: a controlled stop, not a skid). The peak
    # comes some 27 ms after the latch, in the J-turn's turn-in, where the steered wheels' cornering
    # drag adds to the stop torque: 5.46 m/s^2 in lockstep, 5.42-6.02 in realtime (the later the
    # latch in the turn-in, the more), 2026-12-25.
    braking = truth[(truth[:, 0] >= latched_at) & (truth[:, 0] < at_rest)]
    assert braking[-1, 1] < braking[0, 1]
    slow = braking[np.argmax(braking[:, 1] < 0.5)]
    mean = (braking[0, 1] - slow[1]) / (slow[0] - braking[0, 0])
    assert 0.8 * STOP_DECELERATION < mean < 1.6 * STOP_DECELERATION, mean
    rate = -np.diff(braking[:, 1]) / np.diff(braking[:, 0])
    vehicle = load_vehicle_params()
    tyre_limit = vehicle.tyre.longitudinal.mu_peak * vehicle.chassis.gravity
    assert rate.max() < 0.6 * tyre_limit, (rate.max(), tyre_limit)


ICE_PATCH = "1.0;11,17,-2,5=0.2"     # a 0.2 floor over the J-turn's turn-in, which nobody told the controller


def test_an_ice_patch_at_the_turn_in_is_stopped_near_the_path(tmp_path, capsys):
    """At 6 m/s into a 3.6 m turn the tyres need about mu 1; on 0.2 the vehicle slides out. With the
    default limits the stop latches within 0.4 s of the patch and the vehicle stays within 0.5 m of
    its path (it went 3.6 m off without the stop: the next test)."""
    bag = tmp_path / "bag"
    code = agv_run.main(["j_turn", "--plant-mu", ICE_PATCH, "--no-plot", "--run-dir", str(tmp_path / "run"),
                         "--bag", str(bag)])
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert code == 3 and "dia_node: latched stop: tracking deviation" in last, last
    latched_at = float(re.search(r"detected at t = ([0-9.]+) s", last).group(1))
    assert 3.0 < latched_at < 3.7, last                     # the turn-in reaches the patch at 3.0 s
    from agv_bringup import metrics
    figures = metrics.summary(metrics.aligned(metrics.series_from_bag(bag)))
    assert figures["max_cross_track_error_m"] < 0.5, figures["max_cross_track_error_m"]
    assert "off its path" not in last


def test_a_run_that_slides_off_its_path_is_not_called_clean(tmp_path, capsys):
    """The same patch with the stop set off: the vehicle slides metres off its path while every
    command comes in time. The run completes with faults, and the summary says how far off it went."""
    off = tmp_path / "off.yaml"
    off.write_text("dia_node:\n  ros__parameters:\n    deviation_stop_position: 0.0\n    deviation_stop_yaw: 0.0\n")
    code = agv_run.main(["j_turn", "--plant-mu", ICE_PATCH, "--params", str(off), "--no-plot",
                         "--run-dir", str(tmp_path / "run"), "--bag", str(tmp_path / "bag")])
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert code == 3 and "latched" not in last, last
    metres = float(re.search(r"the vehicle went ([0-9.]+) m off its path", last).group(1))
    assert metres > 2.0, last
