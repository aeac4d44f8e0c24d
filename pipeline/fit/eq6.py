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
2. Levenberg-Marquardt refinement of (A, D, log R, O) from that start. Rate is
   optimized as log R so it stays positive and rates from 0.05 to 20 are
   equally well conditioned.

The kernel also returns the unscaled inverse Gauss-Newton Hessian diagonal
for log R and O, from which the caller forms standard errors (identifiability
of R and O) with its own noise estimate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from ..core.phi import PhiCurve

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


@numba.njit(inline="always", fastmath=True)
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


@numba.njit(fastmath=True)
def _cost(theta, t, p, w, samples, j0, inv_step, last):
    rate = np.exp(theta[2])
    c = 0.0
    for j in range(t.size):
        if w[j] > 0.0:
            g, _ = _phi_eval(rate * t[j] - theta[3], samples, j0, inv_step, last)
            r = p[j] - theta[0] * g - theta[1]
            c += w[j] * r * r
    return c


@numba.njit(fastmath=True)
def _normal_equations(theta, t, p, w, samples, j0, inv_step, last, H, b, jac):
    rate = np.exp(theta[2])
    for a in range(4):
        b[a] = 0.0
        for c in range(4):
            H[a, c] = 0.0
    for j in range(t.size):
        if w[j] > 0.0:
            g, dg = _phi_eval(rate * t[j] - theta[3], samples, j0, inv_step, last)
            r = p[j] - theta[0] * g - theta[1]
            jac[0] = g
            jac[1] = 1.0
            jac[2] = theta[0] * dg * rate * t[j]
            jac[3] = -theta[0] * dg
            for a in range(4):
                b[a] += w[j] * jac[a] * r
                for c in range(a + 1):
                    H[a, c] += w[j] * jac[a] * jac[c]
    for a in range(4):
        for c in range(a + 1, 4):
            H[a, c] = H[c, a]


