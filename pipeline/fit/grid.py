"""Image-wide operations on the STAF fit's per-pixel maps: the nearest valid pixel, the
4-connected regions, the separable 5x5 median and the 4-neighbour mean.

What ``scipy.ndimage`` and ``scipy.sparse.csgraph`` gave the fit, without their import
(with ``scipy.interpolate``'s, 0.2 s of every ``staf fit staf``; the fit imports no
scipy at all): the first two compiled (``_grid.c``), the others NumPy. Maps are
``(H, W)`` arrays or their flat ``(H * W,)`` form, row-major; edges replicate, as
``mode="nearest"``.
"""

from __future__ import annotations

import numpy as np

from ..core.kernels import call


def nearest_valid(valid: np.ndarray) -> np.ndarray:
    """Per pixel, the flat index of the nearest pixel (Euclidean) where ``valid``.

    Parameters
    ----------
    valid
        ``(H, W)`` bool.

    Returns
    -------
    ``(H * W,)`` int64: a valid pixel's own index; between equally near ones the upper
    row, then the left column; -1 everywhere when no pixel is valid.
    """
    if valid.ndim != 2:
        raise ValueError(f"valid must be an (H, W) map, got shape {valid.shape}")
    h, w = valid.shape
    nearest = np.empty(h * w, np.int64)
    if call("staf_nearest_valid", h, w, np.ascontiguousarray(valid, np.uint8), nearest):
        raise MemoryError("nearest_valid: out of memory")
    return nearest


def regions(right: np.ndarray, down: np.ndarray) -> np.ndarray:
    """The 4-connected regions of a grid whose neighbours are linked where told.

    Parameters
    ----------
    right
        ``(H, W - 1)`` bool: pixel ``(y, x)`` is linked to ``(y, x + 1)``.
    down
        ``(H - 1, W)`` bool: pixel ``(y, x)`` is linked to ``(y + 1, x)``.

    Returns
    -------
    ``(H * W,)`` int64 labels 0, 1, ... numbered in the order of each region's first
    pixel (flat index); a pixel without links is a region of its own.
    """
    h, w1 = right.shape
    w = w1 + 1
    if down.shape != (h - 1, w):
        raise ValueError(f"links right {right.shape} and down {down.shape} disagree on "
                         "the grid")
    labels = np.empty(h * w, np.int64)
    if call("staf_regions", h, w, np.ascontiguousarray(right, np.uint8),
            np.ascontiguousarray(down, np.uint8), labels) < 0:
        raise MemoryError("regions: out of memory")
    return labels


def _median3(x, y, z):
    return np.maximum(np.minimum(x, y), np.minimum(np.maximum(x, y), z))


def _median_along(f: np.ndarray, axis: int) -> np.ndarray:
    """The median of 5 along ``axis`` (edges replicated), as a selection network: of
    two sorted pairs, the larger minimum and the smaller maximum hold the median with
    the fifth (whole arrays at a time: 2.3x faster than a partition of each window).
    Each output is one of its inputs, as the partition's is."""
    pad = [(0, 0), (0, 0)]
    pad[axis] = (2, 2)
    g = np.pad(f, pad, mode="edge")
    n = f.shape[axis]
    a, b, c, d, e = (g[(slice(None),) * axis + (slice(i, i + n),)] for i in range(5))
    return _median3(np.maximum(np.minimum(a, b), np.minimum(c, d)),
                    np.minimum(np.maximum(a, b), np.maximum(c, d)), e)


def median5(f: np.ndarray) -> np.ndarray:
    """Separable 5x5 median of an ``(H, W)`` map: the median of 5 along each row, then
    of those along each column (robust like the square one, a fraction of its cost)."""
    return _median_along(_median_along(f, 1), 0)


def neighbour_mean(f: np.ndarray) -> np.ndarray:
    """Mean of the four neighbours of every pixel of an ``(H, W)`` map."""
    g = np.pad(f, 1, mode="edge")
    # Summed up, left, right, down: the order of scipy.ndimage.convolve's taps, whose
    # results these were.
    return 0.25 * (((g[:-2, 1:-1] + g[1:-1, :-2]) + g[1:-1, 2:]) + g[2:, 1:-1])


def box3_count(mask: np.ndarray) -> np.ndarray:
    """Per pixel of an ``(H, W)`` bool map, how many of its 3x3 neighbourhood (itself
    included, edges replicated) are True: ``(H, W)`` int, 0-9."""
    g = np.pad(np.asarray(mask, np.int16), 1, mode="edge")
    rows = g[:-2] + g[1:-1] + g[2:]
    return rows[:, :-2] + rows[:, 1:-1] + rows[:, 2:]
