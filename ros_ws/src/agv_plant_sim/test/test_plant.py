"""Plant physics against first principles: rolling resistance, rest, traction, cornering, sub-steps."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from agv_plant_sim.plant import Plant, PlantInputError, PlantSettings
from agv_plant_sim.sensors import SensorSettings, Sensors
from agv_vehicle import load_vehicle_params


@pytest.fixture(scope="module")
def params():
    return load_vehicle_params()


def test_free_rolling_decelerates_by_rolling_resistance_and_bearing_friction(params):
    plant = Plant(params)
    v0 = 5.0
    plant.reset(body_velocity=(v0, 0.0, 0.0))
    for _ in range(40):
        plant.step(np.zeros(4), np.zeros(4))
    v1 = plant.state.body_velocity[0]
    for _ in range(40):
        plant.step(np.zeros(4), np.zeros(4))
    decel = (plant.state.body_velocity[0] - v1) / 0.1
    c, w = params.chassis, params.wheel
    v = plant.state.body_velocity[0]
    omega = v / w.effective_radius
    fz = c.mass * c.gravity / 4
    resist = 4 * (w.viscous_friction * omega + c.rolling_resistance * fz * w.effective_radius
                  * math.tanh(omega / 0.5)) / w.effective_radius
    m_eff = c.mass + 4 * w.inertia / w.effective_radius ** 2
    assert decel == pytest.approx(-resist / m_eff, rel=0.02)
    np.testing.assert_allclose(plant.state.body_velocity[1:], 0.0, atol=1e-12)


def test_at_rest_nothing_drifts_for_60_s(params):
    plant = Plant(params)
    plant.reset()
    for _ in range(400 * 60):
        plant.step(np.zeros(4), np.zeros(4))
    assert np.all(np.isfinite(plant.state.vector))
    np.testing.assert_allclose(plant.state.pose, 0.0, atol=1e-12)
    np.testing.assert_allclose(plant.state.omega, 0.0, atol=1e-12)
    assert plant.state.time == pytest.approx(60.0)


def run_constant_torque(params, wheel_torque, seconds=1.0, v0=3.0):
    plant = Plant(params)
    plant.reset(body_velocity=(v0, 0.0, 0.0))
    u = np.full(4, wheel_torque / params.drive.gear_ratio)
    speeds = []
    for _ in range(int(seconds * 400)):
        plant.step(u, np.zeros(4))
        speeds.append(plant.state.body_velocity[0])
    return plant, np.array(speeds)


def test_constant_drive_torque_matches_the_tyre_curve(params):
    plant, v = run_constant_torque(params, 100.0)
    a = (v[-1] - v[-41]) / 0.1
    c, w = params.chassis, params.wheel
    re = w.effective_radius
    st = plant.state
    rolling = c.rolling_resistance * plant.outputs.fz * re * np.tanh(st.omega / 0.5)
    wheel_force = (100.0 - w.viscous_friction * st.omega - rolling) / re
    m_eff = c.mass + 4 * w.inertia / re ** 2
    assert a == pytest.approx(wheel_force.sum() / m_eff, rel=0.02)
    # The slip each tyre runs at is the one its steady-state curve needs for the force it carries.
    vx = st.body_velocity[0]
    kappa_meas = (st.omega * re - vx) / vx
    for i in range(4):
        fx_needed = plant.outputs.fx[i]
        kappa_curve = brentq(lambda k: plant.model.tyre.pure_longitudinal(k, plant.outputs.fz[i]) - fx_needed,
                             -0.06, 0.06)
        assert kappa_meas[i] == pytest.approx(kappa_curve, rel=0.02)


def test_above_the_tyre_limit_the_wheels_spin_up(params):
    plant, v = run_constant_torque(params, 450.0, seconds=0.5, v0=0.5)
    a = (v[-1] - v[-41]) / 0.1
    mu_g = params.tyre.longitudinal.mu_peak * params.chassis.gravity
    assert a < mu_g
    st = plant.state
    kappa = (st.omega * params.wheel.effective_radius - st.body_velocity[0]) / st.body_velocity[0]
    assert kappa[:2].min() > 0.06     # front wheels (unloaded by the pitch transfer) past the peak
    assert np.all(kappa > 0.0)


def test_steady_cornering_with_fixed_steer_reaches_v_squared_over_r(params):
    plant = Plant(params, PlantSettings())
    v_target = 6.0
    plant.reset(body_velocity=(v_target, 0.0, 0.0))
    # Ackermann-like fixed angles for R = 8 m about a centre at (0, R): front +, rear -.
    radius = 8.0
    x_w, y_w = plant.model.x_w, plant.model.y_w
    delta_fix = np.arctan2(x_w, radius - y_w)
    history = []
    for k in range(400 * 8):
        st = plant.state
        steer = 200.0 * (delta_fix - st.delta) - 20.0 * st.delta_rate       # stiff PD to hold angles
        speed = math.hypot(*st.body_velocity[:2])
        drive = np.full(4, 8.0 * (v_target - speed) + 1.5)
        plant.step(drive / params.drive.gear_ratio, steer / params.steer.gear_ratio)
        history.append(st.pose[:2].copy())
    st = plant.state
    vx, vy, r = st.body_velocity
    speed = math.hypot(vx, vy)
    ay = plant.outputs.body_acceleration
    # Steady state: the centripetal acceleration is speed * yaw rate and equals v^2/R of the path.
    path = np.array(history[-800:])
    centre_fit = np.linalg.lstsq(np.column_stack([2 * path, np.ones(len(path))]),
                                 (path ** 2).sum(axis=1), rcond=None)[0]
    r_path = math.sqrt(centre_fit[2] + centre_fit[0] ** 2 + centre_fit[1] ** 2)
    assert math.hypot(ay[0], ay[1]) == pytest.approx(speed ** 2 / r_path, rel=0.02)
    assert r == pytest.approx(speed / r_path, rel=0.02)
    assert r_path == pytest.approx(radius, rel=0.1)


def test_halving_the_substep_changes_the_final_pose_by_less_than_a_millimetre(params):
    poses = []
    default = PlantSettings().integration_step
    for step in (default, default / 2):
        plant = Plant(params, PlantSettings(integration_step=step))
        plant.reset(body_velocity=(4.0, 0.0, 0.0))
        for k in range(400 * 5):   # a slalom with four-wheel steering and varying drive torque
            t = k / 400
            drive = np.full(4, 6.0 + 4.0 * math.sin(2 * t))
            target = np.array([1.0, 1.0, -0.5, -0.5]) * 0.15 * math.sin(1.5 * t)
            steer = (300.0 * (target - plant.state.delta) - 30.0 * plant.state.delta_rate) / 50.0
            plant.step(drive, steer)
        poses.append(plant.state.pose.copy())
    assert np.linalg.norm(poses[0][:2] - poses[1][:2]) < 1e-3
    assert abs(poses[0][2] - poses[1][2]) < 1e-3


def test_deterministic_and_rejects_bad_commands(params):
    a, b = Plant(params), Plant(params)
    for plant in (a, b):
        plant.reset(body_velocity=(3.0, 0.5, 0.2))
        for _ in range(200):
            plant.step(np.full(4, 3.0), np.full(4, 0.1))
    np.testing.assert_array_equal(a.state.vector, b.state.vector)
    with pytest.raises(PlantInputError, match="drive_torque"):
        a.step(np.array([np.nan, 0, 0, 0]), np.zeros(4))
    with pytest.raises(PlantInputError, match="4 elements"):
        a.step(np.zeros(3), np.zeros(4))


def test_split_friction_pulls_towards_the_grippy_side(params):
    plant = Plant(params, PlantSettings(mu_scale=(1.0, 0.3, 1.0, 0.3)))
    plant.reset(body_velocity=(5.0, 0.0, 0.0))
    for _ in range(400):
        plant.step(np.full(4, -30.0), np.zeros(4))    # hard braking
    assert plant.state.body_velocity[2] > 0.01        # yaws towards the high-mu (left) side


def test_sensors_are_seeded_and_can_be_ideal(params):
    plant = Plant(params)
    plant.reset(body_velocity=(2.0, 0.0, 0.0))
    out = plant.step(np.zeros(4), np.zeros(4))
    s1 = Sensors(SensorSettings(seed=3), 400.0).sample(plant.state, out)
    s2 = Sensors(SensorSettings(seed=3), 400.0).sample(plant.state, out)
    np.testing.assert_array_equal(s1.omega, s2.omega)
    ideal = Sensors(SensorSettings(noise=False), 400.0)
    s = ideal.sample(plant.state, out)
    np.testing.assert_array_equal(s.omega, plant.state.omega)
    assert s.gyro_z == plant.state.body_velocity[2]
    assert s.magnet is not None
    assert ideal.sample(plant.state, out).magnet is None   # 100 Hz: one fix every fourth sample


def test_each_device_draws_its_own_noise(params):
    """The magnet fixes carry the same noise at 400 and 800 Hz (one fix every 4th or 8th sample),
    and switching the encoders' noise off leaves the IMU's and the grid's draws as they were."""
    plant = Plant(params)
    plant.reset(body_velocity=(2.0, 0.0, 0.0))
    out = plant.step(np.zeros(4), np.zeros(4))

    def samples(rate, n, **settings):
        sensors = Sensors(SensorSettings(seed=5, **settings), rate)
        return [sensors.sample(plant.state, out) for _ in range(n)]

    fixes_400 = [s.magnet for s in samples(400.0, 40) if s.magnet is not None]
    fixes_800 = [s.magnet for s in samples(800.0, 80) if s.magnet is not None]
    assert len(fixes_400) == len(fixes_800) == 10
    np.testing.assert_array_equal(fixes_400, fixes_800)
    quiet_encoders = samples(400.0, 8, wheel_speed_noise=0.0, steer_angle_noise=0.0, steer_rate_noise=0.0)
    for a, b in zip(samples(400.0, 8), quiet_encoders):
        assert a.gyro_z == b.gyro_z
        np.testing.assert_array_equal(a.accel, b.accel)
        assert (a.magnet is None and b.magnet is None) or np.array_equal(a.magnet, b.magnet)
        np.testing.assert_array_equal(b.omega, plant.state.omega)


