"""Manoeuvre library: derivative consistency and each manoeuvre's headline figures."""

import math

import numpy as np
import pytest
from scipy.integrate import cumulative_simpson

from agv_trajectory.manoeuvres import KMH, MANOEUVRES, UnknownManoeuvreError, generate

DT = 1.0 / 400.0


@pytest.fixture(scope="module")
def trajectories():
    return {name: generate(name, DT) for name in MANOEUVRES}


@pytest.mark.parametrize("name", sorted(MANOEUVRES))
def test_integrating_derivatives_reproduces_velocity_and_pose(trajectories, name):
    tr = trajectories[name]
    pose = cumulative_simpson(tr.velocity, x=tr.t, axis=0, initial=0.0) + tr.pose[0]
    np.testing.assert_allclose(pose, tr.pose, rtol=0, atol=1e-6)
    vel = cumulative_simpson(tr.acceleration, x=tr.t, axis=0, initial=0.0) + tr.velocity[0]
    if tr.info.get("non_smooth_yaw"):
        # psi_ddot has steps by design (the report's reference): x, y exact, psi_dot exact up to
        # the quadrature error of four steps of height A (bounded by dt * A per step).
        np.testing.assert_allclose(vel[:, :2], tr.velocity[:, :2], rtol=0, atol=1e-6)
        amp = np.abs(tr.acceleration[:, 2]).max()
        assert np.abs(vel[:, 2] - tr.velocity[:, 2]).max() < 4 * DT * amp
    else:
        np.testing.assert_allclose(vel, tr.velocity, rtol=0, atol=2e-6)


@pytest.mark.parametrize("name", sorted(MANOEUVRES))
def test_accelerations_continuous_and_ends_at_rest(trajectories, name):
    tr = trajectories[name]
    assert np.all(np.isfinite(tr.pose)) and np.all(np.isfinite(tr.acceleration))
    np.testing.assert_allclose(tr.velocity[-1], 0.0, atol=1e-9)
    np.testing.assert_allclose(tr.acceleration[-1], 0.0, atol=1e-6)
    jumps = np.abs(np.diff(tr.acceleration[:, :2], axis=0)).max()
    assert jumps < 0.5, "translational acceleration must be continuous (C2 position)"


def lateral_accel(tr):
    """Acceleration normal to the path [m/s^2] (positive to the left)."""
    v = tr.velocity[:, :2]
    speed = np.hypot(v[:, 0], v[:, 1])
    cross = v[:, 0] * tr.acceleration[:, 1] - v[:, 1] * tr.acceleration[:, 0]
    return np.where(speed > 0.1, cross / np.maximum(speed, 1e-9), 0.0)


def test_j_turn_headlines(trajectories):
    tr = trajectories["j_turn"]
    ay = lateral_accel(tr)
    assert ay.max() == pytest.approx(36.0 / 5.0 * 5.0 / 3.6, rel=0.01)  # v^2/R = 6^2/3.6 = 10 m/s^2
    assert ay.max() == pytest.approx(10.0, rel=0.005)
    assert np.hypot(*tr.velocity[:, :2].T).max() == pytest.approx(21.6 * KMH, rel=1e-6)
    start = np.argmax(ay > 0.01)
    reach90 = np.argmax(ay >= 9.0)
    assert (reach90 - start) * DT == pytest.approx(0.25, abs=0.02)
    # One full circle: heading change 2 pi, back on the x axis.
    assert tr.pose[-1, 2] == pytest.approx(2 * math.pi, abs=1e-6)
    assert abs(tr.pose[-1, 1]) < 1e-6


@pytest.mark.parametrize("name, accel", [("eight_track", 5.0), ("eight_track_25", 12.0)])
def test_eight_track_headlines(trajectories, name, accel):
    tr = trajectories[name]
    ay = lateral_accel(tr)
    assert ay.max() == pytest.approx(accel, rel=0.02)
    assert ay.min() == pytest.approx(-accel, rel=0.02)       # right circle
    assert tr.pose[-1, 2] == pytest.approx(0.0, abs=1e-6)    # left + right circle: heading back
    assert abs(tr.pose[-1, 1]) < 0.01


