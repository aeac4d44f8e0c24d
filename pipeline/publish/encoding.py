"""Texture encodings of a published model, chosen by measured error (issue 20).

A factor texture is stored as half float when the model evaluated from the
half values stays within :data:`ERROR_BUDGET` of each parameter's range, and
otherwise as float32 with its mantissa rounded to the fewest bits that do
(bit rounding: the dropped bits are zeros, which the EXR's zip compression
stores in next to nothing). The error of one texture is measured with the
others exact, as the largest difference over every texel and the global
times :data:`TIMES`; the error of the whole asset (all textures as stored) is
measured the same way and reported beside it.

What the encodings weigh, on a 400x400 synthetic rusting model with its MIP
levels (``benchmarks/bench_publish.py``): float32 17 MB, half 5.6 MB, float32
rounded to 11 bits 9.9 MB; among EXR's lossless compressions zip is the
smallest on these data (piz, rle and none are 10-50% larger).

Half floats carry 11 significant bits, so the model is first put in the gauge
where that matters least (:meth:`~pipeline.core.staf.StafModel.texture_gauge`).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from ..core.params import PARAMETER_GROUPS, PARAMETER_MINIMUM, PARAMETER_NAMES

#: Largest evaluation error a texture's encoding may add, as a fraction of each
#: parameter's range over the texels and :data:`TIMES`.
ERROR_BUDGET = 1e-3
#: Global times the error is measured at: the window the MIP levels are fitted
#: over (:data:`pipeline.core.downsample.FIT_TIMES`), every other time of it.
TIMES = np.linspace(-0.25, 1.25, 31)
#: EXR compression of every texture: lossless, and the smallest on these data.
COMPRESSION = "zip"
#: The factor textures, each one file of its group's channels.
FACTORS = ("A", "D", "R", "O")
HALF_MAX = float(np.finfo(np.float16).max)
FLOAT_BITS = 23
HALF_BITS = 10


@dataclass(frozen=True)
class Encoding:
    """How one texture is stored: EXR ``pixel_type`` (``"half"`` or ``"float"``),
    the mantissa bits kept (10 for half; 11-23 for float, 23 exact) and the
    compression; ``max_error``: the evaluation error it adds (fraction of the
    parameter's range, largest over the texture's channels)."""

    pixel_type: str
    mantissa_bits: int
    compression: str = COMPRESSION
    max_error: float = 0.0

    def stored(self, values: np.ndarray) -> np.ndarray:
        """``values`` (float32, any shape) as a reader of the file gets them back."""
        return round_mantissa(values, self.mantissa_bits)

    def as_dict(self) -> dict:
        return {"pixel_type": self.pixel_type, "mantissa_bits": self.mantissa_bits,
                "compression": self.compression, "max_error": self.max_error}


EXACT = Encoding("float", FLOAT_BITS)


def round_mantissa(values: np.ndarray, bits: int) -> np.ndarray:
    """``values`` rounded to nearest with ``bits`` mantissa bits, as float32.

    ``bits``: 10 gives IEEE half (values beyond +-65504 become inf), 11-23
    float32 with the low ``23 - bits`` mantissa bits zero (23: unchanged).
    Rounding may carry into the exponent, which is still the nearest value.
    """
    values = np.asarray(values, np.float32)
    if bits == HALF_BITS:
        with np.errstate(over="ignore"):
            return values.astype(np.float16).astype(np.float32)
    if not HALF_BITS < bits <= FLOAT_BITS:
        raise ValueError(f"mantissa bits must be 10 (half) or 11-23 (float), got {bits}")
    drop = FLOAT_BITS - bits
    if drop == 0:
        return values.copy()
    raw = values.view(np.uint32).astype(np.uint64)
    rounded = ((raw + (1 << (drop - 1))) >> drop) << drop
    finite = np.isfinite(values)  # inf and NaN keep their bits
    return np.where(finite, rounded.astype(np.uint32), raw.astype(np.uint32)).view(np.float32)


#: Texels evaluated together (times x texels float32 temporaries stay in cache).
CHUNK = 4096


class _Reference:
    """Measures encodings against the exact model: each parameter's range over the
    texels and ``times``, and the largest difference a set of stored factors makes.

    Evaluated in chunks of texels, in threads (numpy releases the GIL), so memory stays
    flat in the map size and the temporaries stay in cache. A context manager: leaving
    it stops the threads."""

    def __init__(self, model, times):
        self.model = model
        self.times = np.asarray(times, np.float32).reshape(-1, 1)
        self.flat = {f: getattr(model, f).reshape(-1, len(PARAMETER_NAMES)) for f in FACTORS}
        self.labels = model.label_map().reshape(-1)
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

    def _values(self, k, sl, stored, phi=None):
        """``(T, n)`` parameter ``k`` of texels ``sl`` at the times, clamped, with the
        flattened factors of ``stored`` (``{factor: (H*W,)}``) in place of the exact
        ones, and the phi it used (``phi``: reuse it, R and O being unchanged)."""
        A, D, R, O = (stored[f][sl] if f in stored else self.flat[f][sl, k]
                      for f in FACTORS)
        if phi is None:
            tau = R * self.times - O
            if self.model.n_curves > 1:
                phi = np.choose(self.labels[sl], [c[k].at_float32(tau)
                                                  for c in self.model.curve_sets])
            else:
                phi = self.model.phi[k].at_float32(tau)
        with np.errstate(invalid="ignore", over="ignore"):
            return np.maximum(A * phi + D, np.float32(PARAMETER_MINIMUM[k])), phi

    def error(self, k, stored: dict[str, np.ndarray]) -> float:
        """Largest ``|parameter k from stored - exact|`` as a fraction of its range (inf
        where a value is not finite, or where the range is 0 and they differ);
        ``stored``: ``{factor: (H, W)}`` stored values of parameter ``k``'s factors."""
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
    return max(ref.error(k, {factor: encoding.stored(getattr(ref.model, factor)[..., k])})
               for k in ks)


