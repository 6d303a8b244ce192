"""The friction-scale estimator against first principles and the closed loop.

- At slips near the tyres' peak, with the IMU measuring what a floor of scale 0.7 gives, the filter
  finds 0.7; the measured acceleration is the model's s * a_1 exactly, so the estimate is exact.
- Per axle: the same with the front and the rear axle on different floors, told apart by the yaw
  acceleration the gyro measures.
- At gentle slips it holds its prior (no update, growing variance).
- On the simulator (transient tyres, load transfer, sensor noise), a circle driven past the
  adhesion of a 0.7 floor: within 10 % of 0.7 within 1 s of the tyres working above 60 %;
  a lane change on the nominal floor: never below 0.9 of the prior.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from agv_estimation.friction import FrictionEstimator, FrictionSettings
from agv_vehicle import VehicleModel, load_vehicle_params

MODEL = VehicleModel(load_vehicle_params())
DT = 0.0025


def straight_with_steer(alpha: float, mu_true):
    """6 m/s straight ahead, every wheel steered by atan(alpha) (lateral slip alpha), rolling
    freely: the slips, and the acceleration a floor of scale ``mu_true`` (one, or one per wheel)
    gives at them."""
    v = np.array([6.0, 0.0, 0.0])
    delta = np.full(4, math.atan(alpha))
    vwx = 6.0 * np.cos(delta)
    omega = vwx / MODEL.wheel_radius
    # the loads of the resulting acceleration: iterate the quasi-static loads to a fixed point
    accel = np.zeros(2)
    for _ in range(50):
        fz = MODEL.quasi_static_loads(accel[0], accel[1])
        f = MODEL.tyre.forces(np.zeros(4), np.full(4, alpha), fz, mu_true)
        fxb, fyb = MODEL.body_forces(f.fx, f.fy, delta)
        accel = np.array([fxb.sum(), fyb.sum()]) / MODEL.mass
    return v, omega, delta, accel


def yaw_acceleration(alpha: float, mu_true) -> float:
    """The yaw acceleration of :func:`straight_with_steer`'s tyre forces [rad/s^2]."""
    v, omega, delta, accel = straight_with_steer(alpha, mu_true)
    fz = MODEL.quasi_static_loads(accel[0], accel[1])
    f = MODEL.tyre.forces(np.zeros(4), np.full(4, alpha), fz, np.asarray(mu_true, float))
    fxb, fyb = MODEL.body_forces(f.fx, f.fy, delta)
    return float(np.sum(MODEL.x_w * fyb - MODEL.y_w * fxb)) / MODEL.yaw_inertia


def test_near_the_peak_the_filter_finds_the_floor():
    est = FrictionEstimator(MODEL, FrictionSettings(), DT)
    v, omega, delta, accel = straight_with_steer(0.12, 0.7)     # alpha at the peak (tan 7 deg)
    states = [est.update(v, omega, delta, accel, 0.0) for _ in range(80)]   # 0.2 s
    assert states[-1].utilisation > 0.9 and states[-1].excited
    assert states[-1].mu == pytest.approx(0.7, abs=0.01), states[-1]
    # the first 0.05 s make the excitation sustained; every sample after it updates
    assert states[-1].std < 0.05 and est.updates >= 60 and est.gated == 0, (est.updates, est.gated)


def test_after_rest_it_waits_until_the_slips_have_rolled_out_their_history():
    """Below min_speed the transient slips integrate errors that are large slip errors there; they
    decay over relaxation lengths rolled. From rest, hard work at 6 m/s is taken only after 3
    relaxation lengths (0.6 m, 40 samples); starting at speed it is taken at once."""
    settings = FrictionSettings()
    est = FrictionEstimator(MODEL, settings, DT)
    v, omega, delta, accel = straight_with_steer(0.12, 0.7)
    for _ in range(40):                                      # near rest: no update
        est.update(0.1 * v, 0.1 * omega, delta, 0.1 * accel, 0.0)
    samples = int(settings.settle_relaxations * est.relaxation_length / (v[0] * DT))
    assert samples == 40
    for _ in range(samples - 1):
        est.update(v, omega, delta, accel, 0.0)
    assert est.updates == 0 and est.axle_mu.tolist() == [1.0, 1.0]
    for _ in range(40):
        state = est.update(v, omega, delta, accel, 0.0)
    assert est.updates > 10 and state.mu == pytest.approx(0.7, abs=0.02), (est.updates, state)


