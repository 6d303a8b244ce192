"""Magic Formula tyre model with combined slip: the one tyre model of the stack.

Owns tyre forces and their analytic partial derivatives (docs/model.md, section 3). The DIA inverts
exactly this code and the simulator integrates exactly this code.

Pure slip, normalised by the vertical load:  F0 / Fz = mu(Fz) * sin(C * atan(B * x)),  x = kappa or
alpha, with B = tan(pi / (2 C)) / x_peak so that the peak (value mu * Fz) lies at x_peak.
Vertical-load scaling: mu(Fz) = s * D * (1 + e_z * (Fz - Fz0) / Fz0) with the friction scale s (road
friction relative to nominal, per wheel) and the load sensitivity e_z.
Combined slip (Pacejka weighting): Fx = Gx(kappa, alpha) * Fx0(kappa), Fy = Gy(kappa, alpha) * Fy0(alpha),
Gx = cos(atan(B_xa * alpha)), B_xa = rx1 * cos(atan(rx2 * kappa));
Gy = cos(atan(B_yk * kappa)), B_yk = ry1 * cos(atan(ry2 * alpha)).
Sign convention: kappa > 0 drives (Fx > 0 along the wheel heading); alpha > 0 gives Fy > 0 (towards the
wheel-plane +y). Everything broadcasts over arrays of any shape (four wheels, time samples).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import _kernels
from .params import TyreParams


class TyreModelError(ValueError):
    """A non-finite tyre input."""


@dataclass(frozen=True)
class TyreForces:
    """Wheel-plane tyre forces [N] and, when requested, their partial derivatives."""

    fx: np.ndarray
    fy: np.ndarray
    dfx_dkappa: np.ndarray | None = None
    dfx_dalpha: np.ndarray | None = None
    dfx_dfz: np.ndarray | None = None
    dfy_dkappa: np.ndarray | None = None
    dfy_dalpha: np.ndarray | None = None
    dfy_dfz: np.ndarray | None = None


class TyreModel:
    """Combined-slip Magic Formula tyre; coefficients derived once from :class:`TyreParams`.

    The formulas are implemented once, in the compiled kernel ``_kernels._tyre``; this class
    validates and broadcasts inputs of any shape around it.
    """

    def __init__(self, params: TyreParams):
        self.params = params
        lon, lat, comb = params.longitudinal, params.lateral, params.combined
        c = np.empty(_kernels.N_COEFFS)
        c[_kernels.BX], c[_kernels.CX], c[_kernels.DX] = lon.stiffness_factor, lon.shape, lon.mu_peak
        c[_kernels.BY], c[_kernels.CY], c[_kernels.DY] = lat.stiffness_factor, lat.shape, lat.mu_peak
        c[_kernels.RX1], c[_kernels.RX2] = comb.rx1, comb.rx2
        c[_kernels.RY1], c[_kernels.RY2] = comb.ry1, comb.ry2
        c[_kernels.FZ0], c[_kernels.EZ] = params.nominal_load, params.load_sensitivity
        self.coeffs = c
        _kernels.warm_up(c)

    def pure_longitudinal(self, kappa, fz, mu_scale=1.0):
        """Pure-slip longitudinal force Fx0 = Fx(kappa, alpha = 0) [N]."""
        kappa = np.asarray(kappa, float)
        return self.forces(kappa, np.zeros_like(kappa), fz, mu_scale).fx

    def pure_lateral(self, alpha, fz, mu_scale=1.0):
        """Pure-slip lateral force Fy0 = Fy(kappa = 0, alpha) [N]."""
        alpha = np.asarray(alpha, float)
        return self.forces(np.zeros_like(alpha), alpha, fz, mu_scale).fy

    def utilisation(self, fx, fy, fz, mu_scale=1.0) -> float:
        """The wheels' share of their adhesion: sum |F| over sum mu_scale D Fz, with D the larger
        of the two peak coefficients [-] (0 when nothing is loaded). ``mu_scale`` one or per wheel."""
        lon, lat = self.params.longitudinal, self.params.lateral
        adhesion = max(lon.mu_peak, lat.mu_peak) * float(np.sum(np.asarray(mu_scale, float) * np.asarray(fz, float)))
        return float(np.sum(np.hypot(fx, fy))) / adhesion if adhesion > 0.0 else 0.0

    def forces(self, kappa, alpha, fz, mu_scale=1.0, derivatives: bool = False,
               check: bool = True) -> TyreForces:
        """Combined-slip wheel-plane forces for longitudinal slip ``kappa`` [-], lateral slip
        ``alpha`` [-] (tan of the slip angle) and vertical load ``fz`` [N] (negative loads give zero
        force: a lifted wheel), scaled by the friction scale ``mu_scale``. With ``derivatives`` the
        six partials d(Fx, Fy)/d(kappa, alpha, Fz). Inputs broadcast against each other."""
        if (type(kappa) is np.ndarray and type(alpha) is np.ndarray and type(fz) is np.ndarray
                and kappa.ndim == 1 and kappa.dtype == np.float64 and kappa.shape == alpha.shape == fz.shape
                and alpha.dtype == fz.dtype == np.float64 and isinstance(mu_scale, float)):
            mu = np.full(kappa.shape, mu_scale)       # the per-wheel call: no broadcasting needed
        else:
            kappa, alpha, fz, mu = np.broadcast_arrays(np.asarray(kappa, float), np.asarray(alpha, float),
                                                       np.asarray(fz, float), np.asarray(mu_scale, float))
        # (a finite sum of sums has no NaN or inf in it; one that is not, is looked at input by
        # input: a sum can overflow where every value is finite)
        if check and not math.isfinite(float(kappa.sum()) + float(alpha.sum()) + float(fz.sum()) + float(mu.sum())):
            for name, v in (("kappa", kappa), ("alpha", alpha), ("fz", fz), ("mu_scale", mu)):
                if not np.all(np.isfinite(v)):
                    raise TyreModelError(f"tyre input '{name}' is not finite: {v}")
        shape = kappa.shape
        out = np.empty((8, kappa.size))
        _kernels.tyre_forces(np.ascontiguousarray(kappa).ravel(), np.ascontiguousarray(alpha).ravel(),
                             np.ascontiguousarray(fz).ravel(), np.ascontiguousarray(mu).ravel(),
                             self.coeffs, out)
        out = out.reshape((8,) + shape)
        if not derivatives:
            return TyreForces(out[_kernels.TYRE_FX], out[_kernels.TYRE_FY])
        return TyreForces(*out)          # the kernel's rows are TyreForces' fields, in order
