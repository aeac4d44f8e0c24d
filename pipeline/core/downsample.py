"""Coarser factor maps that evaluate like the fine ones average: mip levels, trimmed maps.

A renderer that minifies a texture reads a coarse MIP level, and a trimmed
asset (``staf publish --resolution``) has coarser maps. What a coarse texel
should show is the average over its footprint of what the fine texels
evaluate to, ``mean_i (A_i phi(R_i t - O_i) + D_i)``; averaging the factors
instead (box-filtered maps, what ``maketx`` and ``glGenerateMipmap`` make)
feeds their mean through the non-linear curve, and a texel whose neighbours
change at different times (a front of rust passing) changes at their mean
time with their mean amplitude, too early for some of it and too late for the
rest, wherever the change is not linear.

:func:`fit_downsampled` fits each coarse texel's ``(A, D, R, O)`` (Eq. 6, the
same curve) to the footprint average of the fine evaluations over a range of
times, from the footprint's mean log R and O with a weak prior towards them
(so neighbouring coarse texels stay on one branch, as the fine ones are:
:mod:`pipeline.fit.coherence`). :func:`mip_levels` does it for every level of
a MIP chain (each dimension halved, rounded down, to 1 x 1: the levels
OpenEXR, OpenImageIO and Hgi agree on).

Footprints are areas of texture space: a coarse texel of a level ``(h, w)``
covers ``[i H / h, (i + 1) H / h) x [j W / w, (j + 1) W / w)`` of the fine
map, partial fine texels weighted by the area they share.
"""

from __future__ import annotations

import numpy as np

from .eq6 import solve_eq6
from .errors import InputError
from .params import N_PARAMETERS, PARAMETER_NAMES
from .staf import StafModel

#: Times the coarse texels are fitted over by default: the capture and a quarter of it
#: extrapolated on each side (renderers are asked for both).
FIT_TIMES = np.linspace(-0.25, 1.25, 61)
#: Times :func:`downsample_error` reports.
CHECK_TIMES = (0.0, 0.5, 1.0, 1.25)


