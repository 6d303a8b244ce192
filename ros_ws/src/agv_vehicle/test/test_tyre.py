"""Magic Formula tyre: peaks, stiffness, symmetry, combined slip and analytic derivatives."""

import math

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from agv_vehicle import TyreModelError

FZ = 1194.3675


def test_pure_longitudinal_peak_at_six_percent_with_value_mu_fz(model, params):
    res = minimize_scalar(lambda k: -model.tyre.pure_longitudinal(k, FZ), bounds=(0.0, 0.3),
                          method="bounded", options={"xatol": 1e-10})
    assert res.x == pytest.approx(0.06, rel=0.01)
    assert -res.fun == pytest.approx(params.tyre.longitudinal.mu_peak * FZ, rel=1e-9)


def test_pure_lateral_peak_at_tan_seven_degrees(model, params):
    res = minimize_scalar(lambda a: -model.tyre.pure_lateral(a, FZ), bounds=(0.0, 0.5),
                          method="bounded", options={"xatol": 1e-10})
    assert res.x == pytest.approx(math.tan(math.radians(7.0)), rel=0.01)
    assert -res.fun == pytest.approx(params.tyre.lateral.mu_peak * FZ, rel=1e-9)


def test_initial_slope_is_slip_stiffness(model, params):
    h = 1e-7
    kx = (model.tyre.pure_longitudinal(h, FZ) - model.tyre.pure_longitudinal(-h, FZ)) / (2 * h)
    ky = (model.tyre.pure_lateral(h, FZ) - model.tyre.pure_lateral(-h, FZ)) / (2 * h)
    assert kx == pytest.approx(params.tyre.longitudinal.slip_stiffness * FZ, rel=1e-6)
    assert ky == pytest.approx(params.tyre.lateral.slip_stiffness * FZ, rel=1e-6)
    # docs/model.md section 3 table: c = BCD = 49.7 and 25.8.
    assert params.tyre.longitudinal.slip_stiffness == pytest.approx(49.7, abs=0.05)
    assert params.tyre.lateral.slip_stiffness == pytest.approx(25.8, abs=0.05)


def test_curves_are_odd(model):
    x = np.linspace(0.0, 1.0, 101)
    np.testing.assert_allclose(model.tyre.pure_longitudinal(-x, FZ), -model.tyre.pure_longitudinal(x, FZ))
    np.testing.assert_allclose(model.tyre.pure_lateral(-x, FZ), -model.tyre.pure_lateral(x, FZ))
    k, a = np.meshgrid(np.linspace(-0.5, 0.5, 21), np.linspace(-0.5, 0.5, 21))
    f = model.tyre.forces(k, a, FZ)
    g = model.tyre.forces(-k, -a, FZ)
    np.testing.assert_allclose(g.fx, -f.fx, atol=1e-9)
    np.testing.assert_allclose(g.fy, -f.fy, atol=1e-9)


def test_sliding_friction_matches_table(params):
    assert params.tyre.longitudinal.sliding_friction == pytest.approx(0.60, abs=0.01)
    assert params.tyre.lateral.sliding_friction == pytest.approx(0.78, abs=0.01)


def test_combined_slip_inside_friction_circle(model, params):
    k, a = np.meshgrid(np.linspace(-1.0, 1.0, 201), np.linspace(-1.0, 1.0, 201))
    f = model.tyre.forces(k, a, FZ)
    resultant = np.hypot(f.fx, f.fy) / (params.tyre.longitudinal.mu_peak * FZ)
    # docs/model.md section 3: the combined force stays within about 1 % of the friction circle.
    assert resultant.max() <= 1.01


def test_combined_reduces_to_pure_slip(model):
    x = np.linspace(-0.8, 0.8, 81)
    f = model.tyre.forces(x, np.zeros_like(x), FZ)
    np.testing.assert_allclose(f.fx, model.tyre.pure_longitudinal(x, FZ), rtol=1e-12)
    np.testing.assert_allclose(f.fy, 0.0, atol=1e-12)
    f = model.tyre.forces(np.zeros_like(x), x, FZ)
    np.testing.assert_allclose(f.fy, model.tyre.pure_lateral(x, FZ), rtol=1e-12)
    np.testing.assert_allclose(f.fx, 0.0, atol=1e-12)


