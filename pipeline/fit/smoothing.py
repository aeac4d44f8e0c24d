"""Kernel smoothing of per-pixel time curves (Gasser-Mueller estimator).

The STAF iteration (paper section 5.3, "Preprocessing") needs each pixel's
discrete observations ``p_i(t_j)`` as a continuous curve ``p_i(t)``. The
Gasser-Mueller estimator [Gasser et al. 1985] weights observation j by the
kernel mass over its Voronoi cell ``[s_{j-1}, s_j]`` (midpoints between
sorted frame times), which handles irregular sampling; duplicate times share
one cell. Missing observations are handled by renormalizing the weights of
the valid ones per pixel.
"""

from __future__ import annotations

import math

import numpy as np

#: The standard normal CDF, elementwise: ``0.5 erfc(-z / sqrt 2)`` (accurate in both
#: tails; the kernel weights need a few thousand values, and scipy.special took 0.36 s
#: of every fit's imports for them).
_normal_cdf = np.frompyfunc(lambda z: 0.5 * math.erfc(-z * math.sqrt(0.5)), 1, 1)


def default_bandwidth(times: np.ndarray) -> float:
    """Gaussian kernel bandwidth: the median spacing of distinct frame times."""
    distinct = np.unique(np.asarray(times, np.float64))
    if distinct.size < 2:
        return 1.0
    return float(np.median(np.diff(distinct)))


def gasser_mueller_weights(times: np.ndarray, eval_times: np.ndarray, bandwidth: float):
    """Gasser-Mueller weight matrix with a Gaussian kernel.

    Parameters
    ----------
    times
        ``(F,)`` observation times (any order; duplicates allowed).
    eval_times
        ``(M,)`` times at which to evaluate the smoothed curve.
    bandwidth
        Kernel standard deviation, > 0.

    Returns
    -------
    ``(M, F)`` weights; each row sums to 1 (cells extend to +-infinity at the
    ends, so the ends are not biased toward zero).
    """
    if not bandwidth > 0:
        raise ValueError(f"bandwidth must be positive, got {bandwidth}")
    times = np.asarray(times, np.float64)
    distinct, inverse, counts = np.unique(times, return_inverse=True, return_counts=True)
    edges = np.concatenate(([-np.inf], 0.5 * (distinct[1:] + distinct[:-1]), [np.inf]))
    z = (np.asarray(eval_times, np.float64)[:, None] - edges[None, :]) / bandwidth
    cdf = _normal_cdf(z).astype(np.float64)
    cell = cdf[:, :-1] - cdf[:, 1:]  # (M, distinct)
    return cell[:, inverse] / counts[inverse][None, :]


def smooth_curves(
    values: np.ndarray,
    weights: np.ndarray,
    times: np.ndarray,
    eval_times: np.ndarray,
    bandwidth: float | None = None,
) -> np.ndarray:
    """Smoothed curves of ``P`` pixels at ``eval_times``.

    Parameters
    ----------
    values, weights
        ``(P, F)`` observations and their 0/1 validity weights.

    Returns
    -------
    ``(P, M)`` float64; NaN for pixels without any valid observation.
    """
    h = default_bandwidth(times) if bandwidth is None else bandwidth
    K = gasser_mueller_weights(times, eval_times, h)  # (M, F)
    w = np.asarray(weights, np.float64)
    wp = np.where(w > 0, values, 0.0) * w
    num = wp @ K.T
    den = w @ K.T
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 1e-12, num / np.maximum(den, 1e-300), np.nan)
