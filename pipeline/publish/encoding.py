"""Texture encodings of a published model, chosen by the error they cause (issues 20, 39).

Each factor texture gets the cheapest encoding that stays within two budgets:

- **The parameters** (:data:`ERROR_BUDGET`, lossless codecs): half float when the
  model evaluated from the half values stays within it of each parameter's range,
  and otherwise float32 with its mantissa rounded to the fewest bits that do (bit
  rounding: the dropped bits are zeros, which the EXR's zip compression stores in
  next to nothing). This is the whole choice with ``lossy=False``.
- **The image** (:data:`DISPLAY_BUDGET`): what the stored values do to rendered
  radiance seen through the display (:mod:`pipeline.publish.display_error`), in
  8-bit display steps at the 99.9th percentile over texels, times
  (:data:`DISPLAY_TIMES`) and light and view directions. Against it, half floats
  with fewer mantissa bits (zip) and DWAB at several levels (OpenEXR's lossy DCT
  codec, which every consumer here reads: Storm, Mitsuba, Blender) are tried
  (:data:`ZIP_LADDER`, :data:`DWAB_LADDER`); one is taken when it is within the
  texture's share of the budget and at most :data:`LOSSY_SHARE` of the lossless
  choice's bytes. HTJ2K is lossless in OpenEXR 3.5 and larger than zip on these
  maps, and Mitsuba 3.9 cannot read it: it is not a candidate.

An encoding's error is measured with the other textures exact. A texture's share
of the display budget starts at half of it (four factor textures make each
parameter; independent errors add in quadrature); the whole asset, every texture
as stored, is then rendered against the exact model, and while it is over the
budget every share is halved and the choice made again.

The errors are measured on a sample (:class:`_Sample`): up to :data:`SAMPLE_TILES`
whole tiles of the texture's 64 x 64 tiling (:data:`TILE`; the whole map when it
is smaller), so that a lossy codec errs on them exactly as in the published file;
their bytes, scaled to the map, rank the candidates. The display error is measured
on up to :data:`DISPLAY_TEXELS` of those texels.

What the encodings weigh, on a 400x400 synthetic rusting model with its MIP
levels (``benchmarks/bench_publish.py``): float32 17 MB, half 5.6 MB, float32
rounded to 11 bits 9.9 MB; among EXR's lossless compressions zip is the
smallest on these data (piz, rle and none are 10-50% larger). Bytes against
display error per candidate: ``benchmarks/bench_encodings.py``.

Half floats carry 11 significant bits, so the model is first put in the gauge
where that matters least (:meth:`~pipeline.core.staf.StafModel.texture_gauge`).
"""

from __future__ import annotations

import os
import tempfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..core.errors import StafError
from ..core.params import PARAMETER_GROUPS, PARAMETER_MINIMUM, PARAMETER_NAMES
from . import display_error as de

