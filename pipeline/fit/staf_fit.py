"""Fitting the STAF model to a TSV-BRDF stack (paper section 5.3).

Per parameter:

1. screen the input (non-finite and physically impossible values are
   excluded and counted), estimate the noise level, and find the pixels that
   change at all;
2. kernel-smooth the curves of a random subset of changing pixels and run
   the two-step iteration: phi from Eq. 4-5 with A, D, R, O fixed, then
   Eq. 6 per pixel with phi fixed, then the Eq. 7-8 normalization;
3. fit phi as a smooth curve over the whole domain J;
4. solve Eq. 6 for every pixel at full resolution with that phi;
5. decide per pixel what the data determines: pixels that do not change
   significantly get neutral R = 1, O = 0 (R and O are unidentifiable when
   A ~ 0); standard errors of log R and O give the confidence map; pixels
   without data are filled from the nearest valid pixel and flagged;
6. normalize the full-resolution factors (Eq. 7-8, exact gauge).

A parameter that does not change anywhere gets a flat phi, A = 1 and
D = per-pixel mean: the normalization holds and nothing is invented.

The per-pixel steps run over bands of whole rows (:mod:`pipeline.fit.tiles`),
one after another in-process or as tasks on a Dask cluster
(:mod:`pipeline.fit.cluster`); the image-wide steps see per-pixel maps and
the few pixels they sample, never the whole stack.
"""

from __future__ import annotations

import contextlib
import functools
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from types import SimpleNamespace

import numpy as np
from threadpoolctl import threadpool_limits

from ..core import interrupts
from ..core.eq6 import solve_eq6
from ..core.errors import FitError, InputError
from ..core.params import N_PARAMETERS, PARAMETER_NAMES, STRICTLY_POSITIVE
from ..core.phi import PhiCurve
from ..core.staf import StafModel, normalize_factors
from ..core.tsv import TsvBrdf, TsvHeader
from .coherence import (
    RESOLVE_TOLERANCE,
    SEAM_SCALES,
    fixed_time_solution,
    minority_regions,
    reference_fields,
    resolve,
)
from .grid import box3_count, nearest_valid
from .options import FitOptions
from .phi_estimate import fit_smooth_phi, phi_from_curves
from .smoothing import default_bandwidth, smooth_curves
from .special import chi2_isf
from .tiles import MemoryTiles, run_in_process, tile_bands

#: Global times at which the fit report counts values the renderers clamp.
CLAMP_CHECK_TIMES = (-0.25, 0.0, 1.0, 1.25)


@dataclass
class ParameterReport:
    """What the fit of one parameter measured."""

    name: str
    rms: float = 0.0
    #: The RMS of the full-resolution solve before the coherence step took its moves (the
    #: step keeps ``rms`` within ``1 + coherence_budget(...)`` of it); ``rms`` without it.
    rms_before_coherence: float = 0.0
    noise_sigma: float = 0.0
    noise_source: str = "residuals"
    noise_sigma_residuals: float = 0.0
    noise_floor: float = 0.0
    rms_over_noise: float = 0.0
    flat: bool = False
    domain: tuple[float, float] = (0.0, 1.0)
    phi_smoothing: float = 0.0
    n_observations: int = 0
    excluded_nonfinite: int = 0
    excluded_impossible: int = 0
    first_excluded: str | None = None
    pixels_valid: int = 0
    pixels_filled: int = 0
    pixels_changing: int = 0
    pixels_identifiable: int = 0
    pixels_clamped: int = 0
    pixels_cohered: int = 0
    values_clamped: dict[str, int] = field(default_factory=dict)
    subset_pixels: int = 0
    trace: list[tuple[float, float]] = field(default_factory=list)
    #: The subset iterate (an index of ``trace``) whose factors the smooth phi was fitted
    #: to: the last, or the lowest-RMS one where its smooth phi explains the subset better.
    iterate: int = 0
    timings_s: dict[str, float] = field(default_factory=dict)


@dataclass
class FitReport:
    """The JSON report of ``staf fit staf``."""

    parameters: list[ParameterReport]
    options: FitOptions
    frames: int
    height: int
    width: int
    wall_s: float = 0.0

    @property
    def rms(self) -> float:
        """Overall RMS reconstruction error over all parameters and observations."""
        n = sum(p.n_observations for p in self.parameters)
        sq = sum(p.rms**2 * p.n_observations for p in self.parameters)
        return float(np.sqrt(sq / n)) if n else 0.0

    def phase_timings(self) -> dict[str, float]:
        total: dict[str, float] = {}
        for p in self.parameters:
            for phase, s in p.timings_s.items():
                total[phase] = total.get(phase, 0.0) + s
        return total

    def to_json(self) -> dict:
        return {
            "input": {"frames": self.frames, "height": self.height, "width": self.width},
            "rms": self.rms,
            "wall_s": self.wall_s,
            "timings_s": self.phase_timings(),
            "parameters": {p.name: asdict(p) for p in self.parameters},
            "options": asdict(self.options),
        }


@dataclass
class _Factors:
    A: np.ndarray
    D: np.ndarray
    R: np.ndarray
    O: np.ndarray
    phi: PhiCurve
    confidence: np.ndarray
    valid: np.ndarray
    identifiable: np.ndarray


