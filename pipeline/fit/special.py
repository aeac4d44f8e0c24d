"""The chi-square quantile of an upper tail, which the STAF fit's change test needs, without
``scipy.stats`` or ``scipy.special`` (0.2-1 s to import)."""

from __future__ import annotations

import math

import numpy as np


def _regularized_upper_gamma(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Q(a, x) = Gamma(a, x) / Gamma(a) for ``a > 0``, ``x >= 0`` (arrays of one shape):
    the series of P below ``x = a + 1``, the continued fraction of Q (modified Lentz)
    above it (Numerical Recipes, 6.2)."""
    log_front = a * np.log(np.where(x > 0, x, 1.0)) - x - np.array([math.lgamma(v)
                                                                   for v in a.ravel()]
                                                                  ).reshape(a.shape)
    q = np.ones_like(x)
    series = (x > 0) & (x < a + 1)
    if series.any():
        aa, xx = a[series], x[series]
        term = 1.0 / aa
        total = term.copy()
        for n in range(1, 10_000):
            term = term * xx / (aa + n)
            total += term
            if np.all(term <= 1e-16 * total):
                break
        q[series] = 1.0 - total * np.exp(log_front[series])
    fraction = x >= a + 1
    if fraction.any():
        aa, xx = a[fraction], x[fraction]
        tiny = 1e-300
        b = xx + 1.0 - aa
        c = np.full_like(b, 1.0 / tiny)
        d = 1.0 / b
        h = d.copy()
        for n in range(1, 10_000):
            an = -n * (n - aa)
            b = b + 2.0
            d = an * d + b
            d = np.where(np.abs(d) < tiny, tiny, d)
            c = b + an / c
            c = np.where(np.abs(c) < tiny, tiny, c)
            d = 1.0 / d
            delta = d * c
            h = h * delta
            if np.all(np.abs(delta - 1.0) <= 1e-15):
                break
        q[fraction] = np.exp(log_front[fraction]) * h
    return q


def chi2_isf(q: float, dof: np.ndarray) -> np.ndarray:
    """The chi-square value exceeded with probability ``q`` (``scipy.special.chdtri``).

    Parameters
    ----------
    q
        Upper-tail probability, in (0, 0.5] (quantiles at or above the median, where
        Newton's method from Wilson-Hilferty converges in a few steps).
    dof
        Degrees of freedom, an array of numbers > 0.

    Returns
    -------
    float64 array of ``dof``'s shape, relative accuracy ~1e-13: Newton's method on the
    regularized upper incomplete gamma ``Q(dof / 2, x / 2) = q`` from the
    Wilson-Hilferty approximation.
    """
    if not 0.0 < q <= 0.5:
        raise ValueError(f"chi2_isf: the tail probability must be in (0, 0.5], got {q}")
    k = np.asarray(dof, np.float64)
    if not np.all(k > 0):
        raise ValueError("chi2_isf: degrees of freedom must be positive")
    a = 0.5 * k
    # Wilson-Hilferty: (x / k)^(1/3) is nearly normal; its upper q quantile by bisection
    # of the normal tail (a scalar, once).
    lo, hi = -40.0, 40.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if 0.5 * math.erfc(mid / math.sqrt(2.0)) > q else (lo, mid)
    z = 0.5 * (lo + hi)
    v = 2.0 / (9.0 * k)
    x = np.maximum(k * (1.0 - v + z * np.sqrt(v)) ** 3, 1e-3 * k)
    log_gamma = np.array([math.lgamma(v) for v in a.ravel()]).reshape(a.shape)
    for _ in range(50):
        # d Q(a, x / 2) / dx = -pdf of chi-square(k) at x.
        pdf = np.exp((a - 1.0) * np.log(0.5 * x) - 0.5 * x - log_gamma) * 0.5
        step = (_regularized_upper_gamma(a, 0.5 * x) - q) / pdf
        x_new = np.where(x + step > 0, x + step, 0.5 * x)
        done = np.all(np.abs(x_new - x) <= 1e-14 * x_new)
        x = x_new
        if done:
            break
    return x