#: Largest evaluation error a texture's lossless encoding may add, as a fraction of each
#: parameter's range over the sampled texels and :data:`TIMES`.
ERROR_BUDGET = 1e-3
#: Global times the parameter error is measured at: the window the MIP levels are
#: fitted over (:data:`pipeline.core.downsample.FIT_TIMES`), every other time of it.
TIMES = np.linspace(-0.25, 1.25, 31)
#: Largest display error of the whole asset: 8-bit display steps at the 99.9th
#: percentile (:mod:`pipeline.publish.display_error`). Half a step: the stored values
#: move a displayed 8-bit value by at most one code in all but one texel in a thousand.
DISPLAY_BUDGET = 0.5
#: Global times the display error is measured at (the same window).
DISPLAY_TIMES = np.linspace(-0.25, 1.25, 9)
#: EXR compression of a lossless texture: the smallest on these data.
COMPRESSION = "zip"
#: The factor textures, each one file of its group's channels.
FACTORS = ("A", "D", "R", "O")
HALF_MAX = float(np.finfo(np.float16).max)
FLOAT_BITS = 23
HALF_BITS = 10
#: Hio's OpenEXR reader (Storm's) reads a header in pages of this many bytes, and a
#: file inside a ``.usdz`` gives nothing for a read past its end (OpenUSD 26's
#: ``usdzResolver``), so Storm cannot open a packaged EXR shorter than a page: a
#: published texture is at least this long.
EXR_HEADER_PAGE = 4096
#: Side of the textures' tiles (texels): what a lossy codec compresses as one block.
TILE = 64
#: Tiles the errors and bytes are measured on, at most.
SAMPLE_TILES = 32
#: Texels of those the display error is measured on, at most.
DISPLAY_TEXELS = 1 << 14
#: Lossy candidates, each ``(mantissa bits of a half, compression)``, tried against the
#: display budget in two ladders of growing error: half floats with fewer bits (zip),
#: and DWAB at growing levels (its quantization; 45 is OpenEXR's default).
ZIP_LADDER = ((9, "zip"), (8, "zip"), (7, "zip"), (6, "zip"), (5, "zip"), (4, "zip"))
DWAB_LADDER = ((10, "dwab:5"), (10, "dwab:15"), (10, "dwab:45"), (10, "dwab:135"))
#: A lossy candidate is taken only at this share of the lossless choice's bytes or less.
LOSSY_SHARE = 0.9


@dataclass(frozen=True)
class Encoding:
    """How one texture is stored: EXR ``pixel_type`` (``"half"`` or ``"float"``),
    the mantissa bits kept (10 or fewer for half; 11-23 for float, 23 exact) and the
    compression (``"zip"``, or ``"dwab:LEVEL"``: lossy); ``max_error``: the evaluation
    error it adds (fraction of the parameter's range, largest over the texture's
    channels); ``display_error``: the display error it adds alone (steps, 99.9th
    percentile, first order)."""

    pixel_type: str
    mantissa_bits: int
    compression: str = COMPRESSION
    max_error: float = 0.0
    display_error: float = 0.0

    @property
    def lossy(self) -> bool:
        """Whether the codec itself loses (the values read back are not :meth:`stored`)."""
        return self.compression.startswith("dwa")

    @property
    def name(self) -> str:
        bits = "" if self.mantissa_bits in (HALF_BITS, FLOAT_BITS) else f"-{self.mantissa_bits}"
        return f"{self.pixel_type}{bits}/{self.compression}"

    def stored(self, values: np.ndarray) -> np.ndarray:
        """``values`` (float32, any shape) as a reader of the file gets them back, but
        for a lossy codec's own loss (which only the file has)."""
        return round_mantissa(values, self.mantissa_bits)

    def as_dict(self) -> dict:
        return {"pixel_type": self.pixel_type, "mantissa_bits": self.mantissa_bits,
                "compression": self.compression, "max_error": self.max_error,
                "display_error": self.display_error}


EXACT = Encoding("float", FLOAT_BITS)


def round_mantissa(values: np.ndarray, bits: int) -> np.ndarray:
    """``values`` rounded to nearest with ``bits`` mantissa bits, as float32.

    ``bits``: 10 gives IEEE half (values beyond +-65504 become inf), 1-9 half with
    the low ``10 - bits`` mantissa bits zero, 11-23 float32 with the low ``23 - bits``
    mantissa bits zero (23: unchanged). Rounding may carry into the exponent, which
    is still the nearest value.
    """
    values = np.asarray(values, np.float32)
    if not 1 <= bits <= FLOAT_BITS:
        raise ValueError(f"mantissa bits must be 1-10 (half) or 11-23 (float), got {bits}")
    drop = FLOAT_BITS - bits
    if drop == 0:
        return values.copy()
    raw = values.view(np.uint32).astype(np.uint64)
    rounded = ((raw + (1 << (drop - 1))) >> drop) << drop
    finite = np.isfinite(values)  # inf and NaN keep their bits
    out = np.where(finite, rounded.astype(np.uint32), raw.astype(np.uint32)).view(np.float32)
    if bits <= HALF_BITS:  # already on half's grid wherever half is normal
        with np.errstate(over="ignore"):
            return (values if bits == HALF_BITS else out).astype(np.float16).astype(np.float32)
    return out


