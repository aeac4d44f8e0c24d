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


#: Weight of phi's slope at the ends of J, in units of the mean diagonal of the normal
#: equations (the weight of the observations on one basis function): beyond J the model
#: clamps, and a free end slope swings on the few observations there, deciding every
#: extrapolation past them (1000 bent the steep start of an exponential the data shows:
#: decay's first frame blotched more; 0.1-1 keep the end as the data has it).
END_STIFFNESS = 1.0


def _flat_ends(n_basis: int) -> np.ndarray:
    """``(b + 1, n)`` band (:func:`_band`) of the quadratic form of ``(c_1 - c_0)^2 +
    (c_n-1 - c_n-2)^2``: the slopes of a clamped B-spline at the ends of its knots."""
    out = np.zeros((_DEGREE + 1, n_basis))
    out[0, [0, 1, -2, -1]] = 1.0
    out[1, [0, -2]] = -1.0
    return out


def _band(matrix: np.ndarray, band: int) -> np.ndarray:
    """``(band + 1, n)``: row ``d`` holds the ``d``-th superdiagonal of a symmetric
    ``(n, n)`` matrix (``M[i, i + d]`` at column ``i``, zero past the end)."""
    n = matrix.shape[0]
    out = np.zeros((band + 1, n))
    for d in range(band + 1):
        out[d, : n - d] = np.diagonal(matrix, d)
    return out


