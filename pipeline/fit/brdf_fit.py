"""TSV-BRDF fitting from a capture folder (paper section 4.2): ``staf fit brdf``.

Per frame, every light/camera image of the sample is resampled onto the
texel grid with the calibrated cameras (through their lenses) and divided by
the white standard's image of the same pair, resampled the same way
(``rho_n``, DESIGN.md section 2; this is the pipeline's one photometric
normalization). The standard is a white Lambertian target whose radiance is
``E / pi`` for the irradiance ``E`` of that light at that texel, so the ratio is
the BRDF in white-standard units: the LEDs' intensities and falloff, the
lenses' vignetting and the cameras' gains cancel, and a white Lambertian
sample reads 1. The standard's images are averaged over several shots, and its
pixels too dark against the light's brightest (grazing, off the standard) are
left out before resampling. Per texel then:

1. **Specular** (all lights and views): for each sigma on a geometric grid,
   the linear least-squares problem ``rho_c = Kd_c + Ks g(sigma)`` with
   ``g = exp(-(theta_h / sigma)^2) / (4 cos_i cos_o)`` is solved in closed
   form for ``(Kd_R, Kd_G, Kd_B, Ks)`` (one grey Ks shared by the channels,
   ``Ks >= 0``); the sigma of least error is kept (the paper's exhaustive
   search) and refined by a parabola through its neighbours in log sigma.
   All of it is sums over observations, vectorized over texels.
2. **Diffuse** from the frontal (highest-resolution) view, lights at least
   30 degrees from the mirror direction: the interquartile mean of
   ``rho - Ks g`` (a robust average; subtracting the fitted lobe keeps wide,
   bright lobes - Ks 30, sigma 0.5 - from leaking into Kd), rescaled per
   channel by the average ratio of the joint Kd to the frontal Kd, as the
   paper does.
3. **Confidence**: the count of observations inside the lobe
   (``theta_h < sigma``) and the standard errors of Ks and sigma (from the
   covariance of all five unknowns); Ks and sigma are *determined* with at
   least ``min_lobe_samples`` inside the lobe and both relative standard
   errors at most ``max_rel_se``. Elsewhere the
   TSV mask marks Ks and sigma invalid and the STAF fit fills them from
   determined pixels.

Saturated and missing observations (NaN in the capture), pairs the white
standard does not light, and grazing geometry (``cos < min_cos``) are
excluded, never averaged in. Frames are streamed, and so are texels: a
frame's images are resampled camera by camera into a scratch folder and
estimated a range of texels at a time, so memory stays flat in the number
of texels and frames.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import NamedTuple

import numba
import numpy as np

from ..core.capture_folder import (
    CALIBRATION,
    CaptureFolder,
    channel_maxima,
    light_columns,
    resample_radiance,
)
from ..core.cluster import RETRIES, claim_parts
from ..core.errors import FitError, InputError, StafError
from ..core.geometry import GeometricCalibration, TexelGrid, TexelResampler
from ..core.params import N_PARAMETERS, PARAMETER_NAMES
from ..core.times import TimeInfo
from ..core.tsv import TsvBrdf


@dataclass(frozen=True)
class BrdfOptions:
    """Settings of :func:`fit_brdf`.

    Attributes
    ----------
    texels
        Texel grid size (``n x n``); default the simulated sample's texture
        size, else 64.
    sample_size_m
        Side of the sample square; default from the capture (0.1 m otherwise).
    sigma_min, sigma_max, sigma_steps
        The geometric sigma search grid (radians).
    mirror_exclusion_deg
        Frontal-view lights closer than this to the mirror direction are not
        used for Kd.
    min_cos
        Observations with ``cos_i`` or ``cos_o`` below this are excluded.
    frontal_max_lobe_share
        Where the fitted lobe at the frontal lights exceeds this fraction of
        Kd (their median), Kd comes from the joint fit instead.
    min_lobe_samples, max_rel_se
        When Ks and sigma count as determined: that many observations inside
        the lobe, and both standard errors at most this fraction of the value
        (0.025: a 10% error is four standard errors).
    white_min_fraction, white_dark_sigmas
        White-standard texels darker than this fraction of the pair's
        brightest, or than this many dark-noise deviations, do not normalize.
    """

    texels: int | None = None
    sample_size_m: float | None = None
    sigma_min: float = 0.01
    sigma_max: float = 1.0
    sigma_steps: int = 33
    mirror_exclusion_deg: float = 30.0
    min_cos: float = 0.1
    frontal_max_lobe_share: float = 0.5
    min_lobe_samples: int = 3
    max_rel_se: float = 0.025
    white_min_fraction: float = 0.02
    white_dark_sigmas: float = 10.0

    def __post_init__(self) -> None:
        if not 0 < self.sigma_min < self.sigma_max or self.sigma_steps < 3:
            raise InputError("BRDF fit: need 0 < sigma_min < sigma_max and >= 3 sigma steps")
        if self.texels is not None and self.texels < 1:
            raise InputError(f"BRDF fit: texels must be positive, got {self.texels}")

    @property
    def sigma_grid(self) -> np.ndarray:
        return np.geomspace(self.sigma_min, self.sigma_max, self.sigma_steps)


# ---------------------------------------------------------------------- the estimator
@dataclass
class SpecularFit:
    """Per-texel outcome of :func:`fit_specular` (arrays over texels ``T``).

    Attributes
    ----------
    kd : ``(T, 3)`` joint diffuse estimate.
    ks, sigma : ``(T,)`` specular intensity and lobe width.
    lobe_samples : ``(T,)`` observations with ``theta_h < sigma``.
    ks_rel_se, sigma_rel_se : ``(T,)`` standard errors relative to the value
        (inf where not determined).
    observations : ``(T,)`` usable observations.
    rms : ``(T,)`` residual RMS.
    stderr : ``(T, 5)`` standard errors of Kd RGB, Ks and sigma from the noise
        model alone (``noise_variance`` of :func:`fit_specular`; inf where not
        determined).
    """

    kd: np.ndarray
    ks: np.ndarray
    sigma: np.ndarray
    lobe_samples: np.ndarray
    ks_rel_se: np.ndarray
    sigma_rel_se: np.ndarray
    observations: np.ndarray
    rms: np.ndarray
    stderr: np.ndarray


#: Lobe values below ``exp(-LOBE_CUTOFF)`` of their peak count as 0 in the sigma search:
#: e^-50 = 2e-22, below float64's resolution of any sum with an observation in the lobe,
#: and most of the pairs of a narrow lobe never reach an exponential.
LOBE_CUTOFF = 50.0


@numba.njit(parallel=True, cache=True, error_model="numpy")
def _lobe_errors(th2, inv4cc, rho, weight, inv_s2, out):
    """Weighted squared error of the closed-form (Kd, Ks >= 0) solve at each trial sigma.

    One pass over a texel's observations per sigma, its sums in float64
    registers, in place of a lobe array and three matrix products per sigma
    over all texels (which read every observation from memory each time).

    Parameters
    ----------
    th2, inv4cc
        ``(T, P)`` float32 squared half angle and ``1 / (4 cos_i cos_o)``.
    rho, weight
        ``(T, P, 3)`` float32 observations and weights (0: unusable; ``rho``
        finite where the weight is not 0).
    inv_s2
        ``(T, S)`` float32 ``-1 / sigma^2`` of every texel's trial sigmas.
    out
        ``(T, S)`` float64, the errors (inf where a channel has no observation).
    """
    n_tex, n_pairs = th2.shape
    cutoff = np.float32(-LOBE_CUTOFF)
    for i in numba.prange(n_tex):
        sw = np.zeros(3)
        sr = np.zeros(3)
        srr = np.zeros(3)
        sg = np.zeros(3)
        sgg = np.zeros(3)
        sgr = np.zeros(3)
        for p in range(n_pairs):
            for c in range(3):
                w = np.float64(weight[i, p, c])
                r = np.float64(rho[i, p, c])
                sw[c] += w
                sr[c] += w * r
                srr[c] += w * r * r
        for k in range(inv_s2.shape[1]):
            sg[:] = 0.0
            sgg[:] = 0.0
            sgr[:] = 0.0
            for p in range(n_pairs):
                x = th2[i, p] * inv_s2[i, k]
                if x < cutoff:
                    continue
                g = np.float64(np.exp(x) * inv4cc[i, p])
                for c in range(3):
                    wg = np.float64(weight[i, p, c]) * g
                    sg[c] += wg
                    sgg[c] += wg * g
                    sgr[c] += wg * np.float64(rho[i, p, c])
            var_g = 0.0
            cov = 0.0
            for c in range(3):
                var_g += sgg[c] - sg[c] * sg[c] / sw[c]
                cov += sgr[c] - sr[c] * sg[c] / sw[c]
            ks = max(cov / var_g, 0.0) if var_g > 0 else 0.0
            sse = 0.0
            for c in range(3):
                kd = (sr[c] - ks * sg[c]) / sw[c]
                sse += (srr[c] - 2 * kd * sr[c] - 2 * ks * sgr[c] + sw[c] * kd * kd
                        + 2 * kd * ks * sg[c] + ks * ks * sgg[c])
            out[i, k] = max(sse, 0.0) if np.isfinite(sse) else np.inf


@numba.njit(parallel=True, cache=True, error_model="numpy")
def _observation_weights(rho, valid, variance, rho0, weight):
    """Per observation its weight (inverse variance, 1 without ``variance``; 0 where
    unusable: not ``valid``, any channel non-finite or of non-positive weight) and its
    value (0 where unusable), float32 ``(T, P, 3)`` into ``rho0`` and ``weight``.
    ``variance``: ``(T, P, 3)`` or ``(0, 0, 0)`` for unit variance."""
    unit = variance.shape[0] == 0
    for i in numba.prange(rho.shape[0]):
        for p in range(rho.shape[1]):
            ok = valid[i, p]
            for c in range(3):
                w = np.float32(1.0) if unit else np.float32(1.0) / variance[i, p, c]
                ok = ok and np.isfinite(rho[i, p, c]) and np.isfinite(w) and w > 0
                rho0[i, p, c] = rho[i, p, c]
                weight[i, p, c] = w
            if not ok:  # one unusable channel makes the whole pair unusable
                for c in range(3):
                    rho0[i, p, c] = 0.0
                    weight[i, p, c] = 0.0


#: Columns of :func:`_lobe_sums`' per-channel sums (``w``: weight, ``m``: the weight
#: squared times the noise variance, ``g``: the lobe, ``d``: its sigma derivative).
_SW, _SR, _SRR, _SG, _SGG, _SGR, _SD, _SGD, _SDD, _MW, _MG, _MGG, _MD, _MGD, _MDD = range(15)


@numba.njit(parallel=True, cache=True)
def _lobe_sums(theta_h, inv4cc, rho, weight, noise_variance, sigma, sums, lobe_samples):
    """Every sum over a texel's observations that the solve at its sigma and the
    standard errors are formed from: ``sums`` ``(T, 3, 15)`` float64 (columns above),
    ``lobe_samples`` ``(T,)`` the usable observations with ``theta_h < sigma``.

    ``noise_variance``: ``(T, P, 3)``, or ``(0, 0, 0)`` to propagate the weights'
    own variance (``m = w``). The lobe and its derivative are formed in float32
    as the search formed them.
    """
    own = noise_variance.shape[0] == 0
    for i in numba.prange(theta_h.shape[0]):
        s = sums[i]
        s[:] = 0.0
        s2 = np.float32(sigma[i]) ** 2
        s3 = np.float32(sigma[i]) ** 3
        count = 0
        for p in range(theta_h.shape[1]):
            th = theta_h[i, p]
            th2 = th * th
            g32 = np.exp(-th2 / s2) * inv4cc[i, p]
            g = np.float64(g32)
            d = np.float64(g32 * (np.float32(2.0) * th2 / s3))
            used = False
            for c in range(3):
                w = np.float64(weight[i, p, c])
                if w == 0.0:
                    continue
                used = True
                r = np.float64(rho[i, p, c])
                m = w if own else w * w * np.float64(noise_variance[i, p, c])
                s[c, _SW] += w
                s[c, _SR] += w * r
                s[c, _SRR] += w * r * r
                s[c, _SG] += w * g
                s[c, _SGG] += w * g * g
                s[c, _SGR] += w * g * r
                s[c, _SD] += w * d
                s[c, _SGD] += w * g * d
                s[c, _SDD] += w * d * d
                s[c, _MW] += m
                s[c, _MG] += m * g
                s[c, _MGG] += m * g * g
                s[c, _MD] += m * d
                s[c, _MGD] += m * g * d
                s[c, _MDD] += m * d * d
            if used and th < sigma[i]:
                count += 1
        lobe_samples[i] = count


def _solve(S_w, S_r, S_rr, S_g, S_gg, S_gr):
    """Closed-form weighted (Kd_c, Ks >= 0) and the weighted squared error.

    All sums are ``(T, 3)`` (per channel: the weights differ by channel); Ks
    is shared by the channels. Returns ``kd (T, 3)``, ``ks (T,)``, ``sse (T,)``.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        var_g = (S_gg - S_g**2 / S_w).sum(-1)
        cov = (S_gr - S_r * S_g / S_w).sum(-1)
        ks = np.where(var_g > 0, np.clip(cov / var_g, 0.0, None), 0.0)
        kd = (S_r - ks[:, None] * S_g) / S_w
        k = ks[:, None]
        sse = (S_rr - 2 * kd * S_r - 2 * k * S_gr + S_w * kd**2 + 2 * kd * k * S_g
               + k**2 * S_gg).sum(-1)
    return kd, ks, np.maximum(np.nan_to_num(sse, nan=np.inf), 0.0)