def test_weighting_values_quoted_in_design(model):
    # Gx at the lateral peak slip (small kappa) and Gy at the longitudinal peak slip (small alpha),
    # docs/model.md section 3: about 0.45 and 0.64.
    a_peak, k_small, a_small = math.tan(math.radians(7)), 1e-4, 1e-4
    gx = model.tyre.forces(k_small, a_peak, FZ).fx / model.tyre.pure_longitudinal(k_small, FZ)
    gy = model.tyre.forces(0.06, a_small, FZ).fy / model.tyre.pure_lateral(a_small, FZ)
    assert gx == pytest.approx(0.45, abs=0.01)
    assert gy == pytest.approx(0.64, abs=0.01)


def test_forces_scale_with_load_and_friction(model):
    f1 = model.tyre.forces(0.03, 0.05, 1000.0)
    f2 = model.tyre.forces(0.03, 0.05, 2000.0, mu_scale=0.5)
    np.testing.assert_allclose([f2.fx, f2.fy], [f1.fx, f1.fy], rtol=1e-12)
    lifted = model.tyre.forces(0.1, 0.1, -50.0)
    assert lifted.fx == 0.0 and lifted.fy == 0.0


@pytest.mark.parametrize("load_sensitivity", [0.0, -0.2])
def test_partial_derivatives_match_central_differences(params, load_sensitivity):
    from dataclasses import replace

    from agv_vehicle import TyreModel
    tyre = TyreModel(replace(params.tyre, load_sensitivity=load_sensitivity))
    rng = np.random.default_rng(1)
    kappa = rng.uniform(-0.3, 0.3, 200)
    alpha = rng.uniform(-0.4, 0.4, 200)
    fz = rng.uniform(300.0, 2500.0, 200)
    t = tyre.forces(kappa, alpha, fz, mu_scale=0.9, derivatives=True)
    for wrt, (dfx, dfy), step in (("kappa", (t.dfx_dkappa, t.dfy_dkappa), 1e-6),
                                  ("alpha", (t.dfx_dalpha, t.dfy_dalpha), 1e-6),
                                  ("fz", (t.dfx_dfz, t.dfy_dfz), 1e-3)):
        args = dict(kappa=kappa, alpha=alpha, fz=fz)
        hi = dict(args, **{wrt: args[wrt] + step})
        lo = dict(args, **{wrt: args[wrt] - step})
        fp, fm = tyre.forces(**hi, mu_scale=0.9), tyre.forces(**lo, mu_scale=0.9)
        num_x = (fp.fx - fm.fx) / (2 * step)
        num_y = (fp.fy - fm.fy) / (2 * step)
        scale_x = np.maximum(np.abs(num_x), 1e-3 * np.abs(num_x).max())
        scale_y = np.maximum(np.abs(num_y), 1e-3 * np.abs(num_y).max())
        assert np.max(np.abs(dfx - num_x) / scale_x) < 1e-6, wrt
        assert np.max(np.abs(dfy - num_y) / scale_y) < 1e-6, wrt


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_input_names_the_quantity(model, bad):
    with pytest.raises(TyreModelError, match="alpha"):
        model.tyre.forces(np.zeros(4), np.array([0.0, bad, 0.0, 0.0]), np.full(4, FZ))
    with pytest.raises(ValueError, match="fz"):
        model.tyre.forces(np.zeros(4), np.zeros(4), np.array([bad, 0.0, 0.0, 0.0]))


def test_utilisation_is_the_force_over_the_adhesion(model, params):
    """Four wheels at their pure longitudinal peak use all of it; the same forces on a floor of half
    the friction are twice its adhesion; lifted wheels have none to use."""
    tp = params.tyre
    peak = max(tp.longitudinal.mu_peak, tp.lateral.mu_peak)
    fz = np.array([1000.0, 1200.0, 1100.0, 1300.0])
    fx = tp.longitudinal.mu_peak * fz
    f = model.tyre.forces(np.full(4, 0.06), np.zeros(4), fz)
    assert model.tyre.utilisation(fx, np.zeros(4), fz) == pytest.approx(tp.longitudinal.mu_peak / peak, rel=1e-12)
    assert model.tyre.utilisation(f.fx, f.fy, fz) == pytest.approx(tp.longitudinal.mu_peak / peak, rel=1e-3)
    assert model.tyre.utilisation(fx, np.zeros(4), fz, 0.5) == pytest.approx(2 * tp.longitudinal.mu_peak / peak)
    assert model.tyre.utilisation(fx, np.zeros(4), fz, [0.5, 0.5, 1.0, 1.0]) == pytest.approx(
        fx.sum() / (peak * (0.5 * fz[:2].sum() + fz[2:].sum())))
    assert model.tyre.utilisation(np.zeros(4), np.zeros(4), np.zeros(4)) == 0.0
