"""The compiled kinematics (``_kernels.corner_velocity``, ``to_wheel_plane``) that the allocation,
the plant and the encoder model use, against the readable numpy functions of kinematics.py, over
random inputs to 1e-12."""

import math

import numpy as np
import pytest

from agv_vehicle import _kernels, kinematics, load_vehicle_params

X_W, Y_W = kinematics.wheel_positions(load_vehicle_params())


@pytest.mark.parametrize("seed", range(20))
def test_corner_and_wheel_plane_velocities_equal_their_kernels(seed):
    rng = np.random.default_rng(seed)
    vx, vy, r = rng.uniform(-15, 15), rng.uniform(-5, 5), rng.uniform(-4, 4)
    delta = rng.uniform(-6.1, 6.1, 4)
    vcx, vcy = kinematics.corner_velocities(vx, vy, r, X_W, Y_W)
    vwx, vwy = kinematics.wheel_plane_velocities(vcx, vcy, delta)
    for i in range(4):
        kx, ky = _kernels.corner_velocity(vx, vy, r, X_W[i], Y_W[i])
        assert kx == pytest.approx(vcx[i], rel=1e-12, abs=1e-12) and ky == pytest.approx(vcy[i], rel=1e-12, abs=1e-12)
        wx, wy = _kernels.to_wheel_plane(kx, ky, math.cos(delta[i]), math.sin(delta[i]))
        assert wx == pytest.approx(vwx[i], rel=1e-12, abs=1e-12) and wy == pytest.approx(vwy[i], rel=1e-12, abs=1e-12)
