"""Servo design verified in the frequency and time domain (report section 6.1; docs/model.md, section 8)."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from agv_plant_sim.plant import Plant
from agv_servos.design import (bandwidth_hz, design_drive, design_steer, drive_closed_loop, drive_plant,
                               freq_response, frequency_grid, steer_closed_loop, steer_plant)
from agv_servos.servo import ServoBank, ServoSettings, nearest_reachable
from agv_vehicle import VehicleModel, load_vehicle_params

TS = 1 / 400


@pytest.fixture(scope="module")
def params():
    return load_vehicle_params()


@pytest.fixture(scope="module")
def gains(params):
    return design_drive(params, TS, 15.0), design_steer(params, TS, 5.0)


def test_drive_loop_bandwidth_and_margins(params, gains):
    drive, _ = gains
    ad, bd, cd = drive_plant(params, TS)
    freqs = frequency_grid(TS)
    bw = bandwidth_hz(freq_response(*drive_closed_loop(ad, bd, cd, drive.kp, drive.ki, TS), 0.0, TS, freqs), freqs)
    assert bw == pytest.approx(15.0, rel=0.15)
    assert drive.gain_margin_db > 6.0 and drive.phase_margin_deg > 45.0


def test_steer_loop_bandwidth_margins_and_no_overshoot(params, gains):
    _, steer = gains
    ad, bd, cd = steer_plant(params, TS)
    freqs = frequency_grid(TS)
    bw = bandwidth_hz(freq_response(*steer_closed_loop(ad, bd, cd, steer.k, steer.k_int, TS), 0.0, TS, freqs),
                      freqs)
    assert bw == pytest.approx(5.0, rel=0.15)
    assert steer.gain_margin_db > 6.0 and steer.phase_margin_deg > 45.0
    assert steer.overshoot < 0.02


def make_bank(params, gains, **kw):
    return ServoBank(VehicleModel(params), *gains, ServoSettings(**kw), TS)


def steer_on_plant(params, bank, reference, seconds, disturbance=lambda t: 0.0):
    """The steer angle of wheel 1L, sample by sample, on the simulator's steer dynamics (motor lag,
    inertia, viscous friction at 16 substeps a sample) following ``reference(t)`` [rad] against
    an aligning torque ``disturbance(t)`` [N m at the steer axis]."""
    p = params.steer
    delta, rate, torque = np.zeros(4), np.zeros(4), np.zeros(4)
    lag = math.exp(-TS / 16 / p.motor_time_constant)
    history = []
    for k in range(int(round(seconds / TS))):
        t = k * TS
        out = bank.update(np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(4), np.full(4, 1200.0),
                          np.full(4, reference(t)), np.zeros(4), delta, rate)
        for _ in range(16):
            cmd = p.gear_ratio * out.steer_torque
            torque = cmd + (torque - cmd) * lag
            rate = (rate * p.inertia + TS / 16 * (torque - disturbance(t))) / (p.inertia + TS / 16 * p.viscous_friction)
            delta = delta + TS / 16 * rate
        history.append(delta[0])
    return np.array(history)


def test_steer_step_on_the_plant_and_disturbance_rejection(params, gains):
    """On the simulator's steer dynamics: a 0.2 rad step overshoots < 2 %; an aligning torque
    stepping 20 -> 60 N m at the steer axis leaves no steady-state error (integral action)."""
    h = steer_on_plant(params, make_bank(params, gains), lambda t: 0.2, 25.0,
                       lambda t: 0.0 if t < 3.0 else (20.0 if t < 8.0 else 60.0))
    assert h[: int(3.0 / TS)].max() < 0.2 * 1.02
    assert abs(h[int(3.0 / TS) - 1] - 0.2) < 2e-3
    assert h[int(8.0 / TS):].min() < 0.2 - 5e-3   # the 20 -> 60 N m step pushes it off first
    assert abs(h[-1] - 0.2) < 2e-4                # and the integral action brings it back


def test_steer_follows_a_turning_reference_without_lag(params, gains):
    """A steer reference turning at 1.5 rad/s (a wheel of a body that spins while it translates).
    Without the reference's rate fed forward, the rate and torque feedback hold the angle back by
    (b / i_s + k_rate + k_torque b) / k_delta times the rate until the integrator catches up,
    seconds later (b: viscous friction, i_s: gear ratio): 0.044 s x 1.5 rad/s = 3.8 deg, which is
    a tyre's whole peak slip angle. With it, the angle follows within 0.1 deg after 0.3 s."""
    _, steer = gains
    p = params.steer
    k_delta, k_rate, k_torque = steer.k
    predicted_lag = (p.viscous_friction / p.gear_ratio + k_rate + k_torque * p.viscous_friction) / k_delta
    assert predicted_lag == pytest.approx(0.044, abs=0.002)
    rate = 1.5
    t = np.arange(int(round(1.5 / TS))) * TS
    reference = rate * t
    plain = reference - steer_on_plant(params, make_bank(params, gains, steer_rate_feedforward=False),
                                       lambda tt: rate * tt, 1.5)
    fed = reference - steer_on_plant(params, make_bank(params, gains), lambda tt: rate * tt, 1.5)
    settled = t >= 0.3
    # (history[k] is the angle a sample after reference k: one sample of rate ahead is no lead)
    assert np.abs(fed[settled] + rate * TS).max() < math.radians(0.1), np.degrees(fed[settled]).max()
    at_half_second = plain[int(round(0.5 / TS))] + rate * TS
    assert 0.6 * predicted_lag * rate < at_half_second < 1.05 * predicted_lag * rate, at_half_second


