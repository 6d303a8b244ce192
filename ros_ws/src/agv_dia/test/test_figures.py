"""The report's open-loop DIA figures (section 5.4) as assertions, and the solver's robustness."""

import math

import numpy as np
import pytest

from agv_dia.allocation import AllocationSettings
from agv_dia.offline import run_open_loop
from agv_dia.solver import SolverSettings
from agv_trajectory.manoeuvres import generate

from dia_helpers import TS, constant_speed_reference


def accel_sweep(dia, a_max=15.0, n=3000, speed=8.0):
    t, pose, vel, acc = constant_speed_reference(n, speed)
    cmd = np.column_stack([np.linspace(0.0, a_max, n), np.zeros(n), np.zeros(n)])
    return cmd[:, 0], run_open_loop(dia, t, pose, vel, acc, commands=cmd)


def test_longitudinal_sweep_equal_slips_linear_then_saturating(make_dia):
    a, run = accel_sweep(make_dia())
    k = run.kappa
    assert np.max(k.max(axis=1) - k.min(axis=1)) < 1e-3          # four equal kappa_ref (< 2 % of peak)
    small = a < 3.0                                              # linear at small acceleration
    slope = np.polyfit(a[small], k[small, 0], 1)
    assert np.max(np.abs(np.polyval(slope, a[small]) - k[small, 0])) < 2e-4
    beyond = a > 13.5
    assert 0.055 <= k[beyond, 0].min() and k[beyond, 0].max() <= 0.065
    # The achievable acceleration (model error below 1 %) ends near the tyre limit of 13 m/s^2.
    ok = np.abs(run.model_error[:, 0]) < 0.01 * np.maximum(a, 1.0)
    limit = a[ok].max()
    assert 12.5 < limit < 13.5


def test_steady_cornering_slips_approach_seven_degrees(make_dia):
    tr = generate("steady_cornering", TS)
    run = run_open_loop(make_dia(), tr.t, tr.pose, tr.velocity, tr.acceleration)
    ramp = tr.t < tr.info["ramp_end"]
    ang = np.degrees(np.arctan(run.alpha[ramp]))
    assert ang.max() == pytest.approx(7.0, abs=0.7)
    # Four nearly equal alpha_ref where the request is within adhesion.
    ay = tr.velocity[ramp, 0] ** 2 + tr.velocity[ramp, 1] ** 2
    within = ay / 5.0 < 11.0
    spread = ang[within].max(axis=1) - ang[within].min(axis=1)
    assert spread.max() < 0.5


def errors_after_steer_in(tr, run):
    """Model errors once the wheels have steered into the motion's direction for good (a reference
    that starts from rest in a direction the wheels do not point to cannot be followed until the
    steer servos, rate-limited to 10 rad/s, have turned them: about 0.16 s for the crab's 90 deg)."""
    misaligned = np.nonzero(np.any(np.abs(run.delta - run.delta_ideal) > math.radians(1.0), axis=1))[0]
    start = misaligned[-1] + 1 if misaligned.size else 0
    assert start * TS < 1.0, "steer-in took too long"
    return np.abs(run.model_error[start:]).max(axis=0), np.abs(run.accel_reference).max(axis=0)


@pytest.mark.parametrize("name", ["straight", "crab", "spin"])
def test_single_dof_model_error_below_one_percent(make_dia, name):
    tr = generate(name, TS)
    run = run_open_loop(make_dia(), tr.t, tr.pose, tr.velocity, tr.acceleration)
    err, ref = errors_after_steer_in(tr, run)
    axis = int(np.argmax(ref))
    assert err[axis] < 0.01 * ref[axis]
    assert np.all(err < 0.07)


def test_lane_change_model_errors(make_dia):
    tr = generate("lane_change", TS)
    run = run_open_loop(make_dia(), tr.t, tr.pose, tr.velocity, tr.acceleration)
    ref = np.abs(run.accel_reference).max(axis=0)
    err = np.abs(run.model_error).max(axis=0)
    assert err[0] < 0.05 * ref[1] and err[1] < 0.05 * ref[1]   # p1, p2 within 5 % of the lateral
    assert err[2] < 0.10 * ref[2]


