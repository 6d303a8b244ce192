"""The compiled end of a DIA sample (``_kernels.wheel_references``) against the readable kinematics
it compiles in (corner_velocities, wheel_plane_velocities, slip_denominator), and the compiled flip
planning (``_kernels.plan_flip``) against its rule written out in numpy."""

import math

import numpy as np
import pytest

from agv_dia import _kernels
from agv_dia.allocation import FLIP_LEAD
from agv_vehicle import kinematics, load_vehicle_params

DIA_TRAVEL = load_vehicle_params().steer.travel_limit     # [rad]


def readable_wheel_speeds(dia, vcx, vcy, delta_ref, kappa_ref, ground):
    """omega from the reference's corner velocities and, with ``ground``, held so that the slip it
    implies on the ground velocity along the wheel is within +-slip_guard."""
    m = dia.model
    vwx, _ = kinematics.wheel_plane_velocities(vcx, vcy, delta_ref)
    omega = (vwx + kappa_ref * kinematics.slip_denominator(vwx, m.v_floor)) / m.wheel_radius
    if ground is None:
        return omega
    gcx, gcy = kinematics.corner_velocities(ground[0], ground[1], ground[2], m.x_w, m.y_w)
    gwx, _ = kinematics.wheel_plane_velocities(gcx, gcy, delta_ref)
    d = kinematics.slip_denominator(gwx, m.v_floor)
    implied = (omega * m.wheel_radius - gwx) / d
    held = (gwx + np.clip(implied, -dia.slip_guard, dia.slip_guard) * d) / m.wheel_radius
    return np.where(np.abs(implied) > dia.slip_guard, held, omega)


def wheel_case(seed):
    rng = np.random.default_rng(seed)
    vcx, vcy = rng.uniform(-8, 8, 4), rng.uniform(-3, 3, 4)
    spread = 1.25 if seed % 3 == 0 else 0.5      # a third of the cases reach past the travel
    delta = rng.uniform(-spread, spread, 4) * DIA_TRAVEL
    kappa = rng.uniform(-0.08, 0.08, 4)
    ground = np.array([rng.uniform(-8, 8), rng.uniform(-3, 3), rng.uniform(-2, 2)]) if seed % 2 else None
    return vcx, vcy, delta, kappa, ground, rng.uniform(-3, 3, 4)


def run_wheel_references(dia, vcx, vcy, delta, kappa, ground, warm):
    omega, delta_ref, warm_ref = np.empty(4), delta.copy(), warm.copy()
    clipped, guarded = _kernels.wheel_references(vcx, vcy, delta_ref, kappa, warm_ref, dia._wheel_rules,
                                                 ground is not None, np.zeros(3) if ground is None else ground,
                                                 omega)
    return omega, delta_ref, warm_ref, clipped, guarded


