"""The Space-Time Appearance Factorization (paper Eq. 2-3, 7-8).

For each of the five TSV-BRDF parameters::

    p(x, y, t) = A(x, y) * phi(clamp_J(R(x, y) * t - O(x, y))) + D(x, y)

Folder format (``docs/formats.md``)::

    MODEL_DIR/
      model.json        format, size, parameter order, phi curves, times, metadata
      A.exr D.exr R.exr O.exr   float32, one channel per parameter (Kd.R ... sigma)
      confidence.exr    float32 in [0, 1]: how well R and O are determined
      valid.exr         half 0/1: A and D fitted from data at this pixel
      identifiable.exr  half 0/1: R and O determined by the data at this pixel
      labels.exr        (several curve sets only) channel "curve": each pixel's set
"""

from __future__ import annotations

import json
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .errors import FitError, InputError
from .exr import read_exr_channels, write_exr
from .folders import atomic_output_dir, read_header
from .params import N_PARAMETERS, PARAMETER_NAMES, clamp_parameters
from .phi import PhiCurve
from .times import TimeInfo

MODEL_FORMAT = "staf-model"
MODEL_VERSION = 1
MAPS = ("A", "D", "R", "O")


#: Fewest texels :meth:`StafModel.parameter` hands the compiled kernel: below, its
#: threads cost more than they save (a 32^2 model's evaluation took 3x NumPy's).
KERNEL_TEXELS = 1 << 14
#: Texels a band of rows holds in the model's whole-map passes.
BAND_TEXELS = 1 << 20