@pytest.mark.parametrize("mu_scale, limit", [(0.5, 6.5), (1.5, 19.5)])
def test_friction_level_scales_the_achievable_acceleration(make_dia, mu_scale, limit):
    """Report fig. 5.2/5.3 trends: the saturation level moves with mu, the peak slip does not, and
    at a given acceleration the slip grows as friction falls."""
    base_a, base = accel_sweep(make_dia(), a_max=1.6 * limit)
    a, run = accel_sweep(make_dia(settings=AllocationSettings(mu_scale=mu_scale)), a_max=1.6 * limit)
    ok = np.abs(run.model_error[:, 0]) < 0.01 * np.maximum(a, 1.0)
    assert a[ok].max() == pytest.approx(limit, rel=0.06)
    beyond = a > 1.1 * limit
    assert 0.055 <= run.kappa[beyond, 0].min() and run.kappa[beyond, 0].max() <= 0.065
    k_at_3 = np.interp(3.0, a, run.kappa[:, 0])
    k_base = np.interp(3.0, base_a, base.kappa[:, 0])
    assert (k_at_3 > k_base) == (mu_scale < 1.0)


def stress_reference(n=1200, speed=6.0):
    """Straight at speed; requests jump to 150 % of the tyre limit in p1, p2 and psi_ddot steps."""
    t, pose, vel, acc = constant_speed_reference(n, speed)
    g_mu = 1.325 * 9.81
    cmd = np.zeros((n, 3))
    cmd[200:400, 0] = 1.5 * g_mu
    cmd[400:600, 1] = -1.5 * g_mu
    cmd[600:800, 2] = 30.0                 # yaw acceleration step well past the limit (~20 rad/s^2)
    cmd[800:900, 2] = -30.0
    cmd[900:1000] = [1.5 * g_mu, 1.5 * g_mu, 20.0]
    return t, pose, vel, acc, cmd


def test_requests_beyond_the_limit_are_safe_with_fallback(make_dia):
    dia = make_dia()
    t, pose, vel, acc, cmd = stress_reference()
    run = run_open_loop(dia, t, pose, vel, acc, commands=cmd)
    st = dia.solver.settings
    assert run.h_increase <= 1e-9                                # h never rises across a step
    assert np.all(np.isfinite(run.kappa)) and np.all(np.isfinite(run.delta))
    assert np.abs(run.kappa).max() <= st.kappa_max + 1e-9
    assert np.abs(run.alpha).max() <= st.alpha_max + 1e-3        # linearised bound, small overshoot
    steer_rate = np.abs(np.diff(run.delta, axis=0)).max() / TS
    assert steer_rate <= st.steer_rate + 1e-6
    assert run.fallback.sum() > 10                               # the fallback is exercised


def test_pure_newton_fails_where_the_fallback_does_not(make_dia):
    t, pose, vel, acc, cmd = stress_reference()
    run = run_open_loop(make_dia(solver=SolverSettings(fallback=False)), t, pose, vel, acc, commands=cmd)
    st = SolverSettings()
    blew_up = (run.h_increase > 0.0 or np.abs(run.kappa).max() > st.kappa_max
               or not np.all(np.isfinite(run.kappa)))
    assert blew_up, "pure Newton should rise in h or leave the slip bounds on these requests"


def test_standstill_first_sample_is_finite(make_dia):
    n = 50
    t = np.arange(n) * TS
    zero = np.zeros((n, 3))
    run = run_open_loop(make_dia(), t, zero, zero, zero)
    assert np.all(np.isfinite(run.omega)) and np.all(run.omega == 0.0)
    np.testing.assert_allclose(run.delta, 0.0)


def test_no_slip_compensation_outputs_ideal_steer_and_zero_slip(make_dia):
    tr = generate("lane_change", TS)
    run = run_open_loop(make_dia(settings=AllocationSettings(slip_compensation=False)), tr.t, tr.pose,
                        tr.velocity, tr.acceleration)
    np.testing.assert_allclose(run.delta, run.delta_ideal)
    np.testing.assert_allclose(run.kappa, 0.0)
    lat_off = run_open_loop(make_dia(settings=AllocationSettings(lateral_compensation=False)), tr.t,
                            tr.pose, tr.velocity, tr.acceleration)
    np.testing.assert_allclose(lat_off.delta, lat_off.delta_ideal)
    assert np.abs(lat_off.kappa).max() > 1e-3


def test_omega_reference_is_rolling_speed_plus_slip(make_dia, model):
    t, pose, vel, acc = constant_speed_reference(40, speed=8.0)
    cmd = np.tile([3.0, 0.0, 0.0], (40, 1))
    run = run_open_loop(make_dia(), t, pose, vel, acc, commands=cmd)
    np.testing.assert_allclose(run.omega[-1], 8.0 * (1 + run.kappa[-1]) / model.wheel_radius, rtol=1e-9)
