"""Kinematics, allocation Jacobian, load transfer and steady cornering against first principles."""

import math

import numpy as np
import pytest
from scipy.optimize import fsolve

from agv_vehicle import LoadTransferFilter, kinematics


def test_static_loads_sum_to_weight(model, params):
    fz = model.quasi_static_loads(0.0, 0.0)
    assert fz.sum() == pytest.approx(params.chassis.mass * params.chassis.gravity, rel=1e-12)
    np.testing.assert_allclose(fz, fz[0])


@pytest.mark.parametrize("ax, ay", [(3.0, 0.0), (-5.0, 0.0), (0.0, 4.0), (2.0, -6.0)])
def test_load_transfer_and_moment_balance(model, params, ax, ay):
    c = params.chassis
    fz = model.quasi_static_loads(ax, ay)
    wheelbase = c.cog_to_front_axle + c.cog_to_rear_axle
    track = c.half_track_front + c.half_track_rear
    assert fz.sum() == pytest.approx(c.mass * c.gravity)
    # Axle load transfer m a h / wheelbase, side transfer m a h / track.
    front_loss = model.fz_static[:2].sum() - fz[:2].sum()
    left_loss = model.fz_static[[0, 2]].sum() - fz[[0, 2]].sum()
    assert front_loss == pytest.approx(c.mass * ax * c.cog_height / wheelbase)
    assert left_loss == pytest.approx(c.mass * ay * c.cog_height / track)
    # Moments about the CoG: the ground forces m*a at height h are balanced by the loads.
    assert np.sum(fz * model.x_w) == pytest.approx(-c.mass * ax * c.cog_height)
    assert np.sum(fz * model.y_w) == pytest.approx(-c.mass * ay * c.cog_height)


def test_loads_floor_at_zero_and_clip(model, params):
    fz = model.quasi_static_loads(30.0, 0.0)
    assert np.all(fz >= 0.0) and fz[0] == 0.0
    mu_g = params.tyre.longitudinal.mu_peak * params.chassis.gravity
    clipped = model.quasi_static_loads(30.0, 0.0, accel_limit=mu_g)
    np.testing.assert_allclose(clipped, model.quasi_static_loads(mu_g, 0.0))
    assert clipped[0] > 0.0


def test_load_transfer_filter_converges_without_overshoot(model, params):
    filt = LoadTransferFilter(model, 1.0 / 400.0)
    history = np.array([filt.step(4.0, -3.0) for _ in range(800)])
    np.testing.assert_allclose(history[-1], model.quasi_static_loads(4.0, -3.0), rtol=1e-6)
    # zeta = 1: each axis approaches its final value monotonically (no overshoot beyond round-off).
    for ax, ay in ((4.0, 0.0), (0.0, -3.0)):
        filt.reset()
        front_left = np.array([filt.step(ax, ay) for _ in range(800)])[:, 0]
        final = model.quasi_static_loads(ax, ay)[0]
        assert np.all(np.diff(front_left) * np.sign(final - front_left[0]) >= -1e-6)
        assert abs(front_left[-1] - final) < 1e-3


def test_corner_velocities_rigid_body(model):
    vcx, vcy = kinematics.corner_velocities(2.0, 0.5, 1.0, model.x_w, model.y_w)
    np.testing.assert_allclose(vcx, 2.0 - model.y_w)
    np.testing.assert_allclose(vcy, 0.5 + model.x_w)


def test_ideal_steer_branch_and_standstill(model):
    # Crab to the left: atan2 gives +90 deg; from a previous angle of -80 deg the nearest branch is
    # -90 deg with the wheel rolling backwards.
    d, back = kinematics.ideal_steer_angles(np.zeros(4), np.ones(4), np.full(4, -math.radians(80)))
    np.testing.assert_allclose(d, -math.pi / 2)
    assert back.all()
    # At rest with no acceleration the previous angle is held; with acceleration it looks ahead.
    prev = np.full(4, 0.3)
    d, back = kinematics.ideal_steer_angles(np.zeros(4), np.zeros(4), prev, np.zeros(4), np.zeros(4))
    np.testing.assert_allclose(d, prev)
    d, _ = kinematics.ideal_steer_angles(np.zeros(4), np.zeros(4), np.zeros(4), np.ones(4), np.ones(4))
    np.testing.assert_allclose(d, math.pi / 4)


def test_slips_safe_at_standstill(model):
    kappa, alpha = kinematics.steady_state_slips(np.zeros(4), np.zeros(4), np.zeros(4), 0.26, 0.5)
    assert np.all(np.isfinite(kappa)) and np.all(np.isfinite(alpha))
    kappa, alpha = kinematics.steady_state_slips(np.full(4, 2.0 / 0.26 * 1.05), np.full(4, 2.0),
                                                 np.full(4, -0.1), 0.26, 0.5)
    np.testing.assert_allclose(kappa, 0.05)
    np.testing.assert_allclose(alpha, 0.05)