def write_tiled(path: Path, levels: list[np.ndarray], encoding: Encoding,
                padding: str = "") -> None:
    """A tiled (:data:`TILE`) EXR of ``levels`` (``(h, w, C)`` float32 each: the image,
    then its MIP levels, as they are) stored as ``encoding`` says; ``padding``: a
    ``stafHeaderPadding`` header string on the first level."""
    from ..core.folders import write_failure_reason
    from ..core.interrupts import native

    oiio = native("OpenImageIO")
    out = oiio.ImageOutput.create(str(path))
    if out is None:
        raise StafError(f"{path}: OpenImageIO cannot write it ({oiio.geterror()})")
    try:
        for i, level in enumerate(levels):
            data = np.ascontiguousarray(level, np.float32)
            spec = oiio.ImageSpec(data.shape[1], data.shape[0], data.shape[2],
                                  encoding.pixel_type)
            spec.tile_width = spec.tile_height = TILE
            spec.attribute("compression", encoding.compression)
            spec.attribute("textureformat", "Plain Texture")
            spec.attribute("wrapmodes", "black,black")
            spec.attribute("DateTime", "")  # no write time: the same texture, the same bytes
            if padding and i == 0:
                spec.attribute("stafHeaderPadding", padding)
            if not (out.open(str(path), spec, "Create" if i == 0 else "AppendMIPLevel")
                    and out.write_image(data)):
                raise StafError(f"{path}: OpenImageIO could not write MIP level {i} "
                                f"({write_failure_reason(path) or out.geterror()})")
        if not out.close():
            raise StafError(f"{path}: OpenImageIO could not write the texture "
                            f"({write_failure_reason(path) or out.geterror()})")
    finally:
        del out  # the file is complete only once the writer is gone


def read_level(path: Path, level: int = 0) -> np.ndarray:
    """``(h, w, C)`` float32: MIP level ``level`` of the texture at ``path``."""
    from ..core.interrupts import native

    oiio = native("OpenImageIO")
    image = oiio.ImageInput.open(str(path))
    if image is None:
        raise StafError(f"{path}: OpenImageIO cannot read it ({oiio.geterror()})")
    try:
        if not image.seek_subimage(0, level):
            raise StafError(f"{path}: no MIP level {level}")
        spec = image.spec()
        pixels = image.read_image(0, 0, 0, spec.nchannels, "float")
        if pixels is None:
            raise StafError(f"{path}: OpenImageIO could not read MIP level {level} "
                            f"({image.geterror()})")
        return np.asarray(pixels, np.float32).reshape(spec.height, spec.width, spec.nchannels)
    finally:
        image.close()


class _Sample:
    """The texels encodings are measured on: whole :data:`TILE` tiles (the whole map
    when it has at most :data:`SAMPLE_TILES` tiles' texels), seeded, laid side by side
    as a mosaic that a texture's tiles are written into, so a lossy codec errs on each
    tile as in the published file; and up to :data:`DISPLAY_TEXELS` of them for the
    display error.

    Attributes
    ----------
    index
        ``(mh * mw,)`` flat texel index (``row * W + col``) of each mosaic texel.
    shape
        ``(mh, mw)`` of the mosaic.
    scale
        The map's texels over the mosaic's: a mosaic file's bytes times this estimate
        the map's.
    display
        Positions (into ``index``) of the texels the display error is measured on.
    """

    def __init__(self, shape: tuple[int, int], seed: int = 0):
        H, W = shape
        rng = np.random.default_rng(seed)
        rows, cols = H // TILE, W // TILE
        if H * W <= SAMPLE_TILES * TILE * TILE or rows * cols <= SAMPLE_TILES:
            self.shape = (H, W)
            self.index = np.arange(H * W)
        else:
            tiles = np.sort(rng.choice(rows * cols, SAMPLE_TILES, replace=False))
            ty, tx = np.divmod(tiles, cols)
            local = np.arange(TILE)
            # (tile, y, x) -> texel in the map; the tiles side by side in one row.
            texel = ((ty * TILE)[:, None, None] + local[None, :, None]) * W \
                + (tx * TILE)[:, None, None] + local[None, None, :]
            self.shape = (TILE, SAMPLE_TILES * TILE)
            self.index = texel.transpose(1, 0, 2).reshape(-1)
        self.scale = H * W / self.index.size
        n = self.index.size
        self.display = np.arange(n) if n <= DISPLAY_TEXELS else \
            np.sort(rng.choice(n, DISPLAY_TEXELS, replace=False))

    def mosaic(self, values: np.ndarray) -> np.ndarray:
        """``(mh, mw, C)`` the texels of ``(H, W, C)`` values at the mosaic's places."""
        flat = values.reshape(-1, values.shape[-1])
        return flat[self.index].reshape(*self.shape, values.shape[-1])