def _argmin_finite(sse: np.ndarray) -> np.ndarray:
    return np.argmin(np.where(np.isfinite(sse), sse, np.inf), axis=0)


def fit_specular(rho: np.ndarray, theta_h: np.ndarray, inv4cc: np.ndarray, valid: np.ndarray,
                 sigmas: np.ndarray, variance: np.ndarray | None = None,
                 noise_variance: np.ndarray | None = None) -> SpecularFit:
    """Exhaustive sigma search with the linear (Kd, Ks) solve, refined in log sigma.

    The grid is searched, then 9 points a quarter grid step apart around the
    best grid point, then a parabola through the best of those and its
    neighbours gives sigma. Observations are weighted by their inverse
    variance when it is given (least squares otherwise).

    Parameters
    ----------
    rho
        ``(T, P, 3)`` normalized BRDF observations (RGB) of P light/view pairs.
    theta_h, inv4cc
        ``(T, P)`` half angle (radians) and ``1 / (4 cos_i cos_o)`` of each pair.
    valid
        ``(T, P)`` bool, usable observations.
    sigmas
        ``(S,)`` ascending search grid (radians), at least 3.
    variance
        Optional ``(T, P, 3)`` variance of each observation (inf: unusable).
    noise_variance
        Optional ``(T, P, 3)``: the part of ``variance`` whose propagation
        ``stderr`` reports (default all of it; without either, unit variance).
    """
    rho = np.ascontiguousarray(rho, np.float32)
    rho0, weight = np.empty_like(rho), np.empty_like(rho)
    none3 = np.zeros((0, 0, 0), np.float32)
    _observation_weights(rho, np.ascontiguousarray(valid, bool),
                         none3 if variance is None else np.ascontiguousarray(variance, np.float32),
                         rho0, weight)
    theta_h = np.ascontiguousarray(theta_h, np.float32)
    th2 = theta_h**2
    inv4cc = np.ascontiguousarray(inv4cc, np.float32)

    def errors(sigma_t):
        """Weighted squared error of every texel at each of its trial sigmas ``(T, S)``."""
        inv_s2 = np.ascontiguousarray(np.float32(-1.0) / np.asarray(sigma_t, np.float32) ** 2)
        out = np.empty(inv_s2.shape)
        _lobe_errors(th2, inv4cc, rho0, weight, inv_s2, out)
        return out

    # Coarse: the whole grid. Fine: 9 points over the best coarse cell's neighbours.
    n_tex = len(th2)
    log_s = np.log(sigmas)
    centre = log_s[_argmin_finite(errors(np.broadcast_to(sigmas, (n_tex, len(sigmas)))).T)]
    step = (log_s[1] - log_s[0]) / 4
    offsets = np.arange(-4, 5) * step
    fine = errors(np.exp(centre[:, None] + offsets[None, :])).T
    best = _argmin_finite(fine)
    k = np.clip(best, 1, len(offsets) - 2)
    t = np.arange(fine.shape[1])
    y0, y1, y2 = fine[k - 1, t], fine[k, t], fine[k + 1, t]
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = y0 - 2 * y1 + y2
        shift = np.where((denom > 0) & np.isfinite(denom), 0.5 * (y0 - y2) / denom, 0.0)
    refined = centre + offsets[k] + np.clip(shift, -1, 1) * step
    sigma = np.exp(np.clip(refined, log_s[0], log_s[-1]))
    # The solve at the chosen sigma and its standard errors, from float64 sums.
    sums = np.empty((n_tex, 3, 15))
    lobe_samples = np.empty(n_tex, np.int64)
    _lobe_sums(theta_h, inv4cc, rho0, weight,
               none3 if noise_variance is None
               else np.ascontiguousarray(noise_variance, np.float32),
               sigma, sums, lobe_samples)
    S_w = sums[..., _SW]
    kd, ks, sse = _solve(S_w, sums[..., _SR], sums[..., _SRR], sums[..., _SG],
                         sums[..., _SGG], sums[..., _SGR])
    n_obs = (weight[..., 0] > 0).sum(1)
    rel_se, stderr = _standard_errors(sums, ks, sigma, sse, n_obs)
    with np.errstate(divide="ignore", invalid="ignore"):
        rms = np.sqrt(sse / S_w.sum(-1))  # weighted: ~1 when the noise model holds
    none = n_obs == 0
    kd[none] = np.nan
    ks, sigma = np.where(none, np.nan, ks), np.where(none, np.nan, sigma)
    return SpecularFit(kd, ks, sigma, lobe_samples, rel_se[:, 0], rel_se[:, 1], n_obs, rms,
                       stderr)


