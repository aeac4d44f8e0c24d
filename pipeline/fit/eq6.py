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

import numba
import numpy as np
from scipy.ndimage import gaussian_filter1d

from ..core.phi import PhiCurve

# No fast-math: with it, LLVM may contract and reorder the sums differently in
# a fresh compile and in the cached object code, and a pixel on the edge
# between two local minima then lands in different ones (measured: different
# fits of the same data before and after caching). Strict IEEE costs ~8%.
_FASTMATH = False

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


@numba.njit(inline="always", fastmath=_FASTMATH)
def _phi_eval(s, samples, j0, inv_step, last):
    """phi and dphi/dt' of the clamped linear interpolant at effective time s."""
    x = (s - j0) * inv_step
    if x <= 0.0:
        return samples[0], 0.0
    if x >= last:
        return samples[last], 0.0
    k = int(x)
    if k >= last:
        k = last - 1
    f = x - k
    lo = samples[k]
    hi = samples[k + 1]
    return lo + f * (hi - lo), (hi - lo) * inv_step


@numba.njit(fastmath=_FASTMATH)
def _varpro_cost(u, off, t, p, w, samples, j0, inv_step, last, sw, sp, spp):
    """Residual of the best (A, D) for fixed (log R, O): variable projection.

    Returns (cost, A, D); A = 0 when phi is constant over the pixel's frames.
    """
    rate = np.exp(u)
    sg = 0.0
    sgg = 0.0
    sgp = 0.0
    for j in range(t.size):
        if w[j] > 0.0:
            g, _ = _phi_eval(rate * t[j] - off, samples, j0, inv_step, last)
            sg += w[j] * g
            sgg += w[j] * g * g
            sgp += w[j] * g * p[j]
    det = sw * sgg - sg * sg
    if det <= 1e-12 * (sw * sgg + 1e-300):
        return max(spp - sp * sp / sw, 0.0), 0.0, sp / sw
    a = (sw * sgp - sg * sp) / det
    d = (sp - a * sg) / sw
    return max(spp - a * sgp - d * sp, 0.0), a, d


#: Entries of the per-point sums of :func:`_projection_sums`.
_SG, _SGG, _SGP, _SE1, _SE2, _SGE1, _SGE2, _S11, _S12, _S22, _SPE1, _SPE2 = range(12)
_N_SUMS = 12


@numba.njit(fastmath=_FASTMATH)
def _projection_sums(u, off, t, p, w, samples, j0, inv_step, last, s):
    """One pass over the frames at (log R, O): every weighted sum that the projected
    residual (:func:`_cost_from_sums`) and its Gauss-Newton system
    (:func:`_normal_from_sums`) are formed from, written to ``s`` (``_N_SUMS``,).

    A Levenberg-Marquardt step that is accepted needs both at its new point: one
    pass instead of two. Each sum accumulates exactly as in :func:`_varpro_cost`.
    """
    rate = np.exp(u)
    sg = 0.0
    sgg = 0.0
    sgp = 0.0
    se1 = 0.0
    se2 = 0.0
    sge1 = 0.0
    sge2 = 0.0
    s11 = 0.0
    s12 = 0.0
    s22 = 0.0
    spe1 = 0.0
    spe2 = 0.0
    for j in range(t.size):
        wj = w[j]
        if wj > 0.0:
            g, dg = _phi_eval(rate * t[j] - off, samples, j0, inv_step, last)
            e1 = dg * rate * t[j]
            e2 = -dg
            sg += wj * g
            sgg += wj * g * g
            sgp += wj * g * p[j]
            se1 += wj * e1
            se2 += wj * e2
            sge1 += wj * g * e1
            sge2 += wj * g * e2
            s11 += wj * e1 * e1
            s12 += wj * e1 * e2
            s22 += wj * e2 * e2
            spe1 += wj * p[j] * e1
            spe2 += wj * p[j] * e2
    s[_SG] = sg
    s[_SGG] = sgg
    s[_SGP] = sgp
    s[_SE1] = se1
    s[_SE2] = se2
    s[_SGE1] = sge1
    s[_SGE2] = sge2
    s[_S11] = s11
    s[_S12] = s12
    s[_S22] = s22
    s[_SPE1] = spe1
    s[_SPE2] = spe2


