"""The paper's Gaussian specular lobe as a scaled GGX lobe (MaterialX has no Gaussian).

The paper's lobe, physical units (DESIGN.md section 2)::

    f_s = Ks / (4 cos_i cos_o) * exp(-(theta_h / sigma)^2) / pi

MaterialX's microfacet BSDFs evaluate ``F D(theta_h; alpha) G2 / (4 cos_i cos_o)``
with the GGX distribution ``D``. With a constant Fresnel ``F = Ks * scale(sigma)``
the two agree where ``scale * D(theta_h; alpha(sigma)) ~ exp(-(theta_h/sigma)^2) / pi``
(``G2 ~ 1`` away from grazing). :func:`fit_mapping` finds ``alpha`` and
``scale`` per sigma by least squares over half angles; :data:`ALPHA_COEFFS`
and :data:`SCALE_COEFFS` are polynomial fits of those, the form the
``ND_staf_surface`` nodegraph evaluates.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

SIGMA_RANGE = (0.02, 0.6)

# alpha(sigma) = sigma (c0 + c1 sigma + c2 sigma^2); scale = alpha^2 (d0 + d1 sigma + d2 sigma^2).
# Fitted by fit_mapping() (a test pins these to a fresh fit).
ALPHA_COEFFS = (1.104606, -0.36201, -0.193959)
SCALE_COEFFS = (1.1336, 0.036082, 0.14226)


def ggx_ndf(theta_h, alpha):
    """GGX (Trowbridge-Reitz) normal distribution, ``D(theta_h)``, normalized over h."""
    c2 = np.cos(theta_h) ** 2
    t2 = np.tan(theta_h) ** 2
    a2 = alpha**2
    return a2 / (np.pi * c2**2 * (a2 + t2) ** 2)


def gaussian_lobe(theta_h, sigma):
    """The paper's lobe ``exp(-(theta_h / sigma)^2) / pi`` (per unit Ks)."""
    return np.exp(-((theta_h / sigma) ** 2)) / np.pi


def fit_one(sigma: float) -> tuple[float, float, float]:
    """Best ``(alpha, scale)`` for one sigma, and the fit's relative L2 error.

    Least squares over half angles 0..min(3 sigma, 80 deg), each weighted by
    the solid angle (``sin theta_h``) it covers.
    """
    theta = np.linspace(0.0, min(3 * sigma, np.radians(80)), 400)
    w = np.sqrt(np.sin(theta) + 1e-3 * sigma)
    target = gaussian_lobe(theta, sigma)

    def residual(p):
        alpha, scale = np.exp(p)
        return w * (scale * ggx_ndf(theta, alpha) - target) / target[0]

    x0 = np.log([np.sqrt(2) * sigma, 2 * sigma**2])
    fit = least_squares(residual, x0)
    alpha, scale = np.exp(fit.x)
    err = np.linalg.norm(residual(fit.x)) / np.linalg.norm(w * target / target[0])
    return float(alpha), float(scale), float(err)


def fit_mapping(sigmas=None) -> dict:
    """The per-sigma table and the polynomial coefficients of the mapping."""
    sigmas = np.geomspace(*SIGMA_RANGE, 40) if sigmas is None else np.asarray(sigmas)
    rows = np.array([fit_one(s) for s in sigmas])
    alpha, scale = rows[:, 0], rows[:, 1]
    # alpha = s (c0 + c1 s + c2 s^2); scale = alpha^2 (d0 + d1 s + d2 s^2)
    A = np.stack([sigmas, sigmas**2, sigmas**3], 1)
    c = np.linalg.lstsq(A, alpha, rcond=None)[0]
    B = np.stack([np.ones_like(sigmas), sigmas, sigmas**2], 1)
    d = np.linalg.lstsq(B, scale / alpha**2, rcond=None)[0]
    return {"sigma": sigmas.tolist(), "alpha": alpha.tolist(), "scale": scale.tolist(),
            "lobe_rel_l2_error": rows[:, 2].tolist(),
            "alpha_coeffs": c.tolist(), "scale_coeffs": d.tolist()}


def mapped(sigma, alpha_coeffs=None, scale_coeffs=None):
    """``(alpha, scale)`` from the polynomial mapping (what the nodegraph computes)."""
    c = ALPHA_COEFFS if alpha_coeffs is None else alpha_coeffs
    d = SCALE_COEFFS if scale_coeffs is None else scale_coeffs
    s = np.asarray(sigma, np.float64)
    alpha = s * (c[0] + c[1] * s + c[2] * s**2)
    return alpha, alpha**2 * (d[0] + d[1] * s + d[2] * s**2)