def _information(S_w, S_g, S_gg, S_d, S_gd, S_dd, ks):
    """``(T, 5, 5)`` ``J^T W J`` of the unknowns (Kd RGB, Ks, sigma) from the per-channel
    weighted sums ``(T, 3)`` of the lobe ``g``, its sigma derivative ``d`` and their
    products (:func:`_lobe_sums`)."""
    info = np.zeros((len(S_w), 5, 5))
    for c in range(3):
        info[:, c, c] = S_w[:, c]
        info[:, c, 3] = info[:, 3, c] = S_g[:, c]
        info[:, c, 4] = info[:, 4, c] = ks * S_d[:, c]
    info[:, 3, 3] = S_gg.sum(-1)
    info[:, 3, 4] = info[:, 4, 3] = ks * S_gd.sum(-1)
    info[:, 4, 4] = ks**2 * S_dd.sum(-1)
    return info


def _standard_errors(sums, ks, sigma, sse, n_obs):
    """Standard errors of the five unknowns (Kd RGB, Ks, sigma) of every texel.

    From the Gauss-Newton covariance of all five, so the strong Ks-sigma
    correlation (a wider lobe trades for a weaker one) is in it. ``sums``:
    :func:`_lobe_sums`' ``(T, 3, 15)``. Returns

    - ``(T, 2)``: of Ks and sigma relative to their values, ``s^2 H^-1`` with
      ``H = J^T W J`` and ``s^2`` the weighted residual variance (about 1 when
      the noise model holds): what decides whether they are determined;
    - ``(T, 5)``: absolute, ``H^-1 M H^-1`` with ``M = J^T meat J`` (``meat``:
      the weights squared times the variance to propagate), the noise model
      alone, no residual scaling.

    Infinite where Ks is 0 (sigma is then not determined at all) or the system
    is singular.
    """
    info = _information(*(sums[..., k] for k in (_SW, _SG, _SGG, _SD, _SGD, _SDD)), ks)
    T = len(info)
    rel = np.full((T, 2), np.inf)
    absolute = np.full((T, 5), np.inf)
    diagonal = np.diagonal(info, axis1=1, axis2=2)
    ok = (ks > 0) & (n_obs > 5) & np.isfinite(info).all(axis=(1, 2)) & (diagonal > 0).all(-1)
    if not ok.any():
        return rel, absolute
    scale = np.sqrt(diagonal[ok])  # equilibrate before inverting
    H = info[ok] / scale[:, :, None] / scale[:, None, :]
    good = np.linalg.cond(H) < 1e12
    inv = np.full(H.shape, np.nan)
    inv[good] = np.linalg.inv(H[good])
    inv /= scale[:, :, None] * scale[:, None, :]
    s2 = sse[ok] / np.maximum(3 * n_obs[ok] - 5, 1)
    var = s2[:, None] * np.diagonal(inv, axis1=1, axis2=2)[:, 3:]
    # < 0: round-off of a singular system
    se = np.sqrt(np.where(var >= 0, var, np.inf))
    rel[ok] = np.where(good[:, None], se / np.stack([ks[ok], sigma[ok]], 1), np.inf)
    M = _information(*(sums[ok][..., k] for k in (_MW, _MG, _MGG, _MD, _MGD, _MDD)), ks[ok])
    var = np.diagonal(inv @ M @ inv, axis1=1, axis2=2)
    absolute[ok] = np.where(good[:, None] & (var >= 0), np.sqrt(np.abs(var)), np.inf)
    return rel, absolute


