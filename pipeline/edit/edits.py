"""Time-varying edits of a STAF model (the paper's section 6).

All maps are ``(H, W, 5)`` in parameter order (Kd.R, Kd.G, Kd.B, Ks, sigma),
row 0 the top of the texture. ``parameters`` arguments take parameter or
group names (``"Kd"``, ``"Ks"``, ``"sigma"``, ``"Kd.R"``); default all.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..core.errors import InputError
from ..core.params import PARAMETER_GROUPS, PARAMETER_NAMES
from ..core.staf import StafModel
from ..core.times import TimeInfo


def parameter_indices(parameters=None) -> list[int]:
    """Indices of the named parameters or groups (default all five)."""
    if parameters is None:
        return list(range(len(PARAMETER_NAMES)))
    out = []
    for name in parameters:
        if name in PARAMETER_GROUPS:
            out.extend(PARAMETER_GROUPS[name])
        elif name in PARAMETER_NAMES:
            out.append(PARAMETER_NAMES.index(name))
        else:
            raise InputError(f"unknown parameter {name!r} (one of "
                             f"{', '.join([*PARAMETER_GROUPS, *PARAMETER_NAMES])})")
    return sorted(set(out))


def _edited(model: StafModel, edit: dict, **changes) -> StafModel:
    metadata = dict(model.metadata or {})
    metadata["edits"] = [*metadata.get("edits", []), edit]
    return replace(model, metadata=metadata, **changes)


def normalize(model: StafModel, parameters=None) -> StafModel:
    """Uniform evolution (Fig. 8, row 3): ``R = 1``, ``O = 0``.

    Every pixel then follows ``A phi(t) + D``: the spatial pattern of when and
    how fast things happen is removed, the appearance (A, D) and the curve kept.
    """
    ks = parameter_indices(parameters)
    R, O = model.R.copy(), model.O.copy()
    R[..., ks], O[..., ks] = 1.0, 0.0
    identifiable = model.identifiable.copy()
    identifiable[..., ks] = True
    return _edited(model, {"edit": "normalize", "parameters": [PARAMETER_NAMES[k] for k in ks]},
                   R=R, O=O, identifiable=identifiable)


def clamp_report(model: StafModel, t0: float, t1: float) -> dict:
    """Which pixels' effective time leaves J (Eq. 3 clamps it) over global times [t0, t1].

    Returns per parameter the fraction of pixels clamped at ``t0`` (below J)
    and at ``t1`` (above J), and ``(H, W, 5)`` maps ``enters`` / ``leaves``:
    the global time at which each pixel's effective time enters J from below
    and leaves it above (R > 0, so effective time grows with t).
    """
    # Each pixel's J is its own curve set's.
    domains = np.array([[p.domain for p in curves] for curves in model.curve_sets])  # (K, 5, 2)
    per_pixel = domains[model.label_map()]  # (H, W, 5, 2)
    lo, hi = per_pixel[..., 0], per_pixel[..., 1]
    R, O = model.R.astype(np.float64), model.O.astype(np.float64)
    enters, leaves = (lo + O) / R, (hi + O) / R
    tol = 1e-9
    below = R * t0 - O < lo - tol
    above = R * t1 - O > hi + tol
    return {"t0": t0, "t1": t1, "parameters": {
        name: {"clamped_below_at_t0": float(below[..., k].mean()),
               "clamped_above_at_t1": float(above[..., k].mean())}
        for k, name in enumerate(PARAMETER_NAMES)},
        "enters": enters.astype(np.float32), "leaves": leaves.astype(np.float32)}


def extrapolate(model: StafModel, t0: float, t1: float) -> tuple[StafModel, dict]:
    """The model re-timed so that its [0, 1] spans global times [t0, t1] of the input.

    ``R' = R (t1 - t0)``, ``O' = O - R t0``: ``evaluate'(s) = evaluate(t0 + s (t1 - t0))``
    exactly, effective time clamped to J per Eq. 3 outside the captured range
    (the curve's ends hold). A renderer that only knows [0, 1] then shows the
    extrapolated evolution. Returns the model and :func:`clamp_report`.
    """
    if not (np.isfinite(t0) and np.isfinite(t1)) or t1 <= t0:
        raise InputError(f"extrapolate: needs finite t0 < t1, got [{t0}, {t1}]")
    span = t1 - t0
    R = model.R.astype(np.float64) * span
    O = model.O.astype(np.float64) - model.R.astype(np.float64) * t0
    # The captured frames, where they fall inside the new [0, 1].
    s = (np.asarray(model.time.times, np.float64) - t0) / span
    s = s[(s >= 0) & (s <= 1)]
    time = TimeInfo(s if s.size else np.array([0.0, 1.0]), model.time.duration_s * span,
                    model.time.start if t0 == 0 else None)
    report = clamp_report(model, t0, t1)
    edited = _edited(model, {"edit": "extrapolate", "t0": t0, "t1": t1}, R=R, O=O, time=time)
    return edited, report


def _unit_field(field: np.ndarray, name: str) -> np.ndarray:
    field = np.asarray(field, np.float64)
    if field.ndim != 2:
        raise InputError(f"{name}: expected a single-channel (H, W) map, got {field.shape}")
    if not np.isfinite(field).all():
        y, x = np.argwhere(~np.isfinite(field))[0]
        raise InputError(f"{name}: pixel ({x}, {y}) is NaN or Inf")
    lo, hi = field.min(), field.max()
    if hi - lo <= 0:
        return np.ones_like(field)
    return (field - lo) / (hi - lo)


def relative_field(field: np.ndarray, name: str) -> np.ndarray:
    """A user's control image, checked: finite and not constant (a rate image says where
    change is faster than elsewhere; a constant one says nothing, and would silently give
    every texel the fastest rate). Values as they are (``control_rates`` rescales)."""
    field = np.asarray(field, np.float64)
    if field.ndim == 2 and np.isfinite(field).all() and np.ptp(field) <= 0:
        raise InputError(f"{name}: constant ({field.flat[0]:g}): a rate image must vary "
                         "(it says where change is faster than elsewhere; for one rate "
                         "everywhere use staf edit normalize)")
    _unit_field(field, name)  # the shape and finiteness checks, naming the file
    return field


def control_rates(model: StafModel, rate_field: np.ndarray, *, min_rate: float = 0.25,
                  max_rate: float = 2.0, offset: np.ndarray | None = None,
                  parameters=None, source: str = "map") -> StafModel:
    """New rate (and offset) maps from a control field (Fig. 12-13).

    Parameters
    ----------
    rate_field : (H, W) array
        Any finite values; rescaled to [0, 1], then ``R = min_rate + (max_rate -
        min_rate) field``: 1 is the fastest change.
    offset : (H, W) array or None
        New offsets in normalized time (default 0: every pixel starts at t = 0).
    """
    if not 0 < min_rate <= max_rate or not np.isfinite(max_rate):
        raise InputError(f"control: needs 0 < min_rate <= max_rate, got {min_rate}, {max_rate}")
    if np.shape(rate_field) != model.shape:
        raise InputError(f"control: the rate map is {np.shape(rate_field)[:2]}, the model "
                         f"{model.shape}")
    f = _unit_field(rate_field, "rate map")
    ks = parameter_indices(parameters)
    R, O = model.R.copy(), model.O.copy()
    R[..., ks] = (min_rate + (max_rate - min_rate) * f)[..., None]
    if offset is None:
        O[..., ks] = 0.0
    else:
        offset = np.asarray(offset, np.float64)
        if offset.shape != model.shape or not np.isfinite(offset).all():
            raise InputError(f"control: the offset map must be finite and {model.shape}")
        O[..., ks] = offset[..., None]
    identifiable = model.identifiable.copy()
    identifiable[..., ks] = True
    return _edited(model, {"edit": "control", "source": source, "min_rate": min_rate,
                           "max_rate": max_rate,
                           "parameters": [PARAMETER_NAMES[k] for k in ks]},
                   R=R, O=O, identifiable=identifiable)


def rates_from_mask(mask: np.ndarray, *, scale: float = 4.0) -> np.ndarray:
    """The drying-footprints rate field (Fig. 12): ``1 / (1 + d / scale)``, 7x7 Gaussian.

    ``d`` is each pixel's distance (texels) to the mask (0 inside it): change
    is fastest on the mask and slows with distance from it.
    """
    from scipy import ndimage

    mask = np.asarray(mask, bool)
    if mask.ndim != 2 or not mask.any():
        raise InputError("control: the mask must be a 2-D image with at least one pixel set")
    if not scale > 0:
        raise InputError(f"control: distance scale must be positive, got {scale}")
    d = ndimage.distance_transform_edt(~mask)
    field = 1.0 / (1.0 + d / scale)
    return ndimage.gaussian_filter(field, sigma=1.0, truncate=3.0, mode="nearest")  # 7x7


def rates_from_heat_source(shape, u: float, v: float, radius: float) -> np.ndarray:
    """A virtual heat source at texture point (u, v) (USD st: v up): a Gaussian of
    ``radius`` (in st units) around it; 1 at the source."""
    if not radius > 0:
        raise InputError(f"control: heat-source radius must be positive, got {radius}")
    h, w = shape
    su = (np.arange(w) + 0.5) / w
    sv = 1.0 - (np.arange(h) + 0.5) / h  # row 0 is the top, v = 1
    d2 = (su[None, :] - u) ** 2 + (sv[:, None] - v) ** 2
    return np.exp(-d2 / (2 * radius**2))


def edge_map(model: StafModel) -> np.ndarray:
    """Sobel gradient magnitude of the first frame's diffuse luminance, in [0, 1]."""
    from scipy import ndimage

    lum = model.evaluate(0.0)[..., :3].mean(-1).astype(np.float64)
    g = np.hypot(ndimage.sobel(lum, 0, mode="nearest"), ndimage.sobel(lum, 1, mode="nearest"))
    return _unit_field(g, "edge map")


