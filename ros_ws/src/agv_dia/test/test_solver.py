"""The compiled Gauss-Newton iterations (``_kernels.newton_phase``) against a numpy oracle of the
same rules: H = 2 J^T J, step = -H^-1 grad, taken when it is a descent direction inside the box and
Armijo holds on the true h, stop when max |s_i| / scale_i < tolerance. On a sample whose steps are
all Newton steps, the solver must reach the oracle's z and h and count the same iterations."""

import numpy as np

from agv_dia.objective import N_Z, SampleContext
from agv_dia.solver import DiaSolver, SolverSettings


def oracle(solver: DiaSolver, z0, ctx):
    st, obj = solver.settings, solver.objective
    ev = obj.evaluate(z0, ctx)
    for it in range(st.max_iterations):
        grad = 2.0 * ev.jac.T @ ev.r
        step = np.linalg.solve(2.0 * ev.jac.T @ ev.jac, -grad)
        lo, hi = np.empty(N_Z), np.empty(N_Z)
        from agv_dia import _kernels
        _kernels.step_box(ev.z, ctx.z_prev, ctx.delta_ideal, ev.alpha, ev.dalpha, solver._rules, lo, hi)
        slope = float(grad @ step)
        assert slope < 0.0 and np.all(step >= lo - 1e-12) and np.all(step <= hi + 1e-12), "not a Newton sample"
        trial = obj.evaluate(ev.z + step, ctx)
        assert trial.h <= ev.h + st.armijo * slope, "not a Newton sample"
        ev = trial
        if np.max(np.abs(step) / solver.scale) < st.tolerance:
            return ev, it + 1
    return ev, st.max_iterations


def cornering_context(model, offset: float):
    vcx, vcy = np.full(4, 4.0), np.array([0.8, 0.8, -0.6, -0.6])
    z_prev = np.concatenate([np.full(4, 0.01), np.arctan2(vcy, vcx) + offset])
    return SampleContext(vcx, vcy, model.fz_static, np.array([0.5, 3.0, 1.0]), 0.0, z_prev, np.zeros(4),
                         np.arctan2(vcy, vcx), np.zeros(4), np.ones(4)), z_prev


def test_compiled_iterations_match_the_numpy_oracle(make_dia, model):
    for offset in (0.0, 0.003, -0.004):
        dia = make_dia(solver=SolverSettings(max_iterations=5, tolerance=1e-9))
        ctx, z0 = cornering_context(model, offset)
        result = dia.solver.solve(z0.copy(), ctx)
        expected, iterations = oracle(dia.solver, z0.copy(), ctx)
        assert not result.fallback_used and result.status == "ok"
        assert result.iterations == iterations and result.newton_steps == iterations
        np.testing.assert_allclose(result.z, expected.z, rtol=0, atol=1e-12)
        np.testing.assert_allclose(result.h, expected.h, rtol=1e-12)
        assert np.all(np.diff(result.h_history) <= 0.0)     # h never rises


def test_caller_start_point_is_not_modified(make_dia, model):
    dia = make_dia()
    ctx, z0 = cornering_context(model, 0.003)
    before = z0.copy()
    dia.solver.solve(z0, ctx)
    np.testing.assert_array_equal(z0, before)