def _row_bands(shape: tuple[int, int]):
    """Slices of the rows of a ``shape`` map, bands of about :data:`BAND_TEXELS` texels."""
    step = max(1, BAND_TEXELS // max(shape[1], 1))
    return [slice(r0, min(shape[0], r0 + step)) for r0 in range(0, shape[0], step)]


@dataclass
class StafModel:
    """STAF factors of all five parameters.

    Attributes
    ----------
    A, D, R, O
        ``(H, W, 5)`` float32 maps: amplitude, base, rate (> 0) and offset,
        in white-standard-normalized units (A, D) and normalized time (R, O).
    phi
        Five :class:`PhiCurve`, one per parameter, in parameter order.
    confidence
        ``(H, W, 5)`` float32 in [0, 1]; 1 where R and O are well determined.
    valid
        ``(H, W, 5)`` bool; False where the pixel had no usable data and its
        factors were filled in.
    identifiable
        ``(H, W, 5)`` bool; True where R and O are determined by the data
        (False e.g. for pixels that never change, A ~ 0).
    time
        The acquisition's frame times (normalized global time and real clock).
    metadata
        Provenance (source, fit settings, process).
    labels
        ``(H, W)`` uint8 or None: which curve set each pixel follows, for
        samples with more than one process (the paper's future work); None is
        one set, ``phi``.
    extra_phi
        Curve sets 1..K-1, each five :class:`PhiCurve` in parameter order
        (set 0 is ``phi``).
    """

    A: np.ndarray
    D: np.ndarray
    R: np.ndarray
    O: np.ndarray
    phi: tuple[PhiCurve, ...]
    time: TimeInfo
    confidence: np.ndarray | None = None
    valid: np.ndarray | None = None
    identifiable: np.ndarray | None = None
    metadata: dict = field(default_factory=dict)
    labels: np.ndarray | None = None
    extra_phi: tuple = ()

    def __post_init__(self) -> None:
        for name in MAPS:
            arr = np.asarray(getattr(self, name), dtype=np.float32)
            if arr.ndim != 3 or arr.shape[-1] != N_PARAMETERS:
                raise InputError(f"STAF model: map {name} must be (H, W, {N_PARAMETERS}), "
                                 f"got {arr.shape}")
            setattr(self, name, arr)
        shape = self.A.shape
        for name in MAPS:
            if getattr(self, name).shape != shape:
                raise InputError(f"STAF model: map {name} is {getattr(self, name).shape}, "
                                 f"A is {shape}")
        if len(self.phi) != N_PARAMETERS:
            raise InputError(f"STAF model: need {N_PARAMETERS} phi curves, got {len(self.phi)}")
        self.phi = tuple(self.phi)
        if self.confidence is None:
            self.confidence = np.ones(shape, np.float32)
        if self.valid is None:
            self.valid = np.ones(shape, bool)
        if self.identifiable is None:
            self.identifiable = np.ones(shape, bool)
        self.confidence = np.asarray(self.confidence, np.float32)
        self.valid = np.asarray(self.valid, bool)
        self.identifiable = np.asarray(self.identifiable, bool)
        for name in ("confidence", "valid", "identifiable"):
            if getattr(self, name).shape != shape:
                raise InputError(f"STAF model: {name} is {getattr(self, name).shape}, "
                                 f"maps are {shape}")
        self.extra_phi = tuple(tuple(c) for c in self.extra_phi)
        for c, curves in enumerate(self.extra_phi, start=1):
            if len(curves) != N_PARAMETERS:
                raise InputError(f"STAF model: curve set {c} has {len(curves)} curves, "
                                 f"needs {N_PARAMETERS}")
        if self.labels is not None or self.extra_phi:
            labels = np.zeros(shape[:2]) if self.labels is None else np.asarray(self.labels)
            if labels.shape != shape[:2]:
                raise InputError(f"STAF model: labels are {labels.shape}, maps {shape[:2]}")
            if not np.isfinite(labels).all() or labels.min() < 0 or \
                    labels.max() > len(self.extra_phi) or (labels != np.round(labels)).any():
                y, x = np.argwhere(~np.isin(labels, np.arange(self.n_curves)))[0]
                raise InputError(f"STAF model: pixel ({x}, {y}) has curve label "
                                 f"{labels[y, x]}; there are {self.n_curves} curve sets")
            self.labels = labels.astype(np.uint8)
        bad = ~(self.R > 0)
        if bad.any():
            y, x, k = np.argwhere(bad)[0]
            raise InputError(f"STAF model: rate R must be positive; pixel ({x}, {y}) of "
                             f"{PARAMETER_NAMES[k]} has R = {self.R[y, x, k]}")

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)``."""
        return tuple(self.A.shape[:2])

    @property
    def n_curves(self) -> int:
        """Number of curve sets K (1 for the paper's model)."""
        return 1 + len(self.extra_phi)

    @property
    def curve_sets(self) -> tuple[tuple[PhiCurve, ...], ...]:
        """``(phi, *extra_phi)``: K sets of five curves."""
        return (self.phi, *self.extra_phi)

    def label_map(self) -> np.ndarray:
        """``(H, W)`` curve set of every pixel (zeros for a one-curve model)."""
        return np.zeros(self.shape, np.uint8) if self.labels is None else self.labels

    def domain(self, k: int) -> tuple[float, float]:
        """Effective-time domain J of parameter ``k`` (its phi curve's domain; curve set 0)."""
        return self.phi[k].domain

    def phi_values(self, k: int, effective_time: np.ndarray) -> np.ndarray:
        """phi of parameter ``k`` at ``(H, W)`` effective times, each pixel by its own curve."""
        if self.n_curves == 1:
            return self.phi[k](effective_time)
        values = [curves[k](effective_time) for curves in self.curve_sets]
        return np.choose(self.labels, values)

    def effective_time(self, t: float) -> np.ndarray:
        """``(H, W, 5)`` effective time ``R t - O`` (not clamped)."""
        return self.R * np.float32(t) - self.O

    def evaluate(self, t: float, *, clamp: bool = True) -> np.ndarray:
        """``(H, W, 5)`` float32 parameters at normalized global time ``t``.

        ``t`` may lie outside [0, 1] (extrapolation); effective time is clamped
        to each parameter's J as in the paper's section 6. With ``clamp`` the
        values are the physically valid ones a renderer uses (Kd, Ks >= 0,
        sigma >= 1e-4: :data:`~pipeline.core.params.PARAMETER_MINIMUM`);
        :meth:`clamped` counts where that acts.
        """
        if not np.isfinite(t):
            raise InputError(f"global time must be finite, got {t}")
        out = np.empty_like(self.A)
        for k in range(N_PARAMETERS):
            out[..., k] = self.parameter(k, t)
        return clamp_parameters(out)[0] if clamp else out

    def parameter(self, k: int, t: float, rows: slice = slice(None)) -> np.ndarray:
        """``(h, W)`` float64 parameter ``k`` at global time ``t`` over ``rows`` (a slice)
        of the maps, not clamped: the effective time ``R t - O`` in float32, phi and
        ``A phi + D`` in float64 (:meth:`evaluate` stores it in float32).

        One curve set over at least :data:`KERNEL_TEXELS` texels runs the compiled
        kernel (``staf_evaluate``, the same operations, on every core): NumPy's passes
        were most of a 4096^2 evaluation.
        """
        from .kernels import run_pixels

        if self.n_curves > 1 or self.A[rows].shape[0] * self.shape[1] < KERNEL_TEXELS:
            tp = self.R[rows, :, k] * np.float32(t) - self.O[rows, :, k]
            phi = self.phi[k](tp) if self.n_curves == 1 else np.choose(
                self.labels[rows], [curves[k](tp) for curves in self.curve_sets])
            return self.A[rows, :, k] * phi + self.D[rows, :, k]
        # A band of rows of the (H, W, P) maps is contiguous: the kernel reads parameter
        # k of each texel at a stride of P, from the k-th value on.
        A, D, R, O = (np.ascontiguousarray(getattr(self, key)[rows]).reshape(-1)[k:]
                      for key in MAPS)
        out = np.empty(self.A[rows].shape[:2])
        curve = self.phi[k]
        samples = np.ascontiguousarray(curve.samples, np.float64)
        run_pixels("staf_evaluate", out.size, A, D, R, O, N_PARAMETERS, float(np.float32(t)),
                   samples, samples.size, float(curve.domain[0]), float(curve.step), out)
        return out

    def clamped(self, t: float) -> np.ndarray:
        """``(5,)`` texels per parameter whose value at ``t`` is below its minimum."""
        return clamp_parameters(self.evaluate(t, clamp=False))[1]

    def evaluate_frames(self, times, *, clamp: bool = True) -> np.ndarray:
        """``(F, H, W, 5)`` for an array of global times."""
        return np.stack([self.evaluate(float(t), clamp=clamp)
                         for t in np.asarray(times).reshape(-1)])

    def normalized(self, mask: np.ndarray | None = None) -> StafModel:
        """The same model in the paper's gauge (Eq. 7-8): <A> = 1, <D> = 0, <R> = 1, <O> = 0.

        Averages run over ``mask`` (``(H, W, 5)`` bool, default ``valid``).
        The transform is exact: every prediction ``evaluate(t)`` is unchanged.
        Eq. 8 as printed subtracts ``R_i <O>`` from the offsets, which shifts
        global time per pixel and changes predictions where R varies; here the
        mean offset is removed from O and absorbed by shifting phi instead.

        Raises
        ------
        FitError
            When the mean amplitude of a parameter is ~0 (nothing to normalize by).
        """
        mask = self.valid if mask is None else np.asarray(mask, bool)
        A, D, R, O = (m.astype(np.float64) for m in (self.A, self.D, self.R, self.O))
        sets = [list(c) for c in self.curve_sets]
        labels = self.label_map()
        for c, curves in enumerate(sets):  # each curve set has its own gauge
            member = labels == c
            for k in range(N_PARAMETERS):
                m = mask[..., k] & member
                if not m.any():
                    continue
                sel = member  # transform every pixel of the set, average over the mask
                try:
                    (a, d, r, o), gauge = normalize_factors(
                        A[sel, k], D[sel, k], R[sel, k], O[sel, k], m[sel])
                except FitError as exc:
                    raise FitError(f"parameter {PARAMETER_NAMES[k]}: {exc}") from None
                A[sel, k], D[sel, k], R[sel, k], O[sel, k] = a, d, r, o
                curves[k] = curves[k].reparametrized(*gauge)
        return replace(self, A=A, D=D, R=R, O=O, phi=tuple(sets[0]),
                       extra_phi=tuple(tuple(c) for c in sets[1:]))

    def texture_gauge(self) -> StafModel:
        """The same model in the gauge that half-float textures store best.

        Two exact transforms (every prediction unchanged, to float rounding):

        - every phi spans exactly [0, 1] over its samples: ``phi -> (phi - lo) /
          (hi - lo)``, ``A -> A (hi - lo)``, ``D -> D + A lo``. In the paper's gauge
          (:meth:`normalized`, <A> = 1) ``A phi`` and ``D`` cancel over much of J,
          so both carry more digits than the parameter; here ``D`` is the
          parameter where phi is lowest and ``A`` its whole change. A flat curve
          is left as it is.
        - every parameter's largest rate sits just below a power of two:
          ``R -> s R``, ``O -> s O``, ``J -> s J``. A texel's rounding error in R
          moves its effective time in proportion to R, so the largest rates cost
          the most; at the top of a binade they get a float's finest relative step.

        Each curve set is mapped by its own phi range; the rate scale of a
        parameter is shared by all sets. The gauge of a model in this gauge is
        itself, bit for bit.
        """
        maps = {key: np.empty_like(getattr(self, key)) for key in "ADRO"}
        sets = [list(c) for c in self.curve_sets]
        labels = self.label_map()
        for k in range(N_PARAMETERS):
            top = float(self.R[..., k].max())
            scale = 2.0 ** np.ceil(np.log2(top)) * (1 - 2.0**-11) / top
            ranges = []  # (lo, hi) of each set's curve, None where it is flat
            for curves in sets:
                samples = curves[k].samples
                lo, hi = float(samples.min()), float(samples.max())
                ranges.append((lo, hi) if hi > lo else None)
                if hi > lo:
                    # clipped: rounding leaves -1e-17 where the curve is lowest
                    samples = np.clip((samples - lo) / (hi - lo), 0.0, 1.0)
                j0, j1 = curves[k].domain
                curves[k] = PhiCurve((j0 * scale, j1 * scale), samples)
            # In float64 a band of rows at a time, stored in float32 as it goes: a
            # parameter's four maps in float64 beside the two models were 0.5 GB at
            # 4096^2, the whole maps 4 GB.
            for rows in _row_bands(self.shape):
                A, D = self.A[rows, :, k].astype(np.float64), self.D[rows, :, k].astype(np.float64)
                R, O = self.R[rows, :, k].astype(np.float64), self.O[rows, :, k].astype(np.float64)
                R *= scale
                O *= scale
                for c, span in enumerate(ranges):
                    if span is not None:
                        member = labels[rows] == c if len(sets) > 1 else slice(None)
                        D[member] += A[member] * span[0]
                        A[member] *= span[1] - span[0]
                for key, value in (("A", A), ("D", D), ("R", R), ("O", O)):
                    maps[key][rows, :, k] = value
        return replace(self, **maps, phi=tuple(sets[0]),
                       extra_phi=tuple(tuple(c) for c in sets[1:]))

    # ------------------------------------------------------------------ I/O
    def write(
        self,
        path: str | os.PathLike,
        *,
        overwrite: bool = False,
        extra_files: dict[str, str] | None = None,
    ) -> Path:
        """Write the model folder atomically; returns ``path``.

        ``extra_files`` (relative name -> text) are written into the folder
        before it appears, e.g. the fit report.
        """
        path = Path(path)

        def channels(arr):
            return {p: arr[..., k] for k, p in enumerate(PARAMETER_NAMES)}

        with atomic_output_dir(path, overwrite=overwrite) as staging:
            images = [(staging / f"{name}.exr", channels(getattr(self, name)),
                       {"staf:map": name}) for name in MAPS]
            images += [(staging / f"{name}.exr", channels(getattr(self, name)), None)
                       for name in ("confidence", "valid", "identifiable")]
            if self.n_curves > 1:
                images.append((staging / "labels.exr",
                               {"curve": self.labels.astype(np.float32)}, None))
            # OpenEXR compresses without the GIL: the maps in threads write in half the
            # time (400x400: 0.23 -> 0.13 s on 2 cores). The first failure is raised.
            with ThreadPoolExecutor(max_workers=min(4, os.cpu_count() or 1)) as pool:
                for done in [pool.submit(write_exr, file, data, attributes=attributes)
                             for file, data, attributes in images]:
                    done.result()
            header = {
                "format": MODEL_FORMAT,
                "version": MODEL_VERSION,
                "parameters": list(PARAMETER_NAMES),
                "height": self.shape[0],
                "width": self.shape[1],
                "model": "p = A * phi(clamp(R * t - O, J)) + D",
                "phi": {p: self.phi[k].to_json() for k, p in enumerate(PARAMETER_NAMES)},
                **({"phi_sets": [{p: c[k].to_json() for k, p in enumerate(PARAMETER_NAMES)}
                                 for c in self.extra_phi]} if self.extra_phi else {}),
                "time": self.time.to_json(),
                "metadata": self.metadata,
            }
            (staging / "model.json").write_text(json.dumps(header, indent=2) + "\n")
            for name, text in (extra_files or {}).items():
                (staging / name).write_text(text)
        return path

    @classmethod
    def read(cls, path: str | os.PathLike) -> StafModel:
        """Read a model folder.

        Raises
        ------
        InputError
            Naming the file that is missing, malformed or inconsistent.
        """
        path = Path(path)
        header = read_header(path / "model.json", MODEL_FORMAT, MODEL_VERSION, "STAF model")
        phis = header.get("phi") or {}
        missing = [p for p in PARAMETER_NAMES if p not in phis]
        if missing:
            raise InputError(f"{path / 'model.json'}: no phi curve for {', '.join(missing)}")
        phi = tuple(PhiCurve.from_json(phis[p], f"{path / 'model.json'} phi {p}")
                    for p in PARAMETER_NAMES)
        maps = {n: read_exr_channels(path / f"{n}.exr", PARAMETER_NAMES) for n in MAPS}
        extra = {}
        for n in ("confidence", "valid", "identifiable"):
            if (path / f"{n}.exr").is_file():
                extra[n] = read_exr_channels(path / f"{n}.exr", PARAMETER_NAMES)
        for n in ("valid", "identifiable"):
            if n in extra:
                extra[n] = extra[n] > 0.5
        shape = (int(header["height"]), int(header["width"]), N_PARAMETERS)
        for n, arr in {**maps, **extra}.items():
            if arr.shape != shape:
                raise InputError(f"{path / (n + '.exr')}: size {arr.shape[1]}x{arr.shape[0]} "
                                 f"differs from model.json {shape[1]}x{shape[0]}")
            if not np.all(np.isfinite(arr)):
                y, x, k = np.argwhere(~np.isfinite(arr))[0]
                raise InputError(f"{path / (n + '.exr')}: non-finite value at pixel ({x}, {y}) "
                                 f"of {PARAMETER_NAMES[k]}")
        time = TimeInfo.from_json(header.get("time") or {}, f"{path / 'model.json'} time")
        sets = header.get("phi_sets") or []
        if sets:
            extra["extra_phi"] = tuple(
                tuple(PhiCurve.from_json(c.get(p) or {}, f"{path / 'model.json'} phi_sets[{i}] "
                                         f"{p}") for p in PARAMETER_NAMES)
                for i, c in enumerate(sets))
            labels = read_exr_channels(path / "labels.exr", ("curve",))[..., 0]
            if labels.shape != shape[:2]:
                raise InputError(f"{path / 'labels.exr'}: size {labels.shape[1]}x"
                                 f"{labels.shape[0]} differs from model.json")
            extra["labels"] = labels
        return cls(**maps, phi=phi, time=time, metadata=header.get("metadata") or {}, **extra)


def normalize_factors(A, D, R, O, mask):
    """Apply the STAF gauge (Eq. 7-8) to one parameter's factors.

    Parameters
    ----------
    A, D, R, O
        Arrays of one shape (any), float64.
    mask
        Boolean array of that shape: the pixels the averages run over.

    Returns
    -------
    (A, D, R, O), gauge
        The normalized factors, and ``gauge = (value_scale, value_shift,
        arg_scale, arg_shift)`` such that ``phi.reparametrized(*gauge)`` is the
        matching curve: ``phi_new(s) = a phi(r s - r o) + d``.

    Raises
    ------
    FitError
        When the mean amplitude over ``mask`` is ~0 or a rate is not positive.
    """
    a = float(np.mean(A[mask]))
    if not abs(a) > 1e-12:
        raise FitError("mean amplitude A is 0; the STAF normalization <A> = 1 is undefined")
    A = A / a
    d = float(np.mean(D[mask]))
    D = D - A * d
    r = float(np.mean(R[mask]))
    if not r > 0:
        raise FitError(f"mean rate R is {r}; rates must be positive")
    R = R / r
    O = O / r
    o = float(np.mean(O[mask]))
    O = O - o
    return (A, D, R, O), (a, d, r, -r * o)
