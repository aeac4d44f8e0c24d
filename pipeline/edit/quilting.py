"""Time-varying texture synthesis (the paper's Fig. 10) by image quilting.

Efros and Freeman's quilting runs on the first and last frames together,
``I_0 = A phi(-O) + D`` and ``I_1 = A phi(R - O) + D`` (all five parameters,
each scaled by its spread so that none dominates the patch distance): the
same patches and seams make both larger images. R and O, which vary slowly,
are enlarged smoothly (bilinear), and A and D are recovered per pixel from
the two frames::

    A = (I_1 - I_0) / (phi(R - O) - phi(-O)),   D = I_0 - A phi(-O)

Where the curve barely moves between the two effective times (the pixel does
not change) ``A = 0`` and ``D = I_0``. Deterministic for a given seed.
"""

from __future__ import annotations

import numpy as np

from ..core.errors import InputError
from ..core.params import N_PARAMETERS
from ..core.staf import StafModel


def _overlap_cut(error: np.ndarray) -> np.ndarray:
    """Minimum-error boundary through an ``(rows, overlap)`` error band, top to bottom.

    Returns a boolean mask of the band: True where the new patch is kept.
    """
    rows, cols = error.shape
    cost = error.copy()
    for r in range(1, rows):
        left = np.concatenate([[np.inf], cost[r - 1, :-1]])
        right = np.concatenate([cost[r - 1, 1:], [np.inf]])
        cost[r] += np.minimum(np.minimum(left, cost[r - 1]), right)
    keep = np.zeros((rows, cols), bool)
    c = int(np.argmin(cost[-1]))
    for r in range(rows - 1, -1, -1):
        keep[r, c:] = True
        if r:
            lo, hi = max(c - 1, 0), min(c + 2, cols)
            c = lo + int(np.argmin(cost[r - 1, lo:hi]))
    return keep


