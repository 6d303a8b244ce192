"""The tyres' and drives' combined envelope (agv_vehicle.envelope) against first principles, its
priorities, and against the DIA: what the envelope calls feasible, the allocation achieves."""

import math

import numpy as np
import pytest

from agv_dia.allocation import AllocationSettings, DynamicInverse
from agv_dia.objective import ObjectiveWeights
from agv_dia.solver import SolverSettings
from agv_vehicle import VehicleModel, load_vehicle_params
from agv_vehicle.envelope import ForceEnvelope

PARAMS = load_vehicle_params()
MODEL = VehicleModel(PARAMS)
ENV = ForceEnvelope(MODEL)
LOADS = MODEL.fz_static
MU_G = PARAMS.tyre.longitudinal.mu_peak * PARAMS.chassis.gravity


def test_pure_translation_and_pure_yaw_are_the_first_principles_limits():
    """Sum of the peak forces: m a = mu m g; all of them tangential: Iz psi_ddot = mu sum(Fz r)."""
    a_max, y_max = ENV.capacities(LOADS, 1.0)
    assert a_max == pytest.approx(MU_G)
    arm = math.hypot(PARAMS.chassis.cog_to_front_axle, PARAMS.chassis.half_track_front)
    assert y_max == pytest.approx(MU_G * PARAMS.chassis.mass * arm / PARAMS.chassis.yaw_inertia)
    assert ENV.capacities(LOADS, 0.7) == pytest.approx((0.7 * a_max, 0.7 * y_max))
    assert ENV.utilisation((a_max, 0.0), 0.0, LOADS, 1.0) == pytest.approx(1.0)
    assert ENV.utilisation((0.0, 0.0), -y_max, LOADS, 1.0) == pytest.approx(1.0)
    # symmetric vehicle at static loads: the ellipse
    assert ENV.utilisation((0.6 * a_max, 0.0), 0.8 * y_max, LOADS, 1.0) == pytest.approx(1.0)


def test_a_slick_rear_axle_takes_its_share_off_and_shifts_the_yaw_moment_forwards():
    """Per-wheel friction [1, 1, 0.5, 0.5]: the translation limit is the sum of the peak forces
    m a = mu g (Fz_front + 0.5 Fz_rear); the yaw limit the sum of their moments; one scale for all
    wheels is the scalar case; a yaw acceleration now pulls the translation towards the front
    wheels' tangents (t_mean is no longer zero), so with a lateral push it costs more one way
    than the other."""
    scales = np.array([1.0, 1.0, 0.5, 0.5])
    a_max, y_max = ENV.capacities(LOADS, scales)
    mu = PARAMS.tyre.longitudinal.mu_peak
    assert a_max == pytest.approx(mu * float(np.sum(scales * LOADS)) / PARAMS.chassis.mass)
    arm = np.hypot(MODEL.x_w, MODEL.y_w)
    assert y_max == pytest.approx(mu * float(np.sum(scales * LOADS * arm)) / PARAMS.chassis.yaw_inertia)
    assert ENV.capacities(LOADS, np.full(4, 0.7)) == pytest.approx(ENV.capacities(LOADS, 0.7))
    push = (0.0, 0.5 * a_max)
    left = ENV.utilisation(push, 0.5 * y_max, LOADS, scales)
    right = ENV.utilisation(push, -0.5 * y_max, LOADS, scales)
    assert abs(left - right) > 0.05, (left, right)
    even = ENV.utilisation(push, 0.5 * y_max, LOADS, 1.0)
    assert even == pytest.approx(ENV.utilisation(push, -0.5 * y_max, LOADS, 1.0))


def test_drives_bound_the_along_track_acceleration_by_torque_and_power():
    torque_bound = 4 * PARAMS.drive.wheel_torque_limit / PARAMS.wheel.effective_radius / PARAMS.chassis.mass
    assert ENV.drive_accel_limit(0.0) == pytest.approx(torque_bound)
    v = 12.5
    assert ENV.drive_accel_limit(v) == pytest.approx(4 * PARAMS.drive.power_limit / v / PARAMS.chassis.mass)
    out = ENV.limit([10.0, 0.0, 0.0], 0.0, v, LOADS, 1.0)
    assert out.command[0] == pytest.approx(ENV.drive_accel_limit(v)) and out.limited