def smith_g2(theta_i, theta_o, alpha):
    """Height-correlated Smith masking-shadowing of GGX (what MaterialX evaluates)."""
    def lam(theta):
        t2 = np.tan(np.clip(np.abs(theta), 0.0, np.pi / 2 - 1e-6)) ** 2
        return 0.5 * (np.sqrt(1.0 + alpha**2 * t2) - 1.0)
    return 1.0 / (1.0 + lam(theta_i) + lam(theta_o))


def mapped_rho(kd, ks, sigma, wi, wo, normal=(0.0, 0.0, 1.0)) -> np.ndarray:
    """The BRDF the MaterialX network renders, in the paper's normalized units.

    ``Kd + pi Ks scale(sigma) D(theta_h; alpha(sigma)) G2 / (4 cos_i cos_o)``:
    the GGX-mapped counterpart of :func:`pipeline.core.brdf.rho_normalized`
    (same arguments and shapes), for attributing renderer differences to the
    mapping. MaterialX's multiple-scattering energy compensation (under 2% for
    alpha <= 0.2) is not included.
    """
    from ..brdf import MIN_COSINE, half_angle

    wi, wo, n = (np.asarray(v, np.float64) for v in (wi, wo, normal))
    cos_i, cos_o = np.sum(wi * n, axis=-1), np.sum(wo * n, axis=-1)
    visible = (cos_i > 0) & (cos_o > 0)
    alpha, scale = mapped(np.maximum(np.asarray(sigma, np.float64), 1e-4))
    theta_h = half_angle(wi, wo, n)
    g2 = smith_g2(np.arccos(np.clip(cos_i, 0, 1)), np.arccos(np.clip(cos_o, 0, 1)), alpha)
    with np.errstate(over="ignore", invalid="ignore"):
        lobe = np.pi * np.asarray(ks, np.float64) * scale * ggx_ndf(theta_h, alpha) * g2
    lobe = np.nan_to_num(lobe) / (4.0 * np.maximum(cos_i, MIN_COSINE) *
                                  np.maximum(cos_o, MIN_COSINE))
    kd = np.asarray(kd, np.float64)
    if kd.ndim and kd.shape[-1] == 3:
        lobe, visible = lobe[..., None], visible[..., None]
    return np.where(visible, kd + lobe, 0.0)


def lobe_errors(sigma: float, incidence_deg: float, alpha_coeffs=None, scale_coeffs=None):
    """Mapped GGX lobe against the exact Gaussian lobe for light at ``incidence_deg``.

    Over outgoing directions in the plane of incidence (-85..85 degrees):
    the lobe-weighted relative error ``sum |ggx - exact| / sum exact`` (the
    share of the lobe's energy misplaced; the two shapes differ most in the
    tails, where a pointwise relative error means little) and the ratio of
    the two lobes' integrals (energy gained or lost), Smith masking included.
    """
    ti = np.radians(incidence_deg)
    to = np.radians(np.linspace(-85.0, 85.0, 3401))
    th = np.abs(to - ti) / 2.0  # light at -ti, view at to: the half vector bisects them
    cosines = 4 * np.cos(ti) * np.cos(to)
    exact = gaussian_lobe(th, sigma) / cosines
    alpha, scale = mapped(sigma, alpha_coeffs, scale_coeffs)
    ggx = scale * ggx_ndf(th, alpha) * smith_g2(ti, to, alpha) / cosines
    return float(np.abs(ggx - exact).sum() / exact.sum()), float(ggx.sum() / exact.sum())


def mapping_report() -> dict:
    """The fitted table, the committed formula and its errors over sigma and incidence."""
    table = fit_mapping()
    sigmas = [0.02, 0.03, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.6]
    incidences = [0, 15, 30, 45, 60, 75]
    grid = [[lobe_errors(s, a) for a in incidences] for s in sigmas]
    return {
        "formula": "alpha = sigma (c0 + c1 sigma + c2 sigma^2); "
                   "F = Ks alpha^2 (d0 + d1 sigma + d2 sigma^2)",
        "alpha_coeffs": list(ALPHA_COEFFS), "scale_coeffs": list(SCALE_COEFFS),
        "fit": table,
        "errors": {"sigma": sigmas, "incidence_deg": incidences,
                   "lobe_weighted_relative_error": [[round(e, 4) for e, _ in row]
                                                    for row in grid],
                   "energy_ratio": [[round(r, 4) for _, r in row] for row in grid]},
    }


if __name__ == "__main__":
    import json

    from .library import LIBRARY_DIR

    path = LIBRARY_DIR / "staf_ggx_mapping.json"
    path.write_text(json.dumps(mapping_report(), indent=1) + "\n")
    print(f"wrote {path}")