@numba.njit(inline="always", fastmath=_FASTMATH)
def _cost_from_sums(s, sw, sp, spp):
    """(cost, A, D) of :func:`_varpro_cost` from the sums of :func:`_projection_sums`."""
    sg = s[_SG]
    sgg = s[_SGG]
    sgp = s[_SGP]
    det = sw * sgg - sg * sg
    if det <= 1e-12 * (sw * sgg + 1e-300):
        return max(spp - sp * sp / sw, 0.0), 0.0, sp / sw
    a = (sw * sgp - sg * sp) / det
    d = (sp - a * sg) / sw
    return max(spp - a * sgp - d * sp, 0.0), a, d


@numba.njit(fastmath=_FASTMATH)
def _normal_from_sums(s, a, d, sw, out):
    """Gauss-Newton system of the projected problem in (log R, O).

    With A, D eliminated (Kaufman's variable projection), the Jacobian
    columns ``dm/dlogR = A phi' R t`` and ``dm/dO = -A phi'`` are projected
    onto the complement of span{phi, 1}. From the sums of
    :func:`_projection_sums` at the point and its (A, D), writes (h11, h12,
    h22, b1, b2) to ``out``; returns False when phi is constant over the frames.
    """
    sg = s[_SG]
    sgg = s[_SGG]
    se1 = s[_SE1]
    se2 = s[_SE2]
    sge1 = s[_SGE1]
    sge2 = s[_SGE2]
    det = sgg * sw - sg * sg
    if det <= 1e-12 * (sw * sgg + 1e-300):
        return False
    # q_a^T M^-1 q_b with q_a = (sum g e_a, sum e_a), M = [[sgg, sg], [sg, sw]].
    q11 = (sge1 * (sw * sge1 - sg * se1) + se1 * (sgg * se1 - sg * sge1)) / det
    q12 = (sge1 * (sw * sge2 - sg * se2) + se1 * (sgg * se2 - sg * sge2)) / det
    q22 = (sge2 * (sw * sge2 - sg * se2) + se2 * (sgg * se2 - sg * sge2)) / det
    a2 = a * a
    out[0] = max(a2 * (s[_S11] - q11), 0.0)
    out[1] = a2 * (s[_S12] - q12)
    out[2] = max(a2 * (s[_S22] - q22), 0.0)
    out[3] = a * (s[_SPE1] - a * sge1 - d * se1)
    out[4] = a * (s[_SPE2] - a * sge2 - d * se2)
    return True


@numba.njit(inline="always", fastmath=_FASTMATH)
def _prior_cost(u, off, prior):
    """The spatial prior's term: ``wu (log R - ru)^2 + wo (O - ro)^2`` (0 without one).
    ``prior``: (ru, ro, wu, wo)."""
    du = u - prior[0]
    do = off - prior[1]
    return prior[2] * du * du + prior[3] * do * do