def quarter_car_ramp(params, gains, feedforward):
    """Straight drive on the simulator (four quarter cars on one body): from 5 km/h, a 3 m/s^2
    ramp for 1 s; references as the DIA would give them (kappa_ref from the tyre curve)."""
    plant = Plant(params)
    v0 = 5.0 / 3.6
    plant.reset(body_velocity=(v0, 0.0, 0.0))
    bank = make_bank(params, gains, feedforward=feedforward)
    re = params.wheel.effective_radius
    fz = plant.model.fz_static
    accel = 3.0
    m_eff = params.chassis.mass
    kappa_ref = brentq(lambda k: 4 * plant.model.tyre.pure_longitudinal(k, fz[0]) - m_eff * accel, 0.0, 0.05)
    errors = []
    for k in range(int(1.5 / TS)):
        t = k * TS
        a = accel if 0.25 <= t < 1.25 else 0.0
        v_ref = v0 + accel * min(max(t - 0.25, 0.0), 1.0)
        kap = kappa_ref if a else 0.0
        omega_ref = np.full(4, v_ref * (1 + kap) / re)
        omega_dot = np.full(4, a * (1 + kap) / re)
        st = plant.state
        out = bank.update(omega_ref, omega_dot, np.full(4, kap), np.zeros(4), fz, np.zeros(4),
                          st.omega.copy(), st.delta.copy(), st.delta_rate.copy())
        errors.append(out.omega_error.copy())
        plant.step(out.drive_torque, out.steer_torque)
    return np.sqrt(np.mean(np.square(errors)))


def test_feedforward_cuts_the_ramp_speed_error_by_at_least_30_percent(params, gains):
    with_ff = quarter_car_ramp(params, gains, True)
    without = quarter_car_ramp(params, gains, False)
    assert with_ff <= 0.7 * without, (with_ff, without)


def test_anti_windup_limits_overshoot_after_saturation(params, gains):
    """A reference the drive cannot follow (torque-limited) for 0.08 s, then released to a reachable
    value above the speed reached: the wheel speed overshoots that value by less than 5 %."""
    bank = make_bank(params, gains, feedforward=False)
    w = params.wheel
    omega = np.zeros(4)
    torque = np.zeros(4)
    lag = math.exp(-TS / params.drive.motor_time_constant)
    target_late = 30.0
    peak = 0.0
    for k in range(int(3.0 / TS)):
        t = k * TS
        ref = np.full(4, 200.0 if t < 0.08 else target_late)  # far beyond the torque limit
        out = bank.update(ref, np.zeros(4), np.zeros(4), np.zeros(4), np.full(4, 1200.0), np.zeros(4),
                          omega, np.zeros(4), np.zeros(4))
        cmd = params.drive.gear_ratio * out.drive_torque
        torque = cmd + (torque - cmd) * lag
        # A 100 N m load (as a tyre would give): within what the clamped integrator can carry.
        omega = omega + TS * (torque - w.viscous_friction * omega - 100.0 * np.tanh(omega)) / w.inertia
        if abs(t - 0.08) < TS / 2:
            assert omega[0] < target_late       # released below the new target
            assert np.all(out.drive_saturated)  # it was saturated
        if t > 0.08:
            peak = max(peak, omega[0])
    assert omega[0] == pytest.approx(target_late, rel=0.01)
    assert peak < 1.05 * target_late


def test_steer_reference_wrapping_and_travel():
    travel = math.radians(350)
    # A reference given near -pi for a wheel at +pi - 0.05 is taken on the +pi branch.
    got = nearest_reachable(np.array([-math.pi + 0.05]), np.array([math.pi - 0.05]), travel)
    assert got[0] == pytest.approx(math.pi + 0.05)
    # Near the travel limit the branch inside +-350 deg is chosen, even if farther away.
    got = nearest_reachable(np.array([math.radians(-20)]), np.array([math.radians(345)]), travel)
    assert got[0] == pytest.approx(math.radians(340))
    got = nearest_reachable(np.array([math.radians(20)]), np.array([math.radians(-345)]), travel)
    assert got[0] == pytest.approx(math.radians(-340))


def test_steer_rate_limit_respected(params, gains):
    bank = make_bank(params, gains)
    refs = []
    for _ in range(40):
        bank.update(np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(4), np.full(4, 1200.0),
                    np.full(4, 1.0), np.zeros(4), np.zeros(4), np.zeros(4))
        refs.append(bank.delta_ref_filtered[0])
    rates = np.diff([0.0] + refs) / TS
    assert np.max(np.abs(rates)) <= params.steer.rate_limit + 1e-9


def test_the_batched_frequency_response_is_the_transfer_function(params):
    """freq_response solves (zI - A) x = B for all frequencies at once: at every tenth frequency
    of the grid it equals C (zI - A)^-1 B + D solved one frequency at a time, for the steer
    plant (3 states) and the drive's closed loop (3 states)."""
    ad, bd, cd = steer_plant(params, TS)
    dad, dbd, dcd = drive_plant(params, TS)
    freqs = frequency_grid(TS)[::10]
    for a, b, c, d in ((ad, bd, cd, 0.0), (*drive_closed_loop(dad, dbd, dcd, 0.7, 12.0, TS), 0.25)):
        batched = freq_response(a, b, c, d, TS, freqs)
        one_by_one = [(c @ np.linalg.solve(np.exp(2j * math.pi * f * TS) * np.eye(a.shape[0]) - a, b)).item() + d
                      for f in freqs]
        np.testing.assert_allclose(batched, one_by_one, rtol=1e-12, atol=0.0)