# The banded solves below run over a stack of L matrices at once (one per penalty
# weight): each loop is over the n rows, each step a few operations on L numbers.
def _banded_cholesky(bands: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Upper Cholesky factors ``M = U^T U`` of a stack of symmetric banded matrices.

    ``bands``: ``(b + 1, L, n)``, row ``d`` holding ``M[i, i + d]`` at column ``i``.
    Returns ``U`` in the same layout and ``(L,)`` bool, False where a matrix is not
    positive definite (its factor is then not meaningful)."""
    rows, count, n = bands.shape
    b = rows - 1
    U = np.zeros_like(bands)
    ok = np.ones(count, bool)
    for i in range(n):
        above = range(max(0, i - b), i)
        pivot = bands[0, :, i] - sum(U[i - k, :, k] ** 2 for k in above)
        ok &= pivot > 0
        U[0, :, i] = np.sqrt(np.where(pivot > 0, pivot, 1.0))
        for j in range(i + 1, min(i + b, n - 1) + 1):
            shared = range(max(0, j - b), i)
            U[j - i, :, i] = (bands[j - i, :, i] - sum(U[i - k, :, k] * U[j - k, :, k]
                                                       for k in shared)) / U[0, :, i]
    return U, ok


def _banded_solve(U: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """``(L, n)``: the solutions of ``U^T U x = rhs`` for each factor of the stack ``U``
    (:func:`_banded_cholesky`'s layout) and one ``(n,)`` right-hand side."""
    rows, count, n = U.shape
    b = rows - 1
    y = np.zeros((count, n))
    for i in range(n):  # U^T y = rhs
        y[:, i] = (rhs[i] - sum(U[i - k, :, k] * y[:, k]
                                for k in range(max(0, i - b), i))) / U[0, :, i]
    x = np.zeros((count, n))
    for i in range(n - 1, -1, -1):  # U x = y
        x[:, i] = (y[:, i] - sum(U[k - i, :, i] * x[:, k]
                                 for k in range(i + 1, min(i + b, n - 1) + 1))) / U[0, :, i]
    return x


def _banded_inverse(U: np.ndarray) -> np.ndarray:
    """The band of ``M^-1`` for each factor of the stack ``U`` (``M = U^T U``,
    :func:`_banded_cholesky`'s layout), by Takahashi's recurrence (``U Z = U^-T`` row by
    row from the last): O(n b^2). Returns ``(b + 1, L, n)``, row ``d`` holding
    ``Z[i, i + d]`` at column ``i``."""
    rows, _, n = U.shape
    b = rows - 1
    Z = np.zeros_like(U)

    def z(i, j):  # Z[i, j] of the band (symmetric), for |i - j| <= b
        return Z[j - i, :, i] if j >= i else Z[i - j, :, j]

    for i in range(n - 1, -1, -1):
        inner = range(i + 1, min(i + b, n - 1) + 1)
        for j in range(min(i + b, n - 1), i, -1):
            Z[j - i, :, i] = -sum(U[k - i, :, i] * z(k, j) for k in inner) / U[0, :, i]
        Z[0, :, i] = (1.0 / U[0, :, i] - sum(U[k - i, :, i] * Z[k - i, :, i]
                                             for k in inner)) / U[0, :, i]
    return Z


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
    n_samples
        Samples of the returned curve.

    Returns
    -------
    (phi, smoothing) : the sampled curve and the chosen penalty weight.

    The curve's slope at both ends of J is pulled towards zero (:data:`END_STIFFNESS`):
    beyond J the model clamps, and an end slope carried on from the last observations
    would decide every extrapolation past them.
    """
    keep = (weights > 0) & np.isfinite(targets) & np.isfinite(effective_times)
    x, y, w = effective_times[keep], targets[keep], weights[keep]
    if x.size < 4:
        raise FitError(f"phi estimation: only {x.size} usable observations")
    best = None
    for key, curve, lam in _candidates(x, y, w, domain, n_segments, n_samples,
                                       _plausible_range(y)):
        if best is None or key < best[0]:
            best = (key, curve, lam)
    if best is None:
        raise FitError("phi estimation: the smoothing-spline system is singular")
    _, curve, lam = best
    return PhiCurve(domain, curve), float(lam)


def _candidates(x, y, w, domain, n_segments: int, n_samples: int, plausible_range):
    """Each penalty weight's curve of one knot layout: ``((implausible, gcv), samples,
    lam)``. ``implausible``: the curve leaves ``plausible_range``. A step the
    observations leave a gap across (few frames, a sharp change) lets a lightly
    penalized spline swing far outside every observation there, and GCV does not see
    it: no observation sits in the swing."""
    knots = _knots(domain, n_segments)
    n_basis = knots.size - _DEGREE - 1
    cols, basis = _basis(np.clip(x, *domain), knots)
    G, rhs = _normal_equations(cols, basis, w, y, n_basis)
    Dm = np.diff(np.eye(n_basis), n=2, axis=0)
    scale = np.trace(G) / n_basis
    # G (four cubic B-splines overlap) and P (second differences) are banded: the
    # solves and the trace of the hat matrix cost O(n_basis) each.
    G_band, P_band = _band(G, _DEGREE), _band(Dm.T @ Dm, _DEGREE)
    ends = _flat_ends(n_basis) * (END_STIFFNESS * scale)
    n_eff = float(w.sum() ** 2 / np.sum(w**2))  # effective number of observations
    grid_basis = _basis(np.linspace(domain[0], domain[1], n_samples), knots)
    lams = 10.0 ** np.arange(-8.0, 2.5, 0.5) * scale
    bands = (G_band + ends)[:, None, :] + lams[None, :, None] * P_band[:, None, :]
    bands[0] += 1e-12 * scale
    U, ok = _banded_cholesky(bands)
    if not ok.any():
        return
    U = U[:, ok]
    coefs = _banded_solve(U, rhs)
    inverse = _banded_inverse(U)
    # trace(M^-1 G) = sum over the band of M^-1 * G, each superdiagonal twice
    diagonals = G_band * np.where(np.arange(_DEGREE + 1) == 0, 1.0, 2.0)[:, None]
    low, high = plausible_range
    for lam, coef, z in zip(lams[ok], coefs, np.moveaxis(inverse, 1, 0), strict=True):
        edf = float(np.sum(z * diagonals))
        rss = float(np.sum(w * (y - _evaluate(cols, basis, coef)) ** 2) / w.mean())
        gcv = n_eff * rss / max(n_eff - edf, 1.0) ** 2
        samples = _evaluate(*grid_basis, coef)
        yield (not bool(np.all((samples >= low) & (samples <= high))), gcv), samples, lam


def _plausible_range(targets: np.ndarray, margin: float = 0.25) -> tuple[float, float]:
    """The values a fitted phi may take: the targets' 0.1-99.9 percentile range widened
    by ``margin`` of it on each side (a curve between frames may rise past every
    observation, but not by more than a fraction of the change the frames show)."""
    low, high = np.percentile(targets, [0.1, 99.9])
    pad = margin * max(float(high - low), 1e-12)
    return float(low) - pad, float(high) + pad
