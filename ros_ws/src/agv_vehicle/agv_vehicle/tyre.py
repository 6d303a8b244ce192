"""Magic Formula tyre model with combined slip: the one tyre model of the stack.

Owns tyre forces and their analytic partial derivatives (shared DESIGN.md section 3). The DIA inverts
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

from dataclasses import dataclass

import numpy as np

from .params import TyreParams


class TyreModelError(ValueError):
    """A non-finite tyre input."""


def _cos_atan(u):
    """cos(atan(u)) = 1 / sqrt(1 + u^2) and its derivative -u / (1 + u^2)^1.5."""
    inv = 1.0 / np.sqrt(1.0 + u * u)
    return inv, -u * inv * inv * inv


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
    """Combined-slip Magic Formula tyre; coefficients derived once from :class:`TyreParams`."""

    def __init__(self, params: TyreParams):
        self.params = params
        lon, lat, comb = params.longitudinal, params.lateral, params.combined
        self.bx, self.cx, self.dx = lon.stiffness_factor, lon.shape, lon.mu_peak
        self.by, self.cy, self.dy = lat.stiffness_factor, lat.shape, lat.mu_peak
        self.rx1, self.rx2, self.ry1, self.ry2 = comb.rx1, comb.rx2, comb.ry1, comb.ry2
        self.fz0 = params.nominal_load
        self.ez = params.load_sensitivity

    # --- pure slip -------------------------------------------------------------------------------
    @staticmethod
    def _shape(x, b, c):
        """sin(C atan(B x)) and its derivative with respect to x."""
        phi = np.arctan(b * x)
        return np.sin(c * phi), np.cos(c * phi) * c * b / (1.0 + (b * x) ** 2)

    def pure_longitudinal(self, kappa, fz, mu_scale=1.0):
        """Pure-slip longitudinal force Fx0 [N]."""
        s, _ = self._shape(np.asarray(kappa, float), self.bx, self.cx)
        return self._load_factor(fz, mu_scale)[0] * self.dx * s

    def pure_lateral(self, alpha, fz, mu_scale=1.0):
        """Pure-slip lateral force Fy0 [N]."""
        s, _ = self._shape(np.asarray(alpha, float), self.by, self.cy)
        return self._load_factor(fz, mu_scale)[0] * self.dy * s

    def _load_factor(self, fz, mu_scale):
        """Fz * mu_scale * (1 + ez (Fz - Fz0)/Fz0) and its derivative with respect to Fz."""
        fz = np.asarray(fz, float)
        k = 1.0 + self.ez * (fz - self.fz0) / self.fz0
        return mu_scale * fz * k, mu_scale * (k + fz * self.ez / self.fz0)

    # --- combined slip ---------------------------------------------------------------------------
    def forces(self, kappa, alpha, fz, mu_scale=1.0, derivatives: bool = False,
               check: bool = True) -> TyreForces:
        """Combined-slip wheel-plane forces for longitudinal slip ``kappa`` [-], lateral slip
        ``alpha`` [-] (tan of the slip angle) and vertical load ``fz`` [N] (negative loads give zero
        force: a lifted wheel). With ``derivatives`` the six partials d(Fx, Fy)/d(kappa, alpha, Fz)."""
        kappa = np.asarray(kappa, float)
        alpha = np.asarray(alpha, float)
        fz = np.maximum(np.asarray(fz, float), 0.0)
        if check:
            for name, v in (("kappa", kappa), ("alpha", alpha), ("fz", fz), ("mu_scale", mu_scale)):
                if not np.all(np.isfinite(v)):
                    raise TyreModelError(f"tyre input '{name}' is not finite: {v}")
        lf, dlf = self._load_factor(fz, mu_scale)
        sx, dsx = self._shape(kappa, self.bx, self.cx)
        sy, dsy = self._shape(alpha, self.by, self.cy)
        fx0 = lf * self.dx * sx
        fy0 = lf * self.dy * sy
        # Weighting functions.
        cx2, dcx2 = _cos_atan(self.rx2 * kappa)
        bxa = self.rx1 * cx2
        gx, dgx_du = _cos_atan(bxa * alpha)
        cy2, dcy2 = _cos_atan(self.ry2 * alpha)
        byk = self.ry1 * cy2
        gy, dgy_du = _cos_atan(byk * kappa)
        fx = gx * fx0
        fy = gy * fy0
        if not derivatives:
            return TyreForces(fx, fy)
        dgx_dalpha = dgx_du * bxa
        dgx_dkappa = dgx_du * alpha * self.rx1 * dcx2 * self.rx2
        dgy_dkappa = dgy_du * byk
        dgy_dalpha = dgy_du * kappa * self.ry1 * dcy2 * self.ry2
        return TyreForces(
            fx=fx, fy=fy,
            dfx_dkappa=dgx_dkappa * fx0 + gx * lf * self.dx * dsx,
            dfx_dalpha=dgx_dalpha * fx0,
            dfx_dfz=np.where(fz > 0.0, gx * dlf * self.dx * sx, 0.0),
            dfy_dkappa=dgy_dkappa * fy0,
            dfy_dalpha=dgy_dalpha * fy0 + gy * lf * self.dy * dsy,
            dfy_dfz=np.where(fz > 0.0, gy * dlf * self.dy * sy, 0.0),
        )
