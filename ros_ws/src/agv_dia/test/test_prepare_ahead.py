"""The node prepares a sample's reference kinematics when the reference arrives, which with the
trajectory's look-ahead is before the previous sample is solved. That order must not change a
single output: prepare() and solve() keep separate state (test: the same manoeuvre allocated in
order and with every reference prepared 1, 3 and 6 samples ahead (6: a realtime run's), bit for bit)."""

import numpy as np
import pytest

from agv_dia.tracking import PathFrame
from agv_trajectory.manoeuvres import generate


def allocate_all(dia, traj, ahead: int) -> np.ndarray:
    frame = PathFrame()
    prepared = {}
    outputs = []
    n = len(traj)
    for k in range(n):
        for j in range(k, min(k + ahead + 1, n)):     # prepare up to `ahead` samples early
            if j not in prepared:
                prepared[j] = (dia.prepare(traj.pose[j], traj.velocity[j], traj.acceleration[j]),
                               frame.update(traj.pose[j][2], traj.velocity[j], traj.acceleration[j]))
        kin, theta = prepared.pop(k)
        out = dia.solve(kin, traj.acceleration[k] * 1.05, theta)     # a command U off the reference
        outputs.append(np.concatenate([out.omega, out.delta, out.kappa, out.alpha, out.fz, out.model_error]))
    return np.array(outputs)


@pytest.mark.parametrize("ahead", [1, 3, 6])
def test_preparing_ahead_gives_identical_outputs(make_dia, ahead):
    traj = generate("lane_change")
    in_order = allocate_all(make_dia(), traj, ahead=0)
    early = allocate_all(make_dia(), traj, ahead=ahead)
    assert np.all(np.isfinite(in_order))
    np.testing.assert_array_equal(early, in_order)


def test_allocate_is_prepare_then_solve(make_dia):
    traj = generate("j_turn")
    a, b = make_dia(), make_dia()
    frame = PathFrame()
    for k in range(0, len(traj), 7):
        theta = frame.update(traj.pose[k][2], traj.velocity[k], traj.acceleration[k])
        u = traj.acceleration[k]
        one = a.allocate(traj.pose[k], traj.velocity[k], traj.acceleration[k], u, theta)
        two = b.solve(b.prepare(traj.pose[k], traj.velocity[k], traj.acceleration[k]), u, theta)
        np.testing.assert_array_equal(one.omega, two.omega)
        np.testing.assert_array_equal(one.delta, two.delta)
