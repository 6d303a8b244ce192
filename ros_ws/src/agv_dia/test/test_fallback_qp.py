"""The fallback step compiled: the box QP by the active-set method against OSQP (the readable
solver it stands in front of), the line search against a plain loop over the objective, and the
solver's samples that need the fallback (the J-turn's start from rest) the same with either."""

import math

import numpy as np
import pytest

from agv_dia import _kernels
from agv_dia.objective import N_Z
from agv_dia.solver import ACTIVE_SET_ITERATIONS, BoxQP, SolverSettings
from agv_dia.tracking import PathFrame
from agv_trajectory.manoeuvres import generate


def random_box_qp(rng):
    a = rng.normal(size=(N_Z, N_Z)) * rng.uniform(0.1, 10.0, N_Z)
    hess = a @ a.T + 1e-3 * np.eye(N_Z)
    grad = rng.normal(size=N_Z) * 10.0
    lo, hi = -rng.uniform(0.0, 1.0, N_Z), rng.uniform(0.0, 1.0, N_Z)
    lo[rng.uniform(size=N_Z) < 0.15] = 0.0         # bounds through the start point, as the step box has
    hi[rng.uniform(size=N_Z) < 0.15] = 0.0
    return hess, grad, lo, hi


def test_active_set_solves_the_box_qp_as_osqp_does():
    rng = np.random.default_rng(7)
    work, osqp = _kernels.box_qp_work(), BoxQP()
    iterations, active_bounds = [], 0
    for _ in range(500):
        hess, grad, lo, hi = random_box_qp(rng)
        it = _kernels.box_qp(hess, grad, lo, hi, work.x, work, ACTIVE_SET_ITERATIONS)
        assert it >= 0
        iterations.append(it)
        x, reference = work.x.copy(), osqp.solve(hess, grad, lo, hi)
        f = lambda s: 0.5 * s @ hess @ s + grad @ s          # noqa: E731
        assert np.all(x >= lo) and np.all(x <= hi)
        assert f(x) <= f(reference) + 1e-9 * (1.0 + abs(f(reference)))     # never worse than OSQP's
        # OSQP stops at its tolerances (off by up to 3e-5 on the worse-conditioned of these);
        # the active set meets the optimality conditions below to round-off.
        np.testing.assert_allclose(x, reference, atol=1e-4)
        # KKT: zero gradient on the free variables, pointing out of the box on the bounds it holds.
        g = hess @ x + grad
        free = (x > lo + 1e-12) & (x < hi - 1e-12)
        assert np.all(np.abs(g[free]) <= 1e-8 * (1.0 + np.abs(grad).max()))
        at_lower, at_upper = (x <= lo + 1e-12) & (lo < hi), (x >= hi - 1e-12) & (lo < hi)
        assert np.all(g[at_lower] >= -1e-8) and np.all(g[at_upper] <= 1e-8)
        active_bounds += int((~free).sum())
    assert active_bounds > 500 and max(iterations) < ACTIVE_SET_ITERATIONS


def test_active_set_gives_up_on_a_reduced_hessian_that_is_not_positive_definite():
    work = _kernels.box_qp_work()
    hess = np.diag([1.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0])      # no curvature along one variable
    assert _kernels.box_qp(hess, np.ones(N_Z), -np.ones(N_Z), np.ones(N_Z), work.x, work, 40) == -1


def test_compiled_line_search_takes_the_first_armijo_step(make_dia, model):
    dia = make_dia()
    solver, obj = dia.solver, dia.solver.objective
    from test_solver import cornering_context
    ctx, z0 = cornering_context(model, 0.004)
    ev = obj.evaluate(z0, ctx)
    grad = 2.0 * ev.jac.T @ ev.r
    for length in (1e-4, 1e-2, 0.3):                    # steps needing 0, some and many backtracks
        step = -length * grad / np.abs(grad).max()
        slope = float(grad @ step)
        t, expected = 1.0, None
        for _ in range(solver.settings.max_backtracks):
            trial = obj.evaluate(ev.z + t * step, ctx)
            if trial.h <= ev.h + solver.settings.armijo * t * slope:
                expected = trial
                break
            t *= solver.settings.backtrack
        got = solver._line_search(ev, step, slope, obj.kernel_sample(ctx))
        assert (got is None) == (expected is None)
        if got is not None:
            np.testing.assert_array_equal(got.z, expected.z)
            assert got.h == expected.h


def start_from_rest(dia, seconds: float = 0.3):
    """The J-turn's first samples with the small lateral and yaw corrections the tracking asks at
    rest (from the estimate's noise): at rest the lateral slip gives no force, so the Hessian is
    singular there and most samples take the fallback (89 % of the first 0.35 s in closed loop)."""
    traj = generate("j_turn")
    frame = PathFrame()
    out = []
    for k in range(int(round(seconds / dia.ts))):
        theta = frame.update(traj.pose[k][2], traj.velocity[k], traj.acceleration[k])
        along = math.hypot(traj.acceleration[k][0], traj.acceleration[k][1])
        res = dia.allocate(traj.pose[k], traj.velocity[k], traj.acceleration[k], np.array([along, -0.6, -0.8]),
                           theta, ground_velocity=traj.velocity[k])
        out.append((res.kappa.copy(), res.delta.copy(), res.result.fallback_used, res.result.status))
    return out


@pytest.mark.parametrize("backstop", [False, True])
def test_fallback_samples_are_the_same_with_the_active_set_or_osqp(make_dia, backstop):
    compiled = make_dia()
    if backstop:     # the active-set method gives up at once: OSQP behind it takes every fallback
        compiled.solver._fallback_rules = compiled.solver._fallback_rules._replace(qp_iterations=0)
    reference = make_dia(solver=SolverSettings(fallback_qp="osqp"))
    a, b = start_from_rest(compiled), start_from_rest(reference)
    assert sum(used for _, _, used, _ in a) > 0.8 * len(a)
    assert all(status == "ok" for *_, status in a + b)
    for (kappa_a, delta_a, used_a, _), (kappa_b, delta_b, used_b, _) in zip(a, b):
        assert used_a == used_b
        np.testing.assert_allclose(kappa_a, kappa_b, atol=1e-6)
        np.testing.assert_allclose(delta_a, delta_b, atol=1e-6)
    counts = compiled.solver.qp_counts
    if backstop:
        assert counts["active_set"] == 0 and counts["osqp_backstop"] > 0.8 * len(a)
    else:
        assert counts["active_set"] > 0.8 * len(a) and counts["osqp_backstop"] == 0
    assert reference.solver.qp_counts["osqp"] > 0.8 * len(b)


def test_unknown_fallback_qp_solver_is_refused():
    with pytest.raises(ValueError, match="fallback_qp"):
        SolverSettings(fallback_qp="cvxopt")
