"""Reading a capture folder (the boundary between capture and the fits).

Layout (``docs/formats.md``)::

    capture.json                 manifest: plan, dome, cameras, controller, units
    calibration.json             written by ``staf calibrate`` (geometry)
    calibration/wand/            camNN.exr: channel posPPP, wand spot radiance
    calibration/board/           camNN.exr: channel poseKKK, ChArUco board radiance
    calibration/mirror_ball/     camNN.exr: channel ledLLL, highlight radiance
    calibration/white/           camNN.exr: ledLLL.R/.G/.B, white standard radiance
    frames/FFFF/                 camNN.exr: ledLLL.R/.G/.B, sample radiance
    */unit.json                  each unit's entry: times, images, faults, controller log

Every image is linear HDR radiance (half float) in the camera's raw units;
NaN marks pixels without a usable exposure (saturated in all of them).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numba
import numpy as np
from numba import types
from numba.extending import overload

from .errors import InputError
from .exr import read_exr, read_exr_interleaved
from .folders import read_header, read_json_object
from .geometry import PinholeCamera, TexelResampler

FORMAT = "staf-capture"
VERSION = 1
MANIFEST = "capture.json"
UNIT_ENTRY = "unit.json"
CALIBRATION = "calibration.json"
CHANNELS = ("R", "G", "B")


def frame_unit(index: int) -> str:
    return f"frames/{index:04d}"


def camera_file(camera: int) -> str:
    return f"cam{camera:02d}.exr"


def led_channel(led: int) -> str:
    return f"led{led:03d}"


class CaptureFolder:
    """A capture folder opened for reading.

    Attributes
    ----------
    path, manifest
        The folder and its parsed ``capture.json``.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.is_dir():
            raise InputError(f"{self.path}: no such capture folder")
        self.manifest = read_header(self.path / MANIFEST, FORMAT, VERSION, "capture")
        for key in ("plan", "cameras", "units"):
            if key not in self.manifest:
                raise InputError(f"{self.path / MANIFEST}: missing key {key!r}")

    @property
    def plan(self) -> dict:
        return self.manifest["plan"]

    @property
    def camera_indices(self) -> list[int]:
        return [int(c["index"]) for c in self.manifest["cameras"]]

    def nominal_cameras(self) -> list[PinholeCamera]:
        """The design's cameras, in the order of :attr:`camera_indices`."""
        return [PinholeCamera.from_dict(c.get("nominal", {}),
                                        f"{self.path / MANIFEST}: camera {c.get('index')}")
                for c in self.manifest["cameras"]]

    def unit(self, name: str) -> dict:
        """The entry of a complete unit; :class:`InputError` when it is missing."""
        entry = self.path / name / UNIT_ENTRY
        if not entry.is_file():
            raise InputError(f"{self.path}: unit {name} is missing or incomplete")
        return read_json_object(entry)

    def frames(self) -> list[str]:
        """Names of the complete frame units, in time order."""
        return [u["unit"] for u in self.manifest["units"] if u["unit"].startswith("frames/")]

    def images(self, unit: str, camera: int) -> dict[str, np.ndarray]:
        """Every channel of one camera's image of ``unit`` (empty if it has none)."""
        file = self._camera_file(unit, camera)
        return {} if file is None else read_exr(file)

    def pixels(self, unit: str, camera: int, rows: tuple[int, int] | None = None
               ) -> tuple[np.ndarray, tuple[str, ...]] | None:
        """One camera's image of ``unit`` (or its rows ``first:stop``), every channel
        interleaved as stored (:func:`~pipeline.core.exr.read_exr_interleaved`); None if
        it has none."""
        file = self._camera_file(unit, camera)
        return None if file is None else read_exr_interleaved(file, rows)

    def _camera_file(self, unit: str, camera: int) -> Path | None:
        """The file of one camera's image of ``unit``; None if it has none."""
        file = self.path / unit / camera_file(camera)
        if not file.is_file():
            self.unit(unit)  # a missing unit is an error; a missing camera is not
            return None
        return file