def test_a_floor_patch_takes_the_wheels_that_roll_onto_it_and_caps_their_force():
    """A wet rectangle from x = 2 m on (mu 0.3): rolling along x at 3 m/s, the front wheels reach it
    first, the rear ones one wheelbase later; on it, full
    drive torque accelerates the body by at most mu D g = 0.3 * 1.325 * 9.81 = 3.9 m/s^2. A second
    patch active only from t = 2 s on lies over the first."""
    from agv_plant_sim.plant import FloorPatch, Plant, PlantSettings
    params = load_vehicle_params()
    wet = FloorPatch(2.0, 100.0, -5.0, 5.0, 0.3)
    later = FloorPatch.parse("2,100,-5,5=0.5@2.0,1e9")
    plant = Plant(params, PlantSettings(floor_patches=(wet, later)))
    plant.reset(body_velocity=(3.0, 0.0, 0.0))
    seen = []
    while plant.state.pose[0] < 4.0:
        plant.step(np.zeros(4), np.zeros(4))
        seen.append((plant.state.pose[0], tuple(plant.mu)))
    front, rear = plant.model.x_w[0], -plant.model.x_w[2]      # axle distances from the CoG
    for x, mu in seen:                                        # (a step moves the CoG by 7.5 mm)
        if 2.0 - front + 0.01 < x < 2.0 + rear - 0.01:
            assert mu == (0.3, 0.3, 1.0, 1.0), (x, mu)
        elif x < 2.0 - front - 0.01:
            assert mu == (1.0,) * 4, (x, mu)
    assert seen[-1][1] == (0.3,) * 4 and any(m == (0.3, 0.3, 1.0, 1.0) for _, m in seen)
    accel = []
    for _ in range(200):                                   # full torque on the wet floor
        out = plant.step(np.full(4, params.drive.motor_torque_limit), np.zeros(4))
        accel.append(out.body_acceleration[0])
    assert plant.time < 2.0 and max(accel[100:]) < 0.3 * 1.325 * 9.81 + 0.05, max(accel[100:])
    while plant.time < 2.0:
        plant.step(np.zeros(4), np.zeros(4))
    plant.step(np.zeros(4), np.zeros(4))
    assert tuple(plant.mu) == (0.5,) * 4                   # the later patch, from t = 2 s
    plant.set_friction([0.8] * 4)                           # a live base change: the patch stays on top
    assert tuple(plant.mu) == (0.5,) * 4 and tuple(plant.base_mu) == (0.8,) * 4