def test_lane_change_headlines(trajectories):
    for name in ("lane_change", "lane_change_smooth"):
        tr = trajectories[name]
        assert tr.pose[-1, 1] - tr.pose[0, 1] == pytest.approx(3.0, abs=1e-9)
        lateral = (tr.t > 0.5) & (tr.t < 2.5)
        np.testing.assert_allclose(tr.velocity[lateral, 0], 22.0 * KMH)
    smooth, rough = trajectories["lane_change_smooth"], trajectories["lane_change"]
    assert rough.pose[:, 2].max() == pytest.approx(smooth.pose[:, 2].max(), rel=1e-3)
    assert np.abs(np.diff(rough.acceleration[:, 2])).max() > 1.0     # steps in psi_ddot
    assert np.abs(np.diff(smooth.acceleration[:, 2])).max() < 0.1


def test_straight_headlines(trajectories):
    tr = trajectories["straight"]
    assert tr.acceleration[:, 0].max() == pytest.approx(5.0, rel=1e-6)
    jerk = np.diff(tr.acceleration[:, 0]) / DT
    assert np.abs(jerk).max() == pytest.approx(50.0, rel=0.01)
    assert tr.velocity[:, 0].max() == pytest.approx(16.0 * KMH, rel=1e-6)
    assert (tr.acceleration[:, 0] > 4.99).sum() * DT > 0.5   # a plateau of 5 m/s^2


def test_crab_spin_translate(trajectories):
    crab = trajectories["crab"]
    np.testing.assert_allclose(crab.pose[:, 2], 0.0, atol=1e-12)
    np.testing.assert_allclose(crab.pose[:, 0], 0.0, atol=1e-9)
    assert crab.pose[-1, 1] == pytest.approx(6.0, rel=1e-6)
    spin = trajectories["spin"]
    np.testing.assert_allclose(spin.pose[:, :2], 0.0, atol=1e-12)
    assert spin.pose[-1, 2] == pytest.approx(2 * math.pi, abs=1e-6)
    ty = trajectories["translate_and_yaw"]
    np.testing.assert_allclose(ty.pose[:, 1], 0.0, atol=1e-9)
    assert ty.pose[-1, 2] == pytest.approx(2 * math.pi, abs=1e-6)
    assert ty.pose[-1, 0] == pytest.approx(12.0, rel=1e-6)


def test_accel_sweep_and_cornering_ramp(trajectories):
    sweep = trajectories["accel_sweep"]
    assert sweep.acceleration[:, 0].max() == pytest.approx(15.0, rel=1e-6)
    np.testing.assert_allclose(sweep.pose[:, 1:], 0.0, atol=1e-12)
    corner = trajectories["steady_cornering"]
    r = np.hypot(corner.pose[:, 0], corner.pose[:, 1] - 5.0)
    np.testing.assert_allclose(r, 5.0, rtol=1e-6)
    assert lateral_accel(corner).max() > 13.0
    ramp = corner.t < corner.info["ramp_end"]
    assert np.all(np.diff(np.hypot(*corner.velocity[ramp, :2].T)) >= 0.0)


def test_experiment_variants(trajectories):
    assert lateral_accel(trajectories["j_turn_experiment"]).max() == pytest.approx(5.0, rel=0.01)
    assert trajectories["j_turn_experiment"].info["radius"] == 7.2
    assert np.hypot(*trajectories["eight_track_experiment"].velocity[:, :2].T).max() == \
        pytest.approx(16.1 * KMH, rel=1e-6)


def test_unknown_manoeuvre_lists_known():
    with pytest.raises(UnknownManoeuvreError, match="j_turn.*") as err:
        generate("barrel_roll")
    assert "lane_change" in str(err.value) and "barrel_roll" in str(err.value)


def test_shifted_start_pose():
    tr = generate("j_turn").shifted((2.0, -1.0, math.pi / 2))
    np.testing.assert_allclose(tr.pose[0], [2.0, -1.0, math.pi / 2], atol=1e-12)
    v = tr.velocity[np.argmax(np.hypot(*tr.velocity[:, :2].T) > 1.0)]
    assert abs(v[0]) < 1e-6 and v[1] > 0   # now driving along +y
