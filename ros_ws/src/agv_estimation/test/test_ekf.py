"""EKF on simulated closed-loop data with the plant's default noise: accuracy, consistency (NEES),
magnet outage, outlier gating, bad input and divergence reset."""

import math

import numpy as np
import pytest
from scipy.stats import chi2

from agv_bringup.closed_loop import ClosedLoop, LoopConfig
from agv_estimation.ekf import EkfSettings, PlanarEkf
from agv_trajectory.manoeuvres import generate
from agv_vehicle import VehicleModel, load_vehicle_params


def wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


@pytest.fixture(scope="module", params=["j_turn", "eight_track"])
def run(request):
    loop = ClosedLoop(generate(request.param))
    return request.param, loop, loop.run()


def test_accuracy_and_consistency(run):
    name, loop, log = run
    pos = np.hypot(*(log["est_pose"][:, :2] - log["truth_pose"][:, :2]).T)
    yaw = np.degrees(wrap(log["est_pose"][:, 2] - log["truth_pose"][:, 2]))
    assert np.sqrt(np.mean(pos ** 2)) < 0.01, name
    assert np.sqrt(np.mean(yaw ** 2)) < 0.2, name
    lo, hi = chi2.ppf(0.025, 6), chi2.ppf(0.975, 6)
    inside = np.mean((log["nees"] > lo) & (log["nees"] < hi))
    assert inside >= 0.90, f"{name}: NEES inside the 95 % bounds for {100 * inside:.1f} % of samples"


def test_one_second_magnet_outage():
    tr = generate("eight_track")
    t0 = 6.0
    loop = ClosedLoop(tr, LoopConfig(magnet_outage=(t0, t0 + 1.0)))
    log = loop.run()
    t = log["t"]
    err = np.hypot(*(log["est_pose"][:, :2] - log["truth_pose"][:, :2]).T)
    during = (t >= t0) & (t < t0 + 1.0)
    assert err[during].max() < 0.05
    std = log["est_std"][:, 0]
    assert std[during][-1] > 3 * std[t < t0][-1]          # covariance grows while dead reckoning
    after = (t >= t0 + 1.5) & (t < t0 + 3.0)               # recovered within 0.5 s
    before = (t >= t0 - 1.5) & (t < t0)
    assert err[after].max() < 3 * max(err[before].max(), 0.005)


def test_outlier_fixes_are_gated_and_counted():
    loop = ClosedLoop(generate("j_turn"), LoopConfig(magnet_outlier_every=25))
    log = loop.run()
    assert loop.outliers > 20
    assert loop.ekf.counters.magnet_gated >= loop.outliers
    err = np.hypot(*(log["est_pose"][:, :2] - log["truth_pose"][:, :2]).T)
    assert err.max() < 0.05


@pytest.fixture
def ekf():
    model = VehicleModel(load_vehicle_params())
    return PlanarEkf(EkfSettings(), model, 1 / 400)


def test_divergence_resets_instead_of_publishing_garbage(ekf):
    ekf.P[0, 0] = 1e6
    reason = ekf.check_health()
    assert reason and "blew up" in reason and ekf.counters.resets == 1
    assert ekf.P[0, 0] < 10
    ekf.x[3] = np.nan
    assert "non-finite" in ekf.check_health()
    assert np.all(np.isfinite(ekf.x))


def test_late_fix_uses_the_state_of_its_stamp(ekf):
    x0 = np.zeros(7)
    x0[3] = 2.0
    ekf.reset(x0)
    for k in range(1, 11):
        ekf.predict(k / 400, 0.0, [0.0, 0.0])
    # A fix stamped 5 samples ago says where the vehicle was then: consistent, so no big jump.
    t_fix = 5 / 400
    x_before = ekf.x[0]
    assert ekf.update_magnet(t_fix, [2.0 * t_fix, 0.0, 0.0]) == "late"
    assert abs(ekf.x[0] - x_before) < 1e-3
    assert ekf.update_magnet(-1.0, [0.0, 0.0, 0.0]) == "too old"


def test_dead_reckoning_covariance_grows(ekf):
    ekf.reset(np.zeros(7))
    p0 = ekf.P[0, 0]
    for k in range(1, 401):
        ekf.predict(k / 400, 0.0, [0.0, 0.0])
    assert ekf.P[0, 0] > p0
    assert math.isinf(ekf.fix_outage())
