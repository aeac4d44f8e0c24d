"""The paper's parametric BRDF (Eq. 1) in white-standard-normalized units.

Measurements are divided by the observation of a white diffuse standard, so a
perfect white Lambertian surface reads 1. In these units::

    rho_n(wi, wo) = Kd + Ks / (4 (wi.n)(wo.n)) * exp(-(theta_h / sigma)^2)

with ``theta_h`` the angle between the half vector and the normal. The
physical BRDF a renderer needs is ``f = rho_n / pi``. This module owns the
formula: the simulator, the fitter, renderers and their tests call or mirror
it.
"""

from __future__ import annotations

import numpy as np

#: Below this cosine a direction counts as grazing: the specular term's
#: 1 / (4 cos_i cos_o) factor is evaluated with the cosines clamped here, so
#: it stays finite (the lobe itself vanishes there for any sigma < pi / 2).
MIN_COSINE = 1e-6


def half_angle(wi: np.ndarray, wo: np.ndarray, normal=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Angle between the half vector of ``wi`` and ``wo`` and the normal, in radians.

    Parameters
    ----------
    wi, wo
        ``(..., 3)`` unit directions away from the surface (broadcastable).
    normal
        ``(..., 3)`` unit surface normal.

    Returns
    -------
    ``(...)`` theta_h in [0, pi]. Computed with ``atan2`` of the tangential
    and normal components of the half vector, which is accurate near the
    normal where ``acos`` loses half the digits. For ``wi = -wo`` (no half
    vector) the result is pi / 2.
    """
    h = np.asarray(wi, np.float64) + np.asarray(wo, np.float64)
    n = np.broadcast_to(np.asarray(normal, np.float64), h.shape)
    h_n = np.sum(h * n, axis=-1)
    tangential = np.linalg.norm(h - h_n[..., None] * n, axis=-1)
    degenerate = (np.abs(h_n) + tangential) == 0
    return np.where(degenerate, np.pi / 2, np.arctan2(tangential, h_n))


def rho_normalized(kd, ks, sigma, wi, wo, normal=(0.0, 0.0, 1.0)) -> np.ndarray:
    """White-standard-normalized BRDF ``rho_n`` (paper Eq. 1).

    Parameters
    ----------
    kd
        Diffuse albedo, normalized (white = 1): ``(...)``, or ``(..., 3)`` for
        RGB (a trailing axis of length 3 is always read as colour).
    ks
        Specular intensity, ``(...)``, >= 0 (HDR: up to ~30).
    sigma
        Lobe width in radians, ``(...)``, > 0. ``sigma -> 0`` gives a lobe
        that is 1 at theta_h = 0 and 0 elsewhere, never NaN.
    wi, wo, normal
        ``(..., 3)`` unit vectors (light, view, normal), all broadcastable.

    Returns
    -------
    ``rho_n``: the directions' broadcast shape, with a trailing colour axis
    when ``kd`` is RGB; 0 where the light or the view is below the surface.
    """
    wi = np.asarray(wi, np.float64)
    wo = np.asarray(wo, np.float64)
    n = np.asarray(normal, np.float64)
    cos_i = np.sum(wi * n, axis=-1)
    cos_o = np.sum(wo * n, axis=-1)
    visible = (cos_i > 0) & (cos_o > 0)
    theta_h = half_angle(wi, wo, n)
    sigma = np.asarray(sigma, np.float64)
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        ratio = np.where(sigma > 0, theta_h / sigma, np.where(theta_h > 0, np.inf, 0.0))
        lobe = np.exp(-np.square(ratio))
    geometry = 4.0 * np.maximum(cos_i, MIN_COSINE) * np.maximum(cos_o, MIN_COSINE)
    specular = np.asarray(ks, np.float64) * lobe / geometry
    kd = np.asarray(kd, np.float64)
    if kd.ndim and kd.shape[-1] == 3:  # a trailing axis of 3 is always colour
        specular = specular[..., None]
        visible = visible[..., None]
    return np.where(visible, kd + specular, 0.0)


def brdf(kd, ks, sigma, wi, wo, normal=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Physical BRDF ``f = rho_n / pi`` (1/sr) of :func:`rho_normalized`."""
    return rho_normalized(kd, ks, sigma, wi, wo, normal) / np.pi
