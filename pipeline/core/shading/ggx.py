"""The paper's Gaussian lobe in MaterialX's standard library: the floor, and the portable lobe.

The paper's specular term (DESIGN.md section 2), as radiance per unit irradiance::

    L_s = Ks exp(-(theta_h / sigma)^2) / (4 pi cos_o)

No standard-library BSDF is a Gaussian in ``theta_h``: the microfacet BSDFs are
GGX, whose tails fall as ``theta_h^-4``, and a stdlib surface never sees the
light direction. What a portable network can render is MaterialX's
``generalized_schlick_bsdf`` (evaluated here exactly as its genglsl
implementation does: :func:`mx_specular`), shaped by what it does see.

**The floor.** Over lights and views on the hemisphere above 15 degrees of
elevation (the uniform measure over pairs, :func:`measure`), with the diffuse
term ``Kd = 0.3`` (:data:`FLOOR_KD`) beside the lobe, the best single GGX lobe
(its weight and roughness chosen per ``sigma`` and ``k = Ks / Kd``) still leaves
an error no stdlib network can remove: :func:`floor_lobe`. It is computed for
two objectives: the RMS of the per-pair relative error (what the portable lobe
is fitted to: it does not trade a highlight twice too bright for lighter tails,
as the mean does) and the mean relative error.

**The portable lobe** (:func:`lobe_parameters`): weight, roughness, a Schlick
shaping of the Fresnel term over ``V.H`` (``color0``, ``color90``,
``exponent``) and a weight over ``N.V`` (through ``viewdirection``), each a
polynomial in ``(ln sigma, ln k)`` fitted offline (:func:`fit_mapping`). The
Fresnel term is scaled down by :data:`FRESNEL_SCALE` and the lobe's magnitude
put in the BSDF's ``weight`` instead, so that MaterialX's multiple scattering
compensation (``1 + F (1 - E) / E``) stays within 0.1% of 1 and the lobe is the
same in renderers that do not compensate.

``python -m pipeline.core.shading.ggx`` refits both and writes
``mtlx/staf_ggx_mapping.json`` (the floor, the coefficients, the errors); the
network reads its coefficients from there.

The dome lights of the library's GLSL BSDF use a separate, older fit:
:data:`PREFILTER_ALPHA_COEFFS` (the GGX roughness whose distribution best
matches the Gaussian over half angles), for prefiltered environment lookups.
"""

from __future__ import annotations

import functools
import json

import numpy as np

#: The range of lobe widths the floor and the mapping are fitted over (outside it the
#: polynomials hold their edge values; the lobe still scales with sigma).
SIGMA_RANGE = (0.02, 0.6)
#: The range of ``k = Ks / mean(Kd)`` fitted over, likewise.
K_RANGE = (0.1, 1000.0)
#: Lights and views above this many degrees from the zenith are left out of the measure.
MAX_POLAR_DEG = 75.0
#: The diffuse albedo beside the lobe in the floor's relative error (the sweep's tiles).
FLOOR_KD = 0.3
#: The Fresnel term's scale: small, so that MaterialX's energy compensation stays ~1.
FRESNEL_SCALE = 1e-3
#: The polynomials' degree in each of ``ln sigma`` and ``ln k``.
DEGREE = 3
#: The fitted grid: sigma and k values (geometric), QMC samples of the measure per sigma.
GRID_SIGMAS, GRID_KS, GRID_SAMPLES = 11, 9, 2**13
#: Weight of the prior that keeps the shaping parameters at their neutral values where
#: the data do not need them (relative to the floor's RMS error): without it the
#: per-point optima wander where they barely matter and no polynomial follows them.
SHAPING_PRIOR = 0.1
#: The shaping's neutral values: ``ln(color90 / color0)``, ``ln exponent``, view weight.
NEUTRAL_SHAPING = (0.0, float(np.log(2.0)), 0.0)
PARAMETERS = ("log_weight", "log_alpha", "log_fresnel_ratio", "log_exponent", "view")

_EPS = 1.1920929e-07  # GLSL's M_FLOAT_EPS, as MaterialX clamps with it