def quilt(image: np.ndarray, out_shape, *, patch: int, overlap: int, seed: int = 0,
          tolerance: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Quilt a ``(H, W, C)`` image to ``out_shape``; returns the image and the owner map.

    The owner map is ``(H', W')`` int: which patch each pixel came from (seams
    lie between pixels of different owners).
    """
    h, w, c = image.shape
    if patch > min(h, w) or overlap >= patch or overlap < 1:
        raise InputError(f"synthesize: patch {patch} and overlap {overlap} need "
                         f"1 <= overlap < patch <= {min(h, w)} (the input's size)")
    rng = np.random.default_rng(seed)
    step = patch - overlap
    oh, ow = out_shape
    ny = int(np.ceil(max(oh - overlap, 1) / step))
    nx = int(np.ceil(max(ow - overlap, 1) / step))
    canvas = np.zeros((ny * step + overlap, nx * step + overlap, c))
    owner = np.full(canvas.shape[:2], -1)
    windows = np.lib.stride_tricks.sliding_window_view(image, (patch, patch), axis=(0, 1))
    windows = windows.transpose(0, 1, 3, 4, 2)  # (ny', nx', patch, patch, C)
    cand = windows.reshape(-1, patch, patch, c)
    for iy in range(ny):
        for ix in range(nx):
            y, x = iy * step, ix * step
            target = canvas[y:y + patch, x:x + patch]
            err = np.zeros(len(cand))
            if ix:
                err += ((cand[:, :, :overlap] - target[None, :, :overlap]) ** 2).sum((1, 2, 3))
            if iy:
                err += ((cand[:, :overlap] - target[None, :overlap]) ** 2).sum((1, 2, 3))
                if ix:  # the corner was counted twice
                    err -= ((cand[:, :overlap, :overlap] -
                             target[None, :overlap, :overlap]) ** 2).sum((1, 2, 3))
            best = err.min()
            choices = np.flatnonzero(err <= best * (1 + tolerance) + 1e-12)
            chosen = cand[rng.choice(choices)]
            keep = np.ones((patch, patch), bool)
            if ix:
                band = ((chosen[:, :overlap] - target[:, :overlap]) ** 2).sum(-1)
                keep[:, :overlap] &= _overlap_cut(band)
            if iy:
                band = ((chosen[:overlap] - target[:overlap]) ** 2).sum(-1)
                keep[:overlap] &= _overlap_cut(band.T).T
            region = canvas[y:y + patch, x:x + patch]
            region[keep] = chosen[keep]
            owner[y:y + patch, x:x + patch][keep] = iy * nx + ix
    return canvas[:oh, :ow], owner[:oh, :ow]


def synthesize(model: StafModel, out_shape, *, patch: int | None = None,
               overlap: int | None = None, seed: int = 0) -> tuple[StafModel, dict]:
    """A larger time-varying texture of the same material; returns the model and a report.

    ``patch`` defaults to a quarter of the input's smaller side (at least 8),
    ``overlap`` to a sixth of the patch. The report holds the seam statistic:
    the mean absolute jump between neighbouring pixels across patch seams,
    relative to the input's mean absolute jump between neighbours.
    """
    from scipy import ndimage

    from .edits import _edited

    oh, ow = map(int, out_shape)
    h, w = model.shape
    if model.n_curves > 1:
        raise InputError(f"synthesize: the model has {model.n_curves} curve sets; quilting "
                         "their labels is not supported yet")
    if oh < 1 or ow < 1:
        raise InputError(f"synthesize: output size must be positive, got {ow}x{oh}")
    patch = patch or max(8, min(h, w) // 4)
    overlap = overlap or max(2, patch // 6)
    i0, i1 = model.evaluate(0.0).astype(np.float64), model.evaluate(1.0).astype(np.float64)
    both = np.concatenate([i0, i1], -1)
    spread = both.reshape(-1, 2 * N_PARAMETERS).std(0)
    scale = np.where(spread > 0, spread, 1.0)
    quilted, owner = quilt(both / scale, (oh, ow), patch=patch, overlap=overlap, seed=seed)
    quilted *= scale
    q0, q1 = quilted[..., :N_PARAMETERS], quilted[..., N_PARAMETERS:]
    zoom = (oh / h, ow / w)
    R = np.stack([ndimage.zoom(model.R[..., k].astype(np.float64), zoom, order=1,
                               mode="nearest", grid_mode=True)[:oh, :ow]
                  for k in range(N_PARAMETERS)], -1)
    O = np.stack([ndimage.zoom(model.O[..., k].astype(np.float64), zoom, order=1,
                               mode="nearest", grid_mode=True)[:oh, :ow]
                  for k in range(N_PARAMETERS)], -1)
    R = np.maximum(R, np.float64(model.R.min()))  # bilinear of positive rates stays positive
    A = np.zeros((oh, ow, N_PARAMETERS))
    D = np.zeros_like(A)
    for k in range(N_PARAMETERS):
        phi = model.phi[k]
        p0, p1 = phi(-O[..., k]), phi(R[..., k] - O[..., k])
        span = np.abs(np.diff(phi.samples)).sum() if len(phi.samples) > 1 else 0.0
        moves = np.abs(p1 - p0) > 1e-6 * max(span, 1e-12)
        A[..., k] = np.where(moves, (q1[..., k] - q0[..., k]) / np.where(moves, p1 - p0, 1), 0)
        D[..., k] = q0[..., k] - A[..., k] * p0
    # Seams: the jump between neighbours of different patches, against the input's
    # jump between any neighbours (each parameter relative to its spread).
    across, within = [], []
    for axis in (0, 1):
        jump = (np.abs(np.diff(q0, axis=axis)) / scale[:N_PARAMETERS]).mean(-1)
        cut = np.diff(owner, axis=axis) != 0
        across.append(jump[cut])
        within.append((np.abs(np.diff(i0, axis=axis)) / scale[:N_PARAMETERS]).mean(-1).ravel())
    across = np.concatenate(across)
    base = float(np.concatenate(within).mean())
    report = {"size": [ow, oh], "patch": patch, "overlap": overlap, "seed": seed,
              "seam_jump_ratio": float(across.mean() / base) if across.size and base else 0.0,
              "seam_pairs": int(across.size)}
    edited = _edited(model, {"edit": "synthesize", **report}, A=A, D=D, R=R, O=O,
                     confidence=None, valid=None, identifiable=None)
    return edited, report
