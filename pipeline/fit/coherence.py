"""Spatially coherent factor maps: neighbouring texels on one branch of Eq. 6.

Every renderer interpolates the factor maps A, D, R, O between texel centres
before it evaluates ``A phi(R t - O) + D``. Eq. 6 solved pixel by pixel
leaves neighbours anywhere along the valleys of equivalent solutions (an
amplitude traded for an offset on a near-exponential stretch of phi, the
other side of a bump): each texel reproduces its data, the values between
them do not. This step makes (log R, O) coherent where the data allows it:

1. a reference field from the neighbours: first a 5x5 median (separable) of
   the pixels that change significantly (robust to a pixel on the wrong
   branch), then the mean of the four neighbours (the quadratic smoothness
   prior's fixed point);
2. every pixel that deviates from the reference by more than a scale (below)
   re-solved by Levenberg-Marquardt from the reference with a
   prior ``w_u (log R - log R_ref)^2 + w_o (O - O_ref)^2`` (A and D still
   eliminated exactly), the weights ``coherence_weight`` noise variances per
   ``coherence_rate_scale`` of log R and per ``coherence_offset_scale`` of
   |J| of O: where the data pins (R, O) down, a deviation from the neighbours
   costs far more than the prior, so it stays; along a flat direction the
   prior decides;
3. a coherent solution that fits no worse is taken; the others in order of
   what they cost, while the parameter's RMS residual stays within its budget
   of what it was (``staf_fit.coherence_budget``: ``coherence_rms_budget``, or
   what the noise alone costs a pixel whose rate and offset are given, where
   that is more: ``sqrt((F - 2) / (F - 4))`` with F frames, so the
   reconstruction error stays at the noise's; where four factors leave every
   pixel an exact fit, few are taken);
4. pixels that do not change significantly (A ~ 0: R and O unidentifiable)
   take the reference's R and O, with A and D fitted for them, instead of the
   neutral R = 1, O = 0 that would not interpolate with their neighbours;
5. regions on another branch too large for steps 1-3 (their inside agrees
   with itself, and a median at their edge sides with them) are found as the
   pieces the seams between neighbours (a jump of ``SEAM_SCALES`` times the
   scales) cut the changing pixels into: every piece but the largest is
   re-solved towards the largest one's nearest pixels, and taken whole where
   it fits no worse as a whole (then under the same budget): a piece that the
   data puts on its own branch stays there.

Cost: the passes re-solve 40-85% of the pixels of a near-exponential or
non-monotonic curve, each from next to its answer (:data:`RESOLVE_ITERATIONS`,
:data:`RESOLVE_TOLERANCE`); the full-resolution solve before them stops at
the same tolerance (``full_resolution_settings``), since the position along a
valley it would crawl to is what the passes decide.
"""

from __future__ import annotations

import numpy as np

from ..core.eq6 import solve_eq6
from .grid import median5, nearest_valid, neighbour_mean, regions