def test_floor_patches_are_validated_with_the_format():
    from agv_plant_sim.plant import FloorPatch
    for bad in ("1,0,0,1=0.5", "0,1,0,1=5", "0,1,0=0.5", "0,1,0,1=x", "0,1,0,1=0.5@3,1"):
        with pytest.raises(ValueError, match="floor patch"):
            FloorPatch.parse(bad)


def test_on_stands_a_wheel_spins_up_as_its_own_inertia_says_and_the_body_stays_put(params):
    """wheels_off_ground (a first power-up, the sign check): no wheel load, so no tyre force and no
    rolling resistance; a drive torque T at the motor turns the wheel as J w' = i T - B w alone, and
    a steer torque the steer as Js d'' = i_s T_s - B_s d'."""
    plant = Plant(params, PlantSettings(wheels_off_ground=True))
    w, d, st = params.wheel, params.drive, params.steer
    drive, steer = np.array([4.5, 0.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.0, 0.5])
    n = 80                                         # 0.2 s
    for _ in range(n):
        out = plant.step(drive, steer)
    t = n * plant.dt
    assert np.all(out.fz == 0.0) and np.all(out.fx == 0.0) and np.all(out.fy == 0.0)
    assert np.allclose(plant.state.pose, 0.0) and np.allclose(plant.state.body_velocity, 0.0)
    # first principles, with the motor's first-order lag (time constant tau_m) on the torque:
    # w(t) = (iT/B) (1 - e^{-t/tau}) convolved with the lag, tau = J/B
    tau, tau_m = w.inertia / w.viscous_friction, d.motor_time_constant
    top = d.gear_ratio * drive[0] / w.viscous_friction
    omega = top * (1 - (tau * math.exp(-t / tau) - tau_m * math.exp(-t / tau_m)) / (tau - tau_m))
    assert plant.state.omega[0] == pytest.approx(omega, rel=0.01)
    assert np.allclose(plant.state.omega[1:], 0.0) and np.allclose(plant.state.delta[:3], 0.0)
    tau_s, tau_sm = st.inertia / st.viscous_friction, st.motor_time_constant
    rate = st.gear_ratio * steer[3] / st.viscous_friction * (
        1 - (tau_s * math.exp(-t / tau_s) - tau_sm * math.exp(-t / tau_sm)) / (tau_s - tau_sm))
    assert plant.state.delta_rate[3] == pytest.approx(rate, rel=0.01)