def radiance_variance(radiance: np.ndarray, sensor: dict, exposures_s) -> np.ndarray:
    """Variance of merged HDR radiance, from the sensor's noise model.

    The capture merges its exposures with weights ``t_k`` over the unsaturated
    ones (``pipeline.capture.hdr``); each estimate ``L_k = (I_k - b) / (g t_k)``
    has variance ``(L g t_k + read_noise^2) / (g t_k)^2`` (shot plus read
    noise), so a merge of the exposures up to ``t_j`` has ``v_j = sum t_k^2
    var_k / (sum t_k)^2``. Which exposures stay below saturation is decided by
    each one's own noisy value: near the saturation of the longer exposure it is
    used in some shots and not in others, and the variance of what the capture
    delivers is the expectation ``sum_j (P_j - P_j+1) v_j``, ``P_j`` the
    probability that exposure j (ascending) is below saturation (its noise
    Gaussian). Taking the noiseless ``L`` to decide would put a step there where
    the data have a ramp, and underestimate the noise of the many shots whose
    long exposure happened to saturate.

    Parameters
    ----------
    radiance
        Merged radiance, any shape; NaN stays NaN.
    sensor
        ``{"gain", "black_level", "saturation", "read_noise"}`` as in the manifest.
    exposures_s
        The exposures merged, any order.
    """
    L = np.asarray(radiance, np.float32)
    out = np.empty(L.shape, np.float32)
    _merge_variance(L.reshape(-1), np.sort(np.asarray(exposures_s, np.float64)),
                    float(sensor.get("gain", 1.0)),
                    float(sensor.get("saturation", np.inf)) - float(sensor.get("black_level", 0.0)),
                    float(sensor.get("read_noise", 0.0)) ** 2, out.reshape(-1))
    return out


def light_columns(names, leds) -> np.ndarray:
    """``(L, 3)`` int: the column of each light's R, G and B in a camera image's channel
    ``names`` (:func:`~pipeline.core.exr.read_exr_interleaved`), -1 where it has none."""
    where = {name: k for k, name in enumerate(names)}
    return np.array([[where.get(f"{led_channel(led)}.{ch}", -1) for ch in CHANNELS]
                     for led in leds], np.int64).reshape(-1, 3)


def channel_maxima(pixels: np.ndarray) -> np.ndarray:
    """``(C,)`` float32: each channel's largest finite value of ``(H, W, C)`` pixels
    (half or float32); -inf for a channel without one."""
    pixels = _decodable(pixels)
    rows = np.empty((pixels.shape[0], pixels.shape[2]), np.float32)
    _row_maxima(pixels, _HALF, rows)
    return rows.max(axis=0) if len(rows) else np.full(pixels.shape[2], -np.inf, np.float32)


def resample_radiance(resampler: TexelResampler, pixels: np.ndarray, columns: np.ndarray,
                      sensor: dict, exposures_s, threshold: np.ndarray | None = None):
    """A camera's HDR images resampled onto the texel grid, with their variance.

    What :class:`~pipeline.core.geometry.TexelResampler` gives with
    :func:`radiance_variance` as the pixel noise model, in one pass over the
    texels straight from the image as read (half floats decoded in the pass), without
    ``float32`` copies of the image or ``(..., 4, T)`` gathered ones.

    Parameters
    ----------
    resampler
        The camera's resampler.
    pixels
        ``(H, W, C)`` float16 or float32 radiance of that camera, its channels
        interleaved as read (NaN: no usable exposure); or only the rows
        ``resampler.rows`` of it.
    columns
        ``(L, 3)`` int: the channel of each light's colours (:func:`light_columns`); -1:
        missing, NaN.
    sensor, exposures_s
        As :func:`radiance_variance`.
    threshold
        Optional ``(L, 3)``: a pixel counts as NaN for light ``l`` unless each of its
        three colours exceeds the light's thresholds (the pixels the white standard
        measures); NaN fails.

    Returns
    -------
    ``(values, variance)``, ``(T, L, 3)`` float32, texel-major: NaN and inf where the
    texel is outside the view or a pixel it interpolates (with a non-zero weight) is NaN.
    """
    pixels = _decodable(pixels)
    h, w, _ = pixels.shape
    first, stop = resampler.rows
    if w != resampler.camera.width or h not in (resampler.camera.height, stop - first):
        raise InputError(f"resampling: image is {w}x{h}, the camera "
                         f"{resampler.camera.width}x{resampler.camera.height} (rows "
                         f"{first}:{stop} used)")
    index = resampler.index if h == resampler.camera.height else resampler.index - first * w
    columns = np.ascontiguousarray(columns, np.int64)
    if columns.ndim != 2 or columns.shape[1] != 3 or (columns >= pixels.shape[2]).any():
        raise ValueError(f"resampling: columns {columns.shape} do not fit {pixels.shape[2]} "
                         "channels")
    if threshold is not None and np.shape(threshold) != columns.shape:
        raise ValueError(f"resampling: threshold {np.shape(threshold)} does not fit the "
                         f"columns {columns.shape}")
    values = np.empty((resampler.inside.size, *columns.shape), np.float32)
    variance = np.empty_like(values)
    _resample_pixels(pixels.reshape(h * w, -1), _HALF, columns,
                     np.zeros((0, 3), np.float32) if threshold is None
                     else np.ascontiguousarray(threshold, np.float32),
                     index, resampler.weight.astype(np.float32), resampler.inside,
                     np.sort(np.asarray(exposures_s, np.float64)),
                     float(sensor.get("gain", 1.0)),
                     float(sensor.get("saturation", np.inf))
                     - float(sensor.get("black_level", 0.0)),
                     float(sensor.get("read_noise", 0.0)) ** 2, values, variance)
    return values, variance


