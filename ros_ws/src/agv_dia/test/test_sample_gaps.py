"""A realtime DIA node that dropped stale samples solves the newest one next: the wheel
accelerations it hands the servos are the change over the gap divided by the gap, not by one
sample time (that read 1602 rad/s^2 once, past the servos' plausibility bound, and held them)."""

import numpy as np

from agv_dia.tracking import PathFrame
from agv_trajectory.manoeuvres import generate


def test_the_wheel_acceleration_spans_the_gap(make_dia):
    traj = generate("straight")
    frame = PathFrame()
    dia = make_dia()
    outs = {}
    for k, elapsed in ((400, None), (404, 4 * dia.ts)):    # 1 s into the launch; then three dropped
        theta = frame.update(traj.pose[k][2], traj.velocity[k], traj.acceleration[k])
        kinematics = dia.prepare(traj.pose[k], traj.velocity[k], traj.acceleration[k])
        outs[k] = dia.solve(kinematics, np.zeros(3), theta, None, elapsed)
    change = outs[404].omega - outs[400].omega
    assert np.abs(change).max() > 0.05                       # the wheels speed up over the gap
    np.testing.assert_allclose(outs[404].omega_dot, change / (4 * dia.ts), rtol=1e-12)
    # and that is the reference's acceleration at the wheels: a = Re * omega_dot
    assert abs(float(np.mean(outs[404].omega_dot)) * dia.model.wheel_radius - traj.acceleration[402][0]) < 0.5