# --------------------------------------------------------------------------- the measure
def measure(sigma: float, n: int = GRID_SAMPLES, seed: int = 7):
    """Light and view directions over the hemisphere above ``90 - MAX_POLAR_DEG`` degrees
    of elevation, weighted to estimate the uniform measure over pairs.

    The half vector is drawn from a mixture (half uniform over the hemisphere, half
    uniform over a disc of radius ``4 sigma`` around the normal) so that narrow lobes
    are resolved; the weights undo the mixture.

    Returns
    -------
    ``(wi, wo, weight)``: ``(m, 3)`` unit vectors in the frame with the normal +z
    (``m <= n``: pairs below the limit dropped), ``(m,)`` weights summing to 1.
    """
    from scipy.stats import qmc

    mu_min = np.cos(np.radians(MAX_POLAR_DEG))
    s = qmc.Sobol(4, scramble=True, seed=seed).random(n)
    mu_i = mu_min + (1 - mu_min) * s[:, 0]
    wi = np.stack([np.sqrt(1 - mu_i**2), np.zeros(n), mu_i], -1)
    near = s[:, 3] < 0.5
    disc = min(4.0 * sigma, np.pi / 2)
    theta = np.where(near, disc * np.sqrt(s[:, 1]), np.arccos(1 - s[:, 1]))
    azimuth = 2 * np.pi * s[:, 2]
    h = np.stack([np.sin(theta) * np.cos(azimuth), np.sin(theta) * np.sin(azimuth),
                  np.cos(theta)], -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        in_disc = np.where(theta < disc, theta / (np.pi * disc**2 * np.sin(theta)), 0.0)
    p_h = 0.5 / (2 * np.pi) + 0.5 * np.nan_to_num(in_disc, nan=0.0, posinf=0.0)
    i_h = np.sum(wi * h, -1)
    wo = 2 * i_h[:, None] * h - wi
    keep = (wo[:, 2] >= mu_min) & (i_h > 0) & (p_h > 0)
    weight = 4 * i_h[keep] / p_h[keep]  # d(omega_o) = 4 (i.h) d(omega_h)
    return wi[keep], wo[keep], weight / weight.sum()


def weighted_stats(rel: np.ndarray, weight: np.ndarray) -> dict:
    """``{"rms", "mean", "p95", "over_25"}`` of relative errors under weights."""
    order = np.argsort(rel)
    cumulative = np.cumsum(weight[order])
    p95 = rel[order][min(np.searchsorted(cumulative, 0.95), rel.size - 1)]
    return {"rms": float(np.sqrt(np.sum(weight * rel**2))), "mean": float(np.sum(weight * rel)),
            "p95": float(p95), "over_25": float(np.sum(weight[rel > 0.25]))}


# --------------------------------------------------------------------------- the lobes
def exact_specular(sigma, wi, wo):
    """The paper's lobe per unit Ks: radiance per unit irradiance, ``(...)``."""
    from ..brdf import MIN_COSINE, half_angle

    theta_h = half_angle(wi, wo)
    return np.exp(-((theta_h / sigma) ** 2)) / (4 * np.pi * np.maximum(wo[..., 2], MIN_COSINE))


def _dir_albedo(cos_o, alpha):
    """MaterialX's rational fit of GGX's directional albedo, ``(A, B)`` with
    ``E = F0 A + F90 B`` (``mx_ggx_dir_albedo_analytic``)."""
    c = np.array([[0.1003, 0.9345, 1.0, 1.0], [-0.6303, -2.323, -1.765, 0.2281],
                  [9.748, 2.229, 8.263, 15.94], [-2.038, -3.748, 11.53, -55.83],
                  [29.34, 1.424, 28.96, 13.08], [-8.245, -0.7684, -7.507, 41.26],
                  [-26.44, 1.436, -36.11, 54.9], [19.99, 0.2913, 15.86, 300.2],
                  [-5.448, 0.6286, 33.37, -285.1]])
    x, y = np.broadcast_arrays(np.asarray(cos_o, np.float64), np.asarray(alpha, np.float64))
    terms = (np.ones_like(x), x, y, x * y, x * x, y * y, x * x * y, x * y * y, x * x * y * y)
    r = sum(t[..., None] * c[i] for i, t in enumerate(terms))
    ab = np.clip(r[..., :2] / r[..., 2:], 0.0, 1.0)
    return ab[..., 0], ab[..., 1]


def mx_specular(wi, wo, alpha, color0, color90, exponent):
    """``generalized_schlick_bsdf``'s reflection response as MaterialX's genglsl computes it
    (weight 1, isotropic, ``color82 = 1``): ``D F G2 E_comp / (4 N.V)``, radiance per unit
    irradiance. ``wi``, ``wo``: ``(..., 3)`` in the frame with the normal +z; the rest
    broadcast against ``(...)``."""
    alpha = np.clip(alpha, _EPS, 1.0)
    h = wi + wo
    h = h / np.linalg.norm(h, axis=-1, keepdims=True)
    cos_o = np.clip(wo[..., 2], _EPS, 1.0)
    cos_i = np.clip(wi[..., 2], _EPS, 1.0)
    cos_d = np.clip(np.sum(wo * h, -1), _EPS, 1.0)
    a2 = alpha**2
    ndf = 1.0 / (np.pi * a2 * ((h[..., 0] ** 2 + h[..., 1] ** 2) / a2 + h[..., 2] ** 2) ** 2)
    lam_l, lam_v = np.sqrt(a2 + (1 - a2) * cos_i**2), np.sqrt(a2 + (1 - a2) * cos_o**2)
    g2 = 2 * cos_i * cos_o / (lam_l * cos_o + lam_v * cos_i)
    fresnel = color0 + (color90 - color0) * (1 - cos_d) ** exponent
    a, b = _dir_albedo(cos_o, alpha)
    comp = 1 + fresnel * (1 - (a + b)) / (a + b)
    return ndf * fresnel * g2 * comp / (4 * cos_o)


def _shaped_lobe(params, sigma, wi, wo):
    """The portable lobe per unit Ks from its parameters ``(q0..q4)`` (each broadcast
    against the directions' leading shape), radiance per unit irradiance."""
    q = [np.asarray(p, np.float64) for p in params]
    weight = sigma**2 * np.exp(q[0] + q[4] * (1 - np.clip(wo[..., 2], 0.0, 1.0)))
    return weight / FRESNEL_SCALE * mx_specular(
        wi, wo, sigma * np.exp(q[1]), FRESNEL_SCALE, FRESNEL_SCALE * np.exp(q[2]),
        np.exp(q[3]))


def _normalized(sigma, k):
    """The polynomials' variables: ``ln sigma`` and ``ln k`` clamped to the fitted ranges
    and mapped onto [1, 2] (positive: the network raises them to powers)."""
    def scaled(value, bounds):
        lo, hi = np.log(bounds)
        return 1.0 + (np.log(np.clip(value, *bounds)) - lo) / (hi - lo)
    return scaled(np.asarray(sigma, np.float64), SIGMA_RANGE), \
        scaled(np.asarray(k, np.float64), K_RANGE)


def _monomials(t):
    return np.stack([t**d for d in range(DEGREE + 1)], -1)


def lobe_parameters(sigma, k, coefficients=None) -> np.ndarray:
    """The portable lobe's parameters at ``sigma`` and ``k = Ks / mean(Kd)`` (what the
    network computes): ``(..., 5)``, in the order of :data:`PARAMETERS`:

    - ``log_weight``: the lobe's weight is ``Ks sigma^2 exp(q0 + view (1 - N.V))``;
    - ``log_alpha``: GGX roughness ``sigma exp(q1)``;
    - ``log_fresnel_ratio``, ``log_exponent``: the Fresnel term rises from ``color0``
      at ``V.H = 1`` to ``color0 exp(q2)`` at grazing with exponent ``exp(q3)``;
    - ``view``: the weight's slope over ``1 - N.V``.

    ``coefficients``: ``(5, DEGREE + 1, DEGREE + 1)``, ``[p][i][j]`` multiplying
    ``u^i v^j`` with ``u, v`` the normalized ``ln sigma``, ``ln k`` (in [1, 2]); default:
    the committed fit (:func:`mapping`).
    """
    c = np.asarray(mapping()["coefficients"] if coefficients is None else coefficients)
    u, v = _normalized(sigma, k)
    return np.einsum("...i,pij,...j->...p", _monomials(u), c, _monomials(v))


def portable_rho(kd, ks, sigma, wi, wo, normal=(0.0, 0.0, 1.0)) -> np.ndarray:
    """The BRDF the portable network renders, in the paper's normalized units.

    The counterpart of :func:`pipeline.core.brdf.rho_normalized` (same arguments and
    shapes): ``Kd`` plus the portable lobe, ``pi L_s / cos_i``, for attributing a
    renderer's difference to the lobe. ``k`` is ``Ks / mean(Kd)``, as in the network.
    """
    def lobe(kd_mean, ks, sigma, local):
        params = np.moveaxis(lobe_parameters(sigma, ks / np.maximum(kd_mean, 1e-6)), -1, 0)
        return _shaped_lobe(params, sigma, *local)

    return _rho(kd, ks, sigma, wi, wo, normal, lobe)


def floor_rho(kd, ks, sigma, wi, wo, normal=(0.0, 0.0, 1.0), lobes=None) -> np.ndarray:
    """The BRDF of the floor's single GGX lobe (:func:`floor_lobe`, RMS), like
    :func:`portable_rho`: what the best single lobe chosen for each texel's ``(sigma, k)``
    alone would render. ``lobes``: a dict that caches :func:`floor_lobe` per point."""
    lobes = {} if lobes is None else lobes

    def lobe(kd_mean, ks, sigma, local):
        points = np.stack(np.broadcast_arrays(sigma, ks / np.maximum(kd_mean, 1e-6)), -1)
        out = np.zeros(points.shape[:-1])
        for point in np.unique(points.reshape(-1, 2), axis=0):
            key = (round(float(point[0]), 9), round(float(point[1]), 9))
            if key not in lobes:
                lobes[key] = floor_lobe(*key) if key[1] > 0 else {"weight": 0.0,
                                                                  "alpha": 1.0}
            at = (points == point).all(-1)
            w, alpha = lobes[key]["weight"], lobes[key]["alpha"]
            spec = mx_specular(local[0][at], local[1][at], alpha, 1.0, 1.0, 1.0)
            a, b = _dir_albedo(np.clip(local[1][at][:, 2], _EPS, 1.0), np.clip(alpha, _EPS, 1))
            out[at] = w * spec / (1 + (1 - (a + b)) / (a + b))
        return out

    return _rho(kd, ks, sigma, wi, wo, normal, lobe)


def _rho(kd, ks, sigma, wi, wo, normal, lobe) -> np.ndarray:
    """``Kd + pi Ks L / cos_i`` where light and view are above the surface, with ``L =
    lobe(mean Kd, Ks, sigma, (wi, wo) in the normal's frame)`` per unit Ks."""
    from ..brdf import MIN_COSINE

    wi, wo, n = np.broadcast_arrays(*(np.asarray(v, np.float64) for v in (wi, wo, normal)))
    kd = np.asarray(kd, np.float64)
    colour = kd.ndim > 0 and kd.shape[-1] == 3
    kd_mean = np.broadcast_to(kd.mean(-1) if colour else kd, wi.shape[:-1])
    ks = np.broadcast_to(np.maximum(np.asarray(ks, np.float64), 0.0), wi.shape[:-1])
    sigma = np.broadcast_to(np.maximum(np.asarray(sigma, np.float64), 1e-4), wi.shape[:-1])
    # Into the normal's frame (the lobes are isotropic: any tangent will do). A zero
    # normal (a pixel no surface covers) gives NaN, zeroed with the rest below.
    with np.errstate(invalid="ignore", divide="ignore"):
        z = n / np.linalg.norm(n, axis=-1, keepdims=True)
    helper = np.where(np.abs(z[..., :1]) < 0.9, np.array([1.0, 0.0, 0.0]),
                      np.array([0.0, 1.0, 0.0]))
    x = np.cross(helper, z)
    with np.errstate(invalid="ignore", divide="ignore"):
        x /= np.linalg.norm(x, axis=-1, keepdims=True)
    y = np.cross(z, x)
    local = [np.stack([np.sum(v * x, -1), np.sum(v * y, -1), np.sum(v * z, -1)], -1)
             for v in (wi, wo)]
    cos_i, cos_o = local[0][..., 2], local[1][..., 2]
    visible = (cos_i > 0) & (cos_o > 0)
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        spec = ks * lobe(kd_mean, ks, sigma, local) * np.pi / np.maximum(cos_i, MIN_COSINE)
    spec = np.where(visible, np.nan_to_num(spec), 0.0)
    if colour:
        spec, visible = spec[..., None], visible[..., None]
    return np.where(visible, kd + spec, 0.0)


def preview_parameters(kd, ks, sigma) -> tuple[np.ndarray, np.ndarray]:
    """UsdPreviewSurface's ``roughness`` and ``specularColor`` (grey) for the paper's BRDF:
    the portable lobe without its view weight and Fresnel shaping (what a specular
    workflow's single GGX lobe can take): ``alpha = sigma exp(q1)``, ``roughness =
    sqrt(alpha)`` (UsdPreviewSurface squares it), ``F0 = Ks sigma^2 exp(q0)`` (the lobe's
    weight at normal view), at most 1.

    Parameters
    ----------
    kd : (..., 3) array
        Diffuse albedo, white-standard units.
    ks, sigma : (...) arrays

    Returns
    -------
    ``(roughness, specular)``: ``(...)`` arrays in [0, 1].
    """
    kd = np.maximum(np.asarray(kd, np.float64), 0.0)
    ks = np.maximum(np.asarray(ks, np.float64), 0.0)
    sigma = np.maximum(np.asarray(sigma, np.float64), 1e-4)
    q = lobe_parameters(sigma, ks / np.maximum(kd.mean(-1), 1e-6))
    alpha = np.clip(sigma * np.exp(q[..., 1]), 0.0, 1.0)
    return np.sqrt(alpha), np.clip(ks * sigma**2 * np.exp(q[..., 0]), 0.0, 1.0)


# --------------------------------------------------------------------------- the fits
def _relative_residuals(sigma, k, pairs, lobe):
    """``sqrt(weight) (L - L_exact) / L_exact`` over the measure, with ``Kd = FLOOR_KD``
    and ``Ks = k FLOOR_KD``; ``lobe``: the specular radiance per unit Ks."""
    wi, wo, weight = pairs
    ks = k * FLOOR_KD
    diffuse = FLOOR_KD * wi[:, 2] / np.pi
    exact = diffuse + ks * exact_specular(sigma, wi, wo)
    return np.sqrt(weight) * (diffuse + ks * lobe - exact) / exact


def floor_lobe(sigma: float, k: float, pairs=None, objective: str = "rms") -> dict:
    """The best single GGX lobe at ``(sigma, k)``: weight and roughness chosen for this
    point alone, constant Fresnel, no energy compensation (``w D G2 / (4 cos_o)``).

    ``objective``: ``"rms"`` or ``"mean"`` relative error over :func:`measure`.

    Returns
    -------
    ``{"weight", "alpha", "rms", "mean", "p95", "over_25"}`` (weight per unit Ks).
    """
    from scipy.optimize import least_squares, minimize

    pairs = measure(sigma) if pairs is None else pairs
    wi, wo, w = pairs

    def plain(p):
        # A constant Fresnel of 1 with the compensation left out: the ideal single lobe.
        alpha = np.exp(p[1])
        spec = mx_specular(wi, wo, alpha, 1.0, 1.0, 1.0)
        a, b = _dir_albedo(np.clip(wo[:, 2], _EPS, 1.0), np.clip(alpha, _EPS, 1.0))
        return np.exp(p[0]) * spec / (1 + (1 - (a + b)) / (a + b))

    start = np.log([sigma**2, 0.8 * sigma])
    fit = least_squares(lambda p: _relative_residuals(sigma, k, pairs, plain(p)), start,
                        method="lm", xtol=1e-10, ftol=1e-10)
    x = fit.x
    if objective == "mean":
        res = minimize(lambda p: np.sum(np.abs(_relative_residuals(sigma, k, pairs, plain(p)))
                                        * np.sqrt(w)), x, method="Nelder-Mead",
                       options={"xatol": 1e-6, "fatol": 1e-9, "maxfev": 2000})
        x = res.x
    elif objective != "rms":
        raise ValueError(f"objective must be 'rms' or 'mean', got {objective!r}")
    rel = np.abs(_relative_residuals(sigma, k, pairs, plain(x))) / np.sqrt(w)
    return {"weight": float(np.exp(x[0])), "alpha": float(np.exp(x[1])),
            **weighted_stats(rel, w)}


def _shaped_point(sigma, k, pairs, floor_rms, start):
    """The portable lobe's parameters fitted at one point, with the shaping's prior."""
    from scipy.optimize import least_squares

    neutral = np.array(NEUTRAL_SHAPING)

    def residuals(q):
        lobe = _shaped_lobe(q, sigma, pairs[0], pairs[1])
        prior = SHAPING_PRIOR * floor_rms * (q[2:] - neutral)
        return np.concatenate([_relative_residuals(sigma, k, pairs, lobe), prior])

    return least_squares(residuals, start, method="lm", xtol=1e-10, ftol=1e-10).x


def grid():
    """The fitted ``(sigmas, ks)``."""
    return (np.geomspace(*SIGMA_RANGE, GRID_SIGMAS), np.geomspace(*K_RANGE, GRID_KS))


def fit_mapping() -> dict:
    """Fit the floor and the portable lobe over the grid; the report (JSON-ready).

    Per grid point: the floor under both objectives and the shaped lobe's optimum; then
    each parameter's tensor polynomial in the normalized ``(ln sigma, ln k)``, least
    squares over the grid; then the polynomial lobe's errors beside the floor's.
    """
    sigmas, ks = grid()
    rows, optimum = [], []
    for sigma in sigmas:
        pairs = measure(sigma)
        for k in ks:
            rms = floor_lobe(sigma, k, pairs)
            mean = floor_lobe(sigma, k, pairs, objective="mean")
            start = np.array([np.log(rms["weight"] / sigma**2), np.log(rms["alpha"] / sigma),
                              *NEUTRAL_SHAPING])
            optimum.append(_shaped_point(sigma, k, pairs, rms["rms"], start))
            rows.append({"sigma": float(sigma), "k": float(k), "floor_rms": rms,
                         "floor_mean": mean})
    sig, kk = np.meshgrid(sigmas, ks, indexing="ij")
    u, v = _normalized(sig.ravel(), kk.ravel())
    basis = np.einsum("ni,nj->nij", _monomials(u), _monomials(v)).reshape(u.size, -1)
    solution = np.linalg.lstsq(basis, np.array(optimum), rcond=None)[0]
    coefficients = solution.T.reshape(len(PARAMETERS), DEGREE + 1, DEGREE + 1)
    for row, (sigma, k) in zip(rows, zip(sig.ravel(), kk.ravel(), strict=True), strict=True):
        row["portable"] = lobe_errors(sigma, k, coefficients)
        row["portable"]["ratio_to_floor"] = row["portable"]["rms"] / row["floor_rms"]["rms"]
    ratios = [r["portable"]["ratio_to_floor"] for r in rows]
    return {
        "about": "The paper's Gaussian lobe in MaterialX's standard library "
                 "(pipeline/core/shading/ggx.py; python -m pipeline.core.shading.ggx "
                 "rewrites this file).",
        "measure": {"max_polar_deg": MAX_POLAR_DEG, "floor_kd": FLOOR_KD,
                    "samples_per_sigma": GRID_SAMPLES, "k": "Ks / mean(Kd)"},
        "formula": "u, v: ln sigma, ln k clamped to their ranges, onto [1, 2]; q_p = sum_ij "
                   "c[p][i][j] u^i v^j; lobe = generalized_schlick_bsdf(color0 = e, "
                   "color90 = e exp(q2), exponent = exp(q3), roughness = sigma exp(q1), weight = "
                   "Ks sigma^2 exp(q0 + q4 (1 - N.V)) / e), e = fresnel_scale",
        "sigma_range": list(SIGMA_RANGE), "k_range": list(K_RANGE), "degree": DEGREE,
        "fresnel_scale": FRESNEL_SCALE, "shaping_prior": SHAPING_PRIOR,
        "parameters": list(PARAMETERS),
        "coefficients": np.round(coefficients, 6).tolist(),
        "worst_ratio_to_floor": float(max(ratios)), "grid": rows,
    }


def lobe_errors(sigma: float, k: float, coefficients=None, pairs=None) -> dict:
    """The portable lobe's relative errors at ``(sigma, k)`` over :func:`measure`."""
    pairs = measure(sigma) if pairs is None else pairs
    params = lobe_parameters(sigma, k, coefficients)
    lobe = _shaped_lobe(params, sigma, pairs[0], pairs[1])
    rel = np.abs(_relative_residuals(sigma, k, pairs, lobe)) / np.sqrt(pairs[2])
    return weighted_stats(rel, pairs[2])


@functools.cache
def mapping() -> dict:
    """The committed fit (``mtlx/staf_ggx_mapping.json``)."""
    from .paths import LIBRARY_DIR

    return json.loads((LIBRARY_DIR / "staf_ggx_mapping.json").read_text())


# --------------------------------------------------------------------------- dome lights
# alpha(sigma) = sigma (c0 + c1 sigma + c2 sigma^2): the GGX roughness whose distribution
# best matches the Gaussian over half angles, for the library GLSL's prefiltered
# environment lookups (fit_prefilter_roughness; a test pins these to a fresh fit).
PREFILTER_ALPHA_COEFFS = (1.104606, -0.36201, -0.193959)


def ggx_ndf(theta_h, alpha):
    """GGX (Trowbridge-Reitz) normal distribution, ``D(theta_h)``, normalized over h."""
    c2 = np.cos(theta_h) ** 2
    t2 = np.tan(theta_h) ** 2
    a2 = alpha**2
    return a2 / (np.pi * c2**2 * (a2 + t2) ** 2)


def gaussian_lobe(theta_h, sigma):
    """The paper's lobe ``exp(-(theta_h / sigma)^2) / pi`` (per unit Ks)."""
    return np.exp(-((theta_h / sigma) ** 2)) / np.pi


def _prefilter_one(sigma: float) -> float:
    from scipy.optimize import least_squares

    theta = np.linspace(0.0, min(3 * sigma, np.radians(80)), 400)
    w = np.sqrt(np.sin(theta) + 1e-3 * sigma)
    target = gaussian_lobe(theta, sigma)

    def residual(p):
        alpha, scale = np.exp(p)
        return w * (scale * ggx_ndf(theta, alpha) - target) / target[0]

    fit = least_squares(residual, np.log([np.sqrt(2) * sigma, 2 * sigma**2]))
    return float(np.exp(fit.x[0]))


def fit_prefilter_roughness(sigmas=None) -> tuple[float, float, float]:
    """The coefficients of :data:`PREFILTER_ALPHA_COEFFS`, fitted afresh."""
    sigmas = np.geomspace(*SIGMA_RANGE, 40) if sigmas is None else np.asarray(sigmas)
    alpha = np.array([_prefilter_one(s) for s in sigmas])
    design = np.stack([sigmas, sigmas**2, sigmas**3], 1)
    return tuple(float(c) for c in np.linalg.lstsq(design, alpha, rcond=None)[0])


if __name__ == "__main__":
    from .paths import LIBRARY_DIR

    path = LIBRARY_DIR / "staf_ggx_mapping.json"
    report = fit_mapping()
    path.write_text(json.dumps(report, indent=1) + "\n")
    print(f"wrote {path}: worst ratio to the floor {report['worst_ratio_to_floor']:.3f}")
