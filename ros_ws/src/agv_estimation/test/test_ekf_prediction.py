"""The EKF's prediction step against first principles: its Jacobian against finite differences, its
dead reckoning on an exactly known motion (second order in the sample time, so the estimate neither
lags nor leads the vehicle by a share of a sample at any rate), and the derivative filters that
feed the slip-aware encoder model (a ramp's rate exactly, sample noise that does not grow with the
rate)."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from agv_estimation import _kernels
from agv_estimation._kernels import BG, N, PSI, R, VX, VY, X, Y
from agv_estimation.ekf import DerivativeFilter, EkfSettings, PlanarEkf
from agv_vehicle import VehicleModel, load_vehicle_params


def propagated(x, dt, rate, ax, ay):
    xn, f = np.empty(N), np.empty((N, N))
    _kernels.propagate(x, dt, rate, ax, ay, xn, f)
    return xn, f


@pytest.mark.parametrize("seed", range(5))
def test_the_prediction_jacobian_is_the_derivative_of_the_step(seed):
    rng = np.random.default_rng(seed)
    x = np.array([rng.normal(0, 3), rng.normal(0, 3), rng.uniform(-3, 3), rng.normal(4, 2), rng.normal(0, 1),
                  rng.normal(0, 1), rng.normal(0, 0.01)])
    dt, rate, ax, ay = 0.01, rng.normal(0, 1.5), rng.normal(0, 5), rng.normal(0, 5)
    _, f = propagated(x, dt, rate, ax, ay)
    eps = 1e-6
    for j in range(N):
        e = np.zeros(N)
        e[j] = eps
        column = (propagated(x + e, dt, rate, ax, ay)[0] - propagated(x - e, dt, rate, ax, ay)[0]) / (2 * eps)
        np.testing.assert_allclose(f[:, j], column, atol=1e-8, err_msg=f"column {j}")
    assert np.all(f[:, R] == np.eye(N)[:, R])     # the yaw-rate state does not enter: the gyro is the input


def body_motion(t):
    """An exactly known planar motion: body velocity, yaw rate and their rates at time t."""
    vx, vy, r = 5.0 + math.sin(t), 0.3 * math.sin(2.0 * t), 0.8 * math.sin(1.5 * t)
    dvx, dvy = math.cos(t), 0.6 * math.cos(2.0 * t)
    return vx, vy, r, dvx, dvy


def true_state(t_end):
    def rhs(t, s):
        vx, vy, r, _, _ = body_motion(t)
        psi = s[2]
        return [math.cos(psi) * vx - math.sin(psi) * vy, math.sin(psi) * vx + math.cos(psi) * vy, r]
    sol = solve_ivp(rhs, (0.0, t_end), [0.0, 0.0, 0.0], rtol=1e-11, atol=1e-12)
    vx, vy, r, _, _ = body_motion(t_end)
    return np.array([*sol.y[:, -1], vx, vy, r])


def dead_reckoning_error(rate, t_end=2.0):
    """Position and velocity error after ``t_end`` of prediction alone with the exact IMU."""
    ts = 1.0 / rate
    ekf = PlanarEkf(EkfSettings(), VehicleModel(load_vehicle_params()), ts)
    vx, vy, r, _, _ = body_motion(0.0)
    ekf.reset(np.array([0.0, 0.0, 0.0, vx, vy, r, 0.0]))
    ekf.time = 0.0
    for k in range(0, int(round(t_end * rate)) + 1):
        t = k * ts
        vx, vy, r, dvx, dvy = body_motion(t)
        ekf.predict(t, r, [dvx - r * vy, dvy + r * vx])   # body-frame inertial acceleration
    truth = true_state(t_end)
    return (float(np.hypot(*(ekf.x[[X, Y]] - truth[:2]))), abs(ekf.x[PSI] - truth[2]),
            float(np.hypot(*(ekf.x[[VX, VY]] - truth[3:5]))))


def test_dead_reckoning_is_second_order_in_the_sample_time():
    """Halving the sample time quarters the error (an Euler step only halves it): measured position
    error 0.14 / 0.035 / 0.0088 mm after 2 s at 200 / 400 / 800 Hz."""
    errors = {rate: dead_reckoning_error(rate) for rate in (200.0, 400.0, 800.0)}
    for slow, fast in ((200.0, 400.0), (400.0, 800.0)):
        for what, e_slow, e_fast in zip(("position", "heading", "velocity"), errors[slow], errors[fast]):
            assert e_slow / e_fast > 3.0, (what, slow, e_slow, fast, e_fast)
    assert errors[400.0][0] < 1e-4, errors


def test_the_derivative_filter_follows_a_ramp_with_its_lag():
    f = DerivativeFilter(100.0, 1)
    slope, dt = 3.0, 1.0 / 400.0
    for k in range(1, 801):
        value, rate = f.step([slope * k * dt], dt)
    # Each sample is held over the step that ends at it (a staircase half a sample ahead of the
    # ramp): the value lags by 2 / bandwidth less half a sample, the rate is within 1 % of the slope
    # at the sample instants (0.52 % at 400 Hz).
    lag = 2.0 / 100.0 - 0.5 * dt
    assert rate[0] == pytest.approx(slope, rel=1e-2)
    assert value[0] == pytest.approx(slope * (800 * dt - lag), abs=0.05 * slope * dt)


def test_the_derivative_filter_noise_does_not_grow_with_the_rate():
    """White noise of one standard deviation per sample (as the simulator's sensors have): the
    filtered rate's spread falls as the rate rises; a difference quotient's rises."""
    spread, quotient = {}, {}
    for rate in (200.0, 400.0, 800.0):
        rng = np.random.default_rng(1)
        u = rng.normal(0.0, 0.005, int(20 * rate))
        f = DerivativeFilter(100.0, 1)
        rates = np.array([f.step([u[k]], 1.0 / rate)[1][0] for k in range(len(u))])
        spread[rate] = rates[int(rate):].std()
        quotient[rate] = (np.diff(u) * rate).std()
    assert spread[200.0] > spread[400.0] > spread[800.0], spread
    assert quotient[200.0] < quotient[400.0] < quotient[800.0], quotient


def test_a_snapshot_holds_its_own_copy_of_the_derivative_filters():
    ekf = PlanarEkf(EkfSettings(), VehicleModel(load_vehicle_params()), 1.0 / 400.0)
    for k in range(1, 41):
        ekf.predict(k / 400.0, 0.5, [1.0, 2.0])
    snap = ekf.snapshot()
    jerk, r_dot = ekf.jerk, ekf.r_dot
    for k in range(41, 81):
        ekf.predict(k / 400.0, -0.5, [-1.0, 0.0])
    ekf.restore(snap)
    ekf.predict(41 / 400.0, -0.5, [-1.0, 0.0])
    other = PlanarEkf(EkfSettings(), VehicleModel(load_vehicle_params()), 1.0 / 400.0)
    for k in range(1, 41):
        other.predict(k / 400.0, 0.5, [1.0, 2.0])
    assert (other.jerk, other.r_dot) == (jerk, r_dot)
    other.predict(41 / 400.0, -0.5, [-1.0, 0.0])
    assert (ekf.jerk, ekf.r_dot) == (other.jerk, other.r_dot)
    np.testing.assert_array_equal(ekf.x, other.x)


def test_an_acceleration_filter_of_zero_is_refused():
    with pytest.raises(ValueError, match="accel_filter"):
        EkfSettings(accel_filter=0.0)


@pytest.mark.parametrize("dt", [1e-4, 2.5e-3, 0.05, 1e9])
def test_the_derivative_filter_step_is_the_exact_discretisation(dt):
    """Its closed-form transition against the matrix exponential of the continuous filter, for
    held inputs (a gap of any length, even one of a stamp from another clock, is a finite step)."""
    from scipy.linalg import expm
    w = 100.0
    a = np.array([[0.0, 1.0], [-w * w, -2.0 * w]])
    b = np.array([0.0, w * w])
    augmented = np.zeros((3, 3))
    augmented[:2, :2], augmented[:2, 2] = a * dt, b * dt
    exact = expm(augmented)
    f = DerivativeFilter(w, 1)
    f.value, f.rate = [0.3], [-2.0]
    value, rate = f.step([1.5], dt)
    expected = exact[:2, :2] @ [0.3, -2.0] + exact[:2, 2] * 1.5
    np.testing.assert_allclose([value[0], rate[0]], expected, rtol=1e-9, atol=1e-12)