@pytest.mark.parametrize("front, rear", [(0.6, 0.9), (1.0, 0.7)])
def test_it_tells_the_axles_apart_by_the_yaw_acceleration(front, rear):
    """The front and the rear axle on different floors: the lateral acceleration sees their
    forces' sum, the gyro's yaw acceleration their moment; together they give each axle's scale
    (the measurements are the model's exactly, so the estimates are exact)."""
    wheels = np.array([front, front, rear, rear])
    v, omega, delta, accel = straight_with_steer(0.12, wheels)
    yaw_accel = yaw_acceleration(0.12, wheels)
    assert abs(yaw_accel) > 1.0                        # the two floors turn the body
    est = FrictionEstimator(MODEL, FrictionSettings(), DT)
    states = [est.update(v, omega, delta, accel, k * DT * yaw_accel) for k in range(400)]   # 1 s
    assert states[-1].axle_mu == pytest.approx((front, rear), abs=0.01), states[-1]
    assert states[-1].mu == pytest.approx(min(front, rear), abs=0.01)
    assert max(states[-1].axle_std) < 0.05 and est.gated == 0


def test_a_measurement_of_the_sum_alone_leaves_the_difference_to_its_prior():
    """Braking straight on an even floor: the deceleration sees the two axles' sum, and no lateral
    force or yaw moment tells them apart. Both read the floor, and the difference of the two keeps
    most of its prior variance (the confidence says what was not observed)."""
    kappa = -0.05                                         # near the longitudinal peak, braking
    v = np.array([6.0, 0.0, 0.0])
    omega = np.full(4, 6.0 * (1.0 + kappa) / MODEL.wheel_radius)
    accel = np.zeros(2)
    for _ in range(50):
        fz = MODEL.quasi_static_loads(accel[0], accel[1])
        f = MODEL.tyre.forces(np.full(4, kappa), np.zeros(4), fz, 0.7)
        accel = np.array([f.fx.sum(), 0.0]) / MODEL.mass
    est = FrictionEstimator(MODEL, FrictionSettings(), DT)
    for _ in range(400):
        est.update(v, omega, np.zeros(4), accel, 0.0)
    assert est.updates > 300
    # the front carries more of the braking (load transfer): the load-weighted sum is exact, each
    # axle near the floor, the split between them the prior's
    front, rear = MODEL.quasi_static_loads(accel[0], 0.0)[[0, 2]]
    assert (front * est.axle_mu[0] + rear * est.axle_mu[1]) / (front + rear) == pytest.approx(0.7, abs=0.005)
    assert est.axle_mu == pytest.approx([0.7, 0.7], abs=0.04)
    # observed: the load-weighted sum; unobserved: the direction across it
    seen = np.array([front, rear]) / (front + rear)
    unseen = np.array([rear, -front]) / (front + rear)
    assert float(seen @ est.cov @ seen) < 0.05 * float(unseen @ est.cov @ unseen)
    s = FrictionSettings()
    prior = s.prior_std ** 2 * np.array([[1.0, s.axle_correlation], [s.axle_correlation, 1.0]])
    assert float(unseen @ est.cov @ unseen) > 0.5 * float(unseen @ prior @ unseen)


def test_at_gentle_slips_it_holds_its_prior_and_says_so():
    est = FrictionEstimator(MODEL, FrictionSettings(), DT)
    v, omega, delta, accel = straight_with_steer(0.01, 0.7)      # a 0.7 floor, but barely used
    states = [est.update(v, omega, delta, accel, 0.0) for _ in range(400)]
    assert states[-1].utilisation < 0.2
    assert est.updates == 0 and states[-1].mu == 1.0 and not states[-1].excited
    assert states[-1].std > FrictionSettings().prior_std       # less sure with time


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="accel_noise"):
        FrictionSettings(accel_noise=0.0)
    with pytest.raises(ValueError, match="prior"):
        FrictionSettings(prior=5.0)
    with pytest.raises(ValueError, match="timing"):
        FrictionSettings(timing=float("nan"))
    with pytest.raises(ValueError, match="axle_correlation"):
        FrictionSettings(axle_correlation=1.0)


@functools.lru_cache(maxsize=None)
def closed_loop_inputs(manoeuvre: str, plant_mu) -> tuple:
    """(t, the estimator's inputs per sample) of a closed-loop simulation (the controller told
    nothing): the state estimate's body velocity, the measured wheel speeds and steer angles, the
    body acceleration (the IMU's, noise-free here) and the yaw rate."""
    from agv_bringup.closed_loop import ClosedLoop, LoopConfig
    from agv_plant_sim.plant import PlantSettings
    from agv_trajectory.manoeuvres import generate
    mu = (plant_mu,) * 4 if np.ndim(plant_mu) == 0 else tuple(plant_mu)
    loop = ClosedLoop(generate(manoeuvre), LoopConfig(plant=PlantSettings(mu_scale=mu)))
    log = loop.run()
    twist = log["truth_twist"]
    vdot = np.gradient(twist, DT, axis=0)
    accel = np.column_stack([vdot[:, 0] - twist[:, 2] * twist[:, 1], vdot[:, 1] + twist[:, 2] * twist[:, 0]])
    inputs = [(log["est_twist"][k], log["omega"][k], log["delta"][k], accel[k], twist[k, 2]) for k in range(len(accel))]
    return log["t"], inputs