def mip_shapes(shape: tuple[int, int]) -> list[tuple[int, int]]:
    """``(h, w)`` of MIP levels 1, 2 ... of a ``shape`` map: halved, rounded down, to 1 x 1."""
    h, w = shape
    out = []
    while h > 1 or w > 1:
        h, w = max(1, h // 2), max(1, w // 2)
        out.append((h, w))
    return out


def footprint_weights(n_fine: int, n_coarse: int):
    """``(n_coarse, n_fine)`` sparse: row i the share of each fine texel in coarse texel
    i's footprint ``[i n_fine / n_coarse, (i + 1) n_fine / n_coarse)`` (rows sum to 1)."""
    from scipy.sparse import csr_array

    edges = np.arange(n_coarse + 1) * (n_fine / n_coarse)
    first = np.floor(edges[:-1]).astype(int)
    width = int(np.ceil(n_fine / n_coarse)) + 1  # fine texels a footprint can touch
    j = np.minimum(first[:, None] + np.arange(width)[None, :], n_fine - 1)
    overlap = np.clip(np.minimum(edges[1:, None], j + 1) - np.maximum(edges[:-1, None], j),
                      0.0, None)
    overlap[:, 1:] *= j[:, 1:] != j[:, :-1]  # clamped repeats of the last texel
    rows = np.repeat(np.arange(n_coarse), width)
    weights = csr_array((overlap.ravel(), (rows, j.ravel())), shape=(n_coarse, n_fine))
    return weights.multiply(1.0 / weights.sum(axis=1)[:, None]).tocsr()


def footprint_average(maps: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """``(H, W, ...)`` maps (any real or boolean type) averaged over the footprints of a
    ``shape`` grid: ``(h, w, ...)`` float32, each channel summed in float64 on its own
    (a 4096^2 model's five-channel map whole in float64, with its transposes, was 1.4 GB
    at the end of its MIP fit)."""
    maps = np.asarray(maps)
    H, W = maps.shape[:2]
    weights = footprint_weights(H, shape[0]), footprint_weights(W, shape[1])
    channels = maps.reshape(H, W, -1)
    out = np.empty((*shape, channels.shape[2]), np.float32)
    for c in range(channels.shape[2]):
        out[..., c] = _weighted_average(channels[..., c], *weights)
    return out.reshape(*shape, *maps.shape[2:])


def _weighted_average(maps: np.ndarray, rows_weights, cols_weights) -> np.ndarray:
    """``(H, W, ...)`` maps through ``(h, H)`` row and ``(w, W)`` column footprint weights:
    ``(h, w, ...)`` (float64)."""
    maps = np.asarray(maps, np.float64)
    H, W = maps.shape[:2]
    rest = maps.shape[2:]
    h, w = rows_weights.shape[0], cols_weights.shape[0]
    rows = rows_weights @ maps.reshape(H, -1)                            # (h, W * rest)
    cols = rows.reshape(h, W, -1).transpose(1, 0, 2).reshape(W, -1)      # (W, h * rest)
    out = cols_weights @ cols                                            # (w, h * rest)
    return out.reshape(w, h, *rest).swapaxes(0, 1)


#: Coarse texels x times a band of Eq. 6 solves reads at most: a 4096^2 model's level 1
#: at 61 times, whole, was 2 GB of targets in one solve (and a band's work arrays are
#: several times its targets).
BAND_VALUES = 1 << 21
#: Fine rows evaluated at once when averaging into the levels.
FINE_ROWS = 256
#: Levenberg-Marquardt runs per coarse texel: from the best of its five starts (the
#: footprint's mean and its quarters' texels), ranked by their cost before any step.
#: On a 256^2 rusting model with noisy R and O, three instead of five left every
#: level's worst RMS error within 1.5% of itself (2.35e-2 against 2.32e-2 of the
#: range at level 1) and its largest error the same, in 60% of the time.
LM_STARTS = 3


def _bands(n_rows: int, values_per_row: int):
    """Slices of rows in bands of at most :data:`BAND_VALUES` values (one row at least)."""
    step = max(1, BAND_VALUES // max(values_per_row, 1))
    for r0 in range(0, n_rows, step):
        yield slice(r0, min(n_rows, r0 + step))


def fit_downsampled(model: StafModel, shapes, times=FIT_TIMES, *,
                    prior_weight: float = 1e-4) -> list[StafModel]:
    """Coarser models of ``model``, one per ``(h, w)`` of ``shapes``, each texel's factors
    fitted to the footprint average of the fine evaluations at ``times``.

    Parameters
    ----------
    model
        A one-curve-set model (several sets: :class:`InputError`; a coarse texel
        would need the curve of every set it covers).
    shapes
        ``(h, w)`` sizes, each at most the model's.
    times
        ``(S,)`` global times to fit over (at least 2 distinct).
    prior_weight
        The prior towards the footprint's mean log R and O, in squared units of
        the parameter's range per unit of log R and of O (the coarse texel's fit
        decides wherever the average pins its factors down).

    Returns
    -------
    list of :class:`StafModel` (same curves and times; confidence and validity
    box-averaged, identifiability where the whole footprint is identifiable).
    """
    if model.n_curves > 1:
        raise InputError(f"downsampling: the model has {model.n_curves} curve sets; "
                         "fitted coarse levels of those are not supported yet")
    times = np.asarray(times, np.float64)
    if np.unique(times).size < 2 or not np.isfinite(times).all():
        raise InputError("downsampling: need at least two distinct finite times")
    shapes = [tuple(int(n) for n in s) for s in shapes]
    for h, w in shapes:
        if not (1 <= h <= model.shape[0] and 1 <= w <= model.shape[1]):
            raise InputError(f"downsampling: a {w}x{h} level of a {model.shape[1]}x"
                             f"{model.shape[0]} model")
    maps = [{key: np.empty((h, w, N_PARAMETERS), np.float32) for key in "ADRO"}
            for h, w in shapes]
    H, W = model.shape
    weights = [(footprint_weights(H, h), footprint_weights(W, w)) for h, w in shapes]
    chunks = [slice(r0, min(H, r0 + FINE_ROWS)) for r0 in range(0, H, FINE_ROWS)]
    for k in range(N_PARAMETERS):
        # The weak prior's scale: the range the parameter's texels can take at any time
        # (phi is clamped to its samples' range), known before any coarse row is solved.
        low, high = model.phi[k].samples.min(), model.phi[k].samples.max()
        a, d = model.A[..., k], model.D[..., k]
        spread = float((d + np.maximum(a * low, a * high)).max()
                       - (d + np.minimum(a * low, a * high)).min()) or 1.0
        levels = [_Level(model, k, shape, level_weights, times, prior_weight * spread**2,
                         maps[i]) for i, (shape, level_weights)
                  in enumerate(zip(shapes, weights, strict=True))]
        # The fine model a chunk of rows and a time at a time: the fine stack of every
        # time (8 GB in float64 at 4096^2) is never held, nor a level's targets at every
        # time (1 GB for level 1), only the rows that a chunk's footprints reach; each
        # coarse row is solved once its footprint's last fine row has been averaged in.
        for c, rows in enumerate(chunks):
            for level in levels:
                level.reach(rows)
            for j, t in enumerate(times):
                fine = model.parameter(k, float(t), rows)
                for level in levels:
                    level.add(fine, j)
            for level in levels:
                level.solve_until(chunks[c + 1].start if c + 1 < len(chunks) else H)
    out = []
    for level, shape in enumerate(shapes):
        out.append(StafModel(
            **maps[level], phi=model.phi, time=model.time,
            confidence=footprint_average(model.confidence, shape),
            valid=footprint_average(model.valid, shape) > 0.5,
            identifiable=footprint_average(model.identifiable, shape) > 1 - 1e-6,
            metadata={**(model.metadata or {}), "downsampled_from": list(model.shape)}))
    return out


class _Level:
    """One coarse level of :func:`fit_downsampled` for one parameter: the footprint
    averages, at every time, of the coarse rows that the fine rows seen so far reach,
    each row solved (Eq. 6) into ``maps`` once its footprint is complete."""

    def __init__(self, model, k, shape, weights, times, w_prior, maps):
        self.model, self.k, self.shape, self.times = model, k, shape, times
        rows_w, self.cols_w = weights
        self.rows_w = rows_w.copy()
        self.rows_w.eliminate_zeros()
        self.rows_w.sort_indices()
        indptr, indices = self.rows_w.indptr, self.rows_w.indices
        # The first and last fine row of each coarse row's footprint (both increasing).
        self.first_fine, self.last_fine = indices[indptr[:-1]], indices[indptr[1:] - 1]
        self.w_prior, self.maps = w_prior, maps
        self.ref_r = np.exp(_weighted_average(np.log(model.R[..., k]), *weights))
        self.ref_o = _weighted_average(model.O[..., k], *weights)
        self.quarters = (_quarter_texels(model.shape[0], shape[0]),
                         _quarter_texels(model.shape[1], shape[1]))
        self.base = 0  # the first coarse row not solved yet; targets hold rows base..
        self.targets = np.zeros((0, shape[1], times.size))  # summed in float64

    def reach(self, fine_rows: slice) -> None:
        """The coarse rows whose footprints ``fine_rows`` reach, with room for them."""
        self.lo = int(np.searchsorted(self.last_fine, fine_rows.start))
        self.hi = int(np.searchsorted(self.first_fine, fine_rows.stop))
        self.chunk_w = self.rows_w[self.lo:self.hi, fine_rows]
        more = self.hi - self.base - self.targets.shape[0]
        if more > 0:
            self.targets = np.concatenate(
                [self.targets, np.zeros((more, *self.targets.shape[1:]))])

    def add(self, fine: np.ndarray, j: int) -> None:
        """Average a chunk's ``(rows, W)`` fine values at time ``j`` into its rows."""
        part = self.cols_w @ (self.chunk_w @ fine).T                # (w, rows reached)
        self.targets[self.lo - self.base:self.hi - self.base, :, j] += part.T

    def solve_until(self, fine_row: int) -> None:
        """Solve the coarse rows whose footprints end before fine row ``fine_row``."""
        model, k, (_, w), times = self.model, self.k, self.shape, self.times
        complete = int(np.searchsorted(self.last_fine, fine_row))
        (qy0, qy1), quarters_x = self.quarters
        for band in _bands(complete - self.base, w * times.size):
            rows = slice(self.base + band.start, self.base + band.stop)
            target = self.targets[band].reshape(-1, times.size).astype(np.float32)
            # Starts: the footprint's mean, and the texels at its quarters' centres (the
            # average of texels that change at different times may follow one of them).
            starts = [(self.ref_r[rows].reshape(-1), self.ref_o[rows].reshape(-1))] + [
                (model.R[..., k][iy[rows]][:, ix].reshape(-1),
                 model.O[..., k][iy[rows]][:, ix].reshape(-1))
                for iy in (qy0, qy1) for ix in quarters_x]
            res = solve_eq6(times, target, np.ones(target.shape, np.float32), model.phi[k],
                            grid=0, starts=min(LM_STARTS, len(starts)), init=starts,
                            prior=(*starts[0], self.w_prior, self.w_prior))
            for key, v in (("A", res.A), ("D", res.D), ("R", res.R), ("O", res.O)):
                self.maps[key][rows, :, k] = v.reshape(-1, w)
        self.targets = self.targets[complete - self.base:]
        self.base = complete


def _quarter_texels(n_fine: int, n_coarse: int) -> tuple[np.ndarray, np.ndarray]:
    """The fine texel at the centre of each half of every coarse texel's footprint."""
    size = n_fine / n_coarse
    start = np.arange(n_coarse) * size
    return tuple(np.minimum((start + f * size).astype(int), n_fine - 1) for f in (0.25, 0.75))


def box_downsampled(model: StafModel, shape) -> StafModel:
    """The model with each factor map averaged over the footprints (what box-filtered
    texture levels hold): the baseline :func:`fit_downsampled` is measured against."""
    maps = {key: footprint_average(getattr(model, key), shape) for key in "ADRO"}
    return StafModel(**maps, phi=model.phi, time=model.time, extra_phi=model.extra_phi)


def mip_levels(model: StafModel, times=FIT_TIMES) -> list[StafModel]:
    """Fitted MIP levels 1, 2 ... (:func:`mip_shapes`) of ``model``."""
    return fit_downsampled(model, mip_shapes(model.shape), times)


def downsample_error(model: StafModel, coarse: StafModel, times=CHECK_TIMES) -> dict:
    """How well ``coarse`` predicts the footprint averages of ``model``'s evaluations.

    Per parameter: the RMS and the largest absolute difference over texels and
    ``times`` between the coarse model and the average of the fine one, both as
    evaluated (not clamped), relative to the parameter's range over the fine
    model's texels and times.
    """
    return levels_error(model, [coarse], times)[0]


def levels_error(model: StafModel, levels, times=CHECK_TIMES) -> list[dict]:
    """:func:`downsample_error` of each coarse model of ``levels`` (the fine model
    evaluated once for all)."""
    out = [{} for _ in levels]
    H, W = model.shape
    weights = [(footprint_weights(H, coarse.shape[0]), footprint_weights(W, coarse.shape[1]))
               for coarse in levels]
    for k, name in enumerate(PARAMETER_NAMES):
        # A time at a time, the range too: a 4096^2 model's fine evaluations at a shot's
        # 64 times were 4 GB held at once.
        low, high = np.inf, -np.inf
        sq, worst = [0.0] * len(levels), [0.0] * len(levels)
        for t in times:
            fine = model.parameter(k, float(t))
            low, high = min(low, float(fine.min())), max(high, float(fine.max()))
            for i, (coarse, level_weights) in enumerate(zip(levels, weights, strict=True)):
                err = coarse.parameter(k, float(t)) - _weighted_average(fine, *level_weights)
                sq[i] += float(np.sum(err**2))
                worst[i] = max(worst[i], float(np.abs(err).max()))
        span = high - low or 1.0
        for i, (errors, coarse) in enumerate(zip(out, levels, strict=True)):
            errors[name] = {"rms": float(np.sqrt(sq[i] / (len(times) * coarse.A[..., k].size))
                                         / span),
                            "max": worst[i] / span}
    return out