def reference_fields(u: np.ndarray, o: np.ndarray, use: np.ndarray, shape, *,
                     robust: bool) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel, the neighbours' consensus of log R and O (flat ``(P,)`` arrays).

    ``robust``: the 5x5 median, the pixels not in ``use`` first
    given their nearest used pixel's value (so they do not vote); else the mean
    of the four neighbours (edges replicated).
    """
    h, w = shape
    if robust:
        grid = use.reshape(h, w)
        source = nearest_valid(grid) if grid.any() and not grid.all() else np.arange(h * w)
        return tuple(median5(f[source].reshape(h, w)).reshape(-1) for f in (u, o))
    return tuple(neighbour_mean(f.reshape(h, w)).reshape(-1) for f in (u, o))


#: Levenberg-Marquardt iterations of a re-solve: it starts at its neighbours' solution,
#: and a candidate that has not converged there is one the budget weighs anyway (at
#: 400x400, 3 take the same pixels as 8 to within 0.1% and the same RMS to 1e-4).
RESOLVE_ITERATIONS = 3

#: A re-solve stops when a step gains less than this fraction of its residual: about
#: 1e-4 x F noise variances, far below the half noise variance the budget weighs.
RESOLVE_TOLERANCE = 1e-4

#: A jump between neighbours, in multiples of the coherence scales of log R and O, that
#: separates two regions (far above the neighbours' noise: at 400x400 and 1% noise the
#: median jump is 0.3 of the rate scale and 0.7 of the offset scale).
SEAM_SCALES = (5.0, 5.0)


def minority_regions(u: np.ndarray, o: np.ndarray, use: np.ndarray, shape, seam_u: float,
                     seam_o: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pixels of ``use`` outside the largest region the seams leave, and references.

    Parameters
    ----------
    u, o
        ``(P,)`` log R and O of a ``shape`` map.
    use
        ``(P,)`` the pixels whose (R, O) mean something (changing, valid).
    seam_u, seam_o
        A jump of log R or O between 4-neighbours of at least this cuts them apart.

    Returns
    -------
    ``(select, ref_u, ref_o, region)``: the pixels of the smaller regions; per pixel
    the log R and O of the nearest pixel of the largest region; per pixel its
    region's label (``(P,)`` int).
    """
    h, w = shape
    grid_u, grid_o, grid_use = u.reshape(h, w), o.reshape(h, w), use.reshape(h, w)
    right, down = ((grid_use[a] & grid_use[b] & (np.abs(grid_u[a] - grid_u[b]) < seam_u)
                    & (np.abs(grid_o[a] - grid_o[b]) < seam_o))
                   for a, b in (((slice(None), slice(0, -1)), (slice(None), slice(1, None))),
                                ((slice(0, -1), slice(None)), (slice(1, None), slice(None)))))
    labels = regions(right, down)
    counts = np.bincount(labels[use], minlength=labels.max() + 1)
    majority = use & (labels == np.argmax(counts))
    select = use & ~majority
    if not select.any() or not majority.any():
        return np.zeros(h * w, bool), u, o, labels
    nearest = nearest_valid(majority.reshape(h, w))
    return select, u[nearest], o[nearest], labels


def fixed_time_solution(times, values, weights, phi, R, O):
    """A, D and residual of every pixel for given R, O (closed form, all pixels at once)."""
    g = phi(np.asarray(R, np.float64)[:, None] * np.asarray(times, np.float64)[None, :]
            - np.asarray(O, np.float64)[:, None])
    w = weights.astype(np.float64)
    p = np.where(w > 0, values, 0.0).astype(np.float64)
    sw, sg, sgg = w.sum(1), (w * g).sum(1), (w * g * g).sum(1)
    sp, sgp, spp = (w * p).sum(1), (w * g * p).sum(1), (w * p * p).sum(1)
    det = sw * sgg - sg * sg
    ok = det > 1e-12 * (sw * sgg + 1e-300)
    A = np.where(ok, (sw * sgp - sg * sp) / np.where(ok, det, 1.0), 0.0)
    D = np.where(sw > 0, (sp - A * sg) / np.maximum(sw, 1e-300), 0.0)
    cost = np.maximum(spp - A * sgp - D * sp, 0.0)
    return A, D, cost


def resolve(times, values, weights, phi, ref_R, ref_O, weights_prior, settings):
    """Eq. 6 from the reference (R, O) with the prior towards it: an :class:`Eq6Result`.

    ``weights_prior``: ``(w_logR, w_O)``; ``settings``: the full-resolution
    keywords (its grid and starts are replaced: one warm start, no grid).
    """
    keys = {k: v for k, v in settings.items() if k not in ("grid", "starts")}
    keys["max_iter"] = min(keys.get("max_iter", RESOLVE_ITERATIONS), RESOLVE_ITERATIONS)
    keys["rel_tol"] = max(keys.get("rel_tol", RESOLVE_TOLERANCE), RESOLVE_TOLERANCE)
    return solve_eq6(times, values, weights, phi, grid=0, starts=1,
                     init=[(ref_R, ref_O)], prior=(ref_R, ref_O, *weights_prior), **keys)