#: Texels evaluated together (times x texels float32 temporaries stay in cache).
CHUNK = 4096


class _Reference:
    """Measures encodings against the exact model on the sampled texels: each
    parameter's range over them and ``times``, and the largest difference a set of
    stored factors makes.

    Evaluated in chunks of texels, in threads (numpy releases the GIL), so memory stays
    flat in the map size and the temporaries stay in cache. A context manager: leaving
    it stops the threads."""

    def __init__(self, model, times, sample: _Sample | None = None):
        self.model = model
        self.sample = sample or _Sample(model.shape)
        self.times = np.asarray(times, np.float32).reshape(-1, 1)
        index = self.sample.index
        self.flat = {f: getattr(model, f).reshape(-1, len(PARAMETER_NAMES))[index]
                     for f in FACTORS}
        self.labels = model.label_map().reshape(-1)[index]
        self._pool = ThreadPoolExecutor(max_workers=os.cpu_count() or 1)
        self.span = np.empty(len(PARAMETER_NAMES))
        for k in range(len(PARAMETER_NAMES)):
            def extremes(sl, k=k):
                v = self._values(k, sl, {})[0]
                return float(v.min()), float(v.max())

            lows, highs = zip(*self._map(extremes), strict=True)
            self.span[k] = max(highs) - min(lows)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        # Left by an interrupt: the chunks not started are dropped, the running ones not
        # waited for (they only evaluate; :func:`pipeline.core.interrupts.thread_pool`).
        self._pool.shutdown(wait=exc[0] is None, cancel_futures=exc[0] is not None)

    def _map(self, fn):
        n = self.labels.size
        return list(self._pool.map(fn, [slice(a, a + CHUNK) for a in range(0, n, CHUNK)]))

    def _values(self, k, sl, stored, phi=None, times=None):
        """``(T, n)`` parameter ``k`` of texels ``sl`` (a slice or positions of the
        sample) at the times (``times``: ``(T, 1)``, default the reference's), clamped,
        with the sample's factors of ``stored`` (``{factor: (n_sample,)}``) in place of
        the exact ones, and the phi it used (``phi``: reuse it, R and O being
        unchanged)."""
        times = self.times if times is None else times
        A, D, R, O = (stored[f][sl] if f in stored else self.flat[f][sl, k]
                      for f in FACTORS)
        if phi is None:
            tau = R * times - O
            if self.model.n_curves > 1:
                phi = np.choose(self.labels[sl], [c[k].at_float32(tau)
                                                  for c in self.model.curve_sets])
            else:
                phi = self.model.phi[k].at_float32(tau)
        with np.errstate(invalid="ignore", over="ignore"):
            return np.maximum(A * phi + D, np.float32(PARAMETER_MINIMUM[k])), phi

    def parameters(self, stored: dict[str, np.ndarray] | None = None) -> np.ndarray:
        """``(n, T, 5)`` the parameters of the display texels at :data:`DISPLAY_TIMES`,
        with ``stored`` (``{factor: (n_sample, 5)}``) factors in place of the exact."""
        stored = stored or {}
        times = np.asarray(DISPLAY_TIMES, np.float32).reshape(-1, 1)
        at = self.sample.display
        return np.stack([self._values(k, at, {f: v[:, k] for f, v in stored.items()},
                                      times=times)[0].T
                         for k in range(len(PARAMETER_NAMES))], -1)

    def error(self, k, stored: dict[str, np.ndarray]) -> float:
        """Largest ``|parameter k from stored - exact|`` as a fraction of its range (inf
        where a value is not finite, or where the range is 0 and they differ);
        ``stored``: ``{factor: (n_sample,)}`` stored values of parameter ``k``'s
        factors at the sampled texels."""
        stored = {f: np.asarray(v, np.float32).reshape(-1) for f, v in stored.items()}

        def worst(sl):
            exact, phi = self._values(k, sl, {})
            values = self._values(k, sl, stored, None if {"R", "O"} & stored.keys() else phi)
            diff = np.abs(values[0] - exact)
            return float(diff.max()) if np.isfinite(diff).all() else float("inf")

        largest = max(self._map(worst))
        if largest == 0.0:
            return 0.0
        return largest / self.span[k] if self.span[k] > 0 else float("inf")


