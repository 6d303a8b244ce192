"""The path-deviation stop (agv_dia.deviation), without ROS: when it latches, what does not trip it,
what releases it."""

import math

import numpy as np
import pytest

from agv_dia.deviation import Deviation, DeviationLimits, DeviationStop
from agv_dia.tracking import tracking_error

TS = 1.0 / 400.0
LIMITS = DeviationLimits(position=0.5, yaw=math.radians(10.0), persistence=0.02)


def ns(k, ts=TS):
    return int(round(k * ts * 1e9))


def test_a_deviation_latches_after_its_persistence_and_names_the_limit():
    """0.02 s at 400 Hz is 8 samples: 7 beyond and one back inside do not latch, 8 in a row do."""
    stop = DeviationStop(LIMITS, TS)
    assert stop.samples_to_latch == 8
    for k in range(7):
        assert not stop.update(ns(k), [0.3, 0.45, 0.0])          # 0.54 m from the reference
    assert not stop.update(ns(7), [0.3, 0.3, 0.0])               # back inside: the count restarts
    for k in range(8, 15):
        assert not stop.update(ns(k), [0.0, -0.6, 0.0])
    assert stop.update(ns(15), [0.0, -0.6, 0.0])
    assert stop.latched and stop.latched_at_ns == ns(15) and stop.latches == 1
    assert "position 0.600 m off the reference (limit 0.500 m)" in stop.cause


def test_the_persistence_is_in_seconds_at_any_rate():
    assert DeviationStop(LIMITS, 1.0 / 800.0).samples_to_latch == 16
    assert DeviationStop(LIMITS, 1.0 / 200.0).samples_to_latch == 4
    # a persistence shorter than a sample: the first sample beyond latches
    assert DeviationStop(DeviationLimits(persistence=0.0), TS).samples_to_latch == 1


def test_the_yaw_limit_acts_on_the_wrapped_heading_error():
    """A heading of 359 deg against a reference of 1 deg is 2 deg off, not 358."""
    stop = DeviationStop(LIMITS, TS)
    error = tracking_error(0.0, (0.0, 0.0, math.radians(1.0)), (0.0, 0.0, math.radians(359.0)))
    assert error[2] == pytest.approx(math.radians(2.0))
    for k in range(50):
        assert not stop.update(ns(k), error)
    spun = tracking_error(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, math.radians(-12.0)))
    for k in range(50, 58):
        stop.update(ns(k), spun)
    assert stop.latched and "yaw 12 deg off the reference (limit 10 deg)" in stop.cause


def test_the_tracking_error_is_the_position_in_the_path_frame():
    """The reference 0.3 m ahead and 0.4 m left of the estimate along a path at 90 deg: e_p1 0.3,
    e_p2 0.4 and the deviation 0.5 m, whatever the frame."""
    theta = math.pi / 2
    error = tracking_error(theta, (10.0 - 0.4, 20.3, 0.0), (10.0, 20.0, 0.0))
    np.testing.assert_allclose(error[:2], [0.3, 0.4], atol=1e-12)
    assert Deviation.of(error).position == pytest.approx(0.5)


def test_one_sample_beyond_from_a_jumping_estimate_does_not_latch():
    stop = DeviationStop(LIMITS, TS)
    for k in range(400):
        error = [2.0, 0.0, 0.0] if k % 50 == 0 else [0.01, 0.0, 0.001]
        assert not stop.update(ns(k), error)
    assert stop.worst.position == pytest.approx(2.0)


def test_a_latched_stop_holds_when_the_error_comes_back():
    stop = DeviationStop(LIMITS, TS)
    for k in range(8):
        stop.update(ns(k), [0.0, 0.0, 0.5])
    assert stop.latched
    for k in range(8, 100):
        assert stop.update(ns(k), [0.0, 0.0, 0.0])
    assert stop.latched_at_ns == ns(7)


def test_a_reset_needs_the_vehicle_at_rest_and_within_the_limits():
    stop = DeviationStop(LIMITS, TS)
    for k in range(8):
        stop.update(ns(k), [1.0, 0.0, 0.0])
    done, why = stop.reset([0.0, 0.0, 0.0], speed=0.8, yaw_rate=0.0)
    assert not done and "not at rest" in why and stop.latched
    done, why = stop.reset([0.0, 0.0, 0.0], speed=0.0, yaw_rate=0.2)
    assert not done and "not at rest" in why
    done, why = stop.reset([1.0, 0.0, 0.0], speed=0.0, yaw_rate=0.0)
    assert not done and "still position 1.000 m" in why and stop.latched
    done, why = stop.reset([0.1, 0.0, 0.0], speed=0.01, yaw_rate=0.01)
    assert done and "released" in why and not stop.latched
    # watched again from the next sample, and counted again
    for k in range(8, 16):
        stop.update(ns(k), [1.0, 0.0, 0.0])
    assert stop.latched and stop.latches == 2


def test_a_not_finite_error_counts_as_beyond():
    stop = DeviationStop(LIMITS, TS)
    for k in range(8):
        stop.update(ns(k), [float("nan"), 0.0, 0.0])
    assert stop.latched and "not finite" in stop.cause
    assert not stop.reset([float("nan"), 0.0, 0.0], speed=0.0, yaw_rate=0.0)[0]
    assert not stop.reset([0.0, 0.0, 0.0], speed=float("nan"), yaw_rate=0.0)[0]


def test_limits_of_zero_watch_nothing_and_bad_limits_are_refused():
    stop = DeviationStop(DeviationLimits(position=0.0, yaw=0.0), TS)
    for k in range(100):
        assert not stop.update(ns(k), [50.0, 50.0, 3.0])
    only_yaw = DeviationStop(DeviationLimits(position=0.0), TS)
    for k in range(8):
        only_yaw.update(ns(k), [50.0, 0.0, 0.0])
    assert not only_yaw.latched
    for bad in (dict(position=-1.0), dict(yaw=float("nan")), dict(persistence=float("inf"))):
        with pytest.raises(ValueError):
            DeviationLimits(**bad)
    with pytest.raises(ValueError):
        DeviationStop(LIMITS, 0.0)