def frontal_diffuse(rho: np.ndarray, specular: np.ndarray, allowed: np.ndarray,
                    variance: np.ndarray | None = None,
                    noise_variance: np.ndarray | None = None):
    """Robust average of ``rho - specular`` over the allowed frontal-view lights.

    With ``variance``: the inverse-variance weighted mean of the observations
    within 4 standard deviations of the median (outliers: shadows, stray
    highlights the lobe model misses). Without: the interquartile mean (as
    robust as the median, a third less variance for Gaussian noise).

    Parameters
    ----------
    rho
        ``(T, L, 3)`` frontal-view observations.
    specular
        ``(T, L)`` the fitted lobe's value ``Ks g`` at each observation.
    allowed
        ``(T, L)`` bool: far enough from the mirror direction, usable.
    variance
        Optional ``(T, L, 3)`` variance of ``rho``.
    noise_variance
        Optional ``(T, L, 3)``: the part of ``variance`` whose propagation ``stderr``
        reports (default all of it).

    Returns
    -------
    (kd, count, stderr) : ``(T, 3)`` (NaN without observations), ``(T,)`` and
    ``(T, 3)`` the standard error of kd from the noise model (inf without
    ``variance``).
    """
    ok = allowed & np.isfinite(rho).all(-1) & np.isfinite(specular)
    if variance is not None:
        ok &= np.isfinite(variance).all(-1)
    diffuse = np.where(ok[..., None], rho - specular[..., None], np.inf)
    ordered = np.sort(diffuse, axis=1)  # unusable (inf) last
    count = ok.sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        if variance is None:
            lo, hi = count // 4, count - count // 4
            rank = np.arange(rho.shape[1])[None, :, None]
            middle = (rank >= lo[:, None, None]) & (rank < hi[:, None, None])
            kd = np.where(middle, ordered, 0.0).sum(1) / (hi - lo)[:, None]
        else:
            median = np.take_along_axis(ordered, ((count - 1) // 2)[:, None, None]
                                        * np.ones((1, 1, 3), int), axis=1)[:, 0]
            keep = ok[..., None] & (np.abs(diffuse - median[:, None]) <= 4 * np.sqrt(variance))
            w = np.where(keep, 1.0 / variance, 0.0)
            kd = (w * np.where(keep, diffuse, 0.0)).sum(1) / w.sum(1)
            noise = variance if noise_variance is None else noise_variance
            stderr = np.sqrt((w**2 * np.where(keep, noise, 0.0)).sum(1)) / w.sum(1)
    if variance is None:
        stderr = np.full(kd.shape, np.inf)
    kd[count == 0] = np.nan
    stderr = np.where(np.isfinite(kd) & np.isfinite(stderr), stderr, np.inf)
    return kd.astype(np.float32), count, stderr.astype(np.float32)


# ---------------------------------------------------------------- capture folders
@dataclass
class _Geometry:
    pairs: list[tuple[int, int]]      # (camera, led), in observation order
    theta_h: np.ndarray               # (T, P)
    inv4cc: np.ndarray                # (T, P)
    usable: np.ndarray                # (T, P) geometric usability
    frontal: np.ndarray               # (Pf,) indices into pairs of the frontal camera
    frontal_allowed: np.ndarray       # (T, Pf) far from the mirror direction


def _frontal_camera(calibration: GeometricCalibration, cameras: list[int],
                    grid: TexelGrid) -> int:
    """The camera most overhead over the whole sample (the frontal Kd's)."""
    points = grid.points().reshape(-1, 3)
    view_z = []
    for c in cameras:
        d = calibration.cameras[c].center - points
        view_z.append(float(np.mean(d[:, 2] / np.linalg.norm(d, axis=-1))))
    return cameras[int(np.argmax(view_z))]


def _geometry(calibration: GeometricCalibration, cameras: list[int], leds: list[int],
              grid: TexelGrid, options: BrdfOptions, texels: slice = slice(None),
              frontal_cam: int | None = None) -> _Geometry:
    """The pair geometry at the texels ``texels`` (flat indices) of the grid
    (``frontal_cam``: :func:`_frontal_camera`, found when not given)."""
    points = np.ascontiguousarray(grid.points().reshape(-1, 3)[texels], np.float64)
    normal = np.array([0.0, 0.0, 1.0])
    pairs = [(c, led) for c in cameras for led in leds]
    theta = np.empty((len(points), len(pairs)), np.float32)
    inv, usable = np.empty_like(theta), np.empty(theta.shape, bool)
    _pair_geometry(points, np.array([calibration.leds[led] for led in leds], np.float64),
                   np.array([calibration.cameras[c].center for c in cameras], np.float64),
                   float(options.min_cos), theta, inv, usable)
    if frontal_cam is None:
        frontal_cam = _frontal_camera(calibration, cameras, grid)
    frontal = np.array([p for p, (c, _) in enumerate(pairs) if c == frontal_cam])
    wo = _unit(calibration.cameras[frontal_cam].center - points)
    mirror = 2 * wo[:, 2:3] * normal - wo
    limit = np.cos(np.radians(options.mirror_exclusion_deg))
    allowed = np.stack([np.sum(_unit(calibration.leds[pairs[p][1]] - points) * mirror, -1)
                        <= limit for p in frontal], 1)
    return _Geometry(pairs, theta, inv, usable, frontal, allowed)


def _unit(d: np.ndarray) -> np.ndarray:
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


@numba.njit(parallel=True, cache=True, error_model="numpy")
def _pair_geometry(points, leds, centers, min_cos, theta_h, inv4cc, usable):
    """Per texel ``(T, 3)`` and pair (camera-major, ``(P,)`` = cameras x LEDs): the half
    angle (:func:`~pipeline.core.brdf.half_angle`, normal +z), ``1 / (4 cos_i cos_o)``
    and whether both cosines reach ``min_cos`` (0 and False where not), in one pass
    instead of a ``(T, 3)`` float64 pass per pair (40 s at 400x400 texels)."""
    n_leds = leds.shape[0]
    for t in numba.prange(points.shape[0]):
        px, py, pz = points[t, 0], points[t, 1], points[t, 2]
        wi = np.empty((n_leds, 3))
        for j in range(n_leds):
            ix, iy, iz = leds[j, 0] - px, leds[j, 1] - py, leds[j, 2] - pz
            norm = np.sqrt(ix * ix + iy * iy + iz * iz)
            wi[j, 0], wi[j, 1], wi[j, 2] = ix / norm, iy / norm, iz / norm
        for c in range(centers.shape[0]):
            ox, oy, oz = centers[c, 0] - px, centers[c, 1] - py, centers[c, 2] - pz
            norm = np.sqrt(ox * ox + oy * oy + oz * oz)
            ox, oy, oz = ox / norm, oy / norm, oz / norm
            for j in range(n_leds):
                ix, iy, iz = wi[j, 0], wi[j, 1], wi[j, 2]
                hx, hy, hz = ix + ox, iy + oy, iz + oz
                tangential = np.sqrt(hx * hx + hy * hy)
                p = c * n_leds + j
                if abs(hz) + tangential == 0:
                    theta_h[t, p] = np.pi / 2
                else:
                    theta_h[t, p] = np.arctan2(tangential, hz)
                ok = iz >= min_cos and oz >= min_cos
                usable[t, p] = ok
                inv4cc[t, p] = 1.0 / (4 * iz * oz) if ok else 0.0


class _ScratchUnit:
    """One unit's resampled images in a scratch folder, one file per camera: its ``(T, L,
    3)`` float32 texel values, then their variances, texel-major, so that a range of
    texels of every camera is read back in one piece per camera and no process holds a
    unit's ``(T, P, 3)`` observations whole (2.5 GB each at 400x400 texels and 1280
    pairs)."""

    def __init__(self, folder: Path, n_texels: int, n_cameras: int, n_leds: int):
        self.folder, self.shape = folder, (n_texels, n_leds, 3)
        self.present = np.zeros(n_cameras, bool)
        self.any_finite = False
        folder.mkdir(parents=True, exist_ok=True)

    def write(self, ci: int, values: np.ndarray, variance: np.ndarray) -> None:
        """Camera ``ci``'s ``(T, L, 3)`` values and variances."""
        file = self.folder / f"cam{ci:02d}.f32"
        try:
            with open(file, "wb") as f:
                for arr in (values, variance):
                    f.write(np.ascontiguousarray(arr, np.float32).data)
        except OSError as exc:
            raise StafError(f"{file}: the BRDF fit's scratch could not be written "
                            f"({exc.strerror or exc}); point TMPDIR at a folder with "
                            f"{2 * values.nbytes * len(self.present) / 1e9:.1f} GB free "
                            "per unit") from None
        self.present[ci] = True
        self.any_finite = self.any_finite or bool(np.isfinite(values).any())

    def read(self, t0: int, t1: int) -> tuple[np.ndarray, np.ndarray]:
        """``(t1 - t0, P, 3)`` values and variances of texels ``t0:t1`` (NaN / inf for a
        camera without images)."""
        n_tex, n_leds, _ = self.shape
        rows = t1 - t0
        values = np.full((rows, len(self.present) * n_leds, 3), np.nan, np.float32)
        variance = np.full(values.shape, np.inf, np.float32)
        per_texel = n_leds * 3
        for ci in np.flatnonzero(self.present):
            cols = slice(ci * n_leds, (ci + 1) * n_leds)
            with open(self.folder / f"cam{ci:02d}.f32", "rb") as f:
                for k, out in enumerate((values, variance)):
                    f.seek(4 * per_texel * (k * n_tex + t0))
                    out[:, cols] = np.fromfile(f, np.float32, rows * per_texel).reshape(
                        rows, n_leds, 3)
        return values, variance


class FrameObservations(NamedTuple):
    """One frame's observations of a set of texels: a range (:meth:`CaptureObservations.estimate`)
    or all of them (:meth:`CaptureObservations.frame`).

    Attributes
    ----------
    rho
        ``(T, P, 3)`` white-standard-normalized BRDF (NaN where missing).
    variance
        ``(T, P, 3)`` its variance by the sensor model, the sample's image and
        the white standard's (inf where unusable).
    usable
        ``(T, P)`` bool.
    noise_variance
        ``(T, P, 3)`` the sample image's share of ``variance``: the noise that
        differs from frame to frame. The white standard's share is the same in
        every frame (one reference for the whole capture), a fixed factor per
        texel and pair that the STAF's A and D absorb.
    """

    rho: np.ndarray
    variance: np.ndarray
    usable: np.ndarray
    noise_variance: np.ndarray


#: Scratch folders are ``$TMPDIR/staf-brdf-<pid>-*``: the pid says whose they are.
SCRATCH_PREFIX = "staf-brdf-"


def _remove_orphaned_scratch() -> None:
    """Remove the scratch folders of processes that are gone (a cluster's workers are
    stopped without running exit handlers, and their folders would stay)."""
    for folder in Path(tempfile.gettempdir()).glob(f"{SCRATCH_PREFIX}*-*"):
        pid = folder.name[len(SCRATCH_PREFIX):].split("-", 1)[0]
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            shutil.rmtree(folder, ignore_errors=True)
        except PermissionError:  # alive, someone else's
            pass


#: Observations per texel range the frame is estimated in (texels x pairs): ~50 MB per
#: ``(T, P, 3)`` float32 array of the range, whatever the grid and the dome.
CHUNK_OBSERVATIONS = 1 << 22


class CaptureObservations:
    """A calibrated capture folder, ready to give every frame's observations per texel.

    Setting up reads the calibration, builds the texel grid, the light/view
    geometry of every pair at every texel and the white standard's resampled
    reference (once, into a scratch folder); :meth:`estimate` then resamples
    one frame into the scratch folder, camera by camera, and estimates it range
    of texels by range (:data:`CHUNK_OBSERVATIONS`), so memory stays flat in
    the number of texels. Use as a context manager (or :meth:`close`) to remove
    the scratch folder; it goes at exit otherwise.

    Attributes
    ----------
    folder, calibration, grid
        The capture, its calibration and the texel grid.
    frames
        Names of the complete frame units, in time order.
    ranges
        ``[(t0, t1), ...]`` the texel ranges.
    """

    def __init__(self, capture_dir: str | os.PathLike, options: BrdfOptions):
        folder = CaptureFolder(capture_dir)
        calib_file = folder.path / CALIBRATION
        if not calib_file.is_file():
            raise InputError(f"{calib_file}: missing (run staf calibrate {folder.path} first)")
        self.folder, self.options = folder, options
        self.calibration = calibration = GeometricCalibration.read(calib_file)
        self.frames = folder.frames()
        if not self.frames:
            raise InputError(f"{folder.path}: the capture has no complete frame")
        self.simulation = folder.manifest.get("info", {}).get("simulation") or {}
        n = options.texels or int(self.simulation.get("texels", 64))
        self.sample_size_m = options.sample_size_m or float(
            self.simulation.get("sample_size_m", 0.1))
        self.grid = TexelGrid(n, self.sample_size_m)
        self.cameras = [c for c in folder.camera_indices if c < len(calibration.cameras)]
        self.leds = [int(i) for i in folder.plan["leds"]]
        n_tex, n_pairs = n * n, len(self.cameras) * len(self.leds)
        step = max(1, CHUNK_OBSERVATIONS // max(n_pairs, 1))
        self.ranges = [(t0, min(t0 + step, n_tex)) for t0 in range(0, n_tex, step)]
        _remove_orphaned_scratch()
        self._scratch = tempfile.TemporaryDirectory(prefix=f"{SCRATCH_PREFIX}{os.getpid()}-")
        try:
            self._set_up(Path(self._scratch.name))
        except BaseException:
            self.close()  # a capture that cannot be fitted leaves no scratch behind
            raise

    def _set_up(self, scratch: Path) -> None:
        """The pair geometry of every texel range and the white standard, into ``scratch``."""
        calibration, options, folder = self.calibration, self.options, self.folder
        # The pair geometry of every range, computed once for all frames.
        self._geometry_files = []
        frontal_cam = _frontal_camera(calibration, self.cameras, self.grid)
        for r, (t0, t1) in enumerate(self.ranges):
            g = _geometry(calibration, self.cameras, self.leds, self.grid, options,
                          slice(t0, t1), frontal_cam)
            file = scratch / f"geometry{r:04d}.npz"
            np.savez(file, theta_h=g.theta_h, inv4cc=g.inv4cc, usable=g.usable,
                     frontal_allowed=g.frontal_allowed)
            self._geometry_files.append(file)
        self.pairs, self.frontal = g.pairs, g.frontal
        self.resamplers = [TexelResampler(calibration.cameras[c], self.grid)
                           for c in self.cameras]
        self.sensors = {int(c["index"]): c.get("sensor", {}) for c in folder.manifest["cameras"]}
        self.exposures = [us * 1e-6 for us in folder.plan["exposures_us"]]
        self._white_shots = int(folder.plan.get("white_shots", 1))
        self._white = self._resample("calibration/white", scratch / "white", white=True)
        if not self._white.any_finite:
            raise InputError(f"{folder.path}: the white-standard unit has no usable image")
        self._sample = scratch / "sample"

    def close(self) -> None:
        """Remove the scratch folder."""
        self._scratch.cleanup()

    def __enter__(self) -> CaptureObservations:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def geometry(self, r: int | None = None) -> _Geometry:
        """The pair geometry of texel range ``r`` (None: of every texel, computed)."""
        if r is None:
            return _geometry(self.calibration, self.cameras, self.leds, self.grid,
                             self.options)
        with np.load(self._geometry_files[r]) as g:
            return _Geometry(self.pairs, g["theta_h"], g["inv4cc"], g["usable"], self.frontal,
                             g["frontal_allowed"])

    def _lit(self, pixels: np.ndarray, columns: np.ndarray, camera: int) -> np.ndarray:
        """``(L, 3)`` thresholds of the pixels the white standard measures: bright enough
        against the light's brightest pixel (in the rows read, those the texels use) and
        the dark noise. The rest (off the standard, grazing) are NaN in the white
        standard's texels, before resampling, so a texel next to one is dropped rather
        than averaged with it; the sample's texels there are then NaN too (divided by
        the standard's)."""
        sensor, opts = self.sensors[camera], self.options
        floor = opts.white_dark_sigmas * float(sensor.get("read_noise", 2.0)) / (
            float(sensor.get("gain", 1.0)) * max(self.exposures)) / np.sqrt(self._white_shots)
        bright = np.where(columns >= 0, channel_maxima(pixels)[columns], -np.inf)
        return np.maximum(opts.white_min_fraction * bright.astype(np.float32),
                          np.float32(floor))

    def _resample(self, unit: str, scratch: Path, white: bool = False) -> _ScratchUnit:
        """Every camera's images of ``unit`` resampled onto the texels, into ``scratch``,
        one camera's image in memory at a time, and of it only the rows the texels use
        (half, as stored: 643 MB for all rows at the paper's 1300x1030 pixels and 80
        lights). ``white``: the white standard's unit, whose pixels outside
        :meth:`_lit` are left out."""
        out = _ScratchUnit(scratch, self.grid.n**2, len(self.cameras), len(self.leds))
        for ci, c in enumerate(self.cameras):
            rows = self.resamplers[ci].rows
            if rows[1] == rows[0]:
                continue  # no texel in view
            image = self.folder.pixels(unit, c, rows)
            if image is None:
                continue
            pixels, names = image
            columns = light_columns(names, self.leds)
            values, variance = resample_radiance(  # (T, L, 3) each
                self.resamplers[ci], pixels, columns, self.sensors[c], self.exposures,
                self._lit(pixels, columns, c) if white else None)
            del pixels, image
            out.write(ci, values, variance)
        return out

    def _observations(self, sample: _ScratchUnit, r: int, geometry: _Geometry
                      ) -> FrameObservations:
        t0, t1 = self.ranges[r]
        values, values_var = sample.read(t0, t1)
        white, white_var = self._white.read(t0, t1)
        usable = geometry.usable.copy()
        rho, rho_var, noise_var = (np.empty_like(values) for _ in range(3))
        # The white unit holds the mean of that many shots.
        _normalize(values, values_var, white, white_var, np.float32(self._white_shots), usable,
                   rho, rho_var, noise_var)
        return FrameObservations(rho, rho_var, usable, noise_var)

    def frame(self, unit: str) -> FrameObservations:
        """The observations of one frame at every texel, normalized by the white standard
        (whole, ``(T, P, 3)``: for a small grid, or a look at one frame)."""
        sample = self._resample(unit, self._sample)
        parts = [self._observations(sample, r, self.geometry(r))
                 for r in range(len(self.ranges))]
        return FrameObservations(*(np.concatenate(x) for x in zip(*parts, strict=True)))

    def estimate(self, unit: str):
        """The TSV-BRDF of one frame, range of texels by range: as :func:`estimate_frame`."""
        sample = self._resample(unit, self._sample)
        parts = []
        for r in range(len(self.ranges)):
            geometry = self.geometry(r)
            o = self._observations(sample, r, geometry)
            parts.append(_estimate_texels(o.rho, o.variance, o.usable, geometry,
                                          self.options, o.noise_variance))
            del o
        return _frame_result({k: np.concatenate([p[k] for p in parts]) for k in parts[0]},
                             self.options)


@numba.njit(parallel=True, cache=True, error_model="numpy")
def _normalize(values, values_var, white, white_var, white_shots, usable, rho, rho_var,
               noise_var):
    """Per texel, pair and colour (``(T, P, 3)`` float32): the sample's value over the white
    standard's, the ratio's variance (both images' noise; inf where not finite and
    positive) and the sample's share of it. ``usable`` ``(T, P)``, geometric on entry,
    is cleared where a colour's ratio is not finite. One pass in float32 instead of a
    dozen whole-range temporaries."""
    for t in numba.prange(values.shape[0]):
        for p in range(values.shape[1]):
            ok = usable[t, p]
            for ch in range(3):
                v, w = values[t, p, ch], white[t, p, ch]
                r = v / w
                r2 = r * r
                nv = r2 * values_var[t, p, ch] / (v * v)
                rv = nv + r2 * (white_var[t, p, ch] / white_shots) / (w * w)
                finite = np.isfinite(rv) and rv > 0
                rho[t, p, ch] = r
                rho_var[t, p, ch] = rv if finite else np.inf
                noise_var[t, p, ch] = nv if finite else np.inf
                ok = ok and np.isfinite(r)
            usable[t, p] = ok


def estimate_frame(rho, rho_var, usable, geometry: _Geometry, options: BrdfOptions,
                   noise_var=None):
    """The TSV-BRDF of one frame from its observations (see the module docstring).

    ``noise_var``: the part of ``rho_var`` that differs from frame to frame
    (:class:`FrameObservations`), what the standard errors propagate; default
    all of it.

    Returns
    -------
    (values, valid, channels, entry) : ``(T, 5)`` float32, ``(T, 5)`` bool, the
    per-texel channels ``{"lobe_samples": (T,), "stderr.<parameter>": (T,)}``
    (standard errors by the noise model, NaN where a parameter is not valid)
    and the frame's report entry.
    """
    return _frame_result(_estimate_texels(rho, rho_var, usable, geometry, options, noise_var),
                         options)


def _estimate_texels(rho, rho_var, usable, geometry: _Geometry, options: BrdfOptions,
                     noise_var=None) -> dict:
    """What :func:`estimate_frame` finds per texel before the frame-wide Kd scale: the
    joint fit, the frontal Kd and their standard errors (``(T, ...)`` arrays)."""
    spec = fit_specular(rho, geometry.theta_h, geometry.inv4cc, usable, options.sigma_grid,
                        rho_var, noise_var)
    fr = geometry.frontal
    lobe = spec.ks[:, None] * np.exp(-(geometry.theta_h[:, fr] / spec.sigma[:, None]) ** 2) \
        * geometry.inv4cc[:, fr]
    kd_front, count, kd_front_se = frontal_diffuse(
        rho[:, fr], lobe, geometry.frontal_allowed & usable[:, fr], rho_var[:, fr],
        None if noise_var is None else noise_var[:, fr])
    determined = (spec.lobe_samples >= options.min_lobe_samples) & \
        (spec.ks_rel_se <= options.max_rel_se) & \
        (spec.sigma_rel_se <= options.max_rel_se) & np.isfinite(spec.sigma)
    # The paper's premise - lights 30 degrees off the mirror direction see only the
    # diffuse term - fails under wide, bright lobes (Ks 30, sigma 0.5): there Kd is a
    # small residual of a large fitted lobe, and the joint estimate, which weighs
    # every observation, is the better one.
    with np.errstate(invalid="ignore", divide="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # texels without frontal data
        lobe_share = np.nanmedian(np.where(geometry.frontal_allowed, lobe, np.nan), axis=1) \
            / np.nanmean(kd_front, axis=1)
    return {"kd": spec.kd, "ks": spec.ks, "sigma": spec.sigma, "stderr": spec.stderr,
            "lobe_samples": spec.lobe_samples, "observations": spec.observations,
            "kd_front": kd_front, "count": count, "kd_front_se": kd_front_se,
            "determined": determined, "lobe_share": lobe_share}


def _frame_result(t: dict, options: BrdfOptions):
    """:func:`estimate_frame`'s result from every texel's :func:`_estimate_texels`."""
    determined, count, kd_front = t["determined"], t["count"], t["kd_front"]
    both = determined & (count >= 3) & (kd_front > 0).all(-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.nanmean(np.where(both[:, None], t["kd"] / kd_front, np.nan), axis=0) \
            if both.any() else np.ones(3)
    kd = kd_front * ratio
    use_joint = determined & (t["lobe_share"] > options.frontal_max_lobe_share)
    kd[use_joint] = t["kd"][use_joint]
    values = np.concatenate([kd, t["ks"][:, None], t["sigma"][:, None]], axis=1)
    valid = np.zeros(values.shape, bool)
    valid[:, :3] = ((count >= 3) & np.isfinite(kd).all(-1))[:, None]
    valid[:, 3] = valid[:, 4] = determined
    stderr = np.concatenate([np.where(use_joint[:, None], t["stderr"][:, :3],
                                      t["kd_front_se"] * ratio), t["stderr"][:, 3:]], axis=1)
    stderr = np.where(valid, stderr, np.nan).astype(np.float32)
    channels = {"lobe_samples": t["lobe_samples"],
                **{f"stderr.{p}": stderr[:, k] for k, p in enumerate(PARAMETER_NAMES)}}
    entry = {
        "kd_ratio_joint_over_frontal": [float(v) for v in ratio],
        "kd_valid": float(valid[:, 0].mean()), "kd_from_joint_fit": float(use_joint.mean()),
        "specular_determined": float(determined.mean()),
        "median_observations": float(np.median(t["observations"]))}
    return values.astype(np.float32), valid, channels, entry


def fit_brdf(capture_dir: str | os.PathLike, options: BrdfOptions | None = None, *,
             progress=None, client=None, parts_dir: str | os.PathLike | None = None,
             ) -> tuple[TsvBrdf, dict]:
    """Fit the TSV-BRDF of every frame of a capture folder.

    Needs ``calibration.json`` (``staf calibrate``) beside the capture.

    Parameters
    ----------
    progress
        Optional ``progress(done_frames, total_frames)`` callback.
    client, parts_dir
        A ``distributed.Client``: every frame becomes a task that reads its
        capture unit on the worker and writes its result into ``parts_dir``
        (:func:`run_brdf_frames`; finished parts are not redone). The
        result is the same as in-process.

    Returns
    -------
    (tsv, report) : the TSV-BRDF stack (its ``metadata["measurement_noise"]``:
    :func:`measurement_noise`) and a report, JSON-ready but for
    ``report["frame_channels"]``: ``(F, n, n)`` per-frame channels
    ``lobe_samples`` and ``stderr.<parameter>`` (:func:`estimate_frame`).

    Raises
    ------
    InputError
        When the capture has no frames, no white standard or no calibration.
    """
    t_start = time.perf_counter()
    options = options or BrdfOptions()
    with CaptureObservations(capture_dir, options) as obs:
        return _fit_frames(obs, capture_dir, options, progress, client, parts_dir, t_start)


# ------------------------------------------------------------------ the frames on a cluster
_OBSERVATIONS: dict = {}  # per worker process: the capture's geometry, built once


def _worker_observations(capture_dir: str, options) -> CaptureObservations:
    key = (capture_dir, json.dumps(asdict(options), sort_keys=True))
    if key not in _OBSERVATIONS:
        _OBSERVATIONS.clear()
        _OBSERVATIONS[key] = CaptureObservations(capture_dir, options)
    return _OBSERVATIONS[key]


def brdf_frame_part(capture_dir: str, options, unit: str, part: str) -> dict:
    """Fit one frame on a worker into ``part`` (.npz); its report entry. Skips a finished part."""
    part = Path(part)
    if part.is_file():
        with np.load(part, allow_pickle=False) as data:
            return json.loads(str(data["entry"]))
    t0 = time.perf_counter()
    obs = _worker_observations(capture_dir, options)
    out, ok, channels, entry = obs.estimate(unit)
    entry["unit"], entry["seconds"] = unit, round(time.perf_counter() - t0, 3)
    entry["worker_pid"] = os.getpid()
    tmp = part.with_name(f".{part.stem}.{os.getpid()}.tmp.npz")
    np.savez(tmp, values=out, valid=ok, entry=json.dumps(entry, default=float),
             **{f"channel.{name}": arr for name, arr in channels.items()})
    os.replace(tmp, part)  # a part is there whole or not at all
    return entry


def run_brdf_frames(client, capture_dir, options, frames, parts_dir: Path, progress=None):
    """Every frame as a task on the cluster of ``client`` (:mod:`pipeline.core.cluster`),
    each opening the capture folder on its worker and writing one part file; returns
    ``[(values, valid, channels, entry)]`` in frame order (as :func:`estimate_frame`).
    A part that exists is not recomputed."""
    from distributed import as_completed

    claim_parts(parts_dir, {"capture": str(Path(capture_dir).resolve()),
                             "frames": list(frames), "options": asdict(options)})
    parts = [str(parts_dir / f"frame_{f:04d}.npz") for f in range(len(frames))]
    futures = [client.submit(brdf_frame_part, str(capture_dir), options, unit, part,
                             key=f"staf-brdf-{Path(part).stem}-{abs(hash(str(parts_dir)))}",
                             retries=RETRIES, pure=False)
               for unit, part in zip(frames, parts, strict=True)]
    for done, _future in enumerate(as_completed(futures), start=1):
        if progress is not None:
            progress(done, len(frames))
    client.gather(futures)  # raises the first task error, if any
    results = []
    for part in parts:
        with np.load(part, allow_pickle=False) as data:
            channels = {key.removeprefix("channel."): data[key] for key in data.files
                        if key.startswith("channel.")}
            results.append((data["values"], data["valid"], channels,
                            json.loads(str(data["entry"]))))
    return results


def _fit_frames(obs, capture_dir, options, progress, client, parts_dir, t_start):
    """:func:`fit_brdf` with its observations set up."""
    folder, frames = obs.folder, obs.frames
    n, size, sim = obs.grid.n, obs.sample_size_m, obs.simulation
    F, T = len(frames), n * n
    values = np.full((F, T, N_PARAMETERS), np.nan, np.float32)
    valid = np.zeros((F, T, N_PARAMETERS), bool)
    channels: dict[str, np.ndarray] = {}
    frame_report = []

    def keep(f, out, ok, frame_channels, entry):
        values[f], valid[f] = out, ok
        for name, arr in frame_channels.items():
            channels.setdefault(name, np.full((F, T), np.nan, np.float32))[f] = arr
        frame_report.append(entry)

    if client is not None:
        if parts_dir is None:
            raise InputError("fit_brdf on a cluster needs a parts folder")
        for f, result in enumerate(run_brdf_frames(client, capture_dir, options, frames,
                                                   Path(parts_dir), progress)):
            keep(f, *result)
    for f, unit in enumerate(frames if client is None else []):
        t0 = time.perf_counter()
        *result, entry = obs.estimate(unit)
        entry["unit"], entry["seconds"] = unit, round(time.perf_counter() - t0, 3)
        keep(f, *result, entry)
        if progress is not None:
            progress(f + 1, F)
    if not valid.any():
        raise FitError(f"{folder.path}: no texel of any frame could be fitted")

    entries = [folder.unit(u) for u in frames]
    seconds = [float(e["scheduled"] if e.get("scheduled") is not None else e["started"])
               for e in entries]
    start_iso = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(seconds[0]))
    stderr = np.stack([channels[f"stderr.{p}"] for p in PARAMETER_NAMES], -1)
    tsv = TsvBrdf(values.reshape(F, n, n, N_PARAMETERS), valid.reshape(F, n, n, N_PARAMETERS),
                  TimeInfo.from_seconds(seconds, start_iso),
                  {"source": "staf fit brdf", "capture": str(folder.path),
                   "sample_size_m": size, **({"simulation": sim} if sim else {}),
                   "measurement_noise": measurement_noise(stderr, valid)})
    report = {"format": "staf-brdf-report", "version": 1, "options": asdict(options),
              "texels": n, "sample_size_m": size, "pairs": len(obs.pairs),
              "frontal_camera": obs.pairs[obs.frontal[0]][0],
              "frames": frame_report, "wall_s": round(time.perf_counter() - t_start, 3),
              "frame_channels": {k: v.reshape(F, n, n) for k, v in channels.items()}}
    return tsv, report


def compile_kernels() -> None:
    """Compile this fit's numba kernels for the argument types a real fit passes
    (:func:`pipeline.fit.staf_fit.compile_kernels`, at set-up): the resampling of a
    camera's half and float images with and without thresholds, the pair geometry,
    the normalization and the estimator with and without variances."""
    from ..core.geometry import PinholeCamera

    grid = TexelGrid(4, 0.1)
    resampler = TexelResampler(PinholeCamera.look_at((0.0, 0.0, 0.5), width=8, height=6), grid)
    columns = light_columns(("led000.R", "led000.G", "led000.B", "led001.R"), [0, 1])
    for dtype in (np.float16, np.float32):
        pixels = np.ones((6, 8, 4), dtype)
        channel_maxima(pixels)
        for threshold in (None, np.zeros((2, 3), np.float32)):
            resample_radiance(resampler, pixels, columns, {}, [1e-3, 1e-2], threshold)
    theta = np.empty((2, 2), np.float32)
    _pair_geometry(np.zeros((2, 3)), np.ones((1, 3)), np.ones((2, 3)), 0.1, theta,
                   np.empty_like(theta), np.empty(theta.shape, bool))
    rng = np.random.default_rng(0)
    values = np.ones((2, 2, 3), np.float32)
    _normalize(values, values, values, values, np.float32(4), np.ones((2, 2), bool),
               *(np.empty_like(values) for _ in range(3)))
    theta = rng.uniform(0.0, 1.0, (16, 12)).astype(np.float32)
    inv4cc = np.full(theta.shape, 0.3, np.float32)
    rho = rng.uniform(0.1, 1.0, (16, 12, 3)).astype(np.float32)
    var = np.full(rho.shape, 1e-3, np.float32)
    valid = np.ones(theta.shape, bool)
    fit_specular(rho, theta, inv4cc, valid, BrdfOptions().sigma_grid)
    fit_specular(rho, theta, inv4cc, valid, BrdfOptions().sigma_grid, var, var)


def measurement_noise(stderr: np.ndarray, valid: np.ndarray) -> dict:
    """The TSV's ``metadata["measurement_noise"]``: per parameter, the RMS over every
    valid observation of its standard error by the sensor model (``stderr``, ``valid``:
    ``(F, T, 5)``), the noise level the STAF fit takes instead of estimating one from
    the data (:func:`pipeline.fit.staf_fit.fit_parameter`)."""
    sigma = {}
    for k, p in enumerate(PARAMETER_NAMES):
        se = stderr[..., k][valid[..., k] & np.isfinite(stderr[..., k])]
        if se.size:
            sigma[p] = float(np.sqrt(np.mean(se.astype(np.float64) ** 2)))
    return {"model": "sensor", "sigma": sigma,
            "note": "frame-to-frame noise of the sample images; the white standard's error "
                    "is the same in every frame"}


def write_brdf(tsv: TsvBrdf, report: dict, out: str | os.PathLike, *,
               overwrite: bool = False) -> Path:
    """Write the TSV-BRDF folder with ``brdf_report.json`` and the per-frame channels
    (``lobe_samples``, ``stderr.<parameter>``)."""
    text = json.dumps({k: v for k, v in report.items() if k != "frame_channels"}, indent=1)
    return tsv.write(out, overwrite=overwrite, frame_channels=report["frame_channels"],
                     files={"brdf_report.json": text + "\n"})
