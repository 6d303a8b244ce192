"""Tracking controller: gains from bandwidth, error in the path frame, the envelope's priorities,
open loop, and convergence of the closed loop on a double-integrator plant."""

import math

import numpy as np
import pytest

from agv_dia.tracking import PathFrame, TrackingController, TrackingSettings
from agv_vehicle import VehicleModel, load_vehicle_params
from agv_vehicle.envelope import ForceEnvelope

MODEL = VehicleModel(load_vehicle_params())
ENVELOPE = ForceEnvelope(MODEL)
LOADS = MODEL.fz_static


def test_gains_follow_the_bandwidth():
    c = TrackingController(TrackingSettings(bandwidth_translation=2.0, bandwidth_yaw=0.5), ENVELOPE, 1 / 400)
    wn = 2 * math.pi * np.array([2.0, 2.0, 0.5])
    np.testing.assert_allclose(c.kp, wn ** 2)
    np.testing.assert_allclose(c.kd, 2 * wn)


def test_error_in_path_frame_and_yaw_wrap():
    c = TrackingController(TrackingSettings(), ENVELOPE, 1 / 400)
    out = c.command(math.pi / 2, [0.0, 1.0, math.pi - 0.01], [0, 1, 0], [0, 0, 0], [0.0, 0.0, -math.pi + 0.01],
                    [0, 1, 0], LOADS)
    np.testing.assert_allclose(out.error[:2], [1.0, 0.0], atol=1e-12)   # 1 m ahead along the path
    assert out.error[2] == pytest.approx(-0.02)                           # wrapped, not 2 pi - 0.02


def test_the_preview_leads_the_cross_track_and_yaw_feedforward_only():
    """Path along world y (theta = pi/2): the along-track feedforward is the current acceleration's
    (the drives are fast), the cross-track and the yaw ones the preview's (the steer servo and the
    tyres' relaxation lag them); without a preview all three are the current ones."""
    c = TrackingController(TrackingSettings(closed_loop=False), ENVELOPE, 1 / 400)
    now, ahead = np.array([-1.0, 2.0, 0.5]), np.array([-3.0, 4.0, 1.5])
    out = c.command(math.pi / 2, [0, 0, 0], [0, 0, 0], now, [0, 0, 0], [0, 0, 0], LOADS, ahead)
    np.testing.assert_allclose(out.accel_reference, [2.0, 3.0, 1.5], atol=1e-12)
    plain = c.command(math.pi / 2, [0, 0, 0], [0, 0, 0], now, [0, 0, 0], [0, 0, 0], LOADS)
    np.testing.assert_allclose(plain.accel_reference, [2.0, 1.0, 0.5], atol=1e-12)


def test_envelope_limits_the_command_and_open_loop_passes_the_reference():
    """A 10 m error along the path asks 1580 m/s^2: the command is the tyres' mu g at the
    utilisation (at rest the drives allow their torque, more than the tyres); on a floor of half the
    friction, half of it. Open loop passes the reference acceleration when it fits."""
    c = TrackingController(TrackingSettings(envelope_utilisation=1.0), ENVELOPE, 1 / 400)
    a_max = MODEL.params.tyre.longitudinal.mu_peak * MODEL.gravity
    out = c.command(0.0, [10.0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], LOADS)
    assert out.saturated and out.command[0] == pytest.approx(a_max)
    assert out.achieved[0] == pytest.approx(a_max / (c.kp[0] * 10.0)) and out.achieved[1:].tolist() == [1, 1]
    c.scale_limits(0.5)
    out = c.command(0.0, [10.0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], LOADS)
    assert out.command[0] == pytest.approx(0.5 * a_max)
    ol = TrackingController(TrackingSettings(closed_loop=False), ENVELOPE, 1 / 400)
    out = ol.command(0.0, [10.0, 0, 0], [0, 0, 0], [1.0, 2.0, 3.0], [0, 0, 0], [0, 0, 0], LOADS)
    np.testing.assert_allclose(out.command, [1.0, 2.0, 3.0])
    assert not out.saturated


def test_closed_loop_settles_an_initial_error_at_the_bandwidth():
    """Double integrator x'' = U from a 0.2 m offset: critically damped at 2 Hz, settled in ~0.5 s."""
    ts = 1 / 400
    c = TrackingController(TrackingSettings(), ENVELOPE, ts)
    x, v = np.array([0.2, -0.1, 0.05]), np.zeros(3)
    for _ in range(int(1.0 / ts)):
        u = c.command(0.0, [0, 0, 0], [0, 0, 0], [0, 0, 0], x, v, LOADS).command
        v = v + u * ts
        x = x + v * ts
    assert np.all(np.abs(x[:2]) < 0.2 * 0.01)   # within 1 % after 1 s at 2 Hz
    assert abs(x[2]) < 0.05 * 0.5               # yaw at 4 Hz (settled well within 0.5 % too)


def test_path_frame_holds_and_looks_ahead():
    f = PathFrame()
    assert f.update(0.3, [0, 0, 0], [0, 0, 0]) == pytest.approx(0.3)        # initial: reference yaw
    assert f.update(0.3, [0, 0, 0], [0, 1.0, 0]) == pytest.approx(math.pi / 2)  # from acceleration
    assert f.update(0.3, [0, 0, 0], [0, 0, 0]) == pytest.approx(math.pi / 2)    # held
    assert f.update(0.3, [-1, -1e-9, 0], [0, 0, 0]) == pytest.approx(math.pi, abs=1e-6)  # unwrapped
    assert f.update(0.3, [-1, -0.1, 0], [0, 0, 0]) > math.pi


def test_the_integral_does_not_wind_up_while_the_envelope_cuts_the_command():
    """Anti-windup: a 10 m error asks far more than the tyres give, so the integral holds; a
    0.01 m error is inside the envelope and integrates e * Ts each sample."""
    c = TrackingController(TrackingSettings(integral_bandwidth=0.5), ENVELOPE, 1 / 400)
    for _ in range(100):
        out = c.command(0.0, [10.0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], LOADS)
        assert out.saturated
    np.testing.assert_array_equal(c.integral, np.zeros(3))
    for _ in range(100):
        out = c.command(0.0, [0.01, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], LOADS)
        assert not out.saturated
    np.testing.assert_allclose(c.integral, [100 * 0.01 / 400, 0.0, 0.0], rtol=1e-12)
