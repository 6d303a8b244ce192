"""DIA residual Jacobian against central finite differences, for both steer-rate modes, with
standstill alignment weights and backward-rolling wheels."""

import numpy as np
import pytest

from agv_dia.objective import DiaObjective, ObjectiveWeights, SampleContext
from agv_vehicle import kinematics


def context(model, rng, direction):
    vx, vy, r = rng.uniform(-6, 6), rng.uniform(-2, 2), rng.uniform(-1, 1)
    vcx, vcy = kinematics.corner_velocities(vx, vy, r, model.x_w, model.y_w)
    z_prev = np.concatenate([rng.uniform(-0.05, 0.05, 4), np.arctan2(vcy, vcx) + rng.uniform(-0.1, 0.1, 4)])
    return SampleContext(vcx, vcy, rng.uniform(600, 1700, 4), rng.uniform(-8, 8, 3), rng.uniform(-1, 1),
                         z_prev, rng.uniform(-0.05, 0.05, 4), np.arctan2(vcy, vcx),
                         rng.uniform(0, 1, 4), direction, mu_scale=0.9)


@pytest.mark.parametrize("rate_on_alpha", [True, False])
@pytest.mark.parametrize("seed", range(4))
def test_residual_jacobian_matches_finite_differences(model, rate_on_alpha, seed):
    rng = np.random.default_rng(seed)
    obj = DiaObjective(model, ObjectiveWeights(rate_on_alpha=rate_on_alpha), 1 / 400)
    ctx = context(model, rng, np.array([1.0, -1.0, 1.0, -1.0]) if seed % 2 else np.ones(4))
    z = ctx.z_prev + np.concatenate([rng.uniform(-0.05, 0.05, 4), rng.uniform(-0.05, 0.05, 4)])
    ev = obj.evaluate(z, ctx)
    num = np.empty_like(ev.jac)
    h = 1e-7
    for i in range(8):
        dz = np.zeros(8)
        dz[i] = h
        num[:, i] = (obj.evaluate(z + dz, ctx).r - obj.evaluate(z - dz, ctx).r) / (2 * h)
    scale = np.maximum(np.abs(num), 1e-4 * np.abs(num).max())
    assert np.max(np.abs(ev.jac - num) / scale) < 1e-5
    assert ev.h == pytest.approx(float(ev.r @ ev.r))


def test_model_error_is_force_over_mass_minus_command(model):
    obj = DiaObjective(model, ObjectiveWeights(), 1 / 400)
    vcx, vcy = kinematics.corner_velocities(5.0, 0.0, 0.0, model.x_w, model.y_w)
    ctx = SampleContext(vcx, vcy, model.fz_static, np.array([1.0, 0.5, 0.2]), 0.0, np.zeros(8),
                        np.zeros(4), np.zeros(4), np.zeros(4), np.ones(4))
    z = np.concatenate([np.full(4, 0.01), np.zeros(4)])
    ev = obj.evaluate(z, ctx)
    f = model.allocation_forces(z[:4], z[4:], vcx, vcy, model.fz_static).force
    np.testing.assert_allclose(ev.model_error, [f[0] / model.mass - 1.0, f[1] / model.mass - 0.5,
                                                f[2] / model.yaw_inertia - 0.2])


def test_non_finite_input_raises_named(model):
    obj = DiaObjective(model, ObjectiveWeights(), 1 / 400)
    vcx, vcy = kinematics.corner_velocities(5.0, 0.0, 0.0, model.x_w, model.y_w)
    ctx = SampleContext(vcx, vcy, np.array([np.nan, 1000, 1000, 1000]), np.zeros(3), 0.0, np.zeros(8),
                        np.zeros(4), np.zeros(4), np.zeros(4), np.ones(4))
    with pytest.raises(ValueError, match="fz"):
        obj.evaluate(np.zeros(8), ctx)


def test_weights_validated():
    with pytest.raises(ValueError, match="q4"):
        ObjectiveWeights(q4=-1.0)
    with pytest.raises(ValueError, match="q1"):
        ObjectiveWeights(q1=0.0)