def transfer(model: StafModel, photo: np.ndarray, *, align: bool = False,
             match_brightness: bool = True) -> tuple[StafModel, dict]:
    """Carry the time variation onto a new static photograph (Fig. 13).

    ``A_new = A I_new / I_0``, ``D_new = D I_new / I_0`` for the diffuse colour,
    ``I_0 = A phi(-O) + D`` the model's first frame: the new model's frame 0
    is the photograph. Where ``I_0`` is ~0 the ratio is undefined; there
    ``D`` takes the difference instead (``D_new = D + I_new - I_0``), which
    keeps frame 0 equal to the photograph; the report counts those pixels.

    Parameters
    ----------
    photo : (H', W', 3) array
        Linear RGB. Resized to the model's grid through OpenImageIO (box filter
        when shrinking, triangle when enlarging).
    align : bool
        Estimate a translation between the photograph and frame 0 by phase
        correlation of their luminance, and undo it (a photograph of the same
        sample, shifted).
    match_brightness : bool
        Scale the photograph to the mean luminance of frame 0 (a photograph's
        exposure is arbitrary; white-standard units are not).
    """
    photo = np.asarray(photo, np.float64)
    if photo.ndim != 3 or photo.shape[-1] < 3:
        raise InputError(f"transfer: the photograph must be RGB, got shape {photo.shape}")
    if not np.isfinite(photo).all():
        y, x = np.argwhere(~np.isfinite(photo).all(-1))[0]
        raise InputError(f"transfer: photograph pixel ({x}, {y}) is NaN or Inf")
    photo = _resize(photo[..., :3], model.shape)
    first = model.evaluate(0.0).astype(np.float64)
    i0 = first[..., :3]
    shift = (0.0, 0.0)
    if align:
        shift = _phase_shift(i0.mean(-1), photo.mean(-1))
        from scipy import ndimage

        photo = np.stack([ndimage.shift(photo[..., c], shift, mode="nearest", order=1)
                          for c in range(3)], -1)
    if match_brightness:
        mean = photo.mean()
        if not mean > 0:
            raise InputError("transfer: the photograph is black")
        photo = photo * (i0.mean() / mean)
    floor = 1e-4 * max(float(np.abs(i0).max()), 1e-12)
    ratio_ok = np.abs(i0) > floor
    ratio = np.where(ratio_ok, photo / np.where(ratio_ok, i0, 1.0), 1.0)
    A, D = model.A.astype(np.float64).copy(), model.D.astype(np.float64).copy()
    A[..., :3] *= ratio
    D[..., :3] = np.where(ratio_ok, D[..., :3] * ratio, D[..., :3] + photo - i0)
    report = {"shift_rows_cols": [float(s) for s in shift],
              "additive_pixels": int((~ratio_ok).any(-1).sum())}
    edited = _edited(model, {"edit": "transfer", "align": align,
                             "match_brightness": match_brightness, **report}, A=A, D=D)
    return edited, report


