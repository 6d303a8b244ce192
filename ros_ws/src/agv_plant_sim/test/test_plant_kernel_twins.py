"""The compiled plant substep against the readable agv_vehicle functions it inlines: the vertical
loads (quasi_static_loads), the body forces (body_forces), their sum and yaw moment
(generalized_forces), the two-track accelerations (body_accelerations), the pose update
(world_velocity) and the load-transfer filters (LoadTransferFilter.step). One substep from random
states and commands must agree to 1e-12 (relative), so the readable code stays the reference."""

import numpy as np
import pytest

from agv_plant_sim import _kernel as K
from agv_plant_sim.plant import Plant, PlantSettings
from agv_vehicle import LoadTransferFilter, load_vehicle_params

PARAMS = load_vehicle_params()


def close(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return np.allclose(a, b, rtol=1e-12, atol=1e-12 * max(1.0, float(np.max(np.abs(b)))))


@pytest.mark.parametrize("seed", range(20))
def test_one_substep_equals_the_readable_functions(seed):
    rng = np.random.default_rng(seed)
    plant = Plant(PARAMS, PlantSettings(integration_step=PARAMS.control.sample_time))
    m = plant.model
    s = np.zeros(K.N_STATE)
    s[K.X:K.PSI + 1] = rng.uniform(-10, 10, 2).tolist() + [rng.uniform(-3, 3)]
    s[K.VX:K.R + 1] = rng.uniform(-8, 8), rng.uniform(-3, 3), rng.uniform(-2, 2)
    s[K.OMEGA] = rng.uniform(-30, 30, 4)
    s[K.DELTA] = rng.uniform(-1.5, 1.5, 4)
    s[K.DELTA_RATE] = rng.uniform(-3, 3, 4)
    s[K.DRIVE_TORQUE] = rng.uniform(-300, 300, 4)
    s[K.STEER_TORQUE] = rng.uniform(-100, 100, 4)
    s[K.KAPPA] = rng.uniform(-0.1, 0.1, 4)
    s[K.ALPHA] = rng.uniform(-0.15, 0.15, 4)
    s[K.LOAD_FILTER] = rng.uniform(-8, 8, 4)
    before = s.copy()
    out = np.zeros(K.N_OUT)
    K.advance(s, rng.uniform(-40, 40, 4), rng.uniform(-4, 4, 4), 1, plant._p, m.tyre.coeffs, np.ones(4), out)

    # Loads from the filtered accelerations of the state before the substep.
    assert close(out[K.OUT_FZ], m.quasi_static_loads(before[K.AX_F], before[K.AY_F]))
    # Forces rotated by the steer angle they acted at, summed with their yaw moment.
    fxb, fyb = m.body_forces(out[K.OUT_FX], out[K.OUT_FY], before[K.DELTA])
    fx_total, fy_total, mz = m.generalized_forces(fxb, fyb)
    assert close(out[K.OUT_ACCEL], [fx_total / m.mass, fy_total / m.mass, mz / m.yaw_inertia])
    # Semi-implicit Euler: velocities from the two-track equations, then the pose with the new ones.
    vx, vy, r = before[K.VX:K.R + 1]
    vx_dot, vy_dot, r_dot = m.body_accelerations(vx, vy, r, fx_total, fy_total, mz)
    h = plant.h
    assert close(s[K.VX:K.R + 1], [vx + h * vx_dot, vy + h * vy_dot, r + h * r_dot])
    xd, yd = m.world_velocity(before[K.PSI], s[K.VX], s[K.VY])
    assert close(s[K.X:K.PSI + 1], [before[K.X] + h * xd, before[K.Y] + h * yd, before[K.PSI] + h * s[K.R]])
    # Load-transfer filters, one exact ZOH step with the substep's accelerations.
    filt = LoadTransferFilter(m, h)
    filt.state = before[K.LOAD_FILTER].copy()
    filt.step(out[K.OUT_AX], out[K.OUT_AY])
    assert close(s[K.LOAD_FILTER], filt.state)
