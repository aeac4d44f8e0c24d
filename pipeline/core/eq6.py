"""Step 2 of the STAF estimation: per-pixel nonlinear least squares (paper Eq. 6).

For every pixel i, with phi fixed::

    min_{A, D, R, O}  sum_j w_ij (p_i(t_j) - A phi(clamp_J(R t_j - O)) - D)^2

solved for all pixels at once by a compiled kernel that runs in parallel over
pixels. Each pixel gets

1. a *global start*: a grid of candidate effective-time intervals
   ``[a, b] = [-O, R - O]`` covering J and beyond; for each candidate the
   linear unknowns A and D are eliminated in closed form (variable
   projection) and the candidate with the least residual wins. This is what
   keeps pixels of a non-monotonic phi (rust) from the wrong side of a bump,
   where a local method started at R = 1, O = 0 gets trapped;
2. Levenberg-Marquardt refinement of (log R, O) from the best few starts,
   with A and D eliminated exactly at every trial point (variable projection,
   Kaufman's Jacobian), which converges in a few steps along the long A-R-O
   valleys where a joint 4-parameter method crawls. Rate is optimized as
   log R so it stays positive and rates from 0.05 to 20 are equally well
   conditioned.

The kernel also returns the diagonal of the unscaled inverse reduced
Gauss-Newton Hessian for log R and O (their covariance with A, D profiled
out), from which the caller forms standard errors (identifiability
of R and O) with its own noise estimate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .kernels import run_pixels
from .phi import PhiCurve

# Columns of the kernel's per-pixel output.
_A, _D, _LOGR, _O, _COST, _COST_CONST, _NOBS, _VAR_LOGR, _VAR_O = range(9)
_N_OUT = 9


@dataclass
class Eq6Result:
    """Per-pixel solution of Eq. 6, arrays of shape ``(P,)``.

    Attributes
    ----------
    A, D, R, O
        The fitted factors (R > 0).
    cost
        Weighted residual sum of squares at the solution.
    cost_const
        Weighted residual sum of squares of the best constant (no change).
    n_obs
        Number of observations with positive weight.
    var_logR, var_O
        Diagonal of ``(J^T W J)^-1`` for log R and O (multiply by the noise
        variance for the parameter variance); ``inf`` where undetermined.
    """

    A: np.ndarray
    D: np.ndarray
    R: np.ndarray
    O: np.ndarray
    cost: np.ndarray
    cost_const: np.ndarray
    n_obs: np.ndarray
    var_logR: np.ndarray
    var_O: np.ndarray


def coarse_phi(phi: PhiCurve, grid: int) -> PhiCurve | None:
    """A blurred phi for the first stage of a stiff fit, or None when phi is smooth.

    The candidate grid places effective-time intervals with a spacing of
    about ``1.5 |J| / grid``. Where phi jumps within less than that (a step
    inside one frame interval), the residual is flat in (R, O) between grid
    points and a local method cannot find the jump. Fitting first against
    phi blurred to the grid spacing, then against phi itself from there
    (graduated optimization), places every pixel's transition. phi counts as
    stiff when it covers half its range within half a grid spacing.
    """
    j0, j1 = phi.domain
    spacing = 1.5 * (j1 - j0) / max(grid - 1, 1)
    width = 0.5 * spacing / phi.step  # blur in samples
    span = float(np.ptp(phi.samples))
    if span == 0 or width < 1:
        return None
    window = max(round(width), 1)  # half a grid spacing
    jumps = np.abs(phi.samples[window:] - phi.samples[:-window])
    if jumps.max() <= 0.5 * span:
        return None
    from scipy.ndimage import gaussian_filter1d  # only a stiff phi needs it

    blurred = gaussian_filter1d(phi.samples, width, mode="nearest")
    return PhiCurve(phi.domain, blurred)


def screen_candidates(values: np.ndarray, g: np.ndarray, n_best: int, a_max: float = np.inf):
    """The best few candidates of every fully observed pixel, in one pass over the pixels.

    With all frames observed at unit weight, the variable-projection residual
    of candidate c is ``sum (p - mean p)^2 - (p . u_c)^2`` where ``u_c`` is
    ``phi(R_c t - O_c)`` centred and scaled to unit length, and the amplitude
    is ``A_c = (p . u_c) / |g_c - mean g_c|``. The projections of a pixel on
    every candidate are one vector update per frame, kept in cache while its
    best few are picked (a matrix product over all pixels wrote and read them
    back from memory: 3x slower at 214 candidates).

    Parameters
    ----------
    values
        ``(P, F)`` float64 observations (rows with missing frames get nonsense
        here; the kernel screens those itself).
    g
        ``(C, F)`` candidate curves at the frame times.

    Returns
    -------
    top_idx : ``(P, K)`` int64, candidate indices (-1 where none qualifies)
    top_ssr : ``(P, K)`` float64, their residuals
    """
    if not g.shape[0]:  # warm starts only
        return np.zeros((values.shape[0], 0), np.int64), np.zeros((values.shape[0], 0))
    centred = g - g.mean(axis=1, keepdims=True)
    norm = np.sqrt((centred**2).sum(axis=1))
    # Same test as the per-pixel path: phi must vary over the frames by more
    # than rounding, or the candidate only amplifies noise.
    usable = norm > 1e-6 * np.sqrt((g**2).sum(axis=1)) + 1e-300
    unit = np.zeros_like(centred)
    unit[usable] = centred[usable] / norm[usable, None]
    k = min(n_best, g.shape[0])
    top_idx = np.empty((values.shape[0], k), np.int64)
    top_ssr = np.empty((values.shape[0], k))
    amp_limit = a_max * np.where(usable, norm, 0.0) if np.isfinite(a_max) else np.where(
        usable, np.inf, 0.0)
    values = np.ascontiguousarray(values, np.float64)
    unit_t = np.ascontiguousarray(unit.T)
    amp_limit = np.ascontiguousarray(amp_limit, np.float64)
    run_pixels("staf_eq6_screen", values.shape[0], values, values.shape[1], unit_t,
                g.shape[0], amp_limit, k, top_idx, top_ssr)
    return top_idx, top_ssr


def candidate_grid(phi: PhiCurve, times: np.ndarray, size: int = 12, *, extreme: bool = True):
    """Candidate (log R, O) starts and their phi values at the frame times.

    Two families of effective-time intervals ``[a, a + R]`` (``O = -a``):

    - all intervals ``[a, b]``, ``a < b``, with ends on a ``size``-point grid
      spanning J widened by a quarter of its length on each side (pixels
      that start before J or end after it);
    - with ``extreme``: fast intervals that jump along phi at the first
      frame, between each pair of consecutive frames, or at the last frame
      (a step from phi(j0) to phi(j1), or a crossing of the steepest point
      of phi in about half a frame interval); and slow ones (R =
      1/10 and 1/40 of the grid spacing, from each grid start: pixels that
      hardly move along phi).

    Returns
    -------
    logr, offset : ``(C,)`` float64
    g : ``(C, F)`` float64, ``phi(R_c t_j - O_c)``
    """
    j0, j1 = phi.domain
    span = j1 - j0
    ends = np.linspace(j0 - 0.25 * span, j1 + 0.25 * span, max(size, 2))
    a, b = np.meshgrid(ends, ends, indexing="ij")
    keep = b > a
    starts = [a[keep]]
    rates = [(b - a)[keep]]
    spacing = ends[1] - ends[0]
    if extreme:
        # Fast pixels jump along phi between two frames; what matters is
        # between which, so one start per gap between frame times. The
        # fastest cross all of J (clamped at both ends: a step from phi(j0) to
        # phi(j1)); the others cross the steepest point of phi in about half
        # a frame interval.
        frames = np.unique(np.asarray(times, np.float64))
        crossing = np.concatenate(([frames[0]], 0.5 * (frames[1:] + frames[:-1]),
                                   [frames[-1]]))
        gap = float(np.median(np.diff(frames))) if frames.size > 1 else 1.0
        steepest = phi.grid()[np.argmax(np.abs(np.diff(phi.samples)))] + 0.5 * phi.step
        for rate, through in ((2 * span / gap, steepest), (50 * span / gap, 0.5 * (j0 + j1))):
            starts.append(through - rate * crossing)
            rates.append(np.full(crossing.size, rate))
        for rate in (spacing / 10, spacing / 40):
            starts.append(ends)
            rates.append(np.full(ends.size, rate))
    start = np.concatenate(starts)
    rate = np.concatenate(rates)
    offset = -start
    g = phi(rate[:, None] * np.asarray(times, np.float64)[None, :] - offset[:, None])
    return np.log(rate), offset, g


def solve_eq6(
    times: np.ndarray,
    values: np.ndarray,
    weights: np.ndarray,
    phi: PhiCurve,
    *,
    max_iter: int = 20,
    grid: int = 16,
    starts: int = 3,
    extreme_starts: bool = True,
    init=None,
    prior=None,
    rel_tol: float = 1e-7,
    a_max: float = np.inf,
    good_fit: float = 0.0,
) -> Eq6Result:
    """Solve Eq. 6 for every pixel.

    Parameters
    ----------
    times
        ``(F,)`` normalized global times.
    values
        ``(P, F)`` observations of one parameter; entries with zero weight
        are ignored (they may hold anything, NaN included).
    weights
        ``(P, F)`` non-negative observation weights (0/1 validity masks).
    phi
        The fixed temporal characteristic curve.
    max_iter
        Levenberg-Marquardt iterations per pixel.
    grid
        Points per side of the candidate-interval grid (``grid*(grid-1)/2``
        global starts); 0 or 1 disables the grid (start from ``init``, or from
        R = 1, O = 0 without it).
    init
        Optional warm starts: an ``(R, O)`` pair of ``(P,)`` arrays, or a list
        of such pairs, tried beside the grid's (a previous iteration's
        solution, the neighbours').
    prior
        Optional spatial prior ``(R_ref, O_ref, w_logR, w_O)`` of ``(P,)``
        arrays: each pixel minimizes its residual plus ``w_logR (log R - log
        R_ref)^2 + w_O (O - O_ref)^2`` (weights in the residual's units; 0:
        no prior). ``cost`` stays the data residual alone.
    extreme_starts
        Include very fast and very slow candidates (see :func:`candidate_grid`).
    starts
        Levenberg-Marquardt runs per pixel, from the best grid candidates;
        more starts escape more local minima of non-monotonic phi.
    good_fit
        Residual per observation below which a start's result is accepted
        without trying the other starts (e.g. 1.2 x the noise variance).
    a_max
        Bound on ``|A|``. Without it a pixel can sit on a nearly flat stretch
        of phi and amplify its small wiggles with a huge A: a spurious minimum
        that fits noise, not the process.
    """
    times = np.ascontiguousarray(times, dtype=np.float64)
    weights = np.ascontiguousarray(weights, dtype=np.float32)
    if values.shape != weights.shape or values.shape[-1] != times.size:
        raise ValueError(f"values {values.shape}, weights {weights.shape} and times "
                         f"{times.shape} disagree")
    if not np.all(weights >= 0):
        raise ValueError("weights must be non-negative")
    # Zero-weight entries may be NaN; the kernel multiplies, so sanitize them.
    # float64: sums of squares in float32 would lose the residual to rounding.
    values = np.where(weights > 0, values, 0.0).astype(np.float64)
    n_pix = values.shape[0]
    pairs = [] if init is None else [init] if not isinstance(init, list) else init
    init_logr = np.ascontiguousarray(np.stack([np.log(np.asarray(r, np.float64))
                                               for r, _ in pairs], -1).reshape(n_pix, -1)
                                     if pairs else np.zeros((n_pix, 0)))
    init_o = np.ascontiguousarray(np.stack([np.asarray(o, np.float64) for _, o in pairs],
                                           -1).reshape(n_pix, -1)
                                  if pairs else np.zeros((n_pix, 0)))
    prior_rows = np.zeros((n_pix, 4))
    if prior is not None:
        ref_r, ref_o, w_logr, w_o = (np.broadcast_to(np.asarray(x, np.float64), (n_pix,))
                                     for x in prior)
        prior_rows = np.ascontiguousarray(np.stack([np.log(ref_r), ref_o, w_logr, w_o], -1))
    stages = [phi]
    if grid >= 2:
        coarse = coarse_phi(phi, grid)
        if coarse is not None:
            stages.insert(0, coarse)
    out = np.empty((n_pix, _N_OUT))
    n_starts = max(int(starts), 1)
    for stage in stages:
        if grid >= 2:
            logr, offset, g = candidate_grid(stage, times, grid, extreme=extreme_starts)
        elif init_logr.shape[1]:  # warm starts only
            logr, offset, g = np.zeros(0), np.zeros(0), np.zeros((0, times.size))
        else:
            logr, offset, g = np.zeros(1), np.zeros(1), stage(times)[None, :]
        g = np.ascontiguousarray(g, np.float64)
        top_idx, top_ssr = screen_candidates(values, g, n_starts, a_max)
        samples = np.ascontiguousarray(stage.samples, np.float64)
        logr, offset = np.ascontiguousarray(logr, np.float64), np.ascontiguousarray(offset)
        run_pixels("staf_eq6_solve", n_pix, times, times.size, values, weights, samples,
                    samples.size, float(stage.domain[0]), float(stage.step), logr, offset, g,
                    g.shape[0], top_idx, top_ssr, top_idx.shape[1], init_logr, init_o,
                    init_logr.shape[1], prior_rows, n_starts, int(max_iter), float(rel_tol),
                    float(a_max), float(good_fit), out)
        # The next (sharper) stage starts where this one ended.
        init_logr = np.ascontiguousarray(out[:, _LOGR, None])
        init_o = np.ascontiguousarray(out[:, _O, None])
    return Eq6Result(
        A=out[:, _A], D=out[:, _D], R=np.exp(out[:, _LOGR]), O=out[:, _O],
        cost=out[:, _COST], cost_const=out[:, _COST_CONST],
        n_obs=out[:, _NOBS].astype(np.int64), var_logR=out[:, _VAR_LOGR], var_O=out[:, _VAR_O],
    )