def closed_loop_estimates(manoeuvre: str, plant_mu, compiled: bool = True):
    """The estimator run over :func:`closed_loop_inputs` (``compiled`` False: its readable model)."""
    t, inputs = closed_loop_inputs(manoeuvre, plant_mu)
    est = FrictionEstimator(MODEL, FrictionSettings(), DT)
    est.compiled = compiled
    return t, [est.update(*each) for each in inputs]


def test_the_compiled_model_is_its_readable_twin():
    """friction_rows (compiled) against nominal_forces and measurement_model, over a circle past
    the adhesion of one slippery axle (updates, gated samples, the start from rest): every state of
    the filter the same to round-off."""
    _, fast = closed_loop_estimates("steady_cornering", (0.7, 0.7, 1.0, 1.0))
    _, readable = closed_loop_estimates("steady_cornering", (0.7, 0.7, 1.0, 1.0), compiled=False)
    assert sum(s.excited for s in fast) > 100           # the updates are part of what is compared
    for a, b in zip(fast, readable):
        np.testing.assert_allclose(a.axle_mu, b.axle_mu, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(a.axle_std, b.axle_std, rtol=1e-9, atol=1e-12)
        assert a.excited == b.excited
        assert a.utilisation == pytest.approx(b.utilisation, rel=1e-9, abs=1e-12)


def test_one_sample_of_the_compiled_model_is_its_readable_twin():
    """One sample at slips near the peak, from a state with transient slips: the rows H, the
    utilisation, the largest slip and the advanced transient slips alike."""
    v, omega, delta, accel = straight_with_steer(0.12, 0.7)
    rng = np.random.default_rng(7)
    pair = []
    for compiled in (True, False):
        est = FrictionEstimator(MODEL, FrictionSettings(), DT)
        est.compiled = compiled
        est.update(v, omega, delta, accel, 0.0)                   # the start: steady-state slips
        pair.append(est)
    omega2, delta2 = omega * (1.0 + 0.05 * rng.standard_normal(4)), delta + 0.02 * rng.standard_normal(4)
    v2 = v + np.array([0.1, -0.2, 0.3])
    (h_fast, u_fast), (h_readable, u_readable) = (e.rows(v2, omega2, delta2, accel) for e in pair)
    np.testing.assert_allclose(h_fast, h_readable, rtol=1e-12, atol=1e-12)
    assert u_fast == pytest.approx(u_readable, rel=1e-12)
    assert pair[0].slip_ratio == pytest.approx(pair[1].slip_ratio, rel=1e-12)
    np.testing.assert_allclose(pair[0].kappa_t, pair[1].kappa_t, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(pair[0].alpha_t, pair[1].alpha_t, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(pair[0].yaw_columns, pair[1].yaw_columns, rtol=1e-12, atol=1e-12)


def test_on_the_simulator_past_the_adhesion_of_a_slippery_floor():
    t, states = closed_loop_estimates("steady_cornering", 0.7)
    mu = np.array([s.mu for s in states])
    hard = np.array([s.utilisation > 0.6 for s in states])
    # the start of the first stretch of 0.25 s above 60 % of the adhesion
    run = np.convolve(hard, np.ones(100), "valid")
    start = int(np.flatnonzero(run == 100)[0])
    within = start + int(round(1.0 / DT))
    assert mu.min() > 0.63                                        # never a drop below the real floor
    assert np.all(np.abs(mu[within:] - 0.7) < 0.07), (t[within], mu[within:].min(), mu[within:].max())


@pytest.mark.parametrize("front, rear", [(0.7, 1.0), (1.0, 0.7)])
def test_on_the_simulator_with_one_axle_on_a_slippery_floor(front, rear):
    """A circle past the adhesion of one axle's floor: each axle's estimate ends within 7 % of the
    floor under it (the transient tyres, the load transfer and the steer lag are the simulator's)."""
    _, states = closed_loop_estimates("steady_cornering", (front, front, rear, rear))
    last = states[-1].axle_mu
    assert last[0] == pytest.approx(front, rel=0.07) and last[1] == pytest.approx(rear, rel=0.07), last


def test_on_a_gentle_manoeuvre_on_the_nominal_floor_it_never_drops():
    _, states = closed_loop_estimates("lane_change", 1.0)
    assert min(s.mu for s in states) >= 0.9, min(s.mu for s in states)


def test_a_j_turn_on_the_nominal_floor_finds_it_nominal():
    """The J-turn works the tyres at 80 % of their peak for 3 s: the estimate stays within 10 % of
    the nominal floor, also through the exit transient (the relaxation length and the load
    transfer lag are modelled as the simulator has them)."""
    _, states = closed_loop_estimates("j_turn", 1.0)
    mu = np.array([s.mu for s in states])
    assert np.abs(mu - 1.0).max() < 0.1, (mu.min(), mu.max())
    assert sum(s.excited for s in states) > 800