@numba.njit(fastmath=_FASTMATH)
def _levenberg_marquardt(u, off, t, p, w, samples, j0, inv_step, last, sw, sp, spp,
                         max_iter, rel_tol, a_max, prior, sys, here, trial):
    """Minimize the projected Eq. 6 residual plus the prior's term over (log R, O) from
    one start.

    ``here``, ``trial``: ``(_N_SUMS,)`` work rows, the sums at the current point and
    at the point tried. Returns (total, data cost, A, D, log R, O): total = data
    cost + prior term.
    """
    _projection_sums(u, off, t, p, w, samples, j0, inv_step, last, here)
    cost, a, d = _cost_from_sums(here, sw, sp, spp)
    total = cost + _prior_cost(u, off, prior)
    lam = 1e-3
    for _ in range(max_iter):
        if not _normal_from_sums(here, a, d, sw, sys):
            break
        # The prior's Gauss-Newton terms: its curvature and its pull towards (ru, ro).
        h11 = sys[0] + prior[2]
        h12 = sys[1]
        h22 = sys[2] + prior[3]
        b1 = sys[3] + prior[2] * (prior[0] - u)
        b2 = sys[4] + prior[3] * (prior[1] - off)
        eps = 1e-12 * max(h11, h22) + 1e-300
        accepted = False
        for _try in range(10):
            m11 = h11 * (1.0 + lam) + eps
            m22 = h22 * (1.0 + lam) + eps
            det = m11 * m22 - h12 * h12
            if det <= 0.0:
                lam *= 10.0
                continue
            nu = u + (m22 * b1 - h12 * b2) / det
            # Beyond e^+-12 the pixel is a step (or flat) and log R only drifts.
            nu = min(max(nu, -12.0), 12.0)
            no = off + (m11 * b2 - h12 * b1) / det
            _projection_sums(nu, no, t, p, w, samples, j0, inv_step, last, trial)
            c, na, nd = _cost_from_sums(trial, sw, sp, spp)
            ct = c + _prior_cost(nu, no, prior)
            if ct <= total and abs(na) <= a_max:
                accepted = True
                break
            lam *= 10.0
        if not accepted:
            break
        improvement = total - ct
        u, off, cost, total, a, d = nu, no, c, ct, na, nd
        here, trial = trial, here
        lam = max(lam * 0.3, 1e-12)
        if improvement <= rel_tol * total + 1e-300:
            break
    return total, cost, a, d, u, off


