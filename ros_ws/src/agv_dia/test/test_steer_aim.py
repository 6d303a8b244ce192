"""The solver's aim room at low speed: where the lateral slip gives no force (at rest) the steer
angle is free in the objective, and only the box keeps each wheel near its ideal angle."""

import math

import numpy as np
import pytest

from agv_dia.tracking import PathFrame
from agv_trajectory.manoeuvres import generate

@pytest.mark.parametrize("lateral, yaw", [(-0.3, -1.0), (0.3, -0.3), (-0.3, 0.3), (0.3, 1.0)])
def test_at_rest_each_steer_turns_straight_to_its_ideal_angle(make_dia, lateral, yaw):
    """The crab's start: at rest the reference accelerates sideways, so every ideal angle jumps from
    0 to 90 deg, while the tracking asks a little lateral and yaw. At rest the lateral slip gives no
    force, so the objective would let the solver aim a wheel's force by steering it anywhere: left
    free, all four turn the wrong way round and end at -89 deg, rolling backwards (a flip nobody
    planned). Each wheel must instead stay within its aim room of its ideal angle or turn towards it
    at the rate limit, and end at +90 deg."""
    dia = make_dia()
    room, step = dia.solver.settings.aim_room, dia.solver.settings.steer_rate * dia.ts
    traj = generate("crab")
    frame = PathFrame()
    deltas, ideals = [], []
    for k in range(int(round(0.8 / dia.ts))):
        theta = frame.update(traj.pose[k][2], traj.velocity[k], traj.acceleration[k])
        along = math.hypot(traj.acceleration[k][0], traj.acceleration[k][1])
        out = dia.allocate(traj.pose[k], traj.velocity[k], traj.acceleration[k], np.array([along, lateral, yaw]),
                           theta, ground_velocity=traj.velocity[k])
        deltas.append(out.delta.copy())
        ideals.append(out.delta_ideal.copy())
    deltas, ideals = np.array(deltas), np.array(ideals)
    off = np.abs(deltas - ideals)
    moves = np.diff(deltas, axis=0)
    assert np.all(np.abs(moves) <= step + 1e-9)
    turning = off[1:] > room + 1e-9           # outside the room: only on the way in, at the rate limit
    np.testing.assert_allclose(np.abs(moves[turning]), step, rtol=1e-6)
    assert np.all(np.sign(moves[turning]) == np.sign((ideals[1:] - deltas[:-1])[turning]))
    np.testing.assert_allclose(ideals[-1], math.pi / 2)
    assert np.all(off[-100:] <= room + 1e-9), np.degrees(deltas[-1])