def test_priorities_yaw_then_cross_track_then_along_track():
    a_max, y_max = ENV.capacities(LOADS, 1.0)
    # all three beyond: yaw gets its share, cross-track the rest, along-track only its reserve
    out = ENV.limit([20.0, 20.0, 0.5 * y_max], 0.0, 1.0, LOADS, 1.0, reserve=0.0)
    assert out.command[2] == pytest.approx(0.5 * y_max)
    assert out.command[1] == pytest.approx(math.sqrt(1 - 0.25) * a_max)
    assert out.command[0] == pytest.approx(0.0, abs=1e-5)
    assert out.achieved[2] == 1.0 and out.limited
    out = ENV.limit([20.0, 20.0, 0.5 * y_max], 0.0, 1.0, LOADS, 1.0, reserve=0.3)
    assert out.command[2] == pytest.approx(0.5 * y_max)
    assert out.command[0] == pytest.approx(0.3 * a_max)          # the brakes are never all gone
    assert out.command[1] == pytest.approx(math.sqrt(1 - 0.25 - 0.09) * a_max)
    # a cross-track request alone far beyond: the yaw keeps what the reserve leaves
    out = ENV.limit([0.0, 200.0, 2 * y_max], 0.0, 1.0, LOADS, 1.0, reserve=0.3)
    assert out.command[1] == pytest.approx(0.3 * a_max) and out.command[2] == pytest.approx(math.sqrt(0.91) * y_max)
    # a yaw request beyond the tyres is cut to them first
    out = ENV.limit([0.0, 0.0, -3 * y_max], 0.0, 1.0, LOADS, 1.0)
    assert out.command[2] == pytest.approx(-y_max) and out.achieved[2] == pytest.approx(1 / 3)
    # inside: untouched; the result is always within the envelope
    inside = ENV.limit([3.0, -4.0, 2.0], 0.4, 3.0, LOADS, 1.0)
    np.testing.assert_allclose(inside.command, [3.0, -4.0, 2.0])
    assert not inside.limited
    rng = np.random.default_rng(3)
    for _ in range(200):
        req = rng.normal(0.0, 15.0, 3)
        angle = rng.uniform(-math.pi, math.pi)
        loads = MODEL.quasi_static_loads(*rng.normal(0.0, 4.0, 2))
        out = ENV.limit(req, angle, 2.0, loads, 0.8, 0.9)
        c, s = math.cos(angle), math.sin(angle)
        body = (c * out.command[0] - s * out.command[1], s * out.command[0] + c * out.command[1])
        assert ENV.utilisation(body, out.command[2], loads, 0.8) <= 0.9 + 1e-9
        assert np.all(np.abs(out.command) <= np.abs(req) + 1e-9)


@pytest.mark.parametrize("yaw_share", [0.0, 0.3, 0.6])
@pytest.mark.parametrize("direction_deg", [0, 45, 90])
def test_the_dia_achieves_commands_on_the_boundary(direction_deg, yaw_share):
    """On the boundary at utilisation 0.9 the allocation misses by < 12 % of the command's size
    (the yaw by < 4 %): the envelope is one the DIA can give."""
    a_max, y_max = ENV.capacities(LOADS, 1.0)
    eta = 0.9
    u_t, u_y = eta * math.sqrt(1 - yaw_share ** 2), eta * yaw_share
    ang = math.radians(direction_deg)
    req = np.array([u_t * a_max * math.cos(ang), u_t * a_max * math.sin(ang), u_y * y_max])
    out = ENV.limit(req, 0.0, 4.0, LOADS, 1.0, eta)
    np.testing.assert_allclose(out.command, req, rtol=1e-9, atol=1e-9)
    dia = DynamicInverse(MODEL, ObjectiveWeights(), SolverSettings(max_iterations=20),
                         AllocationSettings(load_estimate="static"), 1 / 400)
    for _ in range(300):
        w = dia.allocate(np.zeros(3), np.array([4.0, 0.0, 0.0]), np.zeros(3), req, 0.0)
    miss = np.abs(w.model_error)
    assert math.hypot(miss[0], miss[1]) < 0.12 * max(math.hypot(req[0], req[1]), 1.0)
    assert miss[2] < 0.04 * max(abs(req[2]), 1.0)