@numba.njit(parallel=True, fastmath=_FASTMATH, cache=True)
def _eq6_kernel(t, values, weights, samples, j0, step, cand_logr, cand_o, cand_g, top_idx,
                top_ssr, init_logr, init_o, prior, n_starts, max_iter, rel_tol, a_max,
                good_fit, workspace, out):
    n_pix = values.shape[0]
    n_chunks = workspace.shape[0]
    for chunk in numba.prange(n_chunks):
        # Each chunk owns a row of the caller's workspace. Arrays allocated inside
        # a prange body may be hoisted out of it by numba and then shared
        # between threads; passing them in keeps every thread on its own.
        ws = workspace[chunk]
        best_cost = ws[0, :n_starts]
        best_u = ws[1, :n_starts]
        best_o = ws[2, :n_starts]
        sys = ws[3, :5]
        here = ws[4, :_N_SUMS]
        trial = ws[5, :_N_SUMS]
        for i in range(chunk * n_pix // n_chunks, (chunk + 1) * n_pix // n_chunks):
            _solve_pixel(t, values[i], weights[i], samples, j0, 1.0 / step, samples.size - 1,
                         cand_logr, cand_o, cand_g, top_idx[i], top_ssr[i], init_logr[i],
                         init_o[i], max_iter, rel_tol, a_max, good_fit, prior[i], out[i],
                         best_cost, best_u, best_o, sys, here, trial)


@numba.njit(fastmath=_FASTMATH)
def _keep_best(ssr, u, off, best_cost, best_u, best_o):
    """Insert a start into the sorted list of the best few."""
    n_starts = best_cost.size
    if not ssr < best_cost[n_starts - 1]:
        return
    k = n_starts - 1
    while k > 0 and best_cost[k - 1] > ssr:
        best_cost[k] = best_cost[k - 1]
        best_u[k] = best_u[k - 1]
        best_o[k] = best_o[k - 1]
        k -= 1
    best_cost[k] = ssr
    best_u[k] = u
    best_o[k] = off


@numba.njit(fastmath=_FASTMATH)
def _solve_pixel(t, p, w, samples, j0, inv_step, last, cand_logr, cand_o, cand_g, top_idx,
                 top_ssr, init_u, init_o, max_iter, rel_tol, a_max, good_fit, prior, o,
                 best_cost, best_u, best_o, sys, here, trial):
    n_frames = t.size
    n_cand = cand_logr.size
    n_starts = best_cost.size
    sw = 0.0
    sp = 0.0
    spp = 0.0
    n = 0
    for j in range(n_frames):
        if w[j] > 0.0:
            sw += w[j]
            sp += w[j] * p[j]
            spp += w[j] * p[j] * p[j]
            n += 1
    o[_NOBS] = n
    o[_VAR_LOGR] = np.inf
    o[_VAR_O] = np.inf
    o[_LOGR] = 0.0
    o[_O] = 0.0
    o[_A] = 0.0
    if n == 0:
        o[_D] = 0.0
        o[_COST] = 0.0
        o[_COST_CONST] = 0.0
        return
    full = n == n_frames and sw == n_frames
    mean = sp / sw
    cost_const = max(spp - sp * mean, 0.0)
    o[_COST_CONST] = cost_const
    o[_D] = mean
    o[_COST] = cost_const
    for k in range(n_starts):
        best_cost[k] = np.inf
    if full:
        # Fully observed pixels were screened for all pixels at once (BLAS).
        for k in range(top_idx.size):
            c = top_idx[k]
            if c >= 0:
                _keep_best(top_ssr[k] + _prior_cost(cand_logr[c], cand_o[c], prior),
                           cand_logr[c], cand_o[c], best_cost, best_u, best_o)
    else:
        # Variable projection over the candidate grid with this pixel's weights.
        for c in range(n_cand):
            sg = 0.0
            sgg = 0.0
            sgp = 0.0
            for j in range(n_frames):
                g = cand_g[c, j]
                sg += w[j] * g
                sgg += w[j] * g * g
                sgp += w[j] * g * p[j]
            det = sw * sgg - sg * sg
            if det <= 1e-12 * (sw * sgg + 1e-300):
                continue
            a = (sw * sgp - sg * sp) / det
            if abs(a) <= a_max:
                _keep_best(spp - a * sgp - (sp - a * sg) / sw * sp
                           + _prior_cost(cand_logr[c], cand_o[c], prior), cand_logr[c],
                           cand_o[c], best_cost, best_u, best_o)
    # Warm starts (a previous stage, the neighbours' solution), ranked with the prior.
    for s in range(init_u.size):
        ssr, a, _ = _varpro_cost(init_u[s], init_o[s], t, p, w, samples, j0, inv_step, last,
                                 sw, sp, spp)
        if abs(a) <= a_max:
            _keep_best(ssr + _prior_cost(init_u[s], init_o[s], prior), init_u[s], init_o[s],
                       best_cost, best_u, best_o)
    if n < 2:
        return
    # Levenberg-Marquardt from each start; the lowest residual (with the prior) wins.
    final = np.inf
    for k in range(n_starts):
        if not best_cost[k] < np.inf:
            break
        total, cost, a, d, u, off = _levenberg_marquardt(
            best_u[k], best_o[k], t, p, w, samples, j0, inv_step, last, sw, sp, spp, max_iter,
            rel_tol, a_max, prior, sys, here, trial)
        if total < final:
            final = total
            o[_A] = a
            o[_D] = d
            o[_LOGR] = u
            o[_O] = off
            o[_COST] = cost
        if final <= good_fit * n:
            break  # consistent with the noise: no other start can do much better
    if not final < np.inf:
        return
    # Covariance of (log R, O) with A, D profiled out: the inverse reduced Hessian.
    _projection_sums(o[_LOGR], o[_O], t, p, w, samples, j0, inv_step, last, here)
    if _normal_from_sums(here, o[_A], o[_D], sw, sys):
        h11, h12, h22 = sys[0], sys[1], sys[2]
        det = h11 * h22 - h12 * h12
        if det > 1e-12 * (h11 * h22 + 1e-300):
            o[_VAR_LOGR] = h22 / det
            o[_VAR_O] = h11 / det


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
    workspace = np.empty((max(min(values.shape[0], 256), 1), g.shape[0]))
    _screen_kernel(np.ascontiguousarray(values, np.float64), np.ascontiguousarray(unit.T),
                   amp_limit, workspace, top_idx, top_ssr)
    return top_idx, top_ssr


@numba.njit(parallel=True, fastmath=_FASTMATH, cache=True)
def _screen_kernel(values, unit_t, amp_limit, workspace, top_idx, top_ssr):
    """Per pixel, the K candidates of largest projection^2 with |projection| <= amp_limit.

    ``values`` ``(P, F)``, ``unit_t`` ``(F, C)`` the unit candidate curves,
    ``workspace`` ``(chunks, C)``: each chunk of pixels its own row of projections.
    """
    n_pix, n_frames = values.shape
    n_cand = unit_t.shape[1]
    k_best = top_idx.shape[1]
    n_chunks = workspace.shape[0]
    for chunk in numba.prange(n_chunks):
        proj = workspace[chunk]
        for i in range(chunk * n_pix // n_chunks, (chunk + 1) * n_pix // n_chunks):
            p = values[i]
            mean = 0.0
            for j in range(n_frames):
                mean += p[j]
            mean /= n_frames
            total = 0.0
            for c in range(n_cand):
                proj[c] = 0.0
            # The candidates are centred, so p . u_c = (p - mean p) . u_c; the
            # centred values also keep the small projections' digits.
            for j in range(n_frames):
                pj = p[j] - mean
                total += pj * pj
            # Four frames per sweep over the candidates: a quarter of the loads and
            # stores of the projections, the inner loop in SIMD lanes.
            j = 0
            while j + 4 <= n_frames:
                p0 = p[j] - mean
                p1 = p[j + 1] - mean
                p2 = p[j + 2] - mean
                p3 = p[j + 3] - mean
                r0 = unit_t[j]
                r1 = unit_t[j + 1]
                r2 = unit_t[j + 2]
                r3 = unit_t[j + 3]
                for c in range(n_cand):
                    proj[c] += (p0 * r0[c] + p1 * r1[c]) + (p2 * r2[c] + p3 * r3[c])
                j += 4
            while j < n_frames:
                pj = p[j] - mean
                row = unit_t[j]
                for c in range(n_cand):
                    proj[c] += pj * row[c]
                j += 1
            gains = top_ssr[i]
            idx = top_idx[i]
            for k in range(k_best):
                gains[k] = -1.0
                idx[k] = -1
            for c in range(n_cand):
                v = proj[c]
                gain = v * v
                if gain <= gains[k_best - 1] or abs(v) > amp_limit[c]:
                    continue
                k = k_best - 1
                while k > 0 and gains[k - 1] < gain:
                    gains[k] = gains[k - 1]
                    idx[k] = idx[k - 1]
                    k -= 1
                gains[k] = gain
                idx[k] = c
            for k in range(k_best):
                gains[k] = max(total - gains[k], 0.0) if idx[k] >= 0 else np.inf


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
        g = np.ascontiguousarray(g)
        top_idx, top_ssr = screen_candidates(values, g, n_starts, a_max)
        workspace = np.empty((max(min(n_pix, 256), 1), 6, max(n_starts, _N_SUMS)))
        _eq6_kernel(times, values, weights, np.ascontiguousarray(stage.samples),
                    stage.domain[0], stage.step, logr, offset, g, top_idx, top_ssr, init_logr,
                    init_o, prior_rows, n_starts, int(max_iter), float(rel_tol),
                    float(a_max), float(good_fit), workspace, out)
        # The next (sharper) stage starts where this one ended.
        init_logr = np.ascontiguousarray(out[:, _LOGR, None])
        init_o = np.ascontiguousarray(out[:, _O, None])
    return Eq6Result(
        A=out[:, _A], D=out[:, _D], R=np.exp(out[:, _LOGR]), O=out[:, _O],
        cost=out[:, _COST], cost_const=out[:, _COST_CONST],
        n_obs=out[:, _NOBS].astype(np.int64), var_logR=out[:, _VAR_LOGR], var_O=out[:, _VAR_O],
    )