@numba.njit(fastmath=True)
def _cholesky_solve(M, rhs, out, L, y):
    """Solve M x = rhs for a 4x4 SPD M (workspaces L, y); False if not SPD."""
    for i in range(4):
        for j in range(i + 1):
            s = M[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                if s <= 0.0:
                    return False
                L[i, i] = np.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
    for i in range(4):
        s = rhs[i]
        for k in range(i):
            s -= L[i, k] * y[k]
        y[i] = s / L[i, i]
    for i in range(3, -1, -1):
        s = y[i]
        for k in range(i + 1, 4):
            s -= L[k, i] * out[k]
        out[i] = s / L[i, i]
    return True


@numba.njit(parallel=True, fastmath=True, cache=True)
def _eq6_kernel(t, values, weights, samples, j0, step, cand_logr, cand_o, cand_g,
                init_logr, init_o, use_init, max_iter, rel_tol, a_max, out):
    n_pix = values.shape[0]
    last = samples.size - 1
    inv_step = 1.0 / step
    n_chunks = min(n_pix, 256)
    for chunk in numba.prange(n_chunks):
        # Per-chunk workspaces: allocating them per pixel costs more than the maths.
        theta = np.empty(4)
        H = np.empty((4, 4))
        b = np.empty(4)
        M = np.empty((4, 4))
        delta = np.empty(4)
        trial = np.empty(4)
        jac = np.empty(4)
        L = np.zeros((4, 4))
        y = np.empty(4)
        e = np.empty(4)
        var = np.empty(2)
        for i in range(chunk * n_pix // n_chunks, (chunk + 1) * n_pix // n_chunks):
            _solve_pixel(i, t, values, weights, samples, j0, inv_step, last, cand_logr,
                         cand_o, cand_g, init_logr, init_o, use_init, max_iter, rel_tol,
                         a_max, out,
                         theta, H, b, M, delta, trial, jac, L, y, e, var)


@numba.njit(fastmath=True)
def _solve_pixel(i, t, values, weights, samples, j0, inv_step, last, cand_logr, cand_o,
                 cand_g, init_logr, init_o, use_init, max_iter, rel_tol, a_max, out,
                 theta, H, b, M, delta, trial, jac, L, y, e, var):
        n_frames = t.size
        n_cand = cand_logr.size
        p = values[i]
        w = weights[i]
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
        o = out[i]
        o[_NOBS] = n
        if n == 0:
            o[_A] = 0.0
            o[_D] = 0.0
            o[_LOGR] = 0.0
            o[_O] = 0.0
            o[_COST] = 0.0
            o[_COST_CONST] = 0.0
            o[_VAR_LOGR] = np.inf
            o[_VAR_O] = np.inf
            return
        mean = sp / sw
        cost_const = max(spp - sp * mean, 0.0)
        o[_COST_CONST] = cost_const
        # Global start: variable projection over the candidate grid.
        best = np.inf
        best_a = 0.0
        best_d = mean
        best_u = 0.0
        best_o = 0.0
        n_try = n_cand + (1 if use_init else 0)
        for c in range(n_try):
            sg = 0.0
            sgg = 0.0
            sgp = 0.0
            if c < n_cand:
                for j in range(n_frames):
                    g = cand_g[c, j]
                    sg += w[j] * g
                    sgg += w[j] * g * g
                    sgp += w[j] * g * p[j]
                u = cand_logr[c]
                off = cand_o[c]
            else:
                u = init_logr[i]
                off = init_o[i]
                rate = np.exp(u)
                for j in range(n_frames):
                    if w[j] > 0.0:
                        g, _ = _phi_eval(rate * t[j] - off, samples, j0, inv_step, last)
                        sg += w[j] * g
                        sgg += w[j] * g * g
                        sgp += w[j] * g * p[j]
            det = sw * sgg - sg * sg
            if det <= 1e-12 * (sw * sgg + 1e-300):
                continue
            a = (sw * sgp - sg * sp) / det
            d = (sp - a * sg) / sw
            ssr = spp - a * sgp - d * sp
            if ssr < best and abs(a) <= a_max:
                best = ssr
                best_a = a
                best_d = d
                best_u = u
                best_o = off
        theta[0] = best_a
        theta[1] = best_d
        theta[2] = best_u
        theta[3] = best_o
        cost = _cost(theta, t, p, w, samples, j0, inv_step, last)
        lam = 1e-3
        if n >= 2:
            for _ in range(max_iter):
                _normal_equations(theta, t, p, w, samples, j0, inv_step, last, H, b, jac)
                scale = 0.0
                for a in range(4):
                    scale = max(scale, H[a, a])
                accepted = False
                new_cost = cost
                for _try in range(8):
                    for a in range(4):
                        for c in range(4):
                            M[a, c] = H[a, c]
                        M[a, a] += lam * H[a, a] + 1e-12 * scale + 1e-300
                    if not _cholesky_solve(M, b, delta, L, y):
                        lam *= 10.0
                        continue
                    for a in range(4):
                        trial[a] = theta[a] + delta[a]
                    # Keep the rate within [e^-12, e^12]: beyond it the pixel is a
                    # step (or flat) and log R only drifts.
                    trial[2] = min(max(trial[2], -12.0), 12.0)
                    new_cost = _cost(trial, t, p, w, samples, j0, inv_step, last)
                    if new_cost <= cost and abs(trial[0]) <= a_max:
                        accepted = True
                        break
                    lam *= 10.0
                if not accepted:
                    break
                improvement = cost - new_cost
                for a in range(4):
                    theta[a] = trial[a]
                cost = new_cost
                lam = max(lam * 0.3, 1e-9)
                if improvement <= rel_tol * cost + 1e-30:
                    break
        o[_A] = theta[0]
        o[_D] = theta[1]
        o[_LOGR] = theta[2]
        o[_O] = theta[3]
        o[_COST] = cost
        # Unscaled covariance diagonal for log R and O.
        _normal_equations(theta, t, p, w, samples, j0, inv_step, last, H, b, jac)
        scale = 0.0
        for a in range(4):
            scale = max(scale, H[a, a])
        for a in range(4):
            for c in range(4):
                M[a, c] = H[a, c]
            M[a, a] += 1e-10 * scale + 1e-300
        for col in range(2):
            for a in range(4):
                e[a] = 0.0
            e[2 + col] = 1.0
            if _cholesky_solve(M, e, delta, L, y):
                var[col] = delta[2 + col]
            else:
                var[col] = np.inf
        o[_VAR_LOGR] = var[0] if var[0] < 1e-4 / (1e-10 * scale + 1e-300) else np.inf
        o[_VAR_O] = var[1] if var[1] < 1e-4 / (1e-10 * scale + 1e-300) else np.inf


def candidate_grid(phi: PhiCurve, times: np.ndarray, size: int = 12):
    """Candidate (log R, O) starts and their phi values at the frame times.

    The candidates are all effective-time intervals ``[a, b]`` with ``a < b``
    on a ``size``-point grid spanning J widened by a quarter of its length on
    each side (so pixels may start before J or end after it).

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
    a, b = a[keep], b[keep]
    rate = b - a
    logr = np.log(rate)
    offset = -a
    g = phi(rate[:, None] * np.asarray(times, np.float64)[None, :] - offset[:, None])
    return logr, offset, g


def solve_eq6(
    times: np.ndarray,
    values: np.ndarray,
    weights: np.ndarray,
    phi: PhiCurve,
    *,
    max_iter: int = 20,
    grid: int = 12,
    init: tuple[np.ndarray, np.ndarray] | None = None,
    rel_tol: float = 1e-7,
    a_max: float = np.inf,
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
        global starts); 0 or 1 disables the grid (start from ``init`` or
        R = 1, O = 0).
    init
        Optional ``(R, O)`` arrays of shape ``(P,)``, tried as one more start
        (warm start between iterations).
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
    values = np.where(weights > 0, values, 0.0).astype(np.float32)
    n_pix = values.shape[0]
    if grid >= 2:
        logr, offset, g = candidate_grid(phi, times, grid)
    else:
        logr, offset, g = np.zeros(1), np.zeros(1), phi(times)[None, :]
    if init is not None:
        init_logr = np.log(np.ascontiguousarray(init[0], np.float64))
        init_o = np.ascontiguousarray(init[1], np.float64)
    else:
        init_logr = np.zeros(n_pix)
        init_o = np.zeros(n_pix)
    out = np.empty((n_pix, _N_OUT))
    _eq6_kernel(times, values, weights, np.ascontiguousarray(phi.samples), phi.domain[0],
                phi.step, logr, offset, np.ascontiguousarray(g), init_logr, init_o,
                init is not None, int(max_iter), float(rel_tol), float(a_max), out)
    return Eq6Result(
        A=out[:, _A], D=out[:, _D], R=np.exp(out[:, _LOGR]), O=out[:, _O],
        cost=out[:, _COST], cost_const=out[:, _COST_CONST],
        n_obs=out[:, _NOBS].astype(np.int64), var_logR=out[:, _VAR_LOGR], var_O=out[:, _VAR_O],
    )
