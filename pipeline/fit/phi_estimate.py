"""Estimating the temporal characteristic curve phi (paper section 5.3).

Step 1 of the iteration solves Eq. 4-5 for phi on a grid of effective times
from the kernel-smoothed pixel curves. The paper's Eq. 5 averages
``(p_i - D_i)`` and divides by the sum of ``A_i``; here each grid value is
the least-squares solution ``sum A_i (p_i - D_i) / sum A_i^2``, which equals
Eq. 5 when all A_i agree and is not upset by pixels whose A_i is near zero
or negative.

After the iteration, phi is fitted as a smooth curve over the whole domain J
to the *discrete* aligned observations (the paper fits a polynomial; a
penalized cubic B-spline, smoothing chosen by generalized cross-validation,
follows stiff and non-monotonic curves that a global polynomial rings on).
"""

from __future__ import annotations

import numpy as np

from ..core.errors import FitError
from ..core.phi import PhiCurve


def phi_from_curves(
    curves: np.ndarray,
    curve_times: np.ndarray,
    A: np.ndarray,
    D: np.ndarray,
    R: np.ndarray,
    O: np.ndarray,
    domain: tuple[float, float],
    n_samples: int = 128,
) -> PhiCurve:
    """Step 1 (Eq. 4-5): phi on a grid over ``domain`` with A, D, R, O fixed.

    Parameters
    ----------
    curves
        ``(P, M)`` smoothed pixel curves sampled at ``curve_times`` (``(M,)``,
        increasing, spanning [0, 1]).
    A, D, R, O
        ``(P,)`` current spatial factors of those pixels.
    domain
        ``(j0, j1)`` effective-time domain J.
    """
    grid = np.linspace(domain[0], domain[1], n_samples)
    t = (grid[None, :] + O[:, None]) / R[:, None]  # global time of each grid point, (P, K)
    inside = (t >= curve_times[0]) & (t <= curve_times[-1])
    p = np.empty_like(t)
    for i in range(curves.shape[0]):
        p[i] = np.interp(t[i], curve_times, curves[i])
    inside &= np.isfinite(p)
    w = np.where(inside, A[:, None] ** 2, 0.0)
    num = np.where(inside, A[:, None] * (p - D[:, None]), 0.0).sum(axis=0)
    den = w.sum(axis=0)
    covered = den > 1e-12 * max(den.max(), 1e-300)
    if covered.sum() < 2:
        raise FitError("phi estimation: the effective-time domain is not covered by the data")
    values = np.interp(grid, grid[covered], num[covered] / den[covered])
    return PhiCurve(domain, values)


#: Degree of the smooth phi's B-spline.
_DEGREE = 3


def _knots(domain: tuple[float, float], n_segments: int) -> np.ndarray:
    """Clamped knots of ``n_segments`` equal intervals over J: ``(n_segments + 7,)``."""
    j0, j1 = domain
    inner = np.linspace(j0, j1, n_segments + 1)
    return np.concatenate(([j0] * _DEGREE, inner, [j1] * _DEGREE))


def _basis(x: np.ndarray, knots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The cubic B-splines that are non-zero at each point (Cox-de Boor recursion).

    ``x``: ``(n,)`` points in J (the knots' span; the last point of J belongs to its
    last interval). Returns ``columns`` ``(n, 4)`` int, the indices of the four basis
    functions, and their values ``(n, 4)``, which sum to 1.
    """
    k = _DEGREE
    m = np.searchsorted(knots, x, side="right") - 1
    m = np.clip(m, k, knots.size - k - 2)  # the interval [knots[m], knots[m + 1])
    values = np.zeros((x.size, k + 1))
    values[:, 0] = 1.0
    for j in range(1, k + 1):
        saved = np.zeros(x.size)
        for r in range(j):
            right = knots[m + r + 1] - x
            left = x - knots[m + r + 1 - j]
            temp = values[:, r] / (right + left)
            values[:, r] = saved + right * temp
            saved = left * temp
        values[:, j] = saved
    return (m - k)[:, None] + np.arange(k + 1), values


def _normal_equations(cols, values, w, y, n_basis):
    """``B^T W B`` ``(n_basis, n_basis)`` and ``B^T W y`` ``(n_basis,)`` of the design
    ``B`` given by :func:`_basis`."""
    wv = values * w[:, None]
    pairs = (cols[:, :, None] * n_basis + cols[:, None, :]).ravel()
    gram = np.bincount(pairs, (wv[:, :, None] * values[:, None, :]).ravel(),
                       minlength=n_basis * n_basis).reshape(n_basis, n_basis)
    rhs = np.bincount(cols.ravel(), (wv * y[:, None]).ravel(), minlength=n_basis)
    return gram, rhs


def _evaluate(cols, values, coef) -> np.ndarray:
    """``B @ coef`` for the design of :func:`_basis`."""
    return (values * coef[cols]).sum(axis=1)


def fit_smooth_phi(
    effective_times: np.ndarray,
    targets: np.ndarray,
    weights: np.ndarray,
    domain: tuple[float, float],
    *,
    n_segments: int = 128,
    n_samples: int = 256,
) -> tuple[PhiCurve, float]:
    """Fit phi as a penalized cubic B-spline over ``domain`` and sample it.

    Parameters
    ----------
    effective_times
        ``(n,)`` effective times ``R_i t_j - O_i`` of the observations.
    targets
        ``(n,)`` aligned values ``(p_ij - D_i) / A_i``.
    weights
        ``(n,)`` least-squares weights (``A_i^2`` times validity), so the fit
        minimizes the residual of Eq. 6 in data units.
    n_segments
        Knot intervals over J; the second-difference penalty (P-spline) makes
        the result insensitive to this as long as it is generous.

    Returns
    -------
    (phi, smoothing) : the sampled curve and the chosen penalty weight.
    """
    keep = (weights > 0) & np.isfinite(targets) & np.isfinite(effective_times)
    x, y, w = effective_times[keep], targets[keep], weights[keep]
    if x.size < 4:
        raise FitError(f"phi estimation: only {x.size} usable observations")
    knots = _knots(domain, n_segments)
    n_basis = knots.size - _DEGREE - 1
    cols, basis = _basis(np.clip(x, *domain), knots)
    G, rhs = _normal_equations(cols, basis, w, y, n_basis)
    Dm = np.diff(np.eye(n_basis), n=2, axis=0)
    P = Dm.T @ Dm
    scale = np.trace(G) / n_basis
    best = None
    n_eff = float(w.sum() ** 2 / np.sum(w**2))  # effective number of observations
    for lam_rel in 10.0 ** np.arange(-8.0, 2.5, 0.5):
        lam = lam_rel * scale
        try:
            M = G + lam * P + 1e-12 * scale * np.eye(n_basis)
            coef = np.linalg.solve(M, rhs)
            edf = float(np.trace(np.linalg.solve(M, G)))
        except np.linalg.LinAlgError:
            continue
        rss = float(np.sum(w * (y - _evaluate(cols, basis, coef)) ** 2) / w.mean())
        denom = max(n_eff - edf, 1.0)
        gcv = n_eff * rss / denom**2
        if best is None or gcv < best[0]:
            best = (gcv, coef, lam)
    if best is None:
        raise FitError("phi estimation: the smoothing-spline system is singular")
    _, coef, lam = best
    grid = np.linspace(domain[0], domain[1], n_samples)
    return PhiCurve(domain, _evaluate(*_basis(grid, knots), coef)), float(lam)
