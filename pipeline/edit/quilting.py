"""Time-varying texture synthesis (the paper's Fig. 10) by image quilting.

Efros and Freeman's quilting runs on the first and last frames together,
``I_0 = A phi(-O) + D`` and ``I_1 = A phi(R - O) + D`` (all five parameters,
each scaled by its spread so that none dominates the patch distance): the
same patches and seams make both larger images. Quilting cuts, it does not
blend, so every output texel is a copy of one input texel (its *source*).

The texels' timing (R and O) is, per ``timing``:

- ``"enlarge"`` (the paper's choice for its drying rock, whose overall drying
  pattern it keeps): R and O are enlarged smoothly (bilinear), and A and D are
  recovered per texel from the two frames::

      A = (I_1 - I_0) / (phi(R - O) - phi(-O)),   D = I_0 - A phi(-O)

  Where the enlarged timing cannot explain the quilted change (the curve barely
  moves between the two effective times, or the amplitude it needs is beyond
  the input's largest ``|A|``) the texel keeps its source's timing and factors
  instead: a near-zero denominator otherwise makes ``A`` and ``D`` huge and
  opposite, exact at t = 0 and 1 and wild everywhere else (a 1024^2 rusting
  synthesis had ``|A|`` up to 2e5). The report counts those texels.
- ``"quilt"`` (the paper's alternative, "texture synthesis of the rate and
  offset ... in a similar fashion"): every factor is its source's, so each
  texel changes exactly as an input texel does, at every time; what a sample
  with no overall pattern (rust spots, a uniform drying) tiles as.

Deterministic for a given seed.
"""

from __future__ import annotations

import numpy as np

from ..core.errors import InputError
from ..core.params import N_PARAMETERS, PARAMETER_NAMES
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


class _Windows:
    """Every ``patch x patch`` window of an ``(H, W, C)`` image, and how far each is from
    a target over the overlap a new patch shares with the quilt so far.

    That distance, the sum of squared differences over the overlap band ``M``, is
    ``sum_M c^2 - 2 sum_M c t + sum_M t^2`` at every window ``c`` at once: the squares
    from box sums of the image's squares (an integral image), the cross term as one
    correlation of the image with the masked target, through the image's spectrum
    (computed once). A window is then a few FFTs of the image's size, not a pass over
    every window's pixels: quilting 400^2 into 4096^2 needs ~2400 patches against
    ~90,000 windows of 100 x 100 x 10 values each.
    """

    def __init__(self, image: np.ndarray, patch: int, overlap: int):
        from scipy import fft

        h, w, _ = image.shape
        self.image, self.patch, self.overlap = image, patch, overlap
        self.count = (h - patch + 1, w - patch + 1)
        # Circular correlation of an H x W image with a patch-sized kernel wraps only
        # past H - patch, beyond every window's position: no padding is needed.
        self._size = (fft.next_fast_len(h, real=True), fft.next_fast_len(w, real=True))
        # Conjugated once: the correlation of the image with a kernel is then the
        # time-reversed convolution, with no conjugate per patch.
        self._spectrum = fft.rfft2(image.astype(np.float64), s=self._size, axes=(0, 1),
                                   workers=-1).conj()
        ny, nx = self.count
        self._reversed = (-np.arange(ny)[:, None] % self._size[0],
                          -np.arange(nx)[None, :] % self._size[1])
        squares = (image.astype(np.float64) ** 2).sum(-1)
        #: The largest squared norm of a pixel: the scale of the FFT's rounding.
        self.peak = float(squares.max())
        integral = np.zeros((h + 1, w + 1))
        integral[1:, 1:] = squares.cumsum(0).cumsum(1)
        self._squares = {shape: self._box(integral, *shape)
                         for shape in ((patch, overlap), (overlap, patch), (overlap, overlap))}

    def _box(self, integral: np.ndarray, rows: int, cols: int) -> np.ndarray:
        """The sum over the ``rows x cols`` box at every window's top left corner."""
        ny, nx = self.count
        return (integral[rows:rows + ny, cols:cols + nx] - integral[:ny, cols:cols + nx]
                - integral[rows:rows + ny, :nx] + integral[:ny, :nx])

    def window(self, index: int) -> np.ndarray:
        y, x = divmod(int(index), self.count[1])
        return self.image[y:y + self.patch, x:x + self.patch]

    def errors(self, target: np.ndarray, left: bool, top: bool) -> np.ndarray:
        """``(n_windows,)`` sum of squared differences to ``target`` (``patch x patch x
        C``) over its left and/or top overlap band; zeros where there is none."""
        from scipy import fft

        p, o = self.patch, self.overlap
        if not (left or top):
            return np.zeros(self.count[0] * self.count[1])
        band = np.zeros((p, p), bool)
        band[:, :o] |= left
        band[:o] |= top
        kernel = np.where(band[..., None], target, 0.0).astype(np.float64)
        # Only the kernel's first ``patch`` rows are non-zero: the row transforms of the
        # rest are zeros, so those are left out before the column transforms.
        spectrum = fft.fft(fft.rfft(kernel, n=self._size[1], axis=1, workers=-1),
                           n=self._size[0], axis=0, workers=-1)
        convolved = fft.irfft2(np.einsum("yxc,yxc->yx", self._spectrum, spectrum),
                               s=self._size, workers=-1)
        cross = convolved[self._reversed]
        squares = (left * self._squares[(p, o)] + top * self._squares[(o, p)]
                   - (left and top) * self._squares[(o, o)])
        # Rounding leaves a perfect match a hair below zero.
        return np.maximum(squares - 2 * cross + (kernel ** 2).sum(), 0.0).ravel()


