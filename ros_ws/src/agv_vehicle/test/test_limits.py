"""The plausibility bounds the nodes check their inputs against: a value past its bound, or a NaN,
is named with its bound; a plausible sample gives None."""

import math

import numpy as np

from agv_vehicle import PlausibilityLimits, load_vehicle_params

LIMITS = PlausibilityLimits.from_params(load_vehicle_params())


def test_the_largest_magnitude_past_its_bound_is_named():
    bound = LIMITS.wheel_speed
    omega = np.array([0.5, -1.2, 0.1, 0.0]) * bound
    why = LIMITS.joint_violation(omega, np.zeros(4), np.zeros(4))
    assert why == f"wheel speed {1.2 * bound:.4g} rad/s beyond the plausible {bound:.4g} rad/s"
    assert LIMITS.joint_violation(0.99 * omega / 1.2, np.zeros(4), np.zeros(4)) is None
    assert LIMITS.joint_violation(np.full(4, bound), np.zeros(4), np.zeros(4)) is None     # on the bound


def test_the_checks_are_taken_in_order():
    delta = np.full(4, LIMITS.steer_angle * 1.5)
    rate = np.full(4, LIMITS.steer_rate * 3.0)
    assert LIMITS.joint_violation(np.zeros(4), delta, rate).startswith("steer angle ")
    assert LIMITS.joint_violation(np.zeros(4), np.zeros(4), rate).startswith("steer rate ")


def test_a_nan_is_never_plausible():
    omega = np.array([1.0, math.nan, 2.0, 1.0])
    assert LIMITS.joint_violation(omega, np.zeros(4), np.zeros(4)) == \
        f"wheel speed nan rad/s beyond the plausible {LIMITS.wheel_speed:.4g} rad/s"
    assert LIMITS.beyond("gyro z", math.nan, LIMITS.yaw_rate, "rad/s") is not None
    assert LIMITS.beyond("gyro z", -0.5 * LIMITS.yaw_rate, LIMITS.yaw_rate, "rad/s") is None
    assert LIMITS.peak_violation((("kappa", [0.1, -math.inf], LIMITS.kappa, ""),)) == \
        f"kappa inf  beyond the plausible {LIMITS.kappa:.4g} "