#: float16 bit pattern -> float32 value: the kernels decode half pixels by lookup (numba
#: has no CPU half type); 256 KB, in cache.
_HALF = np.arange(1 << 16, dtype=np.uint32).astype(np.uint16).view(np.float16).astype(
    np.float32)


def _decodable(pixels: np.ndarray) -> np.ndarray:
    """``pixels`` as the kernels take them: half as its bit patterns, else float32."""
    pixels = np.asarray(pixels)
    if pixels.ndim != 3:
        raise ValueError(f"resampling: pixels must be (H, W, C), got {pixels.shape}")
    if pixels.dtype == np.float16:
        return np.ascontiguousarray(pixels).view(np.uint16)
    return np.ascontiguousarray(pixels, np.float32)


def _decode(pixels, half, p, c):
    """Pixel ``p``'s channel ``c`` as float32 (compiled through :func:`_decode_impl`)."""


@overload(_decode, inline="always")
def _decode_impl(pixels, half, p, c):
    if pixels.dtype == types.uint16:
        return lambda pixels, half, p, c: half[pixels[p, c]]
    return lambda pixels, half, p, c: pixels[p, c]


@numba.njit(parallel=True, cache=True)
def _row_maxima(pixels, half, out):
    """:func:`channel_maxima` per image row."""
    for r in numba.prange(pixels.shape[0]):
        for c in range(pixels.shape[2]):
            out[r, c] = -np.inf
        for x in range(pixels.shape[1]):
            for c in range(pixels.shape[2]):
                v = _decode(pixels[r], half, x, c)
                if np.isfinite(v) and v > out[r, c]:
                    out[r, c] = v


@numba.njit(parallel=True, cache=True)
def _resample_pixels(pixels, half, columns, threshold, index, weight, inside, exposures, gain,
                     headroom, read2, values, variance):
    """:func:`resample_radiance`'s loop: per texel and light, the bilinear sum of its four
    pixels and of their variances (weights squared), each colour in exposure order."""
    masked = threshold.shape[0] > 0
    for t in numba.prange(inside.size):
        if not inside[t]:
            values[t] = np.nan
            variance[t] = np.inf
            continue
        for li in range(columns.shape[0]):
            v = values[t, li]
            var = variance[t, li]
            v[:] = 0.0
            var[:] = 0.0
            for k in range(4):
                wk = weight[k, t]
                if not wk > 0:
                    continue
                p = index[k, t]
                lit = True
                if masked:
                    for ch in range(3):
                        col = columns[li, ch]
                        value = _decode(pixels, half, p, col) if col >= 0 else np.nan
                        if not value > threshold[li, ch]:
                            lit = False
                for ch in range(3):
                    col = columns[li, ch]
                    pixel = np.float32(np.nan)
                    if lit and col >= 0:
                        pixel = _decode(pixels, half, p, col)
                    v[ch] += pixel * wk
                    var[ch] += np.float32(_pixel_variance(pixel, exposures, gain, headroom,
                                                          read2)) * (wk * wk)


@numba.njit(inline="always")
def _pixel_variance(radiance, exposures, gain, headroom, read2):
    """:func:`radiance_variance` of one value; exposures ascending."""
    if not radiance == radiance:  # NaN
        return np.nan
    radiance = max(radiance, 0.0)
    num = 0.0
    den = 0.0
    expected = 0.0
    below_prev = 1.0
    usable = 1.0
    for k in range(exposures.size):
        t = exposures[k]
        var_counts = radiance * gain * t + read2
        margin = headroom - radiance * gain * t
        if margin * margin >= 64.0 * var_counts:  # beyond 8 deviations
            below = 1.0 if margin > 0 else 0.0
        else:
            below = 0.5 * math.erfc(-margin / math.sqrt(2.0 * var_counts))
        below = min(below, below_prev)  # a longer exposure saturates first
        if k == 0:
            usable = below
        else:
            expected += (below_prev - below) * num / (den * den)
        num += var_counts / (gain * gain)
        den += t
        below_prev = below
    expected += below_prev * num / (den * den)
    # Given that the shot was usable at all (saturated in every exposure it is not).
    return expected / usable if usable > 1e-9 else np.inf


@numba.njit(cache=True)  # compiled at set-up (staf compile-kernels), not per process
def _merge_variance(L, exposures, gain, headroom, read2, out):
    """:func:`radiance_variance` of every value of ``L`` (flat), into ``out``; exposures
    ascending. One pass per value: this runs on every pixel of every image."""
    for i in range(L.size):
        out[i] = _pixel_variance(L[i], exposures, gain, headroom, read2)