def _resize(image: np.ndarray, shape) -> np.ndarray:
    h, w = shape
    if image.shape[:2] == (h, w):
        return image
    from ..core.interrupts import native

    oiio = native("OpenImageIO")

    src = oiio.ImageBuf(np.ascontiguousarray(image, np.float32))
    # Shrinking averages the photograph's pixels over each texel (box); enlarging
    # interpolates (triangle).
    shrink = image.shape[0] >= h and image.shape[1] >= w
    dst = oiio.ImageBufAlgo.resize(src, filtername="box" if shrink else "triangle",
                                   roi=oiio.ROI(0, w, 0, h, 0, 1, 0, image.shape[-1]))
    if dst.has_error:
        raise InputError(f"transfer: resizing the photograph failed ({dst.geterror()})")
    return np.asarray(dst.get_pixels(oiio.FLOAT), np.float64).reshape(h, w, image.shape[-1])


def _phase_shift(reference: np.ndarray, moving: np.ndarray) -> tuple[float, float]:
    """The (rows, cols) shift that moves ``moving`` onto ``reference`` (phase correlation,
    parabolic sub-pixel peak)."""
    a = np.fft.fft2(reference - reference.mean())
    b = np.fft.fft2(moving - moving.mean())
    cross = a * np.conj(b)
    corr = np.fft.ifft2(cross / np.maximum(np.abs(cross), 1e-12)).real
    peak = np.unravel_index(np.argmax(corr), corr.shape)
    shift = []
    for axis, n in enumerate(corr.shape):
        i = peak[axis]
        idx = [peak[0], peak[1]]
        idx[axis] = (i - 1) % n
        left = corr[tuple(idx)]
        idx[axis] = (i + 1) % n
        right = corr[tuple(idx)]
        denom = left - 2 * corr[peak] + right
        frac = 0.5 * (left - right) / denom if denom != 0 else 0.0
        s = i + frac
        shift.append(s - n if s > n / 2 else s)
    return float(shift[0]), float(shift[1])


def load_model(path) -> StafModel:
    """A model folder, or a published asset (entry layer or version folder)."""
    from pathlib import Path

    path = Path(path)
    if (path / "model.json").is_file():
        return StafModel.read(path)
    if path.suffix.startswith(".usd") or path.is_dir():
        from ..core.shading.usd_material import read_asset

        return read_asset(path)
    raise InputError(f"{path}: neither a model folder nor a published asset")