@pytest.mark.parametrize("seed", range(30))
def test_wheel_speeds_equal_the_readable_kinematics(make_dia, seed):
    dia = make_dia()
    vcx, vcy, delta, kappa, ground, warm = wheel_case(seed)
    limit = dia.travel_limit
    expected_delta = np.clip(delta, -limit, limit)
    expected = readable_wheel_speeds(dia, vcx, vcy, expected_delta, kappa, ground)
    omega, delta_ref, warm_ref, clipped, guarded = run_wheel_references(dia, vcx, vcy, delta, kappa, ground, warm)
    np.testing.assert_allclose(omega, expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(delta_ref, expected_delta)
    np.testing.assert_array_equal(warm_ref, np.clip(warm, -limit, limit))
    assert clipped == int(np.sum(np.abs(delta) > limit))
    if ground is None:
        assert guarded == 0
        return
    # First principles: a guarded speed implies exactly the guard's slip on the ground, the others
    # keep the reference's speed.
    m = dia.model
    gcx, gcy = kinematics.corner_velocities(*ground, m.x_w, m.y_w)
    gwx, _ = kinematics.wheel_plane_velocities(gcx, gcy, expected_delta)
    implied = (omega * m.wheel_radius - gwx) / kinematics.slip_denominator(gwx, m.v_floor)
    unguarded = readable_wheel_speeds(dia, vcx, vcy, expected_delta, kappa, None)
    held = ~np.isclose(omega, unguarded, rtol=1e-12, atol=1e-12)
    assert guarded == int(held.sum())
    np.testing.assert_allclose(np.abs(implied[held]), dia.slip_guard, rtol=1e-9)
    assert np.all(np.abs(implied) <= dia.slip_guard * (1 + 1e-9))


def readable_flip(dia, delta_ideal, previous, transit):
    """The flip rule in numpy: forced flips (a jump beyond pi/2) first; else, with no wheel turning,
    the outward-moving wheel that reaches the travel less the slip room within FLIP_LEAD (its rate
    capped at the transit rate), the nearest first."""
    change = delta_ideal - previous
    flip = np.zeros(4)
    forced = np.abs(change) > 0.5 * math.pi
    flip[forced] = np.round(change[forced] / math.pi) * math.pi
    if forced.any() or transit.any():
        return flip
    rate = np.clip(change / dia.ts, -dia.transit_rate, dia.transit_rate)
    room = dia.travel_limit - dia.slip_room - np.abs(rate) * FLIP_LEAD - np.abs(delta_ideal)
    due = (np.sign(delta_ideal) * rate > 0.0) & (room < 0.0)
    if due.any():
        i = int(np.argmin(np.where(due, room, np.inf)))
        flip[i] = -math.copysign(math.pi, delta_ideal[i])
    return flip


def flip_case(dia, seed):
    """Ideal angles near the planning edge, moving at rates around the transit rate; every fifth
    case has a wheel the reference kinematics flipped at its limit, every fourth wheels turning."""
    rng = np.random.default_rng(seed)
    edge = dia.travel_limit - dia.slip_room
    delta_ideal = rng.choice([-1.0, 1.0], 4) * rng.uniform(edge - 0.15, edge, 4)
    previous = delta_ideal - rng.uniform(-1.5, 1.5, 4) * dia.transit_rate * dia.ts
    if seed % 5 == 0:
        previous[rng.integers(4)] += math.pi
    transit = rng.random(4) < (0.2 if seed % 4 == 0 else 0.0)
    return delta_ideal, previous, transit, rng.choice([-1.0, 1.0], 4)


@pytest.mark.parametrize("seed", range(40))
def test_flip_planning_equals_its_rule(make_dia, seed):
    dia = make_dia()
    edge = dia.travel_limit - dia.slip_room
    delta_ideal, previous, transit, direction = flip_case(dia, seed)
    backwards = direction < 0.0
    expected = readable_flip(dia, delta_ideal, previous, transit)
    ideal_out, direction_out, backwards_out, flip = delta_ideal.copy(), direction.copy(), backwards.copy(), np.empty(4)
    planned = _kernels.plan_flip(ideal_out, direction_out, previous, backwards_out, transit, dia._flip_rules, flip)
    np.testing.assert_array_equal(flip, expected)
    planned_now = (flip != 0.0) & (np.abs(delta_ideal - previous) <= 0.5 * math.pi)
    assert planned == int(planned_now.sum()) <= 1
    np.testing.assert_array_equal(ideal_out, delta_ideal + np.where(planned_now, flip, 0.0))
    np.testing.assert_array_equal(direction_out, np.where(planned_now, -direction, direction))
    np.testing.assert_array_equal(backwards_out, np.where(planned_now, ~backwards, backwards))
    if planned:
        assert abs(ideal_out[planned_now][0]) < edge            # onto the other branch, inside the travel


def test_the_random_cases_reach_every_branch(make_dia):
    """The cases above reach every branch: forced, planned and no flips, flips held back by a
    turning wheel, references past the travel, guarded and free wheel speeds."""
    dia = make_dia()
    flips = set()
    for seed in range(40):
        delta_ideal, previous, transit, _ = flip_case(dia, seed)
        forced = np.abs(delta_ideal - previous) > 0.5 * math.pi
        unheld = readable_flip(dia, delta_ideal, previous, np.zeros(4, bool))
        held = transit.any() and not forced.any() and unheld.any()
        flips.add("forced" if forced.any() else "held" if held else "planned" if unheld.any() else "none")
    assert flips == {"forced", "planned", "held", "none"}
    clipped = guarded = free = 0
    for seed in range(30):
        case = wheel_case(seed)
        _, _, _, c, g = run_wheel_references(dia, *case)
        clipped, guarded = clipped + c, guarded + g
        free += 4 - g if case[4] is not None else 0
    assert clipped > 0 and guarded > 0 and free > 0