def quilt(image: np.ndarray, out_shape, *, patch: int, overlap: int, seed: int = 0,
          tolerance: float = 0.1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quilt a ``(H, W, C)`` image to ``out_shape``; returns the image (the input's
    dtype), the owner map and the source map.

    Each patch is drawn at random among the windows within ``1 + tolerance`` of the
    smallest overlap error. The owner map is ``(H', W')`` int32: which patch each pixel
    came from (seams lie between pixels of different owners). The source map is
    ``(H', W')`` int32: the flat index (``row * W + col``) of the input pixel each
    output pixel copies (``image.reshape(-1, C)[source]`` is the quilt).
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
    canvas = np.zeros((ny * step + overlap, nx * step + overlap, c), image.dtype)
    owner = np.full(canvas.shape[:2], -1, np.int32)
    source = np.full(canvas.shape[:2], -1, np.int32)
    pixel_index = np.arange(h * w, dtype=np.int32).reshape(h, w)
    windows = _Windows(image, patch, overlap)
    # The rounding of the FFT's cross term, well below any difference that matters.
    slack = 1e-9 * windows.peak * patch * overlap
    for iy in range(ny):
        for ix in range(nx):
            y, x = iy * step, ix * step
            target = canvas[y:y + patch, x:x + patch]
            err = windows.errors(target, left=ix > 0, top=iy > 0)
            choices = np.flatnonzero(err <= err.min() * (1 + tolerance) + slack)
            index = int(rng.choice(choices))
            chosen = windows.window(index)
            wy, wx = divmod(index, windows.count[1])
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
            source[y:y + patch, x:x + patch][keep] = \
                pixel_index[wy:wy + patch, wx:wx + patch][keep]
    return canvas[:oh, :ow], owner[:oh, :ow], source[:oh, :ow]


def synthesize(model: StafModel, out_shape, *, patch: int | None = None,
               overlap: int | None = None, seed: int = 0,
               timing: str = "enlarge") -> tuple[StafModel, dict]:
    """A larger time-varying texture of the same material; returns the model and a report.

    ``patch`` defaults to a quarter of the input's smaller side (at least 8),
    ``overlap`` to a sixth of the patch. ``timing``: ``"enlarge"`` (R and O enlarged,
    the paper's) or ``"quilt"`` (R and O by the same patches), as the module says.
    The report holds the seam statistic (the mean absolute jump between neighbouring
    pixels across patch seams, relative to the input's mean absolute jump between
    neighbours) and, enlarging, ``source_timing_texels``: per parameter, the texels
    that kept their source's timing.
    """
    from .edits import _edited

    oh, ow = map(int, out_shape)
    h, w = model.shape
    if model.n_curves > 1:
        raise InputError(f"synthesize: the model has {model.n_curves} curve sets; quilting "
                         "their labels is not supported yet")
    if oh < 1 or ow < 1:
        raise InputError(f"synthesize: output size must be positive, got {ow}x{oh}")
    if timing not in TIMINGS:
        raise InputError(f"synthesize: timing must be one of {TIMINGS}, got {timing!r}")
    patch = patch or max(8, min(h, w) // 4)
    overlap = overlap or max(2, patch // 6)
    # float32 throughout at the output's size (what the model stores): a 4096^2 quilt of
    # both frames is 670 MB in float32, 1.3 GB in float64.
    i0, i1 = model.evaluate(0.0), model.evaluate(1.0)
    both = np.concatenate([i0, i1], -1)
    spread = both.reshape(-1, 2 * N_PARAMETERS).std(0, dtype=np.float64)
    scale = np.where(spread > 0, spread, 1.0).astype(np.float32)
    quilted, owner, source = quilt(both / scale, (oh, ow), patch=patch, overlap=overlap,
                                   seed=seed)
    del quilted  # every texel is its source's: the frames are gathered from the input
    q0 = i0.reshape(-1, N_PARAMETERS)[source]
    # Seams: the jump between neighbours of different patches, against the input's
    # jump between any neighbours (each parameter relative to its spread).
    across, within = [], []
    for axis in (0, 1):
        jump = (np.abs(np.diff(q0, axis=axis)) / scale[:N_PARAMETERS]).mean(-1)
        cut = np.diff(owner, axis=axis) != 0
        across.append(jump[cut])
        within.append((np.abs(np.diff(i0, axis=axis)) / scale[:N_PARAMETERS]).mean(-1).ravel())
    del owner, jump
    across = np.concatenate(across).astype(np.float64)
    base = float(np.concatenate(within).astype(np.float64).mean())
    copied = {key: getattr(model, key).reshape(-1, N_PARAMETERS)[source]
              for key in ("A", "D", "R", "O")}
    report = {"size": [ow, oh], "patch": patch, "overlap": overlap, "seed": seed,
              "timing": timing,
              "seam_jump_ratio": float(across.mean() / base) if across.size and base else 0.0,
              "seam_pairs": int(across.size)}
    if timing == "enlarge":
        q1 = i1.reshape(-1, N_PARAMETERS)[source]
        kept = _enlarged_timing(model, copied, q0, q1, (oh / h, ow / w))
        report["source_timing_texels"] = dict(zip(PARAMETER_NAMES, kept, strict=True))
        del q1
    del q0
    per_texel = {key: getattr(model, key).reshape(h * w, *getattr(model, key).shape[2:])
                 [source] for key in ("confidence", "valid", "identifiable")} \
        if timing == "quilt" else dict.fromkeys(("confidence", "valid", "identifiable"))
    edited = _edited(model, {"edit": "synthesize", **report}, **copied, **per_texel)
    return edited, report


#: How :func:`synthesize` times the output's texels.
TIMINGS = ("enlarge", "quilt")


def _enlarged_timing(model: StafModel, copied: dict, q0: np.ndarray, q1: np.ndarray,
                     zoom: tuple[float, float]) -> list[int]:
    """Put the enlarged R and O, and the A and D that reproduce the quilted frames
    ``q0``, ``q1`` with them, into ``copied`` (``{factor: (H', W', 5)}``, the source
    texels' factors), wherever the enlarged timing can explain the change; returns,
    per parameter, how many texels keep their source's."""
    from scipy import ndimage

    oh, ow = q0.shape[:2]
    kept = []
    for k in range(N_PARAMETERS):
        R, O = (np.maximum(ndimage.zoom(factor[..., k].astype(np.float64), zoom, order=1,
                                        mode="nearest", grid_mode=True)[:oh, :ow],
                           floor).astype(np.float32)
                for factor, floor in ((model.R, model.R[..., k].min()), (model.O, -np.inf)))
        phi = model.phi[k]
        p0, p1 = phi(-O), phi(R - O)
        span = np.abs(np.diff(phi.samples)).sum() if len(phi.samples) > 1 else 0.0
        moves = np.abs(p1 - p0) > 1e-6 * max(span, 1e-12)
        A = np.where(moves, (q1[..., k] - q0[..., k]) / np.where(moves, p1 - p0, 1), 0)
        # An amplitude the sample never has: the enlarged timing cannot make this change.
        largest = float(np.abs(model.A[..., k]).max())
        explained = moves & (np.abs(A) <= largest) | ~moves & (q1[..., k] == q0[..., k])
        for key, value in (("R", R), ("O", O), ("A", A), ("D", q0[..., k] - A * p0)):
            copied[key][..., k] = np.where(explained, value, copied[key][..., k])
        kept.append(int(explained.size - explained.sum()))
    return kept
