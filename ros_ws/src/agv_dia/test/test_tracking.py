"""Tracking controller: gains from bandwidth, error in the path frame, saturation, open loop, and
convergence of the closed loop on a double-integrator plant."""

import math

import numpy as np
import pytest

from agv_dia.tracking import PathFrame, TrackingController, TrackingSettings


def test_gains_follow_the_bandwidth():
    c = TrackingController(TrackingSettings(bandwidth_translation=2.0, bandwidth_yaw=0.5), (13, 13, 20), 1 / 400)
    wn = 2 * math.pi * np.array([2.0, 2.0, 0.5])
    np.testing.assert_allclose(c.kp, wn ** 2)
    np.testing.assert_allclose(c.kd, 2 * wn)


def test_error_in_path_frame_and_yaw_wrap():
    c = TrackingController(TrackingSettings(), (13, 13, 20), 1 / 400)
    out = c.command(math.pi / 2, [0.0, 1.0, math.pi - 0.01], [0, 1, 0], [0, 0, 0], [0.0, 0.0, -math.pi + 0.01],
                    [0, 1, 0])
    np.testing.assert_allclose(out.error[:2], [1.0, 0.0], atol=1e-12)   # 1 m ahead along the path
    assert out.error[2] == pytest.approx(-0.02)                           # wrapped, not 2 pi - 0.02


def test_saturation_and_open_loop():
    c = TrackingController(TrackingSettings(saturation=1.2), (13, 13, 20), 1 / 400)
    out = c.command(0.0, [10.0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0])
    assert out.saturated and out.command[0] == pytest.approx(1.2 * 13)
    ol = TrackingController(TrackingSettings(closed_loop=False), (13, 13, 20), 1 / 400)
    out = ol.command(0.0, [10.0, 0, 0], [0, 0, 0], [1.0, 2.0, 3.0], [0, 0, 0], [0, 0, 0])
    np.testing.assert_allclose(out.command, [1.0, 2.0, 3.0])


def test_closed_loop_settles_an_initial_error_at_the_bandwidth():
    """Double integrator x'' = U from a 0.2 m offset: critically damped at 2 Hz, settled in ~0.5 s."""
    ts = 1 / 400
    c = TrackingController(TrackingSettings(), (13, 13, 20), ts)
    x, v = np.array([0.2, -0.1, 0.05]), np.zeros(3)
    for _ in range(int(1.0 / ts)):
        u = c.command(0.0, [0, 0, 0], [0, 0, 0], [0, 0, 0], x, v).command
        v = v + u * ts
        x = x + v * ts
    assert np.all(np.abs(x[:2]) < 0.2 * 0.01)   # within 1 % after 1 s at 2 Hz
    assert abs(x[2]) < 0.05 * 0.5               # yaw at 1 Hz


def test_path_frame_holds_and_looks_ahead():
    f = PathFrame()
    assert f.update(0.3, [0, 0, 0], [0, 0, 0]) == pytest.approx(0.3)        # initial: reference yaw
    assert f.update(0.3, [0, 0, 0], [0, 1.0, 0]) == pytest.approx(math.pi / 2)  # from acceleration
    assert f.update(0.3, [0, 0, 0], [0, 0, 0]) == pytest.approx(math.pi / 2)    # held
    assert f.update(0.3, [-1, -1e-9, 0], [0, 0, 0]) == pytest.approx(math.pi, abs=1e-6)  # unwrapped
    assert f.update(0.3, [-1, -0.1, 0], [0, 0, 0]) > math.pi