def _texture_error(ref: _Reference, factor: str, ks, encoding: Encoding) -> float:
    """The evaluation error of one texture stored as ``encoding``, the others exact."""
    return max(ref.error(k, {factor: encoding.stored(ref.flat[factor][:, k])}) for k in ks)


def _choose(ref: _Reference, factor: str, ks, budget: float) -> Encoding:
    """The cheapest lossless encoding of one texture within ``budget``: half, else float
    with the fewest mantissa bits (the bits needed predicted from half's error, which
    halves per bit, then checked)."""
    values = ref.flat[factor][:, list(ks)]
    half_error = _texture_error(ref, factor, ks, Encoding("half", HALF_BITS)) \
        if float(np.abs(values).max(initial=0.0)) <= HALF_MAX else float("inf")
    if half_error <= budget:
        return Encoding("half", HALF_BITS, max_error=half_error)
    bits = FLOAT_BITS if not np.isfinite(half_error) else \
        min(FLOAT_BITS, HALF_BITS + max(1, int(np.ceil(np.log2(half_error / budget)))))
    while bits < FLOAT_BITS:
        error = _texture_error(ref, factor, ks, Encoding("float", bits))
        if error <= budget:
            return Encoding("float", bits, max_error=error)
        bits += 1
    return EXACT


@dataclass(frozen=True)
class Trial:
    """One encoding of one texture as measured on the sample: the map's estimated
    ``bytes`` (level 0) and the sample's values read back (``(n_sample, C)``)."""

    encoding: Encoding
    bytes: int
    values: np.ndarray