def test_lateral_slip_from_steer_is_tan_of_slip_angle(model):
    vcx, vcy = np.full(4, 5.0), np.full(4, 1.0)
    delta = np.array([0.1, 0.3, -0.2, 0.25])
    alpha = model.allocation_forces(np.zeros(4), delta, vcx, vcy, model.fz_static).alpha
    np.testing.assert_allclose(alpha, np.tan(delta - math.atan2(1.0, 5.0)))


def _numerical_jacobian(model, z, vcx, vcy, fz, h=1e-6):
    cols = []
    for i in range(8):
        dz = np.zeros(8)
        dz[i] = h
        fp = model.allocation_forces(z[:4] + dz[:4], z[4:] + dz[4:], vcx, vcy, fz, 0.95).force
        fm = model.allocation_forces(z[:4] - dz[:4], z[4:] - dz[4:], vcx, vcy, fz, 0.95).force
        cols.append((fp - fm) / (2 * h))
    return np.array(cols).T


@pytest.mark.parametrize("seed", range(6))
def test_allocation_jacobian_matches_finite_differences(model, seed):
    rng = np.random.default_rng(seed)
    vx, vy, r = rng.uniform(-8, 8), rng.uniform(-3, 3), rng.uniform(-1.5, 1.5)
    vcx, vcy = kinematics.corner_velocities(vx, vy, r, model.x_w, model.y_w)
    delta_ideal = np.arctan2(vcy, vcx)
    z = np.concatenate([rng.uniform(-0.15, 0.15, 4), delta_ideal + rng.uniform(-0.2, 0.2, 4)])
    fz = rng.uniform(500, 1800, 4)
    a = model.allocation_forces(z[:4], z[4:], vcx, vcy, fz, 0.95)
    num = _numerical_jacobian(model, z, vcx, vcy, fz)
    scale = np.maximum(np.abs(num), 1e-3 * np.abs(num).max())
    assert np.max(np.abs(a.jacobian - num) / scale) < 1e-6


def test_body_forces_rotate_by_steer(model):
    fxb, fyb = model.body_forces(np.array([100.0]), np.array([0.0]), np.array([math.pi / 2]))
    np.testing.assert_allclose([fxb[0], fyb[0]], [0.0, 100.0], atol=1e-12)


def test_steady_cornering_five_metres_six_mps(model, params):
    """Slips found by a root-finder give sum Fy = m v^2 / R, zero Fx and zero yaw moment."""
    v, radius = 6.0, 5.0
    m = params.chassis.mass
    r = v / radius
    vcx, vcy = kinematics.corner_velocities(v, 0.0, r, model.x_w, model.y_w)
    delta_ideal = np.arctan2(vcy, vcx)
    fz = model.quasi_static_loads(0.0, v * v / radius)

    def residual(u):
        kappa = np.full(4, u[0])
        delta = delta_ideal + np.array([u[1], u[1], u[2], u[2]])
        fxt, fyt, mz = model.allocation_forces(kappa, delta, vcx, vcy, fz).force
        return [fxt / 1000.0, (fyt - m * v * v / radius) / 1000.0, mz / 1000.0]

    sol, info, ok, msg = fsolve(residual, [0.0, 0.05, 0.05], full_output=True, xtol=1e-12)
    assert ok == 1, msg
    fxt, fyt, mz = model.allocation_forces(
        np.full(4, sol[0]), delta_ideal + np.array([sol[1], sol[1], sol[2], sol[2]]), vcx, vcy, fz).force
    assert fyt == pytest.approx(m * v * v / radius, rel=1e-6)
    assert abs(fxt) < 1e-3 and abs(mz) < 1e-3
    # 7.2 m/s^2 of 13 m/s^2: slip angles well inside the linear-to-peak range, both axes alike.
    assert 0.02 < sol[1] < math.radians(7) and 0.02 < sol[2] < math.radians(7)
    vx_dot, vy_dot, r_dot = model.body_accelerations(v, 0.0, r, fxt, fyt, mz)
    assert abs(vx_dot) < 1e-5 and abs(vy_dot) < 1e-5 and abs(r_dot) < 1e-5


def test_non_finite_state_is_named(model):
    with pytest.raises(ValueError, match="corner velocity x"):
        model.allocation_forces(np.zeros(4), np.zeros(4), np.array([np.nan, 1, 1, 1]), np.zeros(4),
                                model.fz_static)


def test_wheel_friction_takes_one_scale_one_per_axle_or_one_per_wheel():
    """Wheels 1L, 1R are on axle 1, 2L, 2R on axle 2; the result is a new array each time."""
    from agv_vehicle import wheel_friction
    np.testing.assert_array_equal(wheel_friction(0.7), [0.7] * 4)
    np.testing.assert_array_equal(wheel_friction((1.0, 0.6)), [1.0, 1.0, 0.6, 0.6])
    per_wheel = np.array([0.9, 0.8, 0.7, 0.6])
    out = wheel_friction(per_wheel)
    np.testing.assert_array_equal(out, per_wheel)
    out[0] = 0.1
    assert per_wheel[0] == 0.9
    with pytest.raises(ValueError, match="one per axle or one per wheel"):
        wheel_friction([1.0, 0.9, 0.8])