def _choose(ref: _Reference, factor: str, ks, budget: float) -> Encoding:
    """The cheapest encoding of one texture within ``budget``: half, else float with
    the fewest mantissa bits (the bits needed predicted from half's error, which
    halves per bit, then checked)."""
    values = getattr(ref.model, factor)[..., list(ks)]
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


def choose_encodings(model, *, budget: float = ERROR_BUDGET,
                     times=TIMES) -> tuple[dict[str, dict[str, Encoding]], dict[str, float]]:
    """The encoding of every factor texture of ``model`` and the whole asset's error.

    Parameters
    ----------
    model
        A :class:`~pipeline.core.staf.StafModel` (best in the gauge of
        :meth:`~pipeline.core.staf.StafModel.texture_gauge`).
    budget
        Largest error one texture may add, as a fraction of each parameter's
        range over the texels and ``times``.

    Returns
    -------
    encodings
        ``{group: {factor: Encoding}}`` for the groups of
        :data:`~pipeline.core.params.PARAMETER_GROUPS` and factors A, D, R, O.
    error
        ``{parameter: fraction}``: the largest evaluation error of the model with
        every texture as stored, per parameter.
    """
    if not budget > 0:
        raise ValueError(f"error budget must be positive, got {budget}")
    with _Reference(model, times) as ref:
        encodings = {group: {f: _choose(ref, f, ks, budget) for f in FACTORS}
                     for group, ks in PARAMETER_GROUPS.items()}
        stored = stored_factors(model, encodings)
        error = {name: ref.error(k, {f: stored[f][..., k] for f in FACTORS})
                 for k, name in enumerate(PARAMETER_NAMES)}
    return encodings, error


def stored_factors(model, encodings) -> dict[str, np.ndarray]:
    """``{factor: (H, W, 5) float32}``: ``model``'s factor maps as the textures of
    ``encodings`` (``{group: {factor: Encoding}}``, as :func:`choose_encodings` gives;
    a missing one exact) hold them."""
    out = {f: np.array(getattr(model, f), np.float32) for f in FACTORS}
    for group, ks in PARAMETER_GROUPS.items():
        for f, encoding in encodings.get(group, {}).items():
            out[f][..., list(ks)] = encoding.stored(out[f][..., list(ks)])
    return out


def encoding_bound(model, t: float, *, budget: float = ERROR_BUDGET) -> np.ndarray:
    """``(5,)`` the most the factor textures' encodings can move ``model``'s parameters
    at global time ``t``, per parameter.

    Each of a parameter's four factor textures adds at most ``budget`` of the
    parameter's range over :data:`TIMES` (what :func:`choose_encodings` allows), so
    together at most four times that (to first order in the rounding). Beyond the
    window a rounded rate moves effective time in proportion to ``|t|``, so the
    bound grows with it. ``model``: the exact model, in any gauge.
    """
    with _Reference(model, TIMES) as ref:
        span = ref.span
    reach = max(1.0, abs(float(t)) / max(abs(float(TIMES[0])), abs(float(TIMES[-1]))))
    return len(FACTORS) * budget * span * reach