class _Trials:
    """Every candidate encoding of every factor texture, measured once: written as the
    sample's mosaic into a scratch folder and read back."""

    def __init__(self, ref: _Reference, sensitivity: de.Sensitivity, budget: float,
                 share: float, lossy: bool, folder: Path):
        self.ref, self.sensitivity, self.folder = ref, sensitivity, folder
        self.exact = ref.parameters()
        self.trials: dict[tuple[str, str], list[Trial]] = {}
        for group, ks in PARAMETER_GROUPS.items():
            for factor in FACTORS:
                lossless = _choose(ref, factor, ks, budget)
                trials = self.trials[group, factor] = [self.trial(group, factor, lossless)]
                values = ref.flat[factor][:, list(ks)]
                if not lossy or float(np.abs(values).max(initial=0.0)) > HALF_MAX:
                    continue
                # Each ladder's error grows along it: past the first share it is over,
                # the rest are too (and later shares are only smaller).
                for ladder in (ZIP_LADDER, DWAB_LADDER):
                    for bits, compression in ladder:
                        if compression == COMPRESSION and bits >= lossless.mantissa_bits:
                            continue
                        trials.append(self.trial(group, factor, Encoding(
                            "half", bits, compression, max_error=np.nan)))
                        if trials[-1].encoding.display_error > share:
                            break

    def trial(self, group: str, factor: str, encoding: Encoding) -> Trial:
        """``encoding`` of one texture measured: its bytes and its display error alone
        (first order: :class:`~pipeline.publish.display_error.Sensitivity`)."""
        ks = list(PARAMETER_GROUPS[group])
        sample = self.ref.sample
        mosaic = encoding.stored(self.ref.flat[factor][:, ks]).reshape(*sample.shape, -1)
        path = self.folder / f"{group}_{factor}.exr"
        write_tiled(path, [mosaic], encoding)
        size = path.stat().st_size
        back = read_level(path).reshape(-1, len(ks)) if encoding.lossy else \
            mosaic.reshape(-1, len(ks))
        path.unlink()
        stored = self.ref.flat[factor].copy()
        stored[:, ks] = back
        delta = self.ref.parameters({factor: stored}) - self.exact
        display = de.summary(self.sensitivity.error(delta[..., ks], ks))
        return Trial(replace(encoding, display_error=display[f"p{de.PERCENTILE:g}"]),
                     max(round(size * sample.scale), EXR_HEADER_PAGE), back)

    def chosen(self, share: float) -> dict[tuple[str, str], Trial]:
        """Per texture, the trial of the fewest bytes whose display error is within
        ``share``: the lossless one when no other within saves enough, float32 exact
        when not even that is within."""
        out = {}
        for (group, factor), trials in self.trials.items():
            lossless, others = trials[0], trials[1:]
            within = [t for t in others if t.encoding.display_error <= share
                      and t.bytes <= LOSSY_SHARE * lossless.bytes]
            if within:
                out[group, factor] = min(within, key=lambda t: t.bytes)
            elif lossless.encoding.display_error <= share or \
                    lossless.encoding.mantissa_bits == FLOAT_BITS:
                out[group, factor] = lossless
            else:  # the parameter budget's rounding shows: keep every bit
                exact = [t for t in trials if t.encoding.mantissa_bits == FLOAT_BITS]
                if not exact:
                    trials.append(self.trial(group, factor, EXACT))
                    exact = trials[-1:]
                out[group, factor] = exact[0]
        return out