# ------------------------------------------------------------------ screening and noise
def sample_pixels(n_pix: int, n_frames: int, budget: int = 200_000) -> np.ndarray:
    """Flat indices of every s-th pixel, s chosen so about ``budget`` observations
    (all frames of each) are sampled: the fit's percentiles need no sort of millions.

    Defined on the whole image, so every tiling samples the same pixels.
    """
    return np.arange(0, n_pix, max(1, n_pix * n_frames // budget))


def screening_scale(name: str, values: np.ndarray, valid: np.ndarray) -> float | None:
    """The magnitude against which negative values are judged impossible.

    ``values, valid``: ``(n, F)`` observations of the sampled pixels
    (:func:`sample_pixels`). Returns the 99th percentile of their magnitude
    (1 without data), or None for a strictly positive parameter, where any
    value <= 0 is impossible.
    """
    if name in STRICTLY_POSITIVE:
        return None
    mags = np.abs(values[valid & np.isfinite(values)])
    return float(np.percentile(mags, 99)) if mags.size else 1.0


def screen_observations(values: np.ndarray, valid: np.ndarray, scale: float | None,
                        negative_tolerance: float):
    """Exclude non-finite and physically impossible observations.

    Parameters
    ----------
    values, valid
        ``(P, F)`` observations and their stored validity.
    scale
        :func:`screening_scale`: values below ``-negative_tolerance * scale``
        are impossible; None: values <= 0 are.

    Returns
    -------
    ``(ok, nonfinite, impossible)``, ``(P, F)`` bool: the usable observations
    and the two kinds excluded.
    """
    finite = np.isfinite(values)
    nonfinite = valid & ~finite
    ok = valid & finite
    with np.errstate(invalid="ignore"):
        if scale is None:
            impossible = ok & ~(values > 0)
        else:
            impossible = ok & (values < -negative_tolerance * max(scale, 1e-12))
    return ok & ~impossible, nonfinite, impossible


def _constant_fit(values: np.ndarray, ok: np.ndarray):
    """Per pixel: observation count, mean and residual sum of squares of the mean.

    ``values, ok``: ``(P, F)`` (where ``ok`` is False the value is not used, NaN
    included). Returns ``(P,)`` counts and float64 mean and sum of squares (0 for a
    pixel without observations).
    """
    # Sums accumulate in float64 from the float32 values; one float64 temporary (the
    # deviations) where the version before made four (1.3 s of a 400x400x30 fit).
    observed = np.where(ok, values, np.zeros((), values.dtype))
    n_obs = ok.sum(axis=1)
    mean = observed.sum(axis=1, dtype=np.float64) / np.maximum(n_obs, 1)
    deviation = observed - mean[:, None]
    deviation *= ok
    return n_obs, mean, np.einsum("ij,ij->i", deviation, deviation)


@functools.cache
def _change_thresholds(n_frames: int) -> np.ndarray:
    """``chi2.isf(1e-3, dof)`` for dof 0 (as 1) to ``n_frames``: the change test's
    residual of a constant, in noise variances, per degree of freedom (the same for
    every parameter of a stack)."""
    threshold = chi2_isf(1e-3, np.arange(n_frames + 1).clip(1))
    threshold.flags.writeable = False
    return threshold


def noise_sigma(temporal: np.ndarray | None, spatial: np.ndarray | None) -> float:
    """Robust noise standard deviation, model-free, from two sets of residuals.

    Each set gives an upper bound (noise plus some signal); the smaller is
    returned:

    - temporal (:func:`_temporal_residuals`): each interior frame (in time
      order) predicted by linear interpolation of its two neighbours, which
      removes linear trends;
    - spatial (:func:`_spatial_residuals`): each pixel predicted by the mean
      of its four neighbours, which removes smooth texture (and is the only
      one left with 2 frames).

    The residuals come normalized by their variance factor (``(n,)`` squared
    residuals per unit noise variance; None or empty: no estimate) and are
    summarized by the median (the median of chi-square(1) is 0.45494), which
    the few frames or pixels where the signal jumps do not move.

    Returns
    -------
    float, >= 0 (0 when no estimate can be formed).
    """
    estimates = [np.sqrt(np.median(e) / 0.45494) for e in (temporal, spatial)
                 if e is not None and e.size]
    return float(min(estimates)) if estimates else 0.0


def _temporal_residuals(values, ok, times):
    """Squared residuals per unit variance of the neighbour interpolation of each
    interior frame (in time order) of each pixel; ``values, ok`` ``(n, F)``."""
    order = np.argsort(times, kind="stable")
    t = np.asarray(times, np.float64)[order]
    v = values[:, order].astype(np.float64)
    w = ok[:, order]
    gap = t[2:] - t[:-2]
    lam = np.where(gap > 0, (t[2:] - t[1:-1]) / np.where(gap > 0, gap, 1.0), 0.5)
    e = v[:, 1:-1] - (lam * v[:, :-2] + (1 - lam) * v[:, 2:])
    var = np.broadcast_to(1 + lam**2 + (1 - lam) ** 2, e.shape)
    good = w[:, 1:-1] & w[:, :-2] & w[:, 2:]
    return e[good] ** 2 / var[good]


def _spatial_frames(n_frames: int) -> np.ndarray:
    # A few frames spread over the sequence hold millions of residuals already.
    return np.unique(np.linspace(0, n_frames - 1, min(n_frames, 6)).round().astype(int))


def _spatial_stride(shape: tuple[int, int], n_frames: int, budget: int = 1_000_000) -> int:
    """Every s-th interior pixel (flat index) enters the spatial noise estimate."""
    interior = max(shape[0] - 2, 0) * max(shape[1] - 2, 0)
    return max(1, interior * _spatial_frames(n_frames).size // budget)


def _spatial_residuals(values, ok, shape, top, y0, y1, stride):
    """Squared residuals per unit variance of the four-neighbour prediction of the
    pixels of rows ``y0:y1`` (interior pixels whose flat index is a multiple of
    ``stride``), from a block of whole rows starting at row ``top`` that holds
    one more row on each side where the image has one."""
    h, w = shape
    frames = _spatial_frames(values.shape[1])
    rows = values.shape[0] // w
    v = values[:, frames].reshape(rows, w, -1).astype(np.float64)
    m = ok[:, frames].reshape(rows, w, -1)
    lo, hi = max(y0, 1), min(y1, h - 1)  # centre rows (global)
    if lo >= hi or w < 3:
        return np.empty(0)
    c = slice(lo - top, hi - top)
    up, down = slice(lo - top - 1, hi - top - 1), slice(lo - top + 1, hi - top + 1)
    e = v[c, 1:-1] - 0.25 * (v[up, 1:-1] + v[down, 1:-1] + v[c, :-2] + v[c, 2:])
    good = m[c, 1:-1] & m[up, 1:-1] & m[down, 1:-1] & m[c, :-2] & m[c, 2:]
    flat = np.arange(lo, hi)[:, None] * w + np.arange(1, w - 1)[None, :]
    good &= (flat % stride == 0)[..., None]
    return e[good] ** 2 / 1.25


# ------------------------------------------------------------------ the work of one band
def screen_band(source, k, y0, y1, times, scale, negative_tolerance, temporal_pixels,
                spatial_stride, fitted=True, tick=None) -> dict:
    """First pass over rows ``y0:y1`` of parameter ``k``: per-pixel statistics and
    noise residuals (a task of the tiled fit).

    Parameters
    ----------
    source
        A tile source (:mod:`pipeline.fit.tiles`).
    scale, negative_tolerance
        The screening (:func:`screen_observations`); ``fitted=False``
        screens nothing but non-finite values (a parameter left flat).
    temporal_pixels
        Flat indices (inside the band) of the pixels of the temporal noise
        estimate; ``spatial_stride``: see :func:`_spatial_residuals`.

    Returns
    -------
    dict with ``n_obs`` (int32), ``mean``, ``cost_const`` (float64), all
    ``(P,)``; ``frames_valid`` ``(F,)``; ``nonfinite``, ``impossible``
    (counts) and ``first`` (flat pixel, frame) of the first exclusion or
    None; ``temporal``, ``spatial`` residual arrays.
    """
    h, w = source.shape
    top, bottom = max(y0 - 1, 0), min(y1 + 1, h)
    values, valid = source.block(k, top, bottom)
    if fitted:
        ok, nonfinite, impossible = screen_observations(values, valid, scale,
                                                        negative_tolerance)
    else:
        ok = valid & np.isfinite(values)
        nonfinite = impossible = np.zeros_like(ok)
    inner = slice((y0 - top) * w, (y1 - top) * w)
    v, m = values[inner], ok[inner]
    n_obs, mean, cost_const = _constant_fit(v, m)
    bad = nonfinite[inner] | impossible[inner]
    first = None
    if bad.any():
        i, f = np.argwhere(bad)[0]
        first = (int(y0 * w + i), int(f))
    out = {"n_obs": n_obs.astype(np.int32), "mean": mean, "cost_const": cost_const,
           "frames_valid": m.any(axis=0), "nonfinite": int(nonfinite[inner].sum()),
           "impossible": int(impossible[inner].sum()), "first": first,
           "temporal": None, "spatial": None}
    if fitted and v.shape[1] >= 3:
        rows = np.asarray(temporal_pixels, np.int64) - y0 * w
        out["temporal"] = _temporal_residuals(v[rows], m[rows], times)
    if fitted and h >= 3 and w >= 3:
        out["spatial"] = _spatial_residuals(values, ok, (h, w), top, y0, y1, spatial_stride)
    return out


#: Per process and parameter, the screened bands the coherence passes work on: each
#: pass reads every band again, and reading and screening cost a fifth of a pass.
#: ``{k: {"key": (scale, tolerance), "source": ..., "bands": {...}, "nbytes": ...}}``,
#: the parameters fitted at once (:data:`PARAMETER_THREADS`) at most.
_SCREENED: dict = {}

#: Most bytes :data:`_SCREENED` keeps per parameter (a sample too large for memory
#: stays out of core).
SCREENED_BYTES = 1 << 29

#: Parameters an in-memory fit works on at once: one's NumPy passes (a core) beside the
#: other's compiled kernels, which use every core (400x400x30: 3.8 -> 3.1 s).
PARAMETER_THREADS = 2


def _screened_block(source, k, y0, y1, scale, negative_tolerance, keep=True):
    """Rows ``y0:y1`` of parameter ``k`` screened: ``(values, weights, n_obs)``, ``(P, F)``
    float32 values and 0/1 weights and ``(P,)`` counts; kept in :data:`_SCREENED` when
    ``keep`` (the coherence passes read them again)."""
    key = (scale, negative_tolerance)
    cache = _SCREENED.get(k)
    if cache is None or cache["key"] != key or cache["source"] is not source:
        _SCREENED.pop(k, None)
        while len(_SCREENED) >= PARAMETER_THREADS:  # a parameter another left behind
            _SCREENED.pop(next(iter(_SCREENED)), None)
        cache = _SCREENED[k] = {"key": key, "source": source, "bands": {}, "nbytes": 0}
    bands = cache["bands"]
    if (y0, y1) in bands:
        return bands[(y0, y1)]
    values, valid = source.block(k, y0, y1)
    ok, _, _ = screen_observations(values, valid, scale, negative_tolerance)
    entry = (values, ok.astype(np.float32), ok.sum(axis=1))
    size = sum(a.nbytes for a in entry)
    if keep and cache["nbytes"] + size <= SCREENED_BYTES:
        bands[(y0, y1)] = entry
        cache["nbytes"] += size
    return entry


def forget_screened(k: int | None = None) -> None:
    """Drop the screened bands kept for the coherence passes: parameter ``k``'s, or all."""
    if k is None:
        _SCREENED.clear()
    else:
        _SCREENED.pop(k, None)


def solve_band(source, k, y0, y1, times, scale, phi, settings, noise_var, span, options,
               neutral_only=False, constant=None, tick=None) -> dict:
    """Second pass over rows ``y0:y1`` of parameter ``k``: Eq. 6 with ``phi`` fixed,
    what the data determines, the neutral solution where nothing changes (a task
    of the tiled fit).

    ``settings``: :func:`full_resolution_settings`; ``span``: the length of J.
    ``neutral_only``: R = 1, O = 0 everywhere (two distinct frame times).
    ``constant``: the band's ``(n_obs, cost_const)`` from :func:`screen_band`, which
    the change test weighs Eq. 6 against (computed here without it).
    ``tick(n)`` is told of every finished chunk of pixels.

    Returns
    -------
    dict of ``(P,)`` arrays: ``A, D, cost`` and, unless ``neutral_only``,
    ``R, O`` (float64), ``confidence``, ``identifiable``, ``significant``.
    """
    values, weights, _ = _screened_block(source, k, y0, y1, scale, options.negative_tolerance,
                                         keep=bool(options.coherence) and not neutral_only)
    if neutral_only:
        A, D, cost = _neutral_solution(times, values, weights, phi)
        if tick:
            tick(values.shape[0])
        return {"A": A, "D": D, "cost": cost}
    n_pix = values.shape[0]
    out = {key: np.empty(n_pix) for key in ("A", "D", "R", "O", "cost", "var_logR", "var_O")}
    for start in range(0, n_pix, options.chunk_pixels):
        sl = slice(start, min(start + options.chunk_pixels, n_pix))
        res = solve_eq6(times, values[sl], weights[sl], phi, **settings)
        for key in out:
            out[key][sl] = getattr(res, key)
        if tick:
            tick(sl.stop - sl.start)
    n_obs, cost_const = (constant if constant is not None
                         else _constant_fit(values, weights > 0)[::2])
    significant, identifiable, confidence = _assess(SimpleNamespace(**out), cost_const, n_obs,
                                                    noise_var, span, options)
    neutral = (n_obs >= 2) & ~significant
    if neutral.any():
        nA, nD, ncost = _neutral_solution(times, values[neutral], weights[neutral], phi)
        out["A"][neutral], out["D"][neutral], out["cost"][neutral] = nA, nD, ncost
        out["R"][neutral], out["O"][neutral] = 1.0, 0.0
    del out["var_logR"], out["var_O"]
    out.update(confidence=confidence.astype(np.float32), identifiable=identifiable,
               significant=significant)
    return out


def cohere_band(source, k, y0, y1, times, scale, phi, settings, noise_var, span, options,
                reference, select, significant, cost_const, prior_weights, tick=None) -> dict:
    """A pass of the spatial-coherence step over rows ``y0:y1`` of parameter ``k`` (a
    task of the tiled fit; :mod:`pipeline.fit.coherence`): the coherent candidate of
    every selected pixel, for the caller to weigh against its current solution.

    ``reference``: the neighbours' ``(R, O)`` per pixel of the band; ``select``:
    the pixels to re-solve; ``significant``: their current significance;
    ``cost_const``: their residual of a constant (:func:`_constant_fit`).

    Returns
    -------
    dict of arrays over the selected pixels: ``index`` (in the band), ``A, D, R, O,
    cost``, ``significant``, ``identifiable``, ``confidence``.
    """
    values, weights, n_obs = _screened_block(source, k, y0, y1, scale,
                                             options.negative_tolerance)
    ref_R, ref_O = reference
    index = np.flatnonzero(select & (n_obs >= 2))
    out = {"index": index, **{key: np.empty(index.size) for key in ("A", "D", "R", "O",
                                                                     "cost")},
           "significant": np.zeros(index.size, bool), "identifiable": np.zeros(index.size, bool),
           "confidence": np.zeros(index.size, np.float32)}
    moving = significant[index]
    # Unidentifiable R and O (no significant change): the neighbours', which interpolate.
    flat = index[~moving]
    if flat.size:
        A, D, cost = fixed_time_solution(times, values[flat], weights[flat], phi, ref_R[flat],
                                         ref_O[flat])
        for key, v in (("A", A), ("D", D), ("cost", cost), ("R", ref_R[flat]),
                       ("O", ref_O[flat])):
            out[key][~moving] = v
    rows = np.flatnonzero(moving)
    for start in range(0, rows.size, options.chunk_pixels):
        part = rows[start:start + options.chunk_pixels]
        idx = index[part]
        res = resolve(times, values[idx], weights[idx], phi, ref_R[idx], ref_O[idx],
                      prior_weights, settings)
        sig, ident, conf = _assess(res, cost_const[idx], n_obs[idx], noise_var, span, options)
        for key, v in (("A", res.A), ("D", res.D), ("R", res.R), ("O", res.O),
                       ("cost", res.cost), ("significant", sig), ("identifiable", ident),
                       ("confidence", conf)):
            out[key][part] = v
    if tick:
        tick(int(index.size))
    return out


def _gather(results: list[dict], key: str) -> np.ndarray:
    return np.concatenate([r[key] for r in results])


# ------------------------------------------------------------------ assembling a parameter
def _neutral_solution(times, values, weights, phi):
    """A, D and residual for R = 1, O = 0 (closed form, every pixel at once)."""
    ones = np.ones(values.shape[0])
    return fixed_time_solution(times, values, weights, phi, ones, ones - 1.0)


def _fill_from_nearest(maps: list[np.ndarray], valid: np.ndarray, shape) -> None:
    """Give pixels without data the factors of the nearest valid pixel, in place."""
    if valid.all() or not valid.any():  # nothing to fill, or nothing to fill from
        return
    src = nearest_valid(valid.reshape(shape))
    for m in maps:
        m[:] = m[src]


def _flat_factors(mean, n_obs, shape) -> _Factors:
    valid = n_obs >= 1
    c = float(mean[valid].mean())
    D = mean - c
    zeros = np.zeros(mean.shape[0])
    _fill_from_nearest([D], valid, shape)
    return _Factors(np.ones_like(D), D, np.ones_like(D), zeros.copy(),
                    PhiCurve((0.0, 1.0), [c, c]), zeros.copy(), valid, np.zeros_like(valid))


def _flat_result(report, mean, n_obs, cost_const, sigma, shape):
    """Flat factors of a parameter that does not change, with its report filled in."""
    factors = _flat_factors(mean, n_obs, shape)
    report.flat = True
    report.pixels_valid = int(factors.valid.sum())
    report.pixels_filled = mean.shape[0] - report.pixels_valid
    _residual_statistics(report, cost_const, n_obs, 1, sigma)
    report.rms_before_coherence = report.rms
    return factors, report


def _residual_statistics(report, cost, n_obs, free, sigma) -> None:
    """``report.rms``, the RMS residual per observation, and ``report.rms_over_noise``,
    the residual per degree of freedom over the noise, ``sqrt(sum cost / sum(n_obs -
    free)) / sigma``: 1 when the model explains the data down to the noise, whatever
    the number of frames (the raw RMS of a 12-frame fit with 4 factors per pixel is
    ``sqrt(8 / 12) = 0.82`` of the noise). ``free``: fitted factors per pixel."""
    total = float(cost.sum())
    report.rms = float(np.sqrt(total / max(int(n_obs.sum()), 1)))
    dof = int(np.maximum(n_obs - free, 0).sum())
    report.rms_over_noise = float(np.sqrt(total / max(dof, 1)) / sigma) if sigma > 0 else 0.0


def _two_frame_result(report, A, D, cost, n_obs, phi, shape) -> _Factors:
    """Two distinct frame times: interpolate between them (the paper's R = 1, O = 0 case).

    Two observations per pixel cannot separate A, D, R and O, and the subset
    iteration would settle on arbitrary rates (and a J a hair wide). With R = 1,
    O = 0 and phi linear over [0, 1] (``A, D, cost`` from :func:`solve_band`
    with ``neutral_only``), each pixel's two frames are reproduced exactly and
    the model interpolates between them, clamped outside.
    """
    valid = n_obs >= 2
    R, O = np.ones_like(A), np.zeros_like(A)
    _fill_from_nearest([A, D], valid, shape)
    (A, D, R, O), gauge = normalize_factors(A, D, R, O, valid)
    _residual_statistics(report, cost, n_obs, 2, report.noise_sigma)
    report.rms_before_coherence = report.rms
    report.pixels_valid = int(valid.sum())
    report.pixels_filled = int(valid.size - valid.sum())
    phi = phi.reparametrized(*gauge)
    report.domain = phi.domain
    zeros = np.zeros(A.shape)
    return _Factors(A, D, R, O, phi, zeros, valid, zeros.astype(bool))


def fit_parameter(
    k: int,
    times: np.ndarray,
    source,
    options: FitOptions,
    run=run_in_process,
    progress: Callable[[int], None] | None = None,
    measured_sigma: float | None = None,
) -> tuple[_Factors, ParameterReport]:
    """Fit the STAF factors of parameter ``k``, band by band.

    The per-pixel work (screening, statistics, noise residuals, Eq. 6, the
    masks) runs as band tasks through ``run``; the steps that need the whole
    image (noise level, the change test, the subset iteration, phi, filling,
    the gauge) run here on per-pixel maps and on the few pixels they read.
    Every image-wide statistic is defined on the whole image (sampled
    pixels by flat index, medians of all bands' residuals), so the result
    does not depend on the bands or on where they run.

    Parameters
    ----------
    times
        ``(F,)`` normalized frame times.
    source
        A tile source (:mod:`pipeline.fit.tiles`) of ``(H, W)`` pixels.
    run
        ``run(fn, calls, phase, tick, sizes)`` runs ``fn(*call)`` for every
        call and returns the results in order: here, or on a cluster
        (:class:`pipeline.fit.cluster.ClusterRunner`).
    progress
        Called with the number of pixels finished in the full-resolution step.
    measured_sigma
        The noise level of the observations where the capture measured it (the
        sensor model's, ``metadata["measurement_noise"]`` of a TSV-BRDF from
        ``staf fit brdf``): used instead of the model-free estimate from the
        data's residuals (:func:`noise_sigma`, an upper bound: signal that
        changes faster than the frames, or than the texels, counts as noise).
    """
    clock = time.perf_counter
    name = PARAMETER_NAMES[k]
    report = ParameterReport(name)
    t_start = clock()
    rng = np.random.default_rng(options.seed)
    shape = source.shape
    h, w = shape
    n_pix, n_frames = h * w, len(times)
    bands = tile_bands(shape, options.tile_pixels)
    sizes = [(y1 - y0) * w for y0, y1 in bands]
    sample = sample_pixels(n_pix, n_frames)
    sample_values, sample_valid = source.pixels(k, sample)
    scale = screening_scale(name, sample_values, sample_valid)
    # The temporal noise pixels are the generator's first draw, the subset its second.
    temporal = (np.sort(rng.choice(n_pix, size=min(n_pix, 20000), replace=False))
                if n_frames >= 3 else np.empty(0, np.int64))
    stats = run(screen_band, [
        (source, k, y0, y1, times, scale, options.negative_tolerance,
         temporal[(temporal >= y0 * w) & (temporal < y1 * w)], _spatial_stride(shape, n_frames))
        for y0, y1 in bands], f"{name}-screen")
    n_obs, mean, cost_const = (_gather(stats, key) for key in ("n_obs", "mean", "cost_const"))
    report.excluded_nonfinite = sum(s["nonfinite"] for s in stats)
    report.excluded_impossible = sum(s["impossible"] for s in stats)
    first = next((s["first"] for s in stats if s["first"] is not None), None)
    if first is not None:
        y, x = divmod(first[0], w)
        report.first_excluded = f"pixel ({x}, {y}) frame {first[1]}"
    if not (n_obs >= 1).any():
        raise FitError(f"parameter {name}: no valid observation in any pixel or frame")
    frames_valid = np.logical_or.reduce([s["frames_valid"] for s in stats])
    if np.unique(times[frames_valid]).size < 2:
        raise FitError(f"parameter {name}: valid observations exist at only one time; "
                       "a time-varying model needs at least two distinct frame times")
    residuals = [[s[key] for s in stats if s[key] is not None] for key in ("temporal", "spatial")]
    report.noise_sigma_residuals = noise_sigma(*(np.concatenate(r) if r else None
                                                 for r in residuals))
    sigma = report.noise_sigma_residuals
    if measured_sigma is not None and np.isfinite(measured_sigma) and measured_sigma > 0:
        sigma, report.noise_source = float(measured_sigma), "measurement"
    scale_mean = float(np.percentile(np.abs(mean[n_obs > 0]), 99)) or 1.0
    noise_var = max(sigma, 1e-6 * scale_mean, 1e-12) ** 2
    report.noise_sigma = sigma
    report.noise_floor = float(np.sqrt(noise_var))  # sigma, floored for noise-free data
    dof = np.maximum(n_obs - 1, 1)
    threshold = _change_thresholds(n_frames)
    changing = (n_obs >= 2) & (cost_const / noise_var > threshold[dof])
    report.pixels_changing = int(changing.sum())
    report.n_observations = int(n_obs.sum())
    sample_ok, _, _ = screen_observations(sample_values, sample_valid, scale,
                                          options.negative_tolerance)
    value_range = data_range(sample_values, sample_ok)
    # A residual per observation this close to the noise needs no second start.
    good_fit = 1.2 * noise_var
    report.timings_s["prepare"] = clock() - t_start

    # The change test has a 1e-3 false-positive rate: a large image that does
    # not change still shows ~1e-3 of its pixels "changing".
    false_alarms = 1e-3 * int((n_obs >= 2).sum())
    if report.pixels_changing < max(3.0, 2.0 * false_alarms + 5.0 * np.sqrt(false_alarms)):
        if progress:
            progress(n_pix)
        return _flat_result(report, mean, n_obs, cost_const, sigma, shape)

    if np.unique(times[frames_valid]).size == 2:
        phi = PhiCurve((0.0, 1.0), [0.0, 1.0])
        parts = run(solve_band, [(source, k, y0, y1, times, scale, phi, {}, noise_var, 1.0,
                                  options, True) for y0, y1 in bands],
                    f"{name}-neutral", progress, sizes)
        A, D, cost = (_gather(parts, key) for key in ("A", "D", "cost"))
        return _two_frame_result(report, A, D, cost, n_obs, phi, shape), report

    # --- subset iteration (Eq. 4-8) -------------------------------------
    t0 = clock()
    min_obs = 3 if n_frames >= 3 else 2
    pool = np.flatnonzero(changing & (n_obs >= min_obs))
    if pool.size < 3:
        pool = np.flatnonzero(changing)
    subset = np.sort(rng.choice(pool, size=min(options.subset_size, pool.size), replace=False))
    report.subset_pixels = int(subset.size)
    sv, s_valid = source.pixels(k, subset)
    sw = screen_observations(sv, s_valid, scale, options.negative_tolerance)[0].astype(np.float32)
    tau = np.linspace(0.0, 1.0, 101)
    bandwidth = options.bandwidth or default_bandwidth(times)
    curves = smooth_curves(sv, sw, times, tau, bandwidth)
    m = subset.size
    A, D, R, O = np.ones(m), np.zeros(m), np.ones(m), np.zeros(m)
    reliable = np.ones(m, bool)
    # The first phi averages the curves as they are (R = 1, O = 0). A population of
    # pixels that step within a frame interval (a tenth of the subset or more; a few
    # barely move the mean) would put its step, at its own time, into that average: a
    # step plus a slope, which the later iterations do not undo.
    step_like = _step_like(sv, sw, times)
    gradual = ~step_like
    if not (step_like.sum() >= 0.1 * m and gradual.sum() >= max(2, m // 4)):
        gradual = reliable
    aligned = gradual
    # The subset iteration keeps to ordinary starts: a pixel jumping to a
    # 100x rate while phi is still blurred would stretch J (Eq. 3) for all.
    # At least one iteration: phi needs the aligned factors of one Eq. 6 pass.
    max_iterations = max(options.iterations, options.max_iterations, 1)
    best = None  # (index, A, D, R, O, aligned) of the lowest subset RMS
    for it in range(max_iterations):
        if it >= options.iterations:
            # Past the paper's count, go on only while the subset RMS still drops.
            if len(report.trace) >= 2:
                (_, prev), (_, last) = report.trace[-2], report.trace[-1]
                if not last < (1.0 - options.convergence) * prev:
                    break
        domain = _domain(R[aligned], O[aligned])
        # Step 1 (Eq. 5) from the aligned pixels only: a misaligned step would
        # put its jump into phi wherever its arbitrary offset lands.
        phi = phi_from_curves(curves[aligned], tau, A[aligned], D[aligned], R[aligned],
                              O[aligned], domain)
        res = solve_eq6(times, sv, sw, phi, max_iter=options.solver_iterations,
                        grid=options.grid, starts=options.starts, good_fit=good_fit,
                        init=(R, O) if it else None, extreme_starts=False)
        reliable, aligned = _subset_masks(res, n_obs[subset], noise_var, domain, times, options)
        # Nor do they align phi later: their rate has no upper bound, and as J grows with
        # it, more of their frames fall inside J and pass for informative.
        if (aligned & gradual).sum() >= 2:
            aligned = aligned & gradual
        if reliable.sum() < 2:
            # The change test passed pixels no curve explains better than their mean (a
            # change well below the noise, or chance): nothing here can be told from
            # noise, so the parameter is left flat, as one that does not change.
            if progress:
                progress(n_pix)
            return _flat_result(report, mean, n_obs, cost_const, sigma, shape)
        (A, D, R, O), _ = normalize_factors(res.A, res.D, res.R, res.O, aligned)
        rms = float(np.sqrt(res.cost.sum() / max(res.n_obs.sum(), 1)))
        if best is None or rms < report.trace[best[0]][1]:
            best = (it, A, D, R, O, aligned)
        report.trace.append((clock() - t0, rms))
    report.timings_s["subset_iteration"] = clock() - t0

    # --- smooth phi over the whole J -------------------------------------
    t0 = clock()
    phi, report.phi_smoothing, domain = _smooth_phi(times, sv, sw, A, D, R, O, aligned,
                                                    noise_var, options)
    report.iterate = len(report.trace) - 1
    if best is not None and report.trace[best[0]][1] < (
            1.0 - options.convergence) * report.trace[-1][1]:
        # The two steps need not lower the residual at every turn (Eq. 5's phi is not
        # the observations' least-squares one, and the aligned pixels change): with few
        # frames the subset RMS wanders, and an earlier iterate may have been better
        # (by more than the convergence test's margin). Each is judged by what the fit
        # goes on with, its smooth phi.
        candidates = [(phi, report.phi_smoothing, domain, A, D, R, O, aligned),
                      (*_smooth_phi(times, sv, sw, *best[1:], noise_var, options), *best[1:])]
        costs = [solve_eq6(times, sv, sw, c[0], max_iter=options.solver_iterations,
                           grid=options.grid, starts=options.starts, good_fit=good_fit,
                           init=(c[5], c[6]), extreme_starts=False).cost.sum()
                 for c in candidates]
        if costs[1] < costs[0]:
            phi, report.phi_smoothing, domain, A, D, R, O, aligned = candidates[1]
            report.iterate = best[0]
    report.timings_s["phi_fit"] = clock() - t0
    settings = full_resolution_settings(phi, options, value_range, noise_var)

    # --- Eq. 6 at full resolution, and what the data determines ---------
    t0 = clock()
    span = domain[1] - domain[0]
    parts = run(solve_band, [(source, k, y0, y1, times, scale, phi, settings, noise_var, span,
                              options, False, (n_obs[y0 * w:y1 * w], cost_const[y0 * w:y1 * w]))
                             for y0, y1 in bands], f"{name}-solve", progress, sizes)
    report.timings_s["full_resolution"] = clock() - t0
    t0 = clock()
    significant = _gather(parts, "significant")
    if not significant.any():
        # The change test let a few noise pixels through; the model finds none.
        report.timings_s["masks"] = clock() - t0
        return _flat_result(report, mean, n_obs, cost_const, sigma, shape)
    valid_px = n_obs >= 2
    state = {key: _gather(parts, key).copy() for key in ("A", "D", "R", "O", "cost",
                                                         "significant", "identifiable",
                                                         "confidence")}
    del parts
    report.rms_before_coherence = float(np.sqrt(state["cost"][valid_px].sum()
                                                / max(int(n_obs[valid_px].sum()), 1)))
    cohered = np.zeros(n_pix, bool)
    if options.coherence:
        t0 = clock()
        state, cohered = _cohere(state, cost_const, k, times, source, scale, phi, settings,
                                 noise_var, span, valid_px, shape, bands, options, run, name,
                                 coherence_budget(options, n_obs[valid_px]))
        report.pixels_cohered = int(cohered.sum())
        report.timings_s["coherence"] = clock() - t0
        t0 = clock()
    cost = state["cost"]
    # A pixel the coherence step moved takes its rate and offset from its neighbours:
    # two factors fitted to its own data, as the step's budget counts it.
    free = np.where(state["significant"] & ~cohered, 4, 2)
    _residual_statistics(report, cost[valid_px], n_obs[valid_px], free[valid_px], sigma)
    maps = [state[key] for key in ("A", "D", "R", "O")]
    confidence = state["confidence"]
    # R and O are a region's: a pixel is identifiable inside a 3x3 block whose pixels
    # all pass their tests (a morphological opening). Where the data do not determine
    # them, a few pixels pass by chance, scattered or in small clusters (neighbours see
    # much the same data), and their extrapolations follow an arbitrary rate.
    core = box3_count(state["identifiable"].reshape(shape)) == 9
    identifiable = state["identifiable"] & (box3_count(core) > 0).reshape(-1)
    significant = state["significant"]
    _fill_from_nearest(maps, valid_px, shape)
    (A, D, R, O), gauge = normalize_factors(*maps, valid_px)
    phi = _reached(phi.reparametrized(*gauge), R[valid_px], O[valid_px])
    j0, j1 = phi.domain
    tol = 0.01 * (j1 - j0)
    report.domain = phi.domain
    report.pixels_clamped = int((valid_px & significant & ((-O < j0 - tol) | (R - O > j1 + tol))
                                 ).sum())
    report.pixels_valid = int(valid_px.sum())
    report.pixels_filled = int(n_pix - valid_px.sum())
    report.pixels_identifiable = int(identifiable.sum())
    report.timings_s["masks"] = clock() - t0
    return _Factors(A, D, R, O, phi, confidence, valid_px, identifiable), report


def coherence_budget(options: FitOptions, n_obs: np.ndarray) -> float:
    """How much the coherence step may raise a parameter's RMS residual (relative).

    A pixel that takes its rate and offset from its neighbours keeps two of its four
    factors free: at the noise level its RMS residual over ``F`` observations rises
    from ``sigma sqrt((F - 4) / F)`` to ``sigma sqrt((F - 2) / F)``, a factor
    ``sqrt((F - 2) / (F - 4))`` (1.04 at 30 frames, 1.09 at 15, 1.15 at 10, 1.41 at 6).
    The budget is that, with ``F`` the median observations per pixel, or
    ``options.coherence_rms_budget`` where that is more (or where four factors fit
    every pixel exactly, ``F <= 4``).
    """
    frames = float(np.median(n_obs)) if n_obs.size else 0.0
    if frames <= 4:
        return options.coherence_rms_budget
    return max(options.coherence_rms_budget, float(np.sqrt((frames - 2) / (frames - 4))) - 1)


def _cohere(state, cost_const, k, times, source, scale, phi, settings, noise_var, span,
            valid_px, shape, bands, options, run, name,
            rms_budget: float) -> tuple[dict, np.ndarray]:
    """The spatial-coherence passes (:mod:`pipeline.fit.coherence`) over the bands, and
    the mask of pixels whose solution they replaced.

    The candidates that do not raise a pixel's residual are taken; the others in
    order of what they cost, while the parameter's total residual stays within
    ``(1 + rms_budget)^2`` of what it was before (the RMS within ``rms_budget``,
    :func:`coherence_budget`).
    """
    w = shape[1]
    budget = ((1.0 + rms_budget) ** 2 - 1.0) * float(state["cost"][valid_px].sum())
    prior = (options.coherence_weight * noise_var / options.coherence_rate_scale**2,
             options.coherence_weight * noise_var / (options.coherence_offset_scale * span)**2)
    cohered = np.zeros(valid_px.shape, bool)

    def take_coherent(select, ref_u, ref_o, phase, prior=prior, groups=None):
        """Re-solve ``select`` towards the reference and take what the budget allows
        (``groups``: per pixel a label; a group is taken whole or not at all)."""
        nonlocal budget
        ref = (np.exp(ref_u), ref_o)
        parts = run(cohere_band, [
            (source, k, y0, y1, times, scale, phi, settings, noise_var, span, options,
             tuple(r[y0 * w:y1 * w] for r in ref), select[y0 * w:y1 * w],
             state["significant"][y0 * w:y1 * w], cost_const[y0 * w:y1 * w], prior)
            for y0, y1 in bands],
            f"{name}-{phase}")
        index = np.concatenate([p["index"] + y0 * w for p, (y0, _) in zip(parts, bands,
                                                                          strict=True)])
        cand = {key: _gather(parts, key) for key in parts[0] if key != "index"}
        delta = cand["cost"] - state["cost"][index]
        if groups is None:
            order = np.argsort(delta, kind="stable")
            spent = np.cumsum(np.maximum(delta[order], 0.0))
            take = order[(delta[order] <= 0) | (spent <= budget)]
            budget -= float(np.maximum(delta[take], 0.0).sum())
        else:
            # A group the data cannot tell from its other branch (its residual within
            # half a noise variance per pixel), cheapest first, within the budget; one the
            # data puts on its own branch (a real front) stays.
            label, member = np.unique(groups[index], return_inverse=True)
            total = np.bincount(member, weights=delta, minlength=label.size)
            size = np.bincount(member, minlength=label.size)
            order = np.argsort(total, kind="stable")
            order = order[total[order] <= 0.5 * noise_var * size[order]]
            spent = np.cumsum(np.maximum(total[order], 0.0))
            chosen = np.zeros(label.size, bool)
            chosen[order[(total[order] <= 0) | (spent <= budget)]] = True
            take = np.flatnonzero(chosen[member])
            budget -= float(np.maximum(total[chosen], 0.0).sum())
        for key, v in cand.items():
            state[key][index[take]] = v[take]
        cohered[index[take]] = True

    if options.coherence:
        # First, regions too large for the neighbours to pull over (a patch of the sample on
        # the other side of a bump of phi): towards the largest region across the seams.
        select, ref_u, ref_o, region = minority_regions(
            np.log(state["R"]), state["O"], valid_px & state["significant"], shape,
            SEAM_SCALES[0] * options.coherence_rate_scale,
            SEAM_SCALES[1] * options.coherence_offset_scale * span)
        if select.any():
            # The nearest pixel across the seam says which branch, not where on it: a prior
            # a hundred times weaker lets the region follow its own data there.
            take_coherent(select, ref_u, ref_o, "regions",
                          prior=tuple(0.01 * p for p in prior), groups=region)
    for it in range(options.coherence):
        u = np.log(state["R"])
        ref_u, ref_o = reference_fields(u, state["O"], state["significant"], shape,
                                        robust=it == 0)
        # Only pixels that disagree with their neighbours by more than a scale.
        select = valid_px & ((np.abs(u - ref_u) > options.coherence_rate_scale) |
                             (np.abs(state["O"] - ref_o) >
                              options.coherence_offset_scale * span))
        if not select.any():
            break
        take_coherent(select, ref_u, ref_o, f"cohere{it}")
    return state, cohered


def _smooth_phi(times, sv, sw, A, D, R, O, aligned, noise_var, options):
    """phi as a smooth curve over J (Eq. 3 of the aligned pixels) fitted to the aligned
    subset pixels' discrete observations, with one robust pass; ``(phi, smoothing,
    domain)``."""
    domain = _domain(R[aligned], O[aligned])
    s_eff = R[aligned, None] * times[None, :] - O[aligned, None]
    a = A[aligned, None]
    target = (sv[aligned] - D[aligned, None]) / a
    # Observations of trimmed pixels outside J would pile up on its ends.
    wt = sw[aligned] * a**2 * ((s_eff >= domain[0]) & (s_eff <= domain[1]))
    phi, smoothing = fit_smooth_phi(s_eff.ravel(), target.ravel(), wt.ravel(), domain,
                                    n_segments=options.phi_segments,
                                    n_samples=options.phi_samples)
    # One robust pass: pixels the smooth curve does not explain (a misaligned
    # step, an outlier) are left out and phi is fitted again without them.
    with np.errstate(invalid="ignore"):  # invalid entries may hold NaN; their weight is 0
        sq = np.where(wt > 0, wt * (target - phi(s_eff)) ** 2, 0.0)
    resid = np.sqrt(sq.sum(1) / np.maximum(sw[aligned].sum(1), 1))
    outlier = resid > max(2.5 * np.sqrt(noise_var), 3.0 * float(np.median(resid)))
    if outlier.any() and (~outlier).sum() >= 2:
        wt[outlier] = 0.0
        phi, smoothing = fit_smooth_phi(s_eff.ravel(), target.ravel(), wt.ravel(), domain,
                                        n_segments=options.phi_segments,
                                        n_samples=options.phi_samples)
    return phi, smoothing, domain


def _assess(res, cost_const, n_obs, noise_var, span, options):
    """Per-pixel significance, identifiability of R and O, and confidence.

    A pixel changes significantly when the model explains more than
    ``options.significance`` noise variances beyond a constant. Standard
    errors of log R and O come from the Gauss-Newton covariance scaled by
    the larger of the pixel's residual variance and the noise variance.
    """
    significant = (n_obs >= 2) & ((cost_const - res.cost) > options.significance * noise_var)
    resid_var = np.where(n_obs > 4, res.cost / np.maximum(n_obs - 4, 1), noise_var)
    s2 = np.maximum(resid_var, noise_var)
    with np.errstate(invalid="ignore", over="ignore"):
        z_rate = np.sqrt(res.var_logR * s2) / options.rate_tolerance
        z_off = np.sqrt(res.var_O * s2) / (options.offset_tolerance * span)
        confidence = np.where(significant, np.exp(-0.5 * (z_rate**2 + z_off**2)), 0.0)
    confidence = np.nan_to_num(confidence, nan=0.0)
    identifiable = significant & (z_rate <= 1.0) & (z_off <= 1.0)
    return significant, identifiable, confidence


def _step_like(values: np.ndarray, weights: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Pixels whose largest change between consecutive observations (in time order) is
    more than half their range, and three times what the same range spread evenly over
    their observations would give: a step within one frame interval (with few frames,
    every curve is made of a few large changes).

    ``values, weights``: ``(n, F)`` observations and 0/1 weights (values where the
    weight is 0 are not read); ``times``: ``(F,)``. Returns ``(n,)`` bool (False for a
    pixel with fewer than two observations).
    """
    order = np.argsort(times, kind="stable")
    ok = weights[:, order] > 0
    v = np.where(ok, values[:, order], np.nan)
    # Each missing observation takes the last one before it, so a jump across a gap
    # counts once.
    last = np.maximum.accumulate(np.where(ok, np.arange(v.shape[1]), 0), axis=1)
    filled = np.take_along_axis(v, last, axis=1)
    jumps = np.abs(np.diff(filled, axis=1))
    with np.errstate(invalid="ignore"):
        largest = np.fmax.reduce(jumps, axis=1, initial=-np.inf)
        spread = np.fmax.reduce(v, axis=1, initial=-np.inf) - np.fmin.reduce(v, axis=1,
                                                                              initial=np.inf)
        even = spread / np.maximum(ok.sum(axis=1) - 1, 1)
        return (largest > 0.5 * spread) & (largest > 3.0 * even)


def _subset_masks(res, n_obs, noise_var, domain, times, options):
    """Subset pixels that change significantly, and those that align phi.

    J (Eq. 3), the gauge (Eq. 7-8) and the fit of phi use the pixels whose
    R and O the data pins down and that spend several frames inside J (when
    there are enough of them). The others - steps inside a frame interval,
    pixels on a flat stretch, pixels that race through J within a frame or
    two - sit at arbitrary effective times: they would blur phi and, with
    arbitrary large rates, stretch J until the informative part of phi gets
    few samples. They still evaluate correctly with effective time clamped.
    """
    significant, identifiable, _ = _assess(res, res.cost_const, n_obs, noise_var,
                                           domain[1] - domain[0], options)
    tp = res.R[:, None] * times[None, :] - res.O[:, None]
    inside = ((tp > domain[0]) & (tp < domain[1])).sum(axis=1)
    informative = identifiable & (inside >= np.maximum(3, 0.2 * n_obs))
    enough = informative.sum() >= max(2, significant.sum() // 4)
    return significant, informative if enough else significant


def data_range(values: np.ndarray, valid: np.ndarray) -> float:
    """0.1 to 99.9 percentile range of the valid observations (a subsample suffices)."""
    v = values[valid]
    if v.size == 0:
        return 0.0
    lo, hi = np.percentile(v[:: max(1, v.size // 200000)], [0.1, 99.9])
    return float(hi - lo)


def full_resolution_settings(phi: PhiCurve, options: FitOptions, value_range: float,
                             noise_var: float) -> dict:
    """Keywords of the full-resolution ``solve_eq6`` call of ``fit_staf``.

    ``good_fit``: a residual per observation this close to the noise needs no
    second start; ``a_max``: see ``FitOptions.amplitude_bound``; with the coherence
    step, ``rel_tol``: its re-solves' (:data:`~pipeline.fit.coherence.RESOLVE_TOLERANCE`).
    """
    settings = {"max_iter": options.solver_iterations, "grid": options.grid,
                "starts": options.starts, "good_fit": 1.2 * noise_var,
                "a_max": _amplitude_bound(value_range, phi, options)}
    if options.coherence:
        settings["rel_tol"] = RESOLVE_TOLERANCE
    return settings


def _amplitude_bound(data_range: float, phi: PhiCurve, options: FitOptions) -> float:
    """Largest |A| whose change over all of J stays within the bound on the data's range."""
    phi_range = float(np.ptp(phi.samples))
    if not phi_range > 0 or not data_range > 0:
        return np.inf
    return options.amplitude_bound * data_range / phi_range


def _reached(phi: PhiCurve, R: np.ndarray, O: np.ndarray) -> PhiCurve:
    """``phi`` over the part of its J that the pixels' final effective times ``[-O, R - O]``
    reach (Eq. 3 again, now that every pixel is solved).

    J was chosen from the subset before the full-resolution solve moved its pixels; an
    end no pixel reaches holds only what the spline made of no data (its end slope,
    carried on), and every extrapolation past the pixels' range would be clamped to it.
    """
    j0, j1 = phi.domain
    low, high = max(j0, float(np.min(-O))), min(j1, float(np.max(R - O)))
    if (low, high) == (j0, j1) or not high - low > 1e-6 * (j1 - j0):
        return phi
    return phi.resampled((low, high))


def _domain(R: np.ndarray, O: np.ndarray, trim: float = 0.005) -> tuple[float, float]:
    """Eq. 3: the union of per-pixel effective-time ranges [-O, R - O].

    The outermost ``trim`` fraction of pixels at each end is left out: a
    min/max over noisy per-pixel fits is decided by its worst pixel. Pixels
    beyond J evaluate with clamped effective time, as Eq. 3 prescribes.
    """
    j0 = float(np.quantile(-O, trim))
    j1 = float(np.quantile(R - O, 1 - trim))
    if not j1 - j0 > 1e-6:
        j0, j1 = j0 - 0.5, j1 + 0.5
    return j0, j1


def fit_staf(
    tsv: TsvBrdf | TsvHeader,
    options: FitOptions | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    *,
    client=None,
    parts_dir=None,
) -> tuple[StafModel, FitReport]:
    """Fit the STAF model of every parameter of a TSV-BRDF stack.

    Parameters
    ----------
    tsv
        The input stack.
    options
        Fit settings; defaults follow the paper where it gives them.
    progress
        Optional ``progress(parameter, pixels_done, pixels_total)`` callback.
    client, parts_dir
        A ``distributed.Client``: the bands of pixels are fitted as tasks on
        its workers (:mod:`pipeline.fit.cluster`), which read the TSV-BRDF
        folder (``tsv.path``) themselves; the client needs no frames
        (``TsvBrdf.read_header`` will do). Same result. Finished bands in
        ``parts_dir`` are not redone (default: a temporary folder, removed
        afterwards); the workers and the client must all see it. A
        :class:`~pipeline.core.tsv.TsvHeader` without a client is fitted
        in-process the same way, band by band from the folder: no process
        holds the whole stack.

    Returns
    -------
    (model, report)

    Raises
    ------
    FitError
        When a parameter cannot be fitted (no valid data, a single distinct
        frame time); the message names the parameter.
    """
    options = options or FitOptions()
    start = time.perf_counter()
    times = np.asarray(tsv.time.times, np.float64)
    # The hot loops run in the compiled kernels' own threads; BLAS is left with
    # small products (2x2 to 150x150 systems, one GEMM per chunk), where
    # multi-threaded OpenBLAS spends its time waking threads (30x slower
    # measured on this project's 2-core machines).
    if client is None and isinstance(tsv, TsvBrdf):
        bands = contextlib.nullcontext((MemoryTiles(tsv), run_in_process))
    else:
        from .cluster import staged_tiles

        bands = staged_tiles(tsv, options, parts_dir, client)
    measured = measured_noise(tsv.metadata)
    if progress is not None:
        progress = _serialized(progress)
    with threadpool_limits(limits=1, user_api="blas"), bands as (source, run), \
            interrupts.thread_pool(PARAMETER_THREADS if run is run_in_process else 1,
                                   thread_name_prefix="staf-parameter") as parameters:
        # Parameters are independent (each its own generator, bands and cache): fitted
        # side by side in memory, in order on a cluster (its workers are the parallelism).
        return _assemble(tsv, options, parameters.map(
            lambda k: fit_one_parameter(source, times, k, options, run, progress,
                                        measured.get(PARAMETER_NAMES[k])),
            range(N_PARAMETERS)), start)


def _serialized(progress):
    """``progress`` called by one thread at a time (the parameters' threads share it)."""
    lock = threading.Lock()

    def call(*args):
        with lock:
            progress(*args)

    return call


def compile_kernels() -> float:
    """Compile the BRDF fit's numba kernels into numba's cache (once per machine and
    version: ``make setup`` and ``staf compile-kernels`` run it), so that the first
    real fit does not pay the compilation (~6 s on a 2-core machine), and check the
    STAF fit's, which are compiled with the package (:mod:`pipeline.core.eq6`), on a
    small synthetic stack. Returns the seconds it took (about 2 when the cache was
    already there)."""
    from ..core.synthetic import synthesize
    from .brdf_fit import compile_kernels as compile_brdf_kernels

    start = time.perf_counter()
    fit_staf(synthesize("rusting", (24, 24), 12, seed=0).tsv)
    compile_brdf_kernels()
    return time.perf_counter() - start


def measured_noise(metadata: dict) -> dict[str, float]:
    """Per parameter, the noise level a TSV-BRDF's capture measured (its
    ``metadata["measurement_noise"]["sigma"]``, written by ``staf fit brdf``); empty
    without one."""
    sigma = (metadata.get("measurement_noise") or {}).get("sigma") or {}
    if not isinstance(sigma, dict):
        raise InputError(f"TSV-BRDF metadata: measurement_noise.sigma must map parameter "
                         f"names to numbers, got {sigma!r}")
    out = {}
    for name, value in sigma.items():
        if name not in PARAMETER_NAMES or not isinstance(value, int | float) \
                or not np.isfinite(value) or value <= 0:
            raise InputError(f"TSV-BRDF metadata: measurement_noise.sigma[{name!r}] = "
                             f"{value!r} is not a positive number of a parameter "
                             f"({', '.join(PARAMETER_NAMES)})")
        out[name] = float(value)
    return out


def fit_one_parameter(source, times, k: int, options: FitOptions, run=run_in_process,
                      progress=None, measured_sigma: float | None = None):
    """``(factors, report)`` of parameter ``k`` (flat when not among ``options.parameters``);
    ``measured_sigma``: see :func:`fit_parameter`."""
    h, w = source.shape
    n_pix = h * w
    name = PARAMETER_NAMES[k]
    done = [0]

    def tick(n):
        done[0] += n
        if progress:
            progress(name, done[0], n_pix)

    if name in options.parameters:
        try:
            return fit_parameter(k, times, source, options, run, tick, measured_sigma)
        finally:
            forget_screened(k)
    stats = run(screen_band, [(source, k, y0, y1, times, None, 0.0, (), 1, False)
                              for y0, y1 in tile_bands((h, w), options.tile_pixels)],
                f"{name}-flat")
    tick(n_pix)
    return _flat_factors(_gather(stats, "mean"), _gather(stats, "n_obs"), (h, w)), \
        ParameterReport(name, flat=True)


def _assemble(tsv, options, fitted, start):
    """The model of the parameters' ``(factors, report)`` pairs, taken one at a time so
    only one parameter's factors are held beside the model's maps."""
    h, w = tsv.shape
    # float32, as StafModel stores them: the same rounding, without a float64 twin.
    maps = {k: np.empty((h, w, N_PARAMETERS), np.float32) for k in ("A", "D", "R", "O")}
    confidence = np.zeros((h, w, N_PARAMETERS), np.float32)
    valid = np.zeros((h, w, N_PARAMETERS), bool)
    identifiable = np.zeros((h, w, N_PARAMETERS), bool)
    phis, reports = [], []
    for k, (f, rep) in enumerate(fitted):
        for key in maps:
            maps[key][..., k] = getattr(f, key).reshape(h, w)
        confidence[..., k] = f.confidence.reshape(h, w)
        valid[..., k] = f.valid.reshape(h, w)
        identifiable[..., k] = f.identifiable.reshape(h, w)
        phis.append(f.phi)
        reports.append(rep)
    model = StafModel(
        **maps, phi=tuple(phis), time=tsv.time, confidence=confidence, valid=valid,
        identifiable=identifiable,
        metadata={"source": tsv.metadata.get("source", "tsv"),
                  "process": tsv.metadata.get("process")},
    )
    # How often the model leaves the physical range, where renderers clamp it (Kd, Ks >= 0,
    # sigma > 0): at both ends of the capture and extrapolated a quarter beyond.
    for t in CLAMP_CHECK_TIMES:
        for rep, n in zip(reports, model.clamped(t), strict=True):
            rep.values_clamped[f"{t:g}"] = int(n)
    report = FitReport(reports, options, tsv.n_frames, h, w, time.perf_counter() - start)
    model.metadata["fit"] = {"rms": report.rms, "options": asdict(options)}
    return model, report