def choose_encodings(model, *, budget: float = ERROR_BUDGET,
                     display_budget: float = DISPLAY_BUDGET, lossy: bool = True,
                     times=TIMES) -> tuple[dict[str, dict[str, Encoding]], dict[str, float],
                                           dict]:
    """The encoding of every factor texture of ``model`` and the whole asset's error.

    Parameters
    ----------
    model
        A :class:`~pipeline.core.staf.StafModel` (best in the gauge of
        :meth:`~pipeline.core.staf.StafModel.texture_gauge`).
    budget
        Largest error one lossless texture may add, as a fraction of each
        parameter's range over the sampled texels and ``times``.
    display_budget
        Largest display error of the whole asset (8-bit steps, 99.9th percentile;
        :mod:`pipeline.publish.display_error`).
    lossy
        Whether half floats with fewer bits and DWAB are tried (False: the parameter
        budget alone chooses, every codec lossless).

    Returns
    -------
    encodings
        ``{group: {factor: Encoding}}`` for the groups of
        :data:`~pipeline.core.params.PARAMETER_GROUPS` and factors A, D, R, O.
    error
        ``{parameter: fraction}``: the largest evaluation error of the model with
        every texture as stored, per parameter, over the sampled texels.
    display
        The whole asset's display error as stored (``"p99.9"``, ``"max"``: steps), the
        ``"budget"``, the texture ``"share"`` that met it, the ``"view"``, the sample
        (``"texels"``, ``"display_texels"``, ``"times"``) and every candidate measured
        (``"trials"``: ``{file stem: [[name, bytes, display error, chosen], ...]}``).
    """
    if not budget > 0:
        raise ValueError(f"error budget must be positive, got {budget}")
    if not display_budget > 0:
        raise ValueError(f"display budget must be positive, got {display_budget} steps")
    with _Reference(model, times) as ref, tempfile.TemporaryDirectory() as scratch:
        sensitivity = de.Sensitivity(ref.parameters())
        share = display_budget / 2
        trials = _Trials(ref, sensitivity, budget, share, lossy, Path(scratch))
        while True:
            chosen = trials.chosen(share)
            stored = {f: ref.flat[f].copy() for f in FACTORS}
            for (group, factor), trial in chosen.items():
                stored[factor][:, list(PARAMETER_GROUPS[group])] = trial.values
            whole = de.summary(sensitivity.rendered_error(ref.parameters(stored)))
            # Over the budget (errors that add rather than cancel): smaller shares, down
            # to where every texture is exact if need be.
            if whole[f"p{de.PERCENTILE:g}"] <= display_budget or all(
                    t.encoding.mantissa_bits == FLOAT_BITS for t in chosen.values()):
                break
            share /= 2
        error = {name: ref.error(k, {f: stored[f][:, k] for f in FACTORS})
                 for k, name in enumerate(PARAMETER_NAMES)}
        encodings = {group: {} for group in PARAMETER_GROUPS}
        for (group, factor), trial in chosen.items():
            encoding = trial.encoding
            if np.isnan(encoding.max_error):  # a lossy candidate's, measured once chosen
                encoding = replace(encoding, max_error=max(
                    ref.error(k, {factor: stored[factor][:, k]})
                    for k in PARAMETER_GROUPS[group]))
            encodings[group][factor] = encoding
    display = {**whole, "budget": display_budget, "share": share, "lossy": lossy,
               "view": sensitivity.display, "texels": int(ref.sample.index.size),
               "display_texels": int(ref.sample.display.size),
               "times": [float(DISPLAY_TIMES[0]), float(DISPLAY_TIMES[-1]), DISPLAY_TIMES.size],
               "trials": {f"{group}_{factor}": [
                   [t.encoding.name, t.bytes, round(t.encoding.display_error, 4),
                    t is chosen[group, factor]] for t in ts]
                   for (group, factor), ts in trials.trials.items()}}
    return encodings, error, display


def stored_factors(model, encodings) -> dict[str, np.ndarray]:
    """``{factor: (H, W, 5) float32}``: ``model``'s factor maps as the textures of
    ``encodings`` (``{group: {factor: Encoding}}``, as :func:`choose_encodings` gives;
    a missing one exact) hold them. Lossless encodings only (a lossy codec's values
    are the file's: :func:`read_level`)."""
    out = {f: np.array(getattr(model, f), np.float32) for f in FACTORS}
    for group, ks in PARAMETER_GROUPS.items():
        for f, encoding in encodings.get(group, {}).items():
            if encoding.lossy:
                raise ValueError(f"{group}_{f}: {encoding.name} is lossy; read the texture")
            out[f][..., list(ks)] = encoding.stored(out[f][..., list(ks)])
    return out


def encoding_bound(model, t: float, *, budget: float = ERROR_BUDGET) -> np.ndarray:
    """``(5,)`` the most the factor textures' lossless encodings can move ``model``'s
    parameters at global time ``t``, per parameter.

    Each of a parameter's four factor textures adds at most ``budget`` of the
    parameter's range over :data:`TIMES` (what :func:`choose_encodings` allows with
    ``lossy=False``, and whenever no lossy candidate is taken), so together at most
    four times that (to first order in the rounding). Beyond the window a rounded rate
    moves effective time in proportion to ``|t|``, so the bound grows with it.
    ``model``: the exact model, in any gauge.
    """
    with _Reference(model, TIMES) as ref:
        span = ref.span
    reach = max(1.0, abs(float(t)) / max(abs(float(TIMES[0])), abs(float(TIMES[-1]))))
    return len(FACTORS) * budget * span * reach
